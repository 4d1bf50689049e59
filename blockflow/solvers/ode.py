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

#: ``solve_ivp`` methods blockflow offers.
ODE_METHODS = ("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau")
_IMPLICIT = ("BDF", "Radau")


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
