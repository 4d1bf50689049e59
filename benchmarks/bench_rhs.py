"""Benchmark 3: one rhs call of the MRAC loop (truth plant, 7 states).

``blockflow.compile(rohrs_diagram(TRUTH_PLANT)).rhs(t, x)`` against the
hand-written numpy ``rhs(t, x)`` at one fixed random state (the same state,
mapped through blockflow's state labels), timed with ``timeit`` over many
calls per repeat (target ratio <= 1.25). The two derivatives are compared.
"""

from __future__ import annotations

import numpy as np
from reference import HAND_LABELS, S4, rhs_truth
from timing import Config, Section, log, row_from, timeit_interleaved

import blockflow

TARGET = 1.25


def run(cfg: Config) -> Section:
    bench = "rhs call, S4 loop"
    log(f"  {bench}")
    system = blockflow.compile(S4.diagram())
    rng = np.random.default_rng(20240607)
    x = rng.standard_normal(system.n_states)
    t = 1.234
    notes = ""
    try:        # the hand-written order, found by name in blockflow's layout
        perm = [list(system.state_labels).index(name) for name in HAND_LABELS]
        x_hand = x[perm]
        diff = float(np.max(np.abs(np.asarray(system.rhs(t, x))[perm] - rhs_truth(t, x_hand))))
        notes = f"max|Δ dx/dt| vs hand {diff:.2g}" + ("" if diff < 1e-9 else " ⚠ **differs**")
    except ValueError:
        x_hand = x.copy()
        notes = "⚠ state labels not found: derivatives not compared"
    measured = timeit_interleaved({"hand-written rhs": lambda: rhs_truth(t, x_hand),
                                   "blockflow System.rhs": lambda: system.rhs(t, x)}, cfg.timeit_repeats)
    base, bf = measured["hand-written rhs"], measured["blockflow System.rhs"]
    rows = [row_from(bench, base, base, base.outcome.info, is_baseline=True),
            row_from(bench, bf, base, f"{notes}; {bf.outcome.info}")]
    summary = []
    if base.ok and bf.ok:
        ratio = bf.median / base.median
        summary.append(f"one rhs call: blockflow {bf.median * 1e6:.3g} µs vs hand-written {base.median * 1e6:.3g} µs "
                       f"= {ratio:.3g}x; {'meets' if ratio <= TARGET else 'misses'} the target <= {TARGET}x.")
    return Section("3. One rhs call", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
