"""The one SDE loop of the reference path: every column on steps of its own.

Each iteration every running column (alive, not failed, not at the end) tries
one step from its own grid index ``k`` and time ``t``; the others take a step
of no consequence, whose result is dropped. An adaptive column accepts or
rejects its step by its own error estimate (:class:`_ColumnSteps`); fixed
steps are the case where every column takes the same step and accepts it; a
single column is the case of one column. In a hybrid run
(:mod:`.sde_hybrid`) every column cuts its steps at the sample hits,
breakpoints and tstops it reaches, and locates its events on its own steps.
So each column is the run it would be on its own, and a column that
diverges, whose step collapses or that needs more than ``MAX_FIXED_STEPS``
steps stops alone.

The loop stays vectorised across the columns (masks, no loop over columns);
where every running column is at the same time with the same step (fixed
steps, the columns of a hybrid run between two events) it passes one time
to the model and reads the Brownian path on the paths' tree once for every
parameter variant (:class:`_Noise`).
"""

from __future__ import annotations

import numpy as np

from . import status as messages
from .brownian import GRID_LEVEL, BrownianTree, GridPath
from .sde_methods import Increment, SDEMethod, Start, Trial

#: The most steps one column may take (tried steps, adaptive): see ``blockflow.solvers.sde.MAX_FIXED_STEPS``.
MAX_FIXED_STEPS = 2**24
#: The shortest adaptive step, in grid units: a step rejected there ends the column.
_FINEST_UNITS = 8
#: Adaptive steps grow no further than this (grid units): a hybrid run's steps cut short by hits
#: would else double the step past any integer; a run without hits never gets there.
_LONGEST_UNITS = 2**(GRID_LEVEL + 2)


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


def _same(values: np.ndarray) -> bool:
    """All of ``values`` (at least one) are equal."""
    return bool(values.min() == values.max())


class _Noise:
    """``W`` and ``∫_{t0} W dr`` ``(m, B)`` of every column at grid indices.

    One index for every column that matters (:attr:`live`) is answered on the paths' tree (on the
    grid of a fixed step by :class:`GridPath`, level by level) and repeated for every parameter
    variant; indices of their own on a tree of every column. Both give the tree's values for
    (seed, path, index), so the route changes no value.

    Parameters
    ----------
    tspan : (float, float)
        The tree's interval.
    m, n_paths, seed, first_path : int
        As :class:`BrownianTree` takes them.
    variants : int
        Parameter variants: column ``v * n_paths + k`` is path ``first_path + k``.
    level : int or None
        The grid level of fixed steps (None: adaptive steps).
    """

    def __init__(self, tspan, m: int, n_paths: int, seed, first_path: int, variants: int, level) -> None:
        self.paths = BrownianTree(*tspan, m, n_paths, seed, first_path)
        self.tree = self.paths                   # the grid: index and time
        self._args = (tspan, m, n_paths, seed, first_path)
        self.variants = variants
        self._own = self.paths if variants == 1 else None
        self._grid = None if level is None else GridPath(self.paths, level)
        #: ``(B,)`` bool, the columns whose values matter (None: all); the loop sets it each iteration.
        self.live: np.ndarray | None = None

    def at(self, k) -> tuple[np.ndarray, np.ndarray]:
        """``W`` and ``∫W`` at grid index ``k``: an int for every column, or ``(B,)``."""
        if np.ndim(k) == 0:
            return self._shared(int(k))
        k = np.asarray(k, dtype=np.int64)
        wanted = k if self.live is None else k[self.live]
        if wanted.size and _same(wanted):
            return self._shared(int(wanted[0]))
        if self._own is None:
            (t0, t1), m, n_paths, seed, first_path = self._args
            self._own = BrownianTree(t0, t1, m, n_paths, seed, first_path, variants=self.variants)
        return self._own.at(k)

    def w_at(self, k) -> np.ndarray:
        """``W`` ``(m, B)`` at grid index ``k`` (see :meth:`at`)."""
        return self.at(k)[0]

    def _shared(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        w, integral = self.paths.at(k) if self._grid is None else self._grid.at(k)
        if self.variants > 1:
            w, integral = np.tile(w, (1, self.variants)), np.tile(integral, (1, self.variants))
        return w, integral


class _ColumnSteps:
    """The steps of every column: fixed, or adaptive from the embedded error estimate of a
    :class:`Trial`, its RMS norm ``e`` per column, scaled by ``atol + rtol max(|x|, |x_new|)``.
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

    def __init__(self, batch: int, units: int, rtol: float, atol, adaptive: bool = True) -> None:
        self.rtol, self.atol, self.adaptive = rtol, atol, adaptive
        self.units = np.full(batch, units, dtype=np.int64)
        self.just_rejected = np.zeros(batch, dtype=bool)
        self.rejected = np.zeros(batch, dtype=np.int64)

    def proposal(self) -> np.ndarray:
        """``(B,)`` the step each column tries, in grid units."""
        return _quantise_columns(self.units) if self.adaptive else self.units

    def judge(self, q: np.ndarray, running: np.ndarray, x: np.ndarray, trial: Trial):
        """The verdict of each running column on its trial step.

        Returns
        -------
        accepted, rejected, broken : ndarray
            ``(B,)`` bool: the step stands; it is retried shorter (``units`` updated); the
            column's error is not finite (no step size helps it).
        """
        if not self.adaptive:
            none = np.zeros_like(running)
            return running.copy(), none, none
        scale = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(trial.x))
        e = _column_rms(trial.error / scale)
        broken = running & ~np.isfinite(e)
        going = running & ~broken
        e = np.where(going, e, 0.0)
        factor = np.minimum(2.0, np.maximum(0.2, 0.9 / np.sqrt(e)))        # 2 where e == 0
        rejected = going & (e > 1.0)
        accepted = going & ~rejected
        grow = np.where(self.just_rejected, np.minimum(factor, 1.0), factor)
        units = np.maximum(1, (q * np.where(rejected, factor, grow)).astype(np.int64))
        self.units = np.where(going, np.minimum(units, _LONGEST_UNITS), self.units)
        self.just_rejected = (self.just_rejected | rejected) & ~accepted
        self.rejected += rejected
        return accepted, rejected, broken


class _ColumnRun:
    """A run with every column on its own steps: per-column grid index ``k``, time ``t``
    and step, all columns advanced in one vectorised loop (see the module docstring).

    Attributes
    ----------
    accepted : ndarray
        ``(B,)`` accepted steps of each column.
    iterations : int
        Passes of the loop (the most steps tried by any column).
    failures : list of (int, float, str)
        Columns that failed: column, time, message (in the order they failed).
    """

    def __init__(self, method: SDEMethod, noise: _Noise, guard, recorder, control: _ColumnSteps, t0: float,
                 x: np.ndarray, progress, hybrid=None) -> None:
        self.method, self.model, self.noise, self.tree = method, method.model, noise, noise.tree
        self.guard, self.recorder, self.control, self.progress = guard, recorder, control, progress
        self.hybrid = hybrid
        batch = x.shape[1]
        # Fixed steps and a run of one column record a column that diverges as NaN through the step that
        # stopped it; adaptive columns of a batch stop recording at their last step (as the compiled twin).
        self.nan_through_stop = not control.adaptive or batch == 1
        self.reached = np.full(batch, float(t0)) if self.nan_through_stop else None
        self.k = np.zeros(batch, dtype=np.int64)
        self.t = np.full(batch, float(t0))
        self.grid_t = self.tree.time(self.k)                 # the grid's time of each column's index
        if hybrid is not None:
            x = hybrid.start(t0, x)
            self.recorder.overwrite(self.t, self._ext(x), np.ones(batch, dtype=bool))
        self.x = x
        self.w, self.integral = noise.at(0)                   # W and ∫W where each column is
        self.f, self.g = self.model.drift_diffusion(float(t0), x)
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

    def _ext(self, x: np.ndarray) -> np.ndarray:
        """What is recorded: ``x``, and the held outputs of a hybrid run under it."""
        return x if self.hybrid is None else np.concatenate([x, self.model.h])

    def _time(self, t: np.ndarray, running: np.ndarray):
        """``t`` as one float where every running column is at the same time (what the model then
        evaluates once), else ``(B,)``."""
        at = t[running] if running.any() else t
        return float(at[0]) if _same(at) else t

    def _iterate(self, running: np.ndarray) -> np.ndarray:
        """One step tried by every running column; the columns running after it."""
        tree, name = self.tree, self.method.name
        self.noise.live = running
        if self.iterations >= MAX_FIXED_STEPS:         # else no column has tried that many steps
            over = running & (self.accepted + self.control.rejected >= MAX_FIXED_STEPS)
            self._fail(over, lambda t: messages.step_limit(name, t, MAX_FIXED_STEPS,
                                                           "blockflow.solvers.sde.MAX_FIXED_STEPS"))
            running = running & ~over
            if not running.any():
                return running
            self.noise.live = running
        q = self.control.proposal()
        b = np.where(running, np.minimum(self.k + q, tree.n_grid), self.k)
        cut = None
        tb = grid_b = tree.time(b)
        if self.hybrid is not None:
            # Sample hits, breakpoints and tstops end a step (at the nearest grid point; blocks see the exact time).
            k_stop, t_stop = self.hybrid.boundaries(self.t)
            cut = running & (k_stop <= b)
            b = np.where(cut, k_stop, b)
            grid_b = tree.time(b)
            tb = np.where(cut & (k_stop < tree.n_grid), t_stop, grid_b)
        t_a = self._time(self.t, running)
        w_b, i_b = self.noise.at(b)
        i10 = i_b - self.integral - (grid_b - self.grid_t) * self.w      # on the grid's times
        first = int(np.argmax(running))
        if np.ndim(t_a) == 0 and _same(tb[running]):       # one step for every running column
            t_b = float(tb[first])
            h = t_b - t_a
        else:
            t_a, t_b = self.t, tb
            h = np.where(running, tb - self.t, 1.0)          # frozen columns: a step of no consequence
        trial = self.method.step(Start(t_a, self.x, self.f, self.g), Increment(h, t_b, w_b - self.w, i10))
        accepted, rejected, broken = self.control.judge(q, running, self.x, trial)
        if broken.any():
            self.guard.stop_nonfinite(self.t, self.x, np.flatnonzero(broken), trial.probes)
        collapsed = rejected & (q <= _FINEST_UNITS)
        if collapsed.any():
            finest = messages.grid_floor(tree.span / 2**GRID_LEVEL * _FINEST_UNITS)
            self._fail(collapsed, lambda t: messages.collapsed(name, t, finest))
        self.iterations += 1
        if accepted.any():
            return self._accept(accepted, (b, tb, w_b, i_b), trial, cut)
        return self._running()

    def _accept(self, accepted: np.ndarray, end, trial: Trial, cut) -> np.ndarray:
        """Move the accepted columns to the ends ``(b, tb, w_b, i_b)`` of their steps (and through the
        instants there, ``cut``); the columns running after it."""
        b, tb, w_b, i_b = end
        x_new = np.where(accepted, trial.x, self.x)
        self.guard.check(self.t, tb, self.x, x_new, trial.probes, columns=accepted)
        moved = accepted & self.guard.alive
        # A column stopped by this step: NaN through it where the run records so (fixed steps, one column).
        dead = accepted & ~self.guard.alive if self.nan_through_stop else None
        noise = None if self.recorder.bridge is None else (self.k, b, self.w, w_b, self.g)
        x_path, stops, jump = x_new, None, None               # the step's path, before any event in it
        if self.hybrid is not None:
            x_new, stops = self.hybrid.after_step(self.t, self.x, b, tb, x_new, moved, noise)
            jump = self.hybrid.jump
            self.guard.alive &= ~np.isfinite(stops)           # a terminal event stops its column (after t*)
        self.recorder.step(self.t, self._ext(self.x), tb, self._ext(x_path), moved, stops, noise, jump, dead)
        self.k = np.where(moved, b, self.k)
        self.t = np.where(moved, tb, self.t)
        self.grid_t = self.tree.time(self.k)
        self.x = x_new
        self.w, self.integral = np.where(moved, w_b, self.w), np.where(moved, i_b, self.integral)
        self.accepted += accepted              # the step that crossed the bound was accepted
        if dead is not None:                   # where each column got to, through the step that stopped it
            self.reached = np.where(accepted, tb, self.reached)
        if cut is not None:
            at = cut & moved & self.guard.alive
            if at.any():
                self.x = self.hybrid.instants(at, self.x)
                self.recorder.overwrite(self.t, self._ext(self.x), at)
        running = self._running()
        if self.progress is not None:        # the time every column has reached
            self.progress.update(float(self.t[running].min()) if running.any() else self.tree.t0 + self.tree.span)
        # The evaluation at the new start; fixed steps and one column count it after the step that stopped
        # the last column too (short of the end), as the compiled twin does.
        if running.any() or (self.nan_through_stop and (accepted & (b < self.tree.n_grid)).any()):
            self.noise.live = running if running.any() else accepted
            self.f, self.g = self.model.drift_diffusion(self._time(self.t, self.noise.live), self.x)
        return running

    def _fail(self, cols: np.ndarray, message) -> None:
        """Columns ``cols`` (bool) fail: frozen where they are, NaN after."""
        self.failed |= cols
        for c in np.flatnonzero(cols):
            self.failures.append((int(c), float(self.t[c]), message(float(self.t[c]))))

    def ending(self, system, batch: int) -> tuple[str, str, float]:
        """Status, message and the time the run got to (see :mod:`.status`)."""
        guard = self.guard
        reached = getattr(self, "reached", None)
        t = self.t if reached is None else np.maximum(self.t, reached)
        t_stop = float(t.max()) if batch > 1 else float(t[0])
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
