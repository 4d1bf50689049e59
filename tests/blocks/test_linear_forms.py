"""Every library block's LinearForm (and ScalarForm) gives exactly its output
and deriv, evaluated by the one evaluator the backends use
(:func:`blockflow.model.forms.linear_values`, :func:`~blockflow.model.forms.scalar_values`)."""

import control as ct
import numpy as np
import pytest

from blockflow.model import forms
from blockflow.testing import eval_deriv, eval_output
from blocks import (
    Constant,
    Demux,
    DotProduct,
    Function,
    Gain,
    GradientAdapter,
    Integrator,
    Mux,
    Noise,
    Product,
    Sensor,
    Sine,
    Source,
    StateSpace,
    Step,
    Sum,
    TransferFunction,
)

LINEAR = {
    "StateSpace": lambda: StateSpace([[-1.0, 2.0], [0.0, -3.0]], [[1.0, 0.0], [0.5, 1.0]],
                                     [[1.0, 0.0], [2.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0]]),
    "StateSpace-static": lambda: StateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[2.0, -1.0]]),
    "TransferFunction": lambda: TransferFunction(458 / ((ct.tf("s") + 1) * (ct.tf("s") ** 2 + 30 * ct.tf("s") + 229))),
    "TransferFunction-proper": lambda: TransferFunction([2.0, 1.0], [1.0, 3.0]),
    "Integrator": lambda: Integrator(width=2),
    "Gain": lambda: Gain(-2.5),
    "Gain-matrix": lambda: Gain([[1.0, 2.0, 3.0], [0.0, -1.0, 4.0]]),
    "Sum": lambda: Sum("+-+", width=2),
    "Mux": lambda: Mux((1, 2)),
    "Demux": lambda: Demux((2, 1)),
    "Constant": lambda: Constant([1.0, -2.0]),
    "Sensor": lambda: Sensor(0.25, width=2),
    "Sensor-noisy": lambda: Sensor(0.25, noise=0.3),
}
NONLINEAR = {
    "Product": lambda: Product("*/"), "DotProduct": lambda: DotProduct(2), "Function": lambda: Function(np.sin),
    "GradientAdapter": lambda: GradientAdapter(2, 1.0), "Sine": lambda: Sine(), "Step": lambda: Step(),
    "Source": lambda: Source(np.cos), "Noise": lambda: Noise(),
}


@pytest.mark.parametrize("name", sorted(LINEAR))
def test_linear_form_matches_output_and_deriv(name):
    block = LINEAR[name]()
    form = block.linear_form(block.param_values())
    assert form is not None
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=block.n_states)
        u = {k: rng.normal(size=p.width) for k, p in block.inputs.items()}
        outputs, dx = forms.linear_values(block, form, x, u)
        y = eval_output(block, 0.0, x, **u)
        for port in block.outputs:
            np.testing.assert_allclose(outputs[port], y[port], rtol=1e-14, atol=1e-14)
        if block.n_states:
            np.testing.assert_allclose(dx, eval_deriv(block, 0.0, x, **u), rtol=1e-14, atol=1e-14)
    # Feedthrough in the form only where depends_on declares it.
    for (o, k), d in form.D.items():
        if np.any(d):
            assert k in block.outputs[o].depends_on


@pytest.mark.parametrize("name", sorted(NONLINEAR))
def test_nonlinear_or_time_varying_blocks_give_no_form(name):
    block = NONLINEAR[name]()
    assert block.linear_form(block.param_values()) is None


def test_batched_parameters_give_no_form():
    block = Gain(2.0)
    assert block.linear_form({"k": np.array([1.0, 2.0])}) is None
    assert Sensor(0.5).linear_form({"tau": np.array([0.5, 1.0])}) is None


SCALAR = {
    "Step": lambda: Step(time=1.5, initial=-1.0, final=2.0),
    "Sine": lambda: Sine(amplitude=2.0, omega=3.0, phase=0.5, bias=1.0),
    "DotProduct": lambda: DotProduct(3),
    "GradientAdapter": lambda: GradientAdapter(2, 1.7),
    "Source": lambda: Source(lambda t: 0.5 * np.sin(16.1 * t)),
}


@pytest.mark.parametrize("name", sorted(SCALAR))
def test_scalar_form_matches_output_and_deriv(name):
    block = SCALAR[name]()
    form = block.scalar_form(block.param_values())
    assert form is not None
    rng = np.random.default_rng(1)
    for _ in range(5):
        t = float(rng.uniform(0, 5))
        x = rng.normal(size=block.n_states)
        u = {k: rng.normal(size=p.width) for k, p in block.inputs.items()}
        outputs, dx = forms.scalar_values(name, block, form, t, x, u, block.param_values())
        y = eval_output(block, t, x, **u)
        for port in block.outputs:
            np.testing.assert_allclose(outputs[port], y[port], rtol=1e-14)
        if block.n_states:
            np.testing.assert_allclose(dx, eval_deriv(block, t, x, **u), rtol=1e-14)


def test_batched_or_vector_valued_blocks_give_no_scalar_form():
    assert GradientAdapter(2, 1.0).scalar_form({"gamma": np.array([1.0, 2.0])}) is None
    assert Source(lambda t: [t, 2 * t]).scalar_form({}) is None


def test_the_form_evaluators_against_hand_arithmetic():
    """The one evaluator itself, on numbers worked out by hand."""
    from blockflow import LinearForm, ScalarForm

    block = StateSpace([[-1.0, 2.0], [0.0, -3.0]], [[1.0], [2.0]], [[1.0, 1.0]], [[4.0]])
    form = LinearForm(C={"y": [[1.0, 1.0]]}, D={("y", "u"): [[4.0]]}, A=[[-1.0, 2.0], [0.0, -3.0]],
                      B={"u": [[1.0], [2.0]]}, y0={"y": [0.5]}, x_const=[1.0, -1.0])
    y, dx = forms.linear_values(block, form, np.array([1.0, 2.0]), {"u": np.array([3.0])})
    np.testing.assert_array_equal(y["y"], [1.0 + 2.0 + 12.0 + 0.5])
    np.testing.assert_array_equal(dx, [-1.0 + 4.0 + 3.0 + 1.0, -6.0 + 6.0 - 1.0])
    adapter = GradientAdapter(2, 1.5)
    scalar = ScalarForm(outputs={"theta": ["{x[0]}", "{x[1]}"]}, derivs=["-{p[gamma]} * {e[0]} * {w[0]}", "{t}"])
    y, dx = forms.scalar_values("a", adapter, scalar, 0.25, [1.0, 2.0], {"e": [2.0], "w": [3.0, 4.0]},
                                {"gamma": np.array(1.5)})
    np.testing.assert_array_equal(y["theta"], [1.0, 2.0])
    np.testing.assert_array_equal(dx, [-9.0, 0.25])
