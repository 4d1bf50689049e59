"""derivatives(): every operation against a high-order finite difference in extended precision."""

import math

import numpy as np
import pytest

from blockflow.compiler import graph
from blockflow.compiler.derivative import FLAT, derivatives
from blockflow.compiler.graph import OPS, Opaque, apply, const, sym
from blockflow.errors import GraphError

# The reference: a 5-point central difference in long double (64-bit mantissa, eps 1.1e-19), step
# eps**(1/5) max(1, |a|): truncation ~h**4 |f^(5)| / 30 and rounding ~eps |f| / h, both below 1e-14
# relative for the domains below, so rtol 1e-11 leaves room only for float64 rounding of the derivative.
LONG = np.finfo(np.longdouble).eps < 1e-18
pytestmark = pytest.mark.skipif(not LONG, reason="the reference needs an extended-precision long double")
RTOL, ATOL = 1e-11, 1e-13

X, Y = sym("x", 0), sym("x", 1)
U = lambda lo, hi: (lambda rng, n: rng.uniform(lo, hi, n))          # noqa: E731
AWAY0 = lambda rng, n: rng.choice([-1.0, 1.0], n) * rng.uniform(0.2, 3, n)   # noqa: E731

#: Per operation: a sampler of each argument, points away from kinks and poles (so the stencil is smooth).
DOMAINS = {
    "add": (U(-3, 3), U(-3, 3)), "subtract": (U(-3, 3), U(-3, 3)), "multiply": (U(-3, 3), U(-3, 3)),
    "divide": (U(-3, 3), U(0.5, 3)), "power": (U(0.5, 3), U(-2.5, 2.5)),
    "fmod": (U(5.1, 5.9), U(2.0, 2.5)), "remainder": (U(-5.9, -5.1), U(2.0, 2.5)),
    "maximum": (U(-3, -0.1), U(0.1, 3)), "minimum": (U(-3, -0.1), U(0.1, 3)),
    "fmax": (U(0.1, 3), U(-3, -0.1)), "fmin": (U(0.1, 3), U(-3, -0.1)),
    "arctan2": (U(-3, 3), U(0.5, 3)), "hypot": (U(-3, 3), U(0.5, 3)),
    "copysign": (U(-3, 3), U(-3, 3)), "heaviside": (U(-3, 3), U(-3, 3)),
    "negative": (U(-3, 3),), "positive": (U(-3, 3),), "absolute": (AWAY0,), "sqrt": (U(0.2, 5),),
    "square": (U(-3, 3),), "cbrt": (AWAY0,), "reciprocal": (U(0.3, 3),), "exp": (U(-3, 3),),
    "exp2": (U(-3, 3),), "expm1": (U(-3, 3),), "log": (U(0.2, 5),), "log2": (U(0.2, 5),),
    "log10": (U(0.2, 5),), "log1p": (U(-0.8, 5),), "sin": (U(-3, 3),), "cos": (U(-3, 3),),
    "tan": (U(-1.3, 1.3),), "arcsin": (U(-0.9, 0.9),), "arccos": (U(-0.9, 0.9),), "arctan": (U(-3, 3),),
    "sinh": (U(-3, 3),), "cosh": (U(-3, 3),), "tanh": (U(-3, 3),), "arcsinh": (U(-3, 3),),
    "arccosh": (U(1.2, 5),), "arctanh": (U(-0.9, 0.9),), "deg2rad": (U(-3, 3),), "rad2deg": (U(-3, 3),),
}


def stencil(f, a):
    """d f / d a at ``a`` (long double arrays), 5-point central difference."""
    h = np.finfo(np.longdouble).eps ** (np.longdouble(1) / 5) * np.maximum(1, np.abs(a))
    return (8 * (f(a + h) - f(a - h)) - (f(a + 2 * h) - f(a - 2 * h))) / (12 * h)


def test_every_operation_has_a_domain_or_is_flat():
    assert set(OPS) - {"where"} == set(DOMAINS) | (FLAT - {"where"})


@pytest.mark.parametrize("op", sorted(DOMAINS))
def test_operation_against_finite_differences(op):
    rng = np.random.default_rng(abs(hash(op)) % 2**32)
    arity, fn = OPS[op]
    leaves = [X, Y][:arity]
    vals = [s(rng, 40) for s in DOMAINS[op]]
    node = apply(op, *leaves)
    (d,) = derivatives([node], [leaf.value for leaf in leaves])
    for k, leaf in enumerate(leaves):
        ld = [np.asarray(v, dtype=np.longdouble) for v in vals]

        def f(a, k=k, ld=ld):
            return fn(*ld[:k], a, *ld[k + 1:])
        ref = stencil(f, ld[k]).astype(float)
        got = graph.evaluate([d.get(leaf.value, const(0.0))], {n.value: v for n, v in zip(leaves, vals, strict=True)})[0]
        np.testing.assert_allclose(np.broadcast_to(got, ref.shape), ref, rtol=RTOL, atol=ATOL, err_msg=f"d {op} / d arg {k}")
    if op in ("copysign", "heaviside"):         # piecewise constant in one argument: a structural zero
        assert list(d) == [Y.value if op == "heaviside" else X.value]


@pytest.mark.parametrize("op", sorted(FLAT))
def test_piecewise_constant_operations_have_no_derivative(op):
    arity = OPS[op][0]
    assert derivatives([apply(op, *[X, Y][:arity])], [X.value, Y.value]) == [{}]


def test_where_selects_the_tangents():
    c = apply("greater", X, Y)
    node = apply("where", c, apply("square", X), apply("multiply", 3.0, Y))
    (d,) = derivatives([node], [X.value, Y.value])
    x, y = np.array([2.0, -1.0]), np.array([1.0, 0.5])
    dx, dy = graph.evaluate([d[X.value], d[Y.value]], {X.value: x, Y.value: y})
    assert np.array_equal(dx, [4.0, 0.0]) and np.array_equal(dy, [0.0, 3.0])
    inf_branch = apply("where", apply("greater", X, 0.0), X, apply("log", X))   # the log side: -inf at 0
    (e,) = derivatives([inf_branch], [X.value])
    assert graph.evaluate([e[X.value]], {X.value: 1.0})[0] == 1.0


def test_maximum_tie_follows_numpy():
    (d,) = derivatives([apply("maximum", X, Y)], [X.value, Y.value])
    dx, dy = graph.evaluate([d[X.value], d[Y.value]], {X.value: 1.0, Y.value: 1.0})
    assert (dx, dy) == (0.0, 1.0)        # np.maximum(a, a) returns its second argument
    (d,) = derivatives([apply("fmax", X, Y)], [X.value, Y.value])
    dx, dy = graph.evaluate([d[X.value], d[Y.value]], {X.value: 2.0, Y.value: np.nan})
    assert (dx, dy) == (1.0, 0.0)        # fmax ignores the NaN: the derivative is the other side's


def test_constant_exponent_with_a_negative_base():
    (d,) = derivatives([apply("power", X, 3.0)], [X.value])
    assert graph.evaluate([d[X.value]], {X.value: -2.0})[0] == 12.0


def test_chain_through_shared_subexpressions():
    s = apply("sin", apply("multiply", X, Y))
    y = apply("add", apply("multiply", s, s), apply("divide", apply("exp", s), apply("add", 1.0, apply("square", Y))))
    (d,) = derivatives([y], [X.value, Y.value])
    rng = np.random.default_rng(3)
    x0, y0 = rng.uniform(-2, 2, 30), rng.uniform(-2, 2, 30)

    def f(x, yy):
        s = np.sin(x * yy)
        return s * s + np.exp(s) / (1 + yy * yy)
    ld = lambda v: np.asarray(v, dtype=np.longdouble)           # noqa: E731
    got = graph.evaluate([d[X.value], d[Y.value]], {X.value: x0, Y.value: y0})
    np.testing.assert_allclose(got[0], stencil(lambda a: f(a, ld(y0)), ld(x0)).astype(float), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got[1], stencil(lambda a: f(ld(x0), a), ld(y0)).astype(float), rtol=RTOL, atol=ATOL)


def test_derivative_graph_grows_linearly():
    y = apply("add", X, 0.5)
    for _ in range(40):                 # y = y * y + x, 40 times: a tree of 2**40 paths
        y = apply("add", apply("multiply", y, y), X)
    (d,) = derivatives([y], [X.value])
    assert len(graph.order([d[X.value]])) < 10 * 40


def test_deep_chain():
    y = X
    for _ in range(5000):                   # no recursion: a chain deeper than Python's stack
        y = apply("sin", y)
    (d,) = derivatives([y], [X.value])
    assert len(graph.order([d[X.value]])) < 4 * 5000


def test_structural_zeros_are_absent():
    k, u = sym("p", "k", 0), sym("u", "u", 0)
    y = apply("add", X, apply("multiply", k, u))
    (d,) = derivatives([y], [X.value, Y.value, u.value, k.value])
    assert d == {X.value: const(1.0), u.value: k, k.value: u}
    assert list(d) == [X.value, u.value, k.value]           # in the order of wrt
    (e,) = derivatives([apply("subtract", apply("multiply", 2.0, X), apply("multiply", 2.0, X))], [X.value])
    assert e == {}                                          # 2 - 2 folds to 0: no entry


def test_opaque_call_by_central_differences():
    def f(a, b):
        return [np.sin(a) * b, a ** 2 + np.exp(b)]
    items = graph.call(Opaque(f, 2, "f"), [X, apply("multiply", 2.0, Y)])
    d = derivatives(items, [X.value, Y.value])
    x0, y0 = np.array([0.3, -1.2, 2.0]), np.array([0.7, 0.1, -0.4])
    got = graph.evaluate([d[0][X.value], d[0][Y.value], d[1][X.value], d[1][Y.value]], {X.value: x0, Y.value: y0})
    b = 2 * y0
    want = [np.cos(x0) * b, 2 * np.sin(x0), 2 * x0, 2 * np.exp(b)]
    for g, w in zip(got, want, strict=True):        # the documented accuracy: ~4e-11 (|f| + |f'''|) max(1,|a|)^2
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9)
    only_x = derivatives(items, [X.value])            # only the argument asked for is differentiated
    call = only_x[0][X.value]
    assert all(n.value.size == 2 for n in graph.order([call]) if n.op == "call")


def test_bad_arguments():
    with pytest.raises(GraphError, match=r"outputs\[0\] is str"):
        derivatives(["x"], [X.value])
    with pytest.raises(GraphError, match="wrt holds 'x'"):
        derivatives([X], ["x"])


def test_constants_of_the_rules_are_exact():
    (d,) = derivatives([apply("log2", X)], [X.value])
    assert graph.evaluate([d[X.value]], {X.value: 1.0})[0] == 1.0 / math.log(2.0)
