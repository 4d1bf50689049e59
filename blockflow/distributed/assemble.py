"""Assembly: the chunks' records, in column order, as one SimulationResult; the run's status; the
words and the error that say which variant and path a column is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import VariantError
from ..results.result import Kept, SimulationResult
from ..runtime.system import System
from ..solvers.hybrid import EventRecord
from .chunks import Chunk
from .worker import _Record

# The worst status of a chunk is the status of the run: failed > diverged > everything else.
_STATUS_RANK = {"success": 0, "terminated": 1, "zeno": 2, "diverged": 3, "failed": 4}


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
        backend=records[0].backend, backend_reason=records[0].backend_reason, **kept, **extra)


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
        if r.t.shape == t.shape and np.array_equal(r.t, t):
            out[:, :, cols] = p
        else:       # a chunk that stopped early reports fewer times: rows crossed with columns (np.ix_)
            out[:, *np.ix_(np.searchsorted(t, r.t), cols)] = p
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
