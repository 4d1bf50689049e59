"""Results as labelled data: an ``xarray.Dataset`` or a long ``pandas.DataFrame``.

:meth:`SimulationResult.to_xarray` and :meth:`SimulationResult.to_pandas`
call these. Both label every value by what it is (a state label
``"plant.x[0]"`` or a signal element ``"plant.y"`` / ``"plant.y[1]"``), the
sample time, and the batch point: one axis per grid parameter with the
parameter's values (a plain parameter batch: ``"variant"``, 0 .. B-1) and,
for an ensemble, ``"path"`` with the global path indices ``first_path +
k``. xarray and pandas are optional (``pip install -e ".[labelled]"``).
"""

from __future__ import annotations

import importlib

import numpy as np

from ..errors import BlockflowError, OptionalDependencyError

_EXTRA = 'pip install -e ".[labelled]"'



def _require(module: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise OptionalDependencyError(f"{what} needs {module}, an optional dependency of blockflow: "
                                      f"{_EXTRA} (or pip install {module})") from None


def batch_axes(result) -> list[tuple[str, np.ndarray]]:
    """The name and coordinate of each batch axis of ``result``, in ``batch_shape`` order.

    Parameters
    ----------
    result : SimulationResult
        A result; its ``grid`` names the variant axes, ``"variant"`` does
        for a plain parameter batch, and ``"path"`` (global path indices) is
        last for an ensemble.

    Returns
    -------
    list of (str, ndarray)
    """
    shape = tuple(result.batch_shape)
    paths = result.n_paths > 1
    variant_shape = shape[:-1] if paths else shape
    if result.grid is not None:
        axes = list(result.grid.coords().items())
    elif len(variant_shape) == 1:
        axes = [("variant", np.arange(variant_shape[0]))]
    else:
        axes = [(f"variant_{i}", np.arange(n)) for i, n in enumerate(variant_shape)]
    if paths:
        axes.append(("path", result.first_path + np.arange(shape[-1])))
    if tuple(len(c) for _, c in axes) != shape:
        raise BlockflowError(f"the batch axes {[(n, len(c)) for n, c in axes]} do not match the result's "
                             f"batch shape {shape}")
    return axes


def signal_rows(result) -> tuple[list[str], np.ndarray]:
    """Every signal element of ``result`` as one row: names and values ``(n_rows, n_t, *batch_shape)``.

    A port of width 1 gives the row ``"block.port"``; a wider one
    ``"block.port[0]"``, ``"block.port[1]"``, ... (as in
    :meth:`SimulationResult.to_dict`).

    Parameters
    ----------
    result : SimulationResult
        A full or a kept result.

    Returns
    -------
    names : list of str
    values : ndarray
    """
    names, arrays = [], []
    for name, value in result.signals().items():
        names += [name] if value.shape[0] == 1 else [f"{name}[{i}]" for i in range(value.shape[0])]
        arrays.append(value)
    if not arrays:
        return [], np.zeros((0, result.t.size, *result.batch_shape))
    return names, np.concatenate(arrays, axis=0)


def to_xarray(result):
    """``result`` as an ``xarray.Dataset``.

    Data variables (a variable cannot share its name with one of its
    dimensions, hence the plurals):

    * ``states``: dims ``("state", "time", *batch)``, the rows of ``x``;
      coordinate ``state`` = the state labels (``"plant.x[0]"``);
    * ``signals``: dims ``("signal", "time", *batch)``, one row per signal
      element; coordinate ``signal`` = ``"block.port"`` or
      ``"block.port[i]"``;
    * ``diverged_at`` over the batch dims, when the result has it.

    ``*batch`` is one dim per grid axis, named by its parameter, with the
    parameter's values as coordinate (``0 .. k-1`` for a vector-valued
    axis: its values are ``result.grid[name]``), or ``"variant"`` (0 ..
    B-1) for a plain parameter batch; then ``"path"`` (the global indices
    ``first_path + k``) for an ensemble. ``time`` = ``result.t``. ``attrs``:
    ``status``, ``message``, ``method``, ``t_stop`` and ``seed`` (if any).

    Parameters
    ----------
    result : SimulationResult
        A full or a kept result.

    Returns
    -------
    xarray.Dataset

    Raises
    ------
    OptionalDependencyError
        If xarray is not installed.

    Examples
    --------
    >>> ds = res.to_xarray()                                                       # doctest: +SKIP
    >>> ds.signals.sel(signal="plant.y", time=10.0).sel({"r.value": 2.0})          # doctest: +SKIP
    """
    xr = _require("xarray", "to_xarray")
    axes = batch_axes(result)
    batch = tuple(name for name, _ in axes)
    signal_names, signal_values = signal_rows(result)
    coords = {"time": result.t.copy(), **dict(axes),
              "state": np.array(result.state_labels, dtype=str),
              "signal": np.array(signal_names, dtype=str)}
    data = {"states": (("state", "time", *batch), np.array(result.x)),
            "signals": (("signal", "time", *batch), signal_values)}
    if result.diverged_at is not None and np.size(result.diverged_at) == int(np.prod(result.batch_shape)):
        data["diverged_at"] = (batch, np.asarray(result.diverged_at, dtype=float).reshape(result.batch_shape))
    attrs = {"status": result.status, "message": result.message, "method": result.method,
             "t_stop": float(result.t_stop) if result.t_stop is not None else float("nan")}
    if result.seed is not None:          # netCDF has no None: leave the attribute out
        attrs["seed"] = int(result.seed)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def to_pandas(result):
    """``result`` as a long ``pandas.DataFrame``: one row per (name, time, batch point).

    Columns, in this order:

    * ``name``: a state label (``"plant.x[0]"``) or a signal element
      (``"plant.y"``, ``"plant.y[1]"``), categorical;
    * ``kind``: ``"state"`` or ``"signal"`` (a block's state and output
      may share a label, e.g. an adapter's state and output ``theta``);
    * ``time``;
    * one column per grid axis, its parameter's value at that point (the
      index ``0 .. k-1`` for a vector-valued axis), or ``variant`` for a
      plain parameter batch; then ``path`` (global path index) for an
      ensemble;
    * ``value``.

    The rows run name by name (states first, in layout order, then
    signals), then time, then batch point in C order: the table has
    ``n_names * n_t * prod(batch_shape)`` rows.

    To pivot it wide, one column per name::

        wide = df[df.kind == "signal"].pivot(index=["time", "r.value", "n.omega"], columns="name",
                                              values="value")

    and to get one name's values as a (time x grid) table:
    ``df[df.name == "plant.y"].pivot_table(index="time", columns=["r.value", "n.omega"], values="value")``.

    Parameters
    ----------
    result : SimulationResult
        A full or a kept result.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    OptionalDependencyError
        If pandas is not installed.
    """
    pd = _require("pandas", "to_pandas")
    axes = batch_axes(result)
    signal_names, signal_values = signal_rows(result)
    state_names = list(result.state_labels)
    n_t = result.t.size
    size = int(np.prod(result.batch_shape)) if result.batch_shape else 1
    names = state_names + signal_names
    per_name = n_t * size
    values = np.concatenate([np.asarray(result.x).reshape(len(state_names), per_name),
                             signal_values.reshape(len(signal_names), per_name)], axis=0).ravel()
    categories = list(dict.fromkeys(names))             # a state label may also be a signal element
    code_of = {name: i for i, name in enumerate(categories)}
    codes = np.repeat(np.array([code_of[n] for n in names], dtype=np.int64), per_name)
    kinds = np.repeat(np.r_[np.zeros(len(state_names), np.int8), np.ones(len(signal_names), np.int8)],
                      per_name)
    columns = {
        "name": pd.Categorical.from_codes(codes, categories=categories),
        "kind": pd.Categorical.from_codes(kinds, categories=["state", "signal"]),
        "time": np.tile(np.repeat(result.t, size), len(names)),
    }
    if axes:
        where = np.indices(tuple(result.batch_shape)).reshape(len(axes), size)
        for (name, coord), index in zip(axes, where, strict=True):
            columns[name] = np.tile(coord[index], len(names) * n_t)
    columns["value"] = values
    return pd.DataFrame(columns)
