"""The executors: how chunks reach a dask cluster or a ``concurrent.futures`` pool and come back.

A dask Client retries a chunk whose worker died (``retries=`` :data:`RETRIES`);
a broken ``ProcessPoolExecutor`` has its lost chunks run again on fresh pools
of the same size. Also here: :func:`require_distributed` and
:func:`local_cluster`, the dask extra's entry points.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable

from ..errors import BlockflowWarning, DistributedError, DistributedExtraError, ParameterError
from .chunks import Chunk
from .worker import _Payload, _Record, _Task, run_chunk

#: How to install what dask-based functions need (said by every error about it).
DISTRIBUTED_EXTRA = 'pip install -e ".[distributed]"'
#: Times a chunk is tried again after its worker died (dask's ``retries=``; fresh process pools).
RETRIES = 3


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


# -- executors --------------------------------------------------------------------------------------------
class _Runner(ABC):
    """How chunks reach an executor's workers and come back."""

    label = "executor"           # in sentences: "a dask Client (2 workers)"
    name = "executor"            # on the progress bar: "dask, 2 workers"
    workers = 1
    waiting = False              # True: no workers yet (a dask cluster may add them)
    pickler: str | None = "pickle"

    @abstractmethod
    def run(self, payload: _Payload, tasks: list[_Task], done: Callable[[_Record], None]) -> None:
        """Run every task; hand each chunk's record to ``done`` as it comes back."""


class _DaskRunner(_Runner):
    pickler = "cloudpickle"

    def __init__(self, client) -> None:
        self.client = client
        status = getattr(client, "status", "running")
        if status in ("closing", "closed"):         # its nthreads() would fail on the missing scheduler
            raise ParameterError(f"simulate: executor got a dask Client that is {status} (shut down), expected a "
                                 "running one: make a new Client (of the cluster, or its scheduler address)",
                                 name="executor", value=client)
        nthreads = client.nthreads()
        self.waiting = not nthreads
        if self.waiting:        # a cluster may add workers later (scale, adapt): warn, but wait for them
            warnings.warn("simulate: executor=a dask Client whose cluster has no workers; the chunks wait until "
                          "it has some (cluster.scale(n), an adaptive cluster, or dask-worker SCHEDULER_ADDRESS)",
                          BlockflowWarning, stacklevel=6)     # the caller of simulate()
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

    def _run_on(self, pool: cf.Executor, payload, tasks, done) -> list[_Task]:
        """Run ``tasks`` on ``pool``; the tasks lost to a broken pool come back."""
        futures, lost = {}, []
        try:
            for task in tasks:
                try:
                    futures[pool.submit(run_chunk, payload, task)] = task
                except cf.BrokenExecutor:           # broken before (or while) we submit: everything left is lost
                    lost.extend(t for t in tasks if t not in futures.values())
                    break
                except RuntimeError as exc:         # "cannot schedule new futures after shutdown"
                    raise ParameterError(
                        f"simulate: executor got {self.label}, which is shut down ({exc}); expected a running "
                        "executor: make a new one, or call simulate inside its with block",
                        name="executor", value=self.executor) from None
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

