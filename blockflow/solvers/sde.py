"""Stochastic integrators for ``dx = f(t, x) dt + g(t, x) dW`` (Itô, diagonal noise).

All paths of an ensemble (and all variants of a parameter batch) are
integrated at once on the trailing batch axis, in one vectorised loop. The
Brownian motion comes from :class:`~blockflow.solvers.brownian.BrownianTree`,
a deterministic function of (seed, path, t); column ``v * n_paths + k`` is
path ``first_path + k`` of variant v.

Every column is on steps of its own, in the one loop of :mod:`.sde_loop`:
each iteration every running column tries one step from its own time; an
adaptive column accepts or rejects it by its own error estimate, fixed
steps are the case where every column takes the same step, a single column
the case of one column, and a hybrid run (sample hits, breakpoints and
events, :mod:`.sde_hybrid`) cuts every column's steps at the instants it
reaches and locates its events on its own steps. A column that is done,
diverged or failed is frozen while the others go on. So each column is the
run it would be on its own (bit for bit where the evaluation of one column
does not depend on the others, as with the plain and fused plans): its
steps and events do not depend on the number of paths, and path k of an
ensemble is ``first_path=k`` run alone.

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
from .brownian import GRID_LEVEL
from .hybrid import needs_hybrid_loop
from .sde_columns import BrownianBridge, ColumnRecorder, DivergenceGuard
from .sde_hybrid import HybridSDEModel, HybridSteps
from .sde_loop import (  # noqa: F401  (the loop's names, used by the compiled twin blockflow.compiled.sde_run)
    _FINEST_UNITS,
    MAX_FIXED_STEPS,
    _column_rms,
    _ColumnRun,
    _ColumnSteps,
    _Noise,
    _quantise,
    _quantise_columns,
)
from .sde_methods import SDE_METHODS, SDEMethod, SDEModel, register
from .solution import Solution

__all__ = ["MAX_FIXED_STEPS", "SDE_METHODS", "SDEMethod", "SDESolution", "register", "solve_sde"]

#: The one solution type (see :mod:`.solution`), by its SDE name.
SDESolution = Solution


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
        Deprecated, and ignored: every column is on steps of its own (``simulate`` warns
        for ``lockstep=True``).

    Returns
    -------
    Solution
        ``x`` is ``(n, n_t, V * n_paths)``. ``n_steps`` and ``n_rejected`` count the most
        accepted and rejected steps of any column (a column's own counts are those of its
        run alone); an adaptive run carries them per column as the attributes
        ``steps_per_column`` and ``rejected_per_column`` ``(V * n_paths,)``, with
        ``iterations``, the passes of its loop.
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
    noise_source = _Noise((t0, t1), system.n_noise, n_paths, seed, first_path, variants, None if adaptive else level)
    tree = noise_source.tree
    control = _ColumnSteps(batch, _quantise(2**GRID_LEVEL // 1000) if adaptive else tree.n_grid >> level,
                           rtol, atol, adaptive)
    hybrid = None
    if needs_hybrid_loop(system, t0, t1, tstops):
        plan_model = HybridModel(system)
        sde_model = HybridSDEModel(system, batch, noisy, plan_model, plan_model.initial_held(t0, x))
        hybrid = HybridSteps(system, sde_model, noise_source, np.asarray(tstops, dtype=float))
    else:
        sde_model = SDEModel(system, batch, noisy)
    start = x if hybrid is None else np.concatenate([x, sde_model.h])
    bridge = BrownianBridge(tree, sde_model.noise_rows, noise_source.w_at) if noisy and system.n_noise else None
    recorder = ColumnRecorder(np.asarray(t_eval, dtype=float), t0, start, bridge)
    run = _ColumnRun(kind(sde_model, adaptive=adaptive), noise_source, guard, recorder, control, t0, x, progress,
                     hybrid)
    run.run()
    status, message, t_stop = run.ending(system, batch)
    t_out, x_out = run.recorder.recorded()
    held = events = None
    if hybrid is not None:
        n = system.n_states
        x_out, held = x_out[:n], x_out[n:]
        events = sorted(hybrid.events, key=lambda r: (r.t, r.index))
        status, message = _hybrid_ending(hybrid, guard, status, message, batch, events)
    solution = Solution(t_out, x_out, status, message, sde_model.nfev, t_stop, int(run.accepted.max()),
                        int(control.rejected.max()), None if adaptive else span / 2**level, guard.at, held=held,
                        events=events)
    if adaptive:
        solution.steps_per_column = run.accepted
        solution.rejected_per_column = control.rejected
        solution.iterations = run.iterations
    return solution


def _hybrid_ending(hybrid: HybridSteps, guard: DivergenceGuard, status: str, message: str, batch: int,
                   events: list) -> tuple[str, str]:
    """The status and message of a hybrid run that succeeded: Zeno paths, terminal events."""
    if status != "success":
        return status, message
    if hybrid.zeno_columns:
        return "zeno", f"{len(hybrid.zeno_columns)} path(s) stopped as Zeno; the first: {hybrid.zeno_columns[0][1]}"
    stopped = int(np.sum(~guard.alive & np.isnan(guard.at)))      # stopped, not diverged: terminal events
    if stopped == batch:
        return "terminated", (f"every one of the {batch} columns was stopped by a terminal event; the last at "
                              f"t = {max(e.t for e in events):.6g}")
    if stopped:
        return status, f"integration finished; {stopped} of {batch} columns were stopped by terminal events"
    return status, message
