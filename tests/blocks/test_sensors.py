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


class TestNoisySensor:
    def test_declares_additive_noise_on_its_state(self):
        block = Sensor(0.005, noise=0.2)
        assert block.noise_states == ("x",) and block.n_noise == 1 and block.noise_additive
        assert list(block.params) == ["tau", "noise"]
        assert Sensor(0.005).n_noise == 0 and "noise" not in repr(Sensor(0.005))
        assert "noise sigma=0.2" in repr(block)

    def test_diffusion_is_sigma_for_every_channel(self):
        block = Sensor(0.5, width=3, noise=0.2)
        g = block.diffusion(0.0, np.zeros(3), {"u": np.zeros(3)}, block.param_values())
        np.testing.assert_array_equal(g, [0.2, 0.2, 0.2])
        xb = np.ones((3, 4))
        g = block.diffusion(np.zeros(4), xb, {"u": xb}, block.param_values())
        assert g.shape == (3, 4) and np.all(g == 0.2)
        g = block.diffusion(0.0, np.zeros((1, 2)), {}, {"tau": 0.5, "noise": np.array([0.1, 0.3])})
        np.testing.assert_array_equal(g, [[0.1, 0.3]])

    def test_drift_is_the_deterministic_lag(self):
        np.testing.assert_allclose(eval_deriv(Sensor(0.5, noise=0.2), 0.0, [1.0], u=3.0), [4.0])

    def test_rejects_bad_noise(self):
        with pytest.raises(ParameterError, match="'noise'.*expected a value >= 0"):
            Sensor(0.1, noise=-0.1)
        with pytest.raises(ParameterError, match="'noise'"):
            Sensor(0.1, noise=[0.1, 0.2])
