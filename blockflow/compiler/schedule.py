"""Scheduling: the evaluation order of the flattened blocks (a topological
sort of the port graph), algebraic loops named port by port, and the
:class:`~blockflow.runtime.plan.EvaluationPlan` built from that order."""

from __future__ import annotations

import networkx as nx

from ..runtime.plan import DerivStep, EvaluationPlan, OutputStep
from .layout import StateLayout


def loop_chain(g: nx.DiGraph) -> list[str]:
    """The ports of one loop, starting at an output port as a reader follows a signal."""
    cycle = [u for u, _ in nx.find_cycle(g)]
    start = next((i for i, n in enumerate(cycle) if g.nodes[n]["kind"] == "output"), 0)
    return cycle[start:] + cycle[:start]


def loop_message(chain: list[str]) -> str:
    text = " -> ".join(f"'{n}'" for n in chain + chain[:1])
    return f"algebraic loop: {text}; insert a block with state, or check depends_on"


def schedule(leaves, wires, g: nx.DiGraph):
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


def build_plan(leaves, wires, g: nx.DiGraph, signal_index: dict[str, int], layout: StateLayout) -> EvaluationPlan:
    """The evaluation plan for flattened, validated leaves."""
    output_steps = []
    for i, stores, ready in schedule(leaves, wires, g):
        path, block = leaves[i]
        fills = tuple((p, signal_index[".".join(wires[(path, p)])]) for p in block.inputs if p in ready)
        needs = set().union(*(block.outputs[o].depends_on for o in block.outputs)) if block.outputs else set()
        # Inputs this block's outputs read but that are not ready at a staged step.
        missing = tuple((p, block.inputs[p].width) for p in block.inputs if p in needs and p not in ready)
        output_steps.append(OutputStep(
            i, block, layout.blocks[path], fills, missing,
            tuple((o, signal_index[f"{path}.{o}"], block.outputs[o].width) for o in stores)))
    deriv_steps = []
    n_noise = 0
    discrete = False
    for i, (path, block) in enumerate(leaves):
        n = block.n_continuous
        discrete = discrete or n != block.n_states
        if not n:
            continue
        fills = tuple((p, signal_index[".".join(wires[(path, p)])]) for p in block.inputs)
        m = block.n_noise
        sl = layout.blocks[path]
        # A block with discrete states writes its derivative into its continuous elements only.
        out = sl if n == block.n_states else sl.start + block.continuous_index()
        deriv_steps.append(DerivStep(i, block, sl, n, fills, slice(n_noise, n_noise + m), m, out))
        n_noise += m
    return EvaluationPlan([p for p, _ in leaves], output_steps, deriv_steps, len(signal_index), n_noise,
                          discrete=discrete)


