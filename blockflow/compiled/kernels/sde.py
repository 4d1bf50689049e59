"""The SDE loops of :mod:`blockflow.solvers.sde`, compiled: every column (path x variant) on its own.

For ``dx = f(t, x) dt + g(t, x) dW`` (Itô, diagonal noise on the rows
``noise_index``), with ``h`` the step, ``ΔW`` and ``I10 = ∫_t^{t+h} (W_r - W_t) dr``
from the column's Brownian tree (:mod:`.brownian`), the step of a method of
:mod:`blockflow.solvers.sde_methods` is not written here: :func:`sde_step` is the
structure of ``SDEMethod.step`` (the diffusion at the step's end, at most one stage,
the end point, the error estimate) and applies the method's own formulas, row by row:
inline for the registered methods (:mod:`.sde_unrolled`, generated from their source by
:mod:`.sde_codegen`), by their addresses for another (:mod:`.formulas`); the model's
functions come by address too (``fns``), so these kernels are compiled once per machine,
for every diagram and every method.

The loops: fixed steps of ``units`` grid units (:func:`sde_fixed_column`; the Brownian path
on their grid level by level, :func:`.brownian.tree_sweep`), and adaptive steps of an embedded
method (:func:`.sde_adaptive.sde_adaptive_column`), each also in slices of steps (``*_open``, then
``*_advance`` as often as needed: the values of one call, bit for bit): steps quantised to 3 significant bits of grid units, the RMS of
``error / (atol + rtol max(|x|, |x_new|))`` deciding, the next step ``q min(2, max(0.2, 0.9/√e))``
(no growth right after a rejection), a rejected step retried on the same Brownian path.

Each column records its states at ``t_eval`` (between its steps: the line plus the Brownian bridge of
its own path, as ``BrownianBridge`` of the Python loop), and its
counts and its stop (the divergence guard: ``|x| >= bound`` or not finite) in ``ints`` and
``floats`` (indices below), so that the caller can rebuild the Python loop's ending, message and
counts from the columns (:mod:`blockflow.compiled.sde_run`). The batch loops run the columns in
``prange``; a column reads row ``c`` of ``X0`` ``(B, n)`` and of ``K`` ``(B, nk)``.

The helpers that allocate nothing are compiled with ``_nrt=False`` (numba's option that leaves
out reference counting): else every call counts each array argument up and down atomically,
which took about half the time of a tree query.

Arrays are written element by element: a slice assignment (``a[:] = b``) costs seconds of
numba's compile time in each function that has one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import sde_unrolled as unrolled
from .brownian import (
    GRID_LEVEL,
    SWEEP_LEVELS,
    bit_length,
    grid_time,
    sweep_buffers,
    sweep_normals,
    sweep_words,
    tree_at,
    tree_chain,
    tree_root,
    tree_sweep_into,
)
from .calls import call4, call5
from .formulas import (
    END_DRIFT,
    END_NOISE,
    ERROR_DRIFT,
    ERROR_NOISE,
    METHOD,
    STAGE_DRIFT,
    STAGE_NOISE,
    call_formula,
)

#: blockflow.solvers.sde.MAX_FIXED_STEPS: the most steps (tried steps, adaptive) of one column.
MAX_FIXED_STEPS = 2**24
#: blockflow.solvers.sde._FINEST_UNITS: a step rejected at this many grid units or fewer ends the column.
FINEST_UNITS = 8

# Per-column counts (ints, (B, N_INTS)):
STEPS = 0            # accepted steps (the one that crossed the bound included)
REJECTED = 1         # rejected steps
RECORDED = 2         # samples of t_eval recorded (or passed, NaN)
ATTEMPTS = 3         # steps tried (adaptive): the passes of the Python loop this column took part in
STOP_ITER = 4        # the step (fixed) or try (adaptive) at which the guard stopped the column; -1: never
STOP_ORDER = 5       # 0: a try whose error is not finite; 1: an accepted step out of bounds
STOP_ROW = 6         # the state row the guard names
STOP_NONFINITE = 7   # 1 when the column stopped on a non-finite value
FAIL_ITER = 8        # the try at which the column failed (adaptive); -1: never
FAIL_KIND = 9        # FAIL_STEP_LIMIT or FAIL_COLLAPSED
LAST_END = 10        # the grid index where the last accepted step ended
UNITS = 11           # (adaptive) the next try's step in grid units, before quantising
JUST_REJECTED = 12   # (adaptive) 1 when the last try was rejected (the next step does not grow)
N_INTS = 13
FAIL_STEP_LIMIT, FAIL_COLLAPSED = 1, 2
# Per-column times (floats, (B, N_FLOATS)):
T_END = 0            # where the column is (its last step's end; where it stopped or failed)
STOP_T = 1           # the guard's time (diverged_at), NaN if it did not stop the column
POINT_T = 2          # the times of the stopping step's evaluation points: its start, and its stage
PROBE_T = 3          # (NaN for EM, which has none)
N_FLOATS = 4


#: Where the model's functions are in ``fns`` (``CompiledModel.addresses("rhs", "drift_diffusion")``).
RHS, DRIFT_DIFFUSION = 0, 1


@njit(cache=True, _nrt=False)
def evaluate(fns, t, x, k, noisy, dx, g):
    """``f`` and ``g`` at ``(t, x)`` into ``dx``, ``g``: the model's ``drift_diffusion``, or its ``rhs``
    and ``g = 0`` when the noise is off."""
    if noisy:
        call5(fns[DRIFT_DIFFUSION], t, x, k, dx, g)
    else:
        call4(fns[RHS], t, x, k, dx)
        for j in range(g.size):
            g[j] = 0.0


@njit(cache=True, _nrt=False)
def sde_step(fns, formula, stage_c, end_g, estimate, t, x, f, g, h, t_next, dw, i10, k, noise_index, noisy,
             x_new, error, probe, f_work, g_work, g_end):
    """One step of the method whose formulas are at ``formula`` (:mod:`.formulas`) from ``(t, x)`` with
    ``f``, ``g`` there into ``x_new`` (and its error estimate into ``error`` when ``estimate``): the
    structure of ``SDEMethod.step``, each formula applied row by row: inline, in the loops generated
    for a registered method (``formula[METHOD]``, :mod:`.sde_unrolled`), else called by address.

    ``stage_c`` is the stage's time ``c`` (NaN: no stage); ``end_g`` asks for ``g`` at the step's end
    (additive noise: not counted). ``probe`` gets the stage.

    Returns
    -------
    evaluations : int
        Evaluations of the model counted as the Python loop counts them (its ``nfev``).
    t_probe : float
        The time of ``probe``; NaN where the step has no stage.
    """
    # A formula array of the six addresses alone (no METHOD entry) runs by address.
    method = formula[METHOD] if formula.size > METHOD else -1
    if end_g and noisy:
        call5(fns[DRIFT_DIFFUSION], t_next, x, k, f_work, g_end)
    else:
        for j in range(noise_index.size):
            g_end[j] = g[j]
    evaluations, t_probe = 0, np.nan
    f_stage, g_stage = f, g
    if stage_c == stage_c:
        if not unrolled.stage(method, x, f, g, g_end, h, dw, i10, noise_index, probe):
            stage_by_address(formula, x, f, g, g_end, h, dw, i10, noise_index, probe)
        t_probe = t + stage_c * h
        evaluate(fns, t_probe, probe, k, noisy, f_work, g_work)
        f_stage, g_stage, evaluations = f_work, g_work, 1
    if not unrolled.end(method, x, f, f_stage, g, g_end, g_stage, h, dw, i10, noise_index, x_new):
        rows_by_address(formula[END_DRIFT], formula[END_NOISE], x, f, f_stage, g, g_end, g_stage, h, dw, i10,
                        noise_index, x_new)
    if estimate and not unrolled.error(method, x, f, f_stage, g, g_end, g_stage, h, dw, i10, noise_index, error):
        rows_by_address(formula[ERROR_DRIFT], formula[ERROR_NOISE], x, f, f_stage, g, g_end, g_stage, h, dw, i10,
                        noise_index, error)
    return evaluations, t_probe


#: :func:`sde_step` inlined into its caller (the same source, compiled into the loop): a call of a
#: function of twenty-two arguments, fifteen of them arrays, took longer than an EM step's arithmetic
#: and the tree's normal together. For the loops that run without reference counting (``_nrt=False``);
#: inlined into one that counts, it is slower than the call.
sde_step_inline = njit(cache=True, _nrt=False, inline="always")(sde_step.py_func)


@njit(cache=True, _nrt=False)
def stage_by_address(formula, x, f, g, g_end, h, dw, i10, noise_index, probe):
    """The stage rows of a method without generated loops: its formulas called by address."""
    for i in range(x.size):
        probe[i] = call_formula(formula[STAGE_DRIFT], (x[i], f[i], h))
    for j in range(noise_index.size):
        r = noise_index[j]
        probe[r] = call_formula(formula[STAGE_NOISE], (probe[r], g[j], g_end[j], h, dw[j], i10[j]))


@njit(cache=True, _nrt=False)
def rows_by_address(drift, noise, x, f, f_stage, g, g_end, g_stage, h, dw, i10, noise_index, out):
    """The end point's (or the error estimate's) rows of a method without generated loops: its formulas
    ``drift`` and ``noise`` called by address."""
    for i in range(x.size):
        out[i] = call_formula(drift, (x[i], f[i], f_stage[i], h))
    for j in range(noise_index.size):
        r = noise_index[j]
        out[r] = call_formula(noise, (out[r], g[j], g_end[j], g_stage[j], h, dw[j], i10[j]))


@njit(cache=True, _nrt=False)
def quantise(q):
    """A step of ``q`` grid units rounded down to 3 significant bits (at least 1)."""
    q = max(q, 1)
    e = bit_length(q) - 3
    return (q >> e) << e if e > 0 else q


@njit(cache=True, _nrt=False)
def record_start(t_eval, t0, x0, out):
    """``x0`` at the times of ``t_eval`` up to ``t0``; the number of them."""
    j = 0
    while j < t_eval.size and t_eval[j] <= t0:
        for i in range(x0.size):
            out[j, i] = x0[i]
        j += 1
    return j


@njit(cache=True, _nrt=False)
def record_line(t_eval, j, ta, xa, tb, xb, out):
    """Sample ``j`` of ``t_eval`` on the line between the step's ends; its fraction of the step."""
    w = 1.0 if tb == ta else (t_eval[j] - ta) / (tb - ta)
    w = min(w, 1.0)
    for i in range(xa.size):
        out[j, i] = xa[i] + w * (xb[i] - xa[i])
    return w


@njit(cache=True, _nrt=False)
def records_in(t_eval, j, tb):
    """Whether sample ``j`` of ``t_eval`` falls before the end ``tb`` of a step (widened by a rounding):
    checked in the loops before a record function is called, which costs more than the check (most
    steps record nothing)."""
    return j < t_eval.size and t_eval[j] <= tb * (1 + 1e-14) + 1e-300


@njit(cache=True, _nrt=False)
def record_step(t_eval, j, ta, xa, tb, xb, out):
    """The samples of ``t_eval`` in ``(ta, tb]`` (widened by a rounding) from ``j`` on, linearly
    interpolated (no noise); the next ``j``."""
    reach = tb * (1 + 1e-14) + 1e-300
    while j < t_eval.size and t_eval[j] <= reach:
        record_line(t_eval, j, ta, xa, tb, xb, out)
        j += 1
    return j


@njit(cache=True, _nrt=False)
def record_noisy_step(t_eval, eval_index, j, ta, xa, tb, xb, out, ka, kb, w_a, w_b, g, noise_index,
                      index, values, path, span, k0, k1, w_s, i_s):
    """:func:`record_step` on the column's Brownian path (``BrownianBridge`` of the Python loop): a
    time ``s`` inside the step, at grid index ``eval_index[j]``, gets
    ``x_a + θ (x_b - x_a) + g_a (W_s - W_a - θ (W_b - W_a))``; the next ``j``."""
    reach = tb * (1 + 1e-14) + 1e-300
    while j < t_eval.size and t_eval[j] <= reach:
        w = record_line(t_eval, j, ta, xa, tb, xb, out)
        ks = eval_index[j]
        if ka < ks and ks < kb:
            tree_at(ks, index, values, path, span, k0, k1, w_s, i_s)
            for r in range(noise_index.size):
                out[j, noise_index[r]] += g[r] * ((w_s[r] - w_a[r]) - w * (w_b[r] - w_a[r]))
        j += 1
    return j


@njit(cache=True, _nrt=False)
def pass_step(t_eval, j, tb):
    """:func:`record_step` of a column stopped in its step: its samples stay NaN; the next ``j``."""
    reach = tb * (1 + 1e-14) + 1e-300
    while j < t_eval.size and t_eval[j] <= reach:
        j += 1
    return j


@njit(cache=True, _nrt=False)
def out_of_bounds(x, bound):
    """Whether some ``|x_i|`` is not below ``bound`` (NaN is not)."""
    for i in range(x.size):
        if not abs(x[i]) < bound:
            return True
    return False


@njit(cache=True, _nrt=False)
def guard_row(x):
    """The row the guard names: the first non-finite one, else the first of largest magnitude."""
    best, row = -1.0, 0
    for i in range(x.size):
        m = abs(x[i]) if math.isfinite(x[i]) else np.inf
        if m > best:
            best, row = m, i
    return row


@njit(cache=True, _nrt=False)
def all_finite(x):
    """Whether every entry of ``x`` is finite."""
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True, _nrt=False)
def stop(ints, floats, points, iteration, order, t_stop, nonfinite, row, t, x, t_probe, probe):
    """The guard stops the column at ``t_stop``; the step's evaluation points are kept for its message."""
    ints[STOP_ITER], ints[STOP_ORDER], ints[STOP_ROW] = iteration, order, row
    ints[STOP_NONFINITE] = 1 if nonfinite else 0
    floats[STOP_T], floats[POINT_T], floats[PROBE_T] = t_stop, t, t_probe
    for i in range(x.size):
        points[0, i], points[1, i] = x[i], probe[i]


@njit(cache=True)
def sde_fixed_column(fns, formula, stage_c, end_g, t0, span, units, x0, k, noise_index, noisy, path, key0, key1,
                     bound, t_eval, eval_index, out, ints, floats, points):
    """One column on fixed steps of ``units`` grid units (``span / 2^level``), every one accepted.

    The Brownian path at the ends of the steps comes from :func:`.brownian.tree_sweep`, a subtree of
    ``2^SWEEP_LEVELS`` steps at a time (the tree's values, without a descent per step).

    A step that leaves the bound stops the column at its end (at its start if not finite), frozen at
    its start, and its samples stay NaN, as the shared Recorder does. ``out`` ``(n_t, n)`` starts NaN.
    In one call: :func:`fixed_open` and :func:`fixed_advance` without a budget.
    """
    x, f, g = x0.copy(), np.empty(x0.size), np.empty(noise_index.size)
    fixed_open(fns, t0, k, noisy, t_eval, out, ints, floats, x, f, g)
    fixed_advance(fns, formula, stage_c, end_g, t0, span, units, k, noise_index, noisy, path, key0, key1, bound,
                  t_eval, eval_index, out, ints, floats, points, x, f, g, 1 << 62)


@njit(cache=True, _nrt=False)
def fixed_open(fns, t0, k, noisy, t_eval, out, ints, floats, x, f, g):
    """The start of a fixed-step column whose state ``x`` holds ``x0``: ``f``, ``g`` there, the samples
    up to ``t0`` and the counts, so that :func:`fixed_advance` takes its first step."""
    evaluate(fns, t0, x, k, noisy, f, g)
    ints[RECORDED] = record_start(t_eval, t0, x, out)
    ints[STOP_ITER], ints[FAIL_ITER] = -1, -1
    ints[STEPS], ints[REJECTED], ints[ATTEMPTS], ints[LAST_END] = 0, 0, 0, 0
    floats[STOP_T], floats[T_END] = np.nan, t0


@njit(cache=True, _nrt=False)
def fixed_ended(ints):
    """Whether a fixed-step column has ended: at the end of the span, or stopped by the guard."""
    return ints[LAST_END] >= 1 << GRID_LEVEL or ints[STOP_ITER] >= 0


@njit(cache=True)
def fixed_advance(fns, formula, stage_c, end_g, t0, span, units, k, noise_index, noisy, path, key0, key1, bound,
                  t_eval, eval_index, out, ints, floats, points, x, f, g, budget):
    """At most ``budget`` more steps of the column whose state is ``x``, ``f``, ``g`` (its state, and
    ``f``, ``g`` there) and its counts in ``ints``, ``floats`` (:func:`fixed_open`): the buffers of
    :func:`fixed_steps`, then the steps. Slices of any length give the one call's values bit for bit."""
    n, m = x.size, noise_index.size
    scratch = np.empty((4, n))                 # x_new, error, probe, f_work
    for i in range(n):
        scratch[2, i] = np.nan                 # the stop's stage point: NaN for a method without a stage
    noise = np.zeros((8, m))                   # g_work, g_next, dw, i10, w_a, w_b, w_s, i_s
    index, values = tree_chain(m)
    grid = sweep_buffers(m if noisy and m > 0 else 0)
    fixed_steps(fns, formula, stage_c, end_g, t0, span, units, k, noise_index, noisy, path, key0, key1, bound,
                t_eval, eval_index, out, ints, floats, points, x, f, g, scratch, noise, index, values, grid,
                sweep_words(), sweep_normals(), budget)


@njit(cache=True, _nrt=False)
def fixed_steps(fns, formula, stage_c, end_g, t0, span, units, k, noise_index, noisy, path, key0, key1, bound,
                t_eval, eval_index, out, ints, floats, points, x, f, g, scratch, noise, index, values, grid, words,
                normals, budget):
    """The steps of :func:`fixed_advance` (without reference counting: the loop allocates nothing).

    The Brownian path comes subtree by subtree from :func:`.brownian.tree_sweep_into`; a slice that
    starts inside a subtree sweeps it again (the same values: every node is a function of its parent).
    ``W`` and ``∫W`` at a step's ends are read from the sweep's buffer.
    """
    n, m = x.size, noise_index.size
    n_grid = 1 << GRID_LEVEL
    x_new, error, probe, f_work = scratch[0], scratch[1], scratch[2], scratch[3]
    g_work, g_next, dw, i10, w_a, w_b, w_s, i_s = (noise[0], noise[1], noise[2], noise[3], noise[4], noise[5],
                                                   noise[6], noise[7])
    drawn = noisy and m > 0
    level = GRID_LEVEL + 1 - bit_length(units)
    levels = min(level, SWEEP_LEVELS)
    mask = (1 << levels) - 1
    at, steps, j, t = ints[LAST_END], ints[STEPS], ints[RECORDED], floats[T_END]
    if drawn and not fixed_ended(ints):
        tree_root(index, values, path, span, key0, key1)
        if steps & mask != 0:
            tree_sweep_into(level - levels, steps >> levels, levels, index, values, path, span, key0, key1, grid,
                            words, normals)
    taken = 0
    while at < n_grid and ints[STOP_ITER] < 0 and taken < budget:
        b = min(at + units, n_grid)
        tb = grid_time(b, t0, span)
        h = tb - t
        local = steps & mask
        if drawn:
            if local == 0:
                tree_sweep_into(level - levels, steps >> levels, levels, index, values, path, span, key0, key1,
                                grid, words, normals)
            for q in range(m):
                start_w = grid[0, q, local]
                dw[q] = grid[0, q, local + 1] - start_w
                i10[q] = grid[1, q, local + 1] - grid[1, q, local] - h * start_w
        _, t_probe = sde_step_inline(fns, formula, stage_c, end_g, False, t, x, f, g, h, tb, dw, i10, k,
                                     noise_index, noisy, x_new, error, probe, f_work, g_work, g_next)
        steps += 1
        taken += 1
        if out_of_bounds(x_new, bound):
            finite = all_finite(x_new)
            stop(ints, floats, points, steps - 1, 1, tb if finite else t, not finite, guard_row(x_new),
                 t, x, t_probe, probe)
            j = pass_step(t_eval, j, tb)
            at, t = b, tb
            break
        if not records_in(t_eval, j, tb):
            pass
        elif drawn:
            for q in range(m):
                w_a[q], w_b[q] = grid[0, q, local], grid[0, q, local + 1]
            j = record_noisy_step(t_eval, eval_index, j, t, x, tb, x_new, out, at, b, w_a, w_b, g, noise_index,
                                  index, values, path, span, key0, key1, w_s, i_s)
        else:
            j = record_step(t_eval, j, t, x, tb, x_new, out)
        at, t = b, tb
        for i in range(n):
            x[i] = x_new[i]
        if at < n_grid:
            evaluate(fns, t, x, k, noisy, f, g)
    ints[STEPS], ints[RECORDED], ints[ATTEMPTS], ints[LAST_END] = steps, j, steps, at
    floats[T_END] = t


@njit(cache=True, parallel=True)
def sde_fixed_batch(fns, formula, stage_c, end_g, t0, span, units, X0, K, noise_index, noisy, paths, key0, key1,
                    bound, t_eval, eval_index, out, ints, floats, points):
    """:func:`sde_fixed_column` of every column ``c`` (``X0[c]``, ``K[c]``, global path ``paths[c]``)
    in parallel; ``out`` ``(B, n_t, n)`` (NaN), ``ints`` ``(B, N_INTS)``, ``floats`` ``(B, N_FLOATS)``,
    ``points`` ``(B, 2, n)``."""
    for c in prange(X0.shape[0]):
        sde_fixed_column(fns, formula, stage_c, end_g, t0, span, units, X0[c], K[c], noise_index, noisy, paths[c],
                         key0, key1, bound, t_eval, eval_index, out[c], ints[c], floats[c], points[c])


@njit(cache=True, parallel=True)
def sde_fixed_batch_open(fns, t0, K, noisy, t_eval, out, ints, floats, X, F, G):
    """:func:`fixed_open` of every column ``c`` (state ``X[c]``, holding its ``x0``; ``F[c]``, ``G[c]``)
    in parallel, for :func:`sde_fixed_batch_advance`."""
    for c in prange(X.shape[0]):
        fixed_open(fns, t0, K[c], noisy, t_eval, out[c], ints[c], floats[c], X[c], F[c], G[c])


@njit(cache=True, parallel=True)
def sde_fixed_batch_advance(fns, formula, stage_c, end_g, t0, span, units, K, noise_index, noisy, paths, key0, key1,
                            bound, t_eval, eval_index, out, ints, floats, points, X, F, G, budget):
    """:func:`fixed_advance` of every column that has not ended, ``budget`` steps at most, in parallel
    (the arguments of :func:`sde_fixed_batch`, the states of :func:`sde_fixed_batch_open`)."""
    for c in prange(X.shape[0]):
        if not fixed_ended(ints[c]):
            fixed_advance(fns, formula, stage_c, end_g, t0, span, units, K[c], noise_index, noisy, paths[c], key0,
                          key1, bound, t_eval, eval_index, out[c], ints[c], floats[c], points[c], X[c], F[c], G[c],
                          budget)
