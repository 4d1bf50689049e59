"""The fused evaluation plan: linear blocks folded into matrix products.

Blocks whose traced math is affine (:mod:`~blockflow.runtime.linear_parts`) are gathered
into *segments*: runs of linear blocks evaluated together as

    sig[rows] = Mx @ x + Ms @ sig + c,

where ``sig`` is one buffer holding every output port (so a nonlinear
block's inputs are views into it). Inside a segment a block may read an
output of another member: with ``L`` that coupling (strictly lower
triangular in the members' order), the members' equations
``y = Cx + Ly + D sig + y0`` give ``Mx = T C``, ``Ms = T D``, ``c = T y0``
with ``T = (I - L)^-1 = (I + L)(I + L^2)(I + L^4)...``. All linear
derivatives are one more product, ``dx = A x + B sig + b``; only nonlinear
blocks are Python calls. The numbers equal the plain
:class:`~blockflow.runtime.plan.EvaluationPlan`'s to rounding.

:class:`FusedStructure` is what depends only on the structure of the traces
(which entries exist, which blocks are linear) and is built once;
:meth:`FusedStructure.bind` makes the :class:`FusedPlan` of one system by
scattering its values vector into the matrices, so a parameter change
costs a few array operations, not a rebuild.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp

import blockflow.compiler.graph as graph

from ..errors import BlockflowError
from .backend import checked_again
from .plan import EvaluationPlan, OutputStep

#: Matrices with more elements than this are kept sparse.
DENSE_LIMIT = 4096


def _matrix(m):
    m = sp.csr_matrix(m)
    return m.toarray() if m.shape[0] * m.shape[1] <= DENSE_LIMIT else m


class _Slot:
    """One matrix (or vector) whose entries come from positions of the values vector ``k``.

    Entries that fall on one place are summed (two inputs of a block wired
    to one signal).
    """

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.rows: list = []
        self.cols: list = []
        self.k: list = []

    def add(self, rows, cols, k) -> None:
        self.rows.append(np.asarray(rows, dtype=int))
        self.cols.append(np.asarray(cols, dtype=int))
        self.k.append(np.asarray(k, dtype=int))

    def freeze(self) -> None:
        cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0, dtype=int)  # noqa: E731
        rows, cols, self._k = cat(self.rows), cat(self.cols), cat(self.k)
        del self.rows, self.cols, self.k
        self.nnz = self._k.size
        self.dense = self.shape[0] * self.shape[1] <= DENSE_LIMIT
        flat = rows * self.shape[1] + cols
        if self.dense:
            self._where = flat
            return
        keys, self._where = np.unique(flat, return_inverse=True)
        self._indices = (keys % self.shape[1]).astype(np.int32)
        self._indptr = np.searchsorted(keys // self.shape[1], np.arange(self.shape[0] + 1)).astype(np.int32)
        self._n = keys.size

    def columns(self) -> np.ndarray:
        """The columns that have entries."""
        return self._indices if not self.dense else np.unique(self._where % self.shape[1])

    def value(self, k: np.ndarray):
        """The matrix for values ``k`` (dense when small, CSR else), None when it has no entries."""
        if not self.nnz:
            return None
        if self.dense:
            size = self.shape[0] * self.shape[1]
            return np.bincount(self._where, weights=k[self._k], minlength=size).reshape(self.shape)
        data = np.bincount(self._where, weights=k[self._k], minlength=self._n)
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self.shape)


class _Segment:
    """The matrices of one segment: rows ``target`` of the buffer, slots for ``C``, ``D`` (from
    outside the segment), ``y0`` and the coupling ``L`` (rows and columns local to the segment)."""

    def __init__(self, rows: np.ndarray, n: int, total: int) -> None:
        contiguous = np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size))
        # Rows as a slice where they are contiguous, which is the usual case.
        self.target = slice(int(rows[0]), int(rows[0] + rows.size)) if contiguous else rows
        self.local = {int(r): i for i, r in enumerate(rows)}
        size = rows.size
        self.C, self.D, self.y0, self.L = _Slot((size, n)), _Slot((size, total)), _Slot((size, 1)), _Slot((size, size))

    def freeze(self) -> None:
        for slot in (self.C, self.D, self.y0, self.L):
            slot.freeze()

    def matrices(self, k: np.ndarray):
        """``(target, Mx, Ms, c)`` for values ``k``."""
        mx, ms = self.C.value(k), self.D.value(k)
        c = self.y0.value(k)
        c = None if c is None else np.asarray(c.toarray() if sp.issparse(c) else c).reshape(-1)
        if self.L.nnz:
            t = _inverse_of_unit_lower(self.L.value(k))
            mx = None if mx is None else _matrix(t @ sp.csr_matrix(mx))
            ms = None if ms is None else _matrix(t @ sp.csr_matrix(ms))
            c = None if c is None else t @ c
        if c is not None and not np.any(c):
            c = None
        return self.target, mx, ms, c


def _stack(blocks, rows: int, cols: int) -> sp.csr_matrix:
    """Row blocks ``(row indices, matrix)`` placed into one ``rows x cols`` matrix."""
    if not blocks:
        return sp.csr_matrix((rows, cols))
    parts = [(where, m.tocoo()) for where, m in blocks]
    r = np.concatenate([where[m.row] for where, m in parts])
    c = np.concatenate([m.col for _, m in parts])
    v = np.concatenate([m.data for _, m in parts])
    return sp.csr_matrix((v, (r, c)), shape=(rows, cols))


def _add(a, b):
    return a if b is None else a + b


def _inverse_of_unit_lower(lower) -> sp.csr_matrix:
    """``(I - L)^-1`` for a nilpotent ``L``, as ``(I + L)(I + L^2)(I + L^4)...``."""
    power = sp.csr_matrix(lower)
    eye = sp.identity(power.shape[0], format="csr")
    out = eye + power
    power = power @ power
    for _ in range(power.shape[0].bit_length()):      # L^(2^k) = 0 once 2^k exceeds the longest chain
        if not power.nnz:
            return out.tocsr()
        out = out @ (eye + power)
        power = power @ power
    # Only a coupling through a later member (a form reading an input not in depends_on) gets here,
    # and the compile-time form check refuses that.
    raise BlockflowError("internal: a segment's coupling is not acyclic")


class FusedStructure:
    """What of a fused plan depends only on the pattern: segments, calls and
    where each value of ``k`` goes. Built from a plain plan, the leaves'
    :class:`~blockflow.runtime.values.LeafValues` and their offsets in ``k``."""

    def __init__(self, base: EvaluationPlan, leaves, wires, layout, signal_index, values, offsets) -> None:
        self.base, self.leaves, self.layout, self.leaf_offsets = base, leaves, layout, offsets
        self.n = n = layout.n
        widths = {f"{path}.{port}": out.width for path, block in leaves for port, out in block.outputs.items()}
        self.offsets, total = {}, 0
        for name in signal_index:         # the buffer: every output port's elements, in signal-index order
            self.offsets[name] = slice(total, total + widths[name])
            total += widths[name]
        self.n_buffer = total
        self.slices = [self.offsets[name] for name in signal_index]
        self.src = {(path, port): ".".join(wires[(path, port)]) for path, block in leaves for port in block.inputs}
        linear = [values.linear(i) is not None for i in range(len(leaves))]
        self.items = self._schedule(linear)
        self.A, self.B, self.b = _Slot((n, n)), _Slot((n, total)), _Slot((n, 1))
        self._place_entries(values, offsets)
        calls = [replace(step, fills=self._buffer_fills(step.leaf)) for step in base.deriv_steps
                 if not (linear[step.leaf] and values.linear(step.leaf).has_A)]
        self.deriv_calls = tuple(calls)
        self.noise_calls = tuple(replace(step, fills=self._buffer_fills(step.leaf)) for step in base.noise_steps)
        self.sources = None

    def call_columns(self):
        """The buffer rows that calls write, when every call reads only what
        calls wrote (then the diagram collapses to one affine map); else None."""
        if not hasattr(self, "_call_columns"):
            rows: set[int] = set()
            found = None
            for kind, item in self.items:
                if kind == "call":
                    if any(not set(range(sl.start, sl.stop)) <= rows for _, sl in item.fills):
                        break
                    for _, sl, _ in item.stores:
                        rows.update(range(sl.start, sl.stop))
            else:
                found = np.array(sorted(rows), dtype=int)
            self._call_columns = found
        return self._call_columns

    def call_selection(self) -> sp.csr_matrix:
        """The buffer rows the calls write, as a ``(buffer, calls)`` selection matrix."""
        if not hasattr(self, "_call_selection"):
            cols = self.call_columns()
            self._call_selection = sp.csr_matrix((np.ones(cols.size), (cols, np.arange(cols.size))),
                                                 shape=(self.n_buffer, cols.size))
        return self._call_selection

    def reads_linear(self) -> list[bool]:
        """For each item: whether a segment reads buffer rows that linear blocks write."""
        if not hasattr(self, "_reads_linear"):
            linear_rows = np.zeros(self.n_buffer, dtype=bool)
            for kind, item in self.items:
                if kind == "linear":
                    linear_rows[item.target] = True
            self._reads_linear = [kind == "linear" and bool(np.any(linear_rows[item.D.columns()]))
                                  for kind, item in self.items]
        return self._reads_linear

    def _buffer_fills(self, leaf: int) -> tuple:
        path, block = self.leaves[leaf]
        return tuple((p, self.offsets[self.src[(path, p)]]) for p in block.inputs)

    def _schedule(self, linear: list[bool]) -> list:
        """Items in waves: every linear block that is ready joins the current
        segment before the ready nonlinear blocks are called."""
        leaves = self.leaves
        index = {path: i for i, (path, _) in enumerate(leaves)}
        needs = {}
        for i, (path, block) in enumerate(leaves):
            if block.outputs:
                reads = set().union(*(o.depends_on for o in block.outputs.values()))
                needs[i] = {index[self.src[(path, p)].rsplit(".", 1)[0]] for p in reads}
        done: set[int] = set()
        pending = [i for i in range(len(leaves)) if i in needs]
        items = []
        while pending:
            members, progress = [], True
            while progress:
                progress = False
                for i in list(pending):
                    if linear[i] and needs[i] <= done:
                        members.append(i)
                        done.add(i)
                        pending.remove(i)
                        progress = True
            if members:
                items.append(("linear", members))
            ready = [i for i in pending if not linear[i] and needs[i] <= done]
            if not ready and pending:
                raise BlockflowError("internal: fused schedule stalled")   # the port graph is acyclic
            for i in ready:
                items.append(("call", self._call(i)))
                done.add(i)
                pending.remove(i)
        return items

    def _call(self, i: int) -> OutputStep:
        path, block = self.leaves[i]
        reads = set().union(*(o.depends_on for o in block.outputs.values()))
        fills = tuple((p, self.offsets[self.src[(path, p)]]) for p in block.inputs if p in reads)
        stores = tuple((o, self.offsets[f"{path}.{o}"], out.width) for o, out in block.outputs.items())
        # An output step whose fills and stores are slices of the signal buffer.
        return OutputStep(i, block, self.layout.blocks[path], fills, (), stores)

    def _place_entries(self, values, offsets) -> None:
        """Give every nonzero entry of every linear form its place in a slot."""
        segments = []
        for n_item, (kind, members) in enumerate(self.items):
            if kind != "linear":
                continue
            rows = np.concatenate([np.arange(self.offsets[f"{self.leaves[i][0]}.{p}"].start,
                                             self.offsets[f"{self.leaves[i][0]}.{p}"].stop)
                                   for i in members for p in self.leaves[i][1].outputs])
            segment = _Segment(rows, self.n, self.n_buffer)
            for i in members:
                self._place_leaf(i, values, offsets[i], segment)
            segment.freeze()
            self.items[n_item] = ("linear", segment)
            segments.append(segment)
        for i in range(len(self.leaves)):        # stateful linear blocks of no segment (no outputs)
            if values.linear(i) is not None and not self.leaves[i][1].outputs:
                self._place_leaf(i, values, offsets[i], None)
        for slot in (self.A, self.B, self.b):
            slot.freeze()

    def _place_leaf(self, i: int, values, start: int, segment) -> None:
        path, block = self.leaves[i]
        x0 = self.layout.blocks[path].start
        for (kind, key), r, c, _ in values.linear(i).groups:
            k = np.arange(start, start + r.size)
            start += r.size
            if kind in ("C", "y0", "D"):
                port = key if kind != "D" else key[0]
                rows = np.array([segment.local[self.offsets[f"{path}.{port}"].start + e] for e in r], dtype=int)
                if kind == "C":
                    segment.C.add(rows, x0 + c, k)
                elif kind == "y0":
                    segment.y0.add(rows, c, k)
                else:
                    cols = self.offsets[self.src[(path, key[1])]].start + c
                    inside = np.array([col in segment.local for col in cols], dtype=bool)
                    segment.L.add(rows[inside], [segment.local[col] for col in cols[inside]], k[inside])
                    segment.D.add(rows[~inside], cols[~inside], k[~inside])
            elif kind == "A":
                self.A.add(x0 + r, x0 + c, k)
            elif kind == "B":
                self.B.add(x0 + r, self.offsets[self.src[(path, key)]].start + c, k)
            else:
                self.b.add(x0 + r, c, k)

    def bind(self, k: np.ndarray, values) -> FusedPlan:
        """The fused plan of one system: its values vector ``k`` in the matrices."""
        return FusedPlan(self, k, values)


class FusedPlan(EvaluationPlan):
    """A :class:`FusedStructure` with one system's values; see the module docstring."""

    def __init__(self, structure: FusedStructure, k: np.ndarray, values) -> None:
        base = structure.base
        # The plain plan's steps and names; per_sample is what it learnt about blocks that do not broadcast.
        for name in ("paths", "output_steps", "deriv_steps", "noise_steps", "n_signals", "n_noise", "per_sample"):
            setattr(self, name, getattr(base, name))
        self.structure = structure
        self.n_buffer = structure.n_buffer
        self._slices = structure.slices
        self.items = [(kind, item.matrices(k) if kind == "linear" else item) for kind, item in structure.items]
        n, total = structure.n, structure.n_buffer
        a, b = structure.A.value(k), structure.B.value(k)
        self._A = a if a is not None else _matrix(sp.csr_matrix((n, n)))
        self._B = b if b is not None else _matrix(sp.csr_matrix((n, total)))
        xc = structure.b.value(k)
        self._b = None if xc is None else np.asarray(xc.toarray() if sp.issparse(xc) else xc).reshape(-1)
        self._deriv_calls = structure.deriv_calls
        self._noise_calls = structure.noise_calls
        # A diagram linear throughout is one affine map: dx = J x + k.
        self.jacobian = self._collapse(n, total, values, k) if not self._deriv_calls else None

    # -- building -------------------------------------------------------------
    def _collapse(self, n: int, total: int, values, k):
        """Compose the segments when the only calls are sources (blocks whose
        inputs, if any, come from other calls): then the buffer is
        ``Sx x + Ss z + Sc`` (``z`` the call outputs) and ``dx = J x + G z + k``.

        Returns the constant Jacobian ``J`` (also handed to implicit solvers),
        or None when some call reads a linear signal."""
        cols = self.structure.call_columns()
        if cols is None:
            return None
        self._call_cols = cols
        # Each segment's rows as functions of x, z and 1, substituting what earlier segments computed.
        blocks_x, blocks_z, sc = [], [], np.zeros(total)
        z_of_rows = self.structure.call_selection()
        for (kind, item), reads_linear in zip(self.items, self.structure.reads_linear(), strict=True):
            if kind == "call":
                continue
            target, mx, ms, c = item
            rows = np.arange(total)[target]
            new_x = sp.csr_matrix(mx) if mx is not None else None
            new_z = None
            new_c = np.zeros(rows.size) if c is None else np.asarray(c, dtype=float)
            if ms is not None:
                ms = sp.csr_matrix(ms)
                if blocks_x and reads_linear:            # it reads rows earlier segments computed
                    sx = _stack(blocks_x, total, n)
                    new_x = ms @ sx if new_x is None else new_x + ms @ sx
                new_z = ms @ _add(z_of_rows, _stack(blocks_z, total, cols.size) if blocks_z else None)
                new_c = new_c + ms @ sc
            if new_x is not None:
                blocks_x.append((rows, new_x))
            if new_z is not None:
                blocks_z.append((rows, new_z))
            sc[rows] = new_c
        b = sp.csr_matrix(self._B)
        jac = (sp.csr_matrix(self._A) + b @ _stack(blocks_x, total, n)).tocsr()
        g = b @ _add(z_of_rows, _stack(blocks_z, total, cols.size) if blocks_z else None)
        const = b @ sc + (self._b if self._b is not None else 0.0)
        self._J = jac.toarray() if n * n <= DENSE_LIMIT else jac
        self._k = const if np.any(const) else None
        self._calls = tuple(item for kind, item in self.items if kind == "call")
        self._G = _matrix(g) if g.nnz else None
        self._sources = self._source_function(list(cols), values, k)
        return jac

    def _source_function(self, cols, values, k):
        """For sources whose methods all trace: one function t -> their outputs
        (in the order of ``cols``), for single-sample calls."""
        structure = self.structure
        if not cols:
            return None
        if structure.sources is None:
            structure.sources = _SourceCode.build(self._calls, cols, values, structure.leaves) or False
        return structure.sources.bind(values) if structure.sources else None

    # -- evaluation -------------------------------------------------------------
    def _buffer(self, t, x, params, only=None):
        batch = x.shape[1:]
        # Zeros, not empty: a segment's product reads the whole buffer (with
        # zero weights for what is not computed yet, and 0 * garbage may be NaN).
        sig = np.zeros((self.n_buffer, *batch))
        for kind, item in (self.items if only is None else (("call", item) for item in only)):
            if kind == "linear":
                target, mx, ms, c = item
                value = 0.0
                if mx is not None:
                    value = mx @ x
                if ms is not None:
                    value = value + ms @ sig
                if c is not None:
                    value = value + (c.reshape(-1, *([1] * len(batch))) if batch else c)
                sig[target] = value
                continue
            step = item           # an OutputStep over buffer slices
            u = {name: sig[sl] for name, sl in step.fills}
            values = self._outputs_of(step, t, x[step.x], u, params[step.leaf], batch)
            for (_, sl, _), value in zip(step.stores, values, strict=True):
                sig[sl] = value
        return sig

    def outputs(self, t, x, params) -> list:
        sig = self._buffer(t, x, params)
        return [sig[sl] for sl in self._slices]

    def rhs(self, t, x, params) -> np.ndarray:
        if self.jacobian is not None:
            dx = self._J @ x
            if self._G is not None:
                if self._sources is not None and x.ndim == 1:
                    try:
                        z = self._sources(t)
                    except Exception as exc:
                        z = checked_again(exc, "the sources' generated code", t, lambda: self._calls_at(t, x, params))
                else:
                    z = self._calls_at(t, x, params)
                dx += self._G @ z
            if self._k is not None:
                dx += self._k.reshape(-1, *([1] * (x.ndim - 1)))
            return dx
        return self._fused_derivatives(t, x, params, self._buffer(t, x, params))

    def _calls_at(self, t, x, params) -> np.ndarray:
        """The outputs of the calls (the sources) at ``(t, x)``, block by block."""
        return self._buffer(t, x, params, only=self._calls)[self._call_cols]

    def drift_diffusion(self, t, x, params):
        sig = self._buffer(t, x, params)
        return self._fused_derivatives(t, x, params, sig), self._fused_diffusions(t, x, params, sig)

    def _fused_derivatives(self, t, x, params, sig) -> np.ndarray:
        dx = self._A @ x + self._B @ sig
        if self._b is not None:
            dx += self._b.reshape(-1, *([1] * (x.ndim - 1)))
        return self._call_steps(self._deriv_calls, "deriv", t, x, params, sig, out=dx)

    def _fused_diffusions(self, t, x, params, sig) -> np.ndarray:
        return self._call_steps(self._noise_calls, "diffusion", t, x, params, sig)


class _SourceCode:
    """The outputs of source blocks (no inputs) whose methods trace, as one function of ``t``,
    written for a structure; ``bind(values)`` reads one system's parameters."""

    def __init__(self, source: str, namespace: dict, params) -> None:
        exec(compile(source, "<blockflow sources>", "exec"), namespace)   # noqa: S102 - our own source
        self._make, self._params = namespace["_make"], params

    def bind(self, values):
        return self._make(*self._params.bind_values(values))

    @classmethod
    def build(cls, calls, cols, values, leaves) -> _SourceCode | None:
        from .emit import emit
        from .param_arguments import ParamArguments, leaf_names

        exprs, params, lines, namespace = {}, ParamArguments(leaves, values), [], {"_array": np.array}
        for step in calls:
            trace = values.trace(step.leaf)
            if step.fills or trace.outputs is None:
                return None
            nodes = [n for port, _, _ in step.stores for n in trace.outputs[port]]
            if any(leaf[0] != "t" and leaf[0] != "p" for leaf in graph.leaves(nodes)):
                return None             # reads its states (a mode): not a function of t alone
            code = emit(nodes, leaf_names(step.leaf, [], {}, params), prefix=f"_e{step.leaf}_")
            namespace.update(code.globals)
            lines += code.lines
            rows = [r for _, sl, _ in step.stores for r in range(sl.start, sl.stop)]
            exprs.update(zip(rows, code.results, strict=True))
        body = "".join(f"        {line}\n" for line in lines)
        source = (f"def _make({', '.join(params.signature())}):\n    def sources(t):\n" + body
                  + f"        return _array(({', '.join(exprs[c] for c in cols)},))\n    return sources\n")
        return cls(source, namespace, params)
