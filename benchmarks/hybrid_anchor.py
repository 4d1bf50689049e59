"""The hybrid anchors of issue 21: the thermostat and the bouncing ball written by hand in numba.

What blockflow's hybrid runs are measured against (``bench_hybrid.py``): the
same two models (``examples/thermostat.py``, ``examples/bouncing_ball.py``)
integrated by one hand-written numba loop that takes the steps
``solve_ivp(method="RK45")`` takes and locates events the way blockflow's
hybrid loop (``blockflow/solvers/hybrid.py``) does, with nothing of
blockflow's:

* steps: Dormand–Prince 5(4) with scipy RK45's tableau, initial step
  (``select_initial_step``), RMS error norm and step control, first same as
  last, the last step of a segment clipped to its end (the same code as
  ``numba_anchor.dopri5``, with a mode vector beside the state);
* events: after every accepted step the guards are evaluated at
  ``t_old + h * GUARD_FRACTIONS`` on scipy RK45's quartic dense output; the
  first pair of neighbouring points where an armed guard crossed zero in its
  direction is narrowed by Illinois secant steps with a bisection every third
  step until the bracket is 4 rounding units wide; its right end is the event
  time t*. The state there comes from the dense output, the event's jump is
  applied, then ``on_restart`` (the relay's mode from its input), and a new
  segment starts at t* with a freshly selected first step (as scipy does for
  a new ``RK45`` object). A guard exactly 0 at a segment start is armed only
  once it has left 0;
* Zeno: the run stops (status ``ZENO``) when one event fired
  ``ZENO_SHRINKING + 1`` times in a row at ever shorter intervals, the last
  below ``ZENO_FRACTION`` of the span (blockflow's ``ZenoWatch``; its
  chattering rule is not needed by these two models).

Every accepted step and every event state is recorded, as blockflow records
a run without ``t_eval``. The loop takes the model functions as arguments
(numba compiles one specialisation per model), so nothing is cached on disk:
:func:`compile_all` compiles outside any timing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba_anchor import (  # noqa: I001
    A21,
    A31,
    A32,
    A41,
    A42,
    A43,
    A51,
    A52,
    A53,
    A54,
    A61,
    A62,
    A63,
    A64,
    A65,
    B1,
    B3,
    B4,
    B5,
    B6,
    C2,
    C3,
    C4,
    C5,
    E1,
    E3,
    E4,
    E5,
    E6,
    E7,
    ERROR_EXPONENT,
    MAX_FACTOR,
    MIN_FACTOR,
    SAFETY,
    _rms,
)

SUCCESS, TOO_SMALL_STEP, ZENO = 0, 1, 3

#: Where blockflow looks at the guards inside a step (``solvers/hybrid.py``).
GUARD_FRACTIONS = np.array([1e-3, 3e-3, 1e-2, 3e-2, *np.arange(1, 11) / 10])
ZENO_SHRINKING, ZENO_FRACTION = 10, 1e-6
MAX_EVENTS = 100_000

# scipy RK45's dense-output matrix P (the same rationals, so the same doubles).
P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423]])

# -- the models: deriv(t, x, m, dx), guards(t, x, m, g), fire(t, x, m, e), restart(t, x, m) ----------

T_OUT, TAU, K, T_SET, BAND = 5.0, 2.0, 12.5, 20.0, 1.0      # examples/thermostat.py
TINY = 1e-300                                                  # blocks/nonlinear.py: an exact 0 read beside it


@njit
def thermo_deriv(t, x, m, dx):
    dx[0] = (T_OUT - x[0]) / TAU + K * m[0]


@njit
def _sided(g, above):
    if g == 0.0:
        return TINY if above else -TINY
    return g


@njit
def thermo_guards(t, x, m, g):
    """``blocks.Relay``'s guards on e = T_set - T: ``on`` (rising, e - 1 while off), ``off`` (falling, e + 1 while on)."""
    e = T_SET - x[0]
    on = m[0] > 0.5
    g[0] = -1.0 if on else _sided(e - BAND, False)
    g[1] = _sided(e + BAND, True) if on else 1.0


@njit
def thermo_fire(t, x, m, e):
    m[0] = 1.0 if e == 0 else 0.0


@njit
def thermo_restart(t, x, m):
    e = T_SET - x[0]
    if e > BAND:
        m[0] = 1.0
    elif e < -BAND:
        m[0] = 0.0


THERMO_DIRECTIONS = np.array([1.0, -1.0])
BALL_E, BALL_G = 0.8, 9.81                                     # examples/bouncing_ball.py


@njit
def ball_deriv(t, x, m, dx):
    dx[0] = x[1]
    dx[1] = -BALL_G


@njit
def ball_guards(t, x, m, g):
    g[0] = x[0]


@njit
def ball_fire(t, x, m, e):
    x[1] = -BALL_E * x[1]


@njit
def ball_restart(t, x, m):
    pass


BALL_DIRECTIONS = np.array([-1.0])

# -- the loop ----------------------------------------------------------------------------------------


@njit
def _initial_step(deriv, t0, y0, m, f0, t1, rtol, atol, y1, f1, scale):
    """scipy's ``select_initial_step`` for order 4 (one rhs call)."""
    n = y0.size
    interval = abs(t1 - t0)
    for i in range(n):
        scale[i] = atol + abs(y0[i]) * rtol
    d0, d1 = _rms(y0, scale), _rms(f0, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for i in range(n):
        y1[i] = y0[i] + h0 * f0[i]
    deriv(t0 + h0, y1, m, f1)
    for i in range(n):
        y1[i] = f1[i] - f0[i]
    d2 = _rms(y1, scale) / h0
    h1 = max(1e-6, h0 * 1e-3) if (d1 <= 1e-15 and d2 <= 1e-15) else (0.01 / max(d1, d2)) ** (1.0 / 5.0)
    return min(100.0 * h0, h1, interval)


@njit
def _dense(t, t_old, h, y_old, Q, out):
    """scipy's ``RkDenseOutput``: y_old + h Q [x, x², x³, x⁴], x = (t - t_old) / h."""
    x = (t - t_old) / h
    p1 = x
    p2 = p1 * x
    p3 = p2 * x
    p4 = p3 * x
    for i in range(y_old.size):
        out[i] = h * (Q[i, 0] * p1 + Q[i, 1] * p2 + Q[i, 2] * p3 + Q[i, 3] * p4) + y_old[i]


@njit
def _crossed(direction, ga, gb):
    if direction > 0:
        return ga < 0 and gb >= 0
    if direction < 0:
        return ga > 0 and gb <= 0
    return (ga < 0 and gb >= 0) or (ga > 0 and gb <= 0)


@njit
def _past(direction, g, side_lo):
    if direction > 0:
        return g >= 0
    if direction < 0:
        return g <= 0
    return g == 0 or np.sign(g) != side_lo


@njit
def _bracket(guards, e, direction, a, b, ga, gb, t_old, h, y_old, Q, m, y, g):
    """blockflow's ``_bracket`` for one guard: Illinois secant steps, a bisection every third step."""
    lo, hi, glo, ghi = a, b, ga, gb
    side_lo = np.sign(glo)
    for it in range(200):
        if hi - lo <= 4 * np.spacing(max(abs(hi), 1.0)):
            break
        if it % 3 == 2:
            mid = 0.5 * (lo + hi)
        else:
            mid = hi - ghi * (hi - lo) / (ghi - glo)
            if not math.isfinite(mid) or mid <= lo or mid >= hi:
                mid = 0.5 * (lo + hi)
        _dense(mid, t_old, h, y_old, Q, y)
        guards(mid, y, m, g)
        gm = g[e]
        if _past(direction, gm, side_lo):
            hi, ghi, glo = mid, gm, 0.5 * glo
        else:
            lo, glo, ghi = mid, gm, 0.5 * ghi
    return hi


@njit
def _find_crossing(guards, directions, armed, g_last, t_old, h, y_old, Q, m, y, g, fractions):
    """The earliest crossing in (t_old, t_old + h] as (t*, event) (event -1: none); updates armed and g_last."""
    n_ev = directions.size
    lo_t = t_old
    g_lo = g_last.copy()
    for j in range(fractions.size):
        tp = t_old + h * fractions[j] if j < fractions.size - 1 else t_old + h
        _dense(tp, t_old, h, y_old, Q, y)
        guards(tp, y, m, g)
        first_t, first_e = math.inf, -1
        for e in range(n_ev):
            if armed[e] and _crossed(directions[e], g_lo[e], g[e]):
                t_e = _bracket(guards, e, directions[e], lo_t, tp, g_lo[e], g[e], t_old, h, y_old, Q, m,
                               np.empty_like(y), np.empty_like(g))
                if t_e < first_t:
                    first_t, first_e = t_e, e
        if first_e >= 0:
            return first_t, first_e
        for e in range(n_ev):
            if g[e] != 0:
                armed[e] = True
                g_lo[e] = g[e]
        lo_t = tp
    for e in range(n_ev):
        g_last[e] = g_lo[e]
    return math.inf, -1


@njit
def run_hybrid(deriv, guards, fire, restart, directions, x0, m0, t0, t1, rtol, atol):
    """Integrate the hybrid model from ``t0`` to ``t1`` with RK45's steps and blockflow's event rules.

    Returns
    -------
    ts, ys : every accepted step and event state (t0 first)
    ev_t, ev_e : the event times and which event fired
    nfev, n_steps, status, t_end
    """
    n, n_ev = x0.size, directions.size
    y, m = x0.copy(), m0.copy()
    y_new, tmp, scale = np.empty(n), np.empty(n), np.empty(n)
    K = np.empty((7, n))
    Q = np.empty((n, 4))
    g, g_last = np.empty(n_ev), np.empty(n_ev)
    armed = np.zeros(n_ev, dtype=np.bool_)
    cap = 1024
    ts, ys = np.empty(cap), np.empty((cap, n))
    ev_t, ev_e = np.empty(MAX_EVENTS), np.empty(MAX_EVENTS, dtype=np.int64)
    history = np.full((n_ev, ZENO_SHRINKING + 1), np.nan)
    n_rec, n_events, nfev, n_steps = 0, 0, 0, 0
    t = t0
    restart(t, y, m)
    ts[0] = t
    ys[0, :] = y
    n_rec = 1
    while t < t1:
        # a new segment: fresh RK45 state, guards armed where nonzero
        deriv(t, y, m, K[0])
        h_abs = _initial_step(deriv, t, y, m, K[0], t1, rtol, atol, tmp, K[1], scale)
        nfev += 2
        guards(t, y, m, g_last)
        for e in range(n_ev):
            armed[e] = g_last[e] != 0
        event = -1
        while t < t1:
            min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
            if h_abs < min_step:
                h_abs = min_step
            rejected = False
            while True:
                if h_abs < min_step:
                    return ts[:n_rec], ys[:n_rec], ev_t[:n_events], ev_e[:n_events], nfev, n_steps, TOO_SMALL_STEP, t
                t_new = t + h_abs
                if t_new - t1 > 0:
                    t_new = t1
                h = t_new - t
                h_abs = abs(h)
                for i in range(n):
                    tmp[i] = y[i] + (A21 * K[0, i]) * h
                deriv(t + C2 * h, tmp, m, K[1])
                for i in range(n):
                    tmp[i] = y[i] + (A31 * K[0, i] + A32 * K[1, i]) * h
                deriv(t + C3 * h, tmp, m, K[2])
                for i in range(n):
                    tmp[i] = y[i] + (A41 * K[0, i] + A42 * K[1, i] + A43 * K[2, i]) * h
                deriv(t + C4 * h, tmp, m, K[3])
                for i in range(n):
                    tmp[i] = y[i] + (A51 * K[0, i] + A52 * K[1, i] + A53 * K[2, i] + A54 * K[3, i]) * h
                deriv(t + C5 * h, tmp, m, K[4])
                for i in range(n):
                    tmp[i] = y[i] + (A61 * K[0, i] + A62 * K[1, i] + A63 * K[2, i] + A64 * K[3, i]
                                     + A65 * K[4, i]) * h
                deriv(t + h, tmp, m, K[5])
                for i in range(n):
                    y_new[i] = y[i] + h * (B1 * K[0, i] + B3 * K[2, i] + B4 * K[3, i] + B5 * K[4, i] + B6 * K[5, i])
                deriv(t + h, y_new, m, K[6])
                nfev += 6
                for i in range(n):
                    tmp[i] = (E1 * K[0, i] + E3 * K[2, i] + E4 * K[3, i] + E5 * K[4, i] + E6 * K[5, i]
                              + E7 * K[6, i]) * h
                    scale[i] = atol + max(abs(y[i]), abs(y_new[i])) * rtol
                error_norm = _rms(tmp, scale)
                if error_norm < 1.0:
                    factor = MAX_FACTOR if error_norm == 0.0 else min(MAX_FACTOR, SAFETY * error_norm ** ERROR_EXPONENT)
                    if rejected:
                        factor = min(1.0, factor)
                    h_abs *= factor
                    break
                h_abs *= max(MIN_FACTOR, SAFETY * error_norm ** ERROR_EXPONENT)
                rejected = True
            n_steps += 1
            for i in range(n):
                for j in range(4):
                    s = 0.0
                    for k in range(7):
                        s += K[k, i] * P[k, j]
                    Q[i, j] = s
            t_star, event = _find_crossing(guards, directions, armed, g_last, t, h, y, Q, m, tmp, g,
                                           GUARD_FRACTIONS)
            if n_rec == cap:
                cap *= 2
                ts2, ys2 = np.empty(cap), np.empty((cap, n))
                ts2[:n_rec] = ts[:n_rec]
                ys2[:n_rec] = ys[:n_rec]
                ts, ys = ts2, ys2
            if event >= 0:                   # cut the step at t*, jump, restart
                _dense(t_star, t, h, y, Q, tmp)
                ts[n_rec] = t_star
                ys[n_rec, :] = tmp
                n_rec += 1
                y[:] = tmp
                t = t_star
                ev_t[n_events] = t
                ev_e[n_events] = event
                n_events += 1
                # blockflow's ZenoWatch sees the event before its jump: a Zeno stop keeps the state before it
                row = history[event]
                row[:-1] = row[1:].copy()
                row[-1] = t
                if not np.isnan(row[0]):
                    gaps = np.diff(row)
                    if np.all(np.diff(gaps) < 0) and gaps[-1] < ZENO_FRACTION * (t1 - t0):
                        return ts[:n_rec], ys[:n_rec], ev_t[:n_events], ev_e[:n_events], nfev, n_steps, ZENO, t
                if n_events == MAX_EVENTS:
                    return ts[:n_rec], ys[:n_rec], ev_t[:n_events], ev_e[:n_events], nfev, n_steps, ZENO, t
                fire(t, y, m, event)
                restart(t, y, m)
                if n_rec == cap:
                    cap *= 2
                    ts2, ys2 = np.empty(cap), np.empty((cap, n))
                    ts2[:n_rec] = ts[:n_rec]
                    ys2[:n_rec] = ys[:n_rec]
                    ts, ys = ts2, ys2
                ts[n_rec] = t                # the value after the jump, a second sample at t* (as blockflow)
                ys[n_rec, :] = y
                n_rec += 1
                break
            t = t_new
            for i in range(n):
                y[i] = y_new[i]
                K[0, i] = K[6, i]
            ts[n_rec] = t
            ys[n_rec, :] = y
            n_rec += 1
    return ts[:n_rec], ys[:n_rec], ev_t[:n_events], ev_e[:n_events], nfev, n_steps, SUCCESS, t


def run_thermostat(t1: float = 8.0, rtol: float = 1e-10, atol: float = 1e-12):
    """The thermostat from T(0) = 10 °C (relay off, switched on by its restart at t0) to ``t1`` hours."""
    return run_hybrid(thermo_deriv, thermo_guards, thermo_fire, thermo_restart, THERMO_DIRECTIONS,
                      np.array([10.0]), np.array([0.0]), 0.0, t1, rtol, atol)


def run_ball(t1: float = 6.0, rtol: float = 1e-10, atol: float = 1e-12):
    """The ball dropped from 1 m, to ``t1`` (6 s: past the accumulation, so the run ends as Zeno)."""
    return run_hybrid(ball_deriv, ball_guards, ball_fire, ball_restart, BALL_DIRECTIONS,
                      np.array([1.0, 0.0]), np.zeros(0), 0.0, t1, rtol, atol)


def compile_all() -> None:
    """Compile both specialisations (outside any timing)."""
    run_thermostat(0.5)
    run_ball(0.5)
