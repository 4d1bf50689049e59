"""The step API of the one explicit Runge–Kutta loop (blockflow.compiled.kernels.rk) against scipy.

One compiled function per step part serves RK23, RK45 and DOP853 (their tables
are one numba type); each part is checked against scipy's solver of the same
method on one step of a Van der Pol oscillator, called by address as a model is.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

import scipy.integrate as si  # noqa: E402
from numba import carray, cfunc, njit  # noqa: E402
from scipy.integrate._ivp import rk as scipy_rk  # noqa: E402

from blockflow.compiled.kernels import rk  # noqa: E402
from blockflow.compiled.kernels.calls import SIGNATURE4  # noqa: E402
from blockflow.errors import ParameterError  # noqa: E402
from blockflow.solvers.rk_methods import RK_METHODS, ExplicitRK, rk_method  # noqa: E402

METHODS = ("RK23", "RK45", "DOP853")
MU = 2.0


@cfunc(SIGNATURE4, cache=True)
def _van_der_pol(t, xp, kp, dxp):
    x, k, dx = carray(xp, 2), carray(kp, 1), carray(dxp, 2)
    dx[0] = x[1]
    dx[1] = k[0] * (1.0 - x[0] * x[0]) * x[1] - x[0]


def _f(t, x):
    return np.array([x[1], MU * (1.0 - x[0] ** 2) * x[1] - x[0]])


FNS = np.array([_van_der_pol.address], dtype=np.int64)
K_VALUES = np.array([MU])
RTOL, ATOL = 1e-6, np.full(2, 1e-9)


@njit
def _one_step(fns, tab, t0, y0, k, rtol, atol, t_bound):
    """The first step as scipy's solver takes it: initial step, one accepted step, its dense output."""
    n = y0.size
    f0 = np.empty(n)
    rk._rhs(fns, t0, y0, k, f0, np.inf)
    h_abs, _ = rk.rk_initial_step(fns, tab, t0, y0, f0, k, np.inf, rtol, atol, np.inf, 1.0, t_bound)
    K = np.empty((tab.n_rows, n))
    y_new, f_new = np.empty(n), np.empty(n)
    ok, t_new, h, h_next, nfev = rk.rk_advance(fns, tab, t0, y0, f0, h_abs, t_bound, np.inf, k, np.inf, rtol,
                                               atol, K, y_new, f_new)
    Q = np.empty((tab.n_dense, n))
    rk.rk_dense(fns, tab, t0, h, y0, y_new, k, np.inf, K, Q)
    mids = np.empty((3, n))
    for j in range(3):
        rk.rk_value(tab, t0, h, y0, Q, t0 + h * (j + 1) / 4, mids[j])
    return h_abs, ok, t_new, h_next, y_new, f_new, mids


@pytest.mark.parametrize("name", METHODS)
def test_coefficients_are_scipys(name):
    method, solver = rk_method(name), getattr(scipy_rk, name)
    s = solver.n_stages
    np.testing.assert_array_equal(method.A[:, :solver.A.shape[1]], solver.A)
    np.testing.assert_array_equal(method.b, solver.B)
    np.testing.assert_array_equal(method.c, solver.C[:s])
    assert (method.order, method.error_order) == (solver.order, solver.error_estimator_order)
    if name == "DOP853":
        np.testing.assert_array_equal(method.E, solver.E5)
        np.testing.assert_array_equal(method.E3, solver.E3)
        np.testing.assert_array_equal(method.D, solver.D)
        np.testing.assert_array_equal(method.A_extra, solver.A_EXTRA)
    else:
        np.testing.assert_array_equal(method.P, solver.P)


def test_aliases_and_unknown_names():
    assert rk_method("dopri5") is RK_METHODS["RK45"] and rk_method("dop853") is RK_METHODS["DOP853"]
    with pytest.raises(ParameterError, match="'RK99' is not an explicit"):
        rk_method("RK99")


def test_a_tableau_that_is_not_explicit_is_refused():
    m = RK_METHODS["RK23"]
    with pytest.raises(ParameterError, match="on or above its diagonal"):
        ExplicitRK("bad", 3, 2, np.ones((3, 3)), m.b, m.c, m.E, P=m.P)


def test_tables_are_one_numba_type():
    from numba import typeof

    assert len({typeof(rk.rk_tables(name)) for name in METHODS}) == 1


@pytest.mark.parametrize("name", METHODS)
def test_one_step_is_scipys(name):
    y0 = np.array([2.0, 0.0])
    solver = getattr(si, name)(_f, 0.0, y0, 10.0, rtol=RTOL, atol=ATOL)
    h_first = solver.h_abs
    solver.step()
    h_abs, ok, t_new, h_next, y_new, f_new, mids = _one_step(FNS, rk.rk_tables(name), 0.0, y0, K_VALUES, RTOL,
                                                              ATOL, 10.0)
    assert ok
    np.testing.assert_allclose(h_abs, h_first, rtol=1e-12)
    np.testing.assert_allclose(t_new, solver.t, rtol=1e-12)
    np.testing.assert_allclose(h_next, solver.h_abs, rtol=1e-9)
    np.testing.assert_allclose(y_new, solver.y, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(f_new, solver.f, rtol=1e-12, atol=1e-15)
    dense = solver.dense_output()
    ts = [solver.t_old + (solver.t - solver.t_old) * (j + 1) / 4 for j in range(3)]
    np.testing.assert_allclose(mids, dense(np.array(ts)).T, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", METHODS)
def test_a_rejected_step_shrinks_as_scipys(name):
    """A first step far too large is rejected (factor >= 0.2) until accepted, and not grown after."""
    y0 = np.array([2.0, 0.0])
    solver = getattr(si, name)(_f, 0.0, y0, 10.0, rtol=RTOL, atol=ATOL, first_step=1.0)
    solver.step()

    tab = rk.rk_tables(name)
    K = np.empty((tab.n_rows, 2))
    y_new, f_new = np.empty(2), np.empty(2)
    out = _advance(FNS, tab, y0, K, y_new, f_new)
    ok, t_new, h, h_next, nfev = out
    assert ok and h < 0.2
    np.testing.assert_allclose(t_new, solver.t, rtol=1e-12)
    np.testing.assert_allclose(h_next, solver.h_abs, rtol=1e-9)
    assert h_next <= h * (1 + 1e-15)                     # no growth right after a rejection
    assert nfev == solver.nfev - 1                       # scipy counts f(t0) too
    np.testing.assert_allclose(y_new, solver.y, rtol=1e-12)


@njit
def _advance(fns, tab, y0, K, y_new, f_new):
    f0 = np.empty(2)
    rk._rhs(fns, 0.0, y0, K_VALUES, f0, np.inf)
    return rk.rk_advance(fns, tab, 0.0, y0, f0, 1.0, 10.0, np.inf, K_VALUES, np.inf, RTOL, ATOL, K, y_new, f_new)
