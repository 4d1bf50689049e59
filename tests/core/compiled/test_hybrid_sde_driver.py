"""The compiled hybrid SDE (blockflow.compiled.kernels.hybrid_sde) against the reference SDE loop.

A run of one path is the reference's run (``backend="python"``): the same steps, evaluations, events
(names and times) and record, for fixed and adaptive steps, sample hits, tstops, resets, terminal
events, Zeno, divergence and a non-finite value (the status, the message naming the block and row,
what was computed before the stop). Every column of an ensemble or a parameter batch runs on its own steps
and instants, so path k of an ensemble is ``first_path=k`` run alone, bit for bit, and a variant of a
batch is its separate run. A long run goes in slices with the result of one call.
"""

from __future__ import annotations

import numpy as np
import pytest

import blocks
from blockflow import Block, Diagram, compile, simulate

pytest.importorskip("numba")

from blockflow.compiled import slices  # noqa: E402
from blockflow.compiled.kernels import hybrid_sde, hybrid_sde_events  # noqa: E402
from blockflow.solvers import sde, sde_crossings  # noqa: E402


class Walk(Block):
    """dx = mu dt + sigma (1 + mult x^2) dW from 0; the event 'top' rising through a resets x to 0 (or ends)."""

    def __init__(self, a=1.0, terminal=False, mult=False, sigma=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, 0.0)
        self.add_noise("x")
        self.add_param("mu", 1.0)
        self.add_param("sigma", sigma)
        self.add_param("a", a)
        self.mult = mult
        self.add_event("top", direction=1, terminal=terminal)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["mu"] * np.ones_like(x)

    def diffusion(self, t, x, u, p):
        return p["sigma"] * (1 + x * x if self.mult else np.ones_like(x))

    def guards(self, t, x, u, p):
        return {"top": x[0] - p["a"]}

    def on_event(self, t, x, u, p, name):
        return np.zeros_like(x)


class Chatter(Block):
    """x' = 1 (no noise) and a level c; 'tick' where x rises through c moves c halfway to 0.5: events at
    ever shorter intervals, one in every step where tstops cut the steps ever shorter towards 0.5."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 2, initial=[0.0, 0.125])
        self.add_noise("x")
        self.add_event("tick", direction=1)

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([np.ones_like(x[0]), np.zeros_like(x[1])])

    def diffusion(self, t, x, u, p):
        return np.zeros_like(x)

    def guards(self, t, x, u, p):
        return {"tick": x[0] - x[1]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], 0.5 - (0.5 - x[0]) / 2])


def one(block) -> Diagram:
    d = Diagram()
    d.add("b", block)
    return d


def relay_loop() -> Diagram:
    """set point 0.5 - sensor -> Relay(±0.1, ±1) -> lag 1/(s + 1) -> noisy Sensor(0.05, σ = 0.3) -> back
    (the benchmark's noisy relay loop)."""
    d = Diagram()
    d.add("setpoint", blocks.Constant(0.5))
    d.add("error", blocks.Sum("+-"))
    d.add("relay", blocks.Relay(on_threshold=0.1, off_threshold=-0.1, on_value=1.0, off_value=-1.0))
    d.add("plant", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.add("sensor", blocks.Sensor(0.05, noise=0.3))
    for a, b in [("setpoint.y", "error.u0"), ("sensor.y", "error.u1"), ("error.y", "relay.u"),
                 ("relay.y", "plant.u"), ("plant.y", "sensor.u")]:
        d.connect(a, b)
    return d


def pid_loop() -> Diagram:
    """A discrete PI controller through a ZeroOrderHold(0.1) into a lag, with measurement noise."""
    d = Diagram()
    d.add("r", blocks.Constant(1.0))
    d.add("e", blocks.Sum("+-"))
    d.add("c", blocks.DiscretePID(2.0, 1.0, 0.0, 0.1))
    d.add("zoh", blocks.ZeroOrderHold(0.1))
    d.add("p", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.add("n", blocks.Noise(0.1, 0.2))
    d.add("sum", blocks.Sum("++"))
    for a, b in [("r.y", "e.u0"), ("sum.y", "e.u1"), ("e.y", "c.u"), ("c.y", "zoh.u"), ("zoh.y", "p.u"),
                 ("p.y", "sum.u0"), ("n.y", "sum.u1")]:
        d.connect(a, b)
    return d


def unstable_loop() -> Diagram:
    """Noise into a held, unstable lag 1/(s - 1) with positive feedback: it diverges."""
    d = Diagram()
    d.add("zoh", blocks.ZeroOrderHold(0.1))
    d.add("p", blocks.TransferFunction([1.0], [1.0, -1.0]))
    d.add("n", blocks.Noise(0.1, 0.2))
    d.add("sum", blocks.Sum("++"))
    for a, b in [("n.y", "sum.u0"), ("p.y", "sum.u1"), ("sum.y", "zoh.u"), ("zoh.y", "p.u")]:
        d.connect(a, b)
    return d


def test_the_kernel_keeps_the_references_constants():
    assert hybrid_sde_events.BRIDGE_MISS == sde_crossings.BRIDGE_MISS
    assert hybrid_sde.FINEST_UNITS == sde._FINEST_UNITS and hybrid_sde.MAX_FIXED_STEPS == sde.MAX_FIXED_STEPS


def assert_same_run(numba, python) -> None:
    """A compiled run of one path and the reference's: the same ending, steps, events and record."""
    assert numba.backend == "numba" and python.backend == "python"
    assert (numba.status, numba.message) == (python.status, python.message)
    assert (numba.n_steps, numba.n_rejected, numba.nfev) == (python.n_steps, python.n_rejected, python.nfev)
    assert numba.t_stop == pytest.approx(python.t_stop, rel=1e-12, abs=1e-12)
    assert [ev.name for ev in numba.events] == [ev.name for ev in python.events]
    np.testing.assert_allclose([ev.t for ev in numba.events], [ev.t for ev in python.events], rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_array_equal(numba.t, python.t)
    np.testing.assert_allclose(numba.x, python.x, rtol=1e-12, atol=1e-12)      # NaN where the reference has NaN
    if python.held is not None and np.size(python.held):
        np.testing.assert_allclose(numba.held, python.held, rtol=1e-12, atol=1e-12)


def both(d, span, **options):
    system = compile(d)
    return simulate(system, span, **options), simulate(system, span, backend="python", **options)


CASES = {
    "EM, a sampled PI loop": (pid_loop, (0.0, 1.0), dict(method="EM", dt=2e-3, seed=1)),
    "SRA1 adaptive, a relay loop": (relay_loop, (0.0, 5.0), dict(method="SRA1", seed=7,
                                                                 t_eval=np.linspace(0.0, 5.0, 101))),
    "EM, a reset by on_event": (lambda: one(Walk(a=0.5, sigma=0.5)), (0.0, 3.0), dict(method="EM", dt=2e-3, seed=3)),
    "SRA1, a reset by on_event": (lambda: one(Walk(a=0.5, sigma=0.5)), (0.0, 3.0), dict(method="SRA1", seed=3)),
    "Milstein, multiplicative noise, tstops": (lambda: one(Walk(mult=True, sigma=0.3)), (0.0, 2.0),
                                               dict(method="Milstein", dt=2e-3, seed=5, tstops=[0.25, 1.1])),
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_single_path_is_the_references_run(name):
    make, span, options = CASES[name]
    numba, python = both(make(), span, **options)
    assert numba.status == "success"
    assert_same_run(numba, python)
    if name != "EM, a sampled PI loop":
        assert len(numba.events) > 1          # the case has events to compare


@pytest.mark.parametrize("method", ["EM", "SRA1"])
def test_a_terminal_event_ends_the_path_as_in_the_reference(method):
    dt = 1e-3 if method == "EM" else None
    numba, python = both(one(Walk(terminal=True)), (0.0, 5.0), method=method, dt=dt, seed=3)
    assert numba.status == "terminated" and len(numba.events) == 1
    assert_same_run(numba, python)
    assert np.isnan(numba.x[0, -1]) or numba.t[-1] <= numba.events[0].t     # nothing after the event


def test_zeno_and_divergence_end_the_path_as_in_the_reference():
    tstops = 0.5 - 0.5 ** np.arange(2, 30)               # steps cut ever shorter towards t = 0.5
    numba, python = both(one(Chatter()), (0.0, 1.0), method="EM", dt=0.01, noise=False, tstops=tstops)
    assert numba.status == "zeno" and "fired 10 times in a row" in numba.message
    assert_same_run(numba, python)
    for method, dt in (("EM", 1e-2), ("SRA1", None)):
        numba, python = both(unstable_loop(), (0.0, 30.0), method=method, dt=dt, seed=1, divergence_bound=1e3)
        assert numba.status == "diverged" and numba.t_stop < 30.0
        assert_same_run(numba, python)


def test_path_k_of_an_ensemble_is_first_path_k_alone():
    system = compile(relay_loop())
    options = dict(method="SRA1", seed=7, t_eval=np.linspace(0.0, 5.0, 101))
    ensemble = simulate(system, (0.0, 5.0), n_paths=4, **options)
    assert ensemble.backend == "numba" and ensemble.status == "success"
    counts = set()
    for k in range(4):
        alone = simulate(system, (0.0, 5.0), n_paths=1, first_path=k, **options)
        np.testing.assert_array_equal(ensemble.x[..., k], alone.x.reshape(ensemble.x.shape[:2]))
        mine = [(ev.t, ev.name) for ev in ensemble.events if ev.index == k]
        assert mine == [(ev.t, ev.name) for ev in alone.events]
        assert ensemble.steps_per_column[k] == alone.n_steps
        counts.add(len(mine))
    assert min(counts) > 0


def test_a_parameter_batch_with_events_is_its_separate_runs():
    levels = [0.3, 0.6, 0.9]
    options = dict(method="EM", dt=2e-3, seed=4)
    batch = simulate(one(Walk(sigma=0.5)), (0.0, 3.0), params={"b.a": levels}, **options)
    assert batch.backend == "numba" and batch.status == "success"
    counts = []
    for j, a in enumerate(levels):
        alone = simulate(one(Walk(sigma=0.5)), (0.0, 3.0), params={"b.a": a}, **options)
        np.testing.assert_array_equal(batch.x[..., j], alone.x.reshape(batch.x.shape[:2]))
        mine = [(ev.t, ev.name) for ev in batch.events if ev.index == j]
        assert mine == [(ev.t, ev.name) for ev in alone.events]
        counts.append(len(mine))
    assert counts[0] > counts[-1] > 0                # each variant its own events: a lower level more often


def test_a_run_in_slices_is_the_run_in_one_call(monkeypatch):
    made = []

    class Counting:
        def __init__(self):
            self.times = []

        def update(self, t):
            self.times.append(float(t))

        def close(self):
            pass

    from blockflow.results import progress as progress_module

    monkeypatch.setattr(progress_module.Progress, "make",
                        staticmethod(lambda option, t0, t1, label: made.append(Counting()) or made[-1]))
    for make, span, options in (CASES["SRA1 adaptive, a relay loop"], CASES["EM, a sampled PI loop"]):
        system = compile(make())
        monkeypatch.setattr(slices, "FIRST_BUDGET", 1)
        monkeypatch.setattr(slices, "SLICE_SECONDS", 1e9)
        monkeypatch.setattr(slices, "MAX_GROWTH", 1)
        sliced = simulate(system, span, progress=True, **options)
        bar = made[-1]
        monkeypatch.setattr(slices, "FIRST_BUDGET", 2**62)
        whole = simulate(system, span, **options)
        assert (sliced.status, sliced.message, sliced.nfev, sliced.n_steps, sliced.t_stop) == (
            whole.status, whole.message, whole.nfev, whole.n_steps, whole.t_stop)
        np.testing.assert_array_equal(sliced.x, whole.x)
        np.testing.assert_array_equal(sliced.held, whole.held)
        assert [(ev.t, ev.name) for ev in sliced.events] == [(ev.t, ev.name) for ev in whole.events]
        assert len(bar.times) > 100 and bar.times == sorted(bar.times)      # told between slices


class RootOfCosine(Block):
    """dx = sqrt(cos t) dt + 0.1 dW: the drift is non-finite from t = π/2 on."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.add_noise("x")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.sqrt(np.cos(t) + 0.0 * x)

    def diffusion(self, t, x, u, p):
        return 0.1 * np.ones_like(x)


def held_root() -> Diagram:
    """RootOfCosine read by a ZeroOrderHold(0.1): a hybrid SDE that goes non-finite at t = π/2."""
    d = one(RootOfCosine())
    d.add("zoh", blocks.ZeroOrderHold(0.1))
    d.connect("b.y", "zoh.u")
    return d


@pytest.mark.parametrize(("method", "dt", "n_paths"), [("EM", 2**-7, 1), ("SRA1", None, 1), ("EM", 2**-7, 3)])
def test_a_non_finite_value_stops_the_path_as_in_the_reference(method, dt, n_paths):
    # The divergence guard on the compiled path: the status, the message naming the block and its row,
    # and what was computed before the stop kept, all as on the reference.
    with np.errstate(invalid="ignore"):
        numba, python = both(held_root(), (0.0, 2.0), method=method, dt=dt, seed=2, n_paths=n_paths)
    assert numba.status == "failed" and "block 'b' deriv" in numba.message and "'b.x[0]'" in numba.message
    assert_same_run(numba, python)
    before = numba.t < np.pi / 2 - 0.05
    assert before.sum() > 10 and np.all(np.isfinite(numba.x[0, before]))      # the path up to the stop is kept
    assert np.isfinite(numba.t_stop) and numba.t_stop < np.pi / 2 + 0.05


@pytest.mark.slow
def test_a_diverging_ensemble_stops_each_path_as_in_the_reference():
    numba, python = both(unstable_loop(), (0.0, 12.0), method="EM", dt=1e-2, seed=1, n_paths=4, divergence_bound=1e3)
    assert numba.status == "diverged" and "|p.x[0]| (column" in numba.message
    assert_same_run(numba, python)
    np.testing.assert_array_equal(numba.diverged_at, python.diverged_at)
    assert np.all(numba.diverged_at < 12.0)
    for k in range(4):                          # each path kept up to its own stop, NaN after it
        kept = numba.t <= numba.diverged_at[k] - 0.1
        after = numba.t > numba.diverged_at[k] + 0.1
        assert np.all(np.isfinite(numba.x[:, kept, k])) and np.all(np.isnan(numba.x[:, after, k]))
