"""Events of the hybrid driver's SDE segment (:mod:`.hybrid_sde`): guards checked after every step of a column.

The rules of :meth:`blockflow.solvers.sde_hybrid.HybridSteps.after_step` and
:class:`~blockflow.solvers.sde_crossings.BridgeSearch` for one column: the first interval of the step
that may hold a crossing is searched for on the path's own Brownian bridge (split at midpoints, left
half first, down to ``P[18]`` grid units; an interval may hold one where an armed guard changed sides
over it, or where its bridge crosses zero with probability ``exp(-2 g_s g_u / (σ_g² (u - s)))`` above
:data:`BRIDGE_MISS`), the crossing is located by bisection on the line of that interval, ``on_event``
and ``on_restart`` apply there (:mod:`.hybrid_instants`), and a column that goes on takes the rest of
the step as one Euler-Maruyama step on the same Brownian path. Without noise the step's line is searched.
``P``, ``m`` and ``st`` are those of :mod:`.hybrid_sde`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .brownian import GRID_LEVEL, tree_at
from .hybrid import _event_add
from .hybrid_events import crossed, eval_guards, first_nan
from .hybrid_instants import GUARD_NAN, NFEV, STATUS, T_STOP, TERMINATED, ZENO, _fire, _restart, _zeno
from .sde import evaluate

#: blockflow.solvers.sde_crossings.BRIDGE_MISS.
BRIDGE_MISS = 1e-3
_EPS = np.finfo(np.float64).eps


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def grid_index(t, t0, span):
    """``BrownianTree.index``: the grid index nearest to ``t`` (half to even, clipped)."""
    n_grid = 1 << GRID_LEVEL
    k = np.rint((t - t0) / span * n_grid)
    return int(min(max(k, 0.0), float(n_grid)))


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _w_at(P, st, kk, w, i):
    """``W`` (and ``∫W``) of the column at grid index ``kk`` (zero without noise)."""
    if P[12]:
        tree_at(kk, st[12], st[13], st[14][0], P[9], P[13], P[14], w, i)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _guards_at(m, t, y, k, g):
    eval_guards(m[0], t, y, k, g, np.inf)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _may_cross(directions, g_s, g_u, length, armed, intensity):
    """``BridgeSearch.may_cross`` of one column."""
    for e in range(directions.size):
        if not armed[e]:
            continue
        if crossed(directions[e], g_s[e], g_u[e]):
            return True
        chance = np.exp(-2.0 * g_s[e] * g_u[e] / (intensity[e] * length))
        if g_s[e] * g_u[e] > 0 and intensity[e] > 0 and chance > BRIDGE_MISS:
            return True
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _hit_now(directions, g_s, g_u, armed):
    for e in range(directions.size):
        if armed[e] and crossed(directions[e], g_s[e], g_u[e]):
            return True
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _bridge(P, st, kk, step, x):
    """The path at grid index ``kk`` of the step: the line plus ``g_a`` times the bridge."""
    t_a, y_a, t_b, y_b, ka, kb, w_a, w_b, g = step
    wk = st[20]
    w_s, i_s = wk[9], wk[10]
    theta = (kk - ka) / (kb - ka)
    for i in range(x.size):
        x[i] = y_a[i] + theta * (y_b[i] - y_a[i])
    _w_at(P, st, kk, w_s, i_s)
    rows = P[11]
    for r in range(rows.size):
        x[rows[r]] += g[r] * ((w_s[r] - w_a[r]) - theta * (w_b[r] - w_a[r]))


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def bridge_first(P, m, st, step, g_a, g_b, armed, ends):
    """``BridgeSearch.first`` of one column: whether a guard crossed in the step, and the first interval that
    crossed (at ``P[18]`` grid units) in ``ends`` ``(x_s, g_s, x_u, g_u)``; returns ``(found, t_s, t_u)``."""
    t_a, y_a, t_b, y_b, ka, kb, w_a, w_b, g = step
    directions = m[8]
    wk = st[20]
    k = st[1]
    x_lo, g_lo, x_hi, g_hi = ends
    n, E = y_a.size, directions.size
    x_mid, g_mid, intensity = wk[11], wk[12], wk[14]
    stack_k, stack_x, stack_g = wk[15], wk[16], wk[17]
    _intensity(P, m, st, t_a, y_a, g, t_b - t_a)
    span_units = kb - ka
    lo, hi = ka, kb
    for i in range(n):
        x_lo[i], x_hi[i] = y_a[i], y_b[i]
    for e in range(E):
        g_lo[e], g_hi[e] = g_a[e], g_b[e]
    depth = 0
    while True:
        t_lo = t_a + (lo - ka) / span_units * (t_b - t_a)
        t_hi = t_a + (hi - ka) / span_units * (t_b - t_a)
        need = _may_cross(directions, g_lo, g_hi, t_hi - t_lo, armed, intensity)
        split = need and hi - lo > P[18]
        if need and not split and _hit_now(directions, g_lo, g_hi, armed):
            return True, t_lo, t_hi
        if not split:
            if depth == 0:
                return False, t_lo, t_hi
            depth -= 1             # the next right half still to visit
            lo = hi
            for i in range(n):
                x_lo[i] = x_hi[i]
                x_hi[i] = stack_x[depth, i]
            for e in range(E):
                g_lo[e] = g_hi[e]
                g_hi[e] = stack_g[depth, e]
            hi = stack_k[depth]
            continue
        mid = (lo + hi) // 2
        _bridge(P, st, mid, step, x_mid)
        _guards_at(m, t_a + (mid - ka) / span_units * (t_b - t_a), x_mid, k, g_mid)
        stack_k[depth] = hi
        for i in range(n):
            stack_x[depth, i] = x_hi[i]
            x_hi[i] = x_mid[i]
        for e in range(E):
            stack_g[depth, e] = g_hi[e]
            g_hi[e] = g_mid[e]
        hi = mid
        depth += 1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _bisect(m, e, direction, t_s, x_s, t_u, x_u, g_start, k, x, g):
    """``HybridSteps._bisect`` of one column: the fraction of ``[t_s, t_u]`` where guard ``e`` crossed."""
    lo, hi = 0.0, 1.0
    side = np.sign(g_start)
    for _ in range(60):
        if hi - lo <= 4 * _EPS:
            break
        mid = 0.5 * (lo + hi)
        for i in range(x.size):
            x[i] = x_s[i] + mid * (x_u[i] - x_s[i])
        _guards_at(m, t_s + mid * (t_u - t_s), x, k, g)
        v = g[e]
        if direction == 0:
            past = v == 0 or np.sign(v) != side
        elif direction > 0:
            past = v >= 0
        else:
            past = v <= 0
        if past:
            hi = mid
        else:
            lo = mid
    return hi


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _settle(st, g_new, go_on):
    """The guards at the step's end: the last nonzero values, and which are armed."""
    armed, g_last = st[15], st[16]
    for e in range(g_new.size):
        if g_new[e] != 0:
            g_last[e] = g_new[e]
        armed[e] = (g_new[e] != 0) if go_on else (armed[e] or g_new[e] != 0)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _intensity(P, m, st, t_a, y_a, g, h):
    """``BridgeSearch.guard_intensity`` of one column into ``wk[14]``."""
    wk, k, rows = st[20], st[1], P[11]
    x_mid, g_mid, base, intensity = wk[11], wk[12], wk[13], wk[14]
    _guards_at(m, t_a, y_a, k, base)
    for e in range(intensity.size):
        intensity[e] = 0.0
    for r in range(rows.size):
        for i in range(y_a.size):
            x_mid[i] = y_a[i]
        x_mid[rows[r]] += g[r] * np.sqrt(h)
        _guards_at(m, t_a, x_mid, k, g_mid)
        for e in range(intensity.size):
            intensity[e] += (g_mid[e] - base[e]) ** 2
    for e in range(intensity.size):
        intensity[e] = intensity[e] / h


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", inline="always")
def _may_fire(P, m, st, step, y_new):
    """The first look of :func:`after_step` (the same test on the whole step): False where no guard can have
    crossed in the step (the guards then settled at its end); True where :func:`after_step` must look."""
    t_a, y_a, t_b, y_b, ka, kb, w_a, w_b, g = step
    k, armed, g_last, wk = st[1], st[15], st[16], st[20]
    directions, g_b = m[8], wk[0]
    _guards_at(m, t_b, y_new, k, g_b)
    if first_nan(g_b) >= 0:
        return True
    if P[12] and P[11].size:
        _intensity(P, m, st, t_a, y_a, g, t_b - t_a)
        maybe = _may_cross(directions, g_last, g_b, t_b - t_a, armed, wk[14])
    else:
        maybe = _hit_now(directions, g_last, g_b, armed)
    if maybe:
        return True
    for e in range(g_b.size):
        armed[e] = armed[e] or g_b[e] != 0
        if g_b[e] != 0:
            g_last[e] = g_b[e]
    return False


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def after_step(P, m, st, step, y_new):
    """``HybridSteps.after_step`` of one column: the events of the step into ``y_new`` (and ``k``).

    Returns ``(t_star, jumped)``: the events' time (inf: none) and whether the column goes on after them
    on the rest of the step (its start in the jump buffers ``wk[5:9]``). A terminal event or Zeno sets
    the column's status; a NaN guard ends the run (``GUARD_NAN``)."""
    t_a, y_a, t_b, y_b, ka, kb, w_a, w_b, g = step
    y, k, cnt, fl = st[0], st[1], st[3], st[4]
    armed, g_last, wk = st[15], st[16], st[20]
    directions = m[8]
    E, n = directions.size, y_new.size
    g_b = wk[0]
    _guards_at(m, t_b, y_new, k, g_b)
    bad = first_nan(g_b)
    if bad >= 0:
        cnt[STATUS], fl[T_STOP] = GUARD_NAN, t_b
        st[9][0], st[10][0] = bad, t_b
        return np.inf, False
    ends = (wk[1], wk[2], wk[3], wk[4])
    x_s, g_s, x_u, g_u = ends
    if P[12] and P[11].size:
        found, t_s, t_u = bridge_first(P, m, st, step, g_last, g_b, armed, ends)
    else:
        found = _hit_now(directions, g_last, g_b, armed)
        t_s, t_u = t_a, t_b
        for i in range(n):
            x_s[i], x_u[i] = y_a[i], y_new[i]
        for e in range(E):
            g_s[e], g_u[e] = g_last[e], g_b[e]
    if not found:
        for e in range(E):
            armed[e] = armed[e] or g_b[e] != 0
            if g_b[e] != 0:
                g_last[e] = g_b[e]
        return np.inf, False
    s_hit = np.full(E, np.inf)
    x, gx = wk[11], wk[12]
    for e in range(E):
        if armed[e] and crossed(directions[e], g_s[e], g_u[e]):
            s_hit[e] = _bisect(m, e, directions[e], t_s, x_s, t_u, x_u, g_s[e], k, x, gx)
    s_star = np.inf
    for e in range(E):
        s_star = min(s_star, s_hit[e])
    t_star = t_s + s_star * (t_u - t_s)
    fired = st[19]
    terminal = False
    zeno = False
    detail, detail_f = st[9], st[10]
    scratch, scratch_f = wk[18], wk[19]
    for e in range(E):
        fired[e] = np.isfinite(s_hit[e]) and s_hit[e] <= s_star + 4 * _EPS
        if fired[e]:
            _event_add(st[7], cnt, t_star, e)
            if _zeno(st[17], st[18], cnt, fl, e, t_star, scratch, scratch_f):
                if not zeno:
                    detail[0], detail[1], detail_f[0] = scratch[0], scratch[1], scratch_f[0]
                zeno = True
            if m[7][e, 2]:
                if not terminal:
                    detail[2] = e
                terminal = True
    for i in range(n):
        y[i] = x_s[i] + s_star * (x_u[i] - x_s[i])
    _fire(m, t_star, y, k, fired, st[21])
    _restart(m, t_star, y, k, st[21])
    if zeno or terminal:
        cnt[STATUS], fl[T_STOP] = (ZENO if zeno else TERMINATED), t_star
        for i in range(n):
            y_new[i] = y[i]
    else:
        _rest_of_step(P, m, st, t_star, kb, t_b, w_b, y_new)
    _guards_at(m, t_b, y_new, k, g_b)
    _settle(st, g_b, not (zeno or terminal))
    return t_star, not (zeno or terminal)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def _rest_of_step(P, m, st, t_star, kb, t_b, w_b, y_new):
    """One Euler-Maruyama step from ``(t*, x+)`` (in ``y``) to ``t_b`` on the column's path; its start kept
    in ``wk[5:9]`` (``x+``, ``f``, ``g``, ``W(t*)``) for the samples recorded after ``t*``."""
    y, k, cnt, wk = st[0], st[1], st[3], st[20]
    x_plus, f_j, g_j, w_star = wk[5], wk[6], wk[7], wk[8]
    evaluate(m[0], t_star, y, k, P[12], f_j, g_j)
    cnt[NFEV] += 1
    for i in range(y.size):
        x_plus[i] = y[i]
        y_new[i] = y[i] + f_j[i] * (t_b - t_star)
    rows = P[11]
    if rows.size and P[12]:
        _w_at(P, st, grid_index(t_star, P[8], P[9]), w_star, wk[10])
        for r in range(rows.size):
            y_new[rows[r]] += g_j[r] * (w_b[r] - w_star[r])
    wk[21][0] = t_star

