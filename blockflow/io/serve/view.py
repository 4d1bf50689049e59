"""What the page draws of a diagram: the visible blocks with their ports, the wires between them.

A subsystem is either *expanded* (its blocks are drawn, inside a box with its
name) or *collapsed* (drawn as one block whose ports are its exposed ports),
as the file's ``layout.collapsed`` says. A wire into an expanded subsystem's
exposed input is drawn to each block inside that the input drives, and a
wire from its exposed output from the block inside that drives it: the
wires run between the ports that are really joined (the MRAC file,
expanded, has 15 of them between 11 blocks). Such a wire *passes a
boundary*; it is stored as two or more wires of the file, so the page edits
it only with the subsystem collapsed.
"""

from __future__ import annotations

from typing import Any

from ...model.block import Block
from ...model.diagram import Diagram
from ..encoding import encode
from ..format import to_dict
from ..registry import type_name
from .layout import auto_layout


def _ports(ports, widths=None) -> list[dict]:
    if widths is not None:
        return [{"name": name, "width": int(width)} for name, width in widths.items()]
    return [{"name": name, "width": int(port.width)} for name, port in ports.items()]


def _values(declared, attribute: str, place: str) -> dict[str, Any]:
    return {name: encode(getattr(item, attribute).tolist(), f"{place}.{name}") for name, item in declared.items()}


def _leaf(path: str, name: str, parent: str, block: Block, node: dict) -> dict:
    return {"path": path, "name": name, "parent": parent, "kind": "block", "type": type_name(block),
            "inputs": _ports(block.inputs), "outputs": _ports(block.outputs),
            "params": _values(block.params, "default", f"{path}.params"),
            "states": _values(block.states, "initial", f"{path}.states"),
            "args": node.get("args", {})}


def _folded(path: str, name: str, parent: str, inner: Diagram) -> dict:
    return {"path": path, "name": name, "parent": parent, "kind": "subsystem", "type": "Diagram",
            "inputs": _ports(None, inner.input_widths()), "outputs": _ports(None, inner.output_widths()),
            "params": {}, "states": {}, "args": {}}


class _Walk:
    """One pass over the diagram: visible blocks, subsystem boxes and wires."""

    def __init__(self, diagram: Diagram, data: dict, collapsed: set[str]) -> None:
        self.collapsed = collapsed
        self.blocks: list[dict] = []
        self.subsystems: list[dict] = []
        self.wires: list[dict] = []
        self.visible: set[str] = set()
        self.level(diagram, data, "")

    def level(self, diagram: Diagram, data: dict, prefix: str) -> None:
        parent = prefix[:-1]
        for name, node in diagram.blocks.items():
            path = prefix + name
            if isinstance(node, Block):
                self.blocks.append(_leaf(path, name, parent, node, data["blocks"][name]))
                self.visible.add(path)
            elif path in self.collapsed:
                self.blocks.append(_folded(path, name, parent, node))
                self.visible.add(path)
                self.subsystems.append({"path": path, "name": name, "parent": parent, "collapsed": True})
            else:
                self.subsystems.append({"path": path, "name": name, "parent": parent, "collapsed": False})
                self.level(node, data["blocks"][name], path + ".")
        for src, dst in diagram.wires:
            sources, through_src = self.sources(diagram, prefix, src)
            targets, through_dst = self.targets(diagram, prefix, dst)
            for s in sources:
                for t in targets:
                    self.wires.append({"src": s, "dst": t, "level": parent, "stored": [src, dst],
                                       "through": through_src or through_dst})

    def sources(self, diagram: Diagram, prefix: str, ref: str) -> tuple[list[str], bool]:
        """The visible output that drives ``ref`` (an output at this level), and whether it is inside."""
        block, port = ref.split(".", 1)
        node = diagram.blocks[block]
        if isinstance(node, Block) or prefix + block in self.collapsed:
            return [prefix + ref], False
        inner = node.exposed_outputs[port]
        found, _ = self.sources(node, f"{prefix}{block}.", inner)
        return found, True

    def targets(self, diagram: Diagram, prefix: str, ref: str) -> tuple[list[str], bool]:
        """The visible inputs ``ref`` (an input at this level) reaches, and whether they are inside."""
        block, port = ref.split(".", 1)
        node = diagram.blocks[block]
        if isinstance(node, Block) or prefix + block in self.collapsed:
            return [prefix + ref], False
        found: list[str] = []
        for inner in node.exposed_inputs[port]:
            found += self.targets(node, f"{prefix}{block}.", inner)[0]
        return found, True


def plot_names(diagram: Diagram, prefix: str = "") -> list[str]:
    """What a run can plot: every output port (``"block.port"``) and every state (``"block.state"``).

    Parameters
    ----------
    diagram : Diagram
    prefix : str

    Returns
    -------
    list of str
    """
    names: list[str] = []
    for name, node in diagram.blocks.items():
        path = prefix + name
        if isinstance(node, Block):
            names += [f"{path}.{port}" for port in node.outputs]
            names += [f"{path}.{state}" for state in node.states if f"{path}.{state}" not in names]
        else:
            names += plot_names(node, path + ".")
    return names


def graph_view(data: dict, diagram: Diagram | None = None) -> dict:
    """The page's picture of a diagram file's data: blocks (with positions), subsystems, wires.

    Positions come from the data's ``layout.positions``; blocks without one
    are placed by :func:`blockflow.io.serve.layout.auto_layout`.

    Parameters
    ----------
    data : dict
        The diagram as file data (:func:`blockflow.io.format.to_dict`).
    diagram : Diagram, optional
        ``Diagram.from_dict(data)`` when the caller has it already.

    Returns
    -------
    dict
        ``blocks`` (path, name, parent, kind, type, inputs, outputs,
        params, states, args, x, y), ``subsystems`` (path, name, parent,
        collapsed), ``wires`` (src, dst, level, stored, through),
        ``signals`` (what a run can plot), ``settings`` and ``layout``.
    """
    diagram = Diagram.from_dict(data) if diagram is None else diagram
    layout = data.get("layout", {})
    walk = _Walk(diagram, data, set(layout.get("collapsed", [])))
    stored = layout.get("positions", {})
    placed = auto_layout([b["path"] for b in walk.blocks], [(w["src"], w["dst"]) for w in walk.wires],
                         {b["path"]: max(len(b["inputs"]), len(b["outputs"]), 1) for b in walk.blocks},
                         {b["path"]: b["parent"] for b in walk.blocks})
    for block in walk.blocks:
        block["x"], block["y"] = stored.get(block["path"], placed[block["path"]])
    return {"blocks": walk.blocks, "subsystems": walk.subsystems, "wires": walk.wires,
            "signals": plot_names(diagram), "settings": to_dict(diagram).get("settings", {}),
            "layout": layout, "description": data.get("description", "")}
