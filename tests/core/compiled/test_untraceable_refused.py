"""A block that does not trace runs on the Python backend; backend="numba" refuses it, naming the
block, the method and the line where tracing stopped; backend="auto" runs the reference and says why."""

from __future__ import annotations

import inspect
import warnings

import numpy as np
import pytest

from blockflow import Block, BlockflowWarning, Diagram, simulate
from blockflow.compiled import NotCompilable
from blocks import Integrator

pytest.importorskip("numba")


class Branchy(Block):
    """y = |u| written with a Python if on the value: not traceable."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        if u["u"][0] > 0:
            return {"y": u["u"]}
        return {"y": -u["u"]}


def _diagram():
    d = Diagram()
    d.add("b", Branchy())
    d.add("i", Integrator())                     # a state: something to integrate
    d.connect("b.y", "i.u")
    d.expose_input("r", "b.u")
    return d


def test_numba_refuses_it_naming_block_method_and_line():
    line = inspect.getsourcelines(Branchy.output)[1] + 1
    with pytest.raises(NotCompilable) as info:
        simulate(_diagram(), (0.0, 1.0), inputs={"r": np.sin}, backend="numba")
    text = str(info.value)
    assert "block 'b' (Branchy)" in text and "output does not trace" in text
    assert f"test_untraceable_refused.py:{line}" in text and 'if u["u"][0] > 0' in text
    assert info.value.block == "b"


def test_python_runs_it_and_auto_runs_the_reference_saying_why():
    reference = simulate(_diagram(), (0.0, 1.0), inputs={"r": np.sin}, backend="python", t_eval=[0.5])
    np.testing.assert_allclose(reference.signal("b.y")[0], [np.sin(0.5)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlockflowWarning)       # no warning: the result says why
        auto = simulate(_diagram(), (0.0, 1.0), inputs={"r": np.sin}, backend="auto", t_eval=[0.5])
    assert auto.backend == "python" and "block 'b' (Branchy)" in auto.backend_reason
    assert "output does not trace" in auto.backend_reason
    np.testing.assert_array_equal(auto.signal("b.y"), reference.signal("b.y"))
