"""Helpers to test one block on its own, without building a diagram.

>>> from blockflow.testing import eval_output, eval_deriv
>>> eval_output(Gain(2.0), u=1.5)["y"]
array([3.])
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .block import Block
from .errors import BlockEvaluationError, BlockflowError, ParameterError
from .shapes import conform


def _batch_of(arrays) -> tuple[int, ...]:
    batches = {a.shape[1:] for a in arrays if a.ndim == 2}
    if len(batches) > 1:
        raise BlockflowError(f"inputs and state have different batch sizes {sorted(batches)}")
    return batches.pop() if batches else ()


def _prepare(block: Block, t, x, params: Mapping[str, Any] | None, u: Mapping[str, Any]):
    """Check names and widths, and return (t, x, u, p) as a diagram would pass them."""
    unknown = sorted(set(u) - set(block.inputs))
    if unknown:
        raise BlockflowError(
            f"{type(block).__name__}: no input port(s) {unknown}; inputs are {list(block.inputs)}"
        )
    missing = [name for name in block.inputs if name not in u]
    if missing:
        raise BlockflowError(
            f"{type(block).__name__}: input(s) {missing} not given; pass them as keywords, e.g. {missing[0]}=0.0"
        )
    x = block.x0 if x is None else np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[:1] != (block.n_states,):
        raise BlockflowError(
            f"{type(block).__name__}: x has shape {x.shape}, expected ({block.n_states},) or ({block.n_states}, B)"
        )
    arrays = {name: np.asarray(value, dtype=float) for name, value in u.items()}
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim > 1:
        raise BlockflowError(f"t has shape {t_arr.shape}, expected a float or shape (B,)")
    batch = _batch_of([x, *arrays.values(), *([t_arr[None, :]] if t_arr.ndim == 1 else [])])
    if batch and x.ndim == 1:
        x = np.broadcast_to(x[:, None], (x.shape[0], *batch))
    inputs = {
        name: conform(arrays[name], port.width, batch, f"{type(block).__name__} input {name!r}")
        for name, port in block.inputs.items()
    }
    p = block.param_values()
    for name, value in (params or {}).items():
        if name not in p:
            raise ParameterError(
                f"{type(block).__name__}: no parameter {name!r}; parameters are {list(p)}"
            )
        p[name] = block.check_param_value(name, value)
    return t, x, inputs, p, batch


def eval_output(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
                **u: Any) -> dict[str, np.ndarray]:
    """Evaluate ``block.output`` at ``t``, state ``x`` (default: ``x0``) and inputs ``u``.

    Inputs are keywords by port name; a scalar is broadcast to the port width.
    Any of ``t`` (shape ``(B,)``), ``x`` (``(n, B)``) or the inputs
    (``(width, B)``) may carry the batch axis; the others are broadcast.
    Returns every output as an array of its declared width (and batch).
    """
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    y = block.output(t, x, inputs, p)
    missing = [name for name in block.outputs if name not in y]
    if missing:
        raise BlockEvaluationError(f"{type(block).__name__}.output did not return port(s) {missing}")
    return {
        name: np.array(conform(y[name], port.width, batch, f"{type(block).__name__} output {name!r}"))
        for name, port in block.outputs.items()
    }


def eval_deriv(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
               **u: Any) -> np.ndarray:
    """Evaluate ``block.deriv`` at ``t``, state ``x`` (default: ``x0``) and inputs ``u``."""
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    dx = block.deriv(t, x, inputs, p)
    return np.array(conform(dx, block.n_states, batch, f"{type(block).__name__}.deriv"))
