"""System.jacobian, param_jacobian and jacobian_sparsity: the chain rule over the blocks' traced partials."""

import numpy as np
import pytest
import scipy.sparse as sp

from blockflow import Block, BlockflowError, Diagram, compile
from blockflow.compiler.tracer import opaque
from blocks import Constant, Gain, Integrator, Product, Sum, UnitDelay


class Pendulum(Block):
    """θ'' = -(g/l) sin θ - c θ' + u; outputs the angle and the rate."""

    def __init__(self, g_over_l=9.81, c=0.3):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("angle", 1, depends_on=())
        self.add_output("rate", 1, depends_on=())
        self.add_state("x", 2, initial=[0.4, 0.0])
        self.add_param("g_over_l", g_over_l)
        self.add_param("c", c)

    def output(self, t, x, u, p):
        return {"angle": x[:1], "rate": x[1:]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g_over_l"] * np.sin(x[0]) - p["c"] * x[1] + u["u"][0]])


class Cubic(Block):
    """y = a u**3 + t (feedthrough), no states."""

    def __init__(self, a=0.5):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)
        self.add_param("a", a)

    def output(self, t, x, u, p):
        return {"y": p["a"] * u["u"] * u["u"] * u["u"] + t}


class Branchy(Block):
    """A Python ``if`` on a value: does not trace (its partials are central differences)."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        if u["u"][0] > 0:
            return {"y": 2.0 * u["u"]}
        return {"y": -3.0 * u["u"]}


class Table(Block):
    """y = a table lookup of u, called opaquely (not traced into)."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        return {"y": opaque(lambda v: np.interp(v, [0.0, 1.0, 3.0], [0.0, 2.0, 3.0]), u["u"], size=1,
                            label="table")}


def pendulum_loop():
    """pendulum -> Cubic(angle) -> Gain(-k) -> Sum with rate -> pendulum.u: a feedthrough chain of three."""
    d = Diagram()
    d.add("pend", Pendulum())
    d.add("cubic", Cubic(0.5))
    d.add("gain", Gain(-2.0))
    d.add("sum", Sum("++"))
    d.connect("pend.angle", "cubic.u")
    d.connect("cubic.y", "gain.u")
    d.connect("gain.y", "sum.u0")
    d.connect("pend.rate", "sum.u1")
    d.connect("sum.y", "pend.u")
    return d


def pendulum_jacobian(x, t, g_over_l=9.81, c=0.3, a=0.5, k=-2.0):
    """By hand: u = k (a θ³ + t) + ω."""
    th, om = x
    return np.array([[0.0, 1.0], [-g_over_l * np.cos(th) + 3 * k * a * th**2, -c + 1.0]])


def test_jacobian_is_exact_through_a_feedthrough_chain():
    system = compile(pendulum_loop())
    assert system.jacobian_kind == "exact"
    assert all(m == "traced" for hooks in system.jacobian_methods().values() for m in hooks.values())
    for x, t in [(np.array([0.4, -1.2]), 0.3), (np.array([-2.0, 3.0]), 5.0)]:
        np.testing.assert_allclose(system.jacobian(t, x), pendulum_jacobian(x, t), rtol=1e-15, atol=0)


def test_param_jacobian_by_hand():
    system = compile(pendulum_loop())
    x, t = np.array([0.4, -1.2]), 0.7
    names = system.param_names
    assert names == ["pend.g_over_l", "pend.c", "cubic.a", "gain.k"]
    Jp = system.param_jacobian(t, x)
    th, om = x
    want = np.zeros((2, 4))
    want[1] = [-np.sin(th), -om, -2.0 * th**3, 0.5 * th**3 + t]
    np.testing.assert_allclose(Jp, want, rtol=1e-15, atol=0)


def test_sparsity_is_structural_and_exact():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("i1", Integrator())
    d.add("i2", Integrator())
    d.add("i3", Integrator())
    d.add("prod", Product("**"))
    d.connect("c.y", "i1.u")
    d.connect("i1.y", "prod.u0")
    d.connect("i2.y", "prod.u1")
    d.connect("prod.y", "i2.u")
    d.connect("i2.y", "i3.u")
    system = compile(d)
    pattern = system.jacobian_sparsity().toarray()
    np.testing.assert_array_equal(pattern, [[0, 0, 0], [1, 1, 0], [0, 1, 0]])
    x = np.array([2.0, 3.0, 5.0])
    np.testing.assert_array_equal(system.jacobian(0.0, x), [[0, 0, 0], [3.0, 2.0, 0], [0, 1.0, 0]])


def test_two_inputs_from_one_signal_add_up():
    d = Diagram()
    d.add("i", Integrator(initial=1.0))
    d.add("sq", Product("**"))
    d.add("neg", Gain(-1.0))
    d.connect("i.y", "sq.u0")
    d.connect("i.y", "sq.u1")
    d.connect("sq.y", "neg.u")
    d.connect("neg.y", "i.u")
    system = compile(d)               # x' = -x²: J = -2x
    assert system.jacobian(0.0, np.array([1.5]))[0, 0] == -3.0


def test_a_block_that_does_not_trace_is_differenced():
    d = Diagram()
    d.add("i", Integrator())
    d.add("b", Branchy())
    d.connect("i.y", "b.u")
    d.connect("b.y", "i.u")
    system = compile(d)
    assert system.jacobian_methods()["b"] == {"output": "differences"}
    assert system.jacobian_methods()["i"]["deriv"] == "traced"
    assert system.jacobian_kind == "differences"
    np.testing.assert_allclose(system.jacobian(0.0, np.array([0.5])), [[2.0]], rtol=1e-12)
    np.testing.assert_allclose(system.jacobian(0.0, np.array([-0.5])), [[-3.0]], rtol=1e-12)


def test_an_opaque_call_is_differenced_alone():
    d = Diagram()
    d.add("i", Integrator(initial=0.5))
    d.add("tab", Table())
    d.add("g", Gain(-3.0))
    d.connect("i.y", "tab.u")
    d.connect("tab.y", "g.u")
    d.connect("g.y", "i.u")
    system = compile(d)                       # x' = -3 table(x): slope 2 below 1, 1/2 above
    assert system.jacobian_methods()["tab"] == {"output": "traced, opaque calls by differences"}
    assert system.jacobian_methods()["g"] == {"output": "traced"}
    assert system.jacobian_kind == "exact"
    np.testing.assert_allclose(system.jacobian(0.0, np.array([0.5])), [[-6.0]], rtol=1e-9)
    np.testing.assert_allclose(system.jacobian(0.0, np.array([2.0])), [[-1.5]], rtol=1e-9)


def test_linear_diagram_has_a_constant_jacobian():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("i", Integrator())
    d.add("g", Gain(-4.0))
    d.add("s", Sum("+-"))
    d.connect("c.y", "s.u0")
    d.connect("g.y", "s.u1")
    d.connect("s.y", "i.u")
    d.connect("i.y", "g.u")
    system = compile(d)
    assert system.jacobian_kind == "constant"
    assert system.jacobian(0.0, np.array([3.0]))[0, 0] == 4.0


def lag_chain(n):
    d = Diagram()
    d.add("c", Constant(1.0))
    prev = "c.y"
    for i in range(n):
        d.add(f"i{i}", Integrator())
        d.add(f"g{i}", Gain(-1.0))
        d.add(f"s{i}", Sum("++"))
        d.connect(prev, f"s{i}.u0")
        d.connect(f"g{i}.y", f"s{i}.u1")
        d.connect(f"s{i}.y", f"i{i}.u")
        d.connect(f"i{i}.y", f"g{i}.u")
        prev = f"i{i}.y"
    return d


def test_sparse_above_the_dense_limit_and_on_request():
    from blockflow.runtime.jacobian import DENSE_UP_TO

    small = compile(lag_chain(3))
    assert isinstance(small.jacobian(0.0, small.x0), np.ndarray)
    assert sp.issparse(small.jacobian(0.0, small.x0, sparse=True))
    big = compile(lag_chain(DENSE_UP_TO + 1))
    J = big.jacobian(0.0, big.x0)
    assert sp.issparse(J) and J.shape == (DENSE_UP_TO + 1,) * 2
    want = sp.diags([-np.ones(DENSE_UP_TO + 1), np.ones(DENSE_UP_TO)], [0, -1])
    assert abs(J - want).max() == 0.0
    assert J.nnz == 2 * DENSE_UP_TO + 1


def test_discrete_states_have_no_rows_or_columns():
    d = Diagram()
    d.add("i", Integrator(initial=1.0))
    d.add("z", UnitDelay(period=0.1))
    d.add("g", Gain(-2.0))
    d.connect("i.y", "z.u")
    d.connect("z.y", "g.u")
    d.connect("g.y", "i.u")
    system = compile(d)
    J = system.jacobian(0.0, np.array([1.0, 0.5]), held=np.array([0.5]))
    # The held output of the delay is a constant between hits: nothing depends on a state.
    np.testing.assert_array_equal(J, np.zeros((2, 2)))


def test_bad_calls_are_named():
    system = compile(pendulum_loop())
    with pytest.raises(BlockflowError, match=r"x got shape \(3,\), expected \(2,\)"):
        system.jacobian(0.0, np.zeros(3))
    with pytest.raises(BlockflowError, match="expected one time"):
        system.jacobian(np.zeros(2), np.zeros(2))
    batch = system.with_params({"gain.k": np.array([1.0, 2.0])})
    with pytest.raises(BlockflowError, match=r"expected \(2, 2\); the system is a batch of 2 variants"):
        batch.jacobian(0.0, np.zeros(2))


def test_a_batch_of_variants_is_block_diagonal_interleaved():
    system = compile(pendulum_loop())
    ks, gs = np.array([-2.0, -0.5, 1.5]), np.array([9.81, 4.0, 1.0])
    batch = system.with_params({"gain.k": ks, "pend.g_over_l": gs})
    x = np.array([[0.4, -1.0, 2.0], [-1.2, 0.3, 0.0]])          # (n, B)
    J = batch.jacobian(0.7, x)
    assert J.shape == (6, 6)
    for b in range(3):
        rows = np.arange(2) * 3 + b
        np.testing.assert_allclose(J[np.ix_(rows, rows)], pendulum_jacobian(x[:, b], 0.7, g_over_l=gs[b], k=ks[b]),
                                   rtol=1e-15, atol=0)
    off = J.copy()
    for b in range(3):
        off[np.ix_(np.arange(2) * 3 + b, np.arange(2) * 3 + b)] = 0.0
    assert not off.any()
    Jp = batch.param_jacobian(0.7, x)
    assert Jp.shape == (6, 12)
    np.testing.assert_allclose(Jp[1 * 3 + 2, 3 * 3 + 2], 0.5 * x[0, 2] ** 3 + 0.7, rtol=1e-15)   # d θ'/d k, variant 2
