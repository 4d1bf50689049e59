"""Benchmark 8 (issue 11): sweeps, a cluster, and ensembles on their own steps.

(a) A sweep of 256 S4 variants (Rohrs' truth-plant loop, n = 0.5 sin(ω_n t)
as a ``Sine``, γ = 3.35, [0, 100], RK45 at rtol 1e-6 / atol 1e-9): a 16 x 16
``grid`` of r₀ in [1, 3] and ω_n in [10, 22], run as one batched call
(every variant on its own steps), against a Python loop of 256 separate
``simulate`` calls on the compiled system (target >= 10x). Checked: every
column equals its separate run (max relative difference at the 101
reported times, or the same divergence time).
(``lockstep=True``, the shared-steps mode once compared here, is
deprecated and does nothing: every column is on its own steps.)
(b) The 48 x 48 Rohrs map of ``examples/rohrs_map.py`` (100 s per point,
keeping only the tracking error) on a dask ``LocalCluster`` of 2 worker
processes against 1 (target >= 1.6x on a 2-core machine), and the same
sweep run locally without an executor. The clusters start outside the
timing. Checked: both give the local run's burst times.
(c) 1000 paths of S1 (the SDE with sensor noise σ = 0.2, [0, 30]) with
adaptive SRA1 against one path: the accepted steps per path (mean and
max) no longer grow with the number of paths, and the time ratio.
"""

from __future__ import annotations

import os

import numpy as np
from reference import mrac
from timing import Config, Contender, Outcome, Section, fmt_time, interleaved, log, row_from

import blockflow
from blockflow import grid

TARGET_SWEEP = 10.0
TARGET_CLUSTER = 1.6
SPAN = (0.0, 100.0)
T_EVAL = np.linspace(*SPAN, 101)


def s4_variants(n: int = 16):
    """The (a) sweep: the truth-plant loop and a grid of r₀ x ω_n."""
    from blocks import Constant, Sine

    d = mrac.mrac_diagram(mrac.TRUTH_PLANT, r=Constant(2.0), n=Sine(amplitude=0.5, omega=16.1), gamma=3.35)
    return d, grid({"r.value": np.linspace(1.0, 3.0, n), "n.omega": np.linspace(10.0, 22.0, n)})


def _sweep_batched(system, points) -> Outcome:
    res = blockflow.simulate(system, SPAN, params=points, t_eval=T_EVAL)
    n_div = int(np.sum(np.isfinite(res.diverged_at)))
    return Outcome(res.nfev, (res.x, res.diverged_at), f"{n_div} of {points.size} variants diverged")


def _sweep_loop(system, points) -> Outcome:
    xs, at, nfev = [], [], 0
    flat = points.flat()
    for k in range(points.size):
        res = blockflow.simulate(system, SPAN, params={name: values[..., k] for name, values in flat.items()},
                                 t_eval=T_EVAL)
        x = np.full((system.n_states, T_EVAL.size), np.nan)
        x[:, :res.t.size] = res.x
        xs.append(x)
        at.append(res.t_stop if res.status == "diverged" else np.nan)
        nfev += res.nfev
    return Outcome(nfev, (np.stack(xs, axis=-1).reshape(system.n_states, T_EVAL.size, *points.shape),
                          np.array(at).reshape(points.shape)), "")


def _agreement(batched: Outcome, loop: Outcome) -> str:
    (xb, at_b), (xl, at_l) = batched.value, loop.value
    both = np.isfinite(xb) & np.isfinite(xl)
    rel = np.max(np.abs(xb - xl)[both] / (np.abs(xl)[both] + 1e-8))
    # Over 100 s a burst time moves by ~2e-7 between any two runs that differ only in rounding (two scalar
    # backends do too): the burst grows from a seed at the level of rounding.
    same_stop = np.allclose(np.nan_to_num(at_b, nan=-1.0), np.nan_to_num(at_l, nan=-1.0), rtol=1e-6, atol=1e-9)
    return (f"columns equal the separate runs to {rel:.1e} (relative, where both are finite); divergence times "
            f"{'equal' if same_stop else '⚠ DIFFER'}")


def _map_run(executor, n: int) -> Outcome:
    from examples import rohrs_map

    res = rohrs_map.sweep(*rohrs_map.axes(n), executor=executor)
    return Outcome(res.nfev, rohrs_map.burst_times(res), "")


def _sde_steps(n_paths: int) -> Outcome:
    d = mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=0.2)
    res = blockflow.simulate(d, (0.0, 30.0), n_paths=n_paths, seed=1, method="SRA1")
    steps = np.asarray(res.steps_per_column if res.steps_per_column is not None else [res.n_steps])
    return Outcome(res.nfev, steps, f"steps per path: mean {steps.mean():,.0f}, max {steps.max():,}")


def run(cfg: Config) -> Section:
    rows, summary = [], []
    # (a) batched sweep against a loop
    d, points = s4_variants(8 if cfg.quick else 16)
    system = blockflow.compile(d)
    log(f"  (a) sweep of {points.size} S4 variants")
    contenders = [Contender(f"{points.size} variants, one batched call", lambda: _sweep_batched(system, points),
                            cfg.slow_repeats),
                  Contender(f"{points.size} variants, a loop of simulate", lambda: _sweep_loop(system, points),
                            max(1, cfg.slow_repeats // 2))]
    m = interleaved(contenders)
    batched, loop = m[contenders[0].name], m[contenders[1].name]
    note = _agreement(batched.outcome, loop.outcome) if batched.ok and loop.ok else ""
    rows.append(row_from("sweep S4 (a)", loop, loop, "", is_baseline=True))
    rows.append(row_from("sweep S4 (a)", batched, loop, f"{batched.outcome.info}; {note}" if batched.ok else ""))
    if batched.ok and loop.ok:
        speed = loop.median / batched.median
        summary.append(f"sweep (a): one batched call of {points.size} S4 variants is {speed:.3g}x faster than a "
                       f"loop of simulate calls ({'meets' if speed >= TARGET_SWEEP else 'misses'} >= "
                       f"{TARGET_SWEEP:g}x); {note}.")
    # (b) the Rohrs map on 1 and 2 dask workers
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        summary.append('cluster (b): skipped, dask is not installed (pip install -e ".[distributed]").')
    else:
        n = 16 if cfg.quick else 48
        log(f"  (b) the {n} x {n} Rohrs map on LocalClusters of 1 and 2 workers")
        clusters = {k: LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=None)
                    for k in (1, 2)}
        clients = {k: Client(c) for k, c in clusters.items()}
        try:
            contenders = [Contender(f"{n}x{n} map, LocalCluster of {k} worker{'s' if k > 1 else ''}",
                                    lambda k=k: _map_run(clients[k], n), max(1, cfg.slow_repeats // 2),
                                    warmup=True)
                          for k in (1, 2)]
            contenders.append(Contender(f"{n}x{n} map, local (no executor)", lambda: _map_run(None, n),
                                        max(1, cfg.slow_repeats // 2)))
            m = interleaved(contenders)
        finally:
            for c in clients.values():
                c.close()
            for c in clusters.values():
                c.close()
        one, two, local = (m[c.name] for c in contenders)
        same = all(r.ok and np.array_equal(np.nan_to_num(r.outcome.value, nan=-1.0),
                                           np.nan_to_num(local.outcome.value, nan=-1.0)) for r in (one, two))
        check = "burst times equal the local run's" if same else "⚠ burst times DIFFER from the local run's"
        rows.append(row_from("Rohrs map (b)", one, one, check, is_baseline=True))
        rows.append(row_from("Rohrs map (b)", two, one, check))
        rows.append(row_from("Rohrs map (b)", local, one, "the same sweep in this process"))
        if one.ok and two.ok:
            speed = one.median / two.median
            summary.append(f"cluster (b): 2 workers run the {n} x {n} map {speed:.3g}x faster than 1 "
                           f"({'meets' if speed >= TARGET_CLUSTER else 'misses'} >= {TARGET_CLUSTER:g}x; "
                           f"{os.cpu_count()} cores); {check}.")
    # (c) per-path steps of adaptive SRA1
    paths = (1, 100) if cfg.quick else (1, 1000)
    log(f"  (c) S1 ensembles with adaptive SRA1, paths {paths}")
    contenders = [Contender(f"S1 SRA1, {k} path{'s' if k > 1 else ''}", lambda k=k: _sde_steps(k), cfg.slow_repeats)
                  for k in paths]
    m = interleaved(contenders)
    base = m[contenders[0].name]
    for c in contenders:
        r = m[c.name]
        rows.append(row_from("S1 ensemble steps (c)", r, base,
                             f"{fmt_time(r.median / int(c.name.split(', ')[1].split()[0]))}/path; {r.outcome.info}"
                             if r.ok else "", is_baseline=c is contenders[0]))
    top = m[contenders[-1].name]
    if base.ok and top.ok:
        one, many = base.outcome.value, top.outcome.value
        summary.append(f"ensemble steps (c): {paths[-1]} paths take {many.mean():,.0f} accepted steps per path on "
                       f"average (max {many.max():,}) against {one.mean():,.0f} for one path; the run costs "
                       f"{top.median / base.median:.3g}x one path.")
    return Section("8. Scale (issue 11)", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
