"""The MRAC loop of ``examples/mrac.py`` written by hand: the independent reference.
=================================================================================

This is the one hand-written right-hand side of the loop (``docs/mrac.md``);
the tests in ``tests/evals/`` and the baselines in ``benchmarks/`` import it
from here. It uses plain numpy only -- never blockflow, python-control or
``examples/mrac.py`` -- so that it is a reference, not a second copy of the
framework's answer.

The state is

    x = [xm, θr, θy, xs, xp...]

(reference model, the two parameter estimates, sensor, then the plant's 1 or
3 states): the order in which blockflow lays out ``rohrs_diagram(plant)`` and
``mrac_diagram(plant)``, so that ``compile(...).rhs(t, x)`` and
``mrac_rhs(...)(t, x)`` can be compared at the same ``x`` (labels in
``STATE_LABELS``). With the inputs r(t) and n(t) and the adaptation gain γ:

    reference model 3/(s+3)    xm' = -3 xm + 3 r
    control law                u   = θr r + θy yp,         yp = xp[0]
    sensor 1/(0.005 s + 1)     xs' = (yp - xs) / 0.005
    measured output            ŷ   = xs + n
    error                      e   = ŷ - xm
    gradient adaptation        θr' = -γ e r,  θy' = -γ e ŷ

and the plant, either

* nominal, 2/(s+1):  xp' = -xp + 2 u;  or
* truth, 2/(s+1) · 229/(s²+30s+229) = 458/(s³ + 31 s² + 259 s + 229), in
  observable canonical form w' = A_o w + b_o u, yp = w0:

      w0' = -31 w0 + w1,   w1' = -259 w0 + w2,   w2' = -229 w0 + 458 u,

  written in the scaled coordinates xp = S⁻¹ w, S = diag(1, 16, 64) -- the
  realisation blockflow's ``TransferFunction`` documents (first state = the
  output). Then A[i, j] = A_o[i, j] s_j / s_i and b[i] = b_o[i] / s_i:

      xp0' = -31 xp0 + 16 xp1
      xp1' = -(259/16) xp0 + 4 xp2
      xp2' = -(229/64) xp0 + (458/64) u

  (powers of two: the scaling is exact in floating point).

With sensor noise (S1, S2) the sensor state is an SDE,
d xs = (yp - xs) / 0.005 dt + σ dW; ``mrac_rhs`` is its drift.

The inputs are those of the founding example's scenarios (``docs/mrac.md``), each a constant or a sine:
S3/S4 have r = 2, n = 0.5 sin(16.1 t), γ = 3.35 (``rohrs_rhs``); S1/S2 have
r = sin 3t, n = 0, γ = 1.5 (``noise_drift``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: blockflow's label of each hand-written state in examples/mrac.py's diagrams
#: (the first five for the nominal plant, all seven for the truth plant).
STATE_LABELS = ("reference_model.x[0]", "feedback_loop.parameter_estimates.theta[0]",
                "feedback_loop.parameter_estimates.theta[1]", "feedback_loop.sensor.x[0]",
                "feedback_loop.plant_model.x[0]", "feedback_loop.plant_model.x[1]",
                "feedback_loop.plant_model.x[2]")

PLANT_STATES = {"nominal": 1, "truth": 3}


def _constant_or_sine(name: str, value) -> tuple[float, float, float]:
    """(c, a, ω) for the input c (a number) or a sin(ω t) (a pair (a, ω))."""
    if isinstance(value, tuple) and len(value) == 2:
        return 0.0, float(value[0]), float(value[1])
    if isinstance(value, int | float):
        return float(value), 0.0, 0.0
    raise ValueError(f"{name} must be a number or a pair (amplitude, omega), got {value!r}")


def mrac_rhs(plant: str, *, gamma: float, r, n) -> Callable:
    """The loop's right-hand side ``rhs(t, x)`` for ``plant`` "nominal" or "truth".

    ``r`` and ``n`` are each a number c (the constant input c) or a pair
    (a, ω) (the input a sin(ω t)). ``x`` may carry a trailing batch axis
    (shape ``(n_states, n_paths)``); the derivative has the shape of ``x``.
    """
    if plant not in PLANT_STATES:
        raise ValueError(f"plant must be 'nominal' or 'truth', got {plant!r}")
    truth = plant == "truth"
    r0, r_amp, r_omega = _constant_or_sine("r", r)
    n0, n_amp, n_omega = _constant_or_sine("n", n)

    def rhs(t, x):
        xm, th_r, th_y, xs, yp = x[0], x[1], x[2], x[3], x[4]
        rt = r_amp * np.sin(r_omega * t) if r_amp else r0
        nt = n_amp * np.sin(n_omega * t) if n_amp else n0
        u = th_r * rt + th_y * yp
        y_hat = xs + nt
        e = y_hat - xm
        d = np.empty_like(x)
        d[0] = -3.0 * xm + 3.0 * rt
        d[1] = -gamma * e * rt
        d[2] = -gamma * e * y_hat
        d[3] = (yp - xs) / 0.005
        if truth:
            d[4] = -31.0 * yp + 16.0 * x[5]
            d[5] = -259.0 / 16.0 * yp + 4.0 * x[6]
            d[6] = -229.0 / 64.0 * yp + 458.0 / 64.0 * u
        else:
            d[4] = -yp + 2.0 * u
        return d

    return rhs


def rohrs_rhs(plant: str, gamma: float = 3.35) -> Callable:
    """S3 (nominal) or S4 (truth): r = 2, n = 0.5 sin(16.1 t), γ = 3.35 unless given."""
    return mrac_rhs(plant, gamma=gamma, r=2.0, n=(0.5, 16.1))


def noise_drift(plant: str, gamma: float = 1.5) -> Callable:
    """S1 (nominal) or S2 (truth), the drift: r = sin 3t, n = 0, γ = 1.5 unless given."""
    return mrac_rhs(plant, gamma=gamma, r=(1.0, 3.0), n=0.0)
