"""Tests of blocks.sensors: Sensor."""

import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import Sensor


class TestSensor:
    def test_ports(self):
        block = Sensor(0.005, width=2)
        assert block.inputs["u"].width == 2 and block.outputs["y"].width == 2
        assert block.outputs["y"].depends_on == ()
        assert block.state_labels == ["x[0]", "x[1]"]
        assert list(block.params) == ["tau"]

    def test_output(self):
        np.testing.assert_array_equal(eval_output(Sensor(0.5), 0.0, [1.25], u=3.0)["y"], [1.25])

    def test_deriv(self):
        np.testing.assert_allclose(eval_deriv(Sensor(0.5), 0.0, [1.0], u=3.0), [4.0])  # (3 - 1)/0.5
        # the MRAC sensor: xs' = -200 xs + 200 yp
        np.testing.assert_allclose(eval_deriv(Sensor(0.005), 0.0, [0.5], u=1.0), [100.0])
        np.testing.assert_allclose(eval_deriv(Sensor(0.5), 0.0, [1.0], params={"tau": 2.0}, u=3.0), [1.0])

    def test_x0(self):
        np.testing.assert_array_equal(Sensor(1.0, 3).x0, [0.0, 0.0, 0.0])

    def test_batch(self, check_batch, rng):
        check_batch(Sensor(0.1, 2), 0.0, rng.normal(size=(2, 3)), u=rng.normal(size=(2, 3)))

    def test_batched_parameter(self):
        tau = np.array([0.5, 2.0])
        dx = Sensor(1.0).deriv(0.0, np.array([[1.0, 1.0]]), {"u": np.array([[3.0, 3.0]])}, {"tau": tau})
        np.testing.assert_allclose(dx, [[4.0, 1.0]])

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Sensor(0.1), 0.0, [1.0], u=2.0)

    def test_describe(self):
        assert "tau=0.005" in repr(Sensor(0.005))

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            ((-1.0,), r"Sensor parameter 'tau': got -1.0, expected a value > 0"),
            ((0.0,), r"Sensor parameter 'tau'.*> 0"),
            ((np.inf,), r"Sensor parameter 'tau'.*finite"),
            (([0.1, 0.2],), r"Sensor parameter 'tau'.*scalar"),
            (("fast",), r"Sensor parameter 'tau'"),
            ((0.1, 0), r"Sensor parameter 'width'"),
        ],
    )
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            Sensor(*args)
