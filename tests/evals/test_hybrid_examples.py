"""The hybrid examples (digital MRAC, bouncing ball, thermostat): their main functions run, and their claims hold.

Each example's ``main(["--quick", ...])`` runs and writes its figure; the
numbers the docs state (``docs/hybrid.md``) are checked against references written without
blockflow:

* digital MRAC: the sampled loop in closed form -- between hits the
  continuous part (reference model, sensor, plant) is linear with constant
  inputs (r and the held u), so one step is ``exp(M h)`` of the augmented
  matrix (scipy), and θ[k+1] = θ[k] - γ h e[k] [r, ŷ[k]]; the plant in
  plain observable canonical form from its coefficients; the frozen-loop
  limit θy*(h) by the spectral radius of the discretised closed loop;
* bouncing ball: the analytic impact sequence and its accumulation point;
* thermostat: the analytic switching times of exponential relaxation.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.linalg import expm

from examples import bouncing_ball, digital_mrac, thermostat

GAMMA, R = 3.35, 2.0


def n_rohrs(t):
    return 0.5 * np.sin(16.1 * t)


# -- the hand-written sampled loop -------------------------------------------------------------
def loop_matrices():
    """z = [xm, xs, w0, w1, w2] (reference model, sensor, plant in observable canonical form), inputs [r, u].

    Plant 458 / (s^3 + 31 s^2 + 259 s + 229): w0' = -31 w0 + w1, w1' = -259 w0 + w2,
    w2' = -229 w0 + 458 u, yp = w0. Sensor xs' = 200 (yp - xs); reference model xm' = -3 xm + 3 r.
    """
    A = np.zeros((5, 5))
    B = np.zeros((5, 2))
    A[0, 0], B[0, 0] = -3.0, 3.0
    A[1, 1], A[1, 2] = -200.0, 200.0
    A[2, 2], A[2, 3] = -31.0, 1.0
    A[3, 2], A[3, 4] = -259.0, 1.0
    A[4, 2], B[4, 1] = -229.0, 458.0
    return A, B


def exact_step(h: float):
    """(Φ, Γ) of z[k+1] = Φ z[k] + Γ [r, u] over a time h with constant inputs."""
    A, B = loop_matrices()
    M = np.zeros((7, 7))
    M[:5, :5], M[:5, 5:] = A, B
    E = expm(M * h)
    return E[:5, :5], E[:5, 5:]


#: blockflow's TransferFunction realises the plant in the coordinates w / (1, 16, 64) (documented;
#: examples/mrac_reference.py derives it): its divergence bound 1e6 applies to these.
SCALE = np.array([1.0, 1.0, 1.0, 16.0, 64.0])


def sampled_loop(h: float, limit: float | None, t_end: float, sub: int = 10):
    """The digital loop by its exact recursion, stopped where a state (plant in blockflow's scaling) reaches 1e6.

    Returns the hits ``t_k``, θ[k], z[k] and the error e on a grid of ``sub``
    points per period (``(times, e)``, for the burst time).
    """
    Phi_h, Gam_h = exact_step(h)
    Phi, Gam = exact_step(h / sub)
    z, theta = np.zeros(5), np.zeros(2)
    hits, thetas, zs, fine_t, fine_e = [], [], [], [], []
    diverged = None
    for k in range(int(round(t_end / h)) + 1):
        t = k * h
        y_hat = z[1] + n_rohrs(t)
        e = y_hat - z[0]
        u = theta[0] * R + theta[1] * z[2]
        if limit is not None:
            u = min(max(u, -limit), limit)
        hits.append(t)
        thetas.append(theta.copy())
        zs.append(z.copy())
        zj = z
        for j in range(sub):
            fine_t.append(t + j * h / sub)
            fine_e.append(zj[1] + n_rohrs(t + j * h / sub) - zj[0])
            zj = Phi @ zj + Gam @ np.array([R, u])
            if np.max(np.abs(zj / SCALE)) >= 1e6 and diverged is None:
                diverged = t + (j + 1) * h / sub
        if diverged is not None:
            break
        z = Phi_h @ z + Gam_h @ np.array([R, u])
        theta = theta - GAMMA * h * e * np.array([R, y_hat])
    return np.array(hits), np.array(thetas), np.array(zs), (np.array(fine_t), np.array(fine_e)), diverged


def reference_burst(fine, after=digital_mrac.SETTLE):
    t, e = fine
    lost = (np.abs(e) > digital_mrac.LOST) & (t > after)
    return float(t[np.argmax(lost)]) if lost.any() else None


# -- digital MRAC ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_mrac(tmp_path_factory):
    """``digital_mrac.main(["--quick"])`` once, with the variants it computed."""
    out = tmp_path_factory.mktemp("digital_mrac")
    seen = []
    compare = digital_mrac.compare

    def spy(*args, **kwargs):
        seen.extend(compare(*args, **kwargs))
        return seen

    mp = pytest.MonkeyPatch()
    mp.setattr(digital_mrac, "compare", spy)
    try:
        assert digital_mrac.main(["--quick", "--out", str(out)]) == 0
    finally:
        mp.undo()
    return out, {(v.h, v.limit): v for v in seen}


def test_digital_mrac_quick_main_writes_its_figure_and_table(quick_mrac, capsys):
    out, variants = quick_mrac
    assert (out / "digital_mrac.png").stat().st_size > 10_000
    assert set(variants) == {(None, None), (None, digital_mrac.LIMIT), (0.05, None), (0.05, digital_mrac.LIMIT)}
    text = digital_mrac.table(list(variants.values()))
    assert re.search(r"h = 0\.05 +-10\.07 +1\.29 +2\.33 +\(in the transient\) +diverged at t = 2\.33", text)


def test_digital_mrac_quick_claims(quick_mrac):
    _, v = quick_mrac
    lim = digital_mrac.LIMIT
    # The continuous loop tracks to t = 30, with or without the limit (its burst is at 71 s).
    for key in ((None, None), (None, lim)):
        assert v[key].res.status == "success" and v[key].burst.kind == "none"
    # h = 0.05: the adaptation transient drives θy past θy*(0.05) at t = 1.3 and the loop diverges at 2.33 ...
    fast = v[(0.05, None)]
    assert fast.res.status == "diverged" and fast.burst.kind == "in the transient"
    *_, diverged = sampled_loop(0.05, None, 3.0)
    assert fast.res.t_stop == pytest.approx(diverged, abs=0.01)
    assert fast.crossing == pytest.approx(1.29, abs=0.01)
    # ... with |u| <= 10 it stays bounded but never tracks.
    limited = v[(0.05, lim)]
    assert limited.res.status == "success" and limited.burst.kind == "never tracks"
    assert np.max(np.abs(limited.res.signal(digital_mrac.OUTPUT)[0])) < 5.0
    assert np.max(np.abs(limited.res.signal("feedback_loop.actuator.y")[0])) <= lim


def test_critical_theta_y_against_routh_and_the_discretised_closed_loop():
    assert digital_mrac.critical_theta_y(None) == pytest.approx(-(31 * 259 - 229) / 458, abs=1e-5)   # Routh-Hurwitz
    for h, expected in ((0.01, -14.80), (0.05, -10.07)):
        crit = digital_mrac.critical_theta_y(h)
        assert crit == pytest.approx(expected, abs=0.005)
        # Spectral radius of the frozen sampled loop w[k+1] = (Φ + Γ θy C) w[k], plant states only.
        Phi, Gam = exact_step(h)
        P, G = Phi[2:, 2:], Gam[2:, 1]
        C = np.array([1.0, 0.0, 0.0])
        radius = [np.max(np.abs(np.linalg.eigvals(P + theta_y * np.outer(G, C)))) for theta_y in (crit + 1e-3,
                                                                                                 crit - 1e-3)]
        assert radius[0] < 1.0 < radius[1]


@pytest.mark.parametrize(("h", "limit", "t_end"), [(0.05, None, 2.0), (0.05, 10.0, 4.0), (0.01, None, 4.0),
                                                   (0.01, 10.0, 2.0)])
def test_digital_loop_matches_the_exact_sampled_recursion(h, limit, t_end):
    """The diagram of ZeroOrderHold, GradientAdapter and Saturation is the digital controller, hit for hit."""
    hits, thetas, zs, _, _ = sampled_loop(h, limit, t_end)
    res = digital_mrac.simulate(digital_mrac.digital_rohrs_diagram(h, limit), (0, hits[-1]), rtol=1e-10,
                                atol=1e-12, t_eval=hits)
    assert res.status == "success"
    theta = res.state(digital_mrac.ADAPTER).T
    scale = np.maximum(1.0, np.abs(thetas))
    np.testing.assert_allclose(theta / scale, thetas / scale, rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.signal(digital_mrac.OUTPUT)[0], zs[:, 2], rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.signal("reference_model.y")[0], zs[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.signal("feedback_loop.sensor.y")[0], zs[:, 1], rtol=0, atol=1e-7)
    if limit is not None:                      # the limit was active: the control law asked for more
        assert np.max(np.abs(res.signal("feedback_loop.control.y")[0])) > 1.2 * limit
        assert np.max(np.abs(res.signal("feedback_loop.actuator.y")[0])) == limit


def test_sampling_at_h_001_advances_the_burst_to_27_seconds():
    (v,) = digital_mrac.compare(periods=(0.01,), limits=(None,), t_end=28.0, rtol=1e-6, atol=1e-8)
    _, _, _, fine, _ = sampled_loop(0.01, None, 28.0)
    assert v.burst.kind == "tracking lost"
    assert v.burst.t == pytest.approx(reference_burst(fine), abs=0.005)
    assert v.burst.t == pytest.approx(27.14, abs=0.01)       # the docs' number; continuous: 71.06


# -- bouncing ball -----------------------------------------------------------------------------
def test_bouncing_ball_main(tmp_path, capsys):
    assert bouncing_ball.main(["--quick", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "bouncing_ball.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "to t = 3.5: status 'success', 9 impacts" in text
    assert "to t = 6: status 'zeno', 55 impacts" in text


def test_bouncing_ball_impacts_and_zeno_stop():
    t_inf = bouncing_ball.zeno_time()
    assert t_inf == pytest.approx(np.sqrt(2 / 9.81) * 9)
    short = bouncing_ball.run(3.5, 101)
    t = bouncing_ball.impacts(short)
    exact = bouncing_ball.analytic_impacts(40)
    assert short.status == "success" and t.size == np.count_nonzero(exact < 3.5) == 9
    np.testing.assert_allclose(t, exact[:9], rtol=0, atol=1e-12)
    assert [ev.name for ev in short.events] == ["ball.impact"] * 9 and all(ev.index is None for ev in short.events)

    long = bouncing_ball.run(6.0, 101)
    assert long.status == "zeno"
    assert "Zeno" in long.message and "ball.impact" in long.message
    t = bouncing_ball.impacts(long)
    np.testing.assert_allclose(t, bouncing_ball.analytic_impacts(t.size), rtol=0, atol=1e-11)
    # Stopped at the accumulation, just before t_inf, with everything up to there kept.
    assert t.size > 40 and 0 < t_inf - long.t_stop < 1e-4
    assert long.t[-1] <= long.t_stop
    assert np.all(long.signal("ball.h")[0] >= -1e-9)


# -- thermostat --------------------------------------------------------------------------------
def test_thermostat_main(tmp_path, capsys):
    assert thermostat.main(["--quick", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "thermostat.png").stat().st_size > 10_000
    assert "success: 20 switching events in 8 h (analytic: 20); same order of on/off: True" in capsys.readouterr().out


def test_thermostat_switching_times_are_the_analytic_ones():
    res = thermostat.run(thermostat.T_END, 201)
    exact = thermostat.analytic_switches(thermostat.T_END)
    assert res.status == "success"
    assert [ev.name for ev in res.events] == [name for _, name in exact]
    assert exact[0] == (pytest.approx(2 * np.log(20 / 9)), "heater.off")
    # rtol 1e-10 on T ~ 20 °C, T' ~ 5 °C/h: switching times to a few 1e-10 h.
    np.testing.assert_allclose([ev.t for ev in res.events], [t for t, _ in exact], rtol=0, atol=2e-9)
    heating, cooling = thermostat.analytic_cycle()
    assert (heating, cooling) == (pytest.approx(2 * np.log(11 / 9)), pytest.approx(2 * np.log(16 / 14)))
    # Between switches the temperature stays inside the band, once it has reached it.
    T = res.signal("room.T")[0]
    inside = res.t > exact[0][0]
    assert np.all((T[inside] > 19.0 - 1e-8) & (T[inside] < 21.0 + 1e-8))
