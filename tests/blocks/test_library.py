"""Checks over the whole block library: exports, docstrings, repr."""

import subprocess
import sys

import numpy as np
import pytest

import blocks
from blockflow import Block

EXAMPLES = {
    "Abs": lambda: blocks.Abs(),
    "DeadZone": lambda: blocks.DeadZone(-0.5, 0.5),
    "MinMax": lambda: blocks.MinMax("max", 2),
    "Quantizer": lambda: blocks.Quantizer(0.5),
    "RateLimiter": lambda: blocks.RateLimiter(1.0),
    "Relay": lambda: blocks.Relay(1.0, 0.0),
    "Saturation": lambda: blocks.Saturation(-1.0, 1.0),
    "Sign": lambda: blocks.Sign(),
    "Switch": lambda: blocks.Switch(),
    "PID": lambda: blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0)),
    "Clock": lambda: blocks.Clock(),
    "Constant": lambda: blocks.Constant(1.0),
    "Demux": lambda: blocks.Demux(2),
    "DiscreteIntegrator": lambda: blocks.DiscreteIntegrator(0.1),
    "DiscretePID": lambda: blocks.DiscretePID(1.0, 0.5, 0.1, 0.1, limits=(-1.0, 1.0)),
    "DiscreteStateSpace": lambda: blocks.DiscreteStateSpace([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1),
    "DiscreteTransferFunction": lambda: blocks.DiscreteTransferFunction([1.0], [1.0, -0.5], 0.1),
    "DotProduct": lambda: blocks.DotProduct(2),
    "Function": lambda: blocks.Function(np.sin),
    "Gain": lambda: blocks.Gain(2.0),
    "GradientAdapter": lambda: blocks.GradientAdapter(2, 1.0),
    "Integrator": lambda: blocks.Integrator(),
    "LookupTable": lambda: blocks.LookupTable([0.0, 1.0, 2.0], [0.0, 1.0, 4.0]),
    "Mux": lambda: blocks.Mux(2),
    "Noise": lambda: blocks.Noise(0.3, 0.2),
    "Product": lambda: blocks.Product(),
    "Pulse": lambda: blocks.Pulse(1.0, 1.0, 0.3),
    "Ramp": lambda: blocks.Ramp(2.0, 1.0),
    "Sensor": lambda: blocks.Sensor(0.1),
    "Sine": lambda: blocks.Sine(),
    "Source": lambda: blocks.Source(np.cos),
    "StateSpace": lambda: blocks.StateSpace([[-1.0]], [[1.0]], [[1.0]]),
    "Step": lambda: blocks.Step(),
    "Sum": lambda: blocks.Sum(),
    "TransferFunction": lambda: blocks.TransferFunction([1.0], [1.0, 1.0]),
    "UnitDelay": lambda: blocks.UnitDelay(0.1),
    "ZeroOrderHold": lambda: blocks.ZeroOrderHold(0.1),
}


def test_exports():
    assert sorted(blocks.__all__) == sorted(EXAMPLES)
    for name in blocks.__all__:
        assert issubclass(getattr(blocks, name), Block)


def test_import_prints_nothing():
    out = subprocess.run([sys.executable, "-c", "import blocks"], capture_output=True, text=True, check=True)
    assert out.stdout == "" and out.stderr == ""


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_docstring_sections(name):
    block = EXAMPLES[name]()
    doc = type(block).__doc__
    summary = doc.strip().splitlines()[0]
    assert summary and summary.endswith(".")
    import inspect

    # A constructor without arguments (Clock, Abs) has no Parameters section to show.
    takes = bool(inspect.signature(type(block).__init__).parameters.keys() - {"self"})
    sections = ["Ports"] + (["Parameters"] if takes else []) + (["States"] if block.n_states else [])
    for section in sections:
        assert f"\n    {section}\n    {'-' * len(section)}\n" in doc, f"{name} docstring lacks {section}"


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_repr_describes(name):
    block = EXAMPLES[name]()
    text = repr(block)
    assert text.startswith(f"{name}(") and block.describe() and block.describe() in text
