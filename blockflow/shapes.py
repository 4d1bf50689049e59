"""Shape rules for the values that flow between blocks.

Every signal, state slice and derivative is ``(width,)`` for one sample or
``(width, B)`` for a batch of ``B`` columns. Blocks may return anything that
broadcasts to that shape (a scalar, a list, a ``(width,)`` array inside a batch
run); :func:`conform` turns it into exactly that shape or says what is wrong.
:func:`fit` does the same, more leniently, for what user functions return,
and :func:`probe` finds the output width of a user function at construction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .checks import real_array
from .errors import BlockEvaluationError, ParameterError


def conform(value, width: int, batch: tuple[int, ...], what: str, *, broadcast: bool = False) -> np.ndarray:
    """Return ``value`` as an array of shape ``(width, *batch)``, or raise.

    What a block returns must have exactly that shape: a scalar for a
    two-element port, or a ``(width,)`` value inside a batch of ``B > 1``
    columns, is a :class:`BlockEvaluationError` naming ``what`` (broadcasting
    it would hide a block that computed one column, or forgot an element).
    In a batch of one column, ``(width,)`` is taken as that column.
    ``broadcast=True`` is the lenient rule for values a person types (test
    inputs): a scalar, or a ``(width,)`` / ``(width, 1)`` value inside a
    batch, is broadcast.
    """
    shape = (width, *batch)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BlockEvaluationError(
            f"{what}: returned {type(value).__name__} {value!r}, expected a numeric array of shape {shape}"
        ) from None
    if arr.shape == shape:
        return arr
    if batch == (1,) and arr.shape == (width,):
        return arr.reshape(shape)     # one column: nothing is ambiguous
    if broadcast:
        if arr.ndim == 0:
            return np.broadcast_to(arr, shape)
        if batch and arr.shape in ((width,), (width, 1)):
            return np.broadcast_to(arr.reshape(width, 1), shape)
    if arr.ndim == 0:
        hint = f"; a scalar is not broadcast: return {width} value{'s' if width > 1 else ''}, shape {shape}"
    elif batch and arr.shape in ((width,), (width, 1)):
        hint = (f"; inside a batch of {batch[0]} columns every value carries the batch axis "
                f"(B = x.shape[-1]; a constant c becomes np.broadcast_to(c[:, None], {shape}))")
    else:
        hint = f" (width {width}" + (f", batch of {batch[0]} columns)" if batch else ")")
    raise BlockEvaluationError(f"{what}: returned shape {arr.shape}, expected shape {shape}{hint}")


def fit(value: Any, width: int, batch: tuple[int, ...], scalar_valued: bool, what: str) -> np.ndarray:
    """Shape what a user function returned into ``(width, *batch)``.

    Accepted: that shape; a scalar; a ``(width,)`` or ``(width, 1)`` value
    constant over the batch; a list whose elements broadcast together (such
    as ``[np.sin(t), 1.0]``); and, for a function whose value is a scalar
    (``scalar_valued``), one value per batch column, shape ``batch``. A
    scalar value is broadcast to every element of the port.
    """
    shape = (width, *batch)
    try:
        if isinstance(value, (list, tuple)):
            # [np.sin(t), 1.0]: elements of different shapes, stacked after broadcasting
            arr = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in value)))
        else:
            arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BlockEvaluationError(
            f"{what}: returned {type(value).__name__} {value!r}, expected a numeric array of shape {shape}"
        ) from None
    if arr.shape == shape:
        return arr
    if scalar_valued and batch and arr.shape == batch:
        arr = arr[np.newaxis]
    elif batch and arr.ndim == 1:
        arr = arr[:, np.newaxis]
    try:
        return np.broadcast_to(arr, shape)
    except ValueError:
        raise BlockEvaluationError(
            f"{what}: returned shape {np.shape(value)}, expected shape {shape} (width {width})"
        ) from None


def batch_shape(x: np.ndarray, what: str = "x") -> tuple[int, ...]:
    """The batch part of a state array's shape: ``()`` or ``(B,)``."""
    if x.ndim == 1:
        return ()
    if x.ndim == 2:
        return (x.shape[1],)
    raise BlockEvaluationError(f"{what}: has shape {x.shape}, expected (n,) or (n, B)")


def probe(owner: str, func, args: tuple, width: int | None, call: str) -> tuple[int, bool]:
    """Call ``func(*args)`` once at construction to find the output width.

    Returns ``(width, scalar_valued)``, where ``scalar_valued`` says the
    result has one element (so one value per batch column, shape ``(B,)``, is
    how it vectorises over time or inputs); raises ParameterError if the call fails
    or its result is not a scalar or 1-D numeric array (of ``width`` if given).
    """
    try:
        with np.errstate(all="ignore"):
            result = func(*args)
    except Exception as exc:
        raise ParameterError(
            f"{owner} parameter 'func': calling {call} to check its output raised "
            f"{type(exc).__name__}: {exc}; func must accept these arguments", name="func", value=func, block=owner
        ) from exc
    try:
        arr = real_array(result, owner=owner, name="func", finite=False)
    except ParameterError:
        arr = None
    if arr is None or arr.ndim > 1 or arr.size == 0:
        got = repr(result) if arr is None else f"shape {arr.shape}"
        raise ParameterError(
            f"{owner} parameter 'func': {call} returned {got}, "
            "expected a real number or a non-empty 1-D array of real numbers", name="func", value=func, block=owner
        )
    single = arr.size == 1
    if width is None:
        return arr.size, single
    width = _count(owner, width)
    if not single and arr.shape[0] != width:
        raise ParameterError(
            f"{owner} parameter 'width': got {width}, but {call} returned {arr.shape[0]} values",
            name="width", value=width, block=owner
        )
    return width, single


def _count(owner: str, width) -> int:
    if isinstance(width, (bool, np.bool_)) or not isinstance(width, (int, np.integer)) or width < 1:
        raise ParameterError(f"{owner} parameter 'width': got {width!r}, expected an integer >= 1", name="width",
                             value=width, block=owner)
    return int(width)
