"""Tests of blocks.lookup: LookupTable (1-D element-wise and n-D, linear, clamped)."""

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from blockflow import Diagram, ParameterError, simulate
from blockflow.testing import check_block, eval_deriv, eval_output
from blocks import Integrator
from blocks.lookup import LookupTable
from blocks.sources import Clock

B1 = [-1.0, 0.0, 0.5, 2.0, 5.0]          # non-uniform spacing
V1 = [3.0, -1.0, 2.0, 2.5, -4.0]
GX, GY = [0.0, 1.0, 2.0], [0.0, 10.0]
VXY = [[0.0, 1.0], [2.0, 3.0], [4.0, 8.0]]


def rgi(grid, values):
    return RegularGridInterpolator(grid, np.asarray(values, dtype=float), method="linear")


def batch_state(n_cols):
    """A stateless block's x in a batch run: shape (0, B)."""
    return np.zeros((0, n_cols))


class TestPorts:
    def test_one_d(self):
        block = LookupTable(B1, V1)
        assert {n: p.width for n, p in block.inputs.items()} == {"u": 1}
        assert {n: p.width for n, p in block.outputs.items()} == {"y": 1}
        assert block.outputs["y"].depends_on == ("u",)
        assert list(block.params) == ["values"]
        np.testing.assert_array_equal(block.param_values()["values"], V1)
        assert block.n_states == 0 and block.x0.shape == (0,)
        assert eval_deriv(block, u=0.3).shape == (0,)
        assert not block.has_breakpoints and not block.events and block.sample_time is None
        wide = LookupTable(B1, V1, width=4)
        assert wide.inputs["u"].width == 4 and wide.outputs["y"].width == 4

    def test_n_d(self):
        block = LookupTable((GX, GY), VXY)
        assert block.inputs["u"].width == 2 and block.outputs["y"].width == 1
        assert block.param_values()["values"].shape == (3, 2)
        three = LookupTable(([0.0, 1.0], [0.0, 1.0, 2.0], [5.0, 6.0, 7.0, 8.0]), np.zeros((2, 3, 4)))
        assert three.inputs["u"].width == 3 and three.outputs["y"].width == 1
        assert LookupTable([GX, GY], VXY).inputs["u"].width == 2      # a list of arrays is a grid too

    def test_grid(self):
        block = LookupTable((GX, GY), VXY)
        assert len(block.grid) == 2
        np.testing.assert_array_equal(block.grid[1], GY)
        with pytest.raises(ValueError):
            block.grid[0][0] = 5.0                                    # read-only
        np.testing.assert_array_equal(LookupTable(B1, V1).grid[0], B1)

    def test_describe(self):
        assert LookupTable(B1, V1).describe() == "1-D table of 5 points on [-1, 5], linear, clamped"
        assert LookupTable((GX, GY), VXY).describe() == "2-D table 3x2, linear, clamped"
        assert "2-D table" in repr(LookupTable((GX, GY), VXY))


class TestOneD:
    def test_against_np_interp_element_wise(self, rng):
        block = LookupTable(B1, V1, width=3)
        for _ in range(20):
            u = rng.uniform(-3.0, 7.0, size=3)                        # inside and outside the table
            np.testing.assert_array_equal(eval_output(block, u=u)["y"], np.interp(u, B1, V1))

    def test_values_at_the_breakpoints_and_between(self):
        block = LookupTable(B1, V1, width=len(B1))
        np.testing.assert_array_equal(eval_output(block, u=B1)["y"], V1)
        mid = 0.5 * (np.array(B1[:-1]) + np.array(B1[1:]))
        want = 0.5 * (np.array(V1[:-1]) + np.array(V1[1:]))
        np.testing.assert_allclose(eval_output(LookupTable(B1, V1, width=4), u=mid)["y"], want, rtol=1e-15)
        # 0.25 of the way from (0.5, 2) to (2, 2.5)
        np.testing.assert_allclose(eval_output(LookupTable(B1, V1), u=0.875)["y"], [2.125], rtol=1e-15)

    def test_clamped_at_the_ends(self):
        block = LookupTable(B1, V1, width=4)
        y = eval_output(block, u=[-1e9, -1.0000001, 5.0000001, 1e12])["y"]
        np.testing.assert_array_equal(y, [V1[0], V1[0], V1[-1], V1[-1]])

    def test_nan_input_gives_nan(self):
        assert np.isnan(eval_output(LookupTable(B1, V1), u=np.nan)["y"]).all()

    def test_values_override(self):
        new = [0.0, 1.0, 2.0, 3.0, 4.0]
        y = eval_output(LookupTable(B1, V1), u=1.25, params={"values": new})["y"]
        np.testing.assert_allclose(y, np.interp(1.25, B1, new))

    def test_batch(self, check_batch, rng):
        block = LookupTable(B1, V1, width=2)
        u = rng.uniform(-3.0, 7.0, size=(2, 6))
        check_batch(block, 0.0, None, u=u)
        np.testing.assert_array_equal(eval_output(block, u=u)["y"], np.interp(u, B1, V1))

    def test_batched_values(self, rng):
        # values swept over B variants: shape (n, B); each column is its own table.
        block = LookupTable(B1, V1, width=2)
        values = rng.normal(size=(5, 4))
        u = rng.uniform(-3.0, 7.0, size=(2, 4))
        y = block.output(0.0, batch_state(4), {"u": u}, {"values": values})["y"]
        assert y.shape == (2, 4)
        for j in range(4):
            np.testing.assert_array_equal(y[:, j], np.interp(u[:, j], B1, values[:, j]))
        # an input without the batch axis is the same for every variant
        y = block.output(0.0, batch_state(4), {"u": u[:, 0]}, {"values": values})["y"]
        for j in range(4):
            np.testing.assert_array_equal(y[:, j], np.interp(u[:, 0], B1, values[:, j]))

    @pytest.mark.parametrize("width", [1, 3])
    def test_check_block(self, width):
        check_block(LookupTable(B1, V1, width=width), u={"u": 0.7})
        check_block(LookupTable([0.0, 1.0], [2.0, -2.0], width=width))


def bilinear(x0, x1, y0, y1, q00, q01, q10, q11, x, y):
    """The bilinear interpolant on one cell, written out by hand."""
    a, b = (x - x0) / (x1 - x0), (y - y0) / (y1 - y0)
    return (1 - a) * (1 - b) * q00 + (1 - a) * b * q01 + a * (1 - b) * q10 + a * b * q11


class TestND:
    def test_hand_computed_bilinear(self):
        block = LookupTable((GX, GY), VXY)
        # The middle of cell [1, 2] x [0, 10]: the mean of its corners 2, 3, 4, 8.
        np.testing.assert_allclose(eval_output(block, u=[1.5, 5.0])["y"], [4.25], rtol=1e-15)
        # A quarter of the way in x and 0.7 in y in cell [0, 1] x [0, 10].
        want = bilinear(0.0, 1.0, 0.0, 10.0, 0.0, 1.0, 2.0, 3.0, 0.25, 7.0)
        assert want == pytest.approx(0.75 * 0.3 * 0 + 0.75 * 0.7 * 1 + 0.25 * 0.3 * 2 + 0.25 * 0.7 * 3)
        np.testing.assert_allclose(eval_output(block, u=[0.25, 7.0])["y"], [want], rtol=1e-14)
        # On a grid line the interpolation is linear along the other axis; at grid points, the values.
        np.testing.assert_allclose(eval_output(block, u=[2.0, 2.5])["y"], [4.0 + 0.25 * 4.0], rtol=1e-15)
        for i, x in enumerate(GX):
            for j, y in enumerate(GY):
                np.testing.assert_allclose(eval_output(block, u=[x, y])["y"], [VXY[i][j]], rtol=1e-15)

    @pytest.mark.parametrize("k", [1, 2, 3])
    def test_against_scipy_inside_the_grid(self, rng, k):
        grid = tuple(np.sort(rng.uniform(-2.0, 3.0, size=n)) for n in (4, 3, 5)[:k])
        values = rng.normal(size=tuple(len(g) for g in grid))
        block = LookupTable(grid, values)
        ref = rgi(grid, values)
        for _ in range(20):
            point = np.array([rng.uniform(g[0], g[-1]) for g in grid])
            np.testing.assert_allclose(eval_output(block, u=point)["y"], ref(point), rtol=1e-14, atol=1e-14)

    def test_clamped_outside_the_grid(self, rng):
        block = LookupTable((GX, GY), VXY)
        # Beyond a corner: the corner value; beyond a face: the value on the face.
        np.testing.assert_allclose(eval_output(block, u=[-5.0, -1e6])["y"], [VXY[0][0]], rtol=1e-15)
        np.testing.assert_allclose(eval_output(block, u=[9.0, 99.0])["y"], [VXY[2][1]], rtol=1e-15)
        np.testing.assert_allclose(eval_output(block, u=[1.5, 40.0])["y"], [0.5 * (3.0 + 8.0)], rtol=1e-15)
        np.testing.assert_allclose(eval_output(block, u=[-1.0, 2.5])["y"], [0.25], rtol=1e-15)
        ref = rgi((GX, GY), VXY)
        for _ in range(20):
            point = rng.uniform(-10.0, 20.0, size=2)
            clipped = np.clip(point, [GX[0], GY[0]], [GX[-1], GY[-1]])
            np.testing.assert_allclose(eval_output(block, u=point)["y"], ref(clipped), rtol=1e-14, atol=1e-14)

    def test_nan_input_gives_nan(self):
        assert np.isnan(eval_output(LookupTable((GX, GY), VXY), u=[np.nan, 1.0])["y"]).all()

    def test_values_override(self):
        new = np.arange(6.0).reshape(3, 2)
        y = eval_output(LookupTable((GX, GY), VXY), u=[0.5, 5.0], params={"values": new})["y"]
        np.testing.assert_allclose(y, rgi((GX, GY), new)([0.5, 5.0]))

    def test_batch_axis(self, check_batch, rng):
        block = LookupTable((GX, GY), VXY)
        u = np.stack([rng.uniform(-1.0, 3.0, size=7), rng.uniform(-5.0, 15.0, size=7)])   # (k, B)
        y = eval_output(block, u=u)["y"]
        assert y.shape == (1, 7)
        clipped = np.clip(u.T, [GX[0], GY[0]], [GX[-1], GY[-1]])
        np.testing.assert_allclose(y[0], rgi((GX, GY), VXY)(clipped), rtol=1e-14, atol=1e-14)
        check_batch(block, 0.0, None, u=u)
        one = eval_output(block, 0.0, batch_state(1), u=u[:, :1])["y"]
        assert one.shape == (1, 1)

    def test_batched_values(self, rng):
        block = LookupTable((GX, GY), VXY)
        values = rng.normal(size=(3, 2, 5))                                    # (len(GX), len(GY), B)
        u = np.stack([rng.uniform(-1.0, 3.0, size=5), rng.uniform(-5.0, 15.0, size=5)])
        y = block.output(0.0, batch_state(5), {"u": u}, {"values": values})["y"]
        assert y.shape == (1, 5)
        for j in range(5):
            single = block.output(0.0, np.zeros(0), {"u": u[:, j]}, {"values": values[..., j]})["y"]
            np.testing.assert_array_equal(y[:, j], single)
        y = block.output(0.0, batch_state(5), {"u": u[:, 0]}, {"values": values})["y"]
        for j in range(5):
            clipped = np.clip(u[:, 0], [GX[0], GY[0]], [GX[-1], GY[-1]])
            np.testing.assert_allclose(y[0, j], rgi((GX, GY), values[..., j])(clipped)[0], rtol=1e-14)

    def test_check_block(self, rng):
        check_block(LookupTable((GX, GY), VXY), u={"u": [0.5, 4.0]})
        check_block(LookupTable(([0.0, 1.0], [0.0, 1.0, 2.0], [5.0, 6.0, 7.0, 8.0]), rng.normal(size=(2, 3, 4))),
                    u={"u": [0.3, 1.2, 6.5]})
        check_block(LookupTable(([0.0, 1.0, 3.0],), [1.0, -1.0, 0.5]))


GARBAGE = {"True": True, "'2'": "2", "None": None, "object()": object(), "1+2j": 1 + 2j,
           "[1, 'a']": [1, "a"], "[True, False]": [True, False], "ragged": [1.0, [2.0, 3.0]], "nan": float("nan")}
VALID = {"breakpoints": B1, "values": V1, "width": 1}


class TestBadArguments:
    @pytest.mark.parametrize("label", sorted(GARBAGE))
    @pytest.mark.parametrize("arg", sorted(VALID))
    def test_garbage_is_a_parameter_error_naming_the_argument(self, arg, label):
        value = GARBAGE[label]
        with pytest.raises(ParameterError) as info:
            LookupTable(**dict(VALID, **{arg: value}))
        err = info.value
        assert err.name == arg and err.block == "LookupTable" and err.value is value, str(err)
        assert f"'{arg}'" in str(err)

    @pytest.mark.parametrize(
        ("kwargs", "name", "match"),
        [
            ({"breakpoints": [0.0, 2.0, 1.0], "values": [1, 2, 3]}, "breakpoints",
             r"'breakpoints'.*strictly increasing.*element 2, 1.*element 1, 2"),
            ({"breakpoints": [0.0, 1.0, 1.0], "values": [1, 2, 3]}, "breakpoints", r"strictly increasing"),
            ({"breakpoints": [0.0, np.nan, 1.0], "values": [1, 2, 3]}, "breakpoints", r"'breakpoints'.*finite"),
            ({"breakpoints": [0.0, np.inf], "values": [1, 2]}, "breakpoints", r"'breakpoints'.*finite"),
            ({"breakpoints": [0.0], "values": [1]}, "breakpoints", r"'breakpoints'.*shape \(1,\).*at least 2"),
            ({"breakpoints": 1.0, "values": [1]}, "breakpoints", r"'breakpoints'.*shape \(\).*at least 2"),
            ({"breakpoints": np.zeros((2, 3)), "values": [1, 2]}, "breakpoints",
             r"'breakpoints'.*shape \(2, 3\).*tuple"),
            ({"breakpoints": (GX, [0.0, 0.0]), "values": VXY}, "breakpoints",
             r"'breakpoints' \(axis 1\).*strictly increasing"),
            ({"breakpoints": (GX, [5.0]), "values": [[1], [2], [3]]}, "breakpoints",
             r"'breakpoints' \(axis 1\).*at least 2"),
            ({"breakpoints": (GX, [[0.0, 1.0]]), "values": VXY}, "breakpoints", r"'breakpoints' \(axis 1\).*shape"),
            ({"breakpoints": B1, "values": V1[:-1]}, "values", r"'values'.*shape \(4,\).*shape \(5,\)"),
            ({"breakpoints": B1, "values": 1.0}, "values", r"'values'.*shape \(\).*shape \(5,\)"),
            ({"breakpoints": (GX, GY), "values": np.zeros((2, 3))}, "values",
             r"'values'.*shape \(2, 3\).*shape \(3, 2\)"),
            ({"breakpoints": (GX, GY), "values": np.zeros(6)}, "values", r"'values'.*shape \(6,\).*\(3, 2\)"),
            ({"breakpoints": B1, "values": [1, 2, np.inf, 4, 5]}, "values", r"'values'.*finite"),
            ({"breakpoints": B1, "values": V1, "width": 0}, "width", r"'width'.*integer"),
            ({"breakpoints": B1, "values": V1, "width": 2.0}, "width", r"'width'.*integer"),
            ({"breakpoints": (GX, GY), "values": VXY, "width": 2}, "width", r"'width'.*expected 1.*2 coordinates"),
        ],
    )
    def test_bad_arguments(self, kwargs, name, match):
        with pytest.raises(ParameterError, match=match) as info:
            LookupTable(**kwargs)
        assert info.value.name == name and info.value.block == "LookupTable"

    def test_bad_override(self):
        with pytest.raises(ParameterError, match=r"'values'.*shape"):
            eval_output(LookupTable(B1, V1), u=0.0, params={"values": [1.0, 2.0]})


# -- simulation level (tstops= needs the hybrid engine: blockflow.solvers.hybrid) -----------------------------

def test_an_integrated_table_gives_the_trapezoid_area():
    # y = table(t) integrated over (0, 6): the table is piecewise linear, so its integral is the trapezoid
    # rule on the breakpoints, plus the clamped end value after t = 5. The kinks are passed as tstops
    # (the table declares no breakpoints: its output does not jump), so the solver lands on them.
    d = Diagram()
    d.add("clock", Clock())
    d.add("table", LookupTable(B1, V1))
    d.add("int", Integrator())
    d.connect("clock.y", "table.u")
    d.connect("table.y", "int.u")
    res = simulate(d, (0.0, 6.0), rtol=1e-11, atol=1e-12, tstops=[0.5, 2.0, 5.0])
    assert res.success, res.message
    b, v = np.array(B1[1:]), np.array(V1[1:])              # the table from t = 0 on
    want = np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(b)) + V1[-1] * (6.0 - 5.0)
    np.testing.assert_allclose(res.state("int")[0, -1], want, rtol=1e-10)
