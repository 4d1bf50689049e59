"""Parameters as the arguments of code written for a structure: each system binds its own values.

Code written from traced graphs (the fused plan's sources, :mod:`.fused`)
depends only on the diagram's structure: parameters are symbols in the
traces, so they are the arguments ``k<j>`` of a factory (``j`` the place of
the element in the system's parameter vector, see :class:`ParamArguments`),
and each system binds its own values to it: a parameter change writes no code.
"""

from __future__ import annotations

from .values import param_offsets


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
