"""Hybrid evaluation: held outputs, sample hits, guards, events and restarts.

A diagram is *hybrid* when some block has a sample time, discrete states,
events, breakpoints or restarts (see :mod:`blockflow.model.block`). What
the solver loop (:mod:`blockflow.solvers.hybrid`) needs of it is here, on
the plain :class:`~blockflow.runtime.plan.EvaluationPlan`:

* :class:`Hybrid`, made once at compile: which state elements are
  continuous, the sampled blocks and where their held outputs lie in the
  *held vector* ``h``, the events in the graph's order, the blocks with
  restarts and breakpoints;
* :class:`HybridModel`, one per run: the diagram evaluated at ``(t, x, h)``
  with the held outputs of discrete blocks read from ``h`` (except at their
  own hits), their hits (outputs, then updates), guards, events and restarts.

Every array keeps the trailing batch axis, as in the rest of the engine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError
from ..model.block import Event, SampleTime
from ..model.shapes import NoBatchAxis, conform


@dataclass(frozen=True, eq=False)
class Hybrid:
    """The hybrid structure of a compiled system (see the module docstring).

    Parameters
    ----------
    continuous : ndarray of int
        Positions of the continuous state elements in ``x``.
    sampled : tuple of (int, SampleTime)
        The leaves with a sample time, in the graph's order.
    held : dict
        Sampled leaf -> ``{output port: slice of h}``.
    held_labels : tuple of str
        One label per element of ``h``, ``"block.port[i]"``.
    events : tuple of (int, str, Event)
        ``(leaf, "block.event", event)`` in the graph's order.
    restarts : tuple of int
        Leaves that implement ``on_restart``, in the graph's order.
    breakpoint_leaves : tuple of int
        Leaves that implement ``breakpoints``.
    n_states : int
        The length of ``x``.
    """

    continuous: np.ndarray
    sampled: tuple[tuple[int, SampleTime], ...]
    held: dict[int, dict[str, slice]]
    held_labels: tuple[str, ...]
    events: tuple[tuple[int, str, Event], ...]
    restarts: tuple[int, ...]
    breakpoint_leaves: tuple[int, ...]
    n_states: int

    @property
    def n_held(self) -> int:
        """Length of the held vector ``h``."""
        return len(self.held_labels)

    @property
    def needs_plan(self) -> bool:
        """True when the run needs this module's evaluation (held outputs, discrete
        states, events or restarts); False when only breakpoints make the system hybrid."""
        return bool(self.sampled or self.events or self.restarts) or self.n_discrete > 0

    @classmethod
    def none(cls, n_states: int) -> Hybrid:
        """The structure of a system with no hybrid block (runs with ``tstops`` only)."""
        return cls(continuous=np.arange(n_states), sampled=(), held={}, held_labels=(), events=(), restarts=(),
                   breakpoint_leaves=(), n_states=n_states)

    @property
    def n_discrete(self) -> int:
        """Number of discrete state elements."""
        return self.n_states - self.continuous.size


def analyse(leaves, plan, layout) -> Hybrid | None:
    """The :class:`Hybrid` structure of flattened leaves, or None when no block is hybrid."""
    if not any(block.is_hybrid for _, block in leaves):
        return None
    order = [step.leaf for step in plan.output_steps]
    seen = set(order)
    order = list(dict.fromkeys(order)) + [i for i in range(len(leaves)) if i not in seen]
    # Every element is continuous but the discrete states of the (few) blocks that have them.
    mask = np.ones(layout.n, dtype=bool)
    for path, block in leaves:
        if block.n_continuous != block.n_states:
            sl = layout.blocks[path]
            mask[sl] = False
            mask[sl.start + block.continuous_index()] = True
    continuous = np.flatnonzero(mask)
    held, labels, sampled = {}, [], []
    for i in order:
        path, block = leaves[i]
        if block.sample_time is None:
            continue
        _check_discrete_block(path, block)
        sampled.append((i, block.sample_time))
        slots = {}
        for name, port in block.outputs.items():
            slots[name] = slice(len(labels), len(labels) + port.width)
            labels.extend(f"{path}.{name}[{k}]" for k in range(port.width))
        held[i] = slots
    events = tuple((i, f"{leaves[i][0]}.{name}", event) for i in order for name, event in leaves[i][1].events.items())
    info = Hybrid(continuous=continuous, sampled=tuple(sampled), held=held, held_labels=tuple(labels),
                  events=events, restarts=tuple(i for i in order if leaves[i][1].has_restart
                                                  and leaves[i][1].n_continuous != leaves[i][1].n_states),
                  breakpoint_leaves=tuple(i for i in order if leaves[i][1].has_breakpoints), n_states=layout.n)
    return info


def _check_discrete_block(path: str, block) -> None:
    if block.n_continuous:
        continuous = [s.name for s in block.states.values() if not s.discrete]
        raise BlockflowError(
            f"block '{path}' ({type(block).__name__}) has a sample time and continuous states {continuous}; "
            "a discrete block has discrete states only (declare them with add_discrete_state)")


def _time(t) -> str:
    """``t`` for a message: a time, or the first of a batch's times."""
    return f"{float(np.ravel(t)[0]):.9g}"


class HybridModel:
    """The diagram of one run evaluated at ``(t, x, h)``: ``h`` holds the
    outputs of the discrete blocks (see the module docstring).

    Parameters
    ----------
    system : System
        The compiled system (its parameters, batch included).
    """

    def __init__(self, system) -> None:
        self.system = system
        self.plan = system.plan
        self.info: Hybrid = system.hybrid if system.hybrid is not None else Hybrid.none(system.n_states)
        self.params = system._p
        self.leaves = system.leaves
        self.blocks = system.layout.blocks
        self.nfev = 0
        self._sources: dict[int, tuple] = {}
        groups: dict[int, list[str]] = {}
        for leaf, _, event in self.info.events:
            groups.setdefault(leaf, []).append(event.name)
        self._by_block = list(groups.items())
        # Without held outputs the signals are those of any backend: the fastest one serves
        # the guards, events and restarts (the fused plan, where blocks are linear). Built on
        # first use: the compiled driver asks this model only for its breakpoints.
        self._signals = None

    # -- evaluation with held outputs ------------------------------------------------
    def outputs(self, t, x: np.ndarray, h: np.ndarray, live=frozenset()) -> list:
        """Every output port's value; a sampled block not in ``live`` gives its held outputs."""
        if not self.info.sampled:
            if self._signals is None:
                self._signals = self.system.backend(batched=True).outputs
            return self._signals(t, x)
        plan, held = self.plan, self.info.held
        batch = x.shape[1:]
        sig = [None] * plan.n_signals
        for step in plan.output_steps:
            slots = held.get(step.leaf)
            if slots is not None and step.leaf not in live:
                for name, idx, _ in step.stores:
                    sig[idx] = h[slots[name]]
                continue
            u = {name: sig[src] for name, src in step.fills}
            for name, width in step.missing:
                u[name] = np.full((width, *batch), np.nan)
            values = plan._outputs_of(step, t, x[step.x], u, self.params[step.leaf], batch)
            for (_, idx, _), value in zip(step.stores, values, strict=True):
                sig[idx] = value
        return sig

    def rhs(self, t, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """``dx/dt`` (zero for discrete states) with the held outputs ``h``."""
        self.nfev += 1
        sig = self.outputs(t, x, h)
        return self.plan._derivatives(t, x, self.params, sig)

    def drift_diffusion(self, t, x: np.ndarray, h: np.ndarray):
        """Drift and noise intensities, from one outputs pass."""
        self.nfev += 1
        sig = self.outputs(t, x, h)
        return self.plan._derivatives(t, x, self.params, sig), self.plan._diffusions(t, x, self.params, sig)

    def inputs_of(self, leaf: int, sig: list) -> dict:
        """The inputs of ``leaf`` from the signals ``sig``."""
        sources = self._sources.get(leaf)
        if sources is None:                   # where each input comes from, looked up once per leaf
            path, block = self.leaves[leaf]
            index, wires = self.system.signal_index, self.system.wires
            sources = self._sources[leaf] = tuple((port, index[".".join(wires[(path, port)])])
                                                  for port in block.inputs)
        return {port: sig[i] for port, i in sources}

    # -- the held vector at the start ---------------------------------------------------
    def initial_held(self, t, x: np.ndarray) -> np.ndarray:
        """The held outputs before any hit: every discrete block's outputs at ``(t, x)``."""
        h = np.zeros((self.info.n_held, *x.shape[1:]))
        if not self.info.sampled:
            return h
        sig = self.outputs(t, x, h, live=frozenset(self.info.held))
        return self._hold(sig, h, self.info.held)

    def _hold(self, sig: list, h: np.ndarray, leaves) -> np.ndarray:
        h = h.copy()
        index = self.system.signal_index
        for leaf in leaves:
            path = self.leaves[leaf][0]
            for name, sl in self.info.held[leaf].items():
                h[sl] = sig[index[f"{path}.{name}"]]
        return h

    # -- sample hits --------------------------------------------------------------------
    def hit(self, t: float, x: np.ndarray, h: np.ndarray, leaves) -> tuple[np.ndarray, np.ndarray]:
        """Process the hits of ``leaves`` at ``t``: their outputs ``y[k]`` (held from now
        on), then ``x[k+1] = update(...)`` for each, from the same signals."""
        live = frozenset(leaves)
        sig = self.outputs(t, x, h, live=live)
        h = self._hold(sig, h, leaves)
        x = x.copy()
        for leaf in leaves:
            block = self.leaves[leaf][1]
            if not block.n_states:
                continue
            sl = self.blocks[self.leaves[leaf][0]]
            u = self.inputs_of(leaf, sig)
            x[sl] = self._state(leaf, "update", t, x[sl], u)
        return x, h

    # -- events -------------------------------------------------------------------------
    def guards(self, t, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Every event's guard, ``(n_events, *batch)``, in the order of ``Hybrid.events``."""
        batch = x.shape[1:]
        sig = self.outputs(t, x, h)
        out = np.empty((len(self.info.events), *batch))
        k = 0
        for leaf, names in self._event_blocks():
            path, block = self.leaves[leaf]
            sl = self.blocks[path]
            u = self.inputs_of(leaf, sig)
            found = self._call(leaf, "guards", t, x[sl], u)
            if not isinstance(found, dict) or set(found) != set(names):
                got = sorted(found) if isinstance(found, dict) else type(found).__name__
                raise BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): guards() returned {got}, expected a dict with "
                    f"exactly its events {list(names)}", block=path, t=t, inputs=u, stage="guards")
            for name in names:
                out[k] = self._guard_value(leaf, name, found[name], batch, t, u)
                k += 1
        return out

    def check_guards(self, g: np.ndarray, t: float, alive=None) -> None:
        """Raise where a guard of ``g`` (``(n_events, *batch)`` at ``t``) is NaN in a live column: a NaN
        guard (a ``sqrt`` gone negative) compares false with zero and would never fire, in silence."""
        bad = np.isnan(g)
        if alive is not None:
            bad &= alive
        if not bad.any():
            return
        e, *column = (int(i) for i in np.argwhere(bad)[0])
        leaf, name, _ = self.info.events[e]
        path, block = self.leaves[leaf]
        where = f" (variant {column[0]})" if column else ""
        raise BlockEvaluationError(
            f"block '{path}' ({type(block).__name__}): guards() returned NaN for event {name.split('.')[-1]!r} at "
            f"t={float(t):.9g}{where}; a guard must be a number (one that is NaN never fires)", block=path, t=float(t),
            stage="guards")

    def _event_blocks(self):
        """``(leaf, event names)`` in the order of ``Hybrid.events``."""
        return self._by_block

    def _guard_value(self, leaf, name, value, batch, t, u) -> np.ndarray:
        path, block = self.leaves[leaf]
        arr = np.asarray(value, dtype=float)
        if arr.ndim == len(batch) + 1 and arr.shape[0] == 1:
            arr = arr[0]
        if arr.shape != batch:
            try:
                arr = np.broadcast_to(arr, batch) if arr.ndim == 0 else None
            except ValueError:
                arr = None
            if arr is None:
                raise BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): guard {name!r} has shape {np.shape(value)}, "
                    f"expected a scalar{' or ' + str(batch) if batch else ''}", block=path, t=t, inputs=u,
                    stage="guards")
        return arr

    def fire(self, t, x: np.ndarray, h: np.ndarray, fired) -> np.ndarray:
        """Apply ``on_event`` for ``fired``: ``(event index, columns)`` pairs, columns a
        boolean ``(B,)`` mask or None for one sample. All from the signals before the events."""
        sig = self.outputs(t, x, h)
        new = x.copy()
        for k, columns in fired:
            leaf, _, event = self.info.events[k]
            sl = self.blocks[self.leaves[leaf][0]]
            u = self.inputs_of(leaf, sig)
            after = self._state(leaf, "on_event", t, new[sl], u, event.name)
            new[sl] = after if columns is None else np.where(columns, after, new[sl])
        return new

    def restart(self, t, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Call ``on_restart`` of every block that has one, in the graph's order
        (signals recomputed after a block changed its state)."""
        if not self.info.restarts:
            return x
        sig = None
        x = x.copy()
        for leaf in self.info.restarts:
            if sig is None:
                sig = self.outputs(t, x, h)
            sl = self.blocks[self.leaves[leaf][0]]
            after = self._state(leaf, "on_restart", t, x[sl], self.inputs_of(leaf, sig))
            if not np.array_equal(after, x[sl]):
                x[sl] = after
                sig = None
        return x

    # -- calling blocks --------------------------------------------------------------------
    def _call(self, leaf: int, stage: str, t, xs, u, *extra):
        block = self.leaves[leaf][1]
        try:
            return getattr(block, stage)(t, xs, u, self.params[leaf], *extra)
        except BlockEvaluationError as exc:
            raise self.plan._named(exc, leaf, block, u, stage, t) from None
        except BlockflowError:
            raise
        except Exception as exc:
            raise self.plan._wrap(exc, leaf, block, u, stage, t) from exc

    def _state(self, leaf: int, stage: str, t, xs, u, *extra) -> np.ndarray:
        """A new state vector from ``update``, ``on_event`` or ``on_restart``, shape-checked."""
        value = self._call(leaf, stage, t, xs, u, *extra)
        path, block = self.leaves[leaf]
        if value is None:
            raise BlockEvaluationError(
                f"block '{path}' ({type(block).__name__}): {stage}() returned None at t={_time(t)}, expected the "
                f"block's whole new state vector ({xs.shape[0]} values{', batch ' + str(xs.shape[1:]) if xs.ndim > 1 else ''}); "
                "is a return missing?", block=path, t=t, inputs=u, stage=stage)
        try:
            return conform(value, xs.shape[0], xs.shape[1:], f"block '{path}' {stage}()")
        except BlockEvaluationError as exc:
            raise BlockEvaluationError(f"{exc} ({type(block).__name__}) at t={t}", block=path, t=t, inputs=u,
                                       stage=stage) from None
        except NoBatchAxis:
            raise BlockEvaluationError(
                f"block '{path}' ({type(block).__name__}): {stage}() returned shape {np.shape(value)} on a batch "
                f"of {xs.shape[1]} columns, expected {xs.shape}: its code must broadcast over the batch axis",
                block=path, t=t, inputs=u, stage=stage) from None

    # -- breakpoints -----------------------------------------------------------------------
    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Every block's breakpoints in ``(t0, t1]``, sorted, without repeats."""
        times = []
        for leaf in self.info.breakpoint_leaves:
            path, block = self.leaves[leaf]
            try:
                found = block.breakpoints(t0, t1, self.params[leaf])
                arr = np.asarray(found, dtype=float).ravel()
            except BlockflowError:
                raise
            except Exception as exc:
                raise BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}) raised {type(exc).__name__} in breakpoints("
                    f"{t0:g}, {t1:g}): {exc}", block=path, t=t0, stage="breakpoints") from exc
            if not np.all(np.isfinite(arr)):
                raise BlockEvaluationError(f"block '{path}' ({type(block).__name__}): breakpoints() returned "
                                           f"non-finite times {arr[~np.isfinite(arr)][:3]}", block=path, t=t0,
                                           stage="breakpoints")
            times.append(arr)
        if not times:
            return np.zeros(0)
        found = np.unique(np.concatenate(times))
        return found[(found > t0) & (found <= t1)]
