"""One compiled loop for every explicit Runge–Kutta method, step for step scipy's.

A method is data (:class:`blockflow.solvers.rk_methods.ExplicitRK`); here it
becomes :class:`RKTables`, a tuple of float64 arrays and ints of the same
numba type for every method, so each function below is compiled once and
serves RK23, RK45 and DOP853 alike. The model is called by address
(``fns[0]`` its ``rhs``, ``fns[1]`` its ``drift_diffusion``, ``fns[2]`` its ``guards``; :mod:`.calls`), so the
loop does not depend on the diagram either: it compiles once per machine.

The step API (also the hybrid driver's):

* :func:`rk_step`: the stages of one attempt (``K`` rows ``0..s``, the last
  one ``f(t + h, y_new)``, first-same-as-last);
* :func:`rk_error_norm`: scipy's norm of the error estimate (RMS of
  ``h K^T E / scale``, or DOP853's two estimators);
* :func:`rk_advance`: one accepted step with scipy's step control (safety
  0.9, factors in [0.2, 10], exponent ``-1 / (error_order + 1)``, no growth
  right after a rejection, ``min_step = 10 |nextafter(t) - t|``, the last
  step landing on the bound);
* :func:`rk_dense` / :func:`rk_value`: the dense output's coefficients of an
  accepted step (DOP853's three extra stages evaluated there) and its value;
* :func:`rk_initial_step`: scipy's ``select_initial_step``.

The sums run over the tableau's rows in order (scipy's ``np.dot`` over the
stages, zero weights included); numpy's ``dot`` may round differently in
the last bit, so against scipy as installed the steps agree to rounding
(their sizes to 1e-10 and better on smooth problems).

The model is evaluated at ``min(t, t_limit)``: a segment ending at a
breakpoint ``t_b`` sees its blocks before the jump (``t_limit =
nextafter(t_b, -inf)``).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ...solvers.rk_methods import rk_method
from . import rk_unrolled as unrolled
from .ode_support import _rhs, copy_into, dop853_norm

__all__ = ["MAX_FACTOR", "MIN_FACTOR", "SAFETY", "RKTables", "rk_advance", "rk_dense", "rk_error_norm",
           "rk_initial_step", "rk_step", "rk_tables", "rk_value"]

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
#: ``RKTables.error_kind`` / ``dense_kind``: scipy's ``RungeKutta`` (E, P) or DOP853's rules.
EMBEDDED, DOP853 = 0, 1


class RKTables(NamedTuple):
    """An :class:`~blockflow.solvers.rk_methods.ExplicitRK` as the compiled loop reads it.

    With ``s`` stages, ``x`` extra stages of the dense output and
    ``S = s + 1 + x`` rows of ``K`` (the stages, ``f(t + h, y_new)``, the
    extra stages).

    Attributes
    ----------
    A : ndarray
        ``(S, S)`` stage weights: rows ``0..s-1`` the tableau, row ``s``
        zero, rows ``s+1..`` the extra stages.
    c : ndarray
        ``(S,)`` stage times (``c[s] = 1``).
    b : ndarray
        ``(s,)`` solution weights.
    E, E3 : ndarray
        ``(s + 1,)`` error weights (DOP853: ``E5`` and ``E3``; others: ``E``, zeros).
    P : ndarray
        ``(S, d)``: ``Q = K^T P`` (polynomial dense output) or DOP853's ``D^T``.
    n_stages, n_rows, n_dense, n_extra : int
        ``s``, ``S``, the rows of ``Q`` (:func:`rk_dense`) and ``x``.
    error_order : int
        The error estimator's order.
    error_kind, dense_kind : int
        :data:`EMBEDDED` or :data:`DOP853`.
    method_id : int
        The method's unrolled code in :mod:`.rk_unrolled` (its index there), or -1: the
        table-driven loop (a method registered after the code was generated).
    """

    A: np.ndarray
    c: np.ndarray
    b: np.ndarray
    E: np.ndarray
    E3: np.ndarray
    P: np.ndarray
    n_stages: int
    n_rows: int
    n_dense: int
    n_extra: int
    error_order: int
    error_kind: int
    dense_kind: int
    method_id: int


@functools.cache
def rk_tables(name: str) -> RKTables:
    """The tables of the explicit method ``name`` ("RK23", "RK45", "DOP853", "dopri5", "dop853").

    Parameters
    ----------
    name : str
        A method of :data:`blockflow.solvers.rk_methods.RK_METHODS` or an alias.

    Returns
    -------
    RKTables
        The same numba type for every method (arrays read-only: shared).
    """
    m = rk_method(name)
    s, x = m.n_stages, m.n_extra
    rows = s + 1 + x
    A = np.zeros((rows, rows))
    A[:s, :s] = m.A
    c = np.zeros(rows)
    c[:s], c[s] = m.c, 1.0
    if x:
        A[s + 1:, :m.A_extra.shape[1]] = m.A_extra
        c[s + 1:] = m.c_extra
    E3 = np.zeros(s + 1) if m.E3 is None else m.E3.astype(float)
    if m.dense == "polynomial":
        P = np.zeros((rows, m.P.shape[1]))
        P[:s + 1] = m.P
        n_dense, dense_kind = m.P.shape[1], EMBEDDED
    else:
        P = np.ascontiguousarray(m.D.T)
        n_dense, dense_kind = 3 + m.D.shape[0], DOP853
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (A, c, m.b, m.E, E3, P)]
    for a in arrays:
        a.flags.writeable = False
    return RKTables(*arrays, s, rows, n_dense, x, m.error_order, EMBEDDED if m.error == "embedded" else DOP853,
                    dense_kind, _unrolled_id(m))


def _unrolled_id(method) -> int:
    """The index of ``method``'s unrolled code in :mod:`.rk_unrolled`, -1 where it has none (or the
    code was generated from other coefficients)."""
    from .rk_codegen import fingerprint

    if method.name not in unrolled.METHODS:
        return -1
    i = unrolled.METHODS.index(method.name)
    return i if unrolled.FINGERPRINTS[i] == fingerprint(method) else -1


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False, inline="always")
def _stage(fns, tab, s, t, h, y, k, t_limit, K, ys):
    """Stage ``s``: ``K[s] = f(t + c_s h, y + h sum_j a_sj K_j)`` (``ys`` scratch)."""
    A = tab.A
    n = y.size
    for i in range(n):
        ys[i] = 0.0
    for j in range(s):          # every state's sum in tableau order, as scipy's dot; row by row
        a = A[s, j]
        if a != 0.0:
            for i in range(n):
                ys[i] += K[j, i] * a
    for i in range(n):
        ys[i] = y[i] + ys[i] * h
    _rhs(fns, t + tab.c[s] * h, ys, k, K[s], t_limit)


@njit(cache=True, error_model="numpy", _nrt=False)
def rk_step(fns, tab, t, y, f, h, k, t_limit, K, y_new, f_new):
    """One attempt of size ``h`` from ``(t, y)`` with ``f = y'(t)`` (scipy's ``rk_step``).

    Parameters
    ----------
    fns : ndarray
        int64 addresses; ``fns[0]`` the model's ``rhs``.
    tab : RKTables
        The method (:func:`rk_tables`).
    t, h : float
        The step's start and size.
    y, f : ndarray
        ``(n,)`` the state at ``t`` and its derivative.
    k : ndarray
        The model's values (parameters, held outputs).
    t_limit : float
        The model is evaluated at ``min(t, t_limit)``.
    K : ndarray
        ``(tab.n_rows, n)``: receives the stages in rows ``0..s-1`` and
        ``f(t + h, y_new)`` in row ``s``.
    y_new, f_new : ndarray
        ``(n,)``: receive the solution at ``t + h`` and its derivative.

    Notes
    -----
    ``s`` evaluations of the model (the first stage is ``f``).
    """
    if unrolled.stages(tab.method_id, fns, t, y, f, h, k, t_limit, K, y_new, f_new):
        return
    s = tab.n_stages
    copy_into(K[0], f)
    for r in range(1, s):
        _stage(fns, tab, r, t, h, y, k, t_limit, K, y_new)      # y_new is scratch until the solution
    b = tab.b
    for i in range(y.size):
        acc = 0.0
        for j in range(s):
            acc += K[j, i] * b[j]
        y_new[i] = y[i] + h * acc
    _rhs(fns, t + h, y_new, k, f_new, t_limit)
    copy_into(K[s], f_new)


@njit(cache=True, error_model="numpy", _nrt=False)
def rk_error_norm(tab, K, h, y, y_new, rtol, atol):
    """scipy's error norm of the step in ``K`` with ``scale = atol + max(|y|, |y_new|) rtol``.

    ``EMBEDDED``: ``rms(h K^T E / scale)``; ``DOP853``: with
    ``e5 = ||K^T E5 / scale||^2`` and ``e3 = ||K^T E3 / scale||^2``,
    ``|h| e5 / sqrt(n (e5 + 0.01 e3))`` (0 when both are 0). ``atol`` is
    ``(n,)``; a NaN state gives a NaN norm (a rejection).
    """
    found = unrolled.error(tab.method_id, K, h, y, y_new, rtol, atol)
    if found >= 0.0 or found != found:
        return found
    n = y.size
    E, E3 = tab.E, tab.E3
    rows = tab.n_stages + 1
    s1 = 0.0
    s3 = 0.0
    for i in range(n):
        acc = 0.0
        acc3 = 0.0
        for j in range(rows):
            acc += K[j, i] * E[j]
            acc3 += K[j, i] * E3[j]
        a_old, a_new = abs(y[i]), abs(y_new[i])
        scale = atol[i] + (a_new if a_new > a_old or a_new != a_new else a_old) * rtol      # np.maximum
        if tab.error_kind == EMBEDDED:
            e = acc * h / scale
            s1 += e * e
        else:
            e5 = acc / scale
            e3 = acc3 / scale
            s1 += e5 * e5
            s3 += e3 * e3
    if tab.error_kind == EMBEDDED:
        return math.sqrt(s1) / math.sqrt(n)
    return dop853_norm(h, s1, s3, n)


# The step API's entry points (rk_advance, rk_dense, rk_value) are inlined where they are called and pass
# the method on as its ints: a call that takes RKTables (six arrays, ~50 machine words) costs more than a
# stage of a small model (measured on S3: 2.9 ms -> 1.7 ms for rk_advance alone).
@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def rk_advance(fns, tab, t, y, f, h_abs, t_bound, max_step, k, t_limit, rtol, atol, K, y_new, f_new):
    """One accepted step from ``(t, y)`` towards ``t_bound`` (> t), scipy's ``RungeKutta._step_impl``.

    Returns
    -------
    tuple
        ``(ok, t_new, h, h_abs, nfev)``: ``ok`` False when the step fell
        below ``min_step = 10 |nextafter(t, inf) - t|`` (scipy's "step size
        too small"; also a NaN step); ``h`` the step taken, ``h_abs`` the
        next step's proposal; ``nfev`` model evaluations. ``K``, ``y_new``,
        ``f_new`` hold the accepted step (:func:`rk_step`).
    """
    if tab.method_id >= 0:
        return _advance_unrolled(fns, tab.method_id, tab.n_stages, tab.error_order, t, y, f, h_abs, t_bound,
                                 max_step, k, t_limit, rtol, atol, K, y_new, f_new)
    return _advance_table(fns, tab, t, y, f, h_abs, t_bound, max_step, k, t_limit, rtol, atol, K, y_new, f_new)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False, inline="always")
def _first_proposal(t, h_abs, max_step):
    """``(min_step, h_abs)``: scipy's smallest step at ``t`` and the proposal clipped to ``[min_step, max_step]``."""
    min_step = 10 * abs(np.nextafter(t, np.inf) - t)
    if h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    return min_step, h_abs


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False, inline="always")
def _factor(err, exponent, rejected):
    """``(accepted, factor)`` for an attempt with error norm ``err``: scipy's step control."""
    if err < 1:
        if err == 0:
            factor = MAX_FACTOR
        else:
            factor = SAFETY * err ** exponent
            if not factor < MAX_FACTOR:
                factor = MAX_FACTOR
        if rejected and not factor < 1.0:
            factor = 1.0
        return True, factor
    factor = SAFETY * err ** exponent
    if not factor > MIN_FACTOR:           # also for NaN, as Python's max(0.2, nan)
        factor = MIN_FACTOR
    return False, factor


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _advance_unrolled(fns, method_id, n_stages, error_order, t, y, f, h_abs, t_bound, max_step, k, t_limit, rtol,
                      atol, K, y_new, f_new):
    """:func:`rk_advance` for a method with unrolled code (:mod:`.rk_unrolled`), given by its ints."""
    exponent = -1.0 / (error_order + 1)
    min_step, h_abs = _first_proposal(t, h_abs, max_step)
    rejected = False
    nfev = 0
    while True:
        if not h_abs >= min_step:         # also a NaN step (scipy would loop on it for ever)
            return False, t, 0.0, h_abs, nfev
        t_new = t + h_abs
        if t_new - t_bound > 0:
            t_new = t_bound
        h = t_new - t
        h_abs = abs(h)
        unrolled.stages(method_id, fns, t, y, f, h, k, t_limit, K, y_new, f_new)
        nfev += n_stages
        accepted, factor = _factor(unrolled.error(method_id, K, h, y, y_new, rtol, atol), exponent, rejected)
        if accepted:
            return True, t_new, h, h_abs * factor, nfev
        h_abs *= factor
        rejected = True


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _advance_table(fns, tab, t, y, f, h_abs, t_bound, max_step, k, t_limit, rtol, atol, K, y_new, f_new):
    """:func:`rk_advance` for a method without unrolled code: the table-driven :func:`rk_step`."""
    exponent = -1.0 / (tab.error_order + 1)
    min_step, h_abs = _first_proposal(t, h_abs, max_step)
    rejected = False
    nfev = 0
    while True:
        if not h_abs >= min_step:
            return False, t, 0.0, h_abs, nfev
        t_new = t + h_abs
        if t_new - t_bound > 0:
            t_new = t_bound
        h = t_new - t
        h_abs = abs(h)
        rk_step(fns, tab, t, y, f, h, k, t_limit, K, y_new, f_new)
        nfev += tab.n_stages
        accepted, factor = _factor(rk_error_norm(tab, K, h, y, y_new, rtol, atol), exponent, rejected)
        if accepted:
            return True, t_new, h, h_abs * factor, nfev
        h_abs *= factor
        rejected = True


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def rk_dense(fns, tab, t_old, h, y_old, y_new, k, t_limit, K, Q):
    """The dense output of the accepted step ``(t_old, y_old) -> y_new`` of size ``h`` into ``Q``.

    ``Q`` is ``(tab.n_dense, n)``. ``EMBEDDED``: ``Q = (K^T P)^T`` (no
    evaluation). ``DOP853``: the extra stages first (``K`` rows ``s+1..``,
    ``tab.n_extra`` evaluations), then scipy's ``F``: ``F0 = y_new - y_old``,
    ``F1 = h f_old - F0``, ``F2 = 2 F0 - h (f_new + f_old)``, ``F3.. = h D K``.
    """
    if not unrolled.dense(tab.method_id, fns, t_old, h, y_old, y_new, k, t_limit, K, Q):
        _dense_table(fns, tab, t_old, h, y_old, y_new, k, t_limit, K, Q)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _dense_table(fns, tab, t_old, h, y_old, y_new, k, t_limit, K, Q):
    """:func:`rk_dense` for a method without unrolled code."""
    n = y_old.size
    P = tab.P
    s = tab.n_stages
    if tab.dense_kind == EMBEDDED:
        for d in range(tab.n_dense):
            for i in range(n):
                acc = 0.0
                for j in range(s + 1):
                    acc += K[j, i] * P[j, d]
                Q[d, i] = acc
        return
    for r in range(s + 1, tab.n_rows):
        _stage(fns, tab, r, t_old, h, y_old, k, t_limit, K, Q[0])    # Q[0] is scratch until F is written
    for i in range(n):
        f_old = K[0, i]
        delta = y_new[i] - y_old[i]
        Q[0, i] = delta
        Q[1, i] = h * f_old - delta
        Q[2, i] = 2 * delta - h * (K[s, i] + f_old)
    for d in range(tab.n_dense - 3):
        for i in range(n):
            acc = 0.0
            for j in range(tab.n_rows):
                acc += K[j, i] * P[j, d]
            Q[3 + d, i] = h * acc


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def rk_value(tab, t_old, h, y_old, Q, t, out):
    """The dense output of the step ``(t_old, h)`` with coefficients ``Q`` at ``t``, into ``out``.

    ``EMBEDDED``: ``y_old + h sum_d Q_d x^(d+1)``; ``DOP853``: scipy's
    ``Dop853DenseOutput`` (Horner in ``x`` and ``1 - x``); ``x = (t - t_old) / h``.
    """
    _value(tab.dense_kind, tab.n_dense, t_old, h, y_old, Q, t, out)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)
def _value(dense_kind, m, t_old, h, y_old, Q, t, out):
    """:func:`rk_value` given the method's dense-output rule and number of coefficients ``m``."""
    x = (t - t_old) / h
    for i in range(y_old.size):
        out[i] = value_of(dense_kind, m, x, h, y_old, Q, i)


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def value_of(dense_kind, m, x, h, y_old, Q, i):
    """Element ``i`` of the dense output at ``x = (t - t_old) / h`` (:func:`rk_value`, one element: the
    hybrid driver interpolates only the states its guards read, by this same arithmetic)."""
    if dense_kind == EMBEDDED:
        acc = 0.0
        p = 1.0
        for d in range(m):
            p *= x
            acc += Q[d, i] * p
        return y_old[i] + h * acc
    v = 0.0
    for r in range(m - 1, -1, -1):
        v += Q[r, i]
        if (m - 1 - r) % 2 == 0:
            v *= x
        else:
            v *= 1 - x
    return v + y_old[i]


@njit(cache=True, error_model="numpy", _nrt=True)
def rk_initial_step(fns, tab, t0, y0, f0, k, t_limit, rtol, atol, max_step, direction, t_bound):
    """scipy's ``select_initial_step`` (Hairer, Nørsett & Wanner II.4) for the method's error order.

    Reference-counted, said so (``_nrt=True``): it allocates its two work vectors, and the hybrid
    driver, which calls it after every event, is compiled without NRT (a callee would inherit that).

    ``direction`` is +1 or -1, ``t_bound`` the end of the span (the step is
    at most ``|t_bound - t0|`` and ``max_step``). Returns ``(h_abs, nfev)``:
    one evaluation of the model, none for an empty span (``h_abs = 0``).
    """
    n = y0.size
    span = abs(t_bound - t0)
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
        y1[i] = y0[i] + h0 * direction * f0[i]
    f1 = np.empty(n)
    _rhs(fns, t0 + h0 * direction, y1, k, f1, t_limit)
    s2 = 0.0
    for i in range(n):
        scale = atol[i] + abs(y0[i]) * rtol
        s2 += ((f1[i] - f0[i]) / scale) ** 2
    d2 = math.sqrt(s2) / math.sqrt(n) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / (tab.error_order + 1))
    return min(100 * h0, h1, span, max_step), 1
