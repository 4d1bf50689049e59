"""The numpy functions a :class:`~blockflow.compiler.traced_array.Traced` array follows.

:data:`~blockflow.compiler.traced_array.FUNCTIONS` maps a numpy function to its rule, for
``Traced.__array_function__``; importing this module fills it. Three kinds:

* data movement (``concatenate``, ``stack``, ``reshape``, ``take``, ...):
  numpy's own function runs on the plain object arrays of nodes;
* arithmetic (``sum``, ``dot``, ``where``, ``clip``, ...): built from graph
  operations in numpy's order of evaluation on float arrays, so the graph
  computes what numpy computes;
* value-dependent functions (``sort``, ``argmax``, ``isclose``, ``interp``,
  ``linalg.solve``, ...): a ``NotTraceable`` that says why.

A numpy function absent from the table is refused by name.
"""

from __future__ import annotations

import functools

import numpy as np

from .graph import NotTraceable, apply, const
from .traced_array import (
    FUNCTIONS,
    Traced,
    accumulate,
    clip3,
    elementwise,
    objects,
    reduce,
    scalar,
    store,
    ufunc_call,
    wrap,
)


def _rule(*funcs):
    def register(impl):
        for f in funcs:
            FUNCTIONS[f] = impl
        return impl
    return register


def _plain(value):
    """``value`` with every traced array replaced by its plain object array (lists, tuples kept)."""
    if isinstance(value, Traced):
        return objects(value)
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    return value


def _wrapped(result):
    if isinstance(result, np.ndarray) or not isinstance(result, (list, tuple)):
        return wrap(result)
    return type(result)(_wrapped(r) for r in result)


def _moving(func):
    """Numpy's own ``func`` on the plain object arrays, its results traced again."""
    def impl(*args, **kwargs):
        return _wrapped(func(*_plain(args), **{k: _plain(v) for k, v in kwargs.items()}))
    return impl


for _f in (np.concatenate, np.stack, np.hstack, np.vstack, np.dstack, np.column_stack, np.atleast_1d,
           np.atleast_2d, np.atleast_3d, np.broadcast_to, np.broadcast_arrays, np.reshape, np.ravel,
           np.squeeze, np.expand_dims, np.transpose, np.moveaxis, np.swapaxes, np.rollaxis, np.tile,
           np.repeat, np.flip, np.fliplr, np.flipud, np.roll, np.take, np.take_along_axis, np.append,
           np.insert, np.delete, np.split, np.array_split, np.hsplit, np.vsplit, np.dsplit, np.diag,
           np.diagonal, np.diagflat, np.tril, np.triu, np.pad, np.block, np.real):
    FUNCTIONS[_f] = _moving(_f)


@_rule(np.copy)
def _copy(a, order="K", subok=False):
    return wrap(objects(a).copy())


@_rule(np.shape)
def _shape(a):
    return np.shape(objects(a))


@_rule(np.ndim)
def _ndim(a):
    return objects(a).ndim


@_rule(np.size)
def _size(a, axis=None):
    return np.size(objects(a), axis)


@_rule(np.iscomplexobj)
def _iscomplexobj(x):
    return False            # a trace stands for real float arrays


@_rule(np.isrealobj)
def _isrealobj(x):
    return True


@_rule(np.result_type)
def _result_type(*arrays_and_dtypes):
    return np.result_type(*(np.float64 if isinstance(a, Traced) else a for a in arrays_and_dtypes))


# -- new arrays like a traced one: constants (the trace has no uninitialised memory) --------------
def _like(a, fill, shape):
    shape = np.shape(objects(a)) if shape is None else shape
    out = np.empty(shape, dtype=object)
    out[...] = objects(fill)
    return wrap(out)


@_rule(np.zeros_like)
def _zeros_like(a, dtype=None, order="K", subok=True, shape=None, **kwargs):
    return _like(a, const(0.0), shape)


@_rule(np.empty_like)
def _empty_like(a, dtype=None, order="K", subok=True, shape=None, **kwargs):
    return _like(a, const(0.0), shape)


@_rule(np.ones_like)
def _ones_like(a, dtype=None, order="K", subok=True, shape=None, **kwargs):
    return _like(a, const(1.0), shape)


@_rule(np.full_like)
def _full_like(a, fill_value, dtype=None, order="K", subok=True, shape=None, **kwargs):
    return _like(a, fill_value, shape)


# -- arithmetic ---------------------------------------------------------------------------------
def _out(result, out):
    if out is not None:
        return store(out, result)
    return result


@_rule(np.where)
def _where(condition, x=None, y=None):
    if x is None and y is None:
        raise NotTraceable("calls np.where(condition) with one argument, whose result (the indices where it "
                           "holds) depends on values; use np.where(condition, a, b)")
    if x is None or y is None:
        raise ValueError("either both or neither of x and y should be given")
    return elementwise(functools.partial(apply, "where"), condition, x, y)


@_rule(np.select)
def _select(condlist, choicelist, default=0):
    if len(condlist) != len(choicelist):
        raise ValueError("list of cases must be same length as list of conditions")
    out = default
    for cond, choice in zip(reversed(condlist), reversed(choicelist), strict=True):
        out = elementwise(functools.partial(apply, "where"), cond, choice, out)
    return wrap(objects(out))


@_rule(np.clip)
def _clip(a, a_min=np._NoValue, a_max=np._NoValue, out=None, *, min=np._NoValue, max=np._NoValue, **kwargs):
    lower = None if a_min is np._NoValue else a_min
    upper = None if a_max is np._NoValue else a_max
    lower = lower if min is np._NoValue else min
    upper = upper if max is np._NoValue else max
    return _out(clip3(a, lower, upper), out)


def _reduction(op: str, default_axis=None):
    def impl(a, axis=default_axis, dtype=None, out=None, keepdims=False, initial=np._NoValue,
             where=True, **kwargs):
        initial = None if initial is np._NoValue else initial
        return reduce(op, a, axis=axis, out=out, keepdims=keepdims, initial=initial, where=where)
    return impl


FUNCTIONS[np.sum] = _reduction("add")
FUNCTIONS[np.prod] = _reduction("multiply")
FUNCTIONS[np.max] = FUNCTIONS[np.amax] = _reduction("maximum")
FUNCTIONS[np.min] = FUNCTIONS[np.amin] = _reduction("minimum")


@_rule(np.any)
def _any(a, axis=None, out=None, keepdims=False, *, where=True):
    return reduce("logical_or", a, axis=axis, out=out, keepdims=keepdims, where=where)


@_rule(np.all)
def _all(a, axis=None, out=None, keepdims=False, *, where=True):
    return reduce("logical_and", a, axis=axis, out=out, keepdims=keepdims, where=where)


@_rule(np.mean)
def _mean(a, axis=None, dtype=None, out=None, keepdims=False, *, where=True):
    arr = objects(a)
    total = reduce("add", arr, axis=axis, keepdims=keepdims, where=where)
    count = arr.size if axis is None else int(np.prod([arr.shape[d] for d in np.atleast_1d(axis)]))
    return _out(ufunc_call("divide", (total, float(count)), {}), out)


@_rule(np.average)
def _average(a, axis=None, weights=None, returned=False, *, keepdims=False):
    if weights is not None or returned:
        raise NotTraceable("calls np.average with weights or returned=True: write np.sum(a * w) / np.sum(w)")
    return _mean(a, axis=axis, keepdims=keepdims)


@_rule(np.cumsum)
def _cumsum(a, axis=None, dtype=None, out=None):
    arr = objects(a)
    return _out(accumulate("add", arr.ravel() if axis is None else arr, axis=0 if axis is None else axis), out)


@_rule(np.cumprod)
def _cumprod(a, axis=None, dtype=None, out=None):
    arr = objects(a)
    return _out(accumulate("multiply", arr.ravel() if axis is None else arr, axis=0 if axis is None else axis), out)


@_rule(np.diff)
def _diff(a, n=1, axis=-1, prepend=np._NoValue, append=np._NoValue):
    arr = objects(a)
    parts = [arr]
    if prepend is not np._NoValue:
        parts.insert(0, np.broadcast_to(objects(prepend), _side(arr, axis)) if np.ndim(prepend) == 0
                     else objects(prepend))
    if append is not np._NoValue:
        parts.append(np.broadcast_to(objects(append), _side(arr, axis)) if np.ndim(append) == 0
                     else objects(append))
    arr = np.concatenate(parts, axis=axis) if len(parts) > 1 else arr
    for _ in range(n):
        m = arr.shape[axis]
        hi = np.take(arr, range(1, m), axis=axis)
        lo = np.take(arr, range(m - 1), axis=axis)
        arr = objects(ufunc_call("subtract", (hi, lo), {}))
    return wrap(arr)


def _side(arr, axis):
    shape = list(arr.shape)
    shape[axis] = 1
    return tuple(shape)


@_rule(np.round, np.around)
def _round(a, decimals=0, out=None):
    """numpy's rounding of floats: ``rint`` of ``a * 10**d`` divided back (or the other way round)."""
    if decimals == 0:
        return _out(ufunc_call("rint", (a,), {}), out)
    if decimals > 0:
        f = 10.0 ** decimals
        return _out(ufunc_call("divide", (ufunc_call("rint", (ufunc_call("multiply", (a, f), {}),), {}), f), {}), out)
    f = 10.0 ** -decimals
    return _out(ufunc_call("multiply", (ufunc_call("rint", (ufunc_call("divide", (a, f), {}),), {}), f), {}), out)


# -- products: sums of products in order, a0*b0 + a1*b1 + ... -----------------------------------
def _inner(u, v) -> object:
    """``sum(u[k] * v[k])`` left to right, starting with the first product."""
    terms = [apply("multiply", p, q) for p, q in zip(u, v, strict=True)]
    if not terms:
        return const(0.0)
    total = terms[0]
    for term in terms[1:]:
        total = apply("add", total, term)
    return total


def matmul(a, b, out=None, **kwargs) -> Traced:
    """``a @ b`` with numpy's rules for 1-D operands and stacked matrices."""
    A, B = objects(a), objects(b)
    if A.ndim == 0 or B.ndim == 0:
        raise ValueError("matmul: Input operand does not have enough dimensions (a scalar: use *)")
    a2 = A[np.newaxis, :] if A.ndim == 1 else A
    b2 = B[:, np.newaxis] if B.ndim == 1 else B
    if a2.shape[-1] != b2.shape[-2]:
        raise ValueError(f"matmul: mismatch in its core dimension: shapes {A.shape} and {B.shape}")
    stack = np.broadcast_shapes(a2.shape[:-2], b2.shape[:-2])
    a2 = np.broadcast_to(a2, stack + a2.shape[-2:])
    b2 = np.broadcast_to(b2, stack + b2.shape[-2:])
    result = np.empty(stack + (a2.shape[-2], b2.shape[-1]), dtype=object)
    for index in np.ndindex(*result.shape):
        *s, i, j = index
        result[index] = _inner(a2[(*s, i)], b2[(*s, slice(None), j)])
    if A.ndim == 1:
        result = result[..., 0, :]
    if B.ndim == 1:
        result = result[..., 0]
    return _out(wrap(result), out)


FUNCTIONS[np.matmul] = matmul


@_rule(np.dot)
def _dot(a, b, out=None):
    A, B = objects(a), objects(b)
    if A.ndim == 0 or B.ndim == 0:
        return _out(ufunc_call("multiply", (A, B), {}), out)
    if B.ndim == 1:
        rows = A.reshape(-1, A.shape[-1])
        result = np.empty(rows.shape[0], dtype=object)
        for i, row in enumerate(rows):
            result[i] = _inner(row, B)
        return _out(wrap(result.reshape(A.shape[:-1])), out)
    Bm = np.moveaxis(B, -2, 0)
    cols = Bm.reshape(Bm.shape[0], -1)
    rows = A.reshape(-1, A.shape[-1])
    result = np.empty((rows.shape[0], cols.shape[1]), dtype=object)
    for i in range(rows.shape[0]):
        for j in range(cols.shape[1]):
            result[i, j] = _inner(rows[i], cols[:, j])
    return _out(wrap(result.reshape(A.shape[:-1] + Bm.shape[1:])), out)


@_rule(np.inner)
def _inner_rule(a, b):
    A, B = objects(a), objects(b)
    if A.ndim == 0 or B.ndim == 0:
        return ufunc_call("multiply", (A, B), {})
    return _dot(A, np.moveaxis(B, -1, -2) if B.ndim > 1 else B)


@_rule(np.vdot)
def _vdot(a, b):
    return scalar(_inner(objects(a).ravel(), objects(b).ravel()))


@_rule(np.outer)
def _outer(a, b, out=None):
    return _out(ufunc_call("multiply", (objects(a).ravel()[:, np.newaxis], objects(b).ravel()[np.newaxis, :]), {}),
                out)


@_rule(np.einsum)
def _einsum(*operands, out=None, optimize=False, **kwargs):
    # numpy's object einsum multiplies and adds with the nodes' operators, term after term
    return _out(wrap(np.einsum(*_plain(operands), optimize=False, **kwargs)), out)


@_rule(np.linalg.norm)
def _norm(x, ord=None, axis=None, keepdims=False):
    if ord is not None:
        raise NotTraceable("calls np.linalg.norm with ord=...: only the 2-norm (ord=None) traces; write "
                           "np.sum(np.abs(v)) or np.max(np.abs(v)) for the others")
    arr = objects(x)
    if axis is None and not keepdims:
        flat = arr.ravel()
        return scalar(apply("sqrt", _inner(flat, flat)))
    squares = ufunc_call("multiply", (arr, arr), {})
    return ufunc_call("sqrt", (reduce("add", squares, axis=axis, keepdims=keepdims),), {})


# -- refused with a reason -------------------------------------------------------------------
def _refuse(reason: str):
    def impl(*args, **kwargs):
        raise NotTraceable(reason)
    return impl


_VALUES = ("depends on the values (which elements, how many, in which order); write it with np.where, "
           "np.minimum/np.maximum or np.select, or wrap the call in opaque()")
for _f in (np.sort, np.argsort, np.argmin, np.argmax, np.unique, np.nonzero, np.flatnonzero, np.argwhere,
           np.count_nonzero, np.searchsorted, np.digitize, np.extract, np.compress, np.nanargmin, np.nanargmax):
    FUNCTIONS[_f] = _refuse(f"calls np.{_f.__name__}, whose result {_VALUES}")
for _f in (np.isclose, np.allclose, np.array_equal, np.array_equiv):
    FUNCTIONS[_f] = _refuse(f"calls np.{_f.__name__}, a test of values; compare with np.abs(a - b) <= tol "
                            "inside np.where, or check it in the constructor")
for _f in (np.interp,):
    FUNCTIONS[_f] = _refuse("calls np.interp, which the tracer does not follow (the interval depends on the "
                            "value); wrap it in opaque(np.interp, v, size=..., label=...)")
for _f in (np.linalg.solve, np.linalg.inv, np.linalg.eig, np.linalg.eigvals, np.linalg.det, np.linalg.lstsq,
           np.linalg.pinv, np.linalg.cholesky, np.linalg.qr, np.linalg.svd, np.linalg.matrix_power):
    FUNCTIONS[_f] = _refuse(f"calls np.linalg.{_f.__name__}, which the tracer does not follow; compute it in "
                            "the constructor from static values, or wrap it in opaque()")
del _f
