"""The founding example, S3 and S4, against a hand-written right-hand side.

The reference is ``examples/mrac_reference.py``: the loop written from the
equations in docs/mrac.md with plain numpy, not with blockflow or
python-control. Its truth plant 458/(s^3 + 31 s^2 + 259 s + 229) is in
observable canonical form scaled by S = diag(1, 16, 64), the realisation
TransferFunction documents (first state = output); its docstring derives the
numbers.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blockflow import Diagram, compile, simulate
from blocks import Constant, DotProduct, GradientAdapter, Mux, Sensor, Source, Sum, TransferFunction
from examples import mrac
from examples.mrac_reference import PLANT_STATES, STATE_LABELS, rohrs_rhs


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (see tests/evals/conftest.py)."""
    on_backend(globals())

GAMMA = 3.35


def n_rohrs(t):         # the Source of the flat loop below
    return 0.5 * np.sin(16.1 * t)


def flat_mrac(plant_tf, r_block, n_block, gamma):
    """The same loop without subsystems."""
    d = Diagram()
    d.add("r", r_block)
    d.add("n", n_block)
    d.add("reference_model", TransferFunction([3.0], [1.0, 3.0]))
    d.add("adapter", GradientAdapter(2, gamma=gamma))
    d.add("sensor", Sensor(tau=0.005))
    d.add("plant", TransferFunction(plant_tf))
    d.add("w", Mux(2))
    d.add("u", DotProduct(2))
    d.add("y_hat", Sum("++"))
    d.add("e", Sum("+-"))
    d.add("w_hat", Mux(2))
    for src, dst in [("r.y", "reference_model.u"), ("r.y", "w.u0"), ("r.y", "w_hat.u0"),
                     ("plant.y", "w.u1"), ("adapter.theta", "u.u0"), ("w.y", "u.u1"),
                     ("u.y", "plant.u"), ("plant.y", "sensor.u"), ("sensor.y", "y_hat.u0"),
                     ("n.y", "y_hat.u1"), ("y_hat.y", "e.u0"), ("reference_model.y", "e.u1"),
                     ("y_hat.y", "w_hat.u1"), ("e.y", "adapter.e"), ("w_hat.y", "adapter.w")]:
        d.connect(src, dst)
    return d


@pytest.mark.parametrize("plant", ["nominal", "truth"])
def test_compiled_rhs_equals_hand_written(plant):
    tf = mrac.NOMINAL_PLANT if plant == "nominal" else mrac.TRUTH_PLANT
    system = compile(mrac.rohrs_diagram(tf))
    n_plant = PLANT_STATES[plant]
    assert system.state_labels == list(STATE_LABELS[:4 + n_plant])
    ref = rohrs_rhs(plant, GAMMA)
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = rng.normal(scale=3.0, size=4 + n_plant)
        t = rng.uniform(0, 100)
        np.testing.assert_allclose(system.rhs(t, x), ref(t, x), rtol=1e-12, atol=1e-12)
    # All 50 at once on the batch axis.
    xb = rng.normal(scale=3.0, size=(4 + n_plant, 50))
    tb = rng.uniform(0, 100, size=50)
    batched = system.rhs(tb, xb)
    for k in range(50):
        np.testing.assert_allclose(batched[:, k], ref(tb[k], xb[:, k]), rtol=1e-12, atol=1e-12)


def test_flat_and_hierarchical_loops_are_the_same_system():
    hier = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    flat = compile(flat_mrac(mrac.TRUTH_PLANT, Constant(2.0), Source(n_rohrs), GAMMA))
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = rng.normal(size=7)
        t = rng.uniform(0, 50)
        np.testing.assert_allclose(hier.rhs(t, x), flat.rhs(t, x), rtol=1e-14, atol=1e-14)


def test_plant_swap_is_one_line_and_changes_the_state_count():
    d = mrac.rohrs_diagram(mrac.NOMINAL_PLANT)
    assert compile(d).n_states == 5
    d.replace("feedback_loop.plant_model", TransferFunction(mrac.TRUTH_PLANT))
    system = compile(d)
    assert system.n_states == 7
    ref = rohrs_rhs("truth", GAMMA)
    x = np.linspace(-1, 1, 7)
    np.testing.assert_allclose(system.rhs(1.3, x), ref(1.3, x), rtol=1e-12)


def test_gamma_override_matches_hand_written():
    system = compile(mrac.rohrs_diagram(mrac.NOMINAL_PLANT)).with_params(
        {"feedback_loop.parameter_estimates.gamma": 1.5})
    x = np.array([0.3, 1.0, -0.5, 0.2, 0.25])
    np.testing.assert_allclose(system.rhs(0.7, x), rohrs_rhs("nominal", gamma=1.5)(0.7, x),
                               rtol=1e-12)


def _reference_solution(plant, t_end, t_eval):
    return solve_ivp(rohrs_rhs(plant, GAMMA), (0, t_end), np.zeros(4 + PLANT_STATES[plant]),
                     method="DOP853", rtol=1e-11, atol=1e-13, t_eval=t_eval)


def test_s3_trajectory_matches_reference_and_drifts():
    t_eval = np.linspace(0, 100, 201)
    res = simulate(mrac.rohrs_diagram(mrac.NOMINAL_PLANT), (0, 100), method="DOP853", rtol=1e-10,
                   atol=1e-12, t_eval=t_eval)
    assert res.status == "success"
    ref = _reference_solution("nominal", 100, t_eval)
    np.testing.assert_allclose(res.x, ref.y, rtol=1e-6, atol=1e-6)
    theta = res.state("feedback_loop.parameter_estimates")
    # Insufficient excitation: θr and θy drift steadily apart, to about 20-25 by t = 100 ...
    assert 20 < theta[0, -1] < 30 and -30 < theta[1, -1] < -20
    assert theta[0, -1] > theta[0, 100] > theta[0, 20]
    # ... while tracking looks fine: after the transient the error stays within
    # 10 % of the reference level r = 2.
    e = res.signal("feedback_loop.sensor.y")[0] - res.signal("reference_model.y")[0]
    assert np.max(np.abs(e[t_eval > 10])) < 0.2


def test_s4_trajectory_matches_reference_until_the_burst():
    t_eval = np.linspace(0, 70, 141)
    res = simulate(mrac.rohrs_diagram(mrac.TRUTH_PLANT), (0, 70), method="DOP853", rtol=1e-10,
                   atol=1e-12, t_eval=t_eval)
    ref = _reference_solution("truth", 70, t_eval)
    np.testing.assert_allclose(res.x, ref.y, rtol=1e-5, atol=1e-5)


def test_s4_bursts_around_72_seconds_with_a_diverged_status():
    res = simulate(mrac.rohrs_diagram(mrac.TRUTH_PLANT), (0, 100), rtol=1e-8, atol=1e-10)
    assert res.status == "diverged"
    assert 71.0 < res.t_stop < 75.0
    assert f"diverged at t = {res.t_stop:.6g}" in res.message
    assert res.t[-1] == pytest.approx(res.t_stop)   # the results up to the burst are kept
    # The hand-written system leaves the same bound at the same time.
    def leaves_bound(t, x):
        return 1e6 - np.max(np.abs(x))
    leaves_bound.terminal = True
    ref = solve_ivp(rohrs_rhs("truth", GAMMA), (0, 100), np.zeros(7), method="RK45",
                    rtol=1e-8, atol=1e-10, events=leaves_bound)
    assert res.t_stop == pytest.approx(ref.t_events[0][0], abs=0.05)
    # Before the burst the output was tracking the reference model.
    early = res.t < 60
    assert np.max(np.abs(res.state("feedback_loop.plant_model.x[0]")[0][early][res.t[early] > 10] - 2.0)) < 0.5
