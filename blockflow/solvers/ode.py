"""The ODE path: a compiled System integrated with ``scipy.integrate.solve_ivp``.

Divergence is a terminal event: as soon as any state leaves
``[-bound, bound]`` (or is not finite) the integration stops, and the result
keeps everything computed up to that time with status ``"diverged"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import ParameterError

#: ``solve_ivp`` methods blockflow offers.
ODE_METHODS = ("RK45", "RK23", "DOP853", "LSODA", "BDF", "Radau")
_IMPLICIT = ("BDF", "Radau")


@dataclass
class ODESolution:
    """What the ODE path hands back to ``simulate``."""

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
              first_step=None, t_eval=None, bound=1e6) -> ODESolution:
    """Integrate ``system`` over ``tspan`` from ``x0`` with ``solve_ivp``."""
    if method not in ODE_METHODS:
        raise ParameterError(f"simulate: method {method!r} is not known; ODE methods are {list(ODE_METHODS)}")
    t0, t1 = tspan
    options = {"rtol": rtol, "atol": atol, "max_step": max_step}
    if first_step is not None:
        options["first_step"] = first_step
    if method in _IMPLICIT and system.n_states:
        options["jac_sparsity"] = system.jacobian_sparsity()
    if np.max(np.abs(x0), initial=0.0) >= bound:
        raise ParameterError(f"x0: initial state already exceeds the divergence bound {bound:g}")
    sol = solve_ivp(system.rhs, (t0, t1), x0, method=method, t_eval=t_eval,
                    events=_divergence_event(bound), **options)
    x = sol.y if sol.y.size else np.zeros((system.n_states, sol.t.size))
    if sol.status == 1:
        t_stop = float(sol.t_events[0][0])
        x_stop = np.asarray(sol.y_events[0][0])
        bad = int(np.argmax(np.where(np.isfinite(x_stop), np.abs(x_stop), np.inf)))
        message = (f"diverged at t = {t_stop:.6g}: |{system.layout.labels[bad]}| reached "
                   f"{abs(x_stop[bad]):.3g}, past the divergence bound {bound:g} "
                   "(results are kept up to that time; divergence_bound= sets the bound)")
        return ODESolution(sol.t, x, "diverged", message, sol.nfev, t_stop, x_stop)
    status = "success" if sol.status == 0 else "failed"
    t_stop = float(sol.t[-1]) if sol.t.size else float(t0)
    x_stop = x[:, -1] if sol.t.size else np.asarray(x0)
    message = "integration finished" if status == "success" else f"solver failed: {sol.message}"
    return ODESolution(sol.t, x, status, message, sol.nfev, t_stop, x_stop)
