"""Exact linearisation: the MRAC loop against its Jacobian written by hand, LTI loops against python-control.

The Jacobians come from the blocks' traced graphs by the chain rule
(blockflow.runtime.jacobian): no finite differences, so the tolerances are
those of rounding (1e-12 relative for MRAC, 1e-13 for the LTI loops) and a
structural zero must come out exactly zero.
"""

import control as ct
import numpy as np
import pytest

from blockflow import Diagram, compile, linearize
from blocks import Gain, StateSpace, Step, Sum
from examples import mrac

GAMMA = 3.35
TAU = 0.005


def hand_jacobian(plant: str, t: float, x: np.ndarray):
    """A, B (by the measurement noise n), C, D (outputs ŷ, yp) of the Rohrs loop (examples/mrac_reference.py's
    equations: r = 2, n = 0.5 sin 16.1 t), differentiated by hand."""
    r, n = 2.0, 0.5 * np.sin(16.1 * t)
    xm, th_r, th_y, xs, yp = x[:5]
    y_hat = xs + n
    e = y_hat - xm
    k = x.size
    A, B = np.zeros((k, k)), np.zeros((k, 1))
    A[0, 0] = -3.0
    A[1, [0, 3]] = GAMMA * r, -GAMMA * r                        # θr' = -γ e r
    A[2, [0, 3]] = GAMMA * y_hat, -GAMMA * (y_hat + e)          # θy' = -γ e ŷ
    A[3, [3, 4]] = -1.0 / TAU, 1.0 / TAU
    B[1, 0], B[2, 0] = -GAMMA * r, -GAMMA * (y_hat + e)
    if plant == "nominal":                                       # xp' = -xp + 2 (θr r + θy xp)
        A[4, [1, 2, 4]] = 2.0 * r, 2.0 * yp, -1.0 + 2.0 * th_y
    else:
        A[4, [4, 5]] = -31.0, 16.0
        A[5, [4, 6]] = -259.0 / 16.0, 4.0
        g = 458.0 / 64.0                                         # xp2' = -(229/64) xp0 + g (θr r + θy xp0)
        A[6, [1, 2, 4]] = g * r, g * yp, -229.0 / 64.0 + g * th_y
    C = np.zeros((2, k))
    C[0, 3], C[1, 4] = 1.0, 1.0
    D = np.array([[1.0], [0.0]])
    return A, B, C, D


@pytest.mark.parametrize("plant", ["nominal", "truth"])
@pytest.mark.parametrize("seed", range(3))
def test_mrac_linearisation_is_the_hand_written_jacobian(plant, seed):
    rng = np.random.default_rng(seed)
    d = mrac.rohrs_diagram(mrac.NOMINAL_PLANT if plant == "nominal" else mrac.TRUTH_PLANT)
    n_states = compile(d).n_states
    x = rng.normal(size=n_states) * np.r_[1.0, 10.0, 10.0, np.ones(n_states - 3)]     # θ of the drift's size
    t = float(rng.uniform(0, 10))
    lin = linearize(d, x=x, t=t, inputs=["feedback_loop.n"], outputs=["feedback_loop.y_hat", "feedback_loop.yp"])
    assert lin.jacobian_method == "exact"
    for name, want in zip("ABCD", hand_jacobian(plant, t, x), strict=True):
        got = getattr(lin, name)
        # Relative to each entry; a structural zero is exactly zero.
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0, err_msg=name)


def test_mrac_system_jacobian_equals_the_state_matrix():
    d = mrac.rohrs_diagram(mrac.TRUTH_PLANT)
    system = compile(d)
    x = np.random.default_rng(7).normal(size=system.n_states)
    A, _, _, _ = hand_jacobian("truth", 1.25, x)
    J = system.jacobian(1.25, x)
    np.testing.assert_allclose(J, A, rtol=1e-12, atol=0)
    # The pattern is structural, with the parameters as symbols: the plant's C = [1, 0, 0] reads all three
    # plant states, so the sensor's row has entries whose value is 0 here.
    pattern = system.jacobian_sparsity().toarray() != 0
    assert pattern[A != 0].all() and not J[~pattern].any()
    assert pattern[3, 5] and pattern[3, 6] and J[3, 5] == J[3, 6] == 0.0


def random_ss(rng, n, m=1, p=1, feedthrough=False):
    A = rng.normal(size=(n, n)) - 3.0 * n * np.eye(n)
    return ct.ss(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)),
                 rng.normal(size=(p, m)) if feedthrough else np.zeros((p, m)))


def loop(c, p, k):
    d = Diagram()
    d.add("step", Step())
    d.add("error", Sum("+-"))
    d.add("controller", StateSpace(c))
    d.add("plant", StateSpace(p))
    d.add("feedback", Gain(k))
    for src, dst in [("step.y", "error.u0"), ("error.y", "controller.u"), ("controller.y", "plant.u"),
                     ("plant.y", "feedback.u"), ("feedback.y", "error.u1")]:
        d.connect(src, dst)
    return d


def assert_same(lin, ref, rtol):
    for name in "ABCD":
        got, want = getattr(lin, name), getattr(ref, name)
        assert got.shape == want.shape, name
        np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.abs(want).max(initial=1.0), err_msg=name)


@pytest.mark.parametrize("seed", range(6))
def test_lti_feedback_loop_equals_control_feedback(seed):
    rng = np.random.default_rng(200 + seed)
    c = random_ss(rng, int(rng.integers(1, 3)), feedthrough=bool(seed % 2))
    p = random_ss(rng, int(rng.integers(1, 4)))
    k = float(rng.uniform(0.2, 1.5))
    lin = linearize(loop(c, p, k), inputs=["error.u0"], outputs=["plant.y"])
    assert lin.jacobian_method == "exact"
    assert_same(lin, ct.feedback(ct.series(c, p), k), rtol=1e-13)


@pytest.mark.parametrize("seed", range(4))
def test_lti_interconnection_equals_control_interconnect(seed):
    """A two-loop MIMO interconnection (controller 2x2 with feedthrough, plant 2x2) against ct.interconnect."""
    rng = np.random.default_rng(300 + seed)
    c = random_ss(rng, 2, m=2, p=2, feedthrough=True)
    p = random_ss(rng, 3, m=2, p=2)
    k = float(rng.uniform(0.2, 1.0))
    d = Diagram()
    d.add("error", Sum("+-", width=2))
    d.add("controller", StateSpace(c))
    d.add("plant", StateSpace(p))
    d.add("feedback", Gain(k, width=2))
    for src, dst in [("error.y", "controller.u"), ("controller.y", "plant.u"), ("plant.y", "feedback.u"),
                     ("feedback.y", "error.u1")]:
        d.connect(src, dst)
    d.expose_input("r", "error.u0")
    d.expose_output("y", "plant.y")
    lin = linearize(d, inputs=["r"], outputs=["y"])
    assert lin.jacobian_method == "exact"
    cc = ct.ss(c.A, c.B, c.C, c.D, inputs=["e[0]", "e[1]"], outputs=["u[0]", "u[1]"], name="c")
    pp = ct.ss(p.A, p.B, p.C, p.D, inputs=["u[0]", "u[1]"], outputs=["y[0]", "y[1]"], name="p")
    fb = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), k * np.eye(2), inputs=["y[0]", "y[1]"],
               outputs=["f[0]", "f[1]"], name="fb")
    err = ct.summing_junction(inputs=["r", "-f"], outputs="e", dimension=2, name="err")
    closed = ct.interconnect([cc, pp, fb, err], inplist=["r[0]", "r[1]"], outlist=["y[0]", "y[1]"])
    # The states in blockflow's order (controller, then plant) are python-control's (systems in list order).
    assert_same(lin, closed, rtol=1e-13)
