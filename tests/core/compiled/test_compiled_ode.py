"""The compiled backend's ODE path against the Python backend and independent references.

Same steps and nfev as scipy's RK45 on the Python backend, trajectories
within the method's error of the hand-written loop (examples/mrac_reference.py)
on both backends, the divergence stop, breakpoints and tstops, batches
variant by variant, parameters that do not recompile, and the refusals.
"""

import math
import os
import re
import subprocess
import sys
import textwrap
import warnings

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytest.importorskip("numba")

from blockflow import Block, BlockflowWarning, Diagram, ParameterError, compile, simulate  # noqa: E402
from blockflow.compiled import NotCompilable, compile_stats  # noqa: E402
from blockflow.errors import OptionalDependencyError  # noqa: E402
from blocks import (  # noqa: E402
    Constant,
    DiscreteTransferFunction,
    Gain,
    Integrator,
    Relay,
    Source,
    StateSpace,
    Step,
    Sum,
    TransferFunction,
    ZeroOrderHold,
)
from examples import mrac  # noqa: E402
from examples.mrac_reference import noise_drift, rohrs_rhs  # noqa: E402


def rel(a, b):
    """The largest difference relative to the largest magnitude of the reference."""
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module", params=["S1", "S2", "S3", "S4"])
def scenario(request):
    """The MRAC scenarios, deterministic (the ODE of S1/S2 without the sensor noise)."""
    name = request.param
    plant = mrac.TRUTH_PLANT if name in ("S2", "S4") else mrac.NOMINAL_PLANT
    d = mrac.rohrs_diagram(plant) if name in ("S3", "S4") else mrac.mrac_diagram(plant)
    return name, compile(d), (70.0 if name == "S4" else 100.0 if name == "S3" else 30.0)


def test_rk45_takes_scipys_steps_and_nfev_on_the_mrac_scenarios(scenario):
    name, system, t1 = scenario
    python = simulate(system, (0, t1))
    numba = simulate(system, (0, t1), backend="numba")
    assert numba.status == python.status == "success"
    # The issue's ±1 %: an accept/reject decision on the edge can go the other way with other rounding
    # (on S2 the Python backend's plain plan takes 1813 steps, its fused plan 1814; numba 1813).
    assert abs(numba.n_steps - python.n_steps) <= 0.01 * python.n_steps
    assert abs(numba.nfev - python.nfev) <= 0.01 * python.nfev
    plain = simulate(system.with_backend("plain"), (0, t1))
    assert numba.n_steps in (python.n_steps, plain.n_steps)


def test_rk23_is_compiled_with_scipys_steps():
    """RK23 runs in the one explicit Runge–Kutta loop (its tableau, error estimator and cubic dense
    output as data): scipy's steps and nfev on the MRAC loop, and the same error against a tight
    DOP853 run; the two backends differ by far less than that error (their right-hand sides round
    differently, over some 3,500 steps of an adaptive loop)."""
    system = compile(mrac.mrac_diagram(mrac.NOMINAL_PLANT))
    t = np.linspace(0.0, 30.0, 301)
    python = simulate(system, (0, 30), method="RK23", t_eval=t)
    numba = simulate(system, (0, 30), method="RK23", t_eval=t, backend="numba")
    assert numba.status == python.status == "success"
    assert abs(numba.n_steps - python.n_steps) <= 0.01 * python.n_steps
    assert abs(numba.nfev - python.nfev) <= 0.01 * python.nfev
    tight = simulate(system, (0, 30), method="DOP853", rtol=1e-12, atol=1e-14, t_eval=t).x
    error = rel(python.x, tight)
    assert 1e-9 < error < 1e-3
    assert rel(numba.x, python.x) < 0.01 * error


#: The reference for each scenario: the hand-written loop of examples/mrac_reference.py (S1/S2 its
#: drift, as the fixture's diagrams have no sensor noise) and its plant.
HAND_WRITTEN = {"S1": (noise_drift, "nominal"), "S2": (noise_drift, "truth"),
                "S3": (rohrs_rhs, "nominal"), "S4": (rohrs_rhs, "truth")}

#: Each backend's largest error, relative to the largest state, at rtol 1e-6, atol 1e-9 (the
#: defaults). S1-S3 are contracting loops: RK45 holds the local error to about rtol per step and the
#: global error stays below it (measured 7.3e-7, 4.6e-7, 1.9e-7), so 5e-6 leaves a margin of 7
#: and still fails a wrong coefficient or a wrong step by orders of magnitude. S4 is integrated into
#: its burst, which amplifies every local error: 5.1e-3 at t = 70, all of it the method's (at
#: rtol 1e-8 the same run is within 2e-6), growing about tenfold per 3.5 s there; 2e-2 is four times
#: that. Rounding (a BLAS kernel, the order of a sum) moves these errors by about 1e-9 of the
#: reference, which is why the two backends are no longer held to 1e-9 of each other over the burst.
METHOD_ERROR = {"S1": 5e-6, "S2": 5e-6, "S3": 5e-6, "S4": 2e-2}


def test_each_backend_is_within_the_methods_error_of_the_hand_written_reference(scenario):
    name, system, t1 = scenario
    t_eval = np.linspace(0, t1, 201)
    rhs, plant = HAND_WRITTEN[name]
    # DOP853 at rtol 1e-12: its own error is below 2e-8 of the reference even over S4's burst.
    ref = solve_ivp(rhs(plant), (0, t1), np.zeros(system.n_states), method="DOP853", rtol=1e-12,
                    atol=1e-14, t_eval=t_eval)
    r_ref = np.sin(3 * t_eval) if name in ("S1", "S2") else np.full_like(t_eval, 2.0)
    u_ref = ref.y[1] * r_ref + ref.y[2] * ref.y[4]      # u = θr r + θy yp
    for backend in ("numba", "python"):
        res = simulate(system, (0, t1), t_eval=t_eval, backend=backend)
        np.testing.assert_array_equal(res.t, t_eval)
        assert rel(res.x, ref.y) < METHOD_ERROR[name], backend
        # The signals are computed after the run from the states, as for the Python backend.
        assert rel(res.signal("feedback_loop.control.y")[0], u_ref) < METHOD_ERROR[name], backend


@pytest.mark.parametrize("name", ["S3", "S4"])
def test_dop853_takes_scipys_steps_too(name):
    plant = mrac.TRUTH_PLANT if name == "S4" else mrac.NOMINAL_PLANT
    system = compile(mrac.rohrs_diagram(plant))
    t_eval = np.linspace(0, 70, 141)
    options = dict(method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    python = simulate(system, (0, 70), **options)
    numba = simulate(system, (0, 70), backend="numba", **options)
    assert abs(numba.n_steps - python.n_steps) <= 0.01 * python.n_steps
    assert abs(numba.nfev - python.nfev) <= 0.01 * python.nfev
    # DOP853's error estimate cancels nine digits or more, so the last bit of a sum (scipy's stages against
    # the kernel's tableau order) moves its steps. The Python backend's plans now give the same bits (one
    # traced source), so the yardstick is the Python run's own sensitivity to a last-bit change of the
    # model: a time constant one ulp larger. The compiled run must be as close as that.
    tau = float(system.params["feedback_loop.sensor.tau"])
    nudged = simulate(system.with_params({"feedback_loop.sensor.tau": np.nextafter(tau, np.inf)}), (0, 70), **options)
    assert rel(numba.x, python.x) <= 2 * rel(nudged.x, python.x) + 1e-9
    assert rel(numba.x, python.x) < 1e-7


def test_s4_diverges_where_the_python_backend_does():
    system = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    python = simulate(system, (0, 100), rtol=1e-8, atol=1e-10)
    numba = simulate(system, (0, 100), rtol=1e-8, atol=1e-10, backend="numba")
    assert python.status == numba.status == "diverged"
    assert abs(numba.t_stop - python.t_stop) < 1e-6 * python.t_stop
    assert numba.t[-1] == numba.t_stop
    assert numba.message.split(":")[0] == python.message.split(":")[0]
    assert numba.n_steps == python.n_steps


def test_exponential_growth_stops_at_ln_bound():
    d = Diagram()
    d.add("i", Integrator(initial=1.0))
    d.add("g", Gain(1.0))
    d.connect("i.y", "g.u")
    d.connect("g.y", "i.u")
    res = simulate(d, (0, 20), divergence_bound=1e3, rtol=1e-10, atol=1e-12, backend="numba")
    python = simulate(d, (0, 20), divergence_bound=1e3, rtol=1e-10, atol=1e-12)
    assert res.status == "diverged"
    assert abs(res.t_stop - np.log(1e3)) < 1e-9
    assert abs(res.t_stop - python.t_stop) < 2e-12 * res.t_stop       # the bisection's resolution: 1e-12 t


def lti_loop(seed):
    """A random stable feedback loop (as tests/evals/test_lti_loops.py) and its closed loop."""
    rng = np.random.default_rng(100 + seed)
    while True:
        poles = -rng.uniform(0.5, 4.0, size=2)
        g2 = ct.tf([rng.uniform(0.5, 2.0)], np.poly(poles))
        g1 = ct.tf([1.0, rng.uniform(0.5, 2.0)], [1.0, rng.uniform(1.0, 3.0)])
        k = rng.uniform(0.2, 1.5)
        closed = ct.feedback(ct.series(g1, g2), k)
        if np.all(np.real(ct.poles(closed)) < -0.1):
            break
    d = Diagram()
    d.add("step", Step())
    d.add("error", Sum("+-"))
    d.add("g1", TransferFunction(g1))
    d.add("g2", TransferFunction(g2))
    d.add("k", Gain(k))
    d.connect("step.y", "error.u0")
    d.connect("error.y", "g1.u")
    d.connect("g1.y", "g2.u")
    d.connect("g2.y", "k.u")
    d.connect("k.y", "error.u1")
    return d, closed


@pytest.mark.parametrize("seed", range(3))
def test_lti_feedback_loops_match_python_control(seed):
    d, closed = lti_loop(seed)
    t = np.linspace(0, 8, 81)
    res = simulate(d, (0, 8), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t, backend="numba")
    assert res.status == "success"
    np.testing.assert_allclose(res.signal("g2.y")[0], ct.step_response(closed, T=t).outputs, atol=1e-7)


def test_breakpoints_and_tstops_restart_as_the_hybrid_loop_does():
    d = Diagram()
    d.add("step", Step(time=1.0, final=2.0))
    d.add("lag", TransferFunction([1.0], [0.5, 1.0]))
    d.connect("step.y", "lag.u")
    t_eval = np.linspace(0, 3, 31)          # 1.0 is on it: the value just after the breakpoint
    for options in ({}, {"t_eval": t_eval}, {"tstops": [0.5, 2.25]}, {"t_eval": t_eval, "tstops": [2.0]}):
        python = simulate(d, (0, 3), **options)
        numba = simulate(d, (0, 3), backend="numba", **options)
        assert numba.n_steps == python.n_steps and numba.nfev == python.nfev, options
        np.testing.assert_allclose(numba.t, python.t, rtol=1e-9)
        assert rel(numba.x, python.x) < 1e-9
    exact = np.where(t_eval < 1, 0.0, 2.0 * (1 - np.exp(-(t_eval - 1) / 0.5)))
    res = simulate(d, (0, 3), t_eval=t_eval, rtol=1e-10, atol=1e-12, backend="numba")
    np.testing.assert_allclose(res.signal("lag.y")[0], exact, atol=1e-8)


def test_a_parameter_batch_runs_each_variant_on_its_own_steps():
    system = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    gammas = np.linspace(1.0, 5.0, 5)
    t_eval = np.linspace(0, 100, 101)
    python = simulate(system, (0, 100), t_eval=t_eval, params={"feedback_loop.parameter_estimates.gamma": gammas})
    numba = simulate(system, (0, 100), t_eval=t_eval, backend="numba",
                     params={"feedback_loop.parameter_estimates.gamma": gammas})
    assert numba.status == python.status
    np.testing.assert_array_equal(np.isnan(numba.diverged_at), np.isnan(python.diverged_at))
    alive = ~np.isnan(python.diverged_at)
    np.testing.assert_allclose(numba.diverged_at[alive], python.diverged_at[alive], rtol=1e-6)
    both = np.isfinite(python.x) & np.isfinite(numba.x)
    np.testing.assert_array_equal(np.isfinite(python.x), np.isfinite(numba.x))
    assert rel(numba.x[both], python.x[both]) < 1e-8
    for j, gamma in enumerate(gammas[:2]):      # a column is a separate run of its variant
        one = simulate(system, (0, 100), t_eval=t_eval, backend="numba",
                       params={"feedback_loop.parameter_estimates.gamma": gamma})
        np.testing.assert_allclose(numba.x[..., j], one.x, rtol=1e-12, atol=1e-12)


def test_a_new_parameter_value_or_batch_compiles_nothing():
    system = compile(mrac.rohrs_diagram(mrac.NOMINAL_PLANT))
    name = "feedback_loop.parameter_estimates.gamma"
    simulate(system, (0, 5), backend="numba")
    simulate(system, (0, 5), backend="numba", params={name: np.array([1.0, 2.0])})
    before = compile_stats()
    for params in ({name: 2.0}, {name: np.linspace(1, 3, 7)}, {"feedback_loop.plant_model.num": [3.0],
                                                               name: 1.0}):
        res = simulate(system, (0, 5), backend="numba", params=params)
        assert res.status == "success"
    after = compile_stats()
    assert after["compiled"] == before["compiled"]
    assert after["modules"] == before["modules"]


def test_a_new_plant_value_gives_the_new_trajectory():
    system = compile(mrac.rohrs_diagram(mrac.NOMINAL_PLANT))
    t_eval = np.linspace(0, 10, 11)
    params = {"feedback_loop.plant_model.num": [3.0]}
    python = simulate(system, (0, 10), t_eval=t_eval, params=params)
    numba = simulate(system, (0, 10), t_eval=t_eval, params=params, backend="numba")
    assert rel(numba.x, python.x) < 1e-9


class Opaque(Block):
    """A lag whose deriv() reads its input with float(): it does not trace, so the compiled backend
    cannot run it (one sample at a time only, too: not the batch rule)."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.array([float(u["u"][0]) - float(x[0])])


def opaque_loop():
    d = Diagram()
    d.add("r", Step())
    d.add("lag", Opaque())
    d.connect("r.y", "lag.u")
    return d


def test_a_block_that_does_not_trace_is_refused_by_name_and_runs_with_auto():
    with pytest.raises(NotCompilable, match=r"block 'lag' \(Opaque\): deriv does not trace .*float"):
        simulate(opaque_loop(), (0, 1), backend="numba")
    res = simulate(opaque_loop(), (0, 1), backend="auto")          # no warning: the result says why
    assert res.backend == "python"
    assert re.search(r"block 'lag' \(Opaque\): deriv does not trace .*float", res.backend_reason)
    np.testing.assert_allclose(res.x[0, -1], 1 - np.exp(-1), rtol=1e-5)


def test_a_function_numba_cannot_compile_is_refused_naming_the_block():
    names = {"a": 1.0}
    d = Diagram()
    d.add("r", Source(lambda t: names["a"] * t))          # a dict lookup: not numba
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "lag.u")
    with pytest.raises(NotCompilable, match=r"numba could not compile.*\['r'\]"):
        simulate(d, (0, 1), backend="numba")
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlockflowWarning)      # auto: no warning, the reason is recorded
        res = simulate(d, (0, 1), backend="auto")
    assert res.backend == "python" and "numba could not compile" in res.backend_reason
    np.testing.assert_allclose(res.x[0, -1], np.exp(-1.0), rtol=1e-5)      # x' = t - x from 0: t - 1 + e^-t


@pytest.mark.parametrize("options, words", [
    ({"method": "LSODA"}, "method 'LSODA' has no compiled loop"),
    ({"method": "BDF", "params": {"lag.den": np.array([[1.0, 1.0], [1.0, 2.0]]).T}}, "method 'BDF' has no"),
])
def test_options_without_a_compiled_loop_are_refused(options, words):
    d = Diagram()
    d.add("r", Step())
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "lag.u")
    with pytest.raises(NotCompilable, match=words):
        simulate(d, (0, 1), backend="numba", **options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = simulate(d, (0, 1), backend="auto", **options)
    assert res.status == "success" and res.backend == "python" and words in res.backend_reason
    assert [w for w in caught if issubclass(w.category, BlockflowWarning)] == []     # said in the result


PERIOD = 0.1
PLANT = ct.tf([1.0], [1.0, 0.6, 1.0])                         # lightly damped second order
CONTROLLER = ct.tf([0.8, -0.6], [1.0, -1.0], PERIOD)          # a discrete PI: (0.8 z - 0.6)/(z - 1)


def digital_loop():
    """The digital loop of tests/evals/test_hybrid_refs.py (which checks it against python-control on both
    backends): a discrete PI, a ZOH and a continuous plant."""
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("e", Sum("+-"))
    d.add("ctrl", DiscreteTransferFunction(CONTROLLER))
    d.add("zoh", ZeroOrderHold(PERIOD))
    d.add("plant", TransferFunction(PLANT))
    d.connect("r.y", "e.u0")
    d.connect("plant.y", "e.u1")
    d.connect("e.y", "ctrl.u")
    d.connect("ctrl.y", "zoh.u")
    d.connect("zoh.y", "plant.u")
    return d


@pytest.mark.parametrize("t_eval", [None, np.linspace(0, 3, 61)])
def test_sample_hits_run_as_the_python_hybrid_loop(t_eval):
    python = simulate(digital_loop(), (0.0, 3.0), t_eval=t_eval)
    numba = simulate(digital_loop(), (0.0, 3.0), t_eval=t_eval, backend="numba")
    assert numba.status == python.status == "success"
    assert numba.n_steps == python.n_steps and numba.nfev == python.nfev
    # Both sides of each hit are recorded at the same instants; the step times between them come from the
    # error estimate, a difference of nearly equal sums whose rounding moves them by ~1e-8 relative.
    hits = np.isin(python.t, np.arange(31) * PERIOD)
    np.testing.assert_array_equal(np.isin(numba.t, np.arange(31) * PERIOD), hits)
    np.testing.assert_allclose(numba.t, python.t, rtol=1e-7)
    assert rel(numba.x[:, hits], python.x[:, hits]) < 1e-9
    np.testing.assert_allclose(numba.held, python.held, rtol=1e-9, atol=1e-12)


def thermostat():
    """The relay thermostat of tests/evals/test_hybrid_refs.py: a first-order room under a Relay with hysteresis."""
    d = Diagram()
    d.add("room", StateSpace([[-0.5]], [[10.0]], [[1.0]], x0=3.0))
    d.add("r", Constant(8.0))
    d.add("e", Sum("+-"))
    d.add("relay", Relay(on_threshold=1.0, off_threshold=-1.0))
    d.connect("r.y", "e.u0")
    d.connect("room.y", "e.u1")
    d.connect("e.y", "relay.u")
    d.connect("relay.y", "room.u")
    return d


@pytest.mark.parametrize(("method", "rtol"), [("RK23", 1e-7), ("RK45", 1e-10), ("DOP853", 1e-10)])
def test_state_events_fire_where_the_python_loop_fires_them(method, rtol):
    # (The evals locate the events of a Relay, a Saturation and a ball against analytic times and scipy on both
    # backends: tests/evals/test_hybrid_refs.py.) Here: the same run, event for event and step for step.
    options = dict(method=method, rtol=rtol, atol=rtol * 1e-2, t_eval=np.linspace(0.0, 20.0, 201))
    python = simulate(thermostat(), (0.0, 20.0), **options)
    numba = simulate(thermostat(), (0.0, 20.0), backend="numba", **options)
    assert numba.status == python.status == "success"
    assert [ev.name for ev in numba.events] == [ev.name for ev in python.events]
    assert len(numba.events) > 10
    np.testing.assert_allclose([ev.t for ev in numba.events], [ev.t for ev in python.events], rtol=0, atol=1e-12)
    assert abs(numba.n_steps - python.n_steps) <= 0.01 * python.n_steps
    assert rel(numba.x, python.x) < 1e-9


def test_a_guard_form_is_not_read_the_traced_guards_run():
    class PlainRelay(Relay):                        # an old-style block: its form says "no guards"
        def guard_form(self, p):
            return None

    d = thermostat()
    d.replace("relay", PlainRelay(on_threshold=1.0, off_threshold=-1.0))
    options = dict(rtol=1e-10, atol=1e-12)
    with pytest.warns(DeprecationWarning, match="PlainRelay defines guard_form"):
        numba = simulate(d, (0.0, 10.0), backend="numba", **options)
    python = simulate(d, (0.0, 10.0), **options)
    assert [ev.name for ev in numba.events] == [ev.name for ev in python.events] and len(python.events) > 2
    np.testing.assert_allclose([ev.t for ev in numba.events], [ev.t for ev in python.events], rtol=0, atol=1e-12)


def test_an_unknown_backend_is_a_parameter_error():
    with pytest.raises(ParameterError, match="backend got 'fortran'"):
        simulate(opaque_loop(), (0, 1), backend="fortran")


def test_without_numba_the_message_says_to_reinstall_it(monkeypatch):
    import blockflow.compiled as compiled

    monkeypatch.setattr(compiled, "numba_available", lambda: False)
    with pytest.raises(OptionalDependencyError, match=r"a dependency of blockflow .*pip install --force-reinstall numba"):
        simulate(opaque_loop(), (0, 1), backend="numba")
    res = simulate(opaque_loop(), (0, 1), backend="auto")       # auto: the Python backend, silently
    assert res.status == "success"


def test_a_second_process_loads_the_compiled_code_from_the_disk_cache(tmp_path):
    script = textwrap.dedent("""
        import json
        from blockflow import Diagram, simulate
        from blockflow.compiled import compile_stats
        from blocks import Step, TransferFunction
        d = Diagram()
        d.add("r", Step())
        d.add("lag", TransferFunction([1.0], [0.25, 1.0]))
        d.connect("r.y", "lag.u")
        res = simulate(d, (0, 2), backend="numba")
        print(json.dumps({**compile_stats(), "x": float(res.x[0, -1])}))
    """)
    env = {**os.environ, "BLOCKFLOW_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
            for _ in range(2)]
    import json

    first, second = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert first["compiled"] > 0
    assert second["compiled"] == 0 and second["cache_hits"] > 0
    assert first["x"] == second["x"]
    np.testing.assert_allclose(first["x"], 1 - np.exp(-8), rtol=1e-5)


def test_a_distributed_batch_runs_compiled_on_the_workers():
    from concurrent.futures import ThreadPoolExecutor

    system = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    params = {"feedback_loop.parameter_estimates.gamma": np.linspace(1.0, 5.0, 6)}
    t_eval = np.linspace(0, 100, 51)
    local = simulate(system, (0, 100), t_eval=t_eval, params=params, backend="numba")
    with ThreadPoolExecutor(2) as pool:
        spread = simulate(system, (0, 100), t_eval=t_eval, params=params, backend="numba", executor=pool,
                          chunk_size=3)
    np.testing.assert_array_equal(spread.x, local.x)
    np.testing.assert_array_equal(spread.diverged_at, local.diverged_at)


def test_a_functions_cache_key_holds_its_code_closure_and_module():
    from blockflow.compiled.writer import _fingerprint

    def make(a):
        return lambda t: a * np.sin(t)

    one, same, other = make(1.0), make(1.0), make(2.0)
    assert _fingerprint(one) == _fingerprint(same)
    assert _fingerprint(one) != _fingerprint(other)          # the closed-over value is in the key
    moved = make(1.0)
    moved.__module__ = "__main__"                            # numba's cache refers to a function by module
    assert _fingerprint(moved) != _fingerprint(one)


def integrated(func):
    """∫ func: a Source into an Integrator."""
    d = Diagram()
    d.add("s", Source(func))
    d.add("i", Integrator())
    d.connect("s.y", "i.u")
    return d


def test_functions_that_differ_only_in_defaults_globals_or_big_arrays_do_not_share_compiled_code():
    # A default argument (the loop-lambda idiom), a closed-over array longer than numpy's repr shows, a helper:
    table_a, table_b = np.zeros(2000), np.zeros(2000)
    table_a[1500], table_b[1500] = 1.0, 3.0
    cases = [(lambda t, w=w: np.sin(w * t)) for w in (1.0, 3.0)]
    cases += [(lambda t, tb=tb: tb[1500] * np.sin(t)) for tb in (table_a, table_b)]
    for func in cases:
        python = simulate(integrated(func), (0, 2), t_eval=[2.0], rtol=1e-10, atol=1e-12)
        numba = simulate(integrated(func), (0, 2), t_eval=[2.0], rtol=1e-10, atol=1e-12, backend="numba")
        np.testing.assert_allclose(numba.x, python.x, rtol=1e-9)


def test_numpy_ufuncs_and_math_builtins_run_as_sources():
    for func in (np.sin, math.cos):
        python = simulate(integrated(func), (0, 2), t_eval=[2.0], rtol=1e-10, atol=1e-12)
        numba = simulate(integrated(func), (0, 2), t_eval=[2.0], rtol=1e-10, atol=1e-12, backend="numba")
        np.testing.assert_allclose(numba.x, python.x, rtol=1e-9)


def test_a_gain_swept_through_zero_compiles_nothing_new():
    d = Diagram()
    d.add("s", Step())
    d.add("g", Gain(2.0))
    d.add("i", Integrator())
    d.connect("s.y", "g.u")
    d.connect("g.y", "i.u")
    system = compile(d)
    simulate(system, (0.5, 2), backend="numba")
    before = compile_stats()
    for k in (0.0, -1.0, 1.0):
        res = simulate(system, (0.5, 2), backend="numba", params={"g.k": k})
        np.testing.assert_allclose(res.x[0, -1], 1.5 * k, atol=1e-9)
    assert compile_stats()["modules"] == before["modules"]
    assert compile_stats()["compiled"] == before["compiled"]


def test_a_batch_with_breakpoints_runs_compiled_each_column_a_separate_run():
    d = Diagram()
    d.add("s", Step(time=1.0))
    d.add("g", Gain(1.0))
    d.add("i", Integrator())
    d.connect("s.y", "g.u")
    d.connect("g.y", "i.u")
    res = simulate(d, (0, 2), backend="numba", params={"g.k": np.array([1.0, 2.0])}, t_eval=[1.0, 2.0])
    assert res.backend == "numba"
    np.testing.assert_allclose(res.x[0, -1], [1.0, 2.0], rtol=1e-6)
    for j, k in enumerate([1.0, 2.0]):
        one = simulate(d, (0, 2), backend="numba", params={"g.k": k}, t_eval=[1.0, 2.0])
        np.testing.assert_allclose(res.x[..., j], one.x, rtol=1e-12, atol=1e-12)
