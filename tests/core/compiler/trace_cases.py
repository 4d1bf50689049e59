"""Helpers for the tracer's tests: random leaf values and the numpy method run on the same numbers."""

from __future__ import annotations

import numpy as np

from blockflow.compiler.graph import evaluate
from blockflow.compiler.tracer import trace_block


def leaf_values(block, rng, batch=(), scale=1.0, perturb=True):
    """Random values of every leaf of ``block`` and the numpy arguments ``t, x, u, p`` holding them.

    Parameters are the defaults, perturbed unless ``perturb`` is False (so that a trace that read
    the defaults instead of ``p`` would fail).
    """
    values = {("t",): rng.uniform(0.0, 2.0, batch)}
    x = rng.standard_normal((block.n_states, *batch)) * scale
    for i in range(block.n_states):
        values[("x", i)] = x[i]
    u = {}
    for name, port in block.inputs.items():
        u[name] = rng.standard_normal((port.width, *batch)) * scale
        for i in range(port.width):
            values[("u", name, i)] = u[name][i]
    p = {}
    for name, prm in block.params.items():
        base = prm.default
        value = base
        if perturb:
            value = base * rng.uniform(0.5, 1.5, base.shape) + 0.01 * rng.standard_normal(base.shape)
            if prm.positive or prm.nonnegative:
                value = np.abs(value) + 1e-3
        value = np.asarray(value, dtype=float)
        p[name] = value
        for i, v in enumerate(value.reshape(-1)):
            values[("p", name, i)] = v
    t = values[("t",)]
    return values, (t, x, u, p)


def evaluated(nodes, values, batch=()):
    """The graph's values of ``nodes`` as a float array ``(len(nodes), *batch)``."""
    out = evaluate(list(nodes), values)
    return np.array([np.broadcast_to(np.asarray(v, dtype=float), batch) for v in out]).reshape(len(nodes), *batch)


def as_rows(value, n, batch=()):
    """What a numpy method returned, as a float array ``(n, *batch)``."""
    return np.asarray(value, dtype=float).reshape(n, *batch)


def check_outputs(block, values, args, batch=()):
    """Assert that ``block``'s traced outputs (and derivatives) equal its numpy methods on ``args``."""
    trace = trace_block(block)
    assert not trace.failures, trace.failures
    t, x, u, p = args
    y = block.output(t, x, u, p)
    for name, port in block.outputs.items():
        got = evaluated(trace.outputs[name], values, batch)
        assert np.array_equal(got, as_rows(y[name], port.width, batch)), name
    if block.n_continuous:
        got = evaluated(trace.deriv, values, batch)
        assert np.array_equal(got, as_rows(block.deriv(t, x, u, p), block.n_continuous, batch))
