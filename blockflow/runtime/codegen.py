"""Code generation: a small diagram's right-hand side as one Python function.

For one sample (``x`` of shape ``(n,)``, float ``t``) the per-call costs of a
plan -- dicts, small arrays, a call per block -- dwarf the arithmetic. The
generator writes the whole right-hand side as straight-line code on Python
floats, much as a person would by hand: every block whose methods trace
contributes its traced graph (:mod:`blockflow.compiler.tracer`), written out
by :func:`blockflow.runtime.emit.emit` -- the float operations of its numpy
methods, in their order -- and a block that does not trace is called as
usual, with small arrays built for it.

The code depends only on the diagram's structure: parameters are symbols
in the traces, so they are the arguments ``k<j>`` of a factory (``j`` the
place of the element in the system's parameter vector, see
:class:`ParamArguments`), and each system binds its own values to it
(:meth:`Generated.bind`): a parameter change writes no code.
"""

from __future__ import annotations

import math

import numpy as np

from ..model.shapes import conform
from .emit import emit
from .values import param_offsets

#: Diagrams with more state and signal elements than this keep the fused plan
#: (straight-line code grows with the diagram; sparse products do not).
CODEGEN_LIMIT = 400


class ParamArguments:
    """Parameters as factory arguments: element ``i`` of parameter ``name`` of leaf ``leaf`` is
    ``k<j>``, ``j`` its place in the concatenation of every leaf's parameter vector."""

    def __init__(self, leaves, values) -> None:
        self.values = values
        self.leaf_start: list[int] = []
        self.starts: list[dict[str, int]] = []        # per leaf: where each parameter starts in its vector
        start = 0
        for i, (_, block) in enumerate(leaves):
            self.leaf_start.append(start)
            self.starts.append(param_offsets(block, values.params[i]))
            start += values.param_vector(i).size
        self.used: dict[int, tuple[int, int]] = {}           # j -> (leaf, place in the leaf's vector)

    def name_of(self, leaf: int, name: str, i: int) -> str:
        at = self.starts[leaf][name] + i
        j = self.leaf_start[leaf] + at
        self.used[j] = (leaf, at)
        return f"k{j}"

    def signature(self) -> list[str]:
        return [f"k{j}" for j in sorted(self.used)]

    def bind_values(self, values) -> list[float]:
        """The arguments' values for one system (in :meth:`signature` order)."""
        return [float(values.param_vector(leaf)[at]) for _, (leaf, at) in sorted(self.used.items())]


def leaf_names(leaf: int, xs, inputs, params: ParamArguments):
    """``name_of`` for :func:`~blockflow.runtime.emit.emit`: a block-local leaf's text."""
    def name_of(sym: tuple) -> str:
        kind = sym[0]
        if kind == "t":
            return "t"
        if kind == "x":
            return xs[sym[1]]
        if kind == "u":
            return inputs[sym[1]][sym[2]]
        return params.name_of(leaf, sym[1], sym[2])
    return name_of


class _Writer:
    """Writes the straight-line rhs, block by block (see :func:`generate`)."""

    def __init__(self, leaves, wires, layout, values) -> None:
        self.leaves, self.wires, self.layout, self.values = leaves, wires, layout, values
        self.xs = [f"x{i}" for i in range(layout.n)]
        self.sig: dict[str, list[str]] = {}           # "path.port" -> names of its elements
        self.namespace = {"math": math, "_array": np.array, "_conform": conform, "_float": float}
        self.lines = [f"        {', '.join(self.xs)}, = x.tolist()" if layout.n else "        pass"]
        self.params = ParamArguments(leaves, values)
        self.calls: list[int] = []                     # leaves called as blocks: their p is an argument
        self.counter = 0

    def fresh(self, prefix: str) -> str:
        self.counter += 1
        return f"_{prefix}{self.counter}"

    def inputs_of(self, path, block) -> dict[str, list[str]]:
        # Only inputs computed by now: at an output step, those in depends_on.
        sources = {port: ".".join(self.wires[(path, port)]) for port in block.inputs}
        return {port: self.sig[src] for port, src in sources.items() if src in self.sig}

    def write(self, leaf: int, nodes, targets: list[str], xb, u) -> None:
        """``targets = nodes`` of leaf ``leaf`` as statements."""
        code = emit(nodes, leaf_names(leaf, xb, u, self.params), prefix=self.fresh("e") + "_")
        self.namespace.update(code.globals)
        self.lines.extend(f"        {line}" for line in code.lines)
        self.lines.extend(f"        {name} = {text}" for name, text in zip(targets, code.results, strict=True))

    def outputs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        trace = self.values.trace(step.leaf)
        names = {}
        for port, out in block.outputs.items():
            names[port] = [f"s{self.counter + 1 + i}" for i in range(out.width)]
            self.counter += out.width
            self.sig[f"{path}.{port}"] = names[port]
        if trace.outputs is None:
            self.plain_output(step.leaf, path, block)
            return
        xb = self.xs[self.layout.blocks[path]]
        ports = list(block.outputs)
        self.write(step.leaf, [n for port in ports for n in trace.outputs[port]],
                   [name for port in ports for name in names[port]], xb, self.inputs_of(path, block))

    def plain_output(self, leaf, path, block) -> None:
        """A plain call: arrays in, floats out."""
        blk = self.fresh("b")
        self.namespace[blk] = block
        self.calls.append(leaf)
        reads = set().union(*(o.depends_on for o in block.outputs.values())) if block.outputs else set()
        args = ", ".join(f"{port!r}: _array(({', '.join(self.sig['.'.join(self.wires[(path, port)])])},))"
                         for port in block.inputs if port in reads)
        sl = self.layout.blocks[path]
        self.lines.append(f"        _y = {blk}.output(t, x[{sl.start}:{sl.stop}], {{{args}}}, p{leaf})")
        for port, out in block.outputs.items():
            names = self.sig[f"{path}.{port}"]
            self.lines.append(f"        {', '.join(names)}, = _conform(_y[{port!r}], {out.width}, (), '').tolist()")

    def derivs(self, step, ds) -> None:
        path, block = self.leaves[step.leaf]
        trace = self.values.trace(step.leaf)
        sl = self.layout.blocks[path]
        xb, db = self.xs[sl], ds[sl]
        u = self.inputs_of(path, block)
        if trace.deriv is not None:
            self.write(step.leaf, trace.deriv, db, xb, u)
            return
        blk = self.fresh("b")
        self.namespace[blk] = block
        if step.leaf not in self.calls:
            self.calls.append(step.leaf)
        args = ", ".join(f"{port!r}: _array(({', '.join(names)},))" for port, names in u.items())
        self.lines.append(f"        _d = {blk}.deriv(t, x[{sl.start}:{sl.stop}], {{{args}}}, p{step.leaf})")
        self.lines.append(f"        {', '.join(db)}, = _conform(_d, {block.n_states}, (), '').tolist()")


class Generated:
    """Generated code for one structure: ``source`` and a factory that binds values.

    ``bind(values)`` returns ``rhs(t, x)`` reading one system's parameters
    (:class:`~blockflow.runtime.values.LeafValues`) and, for blocks called as
    such, their parameter dicts.
    """

    def __init__(self, source: str, namespace: dict, params: ParamArguments, calls: list[int]) -> None:
        self.source, self.params, self.calls = source, params, calls
        exec(compile(source, "<blockflow generated rhs>", "exec"), namespace)   # noqa: S102 - our own source
        self._make = namespace["_make"]

    def bind(self, values):
        return self._make(*self.params.bind_values(values), *(values.params[leaf] for leaf in self.calls))


def generate(leaves, wires, layout, plan, values) -> Generated:
    """The generated one-sample ``rhs(t, x)`` for the structure of ``values``."""
    writer = _Writer(leaves, wires, layout, values)
    for step in plan.output_steps:
        writer.outputs(step)
    ds = [f"d{i}" for i in range(layout.n)]
    for step in plan.deriv_steps:
        writer.derivs(step, ds)
    writer.lines.append(f"        return _array(({', '.join(ds)}{',' if layout.n else ''}))")
    args = writer.params.signature() + [f"p{leaf}" for leaf in writer.calls]
    source = (f"def _make({', '.join(args)}):\n    def rhs(t, x):\n" + "\n".join(writer.lines)
              + "\n    return rhs\n")
    return Generated(source, writer.namespace, writer.params, writer.calls)
