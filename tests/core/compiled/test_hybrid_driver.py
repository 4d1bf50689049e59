"""The compiled hybrid driver (blockflow.compiled.kernels.hybrid) against the Python hybrid loop, the reference.

Every hybrid file case and the hybrid examples run on both backends: the same status, steps, evaluations,
events (name and time) and record; a parameter batch runs each column on its own instants and events, equal
to a separate run of its variant.
"""

from __future__ import annotations

import numpy as np
import pytest
from file_cases import BLOCKS, examples, one_block

from blockflow import Block, BlockEvaluationError, Diagram, simulate
from blockflow.solvers import hybrid as reference
from blocks import Constant, Integrator, Relay, Sine, ZeroOrderHold

pytest.importorskip("numba")

from blockflow.compiled.kernels import hybrid_events, hybrid_instants  # noqa: E402

TIGHT = dict(rtol=1e-10, atol=1e-12)


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b), initial=0.0) / max(1.0, np.max(np.abs(b), initial=0.0)))


def test_the_driver_keeps_the_references_constants():
    np.testing.assert_array_equal(np.array(hybrid_events.GUARD_FRACTIONS), reference.GUARD_FRACTIONS)
    assert hybrid_events.N_FRACTIONS == reference.GUARD_FRACTIONS.size
    assert (hybrid_instants.ZENO_SHRINKING, hybrid_instants.ZENO_FRACTION, hybrid_instants.ZENO_BURST,
            hybrid_instants.ZENO_WINDOW) == (reference.ZENO_SHRINKING, reference.ZENO_FRACTION,
                                             reference.ZENO_BURST, reference.ZENO_WINDOW)
    assert hybrid_instants.MAX_INSTANTS == reference.MAX_INSTANTS
    assert hybrid_instants.STILL_STEPS == reference.STILL_STEPS


def assert_same_run(python, numba, t_eval) -> None:
    """Two runs of one diagram: the same ending, steps, events and record."""
    assert numba.status == python.status
    assert numba.message == python.message
    assert numba.n_steps == python.n_steps and numba.nfev == python.nfev
    assert [ev.name for ev in numba.events] == [ev.name for ev in python.events]
    np.testing.assert_allclose([ev.t for ev in numba.events], [ev.t for ev in python.events], rtol=1e-13,
                               atol=1e-13)
    assert numba.t.shape == python.t.shape
    if t_eval is not None:
        np.testing.assert_array_equal(numba.t, python.t)
        assert rel(numba.x, python.x) < 1e-9
    else:       # step times come from the error estimate, whose last bits differ (tableau order vs numpy's dot)
        np.testing.assert_allclose(numba.t, python.t, rtol=1e-7)
    if python.held is not None and python.held.size:
        assert rel(numba.held, python.held) < 1e-9


HYBRID_BLOCKS = sorted(name for name, make in BLOCKS.items() if make().is_hybrid and make().n_states
                       + sum(1 for _ in make().inputs) > 0)


@pytest.mark.parametrize("name", HYBRID_BLOCKS)
def test_every_hybrid_file_case_runs_as_the_python_loop(name):
    d = one_block(BLOCKS[name]())
    t_eval = np.linspace(0.0, 3.0, 31)
    python = simulate(d, (0.0, 3.0), t_eval=t_eval, rtol=1e-8, atol=1e-10)
    numba = simulate(d, (0.0, 3.0), t_eval=t_eval, rtol=1e-8, atol=1e-10, backend="numba")
    assert_same_run(python, numba, t_eval)


EXAMPLES = [("digital MRAC", None), ("thermostat", None), ("bouncing ball", None), ("bouncing ball", (0.0, 6.0))]


@pytest.mark.parametrize("recorded", ["steps", "t_eval"])
@pytest.mark.parametrize(("name", "span"), EXAMPLES)
def test_the_hybrid_examples_run_as_the_python_loop(name, span, recorded):
    make, options = examples()[name]
    options = dict(options)
    tspan = options.pop("tspan")
    tspan = span or tspan
    t_eval = None if recorded == "steps" else np.linspace(*tspan, 41)
    python = simulate(make(), tspan, t_eval=t_eval, **options)
    numba = simulate(make(), tspan, t_eval=t_eval, backend="numba", **options)
    assert_same_run(python, numba, t_eval)
    if span is not None:
        assert numba.status == "zeno"


def twin_relays() -> Diagram:
    """Two relays on one sine, with the same thresholds (their events coincide), into two integrators."""
    d = Diagram()
    d.add("s", Sine(amplitude=1.0, omega=2.0))
    for name in ("a", "b"):
        d.add(f"relay_{name}", Relay(on_threshold=0.5, off_threshold=-0.5))
        d.add(f"int_{name}", Integrator())
        d.connect("s.y", f"relay_{name}.u")
        d.connect(f"relay_{name}.y", f"int_{name}.u")
    return d


class Clocked(Block):
    """A guard ``g = t - t_event`` that reaches zero exactly at a sample hit of the ZOH beside it."""

    def __init__(self, t_event=0.5):
        super().__init__()
        self.add_state("x", 1, initial=0.0)
        self.add_discrete_state("fired", 1, initial=0.0)
        self.add_output("y", 1, depends_on=())
        self.add_param("t_event", t_event)
        self.add_event("at")

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return 1.0 + x[1:2]

    def guards(self, t, x, u, p):
        return {"at": t - p["t_event"]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], x[1] + 1.0])


def clocked_loop() -> Diagram:
    d = Diagram()
    d.add("c", Clocked())
    d.add("zoh", ZeroOrderHold(0.25))
    d.add("i", Integrator())
    d.connect("c.y", "zoh.u")
    d.connect("zoh.y", "i.u")
    return d


@pytest.mark.parametrize("make", [twin_relays, clocked_loop], ids=["coincident events", "event at a hit"])
def test_events_at_coincident_instants_run_as_the_python_loop(make):
    for t_eval in (None, np.linspace(0.0, 4.0, 41)):
        python = simulate(make(), (0.0, 4.0), t_eval=t_eval, **TIGHT)
        numba = simulate(make(), (0.0, 4.0), t_eval=t_eval, backend="numba", **TIGHT)
        assert_same_run(python, numba, t_eval)
        times = [ev.t for ev in numba.events]
        if make is twin_relays:
            assert len(times) >= 4 and len(set(times)) == len(times) // 2     # both relays at each instant
        else:
            assert times == [0.5]                                               # at the ZOH's hit at 0.5


def saturated_loop() -> Diagram:
    """A lag under a ZeroOrderHold(0.01) and a Saturation, its gain a parameter."""
    from blocks import Gain, Saturation, Sum, TransferFunction

    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(4.0))
    d.add("zoh", ZeroOrderHold(0.01))
    d.add("sat", Saturation(-1.5, 1.5))
    d.add("plant", TransferFunction([1.0], [0.3, 1.0, 1.0]))
    d.connect("r.y", "e.u0")
    d.connect("plant.y", "e.u1")
    d.connect("e.y", "k.u")
    d.connect("k.y", "zoh.u")
    d.connect("zoh.y", "sat.u")
    d.connect("sat.y", "plant.u")
    return d


def test_a_batch_column_equals_its_separate_run_and_the_python_batch():
    gains = np.array([0.5, 2.0, 4.0, 8.0, 20.0])
    t_eval = np.linspace(0.0, 3.0, 61)
    batch = simulate(saturated_loop(), (0.0, 3.0), params={"k.k": gains}, t_eval=t_eval, backend="numba", **TIGHT)
    python = simulate(saturated_loop(), (0.0, 3.0), params={"k.k": gains}, t_eval=t_eval, **TIGHT)
    assert batch.status == python.status == "success"
    assert rel(batch.x, python.x) < 1e-7                 # the Python batch shares its steps: to the tolerance
    assert {ev.index for ev in batch.events} == {ev.index for ev in python.events}
    for j, gain in enumerate(gains):
        one = simulate(saturated_loop(), (0.0, 3.0), params={"k.k": gain}, t_eval=t_eval, backend="numba", **TIGHT)
        np.testing.assert_allclose(batch.x[..., j], one.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.held[..., j], one.held, rtol=1e-12, atol=1e-12)
        mine = [(ev.t, ev.name) for ev in batch.events if ev.index == j]
        assert mine == [(ev.t, ev.name) for ev in one.events]


class Ball(Block):
    """h'' = -g; at h = 0 falling, v <- -e v (terminal when asked)."""

    def __init__(self, terminal=False):
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[1.0, 0.0])
        self.add_param("e", 0.8)
        self.add_param("g", 9.81)
        self.add_event("impact", direction=-1, terminal=terminal)

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] * np.ones_like(x[1])])

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])


def ball(terminal=False) -> Diagram:
    d = Diagram()
    d.add("ball", Ball(terminal))
    return d


def test_a_terminal_event_in_a_batch_freezes_only_its_column():
    g = np.array([4.0, 9.81, 30.0])
    t_eval = np.linspace(0.0, 0.6, 61)
    res = simulate(ball(terminal=True), (0.0, 0.6), params={"ball.g": g}, t_eval=t_eval, backend="numba", **TIGHT)
    impact = np.sqrt(2.0 / g)
    assert res.status == "success" and "stopped by terminal events" in res.message
    assert [ev.index for ev in res.events] == [2, 1]
    np.testing.assert_allclose([ev.t for ev in res.events], impact[[2, 1]], rtol=1e-9)
    for j in range(3):
        late = t_eval > impact[j]
        assert np.all(np.isnan(res.x[:, late, j])) and np.all(np.isfinite(res.x[:, ~late, j]))


def test_zeno_in_a_batch_stops_only_its_column_as_the_python_loop_says():
    e = np.array([0.8, 0.5])
    options = dict(params={"ball.e": e}, t_eval=np.linspace(0.0, 6.0, 61), **TIGHT)
    numba = simulate(ball(), (0.0, 6.0), backend="numba", **options)
    python = simulate(ball(), (0.0, 6.0), **options)
    assert numba.status == python.status == "zeno"
    assert "2 column(s) stopped as Zeno [0, 1]" in numba.message
    np.testing.assert_allclose(sorted(ev.t for ev in numba.events if ev.index == 1),
                               sorted(ev.t for ev in python.events if ev.index == 1), rtol=1e-9)


class NanGuard(Ball):
    def guards(self, t, x, u, p):
        return {"impact": np.sqrt(x[0] - 0.5)}


def test_a_nan_guard_raises_the_python_backends_error():
    d = Diagram()
    d.add("ball", NanGuard())
    with pytest.raises(BlockEvaluationError) as python:
        simulate(d, (0.0, 1.0))
    with pytest.raises(BlockEvaluationError) as numba:
        simulate(d, (0.0, 1.0), backend="numba")
    assert str(numba.value).split(" at t=")[0] == str(python.value).split(" at t=")[0]
    assert "guards() returned NaN for event 'impact'" in str(numba.value)


@pytest.mark.parametrize("method", ["RK23", "RK45", "DOP853"])
def test_each_explicit_method_runs_through_the_same_tables(method):
    from blockflow import compile
    from blockflow.compiled import _model_of
    from blockflow.compiled.hybrid_run import solve_hybrid_compiled

    make, options = examples()["thermostat"]
    system = compile(make())
    run = dict(method=method, rtol=1e-8, atol=1e-10, max_step=np.inf, first_step=None, t_eval=None, bound=1e6,
               tstops=(), progress=None)
    python = reference.solve_hybrid(system, (0.0, 8.0), system.x0, **run)
    numba = solve_hybrid_compiled(_model_of(system), system, (0.0, 8.0), system.x0, **run)
    assert numba.status == python.status == "success"
    assert numba.n_steps == python.n_steps and numba.nfev == python.nfev
    assert [ev.name for ev in numba.events] == [ev.name for ev in python.events] and len(numba.events) == 20
    np.testing.assert_allclose([ev.t for ev in numba.events], [ev.t for ev in python.events], rtol=0, atol=1e-12)
    assert rel(numba.x, python.x) < 1e-9
