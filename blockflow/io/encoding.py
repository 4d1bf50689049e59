"""Constructor arguments as plain JSON data, and back.

What a file can hold, and how (everything else is refused by ``save``):

==========================  ==============================================================
value                       in the file
==========================  ==============================================================
None, bool, int, str        as is
float                       as is (JSON writes ``repr``: the exact bits come back);
                            ``{"float": "inf"}``, ``"-inf"``, ``"nan"`` when not finite
list, tuple                 a list
numpy array                 ``{"array": nested lists, "dtype": "float"}`` (``"int"``, ``"bool"``;
                            ``"shape"`` too when it has no elements)
dict with str keys          ``{"dict": {...}}``
expression                  ``{"expr": "sin(3*t)"}``
registered function         ``{"function": "name"}``
python-control system       ``{"tf": {"num": ..., "den": ..., "dt": 0}}``,
                            ``{"ss": {"A": ..., "B": ..., "C": ..., "D": ..., "dt": 0}}``
a block                     ``{"block": {"type": "Gain", "args": {...}}}``
==========================  ==============================================================

A dict in the file is always one of these tags; any other key is refused.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import control as ct
import numpy as np

from ..errors import BlockflowError, FileFormatError
from ..model.block import Block
from . import registry
from .expressions import Expression

_DTYPES = {"float": np.float64, "int": np.int64, "bool": np.bool_}
TAGS = ("float", "array", "dict", "expr", "function", "tf", "ss", "block")


def fail(place: str, message: str) -> FileFormatError:
    """A :class:`FileFormatError` whose message starts with ``place``."""
    return FileFormatError(f"{place}: {message}", place=place)


def _float(value: float) -> Any:
    if math.isfinite(value):
        return value
    return {"float": "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")}


def _array(value: np.ndarray, place: str) -> dict:
    kind = next((k for k, t in (("bool", np.bool_), ("int", np.integer), ("float", np.floating))
                 if np.issubdtype(value.dtype, t)), None)
    if kind is None:
        raise fail(place, f"an array of dtype {value.dtype} cannot be written; a file holds float, int and bool "
                          "arrays")
    data = {"array": encode(value.tolist(), place), "dtype": kind}
    if value.size == 0:
        data["shape"] = list(value.shape)
    return data


def _system(value, place: str) -> dict:
    dt = value.dt if isinstance(value.dt, bool | type(None)) else (float(value.dt) if value.dt else 0)
    if isinstance(value, ct.TransferFunction):
        siso = value.ninputs == 1 and value.noutputs == 1
        num = value.num[0][0] if siso else value.num
        den = value.den[0][0] if siso else value.den
        return {"tf": {"num": encode(np.asarray(num, dtype=float).tolist() if siso else
                                     [[np.asarray(c, dtype=float).tolist() for c in row] for row in num], place),
                       "den": encode(np.asarray(den, dtype=float).tolist() if siso else
                                     [[np.asarray(c, dtype=float).tolist() for c in row] for row in den], place),
                       "dt": dt}}
    matrices = {k: np.asarray(getattr(value, k), dtype=float) for k in "ABCD"}
    # Nested lists; an empty matrix (no states) as an array, which keeps its shape.
    return {"ss": {**{k: _array(m, f"{place}.{k}") if m.size == 0 else encode(m.tolist(), f"{place}.{k}")
                      for k, m in matrices.items()}, "dt": dt}}


def _refused(value: Any, place: str) -> FileFormatError:
    if callable(value):
        what = "a lambda" if getattr(value, "__name__", "") == "<lambda>" else (
            f"the function {getattr(value, '__qualname__', repr(value))}, which is not registered")
        return fail(place, f"{what} cannot be written to a file (loading never runs code); write it as an "
                           "expression string such as 'sin(3*t)' or 'u[0]*u[1]', or register it with "
                           "blockflow.register_function(name, func)")
    return fail(place, f"a {type(value).__name__} ({value!r:.60}) cannot be written to a file; a file holds "
                       "numbers, strings, lists, arrays, expressions, registered functions and python-control "
                       "systems")


def encode(value: Any, place: str) -> Any:
    """``value`` as plain JSON data (see the module docstring).

    Parameters
    ----------
    value : object
        A constructor argument.
    place : str
        Where it goes in the file, for messages (``"blocks.plant.args.num"``).

    Returns
    -------
    object
        JSON data: None, bool, int, float, str, list or a tagged dict.

    Raises
    ------
    FileFormatError
        If the value cannot be written (a lambda, an arbitrary object).
    """
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, float | np.floating):
        return _float(float(value))
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, list | tuple):
        return [encode(v, f"{place}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _array(value, place)
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise fail(place, f"a dict with keys {list(value)!r:.60} cannot be written; keys must be strings")
        return {"dict": {k: encode(v, f"{place}.{k}") for k, v in value.items()}}
    if isinstance(value, Expression):
        return {"expr": value.text}
    if isinstance(value, ct.TransferFunction | ct.StateSpace):
        return _system(value, place)
    if isinstance(value, Block):
        return {"block": block_call(value, place)}
    name = registry.function_name(value)
    if name is not None:
        return {"function": name}
    raise _refused(value, place)


def block_call(block: Block, place: str) -> dict:
    """``{"type": ..., "args": {...}}`` of a block: its registered type name and encoded arguments.

    Parameters
    ----------
    block : Block
    place : str
        Where the block goes in the file (``"blocks.plant"``).

    Returns
    -------
    dict
    """
    name = registry.type_name(block)
    if name is None:
        cls = type(block)
        raise fail(place, f"the block class {cls.__module__}.{cls.__qualname__} is not registered, so a file "
                          f"cannot name it; register it with blockflow.register_block({cls.__qualname__}) "
                          "(in the code that saves and in the code that loads)")
    try:
        args = block.arguments()
    except BlockflowError as exc:
        raise fail(place, str(exc)) from None
    return {"type": name, "args": {k: encode(v, f"{place}.args.{k}") for k, v in args.items()}}


# -- decoding -------------------------------------------------------------------------------------
def _decode_float(text: Any, place: str) -> float:
    if text not in ("inf", "-inf", "nan"):
        raise fail(place, f"got {{'float': {text!r}}}, expected 'inf', '-inf' or 'nan'")
    return float(text)


def _decode_array(data: dict, place: str) -> np.ndarray:
    unknown = set(data) - {"array", "dtype", "shape"}
    if unknown:
        raise fail(place, f"unknown key(s) {sorted(unknown)} in an array; expected 'array', 'dtype' and 'shape'")
    dtype = data.get("dtype", "float")
    if not isinstance(dtype, str) or dtype not in _DTYPES:      # a list or dict is not even hashable
        raise fail(f"{place}.dtype", f"got {dtype!r}, expected one of {list(_DTYPES)}")
    values = decode(data["array"], f"{place}.array")
    try:
        if "shape" in data:
            shape = data["shape"]
            if not (isinstance(shape, list) and all(type(n) is int and n >= 0 for n in shape)
                    and math.prod(shape) == 0):
                raise fail(f"{place}.shape", f"got {shape!r}, expected the shape of an empty array, e.g. [0, 2]")
            return np.zeros(shape, dtype=_DTYPES[dtype])
        _check_numbers(values, dtype, f"{place}.array")
        return np.array(values, dtype=_DTYPES[dtype])
    except (ValueError, OverflowError) as exc:          # ragged nesting, an integer beyond int64
        raise fail(f"{place}.array", f"not a rectangular array of numbers ({exc})") from None


def _check_numbers(values: Any, dtype: str, place: str) -> None:
    if isinstance(values, list):
        for i, v in enumerate(values):
            _check_numbers(v, dtype, f"{place}[{i}]")
        return
    ok = {"bool": isinstance(values, bool), "int": type(values) is int,
          "float": isinstance(values, int | float) and not isinstance(values, bool)}[dtype]
    if not ok:
        raise fail(place, f"got {values!r:.60}, expected a {dtype} element")


def _decode_system(kind: str, data: Any, place: str):
    keys = ("num", "den") if kind == "tf" else ("A", "B", "C", "D")
    if not isinstance(data, dict) or not set(keys) <= set(data) or set(data) - {*keys, "dt"}:
        raise fail(place, f"expected a dict with the keys {list(keys)} and optionally 'dt'")
    dt = data.get("dt", 0)
    if not (dt is None or isinstance(dt, bool) or (isinstance(dt, int | float) and math.isfinite(dt) and dt >= 0)):
        raise fail(f"{place}.dt", f"got {dt!r}, expected 0 (continuous), a sample period > 0, true or null")
    parts = []
    for k in keys:
        value = decode(data[k], f"{place}.{k}")
        if kind == "tf" and isinstance(value, list):
            _check_numbers(value, "float", f"{place}.{k}")    # numbers only, named where they are not
        try:
            parts.append(np.asarray(value, dtype=float) if kind == "ss" or _flat(value) else value)
        except (TypeError, ValueError):
            raise fail(f"{place}.{k}", f"got {value!r:.60}, expected numbers") from None
    try:
        return ct.tf(*parts, dt) if kind == "tf" else ct.ss(*parts, dt)
    except Exception as exc:        # python-control's own checks (shapes, a zero denominator)
        raise fail(place, f"python-control refused the system: {exc}") from None


def _flat(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)


def decode(data: Any, place: str) -> Any:
    """The value that :func:`encode` wrote as ``data``.

    Parameters
    ----------
    data : object
        JSON data read from a file.
    place : str
        Where it is in the file, for messages.

    Returns
    -------
    object

    Raises
    ------
    FileFormatError
        For anything :func:`encode` does not write (an unknown tag, an
        unregistered function or block type, ...).
    """
    if data is None or isinstance(data, bool | int | str):
        return data
    if isinstance(data, float):
        return data
    if isinstance(data, list):
        return [decode(v, f"{place}[{i}]") for i, v in enumerate(data)]
    if not isinstance(data, dict):
        raise fail(place, f"got a {type(data).__name__}, expected JSON data")
    tags = [key for key in data if key in TAGS]
    tag = tags[0] if len(tags) == 1 else None
    if tag is None or (len(data) != 1 and tag != "array"):        # an array also has "dtype" (and "shape")
        raise fail(place, f"a dict with the keys {list(data)!r:.80} is no value a file holds; expected one of the "
                          f"tags {list(TAGS)} (e.g. {{'expr': 'sin(t)'}})")
    value = data[tag]
    where = f"{place}.{tag}"
    if tag == "float":
        return _decode_float(value, where)
    if tag == "array":
        return _decode_array(data, place)
    if tag == "dict":
        if not isinstance(value, dict):
            raise fail(where, f"got {value!r:.60}, expected a dict")
        return {k: decode(v, f"{where}.{k}") for k, v in value.items()}
    if tag in ("expr", "function"):
        if not isinstance(value, str):
            raise fail(where, f"got {value!r:.60}, expected a string")
        if tag == "expr":
            try:
                return Expression(value)
            except FileFormatError as exc:
                raise fail(where, str(exc)) from None
        try:
            return registry.registered_function(value)
        except KeyError as exc:
            raise fail(where, exc.args[0]) from None
    if tag in ("tf", "ss"):
        return _decode_system(tag, value, where)
    return build_block(value, where)


def build_block(call: Any, place: str) -> Block:
    """The block of ``{"type": ..., "args": {...}}`` (see :func:`block_call`).

    Parameters
    ----------
    call : object
        The dict read from a file.
    place : str
        Where it is in the file.

    Returns
    -------
    Block
    """
    if not isinstance(call, dict) or "type" not in call:
        raise fail(place, f"got {call!r:.60}, expected a dict with a 'type' (a registered block type name)")
    name = call["type"]
    if not isinstance(name, str):
        raise fail(f"{place}.type", f"got {name!r:.60}, expected a block type name such as 'Gain'")
    try:
        cls = registry.block_class(name)
    except KeyError as exc:
        raise fail(f"{place}.type", exc.args[0]) from None
    args = call.get("args", {})
    if not isinstance(args, dict):
        raise fail(f"{place}.args", f"got {args!r:.60}, expected a dict of the constructor's keyword arguments")
    values = {k: decode(v, f"{place}.args.{k}") for k, v in args.items()}
    try:
        inspect.signature(cls).bind(**values)
    except TypeError as exc:
        raise fail(f"{place}.args", f"{name}({', '.join(values)}): {exc}; its arguments are "
                                    f"{list(inspect.signature(cls).parameters)}") from None
    try:
        return cls(**values)
    except BlockflowError as exc:                   # the constructor's own checks
        raise fail(f"{place}.args", f"{name}: {exc}") from None
    except Exception as exc:                        # a block class's own failure, named with its type
        raise fail(f"{place}.args", f"{name}({', '.join(values)}) raised {type(exc).__name__}: {exc}") from exc
