"""Benchmark 1: S3 and S4 (Rohrs' example) under RK45, rtol 1e-6, atol 1e-9.

Baseline: the loop written by hand as one numpy ``rhs(t, x)`` under
``solve_ivp(method="RK45")``. Contenders: ``blockflow.simulate`` on
``rohrs_diagram(plant)`` and the same loop built block by block in bdsim,
pathsim and python-control (see peers.py for how, and which solver each uses).
Every timed call builds its model and integrates it; θ at the end is checked
against the baseline and against a far tighter run.
"""

from __future__ import annotations

import peers
from reference import ATOL, RTOL, SCENARIOS, blockflow_theta, hand_run, theta_check, tight_theta
from timing import Config, Contender, Outcome, Section, interleaved, log, missing_row, row_from

import blockflow

PEERS = (("bdsim", "bdsim", peers.bdsim_mrac), ("pathsim", "pathsim", peers.pathsim_mrac),
         ("python-control", "control", peers.control_mrac))


def blockflow_run(sc, method: str = "RK45") -> Outcome:
    res = blockflow.simulate(sc.diagram(), (0.0, sc.t1), method=method, rtol=RTOL, atol=ATOL)
    info = "" if res.status == "success" else f"⚠ status {res.status} ({res.message.split(':')[0][:60]})"
    return Outcome(res.nfev, blockflow_theta(res), info)


def run(cfg: Config) -> Section:
    rows, summary = [], []
    for sc in SCENARIOS:
        bench = f"{sc.name} RK45 [0, {sc.t1:g}]"
        log(f"  {bench}")
        exact = tight_theta(sc)
        contenders = [Contender("hand-written rhs + solve_ivp", lambda sc=sc: hand_run(sc), cfg.repeats, warmup=True),
                      Contender("blockflow.simulate", lambda sc=sc: blockflow_run(sc), cfg.repeats, warmup=True)]
        absent = []
        for label, module, fn in PEERS:
            why = peers.missing(module)
            if why:
                absent.append(missing_row(bench, label, why))
            else:
                contenders.append(Contender(label, lambda fn=fn, sc=sc: fn(sc), cfg.slow_repeats))
        measured = interleaved(contenders)
        base = measured[contenders[0].name]
        base_theta = base.outcome.value if base.ok else None
        for c in contenders:
            m = measured[c.name]
            if c is contenders[0]:
                notes = (f"θ(T) = ({base_theta[0]:.4f}, {base_theta[1]:.4f}); error vs tight "
                         f"{abs(base_theta - exact).max():.2g}" if base.ok else "")
                rows.append(row_from(bench, m, base, notes, is_baseline=True))
                continue
            notes, ok = theta_check(m.outcome.value, base_theta, exact) if m.ok else ("", True)
            if m.ok and m.outcome.info:
                notes = f"{m.outcome.info}; {notes}"
            rows.append(row_from(bench, m, base, notes))
            if m.ok and not ok:
                summary.append(f"{sc.name}: **{c.name} gets a different θ** ({notes})")
        rows.extend(absent)
        bf = measured["blockflow.simulate"]
        if bf.ok and base.ok:
            summary.append(f"{sc.name}: blockflow.simulate RK45 takes {bf.median / base.median:.3g}x the "
                           f"hand-written rhs (nfev {bf.outcome.nfev:,} vs {base.outcome.nfev:,}).")
    return Section("1. S3 / S4, RK45", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
