"""The ODE path: a compiled System integrated with scipy's solvers.

The ``solve_ivp`` methods are driven step by step through their
``OdeSolver`` classes -- the loop ``solve_ivp`` itself runs, with the same
steps and the same right-hand-side evaluations -- so that divergence is
checked once per step at the cost of one ``max``, rather than as a
``solve_ivp`` event (which costs about a third of the run on small models).
As soon as any state leaves ``[-bound, bound]`` (or is not finite) the run
stops at the crossing, found on the step's dense output, and the result keeps
everything computed up to that time with status ``"diverged"``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from . import ode_stepping
from . import status as messages
from .jacobians import jacobian_options
from .ode_stepping import (  # noqa: F401  (_crossing, _SOLVERS, _Stepper: importable from here, as before)
    _SOLVERS,
    MAX_STEPS,
    _crossing,
    _End,
    _Stepper,
)
from .solution import Solution

#: ``solve_ivp`` methods, and "dopri5" / "dop853": names of Hairer's Dormand–Prince codes, run as
#: RK45 / DOP853 (the same methods; the compiled loop on the compiled path, ``solve_ivp`` here).
ODE_METHODS = ("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853")
#: The method that runs for each of those names.
SCIPY_TWINS = {"dopri5": "RK45", "dop853": "DOP853"}
_IMPLICIT = ("BDF", "Radau")
#: The one solution type (see :mod:`.solution`), by its ODE name.
ODESolution = Solution


def _step_through(fun, t0, t1, y0, method, t_eval, bound, options, max_steps: int | None = None):
    """:func:`.ode_stepping._step_through` with at most this module's :data:`MAX_STEPS` steps (read at
    call time: lowering ``blockflow.solvers.ode.MAX_STEPS`` lowers every run's limit)."""
    return ode_stepping._step_through(fun, t0, t1, y0, method, t_eval, bound, options,
                                      MAX_STEPS if max_steps is None else max_steps)


def _label_of(system, batch: int):
    def label(flat_index: int) -> str:
        if not batch:
            return system.layout.labels[flat_index]
        return f"{system.layout.labels[flat_index // batch]} (variant {flat_index % batch})"
    return label


def _ending(system, end: _End, method, fun, to_x, t1, rtol, atol, bound, label) -> tuple[str, str]:
    """The final status and message of an ODE run (see :mod:`.status`) from
    how it ended; a failure is diagnosed from its last finite step
    ``(end.t_stop, end.y_stop)`` by replaying ``fun`` from there."""
    status, detail, t_stop, y_stop = end.status, end.detail, end.t_stop, end.y_stop
    if status == "success":
        return "success", "integration finished"
    if status == "diverged":
        bad = int(np.argmax(np.where(np.isfinite(y_stop), np.abs(y_stop), np.inf)))
        return "diverged", messages.diverged(t_stop, label(bad), y_stop[bad], bound)
    if status == "limit":
        return "failed", messages.solver_failed(method, t_stop, f"step limit: {messages.ode_step_limit(MAX_STEPS)}")
    found = ode_stepping.find_nonfinite(system, fun, t_stop, y_stop, t1, to_x, rtol, atol)
    if found is not None:
        return "failed", messages.nonfinite(t_stop, found[1], found[0])
    if status == "nonfinite":
        return "failed", messages.nonfinite(t_stop, None)
    if "step size" in detail.lower():
        return "failed", messages.collapsed(method, t_stop, detail.rstrip("."))
    return "failed", messages.solver_failed(method, t_stop, detail)


def _check_rtol(method: str, rtol: float) -> None:
    floor = 100 * np.finfo(float).eps
    if rtol < floor:
        raise ParameterError(f"simulate: rtol got {rtol!r}, below {floor:.3g} (100 machine epsilons), the smallest "
                             f"that {method} accepts", name="rtol", value=rtol)


def check_start(x0, bound: float) -> None:
    """Refuse an initial state already at or past the divergence bound (every ODE path checks it)."""
    if np.max(np.abs(x0), initial=0.0) >= bound:
        raise ParameterError(f"x0: initial state already exceeds the divergence bound {bound:g}",
                             name="x0", value=x0)


def _check_steps(first_step, max_step, tspan) -> None:
    t0, t1 = tspan
    span = t1 - t0
    smallest = 4 * np.spacing(max(abs(t0), abs(t1), 1.0))
    if first_step is not None and not (smallest <= first_step <= span):
        raise ParameterError(
            f"simulate: first_step got {first_step!r}, expected a step of at least {smallest:.3g} (the spacing of "
            f"floating-point times here) and at most the span {span:g}", name="first_step", value=first_step)
    if span / max_step > MAX_STEPS:
        raise ParameterError(f"simulate: max_step={max_step:g} over a span of {span:g}: "
                             f"{messages.ode_step_limit(MAX_STEPS)}",
                             name="max_step", value=max_step)


def solve_ode(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf,
              first_step=None, t_eval=None, bound=1e6, progress=None) -> Solution:
    """Integrate ``system`` over ``tspan`` from ``x0`` with a scipy solver.

    A parameter batch of B variants with ``RK45``, ``RK23`` or ``DOP853``
    runs every variant as a separate run on its own steps
    (:func:`.ode_batch.solve_batch`: each column is the run of its variant
    alone, stops on its own and reads NaN after; without ``t_eval`` it is
    recorded at 1001 times). The other ``solve_ivp`` methods integrate a
    batch as one ODE of ``n * B`` states (state-major: element ``i * B + b``)
    with shared steps: the worst variant sets the step, and the first to
    diverge stops them all.

    Parameters
    ----------
    system : System
        The compiled system.
    tspan : (float, float)
        ``(t0, t1)``.
    x0 : ndarray
        ``(n,)``, or ``(n, B)`` for one initial state per variant.
    method : str
        One of :data:`ODE_METHODS`.
    rtol, atol : float or ndarray
        The solver's tolerances.
    max_step : float
        The longest step.
    first_step : float or None
        The first step (None: the solver's choice).
    t_eval : ndarray or None
        The times to record (None: every step).
    bound : float
        The run stops as diverged where a state reaches this magnitude.
    progress : object or None
        Told ``update(t)`` as the run goes.

    Returns
    -------
    Solution
        ``x`` is ``(n, n_t)``, or ``(n, n_t, B)`` for a parameter batch.
    """
    if method not in ODE_METHODS:
        raise ParameterError(f"simulate: method {method!r} is not known; ODE methods are {list(ODE_METHODS)}",
                             name="method", value=method)
    t0, t1 = tspan
    _check_steps(first_step, max_step, tspan)
    _check_rtol(method, rtol)
    options = {"rtol": rtol, "atol": atol, "max_step": max_step}
    if first_step is not None:
        options["first_step"] = first_step
    check_start(x0, bound)
    if system.param_batch:
        # Imported here: ode_batch runs each column with this module's loop.
        from .ode_batch import COLUMN_METHODS, solve_batch

        if SCIPY_TWINS.get(method, method) in COLUMN_METHODS:
            return solve_batch(system, tspan, x0, method=SCIPY_TWINS.get(method, method), rtol=rtol, atol=atol,
                               max_step=max_step, first_step=first_step, t_eval=t_eval, bound=bound,
                               progress=progress, max_steps=MAX_STEPS)
    with np.errstate(all="ignore"):
        return _solve_stepped(system, tspan, x0, method, options, t_eval, bound, progress)


def _solve_stepped(system, tspan, x0, method, options, t_eval, bound, progress) -> Solution:
    t0, t1 = tspan
    n, batch = system.n_states, system.param_batch
    rhs = system.backend(batched=False).rhs
    y0 = np.asarray(x0, dtype=float)
    if batch:
        y0 = (np.repeat(y0, batch) if y0.ndim == 1 else y0.reshape(n * batch)).copy()
        batched = system.backend(batched=True).rhs

        def rhs(t, y, _rhs=batched):
            return _rhs(t, y.reshape(n, batch)).ravel()
    plain = rhs
    options.update(jacobian_options(system, method, batch))     # BDF, Radau, LSODA: jac= or jac_sparsity=
    if progress is not None:
        def rhs(t, y, _rhs=rhs):
            progress.update(t)
            return _rhs(t, y)
    t, y, end, nfev, n_steps = _step_through(rhs, t0, t1, y0, method, t_eval, bound, options, MAX_STEPS)
    x = y.reshape(n, batch, -1).transpose(0, 2, 1) if batch else y

    def to_x(flat):
        return flat.reshape(n, batch) if batch else flat

    status, message = _ending(system, end, method, plain, to_x, t1, options["rtol"], options["atol"], bound,
                              _label_of(system, batch))
    return Solution(t, x, status, message, nfev, end.t_stop, n_steps=n_steps)
