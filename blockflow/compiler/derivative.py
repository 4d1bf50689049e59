"""Derivatives of an expression graph's outputs with respect to some of its leaves, as nodes.

:func:`derivatives` runs forward mode over the graph, once for all the
leaves asked for: every node gets its *tangent*, a sparse dict ``{leaf:
d node / d leaf}`` of derivative nodes built with :func:`graph.apply`
(so a derivative can be evaluated with :func:`graph.evaluate` or written
out as code like any other node), and a node that no leaf asked for
reaches has the empty tangent. Nodes are hash-consed and the tangent of
every node is made once, so a shared subexpression is differentiated once
and the derivative graph grows linearly with the graph. A derivative that
folds to the constant 0 is dropped: the dicts hold exact structural
sparsity.

The rules (``y`` the node, ``da``/``db`` the tangents of its arguments,
``ln`` the natural logarithm):

* ``a + b``: ``da + db``; ``a - b``: ``da - db``; ``-a``: ``-da``;
  ``a * b``: ``b da + a db``; ``a / b``: ``(da - y db) / b``;
* ``a ** b``: ``b a**(b-1) da + y ln(a) db``, the second term only where
  the exponent depends on a leaf asked for (a constant exponent gives
  ``b a**(b-1) da`` alone, defined for a negative base); at ``a = 0``
  the ``db`` term is NaN (``0 * -inf``);
* ``|a|``: ``sign(a) da`` (0 at ``a = 0``); ``sqrt``: ``da / (2 y)``;
  ``square``: ``2 a da``; ``cbrt``: ``da / (3 y**2)``;
  ``reciprocal``: ``-y**2 da``;
* ``exp``: ``y da``; ``exp2``: ``y ln2 da``; ``expm1``: ``exp(a) da``;
  ``log``: ``da / a``; ``log2``: ``da / (a ln2)``; ``log10``:
  ``da / (a ln10)``; ``log1p``: ``da / (1 + a)``;
* ``sin``: ``cos(a) da``; ``cos``: ``-sin(a) da``; ``tan``:
  ``(1 + y**2) da``; ``arcsin``/``arccos``: ``+-da / sqrt(1 - a**2)``;
  ``arctan``: ``da / (1 + a**2)``; ``sinh``: ``cosh(a) da``; ``cosh``:
  ``sinh(a) da``; ``tanh``: ``(1 - y**2) da``; ``arcsinh``:
  ``da / hypot(a, 1)``; ``arccosh``: ``da / (sqrt(a - 1) sqrt(a + 1))``;
  ``arctanh``: ``da / ((1 - a)(1 + a))``; ``deg2rad``/``rad2deg``: the
  constant factor;
* ``arctan2(a, b)``: ``(b da - a db) / (a**2 + b**2)``; ``hypot``:
  ``(a da + b db) / y``; ``copysign(a, b)``: ``copysign(1, a)
  copysign(1, b) da``;
* ``fmod(a, b) = a - trunc(a / b) b``: ``da - trunc(a / b) db``;
  ``remainder(a, b) = a - floor_divide(a, b) b``: ``da - floor_divide(a, b) db``;
* ``maximum``/``minimum``/``fmax``/``fmin``: the tangent of the argument
  numpy selects, by the same comparison (``where(cond, da, db)``):
  ``maximum`` takes ``a`` when ``a > b`` or ``a`` is NaN (a tie gives
  ``b``, as numpy does), ``minimum`` when ``a < b`` or ``a`` is NaN,
  ``fmax`` when ``a >= b`` or ``b`` is NaN, ``fmin`` when ``a <= b`` or
  ``b`` is NaN;
* ``where(c, a, b)``: ``where(c, da, db)`` (never ``c da + (1-c) db``,
  which would turn an infinite unselected branch into NaN);
  ``heaviside(a, b)``: ``where(a == 0, db, 0)``;
* ``floor``, ``ceil``, ``trunc``, ``rint``, ``sign``, ``floor_divide``,
  the comparisons, the logical operations, ``isnan``/``isinf``/
  ``isfinite``: 0 (piecewise constant; at a jump the derivative is
  taken as 0 too);
* an opaque call ``f(a_1, ..., a_n)`` (``size`` results): its partial
  derivatives are a new :class:`graph.Opaque` that differentiates
  ``f`` numerically, only in the arguments whose tangent is not zero;
  each result's tangent is ``sum_j J_ij da_j``. Evaluated
  (:func:`graph.evaluate`, the Jacobians and ``linearize``), it takes
  central differences with Richardson extrapolation at seven steps
  ``1e-3 max(1, |a|) 10**k``, k = -3 ... 3, keeping per entry the estimate
  that agrees best with its neighbour
  (:func:`blockflow.runtime.differences.central_difference`): exact to
  rounding where ``f`` is linear, about 9 or more significant digits where
  it is smooth, and a step that leaves ``f``'s domain (``sqrt`` near 0) is
  skipped; it costs 28 calls of ``f`` per argument. Written as numba code
  (:mod:`blockflow.runtime.emit`), it is the plain central difference
  ``(f(a + h) - f(a - h)) / (a+h - (a-h))`` with ``h = eps**(1/3) max(1, |a|)``
  (about 10 digits for a smooth function of moderate scale).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import GraphError
from .graph import BOOLEAN, Node, Opaque, apply, const, order
from .graph import call as call_node

_ZERO = const(0.0)
#: Zero-derivative operations: piecewise constant in all their arguments.
FLAT = frozenset({"floor", "ceil", "trunc", "rint", "sign", "floor_divide"}) | BOOLEAN
#: The central-difference step of an opaque call's partials, relative to max(1, |a|).
STEP = float(np.finfo(float).eps) ** (1 / 3)

Tangent = dict


def derivatives(outputs: Sequence[Node], wrt: Sequence[tuple]) -> list[dict[tuple, Node]]:
    """The derivatives of ``outputs`` with respect to the leaves ``wrt``, as nodes.

    Parameters
    ----------
    outputs : sequence of Node
        The nodes to differentiate.
    wrt : sequence of tuple
        Leaf names (``("x", 0)``, ``("u", "u", 1)``, ``("p", "k", 0)``,
        ``("t",)``).

    Returns
    -------
    list of dict of tuple to Node
        Per output, ``{leaf: d output / d leaf}`` in the order of ``wrt``;
        a derivative that is structurally zero is absent. The rules are in
        the module docstring.

    Raises
    ------
    GraphError
        An output that is not a node, or a leaf name that is not a tuple
        starting with a kind (a str).
    """
    outputs = list(outputs)
    for i, n in enumerate(outputs):
        if not isinstance(n, Node):
            raise GraphError(f"derivatives: outputs[{i}] is {type(n).__name__} {n!r}, expected a graph Node",
                             where="derivatives(outputs=...)")
    wrt = list(wrt)
    for leaf in wrt:
        if not (isinstance(leaf, tuple) and leaf and isinstance(leaf[0], str)):
            raise GraphError(f"derivatives: wrt holds {leaf!r}, expected leaf names such as ('x', 0) or "
                             "('u', 'u', 1)", where="derivatives(wrt=...)")
    asked = set(wrt)
    tangents: dict[int, Tangent] = {}
    jacobians: dict[int, list[Node]] = {}
    for node in order(outputs):
        if node.op == "const":
            t = {}
        elif node.op == "sym":
            t = {node.value: const(1.0)} if node.value in asked else {}
        elif node.op == "call":
            t = {}                  # the call's results (its "item" nodes) carry the tangents
        elif node.op == "item":
            t = _drop(_item(node, jacobians, tangents))
        else:
            given = [tangents[id(a)] for a in node.args]
            t = _drop(_rule(node, given)) if any(given) else {}
        tangents[id(node)] = t
    return [{leaf: tangents[id(n)][leaf] for leaf in wrt if leaf in tangents[id(n)]} for n in outputs]


# -- combining tangents ---------------------------------------------------------------------------
def _lin(*pairs) -> Tangent:
    """``sum coef * t`` over ``(coef, t)`` pairs (``coef`` None: 1)."""
    out: Tangent = {}
    for coef, t in pairs:
        for leaf, d in t.items():
            term = d if coef is None else apply("multiply", coef, d)
            out[leaf] = apply("add", out[leaf], term) if leaf in out else term
    return out


def _map(f: Callable[[Node], Node], t: Tangent) -> Tangent:
    return {leaf: f(d) for leaf, d in t.items()}


def _select(cond: Node, ta: Tangent, tb: Tangent) -> Tangent:
    return {leaf: apply("where", cond, ta.get(leaf, _ZERO), tb.get(leaf, _ZERO)) for leaf in {**ta, **tb}}


def _drop(t: Tangent) -> Tangent:
    return {leaf: d for leaf, d in t.items() if not (d.op == "const" and d.value == 0.0)}


def _over(den: Node) -> Callable[[Node], Node]:
    return lambda d: apply("divide", d, den)


def _sq(a: Node) -> Node:
    return apply("square", a)


# -- the rules ------------------------------------------------------------------------------------
_LN2, _LN10 = math.log(2.0), math.log(10.0)

#: Unary rules whose tangent is ``factor(a, y) * da``.
_FACTOR: dict[str, Callable[[Node, Node], Node]] = {
    "absolute": lambda a, y: apply("sign", a),
    "square": lambda a, y: apply("multiply", 2.0, a),
    "reciprocal": lambda a, y: apply("negative", _sq(y)),
    "exp": lambda a, y: y,
    "exp2": lambda a, y: apply("multiply", y, _LN2),
    "expm1": lambda a, y: apply("exp", a),
    "sin": lambda a, y: apply("cos", a),
    "cos": lambda a, y: apply("negative", apply("sin", a)),
    "tan": lambda a, y: apply("add", 1.0, _sq(y)),
    "sinh": lambda a, y: apply("cosh", a),
    "cosh": lambda a, y: apply("sinh", a),
    "tanh": lambda a, y: apply("subtract", 1.0, _sq(y)),
    "deg2rad": lambda a, y: const(math.pi / 180.0),
    "rad2deg": lambda a, y: const(180.0 / math.pi),
}

#: Unary rules whose tangent is ``da / divisor(a, y)``.
_DIVISOR: dict[str, Callable[[Node, Node], Node]] = {
    "sqrt": lambda a, y: apply("multiply", 2.0, y),
    "cbrt": lambda a, y: apply("multiply", 3.0, _sq(y)),
    "log": lambda a, y: a,
    "log2": lambda a, y: apply("multiply", a, _LN2),
    "log10": lambda a, y: apply("multiply", a, _LN10),
    "log1p": lambda a, y: apply("add", 1.0, a),
    "arcsin": lambda a, y: apply("sqrt", apply("subtract", 1.0, _sq(a))),
    "arctan": lambda a, y: apply("add", 1.0, _sq(a)),
    "arcsinh": lambda a, y: apply("hypot", a, 1.0),
    "arccosh": lambda a, y: apply("multiply", apply("sqrt", apply("subtract", a, 1.0)),
                                  apply("sqrt", apply("add", a, 1.0))),
    "arctanh": lambda a, y: apply("multiply", apply("subtract", 1.0, a), apply("add", 1.0, a)),
}


def _rule(node: Node, given: list[Tangent]) -> Tangent:
    op, args = node.op, node.args
    if op in FLAT:
        return {}
    if op == "positive":
        return given[0]
    if op == "negative":
        return _map(lambda d: apply("negative", d), given[0])
    if op in _FACTOR:
        return _lin((_FACTOR[op](args[0], node), given[0]))
    if op in _DIVISOR:
        return _map(_over(_DIVISOR[op](args[0], node)), given[0])
    if op == "arccos":
        den = _DIVISOR["arcsin"](args[0], node)
        return _map(lambda d: apply("negative", apply("divide", d, den)), given[0])
    return _binary(node, given)


def _binary(node: Node, given: list[Tangent]) -> Tangent:
    op, args = node.op, node.args
    if op == "where":
        return _select(args[0], given[1], given[2])
    (a, b), (ta, tb) = args, given
    if op in _CHOOSE:
        return _select(_CHOOSE[op](a, b), ta, tb)
    if op == "add":
        return _lin((None, ta), (None, tb))
    if op == "subtract":
        return _lin((None, ta), (const(-1.0), tb))
    if op == "multiply":
        return _lin((b, ta), (a, tb))
    if op == "divide":
        return _map(_over(b), _lin((None, ta), (apply("negative", node), tb)) if tb else ta)
    if op == "power":
        return _lin((_power_base(a, b), ta), (apply("multiply", node, apply("log", a)), tb))
    if op == "fmod":
        return _lin((None, ta), (apply("negative", apply("trunc", apply("divide", a, b))), tb))
    if op == "remainder":
        return _lin((None, ta), (apply("negative", apply("floor_divide", a, b)), tb))
    if op == "arctan2":
        return _map(_over(apply("add", _sq(a), _sq(b))), _lin((b, ta), (apply("negative", a), tb)))
    if op == "hypot":
        return _map(_over(node), _lin((a, ta), (b, tb)))
    if op == "copysign":
        return _lin((apply("multiply", apply("copysign", 1.0, a), apply("copysign", 1.0, b)), ta))
    if op == "heaviside":
        return _select(apply("equal", a, 0.0), tb, {})
    raise GraphError(f"derivatives: no rule for the operation {op!r}", where="derivatives(outputs=...)")


def _power_base(a: Node, b: Node) -> Node:
    """``b a**(b-1)``, with ``a**1`` written as ``a``."""
    if b.op == "const":
        e = b.value - 1.0
        return apply("multiply", b, a if e == 1.0 else apply("power", a, e))
    return apply("multiply", b, apply("power", a, apply("subtract", b, 1.0)))


def _choose(compare: str, nan_side: int):
    def cond(a: Node, b: Node) -> Node:
        return apply("logical_or", apply(compare, a, b), apply("isnan", (a, b)[nan_side]))
    return cond


#: When maximum/minimum/fmax/fmin give their first argument (numpy's scalar rules, ties included).
_CHOOSE = {"maximum": _choose("greater", 0), "minimum": _choose("less", 0),
           "fmax": _choose("greater_equal", 1), "fmin": _choose("less_equal", 1)}


# -- opaque calls ---------------------------------------------------------------------------------
#: Partials already made for an opaque function, per set of columns (so equal graphs share nodes).
_partials_of: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _item(node: Node, jacobians: dict, tangents: dict) -> Tangent:
    """The tangent of result ``node.value`` of an opaque call: ``sum_j J_ij da_j``."""
    call = node.args[0]
    cols = [j for j, a in enumerate(call.args) if tangents[id(a)]]
    if not cols:
        return {}
    if id(call) not in jacobians:
        jacobians[id(call)] = call_node(partials_opaque(call.value, tuple(cols)), call.args)
    J, m = jacobians[id(call)], call.value.size
    return _lin(*((J[k * m + node.value], tangents[id(call.args[j])]) for k, j in enumerate(cols)))


def partials_opaque(opaque: Opaque, cols: tuple[int, ...]) -> Opaque:
    """The opaque function of ``opaque``'s partial derivatives in the arguments ``cols``, by central
    differences (step and accuracy in the module docstring).

    Its result ``k * opaque.size + i`` is ``d result_i / d args[cols[k]]``.
    """
    made = _partials_of.setdefault(opaque, {})
    if cols not in made:
        made[cols] = Opaque(_central(opaque.func, opaque.size, cols), opaque.size * len(cols),
                            f"d{opaque.label}")
    return made[cols]


def _central(func: Callable, m: int, cols: tuple[int, ...]) -> Callable:
    def partials(*args):
        # Central differences with Richardson extrapolation over seven steps (the routine linearize used for
        # every block before the graph: accurate to rounding where the function is smooth, and a step that
        # leaves its domain, as sqrt's near 0, is skipped), one batch column at a time.
        from ..runtime.differences import central_difference

        batch = np.broadcast_shapes(*(np.shape(a) for a in args))
        columns = [np.broadcast_to(np.asarray(a, dtype=float), batch).reshape(-1) for a in args]
        out = np.empty((len(cols) * m, int(np.prod(batch, dtype=int))))
        for b in range(out.shape[1]):
            z0 = np.array([c[b] for c in columns])

            def F(z):
                try:
                    return np.array(_flat(func(*z), m), dtype=float).reshape(m)
                except Exception as exc:            # outside the function's domain: that step is skipped
                    raise GraphError(f"{partials.__name__}: {type(exc).__name__}: {exc}") from exc

            for k, j in enumerate(cols):
                out[k * m:(k + 1) * m, b] = central_difference(F, z0, j, 1e-3 * max(1.0, abs(z0[j])))
        return [row.reshape(batch) if batch else float(row[0]) for row in out]
    partials.__name__ = f"partials_{getattr(func, '__name__', 'f')}"
    partials.central_differences = (func, m, cols)     # what emit's numba dialect compiles instead
    return partials


def _flat(result, m: int) -> list:
    """The ``m`` results of an opaque call (a sequence, or an array flattened, a batch axis kept last)."""
    if isinstance(result, (list, tuple)):
        return [np.asarray(r, dtype=float) for r in result]
    arr = np.asarray(result, dtype=float)
    return list(arr.reshape(-1) if arr.ndim <= 1 else arr.reshape(-1, arr.shape[-1]))[:m]
