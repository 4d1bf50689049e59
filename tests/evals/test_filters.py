"""Analog filters of orders 2-8 and cutoffs 1 to 10^4 rad/s as TransferFunction blocks.

A stable filter is never reported as diverged: the block's realisation keeps
its states of the size of the output whatever the bandwidth (the observable
canonical form has states ~ omega^k, 10^28 for an 8th-order filter at
10^4 rad/s). Each step response is compared with python-control's.

The reference is ``control.step_response`` of the same coefficients with time
measured in units of 1/omega_c: ``H(s) = num(s)/den(s)`` and ``H~(σ) = H(omega_c σ)``
have coefficients ``den_i / omega_c^i`` (highest power first, both divided by
omega_c^n), and ``y(t) = y~(omega_c t)``. Python-control realises ``tf(b, a)``
without scaling, so for omega_c = 10^4 its own step response of ``tf(b, a)``
is off by ~3e-4 of the response (its matrix exponential of entries ~10^30);
time-normalised it agrees with a DOP853 run at rtol 1e-12 to ~1e-11, and
with python-control's direct one where that is accurate (omega_c <= 1000).
"""

import control as ct
import numpy as np
import pytest
import scipy.signal as sig

from blockflow import Diagram, simulate
from blocks import Step, TransferFunction


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (see tests/evals/conftest.py)."""
    on_backend(globals())

ORDERS = (2, 3, 4, 5, 8)           # odd and even (cheby2 of even order is biproper), up to 8
CUTOFFS = [1.0, 10.0, 100.0, 1e3, 1e4]
DESIGNS = {
    "butter": lambda n, wc: sig.butter(n, wc, analog=True),
    "cheby1": lambda n, wc: sig.cheby1(n, 1.0, wc, analog=True),     # 1 dB passband ripple
    "cheby2": lambda n, wc: sig.cheby2(n, 40.0, wc, analog=True),    # 40 dB stopband
    "bessel": lambda n, wc: sig.bessel(n, wc, analog=True),
}
RTOL, ATOL = 1e-8, 1e-11          # solver tolerances; the response and states are O(1)
MATCH = 1e-6                      # |y - reference| <= MATCH * max|reference| (worst seen ~1e-7)


def step_diagram(num, den):
    d = Diagram()
    d.add("step", Step())
    d.add("f", TransferFunction(num, den))
    d.connect("step.y", "f.u")
    return d


def time_normalised(num, den, wc):
    """Coefficients of H(wc σ), highest power first (both divided by wc^n)."""
    num, den = np.atleast_1d(np.asarray(num, float)), np.asarray(den, float)
    n, m = den.size - 1, num.size - 1
    return num * wc ** (m - np.arange(m + 1) - n), den * wc ** -np.arange(n + 1)


def reference_step(num, den, wc, t):
    return ct.step_response(ct.tf(*time_normalised(num, den, wc)), T=wc * t).outputs


@pytest.mark.parametrize("wc", [1.0, 10.0, 1e3])
@pytest.mark.parametrize("order", [2, 8])
@pytest.mark.parametrize("design", DESIGNS)
def test_time_normalised_reference_is_control_step_response(design, order, wc):
    # Where python-control's own step response of tf(b, a) is accurate, it is the reference.
    num, den = DESIGNS[design](order, wc)
    t = np.linspace(0.0, 20 * 2 * np.pi / wc, 201)
    ref = reference_step(num, den, wc, t)
    direct = ct.step_response(ct.tf(num, den), T=t).outputs
    np.testing.assert_allclose(direct, ref, rtol=0, atol=1e-6 * np.max(np.abs(ref)))


@pytest.mark.parametrize("wc", CUTOFFS)
@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("design", DESIGNS)
def test_stable_filter_step_response(design, order, wc):
    num, den = DESIGNS[design](order, wc)
    t = np.linspace(0.0, 20 * 2 * np.pi / wc, 201)       # 20 periods of the cutoff
    res = simulate(step_diagram(num, den), (0.0, t[-1]), t_eval=t, rtol=RTOL, atol=ATOL)
    assert res.status == "success", res.message
    y = res.signal("f.y")[0]
    ref = reference_step(num, den, wc, t)
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(y, ref, rtol=0, atol=MATCH * scale)
    # The states are of the size of the output (worst seen: 3.2 max|y|) ...
    assert np.max(np.abs(res.x)) < 10 * scale
    # ... and the first one is the output (y = x[0] + d u, d = 0 unless num has den's degree).
    block = TransferFunction(num, den)
    d = block.param_values()["D"][0, 0] if "D" in block.params else 0.0
    x0 = res.state("f.x[0]")[0]
    if d == 0.0:
        np.testing.assert_array_equal(x0, y)
    else:
        np.testing.assert_allclose(x0 + d, y, rtol=0, atol=1e-15 * scale)


def test_the_reported_filter_runs():
    """The report: 4th-order Butterworth at 100 rad/s was 'diverged at t = 0.01'."""
    num, den = sig.butter(4, 100.0, analog=True)
    t = np.linspace(0.0, 0.2, 201)
    res = simulate(step_diagram(num, den), (0, 0.2), t_eval=t)
    assert res.status == "success"
    assert np.max(np.abs(res.x)) < 3.0
    # Default tolerances (rtol 1e-6, atol 1e-9): within ~1e-5 of the response.
    np.testing.assert_allclose(res.signal("f.y")[0], reference_step(num, den, 100.0, t), rtol=0, atol=2e-5)


UNSTABLE = {
    "1/(s-1)": ([1.0], [1.0, -1.0]),
    "1e3/(s-1e3)": ([1e3], [1.0, -1e3]),
    # poles -1, -2 and 0.1 +- 2j
    "4th order, right-half-plane pair": ([8.0], np.poly([-1.0, -2.0, 0.1 + 2j, 0.1 - 2j]).real),
    # the 4th-order Butterworth at 100 rad/s with one real part of a pole pair flipped
    "butter4 at 100 with a mirrored pair": (
        [1e8], np.poly(np.concatenate([sig.buttap(4)[1][:2], -sig.buttap(4)[1][2:].conj()]) * 100).real),
}


@pytest.mark.parametrize("name", UNSTABLE)
def test_unstable_transfer_functions_diverge(name):
    num, den = UNSTABLE[name]
    assert np.max(np.roots(den).real) > 0
    rate = np.max(np.roots(den).real)
    t1 = 40.0 / rate                                        # e^40 ~ 2e17: far past the bound
    res = simulate(step_diagram(num, den), (0.0, t1))
    assert res.status == "diverged", res.message
    assert res.t_stop < t1
    # It left the bound because the output grew: not a scaling artefact.
    assert abs(res.signal("f.y")[0, -1]) > 1e3


def test_first_order_unstable_diverges_when_the_output_reaches_the_bound():
    # y = e^t - 1 = x[0]: the bound 1e6 is reached at t = ln(1e6 + 1).
    res = simulate(step_diagram([1.0], [1.0, -1.0]), (0.0, 30.0), rtol=1e-10, atol=1e-12)
    assert res.status == "diverged"
    assert res.t_stop == pytest.approx(np.log(1e6 + 1), rel=1e-3)
