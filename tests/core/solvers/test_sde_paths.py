"""Every SDE path (and parameter variant) on its own adaptive steps.

Each column of an adaptive SRA1 ensemble must be the run it would be alone:
the same values and the same steps as a one-path run of that path
(``first_path=k``), however many paths run beside it; a chunk of paths is
the slice of the ensemble bit for bit; a diverging or failing column stops
alone; and adaptive SRA1 still converges strongly as the tolerance shrinks.
"""

import functools

import numpy as np
import pytest

from blockflow import Block, Diagram, compile
from blockflow.solvers import sde
from blockflow.solvers.sde_columns import ColumnRecorder
from blocks import Constant, Sensor
from examples import mrac

SPAN = (0.0, 1.5)


@functools.lru_cache
def s1():
    """Rohrs' S1: the MRAC loop of the nominal plant with sensor noise σ = 0.2, r = sin 3t."""
    return compile(mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=0.2))


def ou(a=2.0, sigma=1.0):
    """d x = -a x dt + σ dW."""
    d = Diagram()
    d.add("c", Constant(0.0))
    d.add("s", Sensor(1 / a, noise=sigma))
    d.connect("c.y", "s.u")
    return compile(d)


def run(system, n_paths, first_path=0, *, span=SPAN, seed=5, dt=None, method="SRA1", tol=1e-3, x0=None,
        t_eval=None, bound=1e6):
    x0 = system.initial_state() if x0 is None else x0
    return sde.solve_sde(system, span, x0, method=method, dt=dt, rtol=tol, atol=tol, t_eval=t_eval,
                         n_paths=n_paths, seed=seed, bound=bound, first_path=first_path)


@functools.lru_cache
def s1_ensemble(n_paths):
    return run(s1(), n_paths)


# -- each path is its own run -------------------------------------------------------------------
def test_each_path_of_an_adaptive_ensemble_equals_a_run_of_that_path_alone():
    ensemble = s1_ensemble(64)
    assert ensemble.status == "success" and ensemble.x.shape[2] == 64
    for k in (0, 17, 63):
        alone = run(s1(), 1, first_path=k)
        assert alone.status == "success"
        np.testing.assert_array_equal(alone.t, ensemble.t)
        np.testing.assert_allclose(alone.x[..., 0], ensemble.x[..., k], rtol=1e-10, atol=0)
        # The same steps, accepted and rejected, as the path alone.
        assert alone.steps_per_column[0] == ensemble.steps_per_column[k] == alone.n_steps
        assert alone.rejected_per_column[0] == ensemble.rejected_per_column[k] == alone.n_rejected
    # Different paths, different steps: no shared step size.
    assert len(np.unique(ensemble.steps_per_column)) > 10


def test_steps_per_path_do_not_grow_with_the_number_of_paths():
    ensemble, eight = s1_ensemble(64), run(s1(), 8)
    np.testing.assert_array_equal(ensemble.steps_per_column[:8], eight.steps_per_column)
    np.testing.assert_array_equal(ensemble.rejected_per_column[:8], eight.rejected_per_column)
    # One pass of the loop per step tried by the busiest column; n_steps is the most accepted by any column.
    attempts = ensemble.steps_per_column + ensemble.rejected_per_column
    assert ensemble.iterations == attempts.max()
    assert ensemble.n_steps == ensemble.steps_per_column.max() < attempts.max()
    # The busiest path takes about as many steps as a typical one (a step shared by the paths took
    # 34k steps against 13.7k for one path over [0, 30]).
    assert ensemble.n_steps < 1.2 * np.median(ensemble.steps_per_column)


def test_a_chunk_of_paths_is_the_slice_of_the_ensemble_bit_for_bit():
    full = s1_ensemble(64)
    chunk = run(s1(), 5, first_path=20)
    np.testing.assert_array_equal(chunk.x, full.x[..., 20:25])
    np.testing.assert_array_equal(chunk.steps_per_column, full.steps_per_column[20:25])
    # Fixed steps (Euler–Maruyama): the same.
    em_full = run(s1(), 12, dt=2**-9, method="EM")
    em_chunk = run(s1(), 4, first_path=6, dt=2**-9, method="EM")
    assert em_full.n_steps == em_chunk.n_steps == 2**10
    np.testing.assert_array_equal(em_chunk.x, em_full.x[..., 6:10])


def test_parameter_variants_run_on_their_own_steps_on_the_same_paths():
    # Column v * n_paths + k is path k of variant v; each variant's steps are its own.
    system = s1().with_params({"feedback_loop.parameter_estimates.gamma": [1.0, 4.0]})
    both = run(system, 3, first_path=2, span=(0.0, 1.0))
    assert both.x.shape[2] == 6
    for v, gamma in enumerate([1.0, 4.0]):
        alone = run(s1().with_params({"feedback_loop.parameter_estimates.gamma": gamma}), 3, first_path=2,
                    span=(0.0, 1.0))
        np.testing.assert_array_equal(both.x[..., 3 * v:3 * v + 3], alone.x)
        np.testing.assert_array_equal(both.steps_per_column[3 * v:3 * v + 3], alone.steps_per_column)
    assert not np.array_equal(both.steps_per_column[:3], both.steps_per_column[3:])


# -- columns that stop --------------------------------------------------------------------------
class Escape(Block):
    """d x = (x² - 1) dt + σ dW: stable at -1; a path pushed past +1 escapes in finite time."""

    def __init__(self, sigma=1.2, initial=0.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=initial)
        self.add_param("sigma", sigma)
        self.add_noise("x")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return x * x - 1.0

    def diffusion(self, t, x, u, p):
        return p["sigma"] * np.ones_like(x)


def escape():
    d = Diagram()
    d.add("e", Escape())
    return compile(d)


def test_a_diverging_path_stops_alone_and_the_others_equal_separate_runs():
    system, n = escape(), 16
    kw = {"span": (0.0, 3.0), "seed": 2, "bound": 50.0, "t_eval": np.linspace(0, 3, 61)}
    ensemble = run(system, n, **kw)
    gone = np.isfinite(ensemble.diverged_at)
    assert ensemble.status == "diverged" and 0 < gone.sum() < n
    assert np.all(np.isnan(ensemble.x[0, -1, gone])) and np.all(np.isfinite(ensemble.x[0, -1, ~gone]))
    for k in [*np.flatnonzero(gone)[:2], *np.flatnonzero(~gone)[:2]]:
        alone = run(system, 1, first_path=int(k), **kw)
        # Alone, a run that diverged records up to its divergence; in the ensemble, NaN from there on.
        n_t = alone.t.size
        np.testing.assert_allclose(alone.x[..., 0], ensemble.x[:, :n_t, k], rtol=1e-10, atol=0)
        assert np.all(np.isnan(ensemble.x[:, n_t:, k]))
        assert alone.steps_per_column[0] == ensemble.steps_per_column[k]
        if gone[k]:
            assert alone.status == "diverged" and alone.diverged_at[0] == ensemble.diverged_at[k]
            assert alone.t_stop == alone.diverged_at[0]
        else:
            assert alone.status == "success" and np.isnan(alone.diverged_at[0])


class Wobble(Block):
    """d x = (-x + a sin(10⁹ t)) dt + 0.1 dW: with a large ``a`` no step on the grid resolves it."""

    def __init__(self, a=0.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_param("a", a)
        self.add_noise("x")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -x + p["a"] * np.sin(1e9 * t)

    def diffusion(self, t, x, u, p):
        return 0.1 * np.ones_like(x)


def test_a_column_whose_step_collapses_fails_alone():
    d = Diagram()
    d.add("w", Wobble())
    system = compile(d)
    both = run(system.with_params({"w.a": [0.0, 1e15]}), 2, span=(0.0, 1.0), t_eval=[0.0, 0.5, 1.0])
    assert both.status == "failed" and "collapsed" in both.message and "column 2 of 4" in both.message
    assert "the first of 2 that failed alone" in both.message
    calm = run(system, 2, span=(0.0, 1.0), t_eval=[0.0, 0.5, 1.0])
    np.testing.assert_array_equal(both.x[..., :2], calm.x)                    # a = 0 went on to the end
    assert np.all(np.isnan(both.x[0, 1:, 2:])) and np.all(both.x[0, 0, 2:] == 1.0)
    assert both.t_stop == 1.0 and np.all(np.isnan(both.diverged_at))
    alone = run(system.with_params({"w.a": 1e15}), 1, span=(0.0, 1.0), t_eval=[0.0, 0.5, 1.0])
    assert alone.status == "failed" and alone.t_stop == 0.0 and "collapsed" in alone.message


# -- convergence ---------------------------------------------------------------------------------
def test_adaptive_sra1_converges_strongly_to_the_paths_of_a_fine_fixed_step_run():
    a, sigma, x0, span, n = 2.0, 1.0, 1.0, (0.0, 2.0), 100
    system = ou(a, sigma)
    start = np.array([x0])
    reference = run(system, n, span=span, seed=12, dt=2**-12, x0=start, t_eval=[2.0]).x[0, -1]
    # The reference has the Ornstein–Uhlenbeck law at T: mean x0 e^{-aT}, variance σ²(1 - e^{-2aT})/(2a).
    mean, var = x0 * np.exp(-a * 2.0), sigma**2 * (1 - np.exp(-4 * a)) / (2 * a)
    assert abs(reference.mean() - mean) < 4 * np.sqrt(var / n)
    assert abs(reference.var(ddof=1) / var - 1) < 4 * np.sqrt(2 / (n - 1))
    errors, steps = [], []
    for tol in (1e-2, 1e-3, 1e-4):
        res = run(system, n, span=span, seed=12, tol=tol, x0=start, t_eval=[2.0])
        assert res.status == "success"
        errors.append(np.sqrt(np.mean((res.x[0, -1] - reference) ** 2)))
        steps.append(np.median(res.steps_per_column))
    assert steps == sorted(steps) and errors == sorted(errors, reverse=True)
    assert errors[-1] < errors[0] / 10 and errors[-1] < 1e-3


def test_lockstep_is_ignored_every_column_keeps_its_own_steps():
    # lockstep=True once shared the steps (the worst column set them); it is a deprecated no-op now
    # (simulate warns), and solve_sde gives every column its own steps with or without it.
    system, start, n = ou(), np.array([1.0]), 16
    kw = {"span": (0.0, 2.0), "seed": 4, "x0": start, "t_eval": [2.0]}
    own = run(system, n, **kw)
    mapped = sde.solve_sde(system, (0.0, 2.0), start, method="SRA1", dt=None, rtol=1e-3, atol=1e-3,
                           t_eval=[2.0], n_paths=n, seed=4, bound=1e6, lockstep=True)
    assert mapped.status == own.status == "success"
    np.testing.assert_array_equal(mapped.x, own.x)
    np.testing.assert_array_equal(mapped.steps_per_column, own.steps_per_column)
    assert len(set(own.steps_per_column.tolist())) > 1                # the columns' steps differ


# -- recording per column -------------------------------------------------------------------------
def test_the_column_recorder_interpolates_each_column_on_its_own_step():
    t_eval = np.array([0.0, 0.1, 0.25, 0.3, 0.7, 1.0])
    x0 = np.array([[1.0, 2.0, 3.0]])
    columns = ColumnRecorder(t_eval, 0.0, x0)
    # One step for every column: the line between its ends at 0.1 and 0.25, the end at 0.3.
    x1 = np.array([[2.0, 0.0, 5.0]])
    columns.step(np.zeros(3), x0, np.full(3, 0.3), x1, np.ones(3, dtype=bool))
    np.testing.assert_array_equal(columns.out[:, 0], x0)
    np.testing.assert_allclose(columns.out[:, 1], x0 + (x1 - x0) / 3, rtol=1e-15)
    np.testing.assert_allclose(columns.out[:, 2], x0 + (x1 - x0) * 0.25 / 0.3, rtol=1e-15)
    np.testing.assert_array_equal(columns.out[:, 3], x1)
    # Steps of their own: column 0 to 1.0, column 1 to 0.5, column 2 does not move.
    x2 = np.array([[4.0, 1.0, 9.0]])
    columns.step(np.full(3, 0.3), x1, np.array([1.0, 0.5, 0.9]), x2, np.array([True, True, False]))
    t, x = columns.recorded()
    np.testing.assert_array_equal(t, t_eval)
    np.testing.assert_allclose(x[0, 4:, 0], [2.0 + 2.0 * 0.4 / 0.7, 4.0])
    np.testing.assert_allclose(x[0, 4:, 1], [np.nan, np.nan])
    assert np.all(np.isnan(x[0, 4:, 2]))
    np.testing.assert_array_equal(columns.j, [6, 4, 4])


@pytest.mark.parametrize("first_path", [-1, 2**32])
def test_a_first_path_outside_the_generator_is_refused(first_path):
    with pytest.raises(Exception, match="first_path got"):
        run(ou(), 1, first_path=first_path)
