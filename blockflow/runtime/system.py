"""System: a compiled diagram, immutable, ready for any integrator.

``system.rhs(t, x)`` is a plain function for ``scipy.integrate.solve_ivp`` (or
your own integrator), ``system.signals(t, x)`` recomputes every output port
after a solve (``x`` may be ``(n, n_t)`` with ``t`` of shape ``(n_t,)``), and
``system.layout`` maps hierarchical names to slices of ``x``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp

from ..compiler.layout import StateLayout
from ..errors import BlockflowError, ParameterError
from ..model.block import Block
from ..model.checks import real_array
from .plan import EvaluationPlan


@dataclass(frozen=True, eq=False)
class System:
    """A compiled diagram. Build it with :func:`blockflow.compile`.

    Attributes
    ----------
    leaves : tuple of (path, Block)
        The flattened blocks, in state-layout order.
    layout : StateLayout
        Names <-> slices of the state vector.
    x0 : ndarray
        Initial state, ``(n_states,)``.
    params : dict
        Parameter values by ``"block.param"``.
    signal_index : dict
        ``"block.port"`` -> position in the list :meth:`signals` is built from.
    aliases : dict
        Exposed subsystem ports (``"loop.y"``) -> the leaf port they carry.
    graph : networkx.DiGraph
        The flat port graph (wires and direct feedthrough).
    """

    leaves: tuple[tuple[str, Block], ...]
    wires: dict
    graph: nx.DiGraph
    plan: EvaluationPlan
    layout: StateLayout
    x0: np.ndarray
    params: dict[str, np.ndarray]
    signal_index: dict[str, int]
    aliases: dict[str, str]
    param_batch: int = 0
    fuse: bool = True
    _p: list = field(init=False, repr=False)
    _built: EvaluationPlan | None = field(init=False, repr=False)
    _fast: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x0 = np.array(self.x0, dtype=float)
        x0.setflags(write=False)
        object.__setattr__(self, "x0", x0)
        per_leaf = []
        for path, block in self.leaves:
            per_leaf.append({name: self.params[f"{path}.{name}"] for name in block.params})
        object.__setattr__(self, "_p", per_leaf)
        object.__setattr__(self, "_built", None)
        object.__setattr__(self, "_fast", None)

    @property
    def _run(self) -> EvaluationPlan:
        # Built on first use, so that chains of with_params() stay cheap.
        if self._built is None:
            object.__setattr__(self, "_built", self._fused_plan() if self.fuse else self.plan)
        return self._built

    def _staged(self) -> bool:
        """True when some block is evaluated in stages (mixed feedthrough in a loop)."""
        steps = self.plan.output_steps
        return len({s.leaf for s in steps}) < len(steps) or any(s.missing for s in steps)

    def _linear_throughout(self) -> bool:
        """Every block linear, or a source without inputs or states: one matrix product serves."""
        return all(b.linear_form(p) is not None or not (b.inputs or b.n_states)
                   for (_, b), p in zip(self.leaves, self._p, strict=True))

    def _fused_plan(self) -> EvaluationPlan:
        """The plan with linear blocks folded into matrices, where that applies."""
        from .fused import FusedPlan

        if self._staged() or not any(b.linear_form(p) is not None for (_, b), p in zip(self.leaves, self._p, strict=True)):
            return self.plan
        return FusedPlan(self.plan, self.leaves, self.wires, self.layout, self.signal_index, self._p)

    def _generated(self):
        """The generated one-sample rhs (see :mod:`blockflow.codegen`), or False."""
        from .codegen import CODEGEN_LIMIT, compile_rhs

        if self._fast is None:
            fast = False
            elements = sum(o.width for _, b in self.leaves for o in b.outputs.values())
            small = self.n_states + elements <= CODEGEN_LIMIT
            if self.fuse and small and not self.param_batch and not self._staged() and not self._linear_throughout():
                # A form that does not fit its block raises FormError naming it.
                fast = compile_rhs(self.leaves, self.wires, self.layout, self.plan, self._p)[0]
            object.__setattr__(self, "_fast", fast)
        return self._fast

    @property
    def generated_source(self) -> str | None:
        """The Python source of the generated one-sample rhs, if there is one."""
        from .codegen import generate

        return generate(self.leaves, self.wires, self.layout, self.plan, self._p)[0] if self._generated() else None

    def linear_jacobian(self):
        """The exact, constant Jacobian ``d(rhs)/dx`` (sparse) when every block
        of the diagram is linear and time-invariant; else None."""
        return getattr(self._run, "jacobian", None)

    def without_fusion(self) -> System:
        """The same system evaluated block by block (the reference for the fused plan)."""
        return replace(self, fuse=False)

    # -- the functions integrators call --------------------------------------
    def rhs(self, t, x) -> np.ndarray:
        """``dx/dt`` at time ``t`` and flat state ``x`` (``(n,)`` or ``(n, B)``)."""
        fast = self._fast if self._fast is not None else self._generated()
        if fast and x.ndim == 1:
            try:
                return fast(t, x)
            except Exception:
                # Re-run block by block: raises the error with block, t and inputs named.
                return self.plan.rhs(t, x, self._p)
        return self._run.rhs(t, x, self._p)

    def diffusion(self, t, x) -> np.ndarray:
        """Diagonal noise intensities: ``dx_i = f_i dt + g_i dW_i``.

        Returns ``g`` of the shape of ``x`` (zero for states without noise);
        only the states in :attr:`noise_index` have a Wiener process.
        """
        g = np.zeros(np.shape(x))
        g[self.noise_index] = self._run.diffusion(t, x, self._p)
        return g

    def drift_diffusion(self, t, x) -> tuple[np.ndarray, np.ndarray]:
        """``(f, g_noisy)`` from one evaluation pass: ``f`` of the shape of
        ``x`` and ``g`` for the noisy elements only, ``(n_noise, ...)``."""
        return self._run.drift_diffusion(t, x, self._p)

    def additive_diffusion(self, t, x) -> np.ndarray:
        """``g_noisy`` at ``t`` without evaluating the diagram; only for additive
        noise (see :attr:`is_additive`), after a :meth:`drift_diffusion` call."""
        return self._run.additive_diffusion(t, x, self._p)

    @property
    def noise_index(self) -> np.ndarray:
        """Positions in the state vector of the elements driven by noise."""
        parts = [self.layout.blocks[path].start + block.noise_index() for path, block in self.leaves if block.n_noise]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    @property
    def n_noise(self) -> int:
        """Number of independent Wiener processes."""
        return self.plan.n_noise

    @property
    def has_noise(self) -> bool:
        return self.plan.n_noise > 0

    @property
    def is_additive(self) -> bool:
        """True when the noise intensity depends on t and parameters only."""
        return all(block.noise_additive for _, block in self.leaves)

    def signals(self, t, x) -> dict[str, np.ndarray]:
        """Every output port at ``(t, x)``, by ``"block.port"``.

        ``x`` may be ``(n, n_t)`` with ``t`` of shape ``(n_t,)``: all samples
        are evaluated at once. Exposed subsystem outputs appear under their
        alias too.
        """
        x = np.asarray(x, dtype=float)
        values = self._run.outputs(t, x, self._p)
        out = {name: values[i] for name, i in self.signal_index.items()}
        for alias, target in self.aliases.items():
            out.setdefault(alias, out[target])
        return out

    # -- names ------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.layout.n

    @property
    def state_labels(self) -> list[str]:
        """``"block.state[i]"`` for every element of the state vector."""
        return list(self.layout.labels)

    @property
    def signal_names(self) -> list[str]:
        """Every output port, ``"block.port"`` (aliases of exposed ports last)."""
        return [*self.signal_index, *(a for a in self.aliases if a not in self.signal_index)]

    def resolve_signal(self, name: str) -> str:
        """The leaf ``"block.port"`` that ``name`` (a port or an alias) refers to."""
        if not isinstance(name, str):
            raise BlockflowError(f"got {name!r} ({type(name).__name__}), expected an output port name "
                                 f"'block.port'; output ports are {self.signal_names}")
        if name in self.signal_index:
            return name
        if name in self.aliases:
            return self.aliases[name]
        close = [s for s in self.signal_names if s.split(".")[0] == name.split(".")[0]]
        raise BlockflowError(
            f"no output port {name!r}; "
            + (f"ports of that block are {close}" if close else f"output ports are {self.signal_names}")
        )

    def signal_width(self, name: str) -> int:
        path, port = self.resolve_signal(name).rsplit(".", 1)
        return dict(self.leaves)[path].outputs[port].width

    # -- variants -----------------------------------------------------------------
    def with_params(self, overrides: Mapping[str, Any] | None) -> System:
        """A copy with some parameters changed, ``{"adapter.gamma": 3.35}``.

        A value with one extra trailing axis of length B (``np.linspace(1, 4,
        64)`` for a scalar) makes a parameter batch: the system then runs B
        variants at once on the batch axis. All batched values share one B.
        """
        if overrides is None or (isinstance(overrides, Mapping) and not overrides):
            return self
        if not isinstance(overrides, Mapping):
            raise ParameterError(f"params: got {overrides!r}, expected a mapping such as {{'adapter.gamma': 3.35}}",
                                 name="params", value=overrides)
        params = dict(self.params)
        blocks = dict(self.leaves)
        batch = {self.param_batch} - {0}
        for name, value in overrides.items():
            if not isinstance(name, str) or name not in params:
                block = name.rsplit(".", 1)[0] if isinstance(name, str) else ""
                known = [p for p in params if p.rsplit(".", 1)[0] == block] or list(params)
                raise ParameterError(f"params: no parameter {name!r}; parameters are {known}", name=name,
                                     value=value)
            path, pname = name.rsplit(".", 1)
            try:
                params[name] = blocks[path].check_param_value(pname, value, batch=True)
            except ParameterError as exc:
                raise ParameterError(f"params: block '{path}': {exc}", name=name, value=value,
                                     block=path) from None
            if params[name].ndim > blocks[path].params[pname].default.ndim:
                batch.add(params[name].shape[-1])
        if len(batch) > 1:
            raise ParameterError(f"params: batched parameters have different batch sizes {sorted(batch)}",
                                 name="params", value=overrides)
        return replace(self, params=params, param_batch=batch.pop() if batch else 0)

    def repeat_batch(self, n: int, *, tile: bool = False) -> System:
        """Batched parameters stretched to ``n`` times the batch.

        ``tile=False``: each variant repeated for ``n`` paths (column
        ``v * n + k`` is path ``k`` of variant ``v``); ``tile=True``: the whole
        batch repeated ``n`` times (column ``i * B + b``, as when the signals
        of ``n`` sample times are evaluated at once).
        """
        if not self.param_batch or n == 1:
            return self
        blocks = dict(self.leaves)
        params = {}
        for name, value in self.params.items():
            path, pname = name.rsplit(".", 1)
            if value.ndim > blocks[path].params[pname].default.ndim:
                value = np.tile(value, n) if tile else np.repeat(value, n, axis=-1)
                value.setflags(write=False)
            params[name] = value
        return replace(self, params=params, param_batch=self.param_batch * n)

    def initial_state(self, x0: Any = None) -> np.ndarray:
        """The initial state with overrides.

        ``x0`` is a full vector ``(n_states,)`` (a number when there is one
        state), or a mapping from a block, state or label (``"adapter"``,
        ``"plant.x"``, ``"plant.x[0]"``) to values: a scalar, the slice's
        size, or -- in a parameter batch of B variants -- shape ``(size, B)``
        for one initial state per variant (a full ``(n_states, B)`` array too).
        Returns ``(n_states,)``, or ``(n_states, B)`` when some value is per variant.
        """
        x = np.array(self.x0)
        if x0 is None:
            return x
        if not isinstance(x0, Mapping):
            arr = self._x0_values("x0", x0)
            if arr.ndim == 0 and self.n_states == 1:
                arr = arr.reshape(1)
            if arr.shape[:1] != (self.n_states,) or arr.ndim > 2:
                raise ParameterError(f"x0: got shape {arr.shape}, expected ({self.n_states},)"
                                     + (f" or ({self.n_states}, {self.param_batch})" if self.param_batch else "")
                                     + " or a mapping by name", name="x0", value=x0)
            return self._per_variant(arr, "x0", x0)
        for name, value in x0.items():
            if not isinstance(name, str):
                raise ParameterError(f"x0: key {name!r} is not a name; expected a block, state or label",
                                     name="x0", value=x0)
            try:
                sl = self.layout.slice(name)
            except BlockflowError as exc:
                raise ParameterError(f"x0: {exc}", name=f"x0[{name!r}]", value=value) from None
            n = sl.stop - sl.start
            arr = self._x0_values(f"x0[{name!r}]", value)
            if arr.ndim == 0:
                arr = np.full(n, float(arr))
            if arr.shape[:1] != (n,) or arr.ndim > 2:
                raise ParameterError(f"x0[{name!r}]: got shape {arr.shape}, expected ({n},) or a scalar"
                                     + (f" or ({n}, {self.param_batch}) for one value per variant"
                                        if self.param_batch else ""), name=f"x0[{name!r}]", value=value)
            arr = self._per_variant(arr, f"x0[{name!r}]", value)
            if arr.ndim == 2 and x.ndim == 1:
                x = np.repeat(x[:, None], arr.shape[1], axis=1)
            x[sl] = arr if arr.ndim == x.ndim else arr[:, None]
        return x

    def _x0_values(self, what: str, value) -> np.ndarray:
        return real_array(value, owner="simulate", name=what, expected="real, finite initial values", option=True)

    def _per_variant(self, arr: np.ndarray, what: str, value) -> np.ndarray:
        """Check that a 2-D initial value has one column per variant of a parameter batch."""
        if arr.ndim == 2 and (not self.param_batch or arr.shape[1] != self.param_batch):
            expected = (f"a parameter batch of {self.param_batch} variants" if self.param_batch
                        else "a parameter batch (params= with a trailing batch axis)")
            raise ParameterError(f"{what}: got shape {arr.shape}: one initial value per variant needs "
                                 f"{expected}", name=what, value=value)
        return arr

    # -- structure ------------------------------------------------------------------
    def jacobian_sparsity(self) -> sp.csc_matrix:
        """Which states each state's derivative can depend on, from the graph.

        A block's derivative reads its own states and its inputs; an input
        depends on the states of every block whose outputs reach it through
        wires and direct feedthrough.
        """
        n = self.n_states
        rows, cols = [], []
        slices = self.layout.blocks
        stateful = [(path, slices[path]) for path, b in self.leaves if b.n_states]
        blocks = dict(self.leaves)
        owner_of_input = {node: data["block"] for node, data in self.graph.nodes(data=True) if data["kind"] == "input"}
        for path, cols_sl in stateful:
            block = blocks[path]
            reached = {path}
            for port in block.outputs:
                for node in nx.descendants(self.graph, f"{path}.{port}"):
                    if node in owner_of_input:
                        reached.add(owner_of_input[node])
            for other in reached:
                rows_sl = slices[other]
                r = np.arange(rows_sl.start, rows_sl.stop)
                c = np.arange(cols_sl.start, cols_sl.stop)
                rr, cc = np.meshgrid(r, c, indexing="ij")
                rows.append(rr.ravel())
                cols.append(cc.ravel())
        if not rows:
            return sp.csc_matrix((n, n))
        r, c = np.concatenate(rows), np.concatenate(cols)
        return sp.csc_matrix((np.ones(r.size), (r, c)), shape=(n, n))

    def __repr__(self) -> str:
        return (f"System({len(self.leaves)} blocks, {self.n_states} states, "
                f"{len(self.signal_index)} signals, {len(self.params)} parameters)")
