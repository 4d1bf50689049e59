"""The compiled DOP853 kernel (:mod:`blockflow.compiled.kernels.ode_dop853`) against scipy's ``DOP853``.

The reference is blockflow's Python ODE path (:func:`blockflow.solvers.ode._step_through`:
scipy's solver driven step by step, the divergence stop and the records), on
numpy twins of the compiled model. Two scipys:

* scipy as installed. numpy's ``dot`` sums the stages in another order than
  the kernel (tableau order), and DOP853's error estimate cancels nine digits
  and more (``h^8`` against O(1) stage values), so that last-bit difference
  moves the step sizes by 1e-10 to 3e-6 of a step: the same steps and
  evaluations, and the same solution at common times (to 1e-9).
* scipy with its sums in tableau order (:class:`TableauOrderDOP853`, the same
  solver with ``dot`` written as a loop): the kernel's arithmetic, so the
  records agree to rounding (1e-13), which checks every formula.
"""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

import scipy.integrate._ivp.rk as scipy_rk  # noqa: E402
from scipy.integrate import DOP853  # noqa: E402
from scipy.integrate._ivp import dop853_coefficients  # noqa: E402

from blockflow.compiled import module  # noqa: E402
from blockflow.compiled.kernels import ode_dop853  # noqa: E402
from blockflow.solvers import ode  # noqa: E402

# One generated module for every test (one compile): the dynamics are chosen by k[0].
OSCILLATOR, VAN_DER_POL, GROWTH, BLOW_UP, STEP_INPUT = 0.0, 1.0, 2.0, 3.0, 4.0
MODEL_SOURCE = '''
N_STATES = 2
N_NOISE = 0
N_GUARDS = 0


@njit(cache=True)
def rhs(t, x, k, dx):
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


@njit(cache=True)
def drift_diffusion(t, x, k, dx, g):
    rhs(t, x, k, dx)


@njit(cache=True)
def guards(t, x, k, g):
    pass
'''


def no_events(n):
    """The kernel's event arguments for a model without events."""
    return np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0), np.empty((7, n)), np.empty(2)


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


@pytest.fixture(scope="module")
def compiled():
    return module.load(MODEL_SOURCE)


@pytest.fixture
def tableau_order(monkeypatch):
    """blockflow's Python ODE path on :class:`TableauOrderDOP853`."""
    monkeypatch.setattr(scipy_rk, "rk_step", _rk_step_in_tableau_order)
    monkeypatch.setitem(ode._SOLVERS, "DOP853", TableauOrderDOP853)


STATUS = {"success": 0, "diverged": 1, "failed": 2, "limit": 3}


def run_kernel(compiled, k, x0, t1, *, t0=0.0, rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=0.0,
               t_eval=None, bound=1e6, t_limit=np.inf, max_steps=10**7):
    """``dop853_column``: ``(t, y (n, n_t), status, t_stop, x_stop, nfev, n_steps)``, as the reference."""
    x0 = np.asarray(x0, dtype=float)
    ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, _ = compiled.dop853_column(
        t0, t1, x0, np.asarray(k, dtype=float), rtol, np.full(x0.size, atol), max_step, first_step,
        np.empty(0) if t_eval is None else np.asarray(t_eval, dtype=float), t_eval is None, bound, t_limit,
        max_steps, *no_events(x0.size))
    return ts[:n_rec], ys[:n_rec].T, status, t_stop, x_stop, nfev, n_steps


def run_reference(k, x0, t1, *, t0=0.0, rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=None, t_eval=None,
                  bound=1e6, t_limit=np.inf):
    """blockflow's Python path (scipy's DOP853 step by step), the model seen at ``min(t, t_limit)``."""
    fun = numpy_rhs(np.asarray(k, dtype=float))
    options = {"rtol": rtol, "atol": atol, "max_step": max_step, "first_step": first_step}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)        # scipy's overflow on the blow-up
        t, y, end, nfev, n_steps = ode._step_through(
            lambda t, x: fun(min(t, t_limit), x), t0, t1, np.asarray(x0, dtype=float), "DOP853",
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


def rejections(nfev, n_steps, first_step_chosen=True):
    """Rejected steps of a run without dense output (12 evaluations an attempt)."""
    return (nfev - 1 - first_step_chosen - 12 * n_steps) // 12


def test_coefficients_are_scipys():
    """Every nonzero coefficient of scipy's extended tableau is the kernel's constant, bit for bit."""
    named = re.compile(r"(A|B|C|D|E5_|E3_)853(_[0-9]+)+")
    constants = {name: value for name, value in vars(ode_dop853).items() if named.fullmatch(name)}
    expected = {}
    for s in list(range(1, 12)) + [13, 14, 15]:           # the 12th row is B (y_new)
        expected |= {f"A853_{s}_{j}": dop853_coefficients.A[s, j] for j in range(s)}
        expected[f"C853_{s}"] = dop853_coefficients.C[s]
    for name, weights in (("B853", dop853_coefficients.B), ("E5_853", dop853_coefficients.E5),
                          ("E3_853", dop853_coefficients.E3)):
        expected |= {f"{name}_{j}": w for j, w in enumerate(weights)}
    expected |= {f"D853_{r}_{j}": dop853_coefficients.D[r, j] for r in range(4) for j in range(16)}
    assert constants == {name: value for name, value in expected.items() if value != 0.0}
    np.testing.assert_array_equal(dop853_coefficients.A[12, :12], dop853_coefficients.B)


CASES = {
    "oscillator": dict(k=(OSCILLATOR, 4.0, 0.3), x0=(1.0, 0.0), t1=10.0, rtol=1e-6, atol=1e-9),
    "van der Pol": dict(k=(VAN_DER_POL, 5.0, 0.0), x0=(2.0, 0.0), t1=20.0, rtol=1e-8, atol=1e-10),
    "van der Pol, loose": dict(k=(VAN_DER_POL, 2.0, 0.0), x0=(0.5, 1.0), t1=15.0, rtol=1e-3, atol=1e-6),
}


@pytest.mark.parametrize("case", CASES, ids=str)
def test_steps_are_scipys_in_tableau_order(compiled, tableau_order, case):
    got = run_kernel(compiled, **CASES[case])
    assert_same_run(got, run_reference(**CASES[case]))
    assert got[6] > 10


def test_van_der_pol_rejects_steps(compiled):
    # The step_rejected rule (no growth right after a rejection) is exercised.
    *_, nfev, n_steps = run_kernel(compiled, **CASES["van der Pol"])
    assert rejections(nfev, n_steps) > 0


@pytest.mark.parametrize("case", CASES, ids=str)
def test_steps_are_scipys(compiled, case):
    """Against scipy as installed: the same steps (accepted and rejected) and evaluations, and the same
    solution at common times to 1e-9 relative. The step times themselves differ by the error estimate's
    rounding (see the module docstring; up to 3e-6 of a step on the Van der Pol case)."""
    *_, status, _, _, nfev, n_steps = run_kernel(compiled, **CASES[case])
    *_, status_ref, _, _, nfev_ref, n_steps_ref = run_reference(**CASES[case])
    assert (status, nfev, n_steps) == (status_ref, nfev_ref, n_steps_ref)
    t_eval = np.linspace(0.0, CASES[case]["t1"], 50)
    _, y, *_ = run_kernel(compiled, **CASES[case], t_eval=t_eval)
    _, y_ref, *_ = run_reference(**CASES[case], t_eval=t_eval)
    scale = np.abs(y_ref).max(axis=1, keepdims=True)
    assert (np.abs(y - y_ref) <= 1e-9 * scale).all()


def test_dense_output_at_t_eval(compiled, tableau_order):
    t_eval = np.concatenate([[-1.0, 0.0], np.linspace(0.1, 20.0, 57)])       # times up to t0 get x0
    case = CASES["van der Pol"]
    got = run_kernel(compiled, **case, t_eval=t_eval)
    assert_same_run(got, run_reference(**case, t_eval=t_eval))
    np.testing.assert_array_equal(got[0], t_eval)
    np.testing.assert_array_equal(got[1][:, :2], np.array([case["x0"], case["x0"]]).T)


def test_dense_output_is_scipys_interpolant(compiled):
    """Between the steps, scipy's own dense output of the same steps (as installed)."""
    case = CASES["oscillator"]
    t_eval = np.linspace(0.0, 10.0, 301)
    _, y, *_ = run_kernel(compiled, **case, t_eval=t_eval)
    solver = DOP853(numpy_rhs(np.array(case["k"])), 0.0, np.array(case["x0"]), case["t1"], rtol=case["rtol"],
                    atol=case["atol"])
    want = np.empty((2, t_eval.size))
    want[:, 0] = case["x0"]
    while solver.status == "running":
        solver.step()
        inside = (t_eval > solver.t_old) & (t_eval <= solver.t)
        want[:, inside] = solver.dense_output()(t_eval[inside])
    np.testing.assert_allclose(y, want, rtol=1e-7, atol=1e-10)


def test_dense_output_is_the_solution(compiled):
    # x'' = -4 x - 0.3 x' from (1, 0): x = e^(-0.15 t) (cos w t + 0.15 / w sin w t), w = sqrt(4 - 0.15^2)
    t_eval = np.linspace(0.0, 10.0, 301)
    _, y, *_ = run_kernel(compiled, k=(OSCILLATOR, 4.0, 0.3), x0=(1.0, 0.0), t1=10.0, rtol=1e-11, atol=1e-13,
                          t_eval=t_eval)
    omega = math.sqrt(4.0 - 0.15 ** 2)
    exact = np.exp(-0.15 * t_eval) * (np.cos(omega * t_eval) + 0.15 / omega * np.sin(omega * t_eval))
    np.testing.assert_allclose(y[0], exact, rtol=0, atol=1e-9)


def test_divergence_stop(compiled, tableau_order):
    # x' = x from 1 reaches 1e3 at ln(1e3); the step is recorded up to the crossing.
    case = dict(k=(GROWTH, 1.0, 0.0), x0=(1.0, 0.0), t1=20.0, rtol=1e-12, atol=1e-12, bound=1e3)
    got = run_kernel(compiled, **case)
    t, y, status, t_stop, x_stop, nfev, n_steps = got
    assert status == ode_dop853.DIVERGED
    assert abs(t_stop - math.log(1e3)) < 1e-9
    assert abs(x_stop[0] - 1e3) < 1e-6
    assert t[-1] == t_stop and y[0, -1] == x_stop[0]
    assert_same_run(got, run_reference(**case))


def test_divergence_stop_at_t_eval(compiled, tableau_order):
    case = dict(k=(GROWTH, 1.0, 0.0), x0=(1.0, 0.0), t1=20.0, rtol=1e-12, atol=1e-12, bound=1e3)
    t_eval = np.linspace(0.0, 20.0, 2001)                    # samples in the diverging step, before the crossing
    t, y, status, t_stop, x_stop, nfev, _ = run_kernel(compiled, **case, t_eval=t_eval)
    t_ref, y_ref, status_ref, t_stop_ref, x_stop_ref, nfev_ref, _ = run_reference(**case, t_eval=t_eval)
    assert status == status_ref == ode_dop853.DIVERGED
    np.testing.assert_array_equal(t, t_eval[t_eval <= t_stop])
    np.testing.assert_allclose(y, y_ref, rtol=1e-13)
    np.testing.assert_allclose([t_stop, *x_stop], [t_stop_ref, *x_stop_ref], rtol=1e-13)
    # The Python path builds the diverging step's dense output twice (crossing, then samples); the kernel once.
    assert nfev == nfev_ref - 3


def test_max_step_respected(compiled, tableau_order):
    case = dict(CASES["oscillator"], max_step=0.05)
    got = run_kernel(compiled, **case)
    steps = np.diff(got[0])
    assert steps.max() <= 0.05 + 2 * np.spacing(10.0)       # t + max_step, rounded
    assert np.mean(np.abs(steps - 0.05) < 1e-12) > 0.9       # the limit binds
    assert_same_run(got, run_reference(**case))


def test_first_step_used(compiled, tableau_order):
    case = CASES["oscillator"]
    got = run_kernel(compiled, **case, first_step=1e-3)
    assert got[0][1] == 1e-3
    assert_same_run(got, run_reference(**case, first_step=1e-3))
    assert (got[5] - 1) % 12 == 0                  # f(t0) and 12 an attempt: no initial-step evaluation


def test_too_small_step(compiled, tableau_order):
    # x' = x^2 from 1 blows up at t = 1: the steps shrink below 10 spacings of t there (scipy's TOO_SMALL_STEP).
    case = dict(k=(BLOW_UP, 0.0, 0.0), x0=(1.0, 0.0), t1=2.0, bound=np.inf)
    got = run_kernel(compiled, **case)
    assert got[2] == ode_dop853.TOO_SMALL_STEP
    assert abs(got[3] - 1.0) < 1e-6
    assert_same_run(got, run_reference(**case))


def test_nan_slope_fails_instead_of_looping(compiled):
    # A NaN initial slope makes scipy's initial step NaN (and its step loop endless): the kernel fails at t0.
    got = run_kernel(compiled, k=(GROWTH, np.nan, 0.0), x0=(1.0, 0.0), t1=1.0)
    assert got[2] == ode_dop853.TOO_SMALL_STEP and got[3] == 0.0 and got[6] == 0


def test_step_limit(compiled, tableau_order, monkeypatch):
    case = CASES["oscillator"]
    t, y, status, t_stop, x_stop, nfev, n_steps = got = run_kernel(compiled, **case, max_steps=5)
    assert (status, n_steps, t.size) == (ode_dop853.STEP_LIMIT, 5, 6)
    assert t_stop == t[-1] and np.array_equal(x_stop, y[:, -1])
    monkeypatch.setattr(ode, "MAX_STEPS", 5)
    assert_same_run(got, run_reference(**case))
    # a run that needs exactly max_steps steps succeeds
    *_, needed = run_kernel(compiled, **case)
    assert run_kernel(compiled, **case, max_steps=needed)[2] == ode_dop853.SUCCESS


def test_t_limit(compiled, tableau_order):
    # A segment that ends at the breakpoint t = 1 sees the model before it (at nextafter(1, -inf)):
    # x0' = 1 throughout, so x0(1) = 1; without t_limit the last stage sees the step's other side.
    case = dict(k=(STEP_INPUT, 100.0, 0.0), x0=(0.0, 0.0), t1=1.0, rtol=1e-10, atol=1e-12)
    left = float(np.nextafter(1.0, -np.inf))
    got = run_kernel(compiled, **case, t_limit=left)
    assert got[2] == ode_dop853.SUCCESS
    assert abs(got[4][0] - 1.0) < 1e-12
    assert abs(got[4][1] - math.exp(-1.0)) < 1e-9             # x1' = t - x1 from 0: x1 = t - 1 + e^-t
    assert_same_run(got, run_reference(**case, t_limit=left))
    unlimited = run_kernel(compiled, **case)
    assert_same_run(unlimited, run_reference(**case))
    assert abs(unlimited[4][0] - 1.0) > 100 * abs(got[4][0] - 1.0)
    # beyond t_limit the model is frozen there: x1' = 1 - x1 after t = 1
    frozen = run_kernel(compiled, **dict(case, t1=3.0), t_limit=left)
    x1 = 1.0 + (math.exp(-1.0) - 1.0) * math.exp(-2.0)
    assert abs(frozen[4][0] - 3.0) < 1e-9 and abs(frozen[4][1] - x1) < 1e-9
    assert_same_run(frozen, run_reference(**dict(case, t1=3.0), t_limit=left))


def test_batch_equals_columns(compiled):
    # Columns with their own dynamics, steps and endings: success, divergence (e^5t at 1e20), collapse
    # (x' = x^2 fails near 2e14), success.
    K = np.array([[OSCILLATOR, 4.0, 0.3], [GROWTH, 5.0, 0.0], [BLOW_UP, 0.0, 0.0], [VAN_DER_POL, 5.0, 0.0]])
    X0 = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    t_eval = np.linspace(0.0, 12.0, 49)
    atol = np.full(2, 1e-9)
    YS, n_rec, status, t_stop, X_stop, nfev, n_steps = compiled.dop853_batch(
        0.0, 12.0, X0, K, 1e-7, atol, np.inf, 0.0, t_eval, 1e20, np.inf, 10**7)
    assert list(status) == [ode_dop853.SUCCESS, ode_dop853.DIVERGED, ode_dop853.TOO_SMALL_STEP,
                            ode_dop853.SUCCESS]
    for b in range(K.shape[0]):
        ts, ys, r, s, stop, x_stop, fe, st, _ = compiled.dop853_column(
            0.0, 12.0, X0[b], K[b], 1e-7, atol, np.inf, 0.0, t_eval, False, 1e20, np.inf, 10**7, *no_events(2))
        assert (n_rec[b], status[b], t_stop[b], nfev[b], n_steps[b]) == (r, s, stop, fe, st)
        np.testing.assert_array_equal(YS[b, :r], ys[:r])
        np.testing.assert_array_equal(X_stop[b], x_stop)
        assert np.isnan(YS[b, r:]).all()
    assert n_rec[1] < t_eval.size and n_rec[2] < t_eval.size
