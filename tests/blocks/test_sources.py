"""Tests of blocks.sources: Constant, Step, Sine, Source, Ramp, Pulse, Clock."""

import numpy as np
import pytest

from blockflow import BlockEvaluationError, Diagram, ParameterError, simulate
from blockflow.testing import check_block, eval_deriv, eval_output
from blocks import Constant, Integrator, Sine, Source, Step
from blocks.sources import Clock, Pulse, Ramp

T4 = np.array([0.0, 0.5, 1.0, 2.5])


def batch_state(n_cols):
    """A stateless block's x in a batch run: shape (0, B)."""
    return np.zeros((0, n_cols))


def check_source_ports(block, width, params):
    assert block.inputs == {}
    assert list(block.outputs) == ["y"] and block.outputs["y"].width == width
    assert block.outputs["y"].depends_on == ()
    assert list(block.params) == params
    assert block.n_states == 0
    assert eval_deriv(block, 0.0).shape == (0,)


class TestConstant:
    def test_ports(self):
        check_source_ports(Constant(2.5), 1, ["value"])
        check_source_ports(Constant([1, 2, 3]), 3, ["value"])

    def test_output(self):
        np.testing.assert_array_equal(eval_output(Constant(2.5), 7.0)["y"], [2.5])
        np.testing.assert_array_equal(eval_output(Constant([1, 2, 3]))["y"], [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(eval_output(Constant(2.5), params={"value": -1.0})["y"], [-1.0])

    def test_deriv(self):
        assert eval_deriv(Constant(1.0)).shape == (0,)

    def test_x0(self):
        assert Constant(1.0).x0.shape == (0,)

    def test_batch(self, check_batch):
        check_batch(Constant([1.0, 2.0]), T4, batch_state(4))
        y = Constant([1.0, 2.0]).output(T4, batch_state(4), {}, Constant([1.0, 2.0]).param_values())["y"]
        np.testing.assert_array_equal(y, [[1, 1, 1, 1], [2, 2, 2, 2]])

    def test_batched_parameter(self):
        y = Constant(1.0).output(0.0, batch_state(3), {}, {"value": np.array([1.0, 2.0, 3.0])})["y"]
        np.testing.assert_array_equal(y, [[1.0, 2.0, 3.0]])

    @pytest.mark.parametrize("value", [[[1, 2]], [], np.nan, "abc"])
    def test_rejects_bad_params(self, value):
        with pytest.raises(ParameterError, match=r"Constant parameter 'value'"):
            Constant(value)


class TestStep:
    def test_ports(self):
        check_source_ports(Step(), 1, ["time", "initial", "final"])
        check_source_ports(Step(time=[1, 2]), 2, ["time", "initial", "final"])

    def test_output(self):
        block = Step(time=1.0, initial=-1.0, final=2.0)
        assert eval_output(block, 0.5)["y"].tolist() == [-1.0]
        assert eval_output(block, 1.0)["y"].tolist() == [2.0]  # final from t = time on
        assert eval_output(block, 3.0)["y"].tolist() == [2.0]
        assert eval_output(Step(), 0.0)["y"].tolist() == [1.0]
        assert eval_output(Step(), -1e-9)["y"].tolist() == [0.0]
        vector = Step(time=[1.0, 2.0], initial=0.0, final=[5.0, 6.0])
        assert eval_output(vector, 1.5)["y"].tolist() == [5.0, 0.0]
        assert eval_output(block, 0.5, params={"time": 0.0})["y"].tolist() == [2.0]

    def test_deriv(self):
        assert eval_deriv(Step()).shape == (0,)

    def test_x0(self):
        assert Step().x0.shape == (0,)

    def test_batch(self, check_batch):
        block = Step(time=[1.0, 2.0], initial=0.0, final=[5.0, 6.0])
        check_batch(block, T4, batch_state(4))
        y = eval_output(block, T4, batch_state(4))["y"]
        np.testing.assert_array_equal(y, [[0, 0, 5, 5], [0, 0, 0, 6]])

    def test_batched_parameter(self):
        y = Step(time=1.0).output(
            1.5,
            batch_state(3),
            {},
            {"time": np.array([1.0, 2.0, 1.5]), "initial": np.array(0.0), "final": np.array(1.0)},
        )["y"]
        np.testing.assert_array_equal(y, [[1.0, 0.0, 1.0]])

    def test_breakpoints(self):
        block = Step(time=1.0)
        p = block.param_values()
        np.testing.assert_array_equal(block.breakpoints(0.0, 2.0, p), [1.0])
        np.testing.assert_array_equal(block.breakpoints(0.0, 1.0, p), [1.0])      # (t0, t1]: t1 included
        assert np.size(block.breakpoints(1.0, 2.0, p)) == 0                        # t0 excluded
        assert np.size(block.breakpoints(-5.0, 0.5, p)) == 0
        vector = Step(time=[2.0, 1.0, 2.0, 7.0])
        np.testing.assert_array_equal(vector.breakpoints(0.0, 5.0, vector.param_values()), [1.0, 2.0])

    def test_breakpoints_of_a_batch_are_every_variant(self):
        block = Step(time=[1.0, 2.0])
        p = dict(block.param_values(), time=np.array([[0.5, 3.0, 1.0], [2.0, 6.0, 2.5]]))   # (width, B)
        np.testing.assert_array_equal(block.breakpoints(0.0, 5.0, p), [0.5, 1.0, 2.0, 2.5, 3.0])
        p = dict(Step().param_values(), time=np.array([4.0, 1.0, 4.0]))                       # scalar swept, (B,)
        np.testing.assert_array_equal(Step().breakpoints(0.0, 5.0, p), [1.0, 4.0])

    @pytest.mark.parametrize("time", [1.0, 0.1, 1e5 + 0.3, -2.5])
    def test_jump_is_exactly_at_the_breakpoint(self, time):
        # Post-jump value at the breakpoint itself, pre-jump value at the float just before it.
        block = Step(time=time, initial=-1.0, final=2.0)
        (t_b,) = block.breakpoints(time - 1.0, time + 1.0, block.param_values())
        assert t_b == time
        assert eval_output(block, t_b)["y"].tolist() == [2.0]
        assert eval_output(block, np.nextafter(t_b, -np.inf))["y"].tolist() == [-1.0]

    def test_check_block(self):
        check_block(Step())
        check_block(Step(time=[1.0, 2.0], initial=0.5, final=[1.0, -1.0]), t=0.5)

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"time": np.nan}, r"Step parameter 'time'.*finite"),
            ({"initial": [[0.0]]}, r"Step parameter 'initial'.*shape"),
            ({"final": "high"}, r"Step parameter 'final'"),
            ({"time": [1, 2], "final": [1, 2, 3]}, r"Step: .*'time' of length 2, 'final' of length 3"),
        ],
    )
    def test_rejects_bad_params(self, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            Step(**kwargs)


class TestSine:
    def test_ports(self):
        check_source_ports(Sine(), 1, ["amplitude", "omega", "phase", "bias"])
        check_source_ports(Sine(amplitude=[1, 2]), 2, ["amplitude", "omega", "phase", "bias"])

    def test_output(self):
        # 1 + 2 sin(3 * pi/6) = 3
        np.testing.assert_allclose(eval_output(Sine(2.0, 3.0, 0.0, 1.0), np.pi / 6)["y"], [3.0])
        # 1 + 2 sin(2 * pi/4 + pi) = -1
        np.testing.assert_allclose(eval_output(Sine(2.0, 2.0, np.pi, 1.0), np.pi / 4)["y"], [-1.0])
        # phase pi/2 makes it a cosine: sin(0 + pi/2) = 1
        np.testing.assert_allclose(eval_output(Sine(phase=np.pi / 2), 0.0)["y"], [1.0])
        # omega is in rad/s: 1 Hz is omega = 2 pi, a quarter period is t = 0.25
        np.testing.assert_allclose(eval_output(Sine(omega=2 * np.pi), 0.25)["y"], [1.0])
        vector = Sine(amplitude=[1.0, 2.0], omega=[1.0, 2.0], bias=[0.0, 10.0])
        np.testing.assert_allclose(eval_output(vector, np.pi / 4)["y"], [np.sqrt(0.5), 12.0])
        np.testing.assert_allclose(eval_output(Sine(), np.pi / 2, params={"amplitude": 0.5})["y"], [0.5])

    def test_deriv(self):
        assert eval_deriv(Sine()).shape == (0,)

    def test_x0(self):
        assert Sine().x0.shape == (0,)

    def test_batch(self, check_batch):
        block = Sine(amplitude=[1.0, 2.0], omega=3.0, phase=[0.0, 0.5], bias=1.0)
        check_batch(block, T4, batch_state(4))
        y = eval_output(Sine(), np.array([0.0, np.pi / 2, np.pi]), batch_state(3))["y"]
        np.testing.assert_allclose(y, [[0.0, 1.0, 0.0]], atol=1e-15)

    def test_batched_parameter(self):
        p = dict(Sine().param_values(), amplitude=np.array([1.0, 2.0]))
        y = Sine().output(np.pi / 2, batch_state(2), {}, p)["y"]
        np.testing.assert_allclose(y, [[1.0, 2.0]])

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"amplitude": np.nan}, r"Sine parameter 'amplitude'.*finite"),
            ({"omega": "fast"}, r"Sine parameter 'omega'"),
            ({"phase": np.ones((2, 2))}, r"Sine parameter 'phase'"),
            (
                {"amplitude": [1, 2], "bias": [1, 2, 3]},
                r"Sine: .*'amplitude' of length 2, 'bias' of length 3",
            ),
        ],
    )
    def test_rejects_bad_params(self, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            Sine(**kwargs)


def two_signals(t):
    return np.array([np.sin(t), np.cos(t)])


class TestSource:
    def test_ports(self):
        check_source_ports(Source(np.sin), 1, [])
        check_source_ports(Source(two_signals), 2, [])
        check_source_ports(Source(lambda t: [np.sin(t), 1.0]), 2, [])
        check_source_ports(Source(lambda t: 3.0, width=2), 2, [])

    def test_output(self):
        np.testing.assert_allclose(eval_output(Source(np.sin), np.pi / 2)["y"], [1.0])
        np.testing.assert_allclose(eval_output(Source(two_signals), 0.0)["y"], [0.0, 1.0])
        np.testing.assert_allclose(eval_output(Source(lambda t: [2 * t, 1.0]), 3.0)["y"], [6.0, 1.0])
        np.testing.assert_allclose(eval_output(Source(lambda t: 3.0, width=2), 1.0)["y"], [3.0, 3.0])

    def test_deriv(self):
        assert eval_deriv(Source(np.sin)).shape == (0,)

    def test_x0(self):
        assert Source(np.sin).x0.shape == (0,)

    @pytest.mark.parametrize(
        "func",
        [
            np.sin,
            two_signals,
            lambda t: 3.0,
            lambda t: [2 * t, 1.0],
            lambda t: [1.0, 2.0],
            lambda t: np.atleast_1d(np.cos(t)),
        ],
    )
    def test_batch(self, check_batch, func):
        check_batch(Source(func), T4, batch_state(4))

    def test_batch_values(self):
        y = eval_output(Source(lambda t: 2 * t), T4, batch_state(4))["y"]
        np.testing.assert_array_equal(y, [[0.0, 1.0, 2.0, 5.0]])
        y = eval_output(Source(lambda t: 2 * t, width=2), T4, batch_state(4))["y"]
        np.testing.assert_array_equal(y, [[0.0, 1.0, 2.0, 5.0]] * 2)
        y = eval_output(Source(lambda t: [t, 1.0]), T4, batch_state(4))["y"]
        np.testing.assert_array_equal(y, [T4, [1.0] * 4])

    def test_describe(self):
        assert Source(two_signals).describe() == "func=two_signals"

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            ((2.0,), r"Source parameter 'func'.*callable"),
            ((lambda t: 1 / 0,), r"Source parameter 'func'.*ZeroDivisionError"),
            ((lambda t: "abc",), r"Source parameter 'func'"),
            ((lambda t: [],), r"Source parameter 'func'"),
            ((two_signals, 3), r"Source parameter 'width'.*3.*2 values"),
            ((np.sin, 0), r"Source parameter 'width'"),
        ],
    )
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            Source(*args)

    def test_bad_result_at_run_time(self):
        block = Source(lambda t: np.ones(3) if np.ndim(t) else np.ones(2))
        with pytest.raises(BlockEvaluationError, match=r"Source output 'y'.*\(3,\).*\(2, 4\)"):
            eval_output(block, T4, batch_state(4))


def short_pulse(t):
    """1 for 2 <= t < 2.05, else 0 (a 50 ms pulse written by hand, for floats only)."""
    return 1.0 if 2.0 <= t < 2.05 else 0.0


def pulse_edges(t0, t1):
    """The edges of a pulse of 50 ms every second from t = 0.5, in (t0, t1]."""
    k = np.arange(np.floor(t0) - 1, np.ceil(t1) + 1)
    edges = np.concatenate([k + 0.5, k + 0.55])
    return np.sort(edges[(edges > t0) & (edges <= t1)])


def periodic_pulse(t):
    """1 for k + 0.5 <= t < k + 0.55 (k = 0, 1, ...), else 0: the edges computed as pulse_edges computes them,
    so that at an edge the value is the one after it, to the last bit."""
    t = np.asarray(t, dtype=float)
    k = np.floor(t - 0.5)
    return np.where((k >= 0) & (t >= k + 0.5) & (t < k + 0.55), 1.0, 0.0)


def vector_pulse(t):
    """short_pulse for arrays of times too."""
    t = np.asarray(t, dtype=float)
    return np.where((t >= 2.0) & (t < 2.05), 1.0, 0.0)


class TestSourceBreakpoints:
    def test_times_given_are_the_breakpoints_in_the_span(self):
        block = Source(short_pulse, breakpoints=[2.05, 2.0, 2.0])
        assert block.has_breakpoints and block.is_hybrid
        np.testing.assert_array_equal(block.breakpoints(0.0, 10.0, {}), [2.0, 2.05])
        np.testing.assert_array_equal(block.breakpoints(2.0, 10.0, {}), [2.05])    # (t0, t1]
        np.testing.assert_array_equal(block.breakpoints(0.0, 2.0, {}), [2.0])
        assert "breakpoints=" in block.describe()

    def test_a_function_of_the_span_gives_them(self):
        block = Source(periodic_pulse, breakpoints=pulse_edges)
        np.testing.assert_allclose(block.breakpoints(0.0, 2.0, {}), [0.5, 0.55, 1.5, 1.55])

    def test_without_breakpoints_a_source_stays_smooth(self):
        block = Source(np.sin)
        assert not block.has_breakpoints and not block.is_hybrid

    @pytest.mark.parametrize("breakpoints", [[2.0, 2.05], pulse_edges])
    def test_the_contract_holds(self, breakpoints):
        func = vector_pulse if isinstance(breakpoints, list) else periodic_pulse
        check_block(Source(func, breakpoints=breakpoints), t=1.0)

    @pytest.mark.parametrize("backend", ["python", "numba"])
    def test_a_50_ms_pulse_is_integrated_exactly(self, backend):
        # Without breakpoints the adaptive steps cross the pulse without evaluating inside it (area 0); with
        # them the run lands on both edges: the area is the pulse's width.
        def area(**kwargs):
            d = Diagram()
            d.add("p", Source(short_pulse, **kwargs))
            d.add("area", Integrator())
            d.connect("p.y", "area.u")
            return simulate(d, (0.0, 10.0), backend=backend).state("area")[0, -1]

        assert area() == 0.0
        assert area(breakpoints=[2.0, 2.05]) == pytest.approx(0.05, abs=1e-12)
        assert area(breakpoints=lambda t0, t1: [2.0, 2.05]) == pytest.approx(0.05, abs=1e-12)

    def test_a_periodic_pulse_with_a_function_of_the_span(self):
        d = Diagram()
        d.add("p", Source(periodic_pulse, breakpoints=pulse_edges))
        d.add("area", Integrator())
        d.connect("p.y", "area.u")
        res = simulate(d, (0.0, 100.0))
        assert res.state("area")[0, -1] == pytest.approx(100 * 0.05, abs=1e-9)      # 100 pulses, none missed

    @pytest.mark.parametrize(
        "breakpoints",
        ["2.0", [1.0, np.nan], [[1.0, 2.0]], [1.0, np.inf], {"t": 1.0}, [1 + 2j], object()],
    )
    def test_rejects_bad_breakpoints(self, breakpoints):
        with pytest.raises(ParameterError, match=r"Source parameter 'breakpoints'.*expected a sequence of finite "
                                                 r"times, or a function"):
            Source(short_pulse, breakpoints=breakpoints)

    def test_a_function_giving_garbage_is_an_error_at_the_run(self):
        d = Diagram()
        d.add("p", Source(short_pulse, breakpoints=lambda t0, t1: [np.nan]))
        d.add("area", Integrator())
        d.connect("p.y", "area.u")
        with pytest.raises(BlockEvaluationError, match=r"block 'p' \(Source\): breakpoints\(\) returned non-finite"):
            simulate(d, (0.0, 10.0))



class TestRamp:
    def test_ports(self):
        check_source_ports(Ramp(1.0), 1, ["slope", "start", "initial"])
        check_source_ports(Ramp([1.0, 2.0], start=1.0), 2, ["slope", "start", "initial"])

    def test_output(self):
        block = Ramp(2.0, start=1.0, initial=-1.0)
        assert eval_output(block, 0.0)["y"].tolist() == [-1.0]
        assert eval_output(block, 1.0)["y"].tolist() == [-1.0]                    # continuous at the start
        assert eval_output(block, 3.5)["y"].tolist() == [4.0]                     # -1 + 2 (3.5 - 1)
        assert eval_output(Ramp(1.0), 2.5)["y"].tolist() == [2.5]
        assert eval_output(Ramp(-0.5), -3.0)["y"].tolist() == [0.0]               # nothing before the start
        assert eval_output(Ramp(-0.5), 4.0)["y"].tolist() == [-2.0]
        vector = Ramp([1.0, -1.0], start=[0.0, 2.0], initial=[0.0, 10.0])
        assert eval_output(vector, 3.0)["y"].tolist() == [3.0, 9.0]
        assert eval_output(block, 2.0, params={"slope": 5.0})["y"].tolist() == [4.0]

    def test_deriv(self):
        assert eval_deriv(Ramp(1.0)).shape == (0,)

    def test_x0(self):
        assert Ramp(1.0).x0.shape == (0,)

    def test_breakpoints(self):
        block = Ramp(1.0, start=2.0)
        np.testing.assert_array_equal(block.breakpoints(0.0, 5.0, block.param_values()), [2.0])
        assert np.size(block.breakpoints(2.0, 5.0, block.param_values())) == 0
        assert np.size(Ramp(1.0).breakpoints(0.0, 5.0, Ramp(1.0).param_values())) == 0   # kink at t0: not in (t0, t1]
        vector = Ramp([1.0, 2.0], start=[3.0, 1.0])
        np.testing.assert_array_equal(vector.breakpoints(0.0, 5.0, vector.param_values()), [1.0, 3.0])
        p = dict(block.param_values(), start=np.array([1.0, 4.0, 9.0]))
        np.testing.assert_array_equal(block.breakpoints(0.0, 5.0, p), [1.0, 4.0])

    def test_batch(self, check_batch):
        block = Ramp([1.0, -2.0], start=[0.5, 1.5], initial=1.0)
        check_batch(block, T4, batch_state(4))
        np.testing.assert_array_equal(eval_output(block, T4, batch_state(4))["y"],
                                      [[1.0, 1.0, 1.5, 3.0], [1.0, 1.0, 1.0, -1.0]])

    def test_batched_parameter(self):
        p = dict(Ramp(1.0).param_values(), slope=np.array([1.0, 2.0, -1.0]))
        y = Ramp(1.0).output(2.0, batch_state(3), {}, p)["y"]
        np.testing.assert_array_equal(y, [[2.0, 4.0, -2.0]])

    def test_contract(self):
        check_block(Ramp(2.0, start=1.0, initial=-1.0))
        check_block(Ramp([1.0, -2.0], start=[0.5, 1.5], initial=1.0))

    def test_describe(self):
        assert Ramp(2.0, start=1.0, initial=-1.0).describe() == "-1 + 2 max(t - 1, 0)"

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"slope": np.nan}, r"Ramp parameter 'slope'.*finite"),
            ({"slope": 1.0, "start": "later"}, r"Ramp parameter 'start'"),
            ({"slope": 1.0, "initial": [[0.0]]}, r"Ramp parameter 'initial'.*shape"),
            ({"slope": [1, 2], "start": [1, 2, 3]}, r"Ramp: .*'slope' of length 2, 'start' of length 3"),
        ],
    )
    def test_rejects_bad_params(self, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            Ramp(**kwargs)


def pulse_values(block, t):
    """The pulse train's output at each time of ``t`` (one batch column each)."""
    t = np.asarray(t, dtype=float)
    return block.output(t, batch_state(t.size), {}, block.param_values())["y"]


class TestPulse:
    def test_ports(self):
        names = ["amplitude", "period", "width", "delay"]
        check_source_ports(Pulse(1.0, 1.0, 0.5), 1, names)
        check_source_ports(Pulse([1.0, 2.0], 1.0, 0.5), 2, names)

    def test_output(self):
        block = Pulse(3.0, period=2.0, width=0.5, delay=1.0)
        # before the delay, during pulse 0 [1, 1.5), between, pulse 1 [3, 3.5), between
        t = [0.0, 0.999, 1.0, 1.25, 1.5, 2.9, 3.0, 3.49, 3.5, 4.0, 101.2, 101.6]
        np.testing.assert_array_equal(pulse_values(block, t),
                                      [[0, 0, 3, 3, 0, 0, 3, 3, 0, 0, 3, 0]])
        assert eval_output(block, 1.2)["y"].tolist() == [3.0]
        assert eval_output(block, 1.7)["y"].tolist() == [0.0]
        assert eval_output(Pulse(1.0, 1.0, 0.25), 0.0)["y"].tolist() == [1.0]    # delay 0: on at t = 0
        assert eval_output(Pulse(1.0, 1.0, 0.25), -0.5)["y"].tolist() == [0.0]   # no pulse k < 0
        # A negative delay starts the train before t = 0: pulse 1 of delay -0.9 is [0.1, 0.35).
        np.testing.assert_array_equal(pulse_values(Pulse(1.0, 1.0, 0.25, delay=-0.9), [-0.9, -0.5, 0.0, 0.2]),
                                      [[1, 0, 0, 1]])
        vector = Pulse([1.0, -2.0], period=[1.0, 4.0], width=[0.5, 1.0], delay=[0.0, 2.0])
        assert eval_output(vector, 2.25)["y"].tolist() == [1.0, -2.0]
        assert eval_output(vector, 2.75)["y"].tolist() == [0.0, -2.0]
        assert eval_output(block, 1.2, params={"amplitude": -1.0})["y"].tolist() == [-1.0]

    def test_deriv(self):
        assert eval_deriv(Pulse(1.0, 1.0, 0.5)).shape == (0,)

    def test_x0(self):
        assert Pulse(1.0, 1.0, 0.5).x0.shape == (0,)

    def test_breakpoints(self):
        block = Pulse(1.0, period=2.0, width=0.5, delay=1.0)
        p = block.param_values()
        np.testing.assert_array_equal(block.breakpoints(0.0, 6.0, p), [1.0, 1.5, 3.0, 3.5, 5.0, 5.5])
        np.testing.assert_array_equal(block.breakpoints(1.0, 5.0, p), [1.5, 3.0, 3.5, 5.0])   # (t0, t1]
        np.testing.assert_array_equal(block.breakpoints(1.2, 1.4, p), np.zeros(0))
        np.testing.assert_array_equal(block.breakpoints(-10.0, 1.2, p), [1.0])                # no k < 0
        early = Pulse(1.0, 1.0, 0.25, delay=-0.9)                # edges are delay + k period (+ width)
        np.testing.assert_array_equal(early.breakpoints(0.0, 1.2, early.param_values()),
                                      [1.0 * 1.0 - 0.9, (1.0 * 1.0 - 0.9) + 0.25, 2.0 * 1.0 - 0.9])
        vector = Pulse([1.0, 2.0], period=[1.0, 2.0], width=[0.5, 0.25])
        np.testing.assert_array_equal(vector.breakpoints(0.0, 2.5, vector.param_values()),
                                      [0.25, 0.5, 1.0, 1.5, 2.0, 2.25, 2.5])
        assert block.breakpoints(0.0, 6.0, p).dtype == float

    def test_breakpoints_of_a_batch_are_every_variant(self):
        block = Pulse(1.0, period=2.0, width=0.5)
        p = dict(block.param_values(), delay=np.array([0.0, 0.1, 0.0]), amplitude=np.array([1.0, 2.0, 3.0]))
        singles = [Pulse(1.0, 2.0, 0.5, delay=d) for d in (0.0, 0.1)]
        want = np.unique(np.concatenate([b.breakpoints(0.0, 7.0, b.param_values()) for b in singles]))
        np.testing.assert_array_equal(block.breakpoints(0.0, 7.0, p), want)
        # per element and per variant: (width, B)
        vector = Pulse([1.0, 1.0], period=[1.0, 3.0], width=0.25)
        pv = dict(vector.param_values(), period=np.array([[1.0, 2.0], [3.0, 3.0]]))
        singles = [Pulse(1.0, per, 0.25).breakpoints(0.0, 4.0, Pulse(1.0, per, 0.25).param_values())
                   for per in (1.0, 2.0, 3.0)]
        np.testing.assert_array_equal(vector.breakpoints(0.0, 4.0, pv), np.unique(np.concatenate(singles)))
        # the batched output agrees column by column with the same breakpoints
        t = np.array([2.0, 2.0])
        y = vector.output(t, batch_state(2), {}, dict(pv, amplitude=np.array([1.0, 1.0])))["y"]
        np.testing.assert_array_equal(y, [[1.0, 1.0], [0.0, 0.0]])

    @pytest.mark.parametrize(
        ("amplitude", "period", "width", "delay", "t1"),
        [
            (2.5, 0.1, 0.05, 0.03, 1e5),          # 10^6 periods of a period that is not a binary fraction
            (1.0, 1e-3, 3e-4, 1e-4, 200.0),       # 2 10^5 short periods
            (-1.0, 0.7, 0.2, -0.35, 1e5),         # a negative delay, 1.4 10^5 periods
            (4.0, 10.0, 0.01, 0.005, 1e6),        # a 0.01 s pulse every 10 s, 10^5 periods
        ],
    )
    def test_output_agrees_with_breakpoints_over_many_periods(self, amplitude, period, width, delay, t1):
        block = Pulse(amplitude, period, width, delay)
        p = block.param_values()
        edges = block.breakpoints(0.0, t1, p)
        # Sorted, in the span, one rise and one fall per period (no edge lost, none twice).
        assert np.all(np.diff(edges) > 0) and edges[0] > 0.0 and edges[-1] <= t1
        k_first = max(np.ceil(-delay / period), 0.0)
        rises = (np.floor((t1 - delay) / period) - k_first) + 1
        assert abs(edges.size - 2 * rises) <= 1
        # Exact edge times: delay + k period (+ width) from the integer k, nothing accumulated: the error
        # against extended precision is at most the rounding of the two or three float operations.
        assert (edges[0] - delay) / period == pytest.approx(k_first), "the first edge in (0, t1] is a rise"
        k = k_first + np.arange(edges.size) // 2
        falling = np.arange(edges.size) % 2 == 1
        lag = np.where(falling, width, 0.0)
        exact = (np.longdouble(delay) + k.astype(np.longdouble) * np.longdouble(period)
                 + lag.astype(np.longdouble))
        kp = k * period
        bound = 0.5 * (np.spacing(np.abs(kp)) + np.spacing(np.abs(kp + delay)) + falling * np.spacing(edges))
        assert np.all(np.abs(edges.astype(np.longdouble) - exact) <= bound)
        # At each edge the value after the jump; at the float just before it the value before.
        post = np.where(np.arange(edges.size) % 2 == 0, amplitude, 0.0)
        pre = np.where(np.arange(edges.size) % 2 == 0, 0.0, amplitude)
        np.testing.assert_array_equal(pulse_values(block, edges)[0], post)
        np.testing.assert_array_equal(pulse_values(block, np.nextafter(edges, -np.inf))[0], pre)
        # Constant between edges: the midpoints keep the post-jump value.
        mid = 0.5 * (edges[:-1] + edges[1:])
        np.testing.assert_array_equal(pulse_values(block, mid)[0], post[:-1])

    def test_a_batch_jumps_at_every_variants_own_edges(self):
        # Swept timing: at every time of the union of edges (and the float before each), each variant's
        # column in one batched call equals that variant alone, so each jumps exactly at its own edges.
        block = Pulse(1.0, period=0.1, width=0.03)
        amplitude, delay, period = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.013, 0.05]), np.array([0.1, 0.07, 0.1])
        p = dict(block.param_values(), amplitude=amplitude, delay=delay, period=period)
        edges = block.breakpoints(0.0, 1e3, p)
        singles = [Pulse(a, per, 0.03, d) for a, per, d in zip(amplitude, period, delay, strict=True)]
        own = [b.breakpoints(0.0, 1e3, b.param_values()) for b in singles]
        np.testing.assert_array_equal(edges, np.unique(np.concatenate(own)))
        times = np.concatenate([edges, np.nextafter(edges, -np.inf)])
        n = times.size
        # one column per (variant, time): parameters repeated per variant, times tiled
        cols = {name: np.repeat(v, n) for name, v in p.items() if name != "width"}
        y = block.output(np.tile(times, 3), batch_state(3 * n), {}, dict(cols, width=np.full(3 * n, 0.03)))["y"]
        for j, single in enumerate(singles):
            np.testing.assert_array_equal(y[0, j * n:(j + 1) * n], pulse_values(single, times)[0])
            at = pulse_values(single, own[j])[0]
            before = pulse_values(single, np.nextafter(own[j], -np.inf))[0]
            assert np.all(at != before)                  # each of its own edges is a jump

    def test_batch(self, check_batch):
        block = Pulse([1.0, 2.0], period=[1.0, 3.0], width=[0.5, 1.0], delay=0.25)
        check_batch(block, T4, batch_state(4))
        np.testing.assert_array_equal(eval_output(block, T4, batch_state(4))["y"],
                                      [[0.0, 1.0, 0.0, 1.0], [0.0, 2.0, 2.0, 0.0]])

    def test_batched_parameter(self):
        p = dict(Pulse(1.0, 1.0, 0.5).param_values(), width=np.array([0.1, 0.5, 0.9]))
        y = Pulse(1.0, 1.0, 0.5).output(2.3, batch_state(3), {}, p)["y"]
        np.testing.assert_array_equal(y, [[0.0, 1.0, 1.0]])

    def test_check_block(self):
        check_block(Pulse(2.0, 1.0, 0.3, delay=0.2))
        check_block(Pulse([1.0, -2.0], period=[1.0, 4.0], width=[0.5, 1.0], delay=[0.0, 2.0]), t=1.7)

    def test_describe(self):
        assert Pulse(2.0, 1.0, 0.3, delay=0.2).describe() == "2 for 0.3 s every 1 s from t=0.2"

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"amplitude": np.nan}, r"Pulse parameter 'amplitude'.*finite"),
            ({"period": 0.0}, r"Pulse parameter 'period'.*> 0"),
            ({"period": -1.0}, r"Pulse parameter 'period'.*> 0"),
            ({"width": 0.0}, r"Pulse parameter 'width'.*> 0"),
            ({"width": 1.0}, r"Pulse: got period=1 and width=1, expected 0 < width < period"),
            ({"width": [0.5, 2.0], "amplitude": [1.0, 1.0]},
             r"Pulse: got period=1 and width=\[0.5, 2\], expected 0 < width < period"),
            ({"delay": "soon"}, r"Pulse parameter 'delay'"),
            ({"amplitude": [1, 2], "period": [1, 2, 3]}, r"Pulse: .*'amplitude' of length 2, 'period' of length 3"),
        ],
    )
    def test_rejects_bad_params(self, kwargs, match):
        kwargs = {"amplitude": 1.0, "period": 1.0, "width": 0.5, **kwargs}
        with pytest.raises(ParameterError, match=match) as info:
            Pulse(**kwargs)
        assert info.value.block == "Pulse"

    def test_an_override_wider_than_the_period_is_refused_by_breakpoints(self):
        block = Pulse(1.0, 1.0, 0.5)
        with pytest.raises(ParameterError, match=r"width=1.5 in variant 1, expected 0 < width < period") as info:
            block.breakpoints(0.0, 5.0, dict(block.param_values(), width=np.array([0.5, 1.5])))
        assert info.value.name == "width" and info.value.variant == 1


class TestClock:
    def test_ports(self):
        check_source_ports(Clock(), 1, [])

    def test_output(self):
        assert eval_output(Clock(), 2.5)["y"].tolist() == [2.5]
        assert eval_output(Clock(), -1.0)["y"].tolist() == [-1.0]

    def test_deriv(self):
        assert eval_deriv(Clock()).shape == (0,)

    def test_x0(self):
        assert Clock().x0.shape == (0,)

    def test_batch(self, check_batch):
        check_batch(Clock(), T4, batch_state(4))
        np.testing.assert_array_equal(eval_output(Clock(), T4, batch_state(4))["y"], [T4])
        np.testing.assert_array_equal(eval_output(Clock(), 1.5, batch_state(3))["y"], [[1.5, 1.5, 1.5]])

    def test_check_block(self):
        check_block(Clock())

    def test_describe(self):
        assert Clock().describe() == "y = t"
        assert not Clock().has_breakpoints


# -- simulation-level checks (they need the hybrid engine: blockflow.solvers.hybrid) ---------------------------



def integrated(source, tspan, **options):
    """The final state of an Integrator driven by ``source``."""
    d = Diagram()
    d.add("src", source)
    d.add("int", Integrator())
    d.connect("src.y", "int.u")
    res = simulate(d, tspan, **options)
    assert res.success, res.message
    return res, res.state("int")[0, -1]


@pytest.mark.parametrize("method", ["RK45", "DOP853", "BDF"])
def test_a_short_pulse_in_a_long_run_integrates_exactly(method):
    # A 0.01 s pulse every 10 s in a 100 s run: 10 pulses of area 3 * 0.01. Without breakpoints the
    # solver's steps (growing to seconds) step over them.
    amplitude, period, width, delay = 3.0, 10.0, 0.01, 0.005
    _, total = integrated(Pulse(amplitude, period, width, delay), (0.0, 100.0), method=method, rtol=1e-8, atol=1e-12)
    count = 10
    np.testing.assert_allclose(total, count * amplitude * width, rtol=1e-9, atol=1e-12)


def test_a_pulse_train_integrates_to_its_analytic_area():
    # 200 pulses of 0.3 s, amplitude -2, from t = 0.25, over 100 s: the last one (from 99.75) is cut at 100.
    block = Pulse(-2.0, 0.5, 0.3, delay=0.25)
    _, total = integrated(block, (0.0, 100.0), rtol=1e-9, atol=1e-12)
    area = sum(max(0.0, min(100.0, 0.25 + k * 0.5 + 0.3) - (0.25 + k * 0.5)) for k in range(200))
    assert area == pytest.approx(199 * 0.3 + 0.25)
    np.testing.assert_allclose(total, -2.0 * area, rtol=1e-9)


def test_a_step_is_integrated_exactly():
    _, total = integrated(Step(time=3.3, initial=0.0, final=2.0), (0.0, 10.0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(total, 2.0 * (10.0 - 3.3), rtol=1e-10)


def test_a_ramp_is_integrated_exactly():
    # y = 1 + 2 max(t - 4, 0): integral over (0, 10) is 10 + (10 - 4)^2 = 46.
    _, total = integrated(Ramp(2.0, start=4.0, initial=1.0), (0.0, 10.0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(total, 46.0, rtol=1e-10)


def test_a_clock_is_integrated_exactly():
    _, total = integrated(Clock(), (0.0, 3.0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(total, 4.5, rtol=1e-10)


def test_a_swept_pulse_width_integrates_per_variant():
    # Each variant lands on its own edges (the union of all of them); results equal the analytic areas.
    widths = np.array([0.01, 0.2, 0.45])
    d = Diagram()
    d.add("src", Pulse(1.0, 1.0, 0.1))
    d.add("int", Integrator())
    d.connect("src.y", "int.u")
    res = simulate(d, (0.0, 20.0), params={"src.width": widths}, rtol=1e-9, atol=1e-12)
    assert res.success, res.message
    np.testing.assert_allclose(res.state("int")[0, -1], 20 * widths, rtol=1e-9)
