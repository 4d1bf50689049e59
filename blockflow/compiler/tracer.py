"""Tracing a block's methods into expression graphs, once per block structure.

:func:`trace_block` calls each hook of a block that applies to it
(``output``, ``deriv``, ``diffusion``, ``guards``, ``update``, ``on_event``
per event, ``on_restart``) once, with symbolic arguments from
:func:`traced_inputs`: ``t``, the block's states ``x``, its inputs ``u`` and
its parameters ``p`` as :class:`~blockflow.compiler.traced_array.Traced`
arrays of graph leaves (``sym("x", i)``, ``sym("u", port, i)``,
``sym("p", name, i)``). Constructor arguments stay what they are: static
attributes of the block. The result, a :class:`BlockTrace`, holds the graph
of every hook that traced and a :class:`TraceError` for every one that did
not (a Python ``if`` on a value, ``float()``, an in-place write into an input,
a numpy function without a rule, an exception), naming the block, the method
and the line of its source where tracing stopped.

Traces are cached by :func:`structure_key`: blocks of one structure (type,
ports, states, events, sample time, noise, parameter shapes and static
configuration) share one trace, whatever their parameter values.

``t`` is a 0-d traced array rather than a bare node, so that numpy's
dispatch sees it (``np.where(t < 1, a, b)``); indexing one element of a
traced array gives a 0-d traced array for the same reason. A call the tracer
cannot follow can be wrapped in :func:`opaque` (from
:mod:`blockflow.compiler.opaque`, re-exported here).

Sums follow numpy's order on an unbatched float array: a reduction over the
last axes (or all) is numpy's pairwise summation, any other axis in order;
products of matrices (``@``, ``dot``, ``einsum``) are ``a0*b0 + a1*b1 + ...``
left to right, which numpy's BLAS-backed float products equal only to
rounding.
"""

from __future__ import annotations

import collections
import dataclasses
import linecache
import math
import os
import threading
import traceback
import weakref
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import BlockflowError
from ..model.block import Block
from ..model.opaque_calls import register_opaque
from . import traced_functions  # noqa: F401 (registers numpy's functions for traced arrays)
from .graph import Node, NotTraceable, sym
from .opaque import opaque
from .traced_array import Traced, objects, scalar, traced_array

__all__ = ["BlockTrace", "TraceError", "Traced", "opaque", "structure_key", "trace_block", "traced_inputs"]

#: The hooks a trace covers, in the order of :meth:`BlockTrace.hooks`.
HOOKS = ("output", "deriv", "diffusion", "guards", "update", "on_event", "on_restart")
#: How many traces the cache keeps (least recently used first out).
CACHE_SIZE = 4096


class TraceError(BlockflowError):
    """A block method that does not trace.

    Parameters
    ----------
    message : str
        The message.
    block : str
        The block: its path where known, else its class name.
    method : str
        The hook (``"output"``, ``"on_event"``, ...).
    line : str
        ``"file:lineno: text"``, the line of the block's source where tracing stopped.
    reason : str
        What the code did and how to write it so that it traces.
    kind : str
        The block's class name (for :meth:`named`).

    Attributes
    ----------
    block, method, line, reason : str
        As given.
    """

    def __init__(self, message: str = "", *, block: str = "", method: str = "", line: str = "",
                 reason: str = "", kind: str = "") -> None:
        super().__init__(message)
        self.block, self.method, self.line, self.reason = block, method, line, reason
        self._kind = kind

    def named(self, path: str) -> TraceError:
        """The same error naming the block by its path in a diagram (``"loop.sat"``)."""
        return _error(path, self._kind, self.method, self.line, self.reason)


def _error(path: str | None, kind: str, method: str, line: str, reason: str) -> TraceError:
    who = f"block '{path}' ({kind})" if path else f"block {kind}"
    file, _, text = line.partition(": ")
    where = f"{file}: {text.strip()!r} " if text else (f"{line}: " if line else "")
    return TraceError(f"{who}: {method} does not trace: {where}{reason}", block=path or kind, method=method,
                      line=line, reason=reason, kind=kind)


@dataclasses.dataclass(frozen=True, eq=False)
class BlockTrace:
    """The traced graphs of one block structure's hooks.

    Parameters
    ----------
    key : tuple
        The :func:`structure_key` it was traced for.
    outputs : dict of str to list of Node, or None
        Output port -> its ``width`` nodes.
    deriv : list of Node or None
        The ``n_continuous`` nodes of ``deriv``.
    diffusion : list of Node or None
        The ``n_noise`` nodes of ``diffusion``.
    guards : dict of str to Node, or None
        Event name -> its guard.
    update : list of Node or None
        The ``n_states`` nodes of ``x[k+1]``.
    on_event : dict of str to list of Node, or None
        Event name -> the ``n_states`` nodes of ``x⁺``.
    on_restart : list of Node or None
        The ``n_states`` nodes of ``x⁺``.
    failures : dict of str to TraceError
        Hook -> why it did not trace (absent: traced, or does not apply).
    applies : tuple of str
        The hooks that apply to the block (see :meth:`hooks`).
    """

    key: tuple
    outputs: dict[str, list[Node]] | None = None
    deriv: list[Node] | None = None
    diffusion: list[Node] | None = None
    guards: dict[str, Node] | None = None
    update: list[Node] | None = None
    on_event: dict[str, list[Node]] | None = None
    on_restart: list[Node] | None = None
    failures: dict[str, TraceError] = dataclasses.field(default_factory=dict)
    applies: tuple[str, ...] = ()

    def hooks(self) -> tuple[str, ...]:
        """The hooks that apply to the block: ``output`` always; ``deriv`` with continuous states;
        ``diffusion`` with noise; ``guards`` and ``on_event`` with events; ``update`` with a sample
        time; ``on_restart`` when the block implements it."""
        return self.applies

    def traced(self, hook: str) -> bool:
        """True when ``hook`` applies to the block and traced."""
        return hook in self.applies and hook not in self.failures


def applicable_hooks(block: Block) -> tuple[str, ...]:
    """The hooks of ``block`` that a trace covers (see :meth:`BlockTrace.hooks`)."""
    found = ["output"]
    if block.n_continuous:
        found.append("deriv")
    if block.n_noise:
        found.append("diffusion")
    if block.events:
        found.append("guards")
    if block.sample_time is not None:
        found.append("update")
    if block.events:
        found.append("on_event")
    if block.has_restart:
        found.append("on_restart")
    return tuple(h for h in HOOKS if h in found)


# -- symbolic inputs ---------------------------------------------------------------------------------
def traced_inputs(block: Block) -> tuple[Traced, Traced, dict[str, Traced], dict[str, Traced]]:
    """Symbolic ``t, x, u, p`` for ``block``: read-only traced arrays of graph leaves.

    Parameters
    ----------
    block : Block
        The block.

    Returns
    -------
    t : Traced
        0-d, the leaf ``("t",)`` (a 0-d array rather than a bare node, so that numpy's
        functions see it: ``np.where(t < 1, a, b)``).
    x : Traced
        ``(n_states,)``, leaves ``("x", i)``.
    u : dict of str to Traced
        Input port -> ``(width,)``, leaves ``("u", port, i)``.
    p : dict of str to Traced
        Parameter -> an array of its declared shape, leaves ``("p", name, i)`` (C order).
    """
    t = scalar(sym("t"))
    t.flags.writeable = False
    x = traced_array([sym("x", i) for i in range(block.n_states)], label="x", writeable=False)
    u = {name: traced_array([sym("u", name, i) for i in range(port.width)], label=f"u[{name!r}]",
                            writeable=False) for name, port in block.inputs.items()}
    p = {}
    for name, prm in block.params.items():
        shape = prm.default.shape
        p[name] = traced_array([sym("p", name, i) for i in range(math.prod(shape))], shape,
                               label=f"p[{name!r}]", writeable=False)
    return t, x, u, p


# -- the structure key -------------------------------------------------------------------------------
#: Block attributes the key reads through the declarations (or leaves out: parameter values).
_DECLARED = frozenset({"_inputs", "_outputs", "_states", "_params", "_n_states", "_noise", "_events",
                       "_sample_time", "_added", "_arguments"})
_SCALARS = (int, bool, str, bytes, complex, type(None))


class _Same:
    """An object in a key by identity (it has no value semantics).

    Held weakly where the object allows it, so that a key never keeps a user's object (and what
    it refers to: a diagram) alive; the traces of such keys are cached weakly too (``_by_identity``).
    """

    __slots__ = ("_ref", "_id")

    def __init__(self, obj) -> None:
        self._id = id(obj)
        try:
            self._ref = weakref.ref(obj)
        except TypeError:                       # no weak references (a builtin): held, so its id is not reused
            self._ref = lambda obj=obj: obj

    @property
    def obj(self):
        return self._ref()

    def __eq__(self, other) -> bool:
        if not isinstance(other, _Same) or other._id != self._id:
            return False
        mine = self._ref()
        return mine is not None and mine is other._ref()

    def __hash__(self) -> int:
        return self._id


def _fingerprint(value):
    kind = type(value)
    if kind is float:
        return (float, value.hex() if value == value else "nan")     # -0.0 and 0.0 differ in a trace
    if kind in _SCALARS:
        return (kind, value)
    if kind is np.ndarray:
        if value.dtype == object:
            return (np.ndarray, value.shape, tuple(_fingerprint(v) for v in value.flat))
        return (np.ndarray, value.shape, value.dtype.str, value.tobytes())
    if kind in (tuple, list):
        return (kind, tuple(_fingerprint(v) for v in value))
    if kind is dict:
        return (dict, tuple((k, _fingerprint(v)) for k, v in value.items()))
    if kind is slice:
        return (slice, _fingerprint(value.start), _fingerprint(value.stop), _fingerprint(value.step))
    if kind is range:
        return (range, value.start, value.stop, value.step)
    if kind in (set, frozenset):
        return (kind, frozenset(_fingerprint(v) for v in value))
    if isinstance(value, np.generic):
        return (kind, value.tobytes())
    if kind.__eq__ is object.__eq__:
        return _Same(value)            # functions, classes, plain objects: by identity
    try:
        hash(value)
    except TypeError:
        return _Same(value)
    return value                        # value semantics (frozen dataclasses, enums, ...)


def structure_key(block: Block) -> tuple:
    """A key equal for two blocks whose traces are the same graph up to parameter values.

    The block's type, port names, widths and ``depends_on``, states (names, sizes, which are
    discrete), events, sample time, noise, parameter names and shapes, and a fingerprint of every
    other attribute of the block (its static configuration: arrays by shape, dtype and bytes,
    containers by content, objects without value semantics by identity). Parameter values, the
    recorded constructor arguments, initial states and attributes named like a parameter (which
    hold its value, such as ``TransferFunction.num``) are left out.

    Parameters
    ----------
    block : Block
        The block.

    Returns
    -------
    tuple
        Hashable.
    """
    d = block.__dict__
    if "_inputs" not in d:
        raise BlockflowError(f"{type(block).__name__}.__init__ must call super().__init__() before it can be traced")
    params = d["_params"]        # an attribute named like a parameter holds its value (TransferFunction.num)
    return (type(block),
            tuple((n, q.width) for n, q in d["_inputs"].items()),
            tuple((n, q.width, q.depends_on) for n, q in d["_outputs"].items()),
            tuple((n, s.size, s.discrete) for n, s in d["_states"].items()),
            tuple((n, q.default.shape) for n, q in d["_params"].items()),
            tuple(d["_events"].values()), d["_sample_time"], tuple(d["_noise"].items()),
            tuple((k, _fingerprint(v)) for k, v in d.items() if k not in _DECLARED and k not in params))


# -- tracing -------------------------------------------------------------------------------------------
_cache: collections.OrderedDict = collections.OrderedDict()
#: Traces whose key holds an object by identity (a user's function): kept only while a system holds
#: them, so that the cache never keeps a user's objects (and what they refer to) alive.
_by_identity: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
_lock = threading.RLock()


def _holds_identity(key) -> bool:
    if isinstance(key, _Same):
        return True
    return isinstance(key, tuple) and any(_holds_identity(part) for part in key)


def trace_block(block: Block, *, path: str | None = None) -> BlockTrace:
    """The traced graphs of ``block``'s hooks, cached by :func:`structure_key`.

    Parameters
    ----------
    block : Block
        The block.
    path : str, optional
        Its path in a diagram, named in the failures' messages (the cached trace is shared by
        every block of the structure; with ``path`` a failing one is returned with its
        errors renamed).

    Returns
    -------
    BlockTrace
        The same object for every block of one structure (while cached, and unless ``path``
        renames failures).
    """
    key = structure_key(block)
    with _lock:
        weak = _holds_identity(key)
        cache = _by_identity if weak else _cache
        found = cache.get(key)
        if found is None:
            found = _trace(block, key)
            cache[key] = found
            while len(_cache) > CACHE_SIZE:
                _cache.popitem(last=False)
        elif not weak:
            _cache.move_to_end(key)
    if path is None or not found.failures:
        return found
    return dataclasses.replace(found, failures={h: e.named(path) for h, e in found.failures.items()})


def clear_cache() -> None:
    """Forget every cached trace (tests; a block class redefined in a session)."""
    with _lock:
        _cache.clear()
        _by_identity.clear()


def _trace(block: Block, key: tuple) -> BlockTrace:
    t, x, u, p = traced_inputs(block)
    applies = applicable_hooks(block)
    results: dict[str, Any] = {}
    failures: dict[str, TraceError] = {}

    def run(hook: str, call: Callable, label: str | None = None):
        try:
            with np.errstate(all="ignore"):
                return call(dict(u), dict(p))
        except Exception as exc:     # any failure of a hook: the block runs on the numpy path
            failures[hook] = _failure(block, label or hook, getattr(type(block), hook), exc)
            return None

    for hook in applies:
        if hook == "on_event":
            found = {}
            for name in block.events:
                value = run(hook, lambda uu, pp, name=name: _conform(
                    block.on_event(t, x, uu, pp, name), block.n_states, f"on_event({name!r})"),
                    f"on_event (event {name!r})")
                if value is None:
                    break
                found[name] = value
            results[hook] = None if hook in failures else found
        else:
            results[hook] = run(hook, _HOOK_CALLS[hook](block, t, x))
    results["outputs"] = results.pop("output", None)
    return BlockTrace(key=key, failures=failures, applies=applies, **results)


def _outputs(block, t, x):
    def call(u, p):
        return _output_nodes(block, block.output(t, x, u, p))
    return call


def _vector(method: str, size: Callable[[Block], int]):
    def make(block, t, x):
        def call(u, p):
            return _conform(getattr(block, method)(t, x, u, p), size(block), f"{method}()")
        return call
    return make


def _guards(block, t, x):
    def call(u, p):
        return _guard_nodes(block, block.guards(t, x, u, p))
    return call


_HOOK_CALLS = {"output": _outputs, "deriv": _vector("deriv", lambda b: b.n_continuous),
               "diffusion": _vector("diffusion", lambda b: b.n_noise), "guards": _guards,
               "update": _vector("update", lambda b: b.n_states),
               "on_restart": _vector("on_restart", lambda b: b.n_states)}


# -- what a hook returned, as nodes (the plain plan's conform rules, without a batch) ------------------
def _flat(value, what: str) -> np.ndarray:
    if value is None:
        raise NotTraceable(f"{what} returned None; is a return missing?")
    if isinstance(value, np.ndarray) and value.dtype.kind == "c" or isinstance(value, complex):
        raise NotTraceable(f"{what} returned complex values, expected real ones")
    try:
        return objects(value)
    except NotTraceable as exc:
        raise NotTraceable(f"{what} returned {type(value).__name__}: {exc.reason}") from None


def _conform(value, width: int, what: str) -> list[Node]:
    arr = _flat(value, what)
    if arr.shape == (width,):
        return list(arr)
    if arr.ndim == 0 and width == 1:
        return [arr[()]]
    hint = (f"; a scalar is not broadcast: return {width} values" if arr.ndim == 0 else f" (width {width})")
    raise NotTraceable(f"{what} returned shape {arr.shape}, expected shape ({width},){hint}")


def _output_nodes(block: Block, y) -> dict[str, list[Node]]:
    if not isinstance(y, Mapping):
        raise NotTraceable(f"output() returned a {type(y).__name__}; it must return a dict with every declared "
                           f"output {list(block.outputs)}")
    missing = [name for name in block.outputs if name not in y]
    if missing:
        raise NotTraceable(f"output() did not return port(s) {missing}; it must return every declared output "
                           f"{list(block.outputs)}")
    return {name: _conform(y[name], port.width, f"output {name!r}") for name, port in block.outputs.items()}


def _guard_nodes(block: Block, found) -> dict[str, Node]:
    names = list(block.events)
    if not isinstance(found, Mapping) or set(found) != set(names):
        got = sorted(found) if isinstance(found, Mapping) else type(found).__name__
        raise NotTraceable(f"guards() returned {got}, expected a dict with exactly its events {names}")
    out = {}
    for name in names:
        arr = _flat(found[name], f"guard {name!r}")
        if arr.size != 1 or arr.ndim > 1:
            raise NotTraceable(f"guard {name!r} has shape {arr.shape}, expected a scalar")
        out[name] = arr.reshape(())[()]
    return out


# -- where tracing stopped ------------------------------------------------------------------------------
_HERE = os.path.dirname(os.path.abspath(__file__)) + os.sep
_NUMPY = os.path.dirname(os.path.abspath(np.__file__)) + os.sep


def _internal(filename: str) -> bool:
    if filename.startswith("<"):            # numpy's "<__array_function__ internals>" and the like
        return True
    path = os.path.abspath(filename)
    return path.startswith(_HERE) or path.startswith(_NUMPY)


def _shown(filename: str) -> str:
    path = os.path.abspath(filename)
    try:
        rel = os.path.relpath(path)
    except ValueError:                       # another drive (Windows)
        return path
    return path if rel.startswith("..") else rel


def _line_of(exc: BaseException, method) -> str:
    """``"file:lineno: text"`` of the last frame of ``exc`` outside the tracer and numpy (the method's
    ``def`` line when none is: a failure in what it returned)."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if not _internal(f.filename)]
    if frames:
        frame = frames[-1]
        text = frame.line or linecache.getline(frame.filename, frame.lineno)
        return f"{_shown(frame.filename)}:{frame.lineno}: {text.strip()}"
    code = getattr(getattr(method, "__func__", method), "__code__", None)
    if code is None:
        return ""
    text = linecache.getline(code.co_filename, code.co_firstlineno).strip()
    return f"{_shown(code.co_filename)}:{code.co_firstlineno}: {text}"


def _reason(exc: Exception) -> str:
    if isinstance(exc, NotTraceable):
        return exc.reason
    if isinstance(exc, ValueError) and "read-only" in str(exc):
        return ("writes into a read-only input (in place); work on a copy (x = x.copy()) or build a new "
                "array (np.where, np.concatenate)")
    return f"raised {type(exc).__name__}: {exc}"


def _failure(block: Block, method: str, func, exc: Exception) -> TraceError:
    return _error(None, type(block).__name__, method, _line_of(exc, func), _reason(exc))


# Block code calls blockflow.model.opaque (the library imports only the model, which cannot import the
# compiler built on it); the model forwards to this implementation once the tracer is loaded.
register_opaque(opaque)
