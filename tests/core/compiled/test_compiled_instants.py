"""The compiled instants: every hybrid library block's ``update``, ``on_event`` and ``on_restart``
written from its traced graph as numba functions, equal to the numpy methods bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from file_cases import BLOCKS, one_block

from blockflow import compile
from blockflow.compiled import prepare

pytest.importorskip("numba")

def _instants(block) -> int:
    """How many instant hooks apply to ``block``: update, one on_event per event, on_restart."""
    return bool(block.sample_time is not None and block.n_states) + len(block.events) + bool(block.has_restart)


HYBRID = sorted(name for name, make in BLOCKS.items() if _instants(make()))


def test_there_are_hybrid_blocks_to_check():
    assert len(HYBRID) >= 10


@pytest.mark.parametrize("name", HYBRID)
def test_each_instant_equals_the_numpy_method(name):
    system = compile(one_block(BLOCKS[name]()))
    model = prepare(system, "numba", "RK45", hybrid=True)
    leaf = next(i for i, (path, _) in enumerate(system.leaves) if path == "b")
    block = system.leaves[leaf][1]
    p = {n: system.params[f"b.{n}"] for n in block.params}
    rng = np.random.default_rng(7)
    checked = 0
    for key, fname in model.code.instants.items():
        assert key[1] == leaf
        function = getattr(model.module, fname)
        for _ in range(20):
            t = float(rng.uniform(0, 2))
            xb = np.round(rng.normal(size=block.n_states), 1)     # ties with thresholds happen, too
            if block.n_states and block.states and any(s.discrete for s in block.states.values()):
                xb = np.where(rng.uniform(size=xb.size) < 0.5, np.sign(xb), xb)       # modes -1, 0, 1
            u = {port: np.round(rng.normal(size=ip.width), 1) for port, ip in block.inputs.items()}
            flat = np.concatenate([u[port] for port in block.inputs]) if u else np.zeros(0)
            out = np.full(block.n_states, np.nan)
            function(t, xb, flat, model.k[0], out)
            if key[0] == "update":
                want = block.update(t, xb, u, p)
            elif key[0] == "on_event":
                want = block.on_event(t, xb, u, p, key[2])
            else:
                want = block.on_restart(t, xb, u, p)
            np.testing.assert_array_equal(out, np.asarray(want, dtype=float).reshape(-1), err_msg=str(key))
            checked += 1
    hooks = _instants(block)
    assert len(model.code.instants) == hooks
    assert checked == 20 * hooks
