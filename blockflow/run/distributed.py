"""A batch split into chunks on an executor: the pipeline's entry to :mod:`blockflow.distributed`
(chunks, executors, workers and assembly live there; each chunk is a :func:`.local.run_local` on a worker)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..distributed import run_batch
from ..results.result import SimulationResult
from .local import flat_params
from .options import RunOptions

__all__ = ["run_distributed"]


def run_distributed(model, options: RunOptions, *, executor, chunk_size: int | None = None, params=None,
                    x0: Any = None, inputs: Mapping[str, Any] | None = None) -> SimulationResult:
    """``simulate(..., executor=executor)``: the batch's columns in chunks on ``executor``, one result.

    Parameters
    ----------
    model : Diagram or System
        What to run.
    options : RunOptions
        simulate's checked options.
    executor : dask.distributed.Client or concurrent.futures.Executor
        Where the chunks run.
    chunk_size : int, optional
        Columns (variants x paths) per chunk.
    params : mapping or Grid, optional
        Parameter overrides (a grid gives the result's variant axes).
    x0, inputs : optional
        As for ``simulate``.

    Returns
    -------
    SimulationResult
    """
    params, grid = flat_params(params)
    return run_batch(model, options, executor=executor, chunk_size=chunk_size, params=params, grid=grid,
                     inputs=inputs, x0=x0)
