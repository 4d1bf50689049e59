"""Grids: shapes, C order, flat()/point()/index()/coords(), vector-valued axes, bad input."""

import pickle

import numpy as np
import pytest

from blockflow import Diagram, ParameterError, simulate
from blockflow.grid import Grid, grid
from blocks import Constant, Gain, Sum, TransferFunction

A = np.array([0.5, 1.0, 2.0])
B = np.array([1.0, 2.0, 4.0, 8.0])


def test_shape_size_names_and_mapping():
    g = grid({"r.value": A, "k.k": B})
    assert isinstance(g, Grid)
    assert g.names == ("r.value", "k.k")
    assert g.shape == (3, 4) and g.size == 12
    assert len(g) == 2 and list(g) == ["r.value", "k.k"] and "k.k" in g and "x.y" not in g
    np.testing.assert_array_equal(g["r.value"], A)
    assert dict(g).keys() == {"r.value", "k.k"}
    with pytest.raises(KeyError, match="its axes are"):
        g["nope.x"]


def test_flat_is_c_order_as_meshgrid_ij():
    c = np.array([10.0, 20.0])
    g = grid({"a.x": A, "b.y": B, "c.z": c})
    flat = g.flat()
    # The reference: numpy's own outer product, raveled in C order (the last axis fastest).
    ref = np.meshgrid(A, B, c, indexing="ij")
    for name, mesh in zip(g.names, ref, strict=True):
        assert flat[name].shape == (g.size,)
        np.testing.assert_array_equal(flat[name], mesh.ravel())
        np.testing.assert_array_equal(flat[name].reshape(g.shape), mesh)
    assert flat["c.z"][:2].tolist() == [10.0, 20.0]          # the last axis varies fastest
    assert flat["a.x"][: 4 * 2].tolist() == [0.5] * 8          # the first slowest


def test_point_and_index_agree_with_unravel_index_and_flat():
    g = grid({"a.x": A, "b.y": B})
    flat = g.flat()
    for k in range(g.size):
        assert g.index(k) == tuple(int(i) for i in np.unravel_index(k, g.shape))
        point = g.point(k)
        assert point == {"a.x": flat["a.x"][k], "b.y": flat["b.y"][k]}
        assert all(isinstance(v, float) for v in point.values())
    assert g.index(-1) == (2, 3) and g.point(-1) == {"a.x": 2.0, "b.y": 8.0}
    assert g.index(5) == (1, 1)


def test_coords_are_the_values_of_scalar_axes_and_indices_of_vector_axes():
    vectors = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    g = grid({"a.x": B, "c.value": vectors})
    coords = g.coords()
    np.testing.assert_array_equal(coords["a.x"], B)
    np.testing.assert_array_equal(coords["c.value"], [0, 1, 2])
    coords["a.x"][0] = 99.0                     # a copy: the grid is unchanged
    assert g["a.x"][0] == 1.0


def test_vector_valued_axis_puts_the_point_index_last():
    vectors = np.array([[1.0, 3.0, 2.0], [1.0, 4.0, 3.0]])        # two values of a (3,) parameter
    g = grid({"a.x": B, "plant.den": vectors})
    assert g.shape == (4, 2)
    flat = g.flat()
    assert flat["plant.den"].shape == (3, 8) and flat["a.x"].shape == (8,)
    for k in range(g.size):
        i, j = g.index(k)
        np.testing.assert_array_equal(flat["plant.den"][:, k], vectors[j])
        assert flat["a.x"][k] == B[i]
        np.testing.assert_array_equal(g.point(k)["plant.den"], vectors[j])
    # A matrix parameter: values (k, 2, 2) -> (2, 2, size).
    mats = np.arange(12.0).reshape(3, 2, 2)
    m = grid({"g.k": mats}).flat()["g.k"]
    assert m.shape == (2, 2, 3)
    np.testing.assert_array_equal(np.moveaxis(m, -1, 0), mats)


def test_values_are_read_only_copies():
    values = [1.0, 2.0, 3.0]
    arr = np.array(values)
    g = grid({"a.x": arr, "b.y": values})
    arr[0] = 50.0                               # changing the input afterwards does not reach the grid
    assert g["a.x"][0] == 1.0
    with pytest.raises(ValueError):
        g["a.x"][0] = 2.0
    g.flat()["a.x"][0] = 7.0                    # flat() gives new, writable arrays
    assert g.flat()["a.x"][0] == 1.0


def test_repr_pickle_equality_and_pairs():
    g = grid({"r.value": np.linspace(0.5, 6, 48), "n.omega": np.linspace(2, 30, 48)})
    assert repr(g) == "Grid(r.value: 48 values in [0.5, 6], n.omega: 48 values in [2, 30]; 2304 points)"
    assert repr(grid({"c.value": [[1, 2], [3, 4]], "a.x": [3.0]})) == \
        "Grid(c.value: 2 values of shape (2,), a.x: 1 value, 3; 2 points)"
    back = pickle.loads(pickle.dumps(g))
    assert back == g and back.names == g.names and not back["r.value"].flags.writeable
    assert grid([("a.x", [1, 2]), ("b.y", [3])]) == grid({"a.x": [1, 2], "b.y": [3]})
    assert grid({"a.x": [1, 2]}) != grid({"a.x": [1, 3]})
    assert grid({"a.x": [1, 2], "b.y": [3]}) != grid({"b.y": [3], "a.x": [1, 2]})     # axis order matters


@pytest.mark.parametrize("axes, match", [
    ({}, "at least one axis"),
    ({"a.x": []}, "a.x got an empty axis"),
    ({"a.x": 3.0}, r"a.x got the single number 3.0.*\[3.0\] for one point"),
    ({"a.x": ["p", "q"]}, "a.x got strings"),
    ({"a.x": [True, False]}, "a.x got bools"),
    ({"a.x": [[1.0, 2.0], [3.0]]}, "a.x got a list that is not an array of numbers"),
    ({"a.x": [1.0, np.nan]}, "not NaN"),
    ({"a.x": None}, "a.x got None"),
    ({3: [1.0]}, r"axis name got 3 \(int\)"),
    ({"gain": [1.0]}, "axis name got 'gain'.*'block.param'"),
    ({".x": [1.0]}, "axis name got '.x'"),
    ([("a.x", [1.0]), ("a.x", [2.0])], "'a.x' is given twice"),
    ("a.x", "expected a mapping"),
    ([1, 2], "expected a mapping"),
])
def test_bad_input_is_refused_with_what_was_given(axes, match):
    with pytest.raises(ParameterError, match=match) as info:
        grid(axes)
    assert info.value.name is None or isinstance(info.value.name, str)


@pytest.mark.parametrize("k", [12, -13, 1.0, True, "1", None])
def test_bad_flat_index_is_refused(k):
    g = grid({"a.x": A, "b.y": B})
    with pytest.raises(ParameterError, match="flat_index got .*expected an integer from -12 to 11"):
        g.point(k)
    with pytest.raises(ParameterError, match="flat_index"):
        g.index(k)


# -- a grid through simulate: each point is the run with that point's values --------------------------

def loop(plant=None) -> Diagram:
    """r -> e = r - y -> k -> plant -> y (unity feedback)."""
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(2.0))
    d.add("plant", plant if plant is not None else TransferFunction([1.0], [1.0, 3.0, 2.0]))
    d.connect("r.y", "e.u0")
    d.connect("e.y", "k.u")
    d.connect("k.y", "plant.u")
    d.connect("plant.y", "e.u1")
    return d


def test_grid_run_equals_separate_runs_at_each_point():
    g = grid({"r.value": A, "k.k": B})
    t = np.linspace(0, 4, 9)
    options = {"t_eval": t, "rtol": 1e-10, "atol": 1e-12}
    res = simulate(loop(), (0, 4), params=g, **options)
    assert res.batch_shape == (3, 4)
    assert res.state("plant").shape == (2, 9, 3, 4) and res.signal("plant.y").shape == (1, 9, 3, 4)
    for k in (0, 5, 11):
        i, j = g.index(k)
        alone = simulate(loop(), (0, 4), params=g.point(k), **options)
        np.testing.assert_allclose(res.state("plant")[..., i, j], alone.state("plant"), rtol=1e-7, atol=1e-10)
    # The closed loop's steady state, r k / (2 + k) for plant 1/((s+1)(s+2)), tells the axes apart.
    late = simulate(loop(), (0, 60), params=g, t_eval=[60.0], rtol=1e-10, atol=1e-12)
    expected = A[:, None] * B[None, :] / (2 + B[None, :])
    np.testing.assert_allclose(late.signal("plant.y")[0, -1], expected, rtol=1e-7)


def test_vector_axis_sweeps_a_transfer_function_denominator():
    plant = TransferFunction([1.0], [1.0, 3.0, 2.0])
    if "den" not in plant.params:
        pytest.skip("TransferFunction has no den parameter yet")
    dens = [[1.0, 3.0, 2.0], [1.0, 5.0, 6.0], [1.0, 4.0, 8.0]]
    g = grid({"k.k": [1.0, 4.0], "plant.den": dens})
    res = simulate(loop(plant), (0, 60), params=g, t_eval=[60.0], rtol=1e-10, atol=1e-12)
    assert res.batch_shape == (2, 3)
    # Steady state of k/(den + k): k / (den[2] + k).
    k = np.array([1.0, 4.0])[:, None]
    expected = k / (np.array(dens)[None, :, 2] + k)
    np.testing.assert_allclose(res.signal("plant.y")[0, -1], expected, rtol=1e-7)


def test_the_old_module_path_and_the_top_level_function_are_the_same_grid():
    """``blockflow.grid`` is the function, ``from blockflow.grid import Grid`` still imports, and both are
    :mod:`blockflow.model.grid`'s (the module moved there)."""
    import importlib

    import blockflow

    old, new = importlib.import_module("blockflow.grid"), importlib.import_module("blockflow.model.grid")

    assert blockflow.grid is new.grid and old.grid is new.grid and old.Grid is new.Grid
    assert callable(blockflow.grid) and blockflow.grid({"a.b": [1.0, 2.0]}).shape == (2,)
