"""Writing a simulation result to a file: CSV, NumPy ``.npz`` or netCDF ``.nc``, chosen by suffix.

* ``.csv``: a header line ``t,<state labels>,<signal names>`` and one row
  per sample time (the columns of :meth:`SimulationResult.to_dict`: a port of
  width k gives ``block.port[0]`` ... ``block.port[k-1]``). A batch result
  (a parameter batch, a grid or an SDE ensemble) gets one column per batch
  point: ``name#j`` with ``j`` the flat index over ``batch_shape`` in C
  order (``t`` stays one column).
* ``.npz``: ``np.savez`` of the same arrays, by the same names (``t``,
  every state label, every signal element), each ``(n_t, *batch_shape)``.
* ``.nc``: :meth:`SimulationResult.to_xarray` (with ``backend`` and
  ``backend_reason`` added to its ``attrs``) written with
  ``Dataset.to_netcdf`` (netCDF4 or h5netcdf when installed, else scipy's
  netCDF3 writer, which blockflow's scipy dependency always provides).
  Needs xarray, the ``labelled`` extra.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import BlockflowError, OptionalDependencyError

SUFFIXES = (".csv", ".npz", ".nc")


def write_result(result, path: str | Path) -> Path:
    """Write ``result`` to ``path`` in the format its suffix names.

    Parameters
    ----------
    result : SimulationResult
        A full or kept result, one run or a batch.
    path : str or Path
        Ends in ``.csv``, ``.npz`` or ``.nc``.

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    BlockflowError
        If the suffix is none of those.
    OptionalDependencyError
        ``.nc`` without xarray (``pip install -e ".[labelled]"``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        write_csv(result, path)
    elif suffix == ".npz":
        np.savez(path, **result_columns(result))
    elif suffix == ".nc":
        write_netcdf(result, path)
    else:
        raise BlockflowError(f"--out {str(path)!r}: unknown suffix {path.suffix!r}, expected one of "
                             f"{', '.join(SUFFIXES)}")
    return path


def result_columns(result) -> dict[str, np.ndarray]:
    """``t``, every state label and every signal element, each ``(n_t, *batch_shape)``.

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    dict of str to ndarray
        :meth:`SimulationResult.to_dict`, in its order.
    """
    return result.to_dict()


def csv_columns(result) -> tuple[list[str], np.ndarray]:
    """The CSV header and its table ``(n_t, n_columns)``.

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    header : list of str
        ``t``, then each name of :func:`result_columns`; for a batch result
        ``name#j`` for each flat batch index ``j`` (C order).
    table : ndarray
    """
    columns = result_columns(result)
    t = columns.pop("t")
    header, blocks = ["t"], [t[:, None]]
    size = int(np.prod(result.batch_shape)) if result.batch_shape else 1
    for name, values in columns.items():
        values = values.reshape(t.size, size)
        header += [name] if not result.batch_shape else [f"{name}#{j}" for j in range(size)]
        blocks.append(values)
    return header, np.concatenate(blocks, axis=1)


def write_csv(result, path: str | Path) -> None:
    """Write ``result`` as CSV (see the module docstring for the columns).

    Parameters
    ----------
    result : SimulationResult
    path : str or Path
    """
    header, table = csv_columns(result)
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(header)
        # repr-exact floats: the file reads back to the same numbers
        writer.writerows([repr(float(v)) for v in row] for row in table)


def write_netcdf(result, path: str | Path) -> None:
    """Write ``result.to_xarray()`` as netCDF.

    Parameters
    ----------
    result : SimulationResult
    path : str or Path

    Raises
    ------
    OptionalDependencyError
        If xarray is not installed.
    """
    dataset = result.to_xarray()             # raises OptionalDependencyError without xarray
    # Which path ran, beside the method: the file says how its numbers were computed.
    dataset.attrs["backend"] = result.backend
    dataset.attrs["backend_reason"] = result.backend_reason
    try:
        dataset.to_netcdf(path)
    except ValueError as err:                # no netCDF engine at all (scipy missing from the environment)
        raise OptionalDependencyError(f"--out {str(path)!r}: xarray found no netCDF engine ({err}); install "
                                      "scipy, netCDF4 or h5netcdf") from None
