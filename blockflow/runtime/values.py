"""Parameter values as runtime data: what of a compiled system changes with ``params``.

A :class:`~blockflow.System` is structure (the plan, the fused matrices'
sparsity, the generated code) plus values. The values live here, per leaf
block: its parameters ``p``, its linear or scalar form for those
parameters, the form's *pattern* (which entries are zero, one, minus one or
another number; which expressions) and its *values vector* (the nonzero
coefficients of a linear form, the parameters of a scalar form).

Backends are built for a pattern and read the values vector when they are
bound to a system, so a parameter change that keeps every pattern
(the usual case: a gain, a time constant, an adaptation rate) refills one
vector and rebuilds nothing. :meth:`LeafValues.changed` recomputes only the
leaves whose parameters changed.
"""

from __future__ import annotations

import numpy as np

from ..model import forms

#: Entry classes of a linear form's pattern: code writes 1 and -1 as such.
_ZERO, _ONE, _MINUS_ONE, _OTHER = 0, 1, 2, 3


def _classes(m: np.ndarray) -> np.ndarray:
    out = np.full(m.shape, _OTHER, dtype=np.int8)
    out[m == 0] = _ZERO
    out[m == 1] = _ONE
    out[m == -1] = _MINUS_ONE
    return out


class LeafValues:
    """Per-leaf parameters, forms, patterns and values vectors of one system.

    Parameters
    ----------
    leaves : sequence of (path, Block)
    params : list of dict
        Each leaf's ``p``.
    forms_at : list of (linear, scalar) or None
        Forms already known (from the compile's form check); None entries
        are computed on first use.
    """

    def __init__(self, leaves, params: list, forms_at: list | None = None) -> None:
        self.leaves = leaves
        self.params = params
        n = len(leaves)
        self._forms = list(forms_at) if forms_at is not None else [None] * n
        self._patterns: list = [None] * n
        self._code_patterns: list = [None] * n
        self._values: list = [None] * n
        self._parts: list = [None] * n

    def changed(self, params: list, leaves: set[int]) -> LeafValues:
        """A copy for new parameters ``params``, where only ``leaves`` differ."""
        new = LeafValues.__new__(LeafValues)
        new.leaves, new.params = self.leaves, params
        new._forms, new._patterns, new._code_patterns = list(self._forms), list(self._patterns), list(
            self._code_patterns)
        new._values, new._parts = list(self._values), list(self._parts)
        for i in leaves:
            new._forms[i] = new._patterns[i] = new._code_patterns[i] = new._values[i] = new._parts[i] = None
        return new

    # -- forms --------------------------------------------------------------
    def forms(self, i: int) -> tuple:
        """``(linear, scalar)`` of leaf ``i`` (scalar only where linear is None)."""
        found = self._forms[i]
        if found is None:
            path, block = self.leaves[i]
            found = self._forms[i] = forms.check(path, block, self.params[i])
        return found

    def linear(self, i: int):
        return self.forms(i)[0]

    def scalar(self, i: int):
        return self.forms(i)[1]

    def linear_parts(self, i: int) -> list:
        """The linear form's matrices (:func:`~blockflow.model.forms.linear_parts`), [] if not linear."""
        found = self._parts[i]
        if found is None:
            linear = self.linear(i)
            found = self._parts[i] = forms.linear_parts(self.leaves[i][1], linear) if linear is not None else []
        return found

    # -- patterns and values ------------------------------------------------
    def pattern(self, i: int) -> tuple:
        """What the fused plan built for leaf ``i`` depends on, other than values:
        which entries of its linear form are not zero (or which expressions)."""
        found = self._patterns[i]
        if found is None:
            found = self._patterns[i] = self._pattern(i, lambda m: np.packbits(m != 0).tobytes())
        return found

    def code_pattern(self, i: int) -> tuple:
        """What generated code for leaf ``i`` depends on: its :meth:`pattern`
        and which coefficients are exactly 1 or -1 (written in as such)."""
        found = self._code_patterns[i]
        if found is None:
            found = self._code_patterns[i] = self._pattern(i, lambda m: _classes(m).tobytes())
        return found

    def _pattern(self, i: int, entries) -> tuple:
        linear, scalar = self.forms(i)
        if linear is not None:
            return "linear", tuple((key, m.shape, entries(m)) for key, m in self.linear_parts(i))
        if scalar is not None:
            names = tuple(scalar.names)           # keys only: the objects are bound as values
            return ("scalar", tuple((k, tuple(v)) for k, v in scalar.outputs.items()), tuple(scalar.derivs), names,
                    tuple((k, np.shape(v)) for k, v in self.params[i].items()))
        return ("call",)

    def values(self, i: int) -> np.ndarray:
        """Leaf ``i``'s values vector: the nonzero entries of its linear form's
        parts in order (row-major), or its parameters flattened, in declaration order."""
        found = self._values[i]
        if found is None:
            if self.linear(i) is not None:
                chunks = [m[m != 0] for _, m in self.linear_parts(i)]
            elif self.scalar(i) is not None:
                chunks = [np.ravel(v).astype(float) for v in self.params[i].values()]
            else:
                chunks = []
            found = self._values[i] = np.concatenate(chunks) if chunks else np.zeros(0)
        return found

    def key(self, code: bool = False) -> tuple:
        """The pattern of the whole system (every leaf's :meth:`pattern`, or :meth:`code_pattern`)."""
        of = self.code_pattern if code else self.pattern
        return tuple(of(i) for i in range(len(self.leaves)))


def offsets(values: LeafValues) -> np.ndarray:
    """Start of each leaf's values vector in the system's one vector ``k`` (and its length last)."""
    sizes = [values.values(i).size for i in range(len(values.leaves))]
    return np.concatenate([[0], np.cumsum(sizes)]).astype(int)


def vector(values: LeafValues) -> np.ndarray:
    """The system's values vector ``k``: every leaf's, concatenated."""
    parts = [values.values(i) for i in range(len(values.leaves))]
    return np.concatenate(parts) if parts else np.zeros(0)
