"""S1 and S2 (sensor noise, SDE) against a hand-written vectorised Euler–Maruyama.

The reference integrates the MRAC SDE of docs/mrac.md with plain numpy: the
drift is the hand-written loop of ``examples/mrac_reference.py``, with its own
random numbers, its own loop over time, all paths at once. blockflow's
ensemble must agree with it in the mean (and spread) of θ at t = 30 within
the combined standard errors.
"""

import numpy as np
import pytest

from blockflow import simulate
from examples import mrac
from examples.mrac_reference import PLANT_STATES, noise_drift


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (the compiled one: the same Brownian paths for a seed)."""
    on_backend(globals())

SIGMA, GAMMA, T_END = 0.2, 1.5, 30.0


def hand_written_em(plant: str, n_paths: int, n_steps: int, seed: int):
    """θ(T) for every path: r = sin 3t, n = 0, x = [xm, θr, θy, xs, xp...], d xs gets σ dW."""
    rng = np.random.default_rng(seed)
    h = T_END / n_steps
    drift = noise_drift(plant, GAMMA)
    x = np.zeros((4 + PLANT_STATES[plant], n_paths))
    for j in range(n_steps):
        x = x + h * drift(j * h, x)
        x[3] += SIGMA * np.sqrt(h) * rng.standard_normal(n_paths)
    return x[1:3]


@pytest.mark.parametrize("plant", ["nominal", "truth"])
def test_theta_ensemble_matches_hand_written_em(plant):
    tf = mrac.NOMINAL_PLANT if plant == "nominal" else mrac.TRUTH_PLANT
    d = mrac.mrac_diagram(tf, sigma=SIGMA)
    n, k = 200, 15
    res = simulate(d, (0, T_END), method="EM", dt=T_END / 2**k, n_paths=n, seed=8, t_eval=[T_END])
    assert res.status == "success" and res.dt == T_END / 2**k
    theta = res.state("feedback_loop.parameter_estimates")[:, -1]          # (2, n)
    reference = hand_written_em(plant, n, 2**k, seed=99)
    se = np.sqrt(theta.var(axis=1, ddof=1) / n + reference.var(axis=1, ddof=1) / n)
    assert np.all(np.abs(theta.mean(axis=1) - reference.mean(axis=1)) < 4 * se)
    # The spread agrees too (F-ratio of the variances within ~4 standard errors).
    ratio = theta.var(axis=1, ddof=1) / reference.var(axis=1, ddof=1)
    assert np.all(np.abs(ratio - 1) < 4 * np.sqrt(4 / n))
    if plant == "nominal":
        # S1: θ converges near (1.5, -1), a little off because of the sensor lag.
        assert np.all(np.abs(theta.mean(axis=1) - [1.5, -1.0]) < 0.1)
        assert np.all(np.abs(theta.mean(axis=1) - [1.5, -1.0]) > 0.01)
    else:
        # S2: the unmodelled dynamics move θ further from the ideal values ...
        nominal = simulate(mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=SIGMA), (0, T_END), method="EM",
                           dt=T_END / 2**k, n_paths=20, seed=8, t_eval=[T_END])
        off_nominal = np.abs(nominal.mean("feedback_loop.parameter_estimates")[:, -1] - [1.5, -1.0])
        assert np.linalg.norm(theta.mean(axis=1) - [1.5, -1.0]) > np.linalg.norm(off_nominal)


def test_s2_tracking_stays_good_with_the_default_adaptive_method():
    d = mrac.mrac_diagram(mrac.TRUTH_PLANT, sigma=SIGMA)
    res = simulate(d, (0, T_END), n_paths=20, seed=3)
    assert res.method == "SRA1" and res.status == "success"
    late = res.t > 10
    error = res.signal("feedback_loop.sensor.y") - res.signal("reference_model.y")
    assert np.sqrt(np.mean(error[0][late] ** 2)) < 0.1
