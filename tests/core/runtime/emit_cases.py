"""Shared by the emit tests: edge values, random graphs, running emitted code, bitwise comparison."""

import math
import textwrap

import numpy as np

from blockflow.compiler import graph
from blockflow.compiler.graph import OPS, apply, const, sym

INF, NAN = math.inf, math.nan
EDGE = [0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 2.5, -2.5, 3.0, -7.25, 0.1, 1e-310, -1e-310, 1e308, -1e308,
        709.9, -745.5, INF, -INF, NAN]
LEAVES = [sym("x", i) for i in range(4)]
#: Operations numba computes with the C library's function (numpy may use its own SIMD code).
TRANSCENDENTAL = ("exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "sin", "cos", "tan", "arcsin",
                  "arccos", "arctan", "sinh", "cosh", "tanh", "arcsinh", "arccosh", "arctanh", "cbrt",
                  "power", "arctan2", "hypot")


def name_of(leaf):
    return f"x{leaf[1]}"


def source(em, n_args=4, name="f"):
    body = "\n".join(em.lines + [f"return ({', '.join(em.results)},)"])
    return f"def {name}({', '.join(f'x{i}' for i in range(n_args))}):\n" + textwrap.indent(body, "    ") + "\n"


def compile_python(em, n_args=4):
    space = dict(em.globals)
    exec(source(em, n_args), space)      # noqa: S102 - the code under test
    return space["f"]


def compile_numba(em, n_args=4):
    """The code in an ``njit(error_model="numpy")`` function, called as ``f(*x)``: the results as
    float64 (truth values 1/0) through an output array (numba takes no tuple of many results)."""
    import numba
    space = dict(em.globals)
    body = "\n".join(em.lines + [f"out[{k}] = {r}" for k, r in enumerate(em.results)])
    text = (f"def f({', '.join(f'x{i}' for i in range(n_args))}, out):\n" + textwrap.indent(body, "    ")
            + "\n    return out\n")
    exec(text, space)                    # noqa: S102 - the code under test
    compiled = numba.njit(error_model="numpy")(space["f"])
    n = len(em.results)
    return lambda *x: compiled(*x, np.empty(n))


def reference(outputs, point):
    """evaluate() on float64 scalars (numpy's 0-d loops, as the emitted code's scalars)."""
    vals = {leaf.value: np.float64(v) for leaf, v in zip(LEAVES, point, strict=False)}
    with np.errstate(all="ignore"):
        return graph.evaluate(outputs, vals)


def bits(v, as_float=False) -> tuple:
    """What must be equal: a bool's truth, a float's bits (any NaN the same); ``as_float``: a truth
    value as 1.0/0.0."""
    if isinstance(v, (bool, np.bool_)) or np.asarray(v).dtype == bool:
        if as_float:
            return bits(1.0 if v else 0.0)
        return ("bool", bool(v))
    f = float(v)
    return ("nan",) if f != f else ("float", np.float64(f).tobytes())


def ulps(a: float, b: float) -> int:
    """Distance in units in the last place (0 for two NaNs, or the same infinity)."""
    a, b = float(a), float(b)
    if a != a or b != b:
        return 0 if (a != a) == (b != b) else 2**62
    ia, ib = (int(np.float64(v).view(np.int64)) for v in (a, b))
    ia, ib = (i if i >= 0 else -(2**63) - i for i in (ia, ib))
    return abs(ia - ib)


def random_graph(rng, n_nodes, ops, n_leaves=4, with_bools=True):
    """A DAG of ``n_nodes`` random applications of ``ops`` over the leaves and a few constants."""
    pool = list(LEAVES[:n_leaves]) + [const(v) for v in (2.0, -0.5, 0.0)]
    ops = sorted(ops)
    while len(pool) < n_nodes + n_leaves + 3:
        op = ops[rng.integers(len(ops))]
        if not with_bools and op in graph.BOOLEAN:
            continue
        arity = OPS[op][0]
        recent = pool[-12:]
        args = []
        for _ in range(arity):
            source = recent if rng.random() < 0.7 else pool
            args.append(source[rng.integers(len(source))])
        try:
            with np.errstate(all="ignore"):
                node = apply(op, *args)
            reference([node], [1.0, 2.0, 3.0, 4.0])     # an op numpy has no loop for (bool - bool) is left out
        except TypeError:
            continue
        pool.append(node)
    return pool[-8:]


def points(rng, n, n_leaves=4):
    out = []
    for _ in range(n):
        out.append([EDGE[rng.integers(len(EDGE))] if rng.random() < 0.5 else float(rng.normal() * 3)
                    for _ in range(n_leaves)])
    return out
