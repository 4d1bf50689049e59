"""User functions inside library blocks (Source, Function) run compiled as in Python: each is one opaque
node of the block's traced graph, which the compiled backend calls (numba compiles it where it can)."""

import numpy as np
import pytest

from blockflow import Diagram, simulate
from blocks import Function, Integrator, Source


def test_function_and_source_run_compiled_as_in_python():
    pytest.importorskip("numba")
    d = Diagram()
    d.add("r", Source(lambda t: np.array([np.sin(t), 0.5 * t])))
    d.add("f", Function(lambda u: np.array([u[0] * u[1], u[0] + u[1]]), inputs=2))
    d.add("i", Integrator(width=2))
    d.connect("r.y", "f.u")
    d.connect("f.y", "i.u")
    t = np.linspace(0, 2, 21)
    python = simulate(d, (0, 2), t_eval=t, rtol=1e-10, atol=1e-12)
    numba = simulate(d, (0, 2), t_eval=t, rtol=1e-10, atol=1e-12, backend="numba")
    np.testing.assert_allclose(numba.x, python.x, rtol=1e-9, atol=1e-12)
    # x1 = ∫ sin t + t/2 = 1 - cos t + t²/4
    np.testing.assert_allclose(numba.x[1], 1 - np.cos(t) + t**2 / 4, rtol=1e-8, atol=1e-10)
