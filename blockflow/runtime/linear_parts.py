"""The affine structure of a leaf, read off its trace: the fused plan's matrices.

A block whose traced outputs and derivative are affine in its states and
inputs (:func:`blockflow.compiler.affine.affine`),

    y_o = C_o x + sum_k D_(o,k) u_k + y0_o,     x' = A x + sum_k B_k u_k + x_const,

is folded into the fused plan's matrix products. The entries that exist are
the structural ones -- a coefficient the trace computes, whatever its value --
so the sparsity depends only on the block's structure, and new parameter
values refill the coefficients (:meth:`LinearParts.coefficients`) without a
rebuild. A coefficient is a node of the parameters; it is evaluated with
:func:`blockflow.compiler.graph.evaluate`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

import blockflow.compiler.graph as graph

from ..compiler.affine import affine


@dataclass(frozen=True, eq=False)
class LinearParts:
    """A leaf's structural entries, in one fixed order.

    ``groups`` holds ``((kind, key), rows, cols, nodes)`` in the order
    ``("C", port)``, ``("y0", port)``, ``("D", (port, input))`` for each output
    port, then ``("A", None)``, ``("B", input)``, ``("x_const", None)``; within
    a group the entries are row-major. ``y0`` and ``x_const`` have column 0.
    ``has_A`` is True when the block's derivative is part of the form (it has
    continuous states).
    """

    groups: tuple
    has_A: bool

    @property
    def size(self) -> int:
        """The number of entries (of coefficients)."""
        return sum(len(nodes) for *_, nodes in self.groups)

    def coefficients(self, p: Mapping[str, np.ndarray]) -> np.ndarray:
        """The entries' values for parameters ``p`` (unbatched), in group order."""
        nodes = [n for *_, group in self.groups for n in group]
        if not nodes:
            return np.zeros(0)
        flat = {name: np.ravel(value) for name, value in p.items()}
        values = graph.evaluate(nodes, lambda leaf: flat[leaf[1]][leaf[2]])
        return np.array(values, dtype=float)


_UNKNOWN = object()


def linear_parts(block, trace) -> LinearParts | None:
    """The :class:`LinearParts` of ``block`` from its ``trace``, or None when the
    block is not affine in its states and inputs (or is hybrid, or does not trace).

    """
    if block.is_hybrid or trace.outputs is None or (block.n_continuous and trace.deriv is None):
        return None
    # Kept with the trace: blocks of one structure share the trace, and so its parts.
    found = trace.__dict__.get("_linear_parts", _UNKNOWN)
    if found is _UNKNOWN:
        found = _build(block, trace)
        object.__setattr__(trace, "_linear_parts", found)
    return found


def _build(block, trace) -> LinearParts | None:
    ports = list(block.outputs)
    rows_of = [trace.outputs[port] for port in ports]
    nodes = [n for rows in rows_of for n in rows] + list(trace.deriv if block.n_continuous else ())
    form = affine(nodes)
    if form is None:
        return None
    inputs = list(block.inputs)
    groups, start = [], 0
    for port, rows in zip(ports, rows_of, strict=True):
        terms, offsets = form.terms[start:start + len(rows)], form.offset[start:start + len(rows)]
        start += len(rows)
        groups += _group(("C", port), terms, lambda leaf: leaf[0] == "x")
        groups += _offset(("y0", port), offsets)
        for k in inputs:
            groups += _group(("D", (port, k)), terms, lambda leaf, k=k: leaf[0] == "u" and leaf[1] == k)
    if block.n_continuous:
        terms, offsets = form.terms[start:], form.offset[start:]
        groups += _group(("A", None), terms, lambda leaf: leaf[0] == "x")
        for k in inputs:
            groups += _group(("B", k), terms, lambda leaf, k=k: leaf[0] == "u" and leaf[1] == k)
        groups += _offset(("x_const", None), offsets)
    return LinearParts(tuple(groups), bool(block.n_continuous))


def _group(key, terms, belongs) -> list:
    """One group's entries ``(row, column of the leaf)`` with their coefficient nodes, row-major."""
    entries = sorted((r, leaf[-1], node) for r, row in enumerate(terms) for leaf, node in row.items()
                     if belongs(leaf))
    if not entries:
        return []
    r, c, nodes = zip(*entries, strict=True)
    return [(key, np.array(r, dtype=int), np.array(c, dtype=int), tuple(nodes))]


def _offset(key, offsets) -> list:
    entries = [(r, node) for r, node in enumerate(offsets) if not (node.op == "const" and node.value == 0.0)]
    if not entries:
        return []
    r, nodes = zip(*entries, strict=True)
    return [(key, np.array(r, dtype=int), np.zeros(len(r), dtype=int), tuple(nodes))]
