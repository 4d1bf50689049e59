"""Benchmark 11 (issue 21): hybrid runs on the compiled path, against their anchors.

(a) **Digital MRAC** (``examples/digital_mrac.py``): S4 sampled every
h = 0.01 (three ``ZeroOrderHold``: 8,000 hits to t = 80, each a restart),
without and with the actuator limit ``Saturation(-10, 10)``, each to t = 80 at
rtol 1e-7, atol 1e-9, against the continuous S4 run (the same loop without
holds), all with ``backend="numba"`` (target <= 5x), and on the default path.
Each runs in a fresh process after a warm-up; a run whose extrapolation from
t = 8 exceeds the cap is reported "> cap" (``hybrid_runs.py``).

(b) **Thermostat** (``examples/thermostat.py``, 8 h, 20 events) and
**bouncing ball** (``examples/bouncing_ball.py``, to the Zeno stop at
t = 4.0637, 55 impacts), rtol 1e-10, atol 1e-12, against a hand-written numba
loop with scipy RK45's steps and blockflow's event location
(``hybrid_anchor.py``; target <= 5x). The anchor is checked against
blockflow's Python backend in the notes: the same events, nfev and steps,
event times equal to rounding.

(c) **A batch with sample hits**: 256 variants of the digital S4
(``ZeroOrderHold(0.01)`` and ``Saturation(-10, 10)``, γ in [2, 4]) on
[0, 5] ([0, 2] with ``--quick``), batched (one ``simulate`` with ``params=``) against a loop of 256
single runs (target >= 10x), and the largest difference between a batch
column and its separate run (every state on a grid of 101 times: must be 0
or ~1e-12). ``backend="numba"`` refuses a parameter batch with hits today
(``NotCompilable``): reported "refused". The loop stops at the cap and is
extrapolated from the runs done.

(d) **A fast hold**: ``ZeroOrderHold(1e-6)`` between a sine and a lag over
1 s (10^6 hits), default path and ``backend="numba"`` (target <= 5 s); capped,
extrapolated from 1 ms (1,000 hits) when over the cap.
"""

from __future__ import annotations

import time

import numpy as np
from hybrid_runs import capped
from timing import Config, Contender, Measured, Outcome, Row, Section, fmt_time, interleaved, log, row_from

import blockflow

TARGET_MRAC, TARGET_ANCHOR, TARGET_BATCH, TARGET_ZOH = 5.0, 5.0, 10.0, 5.0
GAMMA = "feedback_loop.parameter_estimates.gamma"
BACKENDS = (("default path", None), ('backend="numba"', "numba"))


def _backend_note(info: dict) -> str:
    ran = info.get("backend")
    return f"ran: {ran}" if ran else "res.backend: not reported"


def _capped_row(bench: str, name: str, c, cap: float, baseline: float | None, probe_span: str) -> Row:
    """A row from a capped child run: its median, or "> cap" with the extrapolation, or its error."""
    if c.error:
        text = "refused" if "NotCompilable" in c.error or "cannot run this" in c.error else "**error**"
        return Row(bench, name, notes=f"{text}: {c.error}")
    if c.over_cap:
        p = c.probe
        return Row(bench, name, notes=f"**> {cap:g} s**: extrapolated {fmt_time(p.get('extrapolated'))} from "
                                      f"{fmt_time(p.get('time'))} for {probe_span}; {_backend_note(p)}")
    m = Measured(name, list(c.times), Outcome(c.info.get("nfev")))
    base = None if baseline is None else Measured("base", [baseline])
    steps = c.info.get("n_steps")
    notes = (f"{c.info.get('status')} at t = {c.info.get('t_stop', float('nan')):.4g}; "
             f"{f'{steps:,}' if isinstance(steps, int) else '?'} steps; {_backend_note(c.info)}")
    return row_from(bench, m, base, notes, is_baseline=baseline is None)


# -- (a) digital MRAC ----------------------------------------------------------------------------


def _mrac(cfg: Config, rows: list, summary: list) -> None:
    bench = "digital MRAC, S4 to t = 80 (a)"
    cap = 20.0 if cfg.quick else 60.0
    repeats = 1 if cfg.quick else 3
    variants = (("continuous S4", None, None), ("h = 0.01", 0.01, None), ("h = 0.01, |u| <= 10", 0.01, 10.0))
    base_time = None
    ratios = {}
    for label, backend in (('backend="numba"', "numba"), ("default path", None)):
        for name, h, limit in variants:
            log(f"  (a) {name}, {label}")
            args = {"h": h, "limit": limit, "backend": backend, "t1": 80.0, "probe": 8.0, "warmup": 0.5,
                    "repeats": repeats}
            c = capped("mrac", args, cap)
            baseline = base_time if (h is not None or backend != "numba") else None
            row = _capped_row(bench, f"{name}, {label}", c, cap, baseline, "t in [0, 8]")
            if baseline is None and row.median is not None:
                base_time = row.median
                row.baseline = True
            rows.append(row)
            if h is not None and backend == "numba":
                ratios[name] = row.ratio if row.ratio is not None else (
                    f"> {cap / base_time:.3g}" if c.over_cap and base_time else "—")
    text = ", ".join(f"{k}: {v:.3g}x" if isinstance(v, float) else f"{k}: {v}x" for k, v in ratios.items())
    ok = all(isinstance(v, float) and v <= TARGET_MRAC for v in ratios.values())
    summary.append(f"digital MRAC to t = 80 against the continuous S4, both backend='numba': {text} "
                   f"({'meets' if ok else 'misses'} <= {TARGET_MRAC:g}x).")


# -- (b) thermostat and bouncing ball against the anchor -----------------------------------------------


def _anchor_check(name: str, out, res) -> tuple[str, bool]:
    """The anchor against blockflow's Python backend: events, nfev, steps, event times."""
    _, _, ev_t, _, nfev, n_steps, _, _ = out
    bf = np.array([e.t for e in res.events])
    same = bf.size == ev_t.size and nfev == res.nfev and n_steps == getattr(res, "n_steps", n_steps)
    err = float(np.max(np.abs(bf - ev_t))) if bf.size == ev_t.size and bf.size else float("nan")
    text = (f"anchor vs Python backend: {ev_t.size} / {bf.size} events, nfev {nfev:,} / {res.nfev:,}, "
            f"steps {n_steps:,} / {getattr(res, 'n_steps', '?')}, max |Δt event| {err:.2g}")
    return text, same and err <= 1e-12


def _events_run(diagram, t1: float, backend: str | None) -> Outcome:
    """One warm run: the same diagram each time (compiled once, as the S3/S4 warm rows of ``compiled``),
    so the row compares the run itself with the anchor, not the compile of a new diagram."""
    options = {"rtol": 1e-10, "atol": 1e-12}
    if backend:
        options["backend"] = backend
    res = blockflow.simulate(diagram, (0.0, t1), **options)
    return Outcome(res.nfev, len(res.events), f"{res.status}, {len(res.events)} events; "
                   f"{_backend_note({'backend': getattr(res, 'backend', None)})}")


def _events(cfg: Config, rows: list, summary: list) -> None:
    import hybrid_anchor

    from examples import bouncing_ball, thermostat

    hybrid_anchor.compile_all()
    for title, model, t1, run_anchor in (
            ("thermostat, 8 h (b)", thermostat.thermostat_diagram, 8.0, hybrid_anchor.run_thermostat),
            ("bouncing ball, to the Zeno stop (b)", bouncing_ball.ball_diagram, 6.0, hybrid_anchor.run_ball)):
        log(f"  (b) {title}")
        check, ok = _anchor_check(title, run_anchor(t1), blockflow.simulate(model(), (0.0, t1), rtol=1e-10,
                                                                            atol=1e-12, backend="python"))

        def anchor(run_anchor=run_anchor, t1=t1) -> Outcome:
            out = run_anchor(t1)
            return Outcome(int(out[4]), int(out[2].size), f"{out[2].size} events, status {out[6]}")

        contenders = [Contender("hand-written numba loop (hybrid_anchor)", anchor, cfg.repeats * 3, warmup=True)]
        diagram = model()
        contenders += [Contender(f"blockflow, {label}", lambda b=b, d=diagram, t1=t1: _events_run(d, t1, b),
                                 cfg.repeats, warmup=True) for label, b in BACKENDS]
        measured = interleaved(contenders)
        base = measured[contenders[0].name]
        rows.append(row_from(title, base, base, f"{base.outcome.info if base.ok else ''}; {check}"
                             + ("" if ok else " ⚠ **the anchor differs**"), is_baseline=True))
        for c in contenders[1:]:
            m = measured[c.name]
            rows.append(row_from(title, m, base, m.outcome.info if m.ok else ""))
        numba = measured[contenders[2].name]
        if numba.ok and base.ok:
            r = numba.median / base.median
            summary.append(f"{title.rsplit(' (', 1)[0]}: backend='numba' {r:.3g}x the hand-written numba loop "
                           f"({'meets' if r <= TARGET_ANCHOR else 'misses'} <= {TARGET_ANCHOR:g}x); "
                           f"anchor {'checked' if ok else '**differs**'} ({check}).")


# -- (c) a batch with sample hits ----------------------------------------------------------------------


def _batch_run(system, gammas, t1: float, backend: str | None):
    options = {"rtol": 1e-7, "atol": 1e-9, "t_eval": np.linspace(0.0, t1, 101)}
    if backend:
        options["backend"] = backend
    return blockflow.simulate(system, (0.0, t1), params={GAMMA: gammas}, **options)


def _threads() -> int:
    import numba

    return numba.get_num_threads()


def _states(res) -> np.ndarray:
    """Every state on the recording grid: (n_states, n_times, *batch)."""
    return np.asarray(res.x)


def _batch(cfg: Config, rows: list, summary: list) -> None:
    from examples.digital_mrac import digital_rohrs_diagram

    bench = "256 digital S4 variants, batch vs loop (c)"
    n, t1 = 256, (2.0 if cfg.quick else 5.0)
    cap = 20.0 if cfg.quick else 40.0
    gammas = np.linspace(2.0, 4.0, n)
    system = blockflow.compile(digital_rohrs_diagram(0.01, 10.0))
    for label, backend in BACKENDS:
        log(f"  (c) batch of {n}, {label}")
        try:
            _batch_run(system, gammas[:2], 0.05, backend)           # warm-up
            start, cpu = time.perf_counter(), time.process_time()
            batch = _batch_run(system, gammas, t1, backend)
            t_batch = time.perf_counter() - start
            cpu_batch = time.process_time() - cpu                   # every thread's CPU time
        except blockflow.errors.BlockflowError as exc:
            if type(exc).__name__ == "NotCompilable":
                rows.append(Row(bench, f"batched, {label}", notes=f"refused: {exc}"[:300]))
            else:
                rows.append(Row(bench, f"batched, {label}", notes=f"**error**: {type(exc).__name__}: {exc}"[:300]))
            batch, t_batch = None, None
        # the loop of single runs, stopped at the cap
        _batch_run(system, gammas[0], 0.05, backend)
        singles, start, cpu = [], time.perf_counter(), time.process_time()
        while len(singles) < n and time.perf_counter() - start < cap:
            singles.append(_batch_run(system, gammas[len(singles)], t1, backend))
        t_loop = time.perf_counter() - start
        cpu_loop = time.process_time() - cpu
        done = len(singles)
        t_loop_all = t_loop * n / done
        loop_note = (f"{done} runs in {fmt_time(t_loop)}" + ("" if done == n else
                     f", **> {cap:g} s**: extrapolated to {n} runs"))
        rows.append(Row(bench, f"loop of {n} single runs, {label}", t_loop_all, repeats=1, baseline=True,
                        notes=loop_note))
        if batch is not None:
            diff = max(float(np.nanmax(np.abs(_states(batch)[..., j] - _states(s)))) for j, s in enumerate(singles))
            speed = t_loop_all / t_batch
            rows.append(Row(bench, f"batched, {label}", t_batch, repeats=1, ratio=t_batch / t_loop_all,
                            notes=f"{batch.status}; {speed:.3g}x faster than the loop; max |batch - separate| over "
                                  f"{done} columns, every state, 101 times: {diff:.3g}; "
                                  f"{_backend_note({'backend': getattr(batch, 'backend', None)})}; CPU time (all "
                                  f"threads): {1e3 * cpu_batch / n:.3g} ms a column on {_threads()} threads against "
                                  f"{1e3 * cpu_loop / done:.3g} ms a single run"))
            summary.append(f"256-variant batch with hits ({label}): {speed:.3g}x faster than the loop "
                           f"({'meets' if speed >= TARGET_BATCH else 'misses'} >= {TARGET_BATCH:g}x); max difference "
                           f"to separate runs {diff:.3g} ({'meets' if diff <= 1e-11 else 'misses'} 0 or ~1e-12).")
        else:
            summary.append(f"256-variant batch with hits ({label}): refused today.")


# -- (d) ZeroOrderHold(1e-6) over 1 s ----------------------------------------------------------------


def _zoh(cfg: Config, rows: list, summary: list) -> None:
    bench = "ZeroOrderHold(1e-6) over 1 s, 10^6 hits (d)"
    cap = 20.0 if cfg.quick else 60.0
    for label, backend in BACKENDS:
        log(f"  (d) {label}")
        args = {"period": 1e-6, "backend": backend, "t1": 1.0, "probe": 1e-3, "warmup": 1e-4, "repeats": 1}
        c = capped("zoh", args, cap)
        row = _capped_row(bench, label, c, cap, None, "t in [0, 1e-3] (1,000 hits)")
        row.baseline = False
        rows.append(row)
        if row.median is not None:
            verdict = f"{fmt_time(row.median)} ({'meets' if row.median <= TARGET_ZOH else 'misses'} <= 5 s)"
        elif c.over_cap:
            verdict = f"> {cap:g} s (extrapolated {fmt_time(c.probe.get('extrapolated'))}; misses <= 5 s)"
        else:
            verdict = f"not measured ({c.error})"
        summary.append(f"ZeroOrderHold(1e-6) over 1 s, {label}: {verdict}.")


def run(cfg: Config) -> Section:
    rows, summary = [], []
    for part in (_events, _mrac, _batch, _zoh):
        try:
            part(cfg, rows, summary)
        except Exception as exc:              # one broken part must not lose the others
            log(f"  {part.__name__}: {type(exc).__name__}: {exc}")
            rows.append(Row(f"hybrid {part.__name__}", "—", notes=f"**failed**: {type(exc).__name__}: {exc}"[:300]))
    return Section("11. hybrid", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
