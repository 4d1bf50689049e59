"""A diagram as a dict of plain JSON data, and back: the file format (version :data:`FORMAT`).

::

    {"format": 1,
     "blocks": {"r": {"type": "Sine", "args": {"omega": 3.0}, "params": {"amplitude": 1.0, ...}},
                "loop": {"type": "Diagram", "blocks": {...}, "wires": [...],
                         "inputs": {"r": ["regressor.u0"]}, "outputs": {"yp": "plant.y"}},
                ...},
     "wires": [["r.y", "loop.r"], ...],
     "inputs": {...}, "outputs": {...},
     "settings": {"tspan": [0, 100], "rtol": 1e-08},
     "layout": {"positions": {"r": [40, 120], "loop.plant": [420, 80]}, "collapsed": ["loop"]}}

Blocks are in insertion order (the state layout follows it) and wires in
the order they were made. A block is its registered type name and its
constructor arguments (see :mod:`blockflow.io.encoding`), then its
parameters and initial states: on load, a value there that differs from
what the constructor gives becomes the block's default, checked as an
override is. The optional ``layout`` is where an editor (``blockflow
serve``) drew the blocks: ``positions`` maps a block's hierarchical name to
its ``[x, y]`` (pixels, finite numbers), ``collapsed`` lists the subsystems
drawn as one block; nothing else reads it, and :func:`to_dict` drops the
entries of blocks that are gone. This module does not import the Diagram class (the Diagram
imports it); :func:`from_dict` is given the class to build.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import BlockflowError, FileFormatError
from ..model.block import Block
from .encoding import block_call, build_block, decode, encode, fail
from .registry import DIAGRAM_TYPE

#: The version of the file format this blockflow writes (and the newest it reads).
FORMAT = 1
#: The run settings a file may hold (``simulate``'s options of the same names).
SETTINGS = ("tspan", "method", "rtol", "atol", "t_eval", "params", "keep", "dt", "seed", "n_paths", "x0")
_TOP = ("format", "description", "blocks", "wires", "inputs", "outputs", "settings", "layout")
_LAYOUT = ("positions", "collapsed")
_SUBSYSTEM = ("type", "blocks", "wires", "inputs", "outputs")
_BLOCK = ("type", "args", "params", "states")


# -- writing ----------------------------------------------------------------------------------------
def _values(value: np.ndarray, place: str) -> Any:
    """A parameter or initial value: a number, nested lists (an empty array keeps its shape)."""
    return encode(value, place) if value.size == 0 else encode(value.tolist(), place)


def _node(node, place: str) -> dict:
    if not isinstance(node, Block):
        return {"type": DIAGRAM_TYPE, **_body(node, place)}
    data = block_call(node, place)
    params = {name: _values(p.default, f"{place}.params.{name}") for name, p in node.params.items()}
    states = {name: _values(s.initial, f"{place}.states.{name}") for name, s in node.states.items()}
    if params:
        data["params"] = params
    if states:
        data["states"] = states
    return data


def _body(diagram, place: str) -> dict:
    prefix = f"{place}." if place else ""
    data: dict[str, Any] = {"blocks": {name: _node(node, f"{prefix}blocks.{name}")
                                       for name, node in diagram.blocks.items()},
                            "wires": [list(wire) for wire in diagram.wires]}
    if diagram.exposed_inputs:
        data["inputs"] = {name: targets for name, targets in diagram.exposed_inputs.items()}
    if diagram.exposed_outputs:
        data["outputs"] = dict(diagram.exposed_outputs)
    return data


def encode_settings(settings: Mapping[str, Any], place: str = "settings") -> dict:
    """Run settings as JSON data: each key one of :data:`SETTINGS`.

    Parameters
    ----------
    settings : mapping
    place : str

    Returns
    -------
    dict
    """
    if not isinstance(settings, Mapping):
        raise fail(place, f"got {settings!r:.60}, expected a dict of run settings ({', '.join(SETTINGS)})")
    found = {}
    for key, value in settings.items():
        if key not in SETTINGS:
            raise fail(f"{place}.{key}", f"unknown run setting {key!r}; settings are {', '.join(SETTINGS)}")
        if key in ("params", "x0") and isinstance(value, Mapping):
            found[key] = {str(k): encode(v, f"{place}.{key}.{k}") for k, v in value.items()}
        else:
            found[key] = encode(value, f"{place}.{key}")
    return found


def to_dict(diagram, settings: Mapping[str, Any] | None = None) -> dict:
    """The diagram as a dict of plain JSON data (see the module docstring).

    Parameters
    ----------
    diagram : Diagram
    settings : mapping, optional
        Run settings to store; default: ``diagram.settings``.

    Returns
    -------
    dict

    Raises
    ------
    FileFormatError
        If a block cannot be written (an unregistered class, a lambda).
    """
    settings = getattr(diagram, "settings", {}) if settings is None else settings
    data: dict[str, Any] = {"format": FORMAT, **_body(diagram, "")}
    if settings:
        data["settings"] = encode_settings(settings)
    layout = encode_layout(getattr(diagram, "layout", None) or {}, diagram)
    if layout:
        data["layout"] = layout
    return data


# -- the layout section ---------------------------------------------------------------------------------
def block_paths(diagram, prefix: str = "") -> dict[str, bool]:
    """Every block's hierarchical name (depth first, insertion order) -> whether it is a subsystem.

    Parameters
    ----------
    diagram : Diagram
    prefix : str
        Prepended to the names.

    Returns
    -------
    dict of str to bool
    """
    out: dict[str, bool] = {}
    for name, node in diagram.blocks.items():
        inner = not isinstance(node, Block)
        out[f"{prefix}{name}"] = inner
        if inner:
            out.update(block_paths(node, f"{prefix}{name}."))
    return out


def _position(value: Any, place: str) -> list[float]:
    ok = (isinstance(value, list | tuple) and len(value) == 2
          and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value))
    if not ok:
        raise fail(place, f"got {value!r:.60}, expected a position [x, y] of two finite numbers")
    return [float(value[0]), float(value[1])]


def _check_layout(layout: Any, paths: dict[str, bool], place: str, *, drop_unknown: bool) -> dict:
    layout = _mapping(layout, place, "a dict with 'positions' and/or 'collapsed'")
    _keys(layout, _LAYOUT, place)
    out: dict[str, Any] = {}
    positions = _mapping(layout.get("positions", {}), f"{place}.positions", "a dict of block name -> [x, y]")
    kept = {}
    for name, value in positions.items():
        if name not in paths:
            if drop_unknown:
                continue
            raise fail(f"{place}.positions.{name}", f"no block {name!r} in the diagram; blocks are "
                                                   f"{list(paths)[:12]}")
        kept[name] = _position(value, f"{place}.positions.{name}")
    collapsed = layout.get("collapsed", [])
    if not isinstance(collapsed, list) or not all(isinstance(c, str) for c in collapsed):
        raise fail(f"{place}.collapsed", f"got {collapsed!r:.60}, expected a list of subsystem names")
    folded = []
    for name in collapsed:
        if not paths.get(name, False):
            if drop_unknown and name not in paths:
                continue
            raise fail(f"{place}.collapsed", f"{name!r} is not a subsystem of the diagram; subsystems are "
                                             f"{[p for p, inner in paths.items() if inner]}")
        folded.append(name)
    if kept:
        out["positions"] = kept
    if folded:
        out["collapsed"] = folded
    return out


def encode_layout(layout: Mapping[str, Any], diagram) -> dict:
    """A diagram's ``layout`` as file data, without the entries of blocks it no longer has.

    Parameters
    ----------
    layout : mapping
        ``{"positions": {name: [x, y]}, "collapsed": [name, ...]}``.
    diagram : Diagram

    Returns
    -------
    dict
        Empty when there is nothing to store.

    Raises
    ------
    FileFormatError
        A position that is not two finite numbers, a collapsed name that is a
        leaf block.
    """
    return _check_layout(dict(layout), block_paths(diagram), "layout", drop_unknown=True)


def decode_layout(data: Any, diagram, place: str = "layout") -> dict:
    """The ``layout`` section of a file, checked against the diagram it belongs to.

    Parameters
    ----------
    data : object
    diagram : Diagram
    place : str

    Returns
    -------
    dict

    Raises
    ------
    FileFormatError
        An unknown key or block name, a position that is not ``[x, y]``.
    """
    return _check_layout(data, block_paths(diagram), place, drop_unknown=False)


# -- reading ------------------------------------------------------------------------------------------
def _mapping(data: Any, place: str, what: str) -> dict:
    if not isinstance(data, dict):
        raise fail(place, f"got {data!r:.60}, expected {what}")
    return data


def _keys(data: dict, allowed: tuple[str, ...], place: str) -> None:
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise fail(f"{place}.{unknown[0]}" if place else str(unknown[0]),
                   f"unknown key {unknown[0]!r}; expected {', '.join(allowed)}")


def with_defaults(block: Block, *, params: Mapping[str, Any] | None = None,
                  states: Mapping[str, Any] | None = None) -> Block:
    """``block`` with new default parameter values and initial states (a file's edited values).

    Each parameter value is checked as an override is (the block's
    ``check_param_value`` and ``check_params``; parameters that follow from
    it, such as a transfer function's realisation, are updated); each
    initial value must have the state's size. Use it on a block just made,
    before it is added to a diagram (the scripts of
    :func:`blockflow.io.convert.to_python` do).

    Parameters
    ----------
    block : Block
    params : mapping of str to array_like, optional
        Parameter name -> its new default.
    states : mapping of str to array_like, optional
        State name -> its new initial value.

    Returns
    -------
    Block
        ``block`` itself.

    Raises
    ------
    BlockflowError
        If a name is unknown or a value breaks the block's rules.
    """
    block._replace_defaults(dict(params or {}), dict(states or {}))
    return block


def edits(block: Block, data: Mapping[str, Any], place: str) -> dict[str, dict]:
    """The parameters and initial states in a file's block ``data`` that differ from ``block``'s.

    Parameters
    ----------
    block : Block
        The block as its constructor made it.
    data : mapping
        Its dict in the file (``"params"``, ``"states"``).
    place : str

    Returns
    -------
    dict
        ``{"params": {name: value}, "states": {name: value}}``.
    """
    edits = {}
    for section, declared, current in (("params", block.params, lambda d: d.default),
                                       ("states", block.states, lambda d: d.initial)):
        given = _mapping(data.get(section, {}), f"{place}.{section}", "a dict of name -> value")
        changed = {}
        for name, value in given.items():
            where = f"{place}.{section}.{name}"
            if name not in declared:
                raise fail(where, f"{type(block).__name__} has no {section[:-1]} {name!r}; it has {list(declared)}")
            value = decode(value, where)
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise fail(where, f"got {value!r:.60}, expected a number or an array of numbers") from None
            old = current(declared[name])
            if arr.shape != old.shape or not np.array_equal(arr, old):
                changed[name] = value
        edits[section] = changed
    return edits


def _edited(block: Block, data: dict, place: str) -> None:
    """Make the file's parameters and initial states that differ from the constructor's the defaults."""
    changed = edits(block, data, place)
    try:
        with_defaults(block, params=changed["params"], states=changed["states"])
    except BlockflowError as exc:
        raise fail(place, f"{type(block).__name__}: {exc}") from None


def _build_node(data: Any, place: str, factory: Callable):
    data = _mapping(data, place, "a block: a dict with a 'type'")
    if data.get("type") == DIAGRAM_TYPE:
        _keys(data, _SUBSYSTEM, place)
        return _build_body(data, place, factory)
    _keys(data, _BLOCK, place)
    block = build_block(data, place)
    _edited(block, data, place)
    return block


def _strings(value: Any, place: str, what: str) -> None:
    if not isinstance(value, str):
        raise fail(place, f"got {value!r:.60}, expected {what}")


def _build_body(data: dict, place: str, factory: Callable):
    prefix = f"{place}." if place else ""
    diagram = factory()
    if "blocks" not in data:
        raise fail(f"{prefix}blocks", "missing: a diagram needs 'blocks' (a dict of name -> block)")
    blocks = _mapping(data["blocks"], f"{prefix}blocks", "a dict of name -> block")
    for name, node in blocks.items():
        where = f"{prefix}blocks.{name}"
        built = _build_node(node, where, factory)
        _wiring(where, diagram.add, name, built)
    wires = data.get("wires", [])
    if not isinstance(wires, list):
        raise fail(f"{prefix}wires", f"got {wires!r:.60}, expected a list of [source, destination] pairs")
    for i, wire in enumerate(wires):
        where = f"{prefix}wires[{i}]"
        if not (isinstance(wire, list) and len(wire) == 2 and all(isinstance(w, str) for w in wire)):
            raise fail(where, f"got {wire!r:.60}, expected a pair [\"block.port\", \"block.port\"]")
        _wiring(where, diagram.connect, *wire)
    for name, targets in _mapping(data.get("inputs", {}), f"{prefix}inputs", "a dict of name -> targets").items():
        where = f"{prefix}inputs.{name}"
        if not (isinstance(targets, str) or (isinstance(targets, list) and all(isinstance(t, str) for t in targets))):
            raise fail(where, f"got {targets!r:.60}, expected 'block.port' or a list of them")
        _wiring(where, diagram.expose_input, name, targets)
    for name, source in _mapping(data.get("outputs", {}), f"{prefix}outputs", "a dict of name -> source").items():
        where = f"{prefix}outputs.{name}"
        _strings(source, where, "'block.port'")
        _wiring(where, diagram.expose_output, name, source)
    return diagram


def _wiring(place: str, change: Callable, *args: Any) -> None:
    """Make one change of the diagram; its own error (an unknown port, a width) named at ``place``."""
    try:
        change(*args)
    except BlockflowError as exc:
        raise fail(place, str(exc)) from None


def decode_settings(data: Any, place: str = "settings") -> dict:
    """The run settings of a file (see :func:`encode_settings`), checked key by key.

    Parameters
    ----------
    data : object
    place : str

    Returns
    -------
    dict
    """
    data = _mapping(data, place, f"a dict of run settings ({', '.join(SETTINGS)})")
    found = {}
    for key, value in data.items():
        where = f"{place}.{key}"
        if key not in SETTINGS:
            raise fail(where, f"unknown run setting {key!r}; settings are {', '.join(SETTINGS)}")
        if key in ("params", "x0") and isinstance(value, dict) and not _tagged(value):
            found[key] = {k: decode(v, f"{where}.{k}") for k, v in value.items()}
        else:
            found[key] = decode(value, where)
        _check_setting(key, found[key], where)
    return found


def _tagged(value: dict) -> bool:
    return len(value) >= 1 and next(iter(value)) in ("array", "dict", "float")


def _check_setting(key: str, value: Any, place: str) -> None:
    def number(v):
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    ok = {
        "tspan": isinstance(value, list) and len(value) == 2 and all(number(v) for v in value),
        "method": isinstance(value, str),
        "rtol": number(value) or isinstance(value, list | np.ndarray),
        "atol": number(value) or isinstance(value, list | np.ndarray),
        "t_eval": isinstance(value, list | np.ndarray),
        "params": isinstance(value, dict),
        "keep": value is None or isinstance(value, str) or (isinstance(value, list) and all(
            isinstance(v, str) for v in value)),
        "dt": value is None or number(value),
        "seed": value is None or type(value) is int,
        "n_paths": value is None or type(value) is int,
        "x0": isinstance(value, dict | list | np.ndarray) or number(value),
    }[key]
    if not ok:
        expected = {"tspan": "[t0, t1]", "method": "a method name such as 'RK45'", "rtol": "a number",
                    "atol": "a number", "t_eval": "a list of times", "params": "a dict 'block.param' -> value",
                    "keep": "a list of names", "dt": "a step size", "seed": "an integer", "n_paths": "an integer",
                    "x0": "a list of initial values or a dict"}[key]
        raise fail(place, f"got {value!r:.60}, expected {expected}")


def from_dict(data: Any, factory: Callable):
    """The diagram of a dict written by :func:`to_dict` (or read from a file).

    Parameters
    ----------
    data : dict
    factory : callable
        Makes an empty diagram (the Diagram class).

    Returns
    -------
    Diagram
        With ``settings`` set from the file (``{}`` when it has none).

    Raises
    ------
    FileFormatError
        For anything that is not a diagram of this format, naming the place.
    """
    data = _mapping(data, "file", f"a dict with 'format': {FORMAT} and 'blocks'")
    if "format" not in data:
        raise fail("format", f"missing: a blockflow diagram file starts with 'format': {FORMAT}")
    version = data["format"]
    if type(version) is not int or version < 1:
        raise fail("format", f"got {version!r:.60}, expected the integer {FORMAT}")
    if version > FORMAT:
        raise fail("format", f"the file is of format {version}, newer than the {FORMAT} this blockflow reads; "
                             "upgrade blockflow to load it")
    _keys(data, _TOP, "")
    diagram = _build_body(data, "", factory)
    diagram.settings = decode_settings(data["settings"]) if "settings" in data else {}
    diagram.layout = decode_layout(data["layout"], diagram) if "layout" in data else {}
    return diagram


__all__ = ["FORMAT", "SETTINGS", "FileFormatError", "block_paths", "decode_layout", "decode_settings", "edits",
           "encode_layout", "encode_settings", "from_dict", "to_dict", "with_defaults"]
