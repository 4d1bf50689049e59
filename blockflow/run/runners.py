"""The runners the dispatch table (:mod:`.dispatch`) names: each hands a run to one solver and shapes its
:class:`~blockflow.solvers.solution.Solution` as a :class:`~blockflow.results.result.SimulationResult`.

Every runner takes ``(system, options, start, batch_shape, bar, model)``:
the system (parameters and batch set), the resolved
:class:`~.options.RunOptions`, the initial state, the result's batch shape,
the progress display (or None) and the compiled model (None on the reference
path).
"""

from __future__ import annotations

import numpy as np

from ..results.result import SimulationResult
from ..solvers.hybrid import solve_hybrid
from ..solvers.ode import SCIPY_TWINS, solve_ode
from ..solvers.sde import solve_sde


def _shaped(values, batch_shape):
    """``(rows, n_t, B)`` solver output (or ``(rows, n_t)`` for one run) with its batch axis as ``batch_shape``."""
    if values is None:
        return None
    return values.reshape(values.shape[0], values.shape[1], *batch_shape)


def _per_column(values, batch_shape):
    """A ``(B,)`` count per column shaped ``batch_shape`` (None for one run, or when there is none)."""
    if values is None or not batch_shape:
        return None
    return np.asarray(values).reshape(batch_shape)


def _diverged_at(sol, batch_shape):
    at = getattr(sol, "diverged_at", None)
    return None if at is None or not batch_shape else np.asarray(at).reshape(batch_shape)


def _ode_result(sol, system, options, batch_shape) -> SimulationResult:
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system, sol.status, sol.message, nfev=sol.nfev,
                            t_stop=sol.t_stop, method=options.method, batch_shape=batch_shape, n_steps=sol.n_steps,
                            diverged_at=_diverged_at(sol, batch_shape), held=_shaped(sol.held, batch_shape),
                            events=sol.events)


def _ode_steps(options) -> dict:
    return {"rtol": options.rtol, "atol": options.atol, "max_step": options.max_step,
            "first_step": options.first_step, "t_eval": options.t_eval, "bound": options.divergence_bound}


def static(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """No states to integrate: a static diagram is just evaluated at the times asked for."""
    t = options.t_eval if options.t_eval is not None else np.array(options.tspan)
    return SimulationResult(t, np.zeros((0, t.size, *batch_shape)), system, "success", "no states to integrate",
                            method=options.method, batch_shape=batch_shape)


def ode(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """scipy's ``solve_ivp`` methods over the numpy plan (a batch with RK45, RK23 or DOP853: one run per
    variant, :mod:`blockflow.solvers.ode_batch`)."""
    sol = solve_ode(system, options.tspan, start, method=options.method, progress=bar, **_ode_steps(options))
    return _ode_result(sol, system, options, batch_shape)


def hybrid(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """Sample hits, breakpoints, tstops and events on the reference path (:mod:`blockflow.solvers.hybrid`)."""
    from ..runtime.backend import BackendError

    if system.hybrid is not None and system.hybrid.sampled and system.backend_kind not in ("auto", "plain"):
        raise BackendError(f"backend {system.backend_kind!r} cannot evaluate this system: it has discrete (sampled) "
                           "blocks, whose held outputs only the plain plan evaluates")
    sol = solve_hybrid(system, options.tspan, start, method=options.method, progress=bar, tstops=options.tstops,
                       **_ode_steps(options))
    return _ode_result(sol, system, options, batch_shape)


def compiled_ode(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """The compiled ODE loop (:mod:`blockflow.compiled.ode_run`): one run, or a batch's columns in parallel."""
    from ..compiled.ode_run import solve_ode_compiled

    method = SCIPY_TWINS.get(options.method, options.method)     # "dopri5" is the RK45 loop's method
    sol = solve_ode_compiled(model, system, options.tspan, start, method=method, progress=bar,
                             **_ode_steps(options))
    return _ode_result(sol, system, options, batch_shape)


def compiled_hybrid(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """The compiled hybrid driver (:mod:`blockflow.compiled.hybrid_run`): instants inside the kernel, one
    column per call, a batch's columns in parallel, each on its own instants."""
    from ..compiled.hybrid_run import solve_hybrid_compiled

    method = SCIPY_TWINS.get(options.method, options.method)
    sol = solve_hybrid_compiled(model, system, options.tspan, start, method=method, progress=bar,
                                tstops=options.tstops, **_ode_steps(options))
    return _ode_result(sol, system, options, batch_shape)


def sde(system, options, start, batch_shape, bar, model, hybrid: bool = False) -> SimulationResult:
    """An SDE run: blockflow's SDE loop on numpy (:mod:`blockflow.solvers.sde`), or the compiled one (with
    ``hybrid``, as the dispatch table says: the hybrid driver's SDE segment)."""
    common = {"method": options.method, "dt": options.dt, "rtol": options.rtol, "atol": options.atol,
              "t_eval": options.t_eval, "n_paths": options.n_paths, "seed": options.seed,
              "bound": options.divergence_bound, "noise": options.noise, "first_path": options.first_path,
              "progress": bar}
    if model is not None:
        from ..compiled.sde_run import solve_sde_compiled

        sol = solve_sde_compiled(model, system, options.tspan, start, tstops=options.tstops, hybrid=hybrid,
                                 **common)
    else:
        sol = solve_sde(system, options.tspan, start, tstops=options.tstops, **common)
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system.repeat_batch(options.n_paths), sol.status,
                            sol.message, nfev=sol.nfev, t_stop=sol.t_stop, method=options.method,
                            batch_shape=batch_shape, n_steps=sol.n_steps, n_rejected=sol.n_rejected, dt=sol.dt,
                            seed=options.seed, n_paths=options.n_paths, held=_shaped(sol.held, batch_shape),
                            diverged_at=sol.diverged_at.reshape(batch_shape) if batch_shape else None,
                            events=sol.events, first_path=options.first_path,
                            steps_per_column=_per_column(sol.steps_per_column, batch_shape))


def sde_hybrid(system, options, start, batch_shape, bar, model) -> SimulationResult:
    """A hybrid SDE run (sample hits, breakpoints, tstops, events): :func:`sde` with ``hybrid=True``."""
    return sde(system, options, start, batch_shape, bar, model, hybrid=True)
