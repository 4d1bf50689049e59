"""Tests of blocks.sources: Constant, Step, Sine, Source."""

import numpy as np
import pytest

from blockflow import BlockEvaluationError, ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import Constant, Sine, Source, Step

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
