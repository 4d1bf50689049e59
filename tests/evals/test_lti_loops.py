"""Random LTI series and feedback loops against python-control's step response."""

import control as ct
import numpy as np
import pytest

from blockflow import Diagram, simulate
from blocks import Gain, StateSpace, Step, Sum, TransferFunction


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (see tests/evals/conftest.py)."""
    on_backend(globals())


def random_tf(rng, order, proper=False):
    """A random stable SISO transfer function of the given order."""
    poles = -rng.uniform(0.5, 4.0, size=order)
    den = np.poly(poles)
    num_order = order if proper else rng.integers(0, order)
    num = rng.uniform(0.5, 2.0, size=num_order + 1) * rng.choice([-1, 1], size=num_order + 1)
    num[0] = abs(num[0])
    return ct.tf(num, den)


def step_reference(sys, t):
    return ct.step_response(sys, T=t).outputs


def run(d, t):
    res = simulate(d, (0, t[-1]), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t)
    assert res.status == "success"
    return res


@pytest.mark.parametrize("seed", range(6))
def test_series_matches_control(seed):
    rng = np.random.default_rng(seed)
    g1 = random_tf(rng, int(rng.integers(1, 4)), proper=bool(seed % 2))
    g2 = random_tf(rng, int(rng.integers(1, 4)))
    d = Diagram()
    d.add("step", Step())
    d.add("g1", TransferFunction(g1))
    d.add("g2", TransferFunction(g2))
    d.connect("step.y", "g1.u")
    d.connect("g1.y", "g2.u")
    t = np.linspace(0, 8, 81)
    res = run(d, t)
    np.testing.assert_allclose(res.signal("g2.y")[0], step_reference(ct.series(g1, g2), t), atol=1e-7)
    np.testing.assert_allclose(res.signal("g1.y")[0], step_reference(g1, t), atol=1e-7)


@pytest.mark.parametrize("seed", range(6))
def test_feedback_matches_control(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(50):
        g1 = random_tf(rng, int(rng.integers(1, 3)), proper=True)   # controller with a direct term
        g2 = random_tf(rng, int(rng.integers(1, 4)))                 # strictly proper plant
        k = rng.uniform(0.2, 1.5)
        closed = ct.feedback(ct.series(g1, g2), k)
        if np.all(np.real(ct.poles(closed)) < -0.1):
            break
    d = Diagram()
    d.add("step", Step())
    d.add("error", Sum("+-"))
    d.add("controller", TransferFunction(g1))
    d.add("plant", StateSpace(ct.ss(g2)))
    d.add("feedback", Gain(k))
    for src, dst in [("step.y", "error.u0"), ("error.y", "controller.u"), ("controller.y", "plant.u"),
                     ("plant.y", "feedback.u"), ("feedback.y", "error.u1")]:
        d.connect(src, dst)
    t = np.linspace(0, 10, 101)
    res = run(d, t)
    np.testing.assert_allclose(res.signal("plant.y")[0], step_reference(closed, t), atol=1e-7)
