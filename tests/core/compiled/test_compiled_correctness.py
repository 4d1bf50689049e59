"""The compiled backend fails as the Python backend does, is never stale, survives a damaged cache
and stops on Ctrl-C (issue 19, items 4, 5, 6 and 10)."""

import os
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest

pytest.importorskip("numba")

from blockflow import Diagram, simulate  # noqa: E402
from blockflow.errors import BlockEvaluationError  # noqa: E402
from blocks import Gain, Integrator, Source  # noqa: E402

TABLE = np.arange(3.0)


def boom(t):
    if t > 1.0:
        raise ValueError("too late")
    return t


#: Functions that are fine at t = 0 (a Source calls its function there when made) and fail after t = 1.
FAILING = {
    "floor division by zero": lambda t: 1 // int(2 - t) * 1.0,
    "modulo by zero": lambda t: 5 % int(2 - t) * 1.0,
    "int of NaN": lambda t: float(int(0.0 if t < 1 else np.nan)),
    "int of infinity": lambda t: float(int(0.0 if t < 1 else np.inf)),
    "index past the end": lambda t: TABLE[int(t * 2)],
    "a raise": boom,
}


def _diagram(func):
    d = Diagram()
    d.add("src", Source(func))
    d.add("gain", Gain(1.0))
    d.add("int", Integrator())
    d.connect("src.y", "gain.u")
    d.connect("gain.y", "int.u")
    return d


def _error(d, **options) -> BlockEvaluationError:
    with pytest.raises(BlockEvaluationError) as info:
        simulate(d, (0, 2), **options)
    return info.value


@pytest.mark.parametrize("case", list(FAILING))
def test_a_user_function_fails_as_in_python(case):
    d = _diagram(FAILING[case])
    python, numba = _error(d), _error(d, backend="numba")
    assert numba.block == python.block == "src"
    assert str(numba) == str(python)                 # the same exception, block and t, word for word
    assert type(numba.__cause__) is type(python.__cause__)


def test_a_user_function_failing_in_a_batch_or_an_ensemble_is_raised():
    # In a parallel loop numba loses a raised exception: the failure is recorded per column instead.
    d = _diagram(FAILING["index past the end"])
    batch = _error(d, backend="numba", params={"gain.k": np.linspace(1.0, 2.0, 8)})
    assert batch.block == "src" and "IndexError" in str(batch) and 1.0 < batch.t < 2.0
    d.replace("int", Integrator())
    ensemble = _error(d, backend="numba", method="EM", dt=1e-2, n_paths=16, seed=1, noise=False)
    assert ensemble.block == "src" and "IndexError" in str(ensemble)


def test_a_user_function_that_does_not_fail_gives_the_python_answer():
    d = _diagram(lambda t: TABLE[int(t)] + 7 // 2 + 7 % 3 + int(2.7))
    python, numba = simulate(d, (0, 2.5)), simulate(d, (0, 2.5), backend="numba")
    assert numba.status == python.status == "success"
    np.testing.assert_allclose(numba.x[0, -1], python.x[0, -1], rtol=1e-9)


class Doubled(Source):
    """A block whose compiled_form calls its function directly, not through ``_element``."""

    def compiled_form(self, p):
        from blockflow.model.block import ScalarForm

        return ScalarForm(outputs={"y": ["2.0 * {f}({t})"]}, names={"f": self.func})

    def scalar_form(self, p):
        return None                     # Source's form is f(t), not 2 f(t)

    def output(self, t, x, u, p):
        return {"y": 2.0 * super().output(t, x, u, p)["y"]}


def test_a_user_function_called_directly_by_a_compiled_form_fails_as_in_python():
    d = _diagram(FAILING["modulo by zero"])
    d.replace("src", Doubled(FAILING["modulo by zero"]))
    python, numba = _error(d), _error(d, backend="numba")
    assert numba.block == python.block == "src" and str(numba) == str(python)
    d.replace("src", Doubled(lambda t: t))
    np.testing.assert_allclose(simulate(d, (0, 1), backend="numba").x[0, -1], 1.0, rtol=1e-6)


# -- item 4: compiled code is never stale ------------------------------------------------------------
MYLIB = """
from numba import njit

SCALE = {scale}


@njit
def h(t):
    return SCALE * t


@njit
def g(t):
    return h(t) + 1.0
"""

SCRIPT = """
import sys
sys.path.insert(0, sys.argv[1])
import mylib
from blockflow import Diagram, simulate
from blocks import Integrator, Source


def f(t):
    return mylib.g(t)


d = Diagram()
d.add("src", Source(f))
d.add("int", Integrator())
d.connect("src.y", "int.u")
from blockflow.compiled import compile_stats
numba = simulate(d, (0, 1), backend="numba").x[0, -1]
print(numba, simulate(d, (0, 1)).x[0, -1], compile_stats()["compiled"])
"""


def _run(tmp_path, cache) -> tuple[float, float, int]:
    env = {**os.environ, "BLOCKFLOW_CACHE_DIR": str(cache), "PYTHONDONTWRITEBYTECODE": "1",
           "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], env=env, capture_output=True, text=True,
                         timeout=600, check=True)
    numba, python, compiled = out.stdout.split()
    return float(numba), float(python), int(compiled)


def test_an_edited_module_function_is_compiled_anew_in_the_next_process(tmp_path):
    cache = tmp_path / "cache"
    (tmp_path / "mylib.py").write_text(MYLIB.format(scale=2.0))
    first = _run(tmp_path, cache)
    assert first[0] == pytest.approx(first[1], rel=1e-9) == pytest.approx(2.0)      # ∫ 2 t + 1 over [0, 1]
    again = _run(tmp_path, cache)
    assert again[:2] == first[:2] and again[2] == 0                                   # the same: from the cache
    # An edit two calls away (g -> h -> SCALE) and nothing else: a new key, so a new compile.
    (tmp_path / "mylib.py").write_text(MYLIB.format(scale=40.0))
    edited = _run(tmp_path, cache)
    assert edited[0] == pytest.approx(edited[1], rel=1e-9) == pytest.approx(21.0)
    assert edited[2] > 0


def test_the_key_follows_module_attributes_and_dispatchers():
    from blockflow.compiled.userfunc import fingerprint

    lib = types.ModuleType("lib_for_the_key")
    lib.c = 1.0

    def f(t):
        return lib.c * t

    before = fingerprint(f)
    lib.c = 2.0
    assert fingerprint(f) != before
    numba = pytest.importorskip("numba")
    lib.c = numba.njit(lambda t: t)
    one = fingerprint(f)
    lib.c = numba.njit(lambda t: t + 1)
    assert fingerprint(f) != one

    def recursive(t):
        return recursive(t - 1) if t > 0 else np.sin(t)

    assert fingerprint(recursive) == fingerprint(recursive)        # a cycle ends


# -- item 5: a damaged or unusable cache -------------------------------------------------------------
SMALL = """
import warnings
from blockflow import Diagram, simulate
from blocks import Constant, Integrator
d = Diagram()
d.add("c", Constant(3.0))
d.add("i1", Integrator())
d.add("i2", Integrator())
d.connect("c.y", "i1.u")
d.connect("i1.y", "i2.u")
print(simulate(d, (0, 1), backend="{backend}").x[1, -1])
"""


def _small(cache, backend="numba") -> subprocess.CompletedProcess:
    env = {**os.environ, "BLOCKFLOW_CACHE_DIR": str(cache), "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-c", SMALL.format(backend=backend)], env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("damage", ["truncated data", "empty data", "junk index"])
def test_a_damaged_cache_is_discarded_and_compiled_anew(tmp_path, damage):
    first = _small(tmp_path)
    assert first.returncode == 0 and float(first.stdout) == pytest.approx(1.5)
    files = sorted((tmp_path / "__pycache__").glob("*.nbi" if damage == "junk index" else "*.nbc"))
    assert files
    for file in files:
        if damage == "junk index":
            file.write_bytes(b"not a pickle")
        else:
            file.write_bytes(file.read_bytes()[:10 if damage == "truncated data" else 0])
    for backend in ("numba", "auto"):
        run = _small(tmp_path, backend)
        assert run.returncode == 0, run.stderr
        assert float(run.stdout) == pytest.approx(1.5)
        assert ("is damaged" in run.stderr) == (backend == "numba")      # repaired by the first run
    assert "is damaged" not in _small(tmp_path).stderr


def _unique_diagram():
    # A structure no other test loads in this process (a loaded module is not looked for on disk again).
    d = Diagram()
    d.add("src", Source(lambda t: 0.25 * t))
    for i in range(5):
        d.add(f"i{i}", Integrator())
        d.connect("src.y" if i == 0 else f"i{i - 1}.y", f"i{i}.u")
    return d


@pytest.mark.parametrize("where", ["a file", "under a file", "read-only"])
def test_an_unusable_cache_directory_is_refused_by_numba_and_skipped_by_auto(tmp_path, monkeypatch, where):
    from blockflow.compiled import NotCompilable
    from blockflow.compiled import module as generated

    (tmp_path / "file").write_text("")
    folder = {"a file": tmp_path / "file", "under a file": tmp_path / "file" / "cache",
              "read-only": tmp_path / "ro"}[where]
    if where == "read-only":
        # Root writes into a chmod-ed directory: what a read-only one raises is made here.
        def refuse(*args, **kwargs):
            raise PermissionError(13, "Permission denied", str(folder))

        monkeypatch.setattr(generated.tempfile, "mkstemp", refuse)
    monkeypatch.setenv("BLOCKFLOW_CACHE_DIR", str(folder))
    d = _unique_diagram()
    with pytest.raises(NotCompilable, match="cache directory") as info:
        simulate(d, (0, 1), backend="numba")
    assert str(folder) in str(info.value) and info.value.folder == folder
    auto = simulate(d, (0, 1), backend="auto")          # no warning: the result says why
    assert auto.backend == "python" and "cache directory" in auto.backend_reason
    np.testing.assert_allclose(auto.x[0, -1], 0.125, rtol=1e-6)


# -- item 6: Ctrl-C stops a compiled run ----------------------------------------------------------
LONG = """
import sys, threading, time
import numpy as np
from blockflow import Diagram, simulate
from blocks import Gain, Integrator, Noise

d = Diagram()
if sys.argv[1] == "ensemble":
    d.add("n", Noise(std=1.0, tau=0.5))
    d.add("i", Integrator())
    d.connect("n.y", "i.u")
    run = dict(method="EM", n_paths=4096, seed=1, t_eval=[0.0, 100.0])
    short, long = dict(run, dt=1e-2, n_paths=4), dict(run, dt=1e-4)
else:
    d.add("g", Gain(-1.0))
    d.add("i", Integrator(initial=1.0))
    d.connect("i.y", "g.u")
    d.connect("g.y", "i.u")
    run = dict(params={"g.k": -np.linspace(0.5, 1.5, 4096)}, max_step=1e-3, t_eval=[0.0, 100.0])
    short, long = dict(run, max_step=1.0), run
simulate(d, (0, 100), backend="numba", **short)             # compiled (or loaded) before the clock starts
print("ready", flush=True)
try:
    simulate(d, (0, 100), backend="numba", **long)          # minutes on two cores
except KeyboardInterrupt:
    print("interrupted", threading.active_count(), flush=True)
    raise
print("finished", flush=True)
"""


@pytest.mark.parametrize("kind", ["ensemble", "batch"])
def test_ctrl_c_stops_a_compiled_batch(tmp_path, kind):
    env = {**os.environ, "BLOCKFLOW_CACHE_DIR": os.environ.get("BLOCKFLOW_CACHE_DIR", str(tmp_path)),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    child = subprocess.Popen([sys.executable, "-c", LONG, kind], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        time.sleep(1.0)                                     # inside the long run's kernel
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=30)            # uninterrupted, the run takes minutes
    finally:
        child.kill()
    assert out.split() == ["interrupted", "1"]              # a KeyboardInterrupt, no Python thread left
    assert child.returncode != 0 and "KeyboardInterrupt" in err and "SystemError" not in err
