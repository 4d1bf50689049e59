"""The expression graph a traced block method produces: scalar nodes.

A traced hook (``output``, ``deriv``, ``guards``, ...) is recorded element
by element: every element of every array the method computes is one
:class:`Node`, a small immutable record ``(op, args, value)``:

* ``op == "const"``: a float ``value``;
* ``op == "sym"``: a leaf named by ``value``, one of
  ``("t",)``, ``("x", i)``, ``("u", port, i)``, ``("p", name, i)``
  (``i`` the element's index in the flattened array);
* an operation of :data:`OPS` (numpy's ufunc names: ``"add"``,
  ``"less"``, ``"sin"``, ..., and ``"where"``) applied to ``args``;
* ``op == "call"``: an opaque function, ``value`` an :class:`Opaque`, its
  ``args`` the flattened inputs; ``op == "item"``: element ``value`` of a
  call's flattened result (``args == (call,)``).

Nodes are hash-consed (:func:`apply` returns the node already made for the
same operation and arguments), so a subexpression used twice is one node
and code written from the graph computes it once. :func:`apply` folds
constants and only the identities that hold for every float, signed zeros,
infinities and NaN included (``x + -0.0``, ``x - 0.0``, ``x * 1``,
``x * -1``, ``x / 1``, ``--x``), so a graph computes what the numpy method
computes, bit for bit: ``0.0 + x`` is kept (it is ``+0.0`` at ``x = -0.0``),
and so is ``0 * x`` (NaN at ``x = inf``); the affine analysis drops a
coefficient that is a constant zero, so such terms never make an entry.

:func:`evaluate` runs a graph on numbers with numpy (vectorised over any
trailing batch shape of the leaves' values): the reference every
derived form is tested against.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import BlockflowError


class NotTraceable(BlockflowError):
    """A traced value was used where tracing cannot follow it (a Python ``if``, ``float()``, ...).

    The tracer (:mod:`blockflow.compiler.tracer`) turns it into a ``TraceError``
    naming the block, the method and the line.

    Parameters
    ----------
    reason : str
        What the code did and how to write it instead; kept as the attribute ``reason``.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


#: Why a traced value cannot be a Python bool, float, int or index (shared with the tracer's arrays).
REASONS = {
    "bool": ("reads a traced value as a Python bool (an `if`, `and`/`or`, `not`, `bool()`, `min()`/`max()` of "
             "numbers, or numpy turning an array of traced values into bools); use np.where(condition, a, b), "
             "np.minimum/np.maximum or np.logical_and/or"),
    "float": ("converts a traced value to a float (`np.asarray(v, dtype=float)`, `.astype(float)`, `float()`, or "
              "storing it into a float array such as np.zeros(n)); drop dtype=float: inputs and parameters are "
              "float arrays already, and make new arrays from them (np.zeros_like(x), np.stack, np.concatenate, "
              "x.copy())"),
    "int": ("converts a traced value to an int or uses it as an index (`int()`, `range()`, `a[i]` with a "
            "traced i); indices must come from the block's constructor (static), not from signals or "
            "parameters: select with np.where or np.select"),
}


@dataclass(frozen=True, eq=False)
class Opaque:
    """A function called inside a block that is not traced: one node of the graph.

    ``func(*args)`` takes the flattened input elements (floats, or arrays
    of one batch shape) and returns ``size`` values (a sequence or array,
    flattened). ``label`` names it in messages and in generated code.
    """

    func: Callable[..., Any]
    size: int
    label: str


class Node:
    """One scalar of a traced computation (see the module docstring)."""

    __slots__ = ("op", "args", "value", "_hash", "__weakref__")

    def __init__(self, op: str, args: tuple, value: Any = None) -> None:
        self.op, self.args, self.value = op, args, value
        self._hash = hash((op, tuple(id(a) for a in args), _value_key(value)))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:        # identity: nodes are hash-consed (see apply)
        if isinstance(other, Node) or other is None:
            return self is other
        raise NotTraceable("compares a traced value with == or != as a Python bool; compare arrays "
                           "(np.equal(a, b), a == b on the traced arrays) or use np.where")

    def __repr__(self) -> str:
        if self.op == "const":
            return repr(self.value)
        if self.op == "sym":
            kind, *rest = self.value
            return kind + "".join(f"[{r!r}]" for r in rest)
        return f"{self.op}({', '.join(map(repr, self.args))})"

    @property
    def is_const(self) -> bool:
        return self.op == "const"

    # -- numbers: a node left alone (an element of a plain object array, ``.item()``) still traces --------
    # Comparisons with == and != keep identity (nodes are keys of dicts and sets); compare a node
    # with a number through numpy (np.equal) or a traced array instead: == with a number raises.
    def __ne__(self, other) -> bool:
        return not self.__eq__(other)

    def __bool__(self):
        raise NotTraceable(REASONS["bool"])

    def __float__(self):
        raise NotTraceable(REASONS["float"])

    def __int__(self):
        raise NotTraceable(REASONS["int"])

    __index__ = __int__
    __complex__ = __float__

    def __round__(self, ndigits=None):
        if ndigits:
            raise NotTraceable("rounds a traced value to decimals: only round(v) (to an integer) traces")
        return apply("rint", self)

    def __floor__(self):
        return apply("floor", self)

    def __ceil__(self):
        return apply("ceil", self)

    def __trunc__(self):
        return apply("trunc", self)


def _value_key(value):
    if isinstance(value, float):
        return ("f", value.hex() if math.isfinite(value) else repr(value))    # -0.0 and 0.0 differ
    if isinstance(value, Opaque):
        return ("o", id(value))
    return value


#: Operations of the graph: name -> (number of arguments, numpy function).
#: The names are numpy's ufunc names, so a traced ufunc is its own op.
OPS: dict[str, tuple[int, Callable]] = {
    **{name: (2, getattr(np, name)) for name in (
        "add", "subtract", "multiply", "divide", "power", "floor_divide", "remainder", "fmod",
        "maximum", "minimum", "fmax", "fmin", "arctan2", "hypot", "copysign", "heaviside",
        "less", "less_equal", "greater", "greater_equal", "equal", "not_equal",
        "logical_and", "logical_or", "logical_xor")},
    **{name: (1, getattr(np, name)) for name in (
        "negative", "positive", "absolute", "sign", "sqrt", "square", "cbrt", "reciprocal",
        "exp", "exp2", "expm1", "log", "log2", "log10", "log1p",
        "sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh",
        "arcsinh", "arccosh", "arctanh", "deg2rad", "rad2deg",
        "floor", "ceil", "trunc", "rint", "logical_not", "isnan", "isinf", "isfinite")},
    "where": (3, np.where),
}

#: Operations whose result is a truth value (True/False, used as 1.0/0.0 in arithmetic).
BOOLEAN = frozenset({"less", "less_equal", "greater", "greater_equal", "equal", "not_equal",
                     "logical_and", "logical_or", "logical_xor", "logical_not", "isnan", "isinf", "isfinite"})

#: Every live node by (op, ids of args, value): weak, so a graph lives as long as someone holds it.
_made: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def const(value: float) -> Node:
    """The constant node of ``value`` (a float; bools and ints are converted)."""
    value = float(value)
    return _intern("const", (), value)


def sym(*name) -> Node:
    """The leaf named ``name``: ``sym("t")``, ``sym("x", 0)``, ``sym("u", "u", 1)``, ``sym("p", "k", 0)``."""
    return _intern("sym", (), tuple(name))


def as_node(value) -> Node:
    """``value`` as a node: a node itself, or a number (bool, int, float, 0-d array) as a constant."""
    if isinstance(value, Node):
        return value
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype != object:
        return const(value.item())
    if isinstance(value, (bool, int, float, np.bool_, np.integer, np.floating)):
        return const(value)
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return as_node(value.item())
    raise TypeError(f"not a number or a traced value: {type(value).__name__}")


def _intern(op: str, args: tuple, value: Any = None) -> Node:
    key = (op, tuple(id(a) for a in args), _value_key(value))
    found = _made.get(key)      # a live node's args are alive, so their ids name them
    if found is None:
        found = Node(op, args, value)
        _made[key] = found
    return found


def apply(op: str, *args) -> Node:
    """The node of ``op(*args)``, folded where that is exact (see the module docstring)."""
    arity, fn = OPS[op]
    if len(args) != arity:
        raise TypeError(f"{op} takes {arity} arguments, got {len(args)}")
    args = tuple(as_node(a) for a in args)
    if all(a.op == "const" for a in args):
        with np.errstate(all="ignore"):
            return const(fn(*(np.float64(a.value) for a in args)))
    folded = _fold(op, args)
    return folded if folded is not None else _intern(op, args)


def _is(node: Node, number: float) -> bool:
    return node.op == "const" and node.value == number


def _zero(node: Node, negative: bool) -> bool:
    """Whether ``node`` is the constant -0.0 (``negative``) or +0.0."""
    return node.op == "const" and node.value == 0.0 and math.copysign(1.0, node.value) < 0 if negative else (
        node.op == "const" and node.value == 0.0 and math.copysign(1.0, node.value) > 0)


def _fold(op: str, args: tuple) -> Node | None:
    # Only identities that hold for every float, signed zeros, infinities and NaN included: x + -0.0,
    # x - +0.0, x * 1, x * -1, x / 1. (x + 0.0 is +0.0 at x = -0.0, and 0 * x is NaN at x = inf, so a
    # structural zero stays a term: the affine analysis drops a zero coefficient, emitted code computes it.)
    if op == "add":
        a, b = args
        if _zero(a, negative=True):
            return b
        if _zero(b, negative=True):
            return a
    elif op == "subtract":
        a, b = args
        if _zero(b, negative=False):
            return a
    elif op == "multiply":
        a, b = args
        if _is(a, 1.0):
            return b
        if _is(b, 1.0):
            return a
        if _is(a, -1.0):
            return apply("negative", b)
        if _is(b, -1.0):
            return apply("negative", a)
    elif op == "divide":
        a, b = args
        if _is(b, 1.0):
            return a
    elif op in ("negative", "positive"):
        (a,) = args
        if op == "positive":
            return a
        if a.op == "negative":
            return a.args[0]
    elif op == "where":
        c, a, b = args
        if c.op == "const":
            return a if c.value else b
        if a is b:
            return a
    return None


def call(opaque: Opaque, args: Sequence) -> list[Node]:
    """The ``opaque.size`` nodes of the results of ``opaque.func(*args)``."""
    node = _intern("call", tuple(as_node(a) for a in args), opaque)
    return [_intern("item", (node,), i) for i in range(opaque.size)]


def order(outputs: Iterable[Node]) -> list[Node]:
    """Every node ``outputs`` depend on, each after its arguments (a topological order)."""
    seen: set[int] = set()
    out: list[Node] = []
    stack = [(n, False) for n in reversed(list(outputs))]
    while stack:
        node, ready = stack.pop()
        if ready:
            out.append(node)
            continue
        if id(node) in seen:
            continue
        seen.add(id(node))
        stack.append((node, True))
        stack.extend((a, False) for a in reversed(node.args) if id(a) not in seen)
    return out


def leaves(outputs: Iterable[Node]) -> set[tuple]:
    """The names of the ``sym`` leaves ``outputs`` depend on."""
    return {n.value for n in order(outputs) if n.op == "sym"}


def evaluate(outputs: Sequence[Node], values: Mapping[tuple, Any] | Callable[[tuple], Any]) -> list:
    """The values of ``outputs`` with numpy, leaves given by ``values`` (a mapping, or a
    function of a leaf's name); leaves may carry a batch shape (all the same, or broadcastable).

    Truth values come out as numpy bools; the rest as float64.
    """
    get = values.__getitem__ if isinstance(values, Mapping) else values
    memo: dict[int, Any] = {}
    with np.errstate(all="ignore"):
        for node in order(outputs):
            if node.op == "const":
                v = np.float64(node.value)
            elif node.op == "sym":
                v = get(node.value)
                v = v if isinstance(v, np.ndarray) else np.float64(v)
            elif node.op == "call":
                v = node.value.func(*(memo[id(a)] for a in node.args))
            elif node.op == "item":
                v = _element(memo[id(node.args[0])], node.value)
            else:
                v = OPS[node.op][1](*(memo[id(a)] for a in node.args))
            memo[id(node)] = v
    return [memo[id(n)] for n in outputs]


def _element(result, i: int):
    """Element ``i`` of an opaque call's result (flattened over its leading axes, a batch kept last)."""
    if isinstance(result, (list, tuple)):
        return np.asarray(result[i], dtype=float) if not isinstance(result[i], float) else result[i]
    arr = np.asarray(result, dtype=float)
    return arr.reshape(-1)[i] if arr.ndim <= 1 else arr.reshape(-1, arr.shape[-1])[i]


def power(a, b) -> Node:
    """``a ** b`` as numpy computes it on float arrays: a constant exponent 2, 0.5 or -1 is
    ``square``, ``sqrt`` or ``reciprocal`` (numpy's fast paths, which differ from ``pow`` at -0 and -inf)."""
    b = as_node(b)
    if b.op == "const" and b.value in (2.0, 0.5, -1.0):
        return apply({2.0: "square", 0.5: "sqrt", -1.0: "reciprocal"}[b.value], a)
    return apply("power", a, b)


def _binary(op: str, reflected: bool = False):
    def method(self, other):
        if not isinstance(other, (Node, bool, int, float, np.bool_, np.integer, np.floating)):
            return NotImplemented           # arrays: numpy (or the traced array) takes it
        return apply(op, other, self) if reflected else apply(op, self, other)
    method.__name__ = op
    return method


def _unary(op: str):
    def method(self):
        return apply(op, self)
    method.__name__ = op
    return method


def _boolean(op: str, reflected: bool = False):
    def method(self, other):
        if not isinstance(other, (Node, bool, np.bool_)):
            return NotImplemented
        return apply(op, other, self) if reflected else apply(op, self, other)
    return method


def _power(self, other):
    if not isinstance(other, (Node, bool, int, float, np.bool_, np.integer, np.floating)):
        return NotImplemented
    return power(self, other)


def _rpower(self, other):
    if not isinstance(other, (Node, bool, int, float, np.bool_, np.integer, np.floating)):
        return NotImplemented
    return power(other, self)


# The operators and the methods numpy's object loops call (``np.sin`` on an object array calls
# each element's ``sin()``): a node that lost its array (``np.asarray(traced)``) traces on.
for _dunder, _op in (("add", "add"), ("sub", "subtract"), ("mul", "multiply"), ("truediv", "divide"),
                     ("floordiv", "floor_divide"), ("mod", "remainder")):
    setattr(Node, f"__{_dunder}__", _binary(_op))
    setattr(Node, f"__r{_dunder}__", _binary(_op, reflected=True))
for _dunder, _op in (("lt", "less"), ("le", "less_equal"), ("gt", "greater"), ("ge", "greater_equal")):
    setattr(Node, f"__{_dunder}__", _binary(_op))
for _dunder, _op in (("and", "logical_and"), ("or", "logical_or"), ("xor", "logical_xor")):
    setattr(Node, f"__{_dunder}__", _boolean(_op))
    setattr(Node, f"__r{_dunder}__", _boolean(_op, reflected=True))
Node.__pow__, Node.__rpow__ = _power, _rpower
Node.__neg__, Node.__pos__, Node.__abs__ = _unary("negative"), _unary("positive"), _unary("absolute")
Node.__invert__ = _unary("logical_not")
for _op, (_arity, _) in OPS.items():
    if _arity == 1:
        setattr(Node, _op, _unary(_op))
    elif _arity == 2:
        setattr(Node, _op, _binary(_op))
del _dunder, _op, _arity
