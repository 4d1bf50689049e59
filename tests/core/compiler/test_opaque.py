"""Opaque calls inside traced methods: one call node, evaluated with numpy, batch-shaped results."""

from __future__ import annotations

import numpy as np
import pytest
from trace_cases import check_outputs, leaf_values

from blockflow import Block, BlockflowError, ParameterError
from blockflow.compiler.tracer import opaque, trace_block, traced_inputs

RNG = np.random.default_rng(21)


class Table(Block):
    """A lookup that does not trace, wrapped in opaque(), between traced arithmetic."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 2)
        self.add_output("y", 2)
        self.add_param("k", 2.0)
        self.grid = np.array([-1.0, 0.0, 2.0])
        self.table = np.array([1.0, -1.0, 3.0])

    def output(self, t, x, u, p):
        looked = opaque(lambda v: np.interp(v, self.grid, self.table), u["u"] * p["k"], size=2, label="table")
        return {"y": looked + u["u"]}


def test_opaque_is_one_call_node_evaluated_with_numpy():
    block = Table()
    trace = trace_block(block)
    assert not trace.failures
    calls = {n for out in trace.outputs["y"] for n in [out.args[0].args[0]]}
    assert len(calls) == 1 and next(iter(calls)).op == "call" and next(iter(calls)).value.label == "table"
    for batch in ((), (5,)):
        values, args = leaf_values(block, RNG, batch=batch)
        check_outputs(block, values, args, batch)


def test_opaque_results_take_the_batch_shape():
    class Norm(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 3)
            self.add_output("y", 1)
            self.add_output("z", 2)

        def output(self, t, x, u, p):
            n = opaque(lambda v: np.sqrt(np.sum(v * v, axis=0)), u["u"], size=1, label="norm")     # (B,)
            return {"y": n * 2.0, "z": u["u"][:2] - n}

    block = Norm()
    for batch in ((), (4,)):
        values, args = leaf_values(block, RNG, batch=batch)
        check_outputs(block, values, args, batch)
    t, x, u, p = traced_inputs(block)
    const = opaque(lambda v: np.array([1.0, 2.0]), u["u"][0], size=2, label="const")   # no batch axis
    call = const.view(np.ndarray)[0].args[0].value
    assert np.array_equal(call.func(np.zeros(4)), [[1.0] * 4, [2.0] * 4])
    wrong = opaque(lambda v: np.zeros(3), u["u"][0], size=2, label="wrong")
    with pytest.raises(BlockflowError, match=r"opaque function 'wrong' returned shape \(3,\), expected 2 values"):
        wrong.view(np.ndarray)[0].args[0].value.func(0.5)


def test_opaque_outside_tracing_is_the_call():
    assert opaque(np.add, 1.0, 2.0, size=1, label="add") == 3.0
    with pytest.raises(ParameterError, match="size got 0"):
        opaque(np.add, 1.0, 2.0, size=0, label="add")
    with pytest.raises(ParameterError, match="expected a callable"):
        opaque(3.0, 1.0, size=1, label="x")
