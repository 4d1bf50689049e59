"""The compiled SDE path against the Python backend: the Brownian tree bit for bit, and EM,
Milstein and SRA1 (fixed and adaptive) giving the same paths, steps, counts and stops.

The models are written by hand (the names of a generated module: ``N_STATES``, ``N_NOISE``,
``rhs``, ``drift_diffusion``) next to the blockflow diagram they stand for, so that these tests
check the kernels alone; one test runs ``simulate(backend="numba")`` end to end.

Why the paths agree to 1e-12 and not always bit for bit: numpy's ``log`` (its own AVX-512 loop
where the CPU has it) differs from the C library's, which numba calls, in the last bit for a few
arguments in a thousand; a normal then differs by an ulp or two. Everything else (Philox, the
uniforms, cos, sin, the splits, the steps) is the same operations in the same order.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("numba")

from blockflow import Block, Diagram, compile, simulate  # noqa: E402
from blockflow.compiled import CompiledModel  # noqa: E402
from blockflow.compiled import module as generated  # noqa: E402
from blockflow.compiled.kernels import brownian as kernel_tree  # noqa: E402
from blockflow.compiled.kernels import sde as kernel_sde  # noqa: E402
from blockflow.compiled.sde_run import solve_sde_compiled  # noqa: E402
from blockflow.compiled.writer import export_lines  # noqa: E402
from blockflow.runtime.backend import BackendError  # noqa: E402
from blockflow.solvers import brownian, sde, sde_methods  # noqa: E402
from blocks import Noise  # noqa: E402

# Random123 1.14, tests/kat_vectors: "philox4x32 10" counter[4] key[2] -> output[4].
KNOWN_ANSWERS = [
    ([0, 0, 0, 0], [0, 0], [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]),
    ([0xFFFFFFFF] * 4, [0xFFFFFFFF] * 2, [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]),
    ([0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344], [0xA4093822, 0x299F31D0],
     [0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1]),
]


# -- the models: a diagram and its hand-written compiled twin ------------------------------------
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

    def diffusion(self, t, x, u, p):
        return p["sigma"] * x


class Oscillator(Block):
    """p' = v, dv = (-a p - b v) dt + s dW: noise on the second of two states."""

    def __init__(self, a, b, s):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("p", 1, initial=1.0)
        self.add_state("v", 1, initial=0.0)
        for name, value in (("a", a), ("b", b), ("s", s)):
            self.add_param(name, value)
        self.add_noise("v")

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["a"] * x[0] - p["b"] * x[1]])

    def diffusion(self, t, x, u, p):
        return np.broadcast_to(p["s"], x[1:].shape)


def _exports(n_states, n_k, n_noise):
    return {"rhs": (n_states, n_k, n_states), "drift_diffusion": (n_states, n_k, n_states, n_noise)}


def _source(n_states, n_noise, drift, noise, n_k):
    """The model's functions, and their ``{name}_c`` twins the kernels call by address."""
    return (f"N_STATES = {n_states}\nN_NOISE = {n_noise}\n\n\n@njit(cache=True)\ndef rhs(t, x, k, dx):\n"
            + "".join(f"    dx[{i}] = {e}\n" for i, e in enumerate(drift))
            + "\n\n@njit(cache=True)\ndef drift_diffusion(t, x, k, dx, g):\n    rhs(t, x, k, dx)\n"
            + "".join(f"    g[{j}] = {e}\n" for j, e in enumerate(noise))
            + "\n".join(export_lines(_exports(n_states, n_k, n_noise))) + "\n")


MODELS = {
    # name: (diagram block, names of k in order, the source's drift and noise, noise rows)
    "ou": (lambda: Noise(std=0.7, tau=0.3, initial=1.0), ("std", "tau"),
           (["-x[0] / k[1]"], ["k[0] * math.sqrt(2.0 / k[1])"]), [0]),
    "gbm": (lambda: GBM(0.8, 0.6), ("mu", "sigma"), (["k[0] * x[0]"], ["k[1] * x[0]"]), [0]),
    "oscillator": (lambda: Oscillator(4.0, 0.5, 0.8), ("a", "b", "s"),
                   (["x[1]", "-k[0] * x[0] - k[1] * x[1]"], ["k[2]"]), [1]),
}


class HandModel:
    """What the lead's compiled model offers: ``module``, ``k`` ``(V, nk)``, ``noise_index`` and the
    addresses of its functions (``CompiledModel.address``, over this model's ``code.exports``)."""

    address = CompiledModel.address
    addresses = CompiledModel.addresses
    _wrapper = CompiledModel._wrapper

    def __init__(self, name, params=None):
        block, names, (drift, noise), rows = MODELS[name]
        d = Diagram()
        d.add("b", block())
        system = compile(d)
        if params:
            system = system.with_params({f"b.{key}": value for key, value in params.items()})
        self.system = system
        self.module = generated.load(_source(len(drift), len(noise), drift, noise, len(names)))
        self.code = SimpleNamespace(exports=_exports(len(drift), len(names), len(noise)), owners={}, fail_slot=-1,
                                    users=frozenset())
        variants = system.param_batch or 1
        self.k = np.empty((variants, len(names)))
        for i, key in enumerate(names):
            self.k[:, i] = (params or {}).get(key, _default(block(), key))
        self.noise_index = np.array(rows, dtype=np.int64)


def _default(block, key):
    return float(np.asarray(block.param_values()[key]))


@pytest.fixture(scope="module")
def models():
    return {name: HandModel(name) for name in MODELS}


def both(model, system, span=(0.0, 2.0), **options):
    """The same run on the Python loop and on the kernels."""
    kw = dict(rtol=1e-3, atol=1e-3, t_eval=None, n_paths=6, seed=5, bound=1e6)
    kw.update(options)
    x0 = kw.pop("x0", system.initial_state())
    python = sde.solve_sde(system, span, x0, **kw)
    compiled = solve_sde_compiled(model, system, span, x0, **kw)
    return python, compiled


def assert_same(python, compiled, rtol=1e-12):
    """Same times, states to ``rtol`` (relative + absolute), NaN where NaN, same counts and ending."""
    np.testing.assert_array_equal(compiled.t, python.t)
    assert compiled.x.shape == python.x.shape
    np.testing.assert_array_equal(np.isnan(compiled.x), np.isnan(python.x))
    scale = np.nanmax(np.abs(python.x))
    np.testing.assert_allclose(compiled.x, python.x, rtol=rtol, atol=rtol * scale)
    for field in ("status", "message", "nfev", "n_steps", "n_rejected", "dt", "iterations"):
        assert getattr(compiled, field) == getattr(python, field), field
    assert compiled.t_stop == python.t_stop
    np.testing.assert_array_equal(compiled.diverged_at, python.diverged_at)
    for field in ("steps_per_column", "rejected_per_column"):
        expected = getattr(python, field)
        if expected is None:
            assert getattr(compiled, field) is None
        else:
            np.testing.assert_array_equal(getattr(compiled, field), expected)


# -- the Brownian tree ---------------------------------------------------------------------------
def test_the_kernel_grid_and_limits_are_the_python_ones():
    assert kernel_tree.GRID_LEVEL == brownian.GRID_LEVEL
    assert kernel_sde.MAX_FIXED_STEPS == sde.MAX_FIXED_STEPS
    assert kernel_sde.FINEST_UNITS == sde._FINEST_UNITS


@pytest.mark.parametrize(("counter", "key", "expected"), KNOWN_ANSWERS)
def test_philox_matches_the_random123_known_answers(counter, key, expected):
    words = kernel_tree.words_of_counters(np.array(counter, dtype=np.uint64)[:, None], *key)
    assert [int(w) for w in words[:, 0]] == expected


def test_philox_words_and_normals_are_numpy_s():
    counters = np.random.default_rng(0).integers(0, 2**32, (4, 20000)).astype(np.uint64)
    key = (123456789, 987654321)
    np.testing.assert_array_equal(kernel_tree.words_of_counters(counters, *key),
                                  brownian.philox4x32(counters, key))
    z = kernel_tree.normals_of_counters(counters, *key)
    # The same formulas in numpy with the C library's log (math.log) give the kernel's normals bit for bit.
    u = brownian.uniforms(brownian.philox4x32(counters, key))
    radius = np.sqrt(-2.0 * np.array([math.log(v) for v in 1.0 - u[0]]))
    angle = (2.0 * np.pi) * u[1]
    np.testing.assert_array_equal(z, np.stack([radius * np.cos(angle), radius * np.sin(angle)]))
    # numpy's own log may differ from it in the last bit (AVX-512): then by two ulps at most.
    reference = brownian.standard_normals(counters, key)
    assert np.all(np.abs(z - reference) <= 2 * np.spacing(np.abs(reference)))
    assert np.mean(z == reference) > 0.99


@pytest.mark.parametrize(("seed", "m", "first_path", "column"), [(5, 1, 0, 0), (7, 2, 3, 2), (2024, 3, 0, 5)])
def test_tree_values_are_the_numpy_tree_s_at_any_grid_index_in_any_order(seed, m, first_path, column):
    rng = np.random.default_rng(seed)
    ks = np.concatenate([[0, 2**40, 2**39, 1, 2**40 - 1], rng.integers(0, 2**40 + 1, 60),
                         np.arange(1, 40) << 30]).astype(np.int64)
    numpy_tree = brownian.BrownianTree(0.0, 1.5, m, 6, seed, first_path)
    expected = [numpy_tree.at(int(k)) for k in ks]               # one index for every column
    w_expected = np.array([w[:, column] for w, _ in expected])
    i_expected = np.array([i[:, column] for _, i in expected])
    w, integral = kernel_tree.tree_values(ks, m, first_path + column, 1.5, *numpy_tree._key)
    np.testing.assert_allclose(w, w_expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(integral, i_expected, rtol=0, atol=1e-15)
    # The tree of one column (its own route, on Python floats) and columns at indices of their own.
    alone = brownian.BrownianTree(0.0, 1.5, m, 1, seed, first_path + column)
    own = brownian.BrownianTree(0.0, 1.5, m, 6, seed, first_path)
    for q in (3, 17, 40, 70):
        w_alone, _ = alone.at(int(ks[q]))
        per_column = np.full(6, ks[q - 1])
        per_column[column] = ks[q]
        w_own, _ = own.at(per_column)
        np.testing.assert_array_equal(w_alone[:, 0], w_own[:, column])
        np.testing.assert_allclose(w[q], w_alone[:, 0], rtol=0, atol=1e-15)
    # Increments over a step (ΔW, I10), as the tree gives them.
    a, b = sorted((5, 6), key=lambda q: ks[q])
    dw, i10 = numpy_tree.increment(int(ks[a]), int(ks[b]))
    h = numpy_tree.time(int(ks[b])) - numpy_tree.time(int(ks[a]))
    np.testing.assert_allclose(w[b] - w[a], dw[:, column], atol=1e-15)
    np.testing.assert_allclose(integral[b] - integral[a] - h * w[a], i10[:, column], atol=1e-15)


def test_the_share_of_normals_equal_bit_for_bit_makes_most_tree_values_bitwise():
    ks = (np.arange(1, 4097, dtype=np.int64) << 28)
    numpy_tree = brownian.BrownianTree(0.0, 30.0, 1, 1, 11)
    expected = np.array([numpy_tree.at(int(k))[0][0, 0] for k in ks])
    w, _ = kernel_tree.tree_values(ks, 1, 0, 30.0, *numpy_tree._key)
    assert np.max(np.abs(w[:, 0] - expected)) < 1e-13
    assert np.mean(w[:, 0] == expected) > 0.5         # until an ulp of a normal differs, all are equal


# -- the methods and loops against the Python loop -------------------------------------------------
CASES = [("ou", "EM", 2**-7), ("ou", "SRA1", 2**-6), ("ou", "SRA1", None), ("gbm", "EM", 2**-8),
         ("gbm", "Milstein", 2**-8), ("oscillator", "EM", 2**-7), ("oscillator", "Milstein", 2**-7),
         ("oscillator", "SRA1", 2**-6), ("oscillator", "SRA1", None)]


@pytest.mark.parametrize(("name", "method", "dt"), CASES)
def test_the_kernels_take_the_python_loop_s_steps_on_the_same_paths(models, name, method, dt):
    model = models[name]
    python, compiled = both(model, model.system, method=method, dt=dt, n_paths=7, seed=2024)
    assert python.status == "success"
    assert_same(python, compiled)
    if dt is None:
        assert len(np.unique(compiled.steps_per_column)) > 2          # every column on its own steps


@pytest.mark.parametrize(("method", "dt"), [("SRA1", None), ("EM", 2**-7)])
def test_one_path_is_the_loop_of_one_column(models, method, dt):
    model = models["oscillator"]
    python, compiled = both(model, model.system, method=method, dt=dt, n_paths=1, seed=9)
    assert_same(python, compiled)


def test_first_path_gives_the_slice_of_the_ensemble(models):
    model = models["ou"]
    _, ensemble = both(model, model.system, method="SRA1", dt=None, n_paths=8, seed=3)
    python, chunk = both(model, model.system, method="SRA1", dt=None, n_paths=3, seed=3, first_path=4)
    assert_same(python, chunk)
    np.testing.assert_array_equal(chunk.x, ensemble.x[..., 4:7][:, :chunk.x.shape[1]])
    np.testing.assert_array_equal(chunk.steps_per_column, ensemble.steps_per_column[4:7])


def test_a_parameter_batch_times_paths_is_laid_out_variant_major():
    taus = np.array([0.2, 0.5, 1.0])
    model = HandModel("ou", {"tau": taus})
    for method, dt in (("EM", 2**-7), ("SRA1", None)):
        python, compiled = both(model, model.system, method=method, dt=dt, n_paths=4, seed=1)
        assert compiled.x.shape[2] == 12
        assert_same(python, compiled)
    # Column v * n_paths + p is path p of variant v: the same Brownian path across the variants.
    single = HandModel("ou", {"tau": 0.5})
    _, alone = both(single, single.system, method="EM", dt=2**-7, n_paths=4, seed=1)
    _, batch = both(model, model.system, method="EM", dt=2**-7, n_paths=4, seed=1)
    np.testing.assert_allclose(batch.x[..., 4:8], alone.x, rtol=1e-14, atol=1e-15)


def test_the_noise_off_runs_the_drift(models):
    model = models["oscillator"]
    for method, dt in (("EM", 2**-7), ("SRA1", None)):
        python, compiled = both(model, model.system, method=method, dt=dt, n_paths=2, noise=False)
        assert_same(python, compiled)
        np.testing.assert_array_equal(compiled.x[..., 0], compiled.x[..., 1])


# -- stops ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "dt"), [("EM", 2**-7), ("SRA1", 2**-7), ("SRA1", None)])
def test_diverging_columns_stop_alone_with_the_python_status_and_times(method, dt):
    model = HandModel("oscillator", {"a": -4.0, "b": -0.5, "s": 3.0})     # unstable: p grows like e^{2.3 t}
    python, compiled = both(model, model.system, span=(0.0, 3.0), method=method, dt=dt, n_paths=6, seed=4,
                            bound=20.0)
    assert python.status == "diverged"
    assert np.isfinite(python.diverged_at).sum() >= 2
    assert_same(python, compiled)
    # One path alone: t_stop is its own crossing.
    python, compiled = both(model, model.system, span=(0.0, 3.0), method=method, dt=dt, n_paths=1, seed=4,
                            bound=20.0)
    assert python.status == "diverged"
    assert_same(python, compiled)


def test_a_collapsing_adaptive_column_fails_with_the_python_message():
    # tau = 1e-16: no step on the Brownian grid is short enough, every column is rejected down to its floor.
    model = HandModel("ou", {"tau": 1e-16})
    for n_paths in (3, 1):
        python, compiled = both(model, model.system, method="SRA1", dt=None, n_paths=n_paths)
        assert python.status == "failed" and "collapsed" in python.message
        assert_same(python, compiled)


def test_lockstep_adaptive_runs_are_left_to_the_python_backend(models):
    model = models["ou"]
    with pytest.raises(BackendError, match="lockstep"):
        solve_sde_compiled(model, model.system, (0.0, 1.0), model.system.initial_state(), method="SRA1", dt=None,
                           rtol=1e-3, atol=1e-3, t_eval=None, n_paths=4, seed=1, bound=1e6, lockstep=True)


# -- end to end ----------------------------------------------------------------------------------
def test_simulate_backend_numba_gives_the_python_backend_s_paths_for_a_seed():
    d = Diagram()
    d.add("n", Noise(std=0.5, tau=0.2, initial=0.3))
    for method, dt in (("EM", 2**-8), ("SRA1", None)):
        python = simulate(d, (0, 1), method=method, dt=dt, n_paths=5, seed=77)
        compiled = simulate(d, (0, 1), method=method, dt=dt, n_paths=5, seed=77, backend="numba")
        np.testing.assert_array_equal(compiled.t, python.t)
        np.testing.assert_allclose(compiled.x, python.x, rtol=1e-12, atol=1e-12)
        assert compiled.nfev == python.nfev and compiled.n_steps == python.n_steps


# -- a method a user registers is compiled too -----------------------------------------------------
class UserHeun(sde_methods.SDEMethod):
    """Stochastic Heun for additive noise (predictor at t + h, trapezoid, the predictor's distance as
    error), stated as formulas: both backends run it from these functions."""

    name = "UserHeun"
    additive_only = True
    embedded = True
    stage_time = 1.0

    @staticmethod
    def stage_drift(x, f, h):
        return x + h * f

    @staticmethod
    def stage_noise(y, g, g_end, h, dw, i10):
        return y + g * dw

    @staticmethod
    def end_drift(x, f, f_stage, h):
        return x + 0.5 * h * (f + f_stage)

    @staticmethod
    def end_noise(y, g, g_end, g_stage, h, dw, i10):
        return y + g * dw

    @staticmethod
    def error_drift(x, f, f_stage, h):
        return 0.5 * h * (f_stage - f)

    @staticmethod
    def error_noise(e, g, g_end, g_stage, h, dw, i10):
        return e


class StepOnly(sde_methods.SDEMethod):
    """A method that overrides step() only (no formulas): the Python backend's alone."""

    name = "StepOnly"

    def step(self, start, inc):
        x_new = start.x + inc.h * start.f
        x_new[self.model.noise_rows] += start.g * inc.dw
        return sde_methods.Trial(x_new)


def _python_only(h):
    return h


class Untypable(sde_methods.EM):
    """Formulas numba cannot compile (they call a plain Python function)."""

    name = "Untypable"

    @staticmethod
    def end_drift(x, f, f_stage, h):
        return x + _python_only(h) * f


@pytest.fixture
def user_methods():
    for method in (UserHeun, StepOnly, Untypable):
        sde_methods.register(method)
    yield
    for name in ("UserHeun", "StepOnly", "Untypable"):
        del sde_methods.SDE_METHODS[name]


def test_a_registered_method_stated_as_formulas_runs_compiled_as_on_the_python_loop(models, user_methods):
    model = models["oscillator"]
    for dt in (2**-7, None):                       # fixed, then adaptive on its embedded estimate
        python, compiled = both(model, model.system, method="UserHeun", dt=dt, n_paths=5, seed=2)
        assert python.status == "success"
        assert_same(python, compiled)
    # Its step is Heun's: one fixed step from x0 on the tree's ΔW, against the formula written out here.
    h = 2.0**-7
    _, compiled = both(model, model.system, span=(0.0, h), method="UserHeun", dt=h, n_paths=1, seed=2)
    dw = brownian.BrownianTree(0.0, h, 1, 1, 2).increment(0, 2**brownian.GRID_LEVEL)[0][0, 0]
    a, b, s = 4.0, 0.5, 0.8
    x0 = model.system.initial_state()
    f0 = np.array([x0[1], -a * x0[0] - b * x0[1]])
    p = x0 + h * f0 + np.array([0.0, s * dw])
    fp = np.array([p[1], -a * p[0] - b * p[1]])
    np.testing.assert_allclose(compiled.x[:, -1, 0], x0 + 0.5 * h * (f0 + fp) + np.array([0.0, s * dw]), rtol=1e-12)


def test_a_method_without_formulas_is_refused_by_the_compiled_backend(models, user_methods):
    model = models["ou"]
    with pytest.raises(BackendError, match="StepOnly.*defines no end_drift, end_noise"):
        both(model, model.system, method="StepOnly", dt=2**-7)
    with pytest.raises(BackendError, match="could not compile the step formulas of the SDE method 'Untypable'"):
        both(model, model.system, method="Untypable", dt=2**-7)
