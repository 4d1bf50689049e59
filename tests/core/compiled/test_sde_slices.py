"""A fixed-step compiled SDE run in slices of time (blockflow.compiled.sde_run._in_slices): the same paths
bit for bit whatever the slices, the progress bar told between two, and a Ctrl-C raised between two.

A slice of 7 steps is the hardest case: a column stops inside a subtree of the Brownian sweep and goes on
there (sweeping the subtree again), inside a record interval, a single path and every column of a batch.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from blockflow import Block, Diagram, simulate
from blocks import Noise

pytest.importorskip("numba")

from test_slices import Counting  # noqa: E402  (a progress bar that notes every update)

from blockflow.compiled import sde_run, slices  # noqa: E402
from blockflow.results import progress as progress_module  # noqa: E402


def noisy_lag():
    """An Ornstein–Uhlenbeck process (additive noise): EM, Milstein (its EM formulas) and SRA1 run it."""
    d = Diagram()
    d.add("n", Noise(std=0.7, tau=0.3, initial=1.0))
    return d


class Unstable(Block):
    """d x = mu x dt + sigma x dW with mu > 0: every path leaves any bound."""

    def __init__(self, mu, sigma, additive=False):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_param("mu", mu)
        self.add_param("sigma", sigma)
        self.add_noise("x", additive=additive)
        self.additive = additive

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["mu"] * x

    def diffusion(self, t, x, u, p):
        return p["sigma"] * (np.ones_like(x) if self.additive else x)


def assert_identical(a, b) -> None:
    assert (a.status, a.message, a.nfev, a.n_steps, a.t_stop, a.dt) == (b.status, b.message, b.nfev, b.n_steps,
                                                                        b.t_stop, b.dt)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.diverged_at, b.diverged_at)


@pytest.fixture
def small_slices(monkeypatch):
    """``small_slices(steps)``: every call advances each column by ``steps`` steps (any count, not whole
    subtrees), whatever the machine's speed; counts the calls."""
    calls = []
    aligned = sde_run._aligned

    def set_steps(steps: int) -> list:
        def fixed(work, width, total):
            calls.append(work)
            return min(total, steps) if steps else aligned(work, width, total)
        monkeypatch.setattr(sde_run, "_aligned", fixed)
        return calls
    return set_steps


@pytest.mark.parametrize("n_paths", [1, 5])
@pytest.mark.parametrize("method", ["EM", "SRA1", "Milstein"])
def test_a_fixed_step_sde_run_in_slices_is_the_run_in_one_call(small_slices, n_paths, method):
    options = dict(n_paths=n_paths, seed=3, method=method, dt=2**-9, backend="numba")
    whole = simulate(noisy_lag(), (0.0, 4.0), **options)              # 2048 steps, slices of 2 sweeps
    calls = small_slices(7)
    sliced = simulate(noisy_lag(), (0.0, 4.0), **options)
    assert sliced.backend == "numba" and whole.status == "success"
    assert len(calls) >= 2048 // 7                                      # a call every 7 steps
    assert_identical(sliced, whole)


def unstable(additive=False):
    d = Diagram()
    d.add("u", Unstable(6.0, 1.0, additive))                             # every path diverges
    return d


def test_a_stopping_column_in_slices_stops_as_in_one_call(small_slices):
    d = unstable()
    options = dict(n_paths=4, seed=1, method="EM", dt=2**-10, backend="numba")
    whole = simulate(d, (0.0, 5.0), **options)
    small_slices(5)
    sliced = simulate(d, (0.0, 5.0), **options)
    assert whole.status == "diverged" and np.all(np.isfinite(whole.diverged_at))
    assert_identical(sliced, whole)


@pytest.mark.parametrize("make", [noisy_lag, lambda: unstable(additive=True)], ids=["lag", "diverging"])
def test_an_adaptive_single_path_in_slices_of_one_try_is_the_run_in_one_call(monkeypatch, make):
    options = dict(n_paths=1, seed=4, method="SRA1", rtol=1e-4, atol=1e-4, backend="numba",
                   t_eval=np.linspace(0.0, 5.0, 301))
    monkeypatch.setattr(slices, "FIRST_BUDGET", 2**62)
    whole = simulate(make(), (0.0, 5.0), **options)
    monkeypatch.setattr(slices, "FIRST_BUDGET", 1)
    monkeypatch.setattr(slices, "SLICE_SECONDS", 0.0)                    # then one try a call, every call
    bar = Counting()
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    sliced = simulate(make(), (0.0, 5.0), progress=True, **options)
    assert whole.n_steps > 50 and len(bar.times) >= whole.n_steps
    assert np.all(np.diff(bar.times[:-2]) >= 0)
    assert_identical(sliced, whole)
    assert sliced.n_rejected == whole.n_rejected


@pytest.mark.parametrize("n_paths", [1, 6])
def test_a_long_fixed_step_run_tells_the_progress_bar_between_slices(monkeypatch, small_slices, n_paths):
    bar = Counting()
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    small_slices(1000)
    res = simulate(noisy_lag(), (0.0, 8.0), n_paths=n_paths, seed=2, method="EM", dt=2**-12, backend="numba",
                   progress=True)                                       # 32768 steps a path
    assert res.status == "success" and res.backend == "numba"
    during = bar.times[:-2]                     # the last two: the run's end, told by the runner and simulate
    assert len(during) >= 30
    assert np.all(np.diff(during) > 0) and 0.0 < during[0] and during[-1] < 8.0
    assert bar.times[-1] == res.t_stop == 8.0


def test_whole_columns_go_several_to_a_call_and_long_ones_in_slices(monkeypatch):
    import numba

    monkeypatch.setattr(slices, "SLICE_SECONDS", 1e9)                    # every call as long as it may grow
    threads = numba.get_num_threads()
    calls = []
    sde_run._in_slices(10 * threads, 10000, 8, lambda a, b, budget: calls.append((a, b, budget)), None, (0.0, 1.0),
                       None)
    assert calls[0] == (0, threads, slices.FIRST_BUDGET)                 # a thread's worth, a slice of steps
    assert calls[1] == (0, threads, 10000)                               # grown 16-fold: to the end
    assert any(b - a > threads and budget == 10000 for a, b, budget in calls[2:])   # then whole columns
    covered = np.zeros(10 * threads, dtype=int)
    for a, b, budget in calls:
        covered[a:b] += budget
    assert np.all(covered >= 10000) and np.all(covered[threads:] == 10000)


def test_ctrl_c_stops_a_long_fixed_step_run_between_slices(monkeypatch, small_slices):
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("a SIGINT handler is set only in the main thread")
    bar = Counting()
    told = bar.update

    def update(t):
        told(t)
        if len(bar.times) == 3:         # a SIGINT from a thread: it lands a few slices later, inside a call
            threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT)).start()
    bar.update = update
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    small_slices(1024)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):                           # 2^20 steps, 1024 a call
            simulate(noisy_lag(), (0.0, 64.0), n_paths=1, seed=2, method="EM", dt=2**-14, backend="numba",
                     progress=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(bar.times) >= 3 and bar.times[-1] < 32.0                 # stopped long before the run's end
