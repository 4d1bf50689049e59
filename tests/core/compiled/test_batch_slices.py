"""A compiled batch in slices of time (kernels.ode.ode_batch_start/resume, kernels/hybrid_batch.py, and the adaptive
SDE ensemble's kernels.sde_adaptive.sde_adaptive_batch_open/resume):
every column on its own steps as in one call, the same result bit for bit whatever the slices' budget, the
progress bar told during the run, and a Ctrl-C or a KeyboardInterrupt from the progress bar stopping it.

A budget of one unit of work (a step, an instant) per column and call is the hardest case: every column stops
and goes on again after every step and every instant, inside segments and between them.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from blockflow import Diagram, simulate
from blocks import Gain, Integrator, Saturation, Sine, Sum
from examples.mrac import TRUTH_PLANT, rohrs_diagram

pytest.importorskip("numba")

# test_slices' bar, comparison and diagrams (one copy of each)
from test_sde_slices import assert_identical as assert_sde_identical  # noqa: E402
from test_sde_slices import noisy_lag, unstable  # noqa: E402
from test_slices import Counting, assert_identical, held_relay_loop, zoh_lag  # noqa: E402

from blockflow.compiled import hybrid_run, slices  # noqa: E402
from blockflow.results import progress as progress_module  # noqa: E402

GAMMA = "feedback_loop.parameter_estimates.gamma"


@pytest.fixture
def budget(monkeypatch):
    """``budget(first)``: slices of ``first`` units of work per column, every call (whatever the speed)."""
    def set_budget(first: int) -> None:
        monkeypatch.setattr(slices, "FIRST_BUDGET", first)
        monkeypatch.setattr(slices, "SLICE_SECONDS", 1e9)
        monkeypatch.setattr(slices, "MAX_GROWTH", 1)
        monkeypatch.setattr(slices, "batch_budget", lambda n_columns: first)
    return set_budget


@pytest.fixture
def bars(monkeypatch):
    """The bars ``progress=True`` makes in the test (Counting ones)."""
    made = []

    def make(option, t0, t1, label):
        made.append(Counting())
        return made[-1]
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(make))
    return made


def growth(saturated: bool) -> Diagram:
    """``x' = k x + sin t`` (with ``saturated``: the sine through a Saturation, which makes the run hybrid)."""
    d = Diagram()
    d.add("x", Integrator(initial=1.0))
    d.add("k", Gain(1.0))
    d.add("s", Sine(1.0, 1.0))
    d.add("add", Sum("++"))
    d.connect("x.y", "k.u")
    d.connect("k.y", "add.u0")
    if saturated:
        d.add("sat", Saturation(-0.5, 0.5))
        d.connect("s.y", "sat.u")
    d.connect("sat.y" if saturated else "s.y", "add.u1")
    d.connect("add.y", "x.u")
    return d


def sliced_and_whole(budget, make, span, **options):
    """The batch in slices of one unit of work per column, and in one call."""
    budget(1)
    sliced = simulate(make(), span, backend="numba", **options)
    budget(2**62)
    whole = simulate(make(), span, backend="numba", **options)
    return sliced, whole


def assert_same_batch(a, b) -> None:
    assert_identical(a, b)
    np.testing.assert_array_equal(a.diverged_at, b.diverged_at)
    assert a.x.shape == b.x.shape


# -- the same result whatever the slices --------------------------------------------------------------


def test_a_smooth_batch_in_slices_of_one_step_is_the_batch_in_one_call(budget):
    sliced, whole = sliced_and_whole(budget, lambda: rohrs_diagram(TRUTH_PLANT), (0.0, 5.0),
                                     params={GAMMA: np.linspace(1.0, 3.35, 5)})
    assert whole.backend == "numba" and whole.status == "success" and whole.x.shape[-1] == 5
    assert whole.n_steps > 50                     # each column cut at every one of its steps
    assert_same_batch(sliced, whole)


@pytest.mark.parametrize("saturated", [False, True])
def test_a_batch_with_a_diverging_column_in_slices_is_the_batch_in_one_call(budget, saturated):
    sliced, whole = sliced_and_whole(budget, lambda: growth(saturated), (0.0, 20.0),
                                     params={"k.k": np.array([-1.0, 1.5, -0.5])}, t_eval=np.linspace(0, 20, 41))
    assert whole.status == "diverged"
    assert np.isnan(whole.diverged_at[0]) and np.isfinite(whole.diverged_at[1]) and np.isnan(whole.diverged_at[2])
    assert_same_batch(sliced, whole)


def test_a_hybrid_batch_in_slices_of_one_unit_is_the_batch_in_one_call(budget):
    sliced, whole = sliced_and_whole(budget, held_relay_loop, (0.0, 4.0), params={"s.amplitude": np.linspace(0.4,
                                                                                                          1.6, 5)})
    assert whole.status == "success" and whole.x.shape[-1] == 5
    assert len(whole.events) >= 10 and whole.n_steps > 80           # hits, events, restarts
    assert_same_batch(sliced, whole)


def test_each_column_of_a_sliced_hybrid_batch_is_its_separate_run(budget):
    amplitudes = np.linspace(0.4, 1.6, 3)
    budget(1)
    batch = simulate(held_relay_loop(), (0.0, 4.0), backend="numba", params={"s.amplitude": amplitudes})
    for c, a in enumerate(amplitudes):
        one = simulate(held_relay_loop(), (0.0, 4.0), backend="numba", params={"s.amplitude": a}, t_eval=batch.t)
        np.testing.assert_array_equal(batch.x[..., c], one.x)
        assert [ev.t for ev in batch.events if ev.index == c] == [ev.t for ev in one.events]


def test_a_column_with_more_events_than_the_buffer_keeps_them_all(monkeypatch):
    params = {"s.amplitude": np.linspace(0.8, 1.6, 3)}
    whole = simulate(held_relay_loop(), (0.0, 4.0), backend="numba", params=params)
    monkeypatch.setattr(hybrid_run, "EVENT_ROOM", 1)            # every column has more: read from its state
    few = simulate(held_relay_loop(), (0.0, 4.0), backend="numba", params=params)
    assert min(sum(ev.index == c for ev in whole.events) for c in range(3)) > 1
    assert_same_batch(few, whole)


# -- the progress bar moves, Ctrl-C stops ---------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ode", "hybrid"])
def test_a_long_batch_tells_the_progress_bar_between_slices(budget, bars, kind):
    budget(200)
    if kind == "ode":
        res = simulate(rohrs_diagram(), (0.0, 20.0), backend="numba", progress=True, max_step=1e-2,
                       params={GAMMA: np.array([1.0, 2.0])})
    else:
        res = simulate(zoh_lag(1e-3), (0.0, 2.0), backend="numba", progress=True,
                       params={"sine.amplitude": np.array([1.0, 2.0])})              # 2,000 hits a column
    assert res.status == "success" and res.backend == "numba"
    (bar,) = bars
    during = bar.times[:-2]                     # the last two: the run's end, told by the runner and simulate
    assert len(during) >= 10 and len(during) >= res.n_steps // 200 - 1
    assert np.all(np.diff(during) > 0) and 0.0 < during[0] and during[-1] < res.t_stop
    assert bar.times[-1] == res.t_stop


def _stopping_bar(after: int, how: str) -> Counting:
    """A bar that, told ``after`` times, raises KeyboardInterrupt itself or sends this process a SIGINT."""
    bar = Counting()
    told = bar.update

    def update(t):
        told(t)
        if len(bar.times) == after:
            if how == "raise":
                raise KeyboardInterrupt
            threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT)).start()
    bar.update = update
    return bar


@pytest.mark.parametrize("how", ["raise", "signal"])
@pytest.mark.parametrize("kind", ["ode", "hybrid"])
def test_ctrl_c_stops_a_long_batch_between_slices(budget, monkeypatch, kind, how):
    if how == "signal" and threading.current_thread() is not threading.main_thread():
        pytest.skip("a SIGINT handler is set only in the main thread")
    budget(1000)
    bar = _stopping_bar(3, how)
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            if kind == "ode":       # 2 columns of 80,000 steps, 1,000 a call
                simulate(rohrs_diagram(), (0.0, 80.0), backend="numba", progress=True, max_step=1e-3,
                         params={GAMMA: np.array([1.0, 2.0])})
            else:                   # 2 columns of 10^5 hits and steps, 1,000 a call
                simulate(zoh_lag(1e-5), (0.0, 1.0), backend="numba", progress=True,
                         params={"sine.amplitude": np.array([1.0, 2.0])})
    finally:
        signal.signal(signal.SIGINT, previous)
    during = bar.times                      # no end was told: the run raised
    assert len(during) >= 3
    t1 = 80.0 if kind == "ode" else 1.0
    assert during[-1] < 0.5 * t1                     # stopped long before the run's end, in simulated time


def test_a_large_batch_starts_with_a_short_slice(monkeypatch):
    import numba

    monkeypatch.setattr(slices, "FIRST_BUDGET", 1000)
    threads = numba.get_num_threads()
    assert slices.batch_budget(1) == 1000 * threads
    assert slices.batch_budget(10**6) == 1
    assert slices.batch_budget(250 * threads) == 4


# -- adaptive SDE ensembles (SRA1): every path a budget of tries a call ----------------------------------


@pytest.mark.parametrize("make", [noisy_lag, lambda: unstable(additive=True)], ids=["lag", "diverging"])
def test_an_adaptive_ensemble_in_slices_of_one_try_is_the_ensemble_in_one_call(budget, bars, make):
    options = dict(n_paths=4, seed=4, method="SRA1", rtol=1e-4, atol=1e-4, backend="numba",
                   t_eval=np.linspace(0.0, 5.0, 301))
    budget(2**62)
    whole = simulate(make(), (0.0, 5.0), **options)
    budget(1)
    sliced = simulate(make(), (0.0, 5.0), progress=True, **options)
    bar = bars[-1]                              # the sliced run's (the patched make makes one for every run)
    assert whole.n_steps > 50 and len(bar.times) >= whole.n_steps      # a call for every try of the longest path
    assert np.all(np.diff(bar.times[:-2]) >= 0)
    assert_sde_identical(sliced, whole)
    assert sliced.n_rejected == whole.n_rejected and np.array_equal(sliced.steps_per_column,
                                                                     whole.steps_per_column)


@pytest.mark.parametrize("how", ["raise", "signal"])
def test_ctrl_c_stops_a_long_adaptive_ensemble_between_slices(budget, monkeypatch, how):
    if how == "signal" and threading.current_thread() is not threading.main_thread():
        pytest.skip("a SIGINT handler is set only in the main thread")
    budget(20)
    bar = _stopping_bar(3, how)
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):      # 2 paths of many tries at rtol 1e-8, 20 a call
            simulate(noisy_lag(), (0.0, 50.0), n_paths=2, seed=1, method="SRA1", rtol=1e-8, atol=1e-8,
                     backend="numba", progress=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(bar.times) >= 3 and bar.times[-1] < 25.0
