"""DOP853 in compiled code, step for step scipy's ``DOP853``.

The explicit Runge–Kutta pair of order 8 (Hairer, Nørsett & Wanner; the
Fortran DOP853) as ``scipy.integrate._ivp.rk.DOP853`` takes it: 12 stages,
first-same-as-last, scipy's coefficients (``dop853_coefficients``, each
nonzero one written here as its ``repr``), and

* the initial step of ``select_initial_step`` with error order ``q = 7``
  (:func:`initial_step`, shared with RK45);
* the error norm of ``DOP853._estimate_error_norm``: the 5th-order estimate
  corrected by the 3rd-order one, each scaled by
  ``sc_i = atol_i + max(|y_i|, |y_new_i|) rtol``::

      e5 = ||(K^T E5) / sc||^2,  e3 = ||(K^T E3) / sc||^2,
      err = |h| e5 / sqrt(n (e5 + 0.01 e3))          (0 when e5 = e3 = 0)

* scipy's step control (the constants of ``ode_dopri5``):
  ``h <- h min(10, 0.9 err^(-1/8))`` on acceptance (at most ``h`` right
  after a rejection), ``h <- h max(0.2, 0.9 err^(-1/8))`` on rejection,
  ``h`` clipped to ``[min_step, max_step]`` at the start of each step with
  ``min_step = 10 |nextafter(t, inf) - t|``, the last step landing on ``t1``;
* the dense output of order 7: three extra stages (13, 14, 15), evaluated
  only for a step whose dense output is read (a time of ``t_eval`` in it,
  or a divergence crossing), and scipy's ``Dop853DenseOutput`` polynomial in
  ``x = (t - t_old) / h``::

      y(t) = y_old + x (F0 + (1-x) (F1 + x (F2 + (1-x) (F3 + x (F4 + (1-x) (F5 + x F6))))))

  with ``F0 = y - y_old``, ``F1 = h f_old - F0``, ``F2 = 2 F0 - h (f + f_old)``
  and ``F3..F6 = h D K`` over the 16 stages.

So a run takes the steps of ``solve_ivp``'s DOP853 on the same right-hand
side and counts the same evaluations. Every sum runs in tableau order
(scipy's ``dot`` over the stages, its zero weights left out): the kernel's
arithmetic is scipy's with that order of summation. numpy's ``dot`` may
sum in another order and round differently in the last bit, and the error
estimate is far smaller than the stages it sums (``h^8`` against stages of
size one: nine digits and more cancel), so against scipy as installed the
steps are the same but their sizes agree only to 1e-10 (a damped
oscillator at rtol 1e-6) to 3e-6 (Van der Pol, mu = 5, at rtol 1e-8); the
solutions at common times agree to 1e-12 there.

Division follows numpy (``error_model="numpy"``: an inf or a NaN, never
``ZeroDivisionError``), as scipy's arithmetic does. Recording, the
divergence stop, ``t_limit``, the step limit and the status codes are those
of ``dopri5_column``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# module.py drops the lines ending in the marker: one line per import, not isort's wrapped block.
# isort: off
from .ode_dopri5 import DIVERGED, MAX_FACTOR, MIN_FACTOR, SAFETY, STEP_LIMIT, SUCCESS, TOO_SMALL_STEP  # <generated>
from .ode_dopri5 import grow, initial_step, magnitude, ode_evaluate  # <generated>
from .ode_dopri5 import EVENT, N_FRACTIONS, guard_points, guard_scan  # <generated>
from .ode_dopri5 import copy_into, copy_rows  # <generated>
from ._model import N_GUARDS  # <generated>
# isort: on

#: The order of the error estimator (scipy's error_estimator_order).
DOP853_ERROR_ORDER = 7
#: Evaluations of one step attempt (stages 1..11 and f at the step's end) and of the dense output.
DOP853_STAGE_EVALUATIONS = 12
DOP853_DENSE_EVALUATIONS = 3
#: Bisection steps for the divergence crossing (as blockflow.solvers.ode._crossing).
DOP853_CROSSING_STEPS = 60

# scipy's dop853_coefficients as plain numbers (numba writes each in as a constant), named by their
# indices in scipy's arrays: A853_s_j = A[s, j], B853_j = B[j], C853_s = C[s], E5_853_j = E5[j],
# E3_853_j = E3[j], D853_r_j = D[r, j]. The ones left out are zero.
# Stage times c_s (stage 0 at t, stage 12 at t + h).
C853_1, C853_2, C853_3 = 0.05260015195876773, 0.0789002279381516, 0.1183503419072274
C853_4, C853_5, C853_6 = 0.2816496580927726, 0.3333333333333333, 0.25
C853_7, C853_8, C853_9 = 0.3076923076923077, 0.6512820512820513, 0.6
C853_10, C853_11, C853_13 = 0.8571428571428571, 1.0, 0.1
C853_14, C853_15 = 0.2, 0.7777777777777778
# Stage weights a_sj (the nonzero ones): stages 1..11 of a step, 13..15 of the dense output.
A853_1_0 = 0.05260015195876773
A853_2_0, A853_2_1 = 0.0197250569845379, 0.0591751709536137
A853_3_0, A853_3_2 = 0.02958758547680685, 0.08876275643042054
A853_4_0, A853_4_2, A853_4_3 = 0.2413651341592667, -0.8845494793282861, 0.924834003261792
A853_5_0, A853_5_3, A853_5_4 = 0.037037037037037035, 0.17082860872947386, 0.12546768756682242
A853_6_0, A853_6_3, A853_6_4 = 0.037109375, 0.17025221101954405, 0.06021653898045596
A853_6_5 = -0.017578125
A853_7_0, A853_7_3, A853_7_4 = 0.03709200011850479, 0.17038392571223998, 0.10726203044637328
A853_7_5, A853_7_6 = -0.015319437748624402, 0.008273789163814023
A853_8_0, A853_8_3, A853_8_4 = 0.6241109587160757, -3.3608926294469414, -0.868219346841726
A853_8_5, A853_8_6, A853_8_7 = 27.59209969944671, 20.154067550477894, -43.48988418106996
A853_9_0, A853_9_3, A853_9_4 = 0.47766253643826434, -2.4881146199716677, -0.590290826836843
A853_9_5, A853_9_6, A853_9_7 = 21.230051448181193, 15.279233632882423, -33.28821096898486
A853_9_8 = -0.020331201708508627
A853_10_0, A853_10_3, A853_10_4 = -0.9371424300859873, 5.186372428844064, 1.0914373489967295
A853_10_5, A853_10_6, A853_10_7 = -8.149787010746927, -18.52006565999696, 22.739487099350505
A853_10_8, A853_10_9 = 2.4936055526796523, -3.0467644718982196
A853_11_0, A853_11_3, A853_11_4 = 2.273310147516538, -10.53449546673725, -2.0008720582248625
A853_11_5, A853_11_6, A853_11_7 = -17.9589318631188, 27.94888452941996, -2.8589982771350235
A853_11_8, A853_11_9, A853_11_10 = -8.87285693353063, 12.360567175794303, 0.6433927460157636
A853_13_0, A853_13_6, A853_13_7 = 0.056167502283047954, 0.25350021021662483, -0.2462390374708025
A853_13_8, A853_13_9, A853_13_10 = -0.12419142326381637, 0.15329179827876568, 0.00820105229563469
A853_13_11, A853_13_12 = 0.007567897660545699, -0.008298
A853_14_0, A853_14_5, A853_14_6 = 0.03183464816350214, 0.028300909672366776, 0.053541988307438566
A853_14_7, A853_14_10, A853_14_11 = -0.05492374857139099, -0.00010834732869724932, 0.0003825710908356584
A853_14_12, A853_14_13 = -0.00034046500868740456, 0.1413124436746325
A853_15_0, A853_15_5, A853_15_6 = -0.42889630158379194, -4.697621415361164, 7.683421196062599
A853_15_7, A853_15_8, A853_15_12 = 4.06898981839711, 0.3567271874552811, -0.0013990241651590145
A853_15_13, A853_15_14 = 2.9475147891527724, -9.15095847217987
# Solution weights b_j and the error weights of the 5th- and 3rd-order estimates (nonzero ones).
B853_0, B853_5, B853_6 = 0.054293734116568765, 4.450312892752409, 1.8915178993145003
B853_7, B853_8, B853_9 = -5.801203960010585, 0.3111643669578199, -0.1521609496625161
B853_10, B853_11 = 0.20136540080403034, 0.04471061572777259
E5_853_0, E5_853_5, E5_853_6 = 0.01312004499419488, -1.2251564463762044, -0.4957589496572502
E5_853_7, E5_853_8, E5_853_9 = 1.6643771824549864, -0.35032884874997366, 0.3341791187130175
E5_853_10, E5_853_11 = 0.08192320648511571, -0.022355307863886294
E3_853_0, E3_853_5, E3_853_6 = -0.18980075407240762, 4.450312892752409, 1.8915178993145003
E3_853_7, E3_853_8, E3_853_9 = -5.801203960010585, -0.4226823213237919, -0.1521609496625161
E3_853_10, E3_853_11 = 0.20136540080403034, 0.02265179219836082
# The dense output's D (F3..F6 = h D K), nonzero entries.
D853_0_0, D853_0_5, D853_0_6 = -8.428938276109013, 0.5667149535193777, -3.0689499459498917
D853_0_7, D853_0_8, D853_0_9 = 2.38466765651207, 2.117034582445028, -0.871391583777973
D853_0_10, D853_0_11, D853_0_12 = 2.2404374302607883, 0.6315787787694688, -0.08899033645133331
D853_0_13, D853_0_14, D853_0_15 = 18.148505520854727, -9.194632392478356, -4.436036387594894
D853_1_0, D853_1_5, D853_1_6 = 10.427508642579134, 242.28349177525817, 165.20045171727028
D853_1_7, D853_1_8, D853_1_9 = -374.5467547226902, -22.113666853125306, 7.733432668472264
D853_1_10, D853_1_11, D853_1_12 = -30.674084731089398, -9.332130526430229, 15.697238121770845
D853_1_13, D853_1_14, D853_1_15 = -31.139403219565178, -9.35292435884448, 35.81684148639408
D853_2_0, D853_2_5, D853_2_6 = 19.985053242002433, -387.0373087493518, -189.17813819516758
D853_2_7, D853_2_8, D853_2_9 = 527.8081592054236, -11.57390253995963, 6.8812326946963
D853_2_10, D853_2_11, D853_2_12 = -1.0006050966910838, 0.7777137798053443, -2.778205752353508
D853_2_13, D853_2_14, D853_2_15 = -60.19669523126412, 84.32040550667716, 11.99229113618279
D853_3_0, D853_3_5, D853_3_6 = -25.69393346270375, -154.18974869023643, -231.5293791760455
D853_3_7, D853_3_8, D853_3_9 = 357.6391179106141, 93.40532418362432, -37.45832313645163
D853_3_10, D853_3_11, D853_3_12 = 104.0996495089623, 29.8402934266605, -43.53345659001114
D853_3_13, D853_3_14, D853_3_15 = 96.32455395918828, -39.17726167561544, -149.72683625798564


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dop853_stages(t, y, f, h, k, K, y_new, ys, t_limit):
    """One DOP853 step from ``(t, y)`` with ``f = y'(t)``: ``K`` rows 0..12 and ``y_new`` (12 evaluations).

    As scipy's ``rk_step``: stage ``s`` at ``t + c_s h`` and
    ``y + (sum_j a_sj K_j) h``; ``y_new = y + h sum_j b_j K_j`` and
    ``K_12 = f(t + h, y_new)``. ``ys`` is scratch for the stages' states.
    """
    n = y.size
    copy_into(K[0], f)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_1_0) * h
    ode_evaluate(t + C853_1 * h, ys, k, K[1], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_2_0 + K[1, i] * A853_2_1) * h
    ode_evaluate(t + C853_2 * h, ys, k, K[2], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_3_0 + K[2, i] * A853_3_2) * h
    ode_evaluate(t + C853_3 * h, ys, k, K[3], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_4_0 + K[2, i] * A853_4_2 + K[3, i] * A853_4_3) * h
    ode_evaluate(t + C853_4 * h, ys, k, K[4], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_5_0 + K[3, i] * A853_5_3 + K[4, i] * A853_5_4) * h
    ode_evaluate(t + C853_5 * h, ys, k, K[5], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_6_0 + K[3, i] * A853_6_3 + K[4, i] * A853_6_4
                        + K[5, i] * A853_6_5) * h
    ode_evaluate(t + C853_6 * h, ys, k, K[6], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_7_0 + K[3, i] * A853_7_3 + K[4, i] * A853_7_4
                        + K[5, i] * A853_7_5 + K[6, i] * A853_7_6) * h
    ode_evaluate(t + C853_7 * h, ys, k, K[7], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_8_0 + K[3, i] * A853_8_3 + K[4, i] * A853_8_4
                        + K[5, i] * A853_8_5 + K[6, i] * A853_8_6 + K[7, i] * A853_8_7) * h
    ode_evaluate(t + C853_8 * h, ys, k, K[8], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_9_0 + K[3, i] * A853_9_3 + K[4, i] * A853_9_4
                        + K[5, i] * A853_9_5 + K[6, i] * A853_9_6 + K[7, i] * A853_9_7
                        + K[8, i] * A853_9_8) * h
    ode_evaluate(t + C853_9 * h, ys, k, K[9], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_10_0 + K[3, i] * A853_10_3 + K[4, i] * A853_10_4
                        + K[5, i] * A853_10_5 + K[6, i] * A853_10_6 + K[7, i] * A853_10_7
                        + K[8, i] * A853_10_8 + K[9, i] * A853_10_9) * h
    ode_evaluate(t + C853_10 * h, ys, k, K[10], t_limit)
    for i in range(n):
        ys[i] = y[i] + (K[0, i] * A853_11_0 + K[3, i] * A853_11_3 + K[4, i] * A853_11_4
                        + K[5, i] * A853_11_5 + K[6, i] * A853_11_6 + K[7, i] * A853_11_7
                        + K[8, i] * A853_11_8 + K[9, i] * A853_11_9 + K[10, i] * A853_11_10) * h
    ode_evaluate(t + C853_11 * h, ys, k, K[11], t_limit)
    for i in range(n):
        y_new[i] = y[i] + h * (K[0, i] * B853_0 + K[5, i] * B853_5 + K[6, i] * B853_6 + K[7, i] * B853_7
                                + K[8, i] * B853_8 + K[9, i] * B853_9 + K[10, i] * B853_10
                                + K[11, i] * B853_11)
    ode_evaluate(t + h, y_new, k, K[12], t_limit)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dop853_error_norm(K, h, y, y_new, rtol, atol):
    """scipy's ``DOP853._estimate_error_norm`` of the step in ``K`` (see the module docstring)."""
    n = y.size
    s5 = 0.0
    s3 = 0.0
    for i in range(n):
        acc5 = (K[0, i] * E5_853_0 + K[5, i] * E5_853_5 + K[6, i] * E5_853_6 + K[7, i] * E5_853_7
                + K[8, i] * E5_853_8 + K[9, i] * E5_853_9 + K[10, i] * E5_853_10 + K[11, i] * E5_853_11)
        acc3 = (K[0, i] * E3_853_0 + K[5, i] * E3_853_5 + K[6, i] * E3_853_6 + K[7, i] * E3_853_7
                + K[8, i] * E3_853_8 + K[9, i] * E3_853_9 + K[10, i] * E3_853_10 + K[11, i] * E3_853_11)
        a_old, a_new = abs(y[i]), abs(y_new[i])
        scale = atol[i] + (a_new if a_new > a_old or a_new != a_new else a_old) * rtol    # np.maximum
        e5 = acc5 / scale
        e3 = acc3 / scale
        s5 += e5 * e5
        s3 += e3 * e3
    # scipy squares np.linalg.norm: the square root squared, not always the sum itself.
    r5 = math.sqrt(s5)
    r3 = math.sqrt(s3)
    err5_2 = r5 * r5
    err3_2 = r3 * r3
    if err5_2 == 0.0 and err3_2 == 0.0:
        return 0.0
    return abs(h) * err5_2 / math.sqrt((err5_2 + 0.01 * err3_2) * n)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dop853_dense_coefficients(t_old, h, y_old, y, k, K, F, ys, t_limit):
    """The dense output of the step ``(t_old, y_old) -> y`` of size ``h`` in ``K``: ``F`` ``(7, n)``.

    Evaluates the three extra stages (``K`` rows 13..15, at ``t_old + c_s h``;
    3 evaluations), then ``F0 = y - y_old``, ``F1 = h f_old - F0``,
    ``F2 = 2 F0 - h (f + f_old)``, ``F3..F6 = h D K`` (scipy's
    ``DOP853._dense_output_impl``). ``ys`` is scratch.
    """
    n = y_old.size
    for i in range(n):
        ys[i] = y_old[i] + (K[0, i] * A853_13_0 + K[6, i] * A853_13_6 + K[7, i] * A853_13_7
                        + K[8, i] * A853_13_8 + K[9, i] * A853_13_9 + K[10, i] * A853_13_10
                        + K[11, i] * A853_13_11 + K[12, i] * A853_13_12) * h
    ode_evaluate(t_old + C853_13 * h, ys, k, K[13], t_limit)
    for i in range(n):
        ys[i] = y_old[i] + (K[0, i] * A853_14_0 + K[5, i] * A853_14_5 + K[6, i] * A853_14_6
                        + K[7, i] * A853_14_7 + K[10, i] * A853_14_10 + K[11, i] * A853_14_11
                        + K[12, i] * A853_14_12 + K[13, i] * A853_14_13) * h
    ode_evaluate(t_old + C853_14 * h, ys, k, K[14], t_limit)
    for i in range(n):
        ys[i] = y_old[i] + (K[0, i] * A853_15_0 + K[5, i] * A853_15_5 + K[6, i] * A853_15_6
                        + K[7, i] * A853_15_7 + K[8, i] * A853_15_8 + K[12, i] * A853_15_12
                        + K[13, i] * A853_15_13 + K[14, i] * A853_15_14) * h
    ode_evaluate(t_old + C853_15 * h, ys, k, K[15], t_limit)
    for i in range(n):
        f_old = K[0, i]
        delta = y[i] - y_old[i]
        F[0, i] = delta
        F[1, i] = h * f_old - delta
        F[2, i] = 2 * delta - h * (K[12, i] + f_old)
        F[3, i] = h * (K[0, i] * D853_0_0 + K[5, i] * D853_0_5 + K[6, i] * D853_0_6 + K[7, i] * D853_0_7
                        + K[8, i] * D853_0_8 + K[9, i] * D853_0_9 + K[10, i] * D853_0_10
                        + K[11, i] * D853_0_11 + K[12, i] * D853_0_12 + K[13, i] * D853_0_13
                        + K[14, i] * D853_0_14 + K[15, i] * D853_0_15)
        F[4, i] = h * (K[0, i] * D853_1_0 + K[5, i] * D853_1_5 + K[6, i] * D853_1_6 + K[7, i] * D853_1_7
                        + K[8, i] * D853_1_8 + K[9, i] * D853_1_9 + K[10, i] * D853_1_10
                        + K[11, i] * D853_1_11 + K[12, i] * D853_1_12 + K[13, i] * D853_1_13
                        + K[14, i] * D853_1_14 + K[15, i] * D853_1_15)
        F[5, i] = h * (K[0, i] * D853_2_0 + K[5, i] * D853_2_5 + K[6, i] * D853_2_6 + K[7, i] * D853_2_7
                        + K[8, i] * D853_2_8 + K[9, i] * D853_2_9 + K[10, i] * D853_2_10
                        + K[11, i] * D853_2_11 + K[12, i] * D853_2_12 + K[13, i] * D853_2_13
                        + K[14, i] * D853_2_14 + K[15, i] * D853_2_15)
        F[6, i] = h * (K[0, i] * D853_3_0 + K[5, i] * D853_3_5 + K[6, i] * D853_3_6 + K[7, i] * D853_3_7
                        + K[8, i] * D853_3_8 + K[9, i] * D853_3_9 + K[10, i] * D853_3_10
                        + K[11, i] * D853_3_11 + K[12, i] * D853_3_12 + K[13, i] * D853_3_13
                        + K[14, i] * D853_3_14 + K[15, i] * D853_3_15)


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dop853_dense_value(t_old, h, y_old, F, t, out):
    """The dense output at ``t`` into ``out``: scipy's ``Dop853DenseOutput`` (Horner in ``x`` and ``1 - x``)."""
    x = (t - t_old) / h
    for i in range(y_old.size):
        v = 0.0
        for r in range(6, -1, -1):
            v += F[r, i]
            if r % 2 == 0:
                v *= x
            else:
                v *= 1 - x
        out[i] = v + y_old[i]


@njit(cache=True, no_cpython_wrapper=True, error_model="numpy")
def dop853_crossing(t_old, t_new, h, y_old, F, bound, out):
    """The first time in ``(t_old, t_new]`` where max |y| reaches ``bound`` on the dense output.

    Bisection as :func:`blockflow.solvers.ode._crossing` (60 halvings at most,
    until the interval is below ``1e-12 max(1, |t|)``; NaN counts as past the
    bound); ``out`` gets the state there.
    """
    lo, hi = t_old, t_new
    for _ in range(DOP853_CROSSING_STEPS):
        mid = 0.5 * (lo + hi)
        dop853_dense_value(t_old, h, y_old, F, mid, out)
        if magnitude(out) < bound:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, abs(hi)):
            break
    dop853_dense_value(t_old, h, y_old, F, hi, out)
    return hi


@njit(cache=True, error_model="numpy")
def dop853_column(t0, t1, x0, k, rtol, atol, max_step, first_step, t_eval, record_steps, bound, t_limit,
                  max_steps, directions, armed, g_last, dense_out, event_step):
    """One run of DOP853 from ``(t0, x0)`` to ``t1``, the steps of scipy's ``DOP853``.

    Parameters
    ----------
    t0, t1 : float
        The span.
    x0 : ndarray
        ``(n,)`` the initial state.
    k : ndarray
        ``(nk,)`` the parameter values.
    rtol : float
    atol : ndarray
        ``(n,)``.
    max_step : float
        The longest step (may be inf).
    first_step : float
        The first step; ``<= 0``: scipy's ``select_initial_step``.
    t_eval : ndarray
        ``(m,)`` increasing times to record (from the steps' dense output)
        when ``record_steps`` is False; the times up to ``t0`` get ``x0``.
    record_steps : bool
        Record ``t0`` and every accepted step instead.
    bound : float
        The run stops where ``max |x|`` reaches it (at the crossing).
    t_limit : float
        The model is evaluated at ``min(t, t_limit)``.
    max_steps : int
        The most steps (scipy ``step()`` calls); a run that needs more stops
        with ``STEP_LIMIT``.
    directions, armed, g_last : ndarray
        ``(N_GUARDS,)`` the events' directions, arming and last nonzero
        guards, updated step by step (see ``ode_dopri5.guard_scan``).
    dense_out, event_step : ndarray
        ``(7, n)`` and ``(2,)``: the dense coefficients ``F`` and
        ``(t_old, t_new)`` of a step that stops with ``EVENT``.

    Returns
    -------
    tuple
        ``(ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, h_last)``:
        rows ``[:n_rec]`` of ``ts`` ``(cap,)`` and ``ys`` ``(cap, n)`` are the
        record; ``status`` ``SUCCESS``, ``DIVERGED`` (``t_stop`` the crossing,
        the step recorded up to it), ``TOO_SMALL_STEP`` or ``STEP_LIMIT``
        (``t_stop`` where the run stood); ``x_stop`` the state at ``t_stop``;
        ``nfev`` model evaluations; ``n_steps`` accepted steps; ``h_last``
        the last accepted step (the next segment's first step after a
        breakpoint).
    """
    n = x0.size
    y = x0.copy()
    f = np.empty(n)
    ode_evaluate(t0, y, k, f, t_limit)
    nfev = 1
    if first_step > 0.0:
        h_abs = first_step
    else:
        h_abs, extra = initial_step(t0, y, t1, max_step, f, DOP853_ERROR_ORDER, rtol, atol, k, t_limit)
        nfev += extra
    cap = 64 if record_steps else max(t_eval.size, 1)
    ts = np.empty(cap)
    ys = np.empty((cap, n))
    n_rec = 0
    j = 0                                   # the next time of t_eval to record
    if record_steps:
        ts[0] = t0
        ys[0] = y
        n_rec = 1
    else:
        while j < t_eval.size and t_eval[j] <= t0:
            ts[n_rec] = t_eval[j]
            copy_into(ys[n_rec], y)
            n_rec += 1
            j += 1
    K = np.empty((16, n))                   # the 12 stages, f at the step's end, the 3 dense-output stages
    F = np.empty((7, n))
    y_new = np.empty(n)
    point = np.empty(n)
    points = np.empty(N_FRACTIONS)                      # the guards' points of a step, and the states there
    Y = np.empty((N_FRACTIONS, n))
    values = np.empty((N_FRACTIONS, N_GUARDS))
    t = t0
    attempts = 0
    n_steps = 0
    status = SUCCESS
    t_stop = t1
    x_stop = y.copy()
    h_last = 0.0
    exponent = -1.0 / (DOP853_ERROR_ORDER + 1)
    while t < t1:
        attempts += 1
        if attempts > max_steps:
            status, t_stop = STEP_LIMIT, t
            copy_into(x_stop, y)
            break
        min_step = 10 * abs(np.nextafter(t, np.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        accepted = False
        rejected = False
        failed = False
        h = 0.0
        t_new = t
        while not accepted:
            if not h_abs >= min_step:       # also a NaN step (a NaN initial slope), where scipy loops forever
                failed = True
                break
            t_new = t + h_abs
            if t_new - t1 > 0:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            dop853_stages(t, y, f, h, k, K, y_new, point, t_limit)
            nfev += DOP853_STAGE_EVALUATIONS
            err = dop853_error_norm(K, h, y, y_new, rtol, atol)
            if err < 1:
                if err == 0:
                    factor = MAX_FACTOR
                else:
                    factor = SAFETY * err ** exponent
                    if not factor < MAX_FACTOR:
                        factor = MAX_FACTOR
                if rejected and not factor < 1.0:
                    factor = 1.0
                h_abs *= factor
                accepted = True
            else:
                factor = SAFETY * err ** exponent
                if not factor > MIN_FACTOR:           # also for NaN, as Python's max(0.2, nan)
                    factor = MIN_FACTOR
                h_abs *= factor
                rejected = True
        if failed:
            status, t_stop = TOO_SMALL_STEP, t
            copy_into(x_stop, y)
            break
        n_steps += 1
        h_last = h
        dense = False
        if N_GUARDS > 0:                    # the hybrid loop reads every step's dense output for its guards
            dop853_dense_coefficients(t, h, y, y_new, k, K, F, point, t_limit)
            nfev += DOP853_DENSE_EVALUATIONS
            dense = True
            guard_points(t, t_new, points)
            for jj in range(N_FRACTIONS):
                dop853_dense_value(t, h, y, F, points[jj], Y[jj])
            if guard_scan(points, Y, values, k, t_limit, directions, armed, g_last):
                status, t_stop = EVENT, t
                copy_into(x_stop, y)
                copy_rows(dense_out, F, F.shape[0])
                event_step[0], event_step[1] = t, t_new
                break
        diverged = not magnitude(y_new) < bound
        t_rec = t_new
        # The extra stages cost 3 evaluations: only for a step whose dense output is read (as scipy's
        # dense_output() in blockflow's Python path).
        if not dense and (diverged or (not record_steps and j < t_eval.size and t_eval[j] <= t_new)):
            dop853_dense_coefficients(t, h, y, y_new, k, K, F, point, t_limit)
            nfev += DOP853_DENSE_EVALUATIONS
        if diverged:
            t_rec = dop853_crossing(t, t_new, h, y, F, bound, point)
        if record_steps:
            ts, ys = grow(ts, ys, n_rec + 1)
            ts[n_rec] = t_rec
            copy_into(ys[n_rec], point if diverged else y_new)
            n_rec += 1
        else:
            while j < t_eval.size and t_eval[j] <= t_rec:
                dop853_dense_value(t, h, y, F, t_eval[j], ys[n_rec])
                ts[n_rec] = t_eval[j]
                n_rec += 1
                j += 1
        if diverged:
            status, t_stop = DIVERGED, t_rec
            copy_into(x_stop, point)
            break
        t = t_new
        copy_into(y, y_new)
        copy_into(f, K[12])
    if status == SUCCESS:
        copy_into(x_stop, y)
    return ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, h_last


@njit(cache=True, parallel=True, error_model="numpy")
def dop853_batch(t0, t1, X0, K, rtol, atol, max_step, first_step, t_eval, bound, t_limit, max_steps):
    """Every column ``b`` (initial state ``X0[b]``, values ``K[b]``) on its own DOP853 steps, in parallel.

    Each column is :func:`dop853_column` recording at ``t_eval`` (required).

    Returns
    -------
    tuple
        ``(YS, n_rec, status, t_stop, X_stop, nfev, n_steps)``: ``YS``
        ``(B, len(t_eval), n)``, NaN after a column stopped; ``X_stop``
        ``(B, n)`` each column's state where it stopped; the others ``(B,)``,
        per column as :func:`dop853_column` returns them.
    """
    B, n = X0.shape
    m = t_eval.size
    YS = np.full((B, m, n), np.nan)
    n_rec = np.zeros(B, dtype=np.int64)
    status = np.zeros(B, dtype=np.int64)
    t_stop = np.zeros(B)
    X_stop = np.empty((B, n))
    nfev = np.zeros(B, dtype=np.int64)
    n_steps = np.zeros(B, dtype=np.int64)
    for b in prange(B):
        # m < 0 is False, typed as a bool (a literal False would compile a second column kernel)
        out = dop853_column(t0, t1, X0[b], K[b], rtol, atol, max_step, first_step, t_eval, m < 0, bound,
                            t_limit, max_steps, np.zeros(0), np.zeros(0, dtype=np.bool_), np.zeros(0),
                            np.empty((7, n)), np.empty(2))
        r = out[2]
        copy_rows(YS[b], out[1], r)
        copy_into(X_stop[b], out[5])
        n_rec[b], status[b], t_stop[b], nfev[b], n_steps[b] = r, out[3], out[4], out[6], out[7]
    return YS, n_rec, status, t_stop, X_stop, nfev, n_steps
