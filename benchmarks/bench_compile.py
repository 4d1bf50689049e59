"""Benchmark 5: ``blockflow.compile`` of the chain of N lags, N = 1000 ... 10,000.

Only ``compile(d)`` is timed; each repeat builds a fresh Diagram first,
outside the timing (so nothing cached on a diagram can flatter a repeat).
The sizes are interleaved. Growth: time / (N log N), relative to the
smallest N; <= 1 means no worse than N log N (target: <= 2 s at 10,000).
"""

from __future__ import annotations

import math

from bench_chain import chain_diagram
from timing import Config, Contender, Outcome, Section, interleaved, log, row_from

import blockflow

TARGET_S = 2.0


def _compile(d) -> Outcome:
    system = blockflow.compile(d)
    return Outcome(value=system.n_states)


def run(cfg: Config) -> Section:
    sizes = sorted(cfg.compile_sizes)
    log(f"  compile N = {sizes}")
    contenders = [Contender(f"blockflow.compile, N={n}", _compile, cfg.repeats, setup=lambda n=n: chain_diagram(n))
                  for n in sizes]
    measured = interleaved(contenders)
    base = measured[contenders[0].name]
    rows, summary = [], []
    growth = {}
    for n, c in zip(sizes, contenders, strict=True):
        m = measured[c.name]
        notes = []
        if m.ok:
            notes.append(f"{m.median / n * 1e6:.3g} µs/block")
            if m.outcome.value != n:
                notes.append(f"⚠ **{m.outcome.value} states, expected {n}**")
        if m.ok and base.ok:
            n0 = sizes[0]
            growth[n] = (m.median / (n * math.log(n))) / (base.median / (n0 * math.log(n0)))
            notes.append(f"t/(N log N) relative to N={n0}: {growth[n]:.3g}")
        rows.append(row_from("compile chain", m, base, "; ".join(notes), is_baseline=c is contenders[0]))
    top = measured[contenders[-1].name]
    if top.ok and base.ok and len(sizes) > 1:
        n0, n1 = sizes[0], sizes[-1]
        grew = top.median / base.median
        nlogn = n1 * math.log(n1) / (n0 * math.log(n0))
        shape = ", ".join(f"{growth[n]:.3g}" for n in sizes[1:] if n in growth)
        verdict = "no worse than N log N" if growth.get(n1, 0) <= 1.25 else "growing faster than N log N"
        summary.append(f"compile: {top.median:.3g} s at N={n1} ({'meets' if top.median <= TARGET_S else 'misses'} "
                       f"<= {TARGET_S:g} s); from N={n0} to {n1} the time grows {grew:.3g}x (N log N: "
                       f"{nlogn:.3g}x, N²: {(n1 / n0) ** 2:.3g}x); t/(N log N) relative to N={n0}: {shape} "
                       f"({verdict}).")
    return Section("5. compile", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
