"""Flattening: subsystems dissolved into leaf blocks with hierarchical paths,
one flat table of wires between leaf ports, and the port graph over them."""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx

from ..model.block import Block
from ..model.diagram import Diagram


@dataclass
class Flat:
    """A diagram flattened to leaf blocks.

    ``wires`` maps a leaf input ``(path, port)`` to the leaf output feeding
    it; ``aliases`` maps exposed subsystem outputs (``"loop.y"``) to the leaf
    output (``"loop.plant.y"``) they carry; ``unfed`` maps leaf inputs driven
    by an exposed input that nothing feeds to that exposed input's name.
    """

    leaves: list[tuple[str, Block]]
    wires: dict[tuple[str, str], tuple[str, str]]
    aliases: dict[str, str]
    unfed: dict[tuple[str, str], str]


def flatten(diagram: Diagram, prefix: str = "") -> tuple[Flat, dict, dict]:
    """Flatten ``diagram``; also return its exposed inputs -> leaf inputs and
    exposed outputs -> leaf output."""
    flat = Flat([], {}, {}, {})
    in_maps: dict[str, dict[str, list]] = {}
    out_maps: dict[str, dict[str, tuple]] = {}
    for name, node in diagram.blocks.items():
        path = prefix + name
        if isinstance(node, Diagram):
            inner, ins, outs = flatten(node, path + ".")
            flat.leaves.extend(inner.leaves)
            flat.wires.update(inner.wires)
            flat.aliases.update(inner.aliases)
            flat.unfed.update(inner.unfed)
            in_maps[name], out_maps[name] = ins, outs
            for port, leaf_port in outs.items():
                flat.aliases[f"{path}.{port}"] = f"{leaf_port[0]}.{leaf_port[1]}"
        else:
            flat.leaves.append((path, node))

    def leaf_inputs(block: str, port: str) -> list[tuple[str, str]]:
        return in_maps[block][port] if block in in_maps else [(prefix + block, port)]

    def leaf_output(block: str, port: str) -> tuple[str, str]:
        return out_maps[block][port] if block in out_maps else (prefix + block, port)

    fed = set()
    for src, dst in diagram.wires:
        (sb, sp), (db, dp) = src.split("."), dst.split(".")
        fed.add((db, dp))
        for leaf_in in leaf_inputs(db, dp):
            flat.wires[leaf_in] = leaf_output(sb, sp)
    for block, ins in in_maps.items():
        for port, leaf_ins in ins.items():
            if (block, port) not in fed:
                flat.unfed.update({leaf_in: f"{prefix}{block}.{port}" for leaf_in in leaf_ins})
    exposed_in = {name: [li for t in targets for li in leaf_inputs(*t.split("."))]
                  for name, targets in diagram.exposed_inputs.items()}
    exposed_out = {name: leaf_output(*src.split(".")) for name, src in diagram.exposed_outputs.items()}
    return flat, exposed_in, exposed_out


def port_graph(leaves, wires) -> nx.DiGraph:
    """The flat port graph: wires plus direct-feedthrough edges."""
    g = nx.DiGraph()
    for path, block in leaves:
        for port in block.inputs:
            g.add_node(f"{path}.{port}", kind="input", block=path)
        for out in block.outputs.values():
            g.add_node(f"{path}.{out.name}", kind="output", block=path)
            g.add_edges_from((f"{path}.{d}", f"{path}.{out.name}") for d in out.depends_on)
    g.add_edges_from((f"{s}.{sp}", f"{d}.{dp}") for (d, dp), (s, sp) in wires.items())
    return g


