"""The evaluation plan: the hot path of a compiled diagram.

Built once by the compiler, it evaluates every block's outputs in an order
fixed at compile time and then every stateful block's derivative. Signals
live in one list indexed by integers (the ports were turned into indices at
compile time); each call builds its own input dicts, so one plan may be
evaluated from several threads at once.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError, BlockflowWarning
from ..model.shapes import NoBatchAxis, batch_shape, conform


@dataclass(frozen=True, eq=False)
class OutputStep:
    """Evaluate one block's outputs.

    ``fills`` are (input name, signal index) pairs that make the block's inputs;
    ``missing`` are (input name, width) pairs of inputs not computed yet at
    this step (only in the rare staged schedules), passed as NaN; ``stores``
    are (output name, signal index, width) pairs kept from the result.
    """

    leaf: int
    block: object
    x: slice
    fills: tuple[tuple[str, int], ...]
    missing: tuple[tuple[str, int], ...]
    stores: tuple[tuple[str, int, int], ...]


@dataclass(frozen=True, eq=False)
class DerivStep:
    """Evaluate one stateful block's derivative (``n`` continuous elements)
    into ``dx[out]`` (``out`` is ``x`` unless the block has discrete states)
    and, for a noisy block, its diffusion into ``g[noise]`` (``m`` noisy elements)."""

    leaf: int
    block: object
    x: slice
    n: int
    fills: tuple[tuple[str, int], ...]
    noise: slice = field(default_factory=lambda: slice(0, 0))
    m: int = 0
    out: slice | np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.out is None:
            object.__setattr__(self, "out", self.x)


class EvaluationPlan:
    """Evaluates a flattened diagram at ``(t, x)``.

    ``discrete`` is True when some state is discrete: its derivative is
    zero (only a hybrid plan has them).

    Parameters
    ----------
    paths : list of str
        Hierarchical name of each leaf block (for messages).
    output_steps, deriv_steps : sequences of OutputStep, DerivStep
    n_signals : int
        Number of output ports in the diagram.
    n_noise : int
        Number of noisy state elements.

    Every block call goes through :meth:`_evaluate`: an exception inside block
    code is re-raised as a :class:`BlockEvaluationError` naming the block,
    ``t`` and the inputs; a value of the wrong shape is one too. A block
    whose code does not broadcast over the batch axis (it raises on a
    batch) is evaluated one column at a time instead, with one
    :class:`~blockflow.errors.BlockflowWarning` naming it.
    """

    discrete = False

    def __init__(self, paths, output_steps, deriv_steps, n_signals: int, n_noise: int = 0,
                 discrete: bool = False) -> None:
        self.paths = list(paths)
        self.discrete = discrete           # some states are discrete: their derivative is zero
        self.output_steps = tuple(output_steps)
        self.deriv_steps = tuple(deriv_steps)
        self.noise_steps = tuple(step for step in self.deriv_steps if step.m)
        self.n_signals = n_signals
        self.n_noise = n_noise
        # Leaves found not to broadcast over a batch: evaluated column by column from then
        # on (a memo of a property of the block; adding to a set is atomic, so threads may share it).
        self.per_sample: set[int] = set()

    def outputs(self, t, x: np.ndarray, params) -> list:
        """Every output port's value, as a list indexed by signal number."""
        batch = batch_shape(x)
        sig = [None] * self.n_signals
        for step in self.output_steps:
            u = {name: sig[src] for name, src in step.fills}
            for name, width in step.missing:
                u[name] = np.full((width, *batch), np.nan)
            values = self._outputs_of(step, t, x[step.x], u, params[step.leaf], batch)
            for (_, idx, _), value in zip(step.stores, values, strict=True):
                sig[idx] = value
        return sig

    def _outputs_of(self, step, t, x, u, p, batch) -> list:
        """The checked values of ``step.stores`` (``(name, where, width)``) from ``output()``."""
        leaf, block = step.leaf, step.block
        try:
            y = self._evaluate(leaf, block, "output", t, x, u, p, batch)
        except BlockEvaluationError:
            if not step.missing:
                raise
            # A staged step: the placeholders for inputs not computed yet are NaN, to show an
            # undeclared read; a block that refuses NaN gets zeros (no output it gives reads them).
            for name, width in step.missing:
                u[name] = np.zeros((width, *batch))
            y = self._evaluate(leaf, block, "output", t, x, u, p, batch)
        try:
            return self._checked(y, step.stores, leaf, block, batch, t, u)
        except NoBatchAxis as exc:
            y = self._fallback(leaf, block, "output", t, x, u, p, batch, exc)
            return self._checked(y, step.stores, leaf, block, batch, t, u)

    def _checked(self, y, stores, leaf: int, block, batch, t, u) -> list:
        out = []
        for name, _, width in stores:
            value = self._port(y, name, leaf, block, t, u)
            if value.__class__ is not np.ndarray or value.shape != (width, *batch) or value.dtype.kind == "c":
                value = self._conform(value, width, batch, leaf, f"output {name!r}", t, u)
            out.append(value)
        return out

    def rhs(self, t, x: np.ndarray, params) -> np.ndarray:
        """The time derivative of the flat state ``x``."""
        return self._derivatives(t, x, params, self.outputs(t, x, params))

    def drift_diffusion(self, t, x: np.ndarray, params) -> tuple[np.ndarray, np.ndarray]:
        """Both, from one pass over the outputs."""
        sig = self.outputs(t, x, params)
        return self._derivatives(t, x, params, sig), self._diffusions(t, x, params, sig)

    def additive_diffusion(self, t, x: np.ndarray, params) -> np.ndarray:
        """Noise intensities at time ``t`` without an outputs pass.

        Valid only for additive noise, whose ``g`` reads neither ``x`` nor
        ``u``: the blocks get zero inputs.
        """
        return self._call_steps(self.noise_steps, "diffusion", t, x, params, None)

    def _derivatives(self, t, x, params, sig) -> np.ndarray:
        return self._call_steps(self.deriv_steps, "deriv", t, x, params, sig)

    def _diffusions(self, t, x, params, sig) -> np.ndarray:
        return self._call_steps(self.noise_steps, "diffusion", t, x, params, sig)

    def _call_steps(self, steps, stage: str, t, x, params, sig, out=None) -> np.ndarray:
        """Call ``deriv`` or ``diffusion`` of each step into one array (``out``,
        or a new one); inputs come from ``sig``, or are zeros when it is None."""
        batch = x.shape[1:]
        noise = stage == "diffusion"
        if out is None:
            # Discrete states have no derivative: zeros there (only a hybrid plan has them).
            make = np.zeros if self.discrete and not noise else np.empty
            out = make(((self.n_noise if noise else x.shape[0]), *batch))
        for step in steps:
            if sig is not None:
                u = {name: sig[src] for name, src in step.fills}
            else:
                u = {name: np.zeros((port.width, *batch)) for name, port in step.block.inputs.items()}
            xs, p = x[step.x], params[step.leaf]
            d = self._evaluate(step.leaf, step.block, stage, t, xs, u, p, batch)
            width = step.m if noise else step.n
            if d.__class__ is not np.ndarray or d.shape != (width, *batch) or d.dtype.kind == "c":
                try:
                    d = self._conform(d, width, batch, step.leaf, stage, t, u)
                except NoBatchAxis as exc:
                    d = self._fallback(step.leaf, step.block, stage, t, xs, u, p, batch, exc)
            out[step.noise if noise else step.out] = d
        return out

    # -- calling blocks -------------------------------------------------------------
    def _evaluate(self, leaf: int, block, stage: str, t, x, u, p, batch):
        """``block.<stage>(t, x, u, p)`` with errors named; see the class docstring."""
        if leaf in self.per_sample and batch:
            return self._sample_by_sample(leaf, block, stage, t, x, u, p, batch)
        try:
            return getattr(block, stage)(t, x, u, p)
        except NoBatchAxis as exc:
            if not batch:
                raise self._named(exc, leaf, block, u, stage, t) from None
            reason: Exception = exc
        except BlockEvaluationError as exc:
            raise self._named(exc, leaf, block, u, stage, t) from None
        except BlockflowError:
            raise
        except Exception as exc:
            if not batch:
                raise self._wrap(exc, leaf, block, u, stage, t) from exc
            reason = exc
        # It failed on a batch: it may be code that handles one sample only.
        return self._fallback(leaf, block, stage, t, x, u, p, batch, reason)

    def _fallback(self, leaf: int, block, stage: str, t, x, u, p, batch, reason: Exception):
        """Evaluate one column at a time from now on, saying so once."""
        result = self._sample_by_sample(leaf, block, stage, t, x, u, p, batch)
        if leaf not in self.per_sample:
            self.per_sample.add(leaf)
            what = ("returned a value without the batch axis" if isinstance(reason, NoBatchAxis)
                    else f"raised {type(reason).__name__}")
            warnings.warn(
                f"block '{self.paths[leaf]}' ({type(block).__name__}) {what} when evaluated on a batch "
                f"of {batch[0]} columns, so it is evaluated one sample at a time (slow): its code does not "
                "broadcast over the trailing batch axis (float() casts, Python if on values, math.* on arrays, "
                "reductions without axis=0); blockflow.testing.check_block(block) shows where (rule 'batch')",
                BlockflowWarning, stacklevel=3)
        return result

    def _sample_by_sample(self, leaf: int, block, stage: str, t, x, u, p, batch):
        """Evaluate a block one batch column at a time and stack the columns."""
        width = batch[0]
        times = np.broadcast_to(np.asarray(t, dtype=float), (width,))
        declared = block.params
        columns = []
        for b in range(width):
            ub = {name: value[..., b] for name, value in u.items()}
            pb = {name: (value[..., b] if np.ndim(value) > declared[name].default.ndim else value)
                  for name, value in p.items()}
            tb = float(times[b])
            try:
                columns.append(getattr(block, stage)(tb, x[:, b], ub, pb))
            except BlockEvaluationError as exc:
                raise self._named(exc, leaf, block, ub, stage, tb) from None
            except BlockflowError:
                raise
            except Exception as exc:
                raise self._wrap(exc, leaf, block, ub, stage, tb) from exc
        if stage != "output":
            n = block.n_continuous if stage == "deriv" else block.n_noise
            return np.stack([self._conform(c, n, (), leaf, stage, float(times[b]), u)
                             for b, c in enumerate(columns)], axis=-1)
        out = {}
        for name, port in block.outputs.items():
            out[name] = np.stack([
                self._conform(self._port(c, name, leaf, block, float(times[b]), u), port.width, (), leaf,
                              f"output {name!r}", float(times[b]), u)
                for b, c in enumerate(columns)], axis=-1)
        return out

    def _port(self, y, name: str, leaf: int, block, t, u):
        """Output port ``name`` from what ``output()`` returned."""
        try:
            return y[name]
        except (KeyError, TypeError, IndexError):
            got = f"keys {list(y)}" if isinstance(y, dict) else f"a {type(y).__name__}"
            raise BlockEvaluationError(
                f"block '{self.paths[leaf]}' ({type(block).__name__}): output() returned {got}; it must "
                f"return a dict with every declared output {list(block.outputs)}",
                block=self.paths[leaf], t=t, inputs=u, stage="output") from None

    def _conform(self, value, width: int, batch, leaf: int, what: str, t, u) -> np.ndarray:
        try:
            return conform(value, width, batch, f"block '{self.paths[leaf]}' {what}")
        except NoBatchAxis:
            raise            # the caller evaluates the block one column at a time
        except BlockEvaluationError as exc:
            raise BlockEvaluationError(f"{exc} at t={_short(t)}", block=self.paths[leaf], t=t, inputs=u,
                                       stage=what.split()[0]) from None

    def _named(self, exc: BlockEvaluationError, leaf: int, block, u, stage: str, t) -> BlockEvaluationError:
        """A BlockEvaluationError raised by block code (a shape check inside a
        library block, say), with the block's name and ``t`` added if missing."""
        if exc.block:
            return exc
        path = self.paths[leaf]
        return BlockEvaluationError(f"block '{path}' ({type(block).__name__}): {exc} at t={_short(t)}",
                                    block=path, t=t, inputs=dict(u), stage=stage)

    def _wrap(self, exc: Exception, leaf: int, block, u, stage: str, t) -> BlockEvaluationError:
        path = self.paths[leaf]
        inputs = dict(u)
        if isinstance(exc, KeyError) and stage == "output":
            key = exc.args[0] if exc.args else None
            if key in block.inputs:
                return BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): output() read input {key!r}, which no "
                    f"output lists in depends_on; add {key!r} to depends_on of the outputs that read it",
                    block=path, t=t, inputs=inputs, stage=stage)
            if key in block.outputs:
                return BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): output() did not return port {key!r}; "
                    f"it must return every declared output {list(block.outputs)}",
                    block=path, t=t, inputs=inputs, stage=stage)
        shown = ", ".join(f"{k}={_short(v)}" for k, v in inputs.items())
        return BlockEvaluationError(
            f"block '{path}' ({type(block).__name__}) raised {type(exc).__name__} in {stage}() "
            f"at t={_short(t)} with inputs {{{shown}}}: {exc}",
            block=path, t=t, inputs=inputs, stage=stage)

    # -- diagnosis ------------------------------------------------------------------
    def first_nonfinite(self, t, x: np.ndarray, params, column: int | None = None) -> NonFinite | None:
        """Where the first non-finite value arises at ``(t, x)``: the state, or
        the first block (in evaluation order) whose output, derivative or
        diffusion is NaN or infinite; None when everything is finite.

        ``column`` restricts the check to one batch column.
        """
        def pick(value) -> np.ndarray:
            value = np.asarray(value)
            return value[..., column] if column is not None and value.ndim > 1 else value

        def bad(value) -> bool:
            return not np.all(np.isfinite(pick(value)))

        def first_row(values) -> int:
            values = pick(values)
            return int(np.flatnonzero(~np.all(np.isfinite(values.reshape(values.shape[0], -1)), axis=1))[0])

        with np.errstate(all="ignore"):
            if bad(x):
                return NonFinite(None, "state", None, None, {}, first_row(x))
            sig = self.outputs(t, x, params)
            for step in self.output_steps:
                for name, idx, _ in step.stores:
                    if bad(sig[idx]):
                        inputs = {p: pick(sig[src]) for p, src in step.fills}
                        return NonFinite(self.paths[step.leaf], "output", name, pick(sig[idx]), inputs,
                                         self._reached_row(t, x, params, sig, bad, first_row))
            row = self._reached_row(t, x, params, sig, bad, first_row)
            if row is not None:
                step = next(s for s in self.deriv_steps if s.x.start <= row < s.x.stop)
                inputs = {p: pick(sig[src]) for p, src in step.fills}
                return NonFinite(self.paths[step.leaf], "deriv", None, None, inputs, row)
            g = self._diffusions(t, x, params, sig) if self.noise_steps else None
            if g is not None and bad(g):
                k = first_row(g)
                step = next(s for s in self.noise_steps if s.noise.start <= k < s.noise.stop)
                inputs = {p: pick(sig[src]) for p, src in step.fills}
                return NonFinite(self.paths[step.leaf], "diffusion", None, None, inputs, None)
        return None

    def _reached_row(self, t, x, params, sig, bad, first_row):
        """The first state whose derivative is not finite (None if all are)."""
        d = self._derivatives(t, x, params, sig)
        return first_row(d) if bad(d) else None


@dataclass(frozen=True)
class NonFinite:
    """Where a non-finite value arose (see :meth:`EvaluationPlan.first_nonfinite`).

    ``stage`` is ``"state"`` (the state itself), ``"output"`` (``port`` of
    ``block``, from finite inputs), ``"deriv"`` or ``"diffusion"`` (of
    ``block``, from finite inputs and state); ``row`` is the first state
    element whose derivative (or value, for ``"state"``) is not finite.
    """

    block: str | None
    stage: str
    port: str | None
    value: object
    inputs: dict
    row: int | None

    def describe(self, labels) -> str:
        """The finding in words; ``labels`` are the state labels."""
        state = f"'{labels[self.row]}'" if self.row is not None else None
        if self.stage == "state":
            return f"state {state} is not finite"
        shown = ", ".join(f"{k}={_short(v)}" for k, v in self.inputs.items())
        given = f" for inputs {{{shown}}}" if shown else ""
        if self.stage == "output":
            text = f"block '{self.block}' output {self.port!r} is {_short(self.value)}{given}"
        elif self.stage == "deriv":
            text = f"block '{self.block}' deriv() is not finite{given}"
        else:
            text = f"block '{self.block}' diffusion() is not finite{given}"
        if state is not None and self.stage != "deriv":
            text += f"; it makes the derivative of {state} non-finite"
        elif state is not None:
            text += f" (the derivative of {state})"
        return text


def _short(value) -> str:
    return np.array2string(np.asarray(value), precision=4, threshold=8)
