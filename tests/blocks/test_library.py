"""Checks over the whole block library: exports, docstrings, repr."""

import subprocess
import sys

import numpy as np
import pytest

import blocks
from blockflow import Block

EXAMPLES = {
    "Constant": lambda: blocks.Constant(1.0),
    "Demux": lambda: blocks.Demux(2),
    "DotProduct": lambda: blocks.DotProduct(2),
    "Function": lambda: blocks.Function(np.sin),
    "Gain": lambda: blocks.Gain(2.0),
    "GradientAdapter": lambda: blocks.GradientAdapter(2, 1.0),
    "Integrator": lambda: blocks.Integrator(),
    "Mux": lambda: blocks.Mux(2),
    "Noise": lambda: blocks.Noise(0.3, 0.2),
    "Product": lambda: blocks.Product(),
    "Sensor": lambda: blocks.Sensor(0.1),
    "Sine": lambda: blocks.Sine(),
    "Source": lambda: blocks.Source(np.cos),
    "StateSpace": lambda: blocks.StateSpace([[-1.0]], [[1.0]], [[1.0]]),
    "Step": lambda: blocks.Step(),
    "Sum": lambda: blocks.Sum(),
    "TransferFunction": lambda: blocks.TransferFunction([1.0], [1.0, 1.0]),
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
    sections = ["Ports", "Parameters"] + (["States"] if block.n_states else [])
    for section in sections:
        assert f"\n    {section}\n    {'-' * len(section)}\n" in doc, f"{name} docstring lacks {section}"


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_repr_describes(name):
    block = EXAMPLES[name]()
    text = repr(block)
    assert text.startswith(f"{name}(") and block.describe() and block.describe() in text
