"""Every failure is a status or a clear BlockflowError: the reproducers of the
reliability review, each with its siblings."""

import warnings

import control as ct
import numpy as np
import pytest
from toy_blocks import Lag

import blockflow
from blockflow import (
    AlgebraicLoopError,
    Block,
    BlockEvaluationError,
    Diagram,
    ParameterError,
    ScalarForm,
    UnconnectedInputError,
    WidthMismatchError,
    WiringError,
    compile,
    simulate,
)
from blockflow.errors import BlockflowWarning
from blocks import Constant, Function, Gain, Sensor, Sine, Source, Step, Sum, TransferFunction

ODE = ["RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853"]


def _through_lag(source):
    d = Diagram()
    d.add("src", source)
    d.add("lag", TransferFunction([1], [1, 1]))
    d.connect("src.y", "lag.u")
    return d


def noisy_sensor():
    return Sensor(tau=0.1, noise=0.1)


def sqrt_of_sine():
    d = Diagram()
    d.add("s", Sine())
    d.add("f", Function(np.sqrt))
    d.add("p", TransferFunction([1], [1, 1]))
    d.connect("s.y", "f.u")
    d.connect("f.y", "p.u")
    return d


# -- 1. a solver that gives up ends with a status in words --------------------------
def noisy_sqrt_of_sine():
    d = sqrt_of_sine()
    d.add("sensor", noisy_sensor())
    d.connect("p.y", "sensor.u")
    return d


@pytest.mark.parametrize(("method", "noisy"), [*((m, False) for m in ODE), ("EM", False), ("Milstein", False),
                                               (None, True), ("SRA1", True), ("EM", True), ("Milstein", True)])
def test_nonfinite_value_names_time_block_and_state(method, noisy):
    kw = {"dt": 1e-3} if method in ("EM", "Milstein") or (method == "SRA1") else {}
    d = noisy_sqrt_of_sine() if noisy else sqrt_of_sine()
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # nothing printed: no RuntimeWarning, no UserWarning
        res = simulate(d, (0, 5), method=method, seed=3, **kw) if noisy else simulate(d, (0, 5), method=method,
                                                                                          **kw)
    assert res.status == "failed"
    assert "non-finite value" in res.message
    assert "block 'f' output 'y' is [nan]" in res.message
    assert "'p.x[0]'" in res.message
    t_fail = float(res.message.split("t = ")[1].split(":")[0])        # the last finite step
    assert np.pi - 0.1 < t_fail < np.pi + 1e-3           # sin(t) < 0 from t = pi on
    assert abs(res.t_stop - t_fail) < 1e-5 and res.t[-1] <= res.t_stop + 1e-12
    assert np.all(np.isfinite(res.x))                     # what came before is kept, finite


@pytest.mark.parametrize("method", ["RK45", "RK23", "DOP853", "BDF", "Radau", "LSODA", "dopri5", "dop853"])
def test_step_size_collapse_says_so(method):
    # A jump of 1e5 in the input at t = 0.5 that tolerances of 1e-13 cannot step across.
    d = _through_lag(Source(lambda t: 0.0 if t < 0.5 else 1e5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The message names the method as asked on the reference path; the compiled loop that serves
        # "dopri5" / "dop853" names the method it runs (RK45 / DOP853), so those two are pinned here.
        backend = "python" if method in ("dopri5", "dop853") else "auto"
        res = simulate(d, (0, 1), method=method, rtol=1e-13, atol=1e-13, backend=backend)
    assert res.status == "failed"
    assert f"failed at t = 0.5: the step size of {method} collapsed" in res.message
    assert "stiff" in res.message and "discontinuity" in res.message
    assert res.t[-1] <= 0.5 + 1e-12


def test_unstable_system_still_diverges():
    d = Diagram()
    d.add("s", Step())
    d.add("p", TransferFunction([1], [1, -1]))
    d.connect("s.y", "p.u")
    res = simulate(d, (0, 30))
    assert res.status == "diverged" and "diverged at t = " in res.message and "'p.x[0]'" not in res.message
    assert "|p.x[0]|" in res.message


# -- 3. no aliasing -------------------------------------------------------------------
def _sub():
    s = Diagram()
    s.add("plant", TransferFunction([1], [1, 2]))
    s.expose_input("u", "plant.u")
    s.expose_output("y", "plant.y")
    return s


def test_one_subsystem_added_twice_is_two_instances():
    s = _sub()
    a = Diagram()
    a.add("p1", s)
    a.add("p2", s)
    a.replace("p1.plant", TransferFunction([1], [1, 1]))
    assert a.blocks["p2"].blocks["plant"] is s.blocks["plant"]
    assert a.blocks["p1"].blocks["plant"] is not s.blocks["plant"]
    assert s.blocks["plant"].describe() == "1/(s + 2)"


def test_replace_does_not_touch_the_users_subsystem():
    loop = _sub()
    top = Diagram()
    top.add("feedback_loop", loop)
    top.replace("feedback_loop.plant", TransferFunction([1], [1, 3, 2]))
    assert loop.blocks["plant"].describe() == "1/(s + 2)"
    assert top.blocks["feedback_loop"].blocks["plant"].n_states == 2


def test_copy_remove_disconnect():
    d = Diagram()
    d.add("r", Step())
    d.add("g", Gain(2.0))
    d.add("p", TransferFunction([1], [1, 1]))
    d.connect("r.y", "g.u")
    d.connect("g.y", "p.u")
    c = d.copy()
    assert c.disconnect("p.u") == "g.y"
    assert d.source_of("p.u") == "g.y" and c.source_of("p.u") is None
    c.connect("r.y", "p.u")
    removed = c.remove("g")
    assert isinstance(removed, Gain) and "g" not in c.blocks and "g" in d.blocks
    assert c.wires == [("r.y", "p.u")]
    res = simulate(c, (0, 1))
    np.testing.assert_allclose(res.state("p")[0, -1], 1 - np.exp(-1), rtol=1e-6)
    # The same checks and messages as connect.
    e = d.copy()
    e.disconnect("p.u")
    with pytest.raises(WiringError, match="input 'p.u' is not wired") as err:
        e.disconnect("p.u")
    assert (err.value.block, err.value.port) == ("p", "u")
    with pytest.raises(WiringError, match="has no input 'z'") as err:
        d.disconnect("p.z")
    assert (err.value.block, err.value.port) == ("p", "z")
    with pytest.raises(WiringError, match="no block 'q'"):
        d.remove("q")
    with pytest.raises(WiringError, match="not a port reference"):
        d.disconnect("p")


def test_remove_refuses_a_block_carrying_an_exposed_port_and_reaches_into_subsystems():
    top = Diagram()
    top.add("loop", _sub())
    with pytest.raises(WiringError, match="carries the exposed port"):
        top.remove("loop.plant")
    inner = Diagram()
    inner.add("a", Gain(1.0))
    inner.add("b", Gain(2.0))
    inner.connect("a.y", "b.u")
    inner.expose_input("u", "a.u")
    inner.expose_output("y", "a.y")
    top.add("inner", inner)
    top.remove("inner.b")
    assert list(top.blocks["inner"].blocks) == ["a"] and list(inner.blocks) == ["a", "b"]


# -- 4. wrong shapes are errors in simulate -------------------------------------------
class ScalarDeriv(Block):
    def __init__(self):
        super().__init__()
        self.add_output("y", 2, depends_on=())
        self.add_state("x", 2, initial=[1.0, 2.0])

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -1.0                              # one number for two states


def test_scalar_derivative_for_two_states_is_an_error():
    d = Diagram()
    d.add("b", ScalarDeriv())
    with pytest.raises(BlockEvaluationError, match=r"block 'b' deriv: returned shape \(\), expected shape \(2,\)") as e:
        simulate(d, (0, 1))
    assert e.value.block == "b" and e.value.stage == "deriv" and e.value.t == 0.0


class WideOutput(Block):
    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())

    def output(self, t, x, u, p):
        return {"y": np.array([1.0, 2.0])}


def test_wrong_width_output_is_an_error_on_every_path():
    d = Diagram()
    d.add("w", WideOutput())
    d.add("p", TransferFunction([1], [1, 1]))
    d.connect("w.y", "p.u")
    for kw in ({}, {"method": "dopri5"}, {"method": "EM", "dt": 0.1}, {"params": {"p.A": np.full((1, 1, 3), -1.0)}}):
        with pytest.raises(BlockEvaluationError, match=r"block 'w' output 'y': returned shape \(2,\)") as e:
            simulate(d, (0, 1), **kw)
        assert e.value.block == "w"


# -- 5. a Source that goes wrong part way through -------------------------------------
def test_source_returning_the_wrong_width_part_way():
    src = Source(lambda t: 1.0 if t < 0.5 else [5.0, 6.0, 7.0])
    for method in ("RK45", "dopri5", "LSODA"):
        with pytest.raises(BlockEvaluationError, match=r"block 'src' \(Source\)") as e:
            simulate(_through_lag(src), (0, 1), method=method)
        assert e.value.block == "src" and e.value.t >= 0.5
        assert "shape (3,)" in str(e.value)


def test_source_raising_part_way():
    def func(t):
        if t > 0.5:
            raise RuntimeError("sensor offline")
        return 1.0

    for method in ("RK45", "dopri5", "EM"):
        kw = {"dt": 0.01} if method == "EM" else {}
        with pytest.raises(BlockEvaluationError, match="RuntimeError in output.*sensor offline") as e:
            simulate(_through_lag(Source(func)), (0, 1), method=method, **kw)
        assert e.value.block == "src" and float(np.max(e.value.t)) > 0.5


# -- 6. code generation ------------------------------------------------------------------
class PortNamedX(Block):
    """y = 2 s^2 + x_in (nonlinear: generated code) with an input port named as given and a state s = 0.5."""

    def __init__(self, port="x"):
        super().__init__()
        self.port = port
        self.add_input(port, 1)
        self.add_output("y", 1)
        self.add_state("s", 1, initial=0.5)

    def output(self, t, x, u, p):
        return {"y": 2.0 * x * x + u[self.port]}

    def deriv(self, t, x, u, p):
        return np.zeros_like(x)


def test_any_port_name_gives_the_plain_answer():
    # Code written from the traced graph names its leaves by kind (state, input, time, parameter):
    # a port named x or t, or like a name the writers use themselves, cannot clash.
    for port in ("x", "t", "p", "u", "x0", "s1", "d0", "math", "_array", "rhs"):
        d = Diagram()
        d.add("c", Constant(5.0))
        d.add("b", PortNamedX(port))
        d.add("lag", Lag())
        d.connect("c.y", f"b.{port}")
        d.connect("b.y", "lag.u")
        system = compile(d)
        x = np.array([0.5, 0.25])
        np.testing.assert_array_equal(system.rhs(0.0, x), system.without_fusion().rhs(0.0, x))
        np.testing.assert_allclose(system.signals(0.0, x)["b.y"], [5.5])


class BadForm(Gain):
    def linear_form(self, p):
        return None

    def scalar_form(self, p):
        return ScalarForm(outputs={"y": ["{u[0]} * {missing}"]})


def test_a_form_with_an_unknown_field_is_not_read():
    # Forms are deprecated and never read: the block runs as its output() says.
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", BadForm(2.0))
    d.add("lag", Lag())
    d.connect("c.y", "g.u")
    d.connect("g.y", "lag.u")
    with pytest.warns(DeprecationWarning, match="BadForm defines linear_form, scalar_form"):
        system = compile(d)
    np.testing.assert_array_equal(system.signals(0.0, np.array([0.0]))["g.y"], [2.0])


# -- 7. signals of blocks that do not broadcast stay readable ---------------------------
class FloatCast(Block):
    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        return {"y": np.array([2.0 * float(u["u"][0])])}


@pytest.mark.parametrize("make", [FloatCast, lambda: Function(lambda u: u if abs(u) < 1 else np.sign(u))])
def test_scalar_only_block_signals_readable_with_one_warning(make):
    d = Diagram()
    d.add("s", Sine(amplitude=2.0))
    d.add("b", make())
    d.add("lag", TransferFunction([1], [1, 1]))
    d.connect("s.y", "b.u")
    d.connect("b.y", "lag.u")
    res = simulate(d, (0, 2), t_eval=np.linspace(0, 2, 21))
    assert res.status == "success"
    with pytest.warns(BlockflowWarning, match=r"block 'b' .* one sample at a time.*check_block") as record:
        y = res.signal("b.y")
    assert len(record) == 1
    u = 2.0 * np.sin(res.t)
    expected = 2.0 * u if make is FloatCast else np.clip(u, -1, 1)
    np.testing.assert_allclose(y[0], expected, rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res.signal("lag.y")                       # no second warning


def test_scalar_only_source_warns_once_and_matches():
    res = simulate(_through_lag(Source(lambda t: 1.0 if t < 0.5 else 0.0)), (0, 1), t_eval=[0.0, 0.25, 0.75])
    with pytest.warns(BlockflowWarning, match="block 'src'"):
        y = res.signal("src.y")
    np.testing.assert_array_equal(y[0], [1.0, 1.0, 0.0])


def test_scalar_only_block_in_an_ensemble_equals_per_path_evaluation():
    d = Diagram()
    d.add("s", Sine())
    d.add("b", FloatCast())
    d.add("sensor", noisy_sensor())
    d.connect("s.y", "b.u")
    d.connect("b.y", "sensor.u")
    with pytest.warns(BlockflowWarning):
        res = simulate(d, (0, 1), n_paths=3, seed=1, method="EM", dt=1 / 64)
    assert res.status == "success" and res.x.shape[-1] == 3


# -- 9. simulate options ------------------------------------------------------------------------
def lag_diagram():
    return _through_lag(Step())


@pytest.mark.parametrize(("option", "value", "match"), [
    ("seed", "abc", "seed got 'abc'"), ("seed", 1.5, "seed got 1.5"), ("seed", -1, "seed got -1"),
    ("seed", True, "seed got True"), ("seed", np.random.default_rng(0), "seed got a Generator"),
    ("x0", [np.nan], "x0 got"), ("x0", {"lag": np.inf}, "x0"), ("x0", "1", "x0"),
    ("first_step", -1.0, "first_step got -1.0"), ("first_step", 5.0, "at most the span 1"),
    ("atol", "1e-6", "atol"), ("rtol", "1e-6", "rtol"), ("rtol", True, "rtol"), ("atol", [1e-6, 1e-6], "atol"),
    ("t_eval", [0.0, np.nan, 1.0], "t_eval"), ("t_eval", [0.5, 0.2], "strictly increasing"),
    ("max_step", 0.0, "max_step"), ("divergence_bound", np.nan, "divergence_bound"),
    ("noise", "yes", "noise"), ("progress", "sometimes", "progress"), ("method", 4, "method 4 is not known"),
    ("params", {"lag.tau": 1.0}, "no parameter 'lag.tau'"), ("params", [1, 2], "params: got"),
    ("n_paths", 2.0, "n_paths"),
])
def test_bad_options_are_parameter_errors_naming_the_option(option, value, match):
    with pytest.raises(ParameterError, match=match) as e:
        simulate(lag_diagram(), (0, 1), **{option: value})
    assert e.value.name and (e.value.name.startswith(option) or option == "params")


def test_tiny_fixed_sde_step_is_refused_up_front():
    d = Diagram()
    d.add("s", noisy_sensor())
    d.add("c", Constant(0.0))
    d.connect("c.y", "s.u")
    with pytest.raises(ParameterError, match="MAX_FIXED_STEPS") as e:
        simulate(d, (0, 10), method="EM", dt=1e-9)
    assert e.value.name == "dt"


def test_scalar_x0_for_one_state_and_per_variant_x0():
    res = simulate(lag_diagram(), (0, 1), x0=3.0)
    assert res.x[0, 0] == 3.0
    x0 = np.array([[0.0, 1.0, 2.0]])
    batch = simulate(lag_diagram(), (0, 1), params={"lag.A": np.full((1, 1, 3), -1.0)}, x0={"lag": x0},
                     t_eval=[0.0, 1.0])
    for k in range(3):
        single = simulate(lag_diagram(), (0, 1), x0=x0[0, k], t_eval=[0.0, 1.0])
        np.testing.assert_allclose(batch.x[:, :, k], single.x, rtol=1e-6, atol=1e-9)
    # Without params= the initial states are the batch by themselves (tests/core/test_x0_batch.py).
    alone = simulate(lag_diagram(), (0, 1), x0={"lag": x0}, t_eval=[0.0, 1.0])
    np.testing.assert_allclose(alone.x, batch.x, rtol=1e-12, atol=1e-12)
    with pytest.raises(ParameterError, match="batch of 3 initial states, but params= make a batch of 2"):
        simulate(lag_diagram(), (0, 1), params={"lag.A": np.full((1, 1, 2), -1.0)}, x0={"lag": x0})
    with pytest.raises(ParameterError, match="x0"):
        simulate(lag_diagram(), (0, 1), x0=[1.0, 2.0])


def test_empty_diagram_and_control_objects_are_refused():
    with pytest.raises(WiringError, match="no blocks"):
        simulate(Diagram(), (0, 1))
    d = Diagram()
    with pytest.raises(WiringError, match=r"wrap it in a block: blocks.TransferFunction\(sys\)"):
        d.add("p", ct.tf([1], [1, 1]))
    with pytest.raises(WiringError, match=r"blocks.StateSpace\(sys\)"):
        d.add("p", ct.ss(-1, 1, 1, 0))
    with pytest.raises(WiringError, match=r"is a class: add an instance"):
        d.add("p", Gain)


# -- structured errors -------------------------------------------------------------------------
def test_errors_carry_what_they_name():
    d = Diagram()
    d.add("a", Gain(1.0, width=2))
    d.add("b", Gain(1.0))
    with pytest.raises(WidthMismatchError) as e:
        d.connect("a.y", "b.u")
    err = e.value
    assert (err.source, err.destination, err.source_width, err.destination_width) == ("a.y", "b.u", 2, 1)
    assert (err.block, err.port) == ("b", "u")
    with pytest.raises(WiringError) as e:
        d.connect("a.y", "c.u")
    assert (e.value.block, e.value.port) == ("c", "u")
    with pytest.raises(UnconnectedInputError) as e:
        compile(d)
    assert e.value.inputs == ["a.u", "b.u"] and (e.value.block, e.value.port) == ("a", "u")
    loop = Diagram()
    loop.add("sum", Sum("+-"))
    loop.add("gain", Gain(2.0))
    loop.add("r", Constant(1.0))
    loop.connect("r.y", "sum.u0")
    loop.connect("sum.y", "gain.u")
    loop.connect("gain.y", "sum.u1")
    with pytest.raises(AlgebraicLoopError) as e:
        compile(loop)
    assert e.value.chain == ["sum.y", "gain.u", "gain.y", "sum.u1"]
    with pytest.raises(ParameterError) as e:
        simulate(lag_diagram(), (0, 1), params={"lag.A": "x"})
    assert e.value.name == "lag.A" and e.value.value == "x"


def test_version():
    assert isinstance(blockflow.__version__, str) and blockflow.__version__.count(".") >= 2


def test_per_variant_x0_in_an_sde_parameter_batch_equals_separate_runs():
    d = Diagram()
    d.add("c", Constant(0.0))
    d.add("s", noisy_sensor())
    d.connect("c.y", "s.u")
    taus = np.array([0.1, 0.2])
    x0 = np.array([[1.0, -2.0]])
    batch = simulate(d, (0, 1), params={"s.tau": taus}, x0={"s": x0}, n_paths=3, seed=7, method="EM", dt=1 / 256)
    assert batch.x.shape[2:] == (2, 3)
    for v in range(2):
        single = simulate(d, (0, 1), params={"s.tau": taus[v]}, x0={"s": x0[0, v]}, n_paths=3, seed=7,
                          method="EM", dt=1 / 256)
        np.testing.assert_allclose(batch.x[:, :, v], single.x, rtol=1e-12, atol=1e-14)


class OneElement(Block):
    """x' = -k x with plain numbers for a one-element port and state (float casts)."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_param("k", 2.0)

    def output(self, t, x, u, p):
        return {"y": float(x[0])}

    def deriv(self, t, x, u, p):
        return -float(p["k"]) * float(x[0])


def test_a_number_for_a_one_element_port_or_state_is_fine_and_signals_stay_readable():
    d = Diagram()
    d.add("b", OneElement())
    res = simulate(d, (0, 1), rtol=1e-10, atol=1e-12, t_eval=[0.0, 0.5, 1.0])
    assert res.status == "success"
    np.testing.assert_allclose(res.x[0], np.exp(-2.0 * res.t), rtol=1e-8)
    with pytest.warns(BlockflowWarning, match="block 'b'"):
        np.testing.assert_allclose(res.signal("b.y")[0], np.exp(-2.0 * res.t), rtol=1e-8)


def test_a_complex_value_returned_part_way_is_an_error():
    src = Source(lambda t: 1.0 if t < 0.5 else np.complex128(2 + 3j))
    for method in ("RK45", "dopri5"):
        with pytest.raises(BlockEvaluationError, match="returned complex") as e:
            simulate(_through_lag(src), (0, 1), method=method)
        assert e.value.block == "src"
