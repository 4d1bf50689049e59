"""Every column of a parameter batch on its own adaptive steps.

scipy's explicit Runge–Kutta pairs (``RK45``, ``RK23``, ``DOP853``),
vectorised over the columns of ``x`` ``(n, B)``: each column (variant) has
its own time ``t_b``, step size ``h_b``, accepted/rejected state, divergence
stop and end, and follows the steps a separate scalar run of that variant
takes (``scipy.integrate._ivp.rk``: the same formulas in the same order).
One loop iteration is one attempted step of every running column; each
column accepts or rejects on its own.

The batched right-hand side is always called on all B columns, with one
time per column (``t`` ``(B,)``, as the block contract allows): a column that
has stopped is evaluated at its frozen ``(t_b, x_b)`` and its output is
discarded. Evaluating only the running columns would need the system cut
down to those variants, and would save little: a batched call costs mostly
per call, not per column.

"To rounding": the sums over stages are BLAS products over the whole batch,
and the batched right-hand side is not the scalar one, so a column differs
from its scalar run in the last bits, as two scalar runs with different
backends do. That difference stays at rounding where the run is well
conditioned; where the step-size control amplifies it (an error estimate
at the level of rounding, DOP853 on a stiff loop, or the last seconds
before a burst), the column and the scalar run differ about as much as two
scalar runs with different backends do (measured on Rohrs' loop: burst
times over 100 s to 2e-7 both ways).

The step control, per column (``err`` the RMS norm of the embedded error
estimate scaled by ``atol + rtol max(|y|, |y_new|)``, ``q`` the order of the
error estimator)::

    accept if err < 1:  h <- h * min(10, 0.9 err^(-1/(q+1)))   (at most h right after a rejection)
    reject otherwise:   h <- h * max(0.2, 0.9 err^(-1/(q+1)))

with ``h`` clipped to ``[min_step, max_step]`` at the start of each step,
``min_step = 10 |nextafter(t_b, inf) - t_b|`` (a column fails once a rejected
step falls below it) and the last step landing on ``t1`` exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import DOP853, RK23, RK45
from scipy.integrate._ivp import dop853_coefficients

from ..errors import ParameterError
from . import status as messages
from .solution import Solution

#: The methods integrated column by column.
COLUMN_METHODS = ("RK45", "RK23", "DOP853")
#: The records of a run without ``t_eval``: the columns take steps of their
#: own, so there are no common step times to record.
DEFAULT_SAMPLES = 1001

# scipy's step-size control (scipy.integrate._ivp.rk).
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0

#: How a column ended (:attr:`ColumnRun.ended`).
RUNNING, SUCCESS, DIVERGED, NONFINITE, COLLAPSED, LIMIT = range(6)
ENDINGS = ("running", "success", "diverged", "nonfinite", "collapsed", "limit")


@dataclass(frozen=True)
class _Tableau:
    """A scipy Runge–Kutta pair, as the arrays its step and dense output use."""

    A_rows: tuple             # A_rows[s] = A[s, :s], the weights of stage s
    B: np.ndarray             # (S,) weights of the solution
    C: np.ndarray             # (S,) stage times
    E: np.ndarray             # (S+1,) error weights; DOP853: (2, S+1), its E5 and E3
    P: np.ndarray | None      # (S+1, order+1) dense output (RK23, RK45)
    order_q: int              # the order of the error estimator
    n_stages: int
    dop853: bool = False

    @staticmethod
    def of(solver) -> _Tableau:
        rows = tuple(np.ascontiguousarray(solver.A[s, :s]) for s in range(solver.n_stages))
        if solver is DOP853:
            return _Tableau(rows, DOP853.B, DOP853.C, np.stack([DOP853.E5, DOP853.E3]), None,
                            DOP853.error_estimator_order, DOP853.n_stages, dop853=True)
        return _Tableau(rows, solver.B, solver.C, solver.E, solver.P, solver.error_estimator_order,
                        solver.n_stages)


_TABLEAUS = {"RK45": _Tableau.of(RK45), "RK23": _Tableau.of(RK23), "DOP853": _Tableau.of(DOP853)}


@dataclass
class ColumnRun:
    """What :func:`integrate_columns` computed, column by column.

    Attributes
    ----------
    t : ndarray
        ``(n_t,)`` the recorded times.
    x : ndarray
        ``(n, n_t, B)`` states there; NaN after a column's stop.
    ended : ndarray
        ``(B,)`` int, how each column ended: :data:`SUCCESS`, :data:`DIVERGED`
        (at the bound), :data:`NONFINITE` (an accepted step was not finite:
        stopped at the step before), :data:`COLLAPSED` (the step size fell
        below ``min_step``) or :data:`LIMIT` (``max_steps`` steps).
    t_stop : ndarray
        ``(B,)`` where each column ended (``t1`` for SUCCESS).
    y_stop : ndarray
        ``(n, B)`` the state there (the crossing for DIVERGED, the last finite
        step for the failures).
    n_steps, n_rejected : ndarray
        ``(B,)`` accepted and rejected steps of each column (the accepted ones
        as a scalar run counts them: a non-finite step is not counted).
    nfev : int
        Calls of the batched right-hand side.
    """

    t: np.ndarray
    x: np.ndarray
    ended: np.ndarray
    t_stop: np.ndarray
    y_stop: np.ndarray
    n_steps: np.ndarray
    n_rejected: np.ndarray
    nfev: int

    def endings(self) -> list[str]:
        """``ended`` in words."""
        return [ENDINGS[e] for e in self.ended]


class _Evaluations:
    """The batched right-hand side on all B columns, with the stopped ones held
    at their frozen ``(t, y)`` (whatever a stage would have made of them), and
    the calls counted."""

    def __init__(self, rhs) -> None:
        self.rhs, self.nfev = rhs, 0
        self.idle = np.zeros(0, dtype=int)
        self.y_idle = None

    def hold(self, running: np.ndarray, y: np.ndarray) -> None:
        """Hold the columns not ``running`` at their states in ``y``."""
        self.idle = np.flatnonzero(~running)
        self.y_idle = y[:, self.idle]

    def __call__(self, t, x: np.ndarray) -> np.ndarray:
        if self.idle.size:
            x = x.copy()
            x[:, self.idle] = self.y_idle
        self.nfev += 1
        return self.rhs(t, x)


def _rms(x: np.ndarray) -> np.ndarray:
    """scipy's RMS norm ``|x|_2 / sqrt(n)``, of each column of ``(n, B)``."""
    return np.sqrt(np.einsum("ib,ib->b", x, x)) / x.shape[0] ** 0.5


def _py_min(a, b):
    """Python's ``min(a, b)`` elementwise (``b`` only where it is smaller: NaN keeps ``a``)."""
    return np.where(b < a, b, a)


def _py_max(a, b):
    """Python's ``max(a, b)`` elementwise (``b`` only where it is larger)."""
    return np.where(b > a, b, a)


def _initial_steps(evaluate, t0, y0, f0, t1, max_step, q, rtol, atol) -> np.ndarray:
    """scipy's ``select_initial_step`` (Hairer, Nørsett & Wanner II.4), one step per column."""
    span = abs(t1 - t0)
    scale = atol + np.abs(y0) * rtol
    d0, d1 = _rms(y0 / scale), _rms(f0 / scale)
    h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.where(d1 == 0, 1.0, d1))
    h0 = _py_min(h0, span)
    f1 = evaluate(t0 + h0, y0 + h0 * f0)
    d2 = _rms((f1 - f0) / scale) / h0
    small = (d1 <= 1e-15) & (d2 <= 1e-15)
    h1 = np.where(small, _py_max(1e-6, h0 * 1e-3),
                  (0.01 / np.where(small, 1.0, _py_max(d1, d2))) ** (1 / (q + 1)))
    h = _py_min(100 * h0, h1)
    return _py_min(_py_min(h, span), max_step)


class _Recorder:
    """The samples at ``t_eval``, each column from its own steps' dense output."""

    def __init__(self, t_eval: np.ndarray, t0: float, y0: np.ndarray) -> None:
        n, batch = y0.shape
        self.t_eval = t_eval
        self.x = np.full((n, t_eval.size, batch), np.nan)
        first = int(np.searchsorted(t_eval, t0, side="right"))      # the times up to t0 get x0
        self.x[:, :first] = y0[:, None, :]
        self.next = np.full(batch, first)

    def due(self, cols: np.ndarray, t_end: np.ndarray) -> np.ndarray:
        """Which of ``cols`` have samples in their step ending at ``t_end`` (``(cols.size,)``)."""
        return np.searchsorted(self.t_eval, t_end, side="right") > self.next[cols]

    def add(self, cols: np.ndarray, t_end: np.ndarray, dense) -> None:
        """Record the samples of ``cols`` up to ``t_end``, from ``dense(cols_of_each, times)``."""
        end = np.searchsorted(self.t_eval, t_end, side="right")
        counts = end - self.next[cols]
        which = np.repeat(cols, counts)
        first = np.repeat(self.next[cols], counts)
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        index = first + offsets
        self.x[:, index, which] = dense(which, self.t_eval[index])
        self.next[cols] = end


class _Dense:
    """The dense output of the last accepted step of some columns (scipy's
    ``RkDenseOutput`` and ``Dop853DenseOutput``), evaluated at one time per entry."""

    def __init__(self, tab: _Tableau, K, t_old, h, y_old, y, f, cols, evaluate) -> None:
        self.tab, self.t_old, self.h, self.y_old = tab, t_old, h, y_old
        self.position = np.full(h.size, -1)
        self.position[cols] = np.arange(cols.size)
        if not tab.dop853:
            self.Q = np.einsum("snb,sk->nkb", K[:, :, cols], tab.P)          # K^T P, (n, order+1) a column
            return
        # DOP853's three extra stages, for its interpolant of order 7; the other columns sit at y_old.
        hc = h[cols]
        for s, (a, c) in enumerate(zip(DOP853.A_EXTRA, DOP853.C_EXTRA, strict=True), start=tab.n_stages + 1):
            t_stage, x_stage = t_old.copy(), y_old.copy()
            t_stage[cols] += c * hc
            x_stage[:, cols] += np.tensordot(a[:s], K[:s, :, cols], axes=1) * hc
            K[s] = evaluate(t_stage, x_stage)
        Kc = K[:, :, cols]
        f_old, delta = Kc[0], y[:, cols] - y_old[:, cols]
        F = np.empty((dop853_coefficients.INTERPOLATOR_POWER, *delta.shape))
        F[0] = delta
        F[1] = hc * f_old - delta
        F[2] = 2 * delta - hc * (f[:, cols] + f_old)
        F[3:] = hc * np.einsum("ks,snb->knb", DOP853.D, Kc)
        self.F = F

    def __call__(self, which: np.ndarray, times: np.ndarray) -> np.ndarray:
        """``(n, m)``: column ``which[i]`` at ``times[i]``."""
        h, y_old = self.h[which], self.y_old[:, which]
        x = (times - self.t_old[which]) / h
        where = self.position[which]
        if not self.tab.dop853:
            Q = self.Q[:, :, where]                                           # (n, order+1, m)
            p = np.cumprod(np.tile(x, (Q.shape[1], 1)), axis=0)               # x, x^2, ...
            return h * np.einsum("nkm,km->nm", Q, p) + y_old
        y = np.zeros_like(y_old)
        for i, f in enumerate(self.F[::-1, :, where]):
            y += f
            y *= x if i % 2 == 0 else 1 - x
        return y + y_old


def _crossings(dense, cols, t_old, t_new, bound) -> np.ndarray:
    """The first time in ``(t_old, t_new]`` where max |y| of each column reaches the bound.

    Bisection on the step's dense output, all of ``cols`` at once; each
    column stops as :func:`.ode._crossing` does (interval below
    ``1e-12 max(1, |t|)``, 60 halvings at most).
    """
    lo, hi = t_old[cols].copy(), t_new[cols].copy()
    going = np.ones(cols.size, dtype=bool)
    for _ in range(60):
        idx = np.flatnonzero(going)
        if not idx.size:
            break
        mid = 0.5 * (lo[idx] + hi[idx])
        inside = np.all(np.abs(dense(cols[idx], mid)) < bound, axis=0)      # NaN counts as past
        lo[idx] = np.where(inside, mid, lo[idx])
        hi[idx] = np.where(inside, hi[idx], mid)
        going[idx] = ~(hi[idx] - lo[idx] <= 1e-12 * np.maximum(1.0, np.abs(hi[idx])))
    return hi


def integrate_columns(rhs, tspan, y0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf,
                      first_step=None, t_eval=None, bound=np.inf, progress=None, max_steps=None) -> ColumnRun:
    """Integrate ``y' = rhs(t, y)`` for every column of ``y0`` on its own steps.

    Column ``b`` takes the steps that scipy's ``method`` solver takes for
    ``y_b' = rhs(t, y)[:, b]`` alone (the same step sizes, rejections and
    values, to rounding), stops on its own at the bound and ends on its own.

    Parameters
    ----------
    rhs : callable
        ``rhs(t, y)`` with ``y`` ``(n, B)`` and ``t`` a float or a ``(B,)``
        array (one time per column), returning ``(n, B)``; each column
        depends only on that column.
    tspan : (float, float)
        ``(t0, t1)``, ``t0 < t1``.
    y0 : ndarray
        ``(n, B)`` initial states.
    method : str
        ``"RK45"``, ``"RK23"`` or ``"DOP853"``.
    rtol, atol : float
        The tolerances (one atol for all states).
    max_step : float
        The longest step.
    first_step : float or None
        The first step of every column (None: each column's own choice,
        scipy's ``select_initial_step``).
    t_eval : ndarray or None
        Increasing times to record, each column from its own steps' dense
        output; None: ``DEFAULT_SAMPLES`` equally spaced times over the span.
    bound : float
        A column stops where ``max |y_b|`` reaches it (the crossing,
        found on its step's dense output); NaN after.
    progress : object or None
        Told ``update(t)``, ``t`` the earliest time of the running columns,
        after each step.
    max_steps : int or None
        The most steps of one column (a column that needs more fails with
        :data:`LIMIT`); None: no limit.

    Returns
    -------
    ColumnRun
    """
    tab = _TABLEAUS[method]
    t0, t1 = float(tspan[0]), float(tspan[1])
    y = np.array(y0, dtype=float)
    n, batch = y.shape
    S = tab.n_stages
    t_eval = np.linspace(t0, t1, DEFAULT_SAMPLES) if t_eval is None else np.asarray(t_eval, dtype=float)
    evaluate = _Evaluations(rhs)
    if n == 0:                        # nothing to integrate (scipy's solvers finish at once too)
        x = np.zeros((0, t_eval.size, batch))
        return ColumnRun(t_eval, x, np.full(batch, SUCCESS), np.full(batch, t1), np.zeros((0, batch)),
                         np.zeros(batch, dtype=np.int64), np.zeros(batch, dtype=np.int64), 0)
    exponent = -1 / (tab.order_q + 1)
    recorder = _Recorder(t_eval, t0, y)
    t = np.full(batch, t0)
    f = evaluate(t0, y)
    h_abs = (np.full(batch, float(first_step)) if first_step is not None else
             _initial_steps(evaluate, t0, y, f, t1, max_step, tab.order_q, rtol, atol))
    K = np.empty((S + 1 + (3 if tab.dop853 else 0), n, batch))
    K_flat = K.reshape(K.shape[0], n * batch)          # a view: the stages as rows
    ended = np.full(batch, RUNNING)
    t_stop = np.full(batch, np.nan)
    y_stop = np.full((n, batch), np.nan)
    steps = np.zeros(batch, dtype=np.int64)
    rejected = np.zeros(batch, dtype=np.int64)
    retrying = np.zeros(batch, dtype=bool)        # scipy's step_rejected: no growth on the next success
    running = np.ones(batch, dtype=bool)
    limit = np.inf if max_steps is None else max_steps

    def stop(cols, why, t_at, y_at):
        ended[cols], t_stop[cols], y_stop[:, cols] = why, t_at, y_at
        running[cols] = False

    while True:
        # -- a new step: its limits (columns retrying a rejected step keep their h) --
        fresh = running & ~retrying
        over = fresh & (steps >= limit)
        if over.any():
            cols = np.flatnonzero(over)
            stop(cols, LIMIT, t[cols], y[:, cols])
        min_step = 10 * np.abs(np.nextafter(t, np.inf) - t)
        h_abs = np.where(fresh, np.where(h_abs > max_step, max_step, np.where(h_abs < min_step, min_step, h_abs)),
                         h_abs)
        small = running & (h_abs < min_step)
        if small.any():
            cols = np.flatnonzero(small)
            stop(cols, COLLAPSED, t[cols], y[:, cols])
        if not running.any():
            break
        evaluate.hold(running, y)
        t_new = np.where(running, t + h_abs, t)
        t_new = np.where(t_new > t1, t1, t_new)
        h = t_new - t                                     # 0 for the stopped columns: they stay put

        # -- the Runge–Kutta stages, as scipy's rk_step (y + (K^T a) h, on flat (stage, n*B) views) --
        K[0] = f
        for s in range(1, S):
            x_stage = (tab.A_rows[s] @ K_flat[:s]).reshape(n, batch)
            x_stage *= h
            x_stage += y
            K[s] = evaluate(t + tab.C[s] * h, x_stage)
        y_new = (tab.B @ K_flat[:S]).reshape(n, batch)
        y_new *= h
        y_new += y
        f_new = evaluate(t + h, y_new)
        K[S] = f_new

        # -- the error norm and the step control --
        scale = np.maximum(np.abs(y), np.abs(y_new))
        scale *= rtol
        scale += atol
        if tab.dop853:
            err5 = (tab.E[0] @ K_flat[:S + 1]).reshape(n, batch) / scale
            err3 = (tab.E[1] @ K_flat[:S + 1]).reshape(n, batch) / scale
            e5 = np.sqrt(np.einsum("ib,ib->b", err5, err5)) ** 2       # scipy: norm(err5)**2
            e3 = np.sqrt(np.einsum("ib,ib->b", err3, err3)) ** 2
            zero = (e5 == 0) & (e3 == 0)
            error = np.where(zero, 0.0, np.abs(h) * e5 / np.sqrt(np.where(zero, 1.0, e5 + 0.01 * e3) * n))
        else:
            estimate = (tab.E @ K_flat[:S + 1]).reshape(n, batch)
            estimate *= h
            error = _rms(estimate / scale)
        ratio = _SAFETY * np.where(error == 0, 1.0, error) ** exponent
        accept = running & (error < 1)
        reject = running & ~accept                       # a NaN error too, as in scipy
        grow = np.where(error == 0, _MAX_FACTOR, _py_min(_MAX_FACTOR, ratio))
        grow = np.where(retrying, _py_min(1.0, grow), grow)
        shrink = _py_max(_MIN_FACTOR, ratio)
        h_abs = np.where(accept, np.abs(h) * grow, np.where(reject, np.abs(h) * shrink, h_abs))
        retrying = np.where(accept, False, retrying | reject)
        rejected += reject

        if accept.any():
            cols = np.flatnonzero(accept)
            t_old, y_old = t.copy(), y.copy()
            t[cols], y[:, cols], f[:, cols] = t_new[cols], y_new[:, cols], f_new[:, cols]
            steps[cols] += 1
            _after_steps(tab, cols, K, t_old, t, y_old, y, f, h, bound, t1, evaluate, recorder, stop, steps)
        if progress is not None and running.any():
            progress.update(float(t[running].min()))

    return ColumnRun(recorder.t_eval, recorder.x, ended, t_stop, y_stop, steps, rejected, evaluate.nfev)


def _after_steps(tab, cols, K, t_old, t, y_old, y, f, h, bound, t1, evaluate, recorder, stop, steps) -> None:
    """The columns ``cols`` accepted a step: check it against the bound, record
    its samples, and stop the columns that diverged or reached ``t1``."""
    y_cols = y[:, cols]
    past = ~np.all(np.abs(y_cols) < bound, axis=0)        # NaN counts as past
    nonfinite = np.zeros(cols.size, dtype=bool)
    if past.any():
        nonfinite[past] = ~np.all(np.isfinite(y_cols[:, past]), axis=0)
    if nonfinite.any():
        # An accepted step that is not finite: the column stops at the step before, uncounted.
        bad = cols[nonfinite]
        t[bad], y[:, bad] = t_old[bad], y_old[:, bad]
        steps[bad] -= 1
        stop(bad, NONFINITE, t_old[bad], y_old[:, bad])
    diverged = past & ~nonfinite
    t_end = t[cols].copy()
    due = recorder.due(cols, t_end) & ~nonfinite
    if due.any() or diverged.any():
        dense_cols = cols[due | diverged]
        dense = _Dense(tab, K, t_old, h, y_old, y, f, dense_cols, evaluate)
        if diverged.any():
            crossing = cols[diverged]
            t_cross = _crossings(dense, crossing, t_old, t, bound)
            y_cross = dense(crossing, t_cross)
            t_end[diverged] = t_cross
            due = recorder.due(cols, t_end) & ~nonfinite
            # Held at the start of the diverging step, inside the bound.
            t[crossing], y[:, crossing] = t_old[crossing], y_old[:, crossing]
            stop(crossing, DIVERGED, t_cross, y_cross)
        if due.any():
            recorder.add(cols[due], t_end[due], dense)
    done = (t_end >= t1) & ~past
    if done.any():
        finished = cols[done]
        stop(finished, SUCCESS, t1, y[:, finished])


def _column_failure(system, run: ColumnRun, col: int, method, rhs, t1, rtol, atol, batched: bool,
                    max_steps) -> str:
    """The message of failed column ``col``, as :func:`.ode._ending` words a scalar run's
    (a non-finite value is looked for by replaying that column from its last good step)."""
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

    found = messages.find_nonfinite(system, fun, t_at, run.y_stop[:, col], t1, to_x, rtol, atol)
    if found is not None:
        return messages.nonfinite(t_at, found[1], found[0])
    if why == NONFINITE:
        return messages.nonfinite(t_at, None)
    return messages.collapsed(method, t_at, RK45.TOO_SMALL_STEP.rstrip("."))


def stopped_variants(n_diverged: int, n_failed: int, batch: int, t1: float) -> str:
    """How many variants of a batch stopped on their own, and why; nothing for one variant.

    Parameters
    ----------
    n_diverged, n_failed : int
        The variants stopped at the divergence bound, and those that failed.
    batch : int
        The number of variants.
    t1 : float
        The end of the span, which the others reached.
    """
    if batch <= 1:
        return ""
    parts = ([f"{n_diverged} diverged"] if n_diverged else []) + ([f"{n_failed} failed"] if n_failed else [])
    rest = batch - n_diverged - n_failed
    return (f"; of {batch} variants, {' and '.join(parts)}, each stopped at its own time (diverged_at), "
            f"and {rest} reached t = {t1:g}")


def solve_columns(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf,
                  first_step=None, t_eval=None, bound=1e6, progress=None, max_steps=None) -> Solution:
    """Integrate a parameter batch with every variant on its own adaptive steps.

    Column ``b`` of the result equals a separate run of variant ``b`` with
    scipy's ``method`` solver (``solve_ode`` on the system with that
    variant's parameters) to rounding: the same steps, the same divergence
    stop, the same end. A variant that diverges or fails stops alone; the
    others go on to ``t1``.

    Without ``t_eval`` the run is recorded at ``DEFAULT_SAMPLES`` (1001)
    equally spaced times over the span, from each column's dense output:
    the columns take steps of their own, so there are no common step times.

    ``solve_ode`` checks the options (tspan, rtol, first_step, max_step, x0
    inside the bound) before it hands a batch here, with ``max_steps`` its
    ``MAX_STEPS``.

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
        The times to record.
    bound : float
        A variant stops where a state of it reaches this magnitude.
    progress : object or None
        Told ``update(t)``, the earliest time of the running variants, as the run goes.
    max_steps : int or None
        The most steps of one variant (``blockflow.solvers.ode.MAX_STEPS``);
        a variant that needs more fails on its own. None: no limit.

    Returns
    -------
    Solution
        ``x`` ``(n, n_t, B)`` (``(n, n_t)`` without a batch), NaN after a
        variant's stop; ``status`` "success" when every variant reached
        ``t1``, "failed" when any failed, else "diverged"; ``t_stop`` is
        ``t1`` if any variant reached it, else the latest stop;
        ``n_steps`` the most steps of any variant; ``diverged_at`` ``(B,)``
        where each variant stopped (NaN where it reached ``t1``).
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
    rhs = system.backend(batched=True).rhs
    with np.errstate(all="ignore"):
        run = integrate_columns(rhs, (t0, t1), y0, method=method, rtol=rtol, atol=float(atol),
                                max_step=max_step, first_step=first_step, t_eval=t_eval, bound=bound,
                                progress=progress, max_steps=max_steps)
        status, message = _batch_ending(system, run, method, rhs, t1, rtol, atol, bound, batched, max_steps)
    stopped = run.ended != SUCCESS
    reached = ~stopped
    t_stop = t1 if reached.any() else float(np.max(run.t_stop))
    diverged_at = np.where(stopped, run.t_stop, np.nan)
    x = run.x if batched else run.x[:, :, 0]
    return Solution(run.t, x, status, message, run.nfev, t_stop, n_steps=int(run.n_steps.max()),
                    diverged_at=diverged_at if batched else None)


def _batch_ending(system, run: ColumnRun, method, rhs, t1, rtol, atol, bound, batched,
                  max_steps) -> tuple[str, str]:
    """Status and message: the earliest failure, else the earliest divergence, and how many stopped."""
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
