"""Progress bars: in simulated time (one run), or in chunks (a distributed run).

On a terminal the bar is blockflow's own, one line on stderr. In a Jupyter
kernel (where stderr is no terminal) ``progress=True`` or ``"auto"`` shows a
``tqdm.auto`` bar -- a widget when ipywidgets is installed -- if tqdm is
installed (``pip install -e ".[notebook]"``), and blockflow's own bar
otherwise. ``progress=False`` shows nothing and imports nothing.
"""

from __future__ import annotations

import sys
import time

from ..errors import ParameterError


def in_notebook() -> bool:
    """True inside a Jupyter kernel (an IPython shell run by ``IPKernelApp``).

    IPython is not imported: a process that never imported it is no kernel.
    The test is tqdm's own (``tqdm.autonotebook``), so that blockflow and
    ``tqdm.auto`` agree on where they run.

    Returns
    -------
    bool
    """
    ipython = sys.modules.get("IPython")
    get_ipython = getattr(ipython, "get_ipython", None)
    if get_ipython is None:
        return False
    try:
        shell = get_ipython()
        return shell is not None and "IPKernelApp" in shell.config
    except Exception:       # an odd shell or a half-imported IPython: no kernel
        return False


def _shown(option) -> bool:
    """Whether simulate's ``progress`` option shows a bar here (``"auto"``: on a terminal or in a notebook)."""
    if option is True:
        return True
    if option == "auto":
        return sys.stderr.isatty() or in_notebook()
    if option not in (False, None):
        raise ParameterError(f"simulate: progress got {option!r}, expected True, False or 'auto'",
                             name="progress", value=option)
    return False


def _notebook_tqdm():
    """``tqdm.auto.tqdm`` in a Jupyter kernel when tqdm is installed, else None (the own bar)."""
    if not in_notebook():
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm


class NotebookProgress:
    """A ``tqdm.auto`` bar behind the interface of :class:`Progress` and :class:`ChunkProgress`.

    ``update(value)`` moves the bar to ``value``: a time in ``[t0, t1]``
    (written after the bar as ``t = 12.5 / 100``), or a number of chunks
    done of ``total``. ``note`` is written after that while it is not empty.
    A run that stops early (diverged, failed) leaves the bar where it
    stopped, which a notebook widget shows in red.

    Parameters
    ----------
    tqdm : type
        The tqdm class (``tqdm.auto.tqdm``).
    label : str
        What runs, written before the bar.
    t0, t1 : float
        The span of simulated time the bar covers.
    chunks : int or None
        Count chunks (``t0, t1`` are then ignored) instead of time.
    """

    def __init__(self, tqdm, label: str, t0: float = 0.0, t1: float = 1.0, *, chunks: int | None = None) -> None:
        self.chunks = chunks
        self.t0, self.t1 = (0.0, float(chunks)) if chunks is not None else (float(t0), float(t1))
        self.span = (self.t1 - self.t0) or 1.0
        self.value, self.next_value, self.note = self.t0, self.t0, ""
        counts = "{n:.0f} / {total:.0f} chunks" if chunks is not None else "{percentage:3.0f}%"
        self.bar = tqdm(total=chunks if chunks is not None else 1000, desc=label, leave=True, mininterval=0.1,
                        bar_format="{desc} |{bar}| " + counts + " [{elapsed}{postfix}]")

    def update(self, value: float) -> None:
        """Move the bar to ``value`` (a time, or a number of chunks done).

        Parameters
        ----------
        value : float
        """
        self.value = value = min(max(float(value), self.t0), self.t1)     # close() shows it in any case
        if value < self.next_value and value < self.t1:      # solvers call once a step: most calls end here
            return
        self.next_value = value if self.chunks is not None else value + self.span / 1000
        self._show(refresh=False)

    def _show(self, refresh: bool) -> None:
        # n is set exactly, not added up: a bar one rounding short of its total would read as unfinished.
        n = round(self.value) if self.chunks is not None else round(1000 * (self.value - self.t0) / self.span)
        where = "" if self.chunks is not None else f"t = {self.value:.4g} / {self.t1:.4g}"
        self.bar.set_postfix_str("  ".join(part for part in (where, self.note) if part), refresh=False)
        self.bar.update(n - self.bar.n)
        if refresh:
            self.bar.refresh()

    def close(self) -> None:
        """Show the last value and end the bar."""
        self._show(refresh=True)
        self.bar.close()


class Progress:
    """Shows how far a run has got in simulated time, at most ~10 times a second.

    It ends (:meth:`close`) at the last time it was told: ``t1``, or where a
    run that diverged or failed stopped.

    Parameters
    ----------
    t0, t1 : float
        The span of simulated time.
    label : str
        What runs, written before the bar.
    stream : file, optional
        Where to write (default: stderr).
    """

    def __init__(self, t0: float, t1: float, label: str = "simulate", stream=None) -> None:
        self.t0, self.t1, self.label = t0, t1, label
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self.last = 0.0
        self.next_t = t0
        self.reached = t0       # the last time told, shown by close() even if update() skipped it

    @staticmethod
    def make(option, t0: float, t1: float, label: str) -> Progress | NotebookProgress | None:
        """The bar for simulate's ``progress`` option, or None.

        ``True`` always shows, ``"auto"`` on a terminal or in a notebook,
        ``False`` never. In a Jupyter kernel with tqdm installed the bar is a
        :class:`NotebookProgress`.

        Parameters
        ----------
        option : bool or "auto"
            simulate's ``progress``.
        t0, t1 : float
            The time span.
        label : str
            What runs.

        Returns
        -------
        Progress or NotebookProgress or None
        """
        if not _shown(option):
            return None
        tqdm = _notebook_tqdm()
        if tqdm is not None:
            return NotebookProgress(tqdm, label, t0, t1)
        return Progress(t0, t1, label)

    def update(self, t: float) -> None:
        """Tell the bar that the run has reached ``t`` (shown at most ~10 times a second).

        Parameters
        ----------
        t : float
        """
        self.reached = t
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
        """Show the last time reached and end the line."""
        self.next_t, self.last = self.t0, 0.0
        self.update(self.reached)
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
    def make(option, total: int, label: str) -> ChunkProgress | NotebookProgress | None:
        """The bar for simulate's ``progress`` option, or None.

        ``True`` always shows, ``"auto"`` on a terminal or in a notebook,
        ``False`` never. In a Jupyter kernel with tqdm installed the bar is a
        :class:`NotebookProgress`.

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
        ChunkProgress or NotebookProgress or None
        """
        if not _shown(option):
            return None
        tqdm = _notebook_tqdm()
        if tqdm is not None:
            return NotebookProgress(tqdm, label, chunks=max(int(total), 1))
        return ChunkProgress(total, label)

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
