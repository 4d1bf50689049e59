"""Diagram -> System: flatten, validate, order, lay out, plan.

Steps, each done once:

1. flatten subsystems into leaf blocks with hierarchical paths and one flat
   list of wires between leaf ports (:mod:`.flatten`);
2. add the sources given for the diagram's exposed inputs and check that
   every input is wired;
3. build the port graph (networkx): nodes ``"path.port"``, edges are wires and
   each block's ``depends_on``; reject algebraic loops with the whole chain;
4. take the evaluation order from a topological sort (:mod:`.schedule`);
5. trace every block's methods once per structure (:mod:`.tracer`; parameters
   as symbols), lay the states out
   (:class:`~blockflow.compiler.layout.StateLayout`) and build the
   :class:`~blockflow.runtime.plan.EvaluationPlan`.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Mapping
from typing import Any

import networkx as nx
import numpy as np

from ..errors import (
    AlgebraicLoopError,
    BlockflowError,
    DuplicateNameError,
    ParameterError,
    UnconnectedInputError,
    WiringError,
)
from ..model.block import Block
from ..model.diagram import Diagram
from ..model.signals import as_source
from ..runtime.hybrid import analyse as analyse_hybrid
from ..runtime.system import System
from ..runtime.values import check_reads
from .deprecated_forms import warn_forms
from .flatten import Flat, flatten, port_graph
from .layout import StateLayout
from .schedule import build_plan, loop_chain, loop_message
from .tracer import trace_block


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
    # Compiling makes many small objects that live on; the collector's full passes over them
    # would make a large compile grow faster than N log N (measured: a 10,000-block chain
    # compiles in 0.39 s with the collector paused, 0.57 s without).
    enabled = gc.isenabled()
    gc.disable()
    try:
        return _compile(diagram, inputs)
    finally:
        if enabled:
            gc.enable()


def _compile(diagram: Diagram, inputs) -> System:
    """:func:`compile` without the collector's pauses."""
    if not isinstance(diagram, Diagram):
        raise BlockflowError(f"compile: expected a Diagram, got {type(diagram).__name__}")
    flat, exposed_in, exposed_out = flatten(diagram)
    _add_inputs(diagram, flat, exposed_in, inputs)
    _check_names(flat)
    _check_wired(flat, exposed_in, inputs)
    g = port_graph(flat.leaves, flat.wires)
    if not nx.is_directed_acyclic_graph(g):
        chain = loop_chain(g)
        raise AlgebraicLoopError(loop_message(chain), chain=chain)

    signal_index = {f"{path}.{port}": 0 for path, block in flat.leaves for port in block.outputs}
    signal_index = {name: i for i, name in enumerate(signal_index)}
    for name, (b, p) in exposed_out.items():
        flat.aliases.setdefault(name, f"{b}.{p}")
    traces = [trace_block(block) for _, block in flat.leaves]
    for (path, block), trace in zip(flat.leaves, traces, strict=True):
        warn_forms(block)
        check_reads(path, block, trace)
    layout = StateLayout.build(flat.leaves)
    plan = build_plan(flat.leaves, flat.wires, g, signal_index, layout)
    x0 = np.concatenate([b.x0 for _, b in flat.leaves]) if layout.n else np.zeros(0)
    params = {f"{path}.{name}": value for path, block in flat.leaves for name, value in block.param_values().items()}
    return System(
        leaves=tuple(flat.leaves), wires=dict(flat.wires), graph=g, plan=plan, layout=layout,
        x0=x0, params=params, signal_index=signal_index, aliases=dict(flat.aliases),
        hybrid=analyse_hybrid(flat.leaves, plan, layout), _shared={"traces": traces},
    )


def _add_inputs(diagram: Diagram, flat: Flat, exposed_in: dict, inputs) -> None:
    """Add a source block for each of the diagram's exposed inputs given in ``inputs``."""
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


def _check_names(flat: Flat) -> None:
    paths = [p for p, _ in flat.leaves]
    if not paths:
        raise WiringError("compile: the diagram has no blocks; add blocks with Diagram.add(name, block)")
    if len(set(paths)) != len(paths):
        dup = sorted({p for p in paths if paths.count(p) > 1})
        raise DuplicateNameError(f"compile: block names {dup} occur more than once after flattening")


def _check_wired(flat: Flat, exposed_in: dict, inputs) -> None:
    """Every leaf input wired, every exposed input of the diagram given: else name them all."""
    unwired, names = [], []
    for path, block in flat.leaves:
        for port in block.inputs:
            if (path, port) not in flat.wires:
                via = flat.unfed.get((path, port))
                unwired.append(f"'{path}.{port}'" + (f" (through subsystem input '{via}')" if via else ""))
                names.append(f"{path}.{port}")
    for name in exposed_in:
        if name not in (inputs or {}):
            unwired.append(f"diagram input '{name}' (pass compile(..., inputs={{'{name}': ...}}))")
            names.append(name)
    if unwired:
        raise UnconnectedInputError(
            f"compile: unconnected input{'s' if len(unwired) > 1 else ''} {', '.join(unwired)}; "
            "connect each input to an output", inputs=names
        )
