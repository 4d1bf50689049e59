"""Benchmark 12 (issue 21): chunk invariance with events (numbers, not timings).

(a) **Path k of an ensemble equals that path run alone.** A noisy relay
loop (``relay_loop``: a ``Relay`` with hysteresis ±0.1 switching ±1 into a
lag 1/(s + 1), fed back through a noisy ``Sensor(0.05, noise=0.3)``) as an
ensemble of 8 paths with the adaptive SRA1 (no ``dt``), seed 7, on [0, 5];
each path k is compared with ``simulate(..., n_paths=1, first_path=k)``:
the largest difference of every state on a grid of 101 times, and the
number of relay events of the path in both runs. The issue's target: equal
(today they differ by up to 1.0, with another number of events).

(b) **An ODE batch with events is the same whatever its chunks.** The
continuous S4 loop with the actuator limit ``Saturation(-10, 10)``
(``examples/digital_mrac.py``, h = None), 16 variants of γ in [2, 4] on
[0, 20] at rtol 1e-8, atol 1e-10: the batch in one call, against (i) 16
separate runs, (ii) the batch on a ``concurrent.futures.ThreadPoolExecutor``
with ``chunk_size=4`` and (iii) ``chunk_size=8``; the largest difference of
every state on a grid of 201 times. The target: 1e-12 (today 1e-6 to 1e-5).
"""

from __future__ import annotations

import concurrent.futures as cf

import numpy as np
from timing import Config, Row, Section, log

import blockflow

GAMMA = "feedback_loop.parameter_estimates.gamma"
TARGET = 1e-12
N_PATHS, SEED, SDE_SPAN = 8, 7, (0.0, 5.0)


def relay_loop():
    """set point 0.5 - sensor -> Relay(±0.1, ±1) -> lag 1/(s + 1) -> noisy Sensor(0.05, σ = 0.3) -> back."""
    from blocks import Constant, Relay, Sensor, Sum, TransferFunction

    d = blockflow.Diagram()
    d.add("setpoint", Constant(0.5))
    d.add("error", Sum("+-"))
    d.add("relay", Relay(on_threshold=0.1, off_threshold=-0.1, on_value=1.0, off_value=-1.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    d.add("sensor", Sensor(0.05, noise=0.3))
    d.connect("setpoint.y", "error.u0")
    d.connect("sensor.y", "error.u1")
    d.connect("error.y", "relay.u")
    d.connect("relay.y", "plant.u")
    d.connect("plant.y", "sensor.u")
    return d


def _events_of(res, path: int | None) -> int:
    return sum(1 for e in res.events if (e.index if e.index is not None else 0) == (path or 0))


def _paths(cfg: Config, rows: list, summary: list) -> None:
    bench = "ensemble path k vs first_path=k alone (a)"
    grid = np.linspace(*SDE_SPAN, 101)
    options = {"method": "SRA1", "seed": SEED, "t_eval": grid}
    log(f"  (a) relay loop, {N_PATHS} paths, SRA1 adaptive")
    system = blockflow.compile(relay_loop())
    try:
        ens = blockflow.simulate(system, SDE_SPAN, n_paths=N_PATHS, **options)
    except Exception as exc:
        rows.append(Row(bench, "SRA1 ensemble", notes=f"**error**: {type(exc).__name__}: {exc}"[:300]))
        summary.append(f"chunk invariance (a): not measured ({type(exc).__name__}).")
        return
    worst, mismatched = 0.0, 0
    for k in range(N_PATHS):
        alone = blockflow.simulate(system, SDE_SPAN, n_paths=1, first_path=k, **options)
        a, b = np.asarray(ens.x)[..., k], np.asarray(alone.x).reshape(np.asarray(ens.x).shape[:2])
        diff = float(np.nanmax(np.abs(a - b)))
        n_ens, n_alone = _events_of(ens, k), _events_of(alone, None)
        worst = max(worst, diff)
        mismatched += n_ens != n_alone
        rows.append(Row(bench, f"path {k}", notes=f"max |ensemble - alone| = {diff:.3g}; events {n_ens} in the "
                                                 f"ensemble, {n_alone} alone; status {ens.status} / {alone.status}"))
    summary.append(f"chunk invariance (a), SRA1 relay loop: path k vs first_path=k alone differ by up to {worst:.3g} "
                   f"({mismatched} of {N_PATHS} paths with another number of events); target equal "
                   f"({'meets' if worst == 0 and not mismatched else 'misses'}).")


def _chunks(cfg: Config, rows: list, summary: list) -> None:
    from examples.digital_mrac import digital_rohrs_diagram

    bench = "S4 + Saturation, 16 variants: batch vs chunks and separate runs (b)"
    span = (0.0, 20.0)
    gammas = np.linspace(2.0, 4.0, 16)
    options = {"rtol": 1e-8, "atol": 1e-10, "t_eval": np.linspace(*span, 201)}
    log("  (b) S4 + Saturation, 16 variants")
    system = blockflow.compile(digital_rohrs_diagram(None, 10.0))
    batch = blockflow.simulate(system, span, params={GAMMA: gammas}, **options)
    x = np.asarray(batch.x)
    worst = {}
    separate = np.stack([np.asarray(blockflow.simulate(system, span, params={GAMMA: g}, **options).x)
                         for g in gammas], axis=-1)
    worst["16 separate runs"] = float(np.nanmax(np.abs(x - separate)))
    with cf.ThreadPoolExecutor(max_workers=2) as pool:
        for chunk in (4, 8):
            other = blockflow.simulate(system, span, params={GAMMA: gammas}, executor=pool, chunk_size=chunk,
                                       **options)
            worst[f"ThreadPoolExecutor, chunk_size={chunk}"] = float(np.nanmax(np.abs(x - np.asarray(other.x))))
    for name, diff in worst.items():
        rows.append(Row(bench, f"one batch vs {name}", notes=f"max |difference| = {diff:.3g} (every state, 201 "
                                                              f"times); batch status {batch.status}"))
    top = max(worst.values())
    summary.append(f"chunk invariance (b), S4 + Saturation batch: largest difference to separate runs / other chunks "
                   f"{top:.3g} ({'meets' if top <= TARGET else 'misses'} <= {TARGET:g}).")


def run(cfg: Config) -> Section:
    rows, summary = [], []
    for part in (_paths, _chunks):
        try:
            part(cfg, rows, summary)
        except Exception as exc:              # one broken part must not lose the other
            log(f"  {part.__name__}: {type(exc).__name__}: {exc}")
            rows.append(Row(f"invariance {part.__name__}", "—", notes=f"**failed**: {type(exc).__name__}: {exc}"[:300]))
    return Section("12. chunk invariance", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
