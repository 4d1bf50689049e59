"""Helpers shared by the library blocks: argument checks and batch-aware shaping.

Conventions these helpers implement (see ``blockflow.block``): a signal is
``(width,)`` or ``(width, B)``; ``t`` is a float or ``(B,)``; a parameter
value has its declared shape, optionally followed by one trailing batch axis
(a scalar parameter swept over ``B`` values is ``(B,)``, a matrix ``(m, n, B)``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blockflow import ParameterError
from blockflow.model import (  # noqa: F401  (the library's argument checks are the engine's)
    MAX_WIDTH,
    check_array,
    check_count,
    check_initial,
    finite_array,
    fmt,
    is_int,
    real_array,
)

#: The most ports a count may create one by one (``Mux(k)``, ``Sum(k)``): a larger
#: count is a mistake, and would take that many declarations.
MAX_PORTS = 10_000


def check_widths(owner: str, name: str, value: Any) -> tuple[int, ...]:
    """Port widths from ``value``: an int k means k ports of width 1, a
    sequence gives the width of each port."""
    if is_int(value):
        return (1,) * check_count(owner, name, value, maximum=MAX_PORTS)
    try:
        widths = () if isinstance(value, (str, bytes)) else tuple(value)
    except Exception:       # not iterable, or an object whose iteration raises (a control.TransferFunction)
        widths = ()
    if not widths or not all(is_int(w) and 1 <= w <= MAX_WIDTH for w in widths):
        raise ParameterError(
            f"{owner} parameter {name!r}: got {value!r}, expected a positive integer "
            "(that many width-1 ports) or a non-empty sequence of positive integer widths",
            name=name, value=value, block=owner,
        )
    return tuple(int(w) for w in widths)


def common_width(owner: str, values: dict[str, np.ndarray]) -> int:
    """The width shared by parameters that are each a scalar or a 1-D array."""
    widths = {name: v.shape[0] for name, v in values.items() if v.ndim == 1}
    if len(set(widths.values())) > 1:
        given = ", ".join(f"{name!r} of length {w}" for name, w in widths.items())
        first = next(iter(widths.values()))
        odd = next(name for name, w in widths.items() if w != first)   # the first that differs
        raise ParameterError(
            f"{owner}: parameters {', '.join(map(repr, values))} must be scalars or arrays of one "
            f"length; got {given}",
            name=odd, value=values[odd], block=owner,
        )
    return next(iter(widths.values()), 1)


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` for ``M`` of shape (m, n) or (m, n, B) and ``v`` of shape (n,) or (n, B).

    Summed left to right, ``M[:, 0] v[0] + M[:, 1] v[1] + ...`` (a running sum, ``np.add.accumulate``, which
    adds in order): the order of the block's traced graph and of the code compiled from it. numpy's
    ``@`` calls BLAS, whose kernels (blocked sums, fused multiply-adds) round differently from one
    machine to the next.
    """
    if M.shape[1] == 0:
        return np.zeros((M.shape[0], *np.broadcast_shapes(M.shape[2:], v.shape[1:])))
    if M.ndim == 2 and v.ndim == 2:         # a batch of vectors: (m, n, 1) against (1, n, B)
        M = M[:, :, np.newaxis]
    products = M * (v[np.newaxis] if v.ndim == M.ndim - 1 else v[np.newaxis, :, np.newaxis])
    return np.add.accumulate(products, axis=1)[:, -1]


def lift(t, values: list[np.ndarray], base_ndims: list[int], x=None) -> list[np.ndarray]:
    """Shape parameters of base shape ``()`` or ``(w,)`` so they broadcast
    with each other and with ``t`` into ``(w,)`` or ``(w, B)``.

    A value with a trailing batch axis is batched; if ``t`` is an array, the
    block's state ``x`` has a batch axis (a source has ``x`` of shape ``(0, B)``
    in a batch) or any value is batched, every value gets a second axis (of
    length 1 or B).
    """
    batched = (np.ndim(t) > 0 or (x is not None and np.ndim(x) > 1)
               or any(v.ndim > nd for v, nd in zip(values, base_ndims, strict=True)))
    out = []
    for v, nd in zip(values, base_ndims, strict=True):
        if nd == 0:
            v = v[np.newaxis, ...]
        if batched and v.ndim == 1:
            v = v[:, np.newaxis]
        out.append(v)
    return out


def as_width(y: np.ndarray, width: int, t, x=None) -> np.ndarray:
    """Broadcast a lifted result ``(1 or w,)`` / ``(1 or w, 1 or B)`` to
    ``(w,)`` / ``(w, B)``, with ``B`` taken from the result, from ``t`` or
    from the block's state ``x`` (``(n, B)`` in a batch)."""
    batch = np.broadcast_shapes(y.shape[1:], np.shape(t), np.shape(x)[1:] if x is not None else ())
    return np.broadcast_to(y, (width, *batch))
