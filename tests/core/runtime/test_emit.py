"""emit(): straight-line Python equal to evaluate() bit for bit, op by op and on random graphs."""

import itertools

import numpy as np
import pytest
from emit_cases import EDGE, LEAVES, bits, compile_python, name_of, points, random_graph, reference, source

from blockflow.compiler import graph
from blockflow.compiler.graph import OPS, Opaque, apply, sym
from blockflow.errors import GraphError
from blockflow.runtime.emit import MAX_DEPTH, Emitted, emit

X0, X1, X2, X3 = LEAVES
UNARY = sorted(op for op, (n, _) in OPS.items() if n == 1)
BINARY = sorted(op for op, (n, _) in OPS.items() if n == 2)


def check(outputs, pts, dialect="python"):
    f = compile_python(emit(outputs, name_of, dialect=dialect))
    for pt in pts:
        want = reference(outputs, pt)
        with np.errstate(all="ignore"):
            got = f(*pt, *[0.0] * (4 - len(pt)))
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            assert bits(g) == bits(w), f"{outputs[k]!r} at {pt}: emitted {g!r}, numpy {w!r}"


@pytest.mark.parametrize("op", UNARY)
def test_unary_on_edge_values(op):
    rng = np.random.default_rng(len(op))
    check([apply(op, X0)], [[v] for v in EDGE] + [[v] for v in rng.normal(size=200) * 4])


@pytest.mark.parametrize("op", BINARY)
def test_binary_on_edge_values(op):
    rng = np.random.default_rng(len(op))
    pts = [list(p) for p in itertools.product(EDGE, EDGE)] + [list(p) for p in rng.normal(size=(200, 2)) * 4]
    check([apply(op, X0, X1)], pts)


def test_where_and_truth_values():
    c, d = apply("greater", X0, 0.0), apply("less", X1, 0.5)
    outs = [apply("where", c, X1, X2), apply("where", X0, X1, X2),          # a float condition: nonzero
            apply("where", c, d, X2), apply("where", c, d, apply("logical_not", d)),
            apply("add", c, X1), apply("multiply", c, d), apply("add", c, d), apply("maximum", c, d),
            apply("sin", c), apply("power", c, d), apply("divide", X1, c), apply("maximum", c, X1),
            apply("sqrt", apply("where", c, d, X2)), apply("logical_and", X0, X1), apply("logical_xor", c, X1),
            apply("isnan", c), apply("floor", d), apply("heaviside", X0, c), apply("equal", c, d)]
    # numpy's float16 (and int8) values of truth values stay float16 in numpy's arithmetic
    sc, sd, pw = apply("sin", c), apply("sin", d), apply("power", c, d)
    outs += [apply("sin", sc), apply("add", sc, sd), apply("add", sc, X1), apply("add", pw, pw),
             apply("maximum", sc, sd), apply("exp", apply("maximum", sc, sd)), apply("cos", pw)]
    check(outs, [list(p) for p in itertools.product(EDGE[::2], EDGE[::3], [0.25])])
    assert type(reference([apply("add", sc, sd)], [1.0, 0.0])[0]) is np.float16       # what is tested


@pytest.mark.parametrize("seed", range(4))
def test_random_graphs(seed):
    rng = np.random.default_rng(seed)
    outs = random_graph(rng, 120, set(OPS))
    check(outs, points(rng, 150))


def test_shared_nodes_are_temporaries_and_single_uses_inline():
    s = apply("multiply", X0, X1)
    em = emit([apply("add", s, X2)], name_of)
    assert em.lines == [] and em.results == ["((x0 * x1) + x2)"]
    em = emit([apply("add", s, apply("sin", s)), s], name_of)
    assert em.lines[0] == "_e0 = (x0 * x1)" and em.results[1] == "_e0"
    em = emit([apply("maximum", apply("add", X0, X1), X2)], name_of, prefix="_q")
    assert em.lines == ["_q0 = (x0 + x1)"]              # named three times by the template: a temporary
    assert em.results == ["(_q0 if _q0 > x2 or _q0 != _q0 else x2)"]


def test_constants_and_leaves():
    em = emit([graph.const(-0.0), graph.const(float("inf")), graph.const(float("nan")), X3,
               apply("add", X0, -2.5)], name_of)
    assert em.results[0] == "(-0.0)" and em.results[3] == "x3" and em.results[4] == "(x0 + (-2.5))"
    f = compile_python(em)
    got = f(1.0, 0.0, 0.0, 7.0)
    assert bits(got[0]) == bits(-0.0) and got[1] == float("inf") and got[2] != got[2] and got[3] == 7.0


def test_deep_chains_are_split():
    y = X0
    for k in range(3000):
        y = apply("add", apply("multiply", y, 1.0001), float(k % 7))
    em = emit([y], name_of)
    n = sum(1 for node in graph.order([y]) if node.op not in ("const", "sym"))
    assert n // (MAX_DEPTH + 1) - 1 <= len(em.lines) <= n // MAX_DEPTH + 1       # a temporary per MAX_DEPTH levels
    f = compile_python(em)
    assert bits(f(0.5, 0, 0, 0)[0]) == bits(reference([y], [0.5])[0])


def test_no_exception_in_python_arithmetic():
    outs = [apply(op, X0, X1) for op in ("divide", "floor_divide", "remainder", "fmod")] + \
           [apply(op, X0) for op in ("reciprocal", "sqrt", "floor", "ceil", "trunc", "rint")]
    f = compile_python(emit(outs, name_of))
    for a, b in itertools.product([0.0, -0.0, 1.0, -1.0, float("inf"), float("nan")], repeat=2):
        f(a, b, 0.0, 0.0)               # Python would raise ZeroDivisionError, ValueError, OverflowError


def test_opaque_call():
    calls = []

    def f(a, b):
        calls.append((a, b))
        return np.array([a + b, a * b, np.sin(a)])

    items = graph.call(Opaque(f, 3, "f"), [X0, apply("multiply", X1, 2.0)])
    (one,) = graph.call(Opaque(lambda a: a * 3.0, 1, "g"), [X2])          # a number, not a sequence
    outs = [apply("add", items[0], items[2]), items[1], apply("sqrt", one)]
    em = emit(outs, name_of)
    assert any(line.startswith("_e0 = _ef0(x0, (x1 * 2.0))") for line in em.lines)
    check(outs, [[0.5, 1.5, 2.0], [-1.0, 0.25, 3.0]])
    fn = compile_python(em)
    calls.clear()
    fn(0.5, 1.5, 2.0, 0.0)
    assert len(calls) == 1                   # one call for its three results


def test_bad_arguments():
    with pytest.raises(GraphError, match=r"outputs\[0\] is int"):
        emit([3], name_of)
    with pytest.raises(GraphError, match="dialect='c'"):
        emit([X0], name_of, dialect="c")
    with pytest.raises(GraphError, match="prefix='1x'"):
        emit([X0], name_of, prefix="1x")
    assert isinstance(emit([], name_of), Emitted)


def test_source_is_valid_text():
    em = emit([apply("hypot", X0, sym("x", 1))], name_of)
    compile(source(em), "<emitted>", "exec")
