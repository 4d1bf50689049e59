"""The one solution type that every solver hands back to ``simulate``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Solution:
    """What the ODE and the SDE paths hand back to ``simulate``.

    Parameters
    ----------
    t : ndarray
        ``(n_t,)`` times of the recorded samples.
    x : ndarray
        ``(n, n_t)`` states; ``(n, n_t, B)`` for a batch (an SDE run always
        carries the batch axis, ODE runs only for a parameter batch).
    status : str
        ``"success"``, ``"diverged"`` or ``"failed"`` (see :mod:`.status`).
    message : str
        The status in words.
    nfev : int
        Right-hand-side (drift) evaluations.
    t_stop : float
        Where the run ended: ``t1``, or the time of divergence or failure.
    n_steps : int or None
        Accepted steps.
    n_rejected : int or None
        Rejected steps of an adaptive SDE run (0 with fixed steps); None
        where the solver does not count them (the ODE solvers).
    dt : float or None
        The fixed SDE step; None for adaptive steps and for ODE runs.
    diverged_at : ndarray or None
        SDE runs: ``(B,)`` time at which each column left the bound (or
        became non-finite), NaN where it did not; None for ODE runs.
    held : ndarray or None
        Hybrid runs: the held outputs of discrete blocks at the recorded
        times, ``(n_held, n_t, ...)``; None otherwise.
    events : list or None
        Hybrid runs: every event, in time order (see
        :class:`~blockflow.solvers.hybrid.EventRecord`).
    steps_per_column, rejected_per_column : ndarray or None
        Adaptive SDE runs: ``(B,)`` accepted and rejected steps of each
        column (``n_steps`` / ``n_rejected`` are their maxima); None otherwise.
    iterations : int or None
        Adaptive SDE runs: passes of the loop (the most steps tried by any column).
    """

    t: np.ndarray
    x: np.ndarray
    status: str
    message: str
    nfev: int
    t_stop: float
    n_steps: int | None = None
    n_rejected: int | None = None
    dt: float | None = None
    diverged_at: np.ndarray | None = None
    held: np.ndarray | None = None
    events: list | None = None
    steps_per_column: np.ndarray | None = None
    rejected_per_column: np.ndarray | None = None
    iterations: int | None = None
