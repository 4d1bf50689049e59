"""What an SDE run reports has the SDE's law: values between steps (at ``t_eval``) and first
crossings inside steps, against the exact law of ``dX = mu dt + sigma dW``.

The default method (adaptive SRA1) takes about ten steps over (0, 10) for this SDE (its local
error is zero), so nearly every ``t_eval`` time and every crossing lies inside a step: the values
between steps come from the Brownian bridge of the run's own paths, and a crossing is searched
for on it (issue 19, items 1 and 2)."""

import numpy as np
import pytest
from scipy import stats

from blockflow import Block, Diagram, simulate
from blockflow.solvers.brownian import BrownianTree
from blockflow.solvers.sde_crossings import EVENT_RESOLUTION

MU, SIGMA, LEVEL = 1.0, 0.5, 1.0


@pytest.fixture(autouse=True)
def both_backends(on_backend):
    """Every eval on both backends (the compiled one runs what it can, else the Python one)."""
    on_backend(globals())


class DriftedBrownian(Block):
    """dX = mu dt + sigma dW from 0; optionally the terminal event 'hit' where X rises through `level`."""

    def __init__(self, mu=MU, sigma=SIGMA, level=None):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, 0.0)
        self.add_noise("x")
        self.add_param("mu", mu)
        self.add_param("sigma", sigma)
        if level is not None:
            self.add_param("level", level)
            self.add_event("hit", direction=1, terminal=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["mu"] + 0.0 * x

    def diffusion(self, t, x, u, p):
        return p["sigma"] + 0.0 * x

    def guards(self, t, x, u, p):
        return {"hit": x[0] - p["level"]}

    def scalar_form(self, p):                 # the compiled backend's form
        from blockflow import ScalarForm
        return ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=["{p[mu]}"])

    def diffusion_form(self, p):
        return ["{p[sigma]}"]


def drifted(level=None):
    d = Diagram()
    d.add("bm", DriftedBrownian(level=level))
    return d


T_EVAL = np.array([0.5, 1.0, 3.3, 10.0])


@pytest.mark.parametrize(("method", "dt"), [("SRA1", None), ("EM", 0.25), ("Milstein", 0.25)])
def test_values_between_steps_have_the_law_of_the_sde(method, dt):
    # X_t ~ N(mu t, sigma^2 t); the line between far-apart nodes had 15-19 % too little variance.
    n = 4000
    te = T_EVAL if dt is None else np.array([0.1, 0.3, 3.3, 9.9])       # all inside fixed steps of 0.3125
    res = simulate(drifted(), (0, 10), method=method, dt=dt, n_paths=n, seed=1, t_eval=te)
    assert res.status == "success"
    x = res.state("bm")[0]
    mean, var = MU * te, SIGMA**2 * te
    assert np.all(np.abs(x.mean(axis=-1) - mean) < 4 * np.sqrt(var / n))
    assert np.all(np.abs(x.var(axis=-1, ddof=1) / var - 1) < 4 * np.sqrt(2 / (n - 1)))


def test_a_value_between_steps_is_the_exact_path_at_that_time():
    # For constant coefficients SRA1 is exact at its nodes, and between them the recorded value is
    # mu t + sigma W_t on the run's own Brownian path (the tree of the same seed, one path).
    te = np.linspace(0.0, 10.0, 37)
    res = simulate(drifted(), (0, 10), seed=5, t_eval=te)
    assert res.n_steps < 20                    # the steps are long: nearly every time is inside one
    tree = BrownianTree(0.0, 10.0, 1, 1, 5)
    w = np.array([tree.at(tree.index(t))[0][0, 0] for t in te])
    np.testing.assert_allclose(res.state("bm")[0], MU * te + SIGMA * w, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n_paths", [1, 300])
def test_recording_changes_no_step_and_no_path(n_paths):
    a = simulate(drifted(), (0, 10), n_paths=n_paths, seed=3, t_eval=[10.0])
    b = simulate(drifted(), (0, 10), n_paths=n_paths, seed=3, t_eval=np.linspace(0, 10, 101))
    np.testing.assert_array_equal(a.state("bm")[0, -1], b.state("bm")[0, -1])
    assert a.n_steps == b.n_steps and a.nfev == b.nfev


def test_a_chunk_of_paths_records_the_same_values_as_the_ensemble():
    whole = simulate(drifted(), (0, 10), n_paths=40, seed=9, t_eval=T_EVAL)
    part = simulate(drifted(), (0, 10), n_paths=10, seed=9, t_eval=T_EVAL, first_path=20)
    np.testing.assert_array_equal(part.state("bm"), whole.state("bm")[..., 20:30])


def inverse_gaussian():
    """The law of T = inf{t: mu t + sigma W_t = level}: mean level/mu, shape level^2/sigma^2."""
    shape = LEVEL**2 / SIGMA**2
    return stats.invgauss(mu=LEVEL / MU / shape, scale=shape)


@pytest.mark.parametrize(("method", "dt"), [("SRA1", None), ("EM", 0.05)])
def test_first_passage_inside_steps_has_the_inverse_gaussian_law(method, dt):
    # Crossings only looked for at the steps' ends came late: mean 1.105 (default method) and, at
    # dt = 0.05, late by the discrete-monitoring shift 0.5826 sigma sqrt(dt) / mu = 0.065 (6 %).
    n = 2000
    res = simulate(drifted(level=LEVEL), (0, 10), method=method, dt=dt, n_paths=n, seed=7)
    assert res.status == "terminated"
    times = np.array([e.t for e in res.events])
    assert times.size == n and sorted(e.index for e in res.events) == list(range(n))
    law = inverse_gaussian()
    se = times.std(ddof=1) / np.sqrt(n)                  # about 0.011
    assert abs(times.mean() - law.mean()) < 4 * se
    # The sample variance's standard error from the law's fourth moment: about 0.014 here.
    m4 = law.moment(4) - 4 * law.moment(3) * law.mean() + 6 * law.moment(2) * law.mean()**2 - 3 * law.mean()**4
    se_var = np.sqrt((m4 - law.var()**2) / n)
    assert abs(times.var(ddof=1) - law.var()) < 4 * se_var
    assert stats.kstest(times, law.cdf).pvalue > 1e-3
    # Each path stops on the level, at the time it crosses (to the search's resolution).
    x = res.state("bm")[0]
    last = np.array([x[np.isfinite(x[:, c]), c][-1] for c in range(n)])
    assert np.all(last <= LEVEL + 1e-9)


def test_the_crossing_is_located_on_the_path_to_the_resolution():
    # One path: at the event's time mu t + sigma W_t (the tree of the seed, queried here on its own)
    # is on the level, and no point of a fine scan of the path before it has reached the level.
    res = simulate(drifted(level=LEVEL), (0, 10), seed=21)
    (event,) = res.events
    tree = BrownianTree(0.0, 10.0, 1, 1, 21)

    def path(t):
        return MU * t + SIGMA * tree.at(tree.index(t))[0][0, 0]

    resolution = 10.0 * EVENT_RESOLUTION
    assert abs(path(event.t) - LEVEL) < 5 * SIGMA * np.sqrt(resolution)
    scan = np.arange(0.0, event.t - resolution, 2**-12 * 10.0)
    assert max(path(t) for t in scan) < LEVEL
