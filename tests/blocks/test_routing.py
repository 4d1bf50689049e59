"""Tests of blocks.routing: Mux, Demux."""

import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import Demux, Mux


class TestMux:
    def test_ports(self):
        block = Mux(3)
        assert {n: p.width for n, p in block.inputs.items()} == {"u0": 1, "u1": 1, "u2": 1}
        assert block.outputs["y"].width == 3
        assert block.outputs["y"].depends_on == ("u0", "u1", "u2")
        mixed = Mux((1, 2))
        assert {n: p.width for n, p in mixed.inputs.items()} == {"u0": 1, "u1": 2}
        assert mixed.outputs["y"].width == 3
        assert list(Mux().inputs) == ["u0", "u1"]

    def test_output(self):
        np.testing.assert_array_equal(eval_output(Mux((1, 2)), u0=7.0, u1=[8.0, 9.0])["y"], [7.0, 8.0, 9.0])
        np.testing.assert_array_equal(eval_output(Mux((2, 1)), u0=[1.0, 2.0], u1=3.0)["y"], [1.0, 2.0, 3.0])

    def test_deriv(self):
        assert eval_deriv(Mux(2), u0=1.0, u1=2.0).shape == (0,)

    def test_x0(self):
        assert Mux(2).n_states == 0

    def test_batch(self, check_batch, rng):
        check_batch(Mux((1, 2)), 0.0, None, u0=rng.normal(size=(1, 3)), u1=rng.normal(size=(2, 3)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Mux((1, 2)), u0=1.0, u1=[2.0, 3.0])

    def test_describe(self):
        assert Mux((1, 2)).describe() == "widths (1, 2)"

    @pytest.mark.parametrize("inputs", [0, -1, (), (1, 0), (1, 1.5), "ab", 1.5, True, None])
    def test_rejects_bad_params(self, inputs):
        with pytest.raises(ParameterError, match=r"Mux parameter 'inputs'"):
            Mux(inputs)


class TestDemux:
    def test_ports(self):
        block = Demux(3)
        assert block.inputs["u"].width == 3
        assert {n: p.width for n, p in block.outputs.items()} == {"y0": 1, "y1": 1, "y2": 1}
        assert all(p.depends_on == ("u",) for p in block.outputs.values())
        mixed = Demux((2, 1))
        assert mixed.inputs["u"].width == 3
        assert {n: p.width for n, p in mixed.outputs.items()} == {"y0": 2, "y1": 1}

    def test_output(self):
        y = eval_output(Demux((2, 1)), u=[4.0, 5.0, 6.0])
        np.testing.assert_array_equal(y["y0"], [4.0, 5.0])
        np.testing.assert_array_equal(y["y1"], [6.0])
        y = eval_output(Demux(2), u=[1.0, 2.0])
        assert (y["y0"].tolist(), y["y1"].tolist()) == ([1.0], [2.0])

    def test_inverse_of_mux(self, rng):
        a, b = rng.normal(size=(1, 4)), rng.normal(size=(3, 4))
        stacked = eval_output(Mux((1, 3)), u0=a, u1=b)["y"]
        parts = eval_output(Demux((1, 3)), u=stacked)
        np.testing.assert_array_equal(parts["y0"], a)
        np.testing.assert_array_equal(parts["y1"], b)

    def test_deriv(self):
        assert eval_deriv(Demux(2), u=[1.0, 2.0]).shape == (0,)

    def test_x0(self):
        assert Demux(2).n_states == 0

    def test_batch(self, check_batch, rng):
        check_batch(Demux((2, 1)), 0.0, None, u=rng.normal(size=(3, 4)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Demux((1, 2)), u=[1.0, 2.0, 3.0])

    def test_describe(self):
        assert Demux((2, 1)).describe() == "widths (2, 1)"

    @pytest.mark.parametrize("outputs", [0, (), (2, -1), "ab", 2.0, False])
    def test_rejects_bad_params(self, outputs):
        with pytest.raises(ParameterError, match=r"Demux parameter 'outputs'"):
            Demux(outputs)
