"""System: a compiled diagram, ready for any integrator.

``system.rhs(t, x)`` is a plain function for ``scipy.integrate.solve_ivp`` (or
your own integrator), ``system.signals(t, x)`` recomputes every output port
after a solve (``x`` may be ``(n, n_t)`` with ``t`` of shape ``(n_t,)``), and
``system.layout`` maps hierarchical names to slices of ``x``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import networkx as nx
import numpy as np

from ..compiler.layout import StateLayout
from ..errors import BlockflowError, ParameterError
from ..model.block import Block
from ..model.checks import real_array
from .plan import EvaluationPlan

if TYPE_CHECKING:                     # annotations only: ``import blockflow`` does not load scipy
    import scipy.sparse as sp

#: Structures kept per kind for one compile (one per pattern: which leaves are folded; the oldest goes first).
_PATTERNS_KEPT = 32


@dataclass(frozen=True, eq=False)
class System:
    """A compiled diagram. Build it with :func:`blockflow.compile`.

    The fields are the constructor's parameters and the attributes of the
    same name; a system is not changed once made (:meth:`with_params` and
    friends make new ones).

    Parameters
    ----------
    leaves : tuple of (path, Block)
        The flattened blocks, in state-layout order.
    wires : dict
        The flat wiring: each leaf input ``(path, port)`` -> the leaf output
        ``(path, port)`` that drives it.
    graph : networkx.DiGraph
        The flat port graph (wires and direct feedthrough).
    plan : EvaluationPlan
        The evaluation order the backends run.
    layout : StateLayout
        Names <-> slices of the state vector.
    x0 : ndarray
        Initial state, ``(n_states,)`` (kept read-only).
    params : dict
        Parameter values by ``"block.param"``.
    signal_index : dict
        ``"block.port"`` -> position in the list :meth:`signals` is built from.
    aliases : dict
        Exposed subsystem ports (``"loop.y"``) -> the leaf port they carry.
    param_batch : int
        The batch size B of a parameter batch (see :meth:`with_params`), 0
        when no parameter is batched.
    backend_kind : str
        The backend asked for: ``"auto"``, ``"fused"`` or ``"plain"`` (see
        :meth:`with_backend`).
    hybrid : Hybrid or None
        The hybrid structure (sample times, discrete states, events,
        breakpoints; see :mod:`~blockflow.runtime.hybrid`), None for a
        purely continuous diagram.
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
    backend_kind: str = "auto"
    hybrid: Any = None
    #: Structures built for a pattern (fused matrices' sparsity, generated code),
    #: shared by every system derived from one compile: {kind: {pattern: structure}}.
    _shared: dict | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        x0 = np.array(self.x0, dtype=float)
        x0.setflags(write=False)
        object.__setattr__(self, "x0", x0)
        if self._shared is None:
            object.__setattr__(self, "_shared", {})
        # The fields are what the user sees; the rest is caches of what follows from them
        # (a System is not changed once made: with_params and friends make new ones).
        self._set(_per_leaf=None, _values=None, _k=None, _offsets=None, _structures={}, _fused=None,
                  _backends={}, _one_sample_rhs=None)

    def _set(self, **caches) -> None:
        for name, value in caches.items():
            object.__setattr__(self, name, value)

    @property
    def _p(self) -> list[dict]:
        """Each leaf's parameter dict ``p``, in leaf order."""
        if self._per_leaf is None:
            self._set(_per_leaf=[{name: self.params[f"{path}.{name}"] for name in block.params}
                                 for path, block in self.leaves])
        return self._per_leaf

    @property
    def _leaf_values(self):
        """The :class:`~blockflow.runtime.values.LeafValues` of this system's parameters."""
        if self._values is None:
            from .values import LeafValues

            self._set(_values=LeafValues(self.leaves, self._p, self._traces()))
        return self._values

    def _traces(self) -> list:
        """Every leaf's :class:`~blockflow.compiler.tracer.BlockTrace` (structure: traced at compile)."""
        found = self._shared.get("traces")
        if found is None:
            from ..compiler.tracer import trace_block

            found = self._shared["traces"] = [trace_block(block) for _, block in self.leaves]
        return found

    def _kvec(self) -> np.ndarray:
        """This system's values vector (see :mod:`~blockflow.runtime.values`)."""
        if self._k is None:
            from .values import vector

            self._set(_k=vector(self._leaf_values))
        return self._k

    def _leaf_offsets(self) -> np.ndarray:
        if self._offsets is None:
            from .values import offsets

            self._set(_offsets=offsets(self._leaf_values))
        return self._offsets

    def _structure(self, kind: str):
        """The fused structure or generated code for this system's pattern (built once per pattern)."""
        found = self._structures.get(kind)
        if found is None:
            cache = self._shared.setdefault(kind, {})
            key = self._leaf_values.key()
            found = cache.get(key)
            if found is None:
                if len(cache) >= _PATTERNS_KEPT:        # batch axes on and off make a pattern each
                    cache.pop(next(iter(cache)))
                found = cache[key] = self._build_structure(kind)
            self._structures[kind] = found
        return found

    def _build_structure(self, kind: str):
        if kind == "fused":
            from .fused import FusedStructure

            return FusedStructure(self.plan, self.leaves, self.wires, self.layout, self.signal_index,
                                  self._leaf_values, self._leaf_offsets())
        raise ValueError(f"no structure {kind!r}")      # a bug: only the fused plan has one

    def _derive(self, changed: set[int] | None = None, **fields) -> System:
        """A copy with ``fields`` replaced that keeps what still holds of the caches:
        everything when the parameters are the same, else all but the ``changed`` leaves'."""
        new = replace(self, **fields)
        if "params" not in fields:
            new._set(_per_leaf=self._per_leaf, _values=self._values, _k=self._k, _offsets=self._offsets,
                     _structures=dict(self._structures))      # a copy in one step (threads may add to it)
            return new
        if changed is None:
            return new
        per_leaf = list(self._p)
        for i in changed:
            path, block = self.leaves[i]
            per_leaf[i] = {name: new.params[f"{path}.{name}"] for name in block.params}
        old = self._leaf_values
        values = old.changed(per_leaf, changed)
        new._set(_per_leaf=per_leaf, _values=values)
        if all(values.pattern(i) == old.pattern(i) for i in changed):
            # The same pattern: the same structures serve, with the changed leaves' values written in.
            values.share_pattern(old)
            k = None
            if self._k is not None:
                k, starts = self._k.copy(), self._leaf_offsets()
                for i in changed:
                    k[starts[i]:starts[i + 1]] = values.values(i)
            # dict() copies in one step: another thread may be adding to the structures meanwhile.
            # The compiled backend's model ("numba") holds its values: it is made anew for new parameters
            # (its code, shared per pattern, is reused: blockflow.compiled._model_of).
            kept = {kind: v for kind, v in dict(self._structures).items() if kind != "numba"}
            new._set(_k=k, _offsets=self._offsets, _structures=kept)
        return new

    def _fact(self, name: str, compute):
        """A property of the pattern (which blocks are linear), kept with the structures."""
        key = ("fact", name)
        if key not in self._structures:
            self._structures[key] = compute()
        return self._structures[key]

    def _structural(self, name: str, compute):
        """A property of the compiled structure, shared by every derived system."""
        if name not in self._shared:
            self._shared[name] = compute()
        return self._shared[name]

    # -- backends -------------------------------------------------------------
    def backend(self, batched: bool = False):
        """The :class:`~blockflow.runtime.backend.Backend` that evaluates this system for calls of one shape.

        Solvers see the system only through what this returns (see
        :func:`~blockflow.runtime.backend.choose_backend`).

        Parameters
        ----------
        batched : bool
            True for calls whose ``x`` carries a batch axis.

        Returns
        -------
        Backend
        """
        key = bool(batched)
        chosen = self._backends.get(key)
        if chosen is None:
            from .backend import choose_backend

            chosen = self._backends[key] = choose_backend(self, batched=key, kind=self.backend_kind)
            if not key:         # generated code without its error handling: rhs() re-runs a call that raises
                self._set(_one_sample_rhs=getattr(chosen, "function", chosen.rhs))
        return chosen

    def with_backend(self, kind: str) -> System:
        """The same system evaluated by backend ``kind``.

        A backend that cannot serve the system raises
        :class:`~blockflow.runtime.backend.BackendError` when it is first used.

        Parameters
        ----------
        kind : str
            ``"auto"`` (the default), ``"fused"`` or ``"plain"`` (block by
            block, the reference). ``"generated"`` is deprecated: the generated
            Python rhs is gone (the compiled path runs code from the traced
            graphs); it gives ``"fused"``, with a :class:`DeprecationWarning`.

        Returns
        -------
        System

        Raises
        ------
        BackendError
            If ``kind`` is not a known backend.
        """
        from .backend import BACKENDS, BackendError

        if kind not in ("auto", *BACKENDS):
            raise BackendError(f"backend {kind!r} is not known; backends are {['auto', *BACKENDS]}")
        if kind == "generated":
            warnings.warn("System.with_backend('generated') is deprecated: the generated Python rhs is gone; "
                          "the fused plan evaluates the system (with_backend('fused')), and simulate's default "
                          "backend='auto' runs it compiled", DeprecationWarning, stacklevel=2)
            kind = "fused"
        return self._derive(backend_kind=kind)

    @property
    def fuse(self) -> bool:
        """False when the system is evaluated block by block (``with_backend("plain")``)."""
        return self.backend_kind != "plain"

    def without_fusion(self) -> System:
        """The same system evaluated block by block (the reference for every other backend)."""
        return self.with_backend("plain")

    def _plain_backend(self):
        from .backend import PlanBackend

        return PlanBackend("plain", self.plan, self._p)

    def _fused_backend(self):
        from .backend import PlanBackend

        if self._fused is None:
            plan = self._structure("fused").bind(self._kvec(), self._leaf_values)
            self._set(_fused=PlanBackend("fused", plan, self._p))
        return self._fused

    def _staged(self) -> bool:
        """True when some block is evaluated in stages (mixed feedthrough in a loop)."""
        steps = self.plan.output_steps
        return self._structural("staged", lambda: len({s.leaf for s in steps}) < len(steps)
                                or any(s.missing for s in steps))

    def _has_linear_block(self) -> bool:
        values = self._leaf_values
        return self._fact("has_linear", lambda: any(values.linear(i) is not None for i in range(len(self.leaves))))

    def _linear_throughout(self) -> bool:
        """Every block linear, or a source without inputs or states: one matrix product serves."""
        values = self._leaf_values
        return self._fact("linear_throughout", lambda: all(
            values.linear(i) is not None or not (b.inputs or b.n_states) for i, (_, b) in enumerate(self.leaves)))

    @property
    def generated_source(self) -> str | None:
        """Deprecated, always None: there is no generated Python rhs any more.

        The compiled path's code is ``blockflow.compiled.writer.write_model(system).source``.
        """
        return None

    def linear_jacobian(self):
        """The exact, constant Jacobian ``d(rhs)/dx`` (sparse), or None.

        It exists when every block of the diagram is linear and
        time-invariant.
        """
        if self._staged():
            return None
        return getattr(self._fused_backend().plan, "jacobian", None)

    # -- the functions integrators call --------------------------------------
    def rhs(self, t, x) -> np.ndarray:
        """``dx/dt`` at time ``t`` and flat state ``x`` (``(n,)`` or ``(n, B)``).

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n_states,)`` or ``(n_states, B)``.

        Returns
        -------
        ndarray
            Of the shape of ``x``.
        """
        if x.ndim == 1:
            one = self._one_sample_rhs                     # the hot path, once the backend is chosen
            if one is not None:
                try:
                    return one(t, x)
                except Exception:
                    pass        # the backend's own rhs says what went wrong (it names the block)
        return self.backend(x.ndim > 1).rhs(t, x)

    def drift_diffusion(self, t, x) -> tuple[np.ndarray, np.ndarray]:
        """Drift and diffusion from one evaluation pass.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n_states,)`` or ``(n_states, B)``.

        Returns
        -------
        f : ndarray
            The drift, of the shape of ``x``.
        g_noisy : ndarray
            The diffusion of the noisy elements only, ``(n_noise, ...)``.
        """
        return self.backend(x.ndim > 1).drift_diffusion(t, x)

    def additive_diffusion(self, t, x) -> np.ndarray:
        """``g_noisy`` at ``t`` without evaluating the diagram.

        Only for additive noise (see :attr:`is_additive`), whose intensity
        depends on ``t`` and the parameters alone: the noisy blocks get zero
        inputs (``check_block``'s ``diffusion`` rule checks the promise).

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n_states,)`` or ``(n_states, B)``.

        Returns
        -------
        ndarray
            ``(n_noise, ...)``.
        """
        return self.backend(x.ndim > 1).additive_diffusion(t, x)

    def first_nonfinite(self, t, x, column: int | None = None):
        """Where the first non-finite value arises at ``(t, x)``, found block by block.

        See :meth:`~blockflow.runtime.plan.EvaluationPlan.first_nonfinite`.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n_states,)`` or ``(n_states, B)``.
        column : int, optional
            Check this batch column only.

        Returns
        -------
        NonFinite or None
            The state, or the first block (in evaluation order) whose output,
            derivative or diffusion is not finite; None when all is finite.
        """
        return self.plan.first_nonfinite(t, x, self._p, column=column)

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
        """True when some block declares noise (the system is an SDE)."""
        return self.plan.n_noise > 0

    @property
    def is_additive(self) -> bool:
        """True when the noise intensity depends on t and parameters only."""
        return all(block.noise_additive for _, block in self.leaves)

    def signals(self, t, x, held=None) -> dict[str, np.ndarray]:
        """Every output port at ``(t, x)``, by ``"block.port"``.

        ``x`` may be ``(n, n_t)`` with ``t`` of shape ``(n_t,)``: all samples
        are evaluated at once. Exposed subsystem outputs appear under their
        alias too.

        Parameters
        ----------
        t : float or ndarray
            Time, a float, ``(B,)`` or ``(n_t,)``.
        x : array_like
            The flat state, ``(n_states,)`` or with a trailing axis.
        held : array_like, optional
            The held outputs of the discrete blocks (a hybrid run's
            ``res.held``), with the trailing axes of ``x``. Without it a
            discrete block's outputs are computed at ``(t, x)``, as at a hit.

        Returns
        -------
        dict of str to ndarray
        """
        x = np.asarray(x, dtype=float)
        if self.hybrid is not None and self.hybrid.sampled:
            from .hybrid import HybridModel

            model = HybridModel(self)
            if held is None:
                values = model.outputs(t, x, np.zeros((self.hybrid.n_held, *x.shape[1:])),
                                       live=frozenset(self.hybrid.held))
            else:
                values = model.outputs(t, x, np.asarray(held, dtype=float))
        else:
            values = self.backend(x.ndim > 1).outputs(t, x)
        out = {name: values[i] for name, i in self.signal_index.items()}
        for alias, target in self.aliases.items():
            out.setdefault(alias, out[target])
        return out

    # -- names ------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """Length of the flat state vector."""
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
        """The leaf ``"block.port"`` that ``name`` (a port or an alias) refers to.

        Parameters
        ----------
        name : str
            An output port or the alias of an exposed subsystem output.

        Returns
        -------
        str

        Raises
        ------
        BlockflowError
            If there is no such output.
        """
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
        """The width of output port ``name``.

        Parameters
        ----------
        name : str
            An output port or an alias, as for :meth:`resolve_signal`.
        """
        path, port = self.resolve_signal(name).rsplit(".", 1)
        return dict(self.leaves)[path].outputs[port].width

    # -- variants -----------------------------------------------------------------
    def with_params(self, overrides: Mapping[str, Any] | None) -> System:
        """A copy with some parameters changed, ``{"adapter.gamma": 3.35}``.

        A value with one extra trailing axis of length B (``np.linspace(1, 4,
        64)`` for a scalar) makes a parameter batch: the system then runs B
        variants at once on the batch axis. All batched values share one B.

        After the overrides are checked, each block with overrides gives the
        parameters that follow from them
        (:meth:`~blockflow.model.block.Block.derived_params`: a
        ``TransferFunction``'s ``A``, ``B``, ``C``, ``D`` from ``num`` and
        ``den``, for instance); those replace their values too.

        Parameters
        ----------
        overrides : mapping of str to array_like or None
            ``"block.param"`` -> value; None or ``{}`` gives this system.

        Returns
        -------
        System

        Raises
        ------
        ParameterError
            If a name is unknown, a value breaks its parameter's rules,
            batched values disagree on B or a block refuses the combination
            (``num`` and ``A`` of one ``TransferFunction`` that disagree, a
            ``Saturation``'s ``lower >= upper``: the constructor's rules,
            :meth:`~blockflow.model.block.Block.check_params`); in a batch
            the error's ``variant`` is the first variant refused.
        """
        if overrides is None or (isinstance(overrides, Mapping) and not overrides):
            return self
        if not isinstance(overrides, Mapping):
            raise ParameterError(f"params: got {overrides!r}, expected a mapping such as {{'adapter.gamma': 3.35}}",
                                 name="params", value=overrides)
        params = dict(self.params)
        blocks = self._structural("blocks", lambda: dict(self.leaves))
        batch = set()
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
                                     block=path, variant=exc.variant) from None
            if params[name].ndim > blocks[path].params[pname].default.ndim:
                batch.add(params[name].shape[-1])
        if len(batch) > 1:
            raise ParameterError(f"params: batched parameters have different batch sizes {sorted(batch)}",
                                 name="params", value=overrides)
        derived = self._derived_params(overrides, params, blocks)
        if self.param_batch or derived:     # batched values not overridden stay batched; overridden ones may not be
            for name, value in params.items():
                path, pname = name.rsplit(".", 1)
                if name not in overrides and value.ndim > blocks[path].params[pname].default.ndim:
                    batch.add(value.shape[-1])
        if self.param_batch and not any(value.ndim > blocks[name.rsplit(".", 1)[0]].params[name.rsplit(".", 1)[1]]
                                        .default.ndim for name, value in self.params.items()):
            batch.add(self.param_batch)     # a batch of initial states (with_batch) stays one
        if len(batch) > 1:
            raise ParameterError(f"params: batched parameters have different batch sizes {sorted(batch)}",
                                 name="params", value=overrides)
        self._check_rules(overrides, params, blocks)
        index = self._structural("leaf_index", lambda: {path: i for i, (path, _) in enumerate(self.leaves)})
        changed = {index[name.rsplit(".", 1)[0]] for name in overrides}
        return self._derive(changed, params=params, param_batch=batch.pop() if batch else 0)

    @staticmethod
    def _derived_params(overrides: Mapping[str, Any], params: dict, blocks: dict) -> bool:
        """Write into ``params`` what follows from the (checked) ``overrides`` by each block's
        :meth:`~blockflow.model.block.Block.derived_params`; True when some block gave values."""
        changed: dict[str, set[str]] = {}
        for name in overrides:
            path, pname = name.rsplit(".", 1)
            changed.setdefault(path, set()).add(pname)
        derived = False
        for path, names in changed.items():
            block = blocks[path]
            if type(block).derived_params is Block.derived_params:
                continue
            declared = block.params
            p = {pname: params[f"{path}.{pname}"] for pname in declared}
            # A value batched before this call meets the new ones here: the block computes with both.
            sizes = {v.shape[-1] for pname, v in p.items() if v.ndim > declared[pname].default.ndim}
            if len(sizes) > 1:
                raise ParameterError(f"params: block '{path}': batched parameters have different batch sizes "
                                     f"{sorted(sizes)}", name="params", value=overrides, block=path)
            try:
                for pname, value in block.derived_params(p, names).items():
                    params[f"{path}.{pname}"] = block.check_param_value(pname, value, batch=True)
                    derived = True
            except ParameterError as exc:
                name = f"{path}.{exc.name}" if exc.name else "params"
                raise ParameterError(f"params: block '{path}': {exc}", name=name, value=exc.value,
                                     block=path, variant=exc.variant) from None
        return derived

    @staticmethod
    def _check_rules(overrides: Mapping[str, Any], params: dict, blocks: dict) -> None:
        """Hold each block with overrides to its own rules between parameters
        (:meth:`~blockflow.model.block.Block.check_params`), every variant of a batch at once."""
        for path in dict.fromkeys(name.rsplit(".", 1)[0] for name in overrides):
            block = blocks[path]
            if type(block).check_params is Block.check_params:
                continue
            try:
                block.check_params({pname: params[f"{path}.{pname}"] for pname in block.params})
            except ParameterError as exc:
                raise ParameterError(f"params: block '{path}': {exc}",
                                     name=f"{path}.{exc.name}" if exc.name else "params", value=exc.value,
                                     block=path, variant=exc.variant) from None

    def repeat_batch(self, n: int, *, tile: bool = False) -> System:
        """Batched parameters stretched to ``n`` times the batch.

        Parameters
        ----------
        n : int
            The factor.
        tile : bool
            ``False``: each variant repeated for ``n`` paths (column
            ``v * n + k`` is path ``k`` of variant ``v``); ``True``: the whole
            batch repeated ``n`` times (column ``i * B + b``, as when the
            signals of ``n`` sample times are evaluated at once).

        Returns
        -------
        System
            This system when it is not a parameter batch or ``n == 1``.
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

        Parameters
        ----------
        x0 : array_like, mapping or None
            None for the declared initial state; a full vector
            ``(n_states,)`` (a number when there is one state); or a mapping
            from a block, state or label (``"adapter"``, ``"plant.x"``,
            ``"plant.x[0]"``) to values: a scalar, the slice's size, or
            shape ``(size, B)`` for one initial state per variant (a full
            ``(n_states, B)`` array too). B is the parameter batch's, or on a
            system without one any B shared by the values: such an ``x0`` is
            a batch of B variants by itself (see :meth:`with_batch`).

        Returns
        -------
        ndarray
            ``(n_states,)``, or ``(n_states, B)`` when some value is per variant.

        Raises
        ------
        ParameterError
            A value of the wrong shape, or batches of initial states that
            disagree with each other or with the parameter batch.
        """
        x = np.array(self.x0)
        if x0 is None:
            return x
        if not isinstance(x0, Mapping):
            arr = self._x0_values("x0", x0)
            if arr.ndim == 0 and self.n_states == 1:
                arr = arr.reshape(1)
            if arr.shape[:1] != (self.n_states,) or arr.ndim > 2:
                raise ParameterError(f"x0: got shape {arr.shape}, expected ({self.n_states},) or "
                                     f"({self.n_states}, {self.param_batch or 'B'}) or a mapping by name",
                                     name="x0", value=x0)
            return self._per_variant(arr, "x0", x0, self.param_batch, None)
        first = None              # (what, B) of the first value per variant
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
                raise ParameterError(f"x0[{name!r}]: got shape {arr.shape}, expected ({n},) or a scalar or "
                                     f"({n}, {self.param_batch or 'B'}) for one value per variant",
                                     name=f"x0[{name!r}]", value=value)
            arr = self._per_variant(arr, f"x0[{name!r}]", value, self.param_batch, first)
            if arr.ndim == 2:
                first = first or (f"x0[{name!r}]", arr.shape[1])
                if x.ndim == 1:
                    x = np.repeat(x[:, None], arr.shape[1], axis=1)
            x[sl] = arr if arr.ndim == x.ndim else arr[:, None]
        return x

    def _x0_values(self, what: str, value) -> np.ndarray:
        return real_array(value, owner="simulate", name=what, expected="real, finite initial values", option=True)

    @staticmethod
    def _per_variant(arr: np.ndarray, what: str, value, param_batch: int, first) -> np.ndarray:
        """Check that a 2-D initial value has one column per variant: of the parameter batch, or
        of the ``first`` value per variant ``(what, B)`` before it."""
        if arr.ndim < 2:
            return arr
        if arr.shape[1] == 0:
            raise ParameterError(f"{what}: got shape {arr.shape}, expected at least one column (one per variant)",
                                 name=what, value=value)
        if param_batch and arr.shape[1] != param_batch:
            raise ParameterError(f"{what}: got shape {arr.shape}, a batch of {arr.shape[1]} initial states, "
                                 f"but params= make a batch of {param_batch} variants; expected "
                                 f"{param_batch} columns", name=what, value=value)
        if first is not None and arr.shape[1] != first[1]:
            raise ParameterError(f"{what}: got shape {arr.shape}, a batch of {arr.shape[1]} initial states, "
                                 f"but {first[0]} has {first[1]}; expected {first[1]} columns",
                                 name=what, value=value)
        return arr

    def with_batch(self, n: int) -> System:
        """A copy that runs ``n`` variants of the same parameters at once.

        This is the batch an ``(n_states, n)`` initial state makes by itself
        (:func:`~blockflow.simulate` with ``x0`` per variant and no parameter
        batch): column ``v`` of every state and signal is the run from
        column ``v`` of ``x0``, as if it had been simulated alone.

        Parameters
        ----------
        n : int
            The number of variants, >= 1.

        Returns
        -------
        System
            This system when it is already a batch of ``n`` variants.

        Raises
        ------
        ParameterError
            If this system is a parameter batch of another size.
        """
        if self.param_batch == n:
            return self
        if self.param_batch:
            raise ParameterError(f"a batch of {n} variants asked of a parameter batch of {self.param_batch}",
                                 name="x0", value=n)
        new = self._derive(param_batch=n)
        # The compiled model holds one column of values per variant: it is made anew for n of them.
        new._set(_structures={kind: v for kind, v in new._structures.items() if kind != "numba"})
        return new

    # -- structure ------------------------------------------------------------------
    def jacobian_sparsity(self) -> sp.csc_matrix:
        """Which states each state's derivative depends on: the structural pattern of :meth:`jacobian`.

        Exact, from the blocks' derivative graphs: an entry for every
        derivative node that exists (a block that does not trace counts as
        reading all its states and the inputs it declares).

        Returns
        -------
        scipy.sparse.csc_matrix
            ``(n_states, n_states)``, ones where an entry can be nonzero.
        """
        from .jacobian import sparsity

        return sparsity(self)

    # -- Jacobians (runtime/jacobian.py: the chain rule over the blocks' traced partials) ------
    def jacobian(self, t, x, *, held=None, sparse: bool | None = None):
        """The Jacobian d(rhs)/dx at ``(t, x)``, exact where the blocks trace.

        Assembled by the chain rule from each block's partial derivatives
        (:mod:`~blockflow.runtime.jacobian`); a block whose method does not
        trace is differentiated by central differences
        (:meth:`jacobian_methods` says which). In a hybrid system only the
        continuous states have rows and columns: those of discrete states
        are zero (constants between events and sample hits), as are the
        held outputs' derivatives.

        Parameters
        ----------
        t : float
            Time.
        x : ndarray
            The state, ``(n_states,)``; for a batch of B variants
            (:attr:`param_batch`) ``(n_states, B)``, and the Jacobian is that
            of the ``n_states * B`` states in the order the implicit methods
            integrate a batch (element ``i * B + b``; block diagonal, as the
            variants do not interact).
        held : ndarray, optional
            The held outputs of sampled blocks (as for :meth:`signals`).
        sparse : bool, optional
            ``True``: a ``scipy.sparse.csc_matrix``; ``False``: an ndarray;
            default: an ndarray up to 100 rows, sparse above
            (:data:`~blockflow.runtime.jacobian.DENSE_UP_TO`).

        Returns
        -------
        ndarray or scipy.sparse.csc_matrix
            ``(n_states, n_states)`` (times B for a batch).
        """
        from .jacobian import jacobian

        return jacobian(self, t, x, held=held, sparse=sparse)

    def param_jacobian(self, t, x, *, held=None, sparse: bool | None = None):
        """The derivative of rhs by the parameters at ``(t, x)``, columns as :attr:`param_names`.

        Parameters
        ----------
        t, x, held, sparse
            As for :meth:`jacobian`.

        Returns
        -------
        ndarray or scipy.sparse.csc_matrix
            ``(n_states, len(param_names))`` (each times B for a batch).
        """
        from .jacobian import param_jacobian

        return param_jacobian(self, t, x, held=held, sparse=sparse)

    @property
    def param_names(self) -> list[str]:
        """The columns of :meth:`param_jacobian`, one per parameter element.

        Every leaf's parameters in declaration order, each flattened in C
        order (``"plant.A[3]"``; ``"gain.k"`` for a scalar). Derived
        parameters are columns of their own: a ``TransferFunction``'s
        equations read ``A``, ``B``, ``C``, ``D``, so its ``num`` and ``den``
        columns are zero.
        """
        from .jacobian import param_labels

        return param_labels(self)

    @property
    def jacobian_kind(self) -> str:
        """How :meth:`jacobian` is found: ``"constant"``, ``"exact"`` or ``"differences"``.

        ``"constant"``: exact and the same at every ``(t, x)`` (every block
        affine); ``"exact"``: every block traced (an opaque call inside one,
        such as a user function, is differenced alone); ``"differences"``:
        some block does not trace and its partials are central differences.
        """
        from .jacobian import assembly

        found = assembly(self)
        return "differences" if not found.exact else "constant" if found.constant else "exact"

    def jacobian_methods(self) -> dict[str, dict[str, str]]:
        """How each block's partials are found, by block and hook.

        ``{"block": {"output": "traced", "deriv": "differences"}}``:
        ``"traced"`` is exact, from the block's graph; ``"differences"``
        central differences of its method (it does not trace); ``"traced,
        opaque calls by differences"``: from the graph, with the user
        functions it calls opaquely differenced alone.

        Returns
        -------
        dict of str to dict of str to str
        """
        from .jacobian import assembly

        return {path: dict(hooks) for path, hooks in assembly(self).methods.items()}

    def _repr_html_(self) -> str:
        """The system as HTML tables, what Jupyter shows (:func:`blockflow.results.notebook.system_html`)."""
        from ..results.notebook import system_html

        return system_html(self)

    def __repr__(self) -> str:
        more = "".join([f", {self.param_batch} variants" if self.param_batch else "",
                        ", hybrid" if self.hybrid is not None else "",
                        f", backend {self.backend_kind!r}" if self.backend_kind != "auto" else ""])
        return (f"System({len(self.leaves)} blocks, {self.n_states} states, "
                f"{len(self.signal_index)} signals, {len(self.params)} parameters{more})")
