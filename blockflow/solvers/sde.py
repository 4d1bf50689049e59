"""Stochastic integrators for ``dx = f(t, x) dt + g(t, x) dW`` (Itô, diagonal noise).

All paths of an ensemble (and all variants of a parameter batch) are
integrated at once on the trailing batch axis; the steps are shared. The
Brownian motion comes from :class:`~blockflow.solvers.brownian.BrownianTree`,
a deterministic function of (seed, path, t).

Methods (strong order in brackets):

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
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from . import status as messages
from .brownian import GRID_LEVEL, BrownianTree

SDE_METHODS = ("EM", "Milstein", "SRA1")

#: The most fixed steps one SDE run may take (``(t1 - t0) / dt``, rounded up
#: to a power of two): a dt far too small for its span is refused up front
#: instead of running for days.
MAX_FIXED_STEPS = 2**24


@dataclass
class SDESolution:
    """What the SDE path hands back to ``simulate``; ``x`` is ``(n, n_t, B)``."""

    t: np.ndarray
    x: np.ndarray
    status: str
    message: str
    nfev: int
    t_stop: float
    n_steps: int
    n_rejected: int
    dt: float | None
    diverged_at: np.ndarray   # (B,) time each column left the bound, NaN if it did not


class _Recorder:
    """Samples the solution at ``t_eval`` by linear interpolation between steps."""

    def __init__(self, t_eval: np.ndarray, t0: float, x0: np.ndarray) -> None:
        self.t_eval = t_eval
        self.out = np.full((x0.shape[0], t_eval.size, x0.shape[1]), np.nan)
        self.j = 0
        while self.j < t_eval.size and t_eval[self.j] <= t0:
            self.out[:, self.j] = x0
            self.j += 1

    def step(self, ta: float, xa: np.ndarray, tb: float, xb: np.ndarray, alive: np.ndarray) -> None:
        t_eval, j = self.t_eval, self.j
        while j < t_eval.size and t_eval[j] <= tb * (1 + 1e-14) + 1e-300:
            w = 1.0 if tb == ta else (t_eval[j] - ta) / (tb - ta)
            sample = xa + min(w, 1.0) * (xb - xa)
            sample[:, ~alive] = np.nan
            self.out[:, j] = sample
            j += 1
        self.j = j


class _Divergence:
    """Per-column checks: a column that leaves the bound, or whose state is no
    longer finite, is frozen at its last value."""

    def __init__(self, bound: float, batch: int) -> None:
        self.bound = bound
        self.alive = np.ones(batch, dtype=bool)
        self.at = np.full(batch, np.nan)
        self.nonfinite = np.zeros(batch, dtype=bool)
        self.worst: tuple | None = None       # see _stop

    def check(self, t_old: float, t: float, x_old: np.ndarray, x_new: np.ndarray, probes=()) -> None:
        """Stop the columns of ``x_new`` past the bound or not finite; ``probes``
        are the step's other evaluation points ``(t, x)`` (stages), where a
        non-finite value may have arisen."""
        magnitude = np.abs(x_new)
        bad = self.alive & ~(np.all(magnitude < self.bound, axis=0))   # NaN fails the test too
        if np.any(bad):
            cols = np.flatnonzero(bad)
            finite = np.all(np.isfinite(x_new[:, cols]), axis=0)
            row = int(np.argmax(np.where(np.isfinite(x_new[:, cols[0]]), magnitude[:, cols[0]], np.inf)))
            self._stop(cols, np.where(finite, t, t_old), ~finite, row, [(t_old, x_old), *probes])
            x_new[:, cols] = x_old[:, cols]

    def stop_nonfinite(self, t: float, x: np.ndarray, cols: np.ndarray, probes) -> None:
        """Stop columns whose step could not be computed (a non-finite stage)."""
        self._stop(cols, np.full(cols.size, t), np.ones(cols.size, dtype=bool), 0, [(t, x), *probes])

    def _stop(self, cols, times, nonfinite, row: int, points) -> None:
        """Stop ``cols`` at ``times``; the first column ever stopped is kept in ``worst``
        as (time, state row, column, non-finite?, the step's evaluation points)."""
        self.at[cols] = times
        self.alive[cols] = False
        self.nonfinite[cols] = nonfinite
        if self.worst is None:
            self.worst = (float(times[0]), row, int(cols[0]), bool(nonfinite[0]), points)

    def ending(self, system, batch: int) -> tuple[str, str]:
        """Status and message from the first column that stopped."""
        t_bad, row, col, nonfinite, points = self.worst
        n_nonfinite = int(np.sum(self.nonfinite))
        n_diverged = int(np.sum(~self.alive)) - n_nonfinite
        which = f" (column {col} of {batch})" if batch > 1 else ""
        parts = ([f"{n_diverged} of {batch} columns diverged"] if n_diverged else []) + (
            [f"{n_nonfinite} of {batch} columns became non-finite"] if n_nonfinite else [])
        also = f"; {' and '.join(parts)} and were stopped" if batch > 1 else ""
        label = system.layout.labels[row]
        if nonfinite:
            for t_eval, x_eval in points:
                finding = system.first_nonfinite(t_eval, x_eval, column=col)
                if finding is not None:
                    where = finding.describe(system.layout.labels)
                    return "failed", messages.nonfinite(t_bad, where + which, t_eval) + also
            return "failed", messages.nonfinite(t_bad, f"the step from t = {t_bad:.6g} made {label!r} "
                                                f"non-finite{which}") + also
        return "diverged", (f"diverged at t = {t_bad:.6g}: |{label}|{which} reached the divergence bound "
                            f"{self.bound:g}{also} (results are kept up to that time)")


def _quantise(q: int) -> int:
    """Round a step (in grid units) down to 3 significant bits, so step ends
    stay on coarse dyadic points of the Brownian tree."""
    q = max(int(q), 1)
    e = q.bit_length() - 3
    return (q >> e) << e if e > 0 else q


def solve_sde(system, tspan, x0, *, method: str, dt: float | None, rtol: float, atol: float,
              t_eval, n_paths: int, seed, bound: float, noise: bool = True, progress=None) -> SDESolution:
    """Integrate ``system`` as an SDE; see the module docstring for the methods."""
    if method not in SDE_METHODS:
        raise ParameterError(f"simulate: SDE method {method!r} is not known; SDE methods are {list(SDE_METHODS)}")
    if method == "SRA1" and system.has_noise and noise and not system.is_additive:
        raise ParameterError(
            "simulate: SRA1 needs additive noise, but a block declares noise that depends on the state; "
            "use method='Milstein' or 'EM' with a fixed dt"
        )
    adaptive = method == "SRA1" and dt is None
    if dt is None and not adaptive:
        raise ParameterError(f"simulate: method {method!r} takes fixed steps; pass dt=...")
    t0, t1 = tspan
    span = t1 - t0
    variants = system.param_batch or 1
    system = system.repeat_batch(n_paths)
    batch = variants * n_paths
    x0 = np.asarray(x0, dtype=float)
    # One initial state, or one per variant (column v * n_paths + k is path k of variant v).
    x = np.repeat(x0[:, None], batch, axis=1) if x0.ndim == 1 else np.repeat(x0, n_paths, axis=1)
    level = 0
    if dt is not None:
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
    if t_eval is None:
        if adaptive:
            t_eval = np.linspace(t0, t1, 1001)
        else:
            n_steps = 2**level
            stride = max(1, n_steps // 1000)
            t_eval = t0 + span * np.arange(0, n_steps + 1, stride) / n_steps
    tree = BrownianTree(t0, t1, system.n_noise, n_paths, seed)
    noise_rows = system.noise_index
    use_noise = noise and system.has_noise
    recorder = _Recorder(np.asarray(t_eval, dtype=float), t0, x)
    guard = _Divergence(bound, batch)
    counts = {"nfev": 0, "steps": 0, "rejected": 0}

    def increments(a: int, b: int):
        dw, i10 = tree.increment(a, b)
        if variants > 1:   # the same Brownian paths for every parameter variant
            dw, i10 = np.tile(dw, (1, variants)), np.tile(i10, (1, variants))
        return dw, i10

    # One path with additive noise: the drift through the single-sample rhs
    # (generated code where there is some) and g without an evaluation pass.
    single = batch == 1 and (system.is_additive or not use_noise)

    def evaluate(t, xs):
        counts["nfev"] += 1
        if single:
            f = system.rhs(t, xs[:, 0])[:, None]
            g = system.additive_diffusion(t, xs) if use_noise else np.zeros((system.n_noise, 1))
            return f, g
        f, g = system.drift_diffusion(t, xs)
        return f, (g if use_noise else np.zeros_like(g))

    def g_at(t, xs, g_now):
        # Additive noise: g(t) without an evaluation pass.
        return system.additive_diffusion(t, xs) if use_noise else g_now

    k = 0
    t = t0
    just_rejected = False
    f, g = evaluate(t, x)
    step_units = tree.n_grid >> level if not adaptive else _quantise(tree.n_grid // 1000)
    status, message = "success", "integration finished"
    with np.errstate(over="ignore", invalid="ignore"):
        while k < tree.n_grid and guard.alive.any():
            if counts["steps"] + counts["rejected"] >= MAX_FIXED_STEPS:
                status = "failed"
                message = messages.step_limit(method, t, MAX_FIXED_STEPS, "blockflow.solvers.sde.MAX_FIXED_STEPS")
                break
            q = _quantise(step_units) if adaptive else step_units
            b = min(k + q, tree.n_grid)
            tb = tree.time(b)
            h = tb - t
            dw, i10 = increments(k, b)
            probes: list = []
            if method == "SRA1":
                chi2 = i10 / h
                g_b = g_at(tb, x, g)
                k1 = h * f
                stage = x + 0.75 * k1
                stage[noise_rows] += 1.5 * chi2 * g_b
                f2, _ = evaluate(t + 0.75 * h, stage)
                probes = [(t + 0.75 * h, stage)]
                k2 = h * f2
                correction = chi2 * (g - g_b)
                x_new = x + k1 / 3.0 + 2.0 * k2 / 3.0
                x_new[noise_rows] += correction + dw * g_b
                if adaptive:
                    err = (2.0 / 3.0) * (k2 - k1)
                    err[noise_rows] += correction
                    scale = atol + rtol * np.maximum(np.abs(x), np.abs(x_new))
                    per_column = np.sqrt(np.mean((err / scale) ** 2, axis=0))
                    broken = guard.alive & ~np.isfinite(per_column)
                    if broken.any():
                        # A stage went non-finite: no step size helps those columns; stop them.
                        guard.stop_nonfinite(t, x, np.flatnonzero(broken), [(t + 0.75 * h, stage)])
                        if not guard.alive.any():
                            break
                        continue
                    e = float(np.max(np.where(guard.alive, per_column, 0.0)))
                    # Grow by at most 2x, and not at all right after a rejection.
                    factor = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 * e ** -0.5))
                    if e > 1.0:
                        just_rejected = True
                        counts["rejected"] += 1
                        if q <= 8:
                            status = "failed"
                            message = messages.collapsed(
                                "SRA1", t, f"below {span / 2**GRID_LEVEL * 8:.3g}, the finest Brownian grid")
                            break
                        step_units = max(1, int(q * factor))
                        continue
                    step_units = max(1, int(q * (min(factor, 1.0) if just_rejected else factor)))
                    just_rejected = False
            else:
                x_new = x + h * f
                x_new[noise_rows] += g * dw
                if method == "Milstein" and use_noise and not system.is_additive:
                    root_h = math.sqrt(h)
                    support = x + h * f
                    support[noise_rows] += g * root_h
                    _, g_support = evaluate(t, support)
                    x_new[noise_rows] += (g_support - g) * (dw * dw - h) / (2.0 * root_h)
                    probes = [(t, support)]
            guard.check(t, tb, x, x_new, probes)
            recorder.step(t, x, tb, x_new, guard.alive)
            counts["steps"] += 1
            k, t, x = b, tb, x_new
            if progress is not None:
                progress.update(t)
            if k < tree.n_grid:
                f, g = evaluate(t, x)
    if guard.worst is not None:
        status, message = guard.ending(system, batch)
    t_stop = t if guard.worst is None or batch > 1 else float(guard.worst[0])
    n_rec = recorder.j
    return SDESolution(recorder.t_eval[:n_rec], recorder.out[:, :n_rec], status, message, counts["nfev"], t_stop,
                       counts["steps"], counts["rejected"], None if adaptive else span / 2**level, guard.at)
