"""Ctrl-C stops a compiled run: a batch kernel in slices of columns.

numba's compiled code never sees a Python signal: a ``SIGINT`` waits until
the kernel returns, and Python's handler then raises inside numba's boxing
of the result, which reports a ``SystemError``. So a kernel call holds the
signal back (:func:`sigint_deferred`) and raises ``KeyboardInterrupt``
when it has returned. A batch (variants, paths) therefore runs as several
calls, each over a slice of its columns sized to take about
:data:`SLICE_SECONDS`, and the ``KeyboardInterrupt`` is raised between
two of them, as on the Python backend, with no thread left running. The
columns are independent (each on its own steps and its own Brownian
path), so the result does not depend on the slicing. One column runs in
one call: it stops when it is done.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable

#: About how long one call of a batch kernel takes (after the first, which sizes the others).
SLICE_SECONDS = 0.25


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
