"""Garbage in, BlockflowError out: every public entry point, given nonsense
values, either succeeds or raises a :class:`blockflow.BlockflowError`
subclass -- never a bare TypeError / ValueError / KeyError / AttributeError /
IndexError / ZeroDivisionError / OverflowError / MemoryError, nor an error of
numpy, scipy, networkx or python-control -- and never hangs.

Calling a function with a wrong number of positional arguments or an unknown
keyword is Python's own TypeError and is not tested here; garbage *values* for
the keywords a function has are.

Hypothesis draws the garbage (None, bools, strings, complex numbers, NaN and
infinities, negative numbers, zero, huge ints, empty and ragged lists, nested
dicts, callables that raise or return strings, numpy arrays of odd shapes and
dtypes, python-control systems, ...); every call goes through :func:`accepts`,
which fails the test with the call, the exception and where it was raised.
Plain parametrized tests at the end pin the known reproducers.

``BLOCKFLOW_GARBAGE_EXAMPLES=1000`` runs a longer hunt.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import os
import re
import signal
import threading
import time
import traceback
import weakref
from fractions import Fraction

import control
import llvmlite
import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import blocks
from blockflow import (
    Block,
    BlockflowError,
    Diagram,
    ParameterError,
    SimulationResult,
    TimeSignal,
    compile,
    linearize,
    simulate,
)

EXAMPLES = int(os.environ.get("BLOCKFLOW_GARBAGE_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.large_base_example])
FEW = settings(SETTINGS, max_examples=max(10, EXAMPLES // 2))
MANY = settings(SETTINGS, max_examples=2 * EXAMPLES)

#: Seconds any one call may take before it counts as a hang (every call here takes milliseconds).
TIMEOUT = float(os.environ.get("BLOCKFLOW_GARBAGE_TIMEOUT", "5"))


ODE_SPAN = (0.0, 0.1)
SDE_SPAN = (0.0, 0.05)


# ---------------------------------------------------------------------------
# The checking helper
# ---------------------------------------------------------------------------

class Hang(BaseException):
    """Raised into a call that ran past its time limit (a BaseException, so
    that no ``except Exception`` inside blockflow swallows it)."""


def _short(value, limit: int = 160) -> str:
    try:
        text = repr(value)
    except Exception as exc:  # a garbage object whose repr raises
        text = f"<{type(value).__name__} whose repr raised {type(exc).__name__}>"
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe_call(fn, args, kwargs) -> str:
    name = getattr(fn, "__qualname__", None) or getattr(fn, "__name__", None) or _short(fn)
    parts = [_short(a) for a in args] + [f"{k}={_short(v)}" for k, v in kwargs.items()]
    return f"{name}({', '.join(parts)})"


def _is_ours(filename: str) -> bool:
    path = filename.replace(os.sep, "/")
    return "/blockflow/" in path or "/blocks/" in path


def where(exc: BaseException) -> str:
    """``last blockflow/blocks frame -> deepest frame`` of the exception's traceback."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return "?"
    ours = [f for f in frames if _is_ours(f.filename)]

    def loc(f) -> str:
        path = f.filename.replace(os.sep, "/")
        for marker in ("/site-packages/", "/work/main/", "/lib/python"):
            if marker in path:
                path = path.split(marker, 1)[1]
                break
        return f"{path}:{f.lineno} ({f.name})"

    last, deepest = (ours[-1] if ours else None), frames[-1]
    if last is None:
        return f"outside blockflow: {loc(deepest)}"
    return loc(last) if last is deepest else f"{loc(last)} -> {loc(deepest)}"


#: Where an exception the alarm raises does harm: numba's and llvmlite's Python code (compiling, loading a
#: cache, disposing of an LLVM object) and weakref's finalizers (which swallow it, and the hang goes on).
_NOT_THERE = (*(os.path.dirname(m.__file__) + os.sep for m in (numba, llvmlite)), weakref.__file__)


def _not_there(frame) -> bool:
    """Whether ``frame`` or a caller of it runs code of :data:`_NOT_THERE`."""
    while frame is not None:
        if frame.f_code.co_filename.startswith(_NOT_THERE):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise :class:`Hang` into the block when it runs past ``seconds`` (main thread only).

    Never inside numba: an exception raised there by the signal handler leaves llvmlite's objects half
    disposed (an FFI call made, its Python owner not told), and the process segfaults in a later garbage
    collection. An alarm that finds numba (or a finalizer) on the stack starts the clock again instead:
    compiling is not hanging, and a hang after it is caught ``seconds`` later. After a :class:`Hang` the
    alarm comes again soon, until the block ends: a ``__del__`` the Hang landed in swallows it.
    """

    running = [True]

    def on_alarm(signum, frame):
        if not running[0]:
            return                  # a late alarm, after the block: nothing to end
        if _not_there(frame):
            signal.setitimer(signal.ITIMER_REAL, seconds)
            return
        signal.setitimer(signal.ITIMER_REAL, min(seconds, 0.05))
        raise Hang(f"no answer within {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        running[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _run_limited(fn, args, kwargs, seconds: float):
    """``fn(*args, **kwargs)``, raising :class:`Hang` after ``seconds``."""
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        with _time_limit(seconds):
            return fn(*args, **kwargs)
    box: dict = {}

    def target():
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    if worker.is_alive():
        raise Hang(f"no answer within {seconds:g} s (the call is still running in a thread)")
    if "error" in box:
        raise box["error"]
    return box.get("value")


def accepts(fn, *args, timeout: float | None = None, **kwargs):
    """Call ``fn(*args, **kwargs)``: return its result, or the BlockflowError it
    raised; fail (AssertionError naming the call) on any other exception or a hang."""
    limit = TIMEOUT if timeout is None else timeout
    try:
        return _run_limited(fn, args, kwargs, limit)
    except BlockflowError as exc:
        return exc
    except Hang as exc:
        stack = where(exc)
        raise AssertionError(
            f"{describe_call(fn, args, kwargs)} hung: {exc}; it was in {stack}"
        ) from None
    except Exception as exc:
        raise AssertionError(
            f"{describe_call(fn, args, kwargs)} raised {type(exc).__module__}.{type(exc).__name__}: "
            f"{_short(str(exc), 300)}, not a BlockflowError; raised at {where(exc)}"
        ) from exc


def refused(result) -> bool:
    return isinstance(result, BlockflowError)


def close_figures():
    import matplotlib.pyplot as plt

    plt.close("all")


# ---------------------------------------------------------------------------
# Garbage
# ---------------------------------------------------------------------------

def _raise_runtime(*args, **kwargs):
    raise RuntimeError("garbage callable raised")


def _raise_zero_division(*args, **kwargs):
    return 1 / 0


def _raise_key(*args, **kwargs):
    return {}["missing"]


def _return_str(*args, **kwargs):
    return "abc"


def _return_none(*args, **kwargs):
    return None


def _return_nan(*args, **kwargs):
    return float("nan")


def _return_ragged(*args, **kwargs):
    return [[1.0], [1.0, 2.0]]


def _return_complex(*args, **kwargs):
    return 1 + 2j


def _return_dict(*args, **kwargs):
    return {"y": 1.0}


def _return_empty(*args, **kwargs):
    return []


def _return_2d(*args, **kwargs):
    return np.ones((2, 3))


def _good_at_zero_then_str(t, *args):
    """Fine when probed at t = 0 (or on zeros), a string afterwards."""
    return 1.0 if np.all(np.asarray(t) == 0) else "abc"


def _good_at_zero_then_raise(t, *args):
    if np.all(np.asarray(t) == 0):
        return 1.0
    raise ValueError("garbage callable raised after the probe")


def _good_at_zero_then_wider(t, *args):
    return 1.0 if np.all(np.asarray(t) == 0) else np.ones(3)


CALLABLES = [_raise_runtime, _raise_zero_division, _raise_key, _return_str, _return_none, _return_nan,
             _return_ragged, _return_complex, _return_dict, _return_empty, _return_2d,
             _good_at_zero_then_str, _good_at_zero_then_raise, _good_at_zero_then_wider,
             print, int, str, type, Diagram]


class _Opaque:
    """An object that is nothing in particular."""

    def __repr__(self) -> str:
        return "<opaque object>"


class _BadFloat:
    """Looks like a number but its conversions raise."""

    def __float__(self):
        raise RuntimeError("__float__ raised")

    def __index__(self):
        raise RuntimeError("__index__ raised")

    def __repr__(self) -> str:
        return "<object whose __float__ raises>"


class _Uninitialised(Block):
    """A block whose __init__ forgets super().__init__()."""

    def __init__(self):
        pass


def _control_objects():
    return [
        control.tf([1], [1, 1]),
        control.tf([1, 0, 0], [1, 1]),                # improper
        control.tf([1], [1, 1], dt=0.1),              # discrete time
        control.ss(-1.0, 1.0, 1.0, 0.0),
        control.ss([[-1, 0], [0, -2]], [[1], [1]], [[1, 1]], [[0]]),
        control.ss([], [], [], [[2.0]]),               # no states
        control.tf([[[1], [1]]], [[[1, 1], [1, 2]]]),  # MIMO (1 output, 2 inputs)
    ]


CONTROL = _control_objects()

HUGE_INTS = [10**30, 2**63, 2**64, -(2**63), 10**18, 10**400, -(10**400)]
STRINGS = ["", "abc", "1e-6", "2", "nan", "inf", "1/(s+1)", "RK45 ", "rk45", "p.y", "p", ".", "..", "a.b.c",
           "p.x[0]", "x[0]", "é", "\x00", "None", "True"]


def _odd_arrays():
    shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3)
    return st.one_of(
        hnp.arrays(np.float64, shapes, elements=st.floats(allow_nan=True, allow_infinity=True)),
        hnp.arrays(np.float64, shapes, elements=st.floats(-3, 3)),
        hnp.arrays(np.complex128, shapes, elements=st.complex_numbers(max_magnitude=10)),
        hnp.arrays(np.int64, shapes, elements=st.integers(-3, 3)),
        hnp.arrays(np.bool_, shapes),
        hnp.arrays(hnp.unicode_string_dtypes(max_len=3), shapes),
        st.sampled_from([np.zeros((0,)), np.zeros((0, 0)), np.zeros((1, 0)), np.ones((2, 3, 4)),
                         np.array([[1.0, 2.0], [3.0]], dtype=object), np.array(None), np.array([None]),
                         np.array(3.0), np.full((2, 2), np.inf), np.array([1, 2], dtype=np.int8),
                         np.float32(np.nan), np.datetime64("2020-01-01"), np.array(["a", "b"]),
                         np.ma.masked_array([1.0, 2.0], mask=[True, False])]),
    )


def _scalars():
    return st.one_of(
        st.none(),
        st.booleans(),
        st.sampled_from([np.True_, np.False_]),
        st.sampled_from(STRINGS),
        st.text(max_size=4),
        st.binary(max_size=3),
        st.complex_numbers(allow_nan=True, allow_infinity=True),
        st.sampled_from([1j, 1 + 0j, complex("nan"), -1j]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1e-300, 1e300, -1.0, -1e-9]),
        st.integers(-3, 5),
        st.sampled_from(HUGE_INTS),
        st.sampled_from([np.int64(2), np.uint64(2**63), np.float32(0.5), np.float16(np.inf), Fraction(1, 3)]),
        st.sampled_from([_Opaque(), _BadFloat(), Ellipsis, NotImplemented, object, slice(1), range(3),
                         frozenset({1}), {1, 2}, np.random.default_rng(0), np.float64, float]),
        st.sampled_from(CALLABLES),
        st.sampled_from(CONTROL),
    )


def _garbage():
    leaves = st.one_of(_scalars(), _odd_arrays(),
                       st.sampled_from([[], (), {}, [[]], [[1, 2], [3]], [1, [2, 3]], [[1], "a"], [None],
                                        {"a": {"b": {"c": 1}}}, [1, 2, 3], (1.0,), [math.nan], ["1", "2"]]))
    return st.recursive(
        leaves,
        lambda inner: st.one_of(st.lists(inner, max_size=3), st.tuples(inner, inner),
                                st.dictionaries(st.one_of(st.text(max_size=3), st.integers(-2, 2)), inner,
                                                max_size=3)),
        max_leaves=5,
    )


GARBAGE = _garbage()


def _hashable(value) -> bool:
    try:
        hash(value)
    except TypeError:
        return False
    return True


#: Garbage that can be a mapping's key.
KEY_GARBAGE = _scalars().filter(_hashable)


def keys(*valid):
    """Valid names (half the time) or garbage, as mapping keys."""
    return st.one_of(st.sampled_from(valid), KEY_GARBAGE)


def mixed(*valid, garbage=GARBAGE):
    """Valid values (half the time) or garbage."""
    return st.one_of(st.sampled_from(valid), garbage) if valid else garbage


def positive_floats():
    """Numbers of every size, for tolerances and steps: tiny, huge and plain."""
    return st.one_of(st.floats(min_value=1e-320, max_value=1e300),
                     st.sampled_from([1e-12, 1e-9, 1e-6, 1e-3, 0.01, 0.1, 1.0, 10.0, 1e6]))


def step_sizes(span: float):
    """Steps that make a run of at most 2**12 steps (milliseconds), or of at least
    2**30 (garbage: to be refused at once). The steps in between make legal
    runs that are merely long, so they are left out."""
    return positive_floats().filter(lambda h: not (span / 2**30 < h < span / 2**12))


# ---------------------------------------------------------------------------
# Small diagrams and results
# ---------------------------------------------------------------------------

def ode_diagram() -> Diagram:
    d = Diagram()
    d.add("r", blocks.Step())
    d.add("p", blocks.TransferFunction([1], [1, 1]))
    d.connect("r.y", "p.u")
    return d


def sde_diagram() -> Diagram:
    d = Diagram()
    d.add("r", blocks.Step())
    d.add("s", blocks.Sensor(tau=0.1, noise=0.2))
    d.connect("r.y", "s.u")
    return d


def open_diagram() -> Diagram:
    """A diagram with an exposed input ``u`` (width 1) and output ``y``."""
    d = Diagram()
    d.add("g", blocks.Gain(2.0))
    d.add("p", blocks.TransferFunction([1], [1, 1]))
    d.connect("g.y", "p.u")
    d.expose_input("u", "g.u")
    d.expose_output("y", "p.y")
    return d


def rich_diagram() -> Diagram:
    """Blocks, a subsystem and free ports to wire, for the builder methods."""
    loop = Diagram()
    loop.add("plant", blocks.TransferFunction([2], [1, 1]))
    loop.add("sensor", blocks.Sensor(tau=0.05))
    loop.connect("plant.y", "sensor.u")
    loop.expose_input("u", "plant.u")
    loop.expose_output("y", "sensor.y")
    d = Diagram()
    d.add("r", blocks.Step())
    d.add("e", blocks.Sum("+-"))
    d.add("loop", loop)
    d.add("g", blocks.Gain(2.0))
    d.add("m", blocks.Mux(2))
    d.add("c", blocks.Constant([1.0, 2.0]))
    d.connect("r.y", "e.u0")
    d.connect("e.y", "g.u")
    d.connect("g.y", "loop.u")
    d.connect("loop.y", "e.u1")
    return d


RICH_NAMES = ["r", "e", "loop", "g", "m", "c", "loop.plant", "loop.sensor", "new", "z", "u", "y"]
RICH_PORTS = ["r.y", "e.u0", "e.u1", "e.y", "loop.u", "loop.y", "g.u", "g.y", "m.u0", "m.u1", "m.y", "c.y",
              "loop.plant.y", "loop.plant.u", "new.y", "r.u", "g.x", "e", "e.", ".y", "e.y.z", "r.y ", "R.y"]


def fresh_blocks():
    """Blocks and things that are not quite blocks, made anew for each draw."""
    return st.sampled_from([
        lambda: blocks.Step(), lambda: blocks.TransferFunction([1], [1, 1]),
        lambda: blocks.TransferFunction([1], [1, 2, 1]), lambda: blocks.Gain(3.0),
        lambda: blocks.Gain(np.ones((2, 1))), lambda: blocks.Sum("++"), lambda: blocks.Sum("+-", width=2),
        lambda: blocks.Sensor(tau=0.1), lambda: blocks.Mux(2), lambda: blocks.Constant(1.0),
        lambda: blocks.Constant([1.0, 2.0]), lambda: blocks.Integrator(), lambda: Diagram(), lambda: open_diagram(),
        lambda: _Uninitialised(), lambda: control.tf([1], [1, 1]), lambda: control.ss(-1, 1, 1, 0),
        lambda: blocks.Sensor, lambda: Block(),
    ]).map(lambda make: make())


BLOCKISH = st.one_of(fresh_blocks(), GARBAGE)


def _make_results():
    ode = simulate(ode_diagram(), (0.0, 1.0), t_eval=np.linspace(0, 1, 11))
    ensemble = simulate(sde_diagram(), SDE_SPAN, method="EM", dt=SDE_SPAN[1] / 32, n_paths=3, seed=1)
    sweep = simulate(ode_diagram(), (0.0, 1.0), params={"r.final": np.array([1.0, 2.0])},
                     t_eval=np.linspace(0, 1, 5))
    return {"ode": ode, "ensemble": ensemble, "sweep": sweep}


_RESULTS: dict = {}


def result(kind: str) -> SimulationResult:
    if not _RESULTS:
        _RESULTS.update(_make_results())
    return _RESULTS[kind]


# ---------------------------------------------------------------------------
# The time limit itself
# ---------------------------------------------------------------------------

def test_time_limit_lets_numba_finish_then_ends_a_hang():
    """An alarm due while numba compiles waits for it (raised there, it made a later garbage collection
    segfault), and a hang after the compile is still ended."""
    space: dict = {}
    exec(f"def f(x):\n    return x * {time.time_ns() % 1000}.5 + 1.0\n", space)   # new text: compiled here
    compiled = []
    with pytest.raises(Hang):
        with _time_limit(0.002):
            compiled.append(numba.njit(space["f"]).compile("float64(float64)"))
            stop = time.monotonic() + 30
            while time.monotonic() < stop:         # a hang in Python: the alarm must end it
                pass
    assert compiled, "the alarm was raised inside numba's compiler"


# ---------------------------------------------------------------------------
# Diagram building
# ---------------------------------------------------------------------------

def after_build(d: Diagram) -> None:
    """Whatever state the garbage left the diagram in, reading and compiling it is clean."""
    accepts(str, d)
    accepts(repr, d)
    accepts(lambda: d.graph)
    accepts(d.to_dot)
    system = accepts(compile, d)
    if not refused(system):
        accepts(simulate, system, ODE_SPAN)


@SETTINGS
@given(name=mixed(*RICH_NAMES), block=BLOCKISH)
def test_add_garbage(name, block):
    d = rich_diagram()
    accepts(d.add, name, block)
    after_build(d)


@SETTINGS
@given(src=mixed(*RICH_PORTS), dst=mixed(*RICH_PORTS))
def test_connect_garbage(src, dst):
    d = rich_diagram()
    accepts(d.connect, src, dst)
    after_build(d)


@SETTINGS
@given(name=mixed(*RICH_NAMES), block=BLOCKISH)
def test_replace_garbage(name, block):
    d = rich_diagram()
    accepts(d.replace, name, block)
    after_build(d)


@SETTINGS
@given(name=mixed(*RICH_NAMES),
       targets=st.one_of(mixed(*RICH_PORTS), st.lists(mixed(*RICH_PORTS), max_size=3),
                         st.sets(st.sampled_from(RICH_PORTS), max_size=3), st.builds(lambda: iter(["m.u0"]))))
def test_expose_input_garbage(name, targets):
    d = rich_diagram()
    accepts(d.expose_input, name, targets)
    after_build(d)
    outer = Diagram()
    accepts(outer.add, "sub", d)       # a diagram with garbage-made exposed ports, as a subsystem
    after_build(outer)


@SETTINGS
@given(name=mixed(*RICH_NAMES), source=mixed(*RICH_PORTS))
def test_expose_output_garbage(name, source):
    d = rich_diagram()
    accepts(d.expose_output, name, source)
    after_build(d)
    outer = Diagram()
    accepts(outer.add, "sub", d)
    after_build(outer)


OPERATIONS = ["add", "connect", "replace", "expose_input", "expose_output", "remove", "disconnect", "copy"]


@st.composite
def operations(draw):
    """A few builder calls with garbage arguments."""
    ops = []
    for _ in range(draw(st.integers(1, 5))):
        op = draw(st.sampled_from(OPERATIONS))
        if op in ("add", "replace"):
            args = (draw(mixed(*RICH_NAMES)), draw(BLOCKISH))
        elif op == "connect":
            args = (draw(mixed(*RICH_PORTS)), draw(mixed(*RICH_PORTS)))
        elif op == "expose_input":
            args = (draw(mixed(*RICH_NAMES)), draw(st.one_of(mixed(*RICH_PORTS), st.lists(mixed(*RICH_PORTS),
                                                                                          max_size=2))))
        elif op == "expose_output":
            args = (draw(mixed(*RICH_NAMES)), draw(mixed(*RICH_PORTS)))
        elif op == "remove":
            args = (draw(mixed(*RICH_NAMES)),)
        elif op == "disconnect":
            args = (draw(mixed(*RICH_PORTS)),)
        else:
            args = ()
        ops.append((op, args))
    return ops


def apply(d: Diagram, ops) -> Diagram:
    for op, args in ops:
        method = getattr(d, op, None)
        if method is None:      # a method not written yet; its own test says so
            continue
        out = accepts(method, *args)
        if op == "copy" and isinstance(out, Diagram):
            d = out
    return d


@SETTINGS
@given(ops=operations())
def test_sequences_of_garbage_builder_calls(ops):
    """A refused call must not leave the diagram half changed: whatever was
    accepted, the diagram still prints, compiles (or is refused) and runs."""
    d = apply(rich_diagram(), ops)
    after_build(d)


@FEW
@given(ops=operations())
def test_copy_garbage(ops):
    d = rich_diagram()
    before = (list(d.blocks), d.wires, d.exposed_inputs, d.exposed_outputs)
    twin = accepts(d.copy)
    assert isinstance(twin, Diagram), f"Diagram.copy() gave {_short(twin)}"
    twin = apply(twin, ops)       # garbage on the copy ...
    after_build(twin)
    assert (list(d.blocks), d.wires, d.exposed_inputs, d.exposed_outputs) == before, \
        "changing a copy changed the original"
    after_build(d)


@SETTINGS
@given(name=mixed(*RICH_NAMES))
def test_remove_garbage(name):
    d = rich_diagram()
    accepts(d.remove, name)
    after_build(d)


@SETTINGS
@given(ref=mixed(*RICH_PORTS))
def test_disconnect_garbage(ref):
    d = rich_diagram()
    accepts(d.disconnect, ref)
    after_build(d)


# ---------------------------------------------------------------------------
# compile
# ---------------------------------------------------------------------------

INPUT_VALUES = st.one_of(st.sampled_from([1.0, [1.0], np.sin, blocks.Constant(1.0)]), fresh_blocks(), GARBAGE)


@SETTINGS
@given(inputs=st.one_of(
    st.dictionaries(keys("u", "y", "g", "p"), INPUT_VALUES, max_size=2),
    GARBAGE,
))
def test_compile_inputs_garbage(inputs):
    system = accepts(compile, open_diagram(), inputs=inputs)
    if not refused(system):
        accepts(simulate, system, ODE_SPAN)
    accepts(compile, ode_diagram(), inputs=inputs)


@SETTINGS
@given(diagram=BLOCKISH)
def test_compile_garbage_diagram(diagram):
    accepts(compile, diagram)


# ---------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------

ODE_LABELS = ["p", "p.x", "p.x[0]", "p.x[1]", "r", "r.y", "p.y", "zz", "", "p."]
SDE_LABELS = ["s", "s.x", "s.x[0]", "r", "zz"]
PARAM_NAMES = ["p.A", "p.B", "p.C", "p.D", "r.time", "r.initial", "r.final", "s.tau", "s.noise", "p", "p.",
               "zz.tau", ".tau", "tau", "g.k"]

X0 = st.one_of(
    st.sampled_from([3.0, [3.0], np.array([3.0]), [0.0, 0.0], [[1.0]], [], [math.nan], [math.inf], ["1"], "abc",
                     [1j], [True], None, {}]),
    st.dictionaries(keys(*ODE_LABELS, *SDE_LABELS), mixed(1.0, [1.0], [1.0, 2.0], math.nan, "a", [[1.0]]),
                    max_size=2),
    GARBAGE,
)
PARAMS = st.one_of(
    st.dictionaries(keys(*PARAM_NAMES),
                    mixed(2.0, [[2.0]], [[-1.0]], np.linspace(1, 2, 3), np.ones((1, 1, 2)), math.nan, "2", True,
                          [[1j]], 0.0, -1.0, np.zeros((1, 1, 0))),
                    max_size=2),
    GARBAGE,
)
T_EVAL = st.one_of(
    st.lists(st.floats(0, ODE_SPAN[1]), min_size=0, max_size=5),
    st.lists(st.floats(0, SDE_SPAN[1]).map(lambda v: round(v, 3)), min_size=1, max_size=5, unique=True)
    .map(sorted),
    st.sampled_from([[0, math.nan, 0.05], [0.05, 0.0], [0.0, 0.0], [-1.0, 0.0], [0.0, 100.0], [[0.0, 0.01]],
                     0.01, "0.01", ["a"], [], np.array([0.0, math.inf])]),
    GARBAGE,
)

SIMULATE_KEYWORDS = {
    "method": mixed("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853", "EM", "Milstein", "SRA1",
                    "rk45", "Euler", "", None),
    "rtol": st.one_of(positive_floats(), GARBAGE),
    "atol": st.one_of(positive_floats(), st.lists(positive_floats(), max_size=2), GARBAGE),
    "max_step": st.one_of(step_sizes(ODE_SPAN[1]), GARBAGE),
    "first_step": st.one_of(positive_floats(), GARBAGE),
    "t_eval": T_EVAL,
    "x0": X0,
    "params": PARAMS,
    "inputs": st.one_of(st.dictionaries(keys("u", "r", "p"), INPUT_VALUES, max_size=2), GARBAGE),
    "divergence_bound": st.one_of(positive_floats(), GARBAGE),
    "dt": st.one_of(step_sizes(SDE_SPAN[1]), GARBAGE),
    "seed": mixed("abc", 1.5, -1, np.random.default_rng(1), True, 0, 2**64, 2**200, -(2**63), [1, 2], (1,),
                  np.int64(3), np.uint64(2**63), None, np.random.SeedSequence(1), [-1], [1.5], 10**400),
    "n_paths": mixed(1, 2, 3, 0, -1, 2.0, True, np.int64(2), np.uint8(2), 10**30, 2**63, 2**64),
    "noise": mixed(True, False, None, 0, 1, "no", np.bool_(False), np.array([True, False])),
    "progress": mixed(True, False, "auto", None, "yes", 0, 1, np.array([1, 2]), [True]),
    "keep": mixed(None, [], "x", ["x", "x"], "nope", ["nope"], 1, [1], [None], np.array(["x"]), ("x",), {"x": 1}),
    "first_path": mixed(0, 1, 3, -1, 2.5, True, None, 2**64, "1", np.int64(2)),
    "chunk_size": mixed(None, 1, 0, -1, 2.5, "a", True),
    "lockstep": mixed(True, False, None, 0, 1, "yes", np.bool_(True), [True]),
    "executor": mixed(None, 1, "local", object(), [None]),
}


@pytest.mark.parametrize("noisy", [False, True], ids=["ode", "sde"])
@pytest.mark.parametrize("keyword", sorted(SIMULATE_KEYWORDS))
@FEW
@given(data=st.data())
def test_simulate_keyword_garbage(keyword, noisy, data):
    value = data.draw(SIMULATE_KEYWORDS[keyword], label=keyword)
    if keyword == "inputs" and data.draw(st.booleans(), label="open diagram"):
        model, span = open_diagram(), ODE_SPAN
    else:
        model, span = (sde_diagram(), SDE_SPAN) if noisy else (ode_diagram(), ODE_SPAN)
    res = accepts(simulate, model, span, **{keyword: value})
    if isinstance(res, SimulationResult):
        accepts(res.to_dict)
        accepts(repr, res)


@MANY
@given(options=st.fixed_dictionaries({}, optional=SIMULATE_KEYWORDS), noisy=st.booleans())
def test_simulate_garbage_combinations(options, noisy):
    model, span = (sde_diagram(), SDE_SPAN) if noisy else (ode_diagram(), ODE_SPAN)
    res = accepts(simulate, model, span, **options)
    if isinstance(res, SimulationResult):
        accepts(res.to_dict)


def _long_span(tspan) -> bool:
    """A tspan that reads as a legal but long run (a long run is slow, not wrong)."""
    try:
        t0, t1 = (float(v) for v in tspan)
    except Exception:
        return False
    return bool(np.isfinite(t0) and np.isfinite(t1) and t1 - t0 > 1.0)


@SETTINGS
@given(model=BLOCKISH, tspan=mixed((0, 0.1), [0, 0.1], (0.0, 0.1), np.array([0.0, 0.1]), (0.1, 0), (0, 0), (0, math.nan),
                                   (0, math.inf), (-math.inf, 0), (0,), (0, 0.05, 0.1), 0.1, "0,1", (0, "1"), (0, 1j),
                                   (True, 2), None, (None, None), (0, 10**400), {0: 1}).filter(lambda v: not _long_span(v)))
def test_simulate_garbage_model_and_tspan(model, tspan):
    accepts(simulate, model, tspan)
    accepts(simulate, ode_diagram(), tspan)
    accepts(simulate, sde_diagram(), tspan)


# ---------------------------------------------------------------------------
# linearize
# ---------------------------------------------------------------------------

LINEARIZE_KEYWORDS = {
    "x": st.one_of(st.sampled_from([[0.5], np.array([0.5]), 0.5, [0.5, 0.5], [], [math.nan], ["a"], [1j], "a",
                                    [[0.5]], {"p": 0.5}, {"p": "a"}, {"zz": 1}, {"p": [1, 2]}, {"p": math.nan}]),
                   GARBAGE),
    "u": st.one_of(st.dictionaries(keys("p.u", "u", "g.u", "p.y", "zz"), mixed(1.0, [1.0], "a", math.nan, [1, 2]),
                                   max_size=2), GARBAGE),
    "t": st.one_of(st.floats(allow_nan=True, allow_infinity=True), GARBAGE),
    "inputs": st.one_of(st.lists(mixed("p.u", "u", "g.u", "p.y", "zz", "p.x"), max_size=2), GARBAGE),
    "outputs": st.one_of(st.lists(mixed("p.y", "y", "p.x[0]", "p", "p.u", "zz", "g.y"), max_size=2), GARBAGE),
    "params": PARAMS,
    "step": st.one_of(positive_floats(), GARBAGE),
    "name": mixed("lin", "a.b", ""),
}


def linearize_case(exposed: bool):
    """A diagram and valid linearize options, that garbage replaces one by one."""
    if exposed:
        return open_diagram(), {}
    return ode_diagram(), {"inputs": ["p.u"], "outputs": ["p.y"]}


@pytest.mark.parametrize("exposed", [False, True], ids=["closed", "open"])
@pytest.mark.parametrize("keyword", sorted(LINEARIZE_KEYWORDS))
@FEW
@given(data=st.data())
def test_linearize_keyword_garbage(keyword, exposed, data):
    value = data.draw(LINEARIZE_KEYWORDS[keyword], label=keyword)
    diagram, options = linearize_case(exposed)
    accepts(linearize, diagram, **{**options, keyword: value})


@SETTINGS
@given(options=st.fixed_dictionaries({}, optional=LINEARIZE_KEYWORDS), exposed=st.booleans())
def test_linearize_garbage_combinations(options, exposed):
    diagram, base = linearize_case(exposed)
    accepts(linearize, diagram, **{**base, **options})


@pytest.mark.parametrize("exposed", [False, True], ids=["closed", "open"])
def test_linearize_defaults(exposed):
    """No inputs named: the diagram's exposed inputs (none for the closed diagram)."""
    diagram = open_diagram() if exposed else ode_diagram()
    accepts(linearize, diagram)
    accepts(linearize, diagram, inputs=[])
    accepts(linearize, diagram, outputs=[])


@SETTINGS
@given(diagram=BLOCKISH)
def test_linearize_garbage_diagram(diagram):
    accepts(linearize, diagram)


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------

RESULT_NAMES = mixed("p", "p.x", "p.x[0]", "p.x[1]", "p.x[-1]", "p.y", "r.y", "r", "s", "s.x", "s.x[0]", "s.y",
                     "s.u", "p.u", "x[0]", "", ".", "p.", ".y", "p..y", "p.y.z", "P.y", "t", "zz",
                     ["p.y"], ("p.y", "r.y"), b"p.y")
VALID_NAMES = {"ode": ["p", "p.x", "p.x[0]", "p.y", "r.y"], "sweep": ["p", "p.x", "p.x[0]", "p.y", "r.y"],
               "ensemble": ["s", "s.x", "s.x[0]", "s.y", "r.y"]}


def result_names(kind: str):
    """Names that the result of ``kind`` has (a third of the time), or garbage."""
    return st.one_of(st.sampled_from(VALID_NAMES[kind]), RESULT_NAMES)


@pytest.mark.parametrize("kind", ["ode", "ensemble", "sweep"])
@pytest.mark.parametrize("accessor", ["state", "signal", "get", "labels_of", "mean", "std"])
@FEW
@given(data=st.data())
def test_result_accessor_garbage(accessor, kind, data):
    res = result(kind)
    accepts(getattr(res, accessor), data.draw(result_names(kind), label="name"))


@pytest.mark.parametrize("kind", ["ode", "ensemble"])
@FEW
@given(data=st.data(),
       q=st.one_of(st.sampled_from([0.5, [0.1, 0.9], 0.0, 1.0, 1.5, -0.1, math.nan, "0.5", None, [], [[0.5]], True,
                                    np.array([0.2, 0.8]), [0.5, "a"], 1j]), GARBAGE))
def test_result_quantile_garbage(kind, data, q):
    accepts(result(kind).quantile, data.draw(result_names(kind), label="name"), q)


@pytest.mark.parametrize("kind", ["ode", "ensemble"])
@settings(SETTINGS, max_examples=max(5, EXAMPLES // 4))
@given(data=st.data(), labels=st.one_of(st.none(), st.lists(st.text(max_size=3), max_size=3), GARBAGE))
def test_result_plot_garbage(kind, data, labels):
    res = result(kind)
    names = data.draw(st.one_of(result_names(kind), st.lists(result_names(kind), max_size=3)), label="names")
    try:
        accepts(res.plot, names)
        accepts(res.plot, names, labels=labels)
        if kind == "ensemble":
            accepts(res.plot_band, names)
    finally:
        close_figures()


@pytest.mark.parametrize("kind", ["ode", "ensemble", "sweep"])
def test_result_whole_reads(kind):
    res = result(kind)
    assert isinstance(accepts(res.to_dict), dict)
    assert isinstance(accepts(res.signals), dict)
    accepts(repr, res)


# ---------------------------------------------------------------------------
# The library's blocks
# ---------------------------------------------------------------------------

def _identity(u):
    return u


#: Arguments that build each block; the garbage replaces some of them.
VALID_ARGS = {
    "Constant": {"value": 1.0},
    "DeadZone": {"lower": -1.0, "upper": 1.0},
    "DiscreteIntegrator": {"period": 0.1},
    "DiscretePID": {"kp": 1.0, "ki": 0.5, "kd": 0.1, "period": 0.1},
    "DiscreteStateSpace": {"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "period": 0.1},
    "DiscreteTransferFunction": {"num": [1.0], "den": [1.0, -0.5], "period": 0.1},
    "LookupTable": {"breakpoints": [0.0, 1.0], "values": [0.0, 2.0]},
    "MinMax": {"kind": "max", "n": 2},
    "PID": {"kp": 1.0},
    "Pulse": {"amplitude": 1.0, "period": 1.0, "width": 0.5},
    "Quantizer": {"step": 0.5},
    "Ramp": {"slope": 1.0},
    "RateLimiter": {"rising": 1.0},
    "Relay": {"on_threshold": 1.0, "off_threshold": 0.0},
    "Saturation": {"lower": -1.0, "upper": 1.0},
    "UnitDelay": {"period": 0.1},
    "ZeroOrderHold": {"period": 0.1},
    "Function": {"func": _identity},
    "Gain": {"k": 2.0},
    "GradientAdapter": {"n": 2, "gamma": 1.0},
    "Sensor": {"tau": 0.1},
    "Source": {"func": np.sin},
    "StateSpace": {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]]},
    "TransferFunction": {"num": [1.0], "den": [1.0, 1.0]},
}

BLOCK_CLASSES = sorted(name for name in blocks.__all__ if isinstance(getattr(blocks, name), type)
                       and issubclass(getattr(blocks, name), Block))

ARGUMENT_GARBAGE = st.one_of(GARBAGE, st.sampled_from(CALLABLES), st.sampled_from(CONTROL),
                             st.sampled_from(HUGE_INTS), st.integers(-3, 5), st.sampled_from([(10**18,), (1, 10**30)]),
                             st.sampled_from(["++", "+-", "*/", "", "+*", 2, (1, 2), (0,), (1, -1), [1, -1], (2.5,)]))


def _arguments(cls) -> list[str]:
    return [name for name, prm in inspect.signature(cls).parameters.items()
            if prm.kind in (prm.POSITIONAL_OR_KEYWORD, prm.KEYWORD_ONLY)]


def exercise(block: Block) -> None:
    """A block that was built from garbage is used: printed, wired from
    constants, compiled and run (stiff-safe, so that a legal but stiff value
    is not taken for a hang)."""
    accepts(repr, block)
    d = Diagram()
    if refused(accepts(d.add, "b", block)):
        return
    for port, spec in block.inputs.items():
        # A source of the port's width that allocates nothing here (the width may be huge garbage).
        if refused(accepts(d.add, f"in_{port}", TimeSignal(_zero, width=spec.width))):
            return
        accepts(d.connect, f"in_{port}.y", f"b.{port}")
    accepts(simulate, d, ODE_SPAN, method="LSODA")


def _zero(t):
    return 0.0


def test_every_block_class_is_covered():
    assert BLOCK_CLASSES, "no block classes found in blocks.__all__"
    for name in BLOCK_CLASSES:
        cls = getattr(blocks, name)
        required = [a for a, prm in inspect.signature(cls).parameters.items()
                    if prm.default is prm.empty and prm.kind in (prm.POSITIONAL_OR_KEYWORD, prm.KEYWORD_ONLY)]
        missing = [a for a in required if a not in VALID_ARGS.get(name, {})]
        assert not missing, f"blocks.{name}: give valid values for {missing} in VALID_ARGS"


@pytest.mark.parametrize("name", BLOCK_CLASSES)
@SETTINGS
@given(data=st.data())
def test_block_constructor_garbage(name, data):
    cls = getattr(blocks, name)
    arguments = _arguments(cls)
    kwargs = dict(VALID_ARGS.get(name, {}))
    chosen = data.draw(st.lists(st.sampled_from(arguments), min_size=1, unique=True), label="garbage arguments") \
        if arguments else []
    for arg in chosen:
        kwargs[arg] = data.draw(ARGUMENT_GARBAGE, label=arg)
    block = accepts(cls, **kwargs)
    if isinstance(block, Block):
        exercise(block)


# ---------------------------------------------------------------------------
# Known reproducers
# ---------------------------------------------------------------------------

def _ode(**options):
    return lambda: simulate(ode_diagram(), ODE_SPAN, **options)


def _sde(**options):
    return lambda: simulate(sde_diagram(), SDE_SPAN, **options)


def _empty_compile():
    return compile(Diagram())


def _empty_simulate():
    return simulate(Diagram(), (0.0, 1.0))


#: (id, call, what must happen): "refused" = a ParameterError (or another
#: BlockflowError where named), "clean" = succeeds or raises a BlockflowError.
REPRODUCERS = [
    ("seed='abc'", _sde(seed="abc"), ParameterError),
    ("seed=1.5", _sde(seed=1.5), ParameterError),
    ("seed=-1", _sde(seed=-1), "clean"),
    ("seed=Generator", _sde(seed=np.random.default_rng()), "clean"),
    ("seed=True", _sde(seed=True), "clean"),
    ("ode x0=[nan]", _ode(x0=[math.nan]), ParameterError),
    ("sde x0=[nan]", _sde(x0=[math.nan]), ParameterError),
    ("ode x0={'p': nan}", _ode(x0={"p": math.nan}), ParameterError),
    ("first_step=-1", _ode(first_step=-1), ParameterError),
    ("first_step=0", _ode(first_step=0), ParameterError),
    ("first_step longer than the span", _ode(first_step=10.0), "clean"),
    ("ode atol='1e-6'", _ode(atol="1e-6"), ParameterError),
    ("sde atol='1e-6'", _sde(atol="1e-6"), ParameterError),
    ("ode rtol='1e-6'", _ode(rtol="1e-6"), ParameterError),
    ("t_eval=[0, nan, 0.1]", _ode(t_eval=[0.0, math.nan, 0.1]), ParameterError),
    ("sde t_eval=[0, nan, 0.05]", _sde(t_eval=[0.0, math.nan, 0.05]), ParameterError),
    ("Sensor(tau=True)", lambda: blocks.Sensor(tau=True), ParameterError),
    ("Gain('2')", lambda: blocks.Gain("2"), ParameterError),
    ("TransferFunction('1/(s+1)')", lambda: blocks.TransferFunction("1/(s+1)"), ParameterError),
    ("TransferFunction('1/(s+1)', [1, 1])", lambda: blocks.TransferFunction("1/(s+1)", [1, 1]), ParameterError),
    ("StateSpace complex A", lambda: blocks.StateSpace([[-1 + 1j]], [[1.0]], [[1.0]]), ParameterError),
    ("StateSpace complex B", lambda: blocks.StateSpace([[-1.0]], [[1j]], [[1.0]]), ParameterError),
    ("StateSpace complex D", lambda: blocks.StateSpace([[-1.0]], [[1.0]], [[1.0]], [[2j]]), ParameterError),
    ("max_step=1e-12", _ode(max_step=1e-12), "clean"),
    ("max_step=1e-300", _ode(max_step=1e-300), "clean"),
    ("rtol=[]", _ode(rtol=[]), "clean"),
    ("atol=[]", _ode(atol=[]), "clean"),
    ("sde atol=[]", _sde(atol=[]), "clean"),
    ("tspan=(0, 10**400)", lambda: simulate(ode_diagram(), (0, 10**400)), ParameterError),
    ("dt=1e-320", _sde(dt=1e-320), ParameterError),
    ("n_paths=2**63", _sde(n_paths=2**63), "clean"),
    ("Radau first_step=1e-320", _ode(method="Radau", first_step=1e-320), "clean"),
    ("linearize without inputs", lambda: linearize(ode_diagram()), "clean"),
    ("compile(Diagram())", _empty_compile, BlockflowError),
    ("simulate(Diagram())", _empty_simulate, BlockflowError),
]


@pytest.mark.parametrize("call, expected", [(c, e) for _, c, e in REPRODUCERS], ids=[i for i, _, _ in REPRODUCERS])
def test_known_reproducers(call, expected):
    out = accepts(call, timeout=10)
    if expected != "clean":
        assert isinstance(out, expected), f"expected a {expected.__name__}, got {_short(out)}"


@pytest.mark.parametrize("method", [None, "EM", "Milstein", "SRA1"])
def test_tiny_dt_is_refused_quickly(method):
    """dt = 1e-9 on a 10 s SDE span would be 2**34 steps: refused at once, naming the limit.

    "At once" is checked without a clock: the refusal is the option's own
    ``ParameterError`` (``name="dt"``, the value given), raised while the options
    are checked, not a run that stopped at the step limit (that is a status).
    """
    options = {} if method is None else {"method": method}
    out = accepts(simulate, sde_diagram(), (0.0, 10.0), dt=1e-9, timeout=20, **options)
    assert isinstance(out, ParameterError), f"dt=1e-9 over 10 s: expected a ParameterError, got {_short(out)}"
    assert re.search(r"step", str(out), re.IGNORECASE), f"the message does not name the step limit: {out}"
    assert (out.name, out.value) == ("dt", 1e-9), f"refused for another reason: name={out.name!r}, value={out.value!r}"


@pytest.mark.parametrize("system, wrapper", [(control.tf([1], [1, 1]), "TransferFunction"),
                                             (control.ss(-1.0, 1.0, 1.0, 0.0), "StateSpace")],
                         ids=["tf", "ss"])
def test_adding_a_control_system_says_how_to_wrap_it(system, wrapper):
    out = accepts(Diagram().add, "p", system)
    assert isinstance(out, BlockflowError), f"d.add('p', {system!r}) was accepted"
    message = str(out)
    assert re.search(rf"{wrapper}\(|wrap", message), f"the message does not say to wrap it in {wrapper}: {message}"
    assert wrapper in message


def test_scalar_x0_for_one_state():
    out = accepts(simulate, ode_diagram(), ODE_SPAN, x0=3.0)
    assert isinstance(out, SimulationResult), f"x0=3.0 for a one-state diagram was refused: {out}"
    assert out.x[0, 0] == 3.0


def test_a_span_far_longer_than_the_dynamics_ends_at_the_step_limit(monkeypatch):
    # (1, 3.2e49) would need about 1e49 steps: the run stops at MAX_STEPS with a
    # status (lowered here so that the test is quick) instead of running forever.
    import blockflow.solvers.ode as ode

    monkeypatch.setattr(ode, "MAX_STEPS", 1000)
    for method in ("RK45", "dopri5"):
        res = simulate(ode_diagram(), (1.0, 3.2e49), method=method)
        assert res.status == "failed" and "MAX_STEPS = 1,000 steps" in res.message
