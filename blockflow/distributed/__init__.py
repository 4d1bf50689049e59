"""Distributed sweeps and ensembles: one batched run, split into chunks on an executor.

``simulate(model, span, params=..., n_paths=..., executor=client)`` calls
:func:`run_distributed`. The batch's columns -- V parameter variants times
P SDE paths, column ``v * P + k`` being path k of variant v -- are split
into chunks of about ``chunk_size`` columns. A chunk is a rectangle: a
range of variants with all their paths, or, when ``P >= chunk_size``, one
variant and a range of its paths (see :func:`plan_chunks`); so each chunk
is a range of columns. Each chunk is one task, an ordinary batched
``simulate`` call on a worker (its parameters sliced on their trailing
batch axis, its paths chosen by ``n_paths`` and ``first_path``), and the
records the workers send back are assembled, in column order, into one
:class:`SimulationResult`.

Path k of an SDE ensemble is a function of (seed, k, t) only, and every
column integrates on its own steps, so the result does not depend on the
executor, the chunk size or the worker count: it equals the local run of the
same call to rounding (SDE paths bit for bit).

Executors
---------
A ``dask.distributed.Client`` (any cluster: ``LocalCluster``, a scheduler
address, dask-jobqueue, Kubernetes), a ``ProcessPoolExecutor``, a
``ThreadPoolExecutor`` or any other ``concurrent.futures.Executor``. The
model travels as bytes pickled once per call: with cloudpickle for dask
(lambdas and classes of ``__main__`` travel by value), with the standard
pickle for every other process executor (functions must be importable by
name on the workers); threads share the compiled system, nothing is
pickled. Each worker process compiles a model once and keeps it (keyed by
a digest of those bytes), so a sweep compiles once per worker, not once per
chunk.

Faults
------
* A model that cannot be pickled is refused before anything runs, with a
  :class:`DistributedError` naming the block and what in it failed.
* A worker that dies: dask reruns its tasks on other workers (each task
  ``retries=`` :data:`RETRIES` times); a ``ProcessPoolExecutor`` breaks
  (``BrokenProcessPool``), and the chunks it lost are run again on a fresh
  pool of the same size, closed afterwards (another broken executor: the lost
  chunks run here, in this process). The pool passed in stays broken:
  ``concurrent.futures`` pools cannot be repaired. Either way the result is
  complete and equal to the local run.
* A block that raises: the worker runs the chunk's columns one at a time to
  find the first one that raises, and :class:`VariantError` is raised here
  with its index, grid index and parameter values and the block's message:
  the first column that raises (once the chunks before its chunk are in;
  those after it are cancelled, nothing waits for them).
* An invalid option (``rtol=-1``) raises the same ParameterError as a
  local run; so does an executor that is shut down (a pool after
  ``shutdown()``, a closed Client), saying so.
* A dask cluster with no workers: a :class:`~blockflow.errors.BlockflowWarning`
  says so, and the run waits for the workers the cluster may add (``scale``,
  adaptive clusters); the progress display says it is waiting.
* Chunks that stop early (Zeno, divergence) report fewer times than the
  others; their columns read NaN at the times after their end, as in a
  local batch.

Progress
--------
``progress=True`` shows chunks done / total on stderr
(:class:`~blockflow.results.progress.ChunkProgress`), and "waiting: the
cluster has no workers" until the first chunk is back from a cluster that
had none; the workers' runs never show their own.

Modules
-------
:mod:`~blockflow.distributed.chunks` (the chunks and their size),
:mod:`~blockflow.distributed.worker` (what travels, and a chunk's run on a
worker), :mod:`~blockflow.distributed.pickling` (the model as bytes),
:mod:`~blockflow.distributed.executors` (dask and ``concurrent.futures``),
:mod:`~blockflow.distributed.assemble` (the records as one result); this
module has the run. The errors are in :mod:`blockflow.errors`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from ..errors import DistributedError, DistributedExtraError, ParameterError, VariantError
from ..model.diagram import Diagram
from ..results.progress import ChunkProgress
from ..results.result import SimulationResult
from ..run.local import system_of
from ..run.options import RunOptions
from ..runtime.system import System
from ..solvers.ode_batch import DEFAULT_SAMPLES
from ..solvers.sde import SDE_METHODS
from .assemble import _assemble, _ColumnNames, _raised
from .chunks import CHUNKS_PER_WORKER, MIN_CHUNK, Chunk, default_chunk_size, plan_chunks
from .executors import DISTRIBUTED_EXTRA, RETRIES, _runner_for, local_cluster, require_distributed
from .pickling import _payload
from .worker import _SYSTEMS as _SYSTEMS  # the worker's compiled models (tests read them on the workers)
from .worker import SYSTEMS_KEPT, _Record, _Task, run_chunk

__all__ = [
    "CHUNKS_PER_WORKER", "DEFAULT_SAMPLES", "DISTRIBUTED_EXTRA", "MIN_CHUNK", "RETRIES", "SYSTEMS_KEPT", "Chunk",
    "DistributedError", "DistributedExtraError", "VariantError", "default_chunk_size", "local_cluster",
    "plan_chunks", "require_distributed", "run_batch", "run_chunk", "run_distributed",
]


def run_distributed(model: Diagram | System, tspan, *, executor, chunk_size: int | None = None,
                    params: Mapping[str, Any] | None = None, grid=None, n_paths: int = 1, first_path: int = 0,
                    seed: int | None = None, keep=None, progress: bool | str = False,
                    options: Mapping[str, Any] | None = None) -> SimulationResult:
    """Run a batch (variants x paths) in chunks on ``executor``; one result, as a local run's.

    ``simulate(..., executor=...)`` calls it; see the module docstring for
    the chunks, the executors and the faults.

    Parameters
    ----------
    model : Diagram or System
        What to run.
    tspan : (t0, t1)
        Time span.
    executor : dask.distributed.Client or concurrent.futures.Executor
        Where the chunks run.
    chunk_size : int, optional
        Columns per chunk, about (default :func:`default_chunk_size` of
        the executor's workers).
    params : mapping, optional
        Parameter overrides; values with a trailing batch axis of length V
        make V variants (a grid already flattened, see
        :meth:`blockflow.grid.Grid.flat`).
    grid : Grid, optional
        The grid ``params`` came from: the result's variant axes, and the
        grid index and values in a :class:`VariantError`.
    n_paths, first_path : int
        SDE paths per variant: the seed's paths ``first_path`` ..
        ``first_path + n_paths - 1``.
    seed : int, optional
        The Brownian seed. None draws one here (every chunk must use the
        same); the result's ``seed`` is the one drawn.
    keep : str or sequence of str, optional
        Passed to every chunk's ``simulate``: only these are computed and sent back.
    progress : bool or "auto"
        Chunks done / total on stderr.
    options : mapping, optional
        Every other ``simulate`` keyword (``method``, ``rtol``, ``atol``,
        ``t_eval``, ``x0``, ``inputs``, ``divergence_bound``, ``dt``,
        ``noise``, ``max_step``, ``first_step``, ``tstops``). ``t_eval`` of an
        ODE batch defaults to :data:`DEFAULT_SAMPLES` even times, as a local
        batch's (every chunk must report at the same times; a local hybrid
        batch records its shared steps instead, which no split can repeat:
        give ``t_eval`` to compare the two). A chunk that stops early reports
        only the times up to its end; its columns read NaN after it.

    Returns
    -------
    SimulationResult
        Arrays in column order with ``batch_shape = grid.shape`` or
        ``(V,)`` (then ``(P,)`` for an ensemble); ``status`` the worst of the
        chunks' (``"failed"`` > ``"diverged"`` > the others), the message
        saying how many columns and which first; ``nfev`` summed,
        ``n_steps`` and ``n_rejected`` the most of any chunk; ``system`` the
        model compiled here with all the parameters.

    Raises
    ------
    ParameterError
        An executor or chunk size not accepted (an executor that is shut
        down too), or an invalid value.
    DistributedError
        A model that cannot be sent to the workers; a chunk lost on the cluster.
    VariantError
        A variant (or path) whose blocks raise.

    Warns
    -----
    BlockflowWarning
        A dask cluster with no workers (the run waits for them).
    """
    options = dict(options or {})
    inputs, x0 = options.pop("inputs", None), options.pop("x0", None)
    options.pop("progress", None)
    run = RunOptions.build(tspan, n_paths=n_paths, first_path=first_path, seed=seed, keep=keep, progress=progress,
                           stacklevel=2, **options)
    return run_batch(model, run, executor=executor, chunk_size=chunk_size, params=params, grid=grid, inputs=inputs,
                     x0=x0)


def run_batch(model: Diagram | System, options: RunOptions, *, executor, chunk_size: int | None = None,
              params: Mapping[str, Any] | None = None, grid=None, inputs: Mapping[str, Any] | None = None,
              x0: Any = None) -> SimulationResult:
    """:func:`run_distributed` from checked options (what ``simulate(..., executor=...)`` calls).

    Parameters
    ----------
    model : Diagram or System
        What to run.
    options : RunOptions
        From :meth:`RunOptions.build`; each chunk runs a copy with its own paths.
    executor : dask.distributed.Client or concurrent.futures.Executor
        Where the chunks run.
    chunk_size : int, optional
        Columns per chunk, about.
    params : mapping, optional
        Parameter overrides (a grid already flattened), ``grid`` the grid they came from.
    inputs, x0 : optional
        As for ``simulate``.

    Returns
    -------
    SimulationResult
        As :func:`run_distributed`'s.
    """
    runner = _runner_for(executor)
    chunk_size = _check_chunk_size(chunk_size)
    t0, t1 = options.tspan
    n_paths, first_path = options.n_paths, options.first_path
    local = system_of(model, inputs)     # with the diagram's compile cache
    full = local.with_params(params)
    start = full.initial_state(x0) if x0 is not None else None
    if start is not None and start.ndim == 2:    # a batch of initial states is a batch by itself
        full = full.with_batch(start.shape[1])
    batched = _batched_names(full)
    n_variants = full.param_batch or 1
    if grid is not None and grid.size != n_variants:
        raise ParameterError(f"simulate: the grid has {grid.size} points but params carry {n_variants} "
                             "variants; pass params=grid.flat() with grid=grid", name="grid", value=grid)
    options = options.for_system(full)             # every option checked here, before anything travels
    sde, seed = options.sde, options.seed
    if sde and seed is None:            # one seed for every chunk, or their paths would not be one ensemble's
        seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0])
    columns = n_variants * n_paths
    t_eval = options.t_eval
    if not sde and t_eval is None and columns > 1:
        # Chunks must report at the same times (as a local batch does: blockflow.solvers.ode_batch).
        t_eval = np.linspace(t0, t1, DEFAULT_SAMPLES)
    progress = options.progress
    chunk_options = replace(options, seed=seed, t_eval=t_eval, progress=False)   # the workers show no bar
    payload = _payload(model, inputs, local, runner)
    chunks = plan_chunks(n_variants, n_paths, chunk_size or default_chunk_size(columns, runner.workers))
    names = set(params or {}) | set(batched)
    tasks = [_task_of(chunk, full, names, batched, start, chunk_options) for chunk in chunks]

    records: dict[int, _Record] = {}
    bar = ChunkProgress.make(progress, len(tasks), f"simulate ({runner.name})")

    failures: dict[int, _Record] = {}

    if bar is not None and runner.waiting:          # said at once, until the first chunk is back
        bar.note = "waiting: the cluster has no workers"
        bar.update(0)

    def done(record: _Record) -> None:
        (records if record.failure is None else failures)[record.number] = record
        if bar is not None:
            bar.note = ""
            bar.update(len(records) + len(failures))
        # The first chunk (in column order) that raised, once every chunk before it is in: the first
        # column that raises, whatever the order the chunks end in; the chunks after it are cancelled.
        first = min(failures, default=None)
        if first is not None and all(number in records for number in range(first)):
            raise _raised(failures[first], chunks[first], grid, full, batched, first_path, n_variants, n_paths)

    try:
        runner.run(payload, tasks, done)
    finally:
        if bar is not None:
            bar.close()
    ordered = [records[chunk.number] for chunk in chunks]
    system = full.repeat_batch(n_paths) if ordered[0].method in SDE_METHODS else full
    variant_shape = grid.shape if grid is not None else ((n_variants,) if full.param_batch else ())
    batch_shape = variant_shape + ((n_paths,) if n_paths > 1 else ())
    return _assemble(ordered, chunks, system, batch_shape, n_paths, first_path, seed if sde else None, grid,
                     _ColumnNames(grid, full, batched, first_path, n_variants, n_paths))


def _check_chunk_size(chunk_size) -> int | None:
    if chunk_size is None:
        return None
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int | np.integer) or chunk_size < 1:
        raise ParameterError(f"simulate: chunk_size got {chunk_size!r}, expected None or an integer >= 1 "
                             "(columns, variants x paths, per chunk)", name="chunk_size", value=chunk_size)
    return int(chunk_size)


def _batched_names(system: System) -> tuple[str, ...]:
    """The parameters of ``system`` that carry a trailing batch axis."""
    blocks = dict(system.leaves)
    out = []
    for name, value in system.params.items():
        path, pname = name.rsplit(".", 1)
        if value.ndim > blocks[path].params[pname].default.ndim:
            out.append(name)
    return tuple(out)


def _task_of(chunk: Chunk, full: System, names, batched, start, options: RunOptions) -> _Task:
    """The chunk's call: its slice of every batched parameter (a batch even of one) and of x0, its paths."""
    v = chunk.variants
    picked = slice(v.start, v.stop, v.step)        # a view, not a copy
    params = {name: (full.params[name][..., picked] if name in batched else full.params[name]) for name in names}
    x0 = start[:, picked] if start is not None and start.ndim == 2 else start
    mine = replace(options, n_paths=chunk.n_chunk_paths, first_path=options.first_path + chunk.paths[0])
    return _Task(chunk, params, tuple(batched), x0, mine)
