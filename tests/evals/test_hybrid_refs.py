"""Hybrid loops built from library blocks against independent references.

* A relay thermostat (``blocks.Relay`` with hysteresis around a first-order
  room): its switching times are analytic, and the temperature is compared
  with a hand-written scipy integration split at those times.
* A bouncing ball with quadratic drag (no closed form): scipy's own event
  location, restarted by hand after each impact, gives the impact times.
* A continuous plant driven through ``blocks.ZeroOrderHold`` by a discrete
  controller against python-control: the exact ZOH discretisation
  ``control.sample_system`` of the plant, closed with the controller, and
  ``control.forced_response``, sample for sample.
* ``blocks.Saturation`` with an ``Integrator``: in a loop (a ramp, then an
  exponential) and integrating a clipped sine, both piecewise analytic.
"""

import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blockflow import Block, Diagram, ScalarForm, simulate
from blocks import (
    Constant,
    DiscreteTransferFunction,
    Gain,
    Integrator,
    Relay,
    Saturation,
    Sine,
    StateSpace,
    Sum,
    TransferFunction,
    ZeroOrderHold,
)

TIGHT = {"rtol": 1e-11, "atol": 1e-13}


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every reference on both backends: the compiled one runs the hybrid loop with compiled segments (a
    run it does not compile -- the ball without forms, a batch with events -- runs on the Python backend)."""
    on_backend(globals())


# ----------------------------------------------------------------------------------------
# Relay thermostat
# ----------------------------------------------------------------------------------------
TAU, HEAT, AMBIENT = 2.0, 10.0, 12.0       # T' = (AMBIENT - T)/TAU + HEAT m: on -> 32, off -> 12
SETPOINT, BAND, T0 = 20.0, 1.0, 15.0       # on at T <= 19, off at T >= 21


def thermostat():
    """``x = T - AMBIENT``: ``x' = -x/TAU + HEAT m``; the relay reads ``e = SETPOINT - T``."""
    d = Diagram()
    d.add("room", StateSpace([[-1 / TAU]], [[HEAT]], [[1.0]], x0=T0 - AMBIENT))
    d.add("r", Constant(SETPOINT - AMBIENT))
    d.add("e", Sum("+-"))
    d.add("relay", Relay(on_threshold=BAND, off_threshold=-BAND))
    d.connect("r.y", "e.u0")
    d.connect("room.y", "e.u1")
    d.connect("e.y", "relay.u")
    d.connect("relay.y", "room.u")
    return d


def thermostat_switches(t_end):
    """``(times, modes)``: the analytic switching times and the mode from each on.

    With the mode constant, ``T`` relaxes to ``T_inf = AMBIENT + TAU HEAT m`` and
    takes ``TAU ln((T_a - T_inf)/(T_b - T_inf))`` to go from ``T_a`` to ``T_b``.
    It starts below the band: on, heating to 21; then off, cooling to 19; and so on.
    """
    times, modes, t, temp, mode = [0.0], [1], 0.0, T0, 1
    while True:
        target = SETPOINT + BAND if mode else SETPOINT - BAND
        t_inf = AMBIENT + TAU * HEAT * mode
        t += TAU * math.log((temp - t_inf) / (target - t_inf))
        if t > t_end:
            return np.array(times), np.array(modes)
        times.append(t)
        temp, mode = target, 1 - mode
        modes.append(mode)


def thermostat_reference(t_eval, times, modes, t_end):
    """Temperature at ``t_eval``: scipy (Radau, tight) piece by piece between the known switches."""
    out = np.empty_like(t_eval)
    edges = np.r_[times, t_end]
    temp = T0
    for a, b, m in zip(edges[:-1], edges[1:], modes, strict=True):
        inside = (t_eval >= a) & (t_eval <= b)
        sol = solve_ivp(lambda t, y, m=m: (AMBIENT - y) / TAU + HEAT * m, (a, b), [temp], method="Radau",
                        rtol=1e-12, atol=1e-12, dense_output=True)
        out[inside] = sol.sol(t_eval[inside])[0]
        temp = sol.y[0, -1]
    return out


def test_relay_thermostat_switches_at_the_analytic_times_and_follows_the_split_reference():
    t_end = 6.0
    times, modes = thermostat_switches(t_end)
    assert times.size >= 8                              # the heater cycles many times in the span
    t_eval = np.linspace(0.0, t_end, 301)
    res = simulate(thermostat(), (0.0, t_end), t_eval=t_eval, **TIGHT)
    assert res.status == "success"
    names = [ev.name for ev in res.events]
    assert names == ["relay.off", "relay.on"] * ((times.size - 1) // 2) + ["relay.off"] * ((times.size - 1) % 2)
    np.testing.assert_allclose([ev.t for ev in res.events], times[1:], rtol=0, atol=1e-9)
    temp = res.signal("room.y")[0] + AMBIENT
    np.testing.assert_allclose(temp, thermostat_reference(t_eval, times, modes, t_end), rtol=0, atol=1e-9)
    # The relay's output is its mode: on in the pieces that start with an 'on', off otherwise.
    piece = np.searchsorted(times, t_eval, side="right") - 1
    np.testing.assert_array_equal(res.signal("relay.y")[0], modes[piece])


# ----------------------------------------------------------------------------------------
# Bouncing ball with quadratic drag
# ----------------------------------------------------------------------------------------
G, DRAG, E, H0 = 9.81, 0.3, 0.8, 2.0


class DragBall(Block):
    """Ball with quadratic drag: ``h' = v``, ``v' = -g - c v |v|``; at ``h = 0`` falling, ``v <- -e v``.

    Ports
    -----
    h : output, width 1, ``depends_on=()``

    States
    ------
    x : ``[h, v]``, initial ``[h0, 0]``
    """

    def __init__(self, h0=H0):
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[h0, 0.0])
        self.add_param("g", G)
        self.add_param("c", DRAG)
        self.add_param("e", E)
        self.add_event("impact", direction=-1)

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] - p["c"] * x[1] * np.abs(x[1])])

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])

    def compiled_form(self, p):          # for the compiled backend: its outputs and derivative, its guard
        return ScalarForm(outputs={"h": ["{x[0]}"]}, derivs=["{x[1]}", "-{p[g]} - {p[c]} * {x[1]} * abs({x[1]})"])

    def guard_form(self, p):
        return {"impact": "{x[0]}"}


def drag_ball_reference(t_end, g=G, c=DRAG):
    """Impact times from scipy's own event location, the run restarted by hand after each impact."""

    def rhs(t, y):
        return [y[1], -g - c * y[1] * abs(y[1])]

    def ground(t, y):
        return y[0]

    ground.terminal, ground.direction = True, -1
    t, y, impacts = 0.0, [H0, 0.0], []
    for _ in range(1000):               # the span must end before the impacts accumulate
        sol = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=1e-13, atol=1e-14, events=ground)
        if not sol.t_events[0].size:
            break
        t = float(sol.t_events[0][0])
        v = sol.y_events[0][0][1]
        impacts.append(t)
        y = [0.0, -E * v]
    else:
        raise AssertionError("impacts accumulate inside the span: shorten it")
    return np.array(impacts)


def test_ball_with_drag_hits_the_ground_when_scipy_says():
    t_end = 2.75                          # the impacts accumulate near t = 3.65 (c = 0.3) and 3.0 (c = 0.6)
    expected = drag_ball_reference(t_end)
    assert expected.size >= 5
    d = Diagram()
    d.add("ball", DragBall())
    res = simulate(d, (0.0, t_end), method="DOP853", **TIGHT)
    assert res.status == "success"
    np.testing.assert_allclose([ev.t for ev in res.events], expected, rtol=0, atol=1e-9)
    # Batched over the drag coefficient, each variant bounces at its own times.
    drags = np.array([0.0, 0.3, 0.6])
    batch = simulate(d, (0.0, t_end), method="DOP853", params={"ball.c": drags}, **TIGHT)
    for i, c in enumerate(drags):
        mine = [ev.t for ev in batch.events if ev.index == i]
        np.testing.assert_allclose(mine, drag_ball_reference(t_end, c=c), rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------------------
# Digital control: discrete controller -> ZeroOrderHold -> continuous plant
# ----------------------------------------------------------------------------------------
PERIOD, N = 0.1, 80
PLANT = ct.tf([1.0], [1.0, 0.6, 1.0])                         # lightly damped second order
CONTROLLER = ct.tf([0.8, -0.6], [1.0, -1.0], PERIOD)          # a discrete PI: (0.8 z - 0.6)/(z - 1)


def digital_loop(reference=1.0):
    d = Diagram()
    d.add("r", Constant(reference))
    d.add("e", Sum("+-"))
    d.add("ctrl", DiscreteTransferFunction(CONTROLLER))
    d.add("zoh", ZeroOrderHold(PERIOD))
    d.add("plant", TransferFunction(PLANT))
    d.connect("r.y", "e.u0")
    d.connect("plant.y", "e.u1")
    d.connect("e.y", "ctrl.u")
    d.connect("ctrl.y", "zoh.u")
    d.connect("zoh.y", "plant.u")
    return d


def test_digital_loop_matches_sample_system_and_forced_response_sample_for_sample():
    tk = np.arange(N) * PERIOD                              # the hits, as the engine computes them
    res = simulate(digital_loop(), (0.0, tk[-1]), t_eval=tk, **TIGHT)
    assert res.status == "success"
    plant_d = ct.sample_system(PLANT, PERIOD, method="zoh")  # exact for a piecewise-constant input
    y_ref = ct.forced_response(ct.feedback(CONTROLLER * plant_d, 1), T=tk, U=np.ones(N)).outputs
    u_ref = ct.forced_response(ct.feedback(CONTROLLER, plant_d), T=tk, U=np.ones(N)).outputs
    assert np.ptp(y_ref) > 0.5                              # a real transient, not a flat line
    np.testing.assert_allclose(res.signal("plant.y")[0], y_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.signal("ctrl.y")[0], u_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.signal("zoh.y")[0], u_ref, rtol=0, atol=1e-9)


def test_between_hits_the_plant_sees_the_held_input_only():
    # Mid-way between hits the plant output is the exact ZOH response to the held u[k] over T/2:
    # one state-space realisation sampled at T (hit to hit) and at T/2 (hit to mid-point).
    tk = np.arange(N) * PERIOD
    mid = tk[:-1] + PERIOD / 2
    res = simulate(digital_loop(), (0.0, tk[-1]), t_eval=np.sort(np.r_[tk, mid]), **TIGHT)
    u = res.signal("zoh.y")[0, 0::2]
    plant = ct.ss(PLANT)
    step = ct.sample_system(plant, PERIOD, method="zoh")
    half = ct.sample_system(plant, PERIOD / 2, method="zoh")
    x = np.zeros(plant.nstates)
    at_hits, at_mid = [], []
    for k in range(N - 1):
        at_hits.append((plant.C @ x).item())
        at_mid.append((plant.C @ (half.A @ x + half.B[:, 0] * u[k])).item())
        x = step.A @ x + step.B[:, 0] * u[k]
    np.testing.assert_allclose(res.signal("plant.y")[0, 0:-1:2], at_hits, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.signal("plant.y")[0, 1::2], at_mid, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res.signal("zoh.y")[0, 1::2], u[:-1])      # held between hits


# ----------------------------------------------------------------------------------------
# Saturation with an Integrator
# ----------------------------------------------------------------------------------------
def saturated_loop(k=5.0, limit=1.0, reference=1.0):
    """``x' = sat(k (r - x))`` from 0."""
    d = Diagram()
    d.add("r", Constant(reference))
    d.add("e", Sum("+-"))
    d.add("k", Gain(k))
    d.add("sat", Saturation(-limit, limit))
    d.add("x", Integrator())
    d.connect("r.y", "e.u0")
    d.connect("x.y", "e.u1")
    d.connect("e.y", "k.u")
    d.connect("k.y", "sat.u")
    d.connect("sat.y", "x.u")
    return d


def test_saturated_integrator_loop_is_a_ramp_then_an_exponential():
    # k (1 - x) >= 1 while x <= 1 - 1/k: x = t up to t_s = 1 - 1/k, then x = 1 - (1/k) e^{-k (t - t_s)}.
    k = 5.0
    t_s = 1 - 1 / k
    t_eval = np.linspace(0.0, 3.0, 151)
    res = simulate(saturated_loop(k), (0.0, 3.0), t_eval=t_eval, **TIGHT)
    assert res.status == "success"
    assert [ev.name for ev in res.events] == ["sat.upper"]
    assert res.events[0].t == pytest.approx(t_s, abs=1e-10)
    expected = np.where(t_eval <= t_s, t_eval, 1 - np.exp(-k * (t_eval - t_s)) / k)
    np.testing.assert_allclose(res.state("x")[0], expected, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.signal("sat.y")[0], np.minimum(k * (1 - expected), 1.0), rtol=0, atol=1e-9)


def test_integrated_clipped_sine_is_the_piecewise_analytic_integral():
    # y = int_0^t clip(2 sin s, -1, 1) ds; the kinks are where 2 sin s = +-1.
    t_end = 10.0
    kinks = np.sort([a + 2 * np.pi * n for n in range(3) for a in (np.pi / 6, 5 * np.pi / 6, 7 * np.pi / 6,
                                                                     11 * np.pi / 6)])
    kinks = kinks[kinks < t_end]
    d = Diagram()
    d.add("src", Sine(amplitude=2.0))
    d.add("sat", Saturation(-1.0, 1.0))
    d.add("y", Integrator())
    d.connect("src.y", "sat.u")
    d.connect("sat.y", "y.u")
    t_eval = np.linspace(0.0, t_end, 101)
    res = simulate(d, (0.0, t_end), t_eval=t_eval, **TIGHT)
    assert res.status == "success"
    np.testing.assert_allclose([ev.t for ev in res.events], kinks, rtol=0, atol=1e-9)
    assert {ev.name for ev in res.events} == {"sat.upper", "sat.lower"}

    def integral(a, b):
        """int_a^b of the clipped sine over a piece with no kink inside: +-1 or 2 sin, by its mid-point."""
        level = 2 * math.sin(0.5 * (a + b))
        return math.copysign(b - a, level) if abs(level) > 1 else 2 * (math.cos(a) - math.cos(b))

    expected = []
    for t in t_eval:
        edges = np.r_[0.0, kinks[kinks < t], t]
        expected.append(sum(integral(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)))
    np.testing.assert_allclose(res.state("y")[0], expected, rtol=0, atol=1e-9)
