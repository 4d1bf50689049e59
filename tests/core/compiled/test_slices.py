"""A long compiled run in slices of time (blockflow.compiled.slices.run_in_slices): the same result bit for bit
whatever the slices' budget, the progress bar told between two, and a Ctrl-C raised between two.

A budget of one unit of work (one step or one instant) a call is the hardest case: the run stops and goes on
again after every step and every instant, inside segments and between them.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from file_cases import examples

from blockflow import Diagram, simulate
from blocks import Integrator, Relay, Saturation, Sine, TransferFunction, ZeroOrderHold
from examples.mrac import TRUTH_PLANT, rohrs_diagram

pytest.importorskip("numba")

from blockflow.compiled import slices  # noqa: E402
from blockflow.results import progress as progress_module  # noqa: E402


@pytest.fixture
def budget(monkeypatch):
    """``budget(first, grow)``: slices of ``first`` units of work, then of 1 (``grow`` False: ``first`` every
    call; a fixed count, whatever the machine's speed)."""
    def set_budget(first: int, grow: bool = False) -> None:
        monkeypatch.setattr(slices, "FIRST_BUDGET", first)
        monkeypatch.setattr(slices, "SLICE_SECONDS", 1e9 if not grow else 0.0)
        monkeypatch.setattr(slices, "MAX_GROWTH", 1 if not grow else slices.MAX_GROWTH)
    return set_budget


def assert_identical(a, b) -> None:
    """Two runs of one diagram: the same result bit for bit."""
    assert (a.status, a.message, a.nfev, a.n_steps, a.t_stop) == (b.status, b.message, b.nfev, b.n_steps, b.t_stop)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)
    if a.held is not None or b.held is not None:
        np.testing.assert_array_equal(a.held, b.held)
    assert [(ev.t, ev.name, ev.index) for ev in a.events] == [(ev.t, ev.name, ev.index) for ev in b.events]


def in_slices_and_in_one(budget, make, span, **options):
    """The run in slices of one unit of work, and in one call."""
    budget(1)
    sliced = simulate(make(), span, backend="numba", **options)
    budget(2**62)
    whole = simulate(make(), span, backend="numba", **options)
    return sliced, whole


class Counting:
    """A progress bar that notes every time it is told."""

    def __init__(self, *args, **kwargs) -> None:
        self.times: list[float] = []

    def update(self, t: float) -> None:
        self.times.append(float(t))

    def close(self) -> None:
        pass


@pytest.fixture
def bars(monkeypatch):
    """The bars ``progress=True`` makes in the test (Counting ones)."""
    made = []

    def make(option, t0, t1, label):
        made.append(Counting())
        return made[-1]
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(make))
    return made


def zoh_lag(period: float) -> Diagram:
    """A sine sampled by ``ZeroOrderHold(period)`` into a lag (the benchmark's fast hold)."""
    d = Diagram()
    d.add("sine", Sine(1.0, 2 * np.pi))
    d.add("hold", ZeroOrderHold(period))
    d.add("lag", TransferFunction([1.0], [0.1, 1.0]))
    d.connect("sine.y", "hold.u")
    d.connect("hold.y", "lag.u")
    return d


def held_relay_loop() -> Diagram:
    """A sine through a hold, a saturation and a relay into two integrators: hits, events and restarts."""
    d = Diagram()
    d.add("s", Sine(amplitude=1.0, omega=3.0))
    d.add("zoh", ZeroOrderHold(0.05))
    d.add("sat", Saturation(-0.6, 0.6))
    d.add("relay", Relay(on_threshold=0.5, off_threshold=-0.5))
    d.add("i", Integrator())
    d.add("j", Integrator())
    d.connect("s.y", "zoh.u")
    d.connect("zoh.y", "sat.u")
    d.connect("sat.y", "i.u")
    d.connect("s.y", "relay.u")
    d.connect("relay.y", "j.u")
    return d


# -- the same result whatever the slices --------------------------------------------------------------


@pytest.mark.parametrize("recorded", ["steps", "t_eval"])
def test_a_smooth_mrac_run_in_slices_is_the_run_in_one_call(budget, recorded):
    t_eval = None if recorded == "steps" else np.linspace(0.0, 80.0, 161)
    sliced, whole = in_slices_and_in_one(budget, lambda: rohrs_diagram(TRUTH_PLANT), (0.0, 80.0), t_eval=t_eval)
    assert whole.status == "diverged" and whole.n_steps > 1000     # S4's burst: the crossing too
    assert_identical(sliced, whole)


@pytest.mark.parametrize("recorded", ["steps", "t_eval"])
@pytest.mark.parametrize(("name", "span"), [("digital MRAC", None), ("thermostat", None),
                                            ("bouncing ball", (0.0, 6.0))])
def test_a_hybrid_run_in_slices_is_the_run_in_one_call(budget, name, span, recorded):
    make, options = examples()[name]
    options = dict(options)
    tspan = span or options.pop("tspan")
    options.pop("tspan", None)
    t_eval = None if recorded == "steps" else np.linspace(*tspan, 41)
    sliced, whole = in_slices_and_in_one(budget, make, tspan, t_eval=t_eval, **options)
    assert_identical(sliced, whole)
    if name == "bouncing ball":
        assert whole.status == "zeno" and len(whole.events) > 20
    if name == "thermostat":
        assert len(whole.events) >= 10


def test_hits_events_and_restarts_in_slices_are_the_run_in_one_call(budget):
    sliced, whole = in_slices_and_in_one(budget, held_relay_loop, (0.0, 4.0))
    assert len(whole.events) >= 3 and whole.n_steps > 80                  # 80 hits, each a segment's end
    assert_identical(sliced, whole)


@pytest.mark.parametrize("kind", ["ode", "hybrid"])
def test_a_batch_in_slices_of_one_column_is_the_batch_in_one_call(monkeypatch, kind):
    import numba

    if kind == "ode":
        make, params = (lambda: rohrs_diagram(TRUTH_PLANT)), {"feedback_loop.parameter_estimates.gamma": np.linspace(1.0, 3.35, 5)}
        span = (0.0, 60.0)
    else:
        make, params = held_relay_loop, {"s.amplitude": np.linspace(0.4, 1.6, 5)}
        span = (0.0, 4.0)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)                    # a slice is then one column
    try:
        monkeypatch.setattr(slices, "SLICE_SECONDS", 0.0)
        sliced = simulate(make(), span, backend="numba", params=params)
        monkeypatch.setattr(slices, "SLICE_SECONDS", 1e9)
        whole = simulate(make(), span, backend="numba", params=params)
    finally:
        numba.set_num_threads(threads)
    assert sliced.x.shape[-1] == 5
    assert_identical(sliced, whole)


# -- the progress bar moves, Ctrl-C stops ---------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ode", "hybrid"])
def test_a_long_single_run_tells_the_progress_bar_between_slices(budget, bars, kind):
    budget(500)
    if kind == "ode":
        res = simulate(rohrs_diagram(), (0.0, 80.0), backend="numba", progress=True, max_step=1e-3)
    else:
        res = simulate(zoh_lag(1e-4), (0.0, 1.0), backend="numba", progress=True)     # 10^4 hits
    assert res.status == "success" and res.backend == "numba"
    (bar,) = bars
    during = bar.times[:-2]                     # the last two: the run's end, told by the runner and simulate
    assert len(during) >= 10 and len(during) >= res.n_steps // 500 - 1
    assert np.all(np.diff(during) > 0) and 0.0 < during[0] and during[-1] < res.t_stop
    assert bar.times[-1] == res.t_stop


def test_a_slice_budget_follows_the_speed_of_the_last_call(monkeypatch):
    monkeypatch.setattr(slices, "FIRST_BUDGET", 10)
    budgets = []

    def advance(b):
        budgets.append(b)
        return None if len(budgets) == 6 else float(len(budgets))
    assert slices.run_in_slices(advance, seconds=1e9) == 6
    # A fast call: the budget grows, by at most MAX_GROWTH a call.
    assert budgets == [10 * slices.MAX_GROWTH**i for i in range(6)]


def _interrupt_soon(bar: Counting, after: int):
    """After the bar was told ``after`` times, a SIGINT to this process from a thread (it runs when the main
    thread next lets go of the GIL: a few ms, a few slices, later)."""
    told = bar.update

    def update(t):
        told(t)
        if len(bar.times) == after:
            threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT)).start()
    bar.update = update


@pytest.mark.parametrize("kind", ["ode", "hybrid"])
def test_ctrl_c_stops_a_long_single_run_between_slices(budget, monkeypatch, kind):
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("a SIGINT handler is set only in the main thread")
    budget(1000)
    bar = Counting()
    _interrupt_soon(bar, after=3)
    monkeypatch.setattr(progress_module.Progress, "make", staticmethod(lambda *args: bar))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            if kind == "ode":       # 80,000 steps, 1,000 a call
                simulate(rohrs_diagram(), (0.0, 80.0), backend="numba", progress=True, max_step=1e-3)
            else:                   # 10^5 hits and 10^5 steps, 1,000 a call
                simulate(zoh_lag(1e-5), (0.0, 1.0), backend="numba", progress=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    during = bar.times                      # no end was told: the run raised
    assert len(during) >= 3
    t1 = 80.0 if kind == "ode" else 1.0
    assert during[-1] < 0.5 * t1                     # stopped long before the run's end, in simulated time
