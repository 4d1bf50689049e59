"""A small progress bar in simulated time, written to stderr."""

from __future__ import annotations

import sys
import time

from ..errors import ParameterError


class Progress:
    """Shows how far a run has got in simulated time, at most ~10 times a second."""

    def __init__(self, t0: float, t1: float, label: str = "simulate", stream=None) -> None:
        self.t0, self.t1, self.label = t0, t1, label
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self.last = 0.0
        self.next_t = t0

    @staticmethod
    def make(option, t0: float, t1: float, label: str) -> Progress | None:
        """``progress=True`` always shows, ``"auto"`` only on a terminal, ``False`` never."""
        if option is True or (option == "auto" and sys.stderr.isatty()):
            return Progress(t0, t1, label)
        if option not in (False, None, "auto"):
            raise ParameterError(f"simulate: progress got {option!r}, expected True, False or 'auto'")
        return None

    def update(self, t: float) -> None:
        if t < self.next_t:
            return
        now = time.monotonic()
        if now - self.last < 0.1 and t < self.t1:
            self.next_t = t + (self.t1 - self.t0) / 1000
            return
        self.last = now
        self.next_t = t + (self.t1 - self.t0) / 1000
        frac = min(max((t - self.t0) / (self.t1 - self.t0), 0.0), 1.0)
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.label} [{bar:<30}] t = {t:.4g} / {self.t1:.4g}  ({now - self.start:.1f} s)")
        self.stream.flush()

    def close(self) -> None:
        self.next_t, self.last = self.t0, 0.0
        self.update(self.t1)
        self.stream.write("\n")
        self.stream.flush()


class ChunkProgress:
    """Shows how many chunks of a distributed run are done, at most ~10 times a second.

    The look of :class:`Progress`, counted in chunks instead of simulated time:
    ``simulate (dask, 2 workers) [#######   ] 12 / 32 chunks  (3.1 s)``.

    Parameters
    ----------
    total : int
        The number of chunks.
    label : str
        What runs, written before the bar.
    stream : file, optional
        Where to write (default: stderr).

    Attributes
    ----------
    note : str
        Written after the count while it is not empty (``"waiting: the
        cluster has no workers"``).
    """

    def __init__(self, total: int, label: str = "simulate", stream=None) -> None:
        self.total, self.label = max(int(total), 1), label
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self.last = 0.0
        self.done = 0
        self.note = ""          # said after the count, e.g. "waiting for workers"
        self.width = 0          # of the last line written (a shorter one must cover it)

    @staticmethod
    def make(option, total: int, label: str) -> ChunkProgress | None:
        """``progress=True`` always shows, ``"auto"`` only on a terminal, ``False`` never.

        Parameters
        ----------
        option : bool or "auto"
            simulate's ``progress``.
        total : int
            The number of chunks.
        label : str
            What runs.

        Returns
        -------
        ChunkProgress or None
        """
        if option is True or (option == "auto" and sys.stderr.isatty()):
            return ChunkProgress(total, label)
        if option not in (False, None, "auto"):
            raise ParameterError(f"simulate: progress got {option!r}, expected True, False or 'auto'")
        return None

    def update(self, done: int) -> None:
        """Tell the bar that ``done`` chunks are finished (and show ``note``, if any, after the count).

        Parameters
        ----------
        done : int
            Chunks finished so far.
        """
        self.done = min(max(int(done), 0), self.total)
        now = time.monotonic()
        if now - self.last < 0.1 and self.done < self.total:
            return
        self.last = now
        bar = "#" * int(30 * self.done / self.total)
        line = f"{self.label} [{bar:<30}] {self.done} / {self.total} chunks  ({now - self.start:.1f} s)"
        if self.note:
            line += f"  {self.note}"
        self.stream.write(f"\r{line:<{self.width}}")
        self.width = len(line)
        self.stream.flush()

    def close(self) -> None:
        """Show the last count and end the line."""
        self.last = 0.0
        self.update(self.done)
        self.stream.write("\n")
        self.stream.flush()
