"""The chunks of a distributed batch: rectangles of its V x P columns, and their default size.

Column ``v * P + k`` of the batch is path k of variant v. A chunk is a range
of variants with all their paths, or, when ``P >= chunk_size``, one variant
and a range of its paths; so each chunk is a range of columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

#: The fewest columns of a default chunk. A batched run costs about ``steps x (c0 + c1 B)``: a fixed cost
#: per step (the Python loop, the calls) and one per column; for Rohrs' loop (7 states) c0 / c1 is about
#: 130 columns, so a chunk much smaller than that spends most of its time on the loop, not the columns.
MIN_CHUNK = 64
#: Default chunks per worker. Every chunk runs as many loop iterations as its slowest column takes, each
#: at the fixed cost c0, so a sweep split into K chunks per worker pays that cost K times over: on the 48 x 48
#: Rohrs map (2 workers) one chunk per worker took 28.5 s, two 39.8 s. More chunks balance the load and
#: make a lost worker cheaper to redo; ask for them with ``chunk_size=``.
CHUNKS_PER_WORKER = 1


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

