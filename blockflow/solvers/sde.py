"""Stochastic integrators for ``dx = f(t, x) dt + g(t, x) dW`` (Itô, diagonal noise).

All paths of an ensemble (and all variants of a parameter batch) are
integrated at once on the trailing batch axis, in one vectorised loop. The
Brownian motion comes from :class:`~blockflow.solvers.brownian.BrownianTree`,
a deterministic function of (seed, path, t); column ``v * n_paths + k`` is
path ``first_path + k`` of variant v.

Adaptive runs put every column on steps of its own (:class:`_ColumnRun`):
each iteration every running column tries one step from its own time, and
accepts or rejects it by its own error estimate; a column that is done,
diverged or failed is frozen while the others go on. So each column is the
run it would be on its own (to rounding; bit for bit where the evaluation of
one column does not depend on the others, as with the plain and fused
plans), its steps do not depend on the number of paths, and a column that
diverges or whose step collapses stops alone. The other runs share their
steps (:class:`_SDERun`): fixed steps (the same for every column anyway),
a single column (the same rule on scalars, cheaper), and hybrid runs
(sample hits, breakpoints and events, :mod:`.sde_hybrid`), whose adaptive
steps the worst column sets.

Every method is one step class in :mod:`.sde_methods` (its docstring has
its update formula), registered in :data:`SDE_METHODS`, and every one runs
through the one loop here (:func:`solve_sde`). Methods (strong order in
brackets):

``"EM"``
    Euler–Maruyama, fixed step: ``x + f h + g ΔW`` (1.0 for additive noise,
    0.5 otherwise).
``"Milstein"``
    Derivative-free Milstein for diagonal noise, fixed step (1.0;
    Kloeden & Platen 1992, eq. 11.1.5): adds
    ``(g(Υ) - g(x)) (ΔW² - h) / (2 √h)`` with ``Υ = x + f h + g √h``.
``"SRA1"``
    Rößler's (2010) stochastic Runge–Kutta method for additive noise (1.5).
    With ``dt`` it takes fixed steps; without, it is adaptive: the
    difference to its embedded Euler–Maruyama solution estimates the local
    error (cf. Rackauckas & Nie 2017), a rejected step is retried shorter
    on the same Brownian path.

Fixed steps are ``(t1 - t0) / 2^k``, the largest such step not above the
``dt`` asked for, so every step lies on the Brownian tree's dyadic grid and
halving ``dt`` refines the same path.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from ..runtime.hybrid import HybridModel
from . import status as messages
from .brownian import GRID_LEVEL, BrownianTree, GridPath
from .hybrid import needs_hybrid_loop
from .sde_columns import BrownianBridge, ColumnRecorder, DivergenceGuard, Recorder
from .sde_hybrid import HybridSDEModel, HybridSteps
from .sde_methods import SDE_METHODS, Increment, SDEMethod, SDEModel, Start, Trial, register
from .solution import Solution

__all__ = ["MAX_FIXED_STEPS", "SDE_METHODS", "SDEMethod", "SDESolution", "register", "solve_sde"]

#: The most fixed steps one SDE run may take (``(t1 - t0) / dt``, rounded up
#: to a power of two): a dt far too small for its span is refused up front
#: instead of running for days.
MAX_FIXED_STEPS = 2**24

#: The one solution type (see :mod:`.solution`), by its SDE name.
SDESolution = Solution

#: The shortest adaptive step, in grid units: a step rejected there ends the run.
_FINEST_UNITS = 8


def _quantise(q: int) -> int:
    """Round a step (in grid units) down to 3 significant bits, so step ends
    stay on coarse dyadic points of the Brownian tree."""
    q = max(int(q), 1)
    e = q.bit_length() - 3
    return (q >> e) << e if e > 0 else q


def _quantise_columns(q: np.ndarray) -> np.ndarray:
    """:func:`_quantise` of every column's step ``(B,)`` (int64)."""
    q = np.maximum(q, 1)
    e = np.maximum(np.frexp(q.astype(float))[1] - 3, 0)        # bit_length - 3 (exact below 2^53)
    return (q >> e) << e


def _column_rms(a: np.ndarray) -> np.ndarray:
    """``sqrt(mean(a², axis=0))`` per column, summed row after row whatever the number of
    columns: numpy sums a single column pairwise (another rounding), so it gets a twin."""
    if a.shape[1] == 1:
        return _column_rms(np.concatenate([a, a], axis=1))[:1]
    return np.sqrt(np.mean(a * a, axis=0))


# -- what to integrate, and on which grid ------------------------------------------------
def _method_class(method: str, system, noisy: bool) -> type[SDEMethod]:
    """The step class of ``method``, checked against the system's noise."""
    if method not in SDE_METHODS:
        raise ParameterError(f"simulate: SDE method {method!r} is not known; SDE methods are {list(SDE_METHODS)}")
    kind = SDE_METHODS[method]
    if kind.additive_only and noisy and not system.is_additive:
        raise ParameterError(
            f"simulate: {method} needs additive noise, but a block declares noise that depends on the state; "
            "use method='Milstein' or 'EM' with a fixed dt"
        )
    return kind


def _grid_level(span: float, dt: float | None) -> int:
    """``k`` of the fixed step ``span / 2^k``, the largest not above ``dt`` (0 without dt)."""
    if dt is None:
        return 0
    if not (np.isfinite(dt) and dt > 0):
        raise ParameterError(f"simulate: dt got {dt!r}, expected a positive step")
    if not span / dt <= MAX_FIXED_STEPS:      # also for span / dt = inf
        raise ParameterError(
            f"simulate: dt={dt:g} over a span of {span:g} would take more than the {MAX_FIXED_STEPS:,} steps "
            "allowed (blockflow.solvers.sde.MAX_FIXED_STEPS); use a larger dt (or the adaptive SRA1, without dt, "
            "for additive noise)", name="dt", value=dt)
    level = max(0, math.ceil(math.log2(span / dt) - 1e-9))
    if level > GRID_LEVEL:
        raise ParameterError(f"simulate: dt={dt:g} is below the finest Brownian grid step {span / 2**GRID_LEVEL:g}")
    return level


def _default_t_eval(t0: float, t1: float, level: int, adaptive: bool) -> np.ndarray:
    """1001 times for an adaptive run; the ends of the fixed steps (about 1000 of them at most) otherwise."""
    if adaptive:
        return np.linspace(t0, t1, 1001)
    span = t1 - t0
    n_steps = 2**level
    stride = max(1, n_steps // 1000)
    return t0 + span * np.arange(0, n_steps + 1, stride) / n_steps


def _initial_columns(x0, variants: int, n_paths: int) -> np.ndarray:
    """One initial state, or one per variant: column ``v * n_paths + k`` is path k of variant v."""
    x0 = np.asarray(x0, dtype=float)
    batch = variants * n_paths
    return np.repeat(x0[:, None], batch, axis=1) if x0.ndim == 1 else np.repeat(x0, n_paths, axis=1)


class _Increments:
    """``(ΔW, I10)`` between grid indices of the shared steps, the same paths for every
    parameter variant. The tree's values at the last two points are kept (a step starts
    where the last one ended, or is retried from where the rejected one started)."""

    def __init__(self, tree: BrownianTree, variants: int, level: int | None = None) -> None:
        self.tree, self.variants = tree, variants
        self._known: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # Fixed steps: the path on their grid level by level (GridPath), not a descent per step.
        self._at = tree.at if level is None else GridPath(tree, level).at

    def between(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        w_a, i_a = self._known[a] if a in self._known else self._at(a)
        w_b, i_b = self._known[b] if b in self._known else self._at(b)
        self._known = {a: (w_a, i_a), b: (w_b, i_b)}
        h = self.tree.time(b) - self.tree.time(a)
        dw, i10 = w_b - w_a, i_b - i_a - h * w_a
        if self.variants > 1:
            dw, i10 = np.tile(dw, (1, self.variants)), np.tile(i10, (1, self.variants))
        return dw, i10

    def w_at(self, k: int) -> np.ndarray:
        """``W`` ``(m, B)`` at grid index ``k``, for every column (the ends of the last step without a query)."""
        w = self._known[k][0] if k in self._known else self._at(k)[0]
        return np.tile(w, (1, self.variants)) if self.variants > 1 else w


# -- step sizes: what to try next, and whether a trial step stands ------------------------
_ACCEPT, _REJECT, _RETRY, _COLLAPSED = "accept", "reject", "retry", "collapsed"


class _FixedSteps:
    """Steps of ``units`` grid units, every one accepted."""

    rejected = 0

    def __init__(self, units: int) -> None:
        self.units = units

    def proposal(self) -> int:
        return self.units

    def judge(self, q: int, t: float, x: np.ndarray, trial: Trial, guard: DivergenceGuard) -> str:
        return _ACCEPT


class _AdaptiveSteps:
    """Shared adaptive steps (hybrid runs, and a run of one column) from the embedded error estimate of a
    :class:`Trial`: its RMS norm per column, scaled by ``atol + rtol max(|x|, |x_new|)``,
    the worst column alive deciding. The step grows by at most 2x, and not at all
    right after a rejection (the rule of :class:`_ColumnSteps`, for one column)."""

    def __init__(self, units: int, rtol: float, atol: float) -> None:
        self.units, self.rtol, self.atol = units, rtol, atol
        self.rejected = 0
        self.just_rejected = False

    def proposal(self) -> int:
        return _quantise(self.units)

    def judge(self, q: int, t: float, x: np.ndarray, trial: Trial, guard: DivergenceGuard) -> str:
        """``_ACCEPT``, ``_REJECT`` (try shorter), ``_RETRY`` (columns with a
        non-finite stage were stopped: no step size helps those) or
        ``_COLLAPSED`` (rejected at the finest step)."""
        scale = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(trial.x))
        per_column = _column_rms(trial.error / scale)
        broken = guard.alive & ~np.isfinite(per_column)
        if broken.any():
            guard.stop_nonfinite(t, x, np.flatnonzero(broken), trial.probes)
            return _RETRY
        e = float(np.max(np.where(guard.alive, per_column, 0.0)))
        factor = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 / math.sqrt(e)))
        if e > 1.0:
            self.just_rejected = True
            self.rejected += 1
            if q <= _FINEST_UNITS:
                return _COLLAPSED
            self.units = max(1, int(q * factor))
            return _REJECT
        # At most the whole grid: steps cut short by hits or events would else double it past any float.
        self.units = min(max(1, int(q * (min(factor, 1.0) if self.just_rejected else factor))), 2**GRID_LEVEL)
        self.just_rejected = False
        return _ACCEPT


# -- the one loop ---------------------------------------------------------------------------
class _SDERun:
    """One integration: the loop's state between steps, and the loop."""

    def __init__(self, method: SDEMethod, control, tree: BrownianTree, increments: _Increments,
                 guard: DivergenceGuard, recorder: Recorder, t0: float, x: np.ndarray, progress,
                 hybrid: HybridSteps | None = None) -> None:
        self.method, self.model, self.control = method, method.model, control
        self.tree, self.increments, self.guard, self.recorder = tree, increments, guard, recorder
        self.progress = progress
        self.hybrid = hybrid
        if hybrid is not None:
            x = hybrid.instant(t0, x)
            self.recorder.overwrite(t0, self._ext(x))
        self.k, self.t, self.x = 0, t0, x
        self.f, self.g = self.model.drift_diffusion(t0, x)
        self.steps = 0
        self.status, self.message = "success", "integration finished"

    def run(self) -> None:
        with np.errstate(over="ignore", invalid="ignore"):
            while self.k < self.tree.n_grid and self.guard.alive.any() and self._attempt():
                pass

    def _attempt(self) -> bool:
        """Try one step from ``(t, x)``; False ends the run."""
        name = self.method.name
        if self.steps + self.control.rejected >= MAX_FIXED_STEPS:
            return self._fail(messages.step_limit(name, self.t, MAX_FIXED_STEPS,
                                                  "blockflow.solvers.sde.MAX_FIXED_STEPS"))
        q = self.control.proposal()
        b = min(self.k + q, self.tree.n_grid)
        tb = self.tree.time(b)
        boundary = None
        if self.hybrid is not None:
            # Sample hits, breakpoints and tstops end a step (at the nearest grid point; blocks see the exact time).
            k_stop, t_stop = self.hybrid.next_boundary(self.t)
            if k_stop <= b:
                b, boundary = k_stop, t_stop
                tb = t_stop if k_stop < self.tree.n_grid else self.tree.time(b)
        inc = Increment(tb - self.t, tb, *self.increments.between(self.k, b))
        trial = self.method.step(Start(self.t, self.x, self.f, self.g), inc)
        verdict = self.control.judge(q, self.t, self.x, trial, self.guard)
        if verdict == _COLLAPSED:
            finest = self.tree.span / 2**GRID_LEVEL * _FINEST_UNITS
            return self._fail(messages.collapsed(name, self.t, messages.grid_floor(finest)))
        if verdict == _ACCEPT:
            self._accept(b, tb, trial, boundary)
        return True

    def _ext(self, x: np.ndarray) -> np.ndarray:
        """What is recorded: ``x``, and the held outputs of a hybrid run under it."""
        return x if self.hybrid is None else np.concatenate([x, self.model.h])

    def _accept(self, b: int, tb: float, trial: Trial, boundary: float | None = None) -> None:
        self.guard.check(self.t, tb, self.x, trial.x, trial.probes)
        x_new, stops = trial.x, None
        noise = None
        if self.recorder.bridge is not None:      # the step's Brownian path, for what lies between its ends
            noise = (self.k, b, self.increments.w_at(self.k), self.increments.w_at(b), self.g)
        recorded = self.guard.alive                           # the columns alive through this step
        x_path, jump = x_new, None                            # the step's path, before any event in it
        if self.hybrid is not None:
            recorded = recorded.copy()
            x_new, stops = self.hybrid.after_step(self.t, self.x, b, tb, x_new, recorded, noise)
            jump = self.hybrid.jump
            self.guard.alive &= ~np.isfinite(stops)           # a terminal event stops its column (after t*)
        self.recorder.step(self.t, self._ext(self.x), tb, self._ext(x_path), recorded, stops, noise, jump)
        self.steps += 1
        self.k, self.t, self.x = b, tb, x_new
        if boundary is not None:
            self.x = self.hybrid.instant(boundary, self.x)
            self.recorder.overwrite(tb, self._ext(self.x))
        if self.progress is not None:
            self.progress.update(self.t)
        if self.k < self.tree.n_grid:
            self.f, self.g = self.model.drift_diffusion(self.t, self.x)

    def _fail(self, message: str) -> bool:
        self.status, self.message = "failed", message
        return False


class _ColumnSteps:
    """Adaptive steps of every column on its own, from the embedded error estimate of a
    :class:`Trial`: its RMS norm ``e`` per column, scaled by ``atol + rtol max(|x|, |x_new|)``.
    ``e <= 1`` accepts the column's step, else it is retried shorter; the next step is
    ``q min(2, max(0.2, 0.9 / sqrt(e)))``, and does not grow right after a rejection.

    Attributes
    ----------
    units : ndarray
        ``(B,)`` the next step of each column, in grid units (before :func:`_quantise_columns`).
    just_rejected : ndarray
        ``(B,)`` bool.
    rejected : ndarray
        ``(B,)`` rejected steps of each column.
    """

    def __init__(self, batch: int, units: int, rtol: float, atol) -> None:
        self.rtol, self.atol = rtol, atol
        self.units = np.full(batch, units, dtype=np.int64)
        self.just_rejected = np.zeros(batch, dtype=bool)
        self.rejected = np.zeros(batch, dtype=np.int64)

    def judge(self, q: np.ndarray, running: np.ndarray, x: np.ndarray, trial: Trial):
        """The verdict of each running column on its trial step.

        Returns
        -------
        accepted, rejected, broken : ndarray
            ``(B,)`` bool: the step stands; it is retried shorter (``units`` updated); the
            column's error is not finite (no step size helps it).
        """
        scale = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(trial.x))
        e = _column_rms(trial.error / scale)
        broken = running & ~np.isfinite(e)
        going = running & ~broken
        e = np.where(going, e, 0.0)
        # The rule of _AdaptiveSteps, in the same operations (a column alone runs through it).
        factor = np.minimum(2.0, np.maximum(0.2, 0.9 / np.sqrt(e)))        # 2 where e == 0
        rejected = going & (e > 1.0)
        accepted = going & ~rejected
        grow = np.where(self.just_rejected, np.minimum(factor, 1.0), factor)
        units = np.maximum(1, (q * np.where(rejected, factor, grow)).astype(np.int64))
        self.units = np.where(going, units, self.units)
        self.just_rejected = (self.just_rejected | rejected) & ~accepted
        self.rejected += rejected
        return accepted, rejected, broken


class _ColumnRun:
    """An adaptive run with every column on its own steps: per-column grid index ``k``,
    time ``t`` and step, all columns advanced in one vectorised loop.

    Each iteration every running column (alive, not failed, not at the end) tries one
    step; the others take a step of no consequence, whose result is dropped. A column
    whose step collapses (rejected at the finest step) or that needs more than
    :data:`MAX_FIXED_STEPS` steps fails alone; one that diverges is stopped by the guard.

    Attributes
    ----------
    accepted : ndarray
        ``(B,)`` accepted steps of each column.
    iterations : int
        Passes of the loop (the most steps tried by any column).
    failures : list of (int, float, str)
        Columns that failed: column, time, message (in the order they failed).
    """

    def __init__(self, method: SDEMethod, tree: BrownianTree, guard: DivergenceGuard,
                 recorder: ColumnRecorder, control: _ColumnSteps, t0: float, x: np.ndarray, progress) -> None:
        self.method, self.model, self.tree = method, method.model, tree
        self.guard, self.recorder, self.control, self.progress = guard, recorder, control, progress
        batch = x.shape[1]
        self.k = np.zeros(batch, dtype=np.int64)
        self.t = np.full(batch, float(t0))
        self.x = x
        self.w, self.integral = tree.at(self.k)              # W and ∫W where each column is
        self.f, self.g = self.model.drift_diffusion(self.t, x)
        self.accepted = np.zeros(batch, dtype=np.int64)
        self.failed = np.zeros(batch, dtype=bool)
        self.failures: list[tuple[int, float, str]] = []
        self.iterations = 0

    def run(self) -> None:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            running = self._running()
            while running.any():
                running = self._iterate(running)

    def _running(self) -> np.ndarray:
        """The columns still to integrate: alive, not failed, not at the end."""
        return self.guard.alive & ~self.failed & (self.k < self.tree.n_grid)

    def _iterate(self, running: np.ndarray) -> np.ndarray:
        """One step tried by every running column; the columns running after it."""
        tree, name = self.tree, self.method.name
        if self.iterations >= MAX_FIXED_STEPS:         # else no column has tried that many steps
            over = running & (self.accepted + self.control.rejected >= MAX_FIXED_STEPS)
            self._fail(over, lambda t: messages.step_limit(name, t, MAX_FIXED_STEPS,
                                                           "blockflow.solvers.sde.MAX_FIXED_STEPS"))
            running = running & ~over
            if not running.any():
                return running
        q = _quantise_columns(self.control.units)
        b = np.where(running, np.minimum(self.k + q, tree.n_grid), self.k)
        tb = tree.time(b)
        h = np.where(running, tb - self.t, 1.0)              # frozen columns: a step of no consequence
        w_b, i_b = tree.at(b)
        inc = Increment(h, tb, w_b - self.w, i_b - self.integral - h * self.w)
        trial = self.method.step(Start(self.t, self.x, self.f, self.g), inc)
        accepted, rejected, broken = self.control.judge(q, running, self.x, trial)
        if broken.any():
            self.guard.stop_nonfinite(self.t, self.x, np.flatnonzero(broken), trial.probes)
        collapsed = rejected & (q <= _FINEST_UNITS)
        if collapsed.any():
            finest = messages.grid_floor(tree.span / 2**GRID_LEVEL * _FINEST_UNITS)
            self._fail(collapsed, lambda t: messages.collapsed(name, t, finest))
        self.iterations += 1
        if accepted.any():
            return self._accept(accepted, b, tb, trial, w_b, i_b)
        return self._running()

    def _accept(self, accepted: np.ndarray, b: np.ndarray, tb: np.ndarray, trial: Trial, w_b, i_b) -> np.ndarray:
        """Move the accepted columns to the ends of their steps; the columns running after it."""
        x_new = np.where(accepted, trial.x, self.x)
        self.guard.check(self.t, tb, self.x, x_new, trial.probes, columns=accepted)
        moved = accepted & self.guard.alive
        noise = None if self.recorder.bridge is None else (self.k, b, self.w, w_b, self.g)
        self.recorder.step(self.t, self.x, tb, x_new, moved, noise)
        self.k = np.where(moved, b, self.k)
        self.t = np.where(moved, tb, self.t)
        self.x = x_new
        self.w, self.integral = np.where(moved, w_b, self.w), np.where(moved, i_b, self.integral)
        self.accepted += accepted              # the step that crossed the bound was accepted, as in _SDERun
        running = self._running()
        if self.progress is not None:        # the time every column has reached
            self.progress.update(float(self.t[running].min()) if running.any() else self.tree.t0 + self.tree.span)
        if running.any():
            self.f, self.g = self.model.drift_diffusion(self.t, self.x)
        return running

    def _fail(self, cols: np.ndarray, message) -> None:
        """Columns ``cols`` (bool) fail: frozen where they are, NaN after."""
        self.failed |= cols
        for c in np.flatnonzero(cols):
            self.failures.append((int(c), float(self.t[c]), message(float(self.t[c]))))

    def ending(self, system, batch: int) -> tuple[str, str, float]:
        """Status, message and the time the run got to (see :mod:`.status`)."""
        guard = self.guard
        t_stop = float(self.t.max()) if batch > 1 else float(self.t[0])
        if guard.worst is not None and batch == 1:
            t_stop = float(guard.worst[0])
        if not self.failures:
            if guard.worst is None:
                return "success", "integration finished", t_stop
            return (*guard.ending(system, batch), t_stop)
        col, _, text = self.failures[0]
        if batch > 1:
            n_nonfinite = int(np.sum(guard.nonfinite))
            text += (f"; in column {col} of {batch}, the first of {len(self.failures)} that failed alone"
                     + messages.stopped_columns(int(np.sum(~guard.alive)) - n_nonfinite, n_nonfinite, batch))
        return "failed", text, t_stop


def solve_sde(system, tspan, x0, *, method: str, dt: float | None, rtol: float, atol: float,
              t_eval, n_paths: int, seed, bound: float, noise: bool = True, progress=None, tstops=(),
              first_path: int = 0, lockstep: bool = False) -> Solution:
    """Integrate ``system`` as an SDE with one of :data:`SDE_METHODS`.

    Parameters
    ----------
    system : System
        The compiled system; a parameter batch of V variants gives V * n_paths columns.
    tspan : (float, float)
        ``(t0, t1)``.
    x0 : ndarray
        ``(n,)``, or ``(n, V)`` for one initial state per variant.
    method : str
        A name in :data:`SDE_METHODS` (see the module docstring).
    dt : float or None
        The fixed step asked for (rounded down to ``span / 2^k``); None runs
        a method with an embedded error estimate adaptively.
    rtol, atol : float
        Tolerances of the adaptive steps.
    t_eval : array_like or None
        The times to record (default: about 1000 points).
    n_paths : int
        Paths per variant.
    seed : int or None
        Seed of the Brownian tree.
    bound : float
        A column whose state reaches this magnitude is stopped as diverged.
    noise : bool
        False integrates the deterministic part.
    progress : object or None
        Told ``update(t)`` after each step.
    tstops : sequence of float
        Extra step boundaries (see :mod:`.sde_hybrid`, which also runs
        sample hits, breakpoints and events).
    first_path : int
        The run's paths are the seed's global paths ``first_path ... first_path + n_paths - 1``:
        a run of a chunk of paths gives those paths of the whole ensemble.
    lockstep : bool
        Adaptive runs: True shares the steps between the columns (the worst column sets
        each step, as the hybrid loop does), False (the default) gives every column its own.
        Shared steps are shorter than most columns need, but each costs less than a pass of
        the per-column loop; a column is then not the run it would be alone, and a chunk of
        paths is not the slice of the ensemble.

    Returns
    -------
    Solution
        ``x`` is ``(n, n_t, V * n_paths)``. An adaptive run with a step per column
        counts, in ``n_steps`` and ``n_rejected``, the most accepted and rejected steps
        of any column (a column's own counts are those of its run alone), and carries
        them per column as the attributes ``steps_per_column`` and ``rejected_per_column``
        ``(V * n_paths,)``, with ``iterations``, the passes of its loop.
    """
    noisy = noise and system.has_noise
    kind = _method_class(method, system, noisy)
    adaptive = kind.embedded and dt is None
    if dt is None and not adaptive:
        raise ParameterError(f"simulate: method {method!r} takes fixed steps; pass dt=...")
    t0, t1 = tspan
    span = t1 - t0
    variants = system.param_batch or 1
    system = system.repeat_batch(n_paths)
    batch = variants * n_paths
    x = _initial_columns(x0, variants, n_paths)
    level = _grid_level(span, dt)
    if t_eval is None:
        t_eval = _default_t_eval(t0, t1, level, adaptive)
    guard = DivergenceGuard(bound, batch)
    first_units = _quantise(2**GRID_LEVEL // 1000)
    hybrid_loop = needs_hybrid_loop(system, t0, t1, tstops)
    if adaptive and not hybrid_loop and batch > 1 and not lockstep:
        control = _ColumnSteps(batch, first_units, rtol, atol)
        return _solve_per_column(system, kind, (t0, t1), x, t_eval, (n_paths, variants, seed, first_path), noisy,
                                 guard, control, progress)
    tree = BrownianTree(t0, t1, system.n_noise, n_paths, seed, first_path)
    control = _AdaptiveSteps(first_units, rtol, atol) if adaptive else _FixedSteps(tree.n_grid >> level)
    hybrid = None
    if hybrid_loop:
        plan_model = HybridModel(system)
        sde_model = HybridSDEModel(system, batch, noisy, plan_model, plan_model.initial_held(t0, x))
        hybrid = HybridSteps(system, sde_model, tree, n_paths, np.asarray(tstops, dtype=float))
    else:
        sde_model = SDEModel(system, batch, noisy)
    start = x if hybrid is None else np.concatenate([x, sde_model.h])
    increments = _Increments(tree, variants, None if adaptive else level)
    bridge = BrownianBridge(tree, sde_model.noise_rows, increments.w_at) if noisy and system.n_noise else None
    run = _SDERun(kind(sde_model, adaptive=adaptive), control, tree, increments, guard,
                  Recorder(np.asarray(t_eval, dtype=float), t0, start, bridge), t0, x, progress, hybrid)
    run.run()
    status, message = guard.ending(system, batch) if guard.worst is not None else (run.status, run.message)
    t_stop = run.t if guard.worst is None or batch > 1 else float(guard.worst[0])
    t_out, x_out = run.recorder.recorded()
    held = events = None
    if hybrid is not None:
        n = system.n_states
        x_out, held = x_out[:n], x_out[n:]
        events = sorted(hybrid.events, key=lambda r: (r.t, r.index))
        if hybrid.zeno_columns and status == "success":
            status = "zeno"
            message = (f"{len(hybrid.zeno_columns)} path(s) stopped as Zeno; the first: {hybrid.zeno_columns[0][1]}")
        elif status == "success":
            stopped = int(np.sum(~guard.alive & np.isnan(guard.at)))      # stopped, not diverged: terminal events
            if stopped == batch:
                status = "terminated"
                message = f"every one of the {batch} columns was stopped by a terminal event; the last at " \
                          f"t = {max(e.t for e in events):.6g}"
            elif stopped:
                message = f"integration finished; {stopped} of {batch} columns were stopped by terminal events"
    solution = Solution(t_out, x_out, status, message, run.model.nfev, t_stop, run.steps, control.rejected,
                        None if adaptive else span / 2**level, guard.at, held=held, events=events)
    if adaptive and batch == 1:          # one column: its own steps, as in a run of many (see _ColumnRun)
        solution.steps_per_column = np.array([run.steps])
        solution.rejected_per_column = np.array([control.rejected])
        solution.iterations = run.steps + control.rejected
    return solution


def _solve_per_column(system, kind: type[SDEMethod], tspan, x: np.ndarray, t_eval, paths, noisy: bool,
                      guard: DivergenceGuard, control: _ColumnSteps, progress) -> Solution:
    """:func:`solve_sde` for an adaptive run without hybrid blocks: every column on its own steps.
    ``paths`` is ``(n_paths, variants, seed, first_path)``."""
    t0, t1 = tspan
    n_paths, variants, seed, first_path = paths
    batch = x.shape[1]
    tree = BrownianTree(t0, t1, system.n_noise, n_paths, seed, first_path, variants=variants)
    sde_model = SDEModel(system, batch, noisy)
    bridge = BrownianBridge(tree, sde_model.noise_rows, lambda k: tree.at(k)[0]) if noisy and system.n_noise else None
    recorder = ColumnRecorder(np.asarray(t_eval, dtype=float), t0, x, bridge)
    run = _ColumnRun(kind(sde_model, adaptive=True), tree, guard, recorder, control, t0, x, progress)
    run.run()
    status, message, t_stop = run.ending(system, batch)
    t_out, x_out = run.recorder.recorded()
    solution = Solution(t_out, x_out, status, message, sde_model.nfev, t_stop, int(run.accepted.max()),
                        int(control.rejected.max()), None, guard.at)
    solution.steps_per_column = run.accepted
    solution.rejected_per_column = control.rejected
    solution.iterations = run.iterations
    return solution
