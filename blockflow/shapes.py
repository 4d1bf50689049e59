"""Shape rules for the values that flow between blocks.

Every signal, state slice and derivative is ``(width,)`` for one sample or
``(width, B)`` for a batch of ``B`` columns. Blocks may return anything that
broadcasts to that shape (a scalar, a list, a ``(width,)`` array inside a batch
run); :func:`conform` turns it into exactly that shape or says what is wrong.
"""

from __future__ import annotations

import numpy as np

from .errors import BlockEvaluationError


def conform(value, width: int, batch: tuple[int, ...], what: str) -> np.ndarray:
    """Return ``value`` as an array of shape ``(width, *batch)``.

    A scalar is broadcast, and so is a ``(width,)`` or ``(width, 1)`` array
    inside a batch run (a value constant over the batch); anything else that
    is not already of that shape raises a :class:`BlockEvaluationError` naming ``what``.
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
    if arr.ndim == 0:
        return np.broadcast_to(arr, shape)
    if batch and arr.shape in ((width,), (width, 1)):
        # Constant over the batch: the same value for every column.
        return np.broadcast_to(arr.reshape(width, 1), shape)
    raise BlockEvaluationError(
        f"{what}: returned shape {arr.shape}, expected shape {shape} (width {width})"
    )


def batch_shape(x: np.ndarray, what: str = "x") -> tuple[int, ...]:
    """The batch part of a state array's shape: ``()`` or ``(B,)``."""
    if x.ndim == 1:
        return ()
    if x.ndim == 2:
        return (x.shape[1],)
    raise BlockEvaluationError(f"{what}: has shape {x.shape}, expected (n,) or (n, B)")
