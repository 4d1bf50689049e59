"""Every library block traced: each hook traces or says why, and what traces equals the numpy method."""

from __future__ import annotations

import numpy as np
import pytest
from file_cases import BLOCKS
from trace_cases import as_rows, evaluated, leaf_values

from blockflow.compiler.tracer import TraceError, structure_key, trace_block

RNG = np.random.default_rng(2020)


def _calls(block, t, x, u, p):
    """hook -> (what it returned, as rows) for the numpy method, and the trace's nodes."""
    trace = trace_block(block)
    out = {}
    if trace.traced("output"):
        y = block.output(t, x, u, p)
        for name, port in block.outputs.items():
            out[f"output {name}"] = (as_rows(y[name], port.width), trace.outputs[name])
    for hook, n in (("deriv", block.n_continuous), ("diffusion", block.n_noise), ("update", block.n_states),
                    ("on_restart", block.n_states)):
        if trace.traced(hook):
            out[hook] = (as_rows(getattr(block, hook)(t, x, u, p), n), getattr(trace, hook))
    if trace.traced("guards"):
        g = block.guards(t, x, u, p)
        for name in block.events:
            out[f"guard {name}"] = (as_rows(g[name], 1), [trace.guards[name]])
    if trace.traced("on_event"):
        for name in block.events:
            out[f"on_event {name}"] = (as_rows(block.on_event(t, x, u, p, name), block.n_states),
                                       trace.on_event[name])
    return out


@pytest.mark.parametrize("name", list(BLOCKS))
def test_library_block_traces_or_says_why(name):
    block = BLOCKS[name]()
    trace = trace_block(block)
    assert set(trace.failures) <= set(trace.hooks())
    for hook, err in trace.failures.items():
        assert isinstance(err, TraceError) and err.reason and err.line and err.method.startswith(hook)
        assert str(err).startswith(f"block {type(block).__name__}: {err.method} does not trace: ")
    for _ in range(5):
        values, (t, x, u, p) = leaf_values(block, RNG, perturb=False)
        for what, (expected, nodes) in _calls(block, t, x, u, p).items():
            got = evaluated(nodes, values)
            # numpy's float @ runs through BLAS (its own order, fused multiply-adds): equal to rounding
            assert np.allclose(got, expected, rtol=1e-14, atol=1e-14), what


@pytest.mark.parametrize("name", list(BLOCKS))
def test_library_blocks_built_alike_share_a_key(name):
    assert structure_key(BLOCKS[name]()) == structure_key(BLOCKS[name]())
    assert trace_block(BLOCKS[name]()) is trace_block(BLOCKS[name]())
