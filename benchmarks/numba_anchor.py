"""The limit anchors of issue 12: the MRAC loops and their integrators written by hand in numba.

What the compiled backend is measured against: how fast the loop runs when
someone writes it directly in numba, with nothing of blockflow's (not its
compiled package either), so the ratio says what the framework costs.

* :func:`s3_rhs` and :func:`s4_rhs` -- S3 and S4's right-hand sides
  (``examples/mrac_reference.py``, ``rohrs_rhs``: r = 2, n = 0.5 sin(16.1 t),
  γ = 3.35; 5 and 7 states), operation for operation as the numpy reference.
* :func:`dopri5` -- Dormand–Prince 5(4) with scipy RK45's tableau, initial
  step (Hairer–Nørsett–Wanner II.4, ``select_initial_step``), RMS error norm
  on ``scale = atol + max(|y|, |y_new|) rtol``, step control

      factor = min(10, 0.9 err^(-1/5)) on acceptance (at most 1 right after a rejection),
      factor = max(0.2, 0.9 err^(-1/5)) on rejection,

  the last step clipped to t1, first-same-as-last, and every accepted step
  recorded. So it takes the steps of ``solve_ivp(rhs, ..., method="RK45")``
  and the same number of rhs calls, nfev = 2 + 6 (attempted steps);
  :func:`self_check` verifies that.
* :func:`s1_em_ensemble` -- S1 (``mrac_diagram(NOMINAL_PLANT, sigma=0.2)``:
  r = sin 3t, n = 0, γ = 1.5, the sensor state with additive noise σ) as
  Euler–Maruyama over paths in a ``prange`` loop,

      x_{k+1} = x_k + f(t_k, x_k) h + σ e_s √h Z_k,   t_k = t0 + k h,   Z_k ~ N(0, 1)

  (e_s the sensor row), with numba's own generator, seeded per path inside
  the compiled function (so a path does not depend on which thread runs
  it), recording every ``stride``-th step and stopping a path at the
  divergence bound, as blockflow's recorder and guard do.

The integrator takes the rhs as an argument (numba compiles one
specialisation per rhs), so nothing here is cached on disk: the first call
in a process compiles, and :func:`compile_all` does that outside any timing.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, prange

GAMMA_ROHRS = 3.35                 # S3/S4
GAMMA_S1, SIGMA_S1 = 1.5, 0.2      # S1
SENSOR_TAU = 0.005
S1_STATES, SENSOR_ROW = 5, 3       # x = [xm, θr, θy, xs, xp]

# RK45's tableau, written as scipy writes it (the same rationals, so the same doubles).
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
ERROR_EXPONENT = -1 / 5            # -1 / (error estimator order 4 + 1)

SUCCESS, TOO_SMALL_STEP, DIVERGED = 0, 1, 2


# -- the right-hand sides -------------------------------------------------------


@njit
def s3_rhs(t, x, dx):
    """S3: nominal plant 2/(s+1); x = [xm, θr, θy, xs, xp]."""
    gamma = GAMMA_ROHRS
    xm, th_r, th_y, xs, yp = x[0], x[1], x[2], x[3], x[4]
    rt = 2.0
    nt = 0.5 * math.sin(16.1 * t)
    u = th_r * rt + th_y * yp
    y_hat = xs + nt
    e = y_hat - xm
    dx[0] = -3.0 * xm + 3.0 * rt
    dx[1] = -gamma * e * rt
    dx[2] = -gamma * e * y_hat
    dx[3] = (yp - xs) / SENSOR_TAU
    dx[4] = -yp + 2.0 * u


@njit
def s4_rhs(t, x, dx):
    """S4: truth plant 458/(s³ + 31 s² + 259 s + 229) in the scaled observable form; 7 states."""
    gamma = GAMMA_ROHRS
    xm, th_r, th_y, xs, yp = x[0], x[1], x[2], x[3], x[4]
    rt = 2.0
    nt = 0.5 * math.sin(16.1 * t)
    u = th_r * rt + th_y * yp
    y_hat = xs + nt
    e = y_hat - xm
    dx[0] = -3.0 * xm + 3.0 * rt
    dx[1] = -gamma * e * rt
    dx[2] = -gamma * e * y_hat
    dx[3] = (yp - xs) / SENSOR_TAU
    dx[4] = -31.0 * yp + 16.0 * x[5]
    dx[5] = -259.0 / 16.0 * yp + 4.0 * x[6]
    dx[6] = -229.0 / 64.0 * yp + 458.0 / 64.0 * u


@njit
def s1_drift(t, x, dx):
    """S1's drift: nominal plant, r = sin 3t, n = 0, γ = 1.5 (``noise_drift("nominal")``)."""
    gamma = GAMMA_S1
    xm, th_r, th_y, xs, yp = x[0], x[1], x[2], x[3], x[4]
    rt = 1.0 * math.sin(3.0 * t)
    u = th_r * rt + th_y * yp
    y_hat = xs                      # n = 0
    e = y_hat - xm
    dx[0] = -3.0 * xm + 3.0 * rt
    dx[1] = -gamma * e * rt
    dx[2] = -gamma * e * y_hat
    dx[3] = (yp - xs) / SENSOR_TAU
    dx[4] = -yp + 2.0 * u


# -- Dormand–Prince 5(4), scipy RK45's steps ------------------------------------


@njit
def _rms(v, scale):
    """scipy's ``norm(v / scale)``: sqrt(Σ (v_i/scale_i)²) / sqrt(n)."""
    s = 0.0
    for i in range(v.size):
        q = v[i] / scale[i]
        s += q * q
    return math.sqrt(s) / math.sqrt(v.size)


@njit
def _initial_step(rhs, t0, y0, f0, t1, rtol, atol, y1, f1, scale):
    """scipy's ``select_initial_step`` for order 4 (one rhs call)."""
    n = y0.size
    interval = abs(t1 - t0)
    for i in range(n):
        scale[i] = atol + abs(y0[i]) * rtol
    d0, d1 = _rms(y0, scale), _rms(f0, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    for i in range(n):
        y1[i] = y0[i] + h0 * f0[i]
    rhs(t0 + h0, y1, f1)
    for i in range(n):
        y1[i] = f1[i] - f0[i]          # reuse y1 for the difference
    d2 = _rms(y1, scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 5.0)
    return min(100.0 * h0, h1, interval)


@njit
def dopri5(rhs, t0, t1, x0, rtol, atol, bound):
    """Integrate ``rhs(t, x, dx)`` from ``t0`` to ``t1`` taking scipy RK45's steps.

    Parameters
    ----------
    rhs : numba function
        Writes dx/dt at (t, x) into ``dx``.
    t0, t1 : float
        The span (t1 > t0).
    x0 : ndarray (n,)
        Initial state.
    rtol, atol : float
        Tolerances (scalar atol).
    bound : float
        Divergence bound: the run stops after the first accepted step with max|x| >= bound
        (or not finite), status ``DIVERGED``.

    Returns
    -------
    ts : ndarray (m,)
        t0 and every accepted step.
    ys : ndarray (m, n)
        The states there.
    nfev : int
        rhs calls, counted as ``solve_ivp`` counts them.
    n_steps : int
        Accepted steps.
    status : int
        ``SUCCESS``, ``TOO_SMALL_STEP`` or ``DIVERGED``.
    """
    n = x0.size
    y = x0.copy()
    y_new = np.empty(n)
    tmp = np.empty(n)
    scale = np.empty(n)
    k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    k5, k6, k7 = np.empty(n), np.empty(n), np.empty(n)
    cap = 1024
    ts = np.empty(cap)
    ys = np.empty((cap, n))
    ts[0] = t0
    ys[0, :] = y
    n_rec = 1
    t = t0
    rhs(t, y, k1)
    h_abs = _initial_step(rhs, t0, y, k1, t1, rtol, atol, tmp, k2, scale)
    nfev = 2
    n_steps = 0
    status = SUCCESS
    while t < t1:
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs < min_step:
            h_abs = min_step
        rejected = False
        while True:                      # attempts until one is accepted
            if h_abs < min_step:
                return ts[:n_rec], ys[:n_rec], nfev, n_steps, TOO_SMALL_STEP
            t_new = t + h_abs
            if t_new - t1 > 0:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            # The stage sums run as scipy's: (Σ_j a_sj K_j) h, then y + that.
            for i in range(n):
                tmp[i] = y[i] + (A21 * k1[i]) * h
            rhs(t + C2 * h, tmp, k2)
            for i in range(n):
                tmp[i] = y[i] + (A31 * k1[i] + A32 * k2[i]) * h
            rhs(t + C3 * h, tmp, k3)
            for i in range(n):
                tmp[i] = y[i] + (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]) * h
            rhs(t + C4 * h, tmp, k4)
            for i in range(n):
                tmp[i] = y[i] + (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]) * h
            rhs(t + C5 * h, tmp, k5)
            for i in range(n):
                tmp[i] = y[i] + (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]) * h
            rhs(t + h, tmp, k6)
            for i in range(n):
                y_new[i] = y[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
            rhs(t + h, y_new, k7)
            nfev += 6
            for i in range(n):
                tmp[i] = (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]) * h
                scale[i] = atol + max(abs(y[i]), abs(y_new[i])) * rtol
            error_norm = _rms(tmp, scale)
            if error_norm < 1.0:
                factor = MAX_FACTOR if error_norm == 0.0 else min(MAX_FACTOR,
                                                                   SAFETY * error_norm ** ERROR_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * error_norm ** ERROR_EXPONENT)
            rejected = True
        t = t_new
        biggest = 0.0
        for i in range(n):
            y[i] = y_new[i]
            k1[i] = k7[i]                # first same as last
            biggest = max(biggest, abs(y[i])) if math.isfinite(y[i]) else math.inf
        n_steps += 1
        if n_rec == cap:                 # grow the record geometrically
            cap *= 2
            ts_more, ys_more = np.empty(cap), np.empty((cap, n))
            ts_more[:n_rec] = ts[:n_rec]
            ys_more[:n_rec] = ys[:n_rec]
            ts, ys = ts_more, ys_more
        ts[n_rec] = t
        ys[n_rec, :] = y
        n_rec += 1
        if biggest >= bound:
            status = DIVERGED
            break
    return ts[:n_rec], ys[:n_rec], nfev, n_steps, status


# -- S1: Euler–Maruyama over paths ----------------------------------------------


@njit(parallel=True)
def s1_em_ensemble(n_paths, t0, t1, n_steps, stride, sigma, seed, bound):
    """S1's paths by Euler–Maruyama, ``n_steps`` steps of (t1 - t0) / n_steps, from x = 0.

    Returns
    -------
    ts : ndarray (m,)
        The recorded times: t0 and every ``stride``-th step (m = n_steps // stride + 1).
    xs : ndarray (n_paths, m, 5)
        The states there; NaN after a path diverged.
    stopped : ndarray (n_paths,) int64
        The step at which each path reached ``bound`` (or became non-finite); -1 if never.
    """
    n = S1_STATES
    h = (t1 - t0) / n_steps
    sqrt_h = math.sqrt(h)
    m = n_steps // stride + 1
    ts = np.empty(m)
    for j in range(m):
        ts[j] = t0 + (t1 - t0) * (j * stride) / n_steps
    xs = np.full((n_paths, m, n), np.nan)
    stopped = np.full(n_paths, -1, dtype=np.int64)
    for p in prange(n_paths):
        np.random.seed(seed + p)         # per path: the same numbers whichever thread runs it
        x = np.zeros(n)
        f = np.empty(n)
        xs[p, 0, :] = x
        for k in range(n_steps):
            s1_drift(t0 + k * h, x, f)
            biggest = 0.0
            for i in range(n):
                x[i] += f[i] * h
            x[SENSOR_ROW] += sigma * sqrt_h * np.random.standard_normal()
            for i in range(n):
                biggest = max(biggest, abs(x[i])) if math.isfinite(x[i]) else math.inf
            if biggest >= bound:
                stopped[p] = k + 1
                break
            if (k + 1) % stride == 0:
                xs[p, (k + 1) // stride, :] = x
    return ts, xs, stopped


def s1_steps(span: float, dt: float) -> int:
    """blockflow's fixed SDE step count for ``dt``: 2^k steps of span / 2^k, the largest step not above dt."""
    return 2 ** max(0, math.ceil(math.log2(span / dt) - 1e-9))


def s1_stride(n_steps: int) -> int:
    """blockflow's default recording stride for fixed SDE steps (about 1000 records)."""
    return max(1, n_steps // 1000)


# -- runs, checks, compile ------------------------------------------------------


RHS = {"S3": (s3_rhs, 5), "S4": (s4_rhs, 7)}


def run_rohrs(name: str, t1: float, rtol: float = 1e-6, atol: float = 1e-9, bound: float = 1e6):
    """S3 or S4 (``name``) on [0, t1] by :func:`dopri5` from x = 0: ``(ts, ys, nfev, n_steps, status)``."""
    rhs, n = RHS[name]
    return dopri5(rhs, 0.0, float(t1), np.zeros(n), float(rtol), float(atol), float(bound))


def run_s1(n_paths: int, t1: float = 30.0, dt: float = 1e-3, seed: int = 1, bound: float = 1e6):
    """S1's EM ensemble on [0, t1] with blockflow's step and stride: ``(ts, xs, stopped, n_steps)``."""
    n_steps = s1_steps(t1, dt)
    ts, xs, stopped = s1_em_ensemble(int(n_paths), 0.0, float(t1), n_steps, s1_stride(n_steps), SIGMA_S1,
                                     int(seed), float(bound))
    return ts, xs, stopped, n_steps


def compile_all() -> dict[str, float]:
    """Compile every anchor (the first call in a process); seconds per anchor."""
    seconds = {}
    for name in RHS:
        start = time.perf_counter()
        run_rohrs(name, 0.1)
        seconds[name] = time.perf_counter() - start
    start = time.perf_counter()
    run_s1(2, t1=0.01)
    seconds["S1"] = time.perf_counter() - start
    return seconds


def self_check(name: str, t1: float, rtol: float = 1e-6, atol: float = 1e-9) -> dict:
    """The anchor against ``solve_ivp(hand-written numpy rhs, method="RK45")`` on S3/S4.

    The step sizes agree to rounding, not bit for bit: scipy sums the stages
    with ``np.dot`` (BLAS), here they are summed in tableau order. The error
    estimate is a sum that cancels (Σ E_j = 0), so a last-bit difference moves
    the next step size, and the loop carries that along: scipy against itself
    with the rhs scaled by (1 + 2⁻⁵²) differs as much at t1 (``rounding_floor``).
    So the state is compared relatively, to 1e-9 of max|x(t1)|.

    Returns
    -------
    dict
        ``steps`` and ``nfev`` of both (anchor, scipy); ``max_diff`` the
        largest |Δx(t1)|, ``rel_diff`` that over max|x(t1)|; ``rounding_floor``
        as above; ``drift_diff`` S1's drift against ``noise_drift("nominal")``
        at random states; ``ok``: same steps and nfev, rel_diff <= 1e-9 and
        drift_diff <= 1e-12.
    """
    import sys
    from pathlib import Path

    from scipy.integrate import solve_ivp

    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:
        sys.path.insert(0, root)
    from examples.mrac_reference import noise_drift, rohrs_rhs

    rhs_np = rohrs_rhs("nominal" if name == "S3" else "truth", GAMMA_ROHRS)
    n = RHS[name][1]
    sol = solve_ivp(rhs_np, (0.0, t1), np.zeros(n), method="RK45", rtol=rtol, atol=atol)
    nudged = solve_ivp(lambda t, x: rhs_np(t, x) * (1.0 + 2.0**-52), (0.0, t1), np.zeros(n), method="RK45",
                       rtol=rtol, atol=atol)
    ts, ys, nfev, n_steps, status = run_rohrs(name, t1, rtol, atol)
    max_diff = float(np.max(np.abs(ys[-1] - sol.y[:, -1])))
    size = float(np.max(np.abs(sol.y[:, -1])))
    drift = noise_drift("nominal", GAMMA_S1)
    rng = np.random.default_rng(12)
    drift_diff = 0.0
    for _ in range(8):
        x, t = rng.standard_normal(S1_STATES), float(rng.uniform(0, 30))
        dx = np.empty(S1_STATES)
        s1_drift(t, x, dx)
        drift_diff = max(drift_diff, float(np.max(np.abs(dx - drift(t, x)))))
    steps = (int(n_steps), len(sol.t) - 1)
    ok = (status == SUCCESS and sol.status == 0 and steps[0] == steps[1] and nfev == sol.nfev
          and max_diff <= 1e-9 * size and drift_diff <= 1e-12)
    return {"steps": steps, "nfev": (int(nfev), int(sol.nfev)), "max_diff": max_diff,
            "rel_diff": max_diff / size, "rounding_floor": float(np.max(np.abs(nudged.y[:, -1] - sol.y[:, -1]))),
            "drift_diff": drift_diff, "ok": ok}


if __name__ == "__main__":
    print("compile:", {k: f"{v:.2f} s" for k, v in compile_all().items()})
    for scenario, span in (("S3", 100.0), ("S4", 70.0)):
        print(scenario, self_check(scenario, span))
