"""The explicit Runge-Kutta step of the hybrid driver, from a tableau (scipy's RK45 and RK23).

A method is data: ``tab = (A, B, C, E, P, meta)``, scipy's arrays of the
method's class (``A`` ``(s, s)``, ``B``, ``C`` ``(s,)``, ``E`` ``(s+1,)``,
``P`` ``(s+1, d)``: the dense output is ``y_old + h Q [x, x^2, ..., x^d]``
with ``Q = K^T P``) and ``meta = [s, error_estimator_order]``. The step,
error norm, step control and initial step are scipy's
(``scipy.integrate._ivp.rk``), so a run takes ``solve_ivp``'s steps (the
sums run in tableau order, where numpy's ``dot`` may round differently in
the last bit). The model comes in by address (``fns[0]`` is ``rhs``), so
this compiles once per machine.

This is the hybrid driver's own stand-in for the method-generic
:mod:`blockflow.compiled.kernels.rk` (its names and arguments), for the
methods whose dense output is a polynomial of ``K`` (RK23, RK45).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .calls import call4

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def evaluate(fns, t, y, k, dy, t_limit):
    """The model's derivative at ``min(t, t_limit)`` into ``dy``."""
    call4(fns[0], t if t < t_limit else t_limit, y, k, dy)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def rk_step(fns, tab, t, y, f, h, k, t_limit, K, y_new, ys):
    """One step of size ``h`` from ``(t, y)``, ``f = y'(t)``: the stages into ``K`` (row ``s`` is
    ``f(t + h, y_new)``), the new state into ``y_new`` (``ys`` is scratch)."""
    A, B, C = tab[0], tab[1], tab[2]
    s = int(tab[5][0])
    n = y.size
    for i in range(n):
        K[0, i] = f[i]
    for st in range(1, s):
        for i in range(n):
            acc = 0.0
            for j in range(st):
                acc += K[j, i] * A[st, j]
            ys[i] = y[i] + acc * h
        evaluate(fns, t + C[st] * h, ys, k, K[st], t_limit)
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += K[j, i] * B[j]
        y_new[i] = y[i] + h * acc
    evaluate(fns, t + h, y_new, k, K[s], t_limit)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def rk_error_norm(tab, K, h, y, y_new, rtol, atol):
    """scipy's error norm: ``rms(h K^T E / scale)``, ``scale = atol + max(|y|, |y_new|) rtol``."""
    E = tab[3]
    n = y.size
    total = 0.0
    for i in range(n):
        err = 0.0
        for j in range(E.size):
            err += K[j, i] * E[j]
        scale = atol[i] + max(abs(y[i]), abs(y_new[i])) * rtol
        e = err * h / scale
        total += e * e
    return math.sqrt(total) / math.sqrt(n)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def rk_dense(tab, K, Q):
    """``Q = K^T P``, the step's dense coefficients ``(n, d)``."""
    P = tab[4]
    for i in range(K.shape[1]):
        for d in range(P.shape[1]):
            acc = 0.0
            for j in range(P.shape[0]):
                acc += K[j, i] * P[j, d]
            Q[i, d] = acc


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def rk_value(t_old, h, y_old, Q, t, out):
    """The dense output at ``t``: ``y_old + h Q [x, x^2, ...]``, ``x = (t - t_old) / h``."""
    x = (t - t_old) / h
    for i in range(y_old.size):
        acc = 0.0
        p = 1.0
        for d in range(Q.shape[1]):
            p *= x
            acc += Q[i, d] * p
        out[i] = y_old[i] + h * acc


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def rk_initial_step(fns, t0, y0, t1, max_step, f0, order, rtol, atol, k, t_limit):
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
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, span)
    y1 = np.empty(n)
    for i in range(n):
        y1[i] = y0[i] + h0 * f0[i]
    f1 = np.empty(n)
    evaluate(fns, t0 + h0, y1, k, f1, t_limit)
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
def rk_advance(fns, tab, t, y, f, h_abs, t_bound, k, t_limit, rtol, atol, max_step, K, y_new, ys):
    """One accepted step with scipy's step control (``_step_impl``) from ``(t, y)``:
    ``(ok, t_new, h_abs_next, attempts)``; ``ok`` False when the step size collapsed."""
    exponent = -1.0 / (tab[5][1] + 1.0)
    min_step = 10 * abs(np.nextafter(t, np.inf) - t)
    if h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    rejected = False
    attempts = 0
    while True:
        if not h_abs >= min_step:           # also a NaN step (scipy would loop on it for ever)
            return False, t, h_abs, attempts
        t_new = t + h_abs
        if t_new - t_bound > 0:
            t_new = t_bound
        h = t_new - t
        h_abs = abs(h)
        rk_step(fns, tab, t, y, f, h, k, t_limit, K, y_new, ys)
        attempts += 1
        err = rk_error_norm(tab, K, h, y, y_new, rtol, atol)
        if err < 1:
            factor = MAX_FACTOR
            if err != 0:
                factor = SAFETY * err ** exponent
                if not factor < MAX_FACTOR:
                    factor = MAX_FACTOR
            if rejected and not factor < 1.0:
                factor = 1.0
            return True, t_new, h_abs * factor, attempts
        factor = SAFETY * err ** exponent
        if not factor > MIN_FACTOR:               # also for NaN, as Python's max(0.2, nan)
            factor = MIN_FACTOR
        h_abs *= factor
        rejected = True
