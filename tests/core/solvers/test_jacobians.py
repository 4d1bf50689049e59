"""BDF, Radau and LSODA take the exact Jacobian (solvers/jacobians.py)."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from blockflow import Block, Diagram, compile, simulate
from blockflow.solvers.jacobians import jacobian_options
from blocks import Constant, Gain, Integrator, Sum


class VanDerPol(Block):
    """x'' = mu (1 - x²) x' - x: stiff for large mu."""

    def __init__(self, mu=50.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 2, initial=[2.0, 0.0])
        self.add_param("mu", mu)

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], p["mu"] * (1.0 - x[0] * x[0]) * x[1] - x[0]])


class Branchy(Block):
    """A lag whose derivative has a Python ``if`` on a value: does not trace."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)

    def deriv(self, t, x, u, p):
        if x[0] > 0:
            return -2.0 * x
        return -3.0 * x

    def output(self, t, x, u, p):
        return {"y": x}


class Clamp(Block):
    """y = u inside [-1, 1], the bound outside: a mode m in {-1, 0, 1} (a discrete state) toggled by events."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=("u",))
        self.add_discrete_state("m", 1, initial=0.0)
        self.add_event("upper")
        self.add_event("lower")

    def output(self, t, x, u, p):
        return {"y": np.where(x > 0.5, 1.0, np.where(x < -0.5, -1.0, u["u"]))}

    def guards(self, t, x, u, p):
        return {"upper": u["u"][0] - 1.0, "lower": u["u"][0] + 1.0}

    def on_event(self, t, x, u, p, name):
        if name == "upper":                  # name is static: a Python if on it traces
            return np.where(x > 0.5, 0.0, 1.0)
        return np.where(x < -0.5, 0.0, -1.0)

    def on_restart(self, t, x, u, p):
        v = u["u"]
        return np.where(v > 1.0, 1.0, np.where(v < -1.0, -1.0, x * 0.0))


def vdp_diagram(mu=50.0):
    d = Diagram()
    d.add("vdp", VanDerPol(mu))
    return d


def vdp_reference(mu, t):
    def rhs(_, z):
        return [z[1], mu * (1 - z[0] ** 2) * z[1] - z[0]]
    return solve_ivp(rhs, (0, t[-1]), [2.0, 0.0], method="Radau", rtol=1e-12, atol=1e-12, t_eval=t).y


@pytest.mark.parametrize("method", ["BDF", "Radau", "LSODA"])
def test_exact_jacobian_is_given_and_the_run_is_right(method):
    system = compile(vdp_diagram())
    if method == "LSODA":
        # Two states: LSODA's own differences are cheaper than the assembly, so it gets none here (it does
        # above DENSE_UP_TO states, see test_large_systems_get_sparse_matrices).
        assert jacobian_options(system, method) == {}
    options = jacobian_options(system, "BDF" if method == "LSODA" else method)
    assert callable(options["jac"]) and "jac_sparsity" not in options
    J = options["jac"](0.0, np.array([2.0, 1.0]))
    assert isinstance(J, np.ndarray)                 # two states: dense
    np.testing.assert_array_equal(J, [[0.0, 1.0], [-2 * 50.0 * 2.0 * 1.0 - 1.0, 50.0 * (1 - 4.0)]])
    t = np.linspace(0, 3, 31)
    res = simulate(vdp_diagram(), (0, 3), method=method, rtol=1e-9, atol=1e-11, t_eval=t)
    assert res.status == "success"
    np.testing.assert_allclose(res.state("vdp.x"), vdp_reference(50.0, t), rtol=1e-5, atol=1e-6)


def test_a_linear_diagram_gets_one_constant_matrix():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("i", Integrator())
    d.add("g", Gain(-1e4))
    d.add("s", Sum("++"))
    d.connect("c.y", "s.u0")
    d.connect("g.y", "s.u1")
    d.connect("s.y", "i.u")
    d.connect("i.y", "g.u")
    system = compile(d)
    assert np.array_equal(jacobian_options(system, "BDF")["jac"], [[-1e4]])
    assert jacobian_options(system, "LSODA")["jac"](0.0, None).tolist() == [[-1e4]]
    res = simulate(d, (0, 1), method="BDF", rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.state("i.x")[0, -1], 1e-4, rtol=1e-8)


def test_a_block_that_does_not_trace_keeps_the_difference_path():
    d = Diagram()
    d.add("b", Branchy())
    system = compile(d)
    assert system.jacobian_kind == "differences"
    assert set(jacobian_options(system, "BDF")) == {"jac_sparsity"}
    assert jacobian_options(system, "LSODA") == {}
    res = simulate(d, (0, 1), method="Radau", rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.state("b.x")[0, -1], np.exp(-2.0), rtol=1e-8)


def test_a_batch_gets_its_block_diagonal_jacobian():
    mus = np.array([10.0, 20.0, 30.0])
    system = compile(vdp_diagram()).with_params({"vdp.mu": mus})
    J = jacobian_options(system, "BDF", batch=3)["jac"](0.0, np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0]))
    # State i of variant b is element 3 i + b: d x0'/d x1 = 1, d x1'/d x0 = -2 mu x0 x1 - 1 at (2, 1).
    np.testing.assert_array_equal(np.diag(J, 3), np.ones(3))
    np.testing.assert_array_equal(np.diag(J, -3), -4.0 * mus - 1.0)
    np.testing.assert_array_equal(np.diag(J), np.r_[np.zeros(3), mus * (1 - 4.0)])
    assert jacobian_options(system, "RK45") == {}
    t = np.linspace(0, 2, 11)
    res = simulate(vdp_diagram(), (0, 2), method="BDF", rtol=1e-9, atol=1e-11, t_eval=t, params={"vdp.mu": mus})
    assert res.status == "success"
    for b, mu in enumerate(mus):
        np.testing.assert_allclose(np.asarray(res.x)[:, :, b], vdp_reference(mu, t), rtol=1e-5, atol=1e-6)


def test_large_systems_get_sparse_matrices():
    from blockflow.runtime.jacobian import DENSE_UP_TO

    d = Diagram()
    for i in range(DENSE_UP_TO + 1):
        d.add(f"v{i}", VanDerPol(1.0 + i))
    system = compile(d)
    J = jacobian_options(system, "Radau")["jac"](0.0, system.x0)
    assert sp.issparse(J) and J.nnz == 3 * (DENSE_UP_TO + 1)
    assert isinstance(jacobian_options(system, "LSODA")["jac"](0.0, system.x0), np.ndarray)


def test_hybrid_run_with_the_exact_jacobian_of_its_continuous_part():
    """A saturated loop (the clamp's mode is a discrete state) under BDF against DOP853 at tight tolerance."""
    def diagram():
        d = Diagram()
        d.add("c", Constant(3.0))
        d.add("s", Sum("+-"))
        d.add("sat", Clamp())
        d.add("i", Integrator())
        d.add("g", Gain(20.0))
        d.connect("c.y", "s.u0")
        d.connect("i.y", "s.u1")
        d.connect("s.y", "g.u")
        d.connect("g.y", "sat.u")
        d.connect("sat.y", "i.u")
        return d
    system = compile(diagram())
    assert system.hybrid is not None and system.jacobian_kind == "exact"
    cont = system.hybrid.continuous
    x = np.array([0.0, 2.0])                  # mode 0 (inside): i' = 20 (3 - i)
    jac = jacobian_options(system, "BDF", cont=cont, full=lambda y: np.r_[x[0], y])["jac"]
    assert jac(0.0, np.array([2.0])).tolist() == [[-20.0]]
    x = np.array([1.0, 2.0])                  # mode +1 (saturated): i' = 1
    assert jac(0.0, np.array([2.0])).tolist() == [[0.0]]
    t = np.linspace(0, 4, 41)
    bdf = simulate(diagram(), (0, 4), method="BDF", rtol=1e-9, atol=1e-11, t_eval=t)
    rk = simulate(diagram(), (0, 4), method="DOP853", rtol=1e-11, atol=1e-13, t_eval=t)
    assert bdf.status == rk.status == "success"
    np.testing.assert_allclose(bdf.state("i.x"), rk.state("i.x"), rtol=1e-6, atol=1e-7)


class Tank(Block):
    """h' = (q - sqrt(2 g max(h, 0))) / A: the derivative is infinite at h = 0."""

    def __init__(self):
        super().__init__()
        self.add_input("q", 1)
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 1, initial=0.0)

    def output(self, t, x, u, p):
        return {"h": x}

    def deriv(self, t, x, u, p):
        return (u["q"] - np.sqrt(19.62 * np.maximum(x, 0.0))) / 2.0


@pytest.mark.parametrize("method", ["BDF", "Radau"])
def test_an_infinite_derivative_where_the_jacobian_is_taken_does_not_stop_the_run(method):
    d = Diagram()
    d.add("q", Constant(0.5))
    d.add("tank", Tank())
    d.connect("q.y", "tank.q")
    system = compile(d)
    assert not np.all(np.isfinite(system.jacobian(0.0, system.x0)))          # d sqrt(h)/dh at h = 0
    assert np.all(np.isfinite(jacobian_options(system, method)["jac"](0.0, system.x0)))
    res = simulate(d, (0.0, 50.0), method=method, rtol=1e-8, atol=1e-10)
    assert res.status == "success"
    # Steady state: q = sqrt(2 g h), h = q^2 / (2 g); 50 s is many time constants.
    np.testing.assert_allclose(res.state("tank.x")[0, -1], 0.5**2 / 19.62, rtol=1e-4)
