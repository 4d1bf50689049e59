"""S1 and S2 (sensor noise, SDE) against a hand-written vectorised Euler–Maruyama.

The reference below integrates the MRAC SDE of shared/MRAC.md with plain
numpy: its own random numbers, its own loop over time, all paths at once.
blockflow's ensemble must agree with it in the mean (and spread) of θ at
t = 30 within the combined standard errors.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from blockflow import simulate

_spec = importlib.util.spec_from_file_location("mrac_example", Path(__file__).parents[2] / "examples" / "mrac.py")
mrac = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mrac)

SIGMA, GAMMA, T_END = 0.2, 1.5, 30.0


def hand_written_em(plant: str, n_paths: int, n_steps: int, seed: int):
    """θ(T) for every path, x = [xm, θr, θy, xs, xp...], d xs gets σ dW."""
    rng = np.random.default_rng(seed)
    h = T_END / n_steps
    n_plant = 1 if plant == "nominal" else 3
    x = np.zeros((4 + n_plant, n_paths))
    for j in range(n_steps):
        t = j * h
        xm, th_r, th_y, xs, xp = x[0], x[1], x[2], x[3], x[4:]
        r = np.sin(3 * t)
        yp = xp[0]
        u = th_r * r + th_y * yp
        e = xs - xm                       # n = 0
        d = np.empty_like(x)
        d[0] = -3 * xm + 3 * r
        d[1] = -GAMMA * e * r
        d[2] = -GAMMA * e * xs
        d[3] = (yp - xs) / 0.005
        if plant == "nominal":
            d[4] = -xp[0] + 2 * u
        else:   # 458/(s^3 + 31 s^2 + 259 s + 229), observable canonical form w scaled to
            # xp = S^-1 w, S = diag(1, 16, 64) (TransferFunction's realisation; yp = xp[0] = w[0])
            d[4] = -31 * xp[0] + 16 * xp[1]
            d[5] = -259 / 16 * xp[0] + 4 * xp[2]
            d[6] = -229 / 64 * xp[0] + 458 / 64 * u
        x = x + h * d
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
