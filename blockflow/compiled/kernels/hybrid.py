"""The compiled hybrid driver: a whole hybrid ODE run, instants included, in one kernel call per column.

The loop of :class:`blockflow.solvers.hybrid.HybridRun` (the reference,
whose docstring and ``docs/hybrid.md`` give the semantics) for one column:
segments between instants integrated by the explicit RK step of
:mod:`.rk` (a new solver at every instant: ``f`` evaluated afresh,
the first step the last accepted one cut to the segment, or scipy's
initial step after an event), the blocks seen before the segment's end
(``t_limit = nextafter(t_b, -inf)``); guards scanned and crossings located
on each step's dense output (:mod:`.hybrid_events`); and every instant --
the start, a sample hit (the clock from integer counters), a breakpoint or
``tstops`` time, an event -- processed in the reference's order
(:func:`.hybrid_instants.instant`): events, ``on_restart``, the hits (held
outputs ``y[k]``, then updates ``x[k+1]``), ``on_restart`` again.

The model comes in as addresses and tables, never as globals, so this
compiles once per machine (:mod:`.calls`)::

    m = (fns, xmap, hslots, leaves, restarts, sampled, sgroup, events, directions, periods, offsets, gx)

* ``fns`` ``[rhs, drift_diffusion, guards]`` (int64 addresses, as :mod:`.rk` reads them);
* ``xmap`` ``(n_states,)``: state element ``i`` is ``y[xmap[i]]`` (continuous)
  or ``k[-xmap[i] - 1]`` (a discrete state: a place of ``k``);
* ``hslots`` ``(n_held,)``: the places of the held outputs in ``k``;
* ``leaves`` ``(L, 9)``: per instant leaf its first state element, number
  of states, input width, the addresses of ``inputs_``, ``update_``,
  ``on_restart_``, ``live_`` (0 where none), its first held element and
  their number (columns :data:`.hybrid_instants.X_START` ...);
* ``restarts``, ``sampled``: rows of ``leaves`` in the graph's order;
  ``sgroup`` each sampled leaf's rate;
* ``events`` ``(E, 3)``: leaf row, ``on_event`` address, terminal; ``directions`` ``(E,)``;
* ``periods``, ``offsets`` ``(G,)``: the rates; their integer counters ``gk`` are an argument;
* ``gx``: the continuous states the guards read (:attr:`.writer.ModelCode.guard_states`), the only
  ones interpolated at a step's guard points.

``tab`` is the method's tables (:func:`.rk.rk_tables`: RK23, RK45, DOP853). Recording is the
reference's ``_Recorder``: without ``t_eval`` every step and, where
something jumped at an instant, both sides; with ``t_eval``
right-continuous at jumps. Rows are ``[x; h]``.

A long run goes in slices (:func:`hybrid_start`, :func:`hybrid_resume` until
``cnt[STATUS]`` is no longer ``RUNNING``, :func:`hybrid_result`): a call
stops after a budget of work (accepted steps and instants), between two
segments or inside one, with everything the run reads next in its state
(time, the continuous state and ``k``, the clock's counters, the
first-same-as-last derivative and the next step's size, armed guards, the
record and its position, Zeno's watch), so the result is that of one call
bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .hybrid_events import eval_guards, first_nan, scan, tolerance
from .hybrid_instants import (
    AT_END,
    AT_EVENT,
    AT_INSTANT,
    AT_PAUSE,
    DIVERGED,
    GUARD_NAN,
    H_ABS,
    LAST_STEP,
    LEFT,
    N_EV,
    N_REC,
    N_STEPS,
    NFEV,
    NONFINITE,
    PHASE,
    RUNNING,
    SPAN,
    STATUS,
    STEP_LIMIT,
    STILL_STEPS,
    SUCCESS,
    T_A,
    T_B,
    T_NOW,
    T_STOP,
    TERMINATED,
    TOO_SMALL,
    WORK,
    ZENO,
    _add,
    _due,
    _ext,
    _take_dense,
    _take_row,
    _zeno,
    clock_next,
    instant,
    open_run,
)
from .ode import crossing
from .ode_support import copy_into, magnitude
from .rk import _rhs, rk_advance, rk_dense, rk_initial_step, rk_value

#: A budget of work no run reaches (:func:`hybrid_column`: one call).
UNBOUNDED = 2**62


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _finite(y):
    """Whether every element of ``y`` is finite (a loop: ``np.isfinite`` would allocate every step)."""
    for i in range(y.size):
        if not np.isfinite(y[i]):
            return False
    return True


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def _event_add(bufs, cnt, t, e):
    i = cnt[N_EV]
    if i >= bufs[2].shape[0]:
        old = bufs[2]
        new = np.empty((2 * old.shape[0], 2))
        new[:i] = old
        bufs[2] = new
    bufs[2][i, 0], bufs[2][i, 1] = t, e
    cnt[N_EV] = i + 1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _fire_events(m, t, y, k, gk, fired, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, bound, batch, detail,
                 detail_f):
    """``HybridRun._fire``: record the events ``fired`` at ``t``, process the instant, stop what they end."""
    events = m[7]
    zeno_column = False
    terminal = -1
    for e in range(fired.size):
        if fired[e]:
            _event_add(bufs, cnt, t, e)
            if _zeno(w2[3], w1[8], cnt, fl, e, t, detail, detail_f):
                if not batch:
                    cnt[STATUS], fl[T_STOP] = ZENO, t
                    return AT_END
                zeno_column = True              # in a batch the column stops after the instant
            if events[e, 2] and terminal < 0:
                terminal = e
    if not instant(m, t, y, k, gk, fired, False, t_eval, record_steps, bufs, cnt, fl, sc, w1[6], w1[7], bound,
                   batch):
        return AT_END
    if zeno_column:
        cnt[STATUS], fl[T_STOP] = ZENO, t
        return AT_END
    if terminal >= 0:
        cnt[STATUS], fl[T_STOP] = TERMINATED, t
        detail[2] = terminal
        return AT_END
    fl[LAST_STEP] = np.nan              # after an event the next solver picks its first step afresh
    return AT_EVENT


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _guard_nan(cnt, fl, detail, detail_f, t, e):
    cnt[STATUS], fl[T_STOP] = GUARD_NAN, t
    detail[0], detail_f[0] = e, t
    return AT_END


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _record_step(m, tab, t_old, t_new, h, y, Q, y_new, k, end, t_eval, record_steps, bufs, cnt, w1):
    """The step's samples: its end, or the requested times in it (its end too unless the segment ends there)."""
    row = w1[6]
    if record_steps:
        _ext(m, y_new, k, row)
        _add(bufs, cnt, t_new, row)
    else:
        _take_dense(m, tab, bufs, cnt, t_eval, _due(t_eval, cnt, t_new, not end), t_old, h, y, Q, y, k, w1[4], row)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _start_segment(m, tab, t, t_b, y, k, rtol, atol, max_step, cnt, fl, w1, armed, detail, detail_f):
    """A new solver at ``t`` (``HybridRun._new_solver``, ``_arm``): its first step; NaN on a NaN guard."""
    fns = m[0]
    left = fl[LEFT]
    if y.size == 0:
        h_abs = min(max_step, fl[SPAN] / STILL_STEPS)
    else:
        _rhs(fns, t, y, k, w1[0], left)
        cnt[NFEV] += 1
        last = fl[LAST_STEP]
        if np.isfinite(last):
            h_abs = min(last, t_b - t)
        else:
            h_abs, extra = rk_initial_step(fns, tab, t, y, w1[0], k, left, rtol, atol, max_step, 1.0, t_b)
            cnt[NFEV] += extra
    g_last = w1[5]
    if g_last.size:
        eval_guards(fns, t, y, k, g_last, left)
        bad = first_nan(g_last)
        if bad >= 0:
            _guard_nan(cnt, fl, detail, detail_f, t, bad)
            return np.nan
        for e in range(g_last.size):
            armed[e] = g_last[e] != 0
    return h_abs


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _advance(m, tab, t, t_b, y, k, h_abs, rtol, atol, max_step, cnt, fl, w1, w2):
    """One accepted step from ``t`` (its dense output in ``w2[1]``): ``(t_new, h_abs)``, NaN when the step
    size collapsed; a segment without continuous states steps in time only (``_Still``)."""
    if y.size == 0:
        return min(t + h_abs, t_b), h_abs
    ok, t_new, h, h_next, nfev = rk_advance(m[0], tab, t, y, w1[0], h_abs, t_b, max_step, k, fl[LEFT], rtol, atol,
                                            w2[0], w1[1], w1[2])
    cnt[NFEV] += nfev
    if not ok:
        cnt[STATUS], fl[T_STOP] = TOO_SMALL, t
        return np.nan, h_abs
    rk_dense(m[0], tab, t, h, y, w1[1], k, fl[LEFT], w2[0], w2[1])
    cnt[NFEV] += tab.n_extra                 # DOP853's dense output: three more stages (scipy counts them)
    return t_new, h_next


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _at_crossing(m, tab, t_old, h, t_star, y, k, gk, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, fired,
                 bound, batch, detail, detail_f):
    """``HybridRun._event``: cut the step at ``t*``, record up to it, fire the events and restart there."""
    Q, ybuf = w2[1], w1[4]
    rk_value(tab, t_old, h, y, Q, t_star, ybuf)
    if record_steps:
        _ext(m, ybuf, k, w1[6])
        _add(bufs, cnt, t_star, w1[6])
    else:
        _take_dense(m, tab, bufs, cnt, t_eval, _due(t_eval, cnt, t_star, False), t_old, h, y, Q, y, k, w1[3],
                    w1[6])
    copy_into(y, ybuf)
    return _fire_events(m, t_star, y, k, gk, fired, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, bound, batch,
                        detail, detail_f)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _segment(m, tab, t, t_b, y, k, gk, rtol, atol, max_step, max_steps, bound, t_eval, record_steps, bufs, cnt,
             fl, sc, w1, w2, armed, fired, batch, detail, detail_f, inside, budget):
    """``HybridRun._integrate`` from ``t`` towards ``t_b``: ``(t_b, AT_INSTANT)``, ``(t*, AT_EVENT)`` after an
    event was handled, ``(t, AT_END)`` when the run ended, or ``(t, AT_PAUSE)`` when the call's budget of
    work ran out (the next step's size kept in ``fl[H_ABS]``; ``inside``: go on from there)."""
    n, E = y.size, fired.size
    y_new, Q, nan_at = w1[1], w2[1], w1[10]
    if inside:
        h_abs = fl[H_ABS]
    else:
        if t_b - t <= tolerance(t_b) or (n == 0 and E == 0):
            if not record_steps:                # nothing moves before t_b
                _ext(m, y, k, w1[6])
                _take_row(bufs, cnt, t_eval, _due(t_eval, cnt, t_b, False), w1[6])
            return t_b, AT_INSTANT
        fl[LEFT] = np.nextafter(t_b, -np.inf)      # blocks are seen before t_b inside the segment
        h_abs = _start_segment(m, tab, t, t_b, y, k, rtol, atol, max_step, cnt, fl, w1, armed, detail, detail_f)
        if h_abs != h_abs:
            return t, AT_END
        nan_at[1] = -1.0
    while True:
        if cnt[WORK] >= budget:
            fl[H_ABS] = h_abs
            return t, AT_PAUSE
        cnt[WORK] += 1
        t_old = t
        cnt[N_STEPS] += 1
        if cnt[N_STEPS] > max_steps:
            cnt[STATUS], fl[T_STOP] = STEP_LIMIT, t_old
            return t_old, AT_END
        t_new, h_abs = _advance(m, tab, t, t_b, y, k, h_abs, rtol, atol, max_step, cnt, fl, w1, w2)
        if t_new != t_new:
            return t_old, AT_END
        h = t_new - t_old
        fl[LAST_STEP] = h
        top = magnitude(y_new) if n else 0.0
        if batch and not top < bound:
            # A batch column stops alone at its crossing of the bound (before its events, as the reference's
            # columns do), or, where the state there is not finite, at the step's start.
            crossing(tab, t_old, t_new, h, y, Q, bound, w1[4])
            if _finite(w1[4]):
                return _diverge(m, tab, t_old, h, y, Q, t_new, k, bound, t_eval, record_steps, bufs, cnt, fl, w1)
            cnt[STATUS], fl[T_STOP] = NONFINITE, t_old
            return t_old, AT_END
        if not batch and not _finite(y_new):
            cnt[STATUS], fl[T_STOP] = NONFINITE, t_old
            return t_old, AT_END
        if E:
            t_star = scan(m[0], tab, m[8], t_old, t_new, h, y, Q, k, fl[LEFT], armed, w1[5], w2[2], w1[3], w1[4],
                          w1[9], fired, nan_at, w2[4], w2[5], m[11])
            if nan_at[1] >= 0:
                return t_old, _guard_nan(cnt, fl, detail, detail_f, nan_at[0], int(nan_at[1]))
            if t_star == t_star:
                return t_star, _at_crossing(m, tab, t_old, h, t_star, y, k, gk, t_eval, record_steps, bufs, cnt,
                                            fl, sc, w1, w2, fired, bound, batch, detail, detail_f)
        if not top < bound:
            return _diverge(m, tab, t_old, h, y, Q, t_new, k, bound, t_eval, record_steps, bufs, cnt, fl, w1)
        _record_step(m, tab, t_old, t_new, h, y, Q, y_new, k, t_new >= t_b, t_eval, record_steps, bufs, cnt, w1)
        copy_into(y, y_new)
        if n:
            copy_into(w1[0], w1[2])       # first same as last: f at the new point
        t = t_new
        if t_new >= t_b:
            return t_b, AT_INSTANT


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def _diverge(m, tab, t_old, h, y, Q, t_new, k, bound, t_eval, record_steps, bufs, cnt, fl, w1):
    """The run (column) stops where max |y| reached the bound on the step's dense output."""
    ybuf = w1[4]
    hi = crossing(tab, t_old, t_new, h, y, Q, bound, ybuf)
    hit = ybuf.copy()
    _record_step(m, tab, t_old, hi, h, y, Q, hit, k, False, t_eval, record_steps, bufs, cnt, w1)
    y[:] = hit
    cnt[STATUS], fl[T_STOP] = DIVERGED, hi
    return hi, AT_END


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _arrive(m, t_a, t, y, k, gk, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, fired, bound, batch, detail,
            detail_f):
    """The instant ``t`` that ends the segment from ``t_a``, with the events of the guards that reach zero
    exactly there (``HybridRun._arrive``, ``_fired_at``); False ends the run."""
    E = fired.size
    fired[:] = False
    if E and t - t_a > tolerance(t):
        before, at = w2[2][0], w2[2][1]
        eval_guards(m[0], np.nextafter(t, -np.inf), y, k, before, np.inf)
        eval_guards(m[0], t, y, k, at, np.inf)
        bad = first_nan(at)
        if bad >= 0:
            _guard_nan(cnt, fl, detail, detail_f, t, bad)
            return False
        some = False
        for e in range(E):
            # Only a guard that moves continuously onto zero crosses here; one a source's jump at t throws
            # across zero is no event (the restart after the jump sets the modes).
            ga, gb = before[e], at[e]
            moved = abs(gb - ga) <= 1e-9 * max(1.0, max(abs(ga), abs(gb)))
            d = m[8][e]
            rising = ga < 0 and gb >= 0
            falling = ga > 0 and gb <= 0
            fired[e] = moved and (rising if d > 0 else falling if d < 0 else (rising or falling))
            some = some or fired[e]
        if some:
            return _fire_events(m, t, y, k, gk, fired, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, bound,
                                batch, detail, detail_f) != AT_END
    return instant(m, t, y, k, gk, fired, False, t_eval, record_steps, bufs, cnt, fl, sc, w1[6], w1[7], bound,
                   batch)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _next_stop(stops, t, t1):
    i = np.searchsorted(stops, t + tolerance(t), side="right")
    return stops[i] if i < stops.size else t1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _drive(m, tab, t1, rtol, atol, max_step, max_steps, bound, t_eval, record_steps, stops, batch, st, budget):
    """The run whose state is ``st`` for at most ``budget`` units of work (a step, an instant), from where
    it stopped; at its end the last record and ``SUCCESS``. ``cnt[STATUS]`` stays ``RUNNING`` when paused."""
    y, k, gk, cnt, fl, detail, detail_f, bufs, w1, w2, sc, armed, fired = st
    if cnt[STATUS] != RUNNING:
        return
    cnt[WORK] = 0
    t = fl[T_NOW]
    inside = cnt[PHASE] == 1
    while inside or t < t1:
        if inside:
            t_a, t_b = fl[T_A], fl[T_B]
        else:
            if cnt[WORK] >= budget:
                fl[T_NOW] = t
                return
            t_b = min(_next_stop(stops, t, t1), clock_next(m, gk, t1), t1)
            t_a = t
        t, outcome = _segment(m, tab, t, t_b, y, k, gk, rtol, atol, max_step, max_steps, bound, t_eval,
                              record_steps, bufs, cnt, fl, sc, w1, w2, armed, fired, batch, detail, detail_f, inside,
                              budget)
        inside = False
        if outcome == AT_PAUSE:
            cnt[PHASE] = 1
            fl[T_NOW], fl[T_A], fl[T_B] = t, t_a, t_b
            return
        cnt[PHASE] = 0
        if outcome == AT_END:
            break
        cnt[WORK] += 1                  # the instant
        if outcome == AT_EVENT:
            continue                    # an event was handled at t: a new segment starts there
        if not _arrive(m, t_a, t, y, k, gk, t_eval, record_steps, bufs, cnt, fl, sc, w1, w2, fired, bound, batch,
                       detail, detail_f):
            break
        if t >= t1 - tolerance(t1):
            break
    fl[T_NOW] = t
    if cnt[STATUS] == RUNNING:
        _ext(m, y, k, w1[6])
        if not record_steps:
            _take_row(bufs, cnt, t_eval, _due(t_eval, cnt, t1, True), w1[6])
        elif bufs[0][cnt[N_REC] - 1, 0] < t1:     # a run without steps (no continuous states) ends at t1 too
            _add(bufs, cnt, t1, w1[6])
        cnt[STATUS], fl[T_STOP] = SUCCESS, t1


@njit(cache=True, error_model="numpy")
def hybrid_start(m, tab, t0, t1, y0, k0, rtol, atol, max_step, first_step, t_eval, record_steps, bound, max_steps,
                 stops, gk0, batch, budget):
    """A hybrid run (the arguments of :func:`hybrid_column`) for at most ``budget`` steps and instants.

    Returns the run's state ``(y, k, gk, cnt, fl, detail, detail_f, bufs, w1, w2, sc, armed, fired)``: with
    ``cnt[STATUS]`` ``RUNNING`` the budget ran out first, and :func:`hybrid_resume` goes on exactly where it
    stopped (the same steps, instants and record as one call); else the run has ended (:func:`hybrid_result`
    gives its results; the wrapper reads them from the state itself, as that does).
    """
    st = open_run(m, tab, t0, t1, y0, k0, first_step, t_eval, record_steps, bound, gk0, batch)
    _drive(m, tab, t1, rtol, atol, max_step, max_steps, bound, t_eval, record_steps, stops, batch, st, budget)
    return st


@njit(cache=True, error_model="numpy")
def hybrid_resume(m, tab, t1, rtol, atol, max_step, t_eval, record_steps, bound, max_steps, stops, batch, st,
                  budget):
    """At most ``budget`` more steps and instants of the run whose state is ``st``: its state."""
    _drive(m, tab, t1, rtol, atol, max_step, max_steps, bound, t_eval, record_steps, stops, batch, st, budget)
    return st


@njit(cache=True, error_model="numpy")
def hybrid_result(st):
    """:func:`hybrid_column`'s results from an ended run's state."""
    y, k, gk, cnt, fl, detail, detail_f, bufs, w1, w2, sc, armed, fired = st
    r, ne = cnt[N_REC], cnt[N_EV]
    return (bufs[0][:r, 0].copy(), bufs[1][:r].copy(), bufs[2][:ne].copy(), cnt, fl, y, k, detail, detail_f)


@njit(cache=True, error_model="numpy")
def hybrid_column(m, tab, t0, t1, y0, k0, rtol, atol, max_step, first_step, t_eval, record_steps, bound,
                  max_steps, stops, gk0, batch):
    """One hybrid run (column) from ``(t0, y0)`` with values ``k0`` (see the module docstring), in one call.

    ``stops``: the breakpoints and ``tstops`` in ``(t0, t1)`` and ``t1``, sorted; ``gk0`` the rates'
    first counters; ``first_step`` <= 0 for scipy's initial step; ``batch``: the column of a batch
    (it stops alone at the bound, and on Zeno after the instant).

    Returns ``(ts, rows, events, cnt, fl, y, k, detail, detail_f)``: the record (``rows`` ``[x; h]``),
    the events ``(n_ev, 2)`` as ``(t, event)``, the counters and times (:mod:`.hybrid_instants`), the
    final continuous state and values, and what the message of the ending needs.
    """
    st = open_run(m, tab, t0, t1, y0, k0, first_step, t_eval, record_steps, bound, gk0, batch)
    _drive(m, tab, t1, rtol, atol, max_step, max_steps, bound, t_eval, record_steps, stops, batch, st, UNBOUNDED)
    return hybrid_result(st)
