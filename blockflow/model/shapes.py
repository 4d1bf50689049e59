"""Shape rules for the values that flow between blocks.

Every signal, state slice and derivative is ``(width,)`` for one sample or
``(width, B)`` for a batch of ``B`` columns. :func:`conform` checks what a
block returned against that shape; :func:`fit` is the more lenient rule for
what user functions return (``Source``, ``Function``), and :func:`probe`
finds the output width of a user function at construction.

A value that lacks the batch axis inside a batch of B > 1 columns raises
:class:`NoBatchAxis`: broadcasting it would hide a block that computed one
column (or reduced over the batch), so the engine evaluates such a block one
column at a time instead, with a warning.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import BlockEvaluationError, ParameterError
from .checks import real_array


class NoBatchAxis(BlockEvaluationError):
    """A value without the batch axis inside a batch of more than one column."""


def _symbolic(value) -> bool:
    """Whether ``value`` is the tracer's: an array of graph nodes (an object-dtype subclass of ndarray,
    ``blockflow.compiler.tracer.Traced``) rather than numbers."""
    return isinstance(value, np.ndarray) and type(value) is not np.ndarray and value.dtype.hasobject


def _as_float(value, shape, what: str) -> np.ndarray:
    if _symbolic(value):        # a traced method: shaped by the same rules, never cast
        return value
    if np.iscomplexobj(value) and np.any(np.imag(value) != 0):
        raise BlockEvaluationError(f"{what}: returned complex {value!r}, expected real values of shape {shape}")
    try:
        return np.asarray(np.real(value) if np.iscomplexobj(value) else value, dtype=float)
    except (TypeError, ValueError, OverflowError):      # an int past float64 too
        raise BlockEvaluationError(
            f"{what}: returned {type(value).__name__} {value!r}, expected a numeric array of shape {shape}"
        ) from None


def _missing_axis(what: str, arr: np.ndarray, shape: tuple[int, ...]) -> NoBatchAxis:
    return NoBatchAxis(f"{what}: returned shape {arr.shape}, expected shape {shape}; inside a batch of {shape[1]} "
                       f"columns every value carries the batch axis (B = x.shape[-1]; a constant c becomes "
                       f"np.broadcast_to(c[:, None], {shape}))")


def conform(value, width: int, batch: tuple[int, ...], what: str, *, broadcast: bool = False) -> np.ndarray:
    """Return ``value`` as an array of shape ``(width, *batch)``, or raise.

    What a block returns must have that shape. Unambiguous forms are taken
    as they are: a number for a one-element port or state, and ``(width,)``
    in a batch of one column. A scalar for a two-element port is a
    :class:`BlockEvaluationError` naming ``what``; a value without the batch
    axis in a batch of B > 1 columns is a :class:`NoBatchAxis`. Complex
    values are refused.

    Parameters
    ----------
    value : array_like
        What the block returned.
    width : int
        The port's or state's width.
    batch : tuple of int
        ``()`` for one sample, ``(B,)`` for a batch.
    what : str
        Who returned it, for the message (``"block 'plant' output 'y'"``).
    broadcast : bool
        The lenient rule for values a person types (test inputs): a scalar,
        or a ``(width,)`` / ``(width, 1)`` value inside a batch, is broadcast.

    Returns
    -------
    ndarray
        ``(width, *batch)``.

    Raises
    ------
    BlockEvaluationError
        If the value has another shape or is complex.
    NoBatchAxis
        If the value lacks the batch axis in a batch of B > 1 columns.
    """
    shape = (width, *batch)
    arr = _as_float(value, shape, what)
    if arr.shape == shape:
        return arr
    if (batch in ((), (1,)) and arr.shape == (width,)) or (arr.ndim == 0 and width == 1 and batch in ((), (1,))):
        return arr.reshape(shape)     # one sample or one column: nothing is ambiguous
    if broadcast:
        if arr.ndim == 0:
            return np.broadcast_to(arr, shape)
        if batch and arr.shape in ((width,), (width, 1)):
            return np.broadcast_to(arr.reshape(width, 1), shape)
    if batch and (arr.ndim == 0 or arr.shape in ((width,), (width, 1))):
        raise _missing_axis(what, arr, shape)
    if arr.ndim == 0:
        hint = f"; a scalar is not broadcast: return {width} values, shape {shape}"
    else:
        hint = f" (width {width}" + (f", batch of {batch[0]} columns)" if batch else ")")
    raise BlockEvaluationError(f"{what}: returned shape {arr.shape}, expected shape {shape}{hint}")


def fit(value: Any, width: int, batch: tuple[int, ...], scalar_valued: bool, what: str, *,
        constant: bool = True) -> np.ndarray:
    """Shape what a user function returned into ``(width, *batch)``.

    Accepted: that shape; a scalar (broadcast to every element of the
    port); a list whose elements broadcast together (such as
    ``[np.sin(t), 1.0]``); for a function whose value is a scalar
    (``scalar_valued``), one value per batch column, shape ``batch``; and,
    with ``constant=True`` (a function of time only), a value without the
    batch axis, taken as constant over the batch.

    Parameters
    ----------
    value : array_like
        What the function returned.
    width : int
        The port's width.
    batch : tuple of int
        ``()`` for one sample, ``(B,)`` for a batch.
    scalar_valued : bool
        The function's value is a scalar (see :func:`probe`).
    what : str
        Who returned it, for the message.
    constant : bool
        ``True`` for a function of time only. With ``False`` (a function of
        inputs, which may reduce over them) a value without the batch axis
        in a batch of B > 1 columns raises :class:`NoBatchAxis`.

    Returns
    -------
    ndarray
        ``(width, *batch)`` (possibly a read-only broadcast view).
    """
    shape = (width, *batch)
    if isinstance(value, (list, tuple)):
        try:
            # [np.sin(t), 1.0]: elements of different shapes, stacked after broadcasting
            arr = np.stack(np.broadcast_arrays(*(_as_float(v, shape, what) for v in value)))
        except ValueError:
            raise BlockEvaluationError(f"{what}: returned {value!r}, whose elements do not broadcast together; "
                                       f"expected shape {shape}") from None
    else:
        arr = _as_float(value, shape, what)
    if arr.shape == shape:
        return arr
    if scalar_valued and batch and arr.shape == batch:
        return arr[np.newaxis].reshape(shape) if width == 1 else np.broadcast_to(arr[np.newaxis], shape)
    if batch and batch != (1,) and not constant and arr.shape in ((), (width,), (1,), (width, 1)):
        raise _missing_axis(what, arr, shape)
    if batch and arr.ndim == 1:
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

    Parameters
    ----------
    owner : str
        The block class, for messages.
    func : callable
        The user's function.
    args : tuple
        Sample arguments to call it with.
    width : int or None
        The width the user declared, or None to take the result's.
    call : str
        How the call reads in messages (``"func(0.0)"``).

    Returns
    -------
    width : int
        The output width.
    scalar_valued : bool
        The result has one element (so one value per batch column, shape
        ``(B,)``, is how it vectorises over time or inputs).

    Raises
    ------
    ParameterError
        If the call fails or its result is not a scalar or 1-D numeric array
        (of ``width`` if given).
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
