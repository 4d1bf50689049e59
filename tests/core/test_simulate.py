"""simulate and SimulationResult: analytic references, status, overrides, plotting."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from toy_blocks import Const, Lag, Scale, Wave

from blockflow import (
    Block,
    BlockEvaluationError,
    BlockflowError,
    Diagram,
    ParameterError,
    compile,
    simulate,
)


def lag_diagram(tau=2.0, value=1.0):
    d = Diagram()
    d.add("src", Const(value))
    d.add("lag", Lag(tau=tau))
    d.connect("src.y", "lag.u")
    return d


@pytest.mark.parametrize("method", ["RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853"])
def test_first_order_lag_matches_analytic(method):
    t_eval = np.linspace(0, 6, 61)
    res = simulate(lag_diagram(tau=2.0, value=1.5), (0, 6), method=method, rtol=1e-9, atol=1e-12,
                   t_eval=t_eval)
    assert res.status == "success" and res.success
    np.testing.assert_allclose(res.t, t_eval)
    expected = 1.5 * (1 - np.exp(-t_eval / 2.0))
    np.testing.assert_allclose(res.state("lag")[0], expected, atol=1e-7)
    np.testing.assert_allclose(res.signal("lag.y")[0], expected, atol=1e-7)
    assert res.nfev > 0


def test_sine_driven_lag_matches_analytic():
    # x' = (sin(w t) - x)/tau, x(0) = 0
    w, tau = 3.0, 0.5
    d = Diagram()
    d.add("src", Wave(w))
    d.add("lag", Lag(tau=tau))
    d.connect("src.y", "lag.u")
    t = np.linspace(0, 5, 101)
    res = simulate(d, (0, 5), rtol=1e-10, atol=1e-12, t_eval=t)
    a = 1 / tau
    exact = a / (a**2 + w**2) * (a * np.sin(w * t) - w * np.cos(w * t) + w * np.exp(-a * t))
    np.testing.assert_allclose(res.state("lag.x")[0], exact, atol=1e-8)
    np.testing.assert_allclose(res.signal("src.y")[0], np.sin(w * t), atol=1e-15)


def test_x0_and_params_overrides():
    res = simulate(lag_diagram(tau=2.0, value=0.0), (0, 1), x0={"lag": 3.0}, params={"lag.tau": 0.5},
                   t_eval=[0.0, 1.0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.x[0], [3.0, 3.0 * np.exp(-2.0)], rtol=1e-8)
    res2 = simulate(lag_diagram(value=0.0), (0, 1), x0=np.array([2.0]), t_eval=[0.0])
    assert res2.x[0, 0] == 2.0
    with pytest.raises(ParameterError, match="x0: got shape"):
        simulate(lag_diagram(), (0, 1), x0=[1.0, 2.0])
    with pytest.raises(BlockflowError, match="no block, subsystem or state named 'nope'"):
        simulate(lag_diagram(), (0, 1), x0={"nope": 1.0})


def test_divergence_stops_with_status_and_keeps_results():
    # x' = (3x - x)/1 = 2x: |x| reaches 1e6 at t = ln(1e6)/2
    d = Diagram()
    d.add("lag", Lag())
    d.add("g", Scale(3.0))
    d.connect("lag.y", "g.u")
    d.connect("g.y", "lag.u")
    t_eval = np.linspace(0, 50, 501)
    res = simulate(d, (0, 50), x0={"lag": 1.0}, t_eval=t_eval, rtol=1e-9, atol=1e-12)
    assert res.status == "diverged" and not res.success
    assert res.t_stop == pytest.approx(np.log(1e6) / 2, rel=1e-6)
    assert "diverged at t = 6.9077" in res.message and "lag.x[0]" in res.message
    assert res.t[-1] <= res.t_stop and res.t.size == np.searchsorted(t_eval, res.t_stop)
    np.testing.assert_allclose(res.x[0], np.exp(2 * res.t), rtol=1e-6)
    res2 = simulate(d, (0, 50), x0={"lag": 1.0}, divergence_bound=10.0)
    assert res2.t_stop == pytest.approx(np.log(10) / 2, rel=1e-5)


@pytest.mark.parametrize("method", ["dopri5", "dop853"])
def test_compiled_dormand_prince_codes_stop_at_divergence(method):
    d = Diagram()
    d.add("lag", Lag())
    d.add("g", Scale(3.0))
    d.connect("lag.y", "g.u")
    d.connect("g.y", "lag.u")
    res = simulate(d, (0, 50), method=method, x0={"lag": 1.0}, rtol=1e-9, atol=1e-12)
    assert res.status == "diverged" and "lag.x[0]" in res.message
    # The code stops at the first step past the bound: within one step of ln(1e6)/2.
    assert np.log(1e6) / 2 - 0.5 < res.t_stop < np.log(1e6) / 2 + 0.5
    np.testing.assert_allclose(res.x[0], np.exp(2 * res.t), rtol=1e-6)
    free = simulate(lag_diagram(), (0, 3), method=method, rtol=1e-9, atol=1e-12)
    assert free.status == "success" and free.t[-1] == 3.0 and free.t.size > 3   # every step recorded
    np.testing.assert_allclose(free.x[0], 1 - np.exp(-free.t / 2.0), atol=1e-8)


def test_non_finite_derivative_ends_as_status_not_crash():
    class Blowup(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1, depends_on=())
            self.add_state("x", 1, initial=1.0)

        def output(self, t, x, u, p):
            return {"y": x}

        def deriv(self, t, x, u, p):
            return x**2   # finite-time blow-up at t = 1

    d = Diagram()
    d.add("b", Blowup())
    res = simulate(d, (0, 2))
    assert res.status == "diverged"
    assert res.t_stop == pytest.approx(1.0, abs=1e-4)


def test_block_errors_are_raised_not_swallowed():
    class Bad(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1)

        def output(self, t, x, u, p):
            raise RuntimeError("sensor unplugged")

    d = Diagram()
    d.add("bad", Bad())
    d.add("lag", Lag())
    d.connect("bad.y", "lag.u")
    with pytest.raises(BlockEvaluationError, match="block 'bad'.*sensor unplugged"):
        simulate(d, (0, 1))


def test_simulate_option_checks():
    d = lag_diagram()
    with pytest.raises(ParameterError, match="method 'Euler' is not known"):
        simulate(d, (0, 1), method="Euler")
    with pytest.raises(ParameterError, match="tspan"):
        simulate(d, (1, 0))
    with pytest.raises(ParameterError, match="t_eval spans"):
        simulate(d, (0, 1), t_eval=[0.0, 2.0])
    with pytest.raises(ParameterError, match="strictly increasing"):
        simulate(d, (0, 1), t_eval=[0.5, 0.2])
    with pytest.raises(ParameterError, match="rtol"):
        simulate(d, (0, 1), rtol=0.0)
    with pytest.raises(ParameterError, match="no parameter"):
        simulate(d, (0, 1), params={"lag.k": 1.0})


def test_simulate_a_compiled_system_and_exposed_inputs():
    d = Diagram()
    d.add("lag", Lag())
    d.expose_input("r", "lag.u")
    res = simulate(d, (0, 2), inputs={"r": lambda t: np.where(t >= 1.0, 1.0, 0.0)}, t_eval=[0.5, 1.5, 2.0],
                   max_step=0.01)
    np.testing.assert_allclose(res.x[0], [0.0, 1 - np.exp(-0.5), 1 - np.exp(-1.0)], atol=1e-3)
    # The non-vectorised step function still gives signals after the solve.
    np.testing.assert_array_equal(res.signal("r.y")[0], [0.0, 1.0, 1.0])
    system = compile(d, inputs={"r": 1.0})
    res2 = simulate(system, (0, 1), t_eval=[1.0], rtol=1e-10, atol=1e-12)
    assert res2.x[0, 0] == pytest.approx(1 - np.exp(-1.0), rel=1e-8)
    with pytest.raises(ParameterError, match="inputs= needs a Diagram"):
        simulate(system, (0, 1), inputs={"r": 1.0})


def test_static_diagram_is_evaluated():
    d = Diagram()
    d.add("src", Wave(2.0))
    d.add("g", Scale(3.0))
    d.connect("src.y", "g.u")
    res = simulate(d, (0, 1), t_eval=np.linspace(0, 1, 5))
    np.testing.assert_allclose(res.signal("g.y")[0], 3 * np.sin(2 * res.t))


def test_result_names_and_arrays():
    res = simulate(lag_diagram(), (0, 1), t_eval=np.linspace(0, 1, 11))
    assert res.state("lag").shape == (1, 11)
    assert res.signal("src.y").shape == (1, 11)   # a constant, broadcast over time
    data = res.to_dict()
    assert set(data) == {"t", "lag.x[0]", "src.y", "lag.y"}
    assert all(isinstance(v, np.ndarray) and v.shape == (11,) for v in data.values())
    with pytest.raises(BlockflowError, match=r"no output port 'lag.z'; ports of that block are \['lag.y'\]"):
        res.signal("lag.z")
    assert "status='success'" in repr(res)


def test_plot_has_title_labels_and_legend():
    res = simulate(lag_diagram(), (0, 1), t_eval=np.linspace(0, 1, 11))
    fig = res.plot(["src.y", "lag.y"], title="Lag")
    ax = fig.axes[0]
    assert ax.get_title() == "Lag" and ax.get_xlabel() == "t (s)"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["src.y", "lag.y"]
    fig2 = res.plot("lag", labels=["x"])
    assert [t.get_text() for t in fig2.axes[0].get_legend().get_texts()] == ["x"]
    with pytest.raises(ParameterError, match="2 labels given for 1 lines"):
        res.plot("lag", labels=["a", "b"])
    import matplotlib.pyplot as plt
    plt.close("all")


def test_progress_bar_in_simulated_time(capsys):
    simulate(lag_diagram(), (0, 2), progress=True)
    err = capsys.readouterr().err
    assert "simulate (RK45)" in err and "t = 2 / 2" in err
    simulate(lag_diagram(), (0, 2))
    simulate(lag_diagram(), (0, 2), progress="auto")     # not a terminal under pytest: quiet
    assert capsys.readouterr().err == ""
    with pytest.raises(ParameterError, match="progress got 'yes'"):
        simulate(lag_diagram(), (0, 2), progress="yes")
