"""A parameter batch on the reference path (:mod:`blockflow.solvers.ode_batch`): every variant
its own scipy run, against separate runs of each variant (``solve_ode`` on the system with that
variant's values, as ``simulate`` runs it) and against analytic answers.

A column is the separate run of its variant: the same system values, the same loop, so the
same numbers bit for bit (``assert_equal_runs``) and the same number of steps; the batch
adds only the recording at its times, NaN after a column's stop, and the words of how the
batch ended.
"""

import numpy as np
import pytest
from scipy.integrate import RK45

from blockflow import Diagram, ParameterError, compile, simulate
from blockflow.solvers import ode, ode_stepping
from blockflow.solvers.ode import solve_ode
from blockflow.solvers.ode_batch import DEFAULT_SAMPLES, solve_batch, variant
from blocks import Constant, Gain, Integrator, Product, Sine
from examples.mrac import TRUTH_PLANT, mrac_diagram

R0 = np.linspace(1.5, 2.5, 8)          # reference amplitudes
OMEGA = np.linspace(14.0, 18.0, 8)     # noise frequencies


def assert_equal_runs(batched, separate):
    """``batched`` ``(n, n_t)`` equals ``separate`` ``(n, m)`` in its first m samples, NaN after."""
    m = separate.shape[1]
    np.testing.assert_array_equal(batched[:, :m], separate)
    assert np.all(np.isnan(batched[:, m:]))


@pytest.fixture(scope="module")
def s4():
    """Rohrs' truth-plant loop, S4's inputs: r = 2, n = 0.5 sin(16.1 t), gamma = 3.35."""
    return compile(mrac_diagram(TRUTH_PLANT, r=Constant(2.0), n=Sine(amplitude=0.5, omega=16.1), gamma=3.35))


@pytest.fixture(scope="module")
def growth():
    """x' = k x, x(0) = 1, with the gain k a parameter."""
    d = Diagram()
    d.add("x", Integrator(initial=1.0))
    d.add("g", Gain(1.0))
    d.connect("x.y", "g.u")
    d.connect("g.y", "x.u")
    return compile(d)


@pytest.fixture(scope="module")
def slope():
    """x' = c, x(0) = 0, with the slope c a parameter."""
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("x", Integrator())
    d.connect("c.y", "x.u")
    return compile(d)


@pytest.fixture(scope="module")
def square():
    """x' = x^2, x(0) = 1: it blows up at t = 1 / x(0)."""
    d = Diagram()
    d.add("x", Integrator(initial=1.0))
    d.add("p", Product("**"))
    d.connect("x.y", "p.u0")
    d.connect("x.y", "p.u1")
    d.connect("p.y", "x.u")
    return compile(d)


@pytest.mark.parametrize(("method", "sensor_tau", "rtol"), [("RK45", None, 1e-6), ("RK23", None, 1e-6),
                                                            ("DOP853", 0.05, 1e-9)])
def test_each_variant_equals_its_separate_run(s4, method, sensor_tau, rtol):
    system = s4 if sensor_tau is None else s4.with_params({"feedback_loop.sensor.tau": sensor_tau})
    batch = system.with_params({"r.value": R0, "n.omega": OMEGA})
    span, t_eval = (0.0, 2.0), np.linspace(0.0, 2.0, 41)
    sol = solve_batch(batch, span, batch.x0, method=method, rtol=rtol, t_eval=t_eval)
    assert sol.status == "success" and sol.message == "integration finished"
    assert sol.x.shape == (system.n_states, t_eval.size, R0.size)
    np.testing.assert_array_equal(sol.t, t_eval)
    assert np.all(np.isnan(sol.diverged_at)) and sol.t_stop == 2.0
    steps, nfev = [], []
    for k in range(R0.size):
        alone = solve_ode(system.with_params({"r.value": R0[k], "n.omega": OMEGA[k]}), span, system.x0,
                          method=method, rtol=rtol, t_eval=t_eval)
        assert alone.status == "success"
        assert_equal_runs(sol.x[:, :, k], alone.x)
        steps.append(alone.n_steps)
        nfev.append(alone.nfev)
    assert sol.n_steps == max(steps) and sol.nfev == max(nfev)
    assert len(set(steps)) > 1            # the variants did take steps of their own


def test_solve_ode_hands_an_rk_batch_to_the_separate_runs(s4):
    """``solve_ode`` (what ``simulate`` runs on the reference path) gives a batch with RK45, RK23, DOP853
    or the name "dopri5" the separate runs; BDF still steps the batch as one ODE."""
    batch = s4.with_params({"r.value": R0[:3]})
    t_eval = np.linspace(0.0, 0.5, 11)
    mine = solve_batch(batch, (0.0, 0.5), batch.x0, t_eval=t_eval)
    for method in ("RK45", "dopri5"):
        np.testing.assert_array_equal(solve_ode(batch, (0.0, 0.5), batch.x0, method=method, t_eval=t_eval).x,
                                      mine.x)
    shared = solve_ode(batch, (0.0, 0.5), batch.x0, method="BDF", t_eval=t_eval)
    assert shared.diverged_at is None and shared.x.shape == mine.x.shape


def test_simulate_python_routes_a_batch_to_the_separate_runs(growth):
    k = np.array([-1.0, 0.5, 2.0])
    t_eval = np.linspace(0.0, 20.0, 81)
    tight = {"rtol": 1e-10, "atol": 1e-12, "divergence_bound": 1e3, "t_eval": t_eval, "backend": "python"}
    res = simulate(growth, (0.0, 20.0), params={"g.k": k}, **tight)
    assert res.backend == "python" and res.status == "diverged"
    for col in range(3):
        alone = simulate(growth, (0.0, 20.0), params={"g.k": k[col]}, **tight)
        assert_equal_runs(res.x[:, :, col], alone.x)
        if col:
            assert res.diverged_at[col] == alone.t_stop


def test_variant_is_the_system_of_that_variant_alone(s4):
    batch = s4.with_params({"r.value": R0, "n.omega": OMEGA})
    one = variant(batch, 3)
    assert one.param_batch == 0 and batch.param_batch == R0.size
    assert one.params["r.value"] == R0[3] and one.params["n.omega"] == OMEGA[3]
    gamma = "feedback_loop.parameter_estimates.gamma"
    assert one.params[gamma] is batch.params[gamma]                   # not batched: shared
    x, t = s4.x0 + 0.1, 0.3
    alone = s4.with_params({"r.value": R0[3], "n.omega": OMEGA[3]})
    np.testing.assert_array_equal(one.backend().rhs(t, x), alone.backend().rhs(t, x))
    in_batch = batch.backend(batched=True).rhs(t, np.repeat(x[:, None], R0.size, axis=1))[:, 3]
    np.testing.assert_allclose(one.backend().rhs(t, x), in_batch, rtol=1e-14, atol=0)    # the batch: to rounding
    assert variant(s4, 0) is s4
    states = s4.with_batch(4)                      # a batch of initial states: the same values in every variant
    assert variant(states, 2).param_batch == 0 and variant(states, 2).params == s4.params


def test_linear_growth_stops_each_column_at_its_analytic_crossing(growth):
    k = np.array([-1.0, 0.5, 2.0])
    batch = growth.with_params({"g.k": k})
    span, t_eval, bound = (0.0, 20.0), np.linspace(0.0, 20.0, 81), 1e3
    options = {"rtol": 1e-10, "atol": 1e-12, "t_eval": t_eval, "bound": bound}
    sol = solve_batch(batch, span, batch.x0, **options)
    crossing = np.log(bound) / k[1:]
    assert sol.status == "diverged"
    assert np.isnan(sol.diverged_at[0])
    np.testing.assert_allclose(sol.diverged_at[1:], crossing, rtol=1e-9)
    assert sol.t_stop == 20.0                  # one column reached t1
    assert "(variant 2)" in sol.message and "2 diverged" in sol.message and "1 reached t = 20" in sol.message
    for col in (1, 2):
        assert np.all(np.isnan(sol.x[0, t_eval > sol.diverged_at[col], col]))
        assert np.all(np.isfinite(sol.x[0, t_eval <= sol.diverged_at[col], col]))
    np.testing.assert_allclose(sol.x[0, :, 0], np.exp(-t_eval), rtol=1e-8, atol=1e-11)     # atol 1e-12 runs
    for col in range(3):
        alone = solve_ode(growth.with_params({"g.k": k[col]}), span, growth.x0, **options)
        assert_equal_runs(sol.x[:, :, col], alone.x)
        if col:
            assert alone.status == "diverged"
            assert alone.t_stop == sol.diverged_at[col]


def test_bursting_variants_stop_alone_and_the_others_run_on(s4):
    r0, omega = np.linspace(1.5, 3.0, 8), np.linspace(12.0, 20.0, 8)
    batch = s4.with_params({"r.value": r0, "n.omega": omega})
    span, t_eval = (0.0, 3.0), np.linspace(0.0, 3.0, 61)
    sol = solve_batch(batch, span, batch.x0, t_eval=t_eval)
    assert sol.status == "diverged" and sol.t_stop == 3.0
    bursts = 0
    for k in range(r0.size):
        alone = solve_ode(s4.with_params({"r.value": r0[k], "n.omega": omega[k]}), span, s4.x0, t_eval=t_eval)
        assert_equal_runs(sol.x[:, :, k], alone.x)
        if alone.status == "diverged":
            bursts += 1
            assert sol.diverged_at[k] == alone.t_stop
        else:
            assert np.isnan(sol.diverged_at[k])
    assert 0 < bursts < r0.size
    assert f"{bursts} diverged" in sol.message


def test_first_and_max_step_and_the_default_grid(s4):
    batch = s4.with_params({"r.value": R0[:4], "n.omega": OMEGA[:4]})
    span = (0.0, 1.0)
    options = {"first_step": 1e-3, "max_step": 0.01}
    sol = solve_batch(batch, span, batch.x0, **options)
    grid = np.linspace(0.0, 1.0, DEFAULT_SAMPLES)
    np.testing.assert_array_equal(sol.t, grid)
    assert sol.x.shape == (s4.n_states, DEFAULT_SAMPLES, 4)
    for k in range(4):
        alone = solve_ode(s4.with_params({"r.value": R0[k], "n.omega": OMEGA[k]}), span, s4.x0, t_eval=grid,
                          **options)
        assert_equal_runs(sol.x[:, :, k], alone.x)
        assert alone.n_steps >= 100                 # max_step did bound the steps
    assert sol.n_steps == alone.n_steps


def test_a_batch_of_one_and_a_system_without_a_batch(s4):
    one = s4.with_params({"r.value": np.array([2.2])})
    assert one.param_batch == 1
    t_eval = np.linspace(0.0, 1.0, 21)
    sol = solve_batch(one, (0.0, 1.0), one.x0, t_eval=t_eval)
    alone = solve_ode(s4.with_params({"r.value": 2.2}), (0.0, 1.0), s4.x0, t_eval=t_eval)
    assert sol.x.shape == (s4.n_states, 21, 1) and sol.diverged_at.shape == (1,)
    assert_equal_runs(sol.x[:, :, 0], alone.x)
    assert sol.n_steps == alone.n_steps
    plain = solve_batch(s4, (0.0, 1.0), s4.x0, t_eval=t_eval)
    reference = solve_ode(s4, (0.0, 1.0), s4.x0, t_eval=t_eval)
    assert plain.x.shape == (s4.n_states, 21) and plain.diverged_at is None
    assert_equal_runs(plain.x, reference.x)


def test_initial_states_per_variant(growth):
    batch = growth.with_params({"g.k": np.array([-0.5, -2.0])})
    x0 = np.array([[1.0, -3.0]])
    t_eval = np.linspace(0.0, 2.0, 11)
    sol = solve_batch(batch, (0.0, 2.0), x0, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.x[0], x0 * np.exp(np.outer(t_eval, [-0.5, -2.0])), rtol=1e-8)
    states = growth.with_params({"g.k": -0.5}).with_batch(2)         # initial states alone make the batch
    again = solve_batch(states, (0.0, 2.0), x0, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(again.x[:, :, 0], sol.x[:, :, 0])
    np.testing.assert_allclose(again.x[0, :, 1], -3.0 * np.exp(-0.5 * t_eval), rtol=1e-8)


def test_the_step_limit_stops_only_the_columns_that_reach_it(growth, monkeypatch):
    monkeypatch.setattr(ode, "MAX_STEPS", 20)          # for the batch and the separate runs alike
    k = np.array([0.2, 1.0, 3.0])
    batch = growth.with_params({"g.k": k})
    span, t_eval = (0.0, 3.0), np.linspace(0.0, 3.0, 31)
    options = {"t_eval": t_eval, "bound": 1e9}
    sol = solve_batch(batch, span, batch.x0, max_steps=ode.MAX_STEPS, **options)     # as solve_ode passes it
    limited = []
    for col in range(3):
        alone = solve_ode(growth.with_params({"g.k": k[col]}), span, growth.x0, **options)
        assert_equal_runs(sol.x[:, :, col], alone.x)
        if alone.status == "failed":
            limited.append(col)
            assert "step limit" in alone.message
            assert sol.diverged_at[col] == alone.t_stop and alone.t_stop < 3.0
        else:
            assert np.isnan(sol.diverged_at[col])
    assert 0 < len(limited) < 3
    assert sol.status == "failed"
    assert sol.message.startswith(f"variant {limited[0]} failed") and "step limit" in sol.message
    assert f"{len(limited)} failed" in sol.message and "MAX_STEPS = 20" in sol.message


@pytest.mark.parametrize("method", ["RK45", "RK23"])
def test_a_column_that_becomes_infinite_stops_alone(slope, method):
    # x' = c: a slope near the largest float overflows x after some steps, with an error estimate
    # of zero (so the step is accepted: the column stops at the step before, as a run alone does).
    c = np.array([1.0, 1e307, 3e306])
    batch = slope.with_params({"c.value": c})
    t_eval = np.linspace(0.0, 100.0, 13)
    sol = solve_batch(batch, (0.0, 100.0), batch.x0, method=method, t_eval=t_eval, bound=np.inf)
    assert sol.status == "failed" and np.isnan(sol.diverged_at[0])
    for col in range(3):
        alone = solve_ode(slope.with_params({"c.value": c[col]}), (0.0, 100.0), slope.x0, method=method,
                          t_eval=t_eval, bound=np.inf)
        assert_equal_runs(sol.x[:, :, col], alone.x)
        assert alone.status == ("success" if col == 0 else "failed")
        if col:
            assert sol.diverged_at[col] == alone.t_stop < 100.0
    first = int(np.nanargmin(sol.diverged_at))
    assert sol.message.startswith(f"variant {first} failed at t = {sol.diverged_at[first]:.6g}: non-finite value")
    assert "2 failed" in sol.message and "1 reached t = 100" in sol.message


def test_a_column_whose_step_collapses_stops_alone(square):
    # x' = x^2 from x0 blows up at t = 1 / x0: without a bound the step size collapses there.
    starts = np.array([[0.5, 1.0, 2.0, -1.0]])
    batch = square.with_batch(4)
    t_eval = np.linspace(0.0, 3.0, 13)
    sol = solve_batch(batch, (0.0, 3.0), starts, t_eval=t_eval, bound=np.inf)
    np.testing.assert_allclose(sol.diverged_at[:3], 1 / starts[0, :3], rtol=1e-5)
    assert np.isnan(sol.diverged_at[3])
    for col in range(4):
        alone = solve_ode(square, (0.0, 3.0), starts[:, col], t_eval=t_eval, bound=np.inf)
        assert_equal_runs(sol.x[:, :, col], alone.x)
        assert alone.status == ("success" if col == 3 else "failed")
    assert sol.status == "failed"
    assert sol.message.startswith(f"variant 2 failed at t = {sol.diverged_at[2]:.6g}: the step size of RK45 "
                                  f"collapsed ({RK45.TOO_SMALL_STEP.rstrip('.')})")


def test_a_solver_that_stops_for_its_own_reason_fails_that_column_alone(growth, monkeypatch):
    class Refusing(RK45):
        """RK45 that gives up (as a solver may, with an error of its own) once y passes 10."""

        def _step_impl(self):
            if self.y[0] > 10.0:
                raise np.linalg.LinAlgError("no way on")
            return super()._step_impl()

    monkeypatch.setitem(ode_stepping._SOLVERS, "RK45", Refusing)
    batch = growth.with_params({"g.k": np.array([-1.0, 1.0])})
    sol = solve_batch(batch, (0.0, 5.0), batch.x0)
    assert sol.status == "failed" and np.isnan(sol.diverged_at[0])
    assert np.log(10.0) < sol.diverged_at[1] < 5.0
    assert sol.message.startswith(f"variant 1 failed at t = {sol.diverged_at[1]:.6g}: RK45 stopped: "
                                  "LinAlgError: no way on")
    assert np.all(np.isfinite(sol.x[:, :, 0]))


def test_progress_goes_once_from_t0_to_t1_over_the_batch(growth):
    seen = []

    class Progress:
        def update(self, t):
            seen.append(t)

    batch = growth.with_params({"g.k": np.array([-1.0, 3.0])})
    sol = solve_batch(batch, (0.0, 5.0), batch.x0, bound=1e3, progress=Progress())
    assert sol.status == "diverged" and np.isfinite(sol.diverged_at[1]) and np.isnan(sol.diverged_at[0])
    seen = np.array(seen)
    i = int(np.argmax(seen > 2.5))                     # column 0 of 2 tells [0, 2.5], column 1 [2.5, 5]
    assert i > 10 and seen[:i].min() == 0.0 and seen[:i].max() == 2.5        # column 0 ran to t1
    assert np.all(seen[i:] >= 2.5) and seen[i:].max() < 5.0                  # column 1 stopped before it


@pytest.mark.parametrize(("option", "value", "name"), [("method", "LSODA", "method"),
                                                       ("atol", np.array([1e-9]), "atol")])
def test_bad_options_name_themselves(growth, option, value, name):
    batch = growth.with_params({"g.k": np.array([-1.0, 1.0])})
    with pytest.raises(ParameterError) as info:
        solve_batch(batch, (0.0, 1.0), batch.x0, **{option: value})
    assert info.value.name == name
    assert ("'LSODA'" if option == "method" else "shape (1,)") in str(info.value)


def test_a_diverging_column_reports_its_crossing(growth):
    batch = growth.with_params({"g.k": np.array([1.0, 2.0])})
    sol = solve_batch(batch, (0.0, 10.0), batch.x0, bound=1e2, rtol=1e-10, atol=1e-12)
    assert sol.status == "diverged" and sol.t_stop == pytest.approx(np.log(1e2))     # no column reached t1
    np.testing.assert_allclose(sol.diverged_at, np.log(1e2) / np.array([1.0, 2.0]), rtol=1e-9)
    assert sol.message.startswith(f"diverged at t = {np.log(1e2) / 2:.6g}: |x.x[0] (variant 1)|")


def test_simulate_gives_every_variant_its_own_steps_and_lockstep_is_deprecated(growth):
    """simulate: per-column steps (each variant stops alone); ``lockstep=True`` is deprecated and maps
    to the same per-column steps, with a DeprecationWarning saying so."""
    k = np.array([-1.0, 0.5, 2.0])
    t_eval = np.linspace(0.0, 20.0, 81)
    tight = {"rtol": 1e-10, "atol": 1e-12, "divergence_bound": 1e3}
    own = simulate(growth, (0.0, 20.0), params={"g.k": k}, t_eval=t_eval, **tight)
    np.testing.assert_allclose(own.diverged_at[1:], np.log(1e3) / k[1:], rtol=1e-8)
    assert np.isnan(own.diverged_at[0]) and own.t.size == t_eval.size
    with pytest.warns(DeprecationWarning, match="lockstep=True is deprecated.*own steps") as caught:
        mapped = simulate(growth, (0.0, 20.0), params={"g.k": k}, t_eval=t_eval, lockstep=True, **tight)
    assert caught[0].filename == __file__                       # the warning points at the caller's line
    np.testing.assert_array_equal(mapped.x, own.x)
    np.testing.assert_array_equal(mapped.diverged_at, own.diverged_at)
    with pytest.raises(ParameterError, match="lockstep"):
        simulate(growth, (0.0, 1.0), params={"g.k": k}, lockstep="yes")
