"""Code generation: a small diagram's right-hand side as one Python function.

For one sample (``x`` of shape ``(n,)``, float ``t``) the per-call costs of a
plan -- dicts, small arrays, a call per block -- dwarf the arithmetic. The
generator writes the whole right-hand side as straight-line code on Python
floats, much as a person would by hand:

* blocks with a :class:`~blockflow.block.LinearForm` become sums of products
  with their coefficients written in;
* blocks with a :class:`~blockflow.block.ScalarForm` contribute their
  expressions;
* any other block is called as usual, with small arrays built for it.

Batched calls (ensembles, parameter batches, signals after a solve) use the
fused plan instead. A failure inside the generated code is re-run through
the plain plan, which raises the error with the block, ``t`` and inputs named.
"""

from __future__ import annotations

import math

import numpy as np

from .shapes import conform

#: Diagrams with more state and signal elements than this keep the fused plan
#: (straight-line code grows with the diagram; sparse products do not).
CODEGEN_LIMIT = 400


def _terms(coefficients: np.ndarray, names: list[str]) -> list[str]:
    out = []
    for c, name in zip(coefficients, names, strict=True):
        if c == 0:
            continue
        if c == 1:
            out.append(name)
        elif c == -1:
            out.append(f"-{name}")
        else:
            out.append(f"{float(c)!r} * {name}")
    return out


def _sum(terms: list[str], constant: float = 0.0) -> str:
    if constant:
        terms = [*terms, repr(float(constant))]
    return " + ".join(terms).replace("+ -", "- ") if terms else "0.0"


def generate(leaves, wires, layout, plan, params):
    """Source and namespace of ``rhs(t, x)`` for one sample, or None when a block
    cannot take part (a staged schedule)."""
    n = layout.n
    xs = [f"x{i}" for i in range(n)]
    sig: dict[str, list[str]] = {}           # "path.port" -> names of its elements
    namespace = {"math": math, "_array": np.array, "_conform": conform, "_float": float}
    lines = [f"    {', '.join(xs)}, = x.tolist()" if n else "    pass"]
    counter = [0]

    def fresh(prefix: str) -> str:
        counter[0] += 1
        return f"_{prefix}{counter[0]}"

    def inputs_of(path, block):
        # Only inputs computed by now: at an output step, those in depends_on.
        sources = {port: ".".join(wires[(path, port)]) for port in block.inputs}
        return {port: sig[src] for port, src in sources.items() if src in sig}

    forms = {}
    for step in plan.output_steps:
        path, block = leaves[step.leaf]
        p = params[step.leaf]
        sl = layout.blocks[path]
        xb = xs[sl]
        linear = block.linear_form(p)
        scalar = None if linear is not None else block.scalar_form(p)
        forms[step.leaf] = (linear, scalar)
        u = inputs_of(path, block) if linear is not None or scalar is not None else None
        for port, out in block.outputs.items():
            names = [f"s{counter[0] + 1 + i}" for i in range(out.width)]
            counter[0] += out.width
            sig[f"{path}.{port}"] = names
            if linear is not None:
                C = np.asarray(linear.C.get(port, np.zeros((out.width, block.n_states))), dtype=float)
                y0 = np.asarray((linear.y0 or {}).get(port, np.zeros(out.width)), dtype=float).reshape(-1)
                for i, name in enumerate(names):
                    terms = _terms(C[i], xb) if block.n_states else []
                    for (o, k), d in linear.D.items():
                        if o == port:
                            terms += _terms(np.asarray(d, dtype=float)[i], u[k])
                    lines.append(f"    {name} = {_sum(terms, y0[i])}")
            elif scalar is not None:
                local = {key: fresh("n") for key in scalar.names}
                namespace.update({local[key]: obj for key, obj in scalar.names.items()})
                fields = {**u, "x": xb, "t": "t", **local}
                for name, expr in zip(names, scalar.outputs[port], strict=True):
                    lines.append(f"    {name} = {expr.format(**fields)}")
        if linear is None and scalar is None:
            # A plain call: arrays in, floats out.
            blk, prm = fresh("b"), fresh("p")
            namespace[blk], namespace[prm] = block, p
            reads = set().union(*(o.depends_on for o in block.outputs.values())) if block.outputs else set()
            args = ", ".join(f"{port!r}: _array(({', '.join(sig['.'.join(wires[(path, port)])])},))"
                             for port in block.inputs if port in reads)
            state = f"x[{sl.start}:{sl.stop}]"
            lines.append(f"    _y = {blk}.output(t, {state}, {{{args}}}, {prm})")
            for port, out in block.outputs.items():
                names = sig[f"{path}.{port}"]
                lines.append(f"    {', '.join(names)}, = _conform(_y[{port!r}], {out.width}, (), '').tolist()")

    ds = [f"d{i}" for i in range(n)]
    for step in plan.deriv_steps:
        path, block = leaves[step.leaf]
        p = params[step.leaf]
        sl = layout.blocks[path]
        xb, db = xs[sl], ds[sl]
        linear, scalar = forms.get(step.leaf) or (block.linear_form(p), None)
        if linear is None and scalar is None and step.leaf not in forms:
            scalar = block.scalar_form(p)
        u = inputs_of(path, block)
        if linear is not None and linear.A is not None:
            A = np.asarray(linear.A, dtype=float)
            b = np.zeros(block.n_states) if linear.x_const is None else np.asarray(linear.x_const, dtype=float)
            for i, name in enumerate(db):
                terms = _terms(A[i], xb)
                for k, B in (linear.B or {}).items():
                    terms += _terms(np.asarray(B, dtype=float)[i], u[k])
                lines.append(f"    {name} = {_sum(terms, b[i])}")
        elif scalar is not None and scalar.derivs:
            local = {key: fresh("n") for key in scalar.names}
            namespace.update({local[key]: obj for key, obj in scalar.names.items()})
            fields = {**u, "x": xb, "t": "t", **local}
            for name, expr in zip(db, scalar.derivs, strict=True):
                lines.append(f"    {name} = {expr.format(**fields)}")
        else:
            blk, prm = fresh("b"), fresh("p")
            namespace[blk], namespace[prm] = block, p
            args = ", ".join(f"{port!r}: _array(({', '.join(names)},))" for port, names in u.items())
            lines.append(f"    _d = {blk}.deriv(t, x[{sl.start}:{sl.stop}], {{{args}}}, {prm})")
            lines.append(f"    {', '.join(db)}, = _conform(_d, {block.n_states}, (), '').tolist()")
    lines.append(f"    return _array(({', '.join(ds)}{',' if n else ''}))")
    source = "def rhs(t, x):\n" + "\n".join(lines) + "\n"
    return source, namespace


def compile_rhs(leaves, wires, layout, plan, params):
    """The generated ``rhs(t, x)`` function, and its source (for inspection)."""
    source, namespace = generate(leaves, wires, layout, plan, params)
    exec(compile(source, "<blockflow generated rhs>", "exec"), namespace)   # noqa: S102 - our own source
    return namespace["rhs"], source
