"""Traced arrays: numpy arrays whose elements are graph nodes.

A :class:`Traced` is an object-dtype ``np.ndarray`` holding one
:class:`~blockflow.compiler.graph.Node` per element. It implements numpy's
``__array_ufunc__`` and ``__array_function__`` protocols, so a block method
written with numpy (the batch rule: no ``float()``, no Python ``if`` on
values, no in-place writes into inputs) runs on it unchanged and builds the
expression graph of what it computes, element by element. Plain arrays and
numbers mix in as constants. What cannot be followed (a value read as a
Python bool, a cast to float, a traced index, a numpy function with no rule
here) raises :class:`~blockflow.compiler.graph.NotTraceable` with the reason.

The rules for numpy's array functions live in
:mod:`blockflow.compiler.traced_functions`, which registers them in
:data:`FUNCTIONS` when imported (:mod:`blockflow.compiler.tracer` imports it);
this module holds the array class, the ufuncs and the reductions.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from .graph import BOOLEAN, OPS, REASONS, Node, NotTraceable, apply, as_node, const, power

#: Numpy ufuncs that are one graph op under another name (on the real values a trace carries).
ALIASES = {"true_divide": "divide", "fabs": "absolute", "conjugate": "positive", "abs": "absolute"}
#: Bitwise ufuncs on truth values are the logical ones (``(a > 0) & (b < 1)``).
BITWISE = {"bitwise_and": "logical_and", "bitwise_or": "logical_or", "bitwise_xor": "logical_xor",
           "invert": "logical_not"}
#: Reductions: op -> the value of an empty reduction (None: numpy refuses it).
REDUCE = {"add": 0.0, "multiply": 1.0, "maximum": None, "minimum": None, "fmax": None, "fmin": None,
          "logical_and": True, "logical_or": False}
#: numpy's block of its pairwise summation (``PW_BLOCKSIZE``).
_PW_BLOCK = 128
#: numpy function -> its rule for traced arrays; :mod:`blockflow.compiler.traced_functions` fills it
#: when imported (the tracer imports it).
FUNCTIONS: dict = {}


class Traced(np.ndarray):
    """An object array of graph nodes standing for a float array during tracing.

    Make one with :func:`traced_array`; numpy operations on it return new
    ``Traced`` arrays (indexing a single element gives a 0-d ``Traced``).
    Converting one to a Python bool, float or int raises
    :class:`~blockflow.compiler.graph.NotTraceable`, as does writing into a
    read-only one (the inputs of a traced method).
    """

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kwargs):
        name = ufunc.__name__
        if method == "__call__":
            result = ufunc_call(name, inputs, kwargs)
        elif method == "reduce":
            result = reduce(name, inputs[0], **kwargs)
        elif method == "accumulate":
            result = accumulate(name, inputs[0], **kwargs)
        else:
            raise NotTraceable(f"calls np.{name}.{method}, which the tracer does not follow; "
                               f"write it with np.{name}(...) and indexing, or wrap it in opaque()")
        if out is not None:
            return store(out[0] if isinstance(out, tuple) else out, result)
        return result

    def __array_function__(self, func, types, args, kwargs):
        impl = FUNCTIONS.get(func)
        if impl is None:
            raise NotTraceable(f"calls np.{_qualname(func)}, which the tracer does not follow (no rule for it); "
                               "write it with the numpy functions the tracer knows, or wrap the call in "
                               "blockflow.compiler.tracer.opaque()")
        return impl(*args, **kwargs)

    # -- conversions that cannot be traced --------------------------------------------
    def __bool__(self):
        raise NotTraceable(REASONS["bool"])

    def __float__(self):
        raise NotTraceable(REASONS["float"])

    def __int__(self):
        raise NotTraceable(REASONS["int"])

    __index__ = __int__
    __complex__ = __float__

    def __floor__(self):
        return ufunc_call("floor", (self,), {})

    def __ceil__(self):
        return ufunc_call("ceil", (self,), {})

    def __trunc__(self):
        return ufunc_call("trunc", (self,), {})

    def __round__(self, ndigits=None):
        if ndigits:
            raise NotTraceable("rounds a traced value to decimals with round(v, n); use np.round(v, n)")
        return ufunc_call("rint", (self,), {})

    def __repr__(self) -> str:              # the plain array's repr: indexing here would wrap each element
        return f"Traced({np.ndarray.__repr__(self.view(np.ndarray))})"

    def __str__(self) -> str:
        return np.ndarray.__str__(self.view(np.ndarray))

    # -- indexing: a single element is a 0-d array, so numpy's protocols still see it ---
    def __getitem__(self, key):
        check_key(key)
        found = super().__getitem__(key)
        return found if isinstance(found, np.ndarray) else scalar(found)

    def __setitem__(self, key, value) -> None:
        check_key(key)
        if not self.flags.writeable:
            raise NotTraceable(in_place(self))
        super().__setitem__(key, objects(value))

    # numpy's fast paths for a ** 2, a ** 0.5 and a ** -1 on float arrays (square, sqrt, reciprocal)
    def __pow__(self, other):
        return elementwise(power, self, other)

    def __rpow__(self, other):
        return elementwise(power, other, self)

    def __ipow__(self, other):
        return store(self, elementwise(power, self, other))


def _method(op: str):
    def method(self):
        return ufunc_call(op, (self,), {})
    method.__name__ = op
    return method


# numpy's object loops call a method named after the ufunc (``np.sin`` on a plain object array of
# 0-d traced arrays calls each one's ``sin()``).
for _op, (_arity, _) in OPS.items():
    if _arity == 1 and not hasattr(np.ndarray, _op):
        setattr(Traced, _op, _method(_op))
del _op, _arity


def _qualname(func) -> str:
    module = getattr(func, "__module__", "") or ""
    name = getattr(func, "__name__", repr(func))
    return f"{module[len('numpy.'):]}.{name}" if module.startswith("numpy.") and "._" not in module else name


# -- making traced arrays ------------------------------------------------------------------
def traced_array(nodes, shape: tuple[int, ...] = None, *, label: str | None = None,
                 writeable: bool = True) -> Traced:
    """A :class:`Traced` of ``nodes`` (any iterable of nodes or numbers) in ``shape`` (C order).

    Parameters
    ----------
    nodes : iterable of Node or float
        The elements, flattened.
    shape : tuple of int, optional
        The shape (default: one axis).
    label : str, optional
        What the array is (``"x"``, ``"u['u']"``), named in the message of a write into it.
    writeable : bool
        False makes it read-only (an input of a traced method).

    Returns
    -------
    Traced
    """
    items = [as_node(n) for n in nodes]
    arr = np.empty(len(items), dtype=object)
    arr[:] = items
    out = arr.reshape(shape if shape is not None else (len(items),)).view(Traced)
    if label is not None:
        out.label = label
    out.flags.writeable = writeable
    return out


def scalar(node) -> Traced:
    """``node`` as a 0-d :class:`Traced` (what indexing one element gives)."""
    arr = np.empty((), dtype=object)
    arr[()] = as_node(node)
    return arr.view(Traced)


_AS_NODE = np.frompyfunc(as_node, 1, 1)
_CONST = np.frompyfunc(const, 1, 1)


def objects(value) -> np.ndarray:
    """``value`` (traced, numeric, nested lists of them) as a plain object ndarray of nodes."""
    if isinstance(value, Traced):
        arr = value.view(np.ndarray)
        return arr if all(isinstance(v, Node) for v in arr.flat) else _nodes(arr)
    if isinstance(value, Node):
        arr = np.empty((), dtype=object)
        arr[()] = value
        return arr
    if isinstance(value, np.ndarray) and value.dtype != object:
        if value.dtype.kind not in "biuf":
            raise NotTraceable(f"mixes a {value.dtype} array into traced arithmetic; only real numbers trace")
        return _nodes(np.asarray(_CONST(value), dtype=object))
    try:
        arr = np.array(value, dtype=object)
    except ValueError as exc:
        raise NotTraceable(f"builds an array from a ragged sequence ({exc}); the elements must have one shape, "
                           "as they would in numpy") from None
    return _nodes(arr)


def _nodes(arr: np.ndarray) -> np.ndarray:
    try:
        out = _AS_NODE(arr)
    except TypeError as exc:
        raise NotTraceable(f"mixes a value that is not a number into traced arithmetic ({exc})") from None
    if not isinstance(out, np.ndarray):
        return objects(out)
    return out


def wrap(result) -> Traced:
    """A numpy result (an object array of nodes, or one node) as a :class:`Traced`."""
    if isinstance(result, Traced):
        return result
    if not isinstance(result, np.ndarray):
        return scalar(result)
    return (_nodes(result) if result.dtype == object else objects(result)).view(Traced)


def check_key(key) -> None:
    """Refuse an index that is a traced value (it would depend on values)."""
    for k in key if isinstance(key, tuple) else (key,):
        if isinstance(k, (Traced, Node)) or (isinstance(k, np.ndarray) and k.dtype == object):
            nodes = objects(k).ravel()
            if nodes.size and all(n.op in BOOLEAN for n in nodes):
                raise NotTraceable("selects elements with a traced mask (a[x > 0]): which elements are chosen "
                                   "depends on values; use np.where(mask, a, other)")
            raise NotTraceable(REASONS["int"])


def in_place(arr: np.ndarray) -> str:
    """The reason for a write into the read-only traced array ``arr``."""
    found = arr
    while found is not None:
        label = getattr(found, "label", None)
        if label:
            base = label.split("[")[0]
            return (f"writes into its input {label} (in place); work on a copy: "
                    f"{base} = {base}.copy(), or build a new array (np.where, np.concatenate)")
        found = found.base
    return "writes into a read-only array (a broadcast view, say); make a copy first (np.array(v) or v.copy())"


def store(target, result):
    """``result`` written into ``target`` (a ufunc's ``out=``, ``a += b``), as numpy would."""
    if isinstance(target, Traced):
        if not target.flags.writeable:
            raise NotTraceable(in_place(target))
        np.ndarray.__setitem__(target, Ellipsis, objects(result))
        return target
    if isinstance(target, np.ndarray) and target.dtype == object:
        target[...] = objects(result)
        return target
    raise NotTraceable(REASONS["float"])


# -- element by element ----------------------------------------------------------------------------
@functools.cache
def _vectorised(func, nin: int):
    return np.frompyfunc(func, nin, 1)


def elementwise(func, *args) -> Traced:
    """``func`` (of nodes, giving a node) applied element by element with numpy's broadcasting."""
    arrays = [objects(a) for a in args]
    return wrap(_vectorised(func, len(arrays))(*arrays))


def is_truth(node: Node) -> bool:
    """True when ``node`` is a truth value (a comparison, a logical op, a 0/1 constant)."""
    if node.op in BOOLEAN:
        return True
    if node.op == "const":
        return node.value in (0.0, 1.0)
    if node.op == "where":
        return is_truth(node.args[1]) and is_truth(node.args[2])
    return False


def ufunc_call(name: str, inputs: tuple, kwargs: dict) -> Traced:
    """``np.<name>(*inputs)`` on traced arguments."""
    where = kwargs.get("where", True)
    if not (where is True or (isinstance(where, np.ndarray) and where.dtype == bool and where.all())):
        raise NotTraceable(f"calls np.{name}(..., where=mask): write np.where(mask, np.{name}(...), other)")
    name = ALIASES.get(name, name)
    if name == "matmul":
        return FUNCTIONS[np.matmul](*inputs)
    if name == "clip":
        return clip3(*inputs)
    if name == "power":
        return elementwise(power, *inputs)
    if name in BITWISE:
        return _bitwise(name, inputs)
    if name not in OPS or name == "where":
        raise NotTraceable(f"calls np.{name}, which the graph has no operation for; write it with the "
                           "operations it has (arithmetic, comparisons, np.where, the math ufuncs) or wrap "
                           "it in opaque()")
    if name in ("subtract", "negative"):
        _refuse_boolean_arithmetic(name, inputs)
    return elementwise(functools.partial(apply, name), *inputs)


def _bitwise(name: str, inputs: tuple) -> Traced:
    arrays = [objects(a) for a in inputs]
    if not all(is_truth(n) for a in arrays for n in a.flat):
        symbol = {"bitwise_and": "&", "bitwise_or": "|", "bitwise_xor": "^", "invert": "~"}[name]
        raise NotTraceable(f"applies {symbol} to values that are not truth values (numpy refuses it on floats); "
                           f"use np.{BITWISE[name]} or compare first")
    return elementwise(functools.partial(apply, BITWISE[name]), *arrays)


def _refuse_boolean_arithmetic(name: str, inputs: tuple) -> None:
    arrays = [objects(a) for a in inputs]
    if all(a.size and all(n.op in BOOLEAN for n in a.flat) for a in arrays):
        raise NotTraceable(f"applies np.{name} to truth values, which numpy refuses on bool arrays; "
                           "use np.logical_xor / np.logical_not, or convert with np.where(c, 1.0, 0.0)")


def clip3(a, lower, upper) -> Traced:
    """``np.clip(a, lower, upper)``: ``minimum(maximum(a, lower), upper)`` (either bound may be None).

    The same values as numpy's clip loop, NaN included, except the sign of a zero: numpy keeps
    ``a`` when it equals the bound (``clip(-0.0, 0.0, 1)`` is ``-0.0``), ``maximum`` gives ``0.0``.
    """
    out = a
    if lower is not None:
        out = elementwise(functools.partial(apply, "maximum"), out, lower)
    if upper is not None:
        out = elementwise(functools.partial(apply, "minimum"), out, upper)
    return wrap(objects(out))


# -- reductions --------------------------------------------------------------------------------
def _axes(ndim: int, axis) -> tuple[int, ...]:
    if axis is None:
        return tuple(range(ndim))
    axes = axis if isinstance(axis, tuple) else (axis,)
    out = []
    for a in axes:
        a = int(a)
        if not -ndim <= a < ndim:
            raise np.exceptions.AxisError(a, ndim)
        out.append(a % ndim)
    return tuple(sorted(set(out)))


def pairwise_sum(items: list) -> Node:
    """``sum(items)`` in the order of numpy's pairwise summation (what ``np.sum`` does on a
    contiguous float axis): sequential below 8 elements, 8 partial sums up to 128, halves above."""
    n = len(items)
    if n < 8:
        total: Any = const(0.0)
        for item in items:
            total = apply("add", total, item)
        return total
    if n <= _PW_BLOCK:
        r = list(items[:8])
        i = 8
        while i < n - n % 8:
            r = [apply("add", r[j], items[i + j]) for j in range(8)]
            i += 8
        total = apply("add", apply("add", apply("add", r[0], r[1]), apply("add", r[2], r[3])),
                      apply("add", apply("add", r[4], r[5]), apply("add", r[6], r[7])))
        for item in items[i:]:
            total = apply("add", total, item)
        return total
    half = n // 2
    half -= half % 8
    return apply("add", pairwise_sum(items[:half]), pairwise_sum(items[half:]))


def _fold(op: str, items: list, initial) -> Node:
    if op in ("logical_and", "logical_or"):
        items = [n if n.op in BOOLEAN else apply("not_equal", n, 0.0) for n in items]
    if initial is not None:
        items = [as_node(initial), *items]
    if not items:
        empty = REDUCE[op]
        if empty is None:
            raise ValueError(f"zero-size array to reduction operation {op} which has no identity")
        return const(empty)
    total = items[0]
    for item in items[1:]:
        total = apply(op, total, item)
    return total


def reduce(name: str, a, axis=0, dtype=None, out=None, keepdims: bool = False, initial=None,
           where=True) -> Traced:
    """``np.<name>.reduce(a, axis, keepdims=, initial=)`` on a traced array."""
    name = BITWISE.get(name, name)
    if name not in REDUCE:
        raise NotTraceable(f"reduces with np.{name}, which the tracer does not follow; reductions trace for "
                           f"{', '.join('np.' + k for k in REDUCE)}")
    if where is not True:
        raise NotTraceable(f"reduces with np.{name}(..., where=mask): use np.where(mask, a, identity) first")
    arr = objects(a)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    axes = _axes(arr.ndim, axis)
    rest = [d for d in range(arr.ndim) if d not in axes]
    moved = np.transpose(arr, rest + list(axes))
    kept = moved.shape[:len(rest)]
    rows = moved.reshape(*kept, -1)
    # numpy sums a contiguous run of axes (the last ones, or all) pairwise, any other axis in order
    # (after the initial value, if any: numpy's inner loop adds the pairwise sum to it)
    pairwise = name == "add" and axes == tuple(range(arr.ndim - len(axes), arr.ndim))
    result = np.empty(kept, dtype=object)
    for index in np.ndindex(*kept):
        items = list(rows[index])
        if pairwise:
            total = pairwise_sum(items)
            result[index] = total if initial is None else apply("add", as_node(initial), total)
        else:
            result[index] = _fold(name, items, initial)
    if keepdims:
        result = result.reshape([1 if d in axes else s for d, s in enumerate(arr.shape)])
    if out is not None:
        return store(out[0] if isinstance(out, tuple) else out, result)
    return wrap(result)


def accumulate(name: str, a, axis=0, dtype=None, out=None) -> Traced:
    """``np.<name>.accumulate(a, axis)`` (running sums or products) on a traced array."""
    if name not in ("add", "multiply", "maximum", "minimum"):
        raise NotTraceable(f"accumulates with np.{name}, which the tracer does not follow")
    arr = objects(a)
    axis = _axes(arr.ndim, axis)[0]
    moved = np.moveaxis(arr, axis, -1).copy()
    for index in np.ndindex(*moved.shape[:-1]):
        row = moved[index]
        for i in range(1, row.shape[0]):
            row[i] = apply(name, row[i - 1], row[i])
    result = np.moveaxis(moved, -1, axis)
    if out is not None:
        return store(out[0] if isinstance(out, tuple) else out, result)
    return wrap(result)
