"""What every compiled ODE loop does besides stepping: guard scans, copies, the record's buffers.

Not method-specific, so the one explicit Runge–Kutta loop
(:mod:`.rk`) and the hybrid driver share them. Guards are the model's
``guards`` function, called by address (:func:`.calls.call4`); the logic
is that of :meth:`blockflow.solvers.hybrid.HybridRun._crossing` (the same
points of each step, arming and directions).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .calls import call4

#: Where the guards are checked in each step, as fractions of it (blockflow.solvers.hybrid.GUARD_FRACTIONS).
GUARD_FRACTIONS = (1e-3, 3e-3, 1e-2, 3e-2, 1 / 10, 2 / 10, 3 / 10, 4 / 10, 5 / 10, 6 / 10, 7 / 10, 8 / 10, 9 / 10,
                   10 / 10)
N_FRACTIONS = 14

@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False, inline="always")
def _rhs(fns, t, y, k, dy, t_limit):
    """The model's derivative (``fns[0]``, by address) at ``min(t, t_limit)`` into ``dy``."""
    call4(fns[0], t if t < t_limit else t_limit, y, k, dy)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def dop853_norm(h, s5, s3, n):
    """DOP853's error norm from the sums of squares ``s5``, ``s3`` of its two scaled estimates
    (``DOP853._estimate_error_norm``: scipy squares ``np.linalg.norm``, the square root squared)."""
    r5 = math.sqrt(s5)
    r3 = math.sqrt(s3)
    err5_2 = r5 * r5
    err3_2 = r3 * r3
    if err5_2 == 0.0 and err3_2 == 0.0:
        return 0.0
    return abs(h) * err5_2 / math.sqrt((err5_2 + 0.01 * err3_2) * n)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def copy_into(dst, src):
    """``dst[:] = src`` for 1-D arrays, as a loop (a slice assignment costs seconds of compile time)."""
    for i in range(dst.size):
        dst[i] = src[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def copy_to_row(dst, r, src):
    """``dst[r, :] = src`` for a 2-D ``dst``, as a loop (no view of the row: in a loop that allocates, a view
    costs reference counting)."""
    for c in range(src.size):
        dst[r, c] = src[c]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def copy_rows(dst, src, rows):
    """``dst[:rows] = src[:rows]`` for 2-D arrays, as a loop."""
    for r in range(rows):
        for c in range(src.shape[1]):
            dst[r, c] = src[r, c]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def guard_points(t_old, t_new, points):
    """Write the times where a step's guards are checked into ``points`` (the last one ``t_new`` itself)."""
    for j in range(N_FRACTIONS):
        points[j] = t_old + (t_new - t_old) * GUARD_FRACTIONS[j]
    points[N_FRACTIONS - 1] = t_new


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _crossed(direction, ga, gb):
    """A guard went from ``ga`` (nonzero) to the other side of zero, or onto it, in its direction."""
    rising = ga < 0 and gb >= 0
    falling = ga > 0 and gb <= 0
    return rising if direction > 0 else falling if direction < 0 else (rising or falling)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def guard_scan(guards, points, Y, values, k, t_limit, directions, armed, g_last, arm, lo):
    """Whether a guard crossed in the step whose states at ``points`` are ``Y`` (the logic of
    ``HybridRun._crossing``; ``guards`` the address of the model's guards, ``values``
    ``(N_FRACTIONS, n_guards)`` scratch for them, ``arm`` and ``lo`` ``(n_guards,)`` scratch for the
    arming: it allocates nothing); without a crossing, ``armed`` and ``g_last`` move to the step's end."""
    G = directions.size
    for j in range(N_FRACTIONS):
        tp = points[j]
        call4(guards, tp if tp < t_limit else t_limit, Y[j], k, values[j])
    every = True
    for e in range(G):
        every = every and armed[e]
    if every:
        for j in range(N_FRACTIONS):
            for e in range(G):
                before = g_last[e] if j == 0 else values[j - 1, e]
                if _crossed(directions[e], before, values[j, e]):
                    return True
        settled = True
        for e in range(G):
            settled = settled and values[N_FRACTIONS - 1, e] != 0
        if settled:
            copy_into(g_last, values[N_FRACTIONS - 1])
            return False
    copy_into(arm, armed)
    copy_into(lo, g_last)
    for j in range(N_FRACTIONS):
        for e in range(G):
            if arm[e] and _crossed(directions[e], lo[e], values[j, e]):
                return True
        for e in range(G):
            if values[j, e] != 0:
                arm[e] = True           # a guard that was exactly zero is armed once it has left zero
                lo[e] = values[j, e]
    copy_into(armed, arm)
    copy_into(g_last, lo)
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def magnitude(y):
    """max |y| (NaN when some element is NaN)."""
    m = 0.0
    for i in range(y.size):
        a = abs(y[i])
        if a != a:
            return a
        if a > m:
            m = a
    return m


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def grow(ts, ys, need):
    """The record's buffers with room for ``need`` rows (doubled)."""
    if need <= ts.size:
        return ts, ys
    cap = max(2 * ts.size, need)
    ts2 = np.empty(cap)
    ys2 = np.empty((cap, ys.shape[1]))
    copy_into(ts2[:ts.size], ts)
    copy_rows(ys2, ys, ts.size)
    return ts2, ys2


