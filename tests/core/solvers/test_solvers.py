"""The solvers as data: each SDE step class on its own against its update
formula, a new method registered and run through the one SDE loop, and the
one solution type of the ODE and SDE paths."""

import math

import numpy as np
import pytest
from toy_blocks import Const, Lag

from blockflow import Block, Diagram, ParameterError, compile, simulate
from blockflow.solvers import ode, sde
from blockflow.solvers.sde_methods import (
    EM,
    SDE_METHODS,
    SRA1,
    Increment,
    Milstein,
    SDEMethod,
    SDEModel,
    Start,
    Trial,
    register,
)
from blockflow.solvers.solution import Solution

A, B = -0.7, 0.3
H = 0.125
X = np.array([[1.0, -0.5, 2.0]])            # one state, three columns
DW = np.array([[0.21, -0.4, 0.05]])
I10 = np.array([[0.011, -0.03, 0.002]])


class LinearModel:
    """dX = a X dt + b(t) dW (additive: b(t) = B (1 + t)) or b X dW
    (multiplicative), as the step classes see a model (:class:`SDEModel`)."""

    noise_rows = np.array([0])
    noisy = True

    def __init__(self, additive: bool) -> None:
        self.additive = additive
        self.nfev = 0
        self.points = []

    def g(self, t, x):
        return B * (1.0 + t) * np.ones_like(x) if self.additive else B * x

    def drift_diffusion(self, t, x):
        self.nfev += 1
        self.points.append(t)
        return A * x, self.g(t, x)

    def diffusion_at(self, t, x, g_now):
        return self.g(t, x)


def start_of(model, t=0.5):
    return Start(t, X.copy(), A * X, model.g(t, X))


def increment(t=0.5):
    return Increment(H, t + H, DW, I10)


def test_em_step_is_x_plus_a_x_h_plus_b_dw():
    model = LinearModel(additive=True)
    trial = EM(model).step(start_of(model), increment())
    g = B * (1.0 + 0.5)
    np.testing.assert_array_equal(trial.x, X + A * X * H + g * DW)
    assert model.nfev == 0 and list(trial.probes) == [] and trial.error is None


def test_milstein_step_adds_the_derivative_free_correction():
    # dX = a X dt + b X dW: Υ = x + a x h + b x √h, correction (b Υ - b x) (ΔW² - h) / (2 √h).
    model = LinearModel(additive=False)
    trial = Milstein(model).step(start_of(model), increment())
    ups = X + A * X * H + B * X * math.sqrt(H)
    expected = X + A * X * H + B * X * DW + (B * ups - B * X) * (DW * DW - H) / (2 * math.sqrt(H))
    np.testing.assert_array_equal(trial.x, expected)
    assert model.nfev == 1 and model.points == [0.5]         # g at the support point Υ, at time t
    (t_probe, x_probe), = trial.probes
    assert t_probe == 0.5
    np.testing.assert_array_equal(x_probe, ups)
    # The analytic Milstein step for this linear SDE: x (1 + a h + b ΔW + b² (ΔW² - h) / 2) + O(h^1.5) terms.
    np.testing.assert_allclose(expected, X * (1 + A * H + B * DW + B**2 * (DW * DW - H) / 2)
                               + (B * A * X * H) * (DW * DW - H) / (2 * math.sqrt(H)), rtol=1e-14)


def test_milstein_with_additive_noise_is_euler_maruyama():
    model = LinearModel(additive=True)
    em = EM(model).step(start_of(model), increment())
    mil = Milstein(model).step(start_of(model), increment())
    np.testing.assert_array_equal(mil.x, em.x)
    assert model.nfev == 0


def test_sra1_step_is_rosslers_formula_with_its_error_estimate():
    model = LinearModel(additive=True)
    t = 0.5
    trial = SRA1(model, adaptive=True).step(start_of(model, t), increment(t))
    chi = I10 / H
    g0, g1 = B * (1 + t), B * (1 + t + H)
    k1 = H * (A * X)
    stage = X + 0.75 * k1 + 1.5 * chi * g1
    k2 = H * (A * stage)
    expected = X + k1 / 3.0 + 2.0 * k2 / 3.0 + (chi * (g0 - g1) + DW * g1)
    np.testing.assert_array_equal(trial.x, expected)
    np.testing.assert_array_equal(trial.error, 2.0 / 3.0 * (k2 - k1) + chi * (g0 - g1))
    assert model.nfev == 1 and model.points == [t + 0.75 * H]
    (t_probe, x_probe), = trial.probes
    assert t_probe == t + 0.75 * H
    np.testing.assert_array_equal(x_probe, stage)
    # Without adaptive steps no estimate is made.
    assert SRA1(model).step(start_of(model, t), increment(t)).error is None


def test_the_step_classes_are_registered_with_what_the_loop_needs_to_know():
    assert list(SDE_METHODS) == ["EM", "Milstein", "SRA1"]
    assert sde.SDE_METHODS is SDE_METHODS
    assert [(c.additive_only, c.embedded) for c in SDE_METHODS.values()] == [(False, False), (False, False),
                                                                                (True, True)]
    with pytest.raises(TypeError, match="SDEMethod subclass"):
        register(int)


# -- a new method is one class -------------------------------------------------------------
class Noisy(Block):
    """dx = a x dt + b dW (additive), or b x dW (multiplicative)."""

    def __init__(self, a=A, b=B, additive=True, initial=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=initial)
        self.add_param("a", a)
        self.add_param("b", b)
        self.add_noise("x", additive=additive)
        self.additive = additive

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["a"] * x

    def diffusion(self, t, x, u, p):
        return p["b"] * (np.ones_like(x) if self.additive else x)


def noisy(**kw):
    d = Diagram()
    d.add("n", Noisy(**kw))
    return d


class ToyEM(SDEMethod):
    """Euler–Maruyama written again, outside blockflow."""

    name = "ToyEM"

    def step(self, start, inc):
        x_new = start.x + inc.h * start.f
        x_new[self.model.noise_rows] += start.g * inc.dw
        return Trial(x_new)


class ToyHeun(SDEMethod):
    """Stochastic Heun for additive noise, with its Euler–Maruyama predictor as error estimate:
    p = x + f h + g ΔW, x' = x + (f + f(p)) h / 2 + g ΔW, error (f(p) - f) h / 2."""

    name = "ToyHeun"
    additive_only = True
    embedded = True

    def step(self, start, inc):
        rows = self.model.noise_rows
        predictor = start.x + inc.h * start.f
        predictor[rows] += start.g * inc.dw
        f_p, _ = self.model.drift_diffusion(inc.t_next, predictor)
        x_new = start.x + 0.5 * inc.h * (start.f + f_p)
        x_new[rows] += start.g * inc.dw
        return Trial(x_new, [(inc.t_next, predictor)], 0.5 * inc.h * (f_p - start.f) if self.adaptive else None)


class FormulaHeun(SDEMethod):
    """ToyHeun stated as formulas (the form the compiled backend compiles too): the stage is the
    predictor at t + h, the end the trapezoid, the error the predictor's distance."""

    name = "FormulaHeun"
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


@pytest.fixture
def toys():
    register(ToyEM)
    register(ToyHeun)
    register(FormulaHeun)
    yield
    del SDE_METHODS["ToyEM"], SDE_METHODS["ToyHeun"], SDE_METHODS["FormulaHeun"]


@pytest.mark.parametrize("n_paths", [1, 4])
def test_a_registered_method_runs_through_the_one_loop(toys, n_paths):
    kw = {"dt": 2**-7, "seed": 5, "n_paths": n_paths}
    toy = simulate(noisy(additive=False), (0, 1), method="ToyEM", **kw)
    em = simulate(noisy(additive=False), (0, 1), method="EM", **kw)
    assert toy.status == "success" and toy.method == "ToyEM"
    np.testing.assert_array_equal(toy.x, em.x)               # the same steps on the same Brownian path
    np.testing.assert_array_equal(toy.t, em.t)
    assert (toy.nfev, toy.n_steps, toy.n_rejected, toy.dt) == (em.nfev, em.n_steps, 0, 2**-7)


def adaptive(method, system, tol):
    return sde.solve_sde(system, (0.0, 2.0), np.ones(1), method=method, dt=None, rtol=tol, atol=tol, t_eval=None,
                         n_paths=1, seed=3, bound=1e6)


def test_a_registered_embedded_method_runs_adaptive_and_keeps_its_limits(toys):
    # (simulate itself gives every method but SRA1 a default dt; solve_sde steps adaptively without one.)
    system = compile(noisy(a=-2.0, b=0.5))
    coarse, fine = adaptive("ToyHeun", system, 1e-2), adaptive("ToyHeun", system, 1e-4)
    ref = adaptive("SRA1", system, 1e-5)
    assert coarse.status == fine.status == "success" and fine.dt is None
    assert 0 < coarse.n_steps < fine.n_steps                          # the steps follow the tolerance
    np.testing.assert_allclose(fine.x[0, -1], ref.x[0, -1], atol=0.02)   # on the same Brownian path
    with pytest.raises(ParameterError, match="ToyHeun needs additive noise"):
        simulate(noisy(additive=False), (0, 1), method="ToyHeun", seed=3)
    with pytest.raises(ParameterError, match="'ToyEM' takes fixed steps"):
        sde.solve_sde(system, (0.0, 1.0), np.ones(1), method="ToyEM", dt=None, rtol=1e-3, atol=1e-3,
                      t_eval=None, n_paths=1, seed=0, bound=1e6)


def test_a_method_stated_as_formulas_steps_as_its_hand_written_step(toys):
    # One step on the toy model: the formulas applied to arrays give ToyHeun's step bit for bit.
    model = LinearModel(additive=True)
    for adaptive_run in (False, True):
        by_formulas = FormulaHeun(model, adaptive=adaptive_run).step(start_of(model), increment())
        by_hand = ToyHeun(model, adaptive=adaptive_run).step(start_of(model), increment())
        np.testing.assert_array_equal(by_formulas.x, by_hand.x)
        if adaptive_run:
            np.testing.assert_array_equal(by_formulas.error, by_hand.error)
    # A whole run, fixed and adaptive (the drift does not depend on t, so t + 1.0 h = t_next does not matter).
    kw = {"dt": 2**-7, "seed": 5, "n_paths": 3}
    np.testing.assert_array_equal(simulate(noisy(), (0, 1), method="FormulaHeun", **kw).x,
                                  simulate(noisy(), (0, 1), method="ToyHeun", **kw).x)
    system = compile(noisy(a=-2.0, b=0.5))
    formulas, hand = adaptive("FormulaHeun", system, 1e-3), adaptive("ToyHeun", system, 1e-3)
    np.testing.assert_array_equal(formulas.x, hand.x)
    assert (formulas.nfev, formulas.n_steps, formulas.n_rejected) == (hand.nfev, hand.n_steps, hand.n_rejected)


def test_the_formulas_of_the_methods_give_their_documented_steps_on_floats():
    # Each formula is a function of floats: on scalars it is the class docstring's formula.
    x, f, fs, g, ge, gs, h, dw, i10 = 1.5, -0.2, 0.3, 0.4, 0.45, 0.5, 0.125, 0.21, 0.011
    assert EM.end_noise(EM.end_drift(x, f, fs, h), g, ge, gs, h, dw, i10) == x + h * f + g * dw
    ups = Milstein.stage_noise(Milstein.stage_drift(x, f, h), g, ge, h, dw, i10)
    assert ups == x + h * f + g * math.sqrt(h)
    end = Milstein.end_noise(EM.end_drift(x, f, fs, h), g, ge, gs, h, dw, i10)
    assert end == x + h * f + g * dw + (gs - g) * (dw * dw - h) / (2 * math.sqrt(h))
    chi = i10 / h
    assert SRA1.stage_noise(SRA1.stage_drift(x, f, h), g, ge, h, dw, i10) == x + 0.75 * (h * f) + 1.5 * chi * ge
    k1, k2 = h * f, h * fs
    assert SRA1.end_noise(SRA1.end_drift(x, f, fs, h), g, ge, gs, h, dw, i10) == \
        x + k1 / 3.0 + 2.0 * k2 / 3.0 + (chi * (g - ge) + dw * ge)
    assert SRA1.error_noise(SRA1.error_drift(x, f, fs, h), g, ge, gs, h, dw, i10) == \
        2.0 / 3.0 * (k2 - k1) + chi * (g - ge)
    assert Milstein.formulas(True, False) is Milstein and Milstein.formulas(True, True) is EM
    assert Milstein.formulas(False, False) is EM and SRA1.formulas(True, True) is SRA1


def test_a_method_that_is_not_registered_is_refused_by_name():
    with pytest.raises(ParameterError, match="'ToyEM' is not known"):
        simulate(noisy(), (0, 1), method="ToyEM", dt=0.1)


def test_the_model_counts_evaluations_and_zeroes_g_without_noise():
    system = compile(noisy()).repeat_batch(3)
    model = SDEModel(system, batch=3, noisy=False)
    f, g = model.drift_diffusion(0.0, np.ones((1, 3)))
    np.testing.assert_array_equal(f, A * np.ones((1, 3)))
    np.testing.assert_array_equal(g, np.zeros((1, 3)))
    assert model.nfev == 1 and model.diffusion_at(0.0, np.ones((1, 3)), g) is g


# -- one solution type ---------------------------------------------------------------------
def lag_diagram():
    d = Diagram()
    d.add("c", Const(1.0))
    d.add("lag", Lag(tau=0.5))
    d.connect("c.y", "lag.u")
    return d


@pytest.mark.parametrize("method", ["RK45", "LSODA", "dopri5"])
def test_ode_and_sde_runs_return_the_same_solution_type(method):
    ode_sol = ode.solve_ode(compile(lag_diagram()), (0.0, 1.0), np.zeros(1), method=method)
    sde_sol = sde.solve_sde(compile(noisy()), (0.0, 1.0), np.ones(1), method="EM", dt=0.01, rtol=1e-3, atol=1e-3,
                            t_eval=None, n_paths=2, seed=0, bound=1e6)
    assert type(ode_sol) is type(sde_sol) is Solution
    assert ode.ODESolution is sde.SDESolution is Solution
    assert ode_sol.status == sde_sol.status == "success"
    assert ode_sol.n_steps == ode_sol.t.size - 1 > 0             # every step recorded without t_eval
    assert ode_sol.n_rejected is None and ode_sol.dt is None and ode_sol.diverged_at is None
    assert sde_sol.n_steps == 128 and sde_sol.n_rejected == 0 and sde_sol.dt == 1 / 128
    assert sde_sol.diverged_at.shape == (2,) and np.all(np.isnan(sde_sol.diverged_at))


def test_dopri5_is_rk45_step_for_step():
    """The Fortran codes are gone: "dopri5" is solve_ivp's RK45, the same steps and evaluations."""
    system = compile(lag_diagram())
    named = ode.solve_ode(system, (0.0, 1.0), np.zeros(1), method="dopri5")
    twin = ode.solve_ode(system, (0.0, 1.0), np.zeros(1), method="RK45")
    assert named.n_steps == named.t.size - 1 == twin.n_steps and named.nfev == twin.nfev
    np.testing.assert_array_equal(named.x, twin.x)


# -- the solvers see a System only through its backend and descriptive attributes -------
class Narrow:
    """A System reduced to what the solvers may use."""

    ALLOWED = ("backend", "n_states", "param_batch", "layout", "noise_index", "n_noise", "has_noise",
               "is_additive", "linear_jacobian", "jacobian_sparsity", "jacobian", "jacobian_kind", "first_nonfinite",
               "hybrid")

    def __init__(self, system):
        self._system = system

    def __getattr__(self, name):
        if name in Narrow.ALLOWED:
            return getattr(self._system, name)
        raise AttributeError(f"a solver used System.{name}")

    def repeat_batch(self, n):
        return Narrow(self._system.repeat_batch(n))


class RootOfCosine(Block):
    """dx = sqrt(cos w t) dt + 0.1 dW: non-finite from t = π/(2w) on."""

    def __init__(self, w=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.add_param("w", w)
        self.add_noise("x")

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.sqrt(np.cos(p["w"] * t) + 0.0 * x)

    def diffusion(self, t, x, u, p):
        return 0.1 * np.ones_like(x)


@pytest.mark.parametrize(("method", "dt", "n_paths"), [("EM", 2**-8, 1), ("Milstein", 2**-8, 3), ("SRA1", None, 1),
                                                       ("SRA1", None, 3), ("RK45", None, 1), ("dopri5", None, 1),
                                                       ("BDF", None, 1), ("BDF", None, "batch"),
                                                       ("EM", 2**-8, "batch")])
def test_solvers_need_only_the_backend_and_the_layout(method, dt, n_paths):
    d = Diagram()
    d.add("r", RootOfCosine())
    system = compile(d)
    if n_paths == "batch":
        system, n_paths = system.with_params({"r.w": [1.0, 1.5]}), 2
    with np.errstate(invalid="ignore"):
        if method in ode.ODE_METHODS:
            sols = [ode.solve_ode(s, (0.0, 3.0), np.zeros(1), method=method) for s in (system, Narrow(system))]
        else:
            sols = [sde.solve_sde(s, (0.0, 3.0), np.zeros(1), method=method, dt=dt, rtol=1e-3, atol=1e-3,
                                  t_eval=None, n_paths=n_paths, seed=1, bound=1e6) for s in (system, Narrow(system))]
    full, narrow = sols
    assert narrow.status == "failed" and "block 'r' deriv" in narrow.message, narrow.message
    assert narrow.message == full.message
    np.testing.assert_array_equal(narrow.x, full.x)
