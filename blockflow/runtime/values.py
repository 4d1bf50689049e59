"""Parameter values as runtime data, over the structure the leaves' traces give.

A :class:`~blockflow.System` is structure (the plan, every leaf's trace, the
fused matrices' sparsity, the generated code) plus values. Structure comes
from the traces (:mod:`blockflow.compiler.tracer`), where parameters are
symbols, so it never depends on a parameter's value; the values live here,
per leaf:

* its parameters ``p``;
* its :class:`~blockflow.runtime.linear_parts.LinearParts` (when its traced
  outputs and derivative are affine and its parameters carry no batch axis)
  and their *coefficients* at ``p``, read by the fused plan;
* its *parameter vector* (``p`` flattened, in declaration order), read by
  generated code.

A parameter change refills vectors and rebuilds nothing, unless it adds or
removes a batch axis (which decides whether a leaf is folded into the
fused matrices). :meth:`LeafValues.changed` recomputes only the leaves
whose parameters changed.
"""

from __future__ import annotations

import numpy as np

import blockflow.compiler.graph as graph

from ..errors import FormError
from .linear_parts import linear_parts


def check_reads(path: str, block, trace) -> None:
    """Refuse a traced output that reads an input its port does not list in ``depends_on``.

    The schedule evaluates such an output before the input's source may be
    known, so it would read a stale value.

    Raises
    ------
    FormError
        Naming the block, the output port and the input.
    """
    if trace.outputs is None:
        return
    for port, nodes in trace.outputs.items():
        read = {leaf[1] for leaf in graph.leaves(nodes) if leaf[0] == "u"}
        extra = sorted(read - set(block.outputs[port].depends_on))
        if extra:
            raise FormError(f"block '{path}' ({type(block).__name__}): its output {port!r} reads input "
                            f"{extra[0]!r}, which {port!r} does not list in depends_on; add it there (the "
                            "schedule would give the output a stale value of the input)", block=path, port=port)


class LeafValues:
    """Per-leaf parameters, traces, linear parts and vectors of one system.

    Parameters
    ----------
    leaves : sequence of (path, Block)
    params : list of dict
        Each leaf's ``p``.
    traces : list of BlockTrace
        Each leaf's trace (structure: shared by every system of one compile).
    """

    def __init__(self, leaves, params: list, traces: list) -> None:
        self.leaves, self.params, self.traces = leaves, params, traces
        n = len(leaves)
        self._linear: list = [None] * n
        self._coefficients: list = [None] * n
        self._vectors: list = [None] * n
        self._key: tuple | None = None

    def changed(self, params: list, leaves: set[int]) -> LeafValues:
        """A copy for new parameters ``params``, where only ``leaves`` differ."""
        new = LeafValues.__new__(LeafValues)
        new.leaves, new.params, new.traces = self.leaves, params, self.traces
        new._linear, new._coefficients, new._vectors = list(self._linear), list(self._coefficients), list(
            self._vectors)
        for i in leaves:
            new._linear[i] = new._coefficients[i] = new._vectors[i] = None
        new._key = None
        return new

    def share_pattern(self, old: LeafValues) -> None:
        """Take ``old``'s :meth:`key`: for a copy made by :meth:`changed` whose changed leaves kept their
        patterns (the caller checked), so the pattern of the whole is computed once per compile."""
        self._key = old._key

    def trace(self, i: int):
        """Leaf ``i``'s :class:`~blockflow.compiler.tracer.BlockTrace`."""
        return self.traces[i]

    def batched(self, i: int) -> bool:
        """Whether some parameter of leaf ``i`` carries a batch axis."""
        block = self.leaves[i][1]
        return any(np.ndim(self.params[i][name]) > prm.default.ndim for name, prm in block.params.items())

    def linear(self, i: int):
        """Leaf ``i``'s :class:`~blockflow.runtime.linear_parts.LinearParts`, or None (not affine,
        hybrid, not traced, or batched parameters: the fused matrices hold one value per entry)."""
        found = self._linear[i]
        if found is None:
            parts = None if self.batched(i) else linear_parts(self.leaves[i][1], self.traces[i])
            found = self._linear[i] = parts if parts is not None else False
        return found or None

    def values(self, i: int) -> np.ndarray:
        """Leaf ``i``'s coefficients (its linear parts' entries at its parameters), empty if not linear."""
        found = self._coefficients[i]
        if found is None:
            parts = self.linear(i)
            found = self._coefficients[i] = parts.coefficients(self.params[i]) if parts is not None else np.zeros(0)
        return found

    def param_vector(self, i: int) -> np.ndarray:
        """Leaf ``i``'s parameters flattened, in declaration order (unbatched)."""
        found = self._vectors[i]
        if found is None:
            chunks = [np.ravel(v).astype(float) for v in self.params[i].values()]
            found = self._vectors[i] = np.concatenate(chunks) if chunks else np.zeros(0)
        return found

    def pattern(self, i: int) -> tuple:
        """What the structures built for leaf ``i`` depend on: its trace's structure and whether it is
        folded into the fused matrices (which a batch axis of a parameter decides)."""
        return self.traces[i].key, self.linear(i) is not None

    def key(self) -> Pattern:
        """The pattern of the whole system (every leaf's :meth:`pattern`), a dictionary key."""
        if self._key is None:
            self._key = Pattern(tuple(self.pattern(i) for i in range(len(self.leaves))))
        return self._key


class Pattern:
    """A system's pattern as a dictionary key hashed once: the systems derived from one compile share
    the object (:meth:`LeafValues.changed`), so finding their structures costs no hash of a tuple
    with an entry per block."""

    __slots__ = ("items", "_hash")

    def __init__(self, items: tuple) -> None:
        self.items, self._hash = items, hash(items)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:
        return self is other or (isinstance(other, Pattern) and self._hash == other._hash
                                 and self.items == other.items)


def param_offsets(block, p) -> dict[str, int]:
    """Where each parameter of ``block`` starts in its parameter vector (see :meth:`LeafValues.param_vector`)."""
    out, start = {}, 0
    for name in block.params:
        out[name] = start
        start += int(np.size(p[name]))
    return out


def offsets(values: LeafValues) -> np.ndarray:
    """Start of each leaf's coefficients in the system's one vector ``k`` (and its length last)."""
    sizes = [values.values(i).size for i in range(len(values.leaves))]
    return np.concatenate([[0], np.cumsum(sizes)]).astype(int)


def vector(values: LeafValues) -> np.ndarray:
    """The system's coefficient vector ``k``: every leaf's, concatenated."""
    parts = [values.values(i) for i in range(len(values.leaves))]
    return np.concatenate(parts) if parts else np.zeros(0)
