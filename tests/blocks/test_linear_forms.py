"""Every library block's LinearForm gives exactly its output and deriv."""

import control as ct
import numpy as np
import pytest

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


def _apply(form, block, x, u):
    outputs = {}
    for port, out in block.outputs.items():
        y = np.asarray(form.C.get(port, np.zeros((out.width, block.n_states)))) @ x
        y = y + np.asarray((form.y0 or {}).get(port, np.zeros(out.width)))
        for (o, k), d in form.D.items():
            if o == port:
                y = y + np.asarray(d) @ u[k]
        outputs[port] = y
    dx = None
    if block.n_states:
        dx = np.asarray(form.A) @ x + sum(np.asarray(b) @ u[k] for k, b in (form.B or {}).items())
        if form.x_const is not None:
            dx = dx + form.x_const
    return outputs, dx


@pytest.mark.parametrize("name", sorted(LINEAR))
def test_linear_form_matches_output_and_deriv(name):
    block = LINEAR[name]()
    form = block.linear_form(block.param_values())
    assert form is not None
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=block.n_states)
        u = {k: rng.normal(size=p.width) for k, p in block.inputs.items()}
        outputs, dx = _apply(form, block, x, u)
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


def _evaluate(expressions, fields, names):
    import math

    env = {"math": math, **{f"_{k}": v for k, v in names.items()}}
    fields = {**fields, **{k: f"_{k}" for k in names}}
    return np.array([eval(e.format(**fields), env, {}) for e in expressions])   # noqa: S307 - test of our own forms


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
        fields = {k: [repr(float(v)) for v in values] for k, values in u.items()}
        fields.update(x=[repr(float(v)) for v in x], t=repr(t))
        y = eval_output(block, t, x, **u)
        for port in block.outputs:
            np.testing.assert_allclose(_evaluate(form.outputs[port], fields, form.names), y[port], rtol=1e-14)
        if block.n_states:
            np.testing.assert_allclose(_evaluate(form.derivs, fields, form.names), eval_deriv(block, t, x, **u),
                                       rtol=1e-14)


def test_batched_or_vector_valued_blocks_give_no_scalar_form():
    assert GradientAdapter(2, 1.0).scalar_form({"gamma": np.array([1.0, 2.0])}) is None
    assert Source(lambda t: [t, 2 * t]).scalar_form({}) is None
