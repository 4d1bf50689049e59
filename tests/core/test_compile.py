"""Compiling: validation, ordering, layout, flattening, parameters, the plan."""

import numpy as np
import pytest
from toy_blocks import Add, Const, Lag, Mixed, Scale, Wave

from blockflow import (
    AlgebraicLoopError,
    Block,
    BlockEvaluationError,
    BlockflowError,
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


def test_a_value_without_the_batch_axis_is_an_error_inside_a_batch():
    d = Diagram()
    d.add("c", _Unbatched())
    d.add("lag", Lag(width=2))
    d.connect("c.y", "lag.u")
    s = compile(d)
    np.testing.assert_allclose(s.rhs(0.0, np.zeros(2)), [1.0, 2.0])              # one sample: fine
    np.testing.assert_allclose(s.rhs(0.0, np.zeros((2, 1))), [[1.0], [2.0]])     # one column: fine
    with pytest.raises(BlockEvaluationError, match=r"block 'c' output 'y': returned shape \(2,\), expected "
                       r"shape \(2, 3\); inside a batch of 3 columns") as err:
        s.rhs(0.0, np.zeros((2, 3)))
    assert err.value.block == "c" and err.value.stage == "output"


def test_mixed_feedthrough_block_in_a_loop_is_staged():
    # m.held (no feedthrough) -> g -> m.u; m.direct = u. No port loop, but a
    # block-level one: m must be evaluated in two stages.
    d = Diagram()
    d.add("m", Mixed())
    d.add("g", Scale(3.0))
    d.add("lag", Lag())
    d.connect("m.held", "g.u")
    d.connect("g.y", "m.u")
    d.connect("m.direct", "lag.u")
    s = compile(d)
    x = np.array([0.7, 0.1])   # m.x, lag.x
    # m.u = 3 * 0.7 = 2.1; m.x' = 2.1 - 0.7; lag.x' = 2.1 - 0.1
    np.testing.assert_allclose(s.rhs(0.0, x), [1.4, 2.0], rtol=1e-15)
    np.testing.assert_allclose(s.signals(0.0, x)["m.direct"], [2.1])


def test_block_that_reads_an_undeclared_input_is_caught():
    class Liar(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1, depends_on=())
            self.add_state("x", 1)

        def output(self, t, x, u, p):
            return {"y": x + u["u"]}

        def deriv(self, t, x, u, p):
            return -x

    d = Diagram()
    d.add("c", Const(1.0))
    d.add("liar", Liar())
    d.connect("c.y", "liar.u")
    s = compile(d)
    with pytest.raises(BlockEvaluationError, match="'liar'.*read input 'u', which no output lists in depends_on"):
        s.rhs(0.0, np.zeros(1))


def test_exception_in_block_names_block_time_and_inputs():
    class Boom(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1)

        def output(self, t, x, u, p):
            raise ZeroDivisionError("kaboom")

    d = Diagram()
    d.add("c", Const(2.5))
    d.add("boom", Boom())
    d.add("lag", Lag())
    d.connect("c.y", "boom.u")
    d.connect("boom.y", "lag.u")
    s = compile(d)
    with pytest.raises(BlockEvaluationError) as info:
        s.rhs(1.25, np.zeros(1))
    err = info.value
    assert err.block == "boom" and err.t == 1.25
    np.testing.assert_array_equal(err.inputs["u"], [2.5])
    assert "ZeroDivisionError" in str(err) and "kaboom" in str(err) and "u=[2.5]" in str(err)
    assert isinstance(err.__cause__, ZeroDivisionError)


def test_wrong_output_shape_is_caught():
    class Wide(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 2)

        def output(self, t, x, u, p):
            return {"y": np.zeros(3)}

    d = Diagram()
    d.add("w", Wide())
    d.add("lag", Lag(width=2))
    d.connect("w.y", "lag.u")
    with pytest.raises(BlockEvaluationError, match=r"block 'w' output 'y': returned shape \(3,\), expected shape \(2,\)"):
        compile(d).rhs(0.0, np.zeros(2))


def test_jacobian_sparsity_follows_the_graph():
    # c -> a -> g -> dup -> end; b and lone are fed by constants.
    d = Diagram()
    d.add("c", Const(1.0))
    d.add("a", Lag())
    d.add("g", Scale(2.0))
    d.add("b", Lag(width=2))
    d.add("lone", Lag())
    d.add("dup", Scale(1.0))
    d.add("c2", Const(0.0))
    d.add("c3", Const([0.0, 0.0]))
    d.add("end", Lag())
    d.connect("c.y", "a.u")
    d.connect("a.y", "g.u")
    d.connect("g.y", "dup.u")
    d.connect("dup.y", "end.u")
    d.connect("c2.y", "lone.u")
    d.connect("c3.y", "b.u")
    s = compile(d)
    pattern = s.jacobian_sparsity().toarray().astype(bool)
    assert s.state_labels == ["a.x[0]", "b.x[0]", "b.x[1]", "lone.x[0]", "end.x[0]"]
    expected = np.zeros((5, 5), bool)
    expected[0, 0] = True                    # a on a
    expected[1:3, 1:3] = True                # b on b
    expected[3, 3] = True                    # lone on lone
    expected[4, 4] = expected[4, 0] = True   # end on itself and on a (through g, dup)
    np.testing.assert_array_equal(pattern, expected)
