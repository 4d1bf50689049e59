"""Bools, strings, complex values, None and objects are not numbers.

Every library block constructor, given such a value for any one of its
arguments, raises :class:`blockflow.ParameterError` whose ``name`` is that
argument, ``block`` the class and ``value`` what was given -- never a
ComplexWarning and a silently dropped imaginary part, never a bool taken
for 1.0. So do :meth:`Block.add_param`, :meth:`Block.check_param_value` and
``add_state(initial=)``.
"""

import inspect
import warnings

import control as ct
import numpy as np
import pytest

import blocks
from blockflow import Block, ParameterError

#: Valid keyword arguments for every constructor argument of every block.
VALID = {
    "Abs": {"width": 1},
    "DeadZone": {"lower": -1.0, "upper": 1.0, "width": 1},
    "MinMax": {"kind": "max", "n": 2, "width": 1},
    "PID": {"kp": 1.0, "ki": 0.5, "kd": 0.1, "tf": 0.01, "limits": (-1.0, 1.0), "kb": 1.0},
    "Quantizer": {"step": 0.5, "width": 1},
    "RateLimiter": {"rising": 1.0, "falling": -1.0, "td": 0.001, "width": 1, "initial": 0.0},
    "Relay": {"on_threshold": 1.0, "off_threshold": 0.0, "on_value": 1.0, "off_value": 0.0, "width": 1,
              "initial": False},
    "Saturation": {"lower": -1.0, "upper": 1.0, "width": 1},
    "Sign": {"width": 1},
    "Switch": {"threshold": 0.0, "width": 1},
    "Clock": {},
    "Constant": {"value": 1.0},
    "Demux": {"outputs": 2},
    "DiscreteIntegrator": {"period": 0.1, "gain": 1.0, "initial": 0.0, "width": 1, "method": "forward",
                           "offset": 0.0},
    "DiscretePID": {"kp": 1.0, "ki": 0.5, "kd": 0.1, "period": 0.1, "limits": (-1.0, 1.0), "width": 1, "offset": 0.0},
    "DiscreteStateSpace": {"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "D": [[0.5]], "period": 0.1, "x0": 0.0,
                           "offset": 0.0},
    "DiscreteTransferFunction": {"num": [1.0], "den": [1.0, -0.5], "period": 0.1, "x0": 0.0, "offset": 0.0},
    "DotProduct": {"width": 2},
    "Function": {"func": np.sin, "inputs": 1, "width": 1, "with_time": False, "params": {}},
    "Gain": {"k": 2.0, "width": 1},
    "GradientAdapter": {"n": 2, "gamma": 1.0, "initial": 0.0},
    "Integrator": {"width": 1, "initial": 0.0},
    "LookupTable": {"breakpoints": [0.0, 1.0, 2.0], "values": [0.0, 1.0, 4.0], "width": 1},
    "Mux": {"inputs": 2},
    "Noise": {"std": 0.3, "tau": 0.2, "width": 1, "initial": 0.0},
    "Product": {"ops": "**", "width": 1},
    "Pulse": {"amplitude": 1.0, "period": 1.0, "width": 0.5, "delay": 0.0},
    "Ramp": {"slope": 1.0, "start": 0.0, "initial": 0.0},
    "Sensor": {"tau": 0.1, "width": 1, "noise": 0.2},
    "Sine": {"amplitude": 1.0, "omega": 2.0, "phase": 0.1, "bias": 0.5},
    "Source": {"func": np.cos, "width": 1, "breakpoints": (), "params": {}},
    "StateSpace": {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]], "D": [[0.5]], "x0": 0.0},
    "Step": {"time": 1.0, "initial": 0.0, "final": 1.0},
    "Sum": {"signs": "+-", "width": 1},
    "TransferFunction": {"num": [1.0], "den": [1.0, 1.0], "x0": 0.0},
    "UnitDelay": {"period": 0.1, "initial": 0.0, "width": 1, "offset": 0.0},
    "ZeroOrderHold": {"period": 0.1, "offset": 0.0, "width": 1},
}

#: Arguments for which None is a valid value (a documented default).
NONE_IS_VALID = {("Function", "width"), ("Gain", "width"), ("Sensor", "noise"), ("Source", "width"),
                 ("Source", "breakpoints"), ("Source", "params"), ("Function", "params"),
                 ("StateSpace", "D"), ("DiscreteStateSpace", "D"), ("DiscretePID", "limits"),
                 ("PID", "limits"), ("PID", "kb"), ("RateLimiter", "falling")}
#: Arguments for which a bool is valid.
BOOL_IS_VALID = {("Function", "with_time"), ("Relay", "initial")}
#: Arguments for which a string is valid: an expression ('2' is the constant 2; see test_expressions.py).
STR_IS_VALID = {("Source", "func"), ("Function", "func")}

GARBAGE = {
    "True": True,
    "np.True_": np.True_,
    "'2'": "2",
    "b'2'": b"2",
    "1+2j": 1 + 2j,
    "None": None,
    "object()": object(),
    "[1, 'a']": [1, "a"],
    "[1, None]": [1, None],
    "[True, False]": [True, False],
    "[1+2j, 1]": [1 + 2j, 1],
    "nan": float("nan"),
    "ragged": [1.0, [2.0, 3.0]],
    "10**400": 10**400,                     # an int past float64 (np.asarray(v, float) raises OverflowError)
}


def make(cls_name, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")       # a ComplexWarning is a failure, not a pass
        return getattr(blocks, cls_name)(**kwargs)


def test_every_block_and_argument_is_listed():
    assert sorted(VALID) == sorted(blocks.__all__)
    for name, kwargs in VALID.items():
        params = list(inspect.signature(getattr(blocks, name)).parameters)
        assert params == list(kwargs), name
        make(name, **kwargs)       # the valid values are valid


def _cases():
    for cls_name, kwargs in VALID.items():
        for arg in kwargs:
            for label, value in GARBAGE.items():
                if value is None and (cls_name, arg) in NONE_IS_VALID:
                    continue
                if isinstance(value, (bool, np.bool_)) and (cls_name, arg) in BOOL_IS_VALID:
                    continue
                if isinstance(value, str) and (cls_name, arg) in STR_IS_VALID:
                    continue
                yield pytest.param(cls_name, arg, value, id=f"{cls_name}-{arg}-{label}")


@pytest.mark.parametrize(("cls_name", "arg", "value"), list(_cases()))
def test_garbage_argument_is_a_parameter_error(cls_name, arg, value):
    kwargs = dict(VALID[cls_name], **{arg: value})
    with pytest.raises(ParameterError) as info:
        make(cls_name, **kwargs)
    err = info.value
    assert err.name == arg, str(err)
    assert err.block == cls_name, str(err)
    assert err.value is value, str(err)
    assert f"'{arg}'" in str(err) and cls_name in str(err)


COUNTS = [("DotProduct", "width"), ("Demux", "outputs"), ("Function", "inputs"), ("Function", "width"),
          ("Gain", "width"), ("GradientAdapter", "n"), ("Integrator", "width"), ("Mux", "inputs"),
          ("Noise", "width"), ("Product", "width"), ("Sensor", "width"), ("Source", "width"), ("Sum", "width"),
          ("DiscreteIntegrator", "width"), ("DiscretePID", "width"), ("UnitDelay", "width"),
          ("ZeroOrderHold", "width"), ("LookupTable", "width"), ("Abs", "width"), ("DeadZone", "width"),
          ("MinMax", "n"), ("MinMax", "width"), ("Quantizer", "width"), ("RateLimiter", "width"),
          ("Relay", "width"), ("Saturation", "width"), ("Sign", "width"), ("Switch", "width")]


@pytest.mark.parametrize("value", [False, 2.0, np.float64(1.0), 1.5, 0, -1], ids=repr)
@pytest.mark.parametrize(("cls_name", "arg"), COUNTS)
def test_counts_are_integers(cls_name, arg, value):
    with pytest.raises(ParameterError, match=f"'{arg}'.*integer") as info:
        make(cls_name, **dict(VALID[cls_name], **{arg: value}))
    assert info.value.name == arg


@pytest.mark.parametrize("text", ["1/(s+1)", "s + 1", "1"])
def test_transfer_function_from_text_says_what_it_accepts(text):
    for args in [(text,), (text, [1, 1])]:
        with pytest.raises(ParameterError, match=r"'num'.*coefficient lists.*highest power first"
                                                 r".*TransferFunction\(\[1\], \[1, 1\]\).*control\.TransferFunction"
                           ) as info:
            blocks.TransferFunction(*args)
        assert info.value.name == "num" and info.value.value == text
    with pytest.raises(ParameterError, match=r"'den'.*coefficient lists") as info:
        blocks.TransferFunction([1], "s + 1")
    assert info.value.name == "den"


def test_transfer_function_without_den_says_what_it_accepts():
    with pytest.raises(ParameterError, match=r"'den'.*required.*TransferFunction\(\[1\], \[1, 1\]\)") as info:
        blocks.TransferFunction([1])
    assert info.value.name == "den" and info.value.value is None


def test_complex_values_with_zero_imaginary_part_are_real():
    # Complex arrays that hold real numbers (results of complex arithmetic on real systems).
    den = np.array([1.0, 2.0, 5.0], dtype=complex)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        block = blocks.TransferFunction([5.0 + 0j], den)
        np.testing.assert_array_equal(block.den, [1.0, 2.0, 5.0])
        ss = blocks.StateSpace(np.array([[-1.0 + 0j]]), [[1.0]], [[1.0]])
        assert ss.param_values()["A"].dtype == float
    with pytest.raises(ParameterError, match="complex") as info:
        blocks.TransferFunction([1.0], [1.0, 1.0 + 1e-3j])
    assert info.value.name == "den"


def test_other_errors_name_the_parameter():
    checks = [
        (lambda: blocks.TransferFunction([1], [0, 1]), "den"),
        (lambda: blocks.TransferFunction([1, 0, 0], [1, 1]), "num"),
        (lambda: blocks.TransferFunction([], [1, 1]), "num"),
        (lambda: blocks.TransferFunction([1], [1, 1], x0=[1, 2]), "x0"),
        (lambda: blocks.TransferFunction(ct.tf([1], [1, 0.5], 0.1)), "num"),
        (lambda: blocks.TransferFunction(ct.tf([1], [1, 1]), [1, 1]), "den"),
        (lambda: blocks.TransferFunction(ct.ss([[-1]], [[1]], [[1]], 0)), "num"),
        (lambda: blocks.StateSpace([[1, 2]], [[1]], [[1]]), "A"),
        (lambda: blocks.StateSpace([[1]], [[1], [2]], [[1]]), "B"),
        (lambda: blocks.StateSpace([[1]], [[1]], [[1, 2]]), "C"),
        (lambda: blocks.StateSpace([[1]], [[1]], [[1]], [[1, 2]]), "D"),
        (lambda: blocks.StateSpace([[1]], None, [[1]]), "B"),
        (lambda: blocks.StateSpace(ct.ss([[-1]], [[1]], [[1]], 0), [[1]]), "B"),
        (lambda: blocks.StateSpace(ct.tf([1], [1, 1])), "A"),
        (lambda: blocks.StateSpace(ct.ss([[-1]], [[1]], [[1]], 0, 0.1)), "A"),
        (lambda: blocks.Gain([1.0, 2.0]), "k"),
        (lambda: blocks.Gain([[1.0, 2.0]], width=3), "width"),
        (lambda: blocks.Sensor(0.0), "tau"),
        (lambda: blocks.Noise(std=-1.0), "std"),
        (lambda: blocks.Sine(amplitude=[1, 2], omega=[1, 2, 3]), "omega"),
        (lambda: blocks.Constant([[1.0]]), "value"),
        (lambda: blocks.Integrator(2, initial=[1, 2, 3]), "initial"),
        (lambda: blocks.Mux(()), "inputs"),
        (lambda: blocks.Sum("+*"), "signs"),
        (lambda: blocks.Product("+"), "ops"),
        (lambda: blocks.GradientAdapter(2, gamma=-1.0), "gamma"),
    ]
    for call, name in checks:
        with pytest.raises(ParameterError) as info:
            call()
        assert info.value.name == name, str(info.value)
        assert info.value.block is not None, str(info.value)


class Lag(Block):
    """x' = (u - x)/tau, y = x."""

    def __init__(self, tau=1.0, initial=0.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=initial)
        self.add_param("tau", tau, positive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / p["tau"]


@pytest.mark.parametrize("label", list(GARBAGE))
def test_block_api_refuses_garbage(label):
    value = GARBAGE[label]
    with pytest.raises(ParameterError) as info:
        Lag(tau=value)
    assert (info.value.name, info.value.block, info.value.value is value) == ("tau", "Lag", True)
    lag = Lag()
    for batch in (False, True):
        with pytest.raises(ParameterError) as info:
            lag.check_param_value("tau", value, batch=batch)
        assert (info.value.name, info.value.block) == ("tau", "Lag")
    with pytest.raises(ParameterError) as info:
        Lag(initial=value)
    assert (info.value.name, info.value.block) == ("initial", "Lag")


def test_block_api_errors_carry_attributes():
    lag = Lag()
    for call, name in [(lambda: lag.check_param_value("gain", 1.0), "gain"),
                       (lambda: lag.check_param_value("tau", [1.0, 2.0]), "tau"),
                       (lambda: lag.check_param_value("tau", [[1.0, 2.0]], batch=True), "tau"),
                       (lambda: lag.check_param_value("tau", -1.0), "tau"),
                       (lambda: Lag(initial=[1.0, 2.0]), "initial"),
                       (lambda: Lag(initial=np.inf), "initial")]:
        with pytest.raises(ParameterError) as info:
            call()
        assert (info.value.name, info.value.block) == (name, "Lag"), str(info.value)
    assert lag.check_param_value("tau", np.array([1.0, 2.0]), batch=True).shape == (2,)


@pytest.mark.parametrize(("cls_name", "arg"), [("Mux", "inputs"), ("Demux", "outputs"), ("Sum", "signs"),
                                               ("Product", "ops")])
def test_port_counts_are_bounded(cls_name, arg):
    # A count creates that many ports one by one: 10**30 is a mistake, refused at once.
    for value in (10**30, blocks._util.MAX_PORTS + 1):
        with pytest.raises(ParameterError, match=f"'{arg}'.*integer from 1 to") as info:
            make(cls_name, **{arg: value})
        assert info.value.name == arg
    block = make(cls_name, **{arg: 50})
    assert max(len(block.inputs), len(block.outputs)) == 50

