"""The kernels are compiled once per machine: a new process with a diagram structure never compiled
before compiles only its model and loads every kernel from numba's cache (counted, not timed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("numba")

SCRIPT = """
import json, sys
from blockflow import Diagram, simulate
from blocks import Constant, Gain, Integrator, Sum
from blockflow.compiled import compile_stats

d = Diagram()
d.add("c", Constant(1.0))
d.add("sum", Sum("+-"))
chain = int(sys.argv[1])          # a structure of its own: a chain of this many integrators in a loop
for i in range(chain):
    d.add(f"i{i}", Integrator())
    d.connect("sum.y" if i == 0 else f"i{i - 1}.y", f"i{i}.u")
d.add("g", Gain(0.5))
d.connect(f"i{chain - 1}.y", "g.u")
d.connect("c.y", "sum.u0")
d.connect("g.y", "sum.u1")
for method in ("RK23", "RK45", "DOP853"):
    res = simulate(d, (0, 2), backend="numba", method=method)
    assert res.status == "success", res.message
print(json.dumps(compile_stats()))
"""


def _run(cache, chain: int) -> dict:
    env = {**os.environ, "BLOCKFLOW_CACHE_DIR": str(cache), "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(chain)], env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


def test_a_new_structure_loads_the_kernels_from_the_cache(tmp_path):
    _run(tmp_path / "first", 2)                    # the kernels compiled here, unless cached already
    stats = _run(tmp_path / "second", 3)           # a new structure, in a cache directory of its own
    assert stats["modules"] == 1
    assert stats["compiled"] > 0                   # its model was compiled
    assert stats["kernels_compiled"] == 0          # and no kernel
    assert stats["kernels_cache_hits"] > 0
