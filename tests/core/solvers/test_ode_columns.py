"""Every variant of a parameter batch on its own adaptive steps
(:mod:`blockflow.solvers.ode_columns`), against separate scalar runs of each
variant (scipy's OdeSolver, driven by ``solve_ode`` as ``simulate`` runs it)
and against analytic answers.

"Equal" is |a - b| <= 1e-10 (|b| + 1e-8) at the recorded times, and the same
number of accepted steps. The settings are ones where two scalar runs that
differ only in rounding (the generated against the plain backend) agree far
below that (1e-12 to 1e-11): DOP853 on Rohrs' loop with its 5 ms sensor sits
at its stability limit there, where the step-size control amplifies rounding
to 1e-4 between two scalar runs, so DOP853 is checked with a 50 ms sensor.
"""

import numpy as np
import pytest

from blockflow import Diagram, ParameterError, compile
from blockflow.solvers import ode
from blockflow.solvers.ode import solve_ode
from blockflow.solvers.ode_columns import (
    COLLAPSED,
    DEFAULT_SAMPLES,
    LIMIT,
    NONFINITE,
    SUCCESS,
    integrate_columns,
    solve_columns,
)
from blocks import Constant, Gain, Integrator, Sine
from examples.mrac import TRUTH_PLANT, mrac_diagram

R0 = np.linspace(1.5, 2.5, 8)          # reference amplitudes
OMEGA = np.linspace(14.0, 18.0, 8)     # noise frequencies


def assert_equal_runs(batched, separate):
    """``batched`` ``(n, n_t)`` equals ``separate`` ``(n, m)`` up to its m samples, NaN after."""
    m = separate.shape[1]
    np.testing.assert_array_less(np.abs(batched[:, :m] - separate), 1e-10 * (np.abs(separate) + 1e-8))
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


def batched_rhs(system):
    return system.backend(batched=True).rhs


@pytest.mark.parametrize(("method", "sensor_tau", "rtol"), [("RK45", None, 1e-6), ("RK23", None, 1e-6),
                                                            ("DOP853", 0.05, 1e-9)])
def test_each_variant_equals_its_separate_run(s4, method, sensor_tau, rtol):
    system = s4 if sensor_tau is None else s4.with_params({"feedback_loop.sensor.tau": sensor_tau})
    batch = system.with_params({"r.value": R0, "n.omega": OMEGA})
    span, t_eval = (0.0, 2.0), np.linspace(0.0, 2.0, 41)
    sol = solve_columns(batch, span, batch.x0, method=method, rtol=rtol, t_eval=t_eval)
    run = integrate_columns(batched_rhs(batch), span, np.repeat(batch.x0[:, None], R0.size, axis=1),
                            method=method, rtol=rtol, t_eval=t_eval, bound=1e6)
    assert sol.status == "success" and sol.message == "integration finished"
    assert sol.x.shape == (system.n_states, t_eval.size, R0.size)
    np.testing.assert_array_equal(sol.t, t_eval)
    assert np.all(np.isnan(sol.diverged_at)) and sol.t_stop == 2.0
    steps = []
    for k in range(R0.size):
        alone = solve_ode(system.with_params({"r.value": R0[k], "n.omega": OMEGA[k]}), span, system.x0,
                          method=method, rtol=rtol, t_eval=t_eval)
        assert alone.status == "success"
        assert_equal_runs(sol.x[:, :, k], alone.x)
        steps.append(alone.n_steps)
    np.testing.assert_array_equal(run.n_steps, steps)
    assert sol.n_steps == max(steps)
    assert len(set(steps)) > 1            # the variants did take steps of their own
    assert np.all(run.ended == SUCCESS)
    np.testing.assert_array_equal(run.x, sol.x)


def test_linear_growth_stops_each_column_at_its_analytic_crossing(growth):
    k = np.array([-1.0, 0.5, 2.0])
    batch = growth.with_params({"g.k": k})
    span, t_eval, bound = (0.0, 20.0), np.linspace(0.0, 20.0, 81), 1e3
    options = {"rtol": 1e-10, "atol": 1e-12, "t_eval": t_eval, "bound": bound}
    sol = solve_columns(batch, span, batch.x0, **options)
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
            assert abs(alone.t_stop - sol.diverged_at[col]) <= 1e-12 * alone.t_stop


def test_bursting_variants_stop_alone_and_the_others_run_on(s4):
    # Block by block (the plain plan) for the batch and the runs alike: the same arithmetic in a column
    # and in a run. (The fused plan folds other blocks into matrices for one run than for a batch whose
    # sources carry the batch axis, which rounds differently: 1.3e-10 relative over this bursting span.)
    s4 = s4.with_backend("plain")
    r0, omega = np.linspace(1.5, 3.0, 8), np.linspace(12.0, 20.0, 8)
    batch = s4.with_params({"r.value": r0, "n.omega": omega})
    span, t_eval = (0.0, 3.0), np.linspace(0.0, 3.0, 61)
    sol = solve_columns(batch, span, batch.x0, t_eval=t_eval)
    assert sol.status == "diverged" and sol.t_stop == 3.0
    bursts = 0
    for k in range(r0.size):
        alone = solve_ode(s4.with_params({"r.value": r0[k], "n.omega": omega[k]}), span, s4.x0, t_eval=t_eval)
        if alone.status == "diverged":
            bursts += 1
            assert abs(sol.diverged_at[k] - alone.t_stop) <= 1e-9 * alone.t_stop
            assert np.all(np.isnan(sol.x[:, t_eval > sol.diverged_at[k], k]))
        else:
            assert np.isnan(sol.diverged_at[k])
            assert_equal_runs(sol.x[:, :, k], alone.x)
    assert 0 < bursts < r0.size
    assert f"{bursts} diverged" in sol.message


def test_first_and_max_step_and_the_default_grid(s4):
    batch = s4.with_params({"r.value": R0[:4], "n.omega": OMEGA[:4]})
    span = (0.0, 1.0)
    options = {"first_step": 1e-3, "max_step": 0.01}
    sol = solve_columns(batch, span, batch.x0, **options)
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
    sol = solve_columns(one, (0.0, 1.0), one.x0, t_eval=t_eval)
    alone = solve_ode(s4.with_params({"r.value": 2.2}), (0.0, 1.0), s4.x0, t_eval=t_eval)
    assert sol.x.shape == (s4.n_states, 21, 1) and sol.diverged_at.shape == (1,)
    assert_equal_runs(sol.x[:, :, 0], alone.x)
    assert sol.n_steps == alone.n_steps
    plain = solve_columns(s4, (0.0, 1.0), s4.x0, t_eval=t_eval)
    reference = solve_ode(s4, (0.0, 1.0), s4.x0, t_eval=t_eval)
    assert plain.x.shape == (s4.n_states, 21) and plain.diverged_at is None
    assert_equal_runs(plain.x, reference.x)


def test_initial_states_per_variant(growth):
    batch = growth.with_params({"g.k": np.array([-0.5, -2.0])})
    x0 = np.array([[1.0, -3.0]])
    t_eval = np.linspace(0.0, 2.0, 11)
    sol = solve_columns(batch, (0.0, 2.0), x0, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.x[0], x0 * np.exp(np.outer(t_eval, [-0.5, -2.0])), rtol=1e-8)


def test_the_step_limit_stops_only_the_columns_that_reach_it(growth, monkeypatch):
    monkeypatch.setattr(ode, "MAX_STEPS", 20)          # for the separate runs
    k = np.array([0.2, 1.0, 3.0])
    batch = growth.with_params({"g.k": k})
    span, t_eval = (0.0, 3.0), np.linspace(0.0, 3.0, 31)
    options = {"t_eval": t_eval, "bound": 1e9}
    sol = solve_columns(batch, span, batch.x0, max_steps=20, **options)
    run = integrate_columns(batched_rhs(batch), span, np.ones((1, 3)), max_steps=20, **options)
    limited = []
    for col in range(3):
        alone = solve_ode(growth.with_params({"g.k": k[col]}), span, growth.x0, **options)
        assert_equal_runs(sol.x[:, :, col], alone.x)
        if alone.status == "failed":
            limited.append(col)
            assert "step limit" in alone.message and run.ended[col] == LIMIT
            assert abs(sol.diverged_at[col] - alone.t_stop) <= 1e-10 * alone.t_stop and alone.t_stop < 3.0
        else:
            assert run.ended[col] == SUCCESS and np.isnan(sol.diverged_at[col])
        assert run.n_steps[col] == alone.n_steps
    assert 0 < len(limited) < 3
    assert sol.status == "failed"
    assert sol.message.startswith(f"variant {limited[0]} failed") and "step limit" in sol.message
    assert f"{len(limited)} failed" in sol.message and "MAX_STEPS = 20" in sol.message


def _scalar_end(fun, y0, span, method, t_eval):
    """How scipy's solver, stepped as ``simulate`` steps it, ends one column."""
    options = {"rtol": 1e-6, "atol": 1e-9, "max_step": np.inf}
    t, _, end, _, n_steps = ode._step_through(fun, *span, np.array([y0]), method, t_eval, np.inf, options)
    return end, n_steps, t.size


@pytest.mark.parametrize("method", ["RK45", "RK23"])
def test_a_column_whose_step_collapses_or_becomes_infinite_stops_alone(method):
    # y' = c: a slope near the largest float overflows y after some steps, with an error estimate
    # of zero (so the step is accepted: "nonfinite"); y' = y^2 blows up at t = 1/y0 (the step collapses).
    t_eval = np.linspace(0.0, 3.0, 13)
    slopes = np.array([1.0, 1e307, 3e306])
    with np.errstate(all="ignore"):
        run = integrate_columns(lambda t, y: np.broadcast_to(slopes, y.shape).copy(), (0.0, 100.0),
                                np.zeros((1, 3)), method=method, t_eval=t_eval * 33)
        assert list(run.ended) == [SUCCESS, NONFINITE, NONFINITE]
        for col, c in enumerate(slopes):
            end, n_steps, n_samples = _scalar_end(lambda t, y, c=c: np.full_like(y, c), 0.0, (0.0, 100.0), method,
                                                  t_eval * 33)
            assert end.t_stop == run.t_stop[col] and n_steps == run.n_steps[col]
            assert np.sum(np.isfinite(run.x[0, :, col])) == n_samples
        starts = np.array([[0.5, 1.0, 2.0, -1.0]])
        run = integrate_columns(lambda t, y: y * y, (0.0, 3.0), starts, method=method, t_eval=t_eval)
    assert list(run.ended) == [COLLAPSED, COLLAPSED, COLLAPSED, SUCCESS]
    np.testing.assert_allclose(run.t_stop[:3], 1 / starts[0, :3], rtol=1e-5)
    if method == "RK45":       # RK23's 1600 steps into the singularity differ by one at rounding
        for col, y0 in enumerate(starts[0]):
            end, n_steps, n_samples = _scalar_end(lambda t, y: y * y, y0, (0.0, 3.0), method, t_eval)
            assert abs(end.t_stop - run.t_stop[col]) <= 1e-12 and n_steps == run.n_steps[col]
            assert np.sum(np.isfinite(run.x[0, :, col])) == n_samples


def test_progress_sees_the_earliest_running_column(growth):
    seen = []

    class Progress:
        def update(self, t):
            seen.append(t)

    batch = growth.with_params({"g.k": np.array([-1.0, 3.0])})
    sol = solve_columns(batch, (0.0, 5.0), batch.x0, bound=1e3, progress=Progress())
    assert sol.status == "diverged" and np.isfinite(sol.diverged_at[1]) and np.isnan(sol.diverged_at[0])
    assert len(seen) > 10 and np.all(np.diff(seen) >= 0)
    assert 0.0 < seen[0] and seen[-1] < sol.diverged_at[1]       # the last update: the diverging column's step


@pytest.mark.parametrize(("option", "value", "name"), [("method", "LSODA", "method"),
                                                       ("atol", np.array([1e-9]), "atol")])
def test_bad_options_name_themselves(growth, option, value, name):
    batch = growth.with_params({"g.k": np.array([-1.0, 1.0])})
    with pytest.raises(ParameterError) as info:
        solve_columns(batch, (0.0, 1.0), batch.x0, **{option: value})
    assert info.value.name == name


def test_a_diverging_column_reports_its_crossing(growth):
    batch = growth.with_params({"g.k": np.array([1.0, 2.0])})
    sol = solve_columns(batch, (0.0, 10.0), batch.x0, bound=1e2, rtol=1e-10, atol=1e-12)
    assert sol.status == "diverged" and sol.t_stop == pytest.approx(np.log(1e2))     # no column reached t1
    np.testing.assert_allclose(sol.diverged_at, np.log(1e2) / np.array([1.0, 2.0]), rtol=1e-9)
    assert sol.message.startswith(f"diverged at t = {np.log(1e2) / 2:.6g}: |x.x[0] (variant 1)|")


def test_simulate_gives_every_variant_its_own_steps_and_lockstep_is_deprecated(growth):
    """simulate: per-column steps (each variant stops alone); ``lockstep=True`` is deprecated and maps
    to the same per-column steps, with a DeprecationWarning saying so."""
    from blockflow import simulate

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
