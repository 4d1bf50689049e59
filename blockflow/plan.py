"""The evaluation plan: the hot path of a compiled diagram.

Built once by the compiler, it evaluates every block's outputs in an order
fixed at compile time and then every stateful block's derivative. Inputs are
handed over through per-block dicts allocated once, signals live in one list
indexed by integers, and nothing is looked up by string while it runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import BlockEvaluationError, BlockflowError
from .shapes import batch_shape, conform


@dataclass(frozen=True, eq=False)
class OutputStep:
    """Evaluate one block's outputs.

    ``fills`` are (input name, signal index) pairs copied into ``u`` first;
    ``missing`` are (input name, width) pairs of inputs not computed yet at
    this step (only in the rare staged schedules), passed as NaN; ``stores``
    are (output name, signal index, width) pairs kept from the result.
    """

    leaf: int
    block: object
    x: slice
    u: dict
    fills: tuple[tuple[str, int], ...]
    missing: tuple[tuple[str, int], ...]
    stores: tuple[tuple[str, int, int], ...]


@dataclass(frozen=True, eq=False)
class DerivStep:
    """Evaluate one stateful block's derivative into ``dx[x]`` and, for a
    noisy block, its diffusion into ``g[noise]`` (``m`` noisy elements)."""

    leaf: int
    block: object
    x: slice
    n: int
    u: dict
    fills: tuple[tuple[str, int], ...]
    noise: slice = field(default_factory=lambda: slice(0, 0))
    m: int = 0


class EvaluationPlan:
    """Evaluates a flattened diagram at ``(t, x)``.

    Parameters
    ----------
    paths : list of str
        Hierarchical name of each leaf block (for messages).
    output_steps, deriv_steps : sequences of OutputStep, DerivStep
    n_signals : int
        Number of output ports in the diagram.
    """

    def __init__(self, paths, output_steps, deriv_steps, n_signals: int, n_noise: int = 0) -> None:
        self.paths = list(paths)
        self.output_steps = tuple(output_steps)
        self.deriv_steps = tuple(deriv_steps)
        self.noise_steps = tuple(step for step in self.deriv_steps if step.m)
        self.n_signals = n_signals
        self.n_noise = n_noise

    def outputs(self, t, x: np.ndarray, params) -> list:
        """Every output port's value, as a list indexed by signal number."""
        batch = batch_shape(x)
        sig = [None] * self.n_signals
        step = None
        try:
            for step in self.output_steps:
                u = step.u
                for name, src in step.fills:
                    u[name] = sig[src]
                for name, width in step.missing:
                    u[name] = np.full((width, *batch), np.nan)
                y = step.block.output(t, x[step.x], u, params[step.leaf])
                for name, idx, width in step.stores:
                    value = y[name]
                    if value.__class__ is not np.ndarray or value.shape != (width, *batch):
                        value = conform(value, width, batch, f"block '{self.paths[step.leaf]}' output {name!r}")
                    sig[idx] = value
        except BlockflowError:
            raise
        except Exception as exc:
            raise self._wrap(exc, step, "output", t) from exc
        return sig

    def rhs(self, t, x: np.ndarray, params) -> np.ndarray:
        """The time derivative of the flat state ``x``."""
        return self._derivatives(t, x, params, self.outputs(t, x, params))

    def diffusion(self, t, x: np.ndarray, params) -> np.ndarray:
        """Noise intensities of the noisy state elements, ``(n_noise,)`` or ``(n_noise, B)``."""
        return self._diffusions(t, x, params, self.outputs(t, x, params))

    def drift_diffusion(self, t, x: np.ndarray, params) -> tuple[np.ndarray, np.ndarray]:
        """Both, from one pass over the outputs."""
        sig = self.outputs(t, x, params)
        return self._derivatives(t, x, params, sig), self._diffusions(t, x, params, sig)

    def additive_diffusion(self, t, x: np.ndarray, params) -> np.ndarray:
        """Noise intensities at time ``t`` without an outputs pass.

        Valid only for additive noise, whose ``g`` reads neither ``x`` nor
        ``u``: the blocks get the inputs of the last evaluation.
        """
        return self._call_steps(self.noise_steps, "diffusion", t, x, params, None)

    def _derivatives(self, t, x, params, sig) -> np.ndarray:
        return self._call_steps(self.deriv_steps, "deriv", t, x, params, sig)

    def _diffusions(self, t, x, params, sig) -> np.ndarray:
        return self._call_steps(self.noise_steps, "diffusion", t, x, params, sig)

    def _call_steps(self, steps, stage: str, t, x, params, sig, out=None) -> np.ndarray:
        """Call ``deriv`` or ``diffusion`` of each step into one array (``out``,
        or a new one); inputs are refilled from ``sig`` unless it is None."""
        batch = x.shape[1:]
        noise = stage == "diffusion"
        if out is None:
            out = np.empty(((self.n_noise if noise else x.shape[0]), *batch))
        step = None
        try:
            for step in steps:
                u = step.u
                if sig is not None:
                    for name, src in step.fills:
                        u[name] = sig[src]
                d = getattr(step.block, stage)(t, x[step.x], u, params[step.leaf])
                width = step.m if noise else step.n
                if d.__class__ is not np.ndarray or d.shape != (width, *batch):
                    d = conform(d, width, batch, f"block '{self.paths[step.leaf]}' {stage}")
                out[step.noise if noise else step.x] = d
        except BlockflowError:
            raise
        except Exception as exc:
            raise self._wrap(exc, step, stage, t) from exc
        return out

    def _wrap(self, exc: Exception, step, stage: str, t) -> BlockEvaluationError:
        path = self.paths[step.leaf]
        inputs = dict(step.u)
        if isinstance(exc, KeyError) and stage == "output":
            key = exc.args[0] if exc.args else None
            block = step.block
            if key in block.inputs:
                return BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): output() read input {key!r}, which no "
                    f"output lists in depends_on; add {key!r} to depends_on of the outputs that read it",
                    block=path, t=t, inputs=inputs)
            if key in block.outputs:
                return BlockEvaluationError(
                    f"block '{path}' ({type(block).__name__}): output() did not return port {key!r}; "
                    f"it must return every declared output {list(block.outputs)}",
                    block=path, t=t, inputs=inputs)
        shown = ", ".join(f"{k}={np.array2string(np.asarray(v), precision=4, threshold=8)}" for k, v in inputs.items())
        return BlockEvaluationError(
            f"block '{path}' ({type(step.block).__name__}) raised {type(exc).__name__} in {stage}() "
            f"at t={t!r} with inputs {{{shown}}}: {exc}",
            block=path, t=t, inputs=inputs)
