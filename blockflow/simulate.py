"""simulate: the one entry point that runs a diagram."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .compiler import compile as compile_diagram
from .diagram import Diagram
from .errors import BlockflowError, ParameterError
from .result import SimulationResult
from .solvers.ode import ODE_METHODS, solve_ode
from .system import System


def _check_tspan(tspan) -> tuple[float, float]:
    try:
        t0, t1 = (float(v) for v in tspan)
    except (TypeError, ValueError):
        raise ParameterError(f"simulate: tspan got {tspan!r}, expected (t0, t1)") from None
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ParameterError(f"simulate: tspan got ({t0}, {t1}), expected finite t0 < t1")
    return t0, t1


def _check_t_eval(t_eval, t0: float, t1: float):
    if t_eval is None:
        return None
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or t_eval.size == 0:
        raise ParameterError(f"simulate: t_eval got shape {t_eval.shape}, expected a 1-D array of times")
    if np.any(np.diff(t_eval) <= 0):
        raise ParameterError("simulate: t_eval must be strictly increasing")
    if t_eval[0] < t0 or t_eval[-1] > t1:
        raise ParameterError(
            f"simulate: t_eval spans [{t_eval[0]:g}, {t_eval[-1]:g}], expected times inside tspan [{t0:g}, {t1:g}]"
        )
    return t_eval


def simulate(model: Diagram | System, tspan, *, method: str = "RK45", rtol: float = 1e-6,
             atol: float = 1e-9, max_step: float = np.inf, first_step: float | None = None,
             t_eval=None, x0: Any = None, params: Mapping[str, Any] | None = None,
             inputs: Mapping[str, Any] | None = None, divergence_bound: float = 1e6) -> SimulationResult:
    """Simulate a diagram (or a compiled system) over ``tspan``.

    Parameters
    ----------
    model : Diagram or System
        What to run; a diagram is compiled first.
    tspan : (t0, t1)
        Time span.
    method : str
        A ``scipy.integrate.solve_ivp`` method: "RK45" (default), "RK23",
        "DOP853", "LSODA", "BDF" or "Radau". BDF and Radau get the Jacobian
        sparsity pattern the diagram's graph implies.
    rtol, atol, max_step, first_step : float
        Passed to the solver.
    t_eval : array, optional
        Times to report; by default every solver step.
    x0 : array or mapping, optional
        Initial state: a full vector, or overrides by block, state or label
        (``{"adapter": [1.5, -1.0]}``).
    params : mapping, optional
        Parameter overrides by ``"block.param"`` (``{"adapter.gamma": 3.35}``),
        applied without rebuilding the diagram.
    inputs : mapping, optional
        Signals for the diagram's exposed inputs: source blocks, functions of
        ``t`` or constants (only with a Diagram).
    divergence_bound : float
        The integration stops with status ``"diverged"`` when any state's
        magnitude reaches this bound or is not finite (default 1e6).

    Returns
    -------
    SimulationResult
        Never raises for a diverging or failing integration: see ``status``
        and ``message``. Errors in the model itself (wiring, a block that
        raises) are raised as :class:`BlockflowError` subclasses.
    """
    t0, t1 = _check_tspan(tspan)
    if isinstance(model, Diagram):
        system = compile_diagram(model, inputs=inputs)
    elif isinstance(model, System):
        if inputs:
            raise ParameterError("simulate: inputs= needs a Diagram; a compiled System has its inputs already")
        system = model
    else:
        raise BlockflowError(f"simulate: expected a Diagram or System, got {type(model).__name__}")
    if not (np.isfinite(divergence_bound) and divergence_bound > 0):
        raise ParameterError(f"simulate: divergence_bound got {divergence_bound!r}, expected a positive number")
    for name, value in (("rtol", rtol), ("atol", atol), ("max_step", max_step)):
        if not np.all(np.asarray(value, dtype=float) > 0):
            raise ParameterError(f"simulate: {name} got {value!r}, expected a value > 0")
    system = system.with_params(params)
    start = system.initial_state(x0)
    t_eval = _check_t_eval(t_eval, t0, t1)
    if method not in ODE_METHODS:
        raise ParameterError(f"simulate: method {method!r} is not known; methods are {list(ODE_METHODS)}")
    if system.n_states == 0:
        # Nothing to integrate: a static diagram is just evaluated at the times asked for.
        t = t_eval if t_eval is not None else np.array([t0, t1])
        return SimulationResult(t, np.zeros((0, t.size)), system, "success", "no states to integrate",
                                method=method)
    sol = solve_ode(system, (t0, t1), start, method=method, rtol=rtol, atol=atol, max_step=max_step,
                    first_step=first_step, t_eval=t_eval, bound=divergence_bound)
    return SimulationResult(sol.t, sol.x, system, sol.status, sol.message, nfev=sol.nfev,
                            t_stop=sol.t_stop, method=method)
