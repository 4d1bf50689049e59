"""A batch of initial states alone is a batch (issue 19, item 8).

``x0`` with a trailing axis of B columns runs B variants, with or without a
parameter batch of the same B; every column equals the run from that
initial state alone (the reference: separate runs, and for the bouncing
ball its analytic impact times).
"""

import numpy as np
import pytest

from blockflow import Block, Diagram, ParameterError, ScalarForm, simulate
from blocks import Constant, Gain, Integrator, Sensor, Sum
from examples.bouncing_ball import Ball, analytic_impacts

T_EVAL = np.linspace(0.0, 5.0, 51)


class VanDerPol(Block):
    """x0' = x1, x1' = mu (1 - x0²) x1 - x0: a nonlinear ODE whose steps depend on where it starts."""

    def __init__(self, mu=1.5):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 2, initial=[2.0, 0.0])
        self.add_param("mu", mu)

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], p["mu"] * (1 - x[0] ** 2) * x[1] - x[0]])

    def scalar_form(self, p):          # for backend="numba"
        return ScalarForm(outputs={"y": ["{x[0]}"]},
                          derivs=["{x[1]}", "{p[mu]} * (1 - {x[0]} * {x[0]}) * {x[1]} - {x[0]}"])


def oscillator() -> Diagram:
    d = Diagram()
    d.add("vdp", VanDerPol())
    return d


#: Four initial states, one per column: (x0, x1).
STARTS = np.array([[2.0, 0.5, -1.0, 3.0],
                   [0.0, 1.0, 0.3, -2.0]])


@pytest.mark.parametrize("backend", ["python", "numba", "auto"])
@pytest.mark.parametrize("method", ["RK45", "DOP853"])
def test_an_ode_batch_of_initial_states_equals_separate_runs(method, backend):
    if backend != "python":
        pytest.importorskip("numba")
    res = simulate(oscillator(), (0, 5), x0={"vdp": STARTS}, t_eval=T_EVAL, method=method, backend=backend)
    assert res.status == "success"
    assert res.batch_shape == (4,)
    assert res.x.shape == (2, T_EVAL.size, 4)
    for v in range(4):
        alone = simulate(oscillator(), (0, 5), x0=STARTS[:, v], t_eval=T_EVAL, method=method)
        # Each column on its own steps: the same steps as the run alone, so the same numbers to rounding.
        np.testing.assert_allclose(res.x[..., v], alone.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(res.signal("vdp.y")[..., v], alone.signal("vdp.y"), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("method", ["BDF", "LSODA"])
def test_an_implicit_method_steps_the_batch_together_within_its_tolerance(method):
    # These step a batch as one ODE (shared steps, see simulate's lockstep): each column is then a run
    # at the same rtol on other steps, so it agrees with the run alone to the integration error. Both are
    # compared at rtol 1e-9 with a tight DOP853 run: 1e-6 of the state's scale is a thousand times
    # that tolerance and a million times below a wrong column (an initial state of another variant).
    res = simulate(oscillator(), (0, 5), x0={"vdp": STARTS}, t_eval=T_EVAL, method=method, rtol=1e-9,
                   atol=1e-11)
    assert res.status == "success"
    for v in range(4):
        ref = simulate(oscillator(), (0, 5), x0=STARTS[:, v], t_eval=T_EVAL, method="DOP853", rtol=1e-12,
                       atol=1e-14)
        alone = simulate(oscillator(), (0, 5), x0=STARTS[:, v], t_eval=T_EVAL, method=method, rtol=1e-9,
                         atol=1e-11)
        scale = np.max(np.abs(ref.x))
        assert np.max(np.abs(res.x[..., v] - ref.x)) < 1e-6 * scale
        assert np.max(np.abs(alone.x - ref.x)) < 1e-6 * scale


def test_with_a_parameter_batch_of_the_same_size_each_column_has_its_own_pair():
    mu = np.array([0.5, 1.0, 1.5, 2.0])
    res = simulate(oscillator(), (0, 5), x0={"vdp": STARTS}, params={"vdp.mu": mu}, t_eval=T_EVAL)
    for v in range(4):
        alone = simulate(oscillator(), (0, 5), x0=STARTS[:, v], params={"vdp.mu": mu[v]}, t_eval=T_EVAL)
        np.testing.assert_allclose(res.x[..., v], alone.x, rtol=1e-12, atol=1e-12)


def test_a_batch_of_initial_states_of_another_size_than_the_parameter_batch_is_refused():
    with pytest.raises(ParameterError, match=r"batch of 3 initial states.*batch of 4 variants") as e:
        simulate(oscillator(), (0, 1), x0={"vdp": STARTS[:, :3]}, params={"vdp.mu": np.linspace(1, 2, 4)})
    assert e.value.name == "x0['vdp']"
    with pytest.raises(ParameterError, match=r"batch of 3 initial states.*batch of 4 variants"):
        simulate(oscillator(), (0, 1), x0=STARTS[:, :3], params={"vdp.mu": np.linspace(1, 2, 4)})


def chain() -> Diagram:
    """Two integrators in a loop, x1' = -x2, x2' = x1 - x2: only one of them is batched below."""
    d = Diagram()
    d.add("a", Integrator(initial=1.0))
    d.add("b", Integrator())
    d.add("neg", Gain(-1.0))
    d.add("diff", Sum("+-"))
    d.connect("b.y", "neg.u")
    d.connect("neg.y", "a.u")
    d.connect("a.y", "diff.u0")
    d.connect("b.y", "diff.u1")
    d.connect("diff.y", "b.u")
    return d


def test_x0_of_several_blocks_with_one_batched_shares_the_others_value():
    heights = np.array([[0.5, 1.0, 2.0]])
    res = simulate(chain(), (0, 3), x0={"a": heights, "b": 0.25}, t_eval=[0.0, 1.5, 3.0])
    assert res.batch_shape == (3,)
    np.testing.assert_array_equal(res.state("b")[0, 0], [0.25, 0.25, 0.25])
    for v in range(3):
        alone = simulate(chain(), (0, 3), x0={"a": heights[0, v], "b": 0.25}, t_eval=[0.0, 1.5, 3.0])
        np.testing.assert_allclose(res.x[..., v], alone.x, rtol=1e-12, atol=1e-12)
    with pytest.raises(ParameterError, match=r"x0\['b'\].*batch of 2 initial states.*x0\['a'\] has 3") as e:
        simulate(chain(), (0, 3), x0={"a": heights, "b": [[0.0, 1.0]]})
    assert e.value.name == "x0['b']"


def noisy_lag() -> Diagram:
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("sensor", Sensor(tau=0.5, noise=0.3))
    d.connect("r.y", "sensor.u")
    return d


@pytest.mark.parametrize("backend", ["python", "numba"])
@pytest.mark.parametrize("method", ["EM", "SRA1"])
def test_an_sde_batch_of_initial_states_runs_every_path_from_each(method, backend):
    if backend == "numba":
        pytest.importorskip("numba")
    starts = np.array([[-1.0, 0.0, 2.0]])
    res = simulate(noisy_lag(), (0, 2), x0={"sensor": starts}, n_paths=4, seed=7, method=method,
                   t_eval=np.linspace(0, 2, 21), backend=backend)
    assert res.status == "success"
    assert res.batch_shape == (3, 4)
    for v in range(3):
        alone = simulate(noisy_lag(), (0, 2), x0=starts[0, v], n_paths=4, seed=7, method=method,
                         t_eval=np.linspace(0, 2, 21), backend=backend)
        # Column v * n_paths + k is path k from start v: the same Brownian path as path k of the run alone.
        np.testing.assert_allclose(res.x[:, :, v, :], alone.x, rtol=1e-12, atol=1e-12)
    # The paths of one start differ, the starts of one path differ.
    assert np.ptp(res.x[0, -1, 0, :]) > 0 and np.all(np.ptp(res.x[0, 0, :, :], axis=0) == 3.0)


def test_a_bouncing_ball_dropped_from_several_heights_bounces_in_each_column():
    heights = np.array([1.0, 2.0, 0.5])
    d = Diagram()
    d.add("ball", Ball())
    options = dict(rtol=1e-10, atol=1e-12, t_eval=np.linspace(0, 2.5, 26))
    res = simulate(d, (0, 2.5), x0={"ball": np.stack([heights, np.zeros(3)])}, **options)
    assert res.status == "success"
    assert res.batch_shape == (3,)
    for v, h0 in enumerate(heights):
        impacts = np.array([ev.t for ev in res.events if ev.index == v])
        exact = analytic_impacts(20, h0=h0)
        exact = exact[exact < 2.5]
        assert impacts.size == exact.size > 1
        np.testing.assert_allclose(impacts, exact, rtol=0, atol=1e-8)
        alone = simulate(d, (0, 2.5), x0=[h0, 0.0], **options)
        np.testing.assert_allclose([ev.t for ev in alone.events], impacts, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.x[..., v], alone.x, rtol=1e-9, atol=1e-12)


def test_on_an_executor_the_batch_of_initial_states_is_chunked_like_a_parameter_batch():
    import concurrent.futures as cf

    local = simulate(oscillator(), (0, 5), x0={"vdp": STARTS}, t_eval=T_EVAL)
    with cf.ThreadPoolExecutor(2) as pool:
        spread = simulate(oscillator(), (0, 5), x0={"vdp": STARTS}, t_eval=T_EVAL, executor=pool, chunk_size=1)
    assert spread.batch_shape == (4,)
    np.testing.assert_allclose(spread.x, local.x, rtol=1e-12, atol=1e-12)


def test_a_system_made_a_batch_keeps_its_size_through_parameter_overrides():
    from blockflow import compile

    batch = compile(oscillator()).with_batch(4)
    assert batch.with_params({"vdp.mu": 2.0}).param_batch == 4
    assert batch.with_params({"vdp.mu": np.linspace(1, 2, 4)}).param_batch == 4
    with pytest.raises(ParameterError, match=r"different batch sizes \[3, 4\]"):
        batch.with_params({"vdp.mu": np.linspace(1, 2, 3)})
    with pytest.raises(ParameterError, match="a batch of 3 variants asked of a parameter batch of 4"):
        batch.with_batch(3)
