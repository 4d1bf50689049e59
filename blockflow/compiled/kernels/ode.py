"""The compiled ODE runs: one column, and a batch of columns each on its own steps.

Every explicit method of :mod:`blockflow.solvers.rk_methods` runs through
this one loop, its steps those of :mod:`.rk` (so those of scipy's solver of
the same method). A run records every accepted step or the times of
``t_eval`` (on the step's dense output), stops at the divergence bound at the
crossing (bisection on the dense output, as
:func:`blockflow.solvers.ode._crossing`), and evaluates the model at
``min(t, t_limit)``.

With state events (``directions.size > 0``) every accepted step's guards are
evaluated at :data:`~.ode_support.GUARD_FRACTIONS` of it on its dense output,
as :meth:`blockflow.solvers.hybrid.HybridRun._crossing` does; at the first
step where a guard crossed the run stops with :data:`EVENT`, leaving the step
(``event_step``: its start and end) and its dense coefficients (``dense_out``)
for the hybrid loop, which locates the crossing and fires the event.

A long run can go in slices (:func:`ode_start`, then :func:`ode_resume`
until it ends), each at most a budget of steps, so that the caller sees the
progress and a Ctrl-C between two: the state between two calls holds
everything the next step reads (time, state, the first-same-as-last
derivative, the proposed step, counters, the record's position), so the
steps and the record are those of one call (:func:`ode_column`) bit for bit.

Status codes: :data:`SUCCESS`, :data:`DIVERGED`, :data:`TOO_SMALL_STEP`,
:data:`STEP_LIMIT`, :data:`EVENT`; :data:`PAUSED` between slices.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .ode_support import (
    N_FRACTIONS,
    copy_into,
    copy_rows,
    copy_to_row,
    grow,
    guard_points,
    guard_scan,
    magnitude,
)
from .rk import _rhs, rk_advance, rk_dense, rk_initial_step, rk_value

SUCCESS, DIVERGED, TOO_SMALL_STEP, STEP_LIMIT, EVENT = 0, 1, 2, 3, 4
#: The status of a run whose budget of steps ran out first (:func:`ode_start`, :func:`ode_resume`).
PAUSED = -1
#: :func:`_run`'s status when the record's buffers are full (:func:`_steps` grows them and goes on).
FULL = -2
#: A budget no run reaches (:func:`ode_column`: one call).
UNBOUNDED = 2**62
#: The state's times (``fl``) and counters (``cnt``).
T_NOW, H_ABS, H_LAST, T_STOP = range(4)
N_FL = 4
NFEV, N_STEPS, N_REC, J_EVAL, STATUS = range(5)
N_CNT = 5
#: Bisection steps for the divergence crossing (as blockflow.solvers.ode._crossing).
CROSSING_STEPS = 60


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def crossing(tab, t_old, t_new, h, y_old, Q, bound, out):
    """The first time in ``(t_old, t_new]`` where max |y| reaches ``bound`` on the dense output.

    Bisection (60 halvings at most, until the interval is below
    ``1e-12 max(1, |t|)``; NaN counts as past the bound); ``out`` gets the
    state there.
    """
    lo, hi = t_old, t_new
    for _ in range(CROSSING_STEPS):
        mid = 0.5 * (lo + hi)
        rk_value(tab, t_old, h, y_old, Q, mid, out)
        if magnitude(out) < bound:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, abs(hi)):
            break
    rk_value(tab, t_old, h, y_old, Q, hi, out)
    return hi


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _start(t0, y, t_eval, record_steps, n):
    """The record's buffers with what is due at ``t0``: ``(ts, ys, n_rec, j)``."""
    cap = 64 if record_steps else max(t_eval.size, 1)
    ts = np.empty(cap)
    ys = np.empty((cap, n))
    n_rec = 0
    j = 0                                   # next time of t_eval to record
    if record_steps:
        ts[0] = t0
        copy_into(ys[0], y)
        n_rec = 1
    else:
        while j < t_eval.size and t_eval[j] <= t0:
            ts[n_rec] = t_eval[j]
            copy_into(ys[n_rec], y)
            n_rec += 1
            j += 1
    return ts, ys, n_rec, j


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _open(fns, tab, t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps, t_limit):
    """The run's state at ``t0`` (:func:`ode_start`): ``(ts, ys, yf, fl, cnt)``."""
    n = x0.size
    yf = np.empty((3, n))                   # y, f (first same as last), the state where the run stopped
    copy_into(yf[0], x0)
    _rhs(fns, t0, yf[0], k, yf[1], t_limit)
    nfev = 1
    if first_step > 0.0:
        h_abs = first_step
    else:
        h_abs, extra = rk_initial_step(fns, tab, t0, yf[0], yf[1], k, t_limit, rtol, atol, max_step, 1.0, t1)
        nfev += extra
    ts, ys, n_rec, j = _start(t0, x0, t_eval, record_steps, n)
    fl = np.empty(N_FL)
    fl[T_NOW], fl[H_ABS], fl[H_LAST], fl[T_STOP] = t0, h_abs, 0.0, t1
    cnt = np.zeros(N_CNT, dtype=np.int64)
    cnt[NFEV], cnt[N_REC], cnt[J_EVAL], cnt[STATUS] = nfev, n_rec, j, PAUSED
    return ts, ys, yf, fl, cnt


# Inlined where it is called: as a function of its own the loop ran ~30 % slower on S4 (measured).
@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _steps(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps, directions, armed,
           g_last, dense_out, event_step, ts, ys, yf, fl, cnt, budget):
    """At most ``budget`` accepted steps of the run whose state is ``(ts, ys, yf, fl, cnt)``: ``(ts, ys)``
    (the record's buffers, grown), the rest updated in place; ``cnt[STATUS]`` stays :data:`PAUSED` when
    the budget ran out before the run ended. Everything a step reads from the last is in the state, so a
    run in slices takes exactly the steps of a run in one.

    The steps are :func:`_run`'s, which allocates nothing (so it is compiled without reference counting,
    which cost about a third of S3's time): it stops when the record is full, and the buffers grow here."""
    n = yf.shape[1]
    n_guards = directions.size
    K = np.empty((tab.n_rows, n))
    Q = np.empty((tab.n_dense, n))
    work = np.empty((3, n))                             # y_new, f_new, the state at a divergence crossing
    points = np.empty(N_FRACTIONS)                      # the guards' points of a step, and the states there
    Y = np.empty((N_FRACTIONS, n))
    values = np.empty((N_FRACTIONS, n_guards))
    arm = np.empty(n_guards, dtype=np.bool_)            # guard_scan's scratch
    low = np.empty(n_guards)
    while True:
        budget -= _run(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps,
                       directions, armed, g_last, dense_out, event_step, ts, ys, yf, fl, cnt, budget, K, Q, work,
                       points, Y, values, arm, low)
        if cnt[STATUS] != FULL:
            return ts, ys
        cnt[STATUS] = PAUSED
        ts, ys = grow(ts, ys, ts.size + 1)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _run(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps, directions, armed,
         g_last, dense_out, event_step, ts, ys, yf, fl, cnt, budget, K, Q, work, points, Y, values, arm, low):
    """:func:`_steps`' loop in the buffers it was given: the number of steps taken; ``cnt[STATUS]`` is
    :data:`FULL` when it stopped for room in the record (``record_steps``), before the step that needed it."""
    y, f, x_stop = yf[0], yf[1], yf[2]
    y_new, f_new, point = work[0], work[1], work[2]
    n_guards = directions.size
    t, h_abs, h_last = fl[T_NOW], fl[H_ABS], fl[H_LAST]
    nfev, n_steps, n_rec, j = cnt[NFEV], cnt[N_STEPS], cnt[N_REC], cnt[J_EVAL]
    status = SUCCESS
    t_stop = t1
    done = 0
    while t < t1:
        if done >= budget:
            status = PAUSED
            break
        if record_steps and n_rec == ts.size:
            status = FULL
            break
        if n_steps >= max_steps:
            status, t_stop = STEP_LIMIT, t
            break
        ok, t_new, h, h_abs, used = rk_advance(fns, tab, t, y, f, h_abs, t1, max_step, k, t_limit, rtol, atol, K,
                                               y_new, f_new)
        nfev += used
        if not ok:
            status, t_stop = TOO_SMALL_STEP, t
            break
        n_steps += 1
        done += 1
        h_last = h
        dense = False
        if n_guards > 0:                    # the hybrid loop reads every step's dense output for its guards
            rk_dense(fns, tab, t, h, y, y_new, k, t_limit, K, Q)
            nfev += tab.n_extra
            dense = True
            guard_points(t, t_new, points)
            for jj in range(N_FRACTIONS):
                rk_value(tab, t, h, y, Q, points[jj], Y[jj])
            if guard_scan(fns[2], points, Y, values, k, t_limit, directions, armed, g_last, arm, low):
                status, t_stop = EVENT, t
                copy_rows(dense_out, Q, Q.shape[0])
                event_step[0], event_step[1] = t, t_new
                break
        diverged = not magnitude(y_new) < bound
        t_rec = t_new
        # DOP853's extra stages cost evaluations: only for a step whose dense output is read.
        if not dense and (diverged or (not record_steps and j < t_eval.size and t_eval[j] <= t_new)):
            rk_dense(fns, tab, t, h, y, y_new, k, t_limit, K, Q)
            nfev += tab.n_extra
        if diverged:
            t_rec = crossing(tab, t, t_new, h, y, Q, bound, point)
        if record_steps:
            ts[n_rec] = t_rec
            copy_to_row(ys, n_rec, point if diverged else y_new)
            n_rec += 1
        else:
            while j < t_eval.size and t_eval[j] <= t_rec:
                rk_value(tab, t, h, y, Q, t_eval[j], ys[n_rec])
                ts[n_rec] = t_eval[j]
                n_rec += 1
                j += 1
        if diverged:
            status, t_stop = DIVERGED, t_rec
            copy_into(x_stop, point)
            break
        t = t_new
        copy_into(y, y_new)
        copy_into(f, f_new)
    if status != DIVERGED:
        copy_into(x_stop, y)
    paused = status == PAUSED or status == FULL
    fl[T_NOW], fl[H_ABS], fl[H_LAST], fl[T_STOP] = t, h_abs, h_last, t if paused else t_stop
    cnt[NFEV], cnt[N_STEPS], cnt[N_REC], cnt[J_EVAL], cnt[STATUS] = nfev, n_steps, n_rec, j, status
    return done


@njit(cache=True, error_model="numpy")
def ode_start(fns, tab, t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps, bound, t_limit,
              max_steps, budget):
    """A run without events (the arguments of :func:`ode_column`) for at most ``budget`` steps.

    Returns
    -------
    tuple
        The run's state ``(ts, ys, yf, fl, cnt)``: the record's buffers
        (rows ``[:cnt[N_REC]]``), ``yf`` ``(3, n)`` the state, its derivative
        and the state where the run stopped, ``fl`` and ``cnt`` the times and
        counters (:data:`T_NOW` ..., :data:`NFEV` ...). ``cnt[STATUS]`` is
        :data:`PAUSED` when the budget ran out first: :func:`ode_resume`
        goes on from there.
    """
    ts, ys, yf, fl, cnt = _open(fns, tab, t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps,
                                t_limit)
    return ode_resume(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps, ts, ys,
                      yf, fl, cnt, budget)


@njit(cache=True, error_model="numpy")
def ode_resume(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps, ts, ys, yf,
               fl, cnt, budget):
    """At most ``budget`` more steps of the run whose state :func:`ode_start` returned: its new state."""
    n = yf.shape[1]
    ts, ys = _steps(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps,
                    np.zeros(0), np.zeros(0, dtype=np.bool_), np.zeros(0), np.empty((tab.n_dense, n)), np.empty(2),
                    ts, ys, yf, fl, cnt, budget)
    return ts, ys, yf, fl, cnt


@njit(cache=True, error_model="numpy")
def ode_column(fns, tab, t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps, bound, t_limit,
               max_steps, directions, armed, g_last, dense_out, event_step):
    """One run of the method ``tab`` from ``(t0, x0)`` to ``t1`` (see the module docstring), in one call.

    Parameters
    ----------
    fns : ndarray
        int64 addresses: the model's ``rhs``, ``drift_diffusion`` (unused here, may be 0) and (with
        events) ``guards``, in that order (:mod:`blockflow.compiled.kernels`).
    tab : RKTables
        The method (:func:`.rk.rk_tables`).
    t0, t1 : float
        The span (``t1 > t0``).
    x0, k : ndarray
        The initial state and the model's values.
    rtol : float
    atol : ndarray
        ``(n,)``.
    max_step, first_step : float
        ``first_step <= 0``: scipy's initial step.
    t_eval : ndarray
        The times recorded when ``record_steps`` is False.
    record_steps : bool
        Record every accepted step.
    bound : float
        The divergence bound on max |x|.
    t_limit : float
        The model is evaluated at ``min(t, t_limit)``.
    max_steps : int
        The most steps; a run that needs more stops with ``STEP_LIMIT``.
    directions, armed, g_last : ndarray
        ``(n_guards,)`` the events' directions, arming and last nonzero
        guards, updated step by step (:func:`.ode_support.guard_scan`).
    dense_out, event_step : ndarray
        ``(tab.n_dense, n)`` and ``(2,)``: the dense coefficients and
        ``(t_old, t_new)`` of a step that stops with ``EVENT``.

    Returns
    -------
    tuple
        ``(ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, h_last)``:
        rows ``[:n_rec]`` of ``ts`` / ``ys`` are the record; ``x_stop`` the
        state at ``t_stop``; ``h_last`` the last accepted step (the next
        segment's first step after a breakpoint).
    """
    ts, ys, yf, fl, cnt = _open(fns, tab, t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps,
                                t_limit)
    ts, ys = _steps(fns, tab, t1, k, rtol, atol, max_step, t_eval, record_steps, bound, t_limit, max_steps,
                    directions, armed, g_last, dense_out, event_step, ts, ys, yf, fl, cnt, UNBOUNDED)
    return (ts, ys, cnt[N_REC], cnt[STATUS], fl[T_STOP], yf[2].copy(), cnt[NFEV], cnt[N_STEPS], fl[H_LAST])


@njit(cache=True, parallel=True, error_model="numpy")
def ode_batch_start(fns, tab, t0, t1, X0, K, rtol, atol, max_step, first_step, t_eval, bound, t_limit, max_steps,
                    budget):
    """A batch (the arguments of :func:`ode_batch`) for at most ``budget`` steps of each column.

    Returns
    -------
    tuple
        The batch's state ``(TS, YS, YF, FL, CNT)``: row ``b`` of each is
        column ``b``'s state of :func:`ode_start` (``YS`` ``(B, len(t_eval),
        n)``, NaN where nothing is recorded yet). A column whose
        ``CNT[b, STATUS]`` is :data:`PAUSED` goes on in
        :func:`ode_batch_resume`; each column takes the steps of its run in one
        call whatever the budgets.
    """
    B, n = X0.shape
    m = t_eval.size
    TS = np.empty((B, m))
    YS = np.full((B, m, n), np.nan)
    YF = np.empty((B, 3, n))
    FL = np.empty((B, N_FL))
    CNT = np.empty((B, N_CNT), dtype=np.int64)
    for b in prange(B):
        ts, ys, yf, fl, cnt = _open(fns, tab, t0, t1, X0[b], K[b], rtol, atol, max_step, first_step, t_eval, m < 0,
                                    t_limit)
        r = cnt[N_REC]
        TS[b, :r] = ts[:r]
        copy_rows(YS[b], ys, r)
        YF[b], FL[b], CNT[b] = yf, fl, cnt
    ode_batch_resume(fns, tab, t1, K, rtol, atol, max_step, t_eval, bound, t_limit, max_steps, TS, YS, YF, FL, CNT,
                     budget)
    return TS, YS, YF, FL, CNT


@njit(cache=True, parallel=True, error_model="numpy")
def ode_batch_resume(fns, tab, t1, K, rtol, atol, max_step, t_eval, bound, t_limit, max_steps, TS, YS, YF, FL, CNT,
                     budget):
    """At most ``budget`` more steps of every paused column of the batch state ``(TS, YS, YF, FL, CNT)``
    (:func:`ode_batch_start`), in parallel, updated in place: its state."""
    for b in prange(CNT.shape[0]):
        if CNT[b, STATUS] == PAUSED:
            # m < 0 is False, typed as a bool; the views are the types of a single run's state (no second kernel)
            ode_resume(fns, tab, t1, K[b], rtol, atol, max_step, t_eval, t_eval.size < 0, bound, t_limit, max_steps,
                       TS[b], YS[b], YF[b], FL[b], CNT[b], budget)
    return TS, YS, YF, FL, CNT


@njit(cache=True, error_model="numpy")
def ode_batch(fns, tab, t0, t1, X0, K, rtol, atol, max_step, first_step, t_eval, bound, t_limit, max_steps):
    """Every column ``b`` (initial state ``X0[b]``, values ``K[b]``) on its own steps, in parallel, in one call
    (:func:`ode_batch_start` with no limit on the steps).

    Returns ``(YS, n_rec, status, t_stop, X_stop, nfev, n_steps)``; ``YS`` is
    ``(B, len(t_eval), n)``, NaN after a column stopped; ``X_stop`` ``(B, n)``
    each column's state where it stopped.
    """
    TS, YS, YF, FL, CNT = ode_batch_start(fns, tab, t0, t1, X0, K, rtol, atol, max_step, first_step, t_eval, bound,
                                          t_limit, max_steps, UNBOUNDED)
    return (YS, CNT[:, N_REC].copy(), CNT[:, STATUS].copy(), FL[:, T_STOP].copy(), YF[:, 2].copy(),
            CNT[:, NFEV].copy(), CNT[:, N_STEPS].copy())
