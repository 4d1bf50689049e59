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

#: How one column of an ODE batch ended, as a code (on either path, compiled
#: or reference): still running, reached ``t1``, stopped at the divergence
#: bound, an accepted step was not finite (stopped at the step before), the
#: step size collapsed, ``MAX_STEPS`` reached, or the solver stopped for a
#: reason of its own.
RUNNING, SUCCESS, DIVERGED, NONFINITE, COLLAPSED, LIMIT, FAILED = range(7)
#: The codes in words.
ENDINGS = ("running", "success", "diverged", "nonfinite", "collapsed", "limit", "failed")


def diverged(t: float, label: str, value: float, bound: float) -> str:
    """An ODE run whose state ``label`` reached ``value``, past the bound, at ``t``.

    Parameters
    ----------
    t : float
        The crossing.
    label : str
        The state's label (``'plant.x[0]'``).
    value : float
        Its value there.
    bound : float
        The divergence bound.
    """
    return (f"diverged at t = {t:.6g}: |{label}| reached {abs(value):.3g}, past the divergence bound "
            f"{bound:g} (results are kept up to that time; divergence_bound= sets the bound)")


def nonfinite(t: float, finding: str | None, t_eval: float | None = None) -> str:
    """A run that stopped after its last finite step, at ``t``, on a non-finite value.

    Parameters
    ----------
    t : float
        The last finite step.
    finding : str or None
        Where the non-finite value arose (a block's output, see
        ``System.first_nonfinite``); None when that is not known.
    t_eval : float or None
        The time of the evaluation that made it (a trial point just after ``t``).
    """
    where = finding or "the solution became non-finite"
    at = f" in an evaluation at t = {t_eval:.6g}" if t_eval is not None and t_eval != t else ""
    return (f"failed at t = {t:.6g}: non-finite value{at}: {where} (results are kept up to t = {t:.6g}, the "
            "last finite step; check the block's equations for a domain error, e.g. sqrt or log of a negative "
            "value, or a division by zero)")


def collapsed(method: str, t: float, detail: str) -> str:
    """A run whose step size collapsed at ``t``; advice on stiff systems and discontinuities.

    Parameters
    ----------
    method : str
        The method.
    t : float
        Where it collapsed.
    detail : str
        The solver's words for it.
    """
    others = ", ".join(f"'{m}'" for m in ("BDF", "Radau", "LSODA") if m != method)
    return (f"failed at t = {t:.6g}: the step size of {method} collapsed ({detail}): the solution "
            f"changes faster than the solver can follow. The system may be stiff (try method={others}) "
            "or have a discontinuity (results are kept up to that time)")


def step_limit(method: str, t: float, limit: int, name: str) -> str:
    """A run that needed more than ``limit`` steps (the limit called ``name``), stopped at ``t``.

    Parameters
    ----------
    method : str
        The method.
    t : float
        Where it stopped.
    limit : int
        The step limit.
    name : str
        Where the limit is set (``blockflow.solvers.sde.MAX_FIXED_STEPS``).
    """
    return (f"failed at t = {t:.6g}: {method} needed more than {limit:,} steps (the limit {name}); shorten "
            "the span, relax rtol/atol, or give a fixed dt (results are kept up to that time)")


def solver_failed(method: str, t: float, detail: str) -> str:
    """A solver that stopped at ``t`` for a reason of its own (``detail``).

    Parameters
    ----------
    method : str
        The method.
    t : float
        Where it stopped.
    detail : str
        Why, in the solver's words.
    """
    return f"failed at t = {t:.6g}: {method} stopped: {detail} (results are kept up to that time)"


def ode_step_limit(limit: int) -> str:
    """An ODE run that needs more than ``blockflow.solvers.ode.MAX_STEPS`` steps, and what to do.

    Parameters
    ----------
    limit : int
        The value of ``MAX_STEPS``.
    """
    return (f"the run needs more than blockflow.solvers.ode.MAX_STEPS = {limit:,} steps; shorten the span, "
            "relax the tolerances or raise max_step")


def stalled(step_size: float) -> str:
    """A solver whose steps no longer move t (LSODA at a discontinuity).

    Parameters
    ----------
    step_size : float
        Its last step.
    """
    return f"the step size fell to {step_size:g}, and t no longer advances"


def grid_floor(finest: float) -> str:
    """An adaptive SDE step that would have to be shorter than ``finest``.

    Parameters
    ----------
    finest : float
        The shortest step the Brownian grid allows.
    """
    return f"below {finest:.3g}, the finest Brownian grid"


def stopped_variants(n_diverged: int, n_failed: int, batch: int, t1: float) -> str:
    """How many variants of a batch stopped on their own, and why; nothing for one variant.

    Parameters
    ----------
    n_diverged, n_failed : int
        The variants stopped at the divergence bound, and those that failed.
    batch : int
        The number of variants.
    t1 : float
        The end of the span, which the others reached.
    """
    if batch <= 1:
        return ""
    parts = ([f"{n_diverged} diverged"] if n_diverged else []) + ([f"{n_failed} failed"] if n_failed else [])
    rest = batch - n_diverged - n_failed
    return (f"; of {batch} variants, {' and '.join(parts)}, each stopped at its own time (diverged_at), "
            f"and {rest} reached t = {t1:g}")


# -- SDE ensembles: the first column that stopped, and how many did ----------------------
def column(col: int, batch: int) -> str:
    """`` (column c of B)`` for an ensemble, nothing for one column.

    Parameters
    ----------
    col : int
        The column.
    batch : int
        The number of columns.
    """
    return f" (column {col} of {batch})" if batch > 1 else ""


def stopped_columns(n_diverged: int, n_nonfinite: int, batch: int) -> str:
    """How many columns of an ensemble were stopped, and why; nothing for one column.

    Parameters
    ----------
    n_diverged, n_nonfinite : int
        The columns stopped at the bound, and those that became non-finite.
    batch : int
        The number of columns.
    """
    if batch <= 1:
        return ""
    parts = ([f"{n_diverged} of {batch} columns diverged"] if n_diverged else []) + (
        [f"{n_nonfinite} of {batch} columns became non-finite"] if n_nonfinite else [])
    return f"; {' and '.join(parts)} and were stopped"


def reached_bound(t: float, label: str, bound: float, which: str = "", also: str = "") -> str:
    """An SDE run in which a column left the bound at ``t``.

    Parameters
    ----------
    t : float
        When.
    label : str
        The state's label.
    bound : float
        The divergence bound.
    which : str
        The column (:func:`column`).
    also : str
        The other columns stopped (:func:`stopped_columns`).
    """
    return (f"diverged at t = {t:.6g}: |{label}|{which} reached the divergence bound {bound:g}{also} "
            "(results are kept up to that time)")


def nonfinite_step(t: float, label: str, which: str = "") -> str:
    """The finding of :func:`nonfinite` when no block is to blame: a step made a state non-finite.

    Parameters
    ----------
    t : float
        The start of the step.
    label : str
        The state's label.
    which : str
        The column (:func:`column`).
    """
    return f"the step from t = {t:.6g} made {label!r} non-finite{which}"
