"""Opaque calls: a function inside a traced block method that is not traced, one node of the graph.

A block author wraps a call the tracer cannot follow (a table lookup, a
solver) in :func:`opaque`. Outside tracing it is the call itself; while the
method is traced, it becomes a :class:`~blockflow.compiler.graph.Opaque` call
node whose function takes the arguments' elements, rebuilds the arguments
(with a trailing batch axis, if the elements carry one) and returns
``(size, *batch)`` values.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..errors import BlockEvaluationError, ParameterError
from . import graph
from .graph import Node, Opaque
from .traced_array import Traced, objects, traced_array


def _is_traced(value) -> bool:
    if isinstance(value, (Traced, Node)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype == object
    if isinstance(value, (list, tuple)):
        return any(_is_traced(v) for v in value)
    return False


def opaque(func: Callable, *args, size: int, label: str):
    """Call ``func(*args)`` inside a block method without tracing into it.

    Outside tracing this is ``func(*args)``. While the method is traced, the call becomes one
    node of the graph (an :class:`~blockflow.compiler.graph.Opaque`): the code derived from
    the graph calls ``func`` with the arguments' values (shaped as given, with a trailing
    batch axis in a batch) and reads ``size`` values from its result.

    Parameters
    ----------
    func : callable
        A function of arrays that returns ``size`` values (shape ``(size,)``, or ``(size, B)``
        for arguments with a batch axis ``B``).
    *args : array_like
        Its arguments: numbers or arrays (traced or not).
    size : int
        How many values ``func`` returns.
    label : str
        Its name in messages and generated code.

    Returns
    -------
    object
        ``func(*args)``; while tracing, a ``(size,)`` traced array.
    """
    if not callable(func):
        raise ParameterError(f"opaque: func got {func!r}, expected a callable", name="func", value=func)
    if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ParameterError(f"opaque({label!r}): size got {size!r}, expected an integer >= 1", name="size",
                             value=size)
    if not isinstance(label, str) or not label:
        raise ParameterError(f"opaque: label got {label!r}, expected a non-empty string", name="label", value=label)
    if not any(_is_traced(a) for a in args):
        return func(*args)
    arrays = [objects(a) for a in args]
    shapes = [a.shape for a in arrays]

    size = int(size)

    def flat(*elements):
        batch = np.broadcast_shapes(*(np.shape(e) for e in elements))
        rebuilt, k = [], 0
        for shape in shapes:
            n = math.prod(shape)
            rebuilt.append(_assemble(elements[k:k + n], shape, batch))
            k += n
        return _result(func(*rebuilt), size, batch, label)

    def numba_form():
        from ..runtime.emit_calls import regrouped

        return regrouped(func, shapes, size)

    flat.numba_form = numba_form                # what the compiled model calls (see blockflow.runtime.emit)
    flat.__blockflow_target__ = func
    nodes = graph.call(Opaque(flat, size, label), [n for a in arrays for n in a.flat])
    return traced_array(nodes)


def _assemble(parts, shape: tuple[int, ...], batch: tuple[int, ...]) -> np.ndarray:
    """Elements (floats, or arrays of the batch shape) back into an argument of ``shape`` (batch last)."""
    if not parts:
        return np.zeros(shape + batch)
    arr = np.stack([np.broadcast_to(np.asarray(e, dtype=float), batch) for e in parts])
    return arr.reshape(shape + batch)


def _result(value, size: int, batch: tuple[int, ...], label: str) -> np.ndarray:
    """What an opaque function returned, as ``(size, *batch)``: one value per batch column for a
    one-value function, a value without the batch axis taken as the same for every column."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":          # complex or objects: not cast (the imaginary part would go)
        raise BlockEvaluationError(f"opaque function {label!r} returned {arr.dtype} values, expected real numbers")
    arr = arr.astype(float, copy=False)
    if arr.shape == (size, *batch):
        return arr
    if size == 1 and batch and arr.shape == batch:
        return arr[np.newaxis]
    if arr.size == size and arr.ndim <= 1:
        return np.broadcast_to(arr.reshape(size, *(1,) * len(batch)), (size, *batch))
    raise BlockEvaluationError(f"opaque function {label!r} returned shape {arr.shape}, expected {size} values "
                               f"(shape {(size, *batch)})")
