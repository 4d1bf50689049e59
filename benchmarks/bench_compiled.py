"""Benchmark 9 (issue 12): the compiled backend, ``simulate(..., backend="numba")``, against the limit.

The limit anchors are written by hand in numba, with nothing of blockflow's
(``numba_anchor.py``). (a) S3 and S4 (RK45, rtol 1e-6 / atol 1e-9, warm:
diagram compiled, numba code loaded): the hand-written numpy rhs under
``solve_ivp`` (baseline), the anchor (numba rhs + numba Dormand–Prince 5(4)
taking scipy's steps, checked: same steps and nfev, the state at t1 to 1e-9
relative) and the backend; targets <= 0.015x the baseline and <= 3x the
anchor; steps and nfev side by side, θ(t1) checked as in benchmark 1.
(b) Cold start: ``simulate(mrac_diagram(NOMINAL_PLANT), (0, 30),
backend="numba")`` as the first call of a fresh Python process with an
empty ``BLOCKFLOW_CACHE_DIR``, then of a second process on the same cache:
the ``simulate`` call timed inside the process (``import blockflow``
apart), and the whole process from outside; targets <= 10 s / <= 1 s for
the call. A fresh process on the Python backend for comparison.
(c) S1 ensemble (``mrac_diagram(NOMINAL_PLANT, sigma=0.2)``, 1000 paths,
EM, dt = 1e-3, i.e. 2^15 steps over 30 s): blockflow's numpy backend
(baseline), the anchor (EM over paths in ``prange``, numba's own normal
numbers, the same steps and every 32nd recorded) and the backend; targets:
the backend >= 10x faster than numpy and <= 1.5x the anchor (issue 21; issue 12 asked for 3x); ns per
path-step; checked: the backend's paths equal the numpy backend's for the
seed, and θ(30) of the anchor's paths agrees in distribution (z-score of
the means). (d) The Rohrs map (``examples/rohrs_map.py``'s sweep, 16 x 16,
100 s per point, rtol 1e-8) locally on the numpy backend and with
``backend="numba"``: the ratio; checked: the same burst times, except
bursts after 90 % of the run, which grow from rounding-level seeds and
move with the order of the stage sums (the anchor's Dormand–Prince moves
them as the backend does).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numba_anchor
import numpy as np
from reference import ATOL, RTOL, SCENARIOS, THETA, blockflow_theta, hand_run, mrac, theta_check, tight_theta
from timing import (
    REPO,
    Config,
    Contender,
    Measured,
    Outcome,
    Row,
    Section,
    fmt_time,
    interleaved,
    log,
    missing_row,
    row_from,
)

import blockflow

TARGET_VS_HAND = 0.015
TARGET_VS_ANCHOR = 3.0
TARGET_COLD, TARGET_CACHED = 10.0, 1.0
TARGET_ENSEMBLE_SPEEDUP = 10.0
TARGET_ENSEMBLE_ANCHOR = 1.5          # issue 21 (issue 12: 3x)
ENSEMBLE_DT, ENSEMBLE_SEED = 1e-3, 1
LATE_BURST = 0.9            # of t1: a burst after that may move with rounding (see _rohrs_map)


class BackendMissing(Exception):
    """``simulate`` has no ``backend=`` yet."""


def simulate_numba(model, tspan, **options):
    """``blockflow.simulate(model, tspan, backend="numba", **options)``; :class:`BackendMissing` while
    ``simulate`` does not take ``backend=``."""
    try:
        return blockflow.simulate(model, tspan, backend="numba", **options)
    except TypeError as exc:
        if "backend" in str(exc) and "keyword" in str(exc):
            raise BackendMissing(f"simulate(backend='numba') is not available yet ({exc})") from exc
        raise


def _probe(fn) -> str | None:
    """One untimed call of ``fn`` (the warm-up: numba compiles or loads here); why it cannot run, or None."""
    try:
        fn()
    except BackendMissing as exc:
        return str(exc)
    except Exception as exc:       # the backend is being written: report its error in the row
        return f"**error**: {type(exc).__name__}: {exc}".replace("\n", " ")[:300]
    return None


def _steps(res) -> str:
    return f"{res.n_steps:,} steps" if getattr(res, "n_steps", None) is not None else "? steps"


# -- (a) S3 and S4, warm -----------------------------------------------------------


def _anchor_rohrs(sc) -> Outcome:
    _, ys, nfev, n_steps, status = numba_anchor.run_rohrs(sc.name, sc.t1, RTOL, ATOL)
    if status != numba_anchor.SUCCESS:
        raise RuntimeError(f"the anchor stopped with status {status} on {sc.name}")
    return Outcome(int(nfev), ys[-1, 1:3].copy(), f"{n_steps:,} steps")


def _numba_rohrs(d, sc) -> Outcome:
    res = simulate_numba(d, (0.0, sc.t1), method="RK45", rtol=RTOL, atol=ATOL)
    info = _steps(res) + ("" if res.status == "success" else f"; ⚠ status {res.status}")
    return Outcome(res.nfev, blockflow_theta(res), info)


def _rohrs(cfg: Config, rows: list, summary: list) -> None:
    cheap = 4 * cfg.repeats          # the anchor and the backend take milliseconds: more repeats, same rounds
    for sc in SCENARIOS:
        bench = f"{sc.name} warm, RK45 (a)"
        log(f"  (a) {bench}")
        check = numba_anchor.self_check(sc.name, sc.t1, RTOL, ATOL)
        d = sc.diagram()
        contenders = [Contender("hand-written numpy rhs, solve_ivp RK45", lambda sc=sc: hand_run(sc), cfg.repeats),
                      Contender("numba anchor (hand-written rhs + Dormand–Prince)", lambda sc=sc: _anchor_rohrs(sc),
                                cheap)]
        why = _probe(lambda d=d, sc=sc: _numba_rohrs(d, sc))
        if why is None:
            contenders.append(Contender('blockflow backend="numba"', lambda d=d, sc=sc: _numba_rohrs(d, sc), cheap))
        m = interleaved(contenders)
        hand, anchor = m[contenders[0].name], m[contenders[1].name]
        exact = tight_theta(sc)
        base_value = hand.outcome.value if hand.ok else None
        steps_note = f"{check['steps'][1]:,} steps"
        rows.append(row_from(bench, hand, hand, f"{steps_note}; {theta_check(base_value, base_value, exact)[0]}",
                             is_baseline=True))
        same = (f"same steps and nfev as scipy; |Δx(t1)| {check['max_diff']:.1e} ({check['rel_diff']:.1e} "
                f"relative; scipy against itself with the rhs scaled by 1 + 2⁻⁵²: {check['rounding_floor']:.1e})"
                if check["ok"] else
                f"⚠ **not scipy's steps**: steps {check['steps']}, nfev {check['nfev']}, "
                f"|Δx(t1)| {check['max_diff']:.2g}")
        notes = (f"{anchor.outcome.info}; {same}; {theta_check(anchor.outcome.value, base_value, exact)[0]}"
                 if anchor.ok else "")
        rows.append(row_from(bench, anchor, hand, notes))
        if why is not None:
            rows.append(missing_row(bench, 'blockflow backend="numba"', why))
            if hand.ok and anchor.ok:
                summary.append(f"{sc.name} warm: backend='numba' not measured ({why[:120]}); the numba anchor "
                               f"runs in {fmt_time(anchor.median)}, {anchor.median / hand.median:.3g}x the "
                               f"hand-written numpy rhs under solve_ivp.")
            continue
        bf = m[contenders[2].name]
        if not bf.ok:
            rows.append(row_from(bench, bf, hand))
            continue
        vs_anchor = bf.median / anchor.median if anchor.ok else float("nan")
        theta_text, theta_ok = theta_check(bf.outcome.value, base_value, exact)
        rows.append(row_from(bench, bf, hand, f"{bf.outcome.info}; {vs_anchor:.3g}x the anchor; {theta_text}"))
        if hand.ok:
            vs_hand = bf.median / hand.median
            summary.append(
                f"{sc.name} warm: backend='numba' {fmt_time(bf.median)} = {vs_hand:.3g}x the hand-written numpy "
                f"rhs under solve_ivp ({'meets' if vs_hand <= TARGET_VS_HAND else 'misses'} <= {TARGET_VS_HAND:g}x) "
                f"and {vs_anchor:.3g}x the numba anchor ({'meets' if vs_anchor <= TARGET_VS_ANCHOR else 'misses'} "
                f"<= {TARGET_VS_ANCHOR:g}x); steps / nfev: scipy {check['steps'][1]:,} / {hand.outcome.nfev:,}, "
                f"anchor {check['steps'][0]:,} / {anchor.outcome.nfev:,}, backend {bf.outcome.info.split(';')[0]}"
                f" / {bf.outcome.nfev:,}" + ("" if theta_ok else "; ⚠ θ(t1) differs") + ".")


# -- (b) cold start -------------------------------------------------------------------

_CHILD = r"""
import json, sys, time
start = time.perf_counter()
import blockflow
from examples import mrac
imported = time.perf_counter()
out = {"import_s": imported - start, "numba_after_import": "numba" in sys.modules}
d = mrac.mrac_diagram(mrac.NOMINAL_PLANT)
built = time.perf_counter()
options = json.loads(sys.argv[1])
try:
    res = blockflow.simulate(d, (0.0, 30.0), **options)
except Exception as exc:
    out["error"] = f"{type(exc).__name__}: {exc}"[:300]
    out["missing"] = isinstance(exc, TypeError) and "backend" in str(exc) and "keyword" in str(exc)
else:
    out.update(simulate_s=time.perf_counter() - built, status=res.status, nfev=res.nfev, n_steps=res.n_steps)
    try:
        from blockflow.compiled.module import compile_stats
        out["compile_stats"] = compile_stats()
    except Exception:
        pass
print("RESULT " + json.dumps(out))
"""


def _fresh_process(cache: str, options: dict) -> dict:
    """Run the cold-start child in a new interpreter with ``BLOCKFLOW_CACHE_DIR=cache``: its JSON, plus
    ``process_s``, the whole process timed from here."""
    env = dict(os.environ, BLOCKFLOW_CACHE_DIR=cache)
    env.pop("NUMBA_CACHE_DIR", None)      # numba's cache must sit beside the generated file, in ``cache``
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(options)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    elapsed = time.perf_counter() - start
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"the process exited with {proc.returncode}: {tail}"[:300], "process_s": elapsed}
    out = json.loads(lines[-1][len("RESULT "):])
    out["process_s"] = elapsed
    return out


def _measured(name: str, runs: list[dict], key: str) -> Measured:
    m = Measured(name)
    errors = [r["error"] for r in runs if "error" in r]
    if errors:
        m.error = errors[0]
    else:
        m.times = [r[key] for r in runs]
        last = runs[-1]
        steps = last.get("n_steps")
        m.outcome = Outcome(last.get("nfev"), None,
                            f"{f'{steps:,}' if isinstance(steps, int) else '?'} steps, {last.get('status')}")
    return m


def _median(values) -> float:
    return float(np.median(values))


def _stats_text(run: dict) -> str:
    stats = run.get("compile_stats")
    return "" if not stats else (f"numba: {stats.get('compiled', '?')} signatures compiled, "
                                 f"{stats.get('cache_hits', '?')} loaded from the disk cache")


def _cold_start(cfg: Config, rows: list, summary: list) -> None:
    bench = "cold start, MRAC (0, 30) (b)"
    repeats = 1 if cfg.quick else 3
    log(f"  (b) {bench}: {repeats} pair(s) of fresh processes")
    cold, cached, python = [], [], []
    for k in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bf_bench_cache_") as cache:
            cold.append(_fresh_process(cache, {"backend": "numba"}))
            if cold[-1].get("missing"):
                break
            cached.append(_fresh_process(cache, {"backend": "numba"}))
            log(f"    round {k + 1}: first process {cold[-1].get('simulate_s', float('nan')):.3g} s, "
                f"second {cached[-1].get('simulate_s', float('nan')):.3g} s (simulate call)")
        with tempfile.TemporaryDirectory(prefix="bf_bench_cache_") as cache:
            python.append(_fresh_process(cache, {}))
    if cold[-1].get("missing"):
        rows.append(missing_row(bench, 'first process, backend="numba"', cold[-1]["error"]))
        summary.append(f"cold start: backend='numba' not measured ({cold[-1]['error'][:120]}).")
        return
    for label, runs in (('1st process (empty cache), backend="numba"', cold),
                        ('2nd process (same cache), backend="numba"', cached),
                        ("fresh process, Python backend", python)):
        call = _measured(f"{label}: simulate call", runs, "simulate_s")
        whole = _measured(f"{label}: whole process", runs, "process_s")
        if call.ok:
            imports = _median([r["import_s"] for r in runs])
            numba_note = "; numba imported by import blockflow" if runs[-1].get("numba_after_import") else ""
            extra = _stats_text(runs[-1]) if runs is not python else ""
            call_notes = f"import blockflow: {fmt_time(imports)}, not in this time{numba_note}; {call.outcome.info}"
            rows.append(row_from(bench, call, None, call_notes + (f"; {extra}" if extra else "")))
            rows.append(row_from(bench, whole, None, "interpreter start to exit, timed from outside"))
        else:
            rows.append(row_from(bench, call, None))
    first, second = _measured("", cold, "simulate_s"), _measured("", cached, "simulate_s")
    if first.ok and second.ok:
        imports = _median([r["import_s"] for r in cached])
        summary.append(
            f"cold start: the first simulate of MRAC in a fresh process takes {fmt_time(first.median)} "
            f"({'meets' if first.median <= TARGET_COLD else 'misses'} <= {TARGET_COLD:g} s), in a second process "
            f"on the disk cache {fmt_time(second.median)} ({'meets' if second.median <= TARGET_CACHED else 'misses'}"
            f" <= {TARGET_CACHED:g} s); import blockflow {fmt_time(imports)} on top; whole processes "
            f"{fmt_time(_median([r['process_s'] for r in cold]))} / {fmt_time(_median([r['process_s'] for r in cached]))}.")


# -- (c) S1 ensemble ------------------------------------------------------------------


def _ensemble_bf(d, span, n_paths, numba: bool) -> Outcome:
    run = simulate_numba if numba else blockflow.simulate
    res = run(d, span, n_paths=n_paths, seed=ENSEMBLE_SEED, method="EM", dt=ENSEMBLE_DT)
    info = _steps(res) + (f" (dt {res.dt:.3g})" if res.dt else "")
    if res.status != "success":
        info += f"; ⚠ status {res.status}"
    return Outcome(res.nfev, {"theta": np.asarray(res.state(THETA))[:, -1].reshape(2, -1),
                              "x_end": np.asarray(res.x)[:, -1].reshape(res.x.shape[0], -1),
                              "n_steps": res.n_steps, "n_t": res.t.size}, info)


def _ensemble_anchor(span, n_paths) -> Outcome:
    ts, xs, stopped, n_steps = numba_anchor.run_s1(n_paths, t1=span[1], dt=ENSEMBLE_DT, seed=ENSEMBLE_SEED)
    info = f"{n_steps:,} steps, {ts.size:,} recorded"
    if np.any(stopped >= 0):
        info += f"; ⚠ {int(np.sum(stopped >= 0))} paths diverged"
    return Outcome(None, {"theta": xs[:, -1, 1:3].T.copy(), "n_steps": n_steps, "n_t": ts.size}, info)


def _theta_text(theta: np.ndarray) -> str:
    mean, std = theta.mean(axis=1), theta.std(axis=1)
    return f"θ(T) = ({mean[0]:.4f} ± {std[0]:.4f}, {mean[1]:.4f} ± {std[1]:.4f})"


def _z_score(a: np.ndarray, b: np.ndarray) -> float:
    """The largest |Δ mean| of θ over its standard error: two independent ensembles of the same SDE."""
    se = np.sqrt(a.var(axis=1, ddof=1) / a.shape[1] + b.var(axis=1, ddof=1) / b.shape[1])
    return float(np.max(np.abs(a.mean(axis=1) - b.mean(axis=1)) / se))


def _ensemble(cfg: Config, rows: list, summary: list) -> None:
    n_paths = 100 if cfg.quick else 1000
    span = (0.0, 10.0) if cfg.quick else (0.0, 30.0)
    bench = f"S1 ensemble, EM dt=1e-3, {n_paths} paths, {span[1]:g} s (c)"
    log(f"  (c) {bench}")
    d = mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=0.2)
    contenders = [Contender("blockflow numpy backend", lambda: _ensemble_bf(d, span, n_paths, False),
                            cfg.slow_repeats),
                  Contender("numba anchor (hand-written EM, prange over paths)",
                            lambda: _ensemble_anchor(span, n_paths), cfg.repeats)]
    why = _probe(lambda: _ensemble_bf(d, span, 2, True))
    if why is None:
        contenders.append(Contender('blockflow backend="numba"', lambda: _ensemble_bf(d, span, n_paths, True),
                                    cfg.repeats))
    m = interleaved(contenders)
    numpy_run, anchor = m[contenders[0].name], m[contenders[1].name]

    def per_step(r: Measured) -> str:
        steps = r.outcome.value["n_steps"]
        return f"{r.median / (n_paths * steps) * 1e9:.3g} ns per path-step"

    if numpy_run.ok:
        rows.append(row_from(bench, numpy_run, numpy_run, f"{per_step(numpy_run)}; {numpy_run.outcome.info}; "
                             f"{_theta_text(numpy_run.outcome.value['theta'])}", is_baseline=True))
    else:
        rows.append(row_from(bench, numpy_run, None))
    if anchor.ok:
        agree = ""
        if numpy_run.ok:
            agree = (f"; θ(T) means vs the numpy backend's paths: z = "
                     f"{_z_score(anchor.outcome.value['theta'], numpy_run.outcome.value['theta']):.2g}")
        rows.append(row_from(bench, anchor, numpy_run, f"{per_step(anchor)}; {anchor.outcome.info}; "
                             f"{_theta_text(anchor.outcome.value['theta'])}{agree}"))
    else:
        rows.append(row_from(bench, anchor, None))
    if why is not None:
        rows.append(missing_row(bench, 'blockflow backend="numba"', why))
        summary.append(f"S1 ensemble: backend='numba' not measured ({why[:120]})"
                       + (f"; the numba anchor is {numpy_run.median / anchor.median:.3g}x faster than the numpy "
                          f"backend ({per_step(anchor)} against {per_step(numpy_run)})."
                          if numpy_run.ok and anchor.ok else "."))
        return
    bf = m[contenders[2].name]
    if not bf.ok:
        rows.append(row_from(bench, bf, numpy_run))
        return
    notes = [per_step(bf), bf.outcome.info, _theta_text(bf.outcome.value["theta"])]
    same_paths = ""
    if numpy_run.ok:
        a, b = bf.outcome.value["x_end"], numpy_run.outcome.value["x_end"]
        diff = float(np.max(np.abs(a - b) / (np.abs(b) + 1e-300))) if a.shape == b.shape else float("inf")
        same_paths = (f"x(T) of every path equals the numpy backend's to {diff:.1e} relative" if diff <= 1e-9 else
                      f"⚠ **paths differ** from the numpy backend's (max relative |Δx(T)| {diff:.2g})")
        notes.append(same_paths)
    if anchor.ok:
        notes.append(f"{bf.median / anchor.median:.3g}x the anchor")
    rows.append(row_from(bench, bf, numpy_run, "; ".join(notes)))
    if numpy_run.ok and anchor.ok:
        speedup, vs_anchor = numpy_run.median / bf.median, bf.median / anchor.median
        scale = "" if n_paths >= 1000 and span[1] >= 30 else " (the targets are for 1000 paths over 30 s)"
        summary.append(
            f"S1 ensemble ({n_paths} paths, EM): backend='numba' is {speedup:.3g}x faster than the numpy backend "
            f"({'meets' if speedup >= TARGET_ENSEMBLE_SPEEDUP else 'misses'} >= {TARGET_ENSEMBLE_SPEEDUP:g}x) and "
            f"takes {vs_anchor:.3g}x the numba anchor ({'meets' if vs_anchor <= TARGET_ENSEMBLE_ANCHOR else 'misses'}"
            f" <= {TARGET_ENSEMBLE_ANCHOR:g}x){scale}; {per_step(bf)} against {per_step(numpy_run)} (numpy) and "
            f"{per_step(anchor)} (anchor); {same_paths}.")


# -- (d) the Rohrs map ------------------------------------------------------------------


def _map(n: int, t1: float, numba: bool) -> Outcome:
    """``examples/rohrs_map.py``'s ``sweep`` (the same diagram, grid, samples, kept signals and tolerances),
    run locally, on the numpy backend or with ``backend="numba"``."""
    from examples import rohrs_map

    r0s, omegas = rohrs_map.axes(n)
    t_eval = np.linspace(0.0, t1, int(round(t1 / rohrs_map.SAMPLE)) + 1)
    params = blockflow.grid({rohrs_map.R_VALUE: r0s, rohrs_map.N_OMEGA: omegas})
    run = simulate_numba if numba else blockflow.simulate
    res = run(rohrs_map.map_diagram(), (0.0, t1), params=params, t_eval=t_eval,
              keep=[rohrs_map.ERROR, rohrs_map.ADAPTER], **rohrs_map.OPTIONS)
    times = np.asarray(rohrs_map.burst_times(res))
    return Outcome(res.nfev, times, f"burst by t = {t1:g} s at {np.mean(np.isfinite(times)):.0%} of the points")


def _when(t: float) -> str:
    return f"{t:.4g} s" if np.isfinite(t) else "none"


def _rohrs_map(cfg: Config, rows: list, summary: list) -> None:
    n, t1 = (6, 40.0) if cfg.quick else (16, 100.0)
    bench = f"Rohrs map {n}x{n}, {t1:g} s, local (d)"
    log(f"  (d) {bench}")
    repeats = max(1, cfg.slow_repeats // 2)
    contenders = [Contender("numpy backend", lambda: _map(n, t1, False), repeats)]
    why = _probe(lambda: _map(2, t1, True))       # compiles the batch loop on a small grid
    if why is None:
        contenders.append(Contender('backend="numba"', lambda: _map(n, t1, True), repeats))
    m = interleaved(contenders)
    base = m[contenders[0].name]
    rows.append(row_from(bench, base, base, base.outcome.info if base.ok else "", is_baseline=True))
    if why is not None:
        rows.append(missing_row(bench, 'backend="numba"', why))
        summary.append(f"Rohrs map: backend='numba' not measured ({why[:120]}).")
        return
    bf = m[contenders[1].name]
    if not (bf.ok and base.ok):
        rows.append(row_from(bench, bf, base))
        return
    a, b = bf.outcome.value, base.outcome.value
    # A divergence time moves by ~1e-7 relative between two runs that differ only in rounding (bench_scale).
    equal = np.isclose(a, b, rtol=1e-6, atol=1e-9)
    check = "burst times equal the numpy backend's"
    if not equal.all():
        from examples import rohrs_map

        r0s, omegas = rohrs_map.axes(n)
        where = ", ".join(f"(r0, ω_n) = ({r0s[i]:.3g}, {omegas[j]:.3g}): {_when(b[i, j])} vs {_when(a[i, j])}"
                          for i, j in np.argwhere(~equal)[:4])
        # A burst late in the run grows from a seed at the level of rounding: there the stage sums' order
        # (tableau order in compiled code, BLAS dot in scipy) moves it by a fraction of a second (the anchor's
        # Dormand–Prince, summing in tableau order, moves it as the backend does). An early one must agree.
        late = bool(np.all(np.fmin(a, b)[~equal] >= LATE_BURST * t1))
        check = (f"{'' if late else '⚠ '}burst times differ from the numpy backend's at {int((~equal).sum())} of "
                 f"{equal.size} points (numpy vs numba: {where}){'; all late bursts' if late else ''}")
    rows.append(row_from(bench, bf, base, f"{bf.outcome.info}; {check}; nfev: the numpy backend counts batched "
                         "evaluations (all columns at once), the compiled one each column's"))
    summary.append(f"Rohrs map ({n} x {n}, local): backend='numba' is {base.median / bf.median:.3g}x faster than "
                   f"the numpy backend; {check}.")


def run(cfg: Config) -> Section:
    rows: list[Row] = []
    summary: list[str] = []
    log("  compiling the numba anchors")
    compile_s = numba_anchor.compile_all()
    _rohrs(cfg, rows, summary)
    _cold_start(cfg, rows, summary)
    _ensemble(cfg, rows, summary)
    _rohrs_map(cfg, rows, summary)
    summary.append("numba anchors compiled in " + ", ".join(f"{k} {v:.2g} s" for k, v in compile_s.items())
                   + " (first call in this process, outside the timing).")
    return Section("9. Compiled backend (issue 12)", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
