"""Benchmark 4: a chain of N first-order lags, u = unit step -> 1/(s+1) -> ... (N lags), 10 s.

RK45, rtol 1e-6, atol 1e-9. Baseline: the hand-written ``x' = A @ x + b``
(A dense for N <= 100, scipy.sparse CSR above) under ``solve_ivp``. blockflow:
``simulate(system, ...)`` on the compiled chain of ``blocks.Sensor(1.0)``
(the compile is benchmark 5, so it is done once, outside the timing; the
baseline's A likewise). Peers (bdsim, pathsim; N = 10 and 100 only) build
their chain inside the timed call. The notes give the cost per block per
rhs call, from ``timeit`` of one rhs call and from the whole run
(run time / (N * nfev)), to show whether it stays flat in N (target: ratio <= 2).
"""

from __future__ import annotations

import numpy as np
import peers
from reference import ATOL, RTOL, chain_hand_run, chain_matrix
from timing import (
    Config,
    Contender,
    Outcome,
    Section,
    fmt_time,
    interleaved,
    log,
    missing_row,
    row_from,
    timeit_interleaved,
)

import blockflow
from blocks import Sensor, Step

TARGET = 2.0
T1 = 10.0


def chain_diagram(n: int) -> blockflow.Diagram:
    d = blockflow.Diagram()
    d.add("u", Step())                 # unit step at t = 0
    prev = "u.y"
    for i in range(n):
        d.add(f"lag{i}", Sensor(1.0))
        d.connect(prev, f"lag{i}.u")
        prev = f"lag{i}.y"
    return d


def _blockflow_run(system, order) -> Outcome:
    res = blockflow.simulate(system, (0.0, T1), method="RK45", rtol=RTOL, atol=ATOL)
    if res.status != "success":
        raise RuntimeError(f"{res.status}: {res.message}")
    return Outcome(res.nfev, np.asarray(res.x)[order, -1])


def _per_block(seconds: float, n: int) -> str:
    return fmt_time(seconds / n)


def run(cfg: Config) -> Section:
    rows, summary, ratios = [], [], []
    for n in cfg.chain_sizes:
        bench = f"chain N={n}"
        log(f"  {bench}")
        system = blockflow.compile(chain_diagram(n))
        index = {label: i for i, label in enumerate(system.state_labels)}
        order = np.array([index[f"lag{i}.x[0]"] for i in range(n)])
        a, b = chain_matrix(n)
        contenders = [Contender("hand-written A @ x + b", lambda a=a, b=b: chain_hand_run(a, b, T1), cfg.repeats,
                                warmup=True),
                      Contender("blockflow.simulate(system)", lambda s=system, o=order: _blockflow_run(s, o),
                                cfg.repeats, warmup=True)]
        absent = []
        if n in cfg.chain_peer_sizes:
            for label, fn in (("bdsim", peers.bdsim_chain), ("pathsim", peers.pathsim_chain)):
                why = peers.missing(label)
                if why:
                    absent.append(missing_row(bench, label, why))
                else:
                    contenders.append(Contender(label, lambda fn=fn, n=n: fn(n, T1), cfg.slow_repeats))
        measured = interleaved(contenders)

        # One rhs call each, at a random state: the per-block cost without the solver.
        x = np.random.default_rng(n).random(n)
        x_bf = np.empty(n)
        x_bf[order] = x
        per_call = timeit_interleaved({"hand": lambda a=a, b=b, x=x: a @ x + b,
                                       "blockflow": lambda s=system, x=x_bf: s.rhs(1.0, x)},
                                      max(3, cfg.timeit_repeats - 2), target_s=0.05)

        base = measured[contenders[0].name]
        for c in contenders:
            m = measured[c.name]
            notes = []
            if m.ok and c is not contenders[0] and base.ok:
                diff = float(np.max(np.abs(m.outcome.value - base.outcome.value)))
                notes.append(f"max|Δx(T)| vs hand {diff:.2g}" + (" ⚠ **differs**" if diff > 1e-5 else ""))
            key = {contenders[0].name: "hand", contenders[1].name: "blockflow"}.get(c.name)
            if key and per_call[key].ok:
                notes.append(f"rhs call {_per_block(per_call[key].median, n)}/block")
            if m.ok and m.outcome.nfev:
                notes.append(f"run {_per_block(m.median / m.outcome.nfev, n)}/block/rhs-call")
            if c.name in ("bdsim", "pathsim"):
                notes.append("builds its chain in the timed call")
            rows.append(row_from(bench, m, base, "; ".join(notes), is_baseline=c is contenders[0]))
        rows.extend(absent)
        bf = measured[contenders[1].name]
        if bf.ok and base.ok:
            ratios.append((n, bf.median / base.median))
    if ratios:
        worst = max(r for _, r in ratios)
        text = ", ".join(f"N={n}: {r:.3g}x" for n, r in ratios)
        summary.append(f"chain: blockflow / hand-written = {text}; {'meets' if worst <= TARGET else 'misses'} "
                       f"the target (<= {TARGET:g}x at every N).")
    return Section("4. Chain of N lags", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
