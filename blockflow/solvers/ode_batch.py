"""A parameter batch on the reference path: every variant its own scipy run.

A batch of B variants with ``RK45``, ``RK23`` or ``DOP853`` is integrated
as B separate runs of :mod:`.ode`'s loop (scipy's ``OdeSolver`` stepped as
``solve_ivp`` steps it), one per column, each on the system of that variant
alone (:func:`variant`): column ``b`` of the result *is* the separate run of
variant ``b`` -- the same steps, divergence stop and end -- recorded at the
batch's times and NaN after its stop. The compiled loop
(:mod:`blockflow.compiled.ode_run`) runs a batch the same way, each column on
its own steps, and words its ending with :func:`_batch_ending` from here.

Without ``t_eval`` a batch is recorded at :data:`DEFAULT_SAMPLES` equally
spaced times, from each column's dense output: the columns take steps of
their own, so there are no common step times to record.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.integrate import RK45

from ..errors import ParameterError
from . import ode_stepping as _ode
from . import status as messages
from .solution import Solution
from .status import COLLAPSED, DIVERGED, ENDINGS, FAILED, LIMIT, NONFINITE, RUNNING, SUCCESS, stopped_variants

__all__ = ["COLLAPSED", "COLUMN_METHODS", "DEFAULT_SAMPLES", "DIVERGED", "ENDINGS", "FAILED", "LIMIT", "NONFINITE",
           "RUNNING", "SUCCESS", "ColumnRun", "solve_batch", "stopped_variants", "variant"]

#: The methods whose batches run every variant on its own steps (the others
#: step a batch as one ODE of ``n * B`` states, :func:`.ode.solve_ode`).
COLUMN_METHODS = ("RK45", "RK23", "DOP853")
#: The records of a batch without ``t_eval``.
DEFAULT_SAMPLES = 1001

#: How :func:`.ode._step_through` ends, as a column's code (a "failed" run: see :func:`_code`).
_CODES = {"success": SUCCESS, "diverged": DIVERGED, "nonfinite": NONFINITE, "limit": LIMIT}


@dataclass
class ColumnRun:
    """How every column of a batch went, before the batch is put in words.

    Attributes
    ----------
    t : ndarray
        ``(n_t,)`` the recorded times.
    x : ndarray
        ``(n, n_t, B)`` states there; NaN after a column's stop.
    ended : ndarray
        ``(B,)`` int, how each column ended (the codes of :mod:`.status`):
        ``SUCCESS``, ``DIVERGED`` (at the bound), ``NONFINITE`` (an accepted
        step was not finite: stopped at the step before), ``COLLAPSED`` (the
        step size fell below the solver's smallest), ``LIMIT`` (``MAX_STEPS``
        steps) or ``FAILED`` (the solver stopped for another reason).
    t_stop : ndarray
        ``(B,)`` where each column ended (``t1`` for SUCCESS).
    y_stop : ndarray
        ``(n, B)`` the state there (the crossing for DIVERGED, the last finite
        step for the failures).
    n_steps : ndarray
        ``(B,)`` accepted steps of each column.
    n_rejected : ndarray
        ``(B,)`` rejected steps of each column where the path counts them
        (neither scipy's solvers nor the compiled loop report them: zeros).
    nfev : int
        The most right-hand-side evaluations of any column.
    details : list of str or None
        The solver's words for each ``FAILED`` column (by column, "" for the
        others); None when no column has any.
    """

    t: np.ndarray
    x: np.ndarray
    ended: np.ndarray
    t_stop: np.ndarray
    y_stop: np.ndarray
    n_steps: np.ndarray
    n_rejected: np.ndarray
    nfev: int
    details: list[str] | None = None

    def endings(self) -> list[str]:
        """``ended`` in words."""
        return [ENDINGS[e] for e in self.ended]


def variant(system, b: int):
    """Variant ``b`` of a batch as a system of its own, without a batch axis.

    Every batched parameter takes its value ``[..., b]``; the rest is the
    batch's. This is the system a separate run of that variant runs (the
    same values, so the same plan and arithmetic as
    ``system.with_params({name: value_b})`` on the system without the batch).

    Parameters
    ----------
    system : System
        A batch (``param_batch`` B >= 1), or a system without one (returned as it is).
    b : int
        The variant, ``0 <= b < B``.

    Returns
    -------
    System
    """
    if not system.param_batch:
        return system
    params = {}
    for path, block in system.leaves:
        for pname, declared in block.params.items():
            name = f"{path}.{pname}"
            value = system.params[name]
            if value.ndim > declared.default.ndim:
                value = np.array(value[..., b])
                value.setflags(write=False)
            params[name] = value
    # A new System (fresh caches: a compiled model holds the batch's values), sharing the
    # structures built for each pattern with every system of the compile.
    return replace(system, params=params, param_batch=0)


def _code(end) -> int:
    """The code of a column's :class:`.ode._End` ("failed": COLLAPSED when the step size fell too low)."""
    if end.status != "failed":
        return _CODES[end.status]
    return COLLAPSED if "step size" in end.detail.lower() else FAILED


class _Spread:
    """The progress of column ``b`` of B, told as a time that goes from t0 to t1 once over the whole batch."""

    def __init__(self, progress, t0: float, t1: float, batch: int) -> None:
        self.progress, self.t0, self.span, self.batch = progress, t0, t1 - t0, batch

    def rhs(self, fun, b: int):
        """``fun`` that tells the progress where column ``b`` is at each evaluation."""
        done, t0, share = self.t0 + b * self.span / self.batch, self.t0, 1.0 / self.batch

        def told(t, y):
            self.progress.update(done + (t - t0) * share)
            return fun(t, y)

        return told


def solve_batch(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=None,
                t_eval=None, bound=1e6, progress=None, max_steps: int = _ode.MAX_STEPS) -> Solution:
    """Integrate a parameter batch as one separate scipy run per variant.

    Column ``b`` of the result is the run of variant ``b`` alone
    (:func:`variant`) with scipy's ``method`` solver, stepped as
    :func:`.ode.solve_ode` steps one run: the same steps, the same
    divergence stop, the same end (at most ``max_steps`` steps, which
    :func:`.ode.solve_ode` passes as its ``MAX_STEPS``). A
    variant that diverges or fails stops alone; the others go on to ``t1``.

    ``solve_ode`` checks the options (tspan, rtol, first_step, max_step, x0
    inside the bound) before it hands a batch here.

    Parameters
    ----------
    system : System
        The compiled system, a parameter batch of B variants (``param_batch``;
        0 runs it as one column).
    tspan : (float, float)
        ``(t0, t1)``.
    x0 : ndarray
        ``(n,)``, or ``(n, B)`` for one initial state per variant.
    method : str
        One of :data:`COLUMN_METHODS`.
    rtol, atol : float
        The tolerances (a batch takes one atol for every state).
    max_step : float
        The longest step.
    first_step : float or None
        The first step of every variant (None: each variant's own choice).
    t_eval : ndarray or None
        The times to record (None: :data:`DEFAULT_SAMPLES` equally spaced
        times over the span).
    bound : float
        A variant stops where a state of it reaches this magnitude.
    progress : object or None
        Told ``update(t)`` as the run goes, ``t`` going from ``t0`` to ``t1``
        once over the whole batch (column ``b`` of B at time ``s`` tells
        ``t0 + (b + (s - t0) / (t1 - t0)) (t1 - t0) / B``).

    Returns
    -------
    Solution
        ``x`` ``(n, n_t, B)`` (``(n, n_t)`` without a batch), NaN after a
        variant's stop; ``status`` "success" when every variant reached
        ``t1``, "failed" when any failed, else "diverged"; ``t_stop`` is
        ``t1`` if any variant reached it, else the latest stop;
        ``n_steps`` the most steps and ``nfev`` the most evaluations of any
        variant; ``diverged_at`` ``(B,)`` where each variant stopped (NaN
        where it reached ``t1``).

    Raises
    ------
    ParameterError
        A method not in :data:`COLUMN_METHODS`, or an ``atol`` that is not a number.
    """
    if method not in COLUMN_METHODS:
        raise ParameterError(f"simulate: method {method!r} cannot step the variants of a batch one by one; "
                             f"methods that can are {list(COLUMN_METHODS)}", name="method", value=method)
    if np.ndim(atol) != 0:
        raise ParameterError(f"simulate: atol got shape {np.shape(atol)}, expected a number for a parameter batch",
                             name="atol", value=atol)
    t0, t1 = float(tspan[0]), float(tspan[1])
    n, batched = system.n_states, bool(system.param_batch)
    batch = system.param_batch or 1
    x0 = np.asarray(x0, dtype=float)
    y0 = np.repeat(x0[:, None], batch, axis=1) if x0.ndim == 1 else x0.reshape(n, batch)
    times = np.linspace(t0, t1, DEFAULT_SAMPLES) if t_eval is None else np.asarray(t_eval, dtype=float)
    with np.errstate(all="ignore"):
        run = _run_columns(system, (t0, t1), y0, method, rtol, float(atol), max_step, first_step, times, bound,
                           progress, max_steps)
        rhs = system.backend(batched=True).rhs
        status, message = _batch_ending(system, run, method, rhs, t1, rtol, float(atol), bound, batched,
                                        max_steps)
    stopped = run.ended != SUCCESS
    t_stop = t1 if (~stopped).any() else float(np.max(run.t_stop))
    x = run.x if batched else run.x[:, :, 0]
    return Solution(run.t, x, status, message, run.nfev, t_stop, n_steps=int(run.n_steps.max()),
                    diverged_at=np.where(stopped, run.t_stop, np.nan) if batched else None)


def _run_columns(system, tspan, y0, method, rtol, atol, max_step, first_step, times, bound, progress,
                 max_steps: int) -> ColumnRun:
    """Each column of ``y0`` ``(n, B)`` as a separate run of its variant, recorded at ``times``."""
    t0, t1 = tspan
    n, batch = y0.shape
    x = np.full((n, times.size, batch), np.nan)
    ended = np.full(batch, SUCCESS)
    t_stop, y_stop = np.full(batch, t1), np.zeros((n, batch))
    steps, nfev, details = np.zeros(batch, dtype=np.int64), 0, [""] * batch
    if n == 0:                  # nothing to integrate (scipy's solvers finish at once too)
        return ColumnRun(times, x, ended, t_stop, y_stop, steps, np.zeros(batch, dtype=np.int64), 0)
    options = {"rtol": rtol, "atol": atol, "max_step": max_step}
    if first_step is not None:
        options["first_step"] = first_step
    spread = _Spread(progress, t0, t1, batch) if progress is not None else None
    for b in range(batch):
        fun = variant(system, b).backend(batched=False).rhs
        if spread is not None:
            fun = spread.rhs(fun, b)
        t, y, end, col_nfev, steps[b] = _ode._step_through(fun, t0, t1, y0[:, b].copy(), method, times, bound,
                                                           dict(options), max_steps)
        x[:, :t.size, b] = y
        ended[b], t_stop[b], y_stop[:, b], details[b] = _code(end), end.t_stop, end.y_stop, end.detail
        nfev = max(nfev, col_nfev)
    return ColumnRun(times, x, ended, t_stop, y_stop, steps, np.zeros(batch, dtype=np.int64), nfev,
                     details=details if np.any(ended == FAILED) else None)


def _column_failure(system, run: ColumnRun, col: int, method, rhs, t1, rtol, atol, batched: bool,
                    max_steps) -> str:
    """The message of failed column ``col``, as :func:`.ode._ending` words a run's (a non-finite
    value is looked for by replaying that column, in the batch, from its last good step)."""
    t_at, why = float(run.t_stop[col]), run.ended[col]
    if why == LIMIT:
        return messages.solver_failed(method, t_at, f"step limit: {messages.ode_step_limit(max_steps)}")
    frozen = np.where(np.isfinite(run.y_stop), run.y_stop, 0.0)

    def to_x(y_col):
        x = frozen.copy()
        x[:, col] = y_col
        return x if batched else x[:, 0]

    def fun(t, y_col):
        return rhs(t, to_x(y_col).reshape(frozen.shape[0], -1))[:, col]

    found = _ode.find_nonfinite(system, fun, t_at, run.y_stop[:, col], t1, to_x, rtol, atol)
    if found is not None:
        return messages.nonfinite(t_at, found[1], found[0])
    if why == NONFINITE:
        return messages.nonfinite(t_at, None)
    if why == FAILED and run.details is not None:
        return messages.solver_failed(method, t_at, run.details[col])
    return messages.collapsed(method, t_at, RK45.TOO_SMALL_STEP.rstrip("."))


def _batch_ending(system, run: ColumnRun, method, rhs, t1, rtol, atol, bound, batched,
                  max_steps) -> tuple[str, str]:
    """Status and message: the earliest failure, else the earliest divergence, and how many stopped.

    ``rhs`` is the batch's batched right-hand side (a failed column is
    replayed in it, to name the block that made a non-finite value).
    """
    diverged = run.ended == DIVERGED
    failed = (run.ended != SUCCESS) & ~diverged
    if not diverged.any() and not failed.any():
        return "success", "integration finished"
    batch = run.ended.size
    also = stopped_variants(int(diverged.sum()), int(failed.sum()), batch, t1)
    labels = system.layout.labels
    which = (lambda col: f" (variant {col})") if batched else (lambda col: "")
    if failed.any():
        col = int(np.flatnonzero(failed)[np.argmin(run.t_stop[failed])])
        text = _column_failure(system, run, col, method, rhs, t1, rtol, atol, batched, max_steps)
        return "failed", (f"variant {col} " if batched else "") + text + also
    col = int(np.flatnonzero(diverged)[np.argmin(run.t_stop[diverged])])
    y_stop = run.y_stop[:, col]
    row = int(np.argmax(np.where(np.isfinite(y_stop), np.abs(y_stop), np.inf)))
    return "diverged", messages.diverged(float(run.t_stop[col]), labels[row] + which(col), y_stop[row], bound) + also
