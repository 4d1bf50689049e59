"""The hybrid solver loop (``blockflow.solvers.hybrid``, ``blockflow.runtime.hybrid``)
against independent answers, one semantic of ``docs/hybrid.md`` per test.

Every block is written here (small, with its equations in its docstring), so
a failure points at the engine, not at the library. The references are
analytic (impact times of a bouncing ball, the exact discretisation of a
first-order lag under a zero-order hold, integrals of staircases and
pulses) or hand-written sequences of sample hits computed from integer
counters.

Conventions the tests rely on (module docstring of ``blockflow.solvers.hybrid``):
recorded samples are right-continuous at jumps (a ``t_eval`` time on a hit
reads the values just after it: held outputs ``y[k]``, states ``x[k+1]``);
without ``t_eval`` every step is recorded and an instant where something
jumped twice, just before and just after.
"""

import importlib
import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from toy_blocks import Lag, Scale, Wave

from blockflow import (
    AlgebraicLoopError,
    Block,
    BlockEvaluationError,
    BlockflowError,
    Diagram,
    compile,
    simulate,
)
from blockflow.model import Source
from blockflow.model.block import SampleTime
from blockflow.runtime.hybrid import HybridModel
from blockflow.solvers.hybrid import EventRecord, SampleClock

#: The module of the runners, where ``simulate`` hands an ODE run to its solver.
simulate_module = importlib.import_module("blockflow.run.runners")
TIGHT = {"rtol": 1e-10, "atol": 1e-12}
ODE_METHODS = ["RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853"]


# ----------------------------------------------------------------------------------------
# Blocks
# ----------------------------------------------------------------------------------------
def _column(value, x):
    """A width-1 signal from a scalar or ``(B,)`` value, with the batch shape of ``x``."""
    value = np.asarray(value, dtype=float)
    return np.broadcast_to(value, np.shape(x)[1:])[np.newaxis].copy()


class Counter(Block):
    """Discrete counter: ``y[k] = n[k]``, ``n[k+1] = n[k] + 1`` (so ``y[k] = k``); no feedthrough."""

    def __init__(self, period, offset=0.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("n", 1, initial=0.0)
        self.set_sample_time(period, offset)

    def output(self, t, x, u, p):
        return {"y": x}

    def update(self, t, x, u, p):
        return x + 1.0


class Reader(Block):
    """Discrete sampler that counts its own updates: ``y[k] = u[k]`` (feedthrough),
    ``calls[k+1] = calls[k] + 1``, ``last[k+1] = u[k]``."""

    def __init__(self, period, offset=0.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=("u",))
        self.add_discrete_state("calls", 1, initial=0.0)
        self.add_discrete_state("last", 1, initial=-1.0)
        self.set_sample_time(period, offset)

    def output(self, t, x, u, p):
        return {"y": u["u"]}

    def update(self, t, x, u, p):
        return np.concatenate([x[:1] + 1.0, u["u"] + 0.0 * x[1:]])


class Hold(Block):
    """Zero-order hold written here: ``y[k] = u[k]`` (feedthrough), no states."""

    def __init__(self, period, offset=0.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=("u",))
        self.set_sample_time(period, offset)

    def output(self, t, x, u, p):
        return {"y": u["u"]}


class Delay(Block):
    """Unit delay: ``y[k] = x[k]``, ``x[k+1] = u[k]``; ``depends_on=()``."""

    def __init__(self, period, initial=0.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("x", 1, initial=initial)
        self.set_sample_time(period)

    def output(self, t, x, u, p):
        return {"y": x}

    def update(self, t, x, u, p):
        return u["u"] + 0.0 * x


class PControl(Block):
    """Sampled proportional controller: ``y[k] = k (1 - u[k])`` (feedthrough)."""

    def __init__(self, period, k):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=("u",))
        self.add_param("k", k)
        self.set_sample_time(period)

    def output(self, t, x, u, p):
        return {"y": p["k"] * (1.0 - u["u"])}


class Integ(Block):
    """Integrator: ``x' = u``, ``y = x``."""

    def __init__(self, initial=0.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=initial)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return u["u"] + 0.0 * x


class Ball(Block):
    """Bouncing ball: ``h' = v``, ``v' = -g``; at ``h = 0`` falling: ``v <- -e v``.

    Discrete states: ``n`` counts the impacts, ``h_hit`` keeps ``h`` where the
    last one fired (the engine takes ``t*`` just past the crossing: ``h_hit <= 0``).
    """

    def __init__(self, h0=1.0, e=0.8, g=9.81, direction=-1, terminal=False, reset_h=False):
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[h0, 0.0])
        self.add_discrete_state("n", 1)
        self.add_discrete_state("h_hit", 1)
        self.add_param("e", e)
        self.add_param("g", g)
        self.add_event("impact", direction=direction, terminal=terminal)
        self.reset_h = reset_h

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] * np.ones_like(x[1])])

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        h = 0.0 * x[0] if self.reset_h else x[0]
        return np.stack([h, -p["e"] * x[1], x[2] + 1.0, x[0]])


class Osc(Block):
    """``s' = c``, ``c' = -s`` from ``(0, 1)``: ``s = sin t``; events ``up`` (+1),
    ``down`` (-1) and ``both`` (0) on the one guard ``g = sign * s``."""

    def __init__(self, sign=1.0):
        super().__init__()
        self.add_output("s", 1, depends_on=())
        self.add_state("x", 2, initial=[0.0, 1.0])
        self.sign = sign
        self.add_event("up", direction=1)
        self.add_event("down", direction=-1)
        self.add_event("both", direction=0)

    def output(self, t, x, u, p):
        return {"s": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -x[0]])

    def guards(self, t, x, u, p):
        g = self.sign * x[0]
        return {"up": g, "down": g, "both": g}


class Clocked(Block):
    """``x' = 1`` (integrated exactly: steps grow without bound); event ``zero`` on the input ``u``."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.add_event("zero", direction=0)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.ones_like(x)

    def guards(self, t, x, u, p):
        return {"zero": u["u"][0]}


class Watch(Block):
    """No continuous state: ``n`` counts the zero crossings of the input ``u``."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_discrete_state("n", 1)
        self.add_event("cross", direction=0)

    def guards(self, t, x, u, p):
        return {"cross": u["u"][0]}

    def on_event(self, t, x, u, p, name):
        return x + 1.0


class Pulse(Block):
    """``y = 1`` on ``[start, start + width)``, else 0; declares both edges as breakpoints."""

    def __init__(self, start, width):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.start, self.end = start, start + width

    def output(self, t, x, u, p):
        return {"y": _column(np.where((t >= self.start) & (t < self.end), 1.0, 0.0), x)}

    def breakpoints(self, t0, t1, p):
        return [self.start, self.end]


def pulse_function(start, end):
    """The same pulse as a plain function of t (a user's Source without breakpoints)."""
    return lambda t: np.where((t >= start) & (t < end), 1.0, 0.0)


# ----------------------------------------------------------------------------------------
# Analytic references
# ----------------------------------------------------------------------------------------
def ball_impacts(h0, e, g, n):
    """``t_1 = sqrt(2 h0/g)``, ``t_{k+1} = t_k + 2 e^k v_1/g`` (``v_1 = g t_1``): the first n impacts."""
    t1 = math.sqrt(2 * h0 / g)
    v1 = g * t1
    times = [t1]
    for k in range(1, n):
        times.append(times[-1] + 2 * e**k * v1 / g)
    return np.array(times)


def ball_accumulation(h0, e, g):
    """The Zeno time ``t_1 + 2 v_1 e / (g (1 - e))``."""
    t1 = math.sqrt(2 * h0 / g)
    return t1 + 2 * g * t1 * e / (g * (1 - e))


def ball_state(t, h0, e, g):
    """Analytic ``(h, v)`` at times ``t`` (right-continuous at the impacts)."""
    t = np.asarray(t, dtype=float)
    t1 = math.sqrt(2 * h0 / g)
    impacts = ball_impacts(h0, e, g, 200)
    k = np.searchsorted(impacts, t, side="right")          # impacts at or before t
    start = np.where(k == 0, 0.0, impacts[np.maximum(k - 1, 0)])
    v0 = np.where(k == 0, 0.0, e**k * g * t1)
    h_start = np.where(k == 0, h0, 0.0)
    s = t - start
    return h_start + v0 * s - 0.5 * g * s * s, v0 - g * s


def ball_diagram(**options):
    d = Diagram()
    d.add("ball", Ball(**options))
    return d


# ----------------------------------------------------------------------------------------
# Sample hits: exact from integer counters
# ----------------------------------------------------------------------------------------
def test_sample_clock_stays_exact_over_a_million_periods():
    period, offset, n = 0.1, 0.03, 10**6
    clock = SampleClock([(7, SampleTime(period, offset))], 0.0, offset + n * period)
    hits = np.empty(n + 1)
    for k in range(n + 1):
        t = clock.next_time()
        hits[k] = t
        assert clock.due(t) == [7]
    assert clock.next_time() == math.inf                    # nothing after the last hit of the span
    exact = offset + np.arange(n + 1) * period              # offset + k * period from the integer k
    np.testing.assert_array_equal(hits, exact)
    # Accumulating the period drifts: the test would see a clock that adds it up.
    accumulated = np.array(list(itertools.accumulate(itertools.repeat(period, n), initial=offset)))
    assert np.count_nonzero(accumulated != exact) > n // 2
    assert np.max(np.abs(accumulated - exact)) > 1e-8


def test_sample_clock_first_hit_of_a_span_that_starts_between_or_on_hits():
    st = SampleTime(0.25, 0.1)
    assert SampleClock([(0, st)], 0.3, 2.0).next_time() == 0.1 + 1 * 0.25      # between: the next one
    assert SampleClock([(0, st)], 0.6, 2.0).next_time() == 0.1 + 2 * 0.25      # on a hit: that one
    assert SampleClock([(0, st)], 0.0, 0.05).next_time() == math.inf           # none in the span


def test_ten_thousand_hits_of_a_counter_are_recorded_at_exact_times_on_both_sides():
    period, offset, n = 0.1, 0.03, 10**4
    d = Diagram()
    d.add("c", Counter(period, offset))
    res = simulate(d, (0.0, offset + n * period + 0.05))
    assert res.status == "success"
    hits = offset + np.arange(n + 1) * period
    inner = res.t[1:2 * (n + 1) + 1]                        # after t0: each hit twice (before, after)
    np.testing.assert_array_equal(inner[0::2], hits)
    np.testing.assert_array_equal(inner[1::2], hits)
    count = res.state("c.n")[0, 1:2 * (n + 1) + 1]
    np.testing.assert_array_equal(count[0::2], np.arange(n + 1))          # n[k] just before hit k
    np.testing.assert_array_equal(count[1::2], np.arange(n + 1) + 1)      # n[k+1] just after it
    held = res.signal("c.y")[0, 1:2 * (n + 1) + 1]
    np.testing.assert_array_equal(held[1::2], np.arange(n + 1))           # y[k] = k held from hit k


def test_a_purely_discrete_run_records_the_end_of_the_span():
    d = Diagram()
    d.add("c", Counter(0.1, 0.03))
    res = simulate(d, (0.0, 1.0))
    assert res.status == "success"
    assert res.t[-1] == 1.0
    assert res.state("c.n")[0, -1] == 10.0


def test_a_counter_behind_an_integrator_gives_the_exact_staircase_integral():
    # y(t) = k on [t_k, t_(k+1)): the integral at t_m = offset + m T is T * m (m - 1) / 2.
    period, offset, m = 0.1, 0.03, 1000
    d = Diagram()
    d.add("c", Counter(period, offset))
    d.add("i", Integ())
    d.connect("c.y", "i.u")
    hits = offset + np.arange(m + 1) * period
    res = simulate(d, (0.0, hits[-1]), t_eval=hits)
    expected = period * np.arange(m + 1) * (np.arange(m + 1) - 1) / 2
    expected[0] = 0.0
    np.testing.assert_allclose(res.state("i.x")[0], expected, rtol=1e-13, atol=1e-12)


# ----------------------------------------------------------------------------------------
# Several rates: coincident hits are one instant, in the graph's order
# ----------------------------------------------------------------------------------------
RATES = [
    ((0.1, 0.0), (0.3, 0.0)),    # 3 * 0.1 = 0.30000000000000004, 9 * 0.1 = 0.9 > 3 * 0.3 = 0.8999999999999999
    ((0.3, 0.0), (0.1, 0.0)),
    ((0.1, 0.0), (0.2, 0.1)),
    ((0.2, 0.1), (0.1, 0.0)),
    ((0.1, 0.0), (0.2, 0.0)),
]


def hit_index(t, period, offset):
    """The index of the last hit at or before ``t`` of a rate (None before the first), from integers."""
    k = math.floor((t - offset) / period + 0.5)
    while offset + k * period > t + 1e-12:
        k -= 1
    return None if k < 0 else k


@pytest.mark.parametrize(("source", "reader"), RATES)
def test_coincident_hits_of_two_rates_are_processed_once_in_the_graphs_order(source, reader):
    (ps, os_), (pr, or_) = source, reader
    span = (0.0, 3.05)
    d = Diagram()
    d.add("src", Counter(ps, os_))
    d.add("rd", Reader(pr, or_))
    d.connect("src.y", "rd.u")
    n_src = math.floor((span[1] - os_) / ps + 1e-9) + 1
    n_rd = math.floor((span[1] - or_) / pr + 1e-9) + 1
    reader_hits = or_ + np.arange(n_rd) * pr
    res = simulate(d, span, t_eval=reader_hits)
    assert res.status == "success"
    # Each block updated once per hit of its own, however its hits coincide with the other rate's.
    full = simulate(d, span)
    assert full.state("src.n")[0, -1] == n_src
    assert full.state("rd.calls")[0, -1] == n_rd
    # One instant per distinct hit: the union of both rates, coincident ones merged.
    union = {round(t, 9) for t in np.r_[os_ + np.arange(n_src) * ps, reader_hits]}
    assert len(set(full.t) - {span[1]}) == len(union)          # exact times: 0.9 and 0.8999999999999999 are one
    # At each of its hits the reader sees the counter's output of that same instant (y = index of
    # the counter's last hit at or before it; its held value at t0, 0, before its first hit).
    expected = [hit_index(t, ps, os_) or 0 for t in reader_hits]
    np.testing.assert_array_equal(res.state("rd.last")[0], expected)
    np.testing.assert_array_equal(res.signal("rd.y")[0], expected)


# ----------------------------------------------------------------------------------------
# Held outputs
# ----------------------------------------------------------------------------------------
def staircase_integral(t, period, offset, t0, u):
    """The integral from t0 to t of u(t_k) held on [t_k, t_(k+1)) (u(t0) before the first hit)."""
    total, s = 0.0, t0
    k = max(0, math.ceil((t0 - offset) / period - 1e-12))
    level = u(t0)
    while True:
        tk = offset + k * period
        if tk > t:
            return total + level * (t - s)
        if tk >= t0:
            total += level * (tk - s)
            s, level = tk, u(tk)
        k += 1


def test_held_outputs_are_constant_between_hits_and_integrate_as_a_staircase():
    period, offset, t0, t1 = 0.25, 0.0, 0.0, 5.0
    u = math.sin
    d = Diagram()
    d.add("src", Source(np.sin))
    d.add("zoh", Hold(period, offset))
    d.add("i", Integ())
    d.connect("src.y", "zoh.u")
    d.connect("zoh.y", "i.u")
    t_eval = np.linspace(t0, t1, 97)
    res = simulate(d, (t0, t1), t_eval=t_eval, **TIGHT)
    assert res.status == "success"
    expected = [staircase_integral(t, period, offset, t0, u) for t in t_eval]
    np.testing.assert_allclose(res.state("i.x")[0], expected, rtol=0, atol=1e-12)
    # Every recorded step between two hits reads the one held value u(t_k).
    full = simulate(d, (t0, t1), **TIGHT)
    k = np.array([hit_index(t, period, offset) for t in full.t])
    k[:-1] -= full.t[:-1] == full.t[1:]                     # a hit recorded twice: first just before it
    np.testing.assert_array_equal(full.signal("zoh.y")[0], np.sin(offset + k * period))
    np.testing.assert_array_equal(full.held[0], full.signal("zoh.y")[0])
    assert len(set(k)) == 21 and full.t.size > 2 * 21


def test_outputs_before_the_first_hit_are_held_at_their_value_at_t0():
    # Offset 0.2, period 0.5, span starting at 0.3: the first hit is at 0.7; before it the hold gives u(0.3).
    period, offset, t0, t1 = 0.5, 0.2, 0.3, 3.0
    u = lambda t: 1.0 + t              # noqa: E731
    d = Diagram()
    d.add("src", Source(u))
    d.add("zoh", Hold(period, offset))
    d.add("i", Integ())
    d.connect("src.y", "zoh.u")
    d.connect("zoh.y", "i.u")
    system = compile(d)
    np.testing.assert_array_equal(HybridModel(system).initial_held(t0, system.x0), [u(t0)])
    t_eval = np.array([0.3, 0.45, 0.6999, 0.7, 1.0, 1.2, 2.0, 2.95])
    res = simulate(d, (t0, t1), t_eval=t_eval, **TIGHT)
    held = res.signal("zoh.y")[0]
    np.testing.assert_array_equal(held[:3], u(t0))
    np.testing.assert_array_equal(held[3:], [u(0.7), u(0.7), u(1.2), u(1.7), u(2.7)])
    expected = [staircase_integral(t, period, offset, t0, u) for t in t_eval]
    np.testing.assert_allclose(res.state("i.x")[0], expected, rtol=0, atol=1e-12)


def test_a_feedthrough_output_reads_its_input_at_the_same_hit_and_a_delay_the_previous_one():
    # Counter -> Hold (feedthrough): y = k at hit k; Counter -> Delay (depends_on=()): y = k - 1.
    period = 0.1
    d = Diagram()
    d.add("c", Counter(period))
    d.add("zoh", Hold(period))
    d.add("z", Delay(period, initial=-5.0))
    d.connect("c.y", "zoh.u")
    d.connect("c.y", "z.u")
    hits = np.arange(30) * period
    res = simulate(d, (0.0, 3.05), t_eval=hits)
    k = np.arange(30)
    np.testing.assert_array_equal(res.signal("zoh.y")[0], k)
    np.testing.assert_array_equal(res.signal("z.y")[0], np.r_[-5.0, k[:-1]])


def test_a_delay_breaks_an_algebraic_loop_and_a_feedthrough_discrete_block_does_not():
    # Delay and a gain of 1/2 in a loop: y[k] = x[k] = 2^-k (from x0 = 1).
    d = Diagram()
    d.add("z", Delay(0.1, initial=1.0))
    d.add("k", Scale(0.5))
    d.connect("z.y", "k.u")
    d.connect("k.y", "z.u")
    hits = np.arange(11) * 0.1
    res = simulate(d, (0.0, 1.05), t_eval=hits)
    np.testing.assert_array_equal(res.signal("z.y")[0], 0.5 ** np.arange(11))
    np.testing.assert_array_equal(res.state("z.x")[0], 0.5 ** np.arange(1, 12))
    loop = Diagram()
    loop.add("zoh", Hold(0.1))
    loop.add("k", Scale(0.5))
    loop.connect("zoh.y", "k.u")
    loop.connect("k.y", "zoh.u")
    with pytest.raises(AlgebraicLoopError, match="'zoh.y'"):
        compile(loop)


def test_res_signal_of_a_held_output_reads_the_held_value_not_the_input_now():
    d = Diagram()
    d.add("src", Source(lambda t: t))
    d.add("zoh", Hold(0.5))
    d.add("i", Integ())
    d.connect("src.y", "zoh.u")
    d.connect("zoh.y", "i.u")
    t_eval = np.array([0.0, 0.2, 0.5, 0.9, 1.4, 1.6])
    res = simulate(d, (0.0, 2.0), t_eval=t_eval)
    expected = [0.0, 0.0, 0.5, 0.5, 1.0, 1.5]
    np.testing.assert_array_equal(res.signal("zoh.y")[0], expected)
    np.testing.assert_array_equal(res.held[0], expected)
    assert res.held.shape == (1, t_eval.size)
    np.testing.assert_array_equal(res.signal("src.y")[0], t_eval)


# ----------------------------------------------------------------------------------------
# State events: the bouncing ball
# ----------------------------------------------------------------------------------------
def test_ball_impact_times_match_the_analytic_sequence():
    h0, e, g = 1.0, 0.8, 9.81
    res = simulate(ball_diagram(h0=h0, e=e, g=g), (0.0, 4.05), **TIGHT)
    assert res.status == "success"
    got = np.array([ev.t for ev in res.events])
    expected = ball_impacts(h0, e, g, 100)
    expected = expected[expected < 4.05]
    assert got.size == expected.size >= 20
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert all(ev.name == "ball.impact" and ev.index is None for ev in res.events)
    # t* is just past the crossing: h <= 0 (and tiny) where on_event fired.
    assert res.state("ball.n")[0, -1] == got.size
    h_hit = res.state("ball.h_hit")[0, -1]
    assert -1e-12 < h_hit <= 0.0
    # The trajectory between impacts is the analytic parabola.
    h, v = ball_state(res.t, h0, e, g)
    away = np.min(np.abs(res.t[:, None] - expected[None, :]), axis=1) > 1e-9
    np.testing.assert_allclose(res.state("ball.x[0]")[0, away], h[away], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.state("ball.x[1]")[0, away], v[away], rtol=0, atol=1e-8)


def test_zeno_ball_stops_near_the_accumulation_time_keeping_everything_before():
    h0, e, g = 1.0, 0.8, 9.81
    t_inf = ball_accumulation(h0, e, g)
    res = simulate(ball_diagram(h0=h0, e=e, g=g), (0.0, 6.0), **TIGHT)
    assert res.status == "zeno"
    assert "'ball.impact'" in res.message
    assert res.t_stop < t_inf and t_inf - res.t_stop < 1e-4
    got = np.array([ev.t for ev in res.events])
    # What is left after the stop is the tail of a geometric series: last gap * e / (1 - e).
    np.testing.assert_allclose(t_inf - res.t_stop, (got[-1] - got[-2]) * e / (1 - e), rtol=1e-3)
    # Everything before the stop is kept: the samples up to t_stop and every impact, analytic.
    assert res.t[0] == 0.0 and res.t[-1] == pytest.approx(res.t_stop, abs=1e-12)
    assert got.size > 30
    np.testing.assert_allclose(got, ball_impacts(h0, e, g, got.size), rtol=0, atol=1e-9)
    assert np.all(res.state("ball.x[0]") > -1e-9)                          # never through the floor


def test_terminal_event_ends_the_run_at_the_analytic_time():
    h0, g = 2.0, 9.81
    res = simulate(ball_diagram(h0=h0, g=g, terminal=True), (0.0, 5.0), **TIGHT)
    t_hit = math.sqrt(2 * h0 / g)
    assert res.status == "terminated"
    assert "'ball.impact'" in res.message
    assert res.t_stop == pytest.approx(t_hit, abs=1e-12)
    assert res.t[-1] == pytest.approx(t_hit, abs=1e-12)
    assert [ev.name for ev in res.events] == ["ball.impact"]
    assert abs(res.state("ball.x[0]")[0, -1]) < 1e-12


def test_a_terminal_event_in_a_parameter_batch_stops_only_its_column():
    g = np.array([9.81, 4.0, 1.0])                        # ground reached at sqrt(2/g): 0.45, 0.71, 1.41
    t_hit = np.sqrt(2 / g)
    res = simulate(ball_diagram(h0=1.0, terminal=True), (0.0, 1.0), params={"ball.g": g}, **TIGHT)
    assert res.status == "success"                        # column 2 reached the end of the span
    assert "[0, 1]" in res.message
    assert [(ev.name, ev.index) for ev in res.events] == [("ball.impact", 0), ("ball.impact", 1)]
    np.testing.assert_allclose([ev.t for ev in res.events], t_hit[:2], rtol=0, atol=1e-12)
    h = res.state("ball.x[0]")[0]                         # (n_t, 3)
    for c in (0, 1):
        after = res.t > t_hit[c] + 1e-12
        assert after.any() and np.all(np.isnan(h[after, c]))
        np.testing.assert_allclose(h[~after, c], 1.0 - 0.5 * g[c] * res.t[~after] ** 2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(h[:, 2], 1.0 - 0.5 * res.t**2, rtol=0, atol=1e-9)
    assert res.t[-1] == 1.0
    # Every column stopped: the batch is terminated.
    every = simulate(ball_diagram(h0=1.0, terminal=True), (0.0, 2.0), params={"ball.g": g}, **TIGHT)
    assert every.status == "terminated"
    assert every.t_stop == pytest.approx(t_hit[2], abs=1e-12)


BATCH = {"ball.g": np.array([9.81, 4.0, 1.0, 20.0]), "ball.e": np.array([0.8, 0.5, 0.9, 0.9])}


def test_batched_events_equal_separate_scalar_runs_of_each_variant():
    span = (0.0, 2.0)
    res = simulate(ball_diagram(), span, params=BATCH, **TIGHT)
    assert res.status == "success"
    for c in range(4):
        one = simulate(ball_diagram(), span, params={k: v[c] for k, v in BATCH.items()}, **TIGHT)
        mine = [ev.t for ev in res.events if ev.index == c]
        assert len(mine) == len(one.events) > 0
        np.testing.assert_allclose(mine, [ev.t for ev in one.events], rtol=0, atol=1e-12)
        assert res.state("ball.n")[0, -1, c] == len(mine)


def test_on_event_changes_only_the_columns_that_fired():
    # The reference steps the batch together, so every column is recorded at the others' impacts too.
    span = (0.0, 2.0)
    res = simulate(ball_diagram(), span, params=BATCH, backend="python", **TIGHT)
    counts = res.state("ball.n")[0, -1]
    assert len(set(counts)) == 3                          # 3, 4, 1 and 4 impacts: each column its own
    for c in range(4):
        g, e = BATCH["ball.g"][c], BATCH["ball.e"][c]
        own = np.array([ev.t for ev in res.events if ev.index == c])
        np.testing.assert_allclose(own, ball_impacts(1.0, e, g, own.size), rtol=0, atol=1e-9)
        # At every recorded time (the other columns' impacts among them) the column is analytic.
        h, v = ball_state(res.t, 1.0, e, g)
        away = np.min(np.abs(res.t[:, None] - own[None, :]), axis=1) > 1e-9
        others = np.array([ev.t for ev in res.events if ev.index != c])
        assert np.isin(others, res.t[away]).sum() > 0
        np.testing.assert_allclose(res.state("ball.x[1]")[0, away, c], v[away], rtol=0, atol=1e-8)
        np.testing.assert_allclose(res.state("ball.x[0]")[0, away, c], h[away], rtol=0, atol=1e-9)


def test_events_are_recorded_in_time_order_with_name_and_index():
    d = Diagram()
    d.add("a", Ball(g=9.81))
    d.add("b", Ball(g=4.0, e=0.6))
    res = simulate(d, (0.0, 3.0), **TIGHT)
    times = [ev.t for ev in res.events]
    assert times == sorted(times)
    assert all(isinstance(ev, EventRecord) and ev.index is None for ev in res.events)
    for name, g, e in (("a.impact", 9.81, 0.8), ("b.impact", 4.0, 0.6)):
        mine = np.array([ev.t for ev in res.events if ev.name == name])
        np.testing.assert_allclose(mine, ball_impacts(1.0, e, g, mine.size), rtol=0, atol=1e-9)
    assert {ev.name for ev in res.events} == {"a.impact", "b.impact"}
    batch = simulate(ball_diagram(), (0.0, 2.0), params=BATCH, **TIGHT)
    keys = [(ev.t, ev.index) for ev in batch.events]
    assert keys == sorted(keys) and {ev.index for ev in batch.events} == {0, 1, 2, 3}


# ----------------------------------------------------------------------------------------
# Guards: directions, zero at the start, crossings inside one step, no continuous state
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_direction_plus_one_minus_one_and_zero(sign):
    # g = sign * sin t from t = 0 (where g is exactly 0: it must not fire there).
    d = Diagram()
    d.add("osc", Osc(sign))
    res = simulate(d, (0.0, 10.0), rtol=1e-11, atol=1e-13)
    rising, falling = ([2 * np.pi], [np.pi, 3 * np.pi]) if sign > 0 else ([np.pi, 3 * np.pi], [2 * np.pi])
    expected = {"osc.up": rising, "osc.down": falling, "osc.both": [np.pi, 2 * np.pi, 3 * np.pi]}
    for name, times in expected.items():
        got = [ev.t for ev in res.events if ev.name == name]
        np.testing.assert_allclose(got, times, rtol=0, atol=1e-8, err_msg=name)


def test_a_guard_exactly_zero_after_its_event_does_not_fire_until_it_has_left_zero():
    # on_event sets h to exactly 0 and the event fires both ways: the guard starts every segment at 0
    # and rises; it must fire again only at the next fall (the analytic impacts), never on the rise.
    h0, e, g = 1.0, 0.8, 9.81
    res = simulate(ball_diagram(direction=0, reset_h=True), (0.0, 3.0), **TIGHT)
    assert res.status == "success"
    expected = ball_impacts(h0, e, g, 50)
    expected = expected[expected < 3.0]
    np.testing.assert_allclose([ev.t for ev in res.events], expected, rtol=0, atol=1e-9)


def test_two_crossings_inside_one_long_step_are_not_missed():
    # x' = 1 is integrated exactly, so the first step is as long as first_step: (0, 2). Over it the guard
    # cos(2 pi t) is 1 at both ends and crosses zero four times inside (0.25, 0.75, 1.25, 1.75).
    omega = 2 * np.pi

    def diagram(shift):
        d = Diagram()
        d.add("src", Source(lambda t: np.cos(omega * t) + shift))
        d.add("c", Clocked())
        d.connect("src.y", "c.u")
        return d

    never = simulate(diagram(2.0), (0.0, 10.0), first_step=2.0, max_step=np.inf)
    np.testing.assert_array_equal(never.t[:2], [0.0, 2.0])          # the premise: one step over (0, 2)
    assert never.events == []
    res = simulate(diagram(0.0), (0.0, 10.0), first_step=2.0, max_step=np.inf)
    np.testing.assert_allclose([ev.t for ev in res.events], 0.25 + 0.5 * np.arange(20), rtol=0, atol=1e-12)


def test_guards_are_checked_in_a_diagram_without_continuous_states():
    d = Diagram()
    d.add("src", Wave(1.0))
    d.add("w", Watch())
    d.connect("src.y", "w.u")
    res = simulate(d, (0.3, 10.0))
    np.testing.assert_allclose([ev.t for ev in res.events], [np.pi, 2 * np.pi, 3 * np.pi], rtol=0, atol=1e-9)
    assert res.state("w.n")[0, -1] == 3


# ----------------------------------------------------------------------------------------
# Time events: breakpoints and tstops
# ----------------------------------------------------------------------------------------
def pulse_run(source, **options):
    d = Diagram()
    d.add("src", source)
    d.add("i", Integ())
    d.connect("src.y", "i.u")
    return simulate(d, (0.0, 100.0), **options)


def test_a_short_pulse_with_breakpoints_is_integrated_exactly():
    start, width = 37.3, 0.01
    res = pulse_run(Pulse(start, width))
    assert res.status == "success"
    assert res.state("i.x")[0, -1] == pytest.approx((start + width) - start, rel=1e-12)


def test_tstops_integrate_a_user_source_with_a_jump_exactly_and_without_them_it_is_missed():
    start, end = 37.3, 37.31
    with_stops = pulse_run(Source(pulse_function(start, end)), tstops=[start, end])
    assert with_stops.status == "success"
    assert with_stops.state("i.x")[0, -1] == pytest.approx(end - start, rel=1e-12)
    without = pulse_run(Source(pulse_function(start, end)))
    assert abs(without.state("i.x")[0, -1] - (end - start)) > 1e-3       # the test can fail: steps jump over it


# ----------------------------------------------------------------------------------------
# Every ODE method on a hybrid diagram
# ----------------------------------------------------------------------------------------
def zoh_loop_reference(period, k, n):
    """``x' = -x + u``, ``u[k] = k (1 - x[k])`` held: ``x[k+1] = a x[k] + (1 - a) u[k]``, ``a = e^-T``."""
    a = math.exp(-period)
    x = [0.0]
    for _ in range(n):
        x.append(a * x[-1] + (1 - a) * k * (1 - x[-1]))
    return np.array(x)


@pytest.mark.parametrize("method", ODE_METHODS)
def test_every_ode_method_runs_a_sampled_loop_and_the_ball(method):
    period, gain, n = 0.1, 2.0, 40
    d = Diagram()
    d.add("c", PControl(period, gain))
    d.add("p", Lag(1.0))
    d.connect("c.y", "p.u")
    d.connect("p.y", "c.u")
    hits = np.arange(n + 1) * period
    res = simulate(d, (0.0, hits[-1]), method=method, t_eval=hits, rtol=1e-9, atol=1e-12)
    assert res.status == "success" and res.method == method
    np.testing.assert_allclose(res.state("p.x")[0], zoh_loop_reference(period, gain, n), rtol=0, atol=1e-7)
    ball = simulate(ball_diagram(), (0.0, 3.0), method=method, rtol=1e-9, atol=1e-12)
    assert ball.status == "success"
    got = [ev.t for ev in ball.events]
    np.testing.assert_allclose(got, ball_impacts(1.0, 0.8, 9.81, 6), rtol=0, atol=1e-8)


def test_a_sampled_loop_in_a_parameter_batch_shares_the_hits_and_matches_each_variant():
    period, n = 0.1, 40
    gains = np.array([1.0, 2.0, 3.0])
    d = Diagram()
    d.add("c", PControl(period, 1.0))
    d.add("p", Lag(1.0))
    d.connect("c.y", "p.u")
    d.connect("p.y", "c.u")
    hits = np.arange(n + 1) * period
    res = simulate(d, (0.0, hits[-1]), t_eval=hits, params={"c.k": gains}, **TIGHT)
    assert res.status == "success" and res.held.shape == (1, n + 1, 3)
    for i, k in enumerate(gains):
        x = zoh_loop_reference(period, k, n)
        np.testing.assert_allclose(res.state("p.x")[0, :, i], x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(res.signal("c.y")[0, :, i], k * (1 - x), rtol=0, atol=1e-10)


def test_zeno_in_a_batch_stops_only_its_column():
    # e = 0.3 and 0.5 accumulate at 0.84 and 1.36 s; e = 0.8 (at 4.06 s) goes on to the end.
    e = np.array([0.8, 0.3, 0.5])
    res = simulate(ball_diagram(), (0.0, 3.0), params={"ball.e": e}, **TIGHT)
    assert res.status == "zeno" and "[1, 2]" in res.message and "'ball.impact'" in res.message
    h = res.state("ball.x[0]")[0]
    for c in range(3):
        own = np.array([ev.t for ev in res.events if ev.index == c])
        np.testing.assert_allclose(own, ball_impacts(1.0, e[c], 9.81, own.size), rtol=0, atol=1e-9)
        if c:
            t_inf = ball_accumulation(1.0, e[c], 9.81)
            assert own[-1] < t_inf < own[-1] + 1e-4
            assert np.all(np.isnan(h[res.t > own[-1] + 1e-12, c]))
    assert res.t[-1] == 3.0 and np.all(np.isfinite(h[:, 0]))
    assert sum(ev.index == 0 for ev in res.events) == ball_impacts(1.0, 0.8, 9.81, 20).searchsorted(3.0)


# ----------------------------------------------------------------------------------------
# Bad blocks
# ----------------------------------------------------------------------------------------
class SampledWithContinuousState(Block):
    """Wrong: a sample time and a continuous state."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.set_sample_time(0.1)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -x

    def update(self, t, x, u, p):
        return x


class WrongGuardName(Block):
    """Wrong: declares event ``hit`` and returns a guard named ``hitt``."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_event("hit")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -np.ones_like(x)

    def guards(self, t, x, u, p):
        return {"hitt": x[0]}


class ShortUpdate(Block):
    """Wrong: two discrete states, ``update`` returns one."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("n", 2)
        self.set_sample_time(0.1)

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def update(self, t, x, u, p):
        return x[:1] + 1.0


class ShortOnEvent(Ball):
    """Wrong: ``on_event`` returns the continuous states only."""

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])


def test_a_sampled_block_with_a_continuous_state_is_refused_at_compile():
    d = Diagram()
    d.add("bad", SampledWithContinuousState())
    with pytest.raises(BlockflowError, match=r"'bad'.*sample time and continuous states \['x'\]"):
        compile(d)


def test_guards_with_wrong_names_raise_naming_the_block():
    d = Diagram()
    d.add("bg", WrongGuardName())
    with pytest.raises(BlockEvaluationError, match=r"'bg'.*\['hitt'\].*\['hit'\]") as info:
        simulate(d, (0.0, 2.0))
    assert info.value.block == "bg"


@pytest.mark.parametrize(("block", "name", "stage"), [(ShortUpdate(), "bu", "update"),
                                                      (ShortOnEvent(), "be", "on_event")])
def test_update_or_on_event_of_the_wrong_shape_raise_naming_the_block(block, name, stage):
    d = Diagram()
    d.add(name, block)
    with pytest.raises(BlockEvaluationError, match=rf"'{name}' {stage}\(\).*shape \(\d,\).*expected shape \(\d,\)"):
        simulate(d, (0.0, 2.0))


def test_a_wrong_shape_from_update_carries_the_block_and_stage_as_data():
    d = Diagram()
    d.add("bu", ShortUpdate())
    with pytest.raises(BlockEvaluationError) as info:
        simulate(d, (0.0, 2.0))
    assert (info.value.block, info.value.stage) == ("bu", "update")


# ----------------------------------------------------------------------------------------
# A diagram without hybrid blocks takes the old path
# ----------------------------------------------------------------------------------------
def test_a_diagram_without_hybrid_blocks_takes_exactly_the_old_path(monkeypatch):
    d = Diagram()
    d.add("w", Wave(2.0))
    d.add("l", Lag(0.5))
    d.connect("w.y", "l.u")
    system = compile(d)
    assert system.hybrid is None

    def refuse(*args, **kwargs):
        raise AssertionError("the hybrid loop was used for a diagram without hybrid blocks")

    monkeypatch.setattr(simulate_module, "solve_hybrid", refuse)
    for method in ("RK45", "LSODA"):       # the reference path's runners are the ones watched here
        res = simulate(d, (0.0, 5.0), method=method, rtol=1e-6, atol=1e-9, backend="python")
        ref = solve_ivp(system.rhs, (0.0, 5.0), system.x0, method=method, rtol=1e-6, atol=1e-9)
        assert res.nfev == ref.nfev
        np.testing.assert_array_equal(res.t, ref.t)
        np.testing.assert_allclose(res.x[0], ref.y[0], rtol=1e-14, atol=0)
    assert res.held is None and res.events == []
    # A hybrid diagram does go through the hybrid loop.
    with pytest.raises(AssertionError, match="hybrid loop"):
        simulate(ball_diagram(), (0.0, 1.0), backend="python")
