"""A user's Python function in compiled code: its cache key and how numba compiles it.

:func:`fingerprint` is the disk-cache key of a function that a block's
traced graph calls as an opaque call (a ``Source``'s or ``Function``'s ``func``). numba
freezes into the compiled code everything the function reads, so the key
covers it all: the function's code, defaults and closure, the globals it
reads and the module attributes it reaches through them (``mylib.g``),
each function among them by its own key, transitively. What has no stable
value (an arbitrary object) is keyed by its identity: compiled again in
every process, never a stale answer. numpy, math and numba themselves are
keyed by name (numba's own implementations, under numba's version, which
is in the module's hash).

:func:`compile_user` compiles such a function to fail as it does in Python:
Python's error model (``1 // 0``, ``5 % 0``, ``1.0 / 0.0`` raise
``ZeroDivisionError``), bounds checks (an index past the end raises
``IndexError``) and an ``int()`` that raises on NaN (``ValueError``) and
infinity (``OverflowError``).
"""

from __future__ import annotations

import dis
import hashlib
import math
import types

import numpy as np

#: Packages whose functions numba implements itself: keyed by name, never followed.
_TRUSTED = ("numpy", "math", "cmath", "numba", "builtins", "operator")
#: How deep the key follows functions that call functions (past it: the identity, this process only).
_MAX_DEPTH = 8
#: Python's error model and bounds checks for a user's function (see :func:`compile_user`).
USER_OPTIONS = {"error_model": "python", "boundscheck": True}


def _trusted(obj) -> bool:
    name = obj.__name__ if isinstance(obj, types.ModuleType) else getattr(obj, "__module__", None)
    return isinstance(name, str) and name.split(".")[0] in _TRUSTED


def _value_key(value, depth: int, seen: frozenset) -> str:
    """A stable text for a value a user's function reads (numba freezes it into the compiled code)."""
    if isinstance(value, bool | int | float | complex | str | bytes | type(None)):
        return repr(value)
    if isinstance(value, np.ndarray):
        return f"array{value.dtype}{value.shape}:{hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()}"
    if isinstance(value, tuple | list):
        return f"{type(value).__name__}({', '.join(_value_key(v, depth, seen) for v in value)})"
    if isinstance(value, types.ModuleType):
        return f"module {value.__name__}"            # what the code reads of it: by its attribute chains
    if isinstance(value, np.ufunc | types.BuiltinFunctionType):
        return f"{getattr(value, '__module__', '')}.{value.__name__}"
    if _trusted(value) and hasattr(value, "__qualname__"):        # numba's own implementation (np.linspace)
        return f"{value.__module__}.{value.__qualname__}"
    if callable(value) and depth < _MAX_DEPTH:
        return _key(value, depth + 1, seen)
    return f"object {id(value)}"                     # no stable value: this process only


def _chains(code) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(kind, name, attributes)`` of every ``name.a.b`` the code reads: a global or a closure
    variable (``LOAD_GLOBAL`` / ``LOAD_DEREF``) followed by attribute loads."""
    found, current = [], None
    for ins in dis.get_instructions(code):
        if ins.opname in ("LOAD_ATTR", "LOAD_METHOD") and current is not None:
            current[2].append(ins.argval)
            continue
        if current is not None and current[2]:
            found.append((current[0], current[1], tuple(current[2])))
        current = None
        if ins.opname == "LOAD_GLOBAL":
            current = ("global", ins.argval, [])
        elif ins.opname == "LOAD_DEREF":
            current = ("cell", ins.argval, [])
    if current is not None and current[2]:
        found.append((current[0], current[1], tuple(current[2])))
    return found


def _attribute_keys(root, attrs, depth: int, seen: frozenset) -> list[str]:
    """The keys of what ``root.a.b`` reaches through modules (a trusted module's attributes are numba's)."""
    keys, obj = [], root
    for attr in attrs:
        if not isinstance(obj, types.ModuleType) or _trusted(obj):
            break
        obj = getattr(obj, attr, None)
        keys.append(f"{attr}={_value_key(obj, depth, seen)}")
    return keys


def _code_key(code, glob: dict, cells: dict, depth: int, seen: frozenset) -> tuple:
    """The code's bytes and constants (nested code by its own key), the globals it reads and the module
    attributes it reaches."""
    consts = tuple(_code_key(c, glob, {}, depth, seen) if isinstance(c, types.CodeType) else repr(c)
                   for c in code.co_consts)
    used = tuple((name, _value_key(glob[name], depth, seen)) for name in code.co_names if name in glob)
    reached = []
    for kind, name, attrs in _chains(code):
        scope = glob if kind == "global" else cells
        if name in scope:
            reached.append((name, tuple(_attribute_keys(scope[name], attrs, depth, seen))))
    return code.co_code, consts, code.co_names, used, tuple(reached)


def _key(obj, depth: int, seen: frozenset) -> str:
    py = getattr(obj, "py_func", None)          # a numba dispatcher: its Python function and its options
    options = ""
    if py is not None:
        options = repr(sorted((k, repr(v)) for k, v in getattr(obj, "targetoptions", {}).items()))
        obj = py
    code = getattr(obj, "__code__", None)
    if code is None:
        return f"object {id(obj)}"
    name = f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}"
    if id(obj) in seen:
        return f"recursive {name}"              # a function reached again (recursion): its key is being made
    seen = seen | {id(obj)}
    closure = obj.__closure__ or ()
    cells = {}
    for var, cell in zip(code.co_freevars, closure, strict=True):
        try:
            cells[var] = cell.cell_contents
        except ValueError:                          # an empty cell (a variable not yet bound)
            cells[var] = None
    glob = getattr(obj, "__globals__", {})
    defaults = (_value_key(obj.__defaults__ or (), depth, seen),
                _value_key(sorted((obj.__kwdefaults__ or {}).items()), depth, seen))
    text = repr((_code_key(code, glob, cells, depth, seen), tuple(_value_key(v, depth, seen) for v in cells.values()),
                 defaults, name, options))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def fingerprint(obj) -> str:
    """What identifies a Python function (or numba dispatcher) for the disk cache (see the module
    docstring). Anything else (a callable object, a ``functools.partial``) is keyed by its identity:
    correct, but cached for this process only."""
    if isinstance(obj, np.ufunc | types.BuiltinFunctionType):
        return f"{getattr(obj, '__module__', '')}.{obj.__name__}"
    return _key(obj, 0, frozenset())


# -- compiling a user's function ------------------------------------------------------------------
def checked_int(value):
    """``int(value)`` as Python does it: NaN raises ValueError and infinity OverflowError (numba's
    own ``int`` of a float returns INT64_MIN for both)."""
    return int(value)


def _install_overload() -> None:
    from numba import types as nt
    from numba.extending import overload

    @overload(checked_int)
    def _checked_int(value):
        if isinstance(value, nt.Float):
            def impl(value):
                if math.isnan(value):
                    raise ValueError("cannot convert float NaN to integer")
                if math.isinf(value):
                    raise OverflowError("cannot convert float infinity to integer")
                return int(value)
            return impl
        return lambda value: int(value)


_installed = False


def compile_user(obj):
    """A numba dispatcher of the user's function ``obj`` (a Python function or a dispatcher, recompiled
    from its Python function) with :data:`USER_OPTIONS` and :func:`checked_int` for ``int``."""
    global _installed
    import numba

    if not _installed:
        _install_overload()
        _installed = True
    options = {}
    py = getattr(obj, "py_func", None)
    if py is not None:
        options = {k: v for k, v in obj.targetoptions.items() if k not in ("cache", "nopython")}
        obj = py
    if not isinstance(obj, types.FunctionType):
        # A callable object, a method, a functools.partial: numba compiles plain functions only.
        from .refusals import NotCompilable

        raise NotCompilable(f"backend='numba': a user's callable {type(obj).__name__!r} is not a plain function "
                            "numba can compile (an object with __call__, a bound method or a partial); pass a "
                            "function, or run backend='python'")
    glob = dict(obj.__globals__)
    if "int" not in glob:                           # the builtin, not a name of the user's own
        glob["int"] = checked_int
    func = types.FunctionType(obj.__code__, glob, obj.__name__, obj.__defaults__, obj.__closure__)
    func.__kwdefaults__ = obj.__kwdefaults__
    func.__qualname__ = obj.__qualname__
    func.__module__ = obj.__module__
    return numba.njit(func, **{**options, **USER_OPTIONS})

