"""Ctrl-C stops a compiled run, and its progress shows: a kernel in slices of time (or of columns).

numba's compiled code never sees a Python signal: a ``SIGINT`` waits until
the kernel returns, and Python's handler then raises inside numba's boxing
of the result, which reports a ``SystemError``. So a kernel call holds the
signal back (:func:`sigint_deferred`) and raises ``KeyboardInterrupt``
when it has returned, and a run goes as several calls, the
``KeyboardInterrupt`` raised between two of them, as on the Python
backend, with no thread left running.

A run goes in slices of time (:func:`run_in_slices`): its kernel stops
after a budget of work (steps, instants), leaving everything needed to go
on exactly where it stopped, and is called again until the run ends;
between two calls the progress bar moves and a pending Ctrl-C is raised.
The budget is sized, from the speed of the calls before, so that a call
takes about :data:`SLICE_SECONDS`; the result is the same bit for bit
whatever the budget. A batch's call gives every running column that budget
(its first one :func:`batch_budget`), in parallel, so a batch of a few long
columns returns as often as a single run. A batch whose kernel has no such
state (the hybrid SDE's) runs in slices of its columns instead
(:func:`run_sliced`); the columns are independent (each on its own steps
and its own Brownian path), so the result does not depend on the slicing.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable

#: About how long one call of a batch kernel takes (after the first, which sizes the others).
SLICE_SECONDS = 0.25
#: The work (steps and instants) of the first slice of a single run; the next ones are sized by its speed.
FIRST_BUDGET = 5000
#: How much one slice's budget may grow over the last one's (a first slice spent mostly on starting up
#: would otherwise size the next one far too long).
MAX_GROWTH = 16


def run_sliced(n_columns: int, run: Callable[[int, int], object]) -> list:
    """``[run(a, b), ...]`` over consecutive slices ``[a, b)`` of ``range(n_columns)``: the first one
    column per thread, the next ones sized by its speed to take about :data:`SLICE_SECONDS` (a whole
    number of columns per thread)."""
    import numba

    threads = max(1, int(numba.get_num_threads()))
    size, start, out = threads, 0, []
    while start < n_columns:
        stop = min(n_columns, start + size)
        began = time.perf_counter()
        out.append(run(start, stop))
        per_column = (time.perf_counter() - began) / (stop - start)
        size = max(threads, int(SLICE_SECONDS / max(per_column, 1e-9)) // threads * threads)
        start = stop
    return out


def batch_budget(n_columns: int) -> int:
    """The first budget (per column) of a batch run in slices of time: :data:`FIRST_BUDGET` units of work
    per thread, shared among the columns (so the first call of a large batch is as short as a single run's)."""
    import numba

    return max(1, FIRST_BUDGET * max(1, int(numba.get_num_threads())) // max(1, n_columns))


def run_in_slices(advance: Callable[[int], float | None], progress=None, first_budget: int | None = None,
                  seconds: float | None = None) -> int:
    """Call ``advance(budget)`` until the run ends, the progress bar told after every call.

    Parameters
    ----------
    advance : callable
        ``advance(budget)`` runs the kernel for at most ``budget`` units of
        work (``budget >= 1``) and returns the simulated time reached, or
        None once the run has ended. A Ctrl-C during the call is raised as
        ``KeyboardInterrupt`` when it returns (:func:`sigint_deferred`), so
        the loop stops there.
    progress : Progress, optional
        Told the time reached after every call that did not end the run.
    first_budget : int, optional
        The first call's budget (default :data:`FIRST_BUDGET`).
    seconds : float, optional
        How long a call should take (default :data:`SLICE_SECONDS`); the
        budget follows from the speed of the last call.

    Returns
    -------
    int
        The number of calls made.
    """
    budget = max(1, int(FIRST_BUDGET if first_budget is None else first_budget))
    target = SLICE_SECONDS if seconds is None else float(seconds)
    calls = 0
    while True:
        began = time.perf_counter()
        reached = advance(budget)
        calls += 1
        if reached is None:
            return calls
        if progress is not None:
            progress.update(reached)
        elapsed = time.perf_counter() - began
        scale = target / elapsed if elapsed > 0 else MAX_GROWTH
        budget = max(1, min(int(budget * min(scale, MAX_GROWTH)), 2**62))


@contextlib.contextmanager
def sigint_deferred():
    """Inside: a ``SIGINT`` is only noted; after: it is handled as it would have been (the default handler
    raises ``KeyboardInterrupt``). Outside the main thread (where no handler can be set) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(frame))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, caught[0])
            elif previous == signal.SIG_DFL:
                raise KeyboardInterrupt
