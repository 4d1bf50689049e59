"""Automatic layout of a block diagram: layers from left (sources) to right (sinks).

The graph of blocks (an edge per wire) is made acyclic by dropping a small
set of feedback edges (the greedy heuristic of Eades, Lin and Smyth for the
minimum feedback arc set), so that a feedback wire runs right to left and is
visible as such. Each block's layer
is its longest path from a source; blocks that drive nothing go to the last
layer (outputs on the right). Inside a layer, blocks are ordered by the mean
row of the blocks that drive them (the barycentre heuristic of Sugiyama's
method), which keeps most wires short and uncrossed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

#: Pixels between layers and the height of one port row.
COLUMN, ROW, GAP, MARGIN = 250.0, 23.0, 50.0, 60.0
#: Pixels between the bands of two groups (room for a subsystem's title).
BAND = 90.0


def _back_edges(nodes: Sequence[str], succ: Mapping[str, list[str]], preds: Mapping[str, set[str]]) -> set:
    """A small set of edges whose removal leaves the graph acyclic (Eades, Lin and Smyth's greedy order).

    Sinks go to the right end of an order and sources to the left, repeatedly;
    when neither is left, the block with the most outgoing minus incoming
    wires goes left (of equals, the one that blocks already placed drive, so
    that a loop is entered where its input comes in). The edges that point leftwards in that order are the
    feedback wires: in a control loop usually one (the wire that closes it).
    """
    left: list[str] = []
    right: list[str] = []
    rest = list(nodes)

    def degree(n, edges):
        return sum(m in alive for m in edges[n])

    while rest:
        alive = set(rest)
        sinks = [n for n in rest if not degree(n, succ)]
        sources = [n for n in rest if n not in sinks and not degree(n, preds)]
        if sinks or sources:
            right[:0] = sinks
            left += sources
            taken = set(sinks) | set(sources)
        else:
            placed = set(left)          # a tie goes to the block the blocks already placed drive
            best = max(rest, key=lambda n: (degree(n, succ) - degree(n, preds), len(preds[n] & placed)))
            left.append(best)
            taken = {best}
        rest = [n for n in rest if n not in taken]
    place = {n: i for i, n in enumerate(left + right)}
    return {(a, b) for a in nodes for b in succ[a] if place[b] <= place[a]}


def auto_layout(nodes: Sequence[str], wires: Sequence[tuple[str, str]],
                rows: Mapping[str, int] | None = None,
                groups: Mapping[str, str] | None = None) -> dict[str, tuple[float, float]]:
    """A position ``(x, y)`` in pixels for each block: sources left, sinks right, loops visible.

    Parameters
    ----------
    nodes : sequence of str
        The blocks, in diagram order.
    wires : sequence of (str, str)
        ``("a.y", "b.u")`` pairs: the port names after the last dot are
        ignored; wires to blocks not in ``nodes`` are ignored.
    rows : mapping, optional
        Block -> the number of port rows it is drawn with (its height).
    groups : mapping, optional
        Block -> the subsystem it is drawn in (``""``: none). Each group gets
        its own band of rows, below the groups before it, so that the box
        drawn around a subsystem holds its blocks only.

    Returns
    -------
    dict of str to (float, float)
    """
    known = set(nodes)
    succ: dict[str, list[str]] = {n: [] for n in nodes}
    preds: dict[str, set[str]] = {n: set() for n in nodes}
    for src, dst in wires:
        a, b = src.rsplit(".", 1)[0], dst.rsplit(".", 1)[0]
        if a in known and b in known and a != b and b not in succ[a]:
            succ[a].append(b)
            preds[b].add(a)
    back = _back_edges(nodes, succ, preds)
    layer = {n: 0 for n in nodes}
    forward = {n: [m for m in succ[n] if (n, m) not in back] for n in nodes}
    # Longest path in the acyclic part: relax in a topological order (Kahn).
    indegree = {n: 0 for n in nodes}
    for n in nodes:
        for m in forward[n]:
            indegree[m] += 1
    ready = [n for n in nodes if indegree[n] == 0]
    while ready:
        n = ready.pop(0)
        for m in forward[n]:
            layer[m] = max(layer[m], layer[n] + 1)
            indegree[m] -= 1
            if indegree[m] == 0:
                ready.append(m)
    last = max(layer.values(), default=0)
    for n in nodes:
        if not succ[n] and preds[n]:
            layer[n] = last
    groups = groups or {}
    bands = sorted(dict.fromkeys(groups.get(n, "") for n in nodes), key=lambda g: (g != "", g))
    out: dict[str, tuple[float, float]] = {}
    order: dict[str, float] = {}
    top = MARGIN
    for band in bands:
        members = [n for n in nodes if groups.get(n, "") == band]
        bottom = _place(members, layer, preds, rows or {}, top, order, out)
        top = bottom + BAND
    return out


def _place(nodes, layer, preds, rows, top: float, order: dict, out: dict) -> float:
    """Place one band's blocks from ``top`` down, column by column; return the band's lowest point."""
    columns: dict[int, list[str]] = {}
    for n in nodes:
        columns.setdefault(layer[n], []).append(n)
    bottom = top
    for k in sorted(columns):
        column = columns[k]
        rank = {n: i for i, n in enumerate(column)}

        def centre(n, rank=rank):
            known = [order[p] for p in preds[n] if p in order]
            return (sum(known) / len(known), rank[n]) if known else (float(rank[n]), rank[n])

        column.sort(key=centre)
        y = top
        for n in column:
            order[n] = y
            out[n] = (MARGIN + k * COLUMN, y)
            y += GAP + ROW * (1 + rows.get(n, 1))
        bottom = max(bottom, y - GAP)
    return bottom
