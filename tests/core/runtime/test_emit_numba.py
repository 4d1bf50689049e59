"""emit(dialect="numba"): compiled with numba, equal to evaluate() bit for bit for the IEEE operations,
within a few ulp for the transcendental functions (numba calls the C library, numpy its own SIMD code)."""

import itertools
import math

import numpy as np
import pytest
from emit_cases import (
    EDGE,
    LEAVES,
    TRANSCENDENTAL,
    bits,
    compile_numba,
    compile_python,
    name_of,
    points,
    random_graph,
    reference,
    ulps,
)

from blockflow.compiler import graph
from blockflow.compiler.graph import OPS, Opaque, apply
from blockflow.runtime.emit import emit

pytest.importorskip("numba")
X0, X1, X2, X3 = LEAVES
IEEE = sorted(op for op in OPS if op not in TRANSCENDENTAL and op != "where")
PAIRS = [list(p) + [0.25, -3.0] for p in itertools.product(EDGE, EDGE)]
#: Each side's error from the correctly rounded value is at most 1-2 ulp (numpy's float64 SIMD functions:
#: 1, cbrt and tanh 2, by its validation tables; the C library's about the same), so they differ by at
#: most 4; where numpy calls the C library they are equal. Measured on AVX-512: 3 (cbrt), 2 (tanh, sinh).
ULPS = 4


def check_exact(outputs, pts):
    f = compile_numba(emit(outputs, name_of, dialect="numba"))
    for pt in pts:
        got, want = f(*pt), reference(outputs, pt)
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            assert bits(g) == bits(w, as_float=True), f"{outputs[k]!r} at {pt}: numba {g!r}, numpy {w!r}"


def test_ieee_operations_on_edge_values():
    outs = [apply(op, X0, X1) if OPS[op][0] == 2 else apply(op, X0) for op in IEEE]
    rng = np.random.default_rng(5)
    check_exact(outs, PAIRS + [list(p) for p in rng.normal(size=(300, 4)) * 4])


def test_random_ieee_graphs_with_truth_values():
    rng = np.random.default_rng(11)
    outs = []
    for _ in range(3):
        outs += random_graph(rng, 60, set(IEEE) | {"where"})
    check_exact(outs, points(rng, 300))


def test_truth_values():
    c, d = apply("greater", X0, 0.0), apply("less", X1, 0.5)
    outs = [apply("where", c, X1, X2), apply("where", X0, X1, X2), apply("where", c, d, X2),
            apply("add", c, X1), apply("multiply", c, d), apply("add", c, d), apply("maximum", c, d),
            apply("sin", c), apply("power", c, d), apply("divide", X1, c), apply("maximum", c, X1),
            apply("logical_and", X0, X1), apply("logical_xor", c, X1), apply("isnan", c), apply("equal", c, d)]
    check_exact(outs, [list(p) + [0.25, 0.0] for p in itertools.product(EDGE[::2], EDGE[::3])])


def test_transcendental_within_a_few_ulp():
    outs = [apply(op, X0, X1) if OPS[op][0] == 2 else apply(op, X0) for op in TRANSCENDENTAL]
    f = compile_numba(emit(outs, name_of, dialect="numba"))
    rng = np.random.default_rng(2)
    pts = PAIRS + [list(p) for p in rng.normal(size=(1500, 4)) * 3] + [list(p) for p in rng.uniform(0, 1, (1500, 4))]
    for pt in pts:
        for out, g, w in zip(outs, f(*pt), reference(outs, pt), strict=True):
            if out.op == "power" and pt[0] == -math.inf and pt[1] == 0.5:
                assert g == math.inf and w != w     # C: (-inf)**0.5 = inf; numpy's AVX-512 power: NaN
                continue
            if math.isfinite(w) and math.isfinite(g):
                assert ulps(g, w) <= ULPS, f"{out.op}{tuple(pt[:2])}: numba {g!r}, numpy {w!r}"
            else:
                assert bits(g) == bits(w), f"{out.op}{tuple(pt[:2])}: numba {g!r}, numpy {w!r}"


def test_opaque_calls_compiled():
    def vec(a, b):
        return np.array([a + b, a * b])

    def pair(a):
        return (a * 2.0, a - 1.0)

    def number(a):
        return a / 4.0

    items = graph.call(Opaque(vec, 2, "vec"), [X0, apply("multiply", X1, 2.0)])
    p = graph.call(Opaque(pair, 2, "pair"), [X2])
    (n,) = graph.call(Opaque(number, 1, "number"), [items[1]])
    outs = [apply("add", items[0], p[1]), n, p[0]]
    em = emit(outs, name_of, dialect="numba")
    assert all(hasattr(em.globals[k], "py_func") for k in em.globals if k.startswith("_ef"))   # dispatchers
    check_exact(outs, [[0.5, 1.5, 2.0, 0.0], [-1.0, 0.25, 3.0, 0.0]])


def test_partials_of_an_opaque_call_compiled():
    from blockflow.compiler.derivative import derivatives

    def f(a, b):                               # IEEE operations only: numba's f is numpy's f exactly
        return np.array([a * b / (1.0 + a * a), a * a - b])

    items = graph.call(Opaque(f, 2, "f"), [X0, apply("multiply", X1, 3.0)])
    ds = derivatives(items, [X0.value, X1.value])
    outs = [d for row in ds for d in row.values()]
    pts = [[0.5, 1.5, 0.0, 0.0], [-2.0, 0.25, 0.0, 0.0], [1e3, -7.0, 0.0, 0.0]]
    # numba writes the plain central difference, h = eps**(1/3) max(1, |a|), whose rounding error is about
    # eps |f| / h (derivative.py's docstring): at (1e3, -7), |f| = 1e6 and h = 1.3e-4 give 3e-7 relative.
    # evaluate takes Richardson's extrapolation over seven steps (rounding level). They agree to that bound.
    numba = compile_numba(emit(outs, name_of, dialect="numba"))
    for pt in pts:
        np.testing.assert_allclose(numba(*pt), reference(outs, pt), rtol=1e-6, atol=1e-10)
    py = compile_python(emit(outs, name_of))
    for pt in pts:
        assert [bits(v) for v in py(*pt)] == [bits(v) for v in reference(outs, pt)]


def test_an_object_numba_cannot_compile_is_refused():
    from blockflow.errors import GraphError

    class Scale:
        def __call__(self, a):
            return 2.0 * a

    (y,) = graph.call(Opaque(Scale(), 1, "scale"), [X0])
    with pytest.raises(GraphError, match="opaque function 'scale' is a Scale, which numba cannot compile"):
        emit([y], name_of, dialect="numba")
    (z,) = graph.call(Opaque(math.atan, 1, "atan"), [X0])          # a builtin numba knows
    check_exact([z], [[0.5, 0.0, 0.0, 0.0]])
