"""Code generation: a small diagram's right-hand side as one Python function.

For one sample (``x`` of shape ``(n,)``, float ``t``) the per-call costs of a
plan -- dicts, small arrays, a call per block -- dwarf the arithmetic. The
generator writes the whole right-hand side as straight-line code on Python
floats, much as a person would by hand:

* blocks with a :class:`~blockflow.model.block.LinearForm` become sums of
  products with their coefficients;
* blocks with a :class:`~blockflow.model.block.ScalarForm` contribute their
  expressions;
* any other block is called as usual, with small arrays built for it.

The code is written for the systems' *pattern* (see
:mod:`~blockflow.runtime.values`), not their numbers: coefficients and
parameters are the arguments ``k<j>`` of a factory, and each system binds
its own values vector to it (:meth:`Generated.bind`), so a parameter change
writes no code. Only coefficients that are exactly 1 or -1 are written in
(they are part of the pattern). A form that does not fit its block is a
:class:`~blockflow.model.forms.FormError` when the code is generated.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from ..model import forms
from ..model.forms import FormError, where
from ..model.shapes import conform
from .values import _MINUS_ONE, _ONE, _ZERO, _classes

#: Diagrams with more state and signal elements than this keep the fused plan
#: (straight-line code grows with the diagram; sparse products do not).
CODEGEN_LIMIT = 400


def _sum(terms: list[str]) -> str:
    return " + ".join(terms).replace("+ -", "- ") if terms else "0.0"


class Arguments:
    """The factory arguments of generated code: positions of the values vector
    ``k`` it reads and the ``names`` objects of scalar forms (both values of a
    system, not of the pattern, so both are bound, never written in)."""

    def __init__(self) -> None:
        self.used: set[int] = set()
        self.names: dict[tuple[int, str], str] = {}        # (leaf, key) -> argument name

    def scalar_fields(self, leaf: int, path: str, block, form, p, start: int, inputs, state) -> dict:
        """The format fields of ``form`` in generated code: parameters as ``k<j>``
        (``start`` is the leaf's place in ``k``), names as arguments."""
        local = {}
        for key in form.names:
            local[key] = self.names.setdefault((leaf, key), f"n{leaf}_{key}")
        first = {}
        for name in block.params:
            first[name] = start
            start += int(np.size(p[name]))

        def name_of(name: str, i: int) -> str:
            self.used.add(first[name] + i)
            return f"k{first[name] + i}"

        return forms.fields(path, block, form, inputs, state, "t", local, forms.param_fields(block, p, name_of))

    def signature(self, *more: str) -> list[str]:
        return [f"k{j}" for j in sorted(self.used)] + list(more) + list(self.names.values())

    def values(self, k: np.ndarray, values) -> tuple[list, list]:
        """The arguments' values for one system: the coefficients it reads from its
        ``k``, and its forms' names objects (in :meth:`signature` order)."""
        return k[sorted(self.used)].tolist(), [values.scalar(leaf).names[key] for leaf, key in self.names]


class _Writer:
    """Writes the straight-line rhs, block by block (see :func:`generate`)."""

    def __init__(self, leaves, wires, layout, values, offsets) -> None:
        self.leaves, self.wires, self.layout, self.values, self.offsets = leaves, wires, layout, values, offsets
        self.xs = [f"x{i}" for i in range(layout.n)]
        self.sig: dict[str, list[str]] = {}           # "path.port" -> names of its elements
        self.namespace = {"math": math, "_array": np.array, "_conform": conform, "_float": float}
        self.lines = [f"        {', '.join(self.xs)}, = x.tolist()" if layout.n else "        pass"]
        self.args = Arguments()                        # k positions and names objects the code reads
        self.calls: list[int] = []                     # leaves called as blocks: their p is an argument
        self.counter = 0

    def fresh(self, prefix: str) -> str:
        self.counter += 1
        return f"_{prefix}{self.counter}"

    def inputs_of(self, path, block) -> dict[str, list[str]]:
        # Only inputs computed by now: at an output step, those in depends_on.
        sources = {port: ".".join(self.wires[(path, port)]) for port in block.inputs}
        return {port: self.sig[src] for port, src in sources.items() if src in self.sig}

    def coefficients(self, leaf: int) -> dict:
        """Each linear part of ``leaf`` as {(row, col): text of the coefficient}."""
        out, j = {}, self.offsets[leaf]
        for key, m in self.values.linear_parts(leaf):
            classes = _classes(m)
            texts = {}
            for r, c in zip(*np.nonzero(classes != _ZERO), strict=True):
                cls = classes[r, c]
                texts[(r, c)] = "1.0" if cls == _ONE else "-1.0" if cls == _MINUS_ONE else f"k{j}"
                if cls not in (_ONE, _MINUS_ONE):
                    self.args.used.add(j)
                j += 1
            out[key] = texts
        return out

    def scalar_values(self, leaf, path, block, form, u, xb) -> dict:
        return self.args.scalar_fields(leaf, path, block, form, self.values.params[leaf], self.offsets[leaf], u, xb)

    @staticmethod
    def products(texts: dict, row: int, names: list[str]) -> list[str]:
        out = []
        for (r, c), coef in texts.items():
            if r != row:
                continue
            out.append(names[c] if coef == "1.0" else f"-{names[c]}" if coef == "-1.0" else f"{coef} * {names[c]}")
        return out

    def outputs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        linear, scalar = self.values.forms(step.leaf)
        xb = self.xs[self.layout.blocks[path]]
        u = self.inputs_of(path, block) if linear is not None or scalar is not None else None
        coefs = self.coefficients(step.leaf) if linear is not None else None
        values = self.scalar_values(step.leaf, path, block, scalar, u, xb) if scalar is not None else None
        for port, out in block.outputs.items():
            names = [f"s{self.counter + 1 + i}" for i in range(out.width)]
            self.counter += out.width
            self.sig[f"{path}.{port}"] = names
            if linear is not None:
                for i, name in enumerate(names):
                    terms = self.products(coefs.get(("C", port), {}), i, xb)
                    for (kind, key), texts in coefs.items():
                        if kind == "D" and key[0] == port:
                            terms += self.products(texts, i, u[key[1]])
                    terms += [c for (r, _), c in coefs.get(("y0", port), {}).items() if r == i]
                    self.lines.append(f"        {name} = {_sum(terms)}")
            elif scalar is not None:
                exprs = forms.render(path, block, scalar.outputs.get(port, ()), out.width, values,
                                     f"output {port!r}")
                self.lines.extend(f"        {name} = {expr}" for name, expr in zip(names, exprs, strict=True))
        if linear is None and scalar is None:
            self.plain_output(step.leaf, path, block)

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
        linear, scalar = self.values.forms(step.leaf)
        sl = self.layout.blocks[path]
        xb, db = self.xs[sl], ds[sl]
        u = self.inputs_of(path, block)
        if linear is not None and linear.A is not None:
            coefs = self.coefficients(step.leaf)
            for i, name in enumerate(db):
                terms = self.products(coefs.get(("A", None), {}), i, xb)
                for (kind, key), texts in coefs.items():
                    if kind == "B":
                        terms += self.products(texts, i, u[key])
                terms += [c for (r, _), c in coefs.get(("x_const", None), {}).items() if r == i]
                self.lines.append(f"        {name} = {_sum(terms)}")
        elif scalar is not None and scalar.derivs:
            values = self.scalar_values(step.leaf, path, block, scalar, u, xb)
            exprs = forms.render(path, block, scalar.derivs, block.n_states, values, "derivs")
            self.lines.extend(f"        {name} = {expr}" for name, expr in zip(db, exprs, strict=True))
        else:
            blk = self.fresh("b")
            self.namespace[blk] = block
            if step.leaf not in self.calls:
                self.calls.append(step.leaf)
            args = ", ".join(f"{port!r}: _array(({', '.join(names)},))" for port, names in u.items())
            self.lines.append(f"        _d = {blk}.deriv(t, x[{sl.start}:{sl.stop}], {{{args}}}, p{step.leaf})")
            self.lines.append(f"        {', '.join(db)}, = _conform(_d, {block.n_states}, (), '').tolist()")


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


class Generated:
    """Generated code for one pattern: ``source`` and a factory that binds values.

    ``bind(k, values)`` returns ``rhs(t, x)`` reading the coefficients
    ``k`` (a system's values vector), the names objects of its scalar forms
    and, for blocks called as such, their parameter dicts.
    """

    def __init__(self, source: str, namespace: dict, args: Arguments, calls: list[int]) -> None:
        self.source, self.args, self.calls = source, args, calls
        exec(compile(source, "<blockflow generated rhs>", "exec"), namespace)   # noqa: S102 - our own source
        self._make = namespace["_make"]

    def bind(self, k: np.ndarray, values):
        coefficients, names = self.args.values(k, values)
        return self._make(*coefficients, *(values.params[leaf] for leaf in self.calls), *names)


def generate(leaves, wires, layout, plan, values, offsets) -> Generated:
    """The generated one-sample ``rhs(t, x)`` for the pattern of ``values``.

    A block whose linear or scalar form does not fit its ports raises a
    :class:`~blockflow.model.forms.FormError` naming it.
    """
    writer = _Writer(leaves, wires, layout, values, offsets)
    for step in plan.output_steps:
        with _form_of(*leaves[step.leaf]):
            writer.outputs(step)
    ds = [f"d{i}" for i in range(layout.n)]
    for step in plan.deriv_steps:
        with _form_of(*leaves[step.leaf]):
            writer.derivs(step, ds)
    writer.lines.append(f"        return _array(({', '.join(ds)}{',' if layout.n else ''}))")
    args = writer.args.signature(*(f"p{leaf}" for leaf in writer.calls))
    source = (f"def _make({', '.join(args)}):\n    def rhs(t, x):\n" + "\n".join(writer.lines)
              + "\n    return rhs\n")
    return Generated(source, writer.namespace, writer.args, writer.calls)
