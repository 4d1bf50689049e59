"""The diagram's Jacobian, assembled from the blocks' partial derivatives by the chain rule.

Every leaf contributes its partials (:mod:`~blockflow.runtime.partials`):
∂y/∂x_b and ∂y/∂u_k of its outputs, ∂f/∂x_b and ∂f/∂u_k of its derivative
(and ∂/∂p). With all output elements of the diagram stacked into one signal
vector ``s`` and ``u = W s`` (each input reads the signal its wire carries),

    ds/dx = Sx + Su W ds/dx,     df/dx = Fx + Fu W ds/dx,

where ``Sx``, ``Su``, ``Fx``, ``Fu`` hold the blocks' partials. ``Su W`` is
nilpotent (the diagram has no algebraic loop), so ``ds/dx`` is found by
forward substitution over the schedule: each signal's row is final once the
rows of the signals it reads through direct feedthrough are. The signals are
grouped into *levels* (a signal's level is one more than the highest level
it reads through feedthrough, 0 for one that reads none), and one sparse
product per level finishes that level's rows. Parameters work the same way
with ``Sp``, ``Fp`` in place of ``Sx``, ``Fx``.

All matrices are scipy.sparse; the structure (which entries exist, where
they go, which block values each derivative node reads) is built once per
compiled structure, and a call evaluates the derivative nodes of all blocks
of one structure at once (their values stacked on the batch axis of
:func:`~blockflow.compiler.graph.evaluate`), then does one product per level.

Hybrid systems: only the continuous states have rows and columns; those of
discrete states (modes, sampled states) are zero, since between events and
sample hits they are constants, and so are the held outputs of sampled
blocks (their outputs have no partials).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import BlockflowError
from .partials import HookPartials, difference_values, hook_partials

#: A system with at most this many states gets dense Jacobians from ``System.jacobian`` (sparse above).
DENSE_UP_TO = 100


@dataclass(frozen=True, eq=False)
class _Group:
    """One hook's partials for the leaves sharing them: the values of entry ``e`` at leaf ``g``
    go to ``targets`` (matrix kind, row, column arrays of shape ``(E, G)``)."""

    partials: HookPartials
    leaves: tuple[int, ...]
    gather: dict                # leaf name -> positions in the operating vector z, (G,)
    kind: np.ndarray            # (E,) which matrix: 0 = S (signal rows), 1 = F (derivative rows)
    wrt_signal: np.ndarray      # (E,) True: the column is a signal (an input), else a state or parameter
    rows: np.ndarray            # (E, G)
    cols: np.ndarray            # (E, G)


class Assembly:
    """The chain-rule structure of one compiled system for one kind of variable.

    Parameters
    ----------
    system : System
        The compiled system.
    wrt : str
        ``"x"`` (the states) or ``"p"`` (the parameters, see :func:`param_labels`).
    """

    def __init__(self, system, wrt: str = "x") -> None:
        if wrt not in ("x", "p"):
            raise BlockflowError(f"Assembly: wrt={wrt!r}, expected 'x' or 'p'")
        self.wrt = wrt
        self.n = system.n_states
        self._index_signals(system)
        self._index_params(system)
        self.n_cols = self.n if wrt == "x" else self.n_params
        info = system.hybrid
        discrete = np.ones(self.n, dtype=bool)
        discrete[np.arange(self.n) if info is None else info.continuous] = False
        sampled = {i for i, _ in info.sampled} if info is not None else set()
        self.groups, self.methods = self._groups(system, discrete, sampled)
        self._order(system)

    # -- the vector of block values and the signal scalars ------------------------------------
    def _index_signals(self, system) -> None:
        widths = {}
        for path, block in system.leaves:
            for port, spec in block.outputs.items():
                widths[f"{path}.{port}"] = spec.width
        self.signal_start = np.zeros(len(system.signal_index) + 1, dtype=int)
        for name, i in system.signal_index.items():
            self.signal_start[i + 1] = widths[name]
        self.signal_start = np.cumsum(self.signal_start)
        self.n_signals = int(self.signal_start[-1])
        self.signal_index = system.signal_index

    def _index_params(self, system) -> None:
        self.param_start: list[dict[str, int]] = []
        k = 0
        for _, block in system.leaves:
            starts = {}
            for name, par in block.params.items():
                starts[name] = k
                k += par.default.size
            self.param_start.append(starts)
        self.n_params = k

    def _z(self, leaf: int, path: str, name: tuple, wires) -> int:
        """Position of a block-local leaf in z = [t, x, s, p]."""
        if name[0] == "t":
            return 0
        if name[0] == "x":
            return 1 + self._x_start[leaf] + name[1]
        if name[0] == "u":
            return 1 + self.n + self._source(path, name[1], wires) + name[2]
        return 1 + self.n + self.n_signals + self.param_start[leaf][name[1]] + name[2]

    def _source(self, path: str, port: str, wires) -> int:
        src = ".".join(wires[(path, port)])
        return int(self.signal_start[self.signal_index[src]])

    # -- the groups of entries ----------------------------------------------------------------
    def _groups(self, system, discrete: np.ndarray, sampled: set[int]):
        self._x_start = [system.layout.blocks[path].start for path, _ in system.leaves]
        kinds = ("x", "u") if self.wrt == "x" else ("p", "u")
        by_partials: dict[int, tuple[HookPartials, list[int]]] = {}
        methods: dict[str, dict[str, str]] = {}
        derivs = {step.leaf: step for step in system.plan.deriv_steps}
        for i, (path, block) in enumerate(system.leaves):
            hooks = ([] if i in sampled or not block.outputs else ["output"]) + (["deriv"] if i in derivs else [])
            for hook in hooks:
                hp = hook_partials(block, hook, kinds)
                methods.setdefault(path, {})[hook] = hp.method
                # Traced partials are shared by the blocks of one structure; differences are per block.
                key = id(hp) if hp.nodes is not None else (id(hp), i)
                by_partials.setdefault(key, (hp, []))[1].append(i)
        groups = [self._group(system, hp, leaves, derivs, discrete) for hp, leaves in by_partials.values()]
        return [g for g in groups if g is not None], methods

    def _group(self, system, hp: HookPartials, leaves: list[int], derivs, discrete) -> _Group | None:
        wires = system.wires
        E, G = len(hp.rows), len(leaves)
        if not E:                       # nothing to differentiate (a source without inputs)
            return None
        rows, cols = np.zeros((E, G), dtype=int), np.zeros((E, G), dtype=int)
        keep = np.ones(E, dtype=bool)
        wrt_signal = np.array([v[0] == "u" for v in hp.variables], dtype=bool)
        for g, i in enumerate(leaves):
            path, block = system.leaves[i]
            if hp.hook == "deriv":
                out = derivs[i].out
                at = np.arange(out.start, out.stop) if isinstance(out, slice) else np.asarray(out)
                rows[:, g] = [at[r] for r in hp.rows]
            else:
                rows[:, g] = [self.signal_start[self.signal_index[f"{path}.{port}"]] + r for port, r in hp.rows]
            for e, name in enumerate(hp.variables):
                if name[0] == "u":
                    cols[e, g] = self._source(path, name[1], wires) + name[2]
                elif name[0] == "x":
                    cols[e, g] = self._x_start[i] + name[1]
                    keep[e] &= not discrete[cols[e, g]]     # a discrete state is a constant between events
                else:
                    cols[e, g] = self.param_start[i][name[1]] + name[2]
        gather = {}
        if hp.nodes is not None:
            from ..compiler.graph import leaves as leaf_names

            for name in leaf_names(hp.nodes):
                gather[name] = np.array([self._z(i, system.leaves[i][0], name, wires) for i in leaves], dtype=int)
        kind = np.full(E, 1 if hp.hook == "deriv" else 0)
        # Entries dropped (discrete columns) keep their place in the values, with no target.
        rows[~keep], cols[~keep], kind[~keep] = -1, -1, -1
        return _Group(hp, tuple(leaves), gather, kind, wrt_signal, rows, cols)

    # -- the levels of the forward substitution -------------------------------------------------
    def _order(self, system) -> None:
        """Flatten the targets into COO index arrays per matrix, and find each signal's level."""
        parts = {(k, s): ([], [], []) for k in (0, 1) for s in (False, True)}
        offset = 0
        for g in self.groups:
            E, G = g.rows.shape
            where = offset + np.arange(E * G).reshape(E, G)
            for k in (0, 1):
                for s in (False, True):
                    m = (g.kind == k) & (g.wrt_signal == s)
                    if m.any():
                        r, c, w = parts[(k, s)]
                        r.append(g.rows[m].ravel())
                        c.append(g.cols[m].ravel())
                        w.append(where[m].ravel())
            offset += E * G
        self.n_values = offset
        self.coo = {key: tuple(np.concatenate(a) if a else np.zeros(0, dtype=int) for a in value)
                    for key, value in parts.items()}
        self._levels(system)

    def _levels(self, system) -> None:
        rows, cols, where = self.coo[(0, True)]          # Su W: signal row reads signal column
        level = np.full(self.n_signals, -1)
        reads: dict[int, list[int]] = {}
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            reads.setdefault(r, []).append(c)
        for step in system.plan.output_steps:
            for name, idx, width in step.stores:
                for r in range(self.signal_start[idx], self.signal_start[idx] + width):
                    sources = reads.get(r, ())
                    if any(level[c] < 0 for c in sources):
                        bad = next(c for c in sources if level[c] < 0)
                        raise BlockflowError(
                            f"jacobian: output {system.plan.paths[step.leaf]}.{name} depends on signal element "
                            f"{self._signal_label(bad)} that is not computed before it: its block reads an input "
                            "that depends_on does not declare; declare it")
                    level[r] = 1 + max((level[c] for c in sources), default=-1)
        level[level < 0] = 0        # held outputs of sampled blocks: constants
        self.level = level
        self.n_levels = int(level.max()) + 1 if level.size else 0
        lv = level[rows] if rows.size else np.zeros(0, dtype=int)
        self.level_entries = [np.nonzero(lv == k)[0] for k in range(1, self.n_levels)]

    def _signal_label(self, r: int) -> str:
        i = int(np.searchsorted(self.signal_start, r, side="right") - 1)
        name = next(n for n, k in self.signal_index.items() if k == i)
        return f"{name}[{r - self.signal_start[i]}]"

    # -- evaluation -------------------------------------------------------------------------------
    @property
    def constant(self) -> bool:
        """True when every entry depends on parameters only: the Jacobian is the same at every ``(t, x)``."""
        return all(g.partials.constant for g in self.groups)

    @property
    def exact(self) -> bool:
        """True when every block's partials are traced (central differences only inside opaque calls)."""
        return all(g.partials.nodes is not None for g in self.groups)

    def values(self, z: np.ndarray, system, sig, x, t, step: float) -> np.ndarray:
        """Every entry's value at the operating vector ``z = [t, x, s, p]`` (``(n_z,)``, or
        ``(n_z, B)`` for a batch of variants: then ``(n_values, B)``)."""
        batch = z.shape[1:]
        out = np.empty((self.n_values, *batch))
        offset = 0
        for g in self.groups:
            E, G = g.rows.shape
            if g.partials.nodes is not None:
                vals = _evaluate(g.partials.nodes, {name: z[idx] for name, idx in g.gather.items()}, (G, *batch))
            else:
                if batch:
                    raise BlockflowError("jacobian: a batch of variants needs every block to trace; "
                                         f"{system.leaves[g.leaves[0]][0]!r} does not")
                (i,) = g.leaves
                path, block = system.leaves[i]
                xs = x[system.layout.blocks[path]]
                u = {k: np.asarray(sig[self.signal_index[".".join(system.wires[(path, k)])]], dtype=float)
                     for k in block.inputs}
                vals = difference_values(block, g.partials, t, xs, u, system._p[i], step=step, path=path)[:, None]
            out[offset:offset + E * G] = vals.reshape(E * G, *batch)
            offset += E * G
        return out

    def matrices(self, values: np.ndarray) -> tuple:
        """``(dS, dF)``: the total derivatives of the signals ``(n_signals, n_cols)`` and of the
        continuous derivative ``(n, n_cols)``, from the entries' ``values``.

        With values of a batch of B variants, ``(n_values, B)``, each row and column ``i`` becomes
        ``i * B + b`` for variant ``b`` (the variants do not interact: block diagonal, interleaved).
        """
        B = values.shape[1] if values.ndim == 2 else 1

        def mat(key, n_rows, n_cols, entries=slice(None)):
            r, c, w = (a[entries] for a in self.coo[key])
            if values.ndim == 2:
                lanes = np.arange(B)
                r, c = (r[:, None] * B + lanes).ravel(), (c[:, None] * B + lanes).ravel()
                data = values[w].ravel()
            else:
                data = values[w]
            return sp.csr_matrix((data, (r, c)), shape=(n_rows * B, n_cols * B))

        dS = mat((0, False), self.n_signals, self.n_cols)
        for entries in self.level_entries:
            dS = dS + mat((0, True), self.n_signals, self.n_signals, entries) @ dS
        F = mat((1, False), self.n, self.n_cols) + mat((1, True), self.n, self.n_signals) @ dS
        return dS.tocsr(), F.tocsr()


def _evaluate(nodes, values: dict, shape: tuple) -> np.ndarray:
    """The derivative nodes' values, ``(E, *shape)`` (a constant node broadcast)."""
    from ..compiler.graph import evaluate

    return np.array([np.broadcast_to(np.asarray(v, dtype=float), shape) for v in evaluate(nodes, values)])


def param_labels(system) -> list[str]:
    """The columns of :meth:`System.param_jacobian`: each leaf's parameters in declaration order,
    each flattened in C order: ``"block.param"`` for a scalar, ``"block.param[i]"`` otherwise."""
    out = []
    for path, block in system.leaves:
        for name, par in block.params.items():
            if par.default.ndim == 0:
                out.append(f"{path}.{name}")
            else:
                out += [f"{path}.{name}[{i}]" for i in range(par.default.size)]
    return out


def assembly(system, wrt: str = "x") -> Assembly:
    """The :class:`Assembly` of ``system`` (built once per compiled structure)."""
    return system._structural(("jacobian", wrt), lambda: Assembly(system, wrt))


def _operating_point(system, t, x, held) -> tuple[float, np.ndarray, list, np.ndarray]:
    """``(t, x, signals, z)``: the checked point, every signal's value and ``z = [t, x, s, p]``
    (with a trailing axis of B for a batch of B variants: ``x`` is ``(n_states, B)``)."""
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim:
        raise BlockflowError(f"jacobian: t got shape {t_arr.shape}, expected one time (a float)")
    x = np.asarray(x, dtype=float)
    B = system.param_batch
    want = (system.n_states, B) if B else (system.n_states,)
    if x.shape != want:
        extra = f"; the system is a batch of {B} variants: one column each" if B else ", one state vector"
        raise BlockflowError(f"jacobian: x got shape {x.shape}, expected {want}{extra}")
    t = float(t_arr)
    values = system.signals(t, x, held)
    lanes = (B,) if B else ()
    sig = [None] * len(system.signal_index)
    for name, i in system.signal_index.items():
        v = np.asarray(values[name], dtype=float)
        sig[i] = np.broadcast_to(v, (v.shape[0], *lanes)) if lanes else v.reshape(-1)
    params = []
    for (_, block), p in zip(system.leaves, system._p, strict=True):
        for name, v in p.items():
            v = np.asarray(v, dtype=float)
            batched = v.ndim > block.params[name].default.ndim
            flat = v.reshape(-1, B) if batched else v.reshape(-1)
            params.append(np.broadcast_to(flat[:, None], (flat.size, B)) if lanes and not batched else flat)
    head = np.full((1, *lanes), t)
    z = np.concatenate([head, x.reshape(-1, *lanes), *sig, *params])
    return t, x, sig, z


def derivatives_at(system, t, x, *, wrt: str = "x", held=None, step: float = 1e-3):
    """``(ds/dwrt, df/dwrt)`` at ``(t, x)``: the total derivatives of every signal element
    (rows in signal order, each port's elements in turn) and of the state derivative.

    Parameters
    ----------
    system : System
        The compiled system.
    t : float
        Time.
    x : ndarray
        The state, ``(n_states,)``, or ``(n_states, B)`` for a batch of B variants (then
        every row and column ``i`` is ``i * B + b`` for variant ``b``).
    wrt : str
        ``"x"``: by the states; ``"p"``: by the parameters (:func:`param_labels`).
    held : ndarray, optional
        The held outputs of sampled blocks (as for ``System.signals``).
    step : float
        Relative base step of the central differences for blocks that do not trace.

    Returns
    -------
    (scipy.sparse.csr_matrix, scipy.sparse.csr_matrix)
    """
    structure = assembly(system, wrt)
    t, x, sig, z = _operating_point(system, t, x, held)
    return structure.matrices(structure.values(z, system, sig, x, t, step))


def _shaped(matrix, sparse: bool | None, n: int):
    if sparse is None:
        sparse = n > DENSE_UP_TO
    return matrix.tocsc() if sparse else matrix.toarray()


def jacobian(system, t, x, *, held=None, sparse: bool | None = None):
    """d(rhs)/dx at ``(t, x)`` (see ``System.jacobian``)."""
    _, F = derivatives_at(system, t, x, held=held)
    return _shaped(F, sparse, F.shape[0])


def param_jacobian(system, t, x, *, held=None, sparse: bool | None = None):
    """d(rhs)/dp at ``(t, x)`` (see ``System.param_jacobian``)."""
    _, F = derivatives_at(system, t, x, wrt="p", held=held)
    return _shaped(F, sparse, F.shape[0])


def sparsity(system) -> sp.csc_matrix:
    """The structural pattern of d(rhs)/dx: an entry for every derivative node that exists (and every
    entry a block differentiated numerically may have), ones in a ``csc_matrix``."""
    structure = assembly(system, "x")
    _, F = structure.matrices(np.ones(structure.n_values))
    F = F.tocsc()
    F.data[:] = 1.0
    return F
