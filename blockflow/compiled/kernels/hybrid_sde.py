"""The hybrid driver's SDE segment: a hybrid SDE run (hits, breakpoints, tstops, events), one column per call.

The loop of :class:`blockflow.solvers.sde._SDERun` with :class:`~blockflow.solvers.sde_hybrid.HybridSteps`
(the reference; ``docs/hybrid.md``, "Batches, ensembles and SDEs") for one column (a path of a variant),
on its own steps: the SDE step of :func:`.sde.sde_step` on the column's Brownian tree (:mod:`.brownian`),
fixed steps of ``units`` grid units or the adaptive steps of an embedded method (SRA1), every sample hit,
breakpoint and ``tstops`` time a step boundary (the step before it cut at the nearest grid point, the
instant at the exact time). The instants are the ODE driver's (:mod:`.hybrid_instants`: the clock,
``on_restart``, the hits, ``on_event``, Zeno's watch, the event record): one machinery for ODE and SDE.

After every accepted step the guards are checked (:mod:`.hybrid_sde_events`): a crossing is searched
for on the path's own Brownian bridge and located by bisection on the line of the interval found;
``on_event`` and ``on_restart`` apply there; a terminal event (or Zeno) stops the column, else the rest
of the step is one Euler-Maruyama step on the same Brownian path. The record is at ``t_eval`` (the line
plus the bridge, as the reference's ``Recorder``).

The helpers of every step are inlined (``inline="always"``): a call that passes the state's tuples
counts each of their arrays up and down, which cost more than the step itself. The column's whole
state is in arrays (:func:`sde_open`), so a run goes in slices (:func:`hybrid_sde_start`,
:func:`hybrid_sde_resume`: a budget of tries per call) with the result of one call bit for bit.
``P`` is the run's constants (:func:`hybrid_sde_start`); ``m`` the ODE driver's tables (:mod:`.hybrid`),
its ``fns`` ``[rhs, drift_diffusion, guards]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .brownian import GRID_LEVEL, grid_time, tree_chain, tree_root
from .hybrid_events import tolerance
from .hybrid_instants import (
    DIVERGED,
    GUARD_NAN,
    N_CNT,
    N_EV,
    N_FL,
    N_STEPS,
    NFEV,
    NONFINITE,
    RUNNING,
    SPAN,
    STATUS,
    STEP_LIMIT,
    SUCCESS,
    T_NOW,
    T_STOP,
    TOO_SMALL,
    WORK,
    ZENO_BURST,
    ZENO_SHRINKING,
    _ext,
    _finite_bounded,
    _hits,
    _restart,
    clock_next,
)
from .hybrid_record import Record
from .hybrid_sde_events import _guards_at, _may_fire, _w_at, after_step, grid_index
from .sde import FINEST_UNITS, MAX_FIXED_STEPS, evaluate, quantise, sde_step

#: A budget of work no run reaches (one call).
UNBOUNDED = 2**62
#: The SDE's own counters (``si``): grid index, next step (units), a rejection just before, rejections,
#: the record's position, the guard's row, 1 when it stopped on a non-finite value (0: past the bound).
AT, UNITS, JUST_REJECTED, REJECTED, J_REC, STOP_ROW, STOP_NONFINITE = range(7)
N_SI = 7
#: The SDE's own times (``sf``): the guard's stop (NaN: none), the step's start and stage (for a message).
STOP_T, POINT_T, PROBE_T = range(3)
N_SF = 3


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _next_boundary(P, m, gk, t):
    """``HybridSteps.next_boundary``: the grid index and exact time of the next hit, breakpoint or tstop."""
    stops, t0, span = P[17], P[8], P[9]
    i = np.searchsorted(stops, t + tolerance(t), side="right")
    stop = stops[i] if i < stops.size else np.inf
    t_next = min(stop, clock_next(m, gk, P[10]))
    if not np.isfinite(t_next):
        return 1 << GRID_LEVEL, t0 + span
    return max(grid_index(t_next, t0, span), grid_index(t, t0, span) + 1), t_next


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _record(P, m, st, step, y_path, k_pre, alive, t_cut, jumped):
    """``Recorder.step`` of one column: the times of ``t_eval`` in the step, NaN where it no longer runs."""
    t_a, y_a, t_b, y_b, ka, kb, w_a, w_b, g = step
    t_eval, out, si, k, wk = P[16], st[11], st[5], st[1], st[20]
    row, val, w_s, i_s = wk[20], wk[22], wk[9], wk[10]
    x_plus, f_j, g_j, w_star = wk[5], wk[6], wk[7], wk[8]
    rows = P[11]
    noise = P[12] and rows.size > 0
    j = si[J_REC]
    reach = t_b * (1 + 1e-14) + 1e-300
    while j < t_eval.size and t_eval[j] <= reach:
        s = t_eval[j]
        if not alive or s > t_cut:
            for i in range(row.size):
                row[i] = np.nan
        elif jumped and wk[21][0] < s:
            for i in range(val.size):
                val[i] = x_plus[i] + f_j[i] * (s - wk[21][0])
            if noise:
                _w_at(P, st, grid_index(s, P[8], P[9]), w_s, i_s)
                for r in range(rows.size):
                    val[rows[r]] += g_j[r] * (w_s[r] - w_star[r])
            _ext(m, val, k, row)
        else:
            w = min(1.0 if t_b == t_a else (s - t_a) / (t_b - t_a), 1.0)
            for i in range(val.size):
                val[i] = y_a[i] + w * (y_path[i] - y_a[i])
            if noise:
                ks = grid_index(s, P[8], P[9])
                if ka < ks and ks < kb:
                    _w_at(P, st, ks, w_s, i_s)
                    for r in range(rows.size):
                        val[rows[r]] += g[r] * ((w_s[r] - w_a[r]) - w * (w_b[r] - w_a[r]))
            _ext(m, val, k_pre, row)
        for i in range(row.size):
            out[j, i] = row[i]
        j += 1
    si[J_REC] = j


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _overwrite(P, m, st, t):
    """``Recorder.overwrite``: the value just after the instant at ``t`` where ``t`` was the last time recorded."""
    t_eval, out, si, row = P[16], st[11], st[5], st[20][20]
    j = si[J_REC]
    if j and t_eval[j - 1] == t:
        _ext(m, st[0], st[1], row)
        for i in range(row.size):
            if out[j - 1, i] == out[j - 1, i]:
                out[j - 1, i] = row[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _instant(P, m, st, t):
    """``HybridSteps.instant``: restarts, the hits due at ``t``, restarts; the guards armed afresh."""
    y, k, gk, sc = st[0], st[1], st[2], st[21]
    _restart(m, t, y, k, sc)
    if _hits(m, t, y, k, gk, sc):
        _restart(m, t, y, k, sc)
    g_last, armed = st[16], st[15]
    if g_last.size:
        _guards_at(m, t, y, k, g_last)
        for e in range(g_last.size):
            armed[e] = g_last[e] != 0


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _guard_stop(m, st, t, y_new, nonfinite, order):
    """The divergence guard stops the column: the row it names, the step's points for the message."""
    si, sf, k = st[5], st[6], st[1]
    xmap = m[1]
    best, row = -1.0, 0
    for i in range(xmap.size):
        j = xmap[i]
        v = y_new[j] if j >= 0 else k[-j - 1]
        mag = abs(v) if np.isfinite(v) else np.inf
        if mag > best:
            best, row = mag, i
    si[STOP_ROW] = row if order else 0
    si[STOP_NONFINITE] = 1 if nonfinite else 0
    sf[STOP_T] = t
    st[3][STATUS] = NONFINITE if nonfinite else DIVERGED
    st[4][T_STOP] = t


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _points(m, st, t, t_probe, probe):
    """The step's evaluation points (its start, its stage) as full states, for the message of a stop."""
    sf, pts, row = st[6], st[22], st[20][20]
    sf[POINT_T], sf[PROBE_T] = t, t_probe
    _ext(m, st[0], st[1], row)
    for i in range(pts.shape[1]):
        pts[0, i] = row[i]
    if t_probe == t_probe:
        _ext(m, probe, st[1], row)
        for i in range(pts.shape[1]):
            pts[1, i] = row[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _error_norm(P, y, y_new, error):
    """The RMS of ``error / (atol + rtol max(|x|, |x_new|))`` over the whole state (discrete rows are 0)."""
    rtol, atol = P[5], P[6]
    total = 0.0
    for i in range(y.size):
        a, c = abs(y[i]), abs(y_new[i])
        larger = a if a > c else c
        if a != a or c != c:
            larger = np.nan
        ratio = error[i] / (atol[i] + rtol * larger)
        total += ratio * ratio
    return math.sqrt(total / P[7])


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _try(P, m, st):
    """One try of a step from where the column is (``_SDERun._attempt``); the column's loop goes on while
    ``cnt[STATUS]`` is ``RUNNING``."""
    y, k, gk, cnt, fl, si = st[0], st[1], st[2], st[3], st[4], st[5]
    f, g, w_a, i_a, wk = st[23], st[24], st[25], st[26], st[20]
    t0, span = P[8], P[9]
    n_grid = 1 << GRID_LEVEL
    t, at = fl[T_NOW], si[AT]
    if cnt[N_STEPS] + si[REJECTED] >= MAX_FIXED_STEPS:
        cnt[STATUS], fl[T_STOP] = STEP_LIMIT, t
        return
    q = quantise(si[UNITS]) if P[3] else si[UNITS]
    b = min(at + q, n_grid)
    tb = grid_time(b, t0, span)
    boundary = np.nan
    k_stop, t_stop = _next_boundary(P, m, gk, t)
    if k_stop <= b:
        b, boundary = k_stop, t_stop
        tb = t_stop if k_stop < n_grid else grid_time(b, t0, span)
    h = tb - t
    w_b, i_b, dw, i10 = wk[23], wk[24], wk[25], wk[26]
    x_new, error, probe, f_work, g_work, g_end = wk[27], wk[28], wk[29], wk[30], wk[31], wk[32]
    _w_at(P, st, b, w_b, i_b)
    h_grid = grid_time(b, t0, span) - grid_time(at, t0, span)
    for r in range(dw.size):
        dw[r] = w_b[r] - w_a[r]
        i10[r] = i_b[r] - i_a[r] - h_grid * w_a[r]
    evaluations, t_probe = sde_step(m[0], P[0], P[1], P[2], P[3], t, y, f, g, h, tb, dw, i10, k, P[11], P[12],
                                    x_new, error, probe, f_work, g_work, g_end)
    cnt[NFEV] += evaluations
    if P[3]:
        e = _error_norm(P, y, x_new, error)
        if not math.isfinite(e):
            _points(m, st, t, t_probe, probe)
            _guard_stop(m, st, t, y, True, False)
            return
        factor = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 / math.sqrt(e)))
        if e > 1.0:
            si[JUST_REJECTED] = 1
            si[REJECTED] += 1
            if q <= FINEST_UNITS:
                cnt[STATUS], fl[T_STOP] = TOO_SMALL, t
                return
            si[UNITS] = max(1, int(q * factor))
            return
        grow = min(factor, 1.0) if si[JUST_REJECTED] else factor
        si[UNITS] = min(max(1, int(q * grow)), n_grid)
        si[JUST_REJECTED] = 0
    _accept(P, m, st, at, b, t, tb, boundary, x_new, t_probe, probe)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _accept(P, m, st, at, b, t, tb, boundary, x_new, t_probe, probe):
    """``_SDERun._accept`` of one column: the guard, the events, the record, the instant at the step's end."""
    y, k, cnt, fl, si, wk = st[0], st[1], st[3], st[4], st[5], st[20]
    f, g, w_a, i_a = st[23], st[24], st[25], st[26]
    w_b, i_b = wk[23], wk[24]
    state = _finite_bounded(m, x_new, k, P[15])
    alive = state == 0
    if not alive:
        _points(m, st, t, t_probe, probe)
        _guard_stop(m, st, tb if state == 2 else t, x_new, state == 1, True)
        for i in range(y.size):
            x_new[i] = y[i]                 # the column stops frozen at the step's start
    y_path, y_a, k_pre = wk[33], wk[34], wk[35]
    for i in range(y.size):
        y_path[i], y_a[i] = x_new[i], y[i]
    for i in range(k.size):
        k_pre[i] = k[i]
    step = (t, y_a, tb, y_path, at, b, w_a, w_b, g)
    t_cut, jumped = np.inf, False
    if m[8].size and alive and _may_fire(P, m, st, step, x_new):
        t_star, jumped = after_step(P, m, st, step, x_new)
        if cnt[STATUS] == GUARD_NAN:
            return
        if cnt[STATUS] != RUNNING:
            t_cut = t_star                 # a terminal event (or Zeno) stopped the column at t*
    _record(P, m, st, step, y_path, k_pre, alive, t_cut, jumped)
    cnt[N_STEPS] += 1
    si[AT] = b
    fl[T_NOW] = tb
    for i in range(y.size):
        y[i] = x_new[i]
    for r in range(w_a.size):
        w_a[r], i_a[r] = w_b[r], i_b[r]
    if boundary == boundary:
        _instant(P, m, st, boundary)
        _overwrite(P, m, st, tb)
    if b < 1 << GRID_LEVEL:
        evaluate(m[0], tb, y, k, P[12], f, g)
        cnt[NFEV] += 1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def sde_open(P, m, y0, k0, gk0, path):
    """A column's state at ``t0``, its first instant processed (see the module docstring for the layout)."""
    n, E, nk = y0.size, m[8].size, k0.size
    mm = P[11].size
    n_ext = m[1].size + m[2].size
    t0 = P[8]
    y, k, gk = y0.copy(), k0.copy(), gk0.copy()
    cnt = np.zeros(N_CNT, dtype=np.int64)
    fl = np.zeros(N_FL)
    si = np.zeros(N_SI, dtype=np.int64)
    sf = np.full(N_SF, np.nan)
    cnt[STATUS] = RUNNING
    fl[SPAN], fl[T_NOW], fl[T_STOP] = P[9], t0, t0
    si[UNITS] = P[4]
    bufs = Record(np.empty((1, 2)), np.empty((1, 2)), np.empty((16, 2)))     # the ODE driver's (see .hybrid_record)
    detail = np.full(3, -1, dtype=np.int64)
    detail_f = np.zeros(2)
    t_eval = P[16]
    out = np.full((t_eval.size, n_ext), np.nan)
    index, values = tree_chain(mm)
    paths = np.full(1, path, dtype=np.int64)
    if P[12] and mm:
        tree_root(index, values, path, P[9], P[13], P[14])
    armed = np.zeros(E, dtype=np.bool_)
    g_last = np.zeros(E)
    zh = np.zeros((E, ZENO_SHRINKING + 2))
    zr = np.empty(ZENO_BURST)
    fired = np.zeros(E, dtype=np.bool_)
    deep = GRID_LEVEL + 2
    wk = (np.zeros(E), np.zeros(n), np.zeros(E), np.zeros(n), np.zeros(E), np.zeros(n), np.zeros(n), np.zeros(mm),
          np.zeros(mm), np.zeros(mm), np.zeros(mm), np.zeros(n), np.zeros(E), np.zeros(E), np.zeros(E),
          np.zeros(deep, dtype=np.int64), np.zeros((deep, n)), np.zeros((deep, E)), np.full(3, -1, dtype=np.int64),
          np.zeros(2), np.zeros(n_ext), np.zeros(1), np.zeros(n), np.zeros(mm), np.zeros(mm), np.zeros(mm),
          np.zeros(mm), np.zeros(n), np.zeros(n), np.full(n, np.nan), np.zeros(n), np.zeros(mm), np.zeros(mm),
          np.zeros(n), np.zeros(n), np.zeros(nk))
    width = 1
    leaves = m[3]
    for r in range(leaves.shape[0]):
        width = max(width, leaves[r, 1], leaves[r, 2], leaves[r, 8])
    sc = (np.zeros(width), np.zeros(width), np.zeros(width), np.zeros(width), np.zeros(m[9].size))
    pts = np.full((2, m[1].size), np.nan)
    f, g = np.zeros(n), np.zeros(mm)
    w_a, i_a = np.zeros(mm), np.zeros(mm)
    st = (y, k, gk, cnt, fl, si, sf, bufs, fired, detail, detail_f, out, index, values, paths, armed, g_last, zh,
          zr, fired, wk, sc, pts, f, g, w_a, i_a)
    # The record up to t0 (the value before the first instant, then after it), as the reference's Recorder.
    row = wk[20]
    _ext(m, y, k, row)
    j = 0
    while j < t_eval.size and t_eval[j] <= t0:
        for i in range(n_ext):
            out[j, i] = row[i]
        j += 1
    si[J_REC] = j
    _instant(P, m, st, t0)
    _overwrite(P, m, st, t0)
    evaluate(m[0], t0, y, k, P[12], f, g)
    cnt[NFEV] += 1
    return st


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def sde_drive(P, m, st, budget):
    """At most ``budget`` tries of the column whose state is ``st``; ``SUCCESS`` at the span's end."""
    cnt, si = st[3], st[5]
    if cnt[STATUS] != RUNNING:
        return
    cnt[WORK] = 0
    while si[AT] < 1 << GRID_LEVEL and cnt[STATUS] == RUNNING:
        if cnt[WORK] >= budget:
            return
        cnt[WORK] += 1
        _try(P, m, st)
    if cnt[STATUS] == RUNNING:
        cnt[STATUS] = SUCCESS
        st[4][T_STOP] = st[4][T_NOW]


@njit(cache=True, error_model="numpy")
def hybrid_sde_start(P, m, y0, k0, gk0, path, budget):
    """A hybrid SDE column for at most ``budget`` tries: its state (``cnt[STATUS]`` ``RUNNING`` while
    :func:`hybrid_sde_resume` has more to do).

    ``P`` = ``(formula, stage_c, end_g, adaptive, units, rtol, atol, n_states, t0, span, t1, noise_rows,
    noisy, key0, key1, bound, t_eval, stops, resolution)``: the method's formulas (:mod:`.formulas`), the
    first (adaptive) or every (fixed) step in grid units, the tolerances (``atol`` per continuous state;
    the error's RMS is over all ``n_states``), the span, the rows of ``y`` with noise, the seed's key,
    the divergence bound, the times to record, the breakpoints and ``tstops`` in ``(t0, t1)``, and the
    shortest interval of the crossing search in grid units. ``path`` is the column's global path.
    """
    st = sde_open(P, m, y0, k0, gk0, path)
    sde_drive(P, m, st, budget)
    return st


@njit(cache=True, error_model="numpy")
def hybrid_sde_resume(P, m, st, budget):
    """At most ``budget`` more tries of the column whose state is ``st``: its state."""
    sde_drive(P, m, st, budget)
    return st


@njit(cache=True, parallel=True, error_model="numpy")
def hybrid_sde_batch(P, m, Y0, K0, gk0, paths, ev_cap):
    """Every column ``c`` (``Y0[c]``, ``K0[c]``, global path ``paths[c]``) on its own steps, instants and
    events, in parallel.

    Returns ``(R, EV, CNT, FL, SI, SF, Y, KF, D, DF, PTS)``: the records ``(B, n_t, n_ext)``, at most
    ``ev_cap`` events per column (``CNT[c, N_EV]`` says how many it had), and each column's counters,
    times, final state, values, ending details and the points of a guard's stop.
    """
    B, n = Y0.shape
    n_t = P[16].size
    n_ext = m[1].size + m[2].size
    R = np.full((B, n_t, n_ext), np.nan)
    EV = np.zeros((B, ev_cap, 2))
    CNT = np.zeros((B, N_CNT), dtype=np.int64)
    FL = np.zeros((B, N_FL))
    SI = np.zeros((B, N_SI), dtype=np.int64)
    SF = np.zeros((B, N_SF))
    Y = np.zeros((B, n))
    KF = np.zeros(K0.shape)
    D = np.zeros((B, 3), dtype=np.int64)
    DF = np.zeros((B, 2))
    PTS = np.zeros((B, 2, m[1].size))
    for c in prange(B):
        st = sde_open(P, m, Y0[c], K0[c], gk0, paths[c])
        sde_drive(P, m, st, UNBOUNDED)
        out, events, cnt = st[11], st[7][2], st[3]
        for j in range(n_t):
            for i in range(n_ext):
                R[c, j, i] = out[j, i]
        for i in range(min(cnt[N_EV], ev_cap)):
            EV[c, i, 0], EV[c, i, 1] = events[i, 0], events[i, 1]
        for i in range(N_CNT):
            CNT[c, i] = cnt[i]
        for i in range(N_FL):
            FL[c, i] = st[4][i]
        for i in range(N_SI):
            SI[c, i] = st[5][i]
        for i in range(N_SF):
            SF[c, i] = st[6][i]
        for i in range(n):
            Y[c, i] = st[0][i]
        for i in range(K0.shape[1]):
            KF[c, i] = st[1][i]
        for i in range(3):
            D[c, i] = st[9][i]
        for i in range(2):
            DF[c, i] = st[10][i]
        for r in range(2):
            for i in range(m[1].size):
                PTS[c, r, i] = st[22][r, i]
    return R, EV, CNT, FL, SI, SF, Y, KF, D, DF, PTS
