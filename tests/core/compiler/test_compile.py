"""Compiling: validation, ordering, layout, flattening, parameters, the plan."""

import warnings

import numpy as np
import pytest
from toy_blocks import Add, Const, Lag, Scale, Wave

from blockflow import (
    AlgebraicLoopError,
    Block,
    BlockflowError,
    BlockflowWarning,
    Diagram,
    ParameterError,
    UnconnectedInputError,
    compile,
)


def test_unconnected_inputs_are_all_named():
    d = Diagram()
    d.add("a", Add())
    d.add("lag", Lag())
    with pytest.raises(UnconnectedInputError, match=r"'a.u0', 'a.u1', 'lag.u'"):
        compile(d)


def test_algebraic_loop_lists_the_whole_chain():
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("sum", Add())
    d.add("gain", Scale(0.5))
    d.connect("src.y", "sum.u0")
    d.connect("sum.y", "gain.u")
    d.connect("gain.y", "sum.u1")
    with pytest.raises(AlgebraicLoopError) as info:
        compile(d)
    msg = str(info.value)
    assert "'sum.y' -> 'gain.u' -> 'gain.y' -> 'sum.u1' -> 'sum.y'" in msg
    assert "insert a block with state, or check depends_on" in msg


def test_loop_through_a_stateful_block_is_fine():
    d = Diagram()
    d.add("sum", Add())
    d.add("lag", Lag())
    d.add("src", Const(1.0))
    d.connect("src.y", "sum.u0")
    d.connect("lag.y", "sum.u1")
    d.connect("sum.y", "lag.u")
    s = compile(d)
    # x' = (1 + x) - x = 1 for the lag with tau 1
    np.testing.assert_allclose(s.rhs(0.0, np.array([0.3])), [1.0])


def test_evaluation_order_follows_the_wires_not_insertion():
    # Added in reverse order: the plan must still evaluate src -> g1 -> g2 first.
    d = Diagram()
    d.add("lag", Lag())
    d.add("g2", Scale(3.0))
    d.add("g1", Scale(2.0))
    d.add("src", Const(1.5))
    d.connect("src.y", "g1.u")
    d.connect("g1.y", "g2.u")
    d.connect("g2.y", "lag.u")
    s = compile(d)
    np.testing.assert_allclose(s.rhs(0.0, np.array([0.0])), [9.0])
    assert s.signals(0.0, np.zeros(1))["g2.y"][0] == 9.0


def test_state_layout_follows_insertion_order_depth_first():
    inner = Diagram()
    inner.add("p", Lag(width=2))
    inner.add("c", Const(0.0))
    inner.add("q", Lag())
    inner.connect("c.y", "q.u")
    inner.expose_input("u", "p.u")
    d = Diagram()
    d.add("first", Lag())
    d.add("loop", inner)
    d.add("last", Lag(width=3))
    d.add("c0", Const(0.0))
    d.add("c1", Const([0.0, 0.0]))
    d.add("c3", Const([1.0, 2.0, 3.0]))
    d.connect("c0.y", "first.u")
    d.connect("c1.y", "loop.u")
    d.connect("c3.y", "last.u")
    s = compile(d)
    assert s.state_labels == ["first.x[0]", "loop.p.x[0]", "loop.p.x[1]", "loop.q.x[0]",
                              "last.x[0]", "last.x[1]", "last.x[2]"]
    assert s.layout.slice("loop") == slice(1, 4)
    assert s.layout.slice("loop.p") == slice(1, 3)
    assert s.layout.slice("loop.p.x") == slice(1, 3)
    assert s.layout.slice("last.x[1]") == slice(5, 6)
    assert s.layout.index("loop.q.x[0]") == 3
    with pytest.raises(BlockflowError, match="no block, subsystem or state named 'loopp'"):
        s.layout.slice("loopp")


def _nested():
    inner = Diagram()
    inner.add("gain", Scale(2.0))
    inner.add("plant", Lag(tau=0.5))
    inner.connect("gain.y", "plant.u")
    inner.expose_input("u", "gain.u")
    inner.expose_output("y", "plant.y")
    outer = Diagram()
    outer.add("src", Wave(3.0))
    outer.add("loop", inner)
    outer.add("after", Lag())
    outer.connect("src.y", "loop.u")
    outer.connect("loop.y", "after.u")
    return outer


def test_subsystems_flatten_to_hierarchical_names():
    s = compile(_nested())
    assert [p for p, _ in s.leaves] == ["src", "loop.gain", "loop.plant", "after"]
    assert s.state_labels == ["loop.plant.x[0]", "after.x[0]"]
    assert s.aliases["loop.y"] == "loop.plant.y"
    x = np.array([0.2, -0.1])
    t = 0.4
    expected = [(2.0 * np.sin(3.0 * t) - 0.2) / 0.5, 0.2 + 0.1]
    np.testing.assert_allclose(s.rhs(t, x), expected, rtol=1e-14)
    sig = s.signals(t, x)
    np.testing.assert_allclose(sig["loop.y"], [0.2])
    assert set(s.params) == {"src.omega", "loop.gain.k", "loop.plant.tau", "after.tau"}


def test_unfed_subsystem_input_is_named_through_its_exposure():
    outer = _nested()
    outer2 = Diagram()
    outer2.add("loop", outer.blocks["loop"])
    with pytest.raises(UnconnectedInputError, match="'loop.gain.u' \\(through subsystem input 'loop.u'\\)"):
        compile(outer2)


def test_exposed_inputs_fed_at_compile_time():
    d = Diagram()
    d.add("lag", Lag())
    d.expose_input("r", "lag.u")
    with pytest.raises(UnconnectedInputError, match="diagram input 'r'"):
        compile(d)
    s = compile(d, inputs={"r": 2.0})
    np.testing.assert_allclose(s.rhs(0.0, np.array([0.5])), [1.5])
    s = compile(d, inputs={"r": lambda t: 3.0 * t})
    np.testing.assert_allclose(s.rhs(2.0, np.array([0.5])), [5.5])
    with pytest.raises(BlockflowError, match="not exposed inputs"):
        compile(d, inputs={"q": 1.0})
    with pytest.raises(ParameterError, match="width 2, expected width 1"):
        compile(d, inputs={"r": [1.0, 2.0]})


def test_params_override_without_rebuilding():
    s = compile(_nested())
    s2 = s.with_params({"loop.gain.k": 4.0})
    x = np.zeros(2)
    assert s2.rhs(np.pi / 6, x)[0] == pytest.approx(4.0 * np.sin(np.pi / 2) / 0.5)
    assert s.rhs(np.pi / 6, x)[0] == pytest.approx(2.0 / 0.5)   # the original is unchanged
    with pytest.raises(ParameterError, match=r"no parameter 'loop.gain.kk'; parameters are \['loop.gain.k'\]"):
        s.with_params({"loop.gain.kk": 1.0})
    with pytest.raises(ParameterError, match="block 'loop.plant'.*expected a value > 0"):
        s.with_params({"loop.plant.tau": -1.0})


def test_batch_axis_through_the_plan():
    s = compile(_nested())
    rng = np.random.default_rng(0)
    xb = rng.normal(size=(2, 5))
    tb = rng.uniform(0, 3, size=5)
    batched = s.rhs(tb, xb)
    for k in range(5):
        np.testing.assert_allclose(batched[:, k], s.rhs(tb[k], xb[:, k]), rtol=1e-15)
    # A constant source inside a batched run gives one value per column.
    d = Diagram()
    d.add("c", Const([1.0, 2.0]))
    d.add("lag", Lag(width=2))
    d.connect("c.y", "lag.u")
    xb = rng.normal(size=(2, 3))
    np.testing.assert_allclose(compile(d).rhs(0.0, xb), np.array([[1.0], [2.0]]) - xb)


class _Unbatched(Block):
    """Returns its constant without the batch axis: ambiguous inside a batch."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 2, depends_on=())

    def output(self, t, x, u, p):
        return {"y": np.array([1.0, 2.0])}


def test_a_value_without_the_batch_axis_is_evaluated_column_by_column_with_a_warning():
    # Broadcasting (2,) over a batch would hide a block that computed one column; the
    # engine evaluates it one column at a time instead, and says so once.
    d = Diagram()
    d.add("c", _Unbatched())
    d.add("lag", Lag(width=2))
    d.connect("c.y", "lag.u")
    # The traced graph knows the output is a constant, so the fused plan broadcasts it, exactly:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(compile(d).rhs(0.0, np.zeros((2, 3))), [[1.0] * 3, [2.0] * 3])
    # The plain plan calls output() on the batch, and cannot know: it goes column by column.
    s = compile(d).with_backend("plain")
    np.testing.assert_allclose(s.rhs(0.0, np.zeros(2)), [1.0, 2.0])              # one sample: fine
    np.testing.assert_allclose(s.rhs(0.0, np.zeros((2, 1))), [[1.0], [2.0]])     # one column: fine
    with pytest.warns(BlockflowWarning, match=r"block 'c' \(_Unbatched\) returned a value without the batch "
                      r"axis when evaluated on a batch of 3 columns"):
        np.testing.assert_allclose(s.rhs(0.0, np.zeros((2, 3))), [[1.0] * 3, [2.0] * 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(s.rhs(0.0, np.ones((2, 3))), [[0.0] * 3, [1.0] * 3])   # warned once


class _Reduces(Block):
    """y = sum(u) without axis=0: one number for a whole batch."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 2)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        return {"y": np.sum(u["u"])}


def test_a_reduction_over_the_batch_is_not_broadcast():
    from blocks import Function, Mux, Sine

    for block in (_Reduces(), Function(np.linalg.norm, inputs=2)):
        d = Diagram()
        d.add("a", Sine())
        d.add("b", Sine(phase=1.0))
        d.add("m", Mux(2))
        d.add("f", block)
        d.add("lag", Lag())
        d.connect("a.y", "m.u0")
        d.connect("b.y", "m.u1")
        d.connect("m.y", "f.u")
        d.connect("f.y", "lag.u")
        t = np.array([0.5, 1.0, 2.0, 3.0])
        u = np.stack([np.sin(t), np.sin(t + 1.0)])
        expected = u.sum(axis=0) if isinstance(block, _Reduces) else np.linalg.norm(u, axis=0)
        with pytest.warns(BlockflowWarning, match="without the batch axis"):      # the plain plan calls the block
            y = compile(d).with_backend("plain").signals(t, np.zeros((1, 4)))["f.y"]
        np.testing.assert_allclose(y[0], expected, rtol=1e-14)
        # Traced, the sum is u0 + u1 per column (no warning needed); the opaque norm is called per column.
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            y = compile(d).signals(t, np.zeros((1, 4)))["f.y"]
        np.testing.assert_allclose(y[0], expected, rtol=1e-14)


def test_an_output_that_reads_an_input_outside_depends_on_is_refused_at_compile():
    # The trace shows what an output reads: one that reads an input its port does not list would be
    # evaluated before that input's source, with a stale value.
    from blockflow import Block, Diagram, FormError, compile
    from blocks import Gain, Integrator

    class Bad(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1, depends_on=())

        def output(self, t, x, u, p):
            return {"y": 2.0 * u["u"]}

    d = Diagram()
    d.add("a", Bad())
    d.add("g", Gain(2.0))
    d.add("i", Integrator())
    d.connect("a.y", "g.u")
    d.connect("g.y", "a.u")
    d.connect("g.y", "i.u")
    with pytest.raises(FormError, match=r"block 'a' \(Bad\): its output 'y' reads input 'u'.*depends_on") as info:
        compile(d)
    assert (info.value.block, info.value.port) == ("a", "y")
