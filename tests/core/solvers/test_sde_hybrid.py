"""Hybrid SDE runs (blockflow.solvers.sde_hybrid): sample hits as step boundaries, per-path
guards and events, against independent answers."""

import numpy as np
import pytest
from scipy import stats

import blocks
from blockflow import Block, Diagram, compile, simulate


class DriftedBrownian(Block):
    """dx = mu dt + sigma dW from 0; the terminal event 'hit' where x rises through a."""

    def __init__(self, mu=1.0, sigma=1.0, a=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, 0.0)
        self.add_noise("x")
        self.add_param("mu", mu)
        self.add_param("sigma", sigma)
        self.add_param("a", a)
        self.add_event("hit", direction=1, terminal=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["mu"] * np.ones_like(x)

    def diffusion(self, t, x, u, p):
        return p["sigma"] * np.ones_like(x)

    def guards(self, t, x, u, p):
        return {"hit": x[0] - p["a"]}


class Ball(Block):
    """h'' = -g; at h = 0 falling, v <- -e v (the issue's ball)."""

    def __init__(self, h0=1.0, e=0.8, g=9.81):
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[h0, 0.0])
        self.add_noise("x")
        self.add_param("e", e)
        self.add_param("g", g)
        self.add_event("impact", direction=-1)

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] * np.ones_like(x[1])])

    def diffusion(self, t, x, u, p):
        return np.zeros_like(x)

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])


def first_passage_diagram(**kw):
    d = Diagram()
    d.add("bm", DriftedBrownian(**kw))
    return d


def test_first_passage_times_follow_the_inverse_gaussian_law():
    # T = inf{t: mu t + sigma W_t = a} is inverse Gaussian with mean a/mu and shape a^2/sigma^2.
    dt, n = 1e-3, 2000
    res = simulate(first_passage_diagram(), (0.0, 30.0), method="EM", dt=dt, n_paths=n, seed=11)
    assert res.status == "terminated" and "terminal event" in res.message
    times = np.array([e.t for e in res.events])
    assert times.size == n and sorted(e.index for e in res.events) == list(range(n))
    assert all(e.name == "bm.hit" for e in res.events)
    se = times.std(ddof=1) / np.sqrt(n)
    # Monitoring once per step can only find a crossing late: by at most the discrete-monitoring
    # shift of the boundary, 0.5826 sigma sqrt(dt) (Broadie, Glasserman & Kou 1997).
    assert 1.0 - 4 * se < times.mean() < 1.0 + 0.5826 * np.sqrt(dt) + 4 * se
    assert abs(times.var(ddof=1) - 1.0) < 0.15          # a sigma^2 / mu^3 = 1; its standard error is ~0.05
    assert stats.kstest(times, stats.invgauss(mu=1.0, scale=1.0).cdf).pvalue > 1e-3


def test_a_stopped_path_reads_nan_after_its_event_and_the_others_go_on():
    t_eval = np.linspace(0.0, 3.0, 301)
    res = simulate(first_passage_diagram(a=1.0), (0.0, 3.0), method="EM", dt=1e-3, n_paths=8, seed=5,
                   t_eval=t_eval)
    hit = {e.index: e.t for e in res.events}
    x = res.state("bm.x")[0]                   # (n_t, n_paths)
    t_eval = res.t                             # the run ends where the last path stopped
    for k in range(8):
        if k in hit:
            assert np.all(np.isnan(x[t_eval > hit[k], k]))
            assert np.all(x[t_eval <= hit[k], k] <= 1.0 + 1e-12)         # stopped at the boundary
        else:
            assert np.all(np.isfinite(x[:, k]))


def test_events_are_found_on_the_step_interpolant_to_the_order_of_the_step():
    # The ball without noise: impact times against the analytic sequence, to O(dt).
    g, e, h0 = 9.81, 0.8, 1.0
    t1 = np.sqrt(2 * h0 / g)
    analytic = [t1]
    v = g * t1
    for _ in range(3):
        v *= e
        analytic.append(analytic[-1] + 2 * v / g)
    d = Diagram()
    d.add("ball", Ball())
    errors, steps = [], []
    for dt in (1e-3, 1e-4):
        res = simulate(d, (0.0, 2.3), method="EM", dt=dt, noise=False)
        found = [ev.t for ev in res.events][:4]
        assert len(found) == 4
        errors.append(np.max(np.abs(np.array(found) - analytic)))
        steps.append(res.dt)
    # First order: the error shrinks with the step (by 8, the ratio of the steps taken), and stays
    # within a few steps' worth of the analytic times.
    assert errors[1] < 20 * steps[1] and errors[0] / errors[1] > 0.7 * steps[0] / steps[1]


def test_sample_hits_are_step_boundaries_and_the_loop_converges_to_the_hybrid_ode():
    # A discrete PI controller through a zero-order hold into a noisy plant; without the noise the
    # EM solution converges (first order) to the hybrid ODE run.
    d = Diagram()
    d.add("r", blocks.Constant(1.0))
    d.add("e", blocks.Sum("+-"))
    d.add("c", blocks.DiscretePID(2.0, 1.0, 0.0, 0.1))
    d.add("zoh", blocks.ZeroOrderHold(0.1))
    d.add("p", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.add("n", blocks.Noise(0.1, 0.2))
    d.add("sum", blocks.Sum("++"))
    for a, b in [("r.y", "e.u0"), ("sum.y", "e.u1"), ("e.y", "c.u"), ("c.y", "zoh.u"), ("zoh.y", "p.u"),
                 ("p.y", "sum.u0"), ("n.y", "sum.u1")]:
        d.connect(a, b)
    t_eval = np.linspace(0.0, 2.0, 21)
    ode = simulate(d, (0.0, 2.0), method="RK45", rtol=1e-11, atol=1e-13, t_eval=t_eval)
    errors, steps = [], []
    for dt in (4e-3, 5e-4):
        sde = simulate(d, (0.0, 2.0), method="EM", dt=dt, noise=False, t_eval=t_eval)
        steps.append(sde.dt)
        assert sde.status == "success"
        errors.append(np.max(np.abs(sde.signal("p.y")[0] - ode.signal("p.y")[0])))
        # The held output is constant between hits and equals the controller's output at its hit.
        assert sde.held is not None
        np.testing.assert_array_equal(sde.signal("zoh.y")[0], sde.signal("c.y")[0])
    # First order (EM on a smooth field between hits): the error falls with the step, 8 times here,
    # and is below one step.
    assert errors[1] < steps[1] and 0.6 * steps[0] / steps[1] < errors[0] / errors[1] < 1.6 * steps[0] / steps[1]
    noisy = simulate(d, (0.0, 2.0), method="SRA1", n_paths=8, seed=2, t_eval=t_eval)
    assert noisy.status == "success"
    held = noisy.signal("zoh.y")[0]            # (n_t, n_paths): piecewise constant, from the hits
    assert np.all(np.isfinite(held)) and np.unique(held[:, 0]).size <= 21


@pytest.mark.parametrize("method", ["EM", "Milstein", "SRA1"])
def test_every_sde_method_runs_a_terminal_event(method):
    res = simulate(first_passage_diagram(mu=2.0), (0.0, 10.0), method=method, dt=1e-3, n_paths=20, seed=1)
    assert res.status == "terminated" and len(res.events) == 20
    assert all(0.0 < e.t < 10.0 for e in res.events)


def test_events_of_an_ensemble_are_in_time_order_and_repeat_with_the_seed():
    a = simulate(first_passage_diagram(), (0.0, 20.0), method="EM", dt=1e-3, n_paths=30, seed=4)
    b = simulate(first_passage_diagram(), (0.0, 20.0), method="EM", dt=1e-3, n_paths=30, seed=4)
    assert [e.t for e in a.events] == sorted(e.t for e in a.events)
    assert [(e.t, e.index) for e in a.events] == [(e.t, e.index) for e in b.events]


def test_tstops_on_a_diagram_without_hybrid_blocks_change_no_path():
    # tstops alone make the run stop there; 0.5 lies on the Brownian grid, so the path is the same.
    d = Diagram()
    d.add("n", blocks.Noise(0.1, 0.2))
    d.add("i", blocks.Integrator())
    d.connect("n.y", "i.u")
    # Both on the plain plan: the hybrid loop evaluates block by block, while a run without instants
    # takes the fused plan, whose matrix product (-1/tau) x rounds differently from Noise's -x / tau.
    system = compile(d).with_backend("plain")
    plain = simulate(system, (0.0, 1.0), method="EM", dt=1e-3, seed=1)
    stopped = simulate(system, (0.0, 1.0), method="EM", dt=1e-3, seed=1, tstops=[0.5])
    assert stopped.status == "success" and stopped.events == []
    np.testing.assert_array_equal(stopped.x[:, -1], plain.x[:, -1])


# -- every path on its own steps: path k of a hybrid ensemble is that path run alone ----------------
def relay_loop():
    """set point 0.5 - sensor -> Relay(±0.1, ±1) -> lag 1/(s + 1) -> noisy Sensor(0.05, σ = 0.3) -> back."""
    d = Diagram()
    d.add("setpoint", blocks.Constant(0.5))
    d.add("error", blocks.Sum("+-"))
    d.add("relay", blocks.Relay(on_threshold=0.1, off_threshold=-0.1, on_value=1.0, off_value=-1.0))
    d.add("plant", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.add("sensor", blocks.Sensor(0.05, noise=0.3))
    for a, b in [("setpoint.y", "error.u0"), ("sensor.y", "error.u1"), ("error.y", "relay.u"),
                 ("relay.y", "plant.u"), ("plant.y", "sensor.u")]:
        d.connect(a, b)
    return compile(d)


def held_loop():
    """1 - sensor -> ZeroOrderHold(0.05) -> lag 1/(s + 1) -> noisy Sensor(0.05, σ = 0.3) -> back."""
    d = Diagram()
    d.add("r", blocks.Constant(1.0))
    d.add("e", blocks.Sum("+-"))
    d.add("zoh", blocks.ZeroOrderHold(0.05))
    d.add("plant", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.add("sensor", blocks.Sensor(0.05, noise=0.3))
    for a, b in [("r.y", "e.u0"), ("sensor.y", "e.u1"), ("e.y", "zoh.u"), ("zoh.y", "plant.u"),
                 ("plant.y", "sensor.u")]:
        d.connect(a, b)
    return compile(d)


def _events_of(res, k):
    return [(e.t, e.name) for e in res.events if (e.index or 0) == k]


@pytest.mark.parametrize("loop", [relay_loop, held_loop])
def test_path_k_of_an_adaptive_hybrid_ensemble_is_that_path_run_alone(loop):
    # The reference loop gives every path its own steps, cut at the instants it reaches, and its own
    # events on them (docs/hybrid.md, "Batches, ensembles and SDEs"): path k of the ensemble is the
    # run of path k alone, bit for bit, events and held outputs included.
    system, span = loop(), (0.0, 1.2)
    options = {"method": "SRA1", "seed": 7, "t_eval": np.linspace(*span, 25), "backend": "python"}
    ensemble = simulate(system, span, n_paths=4, **options)
    assert ensemble.status == "success" and ensemble.backend == "python"
    steps = np.asarray(ensemble.steps_per_column).ravel()
    assert len(set(steps.tolist())) > 1                      # the paths' steps differ
    for k in (0, 3):
        alone = simulate(system, span, n_paths=1, first_path=k, **options)
        np.testing.assert_array_equal(alone.x, ensemble.x[..., k])
        np.testing.assert_array_equal(alone.held, ensemble.held[..., k])
        assert _events_of(alone, 0) == _events_of(ensemble, k)
        assert alone.n_steps == steps[k]
    if loop is relay_loop:
        assert any(_events_of(ensemble, k) for k in range(4))
