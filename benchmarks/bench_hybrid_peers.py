"""Benchmark 13 (issue 21): hybrid peers at matched accuracy.

The peers' own hybrid examples (``hybrid_models.py``,
``hybrid_models_stickslip.py`` and ``hybrid_models_bdsim.py`` have the
models, their sources and their references): pathsim's thermostat, DC
motor with an anti-windup PID, ABS braking (its full 5 s) and stick-slip,
smooth and with events (the last three not with ``--quick``), bdsim's
bouncing ball and ZOH loop, each rebuilt in blockflow from library blocks
(the stick-slip with events with one small custom block, the library having
no stick-slip friction). Every run's error is measured against an exact or
a tight reference and reported beside its time; each library runs at its
example's settings and at tighter ones, blockflow's default path at its
default tolerances and at tighter ones. The summary compares, for each peer
row, the fastest blockflow row that is at least as accurate, or whose error
is below 1e-10 (rounding), and ends with the issue's rule (matched
accuracy: blockflow faster on every one) applied to all of them. A run of
more than 10 s (a blockflow one, or pathsim's ABS) is timed once. A
blockflow run whose extrapolation from a tenth of the span exceeds the cap
is reported "> cap".

The smooth stick-slip is pathsim's ``example_stickslip.py`` (tanh friction,
stiff: blockflow with Radau and BDF); the one with events is
``examples_event/example_stickslip_event.py`` (stick and slip modes).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import hybrid_models as hm
import hybrid_models_bdsim as hb
import hybrid_models_stickslip as hs
from peers import missing
from timing import Config, Contender, Outcome, Row, Section, fmt_time, interleaved, log, row_from

import blockflow

#: Errors below this are rounding (both runs exact to the reference's digits): they count as matched.
ROUNDING = 1e-10


@dataclass
class Case:
    title: str
    peer: str                                   # "pathsim" or "bdsim"
    build: Callable                             # the blockflow diagram
    span: tuple[float, float]
    error: Callable                             # blockflow result -> (error, info)
    blockflow: dict[str, dict]                  # label -> simulate options
    peers: dict[str, Callable[[], tuple[float, str]]]    # label -> run (error, info)
    peer_repeats: int | None = None             # None: the config's; 1 for a peer run of tens of seconds


def _cases(cfg: Config) -> list[Case]:
    default, tight = {}, {"rtol": 1e-10, "atol": 1e-12}
    cases = [
        Case("thermostat (pathsim), 30 s", "pathsim", hm.thermostat_blockflow, (0.0, hm.TH_END),
             hm.thermostat_error_blockflow,
             {"default tolerances": default, "rtol 1e-10, atol 1e-12": tight},
             {"example: RKBS32, dt 0.1, dt_max 0.05": lambda: hm.thermostat_pathsim(
                 {"solver": "RKBS32", "sim": {"dt": 0.1, "dt_max": 0.05}}),
              "RKDP54, lte rel 1e-8 abs 1e-10, event tol 1e-10": lambda: hm.thermostat_pathsim(
                 {"solver": "RKDP54", "sim": {"tolerance_lte_rel": 1e-8, "tolerance_lte_abs": 1e-10},
                  "event_tolerance": 1e-10})}),
        Case("bouncing ball (bdsim), 10 s", "bdsim", hb.ball_blockflow, (0.0, hb.BALL_END), hb.ball_error_blockflow,
             {"default tolerances": default, "rtol 1e-10, atol 1e-12": tight},
             {"example: RK45, bdsim's defaults": lambda: hb.ball_bdsim({}),
              "RK45, rtol 1e-10, atol 1e-12": lambda: hb.ball_bdsim({"args": dict(tight)})}),
        Case("ZOH loop (bdsim), 5 s", "bdsim", hb.zoh_blockflow, (0.0, hb.ZOH_END), hb.zoh_error_blockflow,
             {"default tolerances": default, "rtol 1e-10, atol 1e-12": tight},
             {"example: RK45, bdsim's defaults": lambda: hb.zoh_bdsim({}),
              "RK45, rtol 1e-10, atol 1e-12": lambda: hb.zoh_bdsim({"args": dict(tight)})}),
    ]
    reference = hm.motor_reference()
    cases.append(Case(
        "DC motor, anti-windup PID (pathsim), 30 s", "pathsim", hm.motor_blockflow, (0.0, hm.M_END),
        lambda res: hm.motor_error_blockflow(res, reference),
        {"rtol 1e-4, atol 1e-6": {"rtol": 1e-4, "atol": 1e-6}, "default tolerances": default},
        {"example: RKCK54, pathsim's defaults": lambda: hm.motor_pathsim({"solver": "RKCK54"}, reference)}))
    if not cfg.quick:
        speed = hm.abs_reference()
        cases.append(Case(
            "ABS braking (pathsim), 5 s", "pathsim", hm.abs_blockflow, (0.0, hm.ABS_END),
            lambda res: hm.abs_error_blockflow(res, speed),
            {"default tolerances": {"t_eval": hm.ABS_GRID},
             "rtol 1e-8, atol 1e-8": {"t_eval": hm.ABS_GRID, "rtol": 1e-8, "atol": 1e-8}},
            {"example: RKCK54, dt 0.001, event tolerance 1e-4": lambda: hm.abs_pathsim(
                {"solver": "RKCK54", "sim": {"dt": 0.001}}, speed)}, peer_repeats=1))
        position = hm.stickslip_reference()
        cases.append(Case(
            "stick-slip, smooth tanh friction (pathsim), 100 s", "pathsim", hm.stickslip_blockflow,
            (0.0, hm.SS_END), lambda res: hm.stickslip_error_blockflow(res, position),
            {'method="Radau"': {"method": "Radau"}, 'method="BDF"': {"method": "BDF"}},
            {"example: GEAR52A, dt 0.01, lte rel 1e-3 abs 1e-6": lambda: hm.stickslip_pathsim(
                {"solver": "GEAR52A", "sim": {"dt": 0.01, "tolerance_lte_abs": 1e-6, "tolerance_lte_rel": 1e-3,
                                             "tolerance_fpi": 1e-9}}, position)}))
        exact = hs.stickslip_event_reference()
        cases.append(Case(
            "stick-slip with events (pathsim), 100 s", "pathsim", hs.stickslip_event_blockflow, (0.0, hs.SE_END),
            lambda res: hs.stickslip_event_error_blockflow(res, exact),
            {"default tolerances": default, "rtol 1e-10, atol 1e-12": tight},
            {"example: RKBS32, dt 0.01, dt_max 0.1, lte rel 1e-4 abs 1e-6, event tolerance 1e-3":
             lambda: hs.stickslip_event_pathsim(
                 {"solver": "RKBS32", "sim": {"dt": 0.01, "dt_max": 0.1, "tolerance_lte_abs": 1e-6,
                                              "tolerance_lte_rel": 1e-4}}, exact),
             # tighter with the example's RKBS32: with RKDP54 the box sticks again at once after it breaks
             # loose (error 28, see hybrid_models_stickslip.py)
             "RKBS32, lte rel 1e-6 abs 1e-8, event tolerance 1e-5": lambda: hs.stickslip_event_pathsim(
                 {"solver": "RKBS32", "sim": {"dt": 0.01, "dt_max": 0.1, "tolerance_lte_abs": 1e-8,
                                              "tolerance_lte_rel": 1e-6}, "event_tolerance": 1e-5}, exact)}))
    return cases


def _blockflow_run(case: Case, options: dict) -> Outcome:
    res = blockflow.simulate(case.build(), case.span, **options)
    err, info = case.error(res)
    ran = getattr(res, "backend", None)
    return Outcome(res.nfev, err, f"{info}; " + (f"ran: {ran}" if ran else "res.backend: not reported"))


def _peer_run(run: Callable) -> Outcome:
    err, info = run()
    return Outcome(None, err, info)


def _probe(case: Case, options: dict, cap: float) -> tuple[str | None, float]:
    """Run a tenth of the span twice (the first call is the warm-up: it may compile the kernels, minutes on
    a cold cache), the second timed: why the full run is not timed (or None), and the full run's time
    extrapolated from it."""
    t0, t1 = case.span
    options = {k: v for k, v in options.items() if k != "t_eval"}      # the grid is the full span's
    blockflow.simulate(case.build(), (t0, t0 + (t1 - t0) / 10), **options)
    start = time.perf_counter()
    blockflow.simulate(case.build(), (t0, t0 + (t1 - t0) / 10), **options)
    elapsed = time.perf_counter() - start
    if 10 * elapsed > cap:
        return (f"**> {cap:g} s**: extrapolated {fmt_time(10 * elapsed)} from {fmt_time(elapsed)} for a tenth of "
                "the span"), 10 * elapsed
    return None, 10 * elapsed


def _case(case: Case, cfg: Config, cap: float, rows: list, summary: list) -> list[tuple[str, bool | None]]:
    """Time one case into ``rows``; its comparisons into ``summary``; the verdict per peer row (None: not
    compared)."""
    why = missing(case.peer)
    repeats = 1 if cfg.quick else 3
    contenders, skipped = [], {}
    for label, options in case.blockflow.items():
        name = f"blockflow default path, {label}"
        slow, guess = _probe(case, options, cap)
        if slow:
            skipped[name] = slow
            continue
        # a run of more than 10 s is timed once
        contenders.append(Contender(name, lambda o=options: _blockflow_run(case, o), 1 if guess > 10 else repeats))
    if why is None:
        # a peer run timed once gets no warm-up either (the peers compile nothing: it only imports)
        n = case.peer_repeats or repeats
        contenders += [Contender(f"{case.peer}, {label}", lambda r=run: _peer_run(r), n, warmup=n > 1)
                       for label, run in case.peers.items()]
    measured = interleaved(contenders)
    for name, slow in skipped.items():
        rows.append(Row(case.title, name, notes=slow))
    for c in contenders:
        m = measured[c.name]
        notes = f"error {m.outcome.value:.3g}; {m.outcome.info}" if m.ok else ""
        rows.append(row_from(case.title, m, None, notes))
    if why is not None:
        rows.append(Row(case.title, case.peer, notes=why))
        return [(f"{case.title}: {case.peer}", None)]
    return _judge(case, measured, summary)


def _judge(case: Case, measured: dict, summary: list) -> list[tuple[str, bool | None]]:
    """Each peer row against the fastest blockflow row at least as accurate (or below rounding)."""
    ours = [m for name, m in measured.items() if name.startswith("blockflow") and m.ok]
    verdicts = []
    for name, m in measured.items():
        if name.startswith("blockflow"):
            continue
        if not m.ok:
            verdicts.append((f"{case.title}: {name}", None))
            continue
        good = [b for b in ours if b.outcome.value <= max(m.outcome.value, ROUNDING)]
        if not good:
            summary.append(f"{case.title}: no blockflow row reaches {name}'s error {m.outcome.value:.3g}.")
            verdicts.append((f"{case.title}: {name}", False))
            continue
        best = min(good, key=lambda b: b.median)
        ratio = best.median / m.median
        summary.append(f"{case.title}: at {name}'s error {m.outcome.value:.3g} ({fmt_time(m.median)}), blockflow "
                       f"({best.name.split(', ', 1)[1]}, error {best.outcome.value:.3g}) takes {fmt_time(best.median)}"
                       f" = {ratio:.3g}x ({'faster' if ratio < 1 else '**slower**'}).")
        verdicts.append((f"{case.title}: {name}", ratio < 1))
    return verdicts


def _verdict(verdicts: list[tuple[str, bool | None]]) -> str:
    """The issue's rule over every peer row: at matched accuracy, blockflow's default path faster on every one."""
    faster = [v for v in verdicts if v[1]]
    slower = [name for name, v in verdicts if v is False]
    missing_rows = [name for name, v in verdicts if v is None]
    ok = not slower and not missing_rows and bool(verdicts)
    text = (f"**Target (matched accuracy, blockflow's default path faster on every one): "
            f"{'met' if ok else 'not met'}**: faster on {len(faster)} of {len(verdicts)} peer rows")
    if slower:
        text += "; slower or not matched: " + "; ".join(slower)
    if missing_rows:
        text += "; not compared (peer missing or failed): " + "; ".join(missing_rows)
    return text + "."


def run(cfg: Config) -> Section:
    rows, summary, verdicts = [], [], []
    cap = 20.0 if cfg.quick else 60.0
    for case in _cases(cfg):
        log(f"  {case.title}")
        try:
            verdicts += _case(case, cfg, cap, rows, summary)
        except Exception as exc:              # one broken case must not lose the others
            log(f"  {case.title}: {type(exc).__name__}: {exc}")
            rows.append(Row(case.title, "—", notes=f"**failed**: {type(exc).__name__}: {exc}"[:300]))
            verdicts.append((f"{case.title}", None))
    if cfg.quick:
        summary.append("With --quick the ABS and both stick-slip cases are left out: the rule below covers the "
                       "cases run.")
    summary.append(_verdict(verdicts))
    return Section("13. hybrid peers", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
