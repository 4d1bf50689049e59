"""The guards' dependency cone (blockflow.compiled.writer.guard_cone) and the driver's partial interpolation
(blockflow.compiled.kernels.hybrid_events.dense_states)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from blockflow import Diagram, compile, simulate
from blockflow.compiled import prepare
from blockflow.compiled.kernels.calls import call4
from blockflow.compiled.kernels.hybrid_events import dense_states
from blockflow.compiled.kernels.rk import rk_tables, rk_value
from blockflow.compiled.writer import write_model
from blocks import Function, Gain, Integrator, Saturation, Sine


def _two_chains(user: bool = False) -> Diagram:
    """A Saturation behind integrator ``a`` (its guards read ``a``'s state); ``b`` and ``c`` integrate a sine
    apart from it (``b``'s input through a user's function when ``user``)."""
    d = Diagram()
    d.add("src", Sine(1.0, 3.0))
    d.add("a", Integrator(initial=0.5))
    d.add("sat", Saturation(-0.8, 0.8))
    d.add("k", Gain(-1.0))
    d.add("b", Integrator(initial=1.0))
    d.add("c", Integrator(initial=-1.0))
    d.add("f", Function(np.tanh) if user else Gain(2.0))
    d.connect("src.y", "a.u")
    d.connect("a.y", "sat.u")
    d.connect("sat.y", "k.u")
    d.connect("k.y", "c.u")
    d.connect("src.y", "f.u")
    d.connect("f.y", "b.u")
    return d


def _state_of(system, path: str) -> int:
    """The place in the compiled functions' ``x`` of block ``path``'s (single, continuous) state."""
    start = system.layout.blocks[path].start
    return int(np.flatnonzero(system.hybrid.continuous == start)[0])


@njit(cache=False)
def _guards(addr, t, x, k, g):
    call4(addr, t, x, k, g)


@njit(cache=False)
def _dense(tab, t_old, h, y_old, Q, t, out, idx):
    dense_states(tab, t_old, h, y_old, Q, t, out, idx)


def test_the_guards_read_only_the_states_of_their_cone():
    system = compile(_two_chains())
    code = write_model(system)
    a = _state_of(system, "a")
    assert code.guard_states.tolist() == [a]
    model = prepare(system, "numba", "RK45", hybrid=True)
    k = np.ascontiguousarray(model.k[0])
    x = np.array([0.3, -0.7, 1.9])
    full, cone = np.zeros(2), np.zeros(2)
    _guards(model.address("guards"), 0.25, x, k, full)
    x_nan = np.full(3, np.nan)
    x_nan[a] = x[a]
    _guards(model.address("guards"), 0.25, x_nan, k, cone)     # the states outside the cone are never read
    assert np.all(np.isfinite(full)) and np.array_equal(full, cone)
    # The unneeded outputs (the gain into b, the gain behind the saturation) are not in the guards' body.
    body = code.source.split("def guards(", 1)[1].split("\n\n", 1)[0]
    assert f"x[{a}]" in body and all(f"x[{j}]" not in body for j in range(3) if j != a)


def test_a_users_function_keeps_every_state_in_the_guards():
    system = compile(_two_chains(user=True))
    assert write_model(system).guard_states.tolist() == [0, 1, 2]


def test_the_cone_leaves_the_run_as_the_reference():
    d = _two_chains()
    fast = simulate(d, (0.0, 6.0), backend="numba", rtol=1e-9, atol=1e-11)
    ref = simulate(d, (0.0, 6.0), backend="python", rtol=1e-9, atol=1e-11)
    assert len(fast.events) == len(ref.events) >= 2
    assert (fast.n_steps, fast.nfev) == (ref.n_steps, ref.nfev)
    np.testing.assert_allclose([e.t for e in fast.events], [e.t for e in ref.events], rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["RK45", "RK23", "DOP853"])
def test_dense_states_equals_rk_value_bit_for_bit_on_its_states(method):
    tab = rk_tables(method)
    rng = np.random.default_rng(3)
    n = 5
    y_old = rng.normal(size=n)
    Q = rng.normal(size=(tab.n_dense, n))
    idx = np.array([1, 4], dtype=np.int64)
    for t in (0.1, 0.1003, 0.137, 0.2):
        whole = np.empty(n)
        rk_value(tab, 0.1, 0.1, y_old, Q, t, whole)
        part = np.full(n, -7.0)
        _dense(tab, 0.1, 0.1, y_old, Q, t, part, idx)
        assert np.array_equal(part[idx], whole[idx])
        assert np.all(np.delete(part, idx) == -7.0)         # the other states are left as they were
