"""Running a simulation in this process: options checked, the diagram compiled (once),
and the run handed to the ODE, hybrid or SDE solver."""


from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .compiled import BACKENDS, prepare
from .compiler.build import compile as compile_diagram
from .errors import BlockflowError, ParameterError
from .model.block import Block
from .model.checks import real_array
from .model.diagram import Diagram
from .results.progress import Progress
from .results.result import SimulationResult
from .runtime.system import System
from .solvers.hybrid import needs_hybrid_loop, solve_hybrid
from .solvers.ode import ODE_METHODS, solve_ode
from .solvers.sde import SDE_METHODS, solve_sde

#: The most SDE paths in one run (they are integrated at once, as one array).
MAX_PATHS = 2**24


def _real(name: str, value, expected: str) -> np.ndarray:
    """A simulate option as a float array (bools, strings and NaN refused)."""
    return real_array(value, owner="simulate", name=name, expected=expected, option=True)


def _positive(name: str, value, *, finite: bool = True) -> float:
    arr = real_array(value, owner="simulate", name=name, expected="a number > 0", finite=finite, option=True)
    if arr.ndim != 0 or not arr > 0:          # NaN fails too
        raise ParameterError(f"simulate: {name} got {value!r}, expected a number > 0", name=name, value=value)
    return float(arr)


def _check_tspan(tspan) -> tuple[float, float]:
    arr = _real("tspan", tspan, "(t0, t1), two finite times")
    if arr.shape != (2,) or not arr[1] > arr[0]:
        raise ParameterError(f"simulate: tspan got {tspan!r}, expected (t0, t1) with t0 < t1",
                             name="tspan", value=tspan)
    return float(arr[0]), float(arr[1])


def _check_t_eval(t_eval, t0: float, t1: float):
    if t_eval is None:
        return None
    values = _real("t_eval", t_eval, "a 1-D array of finite times")
    if values.ndim != 1 or values.size == 0:
        raise ParameterError(f"simulate: t_eval got shape {values.shape}, expected a 1-D array of times",
                             name="t_eval", value=t_eval)
    if np.any(np.diff(values) <= 0):
        raise ParameterError("simulate: t_eval must be strictly increasing", name="t_eval", value=t_eval)
    if values[0] < t0 or values[-1] > t1:
        raise ParameterError(
            f"simulate: t_eval spans [{values[0]:g}, {values[-1]:g}], expected times inside tspan [{t0:g}, {t1:g}]",
            name="t_eval", value=t_eval)
    return values


def _check_tstops(tstops, t0: float, t1: float) -> np.ndarray:
    if tstops is None:
        return np.zeros(0)
    values = _real("tstops", tstops, "a 1-D array of finite times")
    if values.ndim > 1:
        raise ParameterError(f"simulate: tstops got shape {values.shape}, expected a 1-D array of times",
                             name="tstops", value=tstops)
    values = np.unique(values.ravel())
    return values[(values > t0) & (values < t1)]


def _check_seed(seed):
    if seed is None:
        return None
    if isinstance(seed, np.random.Generator | np.random.RandomState | np.random.SeedSequence):
        raise ParameterError(
            f"simulate: seed got a {type(seed).__name__}, expected an integer >= 0: each Brownian path is a "
            "function of (seed, path, t), so the seed must be a number (e.g. seed=int(rng.integers(2**32)))",
            name="seed", value=seed)
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ParameterError(f"simulate: seed got {seed!r}, expected None or an integer >= 0", name="seed",
                             value=seed)
    return int(seed)


def _check_flag(name: str, value, allowed=(True, False)):
    if isinstance(value, np.bool_):
        value = bool(value)
    if not any(value is a or (isinstance(value, str) and value == a) for a in allowed):
        raise ParameterError(f"simulate: {name} got {value!r}, expected one of {list(allowed)}", name=name,
                             value=value)
    return value


def _check_tolerances(rtol, atol, n_states: int, batched: bool):
    rtol = _positive("rtol", rtol)
    atol_arr = _real("atol", atol, "a number > 0, or one per state")
    if atol_arr.ndim == 0 or (atol_arr.shape == (n_states,) and not batched):
        if not np.all(atol_arr > 0):
            raise ParameterError(f"simulate: atol got {atol!r}, expected values > 0", name="atol", value=atol)
        return rtol, (float(atol_arr) if atol_arr.ndim == 0 else atol_arr)
    raise ParameterError(f"simulate: atol got shape {atol_arr.shape}, expected a number"
                         + ("" if batched else f" or shape ({n_states},)"), name="atol", value=atol)


def simulate_local(model: Diagram | System, tspan, *, method: str | None = None, rtol: float | None = None,
                   atol: float | None = None, max_step: float = np.inf, first_step: float | None = None,
                   t_eval=None, x0: Any = None, params=None, inputs: Mapping[str, Any] | None = None,
                   divergence_bound: float = 1e6, dt: float | None = None, seed: int | None = None,
                   n_paths: int = 1, noise: bool = True, progress: bool | str = False, tstops=None,
                   keep: str | Sequence[str] | None = None, first_path: int = 0,
                   lockstep: bool = False, backend: str = "python") -> SimulationResult:
    """:func:`blockflow.simulate` in this process (no executor): the same
    arguments, less ``executor`` and ``chunk_size``. Each chunk of a
    distributed run is one such call on a worker."""
    t0, t1 = _check_tspan(tspan)
    params, grid = _flat_params(params)
    first_path = _check_count("first_path", first_path, 0)
    system = _system_of(model, inputs)
    divergence_bound = _positive("divergence_bound", divergence_bound)
    n_paths = _check_count("n_paths", n_paths, 1, MAX_PATHS)
    seed = _check_seed(seed)
    noise = _check_flag("noise", noise)
    lockstep = _check_flag("lockstep", lockstep)
    backend = _check_flag("backend", backend, BACKENDS)
    progress = _check_flag("progress", progress, (True, False, "auto"))
    system = _with_params(system, params, grid)
    start = system.initial_state(x0)
    if start.ndim == 2 and not system.param_batch:     # a batch of initial states is a batch by itself
        system = system.with_batch(start.shape[1])
    t_eval = _check_t_eval(t_eval, t0, t1)
    tstops = _check_tstops(tstops, t0, t1)
    method = _check_method(system, method, noise)
    sde = method in SDE_METHODS
    rtol = (1e-3 if sde else 1e-6) if rtol is None else rtol
    atol = (1e-3 if sde else 1e-9) if atol is None else atol
    rtol, atol = _check_tolerances(rtol, atol, system.n_states, bool(system.param_batch) or sde)
    max_step = _positive("max_step", max_step, finite=False)
    first_step = _check_first_step(first_step, method, sde)
    dt = None if dt is None else _positive("dt", dt)
    variant_shape = grid.shape if grid is not None else ((system.param_batch,) if system.param_batch else ())
    batch_shape = variant_shape + ((n_paths,) if n_paths > 1 else ())
    bar = Progress.make(progress, t0, t1, f"simulate ({method})")
    if not sde:
        _check_ode_options(method, n_paths, dt, first_path)
    hybrid = needs_hybrid_loop(system, t0, t1, tstops)
    compiled = prepare(system, backend, method, lockstep=lockstep, hybrid=hybrid)
    try:
        if sde:
            if dt is None and not SDE_METHODS[method].embedded:    # a method without an error estimate takes fixed steps
                dt = (t1 - t0) / 4096
            result = _run_sde(system, (t0, t1), start, method, batch_shape, bar, dt=dt, rtol=rtol, atol=atol,
                              t_eval=t_eval, n_paths=n_paths, seed=seed, bound=divergence_bound, noise=noise,
                              tstops=tstops, first_path=first_path, lockstep=lockstep, compiled=compiled)
        elif compiled is not None:
            result = _run_compiled_ode(compiled, system, (t0, t1), start, method, batch_shape, bar, rtol=rtol,
                                       atol=atol, max_step=max_step, first_step=first_step, t_eval=t_eval,
                                       bound=divergence_bound, tstops=tstops)
        elif hybrid:
            result = _run_hybrid(system, (t0, t1), start, method, batch_shape, bar, rtol=rtol, atol=atol,
                                 max_step=max_step, first_step=first_step, t_eval=t_eval,
                                 bound=divergence_bound, tstops=tstops)
        else:
            result = _run_ode(system, (t0, t1), start, method, batch_shape, bar, rtol=rtol, atol=atol,
                              max_step=max_step, first_step=first_step, t_eval=t_eval, bound=divergence_bound,
                              lockstep=lockstep)
        if bar is not None:         # the bar ends where the run did: t1, or where it diverged or failed
            bar.update(result.t_stop)
    finally:
        if bar is not None:
            bar.close()
    if grid is not None:
        result.grid = grid
        result._check_batch_axes()
    return result if keep is None else result.select(keep)


def _flat_params(params):
    """``(params, grid)``: a :class:`~blockflow.grid.Grid` as its flat batch
    (the point index on a trailing axis, C order) and the grid itself;
    anything else as it is, with no grid."""
    from .model.grid import Grid

    if isinstance(params, Grid):
        return params.flat(), params
    return params, None


def _with_params(system: System, params, grid) -> System:
    """``system.with_params(params)``; a variant refused in a grid sweep is named by its grid point too."""
    try:
        return system.with_params(params)
    except ParameterError as exc:
        if grid is None or exc.variant is None:
            raise
        point = ", ".join(f"{name}={value:g}" if isinstance(value, float) else f"{name}={value.tolist()}"
                          for name, value in grid.point(exc.variant).items())
        raise ParameterError(f"{exc} (grid point {grid.index(exc.variant)}: {point})", name=exc.name,
                             value=exc.value, block=exc.block, variant=exc.variant) from None


def _check_count(name: str, value, lowest: int, highest: int | None = None) -> int:
    """An integer option from ``lowest`` to ``highest`` (bools refused)."""
    if (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest
            or (highest is not None and value > highest)):
        expected = f"an integer from {lowest} to {highest:,}" if highest is not None else f"an integer >= {lowest}"
        raise ParameterError(f"simulate: {name} got {value!r}, expected {expected}", name=name, value=value)
    return int(value)


def _system_of(model, inputs) -> System:
    """The compiled system to run: ``model`` itself, or the diagram compiled
    (once per revision of the diagram and set of inputs)."""
    if isinstance(model, System):
        if inputs:
            raise ParameterError("simulate: inputs= needs a Diagram; a compiled System has its inputs already",
                                 name="inputs", value=inputs)
        return model
    if not isinstance(model, Diagram):
        raise BlockflowError(f"simulate: expected a Diagram or System, got {type(model).__name__}")
    key = _inputs_key(inputs)
    if key is None:                    # inputs that may change in place (arrays, lists): compile anew
        return compile_diagram(model, inputs=inputs)
    revision = model.revision
    cached = model._compiled            # kept on the diagram: it lives and goes with it
    if cached is not None and cached[0] == revision and cached[1] == key:
        return cached[2]
    system = compile_diagram(model, inputs=inputs)
    model._compiled = (revision, key, system, inputs)     # inputs kept alive: their ids are in the key
    return system


def _inputs_key(inputs):
    """What identifies ``inputs`` for the compile cache, or None when a value could
    change unseen (an array or list may be changed in place). A block or function is
    identified by itself: a block's declarations are fixed once it feeds a compile,
    and a function is called anew at every time."""
    if inputs is None or (isinstance(inputs, Mapping) and not inputs):
        return ()
    if not isinstance(inputs, Mapping):
        return None                    # compile raises the error
    key = []
    for name, value in inputs.items():
        if isinstance(value, Block) or callable(value):
            key.append((name, "object", id(value)))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            key.append((name, "number", value))
        else:
            return None
    return tuple(key)


def _check_method(system: System, method, noise: bool) -> str:
    stochastic = system.has_noise and noise
    if method is None:
        method = ("SRA1" if system.is_additive else "Milstein") if stochastic else "RK45"
    if not isinstance(method, str) or (method not in ODE_METHODS and method not in SDE_METHODS):
        raise ParameterError(
            f"simulate: method {method!r} is not known; ODE methods are {list(ODE_METHODS)}, "
            f"SDE methods are {list(SDE_METHODS)}", name="method", value=method
        )
    return method


def _check_first_step(first_step, method: str, sde: bool):
    if first_step is None:
        return None
    first_step = _positive("first_step", first_step)
    if sde:
        raise ParameterError(f"simulate: first_step is for ODE methods; {method!r} takes dt= (or is adaptive)",
                             name="first_step", value=first_step)
    return first_step


def _check_ode_options(method: str, n_paths: int, dt, first_path: int = 0) -> None:
    if first_path:
        raise ParameterError(f"simulate: first_path={first_path} picks SDE paths; {method!r} runs no paths",
                             name="first_path", value=first_path)
    if n_paths > 1:
        raise ParameterError(
            f"simulate: n_paths={n_paths} needs an SDE method; {method!r} integrates the deterministic part",
            name="n_paths", value=n_paths)
    if dt is not None:
        raise ParameterError(f"simulate: dt is for SDE methods; {method!r} chooses its own steps (see max_step)",
                             name="dt", value=dt)


def _run_sde(system, tspan, start, method, batch_shape, bar, *, n_paths, seed, first_path, compiled=None,
             **options):
    if compiled is not None:
        from .compiled.sde_run import solve_sde_compiled

        options.pop("tstops")
        sol = solve_sde_compiled(compiled, system, tspan, start, method=method, n_paths=n_paths, seed=seed,
                                 progress=bar, first_path=first_path, **options)
    else:
        sol = solve_sde(system, tspan, start, method=method, n_paths=n_paths, seed=seed, progress=bar,
                        first_path=first_path, **options)
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system.repeat_batch(n_paths), sol.status,
                            sol.message, nfev=sol.nfev, t_stop=sol.t_stop, method=method, batch_shape=batch_shape,
                            n_steps=sol.n_steps, n_rejected=sol.n_rejected, dt=sol.dt, seed=seed,
                            diverged_at=sol.diverged_at.reshape(batch_shape) if batch_shape else None,
                            n_paths=n_paths, held=_shaped(sol.held, batch_shape), events=sol.events,
                            first_path=first_path, steps_per_column=_per_column(sol.steps_per_column, batch_shape))


def _per_column(values, batch_shape):
    """A ``(B,)`` count per column shaped ``batch_shape`` (None for one run, or when there is none)."""
    if values is None or not batch_shape:
        return None
    return np.asarray(values).reshape(batch_shape)


def _shaped(values, batch_shape):
    """``(rows, n_t, B)`` solver output (or ``(rows, n_t)`` for one run) with its batch axis as ``batch_shape``."""
    if values is None:
        return None
    return values.reshape(values.shape[0], values.shape[1], *batch_shape)


def _diverged_at(sol, batch_shape):
    at = getattr(sol, "diverged_at", None)
    return None if at is None or not batch_shape else np.asarray(at).reshape(batch_shape)


def _run_hybrid(system, tspan, start, method, batch_shape, bar, **options) -> SimulationResult:
    """A hybrid ODE run: sample hits, breakpoints, tstops and events (:mod:`.solvers.hybrid`)."""
    from .runtime.backend import BackendError

    if system.hybrid is not None and system.hybrid.sampled and system.backend_kind not in ("auto", "plain"):
        raise BackendError(f"backend {system.backend_kind!r} cannot evaluate this system: it has discrete (sampled) "
                           "blocks, whose held outputs only the plain plan evaluates")
    sol = solve_hybrid(system, tspan, start, method=method, progress=bar, **options)
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system, sol.status, sol.message, nfev=sol.nfev,
                            t_stop=sol.t_stop, method=method, batch_shape=batch_shape, n_steps=sol.n_steps,
                            held=_shaped(sol.held, batch_shape), events=sol.events,
                            diverged_at=_diverged_at(sol, batch_shape))


def _run_compiled_ode(compiled, system, tspan, start, method, batch_shape, bar, **options) -> SimulationResult:
    """An ODE run on the compiled backend (:mod:`.compiled.ode_run`); sample hits, breakpoints and tstops
    in the hybrid loop, with compiled segments."""
    from .compiled.ode_run import solve_ode_compiled

    sol = solve_ode_compiled(compiled, system, tspan, start, method=method, progress=bar, **options)
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system, sol.status, sol.message, nfev=sol.nfev,
                            t_stop=sol.t_stop, method=method, batch_shape=batch_shape, n_steps=sol.n_steps,
                            diverged_at=_diverged_at(sol, batch_shape), held=_shaped(sol.held, batch_shape),
                            events=sol.events)


def _run_ode(system, tspan, start, method, batch_shape, bar, **options) -> SimulationResult:
    if system.n_states == 0:
        # Nothing to integrate: a static diagram is just evaluated at the times asked for.
        t_eval = options["t_eval"]
        t = t_eval if t_eval is not None else np.array(tspan)
        return SimulationResult(t, np.zeros((0, t.size, *batch_shape)), system, "success",
                                "no states to integrate", method=method, batch_shape=batch_shape)
    sol = solve_ode(system, tspan, start, method=method, progress=bar, **options)
    return SimulationResult(sol.t, _shaped(sol.x, batch_shape), system, sol.status, sol.message, nfev=sol.nfev,
                            t_stop=sol.t_stop, method=method, batch_shape=batch_shape, n_steps=sol.n_steps,
                            diverged_at=_diverged_at(sol, batch_shape))
