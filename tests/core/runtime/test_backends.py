"""Every backend against the plain plan (the reference), and parameters as runtime data.

The differential tests run the plain and fused backends on random
diagrams (hypothesis), on the MRAC loop, for one sample and for batches, and on
block and port names that collide with the names the fused sources' code uses. Then:
the one place that chooses a backend, refusals that say why, parameter
changes that rebuild nothing, one System evaluated from several threads, and
``simulate(diagram)`` reusing its compiled system until the diagram changes.
"""

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fused import random_diagram

from blockflow import Block, Diagram, LinearForm, ScalarForm, compile, simulate
from blockflow.runtime.backend import BACKENDS, BackendError, choose_backend
from blocks import Constant, Gain, GradientAdapter, Sensor, Sine, Source, Step, Sum, TransferFunction
from examples import mrac


def backends_of(system, batched):
    """Each backend that can serve ``system`` for calls of this shape, by name."""
    # "generated" (deprecated) is the fused plan: the same backend, not another one to compare.
    return {kind: choose_backend(system, batched=batched, kind=kind) for kind in BACKENDS if kind != "generated"}


def assert_backends_agree(system, rng, n_samples=4, batch=5):
    reference = choose_backend(system, batched=False, kind="plain")
    for name, backend in backends_of(system, batched=False).items():
        for _ in range(n_samples):
            x = rng.normal(size=system.n_states)
            t = float(rng.uniform(0, 10))
            want = reference.rhs(t, x)
            np.testing.assert_allclose(backend.rhs(t, x), want, rtol=1e-12, atol=1e-12, err_msg=f"{name} rhs")
            sources = getattr(backend.plan, "_sources", None)
            if sources is not None:       # the sources' generated function against their blocks
                np.testing.assert_allclose(sources(t), backend.plan._calls_at(t, x, backend.params), rtol=1e-14)
            for got, want in zip(backend.outputs(t, x), reference.outputs(t, x), strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=f"{name} outputs")
    xb = rng.normal(size=(system.n_states, batch))
    tb = rng.uniform(0, 10, size=batch)
    for name, backend in backends_of(system, batched=True).items():
        np.testing.assert_allclose(backend.rhs(tb, xb), reference.rhs(tb, xb), rtol=1e-12, atol=1e-12,
                                   err_msg=f"{name} batched rhs")
        f, g = backend.drift_diffusion(tb, xb)
        f_ref, g_ref = reference.drift_diffusion(tb, xb)
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_blocks=st.integers(1, 30))
def test_every_backend_equals_the_plain_plan_on_random_diagrams(seed, n_blocks):
    rng = np.random.default_rng(seed)
    system = compile(random_diagram(rng, n_blocks))
    assert_backends_agree(system, rng)


@pytest.mark.parametrize("plant", ["nominal", "truth"])
def test_every_backend_equals_the_plain_plan_on_mrac(plant):
    system = compile(mrac.rohrs_diagram(mrac.NOMINAL_PLANT if plant == "nominal" else mrac.TRUTH_PLANT))
    assert system.backend(batched=False).name == "fused"
    assert system.backend(batched=True).name == "fused"
    assert_backends_agree(system, np.random.default_rng(7), n_samples=10)


# Names the generated code and the fused sources use for their own variables.
GENERATED_NAMES = ["x0", "x1", "s1", "s2", "d0", "k0", "k1", "p0", "p1", "_y", "_d", "_b1", "_n1", "_p1", "_k",
                   "_f0_f", "math", "_array", "_conform", "_float", "rhs", "_make", "lambda_", "u0", "t_", "x_"]


class Odd(Block):
    """A block whose ports are named like the generator's own variables, with
    a scalar form (``out = a * k0 + s1``, ``x' = -x + rhs``) or no form at all."""

    def __init__(self, inputs, outputs, *, form: bool, gain: float = 1.5) -> None:
        super().__init__()
        self._form = form
        for name in inputs:
            self.add_input(name, 1)
        self._ins = tuple(inputs)
        self.add_state("state", 1, initial=0.1)
        self.add_output(outputs[0], 1, depends_on=inputs)
        self.add_output(outputs[1], 1, depends_on=())
        self._outs = tuple(outputs)
        self.add_param("a", gain)

    def output(self, t, x, u, p):
        total = sum(u[name] for name in self._ins)
        return {self._outs[0]: p["a"] * total + x, self._outs[1]: x}

    def deriv(self, t, x, u, p):
        return -x + np.sin(t) * u[self._ins[0]]

    def scalar_form(self, p):
        if not self._form or np.ndim(p["a"]):
            return None
        total = " + ".join(f"{{{name}[0]}}" for name in self._ins)
        return ScalarForm(outputs={self._outs[0]: [f"{{p[a]}} * ({total}) + {{x[0]}}"], self._outs[1]: ["{x[0]}"]},
                          derivs=[f"-{{x[0]}} + math.sin({{t}}) * {{{self._ins[0]}[0]}}"])


class OddLinear(Block):
    """A linear block with colliding port names: ``y = c x + g u``, ``x' = -x + u``."""

    def __init__(self, inp, out, gain=2.0) -> None:
        super().__init__()
        self.add_input(inp, 1)
        self.add_output(out, 1)
        self.add_state("state", 1, initial=-0.2)
        self.add_param("g", gain)
        self._in, self._out = inp, out

    def output(self, t, x, u, p):
        return {self._out: 0.5 * x + p["g"] * u[self._in]}

    def deriv(self, t, x, u, p):
        return -x + u[self._in]

    def linear_form(self, p):
        if np.ndim(p["g"]):
            return None
        return LinearForm(C={self._out: [[0.5]]}, D={(self._out, self._in): [[float(p["g"])]]},
                          A=[[-1.0]], B={self._in: [[1.0]]})


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_names_that_collide_with_the_generator(data):
    names = st.sampled_from(GENERATED_NAMES)
    d = Diagram()
    d.add(data.draw(names, "source name"), Sine(omega=1.3))
    source = next(iter(d.blocks))
    previous = f"{source}.y"
    used = {source}
    for _ in range(data.draw(st.integers(1, 5), "blocks")):
        block_name = data.draw(names.filter(lambda n: n not in used), "block name")
        used.add(block_name)
        ports = data.draw(st.lists(names, min_size=4, max_size=4, unique=True), "ports")
        kind = data.draw(st.sampled_from(["scalar", "call", "linear"]), "kind")
        if kind == "linear":
            block = OddLinear(ports[0], ports[1], gain=data.draw(st.floats(-3, 3), "gain"))
            out = ports[1]
        else:
            block = Odd(ports[:2], ports[2:], form=kind == "scalar")
            out = ports[2]
        d.add(block_name, block)
        for port in block.inputs:
            d.connect(previous, f"{block_name}.{port}")
        previous = f"{block_name}.{out}"
    system = compile(d)
    assert_backends_agree(system, np.random.default_rng(data.draw(st.integers(0, 1000), "seed")))
    # The same names through a whole run: the fused plan against the reference.
    ref = simulate(system.with_backend("plain"), (0, 2), t_eval=[2.0])
    res = simulate(system, (0, 2), t_eval=[2.0])
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-9, atol=1e-12)


# -- the one place that chooses ----------------------------------------------------
def test_auto_choice_by_call_shape_and_diagram():
    loop = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    assert (loop.backend(False).name, loop.backend(True).name) == ("fused", "fused")
    assert loop.with_params({"feedback_loop.parameter_estimates.gamma": np.array([1.0, 2.0])}).backend(
        False).name == "fused"
    chain = Diagram()
    chain.add("u", Step())
    chain.add("lag", Sensor(0.5))
    chain.connect("u.y", "lag.u")
    assert compile(chain).backend(False).name == "fused"       # linear throughout: one matrix product
    assert compile(chain).with_backend("plain").backend(False).name == "plain"


def test_the_deprecated_generated_backend_is_the_fused_plan_with_a_warning():
    loop = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    batch = loop.with_params({"feedback_loop.parameter_estimates.gamma": np.array([1.0, 2.0])})
    for system in (loop, batch):
        with pytest.warns(DeprecationWarning, match=r"with_backend\('generated'\) is deprecated.*fused"):
            generated = system.with_backend("generated")
        assert generated.backend_kind == "fused"
        assert generated.backend(False).name == generated.backend(True).name == "fused"
        x = np.linspace(-1, 1, loop.n_states)
        np.testing.assert_allclose(generated.rhs(0.3, x), system.with_backend("plain").rhs(0.3, x), rtol=1e-12)
    assert loop.generated_source is None             # deprecated: there is no generated Python rhs


def test_a_backend_asked_for_by_name_that_cannot_serve_says_why():
    loop = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    with pytest.raises(BackendError, match="not known"):
        loop.with_backend("numba")
    with pytest.raises(BackendError, match="not known"):
        choose_backend(loop, batched=False, kind="fast")


def test_a_staged_schedule_refuses_fused_and_generated():
    class Mixed(Block):
        """y1 = u (feedthrough), y2 = x (none): a loop through it must be evaluated in stages."""

        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y1", 1, depends_on=("u",))
            self.add_output("y2", 1, depends_on=())
            self.add_state("x", 1, initial=1.0)

        def output(self, t, x, u, p):
            return {"y1": u["u"], "y2": x}

        def deriv(self, t, x, u, p):
            return -x

    d = Diagram()
    d.add("m", Mixed())
    d.add("g", Gain(2.0))
    d.connect("m.y2", "g.u")
    d.connect("g.y", "m.u")
    system = compile(d)
    assert system.backend(False).name == "plain"
    with pytest.raises(BackendError, match="in stages"):
        system.with_backend("fused").backend(False)
    with pytest.warns(DeprecationWarning), pytest.raises(BackendError, match="in stages"):
        system.with_backend("generated").backend(False)


# -- parameters as runtime data -------------------------------------------------------
def test_a_parameter_change_rebuilds_no_structure():
    loop = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    x = np.linspace(-1, 1, loop.n_states)
    loop.rhs(0.3, x), loop.rhs(0.3, np.stack([x, x], axis=1))
    fused = loop._structure("fused")
    for gamma in (0.5, 2.0, 5.0):
        changed = loop.with_params({"feedback_loop.parameter_estimates.gamma": gamma})
        assert changed._structure("fused") is fused
        # Independent of with_params: the loop built with that gamma and compiled afresh.
        built = compile(mrac.mrac_diagram(mrac.TRUTH_PLANT, r=Constant(2.0),
                                          n=Source(lambda t: 0.5 * np.sin(16.1 * t)), gamma=gamma))
        want = built.with_backend("plain").rhs(0.3, x)
        np.testing.assert_allclose(changed.rhs(0.3, x), want, rtol=1e-14)
        np.testing.assert_allclose(changed.rhs(0.3, np.stack([x, x], axis=1))[:, 1], want, rtol=1e-14)
        assert not np.allclose(want, loop.with_backend("plain").rhs(0.3, x))


def test_a_changed_chain_lag_refills_values_only():
    d = Diagram()
    d.add("u", Step())
    previous = "u.y"
    for i in range(50):
        d.add(f"lag{i}", Sensor(1.0))
        d.connect(previous, f"lag{i}.u")
        previous = f"lag{i}.y"
    system = compile(d)
    x = np.linspace(0, 1, 50)
    system.rhs(0.0, x)
    first = system.with_params({"lag10.tau": 0.8})
    first.rhs(0.0, x)
    second = first.with_params({"lag10.tau": 0.9})
    assert second._structure("fused") is first._structure("fused")
    want = second.with_backend("plain").rhs(0.0, x)
    np.testing.assert_allclose(second.rhs(0.0, x), want, rtol=1e-14)
    # An independent reference: row 10 is (x9 - x10) / 0.9.
    assert want[10] == pytest.approx((x[9] - x[10]) / 0.9, rel=1e-14)


def test_a_zero_coefficient_made_nonzero_keeps_the_structure():
    # Parameters are symbols in the traces: a coefficient that is 0 is an entry like any other, so a new
    # value refills the fused matrices instead of building new ones.
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Gain(0.0))
    d.add("s", Sum("++"))
    d.add("lag", Sensor(0.5))
    d.connect("c.y", "g.u")
    d.connect("g.y", "s.u0")
    d.connect("lag.y", "s.u1")
    d.connect("s.y", "lag.u")
    system = compile(d)
    x = np.array([0.25])
    np.testing.assert_allclose(system.rhs(0.0, x), [0.0])
    changed = system.with_params({"g.k": 3.0})
    assert changed._structure("fused") is system._structure("fused")
    np.testing.assert_allclose(changed.rhs(0.0, x), [(3.0 + 0.25 - 0.25) / 0.5])


def test_scalar_forms_read_parameters_at_call_time():
    d = Diagram()
    d.add("src", Sine(amplitude=2.0, omega=3.0))
    d.add("ad", GradientAdapter(1, 1.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("src.y", "plant.u")
    d.connect("plant.y", "ad.e")
    d.connect("src.y", "ad.w")
    system = compile(d)
    assert system.backend(False).name == "fused"
    structure = system._structure("fused")
    x = np.array([0.3, -0.7])
    for values in ({"ad.gamma": 4.0}, {"src.amplitude": -1.0, "src.omega": 0.5}):
        changed = system.with_params(values)
        assert changed._structure("fused") is structure     # the same structure, other values
        np.testing.assert_allclose(changed.rhs(1.1, x), changed.with_backend("plain").rhs(1.1, x), rtol=1e-14)


# -- re-entrancy -----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["plain", "fused"])
def test_one_system_from_several_threads_gives_the_serial_results(kind):
    system = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT)).with_backend(kind)
    rng = np.random.default_rng(11)
    points = [(float(rng.uniform(0, 50)), rng.normal(size=system.n_states)) for _ in range(200)]
    batches = [(rng.uniform(0, 50, size=4), rng.normal(size=(system.n_states, 4))) for _ in range(50)]
    serial = [system.rhs(t, x) for t, x in points]
    serial_b = [system.signals(t, x)["feedback_loop.control.y"] for t, x in batches]
    results, errors = {}, []

    def work(k):
        try:
            for _ in range(3):
                results[k] = ([system.rhs(t, x) for t, x in points],
                              [system.signals(t, x)["feedback_loop.control.y"] for t, x in batches])
        except Exception as exc:      # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(6)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    for rhs_values, signal_values in results.values():
        for got, want in zip(rhs_values, serial, strict=True):
            np.testing.assert_array_equal(got, want)
        for got, want in zip(signal_values, serial_b, strict=True):
            np.testing.assert_array_equal(got, want)


def test_simulations_in_threads_equal_serial_runs():
    system = compile(mrac.rohrs_diagram(mrac.NOMINAL_PLANT))
    name = "feedback_loop.parameter_estimates.gamma"
    gammas = [0.5, 1.0, 2.0, 3.0]
    serial = [simulate(system, (0, 5), params={name: g}).x for g in gammas]
    out = [None] * len(gammas)

    def work(i):
        out[i] = simulate(system, (0, 5), params={name: gammas[i]}).x

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(gammas))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for got, want in zip(out, serial, strict=True):
        np.testing.assert_array_equal(got, want)


# -- simulate(diagram) reuses its compiled system ---------------------------------------
def _loop():
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(2.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    for src, dst in [("r.y", "e.u0"), ("e.y", "k.u"), ("k.y", "plant.u"), ("plant.y", "e.u1")]:
        d.connect(src, dst)
    return d


def test_simulate_diagram_reuses_the_compiled_system_until_it_changes():
    d = _loop()
    first = simulate(d, (0, 1))
    again = simulate(d, (0, 1))
    assert again.system is first.system
    d.replace("k", Gain(4.0))
    changed = simulate(d, (0, 1))
    assert changed.system is not first.system
    # Steady state of k / (s + 1 + k) for a unit step: 4/5 after the change, against 2/3 before.
    long = simulate(d, (0, 40))
    assert long.x[0, -1] == pytest.approx(4 / 5, rel=1e-6)


def test_a_change_inside_a_subsystem_invalidates_the_cache():
    inner = _loop()
    inner.expose_output("y", "plant.y")
    d = Diagram()
    d.add("loop", inner)
    first = simulate(d, (0, 1))
    assert simulate(d, (0, 1)).system is first.system
    d.blocks["loop"].replace("k", Gain(9.0))                   # changed through the subsystem itself
    after = simulate(d, (0, 40))
    assert after.system is not first.system
    assert after.x[0, -1] == pytest.approx(9 / 10, rel=1e-6)


def test_inputs_that_may_change_in_place_are_compiled_each_time():
    d = Diagram()
    d.add("lag", Sensor(1.0))
    d.expose_input("r", "lag.u")
    level = np.array([1.0])
    first = simulate(d, (0, 30), inputs={"r": level})
    level[0] = 3.0                                              # changed in place: must be seen
    second = simulate(d, (0, 30), inputs={"r": level})
    assert first.x[0, -1] == pytest.approx(1.0, rel=1e-6) and second.x[0, -1] == pytest.approx(3.0, rel=1e-6)
    a, b = simulate(d, (0, 1), inputs={"r": 2.0}), simulate(d, (0, 1), inputs={"r": 2.0})
    assert a.system is b.system
    assert simulate(d, (0, 1), inputs={"r": 5.0}).system is not a.system


def test_a_block_changed_after_it_was_added_invalidates_the_cache():
    class Lag(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1, depends_on=())
            self.add_state("x", 1)

        def output(self, t, x, u, p):
            return {"y": x}

        def deriv(self, t, x, u, p):
            return u["u"] - x

        def diffusion(self, t, x, u, p):
            return 0.5 * np.ones_like(x)

    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("lag", Lag())
    d.connect("c.y", "lag.u")
    assert simulate(d, (0, 1)).method == "RK45"
    d.blocks["lag"].add_noise("x")                         # the block itself changed
    assert simulate(d, (0, 1), seed=1).method == "SRA1"


def test_the_cache_does_not_keep_a_diagram_alive():
    import gc
    import weakref

    class Controller:
        def __init__(self, diagram):
            self.diagram = diagram                          # an input that refers to its diagram

        def __call__(self, t):
            return 1.0

    d = Diagram()
    d.add("lag", Sensor(1.0))
    d.expose_input("r", "lag.u")
    simulate(d, (0, 1), inputs={"r": Controller(d)})
    ref = weakref.ref(d)
    del d
    gc.collect()
    assert ref() is None


def test_a_misspelt_form_is_not_read_the_traced_graph_runs():
    # Forms are deprecated: a scalar_form that would fail when run (a typo) is never used; the
    # fused plan calls the block's output() and gives its numbers exactly.
    class Typo(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1)

        def output(self, t, x, u, p):
            return {"y": np.tanh(u["u"])}

        def scalar_form(self, p):
            return ScalarForm(outputs={"y": ["math.tahn({u[0]})"]})      # misspelt: would fail when run

    d = Diagram()
    d.add("src", Sine())
    d.add("f", Typo())
    d.add("i", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("src.y", "f.u")
    d.connect("f.y", "i.u")
    with pytest.warns(DeprecationWarning, match="Typo defines scalar_form"):
        system = compile(d)
    assert system.backend(False).name == "fused"
    x = np.array([0.1])
    np.testing.assert_array_equal(system.rhs(0.5, x), system.with_backend("plain").rhs(0.5, x))
    np.testing.assert_allclose(system.rhs(0.5, x), [np.tanh(np.sin(0.5)) - 0.1], rtol=1e-15)


def test_the_sources_function_of_a_linear_diagram_equals_its_blocks():
    d = Diagram()
    d.add("a", Sine(amplitude=2.0, omega=3.0, phase=0.5, bias=1.0))
    d.add("b", Step(time=0.5, initial=-1.0, final=2.0))
    d.add("s", Sum("+-"))
    d.add("lag", Sensor(0.5))
    for src, dst in [("a.y", "s.u0"), ("b.y", "s.u1"), ("s.y", "lag.u")]:
        d.connect(src, dst)
    system = compile(d)
    backend = system.backend(False)
    assert backend.name == "fused" and backend.plan._sources is not None
    x = np.array([0.3])
    for t in (0.0, 0.25, 0.5, 2.0):
        np.testing.assert_allclose(backend.plan._sources(t), backend.plan._calls_at(t, x, backend.params), rtol=1e-15)
        u = 1.0 + 2.0 * np.sin(3.0 * t + 0.5) - (2.0 if t >= 0.5 else -1.0)      # written out by hand
        np.testing.assert_allclose(system.rhs(t, x), [(u - 0.3) / 0.5], rtol=1e-14)
    changed = system.with_params({"a.amplitude": -1.0, "b.final": 5.0})
    assert changed._structure("fused") is system._structure("fused")
    u = 1.0 - np.sin(3.0 * 2.0 + 0.5) - 5.0
    np.testing.assert_allclose(changed.rhs(2.0, x), [(u - 0.3) / 0.5], rtol=1e-14)


def test_unbatching_a_parameter_ends_the_batch():
    loop = compile(mrac.rohrs_diagram(mrac.TRUTH_PLANT))
    name = "feedback_loop.parameter_estimates.gamma"
    batch = loop.with_params({name: [0.5, 1.0, 2.0]})
    assert batch.param_batch == 3
    single = batch.with_params({name: 2.0})
    assert single.param_batch == 0 and single.backend(False).name == "fused"
    assert single.with_params({name: [1.0, 2.0]}).param_batch == 2
    x = np.linspace(-1, 1, loop.n_states)
    np.testing.assert_allclose(single.rhs(0.2, x), loop.with_params({name: 2.0}).with_backend("plain").rhs(0.2, x),
                               rtol=1e-14)
    assert simulate(single, (0, 1)).x.ndim == 2


def test_a_scalar_form_that_makes_its_names_objects_per_call_builds_one_structure():
    import functools

    class Table(Block):
        """y = gain * interp(u, xp, fp), its function built anew by every scalar_form call."""

        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1)
            self.add_param("gain", 1.0)

        def output(self, t, x, u, p):
            return {"y": p["gain"] * np.interp(u["u"], [0.0, 1.0], [0.0, 2.0])}

        def scalar_form(self, p):
            f = functools.partial(np.interp, xp=[0.0, 1.0], fp=[0.0, 2.0])
            return ScalarForm(outputs={"y": ["{p[gain]} * float({f}({u[0]}))"]}, names={"f": f})

    d = Diagram()
    d.add("src", Sine())
    d.add("tab", Table())
    d.add("lag", Sensor(0.5))
    d.connect("src.y", "tab.u")
    d.connect("tab.y", "lag.u")
    system = compile(d)
    x = np.array([0.2])
    assert system.backend(False).name == "fused"
    for gain in np.linspace(0.5, 3.0, 12):
        changed = system.with_params({"tab.gain": gain})
        np.testing.assert_allclose(changed.rhs(0.7, x), changed.with_backend("plain").rhs(0.7, x), rtol=1e-14)
    assert len(system._shared["fused"]) == 1              # one pattern: the names objects are values
