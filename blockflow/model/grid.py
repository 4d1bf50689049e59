"""Grids: the outer product of parameter values, for a sweep in one batched run.

``grid({"r.value": amplitudes, "n.omega": freqs})`` names every combination
of the values given; :func:`blockflow.simulate` runs them all at once and
shapes the result by the grid (``res.batch_shape == (len(amplitudes),
len(freqs))``, then the paths of an ensemble).

Grid points are numbered in C order: the *last* axis varies fastest, so the
flat point ``k`` is the multi-index ``np.unravel_index(k, grid.shape)`` and a
flat batch axis of ``grid.size`` columns reshapes to ``grid.shape``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from ..errors import ParameterError
from .checks import real_array


class Grid(Mapping):
    """The outer product of parameter axes: a read-only mapping name -> axis values.

    Made by :func:`grid` (which has the rules for the values). ``grid[name]``
    is the axis's values, one per point of that axis along axis 0: shape
    ``(k,)`` for a scalar parameter, ``(k, *s)`` for a parameter of shape
    ``s`` (a vector or matrix). The arrays are read-only.

    Parameters
    ----------
    axes : mapping of str to array_like, or sequence of (str, array_like)
        ``"block.param"`` -> the values of that axis, in axis order.

    Examples
    --------
    >>> import numpy as np
    >>> from blockflow.grid import Grid
    >>> g = Grid({"r.value": [1.0, 2.0, 3.0], "n.omega": [5.0, 10.0]})
    >>> g.shape, g.size
    ((3, 2), 6)
    >>> g.flat()["r.value"], g.flat()["n.omega"]
    (array([1., 1., 2., 2., 3., 3.]), array([ 5., 10.,  5., 10.,  5., 10.]))
    >>> g.index(3), g.point(3)
    ((1, 1), {'r.value': 2.0, 'n.omega': 10.0})
    """

    def __init__(self, axes) -> None:
        pairs = _pairs(axes)
        values: dict[str, np.ndarray] = {}
        for name, value in pairs:
            _check_name(name, value)
            if name in values:
                raise ParameterError(f"grid: the axis {name!r} is given twice; each parameter may be swept "
                                     "by one axis only", name=name, value=value)
            values[name] = _axis_values(name, value)
        if not values:
            raise ParameterError(f"grid: got {axes!r}, expected at least one axis such as "
                                 "{'r.value': [1.0, 2.0]}", name="axes", value=axes)
        self._values = values

    # -- the mapping -----------------------------------------------------------------------------
    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._values[name]
        except (KeyError, TypeError):
            raise KeyError(f"grid has no axis {name!r}; its axes are {list(self._values)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return self.names == other.names and all(
            a.shape == b.shape and np.array_equal(a, b) for a, b in zip(self._values.values(),
                                                                        other._values.values(), strict=True))

    __hash__ = None

    # -- shape -------------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """The axes' parameter names, in axis order."""
        return tuple(self._values)

    @property
    def shape(self) -> tuple[int, ...]:
        """The number of values of each axis, in axis order."""
        return tuple(v.shape[0] for v in self._values.values())

    @property
    def size(self) -> int:
        """The number of grid points, the product of :attr:`shape`."""
        return int(np.prod(self.shape))

    # -- points ------------------------------------------------------------------------------------
    def flat(self) -> dict[str, np.ndarray]:
        """Every parameter's value at every grid point, the point index on a trailing axis.

        This is the form of :func:`blockflow.simulate`'s ``params`` for a
        parameter batch of ``size`` variants: a scalar parameter gives
        ``(size,)``, a parameter of shape ``s`` (axis values ``(k, *s)``)
        gives ``(*s, size)``. Column ``j`` is the point
        ``index(j)``, in C order (the last axis varies fastest).

        Returns
        -------
        dict of str to ndarray
            New arrays, one per axis.
        """
        out = {}
        for axis, (name, values) in enumerate(self._values.items()):
            # This axis's index at each flat point, C order: repeated over faster axes, tiled over slower.
            faster = int(np.prod(self.shape[axis + 1:]))
            slower = int(np.prod(self.shape[:axis]))
            idx = np.tile(np.repeat(np.arange(values.shape[0]), faster), slower)
            out[name] = np.moveaxis(values[idx], 0, -1).copy()
        return out

    def index(self, flat_index) -> tuple[int, ...]:
        """The multi-index ``(i_0, i_1, ...)`` of flat point ``flat_index`` (C order).

        Parameters
        ----------
        flat_index : int
            From ``-size`` to ``size - 1`` (negative counts from the end).

        Returns
        -------
        tuple of int
        """
        k = self._flat_index(flat_index)
        return tuple(int(i) for i in np.unravel_index(k, self.shape))

    def point(self, flat_index) -> dict:
        """The parameter values at flat point ``flat_index``, ``{"r.value": 2.0, ...}``.

        Parameters
        ----------
        flat_index : int
            From ``-size`` to ``size - 1`` (negative counts from the end).

        Returns
        -------
        dict
            A float for a scalar parameter, an array (a copy) for a vector or
            matrix one.
        """
        where = self.index(flat_index)
        out = {}
        for i, (name, values) in zip(where, self._values.items(), strict=True):
            value = values[i]
            out[name] = float(value) if values.ndim == 1 else np.array(value)
        return out

    def coords(self) -> dict[str, np.ndarray]:
        """A 1-D coordinate per axis: the values of a scalar parameter, ``0 .. k-1`` for a vector one.

        Returns
        -------
        dict of str to ndarray
            New arrays, ``(k,)`` each.
        """
        return {name: values.copy() if values.ndim == 1 else np.arange(values.shape[0])
                for name, values in self._values.items()}

    def _flat_index(self, flat_index) -> int:
        if isinstance(flat_index, (bool, np.bool_)) or not isinstance(flat_index, (int, np.integer)):
            raise ParameterError(f"grid: flat_index got {flat_index!r}, expected an integer from "
                                 f"{-self.size} to {self.size - 1}", name="flat_index", value=flat_index)
        if not -self.size <= flat_index < self.size:
            raise ParameterError(f"grid: flat_index got {flat_index}, expected an integer from {-self.size} "
                                 f"to {self.size - 1} (the grid has {self.size} points)",
                                 name="flat_index", value=flat_index)
        return int(flat_index) % self.size

    def __repr__(self) -> str:
        return f"Grid({', '.join(_describe(n, v) for n, v in self._values.items())}; {self.size} points)"

    def __reduce__(self):
        return (Grid, (dict(self._values),))


def grid(axes) -> Grid:
    """The outer product of parameter values, for ``simulate(..., params=grid(...))``.

    Parameters not named keep their values; each named parameter takes, at
    grid point ``(i_0, i_1, ...)``, value ``i_j`` of its axis ``j``.

    Parameters
    ----------
    axes : mapping of str to array_like, or sequence of (str, array_like)
        ``"block.param"`` -> the values of that axis. For a scalar parameter
        a 1-D array of numbers; for a vector or matrix parameter (a
        ``TransferFunction``'s ``den``, a ``Constant`` of width 2) a sequence
        of arrays of one shape, or an array whose axis 0 runs over the
        points. The first axis is the slowest, the last the fastest.

    Returns
    -------
    Grid

    Raises
    ------
    ParameterError
        If an axis is empty, its values are not numbers (or arrays of one
        shape), a name is not a ``"block.param"`` string, a name is given
        twice, or there is no axis.

    Examples
    --------
    >>> import numpy as np
    >>> from blockflow.grid import grid
    >>> g = grid({"r.value": np.linspace(0.5, 6, 48), "n.omega": np.linspace(2, 30, 48)})
    >>> g
    Grid(r.value: 48 values in [0.5, 6], n.omega: 48 values in [2, 30]; 2304 points)
    >>> g.shape
    (48, 48)
    >>> grid({"plant.den": [[1, 3, 2], [1, 4, 3]]}).flat()["plant.den"].shape    # two vector values
    (3, 2)
    """
    return Grid(axes)


def _pairs(axes) -> list[tuple]:
    if isinstance(axes, Mapping):
        return list(axes.items())
    if isinstance(axes, (list, tuple)) and all(isinstance(p, tuple) and len(p) == 2 for p in axes):
        return list(axes)
    raise ParameterError(f"grid: got {axes!r}, expected a mapping 'block.param' -> values, such as "
                         "{'r.value': [1.0, 2.0], 'n.omega': [5.0, 10.0]}", name="axes", value=axes)


def _check_name(name, value) -> None:
    # Parameters are always "block.param"; the dot also keeps axis names apart from
    # the result's own dimensions ("time", "path", "variant").
    if not isinstance(name, str) or "." not in name.strip(".") or name != name.strip():
        raise ParameterError(f"grid: an axis name got {name!r} ({type(name).__name__}), expected a parameter "
                             "name 'block.param' such as 'r.value'",
                             name=name if isinstance(name, str) else None, value=value)


def _axis_values(name: str, value) -> np.ndarray:
    expected = ("a 1-D array of numbers (or, for a vector parameter, a sequence of arrays of one shape), "
                "at least one value")
    arr = real_array(value, owner="grid", name=name, expected=expected, finite=False, option=True)
    if arr.ndim == 0:
        raise ParameterError(f"grid: {name} got the single number {value!r}, expected {expected}: "
                             f"[{value!r}] for one point", name=name, value=value)
    if arr.shape[0] == 0:
        raise ParameterError(f"grid: {name} got an empty axis {value!r}, expected {expected}", name=name,
                             value=value)
    if np.any(np.isnan(arr)):
        raise ParameterError(f"grid: {name} got {value!r}, expected values that are not NaN", name=name,
                             value=value)
    arr.setflags(write=False)
    return arr


def _describe(name: str, values: np.ndarray) -> str:
    k = values.shape[0]
    count = f"{k} value" + ("s" if k > 1 else "")
    if values.ndim > 1:
        return f"{name}: {count} of shape {values.shape[1:]}"
    if k == 1:
        return f"{name}: {count}, {values[0]:g}"
    return f"{name}: {count} in [{values.min():g}, {values.max():g}]"
