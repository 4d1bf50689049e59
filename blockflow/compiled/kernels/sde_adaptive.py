"""The adaptive SDE loop of :mod:`.sde`: a column of an embedded method (SRA1) on steps of its own.

Steps quantised to 3 significant bits of grid units, the RMS of ``error / (atol + rtol max(|x|,
|x_new|))`` deciding, the next step ``q min(2, max(0.2, 0.9/√e))`` (no growth right after a
rejection), a rejected step retried on the same Brownian path (the tree queried at each try's end,
:func:`.brownian.tree_at`). The step, the recording, the guard and the counts are :mod:`.sde`'s.
A column runs in one call (:func:`sde_adaptive_column`) or in slices of tries
(:func:`adaptive_open`, then :func:`adaptive_advance`): the values of one call, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .brownian import GRID_LEVEL, grid_time, tree_at, tree_chain, tree_root
from .sde import (
    ATTEMPTS,
    FAIL_COLLAPSED,
    FAIL_ITER,
    FAIL_KIND,
    FAIL_STEP_LIMIT,
    FINEST_UNITS,
    JUST_REJECTED,
    LAST_END,
    MAX_FIXED_STEPS,
    RECORDED,
    REJECTED,
    STEPS,
    STOP_ITER,
    STOP_ORDER,
    T_END,
    UNITS,
    all_finite,
    evaluate,
    fixed_open,
    guard_row,
    out_of_bounds,
    pass_step,
    quantise,
    record_noisy_step,
    record_step,
    records_in,
    sde_step_inline,
    stop,
)


@njit(cache=True)
def sde_adaptive_column(fns, formula, stage_c, end_g, t0, span, first_units, x0, k, noise_index, noisy, path,
                        key0, key1, bound, rtol, atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points,
                        accepted_at):
    """One column of an embedded method (SRA1) on adaptive steps of its own (the rule of ``_ColumnSteps``).

    A try whose error is not finite stops the column at its start; a try rejected at
    :data:`FINEST_UNITS` or fewer grid units, or past :data:`MAX_FIXED_STEPS` tries, fails it
    there. An accepted step that leaves the bound stops the column (frozen at the step's start);
    its samples stay NaN and are passed over when ``nan_through_stop`` (the shared Recorder of a
    run of one column), else they are not recorded (the ColumnRecorder). ``accepted_at[i] = 1``
    for each try ``i`` accepted (tries past its length are not marked). In one call:
    :func:`adaptive_open` and :func:`adaptive_advance` without a budget.
    """
    x, f, g = x0.copy(), np.empty(x0.size), np.empty(noise_index.size)
    adaptive_open(fns, t0, first_units, k, noisy, t_eval, out, ints, floats, x, f, g)
    adaptive_advance(fns, formula, stage_c, end_g, t0, span, k, noise_index, noisy, path, key0, key1, bound, rtol,
                     atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points, accepted_at, x, f, g,
                     1 << 62)


@njit(cache=True, _nrt=False)
def adaptive_open(fns, t0, first_units, k, noisy, t_eval, out, ints, floats, x, f, g):
    """:func:`fixed_open` for an adaptive column, whose first try is ``first_units`` grid units."""
    fixed_open(fns, t0, k, noisy, t_eval, out, ints, floats, x, f, g)
    ints[UNITS], ints[JUST_REJECTED] = first_units, 0


@njit(cache=True, _nrt=False)
def adaptive_ended(ints):
    """Whether an adaptive column has ended: at the end of the span, stopped or failed."""
    return ints[LAST_END] >= 1 << GRID_LEVEL or ints[STOP_ITER] >= 0 or ints[FAIL_ITER] >= 0


@njit(cache=True)
def adaptive_advance(fns, formula, stage_c, end_g, t0, span, k, noise_index, noisy, path, key0, key1, bound, rtol,
                     atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points, accepted_at, x, f, g,
                     budget):
    """At most ``budget`` more tries of the adaptive column whose state is ``x``, ``f``, ``g`` and its
    counts (:func:`adaptive_open`): the buffers of :func:`adaptive_steps`, then the tries. Slices of any
    length give the one call's values bit for bit."""
    n, m = x.size, noise_index.size
    scratch = np.empty((4, n))                 # x_new, error, probe, f_work
    noise = np.zeros((10, m))                  # g_work, g_next, dw, i10, w_a, w_b, w_s, i_s, i_a, i_b
    index, values = tree_chain(m)
    adaptive_steps(fns, formula, stage_c, end_g, t0, span, k, noise_index, noisy, path, key0, key1, bound, rtol,
                   atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points, accepted_at, x, f, g,
                   scratch, noise, index, values, budget)


@njit(cache=True, _nrt=False)
def adaptive_steps(fns, formula, stage_c, end_g, t0, span, k, noise_index, noisy, path, key0, key1, bound, rtol,
                   atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points, accepted_at, x, f, g,
                   scratch, noise, index, values, budget):
    """The tries of :func:`adaptive_advance` (without reference counting). A slice starts from a fresh
    chain, at the tree's values where the last one ended (every node is a function of its parent)."""
    n, m = x.size, noise_index.size
    n_grid = 1 << GRID_LEVEL
    x_new, error, probe, f_work = scratch[0], scratch[1], scratch[2], scratch[3]
    g_work, g_next, dw, i10, w_a, w_b, w_s, i_s, i_a, i_b = (noise[0], noise[1], noise[2], noise[3], noise[4],
                                                             noise[5], noise[6], noise[7], noise[8], noise[9])
    drawn = noisy and m > 0
    at, t = ints[LAST_END], floats[T_END]
    units, just_rejected = ints[UNITS], ints[JUST_REJECTED] == 1
    accepted, rejected, tries, j = ints[STEPS], ints[REJECTED], ints[ATTEMPTS], ints[RECORDED]
    if drawn and not adaptive_ended(ints):
        tree_root(index, values, path, span, key0, key1)
        tree_at(at, index, values, path, span, key0, key1, w_a, i_a)
    taken = 0
    while at < n_grid and taken < budget:
        if tries >= MAX_FIXED_STEPS:
            ints[FAIL_ITER], ints[FAIL_KIND] = tries, FAIL_STEP_LIMIT
            break
        q = quantise(units)
        b = min(at + q, n_grid)
        tb = grid_time(b, t0, span)
        h = tb - t
        if drawn:
            tree_at(b, index, values, path, span, key0, key1, w_b, i_b)
            for r in range(m):
                dw[r] = w_b[r] - w_a[r]
                i10[r] = i_b[r] - i_a[r] - h * w_a[r]
        _, t_probe = sde_step_inline(fns, formula, stage_c, end_g, True, t, x, f, g, h, tb, dw, i10, k,
                                     noise_index, noisy, x_new, error, probe, f_work, g_work, g_next)
        tries += 1
        taken += 1
        e = error_norm(x, x_new, error, rtol, atol)
        if not math.isfinite(e):
            stop(ints, floats, points, tries - 1, 0, t, True, 0, t, x, t_probe, probe)
            break
        factor = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 / math.sqrt(e)))
        if e > 1.0:
            rejected += 1
            if q <= FINEST_UNITS:
                ints[FAIL_ITER], ints[FAIL_KIND] = tries - 1, FAIL_COLLAPSED
                break
            units = max(1, int(q * factor))
            just_rejected = True
            continue
        units = max(1, int(q * (min(factor, 1.0) if just_rejected else factor)))
        just_rejected = False
        accepted += 1
        if tries - 1 < accepted_at.size:
            accepted_at[tries - 1] = 1
        if out_of_bounds(x_new, bound):
            finite = all_finite(x_new)
            stop(ints, floats, points, tries - 1, 1, tb if finite else t, not finite, guard_row(x_new),
                 t, x, t_probe, probe)
            if nan_through_stop:
                j = pass_step(t_eval, j, tb)
            ints[LAST_END] = b
            break
        if not records_in(t_eval, j, tb):
            pass
        elif drawn:
            j = record_noisy_step(t_eval, eval_index, j, t, x, tb, x_new, out, at, b, w_a, w_b, g, noise_index,
                                  index, values, path, span, key0, key1, w_s, i_s)
        else:
            j = record_step(t_eval, j, t, x, tb, x_new, out)
        at, t = b, tb
        for i in range(n):
            x[i] = x_new[i]
        for r in range(m):
            w_a[r], i_a[r] = w_b[r], i_b[r]
        if at < n_grid:
            evaluate(fns, t, x, k, noisy, f, g)
    ints[STEPS], ints[REJECTED], ints[RECORDED], ints[ATTEMPTS] = accepted, rejected, j, tries
    ints[UNITS], ints[JUST_REJECTED] = units, 1 if just_rejected else 0
    if ints[STOP_ITER] < 0 or ints[STOP_ORDER] == 0:
        ints[LAST_END] = at
    floats[T_END] = t


@njit(cache=True, _nrt=False)
def error_norm(x, x_new, error, rtol, atol):
    """The RMS of ``error / (atol + rtol max(|x|, |x_new|))`` (NaN where a state is: np.maximum's)."""
    n = x.size
    total = 0.0
    for i in range(n):
        a, c = abs(x[i]), abs(x_new[i])
        larger = a if a > c else c
        if a != a or c != c:
            larger = np.nan            # np.maximum propagates NaN
        ratio = error[i] / (atol[i] + rtol * larger)
        total += ratio * ratio
    return math.sqrt(total / n)


@njit(cache=True, parallel=True)
def sde_adaptive_batch(fns, formula, stage_c, end_g, t0, span, first_units, X0, K, noise_index, noisy, paths,
                       key0, key1, bound, rtol, atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points,
                       accepted_at):
    """:func:`sde_adaptive_column` of every column in parallel (see :func:`.sde.sde_fixed_batch`);
    ``accepted_at`` is shared: a try index is marked by any column that accepted its try there
    (every write is a 1)."""
    for c in prange(X0.shape[0]):
        sde_adaptive_column(fns, formula, stage_c, end_g, t0, span, first_units, X0[c], K[c], noise_index, noisy,
                            paths[c], key0, key1, bound, rtol, atol, t_eval, eval_index, nan_through_stop, out[c],
                            ints[c], floats[c], points[c], accepted_at)


@njit(cache=True, parallel=True)
def sde_adaptive_batch_open(fns, t0, first_units, X0, K, noisy, t_eval, out, ints, floats, XS, FS, GS):
    """:func:`adaptive_open` of every column, its state in row ``c`` of ``XS``, ``FS``, ``GS`` (``(B, n)``,
    ``(B, n)``, ``(B, m)``) and of the buffers: the batch of :func:`sde_adaptive_batch` in slices of tries
    (:func:`sde_adaptive_batch_resume`)."""
    for c in prange(X0.shape[0]):
        XS[c, :] = X0[c]
        adaptive_open(fns, t0, first_units, K[c], noisy, t_eval, out[c], ints[c], floats[c], XS[c], FS[c], GS[c])


@njit(cache=True, parallel=True)
def sde_adaptive_batch_resume(fns, formula, stage_c, end_g, t0, span, K, noise_index, noisy, paths, key0, key1, bound,
                              rtol, atol, t_eval, eval_index, nan_through_stop, out, ints, floats, points,
                              accepted_at, XS, FS, GS, budget):
    """At most ``budget`` more tries of every column not ended (:func:`adaptive_advance`), in parallel: each
    column's values those of :func:`sde_adaptive_batch` bit for bit. Returns the earliest time a column not
    ended has reached (``inf`` once every column has ended)."""
    for c in prange(K.shape[0]):
        if not adaptive_ended(ints[c]):
            adaptive_advance(fns, formula, stage_c, end_g, t0, span, K[c], noise_index, noisy, paths[c], key0, key1,
                             bound, rtol, atol, t_eval, eval_index, nan_through_stop, out[c], ints[c], floats[c],
                             points[c], accepted_at, XS[c], FS[c], GS[c], budget)
    reached = np.inf
    for c in range(K.shape[0]):
        if not adaptive_ended(ints[c]):
            reached = min(reached, floats[c, T_END])
    return reached
