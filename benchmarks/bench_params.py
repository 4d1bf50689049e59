"""Benchmark 7 (issue 9): what must not get slower when parameters are runtime data.

(a) ``simulate(system, (0, 1), params={"<adapter>.gamma": g})`` in a Python
loop over 200 values of g (1 ... 2), on the compiled MRAC loop
(``mrac_diagram(NOMINAL_PLANT)``: r = sin 3t, no noise, RK45 at the default
tolerances), against the same loop without ``params=`` (target <= 1.1x).
(b) ``simulate(diagram, ...)`` called 20 times on the same, unchanged diagram
object, against ``simulate(system, ...)`` 20 times with ``system =
compile(diagram)`` compiled once, outside the timing (target <= 1.1x): the
chain of 1000 lags and the MRAC loop, both on [0, 1]. (c) One parameter
change on the chain of 2000 lags, [0, 10]: ``simulate(system, params={"lag1000.tau":
v})``, v cycling through 0.8, 0.9, 1.1, 1.25 (a different value each call),
20 calls per timed run, against ``simulate(system)`` 20 times (target <= 1.2x); both start with lag 1000's
state at 1 (``x0=``), so that the change shows in the result. Every
contender gets one untimed warm-up call first (a cache filled by the first
call is the steady state "repeated" means here). Checked: every run
succeeds; (a) the final states move with g, and at three g equal
``simulate(system.with_params(...))`` exactly and match a diagram built with
that γ and compiled afresh; (b) both ways give the same final state; (c) the
changed run differs from the unchanged one and matches a freshly compiled
chain with that tau (``np.allclose``, rtol 1e-8). *nfev* is summed over a loop.
"""

from __future__ import annotations

import functools
import itertools
import sys

import numpy as np
from bench_chain import chain_diagram
from timing import REPO, Config, Contender, Outcome, Section, fmt_time, interleaved, log, row_from

import blockflow
from blocks import Sensor

TARGET_LOOP = 1.1          # (a)
TARGET_DIAGRAM = 1.1       # (b)
TARGET_ONE_PARAM = 1.2     # (c)
N_GAMMAS = 200
GAMMAS = np.linspace(1.0, 2.0, N_GAMMAS)   # around the example's γ = 1.5
T_MRAC = 1.0
N_CALLS = 20               # (b): calls per timed loop
N_DIAGRAM_CHAIN, T_DIAGRAM_CHAIN = 1000, 1.0
N_PARAM_CHAIN, T_PARAM_CHAIN = 2000, 10.0
TAUS = (0.8, 0.9, 1.1, 1.25)
CHECK_RTOL, CHECK_ATOL = 1e-8, 1e-11


@functools.cache
def _mrac():
    """examples/mrac.py, imported as a module (the repository root on sys.path)."""
    root = str(REPO)
    if root not in sys.path:
        sys.path.insert(0, root)
    from examples import mrac

    return mrac


def _ok(res):
    if res.status != "success":
        raise RuntimeError(f"simulate: status {res.status}: {res.message}")
    return res


def _final(res) -> np.ndarray:
    return np.asarray(res.x)[:, -1].copy()


def _verdict(ratio: float, target: float) -> str:
    return f"{'meets' if ratio <= target else '**misses**'} the target (<= {target:g}x)"


def _close(a, b) -> tuple[bool, float]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return False, float("inf")
    return bool(np.allclose(a, b, rtol=CHECK_RTOL, atol=CHECK_ATOL)), float(np.max(np.abs(a - b)))


def _by_label(system, fresh, x: np.ndarray) -> np.ndarray:
    """``x`` (in ``fresh``'s state order) in ``system``'s order."""
    index = {label: i for i, label in enumerate(fresh.state_labels)}
    return x[[index[label] for label in system.state_labels]]


# -- (a) a loop over γ -----------------------------------------------------------


def _loop_plain(system) -> Outcome:
    finals, nfev = [], 0
    for _ in GAMMAS:
        res = _ok(blockflow.simulate(system, (0.0, T_MRAC)))
        nfev += res.nfev
        finals.append(_final(res))
    return Outcome(nfev, np.array(finals))


def _loop_params(system, key: str) -> Outcome:
    finals, nfev = [], 0
    for g in GAMMAS:
        res = _ok(blockflow.simulate(system, (0.0, T_MRAC), params={key: float(g)}))
        nfev += res.nfev
        finals.append(_final(res))
    return Outcome(nfev, np.array(finals))


def _check_gamma_loop(mrac, system, key: str, plain: np.ndarray, swept: np.ndarray) -> tuple[str, bool]:
    notes, ok = [], True
    if not np.all(plain == plain[0]):
        notes.append("⚠ **the runs without params= differ from each other**")
        ok = False
    spread = float(np.max(np.ptp(swept, axis=0)))
    if spread <= 1e-6:
        notes.append("⚠ **params= had no effect** on the final state")
        ok = False
    else:
        notes.append(f"final state moves with γ (spread {spread:.3g})")
    worst_fresh = 0.0
    for k in (0, N_GAMMAS // 2, N_GAMMAS - 1):
        g = float(GAMMAS[k])
        ref = _final(_ok(blockflow.simulate(system.with_params({key: g}), (0.0, T_MRAC))))
        if not np.array_equal(swept[k], ref):
            notes.append(f"⚠ **γ={g:.4g}: differs from simulate(system.with_params(...))** "
                         f"by {np.max(np.abs(swept[k] - ref)):.3g}")
            ok = False
        fresh = blockflow.compile(mrac.mrac_diagram(mrac.NOMINAL_PLANT, gamma=g))
        x = _by_label(system, fresh, _final(_ok(blockflow.simulate(fresh, (0.0, T_MRAC)))))
        close, diff = _close(swept[k], x)
        worst_fresh = max(worst_fresh, diff)
        if not close:
            notes.append(f"⚠ **γ={g:.4g}: differs from a diagram built with that γ** by {diff:.3g}")
            ok = False
    if ok:
        notes.append(f"at 3 γ: = with_params run exactly, max|Δ| vs a fresh compile with that γ {worst_fresh:.2g}")
    return "; ".join(notes), ok


def _gamma_section(cfg: Config, rows: list, summary: list) -> float | None:
    mrac = _mrac()
    log(f"  (a) {N_GAMMAS} values of γ; example from {mrac.__file__}")
    system = blockflow.compile(mrac.mrac_diagram(mrac.NOMINAL_PLANT))
    keys = [k for k in system.params if k.endswith(".gamma")]
    if len(keys) != 1:
        raise RuntimeError(f"expected one '*.gamma' parameter, got {keys} of {list(system.params)}")
    key = keys[0]
    bench = f"(a) {N_GAMMAS} γ in a loop, MRAC [0, {T_MRAC:g}]"
    contenders = [Contender(f"simulate(system) x{N_GAMMAS}", lambda: _loop_plain(system), cfg.repeats, warmup=True),
                  Contender(f"simulate(system, params={{'{key}': g}}) x{N_GAMMAS}",
                            lambda: _loop_params(system, key), cfg.repeats, warmup=True)]
    measured = interleaved(contenders)
    base, m = (measured[c.name] for c in contenders)
    def per_run(x):
        return f"{fmt_time(x.median / N_GAMMAS)} per run"

    rows.append(row_from(bench, base, base, per_run(base) if base.ok else "", is_baseline=True))
    if not (m.ok and base.ok):
        rows.append(row_from(bench, m, base))
        return None
    ratio = m.median / base.median
    check, ok = _check_gamma_loop(mrac, system, key, base.outcome.value, m.outcome.value)
    rows.append(row_from(bench, m, base, f"{_verdict(ratio, TARGET_LOOP)}; {per_run(m)}; {check}"))
    if not ok:
        summary.append(f"params (a): **wrong results**: {check}")
    return ratio


# -- (b) simulate(diagram) against simulate(compile(diagram)) ---------------------


def _calls(model, t1: float) -> Outcome:
    nfev = 0
    for _ in range(N_CALLS):
        res = _ok(blockflow.simulate(model, (0.0, t1)))
        nfev += res.nfev
    return Outcome(nfev, _final(res))


def _diagram_group(cfg: Config, label: str, diagram, t1: float, rows: list, summary: list) -> float | None:
    bench = f"(b) {label} [0, {t1:g}], {N_CALLS} calls"
    log(f"  {bench}")
    system = blockflow.compile(diagram)
    contenders = [Contender(f"simulate(system) x{N_CALLS}", lambda: _calls(system, t1), cfg.repeats, warmup=True),
                  Contender(f"simulate(diagram) x{N_CALLS}, same diagram", lambda: _calls(diagram, t1), cfg.repeats,
                            warmup=True)]
    measured = interleaved(contenders)
    base, m = (measured[c.name] for c in contenders)
    rows.append(row_from(bench, base, base, f"{fmt_time(base.median / N_CALLS)} per call; compiled once, untimed"
                         if base.ok else "", is_baseline=True))
    if not (m.ok and base.ok):
        rows.append(row_from(bench, m, base))
        return None
    ratio = m.median / base.median
    same = np.array_equal(m.outcome.value, base.outcome.value)
    check = "same final state as simulate(system)" if same else (
        f"⚠ **final state differs from simulate(system)** by "
        f"{np.max(np.abs(m.outcome.value - base.outcome.value)):.3g}")
    if not same:
        summary.append(f"params (b) {label}: **simulate(diagram) and simulate(system) disagree**")
    rows.append(row_from(bench, m, base, f"{_verdict(ratio, TARGET_DIAGRAM)}; "
                         f"{fmt_time(m.median / N_CALLS)} per call; {check}"))
    return ratio


# -- (c) one parameter of a big system ------------------------------------------


def _one_param_section(cfg: Config, rows: list, summary: list) -> float | None:
    n, mid = N_PARAM_CHAIN, N_PARAM_CHAIN // 2
    bench = f"(c) one parameter, chain N={n} [0, {T_PARAM_CHAIN:g}]"
    log(f"  {bench}")
    system = blockflow.compile(chain_diagram(n))
    keys = [k for k in system.params if k.startswith(f"lag{mid}.")]
    if len(keys) != 1:
        raise RuntimeError(f"expected one parameter of lag{mid}, got {keys}")
    key = keys[0]
    x0 = np.zeros(system.n_states)
    x0[system.state_labels.index(f"lag{mid}.x[0]")] = 1.0
    taus = itertools.cycle(TAUS)

    # Each timed run is N_CALLS calls (one call of ~7 ms is too short to time on a shared machine).
    def plain() -> Outcome:
        nfev = 0
        for _ in range(N_CALLS):
            res = _ok(blockflow.simulate(system, (0.0, T_PARAM_CHAIN), x0=x0))
            nfev += res.nfev
        return Outcome(nfev, _final(res))

    def changed() -> Outcome:
        nfev = 0
        for _ in range(N_CALLS):
            v = next(taus)
            res = _ok(blockflow.simulate(system, (0.0, T_PARAM_CHAIN), x0=x0, params={key: v}))
            nfev += res.nfev
        return Outcome(nfev, (v, _final(res)))

    contenders = [Contender(f"simulate(system) x{N_CALLS}", plain, cfg.repeats, warmup=True),
                  Contender(f"simulate(system, params={{'{key}': v}}) x{N_CALLS}", changed, cfg.repeats,
                            warmup=True)]
    measured = interleaved(contenders)
    base, m = (measured[c.name] for c in contenders)
    rows.append(row_from(bench, base, base, f"{key} = {float(system.params[key]):g}; x0: lag{mid} at 1"
                         if base.ok else "", is_baseline=True))
    if not (m.ok and base.ok):
        rows.append(row_from(bench, m, base))
        return None
    ratio = m.median / base.median
    v, x = m.outcome.value
    notes, ok = [f"{_verdict(ratio, TARGET_ONE_PARAM)}", f"v cycles {', '.join(f'{t:g}' for t in TAUS)}"], True
    moved = float(np.max(np.abs(x - base.outcome.value)))
    if moved <= 1e-6:
        notes.append(f"⚠ **{key}={v:g} gives the unchanged result** (max|Δ| {moved:.3g})")
        ok = False
    d = chain_diagram(n)
    d.replace(f"lag{mid}", Sensor(v))
    fresh = blockflow.compile(d)
    x_fresh = _by_label(system, fresh, _final(_ok(blockflow.simulate(fresh, (0.0, T_PARAM_CHAIN), x0=x0[
        [system.state_labels.index(label) for label in fresh.state_labels]]))))
    close, diff = _close(x, x_fresh)
    if close and ok:
        notes.append(f"{key}={v:g}: differs from unchanged by {moved:.3g}, max|Δ| vs fresh compile {diff:.2g}")
    elif not close:
        notes.append(f"⚠ **{key}={v:g} differs from a fresh compile with that value** by {diff:.3g}")
        ok = False
    if m.outcome.nfev != base.outcome.nfev:        # summed over the calls (the values cycle)
        notes.append(f"nfev {m.outcome.nfev} vs {base.outcome.nfev}: time per rhs call ratio "
                     f"{(m.median / m.outcome.nfev) / (base.median / base.outcome.nfev):.3g}x")
    if not ok:
        summary.append(f"params (c): **wrong results**: {'; '.join(notes)}")
    rows.append(row_from(bench, m, base, "; ".join(notes)))
    return ratio


def run(cfg: Config) -> Section:
    log(f"  blockflow from {blockflow.__file__}")
    rows, summary = [], []
    a = _gamma_section(cfg, rows, summary)
    mrac = _mrac()
    b_chain = _diagram_group(cfg, f"chain N={N_DIAGRAM_CHAIN}", chain_diagram(N_DIAGRAM_CHAIN), T_DIAGRAM_CHAIN,
                             rows, summary)
    b_mrac = _diagram_group(cfg, "MRAC", mrac.mrac_diagram(mrac.NOMINAL_PLANT), T_MRAC, rows, summary)
    c = _one_param_section(cfg, rows, summary)

    def text(r, target):
        return "failed" if r is None else f"{r:.3g}x ({'meets' if r <= target else 'misses'} <= {target:g}x)"

    summary.insert(0, f"params: (a) {N_GAMMAS}-γ loop with params= / without: {text(a, TARGET_LOOP)}; "
                      f"(b) simulate(diagram) / simulate(system): chain N={N_DIAGRAM_CHAIN} "
                      f"{text(b_chain, TARGET_DIAGRAM)}, MRAC {text(b_mrac, TARGET_DIAGRAM)}; "
                      f"(c) one parameter change, chain N={N_PARAM_CHAIN}: {text(c, TARGET_ONE_PARAM)}.")
    return Section("7. Parameters and compiled diagrams (issue 9)", __doc__.split("\n\n", 1)[1].strip(), rows,
                   summary)
