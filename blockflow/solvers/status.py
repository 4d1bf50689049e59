"""How a run ends, in words: the statuses and messages of every solver.

A run ends with one of these statuses:

``"success"``
    The whole time span was integrated.
``"diverged"``
    A state's magnitude reached ``divergence_bound``: the model blew up
    (Rohrs' burst). Everything up to the crossing is kept.
``"failed"``
    The integration could not go on: a block produced a non-finite value
    (NaN or infinity) from finite inputs, or the solver's step size
    collapsed. Everything up to the last good step is kept.

The messages are written here, once, for the ODE and the SDE solvers.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import RK45

#: Return codes of scipy's DOPRI5/DOP853 (``scipy.integrate.ode``), in words.
FORTRAN_CODES = {
    1: "integration finished",
    2: "interrupted by the divergence check",
    -1: "the input is not consistent (check rtol, atol, max_step and first_step)",
    -2: "the step count limit was reached",
    -3: "step size too small",
    -4: "the problem is probably stiff",
}


def diverged(t: float, label: str, value: float, bound: float) -> str:
    return (f"diverged at t = {t:.6g}: |{label}| reached {abs(value):.3g}, past the divergence bound "
            f"{bound:g} (results are kept up to that time; divergence_bound= sets the bound)")


def nonfinite(t: float, finding: str | None, t_eval: float | None = None) -> str:
    """The run stopped after its last finite step, at ``t``; ``finding`` says
    where the non-finite value arose (see
    :meth:`~blockflow.plan.EvaluationPlan.first_nonfinite`), in an evaluation
    at ``t_eval`` (a trial point just after ``t``)."""
    where = finding or "the solution became non-finite"
    at = f" in an evaluation at t = {t_eval:.6g}" if t_eval is not None and t_eval != t else ""
    return (f"failed at t = {t:.6g}: non-finite value{at}: {where} (results are kept up to t = {t:.6g}, the "
            "last finite step; check the block's equations for a domain error, e.g. sqrt or log of a negative "
            "value, or a division by zero)")


def collapsed(method: str, t: float, detail: str) -> str:
    others = ", ".join(f"'{m}'" for m in ("BDF", "Radau", "LSODA") if m != method)
    return (f"failed at t = {t:.6g}: the step size of {method} collapsed ({detail}): the solution "
            f"changes faster than the solver can follow. The system may be stiff (try method={others}) "
            "or have a discontinuity (results are kept up to that time)")


def step_limit(method: str, t: float, limit: int, name: str) -> str:
    return (f"failed at t = {t:.6g}: {method} needed more than {limit:,} steps (the limit {name}); shorten "
            "the span, relax rtol/atol, or give a fixed dt (results are kept up to that time)")


def solver_failed(method: str, t: float, detail: str) -> str:
    return f"failed at t = {t:.6g}: {method} stopped: {detail} (results are kept up to that time)"


def find_nonfinite(system, fun, t0: float, y0: np.ndarray, t1: float, to_x, rtol: float, atol,
                   max_steps: int = 2000) -> tuple[float, str | None] | None:
    """Re-integrate ``fun`` from the last good point ``(t0, y0)`` with every
    evaluation checked, to find where it first goes non-finite.

    The hot path never checks for NaN (that would cost a test per call);
    after a failure this replay, with RK45, finds the first evaluation that
    is not finite and asks the plain plan which block made it. Returns
    ``(t, description)``, or None when the replay meets no non-finite value.
    """
    seen: list[tuple[float, np.ndarray]] = []

    def watched(t, y):
        d = fun(t, y)
        if not seen and not np.all(np.isfinite(d)):
            seen.append((t, np.array(y)))
        return d

    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(y0)):
            return None
        try:
            solver = RK45(watched, t0, y0, t1, rtol=rtol, atol=atol)
            for _ in range(max_steps):
                if seen or solver.status != "running":
                    break
                solver.step()
        except (ValueError, ZeroDivisionError, FloatingPointError):
            pass           # the replay may break down too; what it saw is what counts
    if not seen:
        return None
    t, y = seen[0]
    x = to_x(y)
    column = None
    if x.ndim > 1:
        d = system.rhs(t, x)
        column = int(np.flatnonzero(~np.all(np.isfinite(d), axis=0))[0])
    finding = system.first_nonfinite(t, x, column=column)
    text = finding.describe(system.layout.labels) if finding is not None else None
    if text is not None and column is not None:
        text += f" (variant {column})"
    return float(t), text
