"""Results written to CSV, npz and netCDF read back to the result's numbers."""

import csv

import numpy as np
import pytest

from blockflow import BlockflowError, Diagram, simulate
from blockflow.io.result_files import csv_columns, write_result
from blocks import Constant, Integrator, Mux, TransferFunction


def two_lags() -> Diagram:
    """r -> 1/(s+1) and an integrator; a width-2 mux: states and a wide signal."""
    d = Diagram()
    d.add("r", Constant(2.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    d.add("total", Integrator())
    d.add("both", Mux(2))
    d.connect("r.y", "plant.u")
    d.connect("plant.y", "total.u")
    d.connect("plant.y", "both.u0")
    d.connect("total.y", "both.u1")
    return d


@pytest.fixture(scope="module")
def result():
    return simulate(two_lags(), (0, 2), t_eval=np.linspace(0, 2, 9))


def test_csv_header_and_values(result, tmp_path):
    path = write_result(result, tmp_path / "res.csv")
    with open(path) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ["t", "plant.x[0]", "total.x[0]", "r.y", "plant.y", "total.y", "both.y[0]", "both.y[1]"]
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (9, 8)
    np.testing.assert_array_equal(table[:, 0], result.t)
    np.testing.assert_array_equal(table[:, 1:3].T, result.x)             # exact: floats written by repr
    np.testing.assert_array_equal(table[:, 7], result.signal("both.y")[1])


def test_csv_of_a_batch_has_a_column_per_variant(tmp_path):
    res = simulate(two_lags(), (0, 1), params={"r.value": np.array([1.0, 2.0, 3.0])},
                   t_eval=np.linspace(0, 1, 5))
    header, table = csv_columns(res)
    assert header[:4] == ["t", "plant.x[0]#0", "plant.x[0]#1", "plant.x[0]#2"]
    assert table.shape == (5, 1 + 3 * (2 + 5))
    np.testing.assert_array_equal(table[:, 1:4], res.state("plant.x[0]")[0])
    write_result(res, tmp_path / "batch.csv")
    assert (tmp_path / "batch.csv").read_text().splitlines()[0].split(",") == header


def test_npz_holds_the_arrays_by_name(result, tmp_path):
    path = write_result(result, tmp_path / "res.npz")
    with np.load(path) as data:
        assert sorted(data.files) == sorted(result.to_dict())
        np.testing.assert_array_equal(data["t"], result.t)
        np.testing.assert_array_equal(data["total.x[0]"], result.state("total")[0])
        np.testing.assert_array_equal(data["both.y[0]"], result.signal("both.y")[0])


def test_netcdf_reads_back_with_xarray(result, tmp_path):
    xr = pytest.importorskip("xarray")
    path = write_result(result, tmp_path / "res.nc")
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["time"].values, result.t)
        np.testing.assert_array_equal(ds["states"].values, result.x)
        assert list(ds["signal"].values) == ["r.y", "plant.y", "total.y", "both.y[0]", "both.y[1]"]
        assert ds.attrs["status"] == "success"
        assert (ds.attrs["backend"], ds.attrs["backend_reason"]) == (result.backend, result.backend_reason)


def test_netcdf_says_which_backend_ran(tmp_path):
    xr = pytest.importorskip("xarray")
    for backend, words in (("numba", "compiled"), ("python", "backend='python'")):
        res = simulate(two_lags(), (0, 1), t_eval=np.linspace(0, 1, 3), backend=backend)
        with xr.open_dataset(write_result(res, tmp_path / f"{backend}.nc")) as ds:
            assert ds.attrs["backend"] == backend and words in ds.attrs["backend_reason"]


def test_unknown_suffix_is_refused(result, tmp_path):
    with pytest.raises(BlockflowError, match=r"unknown suffix '\.txt', expected one of \.csv, \.npz, \.nc"):
        write_result(result, tmp_path / "res.txt")
    assert not (tmp_path / "res.txt").exists()
