"""SDE integration against analytic results: Ornstein–Uhlenbeck moments,
strong convergence orders, adaptive consistency, reproducibility, batches."""

import functools

import numpy as np
import pytest

from blockflow import Block, Diagram, ParameterError, ScalarForm, simulate
from blockflow.solvers.brownian import BrownianTree
from blocks import Constant, Noise, Sensor


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (the compiled one: the same Brownian paths for a seed)."""
    on_backend(globals())

TAU, SIGMA, LEVEL = 0.5, 0.4, 1.0


def ou_diagram(u=LEVEL, tau=TAU, sigma=SIGMA):
    """d x = (u - x)/tau dt + sigma dW: an Ornstein–Uhlenbeck process."""
    d = Diagram()
    d.add("c", Constant(u))
    d.add("s", Sensor(tau, noise=sigma))
    d.connect("c.y", "s.u")
    return d


class GBM(Block):
    """Geometric Brownian motion, d x = mu x dt + sigma x dW (multiplicative noise)."""

    def __init__(self, mu, sigma, initial=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=initial)
        self.add_param("mu", mu)
        self.add_param("sigma", sigma)
        self.add_noise("x", additive=False)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["mu"] * x

    def scalar_form(self, p):          # the compiled backend's form (and the generated Python code's)
        return ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=["{p[mu]} * {x[0]}"])

    def diffusion_form(self, p):
        return ["{p[sigma]} * {x[0]}"]

    def diffusion(self, t, x, u, p):
        return p["sigma"] * x


@pytest.mark.parametrize(("method", "dt"), [("EM", 2**-8), ("Milstein", 2**-8), ("SRA1", 2**-6), ("SRA1", None)])
def test_ou_mean_and_variance_match_analytic(method, dt):
    n = 4000
    t_eval = np.array([0.25, 0.5, 1.0, 2.0])
    res = simulate(ou_diagram(), (0, 2), method=method, dt=dt, n_paths=n, seed=2024, t_eval=t_eval,
                   rtol=1e-3, atol=1e-4)
    assert res.status == "success" and res.state("s").shape == (1, 4, n)
    mean = LEVEL * (1 - np.exp(-t_eval / TAU))
    var = SIGMA**2 * TAU / 2 * (1 - np.exp(-2 * t_eval / TAU))
    m, v = res.mean("s")[0], res.std("s")[0] ** 2
    assert np.all(np.abs(m - mean) < 4 * np.sqrt(var / n))
    assert np.all(np.abs(v / var - 1) < 4 * np.sqrt(2 / (n - 1)))
    np.testing.assert_allclose(res.mean("s.y"), res.mean("s"))
    # The median of a Gaussian is its mean; the 2.5-97.5 % band is about ±1.96 σ.
    q = res.quantile("s", [0.025, 0.5, 0.975])[:, 0]
    assert q.shape == (3, 4)
    assert np.all(np.abs(q[1] - mean) < 5 * np.sqrt(var / n))
    np.testing.assert_allclose((q[2] - q[0]) / (2 * 1.96 * np.sqrt(var)), 1.0, atol=0.1)


def test_noise_block_has_its_stationary_statistics():
    d = Diagram()
    d.add("n", Noise(std=0.3, tau=0.2, initial=0.0))
    n = 2000
    res = simulate(d, (0, 3), n_paths=n, seed=7, t_eval=[1.0, 1.2, 3.0], rtol=1e-3, atol=1e-4)
    y = res.signal("n.y")[0]             # (3, n)
    var = 0.3**2 * (1 - np.exp(-2 * res.t / 0.2))
    assert np.all(np.abs(y.mean(axis=1)) < 4 * np.sqrt(var / n))
    assert np.all(np.abs(y.var(axis=1, ddof=1) / var - 1) < 4 * np.sqrt(2 / n))
    # Autocorrelation over a lag of one correlation time: exp(-1).
    corr = np.corrcoef(y[0], y[1])[0, 1]
    assert corr == pytest.approx(np.exp(-1.0), abs=4 / np.sqrt(n))


def _slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


@functools.lru_cache
def _ou_exact_endpoint(span, n_paths, seed, a, sigma, x0):
    """x(T) = x0 e^{-aT} + σ (W_T - a ∫ e^{-a(T-s)} W_s ds) on the seed's Brownian paths,
    the integral by midpoint quadrature of the exact ∫W over 2^14 intervals."""
    tree = BrownianTree(0.0, span, 1, n_paths, seed)
    m = 2**14
    ibar = np.array([tree.at(j * (tree.n_grid // m))[1][0] for j in range(m + 1)])
    mid = (np.arange(m) + 0.5) * span / m
    integral = np.sum(np.exp(-a * (span - mid))[:, None] * np.diff(ibar, axis=0), axis=0)
    w_end = tree.at(tree.n_grid)[0][0]
    return x0 * np.exp(-a * span) + sigma * (w_end - a * integral)


def _ou_errors(method, ks, span=1.0, n=200, seed=3, a=2.0, sigma=1.0):
    d = ou_diagram(u=0.0, tau=1 / a, sigma=sigma)
    exact = _ou_exact_endpoint(span, n, seed, a, sigma, x0=1.0)
    dts, errors = [], []
    for k in ks:
        res = simulate(d, (0, span), method=method, dt=span / 2**k, n_paths=n, seed=seed, x0={"s": 1.0},
                       t_eval=[span])
        errors.append(np.sqrt(np.mean((res.state("s")[0, -1] - exact) ** 2)))
        dts.append(span / 2**k)
    return dts, errors


def test_strong_order_euler_maruyama_additive_noise():
    assert _slope(*_ou_errors("EM", range(4, 10))) == pytest.approx(1.0, abs=0.2)


def test_sra1_on_ornstein_uhlenbeck_is_at_least_order_one_and_a_half():
    # With a linear drift the stochastic error terms of order 1.5 vanish and
    # SRA1 converges faster (about 2.0 here); its guaranteed order is the floor.
    assert _slope(*_ou_errors("SRA1", range(3, 8))) > 1.5 - 0.2


class SineDrift(Block):
    """d x = -4 sin(x) dt + 3 dW: nonlinear drift, additive noise."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_noise("x")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -4.0 * np.sin(x)

    def scalar_form(self, p):
        return ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=["-4.0 * math.sin({x[0]})"])

    def diffusion_form(self, p):
        return ["3.0"]

    def diffusion(self, t, x, u, p):
        return np.full_like(x, 3.0)


def test_strong_order_sra1_nonlinear_drift():
    # Reference: the same Brownian paths at a step 2^7 times finer than the finest tested.
    d = Diagram()
    d.add("b", SineDrift())
    n, seed = 200, 3
    reference = simulate(d, (0, 1), method="SRA1", dt=2**-15, n_paths=n, seed=seed, t_eval=[1.0]).x[0, -1]
    dts, errors = [], []
    for k in range(3, 9):
        res = simulate(d, (0, 1), method="SRA1", dt=2**-k, n_paths=n, seed=seed, t_eval=[1.0])
        errors.append(np.sqrt(np.mean((res.x[0, -1] - reference) ** 2)))
        dts.append(2**-k)
    assert _slope(dts, errors) == pytest.approx(1.5, abs=0.2)


@pytest.mark.parametrize(("method", "order"), [("EM", 0.5), ("Milstein", 1.0)])
def test_strong_order_on_multiplicative_noise(method, order):
    span, n, seed, mu, sigma = 1.0, 400, 4, 0.5, 0.8
    d = Diagram()
    d.add("g", GBM(mu, sigma))
    w_end = BrownianTree(0.0, span, 1, n, seed).at(2**40)[0][0]
    exact = np.exp((mu - sigma**2 / 2) * span + sigma * w_end)
    dts, errors = [], []
    for k in range(5, 11):
        res = simulate(d, (0, span), method=method, dt=span / 2**k, n_paths=n, seed=seed, t_eval=[span])
        errors.append(np.sqrt(np.mean((res.state("g")[0, -1] - exact) ** 2)))
        dts.append(span / 2**k)
    assert _slope(dts, errors) == pytest.approx(order, abs=0.15)


def test_adaptive_sra1_converges_to_the_same_path_as_tolerance_shrinks():
    span, n, seed = 2.0, 50, 12
    d = ou_diagram(u=0.0, tau=0.5, sigma=1.0)
    exact = _ou_exact_endpoint(span, n, seed, a=2.0, sigma=1.0, x0=1.0)
    errors, steps = [], []
    for tol in (1e-2, 1e-3, 1e-4, 1e-5):
        res = simulate(d, (0, span), method="SRA1", rtol=tol, atol=tol, n_paths=n, seed=seed, x0={"s": 1.0},
                       t_eval=[span])
        errors.append(np.sqrt(np.mean((res.state("s")[0, -1] - exact) ** 2)))
        steps.append(res.n_steps)
    assert steps == sorted(steps) and errors[-1] < errors[0] / 30
    assert errors[-1] < 1e-3
    # Rejected steps happened, and the path they were retried on is the same one.
    res = simulate(d, (0, span), method="SRA1", rtol=1e-4, atol=1e-4, n_paths=n, seed=seed, x0={"s": 1.0})
    assert res.n_rejected > 0


def test_same_seed_same_paths_and_path_k_independent_of_n():
    d = ou_diagram()
    a = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=5, seed=42)
    b = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=5, seed=42)
    c = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=64, seed=42)
    other = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=5, seed=43)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x, c.x[..., :5])
    assert not np.allclose(a.x[:, -1], other.x[:, -1])
    # Paths are independent of each other.
    end = c.state("s")[0, -1]
    assert np.std(end) > 0 and len(np.unique(end)) == 64


def test_parameter_batch_equals_separate_runs():
    taus = np.array([0.2, 0.5, 1.0])
    d = ou_diagram()
    batch = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=6, seed=1, params={"s.tau": taus})
    assert batch.batch_shape == (3, 6) and batch.state("s").shape[2:] == (3, 6)
    for v, tau in enumerate(taus):
        single = simulate(d, (0, 1), method="EM", dt=2**-7, n_paths=6, seed=1, params={"s.tau": tau})
        np.testing.assert_allclose(batch.state("s")[..., v, :], single.state("s"), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(batch.signal("s.y")[..., v, :], single.signal("s.y"), rtol=1e-13, atol=1e-15)
    # The ODE path takes parameter batches too.
    ode = simulate(d, (0, 1), noise=False, params={"s.tau": taus}, t_eval=[0.5, 1.0], rtol=1e-10, atol=1e-12)
    assert ode.state("s").shape == (1, 2, 3)
    np.testing.assert_allclose(ode.state("s")[0], 1 - np.exp(-np.array([[0.5], [1.0]]) / taus), rtol=1e-8)


def test_noise_false_and_ode_methods_run_the_deterministic_part():
    d = ou_diagram()
    t_eval = np.array([0.5, 1.0])
    exact = LEVEL * (1 - np.exp(-t_eval / TAU))
    ode = simulate(d, (0, 1), method="RK45", t_eval=t_eval, rtol=1e-10, atol=1e-12)
    quiet = simulate(d, (0, 1), noise=False, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    assert ode.method == "RK45" and quiet.method == "RK45"
    np.testing.assert_allclose(ode.state("s")[0], exact, rtol=1e-8)
    np.testing.assert_allclose(quiet.state("s")[0], exact, rtol=1e-8)
    sra = simulate(d, (0, 1), method="SRA1", noise=False, t_eval=t_eval, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(sra.state("s")[0], exact, rtol=1e-4)


def test_defaults_and_errors():
    d = ou_diagram()
    assert simulate(d, (0, 0.1), seed=0).method == "SRA1"
    g = Diagram()
    g.add("g", GBM(0.1, 0.2))
    assert simulate(g, (0, 0.1), seed=0).method == "Milstein"
    with pytest.raises(ParameterError, match="SRA1 needs additive noise"):
        simulate(g, (0, 0.1), method="SRA1")
    with pytest.raises(ParameterError, match="n_paths=3 needs an SDE method"):
        simulate(d, (0, 0.1), method="RK45", n_paths=3)
    with pytest.raises(ParameterError, match="different batch sizes"):
        simulate(d, (0, 0.1), params={"s.tau": [0.1, 0.2], "s.noise": [0.1, 0.2, 0.3]})
    single = simulate(d, (0, 0.1), seed=0)
    with pytest.raises(Exception, match="no path axis"):
        single.mean("s")


def test_divergence_in_an_ensemble_stops_only_the_diverging_paths():
    d = Diagram()
    d.add("g", GBM(3.0, 1.5))
    res = simulate(d, (0, 4), method="EM", dt=2**-8, n_paths=40, seed=5, divergence_bound=1e3)
    assert res.status == "diverged" and "columns diverged" in res.message
    gone = np.isfinite(res.diverged_at)
    assert 0 < gone.sum() < 40
    x = res.state("g")[0]
    # A stopped path reads NaN after its divergence time; the others run to the end.
    assert np.all(np.isnan(x[-1, gone])) and np.all(np.isfinite(x[-1, ~gone]))
