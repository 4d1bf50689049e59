"""Kernels call a model's cfuncs by address (blockflow.compiled.kernels.calls)."""

import numpy as np
import pytest

numba = pytest.importorskip("numba")

from numba import carray, cfunc, njit  # noqa: E402

from blockflow.compiled.kernels.calls import SIGNATURE4, SIGNATURE5, call4, call5  # noqa: E402


@cfunc(SIGNATURE4)
def _oscillator(t, xp, kp, dxp):
    x, k, dx = carray(xp, 2), carray(kp, 2), carray(dxp, 2)
    dx[0] = x[1]
    dx[1] = -k[0] * x[0] - k[1] * x[1] + t


@cfunc(SIGNATURE5)
def _weighted(t, ap, bp, cp, outp):
    a, b, c, out = carray(ap, 2), carray(bp, 2), carray(cp, 1), carray(outp, 2)
    for i in range(2):
        out[i] = t * a[i] + b[i] * c[0]


@njit
def _euler(addr, x0, k, h, n):
    x, dx = x0.copy(), np.empty_like(x0)
    for i in range(n):
        call4(addr, i * h, x, k, dx)
        for j in range(x.size):
            x[j] += h * dx[j]
    return x


@njit
def _five(addr, t, a, b, c):
    out = np.empty(2)
    call5(addr, t, a, b, c, out)
    return out


def test_call4_integrates_as_the_python_loop():
    x0, k, h, n = np.array([1.0, 0.0]), np.array([2.0, 0.3]), 1e-3, 500
    x = x0.copy()
    for i in range(n):
        dx = np.array([x[1], -k[0] * x[0] - k[1] * x[1] + i * h])
        x = x + h * dx
    np.testing.assert_array_equal(_euler(_oscillator.address, x0, k, h, n), x)


def test_call5_passes_every_array():
    out = _five(_weighted.address, 2.0, np.array([1.0, 3.0]), np.array([5.0, 7.0]), np.array([0.5]))
    np.testing.assert_array_equal(out, [2.0 * 1.0 + 5.0 * 0.5, 2.0 * 3.0 + 7.0 * 0.5])


def test_a_strided_array_is_refused_at_typing():
    @njit
    def column(addr, X, k):
        dx = np.empty(2)
        call4(addr, 0.0, X[:, 0], k, dx)
        return dx

    with pytest.raises(numba.core.errors.TypingError, match="C-contiguous"):
        column(_oscillator.address, np.ones((2, 3)), np.ones(2))


def test_a_models_rhs_by_address_equals_its_numba_function():
    """The generated module's ``rhs_c`` compiled as a cfunc (CompiledModel.address) writes what ``rhs`` does."""
    from file_cases import lag_loop

    from blockflow import compile
    from blockflow.compiled import prepare

    system = compile(lag_loop())
    model = prepare(system, "numba", "RK45")
    n = system.n_states
    x = np.linspace(-1.0, 2.0, n)
    k = model.k[0].copy()
    want, got = np.empty(n), np.empty(n)
    model.module.rhs(0.3, x, k, want)

    @njit
    def through(addr, t, x, k, dx):
        call4(addr, t, x, k, dx)

    through(model.address("rhs"), 0.3, x, k, got)
    np.testing.assert_array_equal(got, want)
    assert model.addresses("rhs", "guards").dtype == np.int64
