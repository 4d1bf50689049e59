"""Numpy on traced arrays: every rule's graph computes what numpy computes on floats, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blockflow.compiler import traced_functions  # noqa: F401 (the rules)
from blockflow.compiler.graph import NotTraceable, evaluate, sym
from blockflow.compiler.traced_array import Traced, objects, traced_array

RNG = np.random.default_rng(7)

#: name -> a function of (a (5,), b (5,), M (3, 4), v (200,)) written as a block method would be.
CASES = {
    "concatenate": lambda a, b, M, v: np.concatenate([a[:2], np.zeros(2), b[3:]]),
    "stack": lambda a, b, M, v: np.stack([a, b * 2.0], axis=1),
    "hstack": lambda a, b, M, v: np.hstack([a, 1.5]),
    "vstack": lambda a, b, M, v: np.vstack([a, b]),
    "column_stack": lambda a, b, M, v: np.column_stack([a, b]),
    "atleast": lambda a, b, M, v: np.atleast_2d(a[0]) + np.atleast_1d(b[1]),
    "broadcast_to": lambda a, b, M, v: np.broadcast_to(a[0], (5,)) + np.broadcast_arrays(a, b[0])[1],
    "reshape": lambda a, b, M, v: np.reshape(M, (4, 3)) + M.reshape(2, 6).reshape(4, 3) + np.ravel(M)[:3],
    "squeeze": lambda a, b, M, v: np.squeeze(np.expand_dims(a, 0)) + a[:, np.newaxis].ravel(),
    "transpose": lambda a, b, M, v: np.transpose(M) + M.T + np.moveaxis(M, 0, 1) + np.swapaxes(M, 0, 1),
    "like": lambda a, b, M, v: (np.zeros_like(a), np.ones_like(M), np.full_like(a, b[0]), np.zeros_like(M[0])),
    "copy": lambda a, b, M, v: np.copy(a) + a.copy(),
    "item assignment": lambda a, b, M, v: _assign(a, b, M),
    "abs sign": lambda a, b, M, v: np.abs(a) + abs(b) + np.sign(a - b) + np.absolute(a),
    "minimum maximum": lambda a, b, M, v: np.minimum(a, b) + np.maximum(a, 0.3) + np.fmin(b, a),
    "where clip": lambda a, b, M, v: np.where(a > b, a, b) + np.clip(a, -0.5, 0.5) + a.clip(min=0.0),
    "select": lambda a, b, M, v: np.select([a > 1, a < -1], [a, -a], default=b),
    "any all": lambda a, b, M, v: np.where(np.any(a > 1.0), 1.0, 0.0) + np.where((b > -1).all(), 2.0, 0.0),
    "any all axis": lambda a, b, M, v: np.any(M > 0, axis=1) + np.all(M > -1, axis=0)[:3],
    "sum": lambda a, b, M, v: (np.sum(a), np.sum(M, axis=0), np.sum(M, axis=1, keepdims=True), M.sum(),
                               np.sum(a, initial=1.0)),
    "pairwise sum": lambda a, b, M, v: (np.sum(v), np.sum(v[:20]), np.sum(v[:9]), v[:131].sum(), np.sum(v[:8])),
    "mean": lambda a, b, M, v: (np.mean(a), np.mean(M, axis=1), M.mean(axis=0), np.mean(v)),
    "prod": lambda a, b, M, v: (np.prod(a), np.prod(M, axis=0), a.prod()),
    "max min": lambda a, b, M, v: (np.max(a), np.min(M, axis=1), np.amax(M), a.max(), b.min()),
    "cumsum cumprod": lambda a, b, M, v: (np.cumsum(a), np.cumsum(M, axis=1), np.cumprod(b), a.cumsum()),
    "diff": lambda a, b, M, v: (np.diff(a), np.diff(M, axis=0), np.diff(a, n=2), np.diff(a, prepend=0.0)),
    "dot of vectors": lambda a, b, M, v: (np.dot(a, b), a.dot(b), np.dot(2.0, a), np.inner(a, b), a[:4] @ b[:4]),
    "outer": lambda a, b, M, v: np.outer(a, b[:2]),
    "tile repeat flip": lambda a, b, M, v: (np.tile(a, 2), np.repeat(b, 2), np.flip(a), np.roll(a, 2)),
    "take": lambda a, b, M, v: (np.take(a, [0, 2, 4]), a[[1, 3]], a[np.array([True, False, True, False, True])]),
    "diag triu": lambda a, b, M, v: (np.diag(a), np.triu(M), np.tril(M), np.diagonal(M)),
    "split": lambda a, b, M, v: tuple(np.split(a[:4], 2)) + tuple(np.array_split(b, 3)),
    "append pad": lambda a, b, M, v: (np.append(a, b[:1]), np.pad(a, 1), np.insert(a, 1, b[0])),
    "round": lambda a, b, M, v: (np.round(a * 10), np.round(a, 2), np.round(a * 100, -1), np.around(b, 1)),
    "power": lambda a, b, M, v: (a ** 2, np.abs(a) ** 0.5, (a + 3) ** -1, np.abs(b) ** 3, 2.0 ** a,
                                 np.power(np.abs(a), 0.5), np.power(a, 2)),
    "operators": lambda a, b, M, v: (a + b, a - 1, 2 - a, a * b, a / b, 1 / b, a // b, a % b, -a, +a,
                                     a < b, a <= b, a > b, a >= b, a == b, a != b, (a > 0) & (b > 0),
                                     (a > 0) | (b > 0), (a > 0) ^ (b > 0), ~(a > 0)),
    "in place on a copy": lambda a, b, M, v: _in_place(a, b),
    "norm": lambda a, b, M, v: (np.linalg.norm(a), np.linalg.norm(M, axis=1)),
    "math": lambda a, b, M, v: (math.floor(a[0]), math.ceil(a[1]), math.trunc(a[2]), round(a[3])),
    "iterate": lambda a, b, M, v: np.stack([x * 2.0 for x in a]) + sum(b[k] for k in range(5)),
    "lost subclass": lambda a, b, M, v: np.sin(np.asarray(a)) * 2.0 + np.array([a[0], 1.0, b[0], 2.0, 0.0]),
    "shapes": lambda a, b, M, v: np.full(np.shape(M), float(np.ndim(a) + np.size(M) + M.shape[0] + len(a))),
}


#: Products of matrices: numpy's float versions run through BLAS or SIMD loops (fused multiply-adds,
#: blocked orders), so the graph (a0*b0 + a1*b1 + ..., in order) equals them to rounding only.
PRODUCTS = {
    "dot": lambda a, b, M: (np.dot(M, a[:4]), np.dot(M.T, M), np.dot(a[:3], M)),
    "matmul": lambda a, b, M: (M @ a[:4], a[:3] @ M, M.T @ M),
    "einsum": lambda a, b, M: np.einsum("ij,j->i", M, a[:4]),
    "vdot": lambda a, b, M: np.vdot(M, M),
}


def _assign(a, b, M):
    y = np.zeros_like(a)
    y[0] = b[0]
    y[1:3] = a[3:]
    y[4] = 7.0
    N = M.copy()
    N[:, 1] = a[:3]
    N[N.shape[0] - 1] = 0.5
    return y, N


def _in_place(a, b):
    y = a.copy()
    y += b
    y *= 2.0
    y[1] -= 1.0
    y **= 2
    np.add(y, b, out=y)
    return y


def _as_list(result):
    return list(result) if isinstance(result, (tuple, list)) else [result]


@pytest.mark.parametrize("name", list(CASES))
def test_rule_computes_what_numpy_computes(name):
    shapes = {"a": (5,), "b": (5,), "M": (3, 4), "v": (200,)}
    traced = {k: traced_array([sym("p", k, i) for i in range(math.prod(s))], s, label=f"p[{k!r}]",
                              writeable=False) for k, s in shapes.items()}
    got = _as_list(CASES[name](*traced.values()))
    for _ in range(10):
        floats = {k: RNG.standard_normal(s) * RNG.choice([1e-3, 1.0, 1e3]) for k, s in shapes.items()}
        values = {("p", k, i): v for k, arr in floats.items() for i, v in enumerate(arr.reshape(-1))}
        with np.errstate(all="ignore"):
            expected = _as_list(CASES[name](*floats.values()))
        assert len(got) == len(expected)
        for g, e in zip(got, expected, strict=True):
            nodes = objects(g)
            e = np.asarray(e, dtype=float)
            assert nodes.shape == e.shape
            out = np.array(evaluate(list(nodes.reshape(-1)), values), dtype=float).reshape(e.shape)
            assert np.array_equal(out, e, equal_nan=True), (name, out, e)


@pytest.mark.parametrize("name", list(PRODUCTS))
def test_products_are_sums_of_products_in_order(name):
    shapes = {"a": (5,), "b": (5,), "M": (3, 4)}
    traced = {k: traced_array([sym("p", k, i) for i in range(math.prod(s))], s) for k, s in shapes.items()}
    got = _as_list(PRODUCTS[name](*traced.values()))
    for _ in range(10):
        floats = {k: RNG.standard_normal(s) for k, s in shapes.items()}
        values = {("p", k, i): v for k, arr in floats.items() for i, v in enumerate(arr.reshape(-1))}
        expected = _as_list(PRODUCTS[name](*floats.values()))
        magnitude = _as_list(PRODUCTS[name](*(np.abs(f) for f in floats.values())))
        for g, e, m in zip(got, expected, magnitude, strict=True):
            nodes = objects(g)
            out = np.array(evaluate(list(nodes.reshape(-1)), values)).reshape(np.shape(e))
            assert np.all(np.abs(out - e) <= 12 * np.finfo(float).eps * m)        # 12 >= 3 * the longest sum
    # the order itself: (M @ a)[0] is ((M00 a0 + M01 a1) + M02 a2) + M03 a3
    first = objects(M_at_a := traced["M"] @ traced["a"][:4])[0]
    assert str(first) == ("add(add(add(multiply(p['M'][0], p['a'][0]), multiply(p['M'][1], p['a'][1])), "
                          "multiply(p['M'][2], p['a'][2])), multiply(p['M'][3], p['a'][3]))")
    assert M_at_a.shape == (3,)


def test_empty_like_is_zeros():
    x = traced_array([sym("x", i) for i in range(3)])
    assert [n.value for n in objects(np.empty_like(x))] == [0.0, 0.0, 0.0]


def test_results_are_traced_arrays_and_elements_zero_d():
    x = traced_array([sym("x", i) for i in range(3)])
    assert isinstance(x[0], Traced) and x[0].shape == ()
    assert isinstance(np.sum(x), Traced) and isinstance(np.concatenate([x, x]), Traced)
    assert isinstance(np.broadcast_arrays(x, 1.0)[1], Traced)
    assert "x[0]" in repr(x) and "Traced(" in repr(x)


@pytest.mark.parametrize("call, reason", [
    (lambda x: np.sort(x), "np.sort"), (lambda x: np.argmax(x), "np.argmax"),
    (lambda x: np.interp(x, [0, 1], [1, 2]), "np.interp"), (lambda x: np.isclose(x, 0), "np.isclose"),
    (lambda x: np.linalg.solve(np.eye(3), x), "np.linalg.solve"), (lambda x: np.convolve(x, x), "np.convolve"),
    (lambda x: np.where(x > 0), "one argument"), (lambda x: np.logaddexp(x, x), "np.logaddexp"),
    (lambda x: np.add.outer(x, x), "np.add.outer"), (lambda x: x & x, "not truth values"),
    (lambda x: np.sum(x, where=x > 0), "where=mask"), (lambda x: np.sin(x, where=np.array([True, False, True])),
                                                          "where=mask"),
    (lambda x: np.maximum.accumulate(np.logaddexp.reduce(x)), "np.logaddexp"),
    (lambda x: float(x[0]), "to a float"), (lambda x: bool(x[0] > 0), "Python bool"),
    (lambda x: x[x[0]], "as an index"), (lambda x: np.asarray(x, dtype=float), "drop dtype=float"),
    (lambda x: np.asarray(x)[0] == 1.0, "compares a traced value with =="),
    (lambda x: int(np.asarray(x)[0]), "as an index"), (lambda x: round(x[0], 2), "np.round"),
    (lambda x: np.linalg.norm(x, 1), "ord=None"), (lambda x: (x > 0) - (x > 1), "refuses on bool arrays"),
])
def test_what_numpy_cannot_trace_says_why(call, reason):
    x = traced_array([sym("x", i) for i in range(3)], label="x", writeable=False)
    with pytest.raises(NotTraceable) as info:
        call(x)
    assert reason in info.value.reason


def test_writes_into_inputs_name_the_input():
    x = traced_array([sym("x", i) for i in range(3)], label="x", writeable=False)
    for write in (lambda: x.__setitem__(0, 1.0), lambda: np.add(x, 1.0, out=x),
                  lambda: x[1:].__setitem__(0, 2.0), lambda: np.sum(x, out=x[:1].reshape(()))):
        with pytest.raises(NotTraceable, match=r"writes into its input x \(in place\); work on a copy: x = x.copy"):
            write()
