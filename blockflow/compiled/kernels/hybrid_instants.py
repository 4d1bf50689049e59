"""The hybrid driver's instants and bookkeeping: states, held outputs, the clock, the record, Zeno.

What :class:`blockflow.solvers.hybrid.HybridRun` does at an instant
(``_instant``, :class:`~blockflow.solvers.hybrid.SampleClock`,
``_Recorder``, :class:`~blockflow.solvers.hybrid.ZenoWatch`) for one column
of the compiled driver (:mod:`.hybrid`, whose docstring describes the
tables ``m``). The block functions are called by address (:mod:`.calls`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .calls import call4, call5
from .hybrid_events import N_FRACTIONS, tolerance
from .hybrid_record import Record
from .rk import rk_value

RUNNING, SUCCESS, DIVERGED, TOO_SMALL, STEP_LIMIT, NONFINITE, TERMINATED, ZENO, GUARD_NAN = range(-1, 8)
INSTANT_LIMIT, INSTANT_NONFINITE, INSTANT_DIVERGED = 8, 9, 10
#: Outcomes of a segment (``AT_PAUSE``: its budget of work ran out, :func:`.hybrid.hybrid_resume` goes on).
AT_INSTANT, AT_EVENT, AT_END, AT_PAUSE = 0, 1, 2, 3
#: The reference's constants (blockflow.solvers.hybrid; a test holds them equal).
ZENO_SHRINKING, ZENO_FRACTION, ZENO_BURST, ZENO_WINDOW = 10, 1e-6, 100, 1e-9
MAX_INSTANTS = 10**7
STILL_STEPS = 1000
#: The address of an instant whose hook did not trace with a mistake the Python backend reports.
UNTRACED = -1
#: Columns of the leaf table.
X_START, N_B, WIDTH_U, INPUTS, UPDATE, RESTART, LIVE, H_START, H_LEN = range(9)
#: Counters (``cnt``) and floats (``fl``) of a run; ``WORK``, ``PHASE`` and ``T_NOW`` ... ``H_ABS`` are where
#: a run in slices stopped (the work of this call, inside a segment or not, the time, the segment's start
#: and end, the next step's size).
N_REC, J_EVAL, N_EV, NFEV, N_STEPS, INSTANTS, STATUS, N_ZH, N_ZR, WORK, PHASE = range(11)
N_CNT = 11
T_STOP, LAST_STEP, LEFT, SPAN, T_NOW, T_A, T_B, H_ABS = range(8)
N_FL = 8


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _ext(m, y, k, out):
    """``[x; h]``: the whole state and the held outputs."""
    xmap, hslots = m[1], m[2]
    for i in range(xmap.size):
        j = xmap[i]
        out[i] = y[j] if j >= 0 else k[-j - 1]
    for i in range(hslots.size):
        out[xmap.size + i] = k[hslots[i]]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _set_x(m, y, k, ext):
    """The state part of ``ext`` back into ``y`` and ``k``."""
    xmap = m[1]
    for i in range(xmap.size):
        j = xmap[i]
        if j >= 0:
            y[j] = ext[i]
        else:
            k[-j - 1] = ext[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _block(m, r, y, k, xb, scatter):
    """Leaf row ``r``'s states from (``scatter`` False) or into (True) ``y`` and ``k``."""
    xmap, leaves = m[1], m[3]
    start = leaves[r, X_START]
    for j in range(leaves[r, N_B]):
        i = xmap[start + j]
        if scatter:
            if i >= 0:
                y[i] = xb[j]
            else:
                k[-i - 1] = xb[j]
        else:
            xb[j] = y[i] if i >= 0 else k[-i - 1]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _apply(m, r, addr, t, y, k, yu, ku, sc):
    """``x+ = f(t, xb, u, k)`` of leaf row ``r`` with its inputs from ``(yu, ku)``, into ``(y, k)``."""
    u, xb, xnew = sc[0], sc[1], sc[2]
    if addr == UNTRACED:                  # a hook that does not trace (see the wrapper): the state turns NaN
        xnew[:] = np.nan
        _block(m, r, y, k, xnew, True)
        return
    call4(m[3][r, INPUTS], t, yu, ku, u)
    _block(m, r, y, k, xb, False)
    call5(addr, t, xb, u, k, xnew)
    _block(m, r, y, k, xnew, True)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _restart(m, t, y, k, sc):
    """``on_restart`` of every leaf that has one, in the graph's order, each with the inputs of now."""
    restarts = m[4]
    for i in range(restarts.size):
        r = restarts[i]
        _apply(m, r, m[3][r, RESTART], t, y, k, y, k, sc)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def clock_next(m, gk, t1):
    """The next hit time (inf when none is left in the span)."""
    periods, offsets = m[9], m[10]
    best = np.inf
    limit = t1 + tolerance(t1)
    for g in range(periods.size):
        th = offsets[g] + gk[g] * periods[g]
        if th <= limit and th < best:
            best = th
    return best


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _hits(m, t, y, k, gk, sc):
    """The sample hits due at ``t``, every rate at once: outputs ``y[k]`` (held from now on), then the
    updates ``x[k+1]``; the counters advance. True when some leaf was due."""
    periods, offsets, sampled, sgroup, leaves, hslots = m[9], m[10], m[5], m[6], m[3], m[2]
    tol = tolerance(t)
    due = sc[4]                 # 1.0 where the rate has a hit now
    some = False
    for g in range(periods.size):
        due[g] = 0.0
        if offsets[g] + gk[g] * periods[g] <= t + tol:
            due[g] = 1.0
            gk[g] += 1
            some = True
    if not some:
        return False
    hb = sc[3]
    # In the graph's order: a leaf's live output reads the ones before it, already held.
    for s in range(sampled.size):
        if due[sgroup[s]] != 0.0:
            r = sampled[s]
            call4(leaves[r, LIVE], t, y, k, hb)
            for i in range(leaves[r, H_LEN]):
                k[hslots[leaves[r, H_START] + i]] = hb[i]
    for s in range(sampled.size):
        r = sampled[s]
        if due[sgroup[s]] != 0.0 and leaves[r, UPDATE] != 0:
            _apply(m, r, leaves[r, UPDATE], t, y, k, y, k, sc)
    return True


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def _add(bufs, cnt, t, row):
    """Record ``row`` at ``t`` (``bufs[0]`` times, ``bufs[1]`` rows, doubled when full).

    Reference-counted (``_nrt=True``, said so: a helper compiled without NRT, which cannot read the
    Record's fields, calls it): its arguments are the Record and two arrays, few references to count."""
    i = cnt[N_REC]
    ts, rows = bufs[0], bufs[1]
    if i >= ts.shape[0]:
        ts2 = np.empty((2 * ts.shape[0], 1))
        rows2 = np.empty((2 * rows.shape[0], rows.shape[1]))
        ts2[:i] = ts
        rows2[:i] = rows
        bufs[0], bufs[1] = ts2, rows2
        ts, rows = ts2, rows2
    ts[i, 0] = t
    for j in range(row.size):       # a loop: a slice assignment goes through numpy's broadcasting machinery
        rows[i, j] = row[j]
    cnt[N_REC] = i + 1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def last_time(bufs, cnt):
    """The time of the last row recorded (the Record is read in reference-counted code only)."""
    return bufs[0][cnt[N_REC] - 1, 0]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def _set_last(bufs, cnt, row):
    """The last row recorded becomes ``row``."""
    rows, i = bufs[1], cnt[N_REC] - 1
    for j in range(row.size):
        rows[i, j] = row[j]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _due(t_eval, cnt, t, inclusive):
    """The end (exclusive) of the requested times not recorded yet up to ``t``."""
    j = cnt[J_EVAL]
    while j < t_eval.size and (t_eval[j] < t or (inclusive and t_eval[j] <= t)):
        j += 1
    return j


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _take_row(bufs, cnt, t_eval, stop, row):
    """The requested times up to ``stop`` (exclusive index), each recorded as ``row``."""
    for j in range(cnt[J_EVAL], stop):
        _add(bufs, cnt, t_eval[j], row)
    cnt[J_EVAL] = stop


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _take_dense(m, tab, bufs, cnt, t_eval, stop, t_old, h, y_old, Q, y, k, ybuf, row):
    """The requested times up to ``stop`` from the step's dense output (the rest of the state as now)."""
    for j in range(cnt[J_EVAL], stop):
        rk_value(tab, t_old, h, y_old, Q, t_eval[j], ybuf)
        _ext(m, ybuf, k, row)
        _add(bufs, cnt, t_eval[j], row)
    cnt[J_EVAL] = stop


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _finite_bounded(m, y, k, bound):
    """0: the state is finite and inside the bound; 1: some element is not finite; 2: past the bound."""
    xmap = m[1]
    over = False
    for i in range(xmap.size):
        j = xmap[i]
        v = y[j] if j >= 0 else k[-j - 1]
        if not np.isfinite(v):
            return 1
        if not abs(v) < bound:
            over = True
    return 2 if over else 0


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _zeno(zh, zr, cnt, fl, e, t, detail, detail_f):
    """Note event ``e`` at ``t`` (``ZenoWatch.add``); True, with ``detail`` saying why, when events accumulate.

    ``zh`` ``(E, ZENO_SHRINKING + 2)``: each event's last times, its count in the last column; ``zr`` the
    column's last :data:`ZENO_BURST` event times (``cnt[N_ZR]`` of them)."""
    n = int(zh[e, ZENO_SHRINKING + 1])
    if n == ZENO_SHRINKING + 1:
        for i in range(n - 1):
            zh[e, i] = zh[e, i + 1]
        n -= 1
    zh[e, n] = t
    zh[e, ZENO_SHRINKING + 1] = n + 1
    if n + 1 == ZENO_SHRINKING + 1:
        shrinking = True
        for i in range(1, ZENO_SHRINKING):
            if not (zh[e, i + 1] - zh[e, i]) - (zh[e, i] - zh[e, i - 1]) < 0:
                shrinking = False
        last = zh[e, ZENO_SHRINKING] - zh[e, ZENO_SHRINKING - 1]
        if shrinking and last < ZENO_FRACTION * fl[SPAN]:
            detail[0], detail[1], detail_f[0] = e, 0, last
            return True
    r = cnt[N_ZR]
    if r == ZENO_BURST:
        for i in range(r - 1):
            zr[i] = zr[i + 1]
        r -= 1
    zr[r] = t
    cnt[N_ZR] = r + 1
    if r + 1 == ZENO_BURST and zr[ZENO_BURST - 1] - zr[0] < ZENO_WINDOW * fl[SPAN]:
        detail[0], detail[1], detail_f[0] = e, 1, zr[ZENO_BURST - 1] - zr[0]
        return True
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=True)
def _fire(m, t, y, k, fired, sc):
    """``on_event`` of every event ``fired``, in the graph's order, all from the signals before them
    (reference-counted: it copies the signals, once per event)."""
    events = m[7]
    yu = y.copy()
    ku = k.copy()
    for e in range(fired.size):
        if fired[e]:
            _apply(m, events[e, 0], events[e, 1], t, y, k, yu, ku, sc)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def instant(m, t, y, k, gk, fired, first, t_eval, record_steps, bufs, cnt, fl, sc, eb, ea, bound, batch):
    """Process the instant ``t`` (``HybridRun._instant``); False ends the run (``cnt[STATUS]`` says why)."""
    cnt[INSTANTS] += 1
    if cnt[INSTANTS] > MAX_INSTANTS:
        cnt[STATUS], fl[T_STOP] = INSTANT_LIMIT, t
        return False
    _ext(m, y, k, eb)
    some = False
    for e in range(fired.size):
        some = some or fired[e]
    if some:
        _fire(m, t, y, k, fired, sc)
    _restart(m, t, y, k, sc)
    if _hits(m, t, y, k, gk, sc):
        _restart(m, t, y, k, sc)
    _ext(m, y, k, ea)
    if record_steps:
        if first:
            _set_last(bufs, cnt, ea)
        else:
            same = True
            for i in range(ea.size):
                same = same and (ea[i] == eb[i] or (ea[i] != ea[i] and eb[i] != eb[i]))
            if not same:
                if last_time(bufs, cnt) < t:        # the value just before, when no step ended here
                    _add(bufs, cnt, t, eb)
                _add(bufs, cnt, t, ea)
    else:
        _take_row(bufs, cnt, t_eval, _due(t_eval, cnt, t, True), ea)
    state = _finite_bounded(m, y, k, bound)
    if state == 0:
        return True
    cnt[STATUS] = INSTANT_NONFINITE if state == 1 else INSTANT_DIVERGED
    fl[T_STOP] = t
    if batch and state == 1:
        _set_x(m, y, k, eb)                  # a batch column stops with its state as before the instant
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def open_run(m, tab, t0, t1, y0, k0, first_step, t_eval, record_steps, bound, gk0, batch):
    """A hybrid run's state at ``t0``, its first instant processed (:func:`.hybrid.hybrid_start`): ``(y, k, gk,
    cnt, fl, detail, detail_f, bufs, w1, w2, sc, armed, fired)``."""
    n, E = y0.size, m[8].size
    n_ext = m[1].size + m[2].size
    y, k, gk = y0.copy(), k0.copy(), gk0.copy()
    cnt = np.zeros(N_CNT, dtype=np.int64)
    fl = np.zeros(N_FL)
    cnt[STATUS] = RUNNING
    fl[LAST_STEP] = first_step if first_step > 0 else np.nan
    fl[SPAN] = t1 - t0
    fl[T_NOW] = t0
    detail = np.full(3, -1, dtype=np.int64)
    detail_f = np.zeros(2)
    cap = 64 if record_steps else max(t_eval.size, 1)
    bufs = Record(np.empty((cap, 1)), np.empty((cap, n_ext)), np.empty((16, 2)))     # see .hybrid_record
    # w1: f, y_new, f_new, points (and scratch), ybuf, g_last, two rows of the record, Zeno's burst, guards,
    # where a guard was NaN
    w1 = (np.empty(n), np.zeros(n), np.empty(n), np.empty(max(N_FRACTIONS, n)), np.empty(n), np.zeros(E),
          np.empty(n_ext), np.empty(n_ext), np.empty(ZENO_BURST), np.empty(E), np.full(2, -1.0))
    # w2: the stages, the dense coefficients, the guards at a step's points, Zeno's history per event, the
    # scan's scratch (floats, flags)
    w2 = (np.zeros((tab.n_rows, n)), np.zeros((tab.n_dense, n)), np.empty((N_FRACTIONS, E)),
          np.zeros((E, ZENO_SHRINKING + 2)), np.zeros((2, E)), np.zeros((2, E), dtype=np.bool_))
    width = 1
    leaves = m[3]
    for r in range(leaves.shape[0]):
        width = max(width, leaves[r, 1], leaves[r, 2], leaves[r, 8])
    sc = (np.zeros(width), np.zeros(width), np.zeros(width), np.zeros(width), np.zeros(m[9].size))
    armed = np.zeros(E, dtype=np.bool_)
    fired = np.zeros(E, dtype=np.bool_)
    if record_steps:
        _ext(m, y, k, w1[6])
        _add(bufs, cnt, t0, w1[6])
    instant(m, t0, y, k, gk, fired, True, t_eval, record_steps, bufs, cnt, fl, sc, w1[6], w1[7], bound, batch)
    return y, k, gk, cnt, fl, detail, detail_f, bufs, w1, w2, sc, armed, fired
