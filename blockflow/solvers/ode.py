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

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, Radau

from ..errors import BlockflowError, ParameterError
from . import status as messages
from .status import FORTRAN_CODES

#: ``solve_ivp`` methods, and scipy's compiled Dormand–Prince codes (``scipy.integrate.ode``).
ODE_METHODS = ("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853")
_IMPLICIT = ("BDF", "Radau")
#: Steps in a row that leave t where it was before a run is called stalled.
_MAX_STALLED = 100
#: The most steps one ODE run may take: a run that needs more (a span far
#: longer than the dynamics, or a tiny max_step) ends as "failed" and says so.
MAX_STEPS = 10**7
_FORTRAN = ("dopri5", "dop853")


@dataclass
class ODESolution:
    """What the ODE path hands back to ``simulate``; ``x`` is ``(n, n_t)``, or
    ``(n, n_t, B)`` for a parameter batch."""

    t: np.ndarray
    x: np.ndarray
    status: str          # "success" | "diverged" | "failed"
    message: str
    nfev: int
    t_stop: float


_SOLVERS = {"RK45": RK45, "RK23": RK23, "DOP853": DOP853, "LSODA": LSODA, "BDF": BDF, "Radau": Radau}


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


def _step_through(fun, t0, t1, y0, method, t_eval, bound, options):
    """Run a solve_ivp method step by step.

    Returns ``(t, y, status, detail, nfev, t_stop, y_stop)``. ``status`` is
    "success", "diverged" (``y_stop`` the crossing), or, with ``(t_stop,
    y_stop)`` the last finite step (where a diagnosis starts), "nonfinite",
    "limit" (``MAX_STEPS``) or "failed" (``detail`` says why).
    """
    solver = _SOLVERS[method](fun, t0, y0, t1, vectorized=False, **options)
    ts, ys = ([t0], [y0.copy()]) if t_eval is None else ([], [])
    j = 0
    if t_eval is not None:
        while j < t_eval.size and t_eval[j] <= t0:
            ts.append(t_eval[j])
            ys.append(y0.copy())
            j += 1
    status, detail, t_stop, y_stop = "success", "", t1, None
    stalled = steps = 0
    # RK solvers make a new y each step; LSODA's may be written in place.
    copy = method == "LSODA"
    while solver.status == "running":
        t_old, y_old = solver.t, (solver.y.copy() if copy else solver.y)
        steps += 1
        if steps > MAX_STEPS:
            status, t_stop, y_stop = "limit", t_old, y_old
            break
        try:
            message = solver.step()
        except BlockflowError:
            raise
        except Exception as exc:          # scipy's linear algebra giving up (a singular Newton matrix, ...)
            status, detail, t_stop, y_stop = "failed", f"{type(exc).__name__}: {exc}", t_old, y_old
            break
        # LSODA can go on taking steps of size zero forever at a discontinuity.
        stalled = stalled + 1 if solver.t == t_old else 0
        if solver.status == "failed" or stalled > _MAX_STALLED:
            status = "failed"
            detail = str(message or "the solver failed") if stalled <= _MAX_STALLED else (
                f"the step size fell to {solver.step_size:g}, and t no longer advances")
            t_stop, y_stop = solver.t, solver.y
            break
        t_new, y_new = solver.t, solver.y
        diverged = not _magnitude(y_new) < bound          # also for NaN
        if diverged and not np.all(np.isfinite(y_new)):
            # An accepted non-finite step (LSODA does that): keep what came before.
            status, t_stop, y_stop = "nonfinite", t_old, y_old
            break
        if diverged:
            sol = solver.dense_output()
            t_new = _crossing(sol, t_old, t_new, bound)
            y_new = sol(t_new)
        if t_eval is None:
            ts.append(t_new)
            ys.append(y_new.copy())
        else:
            k = j
            while k < t_eval.size and t_eval[k] <= t_new:
                k += 1
            if k > j:
                sol = solver.dense_output()
                values = sol(t_eval[j:k])
                ts.extend(t_eval[j:k])
                ys.extend(values.T)
                j = k
        if diverged:
            status, t_stop, y_stop = "diverged", t_new, y_new
            break
    t = np.array(ts)
    y = np.array(ys).T if ys else np.zeros((y0.size, 0))
    if y_stop is None:
        y_stop = solver.y
    return t, y, status, detail, solver.nfev, float(t_stop), np.array(y_stop)


def _label_of(system, batch: int):
    def label(flat_index: int) -> str:
        if not batch:
            return system.layout.labels[flat_index]
        return f"{system.layout.labels[flat_index // batch]} (variant {flat_index % batch})"
    return label


def _ending(system, status, detail, method, t_stop, y_stop, fun, to_x, t1, rtol, atol,
            bound, label) -> tuple[str, str]:
    """The final status and message of an ODE run (see :mod:`.status`) from
    what :func:`_step_through` returned; a failure is diagnosed from its last
    finite step ``(t_stop, y_stop)``."""
    if status == "success":
        return "success", "integration finished"
    if status == "diverged":
        bad = int(np.argmax(np.where(np.isfinite(y_stop), np.abs(y_stop), np.inf)))
        return "diverged", messages.diverged(t_stop, label(bad), y_stop[bad], bound)
    if status == "limit":
        return "failed", messages.solver_failed(method, t_stop, f"step limit: {_limit_text()}")
    found = messages.find_nonfinite(system, fun, t_stop, y_stop, t1, to_x, rtol, atol)
    if found is not None:
        return "failed", messages.nonfinite(t_stop, found[1], found[0])
    if status == "nonfinite":
        return "failed", messages.nonfinite(t_stop, None)
    if "step size" in detail.lower():
        return "failed", messages.collapsed(method, t_stop, detail.rstrip("."))
    return "failed", messages.solver_failed(method, t_stop, detail)


def _check_rtol(method: str, rtol: float) -> None:
    floor = 100 * np.finfo(float).eps
    if method not in _FORTRAN and rtol < floor:
        raise ParameterError(f"simulate: rtol got {rtol!r}, below {floor:.3g} (100 machine epsilons), the smallest "
                             f"that {method} accepts", name="rtol", value=rtol)


def _limit_text() -> str:
    return (f"the run needs more than blockflow.solvers.ode.MAX_STEPS = {MAX_STEPS:,} steps; shorten the span, "
            "relax the tolerances or raise max_step")


def _check_steps(first_step, max_step, tspan) -> None:
    t0, t1 = tspan
    span = t1 - t0
    smallest = 4 * np.spacing(max(abs(t0), abs(t1), 1.0))
    if first_step is not None and not (smallest <= first_step <= span):
        raise ParameterError(
            f"simulate: first_step got {first_step!r}, expected a step of at least {smallest:.3g} (the spacing of "
            f"floating-point times here) and at most the span {span:g}", name="first_step", value=first_step)
    if span / max_step > MAX_STEPS:
        raise ParameterError(f"simulate: max_step={max_step:g} over a span of {span:g}: {_limit_text()}",
                             name="max_step", value=max_step)


def solve_ode(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf,
              first_step=None, t_eval=None, bound=1e6, progress=None) -> ODESolution:
    """Integrate ``system`` over ``tspan`` from ``x0`` with a scipy solver.

    A parameter batch of B variants is integrated as one ODE of ``n * B``
    states (state-major: element ``i * B + b``), with shared steps. ``x0``
    is ``(n,)``, or ``(n, B)`` for one initial state per variant.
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
    if np.max(np.abs(x0), initial=0.0) >= bound:
        raise ParameterError(f"x0: initial state already exceeds the divergence bound {bound:g}",
                             name="x0", value=x0)
    with np.errstate(all="ignore"):
        if method in _FORTRAN:
            return _solve_fortran(system, tspan, x0, method=method, rtol=rtol, atol=atol, max_step=max_step,
                                  first_step=first_step, t_eval=t_eval, bound=bound, progress=progress)
        return _solve_stepped(system, tspan, x0, method, options, t_eval, bound, progress)


def _solve_stepped(system, tspan, x0, method, options, t_eval, bound, progress) -> ODESolution:
    t0, t1 = tspan
    n, batch = system.n_states, system.param_batch
    rhs = system.backend(batched=False).rhs
    y0 = np.asarray(x0, dtype=float)
    if batch:
        y0 = (np.repeat(y0, batch) if y0.ndim == 1 else y0.reshape(n * batch)).copy()

        def rhs(t, y, _rhs=system.backend(batched=True).rhs):
            return _rhs(t, y.reshape(n, batch)).ravel()
    plain = rhs
    if method in _IMPLICIT:
        exact = system.linear_jacobian()
        if exact is not None and not batch:
            options["jac"] = exact           # a linear diagram: the exact, constant Jacobian
        else:
            pattern = system.jacobian_sparsity()
            options["jac_sparsity"] = sp.kron(pattern, sp.identity(batch), format="csc") if batch else pattern
    if progress is not None:
        def rhs(t, y, _rhs=rhs):
            progress.update(t)
            return _rhs(t, y)
    t, y, status, detail, nfev, t_stop, y_stop = _step_through(rhs, t0, t1, y0, method, t_eval, bound, options)
    x = y.reshape(n, batch, -1).transpose(0, 2, 1) if batch else y

    def to_x(flat):
        return flat.reshape(n, batch) if batch else flat

    status, message = _ending(system, status, detail, method, t_stop, y_stop, plain, to_x, t1,
                              options["rtol"], options["atol"], bound, _label_of(system, batch))
    return ODESolution(t, x, status, message, nfev, t_stop)


def _solve_fortran(system, tspan, x0, *, method, rtol, atol, max_step, first_step, t_eval, bound,
                   progress) -> ODESolution:
    """scipy's compiled DOPRI5 / DOP853 (Hairer & Wanner), whose stepping costs
    far less Python per right-hand-side call than ``solve_ivp``.

    Without ``t_eval`` every accepted step is recorded through the codes'
    ``solout`` callback; with it, the code integrates to each requested time
    exactly (it lands its last step there). ``solout`` also stops the run at
    the divergence bound. Their return codes are translated into words.
    """
    from scipy.integrate import ode

    if system.param_batch:
        raise ParameterError(f"simulate: method {method!r} does not take parameter batches; use 'RK45'",
                             name="method", value=method)
    t0, t1 = tspan
    calls = [0]

    evaluate = system.backend(batched=False).rhs
    raised: list[BaseException] = []

    def rhs(t, y):
        calls[0] += 1
        if raised:
            return np.full(y.shape, np.nan)
        try:
            return evaluate(t, y)
        except Exception as exc:
            # An exception cannot cross the Fortran code: keep it, make the code
            # give up (NaN derivatives), and raise it once the code has returned.
            raised.append(exc)
            return np.full(y.shape, np.nan)

    record = t_eval is None
    ts, ys, diverged = [], [], []

    def solout(t, y):
        if raised:
            return -1
        if progress is not None:
            progress.update(t)
        if not (y.max() < bound and -y.min() < bound):          # also true for NaN
            diverged.append((t, y.copy()))
            return -1
        if record:
            ts.append(t)
            ys.append(y.copy())
        return 0

    options = {"rtol": rtol, "atol": atol, "nsteps": MAX_STEPS}
    if np.isfinite(max_step):
        options["max_step"] = max_step
    if first_step is not None:
        options["first_step"] = first_step
    solver = ode(rhs).set_integrator(method, **options)
    solver.set_solout(solout)
    solver.set_initial_value(np.asarray(x0, dtype=float), t0)
    with warnings.catch_warnings():
        # The codes warn on failure; the result's status and message say it instead.
        warnings.simplefilter("ignore", UserWarning)
        if record:
            solver.integrate(t1)
        else:
            for t in t_eval:
                if t > solver.t:
                    solver.integrate(t)
                if diverged or not solver.successful():
                    break
                ts.append(t)
                ys.append(solver.y.copy())
    if raised:
        raise raised[0]
    t_out = np.array(ts)
    y_out = np.array(ys).T if ys else np.zeros((np.size(x0), 0))
    status, detail, t_stop, y_stop = "success", "", float(t1), None
    if diverged and np.all(np.isfinite(diverged[0][1])):
        status, (t_stop, y_stop) = "diverged", diverged[0]
    elif diverged or not solver.successful():
        # The codes hold their last accepted step, which is finite (they never accept a NaN one).
        code = solver.get_return_code()
        status = "nonfinite" if diverged else ("limit" if code == -2 else "failed")
        detail = f"{FORTRAN_CODES.get(code, 'return code')}, return code {code}"
        t_stop, y_stop = float(solver.t), np.array(solver.y)
    status, message = _ending(system, status, detail, method, t_stop, y_stop, system.rhs, lambda y: y, t1,
                              rtol, atol, bound, _label_of(system, 0))
    return ODESolution(t_out, y_out, status, message, calls[0], float(t_stop))
