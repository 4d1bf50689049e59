"""affine(): outputs as M v + c with coefficient nodes, on graphs built by hand."""

import numpy as np
import pytest

from blockflow.compiler import graph
from blockflow.compiler.affine import Affine, affine, affine_values
from blockflow.compiler.graph import apply, const, sym
from blockflow.errors import GraphError


def state_space(n_out=2, n_x=3, n_u=2):
    """y = C x + D u with symbolic C, D, summed left to right as a traced matmul does."""
    ys = []
    for i in range(n_out):
        acc = const(0.0)
        for j in range(n_x):
            acc = apply("add", acc, apply("multiply", sym("p", "C", i * n_x + j), sym("x", j)))
        for j in range(n_u):
            acc = apply("add", acc, apply("multiply", sym("p", "D", i * n_u + j), sym("u", "u", j)))
        ys.append(acc)
    return ys


def test_state_space_coefficients_are_the_entries():
    ys = state_space()
    a = affine(ys)
    assert isinstance(a, Affine)
    for i in range(2):
        assert set(a.terms[i]) == {("x", 0), ("x", 1), ("x", 2), ("u", "u", 0), ("u", "u", 1)}
        for j in range(3):
            assert a.terms[i][("x", j)] is sym("p", "C", i * 3 + j)      # the entry itself, not a product
        for j in range(2):
            assert a.terms[i][("u", "u", j)] is sym("p", "D", i * 2 + j)
        assert a.offset[i] is const(0.0)


def test_state_space_values_and_batch():
    rng = np.random.default_rng(1)
    ys = state_space()
    a = affine(ys)
    C, D = rng.normal(size=(2, 3)), rng.normal(size=(2, 2))
    p = {("p", "C", k): C.flat[k] for k in range(6)} | {("p", "D", k): D.flat[k] for k in range(4)}
    cols = [("x", 0), ("x", 1), ("x", 2), ("u", "u", 0), ("u", "u", 1)]
    M, c = affine_values(a, p, cols)
    assert np.array_equal(M, np.hstack([C, D])) and np.array_equal(c, np.zeros(2))
    v = rng.normal(size=5)
    y = graph.evaluate(ys, {**p, **dict(zip(cols, v, strict=True))})
    for i in range(2):                  # the same float operations in the same order: bit for bit
        acc = 0.0
        for j in range(5):
            acc = acc + M[i, j] * v[j]
        assert acc + c[i] == y[i]
    B = 4                               # a parameter batch: (rows, columns, B)
    Cb = rng.normal(size=(2, 3, B))
    pb = {**p, **{("p", "C", k): Cb.reshape(6, B)[k] for k in range(6)}}
    Mb, cb = affine_values(a, pb, cols)
    assert Mb.shape == (2, 5, B) and cb.shape == (2, B)
    assert np.array_equal(Mb[:, :3], Cb) and np.array_equal(Mb[:, 3:], np.broadcast_to(D[..., None], (2, 2, B)))


def test_sum_with_signs_and_cancellation():
    u1, u2, u3 = (sym("u", f"u{k}", 0) for k in (1, 2, 3))
    y = apply("add", apply("subtract", u1, u2), u3)
    z = apply("subtract", apply("negative", u1), apply("multiply", sym("p", "k", 0), u2))
    w = apply("add", apply("subtract", u1, u1), u2)        # u1 - u1 + u2: u1 is a structural zero
    a = affine([y, z, w])
    assert a.terms[0] == {u1.value: const(1.0), u2.value: const(-1.0), u3.value: const(1.0)}
    assert a.terms[1] == {u1.value: const(-1.0), u2.value: apply("negative", sym("p", "k", 0))}
    assert a.terms[2] == {u2.value: const(1.0)}
    M, c = affine_values(a, {("p", "k", 0): 2.5}, [u1.value, u2.value, u3.value])
    assert np.array_equal(M, [[1, -1, 1], [-1, -2.5, 0], [0, 1, 0]])
    assert a.columns() == [u1.value, u2.value, u3.value]
    assert np.array_equal(affine_values(a, {("p", "k", 0): 2.5})[0], M)     # default: a.columns()


def test_gain_chain_keeps_factor_order():
    k1, k2, k3 = (sym("p", f"k{i}", 0) for i in (1, 2, 3))
    u = sym("u", "u", 0)
    y = apply("multiply", k3, apply("multiply", k2, apply("multiply", k1, u)))
    z = apply("multiply", apply("multiply", k1, u), k2)            # (k1 u) k2: coefficient k1 * k2
    q = apply("divide", apply("multiply", k1, u), k2)              # (k1 u) / k2: coefficient k1 / k2
    a = affine([y, z, q])
    assert a.terms[0][u.value] is apply("multiply", k3, apply("multiply", k2, k1))
    assert a.terms[1][u.value] is apply("multiply", k1, k2)
    assert a.terms[2][u.value] is apply("divide", k1, k2)


def test_offsets_are_the_free_nodes():
    k, b = sym("p", "k", 0), sym("p", "b", 0)
    x = sym("x", 0)
    y = apply("add", apply("add", apply("multiply", k, x), b), const(3.0))
    only_p = apply("sin", k)
    a = affine([y, only_p])
    assert a.terms[0] == {("x", 0): k}
    assert a.offset[0] is apply("add", b, const(3.0))
    assert a.terms[1] == {} and a.offset[1] is only_p       # a free node is its own offset
    M, c = affine_values(a, {("p", "k", 0): 2.0, ("p", "b", 0): 0.5}, [("x", 0)])
    assert np.array_equal(M, [[2.0], [0.0]]) and np.array_equal(c, [3.5, np.sin(2.0)])


def test_where_on_a_parameter_selects_coefficients():
    x, k = sym("x", 0), sym("p", "k", 0)
    y = apply("where", apply("greater", k, 0.0), x, apply("multiply", 2.0, x))
    a = affine([y])
    M, _ = affine_values(a, {("p", "k", 0): np.array([1.0, -1.0])}, [("x", 0)])
    assert np.array_equal(M, [[[1.0, 2.0]]])


@pytest.mark.parametrize("make", [
    lambda x, u, k: apply("multiply", x, x),
    lambda x, u, k: apply("multiply", x, u),
    lambda x, u, k: apply("sin", x),
    lambda x, u, k: apply("where", apply("greater", x, 0.0), x, 0.0),
    lambda x, u, k: apply("less", x, k),
    lambda x, u, k: apply("multiply", sym("t"), x),
    lambda x, u, k: apply("add", sym("t"), x),
    lambda x, u, k: apply("divide", k, x),
    lambda x, u, k: apply("divide", x, apply("add", x, 1.0)),
    lambda x, u, k: graph.call(graph.Opaque(lambda a: [a], 1, "f"), [x])[0],
    lambda x, u, k: apply("absolute", apply("add", x, u)),
])
def test_not_affine(make):
    x, u, k = sym("x", 0), sym("u", "u", 0), sym("p", "k", 0)
    y = make(x, u, k)
    assert affine([apply("add", x, 1.0), y]) is None


def test_time_as_a_variable_and_calls_of_parameters():
    t, k = sym("t"), sym("p", "k", 0)
    y = apply("add", apply("multiply", k, t), sym("x", 0))
    assert affine([y]) is None
    a = affine([y], variables=("t", "x"))
    assert a.terms[0] == {("t",): k, ("x", 0): const(1.0)}
    (g,) = graph.call(graph.Opaque(lambda v: [2 * v], 1, "g"), [k])
    b = affine([apply("multiply", g, sym("x", 0))])          # a call of parameters is a coefficient
    assert b.terms[0] == {("x", 0): g}


def test_deep_graphs():
    y, k = sym("x", 0), sym("p", "k", 0)
    for i in range(5000):                   # no recursion: a chain deeper than Python's stack
        y = apply("add", apply("multiply", k, y), sym("u", "u", i % 3))
    a = affine([y])
    assert set(a.terms[0]) == {("x", 0), ("u", "u", 0), ("u", "u", 1), ("u", "u", 2)}


def test_bad_arguments():
    with pytest.raises(GraphError, match=r"outputs\[1\] is float"):
        affine([sym("x", 0), 1.5])
    with pytest.raises(GraphError, match="sequence of leaf kinds"):
        affine([sym("x", 0)], variables="xu")
    with pytest.raises(GraphError, match="both variable and fixed"):
        affine([sym("x", 0)], variables=("x", "p"))
    a = affine([apply("multiply", sym("p", "k", 0), sym("x", 0))])
    with pytest.raises(GraphError, match=r"\('x', 0\)\] have coefficients but are not columns"):
        affine_values(a, {("p", "k", 0): 1.0}, [("x", 1)])
    with pytest.raises(GraphError, match=r"no value for the leaf \('p', 'k', 0\)"):
        affine_values(a, {}, [("x", 0)])
    with pytest.raises(GraphError, match="repeat"):
        affine_values(a, {("p", "k", 0): 1.0}, [("x", 0), ("x", 0)])
