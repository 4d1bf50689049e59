"""The hybrid driver's parameter batch: every column on its own steps, instants and events, in parallel.

Column ``b`` is the run of :func:`.hybrid.hybrid_column` with ``Y0[b]``,
``K0[b]`` (recorded at ``t_eval``, and, as a batch's column, stopping alone
at the bound and on Zeno after the instant). A batch goes in slices of time
as one run does: :func:`hybrid_batch_start` opens every column's state (a
``numba.typed.List`` of the states of :func:`.hybrid.hybrid_start`) and
:func:`hybrid_batch_resume` gives every running column at most a budget of
work (steps and instants) a call, in parallel, so a call takes about the
same time on every thread and the caller sees the progress and a Ctrl-C
between two; each column's state holds everything its run reads next, so
the results (:func:`hybrid_batch_result`) are those of one call bit for bit,
whatever the budgets. :func:`hybrid_batch` is the batch in one call.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from numba.typed import List

from .hybrid import UNBOUNDED, _drive
from .hybrid_instants import N_CNT, N_EV, N_FL, N_REC, RUNNING, STATUS, T_NOW, open_run


@njit(cache=True, error_model="numpy")
def hybrid_batch_start(m, tab, t0, t1, Y0, K0, rtol, atol, max_step, first_step, t_eval, bound, max_steps, stops,
                       gk0, budget):
    """The batch's columns (the arguments of :func:`hybrid_batch`), each for at most ``budget`` steps and
    instants: ``(states, reached)``, their states in a typed List (:func:`hybrid_batch_resume` goes on with
    it) and the earliest time a running column reached (``inf`` once all have ended)."""
    n_t = t_eval.size
    states = List()
    for b in range(Y0.shape[0]):        # appending is not thread safe: the states are opened in turn
        states.append(open_run(m, tab, t0, t1, Y0[b], K0[b], first_step, t_eval, n_t < 0, bound, gk0, n_t >= 0))
    reached = hybrid_batch_resume(m, tab, t1, rtol, atol, max_step, t_eval, bound, max_steps, stops, states, budget)
    return states, reached


@njit(cache=True, parallel=True, error_model="numpy")
def hybrid_batch_resume(m, tab, t1, rtol, atol, max_step, t_eval, bound, max_steps, stops, states, budget):
    """At most ``budget`` more steps and instants of every running column of ``states``, in parallel.

    Returns
    -------
    float
        The earliest time reached by a column still running (``inf`` once
        every column has ended).
    """
    n_t = t_eval.size
    B = len(states)
    for b in prange(B):
        # n_t < 0 is False and n_t >= 0 True, typed as bools: the kernels of a single run (no second compile)
        _drive(m, tab, t1, rtol, atol, max_step, max_steps, bound, t_eval, n_t < 0, stops, n_t >= 0,
               states[np.int64(b)], budget)
    reached = np.inf
    for b in range(B):
        cnt, fl = states[b][3], states[b][4]
        if cnt[STATUS] == RUNNING:
            reached = min(reached, fl[T_NOW])
    return reached


@njit(cache=True, error_model="numpy")
def hybrid_batch_result(states, n_t, ev_cap):
    """The ended batch's results: ``(R, EV, CNT, FL, Y, KF, D, DF)`` as :func:`hybrid_batch` returns them."""
    B = len(states)
    n = states[0][0].size if B else 0
    n_ext = states[0][7][1].shape[1] if B else 0
    n_k = states[0][1].size if B else 0
    R = np.full((B, n_t, n_ext), np.nan)
    EV = np.zeros((B, ev_cap, 2))
    CNT = np.zeros((B, N_CNT), dtype=np.int64)
    FL = np.zeros((B, N_FL))
    Y = np.zeros((B, n))
    KF = np.zeros((B, n_k))
    D = np.zeros((B, 3), dtype=np.int64)
    DF = np.zeros((B, 2))
    for b in range(B):
        y, k, gk, cnt, fl, detail, detail_f, bufs = states[b][:8]
        rows, events = bufs[1], bufs[2]
        for i in range(cnt[N_REC]):
            R[b, i, :] = rows[i]
        for i in range(min(cnt[N_EV], ev_cap)):
            EV[b, i, :] = events[i]
        CNT[b, :], FL[b, :], Y[b, :], KF[b, :], D[b, :], DF[b, :] = cnt, fl, y, k, detail, detail_f
    return R, EV, CNT, FL, Y, KF, D, DF


@njit(cache=True, error_model="numpy")
def column_events(states, b):
    """Every event of column ``b`` of an ended batch, ``(n_ev, 2)`` as ``(t, event)``."""
    cnt, bufs = states[b][3], states[b][7]
    return bufs[2][:cnt[N_EV]].copy()


@njit(cache=True, error_model="numpy")
def hybrid_batch(m, tab, t0, t1, Y0, K0, rtol, atol, max_step, first_step, t_eval, bound, max_steps, stops, gk0,
                 ev_cap):
    """Every column ``b`` (``Y0[b]``, ``K0[b]``) on its own steps, instants and events, in parallel, in one call.

    Returns ``(R, EV, CNT, FL, Y, KF, D, DF)``: ``R`` ``(B, len(t_eval), n_ext)`` (NaN where a
    column recorded nothing), the events of each column (at most ``ev_cap``; ``CNT[b, N_EV]`` says how
    many it had), and :func:`.hybrid.hybrid_column`'s other results per column.
    """
    states, _ = hybrid_batch_start(m, tab, t0, t1, Y0, K0, rtol, atol, max_step, first_step, t_eval, bound, max_steps,
                                   stops, gk0, UNBOUNDED)
    return hybrid_batch_result(states, t_eval.size, ev_cap)
