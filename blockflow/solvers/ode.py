"""The ODE path: a compiled System integrated with ``scipy.integrate.solve_ivp``.

Divergence is a terminal event: as soon as any state leaves
``[-bound, bound]`` (or is not finite) the integration stops, and the result
keeps everything computed up to that time with status ``"diverged"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from ..errors import ParameterError

#: ``solve_ivp`` methods, and scipy's compiled Dormand–Prince codes (``scipy.integrate.ode``).
ODE_METHODS = ("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau", "dopri5", "dop853")
_IMPLICIT = ("BDF", "Radau")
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
    x_stop: np.ndarray


def _divergence_event(bound: float):
    def distance_to_bound(t, x):
        m = np.max(np.abs(x)) if x.size else 0.0
        # A non-finite state counts as past the bound.
        return bound - m if np.isfinite(m) else -bound

    distance_to_bound.terminal = True
    distance_to_bound.direction = -1
    return distance_to_bound


def solve_ode(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf,
              first_step=None, t_eval=None, bound=1e6, progress=None) -> ODESolution:
    """Integrate ``system`` over ``tspan`` from ``x0`` with ``solve_ivp``.

    A parameter batch of B variants is integrated as one ODE of ``n * B``
    states (state-major: element ``i * B + b``), with shared steps.
    """
    if method not in ODE_METHODS:
        raise ParameterError(f"simulate: method {method!r} is not known; ODE methods are {list(ODE_METHODS)}")
    t0, t1 = tspan
    n, batch = system.n_states, system.param_batch
    options = {"rtol": rtol, "atol": atol, "max_step": max_step}
    if first_step is not None:
        options["first_step"] = first_step
    if np.max(np.abs(x0), initial=0.0) >= bound:
        raise ParameterError(f"x0: initial state already exceeds the divergence bound {bound:g}")
    if method in _FORTRAN:
        return _solve_fortran(system, tspan, x0, method=method, rtol=rtol, atol=atol, max_step=max_step,
                              first_step=first_step, t_eval=t_eval, bound=bound, progress=progress)
    rhs = system.rhs
    y0 = np.asarray(x0, dtype=float)
    if batch:
        y0 = np.repeat(y0, batch)

        def rhs(t, y, _rhs=system.rhs):
            return _rhs(t, y.reshape(n, batch)).ravel()
    if method in _IMPLICIT:
        pattern = system.jacobian_sparsity()
        options["jac_sparsity"] = sp.kron(pattern, sp.identity(batch), format="csc") if batch else pattern
    if progress is not None:
        def rhs(t, y, _rhs=rhs):
            progress.update(t)
            return _rhs(t, y)
    sol = solve_ivp(rhs, (t0, t1), y0, method=method, t_eval=t_eval,
                    events=_divergence_event(bound), **options)
    y = sol.y if sol.y.size else np.zeros((y0.size, sol.t.size))
    x = y.reshape(n, batch, -1).transpose(0, 2, 1) if batch else y

    def label(flat_index: int) -> str:
        if not batch:
            return system.layout.labels[flat_index]
        return f"{system.layout.labels[flat_index // batch]} (variant {flat_index % batch})"

    if sol.status == 1:
        t_stop = float(sol.t_events[0][0])
        y_stop = np.asarray(sol.y_events[0][0])
        bad = int(np.argmax(np.where(np.isfinite(y_stop), np.abs(y_stop), np.inf)))
        message = (f"diverged at t = {t_stop:.6g}: |{label(bad)}| reached "
                   f"{abs(y_stop[bad]):.3g}, past the divergence bound {bound:g} "
                   "(results are kept up to that time; divergence_bound= sets the bound)")
        return ODESolution(sol.t, x, "diverged", message, sol.nfev, t_stop, y_stop)
    status = "success" if sol.status == 0 else "failed"
    t_stop = float(sol.t[-1]) if sol.t.size else float(t0)
    y_stop = y[:, -1] if sol.t.size else y0
    message = "integration finished" if status == "success" else f"solver failed: {sol.message}"
    return ODESolution(sol.t, x, status, message, sol.nfev, t_stop, y_stop)


def _solve_fortran(system, tspan, x0, *, method, rtol, atol, max_step, first_step, t_eval, bound,
                   progress) -> ODESolution:
    """scipy's compiled DOPRI5 / DOP853 (Hairer & Wanner), whose stepping costs
    far less Python per right-hand-side call than ``solve_ivp``.

    Without ``t_eval`` every accepted step is recorded through the codes'
    ``solout`` callback; with it, the code integrates to each requested time
    exactly (it lands its last step there). ``solout`` also stops the run at
    the divergence bound.
    """
    from scipy.integrate import ode

    if system.param_batch:
        raise ParameterError(f"simulate: method {method!r} does not take parameter batches; use 'RK45'")
    t0, t1 = tspan
    calls = [0]

    def rhs(t, y, _rhs=system.rhs):
        calls[0] += 1
        return _rhs(t, y)

    record = t_eval is None
    ts, ys, diverged = [], [], []

    def solout(t, y):
        if progress is not None:
            progress.update(t)
        m = np.max(np.abs(y)) if y.size else 0.0
        if not m < bound:          # also true for NaN
            diverged.append((t, y.copy()))
            return -1
        if record:
            ts.append(t)
            ys.append(y.copy())
        return 0

    options = {"rtol": rtol, "atol": atol, "nsteps": 10**9}
    if np.isfinite(max_step):
        options["max_step"] = max_step
    if first_step is not None:
        options["first_step"] = first_step
    solver = ode(rhs).set_integrator(method, **options)
    solver.set_solout(solout)
    solver.set_initial_value(np.asarray(x0, dtype=float), t0)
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
    t_out = np.array(ts)
    y_out = np.array(ys).T if ys else np.zeros((np.size(x0), 0))
    if diverged:
        t_stop, y_stop = diverged[0]
        bad = int(np.argmax(np.where(np.isfinite(y_stop), np.abs(y_stop), np.inf)))
        message = (f"diverged at t = {t_stop:.6g}: |{system.layout.labels[bad]}| reached {abs(y_stop[bad]):.3g}, "
                   f"past the divergence bound {bound:g} (results are kept up to that time)")
        return ODESolution(t_out, y_out, "diverged", message, calls[0], float(t_stop), y_stop)
    if not solver.successful():
        return ODESolution(t_out, y_out, "failed", f"solver failed: {method} returned code {solver.get_return_code()}",
                           calls[0], float(solver.t), solver.y.copy())
    return ODESolution(t_out, y_out, "success", "integration finished", calls[0], float(t1), solver.y.copy())
