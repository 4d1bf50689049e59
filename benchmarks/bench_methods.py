"""Benchmark 2: blockflow's fastest method on S3 and S4, rtol 1e-6, atol 1e-9.

Every method in ``blockflow.solvers.ode.ODE_METHODS`` at the moment the
harness runs, each through ``blockflow.simulate(..., method=m)``, against the
hand-written rhs under ``solve_ivp`` RK45. Methods differ in how closely
they meet the same tolerances, so each row carries nfev and θ's error against
a far tighter run; the fastest method is picked among those whose answer is
not flagged (target: <= 0.3x the baseline).
"""

from __future__ import annotations

from bench_rohrs import blockflow_run
from reference import SCENARIOS, hand_run, theta_check, tight_theta
from timing import Config, Contender, Section, interleaved, log, row_from

TARGET = 0.3


def ode_methods() -> tuple[str, ...]:
    """blockflow's ODE methods now (the list grows while we measure it)."""
    try:
        from blockflow.solvers.ode import ODE_METHODS
    except ImportError:
        return ("RK45",)
    return tuple(ODE_METHODS)


def run(cfg: Config) -> Section:
    rows, summary = [], []
    methods = ode_methods()
    for sc in SCENARIOS:
        bench = f"{sc.name} methods"
        log(f"  {bench}: {', '.join(methods)}")
        exact = tight_theta(sc)
        base_c = Contender("hand-written rhs + solve_ivp RK45", lambda sc=sc: hand_run(sc), cfg.slow_repeats,
                           warmup=True)
        contenders = [base_c] + [Contender(f"blockflow {m}", lambda sc=sc, m=m: blockflow_run(sc, m),
                                           cfg.slow_repeats) for m in methods]
        measured = interleaved(contenders)
        base = measured[base_c.name]
        rows.append(row_from(bench, base, base, "", is_baseline=True))
        ranked = []
        for c in contenders[1:]:
            m = measured[c.name]
            notes, ok = theta_check(m.outcome.value, base.outcome.value, exact) if m.ok and base.ok else ("", False)
            if m.ok and m.outcome.info:
                notes, ok = f"{m.outcome.info}; {notes}", False
            rows.append(row_from(bench, m, base, notes))
            if m.ok and base.ok:
                ranked.append((m.median / base.median, c.name, ok, m.outcome.nfev))
        ranked.sort()
        good = [r for r in ranked if r[2]]
        if good:
            ratio, name, _, nfev = good[0]
            verdict = "meets" if ratio <= TARGET else "misses"
            summary.append(f"{sc.name}: fastest blockflow method with a correct θ is **{name.removeprefix('blockflow ')}** "
                           f"at {ratio:.3g}x the hand-written RK45 (nfev {nfev:,}); {verdict} the target <= {TARGET}x.")
        if ranked and (not good or ranked[0][1] != good[0][1]):
            ratio, name, _, _ = ranked[0]
            summary.append(f"{sc.name}: {name} is faster still ({ratio:.3g}x) but its θ is flagged.")
    return Section("2. blockflow's methods", __doc__.split("\n\n", 1)[1].strip(), rows, summary)

