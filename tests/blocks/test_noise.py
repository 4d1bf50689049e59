"""Tests of blocks.noise: Noise (an Ornstein–Uhlenbeck source)."""

import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import Noise


class TestNoise:
    def test_ports(self):
        block = Noise(std=0.3, tau=0.2, width=2)
        assert not block.inputs and block.outputs["y"].width == 2
        assert block.outputs["y"].depends_on == ()
        assert block.state_labels == ["x[0]", "x[1]"]
        assert block.noise_states == ("x",) and block.noise_additive and block.n_noise == 2
        assert list(block.params) == ["std", "tau"]

    def test_output_is_the_state(self):
        np.testing.assert_array_equal(eval_output(Noise(), 0.0, [0.7])["y"], [0.7])

    def test_drift_and_diffusion(self):
        # d x = -x/tau dt + std sqrt(2/tau) dW; tau = 0.5, std = 0.3: -2 x, 0.3 * 2 = 0.6
        block = Noise(std=0.3, tau=0.5)
        np.testing.assert_allclose(eval_deriv(block, 0.0, [0.4]), [-0.8])
        g = block.diffusion(0.0, np.array([0.4]), {}, block.param_values())
        np.testing.assert_allclose(g, [0.6])
        # Stationary variance g²·tau/2 = std²
        assert g[0] ** 2 * 0.5 / 2 == pytest.approx(0.3**2)

    def test_x0_and_batch(self):
        np.testing.assert_array_equal(Noise(width=2, initial=[1.0, -1.0]).x0, [1.0, -1.0])
        block = Noise(std=0.3, tau=0.5, width=2)
        xb = np.arange(6.0).reshape(2, 3)
        np.testing.assert_allclose(eval_deriv(block, np.zeros(3), xb), -xb / 0.5)
        g = block.diffusion(np.zeros(3), xb, {}, block.param_values())
        assert g.shape == (2, 3) and np.allclose(g, 0.6)

    def test_rejects_bad_params(self):
        with pytest.raises(ParameterError, match="'tau'.*expected a value > 0"):
            Noise(tau=0.0)
        with pytest.raises(ParameterError, match="'std'.*expected a value >= 0"):
            Noise(std=-1.0)
        with pytest.raises(ParameterError, match="'width'"):
            Noise(width=0)
