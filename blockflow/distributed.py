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
  local run.

Progress
--------
``progress=True`` shows chunks done / total on stderr
(:class:`~blockflow.results.progress.ChunkProgress`); the workers' runs never
show their own.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import io
import math
import os
import pickle
import threading
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from itertools import pairwise
from types import SimpleNamespace
from typing import Any

import numpy as np

from .compiler.build import compile as compile_diagram
from .errors import BlockflowError, ParameterError
from .model.diagram import Diagram
from .results.progress import ChunkProgress
from .results.result import Kept, SimulationResult
from .runtime.system import System
from .solvers.hybrid import EventRecord
from .solvers.sde import SDE_METHODS

#: How to install what dask-based functions need (said by every error about it).
DISTRIBUTED_EXTRA = 'pip install -e ".[distributed]"'
#: The fewest columns of a default chunk. A batched run costs about ``steps x (c0 + c1 B)``: a fixed cost
#: per step (the Python loop, the calls) and one per column; for Rohrs' loop (7 states) c0 / c1 is about
#: 130 columns, so a chunk much smaller than that spends most of its time on the loop, not the columns.
MIN_CHUNK = 64
#: Default chunks per worker: the executor hands the next chunk to the first worker free, so a worker
#: whose chunks end early (their columns diverged) takes more of them.
CHUNKS_PER_WORKER = 4
#: Times a chunk is tried again after its worker died (dask's ``retries=``; fresh process pools).
RETRIES = 3
#: Compiled models a worker process keeps (the most recent ones).
SYSTEMS_KEPT = 4
#: Default report times of an ODE run on chunks (every chunk reports at the same times).
DEFAULT_SAMPLES = 1001

# The worst status of a chunk is the status of the run: failed > diverged > everything else.
_STATUS_RANK = {"success": 0, "terminated": 1, "zeno": 2, "diverged": 3, "failed": 4}


class DistributedError(BlockflowError):
    """A run could not be distributed: the model cannot be sent, or a chunk was lost.

    Parameters
    ----------
    message : str
        The message.
    block : str or None
        Kept as the attribute of the same name.
    chunk : int or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    block : str or None
        The block that cannot be pickled (hierarchical name), if that is the reason.
    chunk : int or None
        The number of the chunk that was lost, if that is the reason (the message says its variants).
    """

    def __init__(self, message: str = "", *, block: str | None = None, chunk: int | None = None):
        super().__init__(message)
        self.block = block
        self.chunk = chunk


class DistributedExtraError(BlockflowError, ImportError):
    """dask (``distributed``) is needed and not installed; the message says how to install it."""


class VariantError(BlockflowError):
    """One column of a distributed batch raised (a block's code, for that variant or path).

    Parameters
    ----------
    message : str
        The message.
    index : int or None
        Kept as the attribute of the same name.
    path : int or None
        Kept as the attribute of the same name.
    grid_index : tuple of int or None
        Kept as the attribute of the same name.
    params : dict or None
        Kept as the attribute of the same name (None: ``{}``).
    error : Exception or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    index : int or None
        The flat variant index (the trailing batch axis of ``params``, the
        grid's C order); None when no parameter is batched.
    path : int or None
        The SDE path (its global number, ``first_path`` included); None
        without an ensemble.
    grid_index : tuple of int or None
        ``grid.index(index)`` for a grid sweep.
    params : dict
        The variant's values of the swept parameters, ``{"r.value": 2.5}``.
    error : Exception or None
        What the worker raised (also the ``__cause__``).
    """

    def __init__(self, message: str = "", *, index: int | None = None, path: int | None = None,
                 grid_index: tuple[int, ...] | None = None, params: dict | None = None,
                 error: Exception | None = None) -> None:
        super().__init__(message)
        self.index = index
        self.path = path
        self.grid_index = grid_index
        self.params = dict(params or {})
        self.error = error


def require_distributed():
    """The ``distributed`` module, or :class:`DistributedExtraError` saying how to install it."""
    try:
        import distributed
    except ImportError as exc:
        raise DistributedExtraError(f"blockflow.distributed: dask.distributed is not installed ({exc}); "
                                    f"install the extra: {DISTRIBUTED_EXTRA}") from None
    return distributed


def local_cluster(n_workers: int | None = None, threads_per_worker: int = 1, **options):
    """A ``dask.distributed.Client`` of a new ``LocalCluster`` of worker processes.

    ``client.close()`` closes the cluster too (as does a ``with`` block).

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: one per CPU core).
    threads_per_worker : int
        Threads of each worker; 1 suits blockflow's runs, which hold the GIL
        between numpy calls.
    **options
        Passed to ``LocalCluster`` (``memory_limit``, ``dashboard_address``, ...).

    Returns
    -------
    distributed.Client

    Raises
    ------
    DistributedExtraError
        If dask.distributed is not installed.
    """
    distributed = require_distributed()
    # A client that starts its cluster closes it too (client.close()).
    return distributed.Client(n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True,
                              **options)


# -- chunks ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Chunk:
    """A rectangle of the batch's columns: some variants times the paths ``[p0, p1)`` of each.

    Parameters
    ----------
    number : int
        Its place in column order.
    variants : range
        Its variants, ``range(v0, v1)``.
    paths : (int, int)
        The path range, of the ensemble's paths 0 .. P-1 (``first_path`` not added).
    n_paths : int
        P, the ensemble's paths per variant.
    """

    number: int
    variants: range
    paths: tuple[int, int]
    n_paths: int

    @property
    def n_chunk_paths(self) -> int:
        """Its paths per variant, ``p1 - p0``."""
        return self.paths[1] - self.paths[0]

    @property
    def size(self) -> int:
        """Its columns."""
        return len(self.variants) * self.n_chunk_paths

    @property
    def columns(self) -> np.ndarray:
        """Its columns in the whole batch (``v * P + k``), in the order of its own."""
        return (np.asarray(self.variants)[:, None] * self.n_paths + np.arange(*self.paths)).ravel()

    def column(self, local: int) -> tuple[int, int]:
        """``(variant, path)`` of the chunk's column ``local`` (paths 0 .. P-1).

        Parameters
        ----------
        local : int
            A column of the chunk's own batch, ``0 .. size - 1``.

        Returns
        -------
        (int, int)
        """
        v, k = divmod(local, self.n_chunk_paths)
        return self.variants[v], self.paths[0] + k

    def describe(self) -> str:
        """``"chunk 3 (variants 96 to 127, paths 0 to 9)"``."""
        v = self.variants
        shown = f"variant {v[0]}" if len(v) == 1 else f"variants {v[0]} to {v[-1]}"
        paths = f", paths {self.paths[0]} to {self.paths[1] - 1}" if self.n_paths > 1 else ""
        return f"chunk {self.number} ({shown}{paths})"


def plan_chunks(n_variants: int, n_paths: int, chunk_size: int) -> list[Chunk]:
    """Split V x P columns into rectangles of about ``chunk_size`` columns, in column order.

    With ``P >= chunk_size`` each variant's paths are split into
    ``ceil(P / chunk_size)`` near-equal ranges; otherwise
    ``max(1, chunk_size // P)`` variants (with all their paths) make a
    chunk, the variants split into near-equal ranges.

    Ranges, not every K-th variant: with every column on its own steps a
    chunk costs about its longest column's steps times (a cost per step +
    one per column), and neighbours in a sweep cost alike (in Rohrs' loop a
    large reference amplitude bursts within a second, a small one runs the
    whole span). A range of cheap neighbours is a cheap chunk; every K-th
    variant would put a long column in every chunk. The executor evens the
    load by handing several chunks to each worker as it gets free.

    Parameters
    ----------
    n_variants, n_paths : int
        V and P.
    chunk_size : int
        Columns per chunk, about.

    Returns
    -------
    list of Chunk
    """
    if n_paths > 1 and n_paths >= chunk_size:
        bounds = _even_bounds(n_paths, math.ceil(n_paths / chunk_size))
        parts = [(range(v, v + 1), (a, b)) for v in range(n_variants) for a, b in pairwise(bounds)]
    else:
        bounds = _even_bounds(n_variants, math.ceil(n_variants / max(1, chunk_size // n_paths)))
        parts = [(range(a, b), (0, n_paths)) for a, b in pairwise(bounds)]
    return [Chunk(i, v, p, n_paths) for i, (v, p) in enumerate(parts)]


def _even_bounds(n: int, parts: int) -> list[int]:
    """``parts + 1`` boundaries splitting ``range(n)`` into pieces whose sizes differ by at most one."""
    base, extra = divmod(n, parts)
    return [i * base + min(i, extra) for i in range(parts + 1)]


def default_chunk_size(columns: int, workers: int) -> int:
    """``ceil(columns / (CHUNKS_PER_WORKER * workers))``, but at least :data:`MIN_CHUNK`.

    Parameters
    ----------
    columns : int
        V x P.
    workers : int
        The executor's workers (threads of a dask cluster).
    """
    return max(MIN_CHUNK, math.ceil(columns / (CHUNKS_PER_WORKER * max(workers, 1))))


# -- what travels -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Payload:
    """The model as bytes (pickled once per call) and their digest, or a System shared by threads."""

    data: bytes | System
    digest: str = ""


@dataclass
class _Task:
    """One chunk's call: what ``simulate`` gets on the worker besides the model."""

    chunk: Chunk
    tspan: tuple[float, float]
    params: dict[str, np.ndarray]      # the chunk's slice of every batched parameter, and the scalar ones
    batched: tuple[str, ...]           # the names in params that carry the trailing batch axis
    x0: np.ndarray | None              # (n,) or the chunk's (n, v1 - v0)
    first_path: int                    # the global number of the chunk's first path
    seed: int | None
    keep: Any
    options: dict


@dataclass
class _Failure:
    """A chunk that raised: the exception and the chunk's column that raised it alone (None: none did)."""

    error: Exception
    column: int | None


@dataclass
class _Record:
    """What a worker sends back for one chunk (never the System: it may hold what does not pickle)."""

    number: int
    t: np.ndarray | None = None
    x: np.ndarray | None = None                 # (n, n_t, columns)
    held: np.ndarray | None = None              # (n_held, n_t, columns)
    diverged_at: np.ndarray | None = None       # (columns,)
    status: str = ""
    message: str = ""
    method: str = ""
    nfev: int = 0
    n_steps: int | None = None
    n_rejected: int | None = 0
    dt: float | None = None
    t_stop: float | None = None
    events: list = field(default_factory=list)  # (t, name, chunk column)
    kept_states: list | None = None
    kept_signals: dict | None = None            # name -> (width, n_t, columns)
    failure: _Failure | None = None


# -- on the worker -------------------------------------------------------------------------------------------
def _engine():
    """The local run (:func:`~blockflow.local_run.simulate_local` and its checks): a chunk is an
    ordinary run in the worker's process."""
    from .local_run import _check_tspan, _system_of, simulate_local

    return SimpleNamespace(simulate=simulate_local, _check_tspan=_check_tspan, _system_of=_system_of)


_SYSTEMS: OrderedDict[str, System] = OrderedDict()
_SYSTEMS_LOCK = threading.Lock()         # a dask worker may run several chunks at once, in threads


def _system_of(payload: _Payload) -> System:
    """The compiled model: the one this process compiled for these bytes before, else compiled now."""
    if isinstance(payload.data, System):
        return payload.data
    with _SYSTEMS_LOCK:
        found = _SYSTEMS.get(payload.digest)
        if found is not None:
            _SYSTEMS.move_to_end(payload.digest)
            return found
    model, inputs = pickle.loads(payload.data)
    system = model if isinstance(model, System) else compile_diagram(model, inputs=inputs)
    with _SYSTEMS_LOCK:
        _SYSTEMS[payload.digest] = system
        while len(_SYSTEMS) > SYSTEMS_KEPT:
            _SYSTEMS.popitem(last=False)
    return system


def run_chunk(payload: _Payload, task: _Task) -> _Record:
    """Run one chunk on a worker and return its record (the task every executor runs).

    A chunk whose run raises a :class:`BlockflowError` is run again one
    column at a time, to find the first column that raises on its own; the
    record then carries that error instead of arrays (it is raised on the
    client, so that neither dask nor a pool retries a deterministic error).

    Parameters
    ----------
    payload : _Payload
        The model.
    task : _Task
        The chunk's call.

    Returns
    -------
    _Record
    """
    try:
        system = _system_of(payload)
    except Exception as exc:                 # a class or function the worker cannot import, most often
        return _failed(task, DistributedError(
            f"simulate: a worker could not load the model ({type(exc).__name__}: {exc}); every class and "
            "function in it must be importable by name there (a dask Client sends those of __main__ by value)"))
    try:
        return _record_of(task, _simulate(system, task, None))
    except ParameterError as exc:            # an option or value that no column accepts: raised as it is
        return _failed(task, exc)
    except BlockflowError as exc:
        for column in range(task.chunk.size) if task.chunk.size > 1 else ():
            try:
                _simulate(system, task, column)
            except BlockflowError as alone:
                return _failed(task, alone, column)
        return _failed(task, exc, 0 if task.chunk.size == 1 else None)
    except Exception as exc:                 # not a variant's fault: raised on the client as it is
        return _failed(task, exc)


def _failed(task: _Task, exc: Exception, column: int | None = None) -> _Record:
    """The record of a chunk that raised; the exception notes where, with the worker's traceback."""
    chunk = task.chunk
    if column is None and not isinstance(exc, BlockflowError):     # a bug: where it happened helps
        where = "".join(traceback.format_exception(exc)[-12:])
        exc.add_note(f"raised on a worker, in {chunk.describe()}:\n{where}")
    return _Record(chunk.number, failure=_Failure(_portable(exc), column))


def _simulate(system: System, task: _Task, column: int | None) -> SimulationResult:
    """The chunk's ``simulate`` call, or that of its column ``column`` alone (a batch of one)."""
    simulate = _engine().simulate
    chunk = task.chunk
    params, x0 = task.params, task.x0
    n_paths, first_path = chunk.n_chunk_paths, task.first_path
    if column is not None:
        v, k = divmod(column, chunk.n_chunk_paths)
        params = {name: (value[..., v:v + 1] if name in task.batched else value) for name, value in params.items()}
        x0 = x0[:, v:v + 1] if x0 is not None and x0.ndim == 2 else x0
        n_paths, first_path = 1, first_path + k
    extra = {} if task.keep is None else {"keep": task.keep}
    if first_path:                                            # only when it is not the default
        extra["first_path"] = first_path
    return simulate(system, task.tspan, params=params or None, x0=x0, n_paths=n_paths, seed=task.seed,
                    progress=False, **task.options, **extra)


def _record_of(task: _Task, res: SimulationResult) -> _Record:
    """The compact record of a chunk's result, every batch axis flattened to the chunk's columns."""
    columns = task.chunk.size

    def flat(values):
        return None if values is None else np.asarray(values).reshape(values.shape[0], values.shape[1], columns)

    kept = getattr(res, "kept", None)
    at = res.diverged_at
    if at is None and not res.batch_shape and res.method in SDE_METHODS:
        # One SDE path alone has no diverged_at; in the assembled ensemble its column needs one.
        stopped = res.status in ("diverged", "failed") and res.t_stop < task.tspan[1]
        at = np.array([res.t_stop if stopped else np.nan])
    return _Record(
        task.chunk.number, t=res.t, x=flat(res.x), held=flat(res.held),
        diverged_at=None if at is None else np.asarray(at, dtype=float).reshape(columns),
        status=res.status, message=res.message, method=res.method, nfev=res.nfev, n_steps=res.n_steps,
        n_rejected=res.n_rejected, dt=res.dt, t_stop=res.t_stop,
        events=[(e.t, e.name, 0 if e.index is None else int(e.index)) for e in res.events],
        kept_states=None if kept is None else list(kept.states),
        kept_signals=None if kept is None else {name: flat(v) for name, v in kept.signals.items()})


def _portable(exc: Exception) -> Exception:
    """``exc`` if it pickles (it has to travel back), else a BlockflowError with its words."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        portable = BlockflowError(f"{type(exc).__name__}: {exc}")
        for note in getattr(exc, "__notes__", ()):
            portable.add_note(note)
        return portable


# -- pickling the model -----------------------------------------------------------------------------------
def _rebuild_diagram(state: dict) -> Diagram:
    diagram = Diagram.__new__(Diagram)
    diagram.__dict__.update(state)
    return diagram


def _diagram_reduction(obj):
    """A diagram without the system ``simulate`` keeps on it (caches and generated code need not travel)."""
    if isinstance(obj, Diagram):
        state = dict(obj.__dict__)
        state["_compiled"] = None
        return _rebuild_diagram, (state,)
    return NotImplemented


class _Pickler(pickle.Pickler):
    def reducer_override(self, obj):
        return _diagram_reduction(obj)


def _dumps(obj, cloud: bool) -> bytes:
    buffer = io.BytesIO()
    if cloud:
        import cloudpickle

        class CloudPickler(cloudpickle.Pickler):
            def reducer_override(self, obj):
                found = _diagram_reduction(obj)
                return super().reducer_override(obj) if found is NotImplemented else found

        CloudPickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    else:
        _Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buffer.getvalue()


def _payload(model, inputs, system: System, runner: _Runner) -> _Payload:
    """The model as the workers get it; refused here, naming the block, when it cannot be pickled."""
    if runner.pickler is None:
        return _Payload(system)
    cloud = runner.pickler == "cloudpickle"
    shipped = replace(model, _shared=None) if isinstance(model, System) else model   # a System without caches
    try:
        data = _dumps((shipped, inputs), cloud)
    except Exception as exc:
        raise _unpicklable(system, inputs, runner, exc) from None
    return _Payload(data, hashlib.sha256(data).hexdigest())


def _unpicklable(system: System, inputs, runner: _Runner, exc: Exception) -> DistributedError:
    """The error for a model that does not pickle: the first block (or input) that does not, and what in it."""
    cloud = runner.pickler == "cloudpickle"
    how = "cloudpickle (dask)" if cloud else "the standard pickle"
    advice = ("make it picklable (no open files, locks or generators in it)" if cloud else
              "define the function at module level (importable by name on the workers), or use a dask Client, "
              "which pickles lambdas")
    suspects = [(f"block '{path}' ({type(block).__name__})", path, block) for path, block in system.leaves]
    suspects += [(f"input '{name}'", None, value) for name, value in (inputs or {}).items()]
    for what, path, obj in suspects:
        try:
            _dumps(obj, cloud)
        except Exception as inner:
            culprit = _culprit(obj, cloud) or f"{type(inner).__name__}: {inner}"
            return DistributedError(
                f"simulate: executor={runner.label} sends the model to worker processes with {how}, and "
                f"{what} cannot be pickled: {culprit}; {advice}", block=path)
    return DistributedError(f"simulate: executor={runner.label} sends the model to worker processes with {how}, "
                            f"and it cannot be pickled ({type(exc).__name__}: {exc}); {advice}")


def _culprit(obj, cloud: bool) -> str | None:
    """In words, the attribute of ``obj`` that does not pickle (``"its attribute 'func' is a lambda"``)."""
    for name, value in getattr(obj, "__dict__", {}).items():
        try:
            _dumps(value, cloud)
        except Exception:
            return f"its attribute {name!r} is {_describe(value)}"
    return None


def _describe(value) -> str:
    qualname = getattr(value, "__qualname__", "")
    if callable(value) and getattr(value, "__name__", "") == "<lambda>":
        return "a lambda"
    if callable(value) and "<locals>" in qualname:
        return f"a function defined inside another function ({qualname})"
    return f"a {type(value).__name__}, which does not pickle"


# -- executors --------------------------------------------------------------------------------------------
class _Runner:
    """How chunks reach an executor's workers and come back."""

    label = "executor"           # in sentences: "a dask Client (2 workers)"
    name = "executor"            # on the progress bar: "dask, 2 workers"
    workers = 1
    pickler: str | None = "pickle"

    def run(self, payload: _Payload, tasks: list[_Task], done: Callable[[_Record], None]) -> None:
        raise NotImplementedError


class _DaskRunner(_Runner):
    pickler = "cloudpickle"

    def __init__(self, client) -> None:
        self.client = client
        nthreads = client.nthreads()
        self.workers = sum(nthreads.values()) or os.cpu_count() or 1
        self.label = f"a dask Client ({len(nthreads)} workers)"
        self.name = f"dask, {len(nthreads)} workers"

    def run(self, payload, tasks, done) -> None:
        distributed = require_distributed()
        futures = {self.client.submit(run_chunk, payload, task, pure=False, retries=RETRIES): task
                   for task in tasks}
        try:
            for future in distributed.as_completed(list(futures)):
                task = futures[future]
                try:
                    record = future.result()
                except Exception as exc:       # KilledWorker after the retries, a worker that cannot unpickle ...
                    raise _lost(task.chunk, "on the dask cluster", exc) from exc
                done(record)
        except BaseException:
            self.client.cancel(list(futures))      # after an error, nothing waits for the rest
            raise


class _FuturesRunner(_Runner):
    """A ``concurrent.futures.Executor``: a process pool, a thread pool or another."""

    def __init__(self, executor: cf.Executor) -> None:
        self.executor = executor
        self.processes = isinstance(executor, cf.ProcessPoolExecutor)
        threads = isinstance(executor, cf.ThreadPoolExecutor)
        self.pickler = None if threads else "pickle"
        self.workers = int(getattr(executor, "_max_workers", 0) or os.cpu_count() or 1)
        self.label = f"a {type(executor).__name__} ({self.workers} workers)"
        self.name = f"{type(executor).__name__}, {self.workers} workers"

    def run(self, payload, tasks, done) -> None:
        pending, pool, fresh = list(tasks), self.executor, None
        try:
            for attempt in range(RETRIES + 1):
                lost = self._run_on(pool, payload, pending, done)
                if not lost:
                    return
                if attempt == RETRIES:
                    raise _lost(lost[0].chunk, f"in {RETRIES + 1} process pools", cf.BrokenExecutor(
                        "a worker process died every time"))
                pending = sorted(lost, key=lambda task: task.chunk.number)
                if not self.processes:            # an executor of a kind unknown here: the lost chunks run here
                    for task in pending:
                        done(run_chunk(payload, task))
                    return
                if fresh is not None:
                    fresh.shutdown(wait=True)
                fresh = pool = cf.ProcessPoolExecutor(self.workers, mp_context=getattr(
                    self.executor, "_mp_context", None))
        finally:
            if fresh is not None:
                fresh.shutdown(wait=True, cancel_futures=True)

    @staticmethod
    def _run_on(pool: cf.Executor, payload, tasks, done) -> list[_Task]:
        """Run ``tasks`` on ``pool``; the tasks lost to a broken pool come back."""
        futures, lost = {}, []
        try:
            for task in tasks:
                try:
                    futures[pool.submit(run_chunk, payload, task)] = task
                except cf.BrokenExecutor:           # broken before (or while) we submit: everything left is lost
                    lost.extend(t for t in tasks if t not in futures.values())
                    break
            for future in cf.as_completed(futures):
                try:
                    record = future.result()
                except cf.BrokenExecutor:
                    lost.append(futures[future])
                    continue
                done(record)
        finally:
            for future in futures:
                future.cancel()
        return lost


def _lost(chunk: Chunk, where: str, exc: BaseException) -> DistributedError:
    return DistributedError(f"simulate: {chunk.describe()} was lost {where} after {RETRIES} retries: "
                            f"{type(exc).__name__}: {exc}", chunk=chunk.number)


def _runner_for(executor) -> _Runner:
    if all(callable(getattr(executor, name, None)) for name in ("submit", "gather", "scheduler_info")):
        require_distributed()
        return _DaskRunner(executor)
    if isinstance(executor, cf.Executor):
        return _FuturesRunner(executor)
    raise ParameterError(f"simulate: executor got {executor!r} ({type(executor).__name__}), expected a "
                         "dask.distributed.Client or a concurrent.futures.Executor (ProcessPoolExecutor, "
                         "ThreadPoolExecutor)", name="executor", value=executor)


# -- the run --------------------------------------------------------------------------------------------------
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
        batch's (every chunk must report at the same times).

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
        An executor or chunk size not accepted, or an invalid value.
    DistributedError
        A model that cannot be sent to the workers; a chunk lost on the cluster.
    VariantError
        A variant (or path) whose blocks raise.
    """
    engine = _engine()
    options = dict(options or {})
    inputs, x0 = options.pop("inputs", None), options.pop("x0", None)
    options.pop("progress", None)
    runner = _runner_for(executor)
    chunk_size = _check_chunk_size(chunk_size)
    n_paths = _check_int("n_paths", n_paths, 1)
    first_path = _check_int("first_path", first_path, 0)
    t0, t1 = engine._check_tspan(tspan)
    local = engine._system_of(model, inputs)     # with the diagram's compile cache
    full = local.with_params(params)
    batched = _batched_names(full)
    n_variants = full.param_batch or 1
    if grid is not None and grid.size != n_variants:
        raise ParameterError(f"simulate: the grid has {grid.size} points but params carry {n_variants} "
                             "variants; pass params=grid.flat() with grid=grid", name="grid", value=grid)
    start = full.initial_state(x0) if x0 is not None else None
    method, noise = options.get("method"), options.get("noise", True)
    sde = method in SDE_METHODS or (method is None and full.has_noise and bool(noise))
    if sde and seed is None:            # one seed for every chunk, or their paths would not be one ensemble's
        seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0])
    columns = n_variants * n_paths
    if not sde and options.get("t_eval") is None and columns > 1:
        # Chunks must report at the same times (as a local batch does: blockflow.solvers.ode_columns).
        options["t_eval"] = np.linspace(t0, t1, DEFAULT_SAMPLES)
    payload = _payload(model, inputs, local, runner)
    chunks = plan_chunks(n_variants, n_paths, chunk_size or default_chunk_size(columns, runner.workers))
    names = set(params or {}) | set(batched)
    tasks = [_task_of(chunk, full, names, batched, start, (t0, t1), first_path, seed, keep, options)
             for chunk in chunks]

    records: dict[int, _Record] = {}
    bar = ChunkProgress.make(progress, len(tasks), f"simulate ({runner.name})")

    failures: dict[int, _Record] = {}

    def done(record: _Record) -> None:
        (records if record.failure is None else failures)[record.number] = record
        if bar is not None:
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


def _check_int(name: str, value, lowest: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lowest:
        raise ParameterError(f"simulate: {name} got {value!r}, expected an integer >= {lowest}", name=name,
                             value=value)
    return int(value)


def _batched_names(system: System) -> tuple[str, ...]:
    """The parameters of ``system`` that carry a trailing batch axis."""
    blocks = dict(system.leaves)
    out = []
    for name, value in system.params.items():
        path, pname = name.rsplit(".", 1)
        if value.ndim > blocks[path].params[pname].default.ndim:
            out.append(name)
    return tuple(out)


def _task_of(chunk: Chunk, full: System, names, batched, start, tspan, first_path, seed, keep,
             options) -> _Task:
    """The chunk's call: its slice of every batched parameter (a batch even of one) and of x0."""
    v = chunk.variants
    picked = slice(v.start, v.stop, v.step)        # a view, not a copy
    params = {name: (full.params[name][..., picked] if name in batched else full.params[name]) for name in names}
    x0 = start[:, picked] if start is not None and start.ndim == 2 else start
    return _Task(chunk, tspan, params, tuple(batched), x0, first_path + chunk.paths[0], seed, keep, options)


@dataclass
class _ColumnNames:
    """Says which variant and path a column is, in words (for messages and errors)."""

    grid: Any
    system: System
    batched: tuple[str, ...]
    first_path: int
    n_variants: int
    n_paths: int

    def parts(self, column: int) -> tuple[int | None, int | None, tuple | None, dict]:
        """``(variant or None, global path or None, grid index or None, swept values)``."""
        v, k = divmod(column, self.n_paths)
        variant = v if self.batched else None
        path = self.first_path + k if self.n_paths > 1 else None
        if self.grid is not None:
            return variant, path, self.grid.index(v), dict(self.grid.point(v))
        values = {}
        for name in self.batched:
            value = self.system.params[name][..., v]
            values[name] = value.item() if value.ndim == 0 else value.copy()
        return variant, path, None, values

    def words(self, column: int) -> str:
        variant, path, grid_index, values = self.parts(column)
        where = []
        if variant is not None:
            where.append(f"variant {variant} of {self.n_variants}")
        if grid_index is not None:
            where.append(f"grid index {grid_index}")
        if path is not None:
            where.append(f"path {path}")
        said = ", ".join(where) or "the run"
        if values:
            said += " (" + ", ".join(f"{name}={_short(value)}" for name, value in values.items()) + ")"
        return said


def _short(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else np.array2string(np.asarray(value), precision=6)


def _raised(record: _Record, chunk: Chunk, grid, full, batched, first_path, n_variants, n_paths) -> Exception:
    """The client's error for a chunk that raised."""
    failure = record.failure
    if failure.column is None:            # an option no column accepts, or a batch-only failure: as raised
        return failure.error
    names = _ColumnNames(grid, full, batched, first_path, n_variants, n_paths)
    v, k = chunk.column(failure.column)
    column = v * n_paths + k
    variant, path, grid_index, values = names.parts(column)
    error = VariantError(f"simulate: {names.words(column)} raised: {type(failure.error).__name__}: "
                         f"{failure.error}", index=variant, path=path, grid_index=grid_index, params=values,
                         error=failure.error)
    error.__cause__ = failure.error
    return error


# -- assembly ------------------------------------------------------------------------------------------------
def _assemble(records: list[_Record], chunks: list[Chunk], system: System, batch_shape, n_paths: int,
              first_path: int, seed, grid, names: _ColumnNames) -> SimulationResult:
    """One result from the chunks' records (``records[i]`` is chunk i's), in column order."""
    t = records[0].t if len(records) == 1 else np.unique(np.concatenate([r.t for r in records]))
    columns = [chunk.columns for chunk in chunks]
    x = _joined(t, records, columns, lambda r: r.x)
    held = _joined(t, records, columns, lambda r: r.held)
    diverged = None
    if any(r.diverged_at is not None for r in records):
        diverged = np.full(sum(chunk.size for chunk in chunks), np.nan)
        for r, cols in zip(records, columns, strict=True):
            if r.diverged_at is not None:
                diverged[cols] = r.diverged_at
    events = sorted(((e_t, name, int(cols[c])) for r, cols in zip(records, columns, strict=True)
                     for e_t, name, c in r.events), key=lambda e: (e[0], e[2]))
    single = not batch_shape
    status, message = _status(records, chunks, diverged, names)
    kept = {}
    if records[0].kept_states is not None:
        signals = {name: _joined(t, records, columns, lambda r, name=name: r.kept_signals[name])
                   for name in records[0].kept_signals}
        kept["kept"] = Kept(states=list(records[0].kept_states),
                            signals={n: v.reshape(*v.shape[:2], *batch_shape) for n, v in signals.items()})
    steps = [r.n_steps for r in records if r.n_steps is not None]
    rejected = [r.n_rejected for r in records if r.n_rejected is not None]
    extra = {"first_path": first_path} if first_path else {}
    if grid is not None:
        extra["grid"] = grid
    return SimulationResult(
        t, x.reshape(*x.shape[:2], *batch_shape), system, status, message,
        nfev=sum(r.nfev for r in records), t_stop=max(r.t_stop for r in records), method=records[0].method,
        batch_shape=batch_shape, n_steps=max(steps) if steps else None,
        n_rejected=max(rejected) if rejected else (None if any(r.n_rejected is None for r in records) else 0),
        dt=records[0].dt, seed=seed, n_paths=n_paths,
        diverged_at=None if diverged is None or single else diverged.reshape(batch_shape),
        held=None if held is None else held.reshape(*held.shape[:2], *batch_shape),
        events=[EventRecord(e_t, name, None if single else c) for e_t, name, c in events],
        **kept, **extra)


def _joined(t: np.ndarray, records: list[_Record], columns: list[np.ndarray], part) -> np.ndarray | None:
    """``(rows, n_t, V * P)``: each record's part in its chunk's columns, at its own times (NaN at the
    times it did not report, if the chunks' times differ)."""
    parts = [part(r) for r in records]
    if parts[0] is None:
        return None
    if len(parts) == 1:
        return parts[0]
    out = np.full((parts[0].shape[0], t.size, sum(p.shape[2] for p in parts)), np.nan)
    for r, p, cols in zip(records, parts, columns, strict=True):
        rows = slice(None) if r.t.shape == t.shape and np.array_equal(r.t, t) else np.searchsorted(t, r.t)
        out[:, rows, cols] = p
    return out


def _status(records: list[_Record], chunks: list[Chunk], diverged, names: _ColumnNames) -> tuple[str, str]:
    """The run's status (the worst chunk's) and message (how many columns, and the first, in words)."""
    if len(records) == 1:
        return records[0].status, records[0].message
    worst = max((r.status for r in records), key=lambda s: _STATUS_RANK.get(s, 2))
    if worst == "success":
        return worst, records[0].message
    total = sum(chunk.size for chunk in chunks)
    bad = [r for r in records if r.status == worst]
    if worst == "diverged" and diverged is not None and np.isfinite(diverged).any():
        count = int(np.isfinite(diverged).sum())
        first = int(np.nanargmin(diverged))               # the earliest to diverge
        where = next((r for r in bad if first in chunks[r.number].columns), bad[0])
    else:
        count = sum(chunks[r.number].size for r in bad)
        where = min(bad, key=lambda r: (r.t_stop, r.number))
        first = int(chunks[where.number].columns[0])
    return worst, (f"{worst} in {count} of {total} columns; the first: column {first}, {names.words(first)}; "
                   f"{chunks[where.number].describe()} says (its columns numbered from 0): {where.message}")
