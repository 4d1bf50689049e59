"""The one explicit Runge–Kutta loop (:mod:`blockflow.compiled.kernels.ode`) against scipy, for RK23, RK45, DOP853.

The reference is blockflow's Python ODE path (:func:`blockflow.solvers.ode._step_through`:
scipy's solver of the same method driven step by step, the divergence stop and the
records), on a numpy twin of the test's model (a cfunc called by address, as a
diagram's model is). Two scipys:

* scipy as installed. numpy's ``dot`` sums the stages in another order than
  the kernel (tableau order), and the error estimates cancel many digits
  (DOP853: ``h^8`` against O(1) stage values), so that last-bit difference
  moves the step sizes by a little: the same steps and evaluations, and the
  same solution at common times (to 1e-9).
* scipy with its sums in tableau order (:func:`tableau_order`, the same solvers
  with ``dot`` written as a loop): the kernel's arithmetic, so the records agree
  to rounding (1e-13), which checks every formula.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

import scipy.integrate as si  # noqa: E402
import scipy.integrate._ivp.rk as scipy_rk  # noqa: E402
from numba import carray, cfunc  # noqa: E402
from scipy.integrate import DOP853  # noqa: E402
from scipy.integrate._ivp import dop853_coefficients  # noqa: E402

from blockflow.compiled.kernels import ode as kernel  # noqa: E402
from blockflow.compiled.kernels.calls import SIGNATURE4  # noqa: E402
from blockflow.compiled.kernels.rk import rk_tables  # noqa: E402
from blockflow.solvers import ode  # noqa: E402
from blockflow.solvers.rk_methods import rk_method  # noqa: E402

METHODS = ("RK23", "RK45", "DOP853")
# One model for every test (one compile): the dynamics are chosen by k[0].
OSCILLATOR, VAN_DER_POL, GROWTH, BLOW_UP, STEP_INPUT = 0.0, 1.0, 2.0, 3.0, 4.0


@cfunc(SIGNATURE4, cache=True, error_model="numpy")
def _model(t, xp, kp, dxp):
    x, k, dx = carray(xp, 2), carray(kp, 3), carray(dxp, 2)
    mode = k[0]
    if mode == 0.0:            # damped oscillator x0'' = -k1 x0 - k2 x0'
        dx[0] = x[1]
        dx[1] = -k[1] * x[0] - k[2] * x[1]
    elif mode == 1.0:          # Van der Pol, mu = k1
        dx[0] = x[1]
        dx[1] = k[1] * (1.0 - x[0] * x[0]) * x[1] - x[0]
    elif mode == 2.0:          # growth x0' = k1 x0
        dx[0] = k[1] * x[0]
        dx[1] = 0.0
    elif mode == 3.0:          # blow-up x0' = x0^2 (from 1: at t = 1)
        dx[0] = x[0] * x[0]
        dx[1] = 0.0
    else:                      # a step at t = 1: x0' = 1, then k1; x1' = t - x1
        dx[0] = 1.0 if t < 1.0 else k[1]
        dx[1] = t - x[1]


FNS = np.array([_model.address, 0, 0], dtype=np.int64)


def no_events(method, n):
    """The kernel's event arguments for a model without events."""
    tab = rk_tables(method.partition(", ")[0])
    return np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0), np.empty((tab.n_dense, n)), np.empty(2)


def numpy_rhs(k):
    """The model's numpy twin (the same expressions), for scipy."""
    mode = k[0]

    def fun(t, x):
        if mode == OSCILLATOR:
            return np.array([x[1], -k[1] * x[0] - k[2] * x[1]])
        if mode == VAN_DER_POL:
            return np.array([x[1], k[1] * (1.0 - x[0] * x[0]) * x[1] - x[0]])
        if mode == GROWTH:
            return np.array([k[1] * x[0], 0.0])
        if mode == BLOW_UP:
            return np.array([x[0] * x[0], 0.0])
        return np.array([1.0 if t < 1.0 else k[1], t - x[1]])
    return fun


def _tableau_sum(K, w):
    """``sum_j w_j K_j`` in tableau order (elementwise IEEE: the kernel's loop, for every state at once)."""
    acc = np.zeros(K.shape[1])
    for j in range(len(w)):
        acc = acc + K[j] * w[j]
    return acc


def _squared_norm(v):
    """scipy's ``norm(v)**2`` with the sum of squares in order."""
    s = 0.0
    for x in v:
        s += x * x
    return math.sqrt(s) ** 2


def _rk_step_in_tableau_order(fun, t, y, f, h, A, B, C, K):
    """scipy's ``rk_step`` with its ``dot`` products as tableau-order sums."""
    K[0] = f
    for s in range(1, len(C)):
        K[s] = fun(t + C[s] * h, y + _tableau_sum(K[:s], A[s, :s]) * h)
    y_new = y + h * _tableau_sum(K[:-1], B)
    f_new = fun(t + h, y_new)
    K[-1] = f_new
    return y_new, f_new


class TableauOrderDOP853(DOP853):
    """scipy's DOP853, its error norm and dense output with tableau-order sums (nothing else changed)."""

    def _estimate_error_norm(self, K, h, scale):
        e5 = _squared_norm(_tableau_sum(K, self.E5) / scale)
        e3 = _squared_norm(_tableau_sum(K, self.E3) / scale)
        if e5 == 0 and e3 == 0:
            return 0.0
        return np.abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * len(scale))

    def _dense_output_impl(self):
        K, h = self.K_extended, self.h_previous
        for s, (a, c) in enumerate(zip(self.A_EXTRA, self.C_EXTRA, strict=True), start=self.n_stages + 1):
            K[s] = self.fun(self.t_old + c * h, self.y_old + _tableau_sum(K[:s], a[:s]) * h)
        F = np.empty((dop853_coefficients.INTERPOLATOR_POWER, self.n))
        f_old, delta = K[0], self.y - self.y_old
        F[0] = delta
        F[1] = h * f_old - delta
        F[2] = 2 * delta - h * (self.f + f_old)
        for r in range(4):
            F[3 + r] = h * _tableau_sum(K, self.D[r])
        return scipy_rk.Dop853DenseOutput(self.t_old, self.t, self.y_old, F)


class _TableauOrderEmbedded:
    """scipy's RK23 / RK45 with the error estimate and the dense output's ``Q`` as tableau-order sums."""

    def _estimate_error_norm(self, K, h, scale):
        e = _tableau_sum(K, self.E) * h / scale
        return math.sqrt(_squared_norm(e)) / math.sqrt(e.size)

    def _dense_output_impl(self):
        Q = np.stack([_tableau_sum(self.K, self.P[:, d]) for d in range(self.P.shape[1])], axis=1)
        return scipy_rk.RkDenseOutput(self.t_old, self.t, self.y_old, Q)


class TableauOrderRK23(_TableauOrderEmbedded, si.RK23):
    pass


class TableauOrderRK45(_TableauOrderEmbedded, si.RK45):
    pass


@pytest.fixture
def tableau_order(monkeypatch):
    """blockflow's Python ODE path on scipy's solvers with tableau-order sums."""
    monkeypatch.setattr(scipy_rk, "rk_step", _rk_step_in_tableau_order)
    for name, cls in (("RK23", TableauOrderRK23), ("RK45", TableauOrderRK45), ("DOP853", TableauOrderDOP853)):
        monkeypatch.setitem(ode._SOLVERS, name, cls)


STATUS = {"success": 0, "diverged": 1, "failed": 2, "limit": 3}


def tables(method):
    """The method's tables; ``"RK45, table-driven"`` (and so on): without its unrolled code (the loop a
    method registered by a user runs)."""
    name, _, driven = method.partition(", ")
    tab = rk_tables(name)
    return tab._replace(method_id=-1) if driven else tab


def run_kernel(method, k, x0, t1, *, t0=0.0, rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=0.0,
               t_eval=None, bound=1e6, t_limit=np.inf, max_steps=10**7):
    """``ode_column``: ``(t, y (n, n_t), status, t_stop, x_stop, nfev, n_steps)``, as the reference."""
    x0 = np.asarray(x0, dtype=float)
    ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, _ = kernel.ode_column(
        FNS, tables(method), t0, t1, x0, np.asarray(k, dtype=float), rtol, np.full(x0.size, atol), max_step,
        first_step, np.empty(0) if t_eval is None else np.asarray(t_eval, dtype=float), t_eval is None, bound,
        t_limit, max_steps, *no_events(method, x0.size))
    return ts[:n_rec], ys[:n_rec].T, status, t_stop, x_stop, nfev, n_steps


def run_reference(method, k, x0, t1, *, t0=0.0, rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=None,
                  t_eval=None, bound=1e6, t_limit=np.inf):
    """blockflow's Python path (scipy's solver step by step), the model seen at ``min(t, t_limit)``."""
    fun = numpy_rhs(np.asarray(k, dtype=float))
    options = {"rtol": rtol, "atol": atol, "max_step": max_step, "first_step": first_step}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)        # scipy's overflow on the blow-up
        t, y, end, nfev, n_steps = ode._step_through(
            lambda t, x: fun(min(t, t_limit), x), t0, t1, np.asarray(x0, dtype=float), method.partition(", ")[0],
            None if t_eval is None else np.asarray(t_eval, dtype=float), bound, options)
    return t, y, STATUS[end.status], end.t_stop, end.y_stop, nfev, n_steps


def assert_same_run(got, want, rtol=1e-13):
    t, y, status, t_stop, x_stop, nfev, n_steps = got
    t_ref, y_ref, status_ref, t_stop_ref, x_stop_ref, nfev_ref, n_steps_ref = want
    assert (status, nfev, n_steps) == (status_ref, nfev_ref, n_steps_ref)
    np.testing.assert_allclose(t, t_ref, rtol=rtol, atol=0)
    np.testing.assert_allclose(y, y_ref, rtol=rtol, atol=0)
    np.testing.assert_allclose(t_stop, t_stop_ref, rtol=rtol, atol=0)
    np.testing.assert_allclose(x_stop, x_stop_ref, rtol=rtol, atol=0)


def rejections(method, nfev, n_steps, first_step_chosen=True):
    """Rejected steps of a run without dense output (one evaluation a stage of each attempt)."""
    s = rk_tables(method).n_stages
    return (nfev - 1 - first_step_chosen - s * n_steps) // s


CASES = {
    "oscillator": dict(k=(OSCILLATOR, 4.0, 0.3), x0=(1.0, 0.0), t1=10.0, rtol=1e-6, atol=1e-9),
    "van der Pol": dict(k=(VAN_DER_POL, 5.0, 0.0), x0=(2.0, 0.0), t1=20.0, rtol=1e-7, atol=1e-10),
    "van der Pol, loose": dict(k=(VAN_DER_POL, 2.0, 0.0), x0=(0.5, 1.0), t1=15.0, rtol=1e-3, atol=1e-6),
}
both = pytest.mark.parametrize("method", METHODS)
#: Each method also without its unrolled code (rk_unrolled), on the loop over its tables.
DRIVEN = (*METHODS, *(f"{m}, table-driven" for m in METHODS))


@pytest.mark.parametrize("method", DRIVEN)
@pytest.mark.parametrize("case", CASES, ids=str)
def test_steps_are_scipys_in_tableau_order(method, tableau_order, case):
    got = run_kernel(method, **CASES[case])
    assert_same_run(got, run_reference(method, **CASES[case]))
    assert got[6] > 10


@both
def test_van_der_pol_rejects_steps(method):
    # The step_rejected rule (no growth right after a rejection) is exercised.
    *_, nfev, n_steps = run_kernel(method, **CASES["van der Pol"])
    assert rejections(method, nfev, n_steps) > 0


@both
@pytest.mark.parametrize("case", CASES, ids=str)
def test_steps_are_scipys(method, case):
    """Against scipy as installed: the same steps (accepted and rejected) and evaluations, their sizes
    within 1 %, and (at the tight tolerances) the same solution at common times to 1e-9 relative.

    At rtol 1e-3 the last-bit differences of the error estimate move the step sizes by up to 2e-7 of a step
    (RK45), and the solution, whose local errors are of the size of rtol there, by a few 1e-9: the same
    case in tableau order (:func:`test_steps_are_scipys_in_tableau_order`) holds the formulas to 1e-13."""
    ts, _, status, _, _, nfev, n_steps = run_kernel(method, **CASES[case])
    ts_ref, _, status_ref, _, _, nfev_ref, n_steps_ref = run_reference(method, **CASES[case])
    assert (status, nfev, n_steps) == (status_ref, nfev_ref, n_steps_ref)
    np.testing.assert_allclose(np.diff(ts), np.diff(ts_ref), rtol=0.01)
    if CASES[case]["rtol"] > 1e-6:
        return
    t_eval = np.linspace(0.0, CASES[case]["t1"], 50)
    _, y, *_ = run_kernel(method, **CASES[case], t_eval=t_eval)
    _, y_ref, *_ = run_reference(method, **CASES[case], t_eval=t_eval)
    scale = np.abs(y_ref).max(axis=1, keepdims=True)
    assert (np.abs(y - y_ref) <= 1e-9 * scale).all()


@pytest.mark.parametrize("method", DRIVEN)
def test_dense_output_at_t_eval(method, tableau_order):
    t_eval = np.concatenate([[-1.0, 0.0], np.linspace(0.1, 20.0, 57)])       # times up to t0 get x0
    case = CASES["van der Pol"]
    got = run_kernel(method, **case, t_eval=t_eval)
    assert_same_run(got, run_reference(method, **case, t_eval=t_eval))
    np.testing.assert_array_equal(got[0], t_eval)
    np.testing.assert_array_equal(got[1][:, :2], np.array([case["x0"], case["x0"]]).T)


@both
def test_dense_output_is_scipys_interpolant(method):
    """Between the steps, scipy's own dense output of the same steps (as installed)."""
    case = CASES["oscillator"]
    t_eval = np.linspace(0.0, 10.0, 301)
    _, y, *_ = run_kernel(method, **case, t_eval=t_eval)
    solver = getattr(si, method)(numpy_rhs(np.array(case["k"])), 0.0, np.array(case["x0"]), case["t1"],
                                 rtol=case["rtol"], atol=case["atol"])
    want = np.empty((2, t_eval.size))
    want[:, 0] = case["x0"]
    while solver.status == "running":
        solver.step()
        inside = (t_eval > solver.t_old) & (t_eval <= solver.t)
        want[:, inside] = solver.dense_output()(t_eval[inside])
    np.testing.assert_allclose(y, want, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize(("method", "error"), [("RK23", 2e-6), ("RK45", 1e-8), ("DOP853", 1e-9)])
def test_dense_output_is_the_solution(method, error):
    # x'' = -4 x - 0.3 x' from (1, 0): x = e^(-0.15 t) (cos w t + 0.15 / w sin w t), w = sqrt(4 - 0.15^2)
    t_eval = np.linspace(0.0, 10.0, 301)
    _, y, *_ = run_kernel(method, k=(OSCILLATOR, 4.0, 0.3), x0=(1.0, 0.0), t1=10.0, rtol=1e-11, atol=1e-13,
                          t_eval=t_eval)
    omega = math.sqrt(4.0 - 0.15 ** 2)
    exact = np.exp(-0.15 * t_eval) * (np.cos(omega * t_eval) + 0.15 / omega * np.sin(omega * t_eval))
    np.testing.assert_allclose(y[0], exact, rtol=0, atol=error)


@pytest.mark.parametrize("method", DRIVEN)
def test_divergence_stop(method, tableau_order):
    # x' = x from 1 reaches 1e3 at ln(1e3); the step is recorded up to the crossing.
    case = dict(k=(GROWTH, 1.0, 0.0), x0=(1.0, 0.0), t1=20.0, rtol=1e-10, atol=1e-12, bound=1e3)
    got = run_kernel(method, **case)
    t, y, status, t_stop, x_stop, nfev, n_steps = got
    assert status == kernel.DIVERGED
    assert abs(t_stop - math.log(1e3)) < 1e-7
    assert abs(x_stop[0] - 1e3) < 1e-6
    assert t[-1] == t_stop and y[0, -1] == x_stop[0]
    assert_same_run(got, run_reference(method, **case))


@both
def test_divergence_stop_at_t_eval(method, tableau_order):
    case = dict(k=(GROWTH, 1.0, 0.0), x0=(1.0, 0.0), t1=20.0, rtol=1e-10, atol=1e-12, bound=1e3)
    t_eval = np.linspace(0.0, 20.0, 2001)                    # samples in the diverging step, before the crossing
    t, y, status, t_stop, x_stop, nfev, _ = run_kernel(method, **case, t_eval=t_eval)
    t_ref, y_ref, status_ref, t_stop_ref, x_stop_ref, nfev_ref, _ = run_reference(method, **case, t_eval=t_eval)
    assert status == status_ref == kernel.DIVERGED
    np.testing.assert_array_equal(t, t_eval[t_eval <= t_stop])
    np.testing.assert_allclose(y, y_ref, rtol=1e-13)
    np.testing.assert_allclose([t_stop, *x_stop], [t_stop_ref, *x_stop_ref], rtol=1e-13)
    # The Python path builds the diverging step's dense output twice (crossing, then samples); the kernel once.
    assert nfev == nfev_ref - rk_tables(method).n_extra


@both
def test_max_step_respected(method, tableau_order):
    case = dict(CASES["oscillator"], max_step=0.05)
    got = run_kernel(method, **case)
    steps = np.diff(got[0])
    assert steps.max() <= 0.05 + 2 * np.spacing(10.0)       # t + max_step, rounded
    if method == "DOP853":
        assert np.mean(np.abs(steps - 0.05) < 1e-12) > 0.9   # the limit binds
    assert_same_run(got, run_reference(method, **case))


@both
def test_first_step_used(method, tableau_order):
    case = CASES["oscillator"]
    got = run_kernel(method, **case, first_step=1e-3)
    assert got[0][1] == 1e-3
    assert_same_run(got, run_reference(method, **case, first_step=1e-3))
    assert (got[5] - 1) % rk_tables(method).n_stages == 0   # f(t0) and s an attempt: no initial-step evaluation


@pytest.mark.parametrize(("method", "late"), [("RK23", 1e-5), ("RK45", 1e-6), ("DOP853", 1e-6)])
def test_too_small_step(method, late, tableau_order):
    # x' = x^2 from 1 blows up at t = 1: the steps shrink below 10 spacings of t there (scipy's TOO_SMALL_STEP);
    # the numerical solution blows up a little later, by the method's error (RK23 at rtol 1e-6: 2.8e-6).
    case = dict(k=(BLOW_UP, 0.0, 0.0), x0=(1.0, 0.0), t1=2.0, bound=np.inf)
    got = run_kernel(method, **case)
    assert got[2] == kernel.TOO_SMALL_STEP
    assert 0.0 <= got[3] - 1.0 < late
    assert_same_run(got, run_reference(method, **case))


@both
def test_nan_slope_fails_instead_of_looping(method):
    # A NaN initial slope makes scipy's initial step NaN (and its step loop endless): the kernel fails at t0.
    got = run_kernel(method, k=(GROWTH, np.nan, 0.0), x0=(1.0, 0.0), t1=1.0)
    assert got[2] == kernel.TOO_SMALL_STEP and got[3] == 0.0 and got[6] == 0


@both
def test_step_limit(method, tableau_order, monkeypatch):
    case = CASES["oscillator"]
    t, y, status, t_stop, x_stop, nfev, n_steps = got = run_kernel(method, **case, max_steps=5)
    assert (status, n_steps, t.size) == (kernel.STEP_LIMIT, 5, 6)
    assert t_stop == t[-1] and np.array_equal(x_stop, y[:, -1])
    monkeypatch.setattr(ode, "MAX_STEPS", 5)
    assert_same_run(got, run_reference(method, **case))
    # a run that needs exactly max_steps steps succeeds
    *_, needed = run_kernel(method, **case)
    assert run_kernel(method, **case, max_steps=needed)[2] == kernel.SUCCESS


@both
def test_t_limit(method, tableau_order):
    # A segment that ends at the breakpoint t = 1 sees the model before it (at nextafter(1, -inf)):
    # x0' = 1 throughout, so x0(1) = 1; without t_limit the last stage sees the step's other side.
    case = dict(k=(STEP_INPUT, 100.0, 0.0), x0=(0.0, 0.0), t1=1.0, rtol=1e-10, atol=1e-12)
    left = float(np.nextafter(1.0, -np.inf))
    got = run_kernel(method, **case, t_limit=left)
    assert got[2] == kernel.SUCCESS
    assert abs(got[4][0] - 1.0) < 1e-12
    assert abs(got[4][1] - math.exp(-1.0)) < 1e-9             # x1' = t - x1 from 0: x1 = t - 1 + e^-t
    assert_same_run(got, run_reference(method, **case, t_limit=left))
    unlimited = run_kernel(method, **case)
    assert_same_run(unlimited, run_reference(method, **case))
    m = rk_method(method)
    if np.any((m.c == 1.0) & (m.b != 0.0)):                  # RK23's solution has no stage at t + h
        assert abs(unlimited[4][0] - 1.0) > 100 * abs(got[4][0] - 1.0)
    # beyond t_limit the model is frozen there: x1' = 1 - x1 after t = 1
    frozen = run_kernel(method, **dict(case, t1=3.0), t_limit=left)
    x1 = 1.0 + (math.exp(-1.0) - 1.0) * math.exp(-2.0)
    assert abs(frozen[4][0] - 3.0) < 1e-9 and abs(frozen[4][1] - x1) < 1e-9
    assert_same_run(frozen, run_reference(method, **dict(case, t1=3.0), t_limit=left))


@both
def test_batch_equals_columns(method):
    # Columns with their own dynamics, steps and endings: success, divergence (e^5t at 1e20), collapse
    # (x' = x^2 fails near 2e14), success.
    K = np.array([[OSCILLATOR, 4.0, 0.3], [GROWTH, 5.0, 0.0], [BLOW_UP, 0.0, 0.0], [VAN_DER_POL, 5.0, 0.0]])
    X0 = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    t_eval = np.linspace(0.0, 12.0, 49)
    atol = np.full(2, 1e-9)
    tab = rk_tables(method)
    YS, n_rec, status, t_stop, X_stop, nfev, n_steps = kernel.ode_batch(
        FNS, tab, 0.0, 12.0, X0, K, 1e-7, atol, np.inf, 0.0, t_eval, 1e20, np.inf, 10**7)
    assert list(status) == [kernel.SUCCESS, kernel.DIVERGED, kernel.TOO_SMALL_STEP, kernel.SUCCESS]
    for b in range(K.shape[0]):
        ts, ys, r, s, stop, x_stop, fe, st, _ = kernel.ode_column(
            FNS, tab, 0.0, 12.0, X0[b], K[b], 1e-7, atol, np.inf, 0.0, t_eval, False, 1e20, np.inf, 10**7,
            *no_events(method, 2))
        assert (n_rec[b], status[b], t_stop[b], nfev[b], n_steps[b]) == (r, s, stop, fe, st)
        np.testing.assert_array_equal(YS[b, :r], ys[:r])
        np.testing.assert_array_equal(X_stop[b], x_stop)
        assert np.isnan(YS[b, r:]).all()
    assert n_rec[1] < t_eval.size and n_rec[2] < t_eval.size


def test_the_unrolled_code_is_the_generators_output():
    """rk_unrolled.py is what rk_codegen writes from the registered tableaux (run
    ``python -m blockflow.compiled.kernels.rk_codegen`` after changing one), and every registered
    method runs its unrolled code."""
    from blockflow.compiled.kernels import rk_codegen

    assert rk_codegen.TARGET.read_text() == rk_codegen.source()
    assert [rk_tables(m).method_id for m in METHODS] == [0, 1, 2]
