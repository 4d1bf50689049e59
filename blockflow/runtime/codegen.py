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
A form that does not fit its block is a :class:`~blockflow.forms.FormError`
when the code is generated (at compile), never a silent change of path.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from ..model import forms
from ..model.forms import FormError
from ..model.shapes import conform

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


def where(path: str, block) -> str:
    """How messages name a block: ``block 'plant' (TransferFunction)``."""
    return f"block '{path}' ({type(block).__name__})"


class _Writer:
    """Writes the straight-line rhs, block by block (see :func:`generate`)."""

    def __init__(self, leaves, wires, layout, params) -> None:
        self.leaves, self.wires, self.layout, self.params = leaves, wires, layout, params
        self.xs = [f"x{i}" for i in range(layout.n)]
        self.sig: dict[str, list[str]] = {}           # "path.port" -> names of its elements
        self.namespace = {"math": math, "_array": np.array, "_conform": conform, "_float": float}
        self.lines = [f"    {', '.join(self.xs)}, = x.tolist()" if layout.n else "    pass"]
        self.forms: dict[int, tuple] = {}
        self.counter = 0

    def fresh(self, prefix: str) -> str:
        self.counter += 1
        return f"_{prefix}{self.counter}"

    def inputs_of(self, path, block) -> dict[str, list[str]]:
        # Only inputs computed by now: at an output step, those in depends_on.
        sources = {port: ".".join(self.wires[(path, port)]) for port in block.inputs}
        return {port: self.sig[src] for port, src in sources.items() if src in self.sig}

    def scalar_values(self, path, block, form, u, xb) -> dict:
        local = {key: self.fresh("n") for key in form.names}
        self.namespace.update({local[key]: obj for key, obj in form.names.items()})
        return forms.fields(path, block, form, u, xb, "t", local)

    def outputs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        p = self.params[step.leaf]
        xb = self.xs[self.layout.blocks[path]]
        linear = block.linear_form(p)
        scalar = None if linear is not None else block.scalar_form(p)
        self.forms[step.leaf] = (linear, scalar)
        u = self.inputs_of(path, block) if linear is not None or scalar is not None else None
        values = self.scalar_values(path, block, scalar, u, xb) if scalar is not None else None
        for port, out in block.outputs.items():
            names = [f"s{self.counter + 1 + i}" for i in range(out.width)]
            self.counter += out.width
            self.sig[f"{path}.{port}"] = names
            if linear is not None:
                C = np.asarray(linear.C.get(port, np.zeros((out.width, block.n_states))), dtype=float)
                y0 = np.asarray((linear.y0 or {}).get(port, np.zeros(out.width)), dtype=float).reshape(-1)
                for i, name in enumerate(names):
                    terms = _terms(C[i], xb) if block.n_states else []
                    for (o, k), d in linear.D.items():
                        if o == port:
                            terms += _terms(np.asarray(d, dtype=float)[i], u[k])
                    self.lines.append(f"    {name} = {_sum(terms, y0[i])}")
            elif scalar is not None:
                exprs = forms.render(path, block, scalar.outputs.get(port, ()), out.width, values,
                                     f"output {port!r}")
                self.lines.extend(f"    {name} = {expr}" for name, expr in zip(names, exprs, strict=True))
        if linear is None and scalar is None:
            self.plain_output(step.leaf, path, block, p)

    def plain_output(self, leaf, path, block, p) -> None:
        """A plain call: arrays in, floats out."""
        blk, prm = self.fresh("b"), self.fresh("p")
        self.namespace[blk], self.namespace[prm] = block, p
        reads = set().union(*(o.depends_on for o in block.outputs.values())) if block.outputs else set()
        args = ", ".join(f"{port!r}: _array(({', '.join(self.sig['.'.join(self.wires[(path, port)])])},))"
                         for port in block.inputs if port in reads)
        sl = self.layout.blocks[path]
        self.lines.append(f"    _y = {blk}.output(t, x[{sl.start}:{sl.stop}], {{{args}}}, {prm})")
        for port, out in block.outputs.items():
            names = self.sig[f"{path}.{port}"]
            self.lines.append(f"    {', '.join(names)}, = _conform(_y[{port!r}], {out.width}, (), '').tolist()")

    def derivs(self, step, ds) -> None:
        path, block = self.leaves[step.leaf]
        p = self.params[step.leaf]
        sl = self.layout.blocks[path]
        xb, db = self.xs[sl], ds[sl]
        linear, scalar = self.forms.get(step.leaf) or (block.linear_form(p), None)
        if linear is None and scalar is None and step.leaf not in self.forms:
            scalar = block.scalar_form(p)
        u = self.inputs_of(path, block)
        if linear is not None and linear.A is not None:
            A = np.asarray(linear.A, dtype=float)
            b = np.zeros(block.n_states) if linear.x_const is None else np.asarray(linear.x_const, dtype=float)
            for i, name in enumerate(db):
                terms = _terms(A[i], xb)
                for k, B in (linear.B or {}).items():
                    terms += _terms(np.asarray(B, dtype=float)[i], u[k])
                self.lines.append(f"    {name} = {_sum(terms, b[i])}")
        elif scalar is not None and scalar.derivs:
            values = self.scalar_values(path, block, scalar, u, xb)
            exprs = forms.render(path, block, scalar.derivs, block.n_states, values, "derivs")
            self.lines.extend(f"    {name} = {expr}" for name, expr in zip(db, exprs, strict=True))
        else:
            blk, prm = self.fresh("b"), self.fresh("p")
            self.namespace[blk], self.namespace[prm] = block, p
            args = ", ".join(f"{port!r}: _array(({', '.join(names)},))" for port, names in u.items())
            self.lines.append(f"    _d = {blk}.deriv(t, x[{sl.start}:{sl.stop}], {{{args}}}, {prm})")
            self.lines.append(f"    {', '.join(db)}, = _conform(_d, {block.n_states}, (), '').tolist()")


@contextmanager
def _form_of(path: str, block):
    """Name the block when its linear or scalar form does not fit its ports."""
    try:
        yield
    except FormError:
        raise
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise FormError(f"{where(path, block)}: code could not be generated from its linear_form or scalar_form "
                        f"({type(exc).__name__}: {exc}); blockflow.testing.check_block(block) checks forms",
                        block=path) from None


def generate(leaves, wires, layout, plan, params):
    """Source and namespace of ``rhs(t, x)`` for one sample.

    A block whose linear or scalar form does not fit its ports raises a
    :class:`~blockflow.forms.FormError` naming it.
    """
    writer = _Writer(leaves, wires, layout, params)
    for step in plan.output_steps:
        with _form_of(*leaves[step.leaf]):
            writer.outputs(step)
    ds = [f"d{i}" for i in range(layout.n)]
    for step in plan.deriv_steps:
        with _form_of(*leaves[step.leaf]):
            writer.derivs(step, ds)
    writer.lines.append(f"    return _array(({', '.join(ds)}{',' if layout.n else ''}))")
    source = "def rhs(t, x):\n" + "\n".join(writer.lines) + "\n"
    return source, writer.namespace


def compile_rhs(leaves, wires, layout, plan, params):
    """The generated ``rhs(t, x)`` function, and its source (for inspection)."""
    source, namespace = generate(leaves, wires, layout, plan, params)
    exec(compile(source, "<blockflow generated rhs>", "exec"), namespace)   # noqa: S102 - our own source
    return namespace["rhs"], source
