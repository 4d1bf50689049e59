"""State events in the hybrid driver: guards scanned on a step's dense output, crossings located.

The rules of :meth:`blockflow.solvers.hybrid.HybridRun._crossing`,
``_locate`` and ``_bracket``, for one column: after every accepted step
the guards are evaluated at :data:`GUARD_FRACTIONS` of it (its end the
last); in the first sub-interval where an armed guard crossed zero in its
direction each crossing is bracketed on the dense output (Illinois secant
steps, a bisection every third step) to 4 rounding units, and the earliest
fires together with every other within :func:`tolerance` of it. A guard
exactly zero is armed once it has left zero. The model's ``guards`` comes
in by address (``fns[2]``), evaluated at ``min(t, t_limit)``; at the guard points and in the
bracketing only the states it reads are interpolated (``idx``, the driver's ``m[11]``).

A NaN guard stops the scan: ``nan_at[0]`` is set to the time, ``nan_at[1]``
to the event (the driver ends the run there, and the wrapper raises the
Python backend's error).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .calls import call4
from .ode_support import GUARD_FRACTIONS, N_FRACTIONS
from .rk import value_of

__all__ = ["GUARD_FRACTIONS", "N_FRACTIONS", "crossed", "dense_states", "eval_guards", "first_nan", "locate", "scan",
           "tolerance"]
#: Illinois/bisection iterations at most (as HybridRun._bracket).
BRACKET_STEPS = 200


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def tolerance(t):
    """Times closer than this are one instant (``8 * spacing(max(|t|, 1))``)."""
    a = max(abs(t), 1.0)
    return 8 * (np.nextafter(a, np.inf) - a)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def crossed(direction, ga, gb):
    """A guard went from ``ga`` (nonzero) to the other side of zero, or onto it, in its direction."""
    rising = ga < 0 and gb >= 0
    falling = ga > 0 and gb <= 0
    return rising if direction > 0 else falling if direction < 0 else (rising or falling)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def eval_guards(fns, t, y, k, g, t_limit):
    """Every guard at ``min(t, t_limit)`` into ``g``."""
    call4(fns[2], t if t < t_limit else t_limit, y, k, g)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def first_nan(g):
    """The first NaN guard's index, -1 when none."""
    for e in range(g.size):
        if g[e] != g[e]:
            return e
    return -1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _sign(v):
    if v > 0:
        return 1.0
    if v < 0:
        return -1.0
    return v          # 0, or NaN


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def dense_states(tab, t_old, h, y_old, Q, t, out, idx):
    """:func:`.rk.rk_value` of the states ``idx`` only (the others in ``out`` left as they were), each
    element by the same arithmetic, so equal to it bit for bit: the guards read only these
    (:func:`blockflow.compiled.writer.guard_cone`)."""
    x = (t - t_old) / h
    for j in range(idx.size):
        out[idx[j]] = value_of(tab.dense_kind, tab.n_dense, x, h, y_old, Q, idx[j])


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def guard_at(fns, tab, e, t, t_old, h, y_old, Q, k, t_limit, ybuf, g, idx):
    """Guard ``e`` at ``t`` on the step's dense output (the states ``idx`` the guards read)."""
    dense_states(tab, t_old, h, y_old, Q, t, ybuf, idx)
    eval_guards(fns, t, ybuf, k, g, t_limit)
    return g[e]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def bracket(fns, tab, e, direction, a, b, ga, gb, t_old, h, y_old, Q, k, t_limit, ybuf, g, idx):
    """The crossing of guard ``e`` in ``(a, b]``: the right end of a bracket 4 rounding units wide."""
    lo, hi, glo, ghi = a, b, ga, gb
    side_lo = _sign(glo)
    for it in range(BRACKET_STEPS):
        width = hi - lo
        if width <= 4 * (np.nextafter(max(abs(hi), 1.0), np.inf) - max(abs(hi), 1.0)):
            break
        if it % 3 == 2:
            mid = 0.5 * (lo + hi)
        else:
            mid = hi - ghi * (hi - lo) / (ghi - glo)
            if not (mid > lo and mid < hi):            # also NaN and inf
                mid = 0.5 * (lo + hi)
        v = guard_at(fns, tab, e, mid, t_old, h, y_old, Q, k, t_limit, ybuf, g, idx)
        if direction == 0:
            past = v == 0 or _sign(v) != side_lo
        elif direction > 0:
            past = v >= 0
        else:
            past = v <= 0
        if past:
            hi, ghi, glo = mid, v, 0.5 * glo           # Illinois: the end that stays has its weight halved
        else:
            lo, glo, ghi = mid, v, 0.5 * ghi
    return hi


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def locate(fns, tab, directions, a, b, ga, gb, hit, t_old, h, y_old, Q, k, t_limit, ybuf, g, fired, times, idx):
    """Locate every crossing ``hit`` in ``(a, b]``; ``fired`` marks the earliest (and those within a
    rounding of it); returns ``t*`` (``times`` ``(E,)`` scratch: each crossing's time; ``idx`` the states
    the guards read)."""
    E = directions.size
    for e in range(E):
        times[e] = np.inf
        if hit[e]:
            times[e] = bracket(fns, tab, e, directions[e], a, b, ga[e], gb[e], t_old, h, y_old, Q, k, t_limit,
                               ybuf, g, idx)
    t_star = np.inf
    for e in range(E):
        t_star = min(t_star, times[e])
    tol = tolerance(t_star)
    for e in range(E):
        fired[e] = times[e] <= t_star + tol
    return t_star


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def scan(fns, tab, directions, t_old, t_new, h, y_old, Q, k, t_limit, armed, g_last, values, points, ybuf, g, fired,
         nan_at, work, flags, idx):
    """The earliest crossing in ``(t_old, t_new]`` (``HybridRun._crossing``): its time, with ``fired``
    set, or NaN when none (``armed``, ``g_last`` then moved to the step's end); NaN with ``nan_at[1] >= 0``
    on a NaN guard. ``work`` ``(2, E)`` and ``flags`` ``(2, E)`` (bool) are scratch, so that a step
    allocates nothing (and the function needs no reference counting: it runs after every step); ``idx``
    the states the guards read, the only ones interpolated at the guard points."""
    E = directions.size
    for j in range(N_FRACTIONS):
        points[j] = t_old + (t_new - t_old) * GUARD_FRACTIONS[j]
    points[N_FRACTIONS - 1] = t_new
    for j in range(N_FRACTIONS):
        dense_states(tab, t_old, h, y_old, Q, points[j], ybuf, idx)
        eval_guards(fns, points[j], ybuf, k, values[j], t_limit)
    every = True
    for e in range(E):
        every = every and armed[e]
    hit, arm = flags[0], flags[1]
    g_lo, times = work[0], work[1]
    if every:
        # The usual case, at once: the first pair of neighbouring points where a guard crossed.
        for j in range(N_FRACTIONS):
            any_hit = False
            for e in range(E):
                before = g_last[e] if j == 0 else values[j - 1, e]
                hit[e] = crossed(directions[e], before, values[j, e])
                any_hit = any_hit or hit[e]
            bad = first_nan(values[j])
            if bad >= 0:
                nan_at[0], nan_at[1] = points[j], bad
                return np.nan
            if any_hit:
                lo_t = t_old if j == 0 else points[j - 1]
                ga = g_last if j == 0 else values[j - 1]        # read only by locate: no copy needed
                return locate(fns, tab, directions, lo_t, points[j], ga, values[j], hit, t_old, h, y_old, Q, k,
                              t_limit, ybuf, g, fired, times, idx)
        settled = True
        for e in range(E):
            settled = settled and values[N_FRACTIONS - 1, e] != 0
        if settled:
            for e in range(E):
                g_last[e] = values[N_FRACTIONS - 1, e]
            return np.nan
    lo_t = t_old
    for e in range(E):
        g_lo[e], arm[e] = g_last[e], armed[e]
    for j in range(N_FRACTIONS):
        bad = first_nan(values[j])
        if bad >= 0:
            nan_at[0], nan_at[1] = points[j], bad
            return np.nan
        any_hit = False
        for e in range(E):
            hit[e] = arm[e] and crossed(directions[e], g_lo[e], values[j, e])
            any_hit = any_hit or hit[e]
        if any_hit:
            return locate(fns, tab, directions, lo_t, points[j], g_lo, values[j], hit, t_old, h, y_old, Q, k,
                          t_limit, ybuf, g, fired, times, idx)
        for e in range(E):
            if values[j, e] != 0:
                arm[e] = True          # a guard that was exactly zero is armed once it has left zero
                g_lo[e] = values[j, e]
        lo_t = points[j]
    for e in range(E):
        armed[e] = arm[e]
        g_last[e] = g_lo[e]
    return np.nan
