"""examples/rohrs_map.py: the sweep against separate runs, the averaging against simulation and linearisation.

The references are independent of what they check: burst times of the
batched sweep against separate ``simulate`` runs of each point; the averaged
drift of θ (from the frozen loop's realisation, in closed form) against the
simulated drift from the same operating point; the adaptive sensitivity
E(jω) and the operating point's poles against ``blockflow.linearize`` of the
whole diagram with the adaptation running.
"""

import numpy as np
import pytest

from blockflow import ParameterError, compile, linearize, simulate
from examples import rohrs_map as rm
from examples.rohrs_linear_analysis import ADAPTER, burst


@pytest.fixture(scope="module")
def loop():
    return rm.AveragedLoop.of()


def test_sweep_burst_times_equal_separate_runs(loop):
    # r0 = 2.75 has no stable operating point (diverges within seconds), r0 = 2 bursts after t = 10 at
    # some frequencies, r0 = 0.25 does not burst by t = 50: a batch where some variants diverge and others not.
    r0s, omegas, t1 = np.array([0.25, 2.0, 2.75]), np.array([2.0, 8.1, 13.6]), 50.0
    res = rm.sweep(r0s, omegas, t1=t1)
    times = np.asarray(rm.burst_times(res)).reshape(3, 3)
    d = rm.map_diagram()
    t_eval = np.linspace(0.0, t1, int(round(t1 / rm.SAMPLE)) + 1)
    separate = np.empty((3, 3))
    for i, r0 in enumerate(r0s):
        for j, omega in enumerate(omegas):
            one = simulate(d, (0.0, t1), params={rm.R_VALUE: r0, rm.N_OMEGA: omega}, t_eval=t_eval, **rm.OPTIONS)
            separate[i, j] = rm.burst_times(one)
    assert np.array_equal(np.isinf(times), np.isinf(separate))
    finite = np.isfinite(separate)
    assert np.all(np.abs(times[finite] - separate[finite]) <= rm.SAMPLE + 1e-9)
    assert np.isinf(separate[0]).all()                        # r0 = 0.25: no burst by 50 s
    assert np.all(separate[2] < rm.SETTLED)                   # r0 = 2.75 diverges before t = 10 ...
    assert np.any((separate[1] > rm.SETTLED) & finite[1])     # ... r0 = 2 bursts after it somewhere
    prediction = rm.predicted(r0s, omegas, t1=t1, loop=loop)
    assert prediction.r0_max < 2.75 and np.all(prediction.time[2] == 0.0)   # ... as the averaging predicts


def test_burst_time_is_rohrs_linear_analysis_burst():
    d = rm.map_diagram()                              # S4: r0 = 2, ω_n = 16.1
    res = simulate(d, (0.0, 100.0), t_eval=np.linspace(0.0, 100.0, 1001), **rm.OPTIONS)
    lost = burst(res, -17.0)[1]
    assert lost is not None and rm.burst_times(res) == lost[0]
    assert 65.0 < lost[0] < 75.0                      # Rohrs' burst, near t = 71 s


@pytest.mark.parametrize("r0, omega, theta_y", [(2.0, 8.0, -8.0), (1.0, 1.5, -4.0), (1.0, 16.1, -8.0)])
def test_averaged_drift_matches_simulation(loop, r0, omega, theta_y):
    # From the operating point (θ on the operating line, the loop at its DC steady state), 30 s: many
    # periods of the noise, so that the simulated drift is the averaged one.
    t1 = 30.0
    x0 = loop.operating_point(r0, theta_y)
    res = simulate(rm.map_diagram(r0, omega), (0.0, t1), x0=x0, t_eval=[0.0, t1], rtol=1e-9, atol=1e-11)
    assert res.status == "success"
    simulated = res.state(ADAPTER)[1, -1] - theta_y
    theta, _ = loop.flow(x0[ADAPTER], r0, omega, t1)
    averaged = theta[1] - theta_y
    assert simulated < -3.0                                   # θy drifts down, by several units
    assert abs(averaged - simulated) < 0.05 * abs(simulated)
    first_order, _ = loop.flow(x0[ADAPTER], r0, omega, t1, first_order=True)
    if abs(abs(loop.sensitivity(x0[ADAPTER][0], theta_y, r0, omega))**2 - 1.0) > 0.3:
        # where |E| is far from 1, averaging without the adaptation's own feedback (E = 1) is off
        assert abs(first_order[1] - theta_y - simulated) > 0.15 * abs(simulated)


@pytest.mark.parametrize("r0, theta_y, omega", [(1.0, -8.0, 5.0), (2.0, -6.0, 16.1), (0.5, -12.0, 30.0),
                                                (2.0, -2.0, 10.0), (1.0, -16.5, 16.0)])
def test_sensitivity_and_poles_match_linearized_diagram(loop, r0, theta_y, omega):
    d = rm.map_diagram(r0, omega, amplitude=0.0)              # no noise: the operating point is an equilibrium
    x0 = loop.operating_point(r0, theta_y)
    system = compile(d)
    x = system.initial_state(x0)
    assert np.max(np.abs(system.rhs(0.0, x))) < 1e-12
    lin = linearize(d, x=x0, inputs=["feedback_loop.n"], outputs=[rm.ERROR])     # adaptation running
    omegas = np.array([0.5, omega, 3.0 * omega])
    reference = np.array([(lin.C @ np.linalg.solve(1j * w * np.eye(lin.A.shape[0]) - lin.A, lin.B) + lin.D)[0, 0]
                          for w in omegas])
    E = loop.sensitivity(loop.operating_theta_r(theta_y), theta_y, r0, omegas)
    np.testing.assert_allclose(E, reference, rtol=1e-8, atol=1e-10)
    # The diagram's poles: the loop's, the reference model's -3 and the neutral direction's 0.
    poles = np.linalg.eigvals(lin.A)
    poles = poles[(np.abs(poles) > 1e-7) & (np.abs(poles + 3.0) > 1e-7)]
    np.testing.assert_allclose(np.sort_complex(loop.operating_poles(theta_y, r0)), np.sort_complex(poles),
                               rtol=1e-7, atol=1e-7)


def test_stable_interval_edges(loop):
    upper, lower = loop.stable_interval([0.25, 2.0, 3.0])
    assert np.isclose(upper[0], 0.0) and loop.theta_y_star < lower[0]          # small r0: stable from θy = 0
    assert lower[1] < upper[1] < 0.0                                           # r0 = 2: an interval below 0
    for edge, inside in ((upper[1], -0.02), (lower[1], 0.02)):
        assert np.all(loop.operating_poles(edge, 2.0).real < 0)
        assert np.any(loop.operating_poles(edge - inside, 2.0).real > 0)       # just outside: unstable
    assert np.isnan(upper[2]) and np.isnan(lower[2])                           # r0 = 3: none


def test_main_writes_the_figure(tmp_path, capsys):
    assert rm.main(["--n", "4", "--t1", "30", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "rohrs_map.png").stat().st_size > 10_000
    assert "wall time" in out and "agrees" in out and "burst by t = 30 s at" in out


@pytest.mark.parametrize("argv", [["--n", "1"], ["--t1", "5"], ["--workers", "0"]])
def test_main_refuses_bad_options(tmp_path, argv):
    with pytest.raises(ParameterError, match=argv[0].lstrip("-")):
        rm.main([*argv, "--out", str(tmp_path)])
