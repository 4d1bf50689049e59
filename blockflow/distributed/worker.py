"""What travels to the workers and back, and what a worker does with it: one chunk, one local run.

The task every executor runs is :func:`run_chunk` (at this module path, which
pickles by reference): it compiles the model once per worker process (kept
by a digest of its bytes), runs the chunk as an ordinary batched
``simulate`` call and sends back a compact :class:`_Record` -- or, when a
block raised, the error and the first column that raises on its own.
"""

from __future__ import annotations

import pickle
import threading
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from ..compiler.build import compile as compile_diagram
from ..errors import BlockflowError, DistributedError, ParameterError
from ..results.result import SimulationResult
from ..run.local import run_local
from ..run.options import RunOptions
from ..runtime.system import System
from ..solvers.sde import SDE_METHODS
from .chunks import Chunk

#: Compiled models a worker process keeps (the most recent ones).
SYSTEMS_KEPT = 4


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
    params: dict[str, np.ndarray]      # the chunk's slice of every batched parameter, and the scalar ones
    batched: tuple[str, ...]           # the names in params that carry the trailing batch axis
    x0: np.ndarray | None              # (n,) or the chunk's (n, v1 - v0)
    options: RunOptions                # checked on the client; the chunk's paths (first_path: its first)

    @property
    def tspan(self) -> tuple[float, float]:
        """The run's ``(t0, t1)``."""
        return self.options.tspan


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
    backend: str = "python"
    backend_reason: str = ""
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
    """The chunk's run (an ordinary run in the worker's process), or that of its column ``column`` alone
    (a batch of one)."""
    chunk, options = task.chunk, task.options
    params, x0 = task.params, task.x0
    if column is not None:
        v, k = divmod(column, chunk.n_chunk_paths)
        params = {name: (value[..., v:v + 1] if name in task.batched else value) for name, value in params.items()}
        x0 = x0[:, v:v + 1] if x0 is not None and x0.ndim == 2 else x0
        options = replace(options, n_paths=1, first_path=options.first_path + k)
    return run_local(system, options, params=params or None, x0=x0)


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
        status=res.status, message=res.message, method=res.method, backend=res.backend,
        backend_reason=res.backend_reason, nfev=res.nfev, n_steps=res.n_steps,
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

