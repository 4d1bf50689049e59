"""Benchmark 6 (issue 3): ensembles of S1, the SDE with sensor noise σ = 0.2, t in [0, 30].

``simulate(mrac_diagram(NOMINAL_PLANT, sigma=0.2), (0, 30), n_paths=N, seed=1)``
with blockflow's default SDE method, and again with ``method="EM", dt=1e-3``,
for N = 1, 100, 1000 paths (all integrated at once on the batch axis). The
ratio is to one path of the same method (target: 1000 paths <= 10x one
path); the notes give the time per path and θ(30) over the paths.
"""

from __future__ import annotations

import numpy as np
from reference import THETA, mrac
from timing import Config, Contender, Outcome, Section, fmt_time, interleaved, log, row_from

import blockflow

TARGET = 10.0
METHODS = (("default SDE method", {}), ("EM, dt=1e-3", {"method": "EM", "dt": 1e-3}))


def _run(d, n_paths: int, options: dict) -> Outcome:
    res = blockflow.simulate(d, (0.0, 30.0), n_paths=n_paths, seed=1, **options)
    theta = np.asarray(res.state(THETA))[:, -1]
    theta = theta.reshape(2, -1)
    alive = np.all(np.isfinite(theta), axis=0)
    mean, std = theta[:, alive].mean(axis=1), theta[:, alive].std(axis=1)
    steps, dt = getattr(res, "n_steps", None), getattr(res, "dt", None)
    info = f"{res.method}, {f'{steps:,}' if steps else '?'} steps" + (f" (dt {dt:.3g})" if dt else " (adaptive)")
    if res.status != "success":
        info += f"; ⚠ status {res.status}"
    if not alive.all():
        info += f"; ⚠ {int((~alive).sum())} paths not finite"
    theta_text = (f"θ(30) = ({mean[0]:.3f}, {mean[1]:.3f})" if n_paths == 1 else
                  f"θ(30) = ({mean[0]:.3f} ± {std[0]:.3f}, {mean[1]:.3f} ± {std[1]:.3f})")
    return Outcome(res.nfev, theta_text, info)


def run(cfg: Config) -> Section:
    d = mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=0.2)
    paths = sorted(cfg.ensemble_paths)
    log(f"  ensemble S1, paths {paths}")
    contenders = [Contender(f"{label}, {n} path{'s' if n > 1 else ''}",
                            lambda n=n, o=options: _run(d, n, o), cfg.slow_repeats)
                  for label, options in METHODS for n in paths]
    measured = interleaved(contenders)
    rows, summary = [], []
    for k, (label, _) in enumerate(METHODS):
        group = contenders[k * len(paths):(k + 1) * len(paths)]
        base = measured[group[0].name]
        for n, c in zip(paths, group, strict=True):
            r = measured[c.name]
            notes = ""
            if r.ok:
                notes = f"{fmt_time(r.median / n)}/path; {r.outcome.info}; {r.outcome.value}"
            rows.append(row_from(f"ensemble S1 ({label})", r, base, notes, is_baseline=c is group[0]))
        top = measured[group[-1].name]
        if base.ok and top.ok:
            ratio = top.median / base.median
            summary.append(f"ensemble ({label}): {paths[-1]} paths cost {ratio:.3g}x one path "
                           + (f"({'meets' if ratio <= TARGET else 'misses'} <= {TARGET:g}x)." if paths[-1] >= 1000
                              else "(the target is for 1000 paths; run without --quick)."))
    return Section("6. Ensembles (issue 3)", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
