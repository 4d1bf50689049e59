"""Lookup tables: linear interpolation in a table of values, clamped at its ends."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from blockflow import Block, ParameterError
from blockflow.model import opaque

from ._util import check_count, fmt, real_array


def _grid_axis(value: Any, given: Any, axis: int | None) -> np.ndarray:
    """One axis of breakpoints: a strictly increasing 1-D array of at least 2 finite values."""
    where = "" if axis is None else f" (axis {axis})"
    expected = ("a strictly increasing 1-D array of at least 2 finite values, or a tuple of such arrays "
                "(one per axis) for an n-D table")
    arr = real_array(value, owner="LookupTable", name="breakpoints", expected=expected, finite=False)
    if arr.ndim != 1 or arr.size < 2:
        raise ParameterError(f"LookupTable parameter 'breakpoints'{where}: got shape {arr.shape}, expected "
                             f"{expected}", name="breakpoints", value=given, block="LookupTable")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"LookupTable parameter 'breakpoints'{where}: got {value!r}, expected finite "
                             "values", name="breakpoints", value=given, block="LookupTable")
    if not np.all(np.diff(arr) > 0):
        bad = int(np.argmin(np.diff(arr) > 0))
        raise ParameterError(f"LookupTable parameter 'breakpoints'{where}: got {value!r}, expected strictly "
                             f"increasing values (element {bad + 1}, {arr[bad + 1]:g}, is not above element "
                             f"{bad}, {arr[bad]:g})", name="breakpoints", value=given, block="LookupTable")
    arr.setflags(write=False)
    return arr


def _is_axes(value: Any) -> bool:
    """Whether ``breakpoints`` is a tuple (or list) of arrays, one per axis (an n-D table)."""
    if not isinstance(value, (tuple, list)) or not value:
        return False
    try:
        return all(not isinstance(v, (str, bytes)) and np.ndim(v) >= 1 for v in value)
    except ValueError:      # a ragged element: let the axis check refuse it
        return True


class LookupTable(Block):
    """Lookup table: linear interpolation in a table, clamped at its ends.

    **1-D** (``breakpoints`` one increasing array ``b`` of n values,
    ``values`` ``v`` of n values): each of the ``width`` input elements is
    looked up on its own::

        y_i = v_j + (v_{j+1} - v_j) (u_i - b_j) / (b_{j+1} - b_j)   for b_j <= u_i <= b_{j+1},
        y_i = v_0 for u_i < b_0,   y_i = v_{n-1} for u_i > b_{n-1}   (clamped: the end value),

    as ``np.interp`` computes it.

    **n-D** (``breakpoints`` a tuple of k increasing arrays ``b^1 .. b^k``,
    ``values`` of shape ``(len(b^1), ..., len(b^k))``): the input is one point
    of k coordinates and the output its multilinear interpolation in the
    grid (bilinear for k = 2), scipy's
    ``RegularGridInterpolator(method="linear")``. Each coordinate is first
    clipped to its axis' range, so outside the grid the table gives the
    value on its nearest face (clamped, never extrapolated).

    The output is continuous (kinks at the breakpoints, no jumps): no events.
    A NaN input gives a NaN output.

    Ports
    -----
    u : input, width ``width`` (1-D) or k, the number of axes (n-D)
    y : output, width ``width`` (1-D) or 1 (n-D); depends on ``u``

    Parameters
    ----------
    breakpoints : a strictly increasing 1-D array of at least 2 finite values, or a tuple (or list)
        of k of them, one per axis, for an n-D table; structure, fixed at construction
    values : the table, shape ``(n,)`` for 1-D or ``(len(b^1), ..., len(b^k))`` for n-D, finite;
        a parameter (``params={"table.values": ...}`` overrides or sweeps it). A batch that
        sweeps ``values`` (a trailing batch axis) is evaluated one variant at a time (one
        interpolation per column), so it costs more than a batch of inputs only
    width : 1-D: the number of input elements, each looked up in the same table (default 1);
        an n-D table takes one point, so its width must be 1
    """

    def __init__(self, breakpoints: Any, values: Any, width: int = 1) -> None:
        super().__init__()
        if _is_axes(breakpoints):
            grid = tuple(_grid_axis(b, breakpoints, i) for i, b in enumerate(breakpoints))
        else:
            grid = (_grid_axis(breakpoints, breakpoints, None),)
        self._nd = _is_axes(breakpoints)
        expected = tuple(len(b) for b in grid)
        table = real_array(values, owner="LookupTable", name="values",
                           expected=f"an array of shape {expected} (one value per breakpoint)")
        if table.shape != expected:
            per = "one value per breakpoint" if not self._nd else "one value per grid point: len(b) per axis"
            raise ParameterError(f"LookupTable parameter 'values': got shape {table.shape}, expected shape "
                                 f"{expected} ({per})", name="values", value=values, block="LookupTable")
        width = check_count("LookupTable", "width", width)
        if self._nd and width != 1:
            raise ParameterError(f"LookupTable parameter 'width': got {width!r}, expected 1 for an n-D table "
                                 f"(its input is one point of {len(grid)} coordinates)",
                                 name="width", value=width, block="LookupTable")
        self._grid = grid
        self._lower = np.array([b[0] for b in grid])
        self._upper = np.array([b[-1] for b in grid])
        n_in, n_out = (len(grid), 1) if self._nd else (width, width)
        self.add_input("u", n_in)
        self.add_output("y", n_out)
        self.add_param("values", table)

    @property
    def grid(self) -> tuple[np.ndarray, ...]:
        """The breakpoints: one read-only array per axis (a 1-D table has one).

        Not named ``breakpoints``: that is :meth:`Block.breakpoints`, the times
        where a block's output jumps (a lookup table has none).
        """
        return self._grid

    def output(self, t, x, u, p):
        values, uu = p["values"], u["u"]
        if uu.dtype == object:      # traced: the lookup is not numpy arithmetic, but one opaque node per element
            return {"y": self._opaque(values, uu)}
        return {"y": self._lookup(values, uu)}

    def _lookup(self, values, uu) -> np.ndarray:
        """The interpolation: ``uu`` of shape (width,) or (width, B) -> ``y`` of the output's shape."""
        batched = values.ndim > len(self._grid)
        if self._nd:
            return self._table_nd(values, uu, batched)
        (b,) = self._grid
        if not batched:
            return np.interp(uu, b, values)
        B = values.shape[-1]
        uu = np.broadcast_to(uu if uu.ndim == 2 else uu[:, np.newaxis], (uu.shape[0], B))
        return np.stack([np.interp(uu[:, j], b, values[:, j]) for j in range(B)], axis=1)

    def _opaque(self, values, uu):
        """The traced output: :meth:`_lookup` called on the table (a parameter: symbols) and the input,
        one call per output element (a 1-D table's element reads its own input element only)."""
        label = f"LookupTable({self.describe()})"
        if self._nd:
            return opaque(self._lookup, values, uu, size=1, label=label)
        return np.concatenate([opaque(self._lookup, values, uu[i:i + 1], size=1, label=label)
                               for i in range(uu.shape[0])])

    def _table_nd(self, values, uu, batched: bool) -> np.ndarray:
        """The n-D lookup: ``uu`` of shape (k,) or (k, B) -> (1,) or (1, B)."""
        k = len(self._grid)
        # scipy's interpolator takes another route for a writeable table (its compiled loop) than for a
        # read-only one, rounding differently: read-only always, whoever passes the table (parameters are
        # read-only; an opaque call's rebuilt arguments are not), so that one table gives one answer.
        values = values.view()
        values.flags.writeable = False
        lower = self._lower.reshape((k,) + (1,) * (uu.ndim - 1))
        upper = self._upper.reshape((k,) + (1,) * (uu.ndim - 1))
        points = np.clip(uu, lower, upper)                  # clamping; NaN stays NaN
        if not batched:
            table = RegularGridInterpolator(self._grid, values, method="linear", bounds_error=False,
                                            fill_value=None)
            return table(points.T).reshape(1, *uu.shape[1:])
        B = values.shape[-1]
        points = np.broadcast_to(points if points.ndim == 2 else points[:, np.newaxis], (k, B))
        y = [RegularGridInterpolator(self._grid, values[..., j], method="linear", bounds_error=False,
                                     fill_value=None)(points[:, j]) for j in range(B)]
        return np.concatenate(y)[np.newaxis, :]

    def describe(self) -> str:
        if self._nd:
            return f"{len(self._grid)}-D table {'x'.join(str(len(b)) for b in self._grid)}, linear, clamped"
        (b,) = self._grid
        return f"1-D table of {len(b)} points on [{fmt(b[0])}, {fmt(b[-1])}], linear, clamped"
