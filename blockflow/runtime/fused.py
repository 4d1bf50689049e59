"""The fused evaluation plan: linear blocks folded into matrix products.

Blocks that give a :class:`~blockflow.block.LinearForm` are gathered into
*segments*: runs of linear blocks evaluated together as

    sig[rows] = Mx @ x + Ms @ sig + c,

where ``sig`` is one buffer holding every output port (so a nonlinear
block's inputs are views into it) and the segment's internal wiring has been
substituted away at build time. All linear derivatives are one more product,
``dx = A x + B sig + b``; only nonlinear blocks are Python calls. The
numbers equal the plain :class:`~blockflow.plan.EvaluationPlan`'s to rounding.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp

from ..errors import BlockflowError
from ..model import forms
from .plan import EvaluationPlan, OutputStep

#: Matrices with more elements than this are kept sparse.
DENSE_LIMIT = 4096


def _cat(parts, dtype=float) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def _matrix(m: sp.spmatrix):
    m = sp.csr_matrix(m)
    return m.toarray() if m.shape[0] * m.shape[1] <= DENSE_LIMIT else m


class FusedPlan(EvaluationPlan):
    """Built from a plain plan and the per-leaf parameters; see the module docstring."""

    def __init__(self, base: EvaluationPlan, leaves, wires, layout, signal_index, params) -> None:
        super().__init__(base.paths, base.output_steps, base.deriv_steps, base.n_signals, base.n_noise)
        forms = [block.linear_form(params[i]) for i, (_, block) in enumerate(leaves)]
        self._params = params
        n = layout.n
        # Signal buffer: every output port's elements, in signal-index order.
        widths = {}
        for path, block in leaves:
            for port, out in block.outputs.items():
                widths[f"{path}.{port}"] = out.width
        offsets, total = {}, 0
        for name in signal_index:
            offsets[name] = slice(total, total + widths[name])
            total += widths[name]
        self.n_buffer = total
        self._slices = [offsets[name] for name in signal_index]
        index = {path: i for i, (path, _) in enumerate(leaves)}
        src = {(path, port): ".".join(wires[(path, port)]) for path, block in leaves for port in block.inputs}

        # Order the blocks in waves: every linear block that is ready joins the
        # current segment before the ready nonlinear blocks are called.
        needs = {}
        for i, (path, block) in enumerate(leaves):
            if block.outputs:
                reads = set().union(*(o.depends_on for o in block.outputs.values()))
                needs[i] = {index[src[(path, p)].rsplit(".", 1)[0]] for p in reads}
        done: set[int] = set()
        pending = [i for i in range(len(leaves)) if i in needs]
        items = []
        while pending:
            segment = []
            progress = True
            while progress:
                progress = False
                for i in list(pending):
                    if forms[i] is not None and needs[i] <= done:
                        segment.append(i)
                        done.add(i)
                        pending.remove(i)
                        progress = True
            if segment:
                items.append(("linear", self._segment(segment, leaves, forms, offsets, src, layout, total)))
            ready = [i for i in pending if forms[i] is None and needs[i] <= done]
            if not ready and pending:
                raise BlockflowError("internal: fused schedule stalled")   # the port graph is acyclic
            for i in ready:
                items.append(("call", self._call(i, leaves, offsets, src, layout)))
                done.add(i)
                pending.remove(i)
        self.items = items

        # Derivatives: linear ones as one product, the rest as calls.
        a_rows, a_cols, a_vals, b_rows, b_cols, b_vals = [], [], [], [], [], []
        x_const = np.zeros(n)
        calls = []
        for step in base.deriv_steps:
            path, block = leaves[step.leaf]
            form = forms[step.leaf]
            if form is None or form.A is None:
                fills = tuple((p, offsets[src[(path, p)]]) for p in block.inputs)
                calls.append(replace(step, fills=fills))   # the same step, fed from the buffer
                continue
            rows = np.arange(step.x.start, step.x.stop)
            a_mat = np.asarray(form.A, dtype=float)
            r, c = np.nonzero(a_mat)
            a_rows.append(rows[r]), a_cols.append(step.x.start + c), a_vals.append(a_mat[r, c])
            for port, mat in (form.B or {}).items():
                b_mat = np.asarray(mat, dtype=float)
                r, c = np.nonzero(b_mat)
                b_rows.append(rows[r]), b_cols.append(offsets[src[(path, port)]].start + c), b_vals.append(b_mat[r, c])
            if form.x_const is not None:
                x_const[step.x] = form.x_const
        self._A = _matrix(sp.coo_matrix((_cat(a_vals), (_cat(a_rows, int), _cat(a_cols, int))), shape=(n, n)))
        self._B = _matrix(sp.coo_matrix((_cat(b_vals), (_cat(b_rows, int), _cat(b_cols, int))), shape=(n, total)))
        self._b = x_const if np.any(x_const) else None
        self._deriv_calls = tuple(calls)
        # A diagram linear throughout is one affine map: dx = J x + k.
        self.jacobian = self._collapse(n, total) if not calls else None
        buffer_fills = {step.leaf: step.fills for step in calls}
        self._noise_calls = tuple(
            replace(step, fills=buffer_fills.get(step.leaf) or tuple(
                (p, offsets[src[(leaves[step.leaf][0], p)]]) for p in leaves[step.leaf][1].inputs))
            for step in self.noise_steps)

    # -- building -------------------------------------------------------------
    def _collapse(self, n: int, total: int):
        """Compose the segments when the only calls are sources (blocks whose
        inputs, if any, come from other calls): then the buffer is
        ``Sx x + Ss sig_calls + Sc`` and ``dx = J x + G sig_calls + k``.

        Returns the constant Jacobian ``J`` (also handed to implicit solvers),
        or None when some call reads a linear signal."""
        call_rows: set[int] = set()
        for kind, item in self.items:
            if kind == "call":
                fills, stores = item.fills, item.stores
                if any(not set(range(sl.start, sl.stop)) <= call_rows for _, sl in fills):
                    return None
                for _, sl, _ in stores:
                    call_rows.update(range(sl.start, sl.stop))
        sx = sp.csr_matrix((total, n))
        cols = sorted(call_rows)
        self._call_cols = np.array(cols, dtype=int)
        ss = sp.csr_matrix((np.ones(len(cols)), (cols, cols)), shape=(total, total))
        sc = np.zeros(total)
        for kind, item in self.items:
            if kind == "call":
                continue
            target, mx, ms, c, _names = item
            rows = np.arange(total)[target]
            new_x = sp.csr_matrix(mx) if mx is not None else sp.csr_matrix((rows.size, n))
            new_s = sp.csr_matrix((rows.size, total))
            new_c = np.zeros(rows.size) if c is None else np.asarray(c, dtype=float)
            if ms is not None:
                ms = sp.csr_matrix(ms)
                new_x, new_s, new_c = new_x + ms @ sx, ms @ ss, new_c + ms @ sc
            place = sp.csr_matrix((np.ones(rows.size), (rows, np.arange(rows.size))), shape=(total, rows.size))
            sx, ss, sc = sx + place @ new_x, ss + place @ new_s, sc + place @ new_c
        b = sp.csr_matrix(self._B)
        jac = sp.csr_matrix(self._A) + b @ sx
        g = b @ ss
        const = b @ sc + (self._b if self._b is not None else 0.0)
        self._J = _matrix(jac)
        self._k = const if np.any(const) else None
        self._calls = tuple(item for kind, item in self.items if kind == "call")
        # Only the call outputs enter through G: keep its columns for them alone.
        self._G = _matrix(g.tocsc()[:, cols]) if g.nnz else None
        self._sources = self._source_function(cols)
        return jac.tocsr()

    def _source_function(self, cols):
        """For sources that all give scalar forms: one function t -> their outputs
        (in the order of ``cols``), for single-sample calls."""
        if not cols:
            return None
        exprs, names = {}, {"math": __import__("math"), "_array": np.array}
        for step in self._calls:
            leaf, block = step.leaf, step.block
            form = block.scalar_form(self._params[leaf]) if not step.fills else None
            if form is None:
                return None
            local = {key: f"_f{leaf}_{key}" for key in form.names}
            names.update({local[key]: obj for key, obj in form.names.items()})
            values = forms.fields(self.paths[leaf], block, form, {}, [], "t", local)
            for port, sl, width in step.stores:
                rendered = forms.render(self.paths[leaf], block, form.outputs.get(port, ()), width, values,
                                        f"output {port!r}")
                exprs.update(zip(range(sl.start, sl.stop), rendered, strict=True))
        body = ", ".join(exprs[c] for c in cols)
        return eval(f"lambda t: _array(({body},))", names)   # noqa: S307 - built from the blocks' own forms

    def _call(self, i, leaves, offsets, src, layout):
        path, block = leaves[i]
        reads = set().union(*(o.depends_on for o in block.outputs.values()))
        fills = tuple((p, offsets[src[(path, p)]]) for p in block.inputs if p in reads)
        stores = tuple((o, offsets[f"{path}.{o}"], out.width) for o, out in block.outputs.items())
        # An output step whose fills and stores are slices of the signal buffer.
        return OutputStep(i, block, layout.blocks[path], {}, fills, (), stores)

    def _segment(self, members, leaves, forms, offsets, src, layout, total):
        """Matrices of one segment, with its internal wires substituted away.

        Each output element is an expression: {state column: coefficient},
        {buffer column: coefficient} and a constant. An input wired from
        inside the segment is replaced by its source's expression.
        """
        n = layout.n
        expr: dict[str, list] = {}        # output port -> one (xs, ss, c) per element
        rows = []
        for i in members:
            path, block = leaves[i]
            form = forms[i]
            start = layout.blocks[path].start
            for port, out in block.outputs.items():
                c_mat = np.asarray(form.C.get(port, np.zeros((out.width, 0))), dtype=float)
                y0 = np.asarray((form.y0 or {}).get(port, np.zeros(out.width)), dtype=float).reshape(-1)
                elements = []
                for r in range(out.width):
                    xs = {start + j: v for j, v in enumerate(c_mat[r]) if v} if c_mat.size else {}
                    elements.append([xs, {}, float(y0[r])])
                for (o, k), d_mat in form.D.items():
                    if o != port:
                        continue
                    d_mat = np.asarray(d_mat, dtype=float)
                    source = src[(path, k)]
                    inner = expr.get(source)
                    for r, c in zip(*np.nonzero(d_mat), strict=True):
                        weight = d_mat[r, c]
                        target = elements[r]
                        if inner is None:
                            col = offsets[source].start + c
                            target[1][col] = target[1].get(col, 0.0) + weight
                        else:             # computed earlier in this segment: substitute
                            sx, ss, sc = inner[c]
                            for col, v in sx.items():
                                target[0][col] = target[0].get(col, 0.0) + weight * v
                            for col, v in ss.items():
                                target[1][col] = target[1].get(col, 0.0) + weight * v
                            target[2] += weight * sc
                name = f"{path}.{port}"
                expr[name] = elements
                rows.extend(zip(range(offsets[name].start, offsets[name].stop), elements, strict=True))
        order = np.array([row for row, _ in rows])

        def assemble(which: int, width: int):
            r = [k for k, (_, e) in enumerate(rows) for _ in e[which]]
            c = [col for _, e in rows for col in e[which]]
            v = [val for _, e in rows for val in e[which].values()]
            m = sp.coo_matrix((v, (r, c)), shape=(len(rows), width))
            return _matrix(m) if m.nnz else None

        c = np.array([e[2] for _, e in rows])
        # Rows as a slice where they are contiguous, which is the usual case.
        contiguous = np.array_equal(order, np.arange(order[0], order[0] + order.size))
        target = slice(order[0], order[0] + order.size) if contiguous else order
        return (target, assemble(0, n), assemble(1, total), c if np.any(c) else None, [name for name in expr])

    # -- evaluation -------------------------------------------------------------
    def _buffer(self, t, x, params, only=None):
        batch = x.shape[1:]
        # Zeros, not empty: a segment's product reads the whole buffer (with
        # zero weights for what is not computed yet, and 0 * garbage may be NaN).
        sig = np.zeros((self.n_buffer, *batch))
        for kind, item in (self.items if only is None else (("call", item) for item in only)):
            if kind == "linear":
                target, mx, ms, c, _ = item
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
            for name, sl in step.fills:
                step.u[name] = sig[sl]
            values = self._outputs_of(step, t, x[step.x], step.u, params[step.leaf], batch)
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
                z = None
                if self._sources is not None and x.ndim == 1:
                    try:
                        z = self._sources(t)
                    except Exception:
                        z = None     # evaluated block by block below, which names the block
                if z is None:
                    z = self._buffer(t, x, params, only=self._calls)[self._call_cols]
                dx += self._G @ z
            if self._k is not None:
                dx += self._k.reshape(-1, *([1] * (x.ndim - 1)))
            return dx
        return self._fused_derivatives(t, x, params, self._buffer(t, x, params))

    def diffusion(self, t, x, params) -> np.ndarray:
        return self._fused_diffusions(t, x, params, self._buffer(t, x, params))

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
