"""Diagram -> System: flatten, validate, order, lay out, plan.

Steps, each done once:

1. flatten subsystems into leaf blocks with hierarchical paths and one flat
   list of wires between leaf ports;
2. check that every input is wired;
3. build the port graph (networkx): nodes ``"path.port"``, edges are wires and
   each block's ``depends_on``; reject algebraic loops with the whole chain;
4. take the evaluation order from a topological sort;
5. lay the states out (:class:`~blockflow.layout.StateLayout`) and build the
   :class:`~blockflow.plan.EvaluationPlan`.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from .block import Block
from .diagram import Diagram
from .errors import (
    AlgebraicLoopError,
    BlockflowError,
    DuplicateNameError,
    ParameterError,
    UnconnectedInputError,
    WiringError,
)
from .forms import check as check_forms
from .layout import StateLayout
from .plan import DerivStep, EvaluationPlan, OutputStep
from .sources import as_source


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


def _loop_chain(g: nx.DiGraph) -> list[str]:
    """The ports of one loop, starting at an output port as a reader follows a signal."""
    cycle = [u for u, _ in nx.find_cycle(g)]
    start = next((i for i, n in enumerate(cycle) if g.nodes[n]["kind"] == "output"), 0)
    return cycle[start:] + cycle[:start]


def _loop_message(chain: list[str]) -> str:
    text = " -> ".join(f"'{n}'" for n in chain + chain[:1])
    return f"algebraic loop: {text}; insert a block with state, or check depends_on"


def _schedule(leaves, wires, g: nx.DiGraph):
    """Return a list of (leaf index, outputs to store, inputs ready) steps.

    Normally every block is evaluated once: when the blocks, linked only by
    wires into inputs some output reads, form a DAG. If they do not (a block
    with one feedthrough and one state-only output inside a loop), the blocks
    in question are evaluated in stages along the port graph's order."""
    index = {path: i for i, (path, _) in enumerate(leaves)}
    reads = [set().union(*(o.depends_on for o in b.outputs.values())) if b.outputs else set() for _, b in leaves]
    bg = nx.DiGraph()
    bg.add_nodes_from(range(len(leaves)))
    for (d, dp), (s, _) in wires.items():
        if dp in reads[index[d]]:
            bg.add_edge(index[s], index[d])
    try:
        order = list(nx.lexicographical_topological_sort(bg))
    except nx.NetworkXUnfeasible:
        order = None
    if order is not None:
        return [(i, tuple(leaves[i][1].outputs), frozenset(reads[i])) for i in order if leaves[i][1].outputs]

    # Staged: walk output ports in port order; evaluate a block whenever an
    # output is due, keeping every output whose inputs are ready by then.
    node_key = {}
    for i, (path, block) in enumerate(leaves):
        for j, port in enumerate([*block.inputs, *block.outputs]):
            node_key[f"{path}.{port}"] = (i, j)
    done: set[str] = set()
    steps = []
    for node in nx.lexicographical_topological_sort(g, key=node_key.__getitem__):
        if g.nodes[node]["kind"] != "output" or node in done:
            continue
        i = index[g.nodes[node]["block"]]
        path, block = leaves[i]
        ready = frozenset(p for p in block.inputs if f"{wires[(path, p)][0]}.{wires[(path, p)][1]}" in done)
        new = tuple(o.name for o in block.outputs.values()
                    if f"{path}.{o.name}" not in done and set(o.depends_on) <= ready)
        done.update(f"{path}.{o}" for o in new)
        steps.append((i, new, ready))
    return steps


def build_plan(leaves, wires, g: nx.DiGraph, signal_index: dict[str, int]) -> EvaluationPlan:
    """The evaluation plan for flattened, validated leaves."""
    layout = StateLayout.build(leaves)
    output_steps = []
    for i, stores, ready in _schedule(leaves, wires, g):
        path, block = leaves[i]
        fills = tuple((p, signal_index[".".join(wires[(path, p)])]) for p in block.inputs if p in ready)
        needs = set().union(*(block.outputs[o].depends_on for o in block.outputs)) if block.outputs else set()
        # Inputs this block's outputs read but that are not ready at a staged step.
        missing = tuple((p, block.inputs[p].width) for p in block.inputs if p in needs and p not in ready)
        output_steps.append(OutputStep(
            i, block, layout.blocks[path], {}, fills, missing,
            tuple((o, signal_index[f"{path}.{o}"], block.outputs[o].width) for o in stores)))
    deriv_steps = []
    n_noise = 0
    for i, (path, block) in enumerate(leaves):
        if not block.n_states:
            continue
        fills = tuple((p, signal_index[".".join(wires[(path, p)])]) for p in block.inputs)
        m = block.n_noise
        deriv_steps.append(DerivStep(i, block, layout.blocks[path], block.n_states, {}, fills,
                                     slice(n_noise, n_noise + m), m))
        n_noise += m
    return EvaluationPlan([p for p, _ in leaves], output_steps, deriv_steps, len(signal_index), n_noise)


def compile(diagram: Diagram, inputs: Mapping[str, Block | Callable | Any] | None = None):
    """Compile ``diagram`` into an immutable :class:`~blockflow.System`.

    Parameters
    ----------
    diagram : Diagram
        The diagram to compile. Subsystems are flattened.
    inputs : mapping, optional
        Signals for the diagram's own exposed inputs, by name: a source
        :class:`Block`, a function of ``t``, or a constant value. They become
        blocks named after the input (``"r.y"``).

    Raises
    ------
    UnconnectedInputError
        An input port is not wired (all of them are named).
    AlgebraicLoopError
        A loop of direct-feedthrough ports (the whole chain is named).
    DuplicateNameError
        Two blocks flatten to the same name.
    """
    # Compiling makes many small objects that live on; the collector's full
    # passes over them would make a large compile grow faster than N log N.
    enabled = gc.isenabled()
    gc.disable()
    try:
        return _compile(diagram, inputs)
    finally:
        if enabled:
            gc.enable()


def _compile(diagram: Diagram, inputs):
    from .system import System

    if not isinstance(diagram, Diagram):
        raise BlockflowError(f"compile: expected a Diagram, got {type(diagram).__name__}")
    flat, exposed_in, exposed_out = flatten(diagram)
    if inputs is not None and not isinstance(inputs, Mapping):
        raise ParameterError(f"compile: inputs got {inputs!r}, expected a mapping from the diagram's input names "
                             f"{list(exposed_in)} to sources", name="inputs", value=inputs)
    inputs = dict(inputs or {})
    unknown = [k for k in inputs if not isinstance(k, str) or k not in exposed_in]
    if unknown:
        raise BlockflowError(
            f"compile: inputs {unknown} are not exposed inputs of the diagram; its inputs are {list(exposed_in)}"
        )
    widths = diagram.input_widths()
    for name, value in inputs.items():
        if name in diagram.blocks:
            raise DuplicateNameError(
                f"compile: input {name!r} would become a block {name!r}, but the diagram has one by that name"
            )
        flat.leaves.append((name, as_source(name, value, widths[name])))
        for leaf_in in exposed_in[name]:
            flat.wires[leaf_in] = (name, "y")
    paths = [p for p, _ in flat.leaves]
    if not paths:
        raise WiringError("compile: the diagram has no blocks; add blocks with Diagram.add(name, block)")
    if len(set(paths)) != len(paths):
        dup = sorted({p for p in paths if paths.count(p) > 1})
        raise DuplicateNameError(f"compile: block names {dup} occur more than once after flattening")

    unwired, names = [], []
    for path, block in flat.leaves:
        for port in block.inputs:
            if (path, port) not in flat.wires:
                via = flat.unfed.get((path, port))
                unwired.append(f"'{path}.{port}'" + (f" (through subsystem input '{via}')" if via else ""))
                names.append(f"{path}.{port}")
    for name in exposed_in:
        if name not in inputs:
            unwired.append(f"diagram input '{name}' (pass compile(..., inputs={{'{name}': ...}}))")
            names.append(name)
    if unwired:
        raise UnconnectedInputError(
            f"compile: unconnected input{'s' if len(unwired) > 1 else ''} {', '.join(unwired)}; "
            "connect each input to an output", inputs=names
        )

    g = port_graph(flat.leaves, flat.wires)
    if not nx.is_directed_acyclic_graph(g):
        chain = _loop_chain(g)
        raise AlgebraicLoopError(_loop_message(chain), chain=chain)

    signal_index: dict[str, int] = {}
    for path, block in flat.leaves:
        for port in block.outputs:
            signal_index[f"{path}.{port}"] = len(signal_index)
    for name, (b, p) in exposed_out.items():
        flat.aliases.setdefault(name, f"{b}.{p}")
    for path, block in flat.leaves:
        check_forms(path, block, block.param_values())
    plan = build_plan(flat.leaves, flat.wires, g, signal_index)
    layout = StateLayout.build(flat.leaves)
    x0 = np.concatenate([b.x0 for _, b in flat.leaves]) if layout.n else np.zeros(0)
    params = {f"{path}.{name}": value for path, block in flat.leaves for name, value in block.param_values().items()}
    return System(
        leaves=tuple(flat.leaves), wires=dict(flat.wires), graph=g, plan=plan, layout=layout,
        x0=x0, params=params, signal_index=signal_index, aliases=dict(flat.aliases),
    )
