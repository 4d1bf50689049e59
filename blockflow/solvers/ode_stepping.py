"""One scipy ODE solver stepped through a span: the loop ``solve_ivp`` runs, with a divergence check.

The ``OdeSolver`` classes of ``solve_ivp`` are driven step by step -- the same
steps and the same right-hand-side evaluations as ``solve_ivp`` -- so that
divergence is checked once per step at the cost of one ``max``; at a crossing
the run stops there, found on the step's dense output. Used by
:mod:`.ode` (one run, or a batch stepped together) and :mod:`.ode_batch`
(a batch as one run per column), and by :func:`find_nonfinite`, which
replays a failed run on these steps to find where it first went non-finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, Radau

from ..errors import BlockflowError
from . import status as messages

#: Steps in a row that leave t where it was before a run is called stalled.
_MAX_STALLED = 100
#: The most steps one ODE run may take: a run that needs more (a span far
#: longer than the dynamics, or a tiny max_step) ends as "failed" and says so.
MAX_STEPS = 10**7



_SOLVERS = {"RK45": RK45, "RK23": RK23, "DOP853": DOP853, "LSODA": LSODA, "BDF": BDF, "Radau": Radau,
            "dopri5": RK45, "dop853": DOP853}     # messages name the method as it was asked for


def _magnitude(y: np.ndarray) -> float:
    """max |y|, NaN if any element is NaN."""
    return max(float(y.max()), -float(y.min())) if y.size else 0.0


def _crossing(sol, t_old: float, t_new: float, bound: float) -> float:
    """The first time in (t_old, t_new] where max |y| reaches the bound, by bisection
    on the step's dense output (a NaN counts as past the bound)."""
    lo, hi = t_old, t_new
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _magnitude(sol(mid)) < bound:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, abs(hi)):
            break
    return hi


@dataclass
class _End:
    """How a run ended, before it is put in words (see :func:`_ending`).

    ``status`` is "success", "diverged" (``(t_stop, y_stop)`` the
    crossing), or, with ``(t_stop, y_stop)`` the last finite step (where a
    diagnosis starts), "nonfinite", "limit" (``MAX_STEPS``) or "failed"
    (``detail`` says why).
    """

    status: str
    detail: str
    t_stop: float
    y_stop: np.ndarray | None


class _Samples:
    """The recorded solution: every step, or the times of ``t_eval`` (from
    each step's dense output)."""

    def __init__(self, t0: float, y0: np.ndarray, t_eval) -> None:
        self.t_eval = t_eval
        self.ts, self.ys = ([t0], [y0.copy()]) if t_eval is None else ([], [])
        self.j = 0
        if t_eval is not None:
            while self.j < t_eval.size and t_eval[self.j] <= t0:
                self.ts.append(t_eval[self.j])
                self.ys.append(y0.copy())
                self.j += 1

    def add(self, solver, t_new: float, y_new: np.ndarray) -> None:
        """Record the step of ``solver`` that ended at ``t_new`` (the crossing, for a diverging step)."""
        if self.t_eval is None:
            self.ts.append(t_new)
            self.ys.append(y_new.copy())
            return
        t_eval, j = self.t_eval, self.j
        k = j
        while k < t_eval.size and t_eval[k] <= t_new:
            k += 1
        if k > j:
            values = solver.dense_output()(t_eval[j:k])
            self.ts.extend(t_eval[j:k])
            self.ys.extend(values.T)
            self.j = k

    def arrays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``t`` ``(n_t,)`` and ``y`` ``(n, n_t)``."""
        t = np.array(self.ts)
        y = np.array(self.ys).T if self.ys else np.zeros((n, 0))
        return t, y


class _Stepper:
    """Steps a solve_ivp solver, checking each step against the bound."""

    def __init__(self, solver, bound: float, samples: _Samples, copy: bool, max_steps: int = MAX_STEPS) -> None:
        self.solver, self.bound, self.samples, self.max_steps = solver, bound, samples, max_steps
        self.copy = copy            # RK solvers make a new y each step; LSODA's may be written in place
        self.attempts = self.stalled = self.accepted = 0

    def step(self) -> _End | None:
        """One step; how the run ended, or None while it goes on."""
        solver = self.solver
        t_old, y_old = solver.t, (solver.y.copy() if self.copy else solver.y)
        self.attempts += 1
        if self.attempts > self.max_steps:
            return _End("limit", "", t_old, y_old)
        try:
            message = solver.step()
        except BlockflowError:
            raise
        except Exception as exc:          # scipy's linear algebra giving up (a singular Newton matrix, ...)
            return _End("failed", f"{type(exc).__name__}: {exc}", t_old, y_old)
        # LSODA can go on taking steps of size zero forever at a discontinuity.
        self.stalled = self.stalled + 1 if solver.t == t_old else 0
        if solver.status == "failed" or self.stalled > _MAX_STALLED:
            detail = str(message or "the solver failed") if self.stalled <= _MAX_STALLED else (
                messages.stalled(solver.step_size))
            return _End("failed", detail, solver.t, solver.y)
        return self._check(t_old, y_old)

    def _check(self, t_old: float, y_old: np.ndarray) -> _End | None:
        """Record an accepted step; stop at the bound (at the crossing, on the step's dense output)."""
        solver = self.solver
        t_new, y_new = solver.t, solver.y
        diverged = not _magnitude(y_new) < self.bound          # also for NaN
        if diverged and not np.all(np.isfinite(y_new)):
            # An accepted non-finite step (LSODA does that): keep what came before.
            return _End("nonfinite", "", t_old, y_old)
        self.accepted += 1
        if diverged:
            sol = solver.dense_output()
            t_new = _crossing(sol, t_old, t_new, self.bound)
            y_new = sol(t_new)
        self.samples.add(solver, t_new, y_new)
        return _End("diverged", "", t_new, y_new) if diverged else None


def _step_through(fun, t0, t1, y0, method, t_eval, bound, options, max_steps: int = MAX_STEPS):
    """Run a solve_ivp method step by step, at most ``max_steps`` steps (the caller's
    ``blockflow.solvers.ode.MAX_STEPS``, so that lowering that one lowers every run's).

    Returns ``(t, y, end, nfev, n_steps)`` with ``end`` an :class:`_End`.
    """
    solver = _SOLVERS[method](fun, t0, y0, t1, vectorized=False, **options)
    samples = _Samples(t0, y0, t_eval)
    stepper = _Stepper(solver, bound, samples, copy=method == "LSODA", max_steps=max_steps)
    end = None
    while end is None and solver.status == "running":
        end = stepper.step()
    if end is None:
        end = _End("success", "", t1, solver.y)
    end.t_stop, end.y_stop = float(end.t_stop), np.array(end.y_stop)
    t, y = samples.arrays(y0.size)
    return t, y, end, solver.nfev, stepper.accepted


class _FirstNonfinite(Exception):
    """Raised by :func:`find_nonfinite`'s watched right-hand side at its first non-finite value: the replay ends."""


def find_nonfinite(system, fun, t0: float, y0: np.ndarray, t1: float, to_x, rtol: float, atol,
                   max_steps: int = 2000) -> tuple[float, str | None] | None:
    """Replay a failed run from its last good point to find where it first goes non-finite.

    The hot path never checks for NaN (that would cost a test per call);
    after a failure this replay of ``fun`` from ``(t0, y0)``, RK45 on the
    reference stepping (:func:`_step_through`) with every evaluation checked,
    stops at the first evaluation that is not finite and asks the system
    which block made it.

    Parameters
    ----------
    system : System
        The compiled system (``first_nonfinite`` names the block).
    fun : callable
        ``fun(t, y)``, the right-hand side the run integrated (flat ``y``).
    t0 : float
        The last good time.
    y0 : ndarray
        The flat state there.
    t1 : float
        The end of the span.
    to_x : callable
        Flat ``y`` to ``x`` ``(n,)`` or ``(n, B)``.
    rtol, atol : float
        The replay's tolerances.
    max_steps : int
        The longest replay.

    Returns
    -------
    tuple or None
        ``(t, description)``, or None when the replay meets no non-finite value.
    """
    seen: list[tuple[float, np.ndarray]] = []

    def watched(t, y):
        d = fun(t, y)
        if not np.all(np.isfinite(d)):
            seen.append((t, np.array(y)))
            raise _FirstNonfinite
        return d

    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(y0)):
            return None
        try:
            _step_through(watched, t0, t1, y0, "RK45", None, np.inf, {"rtol": rtol, "atol": atol}, max_steps)
        except (_FirstNonfinite, ValueError, ZeroDivisionError, FloatingPointError):
            pass           # the replay may break down too; what it saw is what counts
    if not seen:
        return None
    t, y = seen[0]
    x = to_x(y)
    column = None
    if x.ndim > 1:
        d = system.backend(batched=True).rhs(t, x)
        column = int(np.flatnonzero(~np.all(np.isfinite(d), axis=0))[0])
    finding = system.first_nonfinite(t, x, column=column)
    text = finding.describe(system.layout.labels) if finding is not None else None
    if text is not None and column is not None:
        text += f" (variant {column})"
    return float(t), text
