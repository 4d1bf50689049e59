"""Tests of blocks.adaptive: GradientAdapter."""

import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import GradientAdapter


class TestGradientAdapter:
    def test_ports(self):
        block = GradientAdapter(2, gamma=1.5)
        assert {n: p.width for n, p in block.inputs.items()} == {"e": 1, "w": 2}
        assert list(block.outputs) == ["theta"] and block.outputs["theta"].width == 2
        assert block.outputs["theta"].depends_on == ()
        assert block.state_labels == ["theta[0]", "theta[1]"]
        assert list(block.params) == ["gamma"]

    def test_output(self):
        y = eval_output(GradientAdapter(2, 1.5), 0.0, [1.5, -1.0], e=2.0, w=[1.0, -3.0])
        np.testing.assert_array_equal(y["theta"], [1.5, -1.0])

    def test_deriv(self):
        dx = eval_deriv(GradientAdapter(2, 1.5), 0.0, [0.0, 0.0], e=2.0, w=[1.0, -3.0])
        np.testing.assert_allclose(dx, [-3.0, 9.0])
        dx = eval_deriv(GradientAdapter(2, 1.5), 0.0, None, params={"gamma": 0.0}, e=2.0, w=[1.0, -3.0])
        np.testing.assert_array_equal(dx, [0.0, 0.0])

    def test_x0(self):
        np.testing.assert_array_equal(GradientAdapter(2, 1.0).x0, [0.0, 0.0])
        np.testing.assert_array_equal(GradientAdapter(2, 1.0, initial=[1.5, -1]).x0, [1.5, -1.0])

    def test_batch(self, check_batch, rng):
        check_batch(
            GradientAdapter(2, 3.35),
            0.0,
            rng.normal(size=(2, 4)),
            e=rng.normal(size=(1, 4)),
            w=rng.normal(size=(2, 4)),
        )

    def test_batched_parameter(self):
        gamma = np.array([1.0, 3.0])
        dx = GradientAdapter(1, 1.0).deriv(
            0.0,
            np.zeros((1, 2)),
            {"e": np.array([[2.0, 2.0]]), "w": np.array([[1.0, 1.0]])},
            {"gamma": gamma},
        )
        np.testing.assert_allclose(dx, [[-2.0, -6.0]])

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(GradientAdapter(2, 1.5), 0.0, [1.0, 2.0], e=1.0, w=[1.0, 1.0])

    def test_describe(self):
        assert "gamma=1.5" in repr(GradientAdapter(2, 1.5))

    @pytest.mark.parametrize(
        ("args", "kwargs", "match"),
        [
            ((2, -1.0), {}, r"GradientAdapter parameter 'gamma': got -1.0, expected a value >= 0"),
            ((2, np.nan), {}, r"GradientAdapter parameter 'gamma'.*finite"),
            ((2, [1.0, 2.0]), {}, r"GradientAdapter parameter 'gamma'.*scalar"),
            ((0, 1.0), {}, r"GradientAdapter parameter 'n'"),
            ((2.5, 1.0), {}, r"GradientAdapter parameter 'n'"),
            ((2, 1.0), {"initial": [1, 2, 3]}, r"GradientAdapter parameter 'initial'.*\(2,\)"),
        ],
    )
    def test_rejects_bad_params(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            GradientAdapter(*args, **kwargs)
