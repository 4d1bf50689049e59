"""Outputs that are affine in some leaves: ``y = M v + c`` read off an expression graph.

:func:`affine` decomposes every output node of a traced hook into
coefficients and an offset, ``y_i = sum_j terms[i][v_j] * v_j + offset[i]``,
where the ``v_j`` are the leaves of the *variable* kinds (by default the
states ``("x", i)`` and the inputs ``("u", port, i)``) and every
coefficient and offset is itself a node that reads only *fixed* leaves (by
default the parameters ``("p", name, i)``) and constants. A linear block
(a gain, a state space, a sum) traced once thus gives its matrices as
functions of its parameters, for every parameter value.

The rules, applied to every node once (memo on the node), in topological
order; ``T(n)`` is the decomposition of node ``n``, ``(terms, offset)``:

* a node that reads no variable leaf (structurally) is an offset:
  ``T(n) = ({}, n)``, the node itself, so an offset computes exactly what
  the original expression computes;
* a variable leaf ``v``: ``T(v) = ({v: 1}, 0)``;
* ``a + b``, ``a - b``: the terms merge (``c_a + c_b``, ``c_a - c_b``, a
  term of one side alone kept, negated for ``- b``), the offsets add;
  ``-a`` negates both, ``+a`` is ``a``;
* ``a * b`` with ``b`` free of variables: every coefficient and the
  offset are multiplied by ``b`` on the same side (``c_a * b``); likewise
  ``a * b`` with ``a`` free (``a * c_b``), and ``a / b`` with ``b`` free
  (``c_a / b``). So a coefficient is the product of the factors in the
  order they appear in the expression: ``k1 * (k2 * x)`` has the
  coefficient ``k1 * k2``, and ``x / k`` the coefficient ``1 / k`` (so
  ``M v`` may differ from ``x / k`` in the last bit);
* ``where(c, a, b)`` with ``c`` free of variables: coefficients and
  offsets selected, ``where(c, c_a, c_b)`` (a side without the term
  counts 0);
* anything else that reads a variable (a comparison, a ``where`` whose
  condition reads one, a math function, an opaque call, a product or a
  quotient of two variable expressions) -- and any node that reads a leaf
  of neither kind (``t`` when ``"t"`` is not a variable) -- is not
  affine: :func:`affine` returns None.

The algebra is exact, not floating point: ``x - x`` has no ``x`` term (a
coefficient that folds to the constant 0 is dropped, so the dict holds the
exact sparsity) although ``inf - inf`` is NaN. Where the block's own
computation and a matrix product can agree (``y = C x + D u``: every
coefficient a single entry of ``C`` or ``D``), they do: the coefficient is
that entry's node, not a rounded combination of it.

:func:`affine_values` evaluates a decomposition at parameter values into a
dense matrix and an offset vector.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

import blockflow.compiler.graph as graph

from ..errors import GraphError
from .graph import Node

_ZERO = graph.const(0.0)
_ONE = graph.const(1.0)


@dataclass(frozen=True)
class Affine:
    """Outputs as ``y_i = sum_j terms[i][v_j] * v_j + offset[i]`` (see the module docstring).

    Attributes
    ----------
    terms : list of dict of tuple to Node
        Per output: variable leaf name -> coefficient node (a node of fixed
        leaves and constants). Structural zeros are absent.
    offset : list of Node
        Per output: the offset node (fixed leaves and constants only).
    """

    terms: list[dict[tuple, Node]]
    offset: list[Node]

    def columns(self) -> list[tuple]:
        """The variable leaves with a coefficient in some output, in first-seen order."""
        seen: dict[tuple, None] = {}
        for row in self.terms:
            seen.update(dict.fromkeys(row))
        return list(seen)


def _check_outputs(outputs, where: str) -> list[Node]:
    out = list(outputs)
    for i, n in enumerate(out):
        if not isinstance(n, Node):
            raise GraphError(f"{where}: outputs[{i}] is {type(n).__name__} {n!r}, expected a graph Node "
                             "(build graphs with graph.sym/const/apply/call)", where=where)
    return out


def _check_kinds(kinds, where: str) -> frozenset:
    if isinstance(kinds, str) or not all(isinstance(k, str) for k in kinds):
        raise GraphError(f"{where}: got {kinds!r}, expected a sequence of leaf kinds such as "
                         "(\"x\", \"u\")", where=where)
    return frozenset(kinds)


def affine(outputs: Sequence[Node], variables: Sequence[str] = ("x", "u"), *,
           fixed: Sequence[str] = ("p",)) -> Affine | None:
    """The decomposition of ``outputs`` as affine functions of the leaves of kinds ``variables``.

    Parameters
    ----------
    outputs : sequence of Node
        The output nodes (a traced hook's, flattened).
    variables : sequence of str
        The leaf kinds (first element of a leaf's name) the outputs must be
        affine in: ``("x", "u")`` by default; add ``"t"`` to allow time.
    fixed : sequence of str
        The leaf kinds a coefficient or offset may read (default the
        parameters, ``("p",)``). A leaf of any other kind makes its
        output not affine.

    Returns
    -------
    Affine or None
        The coefficients and offsets (rules in the module docstring), or
        None when some output is not affine in the variables.

    Raises
    ------
    GraphError
        An output that is not a node, kinds that are not strings, or a kind
        both variable and fixed.
    """
    outputs = _check_outputs(outputs, "affine(outputs=...)")
    var = _check_kinds(variables, "affine(variables=...)")
    fix = _check_kinds(fixed, "affine(fixed=...)")
    if var & fix:
        raise GraphError(f"affine: leaf kinds {sorted(var & fix)} are both variable and fixed; "
                         "give each kind to one of variables= and fixed=", where="affine(fixed=...)")
    memo: dict[int, tuple[dict, Node] | None] = {}
    free: dict[int, bool] = {}
    for node in graph.order(outputs):
        free[id(node)] = _is_free(node, free, var, fix)
        memo[id(node)] = _decompose(node, memo, free, var, fix)
    found = [memo[id(n)] for n in outputs]
    if any(f is None for f in found):
        return None
    return Affine(terms=[f[0] for f in found], offset=[_ZERO if f[1] is None else f[1] for f in found])


def _is_free(node: Node, free: dict, var: frozenset, fix: frozenset) -> bool | None:
    """True: reads fixed leaves and constants only; False: reads a variable; None: reads a leaf of
    neither kind (nothing above it is affine)."""
    if node.op == "const":
        return True
    if node.op == "sym":
        kind = node.value[0]
        return True if kind in fix else (False if kind in var else None)
    states = [free[id(a)] for a in node.args]
    if any(s is None for s in states):
        return None
    return all(states)


def _decompose(node: Node, memo: dict, free: dict, var: frozenset, fix: frozenset):
    state = free[id(node)]
    if state is None:
        return None
    if state:
        return {}, node
    if node.op == "sym":
        return {node.value: _ONE}, None          # None: no offset (an algebraic zero, not a computed 0.0)
    parts = [memo[id(a)] for a in node.args]
    if any(p is None for p in parts):
        return None
    op = node.op
    if op in ("add", "subtract"):
        return _combine(op, parts[0], parts[1])
    if op in ("negative", "positive"):
        terms, off = parts[0]
        return ({v: graph.apply(op, c) for v, c in terms.items()}, None if off is None else graph.apply(op, off))
    if op == "multiply":
        a, b = node.args
        if free[id(b)]:
            return _scale(parts[0], lambda c: graph.apply("multiply", c, b))
        if free[id(a)]:
            return _scale(parts[1], lambda c: graph.apply("multiply", a, c))
        return None
    if op == "divide" and free[id(node.args[1])]:
        b = node.args[1]
        return _scale(parts[0], lambda c: graph.apply("divide", c, b))
    if op == "where" and free[id(node.args[0])]:
        cond = node.args[0]
        (ta, oa), (tb, ob) = parts[1], parts[2]
        terms = {v: graph.apply("where", cond, ta.get(v, _ZERO), tb.get(v, _ZERO)) for v in {**ta, **tb}}
        off = None if oa is None and ob is None else graph.apply("where", cond, _ZERO if oa is None else oa,
                                                                  _ZERO if ob is None else ob)
        return _drop_zeros(terms), off
    return None


def _combine(op: str, a, b):
    (ta, oa), (tb, ob) = a, b
    terms = dict(ta)
    for v, c in tb.items():
        terms[v] = graph.apply(op, terms[v], c) if v in terms else (
            c if op == "add" else graph.apply("negative", c))
    if ob is None:
        off = oa
    elif oa is None:
        off = ob if op == "add" else graph.apply("negative", ob)
    else:
        off = graph.apply(op, oa, ob)
    return _drop_zeros(terms), off


def _scale(part, times):
    terms, off = part
    return _drop_zeros({v: times(c) for v, c in terms.items()}), None if off is None else times(off)


def _drop_zeros(terms: dict) -> dict:
    # An exactly cancelled or zero-scaled coefficient is a structural zero (exact sparsity).
    return {v: c for v, c in terms.items() if not (c.op == "const" and c.value == 0.0)}


def affine_values(a: Affine, p_values: Mapping[tuple, object], columns: Sequence[tuple] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The dense matrix and offset of ``a`` at parameter values: ``y = M @ v + c``.

    Parameters
    ----------
    a : Affine
        A decomposition from :func:`affine`.
    p_values : mapping of tuple to float or ndarray
        The value of every fixed leaf the coefficients read, by leaf name
        (``("p", "k", 0)``); values may carry one batch shape ``B`` (or
        shapes that broadcast to it).
    columns : sequence of tuple, optional
        The variable leaves, in the order of the matrix's columns. Every
        leaf with a coefficient must be among them (a column no output
        reads is zeros). Default: :meth:`Affine.columns`.

    Returns
    -------
    M : ndarray
        ``(len(a.offset), len(columns)) + B``, float64: ``M[i, j]`` the
        value of ``a.terms[i][columns[j]]`` (0 where absent).
    c : ndarray
        ``(len(a.offset),) + B``: the offsets.

    Raises
    ------
    GraphError
        A coefficient's leaf missing from ``columns``, a repeated column, or
        a leaf value missing from ``p_values``.
    """
    columns = a.columns() if columns is None else list(columns)
    where = "affine_values(columns=...)"
    index = {v: j for j, v in enumerate(columns)}
    if len(index) != len(columns):
        raise GraphError(f"{where}: columns repeat a leaf ({columns!r}); give each variable leaf once",
                         where=where)
    missing = [v for v in a.columns() if v not in index]
    if missing:
        raise GraphError(f"{where}: the leaves {missing!r} have coefficients but are not columns; "
                         f"add them (a.columns() lists every leaf with a coefficient)", where=where)
    cells = [(i, index[v], c) for i, row in enumerate(a.terms) for v, c in row.items()]
    nodes = [c for _, _, c in cells] + list(a.offset)

    def get(name):
        try:
            return p_values[name]
        except KeyError:
            raise GraphError(f"affine_values(p_values=...): no value for the leaf {name!r}; give every "
                             "parameter leaf the coefficients read", where="affine_values(p_values=...)") from None

    values = [np.asarray(v, dtype=float) for v in graph.evaluate(nodes, get)]
    batch = np.broadcast_shapes(*(v.shape for v in values)) if values else ()
    M = np.zeros((len(a.offset), len(columns)) + batch)
    for (i, j, _), v in zip(cells, values, strict=False):
        M[i, j] = v
    c = np.empty((len(a.offset),) + batch)
    for i, v in enumerate(values[len(cells):]):
        c[i] = v
    return M, c
