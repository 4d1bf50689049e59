"""The page's edits of a diagram, as pure functions: file data in, file data out.

Each edit loads the data as a file is loaded (:meth:`Diagram.from_dict`, so
every rule of the file format applies), makes its change with the
Diagram's own methods (``add``, ``connect``, ``disconnect``, ``remove``,
``replace``: the width checks are those of Python code) or the block's own
parameter rules (:func:`~blockflow.io.format.with_defaults`), and writes the
data back (:meth:`Diagram.to_dict`). A refused edit raises the error the
same change raises in Python (``ParameterError``, ``WiringError``,
``FileFormatError``) and leaves the data as it was.
"""

from __future__ import annotations

import copy
import keyword
from collections.abc import Mapping
from typing import Any

from ...errors import BlockflowError, ParameterError, WiringError
from ...model.block import Block
from ...model.diagram import Diagram
from ..encoding import build_block, decode
from ..format import edits, encode_layout, with_defaults


def _request(value: Any, kind: type | tuple, what: str, where: str) -> Any:
    if not isinstance(value, kind) or isinstance(value, bool):
        raise BlockflowError(f"{where}: got {value!r:.60}, expected {what}")
    return value


def _level(diagram: Diagram, parent: str, where: str) -> Diagram:
    """The (sub)diagram whose blocks are named ``parent.<name>`` (``""``: the diagram itself)."""
    level = diagram
    for part in parent.split(".") if parent else []:
        node = level.blocks.get(part)
        if not isinstance(node, Diagram):
            raise BlockflowError(f"{where}: {parent!r} is not a subsystem of the diagram")
        level = node
    return level


def _split_path(path: str) -> tuple[str, str]:
    parent, _, name = path.rpartition(".")
    return parent, name


def _node_data(data: dict, path: str, where: str) -> dict:
    node: Any = data
    for part in path.split("."):
        blocks = node.get("blocks", {}) if isinstance(node, dict) else {}
        if part not in blocks:
            raise BlockflowError(f"{where}: no block {path!r} in the diagram")
        node = blocks[part]
    return node


def _result(diagram: Diagram, data: dict) -> dict:
    diagram.layout = copy.deepcopy(data.get("layout", {}))
    return diagram.to_dict()


def set_value(data: dict, path: str, section: str, name: str, value: Any) -> dict:
    """Give block ``path`` a new default parameter value (``section="params"``) or initial state (``"states"``).

    The value is checked by the block's own rules, as ``with_defaults`` and
    ``simulate(params=...)`` check it.

    Parameters
    ----------
    data : dict
        The diagram as file data.
    path : str
        The block's hierarchical name, ``"feedback_loop.parameter_estimates"``.
    section : {"params", "states"}
    name : str
        The parameter or state.
    value : number or nested lists of numbers

    Returns
    -------
    dict
        The new file data.

    Raises
    ------
    ParameterError
        A value the block refuses (the block's own message).
    BlockflowError
        An unknown block, section or name.
    """
    where = f"set {path}.{name}"
    _request(path, str, "a block name", where)
    if section not in ("params", "states"):
        raise BlockflowError(f"{where}: section {section!r}, expected 'params' or 'states'")
    diagram = Diagram.from_dict(data)
    node = _node_data(data, path, where)
    if node.get("type") == "Diagram":
        raise BlockflowError(f"{where}: {path!r} is a subsystem; it has no parameters of its own")
    block = build_block(node, path)
    declared = block.params if section == "params" else block.states
    if name not in declared:
        raise ParameterError(f"{where}: {node['type']} {path!r} has no {section[:-1]} {name!r}; it has "
                             f"{list(declared)}", name=name, value=value)
    changed = edits(block, node, path)
    with_defaults(block, params=changed["params"], states=changed["states"])
    value = decode(value, f"{where} (value)")
    if section == "params":
        with_defaults(block, params={name: value})
    else:
        with_defaults(block, states={name: value})
    diagram.replace(path, block)
    return _result(diagram, data)


def set_args(data: dict, path: str, args: Mapping[str, Any]) -> dict:
    """Build block ``path`` again from new constructor arguments (its parameters become the constructor's).

    Parameters
    ----------
    data : dict
    path : str
    args : mapping
        The constructor's keyword arguments as file data (``{"k": 2.0}``).

    Returns
    -------
    dict

    Raises
    ------
    FileFormatError
        Arguments the constructor refuses, or a block whose ports no longer
        fit its wires (the message names the place).
    """
    where = f"arguments of {path}"
    _request(args, dict, "a dict of the constructor's arguments", where)
    node = _node_data(data, path, where)
    if node.get("type") == "Diagram":
        raise BlockflowError(f"{where}: {path!r} is a subsystem; it has no constructor arguments")
    block = build_block({"type": node["type"], "args": args}, path)
    diagram = Diagram.from_dict(data)
    diagram.replace(path, block)
    return _result(diagram, data)


def add_block(data: dict, parent: str, name: str, type_name: str, args: Mapping[str, Any] | None = None) -> dict:
    """Add a registered block type, built from ``args``, as ``name`` in subsystem ``parent`` (``""``: top).

    Parameters
    ----------
    data : dict
    parent : str
    name : str
        A Python identifier not used at that level.
    type_name : str
        A registered block type (``"Gain"``).
    args : mapping, optional
        Its constructor's arguments as file data.

    Returns
    -------
    dict
    """
    where = f"add {name!r}"
    _request(name, str, "a block name", where)
    _request(type_name, str, "a block type name such as 'Gain'", where)
    if not name.isidentifier() or keyword.iskeyword(name):
        raise BlockflowError(f"{where}: a block name must be a Python identifier (letters, digits, _), "
                             "e.g. 'gain' or 'plant2'")
    block = build_block({"type": type_name, "args": dict(args or {})}, f"{parent + '.' if parent else ''}{name}")
    diagram = Diagram.from_dict(data)
    _level(diagram, parent, where).add(name, block)
    return _result(diagram, data)


def remove_block(data: dict, path: str) -> dict:
    """Remove block (or subsystem) ``path`` with its wires and its stored position.

    Parameters
    ----------
    data : dict
    path : str

    Returns
    -------
    dict

    Raises
    ------
    WiringError
        A block that carries an exposed port of its subsystem.
    """
    diagram = Diagram.from_dict(data)
    diagram.remove(_request(path, str, "a block name", "remove"))
    return _result(diagram, data)


def _same_level(src: str, dst: str, where: str, hint: str) -> tuple[str, str, str]:
    """The subsystem both ends live in and their names there; refuse a wire across a boundary."""
    for ref in (src, dst):
        _request(ref, str, "'block.port'", where)
        if "." not in ref:
            raise WiringError(f"{where}: {ref!r} is not a port; expected 'block.port'")
    (sb, sp), (db, dp) = src.rsplit(".", 1), dst.rsplit(".", 1)
    (s_parent, s_name), (d_parent, d_name) = _split_path(sb), _split_path(db)
    if s_parent != d_parent:
        raise WiringError(f"{where}: '{src}' and '{dst}' are in different subsystems ({s_parent or 'top'!r} and "
                          f"{d_parent or 'top'!r}); {hint}")
    return s_parent, f"{s_name}.{sp}", f"{d_name}.{dp}"


def connect(data: dict, src: str, dst: str) -> dict:
    """Wire output ``src`` to input ``dst`` (hierarchical ``"block.port"`` names of one subsystem).

    Parameters
    ----------
    data : dict
    src, dst : str

    Returns
    -------
    dict

    Raises
    ------
    WiringError
        Unknown ports, a width mismatch, an input already wired: the
        message of :meth:`Diagram.connect`.
    """
    parent, s, d = _same_level(src, dst, "connect", "a wire joins blocks of one diagram: expose the port of the "
                               "subsystem (in Python: expose_input / expose_output) and wire that")
    diagram = Diagram.from_dict(data)
    _level(diagram, parent, "connect").connect(s, d)
    return _result(diagram, data)


def disconnect(data: dict, src: str, dst: str) -> dict:
    """Remove the wire ``src -> dst`` (both in one subsystem, as the page draws it).

    Parameters
    ----------
    data : dict
    src, dst : str

    Returns
    -------
    dict

    Raises
    ------
    WiringError
        No such wire, or one that passes a subsystem's boundary (collapse
        the subsystem to remove its outer part).
    """
    parent, s, d = _same_level(src, dst, "disconnect", "the wire passes a subsystem's boundary and is stored as "
                               "the wire to its exposed port: collapse the subsystem and remove that one")
    diagram = Diagram.from_dict(data)
    level = _level(diagram, parent, "disconnect")
    if level.source_of(d) != s:
        raise WiringError(f"disconnect: there is no wire '{src}' -> '{dst}' stored in the diagram; a wire drawn "
                          "into or out of an expanded subsystem is stored as the wire to its exposed port: "
                          "collapse the subsystem and remove that one")
    level.disconnect(d)
    return _result(diagram, data)


def set_layout(data: dict, positions: Mapping[str, Any] | None = None, collapsed: Any = None) -> dict:
    """Store block positions (merged with those stored) and, if given, the collapsed subsystems.

    Parameters
    ----------
    data : dict
    positions : mapping of str to [x, y], optional
    collapsed : list of str, optional

    Returns
    -------
    dict

    Raises
    ------
    FileFormatError
        A position that is not two finite numbers, an unknown block, a
        collapsed name that is not a subsystem.
    """
    diagram = Diagram.from_dict(data)
    layout = copy.deepcopy(data.get("layout", {}))
    if positions is not None:
        _request(positions, dict, "a dict of block name -> [x, y]", "layout.positions")
        layout["positions"] = {**layout.get("positions", {}), **positions}
    if collapsed is not None:
        layout["collapsed"] = collapsed
    checked = {"format": data["format"], "blocks": data["blocks"], "layout": layout}
    Diagram.from_dict({**data, **checked})        # unknown names are refused, as in a file
    diagram.layout = encode_layout(layout, diagram)
    return diagram.to_dict()


def clear_positions(data: dict) -> dict:
    """Forget the stored positions (the page lays the diagram out again); keep the collapsed subsystems.

    Parameters
    ----------
    data : dict

    Returns
    -------
    dict
    """
    diagram = Diagram.from_dict(data)
    diagram.layout = {k: v for k, v in data.get("layout", {}).items() if k != "positions"}
    return diagram.to_dict()


def leaf(diagram: Diagram, path: str) -> Block:
    """The leaf block ``path`` of ``diagram``.

    Parameters
    ----------
    diagram : Diagram
    path : str

    Returns
    -------
    Block
    """
    parent, name = _split_path(path)
    node = _level(diagram, parent, path).blocks.get(name)
    if not isinstance(node, Block):
        raise BlockflowError(f"{path!r} is not a block of the diagram")
    return node
