"""Every library block runs on the compiled backend: its numpy methods trace, and the compiled
model gives the Python backend's numbers (issue 20: no block is NotCompilable)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from file_cases import BLOCKS, one_block

import blocks
from blockflow import simulate

pytest.importorskip("numba")

#: Beside the file cases: the blocks the compiled backend refused before the traced graph.
EXTRA = {
    "Product": lambda: blocks.Product("*/"),
    "PID/limits": lambda: blocks.PID(2.0, 1.0, 0.1, limits=(-0.5, 0.5)),
    "LookupTable/2": lambda: blocks.LookupTable([0.0, 0.5, 2.0], [1.0, -1.0, 3.0]),
    "Pulse": lambda: blocks.Pulse(amplitude=2.0, period=0.4, width=0.15),
}
CASES = {**BLOCKS, **EXTRA}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_block_runs_compiled_as_on_the_python_backend(name):
    block = CASES[name]()
    d = one_block(block)
    options = {"tspan": (0.0, 1.0), "rtol": 1e-9, "atol": 1e-11}
    if block.n_noise:          # an SDE: fixed steps on one Brownian path (seeded), the same on both backends
        options = {"tspan": (0.0, 1.0), "method": "EM", "dt": 2.0**-8, "seed": 3}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)          # no library block defines a form
        compiled = simulate(d, backend="numba", **options)
        python = simulate(d, backend="python", **options)
    assert compiled.status == python.status == "success", (compiled.message, python.message)
    np.testing.assert_allclose(compiled.t[-1], python.t[-1])
    signals, reference = compiled.signals(), python.signals()
    assert set(signals) == set(reference)
    for signal, b in reference.items():
        a = signals[signal]
        if a.shape == b.shape and np.array_equal(compiled.t, python.t):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11, err_msg=signal)
        else:     # different steps: compare at the end, to the integration's accuracy
            np.testing.assert_allclose(a[..., -1], b[..., -1], rtol=1e-6, atol=1e-8, err_msg=signal)
