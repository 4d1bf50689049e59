"""Dormand–Prince 5(4) in compiled code, step for step scipy's ``RK45``.

The same tableau, initial step (:func:`initial_step`, Hairer–Nørsett–Wanner
II.4 as ``scipy.integrate._ivp.common.select_initial_step``), RMS error norm
on ``scale = atol + max(|y|, |y_new|) rtol``, step control (safety 0.9,
factors in [0.2, 10], no growth right after a rejection), clipping of the
last step to ``t1``, first-same-as-last, and the quartic dense output with
scipy's coefficients ``P``. So a run takes the steps of ``solve_ivp``'s
RK45 on the same right-hand side (the sums here run in tableau order,
where numpy's ``dot`` may round differently in the last bit).

A run records every accepted step or the times of ``t_eval``, stops at the
divergence bound at the crossing (bisection on the step's dense output, as
:func:`blockflow.solvers.ode._crossing`), and evaluates the model at
``min(t, t_limit)`` (a segment that ends at a breakpoint ``t_b`` sees its
blocks before the jump, at ``nextafter(t_b, -inf)``).

With state events (``N_GUARDS > 0``) every accepted step's guards are
evaluated at :data:`GUARD_FRACTIONS` of it on its dense output, exactly as
:meth:`blockflow.solvers.hybrid.HybridRun._crossing` does (the same
points, arming and directions); at the first step where a guard crossed
the run stops with :data:`EVENT`, leaving the step (``event_step``: its
start and end) and its dense coefficients (``dense_out``) for the hybrid
loop, which locates the crossing and fires the event.

Status codes: :data:`SUCCESS`, :data:`DIVERGED`, :data:`TOO_SMALL_STEP`,
:data:`STEP_LIMIT`, :data:`EVENT`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ._model import N_GUARDS, guards, rhs  # <generated>

SUCCESS, DIVERGED, TOO_SMALL_STEP, STEP_LIMIT, EVENT = 0, 1, 2, 3, 4
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0

# The tableau as plain numbers (numba writes each in as a constant; arrays built from tuples cost
# seconds of compile time). Values are scipy's RK45 coefficients.
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40
P12, P13, P14 = -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432
P32, P33, P34 = 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799
P42, P43, P44 = -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072
P52, P53, P54 = 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632
P62, P63, P64 = -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844
P72, P73, P74 = 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423
#: Bisection steps for the divergence crossing (as blockflow.solvers.ode._crossing).
CROSSING_STEPS = 60
#: Where the guards are checked in each step, as fractions of it (blockflow.solvers.hybrid.GUARD_FRACTIONS).
GUARD_FRACTIONS = (1e-3, 3e-3, 1e-2, 3e-2, 1 / 10, 2 / 10, 3 / 10, 4 / 10, 5 / 10, 6 / 10, 7 / 10, 8 / 10, 9 / 10,
                   10 / 10)
N_FRACTIONS = 14


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def copy_into(dst, src):
    """``dst[:] = src`` for 1-D arrays, as a loop (a slice assignment costs seconds of compile time)."""
    for i in range(dst.size):
        dst[i] = src[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def copy_rows(dst, src, rows):
    """``dst[:rows] = src[:rows]`` for 2-D arrays, as a loop."""
    for r in range(rows):
        for c in range(src.shape[1]):
            dst[r, c] = src[r, c]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def guard_points(t_old, t_new, points):
    """Write the times where a step's guards are checked into ``points`` (the last one ``t_new`` itself)."""
    for j in range(N_FRACTIONS):
        points[j] = t_old + (t_new - t_old) * GUARD_FRACTIONS[j]
    points[N_FRACTIONS - 1] = t_new


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _crossed(direction, ga, gb):
    """A guard went from ``ga`` (nonzero) to the other side of zero, or onto it, in its direction."""
    rising = ga < 0 and gb >= 0
    falling = ga > 0 and gb <= 0
    return rising if direction > 0 else falling if direction < 0 else (rising or falling)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def guard_scan(points, Y, values, k, t_limit, directions, armed, g_last):
    """Whether a guard crossed in the step whose states at ``points`` are ``Y`` (the logic of
    ``HybridRun._crossing``; ``values`` ``(N_FRACTIONS, N_GUARDS)`` is scratch for the guards); without
    a crossing, ``armed`` and ``g_last`` move to the step's end."""
    G = directions.size
    for j in range(N_FRACTIONS):
        tp = points[j]
        guards(tp if tp < t_limit else t_limit, Y[j], k, values[j])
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
    arm = armed.copy()
    lo = g_last.copy()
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


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def ode_evaluate(t, x, k, dx, t_limit):
    """The model's derivative at ``min(t, t_limit)``."""
    rhs(t if t < t_limit else t_limit, x, k, dx)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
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
def initial_step(t0, y0, t1, max_step, f0, order, rtol, atol, k, t_limit):
    """scipy's ``select_initial_step``; returns ``(h, nfev)``."""
    n = y0.size
    span = abs(t1 - t0)
    if span == 0.0:
        return 0.0, 0
    s0 = s1 = 0.0
    for i in range(n):
        scale = atol[i] + abs(y0[i]) * rtol
        s0 += (y0[i] / scale) ** 2
        s1 += (f0[i] / scale) ** 2
    d0 = math.sqrt(s0) / math.sqrt(n)
    d1 = math.sqrt(s1) / math.sqrt(n)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    h0 = min(h0, span)
    y1 = np.empty(n)
    for i in range(n):
        y1[i] = y0[i] + h0 * f0[i]
    f1 = np.empty(n)
    ode_evaluate(t0 + h0, y1, k, f1, t_limit)
    s2 = 0.0
    for i in range(n):
        scale = atol[i] + abs(y0[i]) * rtol
        s2 += ((f1[i] - f0[i]) / scale) ** 2
    d2 = math.sqrt(s2) / math.sqrt(n) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / (order + 1))
    return min(100 * h0, h1, span, max_step), 1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _stages(t, y, f, h, k, K, y_new, ys, t_limit):
    """One Dormand–Prince step from ``(t, y)`` with ``f = y'(t)``: ``K`` rows 0..6, ``y_new``
    (``ys`` is scratch for the stages' states).

    Each sum runs in tableau order, as scipy's ``np.dot(K[:s].T, a[:s]) * h``.
    """
    n = y.size
    copy_into(K[0], f)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A21) * h
    ode_evaluate(t + C2 * h, ys, k, K[1], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A31 + K[1, i] * A32) * h
    ode_evaluate(t + C3 * h, ys, k, K[2], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A41 + K[1, i] * A42 + K[2, i] * A43) * h
    ode_evaluate(t + C4 * h, ys, k, K[3], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A51 + K[1, i] * A52 + K[2, i] * A53 + K[3, i] * A54) * h
    ode_evaluate(t + C5 * h, ys, k, K[4], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A61 + K[1, i] * A62 + K[2, i] * A63 + K[3, i] * A64 + K[4, i] * A65) * h
    ode_evaluate(t + h, ys, k, K[5], t_limit)
    for i in range(n):
        y_new[i] = y[i] + h * (K[0, i] * B1 + K[2, i] * B3 + K[3, i] * B4 + K[4, i] * B5 + K[5, i] * B6)
    ode_evaluate(t + h, y_new, k, K[6], t_limit)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _error_norm(K, h, y, y_new, rtol, atol):
    """scipy's RK45 error norm: ``rms(h K^T E / scale)``."""
    n = y.size
    s = 0.0
    for i in range(n):
        err = K[0, i] * E1 + K[2, i] * E3 + K[3, i] * E4 + K[4, i] * E5 + K[5, i] * E6 + K[6, i] * E7
        scale = atol[i] + max(abs(y[i]), abs(y_new[i])) * rtol
        e = err * h / scale
        s += e * e
    return math.sqrt(s) / math.sqrt(n)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dense_coefficients(K, Q):
    """``Q = K^T P``, the dense output's coefficients ``(n, 4)`` (row 2 of P is zero)."""
    for i in range(K.shape[1]):
        Q[i, 0] = K[0, i]
        Q[i, 1] = K[0, i] * P12 + K[2, i] * P32 + K[3, i] * P42 + K[4, i] * P52 + K[5, i] * P62 + K[6, i] * P72
        Q[i, 2] = K[0, i] * P13 + K[2, i] * P33 + K[3, i] * P43 + K[4, i] * P53 + K[5, i] * P63 + K[6, i] * P73
        Q[i, 3] = K[0, i] * P14 + K[2, i] * P34 + K[3, i] * P44 + K[4, i] * P54 + K[5, i] * P64 + K[6, i] * P74


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dense_value(t_old, h, y_old, Q, t, out):
    """The dense output at ``t``: ``y_old + h Q [x, x^2, x^3, x^4]``, ``x = (t - t_old) / h``."""
    x = (t - t_old) / h
    p1 = x
    p2 = p1 * x
    p3 = p2 * x
    p4 = p3 * x
    for i in range(y_old.size):
        out[i] = y_old[i] + h * (Q[i, 0] * p1 + Q[i, 1] * p2 + Q[i, 2] * p3 + Q[i, 3] * p4)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def crossing(t_old, t_new, h, y_old, Q, bound, out):
    """The first time in ``(t_old, t_new]`` where max |y| reaches ``bound`` on the dense output."""
    lo, hi = t_old, t_new
    for _ in range(CROSSING_STEPS):
        mid = 0.5 * (lo + hi)
        dense_value(t_old, h, y_old, Q, mid, out)
        if magnitude(out) < bound:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, abs(hi)):
            break
    dense_value(t_old, h, y_old, Q, hi, out)
    return hi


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


@njit(cache=True, error_model="numpy")
def dopri5_column(t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps, bound, t_limit,
                  max_steps, directions, armed, g_last, dense_out, event_step):
    """One run of RK45 from ``(t0, x0)`` to ``t1`` (see the module docstring).

    Returns ``(ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, h_last)``:
    rows ``[:n_rec]`` of ``ts`` / ``ys`` are the record; ``h_last`` is the
    last accepted step (the next segment's first step after a breakpoint).
    ``directions``, ``armed``, ``g_last`` ``(N_GUARDS,)`` are the events'
    directions, arming and last nonzero guards (updated step by step);
    ``dense_out`` ``(n, 4)`` and ``event_step`` ``(2,)`` receive the dense
    coefficients and ``(t_old, t_new)`` of a step that stops on an event.
    """
    n = x0.size
    y = x0.copy()
    f = np.empty(n)
    ode_evaluate(t0, y, k, f, t_limit)
    nfev = 1
    if first_step > 0.0:
        h_abs = first_step
    else:
        h_abs, extra = initial_step(t0, y, t1, max_step, f, 4, rtol, atol, k, t_limit)
        nfev += extra
    cap = 64 if record_steps else max(t_eval.size, 1)
    ts = np.empty(cap)
    ys = np.empty((cap, n))
    n_rec = 0
    j = 0                                   # next time of t_eval to record
    if record_steps:
        ts[0] = t0
        ys[0] = y
        n_rec = 1
    else:
        while j < t_eval.size and t_eval[j] <= t0:
            ts[n_rec] = t_eval[j]
            copy_into(ys[n_rec], y)
            n_rec += 1
            j += 1
    K = np.empty((7, n))
    Q = np.empty((n, 4))
    y_new = np.empty(n)
    point = np.empty(n)
    points = np.empty(N_FRACTIONS)                      # the guards' points of a step, and the states there
    Y = np.empty((N_FRACTIONS, n))
    values = np.empty((N_FRACTIONS, N_GUARDS))
    t = t0
    attempts = 0
    n_steps = 0
    status = SUCCESS
    t_stop = t1
    x_stop = y.copy()
    h_last = 0.0
    exponent = -1.0 / 5.0
    while t < t1:
        attempts += 1
        if attempts > max_steps:
            status, t_stop = STEP_LIMIT, t
            copy_into(x_stop, y)
            break
        min_step = 10 * abs(np.nextafter(t, np.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        accepted = False
        rejected = False
        failed = False
        h = 0.0
        t_new = t
        while not accepted:
            if not h_abs >= min_step:         # also a NaN step (scipy would loop on it for ever)
                failed = True
                break
            t_new = t + h_abs
            if t_new - t1 > 0:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            _stages(t, y, f, h, k, K, y_new, point, t_limit)
            nfev += 6
            err = _error_norm(K, h, y, y_new, rtol, atol)
            if err < 1:
                if err == 0:
                    factor = MAX_FACTOR
                else:
                    factor = SAFETY * err ** exponent
                    if not factor < MAX_FACTOR:
                        factor = MAX_FACTOR
                if rejected and not factor < 1.0:
                    factor = 1.0
                h_abs *= factor
                accepted = True
            else:
                factor = SAFETY * err ** exponent
                if not factor > MIN_FACTOR:           # also for NaN, as Python's max(0.2, nan)
                    factor = MIN_FACTOR
                h_abs *= factor
                rejected = True
        if failed:
            status, t_stop = TOO_SMALL_STEP, t
            copy_into(x_stop, y)
            break
        n_steps += 1
        h_last = h
        if N_GUARDS > 0:
            dense_coefficients(K, Q)
            guard_points(t, t_new, points)
            for jj in range(N_FRACTIONS):
                dense_value(t, h, y, Q, points[jj], Y[jj])
            if guard_scan(points, Y, values, k, t_limit, directions, armed, g_last):
                status, t_stop = EVENT, t
                copy_into(x_stop, y)
                copy_rows(dense_out, Q, Q.shape[0])
                event_step[0], event_step[1] = t, t_new
                break
        diverged = not magnitude(y_new) < bound
        t_rec = t_new
        if diverged or not record_steps:
            dense_coefficients(K, Q)
        if diverged:
            t_rec = crossing(t, t_new, h, y, Q, bound, point)
        if record_steps:
            ts, ys = grow(ts, ys, n_rec + 1)
            ts[n_rec] = t_rec
            copy_into(ys[n_rec], point if diverged else y_new)
            n_rec += 1
        else:
            while j < t_eval.size and t_eval[j] <= t_rec:
                dense_value(t, h, y, Q, t_eval[j], ys[n_rec])
                ts[n_rec] = t_eval[j]
                n_rec += 1
                j += 1
        if diverged:
            status, t_stop = DIVERGED, t_rec
            copy_into(x_stop, point)
            break
        t = t_new
        copy_into(y, y_new)
        copy_into(f, K[6])
    if status == SUCCESS:
        copy_into(x_stop, y)
    return ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, h_last


@njit(cache=True, parallel=True, error_model="numpy")
def dopri5_batch(t0, t1, X0, K, rtol, atol, max_step, first_step, t_eval, bound, t_limit, max_steps):
    """Every column ``b`` (initial state ``X0[b]``, values ``K[b]``) on its own RK45 steps, in parallel.

    Returns ``(YS, n_rec, status, t_stop, X_stop, nfev, n_steps)``; ``YS`` is
    ``(B, len(t_eval), n)``, NaN after a column stopped; ``X_stop`` ``(B, n)``
    each column's state where it stopped.
    """
    B, n = X0.shape
    m = t_eval.size
    YS = np.full((B, m, n), np.nan)
    n_rec = np.zeros(B, dtype=np.int64)
    status = np.zeros(B, dtype=np.int64)
    t_stop = np.zeros(B)
    X_stop = np.empty((B, n))
    nfev = np.zeros(B, dtype=np.int64)
    n_steps = np.zeros(B, dtype=np.int64)
    for b in prange(B):
        # m < 0 is False, typed as a bool (a literal False would compile a second column kernel)
        out = dopri5_column(t0, t1, X0[b], K[b], rtol, atol, max_step, first_step, t_eval, m < 0, bound,
                            t_limit, max_steps, np.zeros(0), np.zeros(0, dtype=np.bool_), np.zeros(0),
                            np.empty((n, 4)), np.empty(2))
        r = out[2]
        copy_rows(YS[b], out[1], r)
        copy_into(X_stop[b], out[5])
        n_rec[b], status[b], t_stop[b], nfev[b], n_steps[b] = r, out[3], out[4], out[6], out[7]
    return YS, n_rec, status, t_stop, X_stop, nfev, n_steps
