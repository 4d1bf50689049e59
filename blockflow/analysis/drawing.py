"""Pictures of a diagram: Graphviz DOT text and a matplotlib figure.

:func:`to_dot` writes DOT text (no Graphviz needed to produce it; render it
with ``dot -Tsvg``): one record node per block with its input ports on the
left and its outputs on the right, one edge per wire, labelled with the
signal it carries, and one cluster per subsystem with its exposed ports as
small nodes. :func:`draw` draws the same diagram with matplotlib: blocks are
laid out in columns by topological generation of the wiring (feedback wires
set aside), subsystems are framed, and wires are labelled.

Both work on diagrams that do not compile yet (unwired inputs, loops).

This module reads a diagram only through its public attributes and does not
import :mod:`blockflow.model.diagram`, which imports this module for
``Diagram.draw`` and ``Diagram.to_dot``: a node of a diagram is a
:class:`Block` or a subsystem, so a subsystem is any node that is not a Block.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any, Protocol

import networkx as nx

from ..errors import BlockflowError, ParameterError
from ..model.block import Block, input_widths, output_widths

if TYPE_CHECKING:   # pragma: no cover
    import matplotlib.figure


class _DiagramLike(Protocol):
    """What the pictures read of a diagram (:class:`blockflow.Diagram` has it all)."""

    @property
    def blocks(self) -> dict[str, Any]: ...

    @property
    def wires(self) -> list[tuple[str, str]]: ...

    @property
    def exposed_inputs(self) -> dict[str, list[str]]: ...

    @property
    def exposed_outputs(self) -> dict[str, str]: ...

    def input_widths(self) -> dict[str, int]: ...

    def output_widths(self) -> dict[str, int]: ...


_DIAGRAM_MEMBERS = tuple(name for name in vars(_DiagramLike) if not name.startswith("_"))


def _check_diagram(where: str, diagram: object) -> None:
    """Refuse what is not a diagram (a Block, or anything without a diagram's members). The members
    are looked up on the class, so that checking evaluates nothing of the object."""
    if isinstance(diagram, Block) or not all(hasattr(type(diagram), m) for m in _DIAGRAM_MEMBERS):
        raise BlockflowError(f"{where}: expected a Diagram, got {type(diagram).__name__}")


def _is_subsystem(node: Block | _DiagramLike) -> bool:
    return not isinstance(node, Block)


# -- DOT ------------------------------------------------------------------------------
def _esc(text: str) -> str:
    """Escape text for a record label."""
    for ch in "\\{}|<>":
        text = text.replace(ch, "\\" + ch)
    return text


def _q(text: str) -> str:
    return '"' + text.replace('"', '\\"') + '"'


def _short(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _port_text(name: str, width: int) -> str:
    return name if width == 1 else f"{name} [{width}]"


def _record(path: str, block: Block) -> str:
    ins = "|".join(f"<{p}> {_esc(_port_text(p, w))}" for p, w in input_widths(block).items())
    outs = "|".join(f"<{p}> {_esc(_port_text(p, w))}" for p, w in output_widths(block).items())
    body = [path.rsplit(".", 1)[-1], type(block).__name__]
    if block.describe():
        body.append(_short(block.describe()))
    if block.n_states:
        body.append(f"{block.n_states} state{'s' if block.n_states > 1 else ''}")
    fields = ([f"{{{ins}}}"] if ins else []) + ["\\n".join(_esc(b) for b in body)] + ([f"{{{outs}}}"] if outs else [])
    return "{" + "|".join(fields) + "}"


def to_dot(diagram: _DiagramLike, *, title: str | None = None, rankdir: str = "LR") -> str:
    """Graphviz DOT text of ``diagram``.

    Parameters
    ----------
    diagram : Diagram
    title : str, optional
        Graph label (default: none).
    rankdir : str
        Graphviz ``rankdir``: "LR" (signals flow left to right, default) or "TB".

    Returns
    -------
    str
        Nodes are named by the blocks' hierarchical paths (``"loop.plant"``),
        a subsystem's exposed ports ``"loop@r"`` (``"@r"`` for the diagram's
        own), and every wire is an edge ``"src":port -> "dst":port`` labelled
        with the signal (``"plant.y"``) and its width when above 1.
    """
    _check_diagram("to_dot", diagram)
    if rankdir not in ("LR", "TB", "RL", "BT"):
        raise ParameterError(f"to_dot: rankdir got {rankdir!r}, expected 'LR', 'TB', 'RL' or 'BT'")
    lines = ["digraph blockflow {",
             f"  graph [rankdir={rankdir}, fontname=Helvetica, fontsize=11"
             + (f", label={_q(title)}, labelloc=t" if title else "") + "];",
             "  node [shape=record, fontname=Helvetica, fontsize=10];",
             "  edge [fontname=Helvetica, fontsize=9];"]
    _dot_level(diagram, "", lines, "  ")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _end(d: _DiagramLike, prefix: str, ref: str, kind: str) -> str:
    """The DOT endpoint of ``block.port`` at this level: a record port, or a subsystem's port node."""
    block, port = ref.split(".")
    if _is_subsystem(d.blocks[block]):
        return _q(f"{prefix}{block}@{port}")
    return f"{_q(prefix + block)}:{_q(port)}:{'e' if kind == 'output' else 'w'}"


def _dot_level(d: _DiagramLike, prefix: str, lines: list[str], ind: str) -> None:
    """Append the DOT lines of one level of ``d`` (``prefix`` is its path, ``"loop."``): its blocks,
    subsystems as clusters (recursively), the top level's own ports, then the wires."""
    for name, node in d.blocks.items():
        path = prefix + name
        if _is_subsystem(node):
            lines.append(f"{ind}subgraph {_q('cluster_' + path)} {{")
            lines.append(f"{ind}  label={_q(path + ' (subsystem)')}; style=rounded; color=gray40;")
            for port, w in node.input_widths().items():
                lines.append(f"{ind}  {_q(path + '@' + port)} [shape=ellipse, label={_q(_port_text(port, w))}];")
            for port, w in node.output_widths().items():
                lines.append(f"{ind}  {_q(path + '@' + port)} [shape=ellipse, style=filled, fillcolor=gray92, "
                             f"label={_q(_port_text(port, w))}];")
            _dot_level(node, path + ".", lines, ind + "  ")
            lines.append(f"{ind}}}")
        else:
            lines.append(f"{ind}{_q(path)} [label={_q(_record(path, node))}];")
    if not prefix:
        for port, w in d.input_widths().items():
            lines.append(f"{ind}{_q('@' + port)} [shape=cds, label={_q(_port_text(port, w))}];")
        for port, w in d.output_widths().items():
            lines.append(f"{ind}{_q('@' + port)} [shape=cds, style=filled, fillcolor=gray92, "
                         f"label={_q(_port_text(port, w))}];")
    _dot_wires(d, prefix, lines, ind)


def _dot_wires(d: _DiagramLike, prefix: str, lines: list[str], ind: str) -> None:
    """The wires of one level, labelled with their signal, and dashed edges from and to its exposed ports."""
    widths = {}
    for name, node in d.blocks.items():
        widths.update({f"{name}.{p}": w for p, w in output_widths(node).items()})
    for src, dst in d.wires:
        label = src + (f" [{widths[src]}]" if widths[src] > 1 else "")
        lines.append(f"{ind}{_end(d, prefix, src, 'output')} -> {_end(d, prefix, dst, 'input')} [label={_q(label)}];")
    here = prefix[:-1]
    for name, targets in d.exposed_inputs.items():
        for tgt in targets:
            lines.append(f"{ind}{_q(here + '@' + name)} -> {_end(d, prefix, tgt, 'input')} [style=dashed];")
    for name, source in d.exposed_outputs.items():
        lines.append(f"{ind}{_end(d, prefix, source, 'output')} -> {_q(here + '@' + name)} [style=dashed];")


# -- matplotlib -------------------------------------------------------------------------
class _Flat:
    """Leaf blocks and top-level ports as drawable nodes, wires resolved to leaf ports."""

    def __init__(self, d: _DiagramLike) -> None:
        self.nodes: dict[str, dict] = {}      # id -> {"kind", "ins", "outs", "group", "block", "label"}
        self.groups: dict[str, list[str]] = {}
        self.wires: list[tuple[str, str, str, str, str]] = []   # (src node, src port, dst node, dst port, label)
        for port, w in d.input_widths().items():
            self.nodes[f"@{port}"] = {"kind": "input", "ins": {}, "outs": {"": w}, "group": (), "label": port}
        self._level(d, "", ())
        for port, w in d.output_widths().items():
            self.nodes[f"@{port}"] = {"kind": "output", "ins": {"": w}, "outs": {}, "group": (), "label": port}
        ins = {name: [self._resolve_in(d, "", t) for t in targets] for name, targets in d.exposed_inputs.items()}
        for name, ends in ins.items():
            for end in ends:
                for node, port in end:
                    self.wires.append((f"@{name}", "", node, port, name))
        for name, source in d.exposed_outputs.items():
            node, port = self._resolve_out(d, "", source)
            self.wires.append((node, port, f"@{name}", "", self._label(node, port)))

    def _level(self, d: _DiagramLike, prefix: str, group: tuple[str, ...]) -> None:
        for name, node in d.blocks.items():
            path = prefix + name
            if _is_subsystem(node):
                self.groups[path] = []
                self._level(node, path + ".", (*group, path))
            else:
                self.nodes[path] = {"kind": "block", "ins": input_widths(node), "outs": output_widths(node),
                                    "group": group, "block": node, "label": name}
                for g in group:
                    self.groups[g].append(path)
        for src, dst in d.wires:
            snode, sport = self._resolve_out(d, prefix, src)
            if snode is None:
                continue
            for dnode, dport in self._resolve_in(d, prefix, dst):
                self.wires.append((snode, sport, dnode, dport, self._label(snode, sport)))

    def _label(self, node: str, port: str) -> str:
        info = self.nodes.get(node)
        if info is None or info["kind"] != "block":
            return info["label"] if info else node
        w = info["outs"][port]
        return f"{info['label']}.{port}" + (f" [{w}]" if w > 1 else "")

    def _resolve_in(self, d: _DiagramLike, prefix: str, ref: str) -> list[tuple[str, str]]:
        block, port = ref.split(".")
        node = d.blocks[block]
        if not _is_subsystem(node):
            return [(prefix + block, port)]
        return [leaf for t in node.exposed_inputs.get(port, []) for leaf in self._resolve_in(node, f"{prefix}{block}.", t)]

    def _resolve_out(self, d: _DiagramLike, prefix: str, ref: str):
        block, port = ref.split(".")
        node = d.blocks[block]
        if not _is_subsystem(node):
            return prefix + block, port
        return self._resolve_out(node, f"{prefix}{block}.", node.exposed_outputs[port])


def _layout(flat: _Flat) -> tuple[dict[str, tuple[int, int]], set[tuple[str, str]]]:
    """Column and row of every node, and the wires drawn as feedback.

    Columns: a wire is *forward* when it goes farther from the sources (in
    breadth-first distance along the wires); a node's column is the longest
    chain of forward wires reaching it. Rows: each subsystem gets its own band
    of rows (nested ones inside their parent's), so frames never enclose
    other blocks; inside a band, a column's nodes follow their inputs' rows.
    """
    order = list(flat.nodes)
    g = nx.DiGraph()
    g.add_nodes_from(order)
    g.add_edges_from((s, d) for s, _, d, _, _ in flat.wires)
    column = _columns(flat, g, order)
    feedback = {(s, d) for s, d in g.edges if column[d] <= column[s]}
    row = _rows(flat, g, order, column)
    return {n: (column[n], row[n]) for n in order}, feedback


def _distances(g: nx.DiGraph, order: list[str]) -> dict[str, int]:
    """Breadth-first distance of every node from the sources along the wires. A loop that no
    source feeds starts, at distance 0, from its first node in ``order``."""
    dist = {n: 0 for n in order if g.in_degree(n) == 0}
    queue = deque(dist)
    while True:
        while queue:
            n = queue.popleft()
            for m in g.successors(n):
                if m not in dist:
                    dist[m] = dist[n] + 1
                    queue.append(m)
        rest = [n for n in order if n not in dist]
        if not rest:
            return dist
        dist[rest[0]] = 0
        queue.append(rest[0])


def _columns(flat: _Flat, g: nx.DiGraph, order: list[str]) -> dict[str, int]:
    """The column of every node: the longest chain of forward wires reaching it; the diagram's
    own outputs in a column of their own at the right."""
    dist = _distances(g, order)
    forward = nx.DiGraph([(s, d) for s, d in g.edges if dist[d] > dist[s]])
    forward.add_nodes_from(order)
    column = {}
    for n in nx.topological_sort(forward):
        column[n] = max((column[p] + 1 for p in forward.predecessors(n)), default=0)
    last = max(column.values(), default=0)
    for n, info in flat.nodes.items():
        if info["kind"] == "output":
            column[n] = last + 1
    return column


def _bands(flat: _Flat, order: list[str]) -> list[tuple[str, ...]]:
    """Every group of nodes (``()`` for the top level, a subsystem's path with its parents' for
    one inside), depth first: a band comes after its parent's and before its parent's next
    sibling's; siblings in the order they first appear."""
    bands: list[tuple[str, ...]] = []
    for n in order:
        group = flat.nodes[n]["group"]
        for k in range(len(group) + 1):
            if group[:k] not in bands:
                bands.append(group[:k])
    first = list(bands)
    bands.sort(key=lambda grp: [first.index(grp[:k]) for k in range(len(grp) + 1)])
    return bands


def _rows(flat: _Flat, g: nx.DiGraph, order: list[str], column: dict[str, int]) -> dict[str, int]:
    """The row of every node: bands one below the other, each as tall as its fullest column; in a
    column, nodes sorted by the mean row of their inputs (barycentre), so that wires run straight."""
    row: dict[str, int] = {}
    offset = 0
    for band in _bands(flat, order):
        members = [n for n in order if flat.nodes[n]["group"] == band]
        height = 0
        for c in sorted({column[n] for n in members}):
            def bary(n: str, base: int = offset) -> float:
                ps = [row[p] for p in g.predecessors(n) if p in row]
                return sum(ps) / len(ps) if ps else base + order.index(n) * 1e-3
            here = sorted((n for n in members if column[n] == c), key=bary)
            for i, n in enumerate(here):
                row[n] = offset + i
            height = max(height, len(here))
        offset += height
    return row


# Grid of the drawing in data units: column pitch, row pitch, and the width of a block's box.
_DX, _DY, _BLOCK_W = 3.0, 1.5, 1.9


def draw(diagram: _DiagramLike, ax=None, *, title: str | None = None, figsize: tuple[float, float] | None = None,
         show_types: bool = True) -> matplotlib.figure.Figure:
    """Draw ``diagram`` with matplotlib; return the figure.

    Blocks are boxes (name, type, what it computes) with input ports on the
    left and outputs on the right; every wire is an arrow labelled with the
    signal it carries (``"plant.y"``, ``"w.y [2]"`` for width 2). Wires into
    a subsystem go straight to the leaf ports they drive, and each subsystem
    is a dashed frame around its blocks. The diagram's own exposed ports are
    drawn as small tags on the left and right.

    Parameters
    ----------
    diagram : Diagram
    ax : matplotlib Axes, optional
        Draw into these axes (default: a new figure).
    title : str, optional
        Default: ``"Diagram: N blocks, M wires"``.
    figsize : (width, height), optional
        Default: from the size of the layout.
    show_types : bool
        Show each block's type and description under its name.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (that of ``ax`` when given).
    """
    import matplotlib.pyplot as plt  # here, not at the top: importing blockflow does not import matplotlib

    _check_diagram("draw", diagram)
    flat = _Flat(diagram)
    pos, feedback = _layout(flat)
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize or _default_size(pos, feedback), layout="constrained")
    else:
        fig = ax.figure
    boxes = {n: _box(flat.nodes[n], c, r) for n, (c, r) in pos.items()}
    for n, box in boxes.items():
        _draw_node(ax, flat.nodes[n], box, show_types)
    _draw_ports(ax, flat, boxes)
    bottom = min((y - h / 2 for _, y, _, h in boxes.values()), default=0.0) - 0.45   # top of the feedback lanes
    lanes = _draw_wires(ax, flat, boxes, feedback, bottom)
    _draw_frames(ax, flat, boxes)
    _finish(ax, flat, boxes, title, bottom - 0.28 * lanes - 0.3)
    return fig


def figure_size(diagram: _DiagramLike) -> tuple[float, float]:
    """The size in inches :func:`draw` gives a new figure of ``diagram``.

    Parameters
    ----------
    diagram : Diagram

    Returns
    -------
    (float, float)
    """
    _check_diagram("figure_size", diagram)
    return _default_size(*_layout(_Flat(diagram)))


def _default_size(pos: dict[str, tuple[int, int]], feedback: set) -> tuple[float, float]:
    """Figure size for the layout: wide enough for its columns, tall enough for its rows and feedback lanes."""
    n_cols = max((c for c, _ in pos.values()), default=0) + 1
    rows = max((r for _, r in pos.values()), default=0) + 1
    return max(6.0, 2.3 * n_cols), max(3.0, 1.1 * rows + 0.3 * len(feedback) + 1.2)


def _box(info: dict, column: int, row: int) -> tuple[float, float, float, float]:
    """Centre, width and height of a node: a block is as tall as its ports need, a port tag is small."""
    if info["kind"] != "block":
        return column * _DX, -row * _DY, 0.9, 0.4
    k = max(len(info["ins"]), len(info["outs"]), 1)
    return column * _DX, -row * _DY, _BLOCK_W, 0.45 + 0.25 * k


def _draw_node(ax, info: dict, box: tuple[float, float, float, float], show_types: bool) -> None:
    """A block's rounded box with its name (and type and description), or a port tag."""
    from matplotlib.patches import FancyBboxPatch

    x, y, w, h = box
    if info["kind"] == "block":
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                    facecolor="#eef3fb", edgecolor="#31527a", linewidth=1.2, zorder=2))
        text = info["label"]
        if show_types:
            b = info["block"]
            text += f"\n{type(b).__name__}" + (f"\n{_short(b.describe(), 24)}" if b.describe() else "")
        ax.text(x, y, text, ha="center", va="center", fontsize=7, zorder=4)
    else:
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.02,rounding_size=0.2",
                                    facecolor="#f4f4f4", edgecolor="gray", zorder=2))
        ax.text(x, y, info["label"], ha="center", va="center", fontsize=8, zorder=4)


def _anchor(flat: _Flat, boxes: dict, node: str, port: str, side: str) -> tuple[float, float]:
    """Where a wire meets ``node.port``: on the box's left edge for an input (``side="in"``), right for an
    output, with the ports spread evenly down the edge."""
    x, y, w, h = boxes[node]
    ports = list(flat.nodes[node]["ins" if side == "in" else "outs"])
    k = ports.index(port)
    py = y + h / 2 - h * (k + 1) / (len(ports) + 1)
    return (x - w / 2, py) if side == "in" else (x + w / 2, py)


def _draw_ports(ax, flat: _Flat, boxes: dict) -> None:
    """A dot and a name (with the width when above 1) at every port of every block."""
    for n, info in flat.nodes.items():
        if info["kind"] != "block":
            continue
        for side, key in (("in", "ins"), ("out", "outs")):
            for port, wdt in info[key].items():
                px, py = _anchor(flat, boxes, n, port, side)
                ax.plot([px], [py], marker="o", markersize=2.5, color="#31527a", zorder=3)
                ax.text(px + (0.05 if side == "in" else -0.05), py, _port_text(port, wdt), fontsize=5.5,
                        ha="left" if side == "in" else "right", va="center", color="#31527a", zorder=4)


def _draw_wires(ax, flat: _Flat, boxes: dict, feedback: set, bottom: float) -> int:
    """Every wire as an arrow, feedback wires routed under the blocks, one label per signal; returns the
    number of feedback lanes used below ``bottom``."""
    from matplotlib.patches import FancyArrowPatch

    lane = 0
    labelled = set()
    for s, sp, d, dp, label in flat.wires:
        (x0, y0), (x1, y1) = _anchor(flat, boxes, s, sp, "out"), _anchor(flat, boxes, d, dp, "in")
        if (s, d) in feedback:
            xs, ys = _feedback_route(x0, y0, x1, y1, bottom, lane)
            lane += 1
            ax.plot(xs, ys, color="#a33", linewidth=0.9, zorder=1)
            start, color = (xs[-1], y1), "#a33"
        else:
            start, color = (x0, y0), "#333"
        ax.add_patch(FancyArrowPatch(start, (x1, y1), arrowstyle="-|>", mutation_scale=9, linewidth=0.9,
                                     color=color, shrinkA=0, shrinkB=0, zorder=1))
        if (s, sp) not in labelled:     # one label per signal, next to its source port
            labelled.add((s, sp))
            ax.text(x0 + 0.06, y0 + 0.04, label, fontsize=6, ha="left", va="bottom", zorder=5, color="#222",
                    bbox=dict(boxstyle="round,pad=0.08", facecolor="white", edgecolor="none", alpha=0.75))
    return lane


def _feedback_route(x0: float, y0: float, x1: float, y1: float, bottom: float,
                    lane: int) -> tuple[list[float], list[float]]:
    """The path of a feedback wire, short of its arrow head: out to the right, down to lane ``lane``
    under the blocks, back left, up to the height of the port. Each lane is a little lower and
    reaches a little farther out than the one before, so that feedback wires do not overlap."""
    yl = bottom - 0.28 * lane
    k = lane + 1
    right, left = x0 + 0.25 + 0.04 * k, x1 - 0.25 - 0.04 * k
    return [x0, right, right, left, left], [y0, y0, yl, yl, y1]


def _draw_frames(ax, flat: _Flat, boxes: dict) -> None:
    """A dashed, labelled frame around each subsystem's blocks."""
    from matplotlib.patches import FancyBboxPatch

    for g, members in flat.groups.items():
        if not members:
            continue
        xs = [boxes[m][0] - boxes[m][2] / 2 for m in members] + [boxes[m][0] + boxes[m][2] / 2 for m in members]
        ys = [boxes[m][1] - boxes[m][3] / 2 for m in members] + [boxes[m][1] + boxes[m][3] / 2 for m in members]
        p = 0.25 + 0.25 / (g.count(".") + 1)     # outer frames a little wider than inner ones
        ax.add_patch(FancyBboxPatch((min(xs) - p, min(ys) - p), max(xs) - min(xs) + 2 * p,
                                    max(ys) - min(ys) + 2 * p + 0.25, boxstyle="round,pad=0.02,rounding_size=0.15",
                                    facecolor="none", edgecolor="#7a7a7a", linestyle="--", linewidth=1.0, zorder=0))
        ax.text(min(xs) - p + 0.08, max(ys) + p + 0.2, g, fontsize=8, style="italic", color="#555",
                ha="left", va="top")


def _finish(ax, flat: _Flat, boxes: dict, title: str | None, floor: float) -> None:
    """Title, and limits that take in every box and, down to ``floor``, the feedback lanes."""
    n_leaves = sum(1 for i in flat.nodes.values() if i["kind"] == "block")
    ax.set_title(title or f"Diagram: {n_leaves} block{'s' if n_leaves != 1 else ''}, "
                 f"{len(flat.wires)} wire{'s' if len(flat.wires) != 1 else ''}")
    xs = [b[0] for b in boxes.values()] or [0.0]
    ys = [b[1] for b in boxes.values()] or [0.0]
    ax.set_xlim(min(xs) - 1.4, max(xs) + 1.6)
    ax.set_ylim(min(min(ys) - 1.0, floor), max(ys) + 1.1)
    ax.set_aspect("auto")
    ax.axis("off")
