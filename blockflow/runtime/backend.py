"""Backends: the one interface through which a compiled System is evaluated.

Solvers, ``System.signals`` and the diagnosis of failures see only a
:class:`Backend`: ``outputs``, ``rhs``, ``drift_diffusion`` and
``additive_diffusion`` at ``(t, x)``, for one sample (``x`` of shape
``(n,)``) or a batch (``(n, B)``). Three implement it:

``"plain"``
    :class:`~blockflow.runtime.plan.EvaluationPlan`, block by block: the
    reference every other backend is tested against, and the one that
    names a failing block.
``"fused"``
    :class:`~blockflow.runtime.fused.FusedPlan`: linear blocks folded into
    sparse matrix products, the rest called as in the plain plan.
``"generated"``
    Deprecated: the generated one-sample Python rhs is gone (the compiled
    path, :mod:`blockflow.compiled`, runs code from the traced graphs);
    :meth:`System.with_backend("generated") <blockflow.System.with_backend>`
    warns and gives the fused plan. The name stays accepted.

:func:`choose_backend` is the one place that picks a backend for a system
and a call shape. A backend asked for by name that cannot serve the system
(``System.with_backend("fused")`` on a system with sampled blocks, say) raises
:class:`BackendError` when it is chosen; nothing falls back silently.
Every backend reads the parameter values of its system at call time, so a
:meth:`~blockflow.System.with_params` copy refills values and rebuilds no
code or matrix structure.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import BlockflowError

#: The backends by name ("generated", deprecated, is served by the fused plan).
BACKENDS = ("generated", "fused", "plain")


class BackendError(BlockflowError):
    """A backend asked for by name cannot evaluate this system (the message says why)."""


class Backend(Protocol):
    """What every backend offers (``x`` is ``(n,)`` or ``(n, B)``)."""

    name: str

    def outputs(self, t, x: np.ndarray) -> list:
        """Every output port's value, as a list indexed by signal number.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n,)`` or ``(n, B)``.

        Returns
        -------
        list of ndarray
        """

    def rhs(self, t, x: np.ndarray) -> np.ndarray:
        """The time derivative of the flat state ``x``.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n,)`` or ``(n, B)``.

        Returns
        -------
        ndarray
            Of the shape of ``x``.
        """

    def drift_diffusion(self, t, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(f, g)``: the derivative and the noisy elements' intensities, from one pass.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n,)`` or ``(n, B)``.

        Returns
        -------
        f : ndarray
            Of the shape of ``x``.
        g : ndarray
            ``(n_noise, ...)``.
        """

    def additive_diffusion(self, t, x: np.ndarray) -> np.ndarray:
        """The intensities of additive noise at ``t``, without an outputs pass.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The flat state, ``(n,)`` or ``(n, B)``.

        Returns
        -------
        ndarray
            ``(n_noise, ...)``.
        """


class PlanBackend:
    """A plan (plain or fused) bound to the per-leaf parameter values of one system."""

    def __init__(self, name: str, plan, params) -> None:
        self.name, self.plan, self.params = name, plan, params

    def outputs(self, t, x):
        return self.plan.outputs(t, x, self.params)

    def rhs(self, t, x):
        return self.plan.rhs(t, x, self.params)

    def drift_diffusion(self, t, x):
        return self.plan.drift_diffusion(t, x, self.params)

    def additive_diffusion(self, t, x):
        return self.plan.additive_diffusion(t, x, self.params)

    def __repr__(self) -> str:
        return f"<blockflow backend {self.name!r}>"


#: What Python float arithmetic raises where numpy gives inf or NaN
#: (``1.0 / 0.0``, ``math.sqrt(-1.0)``, ``math.exp(1e3)``).
FLOAT_ERRORS = (ArithmeticError, ValueError)


def checked_again(exc: Exception, what: str, t, again):
    """The value of ``again()`` (the same call, evaluated block by block) after
    generated code raised ``exc``.

    A block that raises there is named by that evaluation. If nothing raises
    and ``exc`` is float arithmetic (:data:`FLOAT_ERRORS`), numpy's value is
    the result; any other exception means the generated code and the blocks
    disagree, which is a :class:`BackendError`, never a silent change of path.
    """
    value = again()
    if isinstance(exc, FLOAT_ERRORS):
        return value
    raise BackendError(
        f"{what} raised {type(exc).__name__}: {exc} at t={t}, where the blocks' own code did not: some block's "
        "traced graph does not match its output() or deriv() (a method that reads something besides t, x, u "
        "and p; blockflow.testing.check_block(block) finds which); System.with_backend('plain') runs without "
        "generated code") from exc


def choose_backend(system, *, batched: bool, kind: str = "auto") -> PlanBackend:
    """The backend that evaluates ``system`` for calls of one shape.

    ``"auto"`` takes the fused plan where some block is linear, and the
    plain plan otherwise; ``"generated"`` (deprecated) is ``"fused"``.

    Parameters
    ----------
    system : System
        The compiled system.
    batched : bool
        Whether ``x`` will carry a batch axis (a parameter batch always does).
    kind : str
        ``"auto"`` or one of :data:`BACKENDS`.

    Returns
    -------
    Backend

    Raises
    ------
    BackendError
        ``kind`` names a backend that cannot evaluate this system this way.
    """
    if kind not in ("auto", *BACKENDS):
        raise BackendError(f"backend {kind!r} is not known; backends are {['auto', *BACKENDS]}")
    # Staged schedules, sampled blocks: the reasons a backend cannot serve, from the system itself
    # (both plans serve one sample and a batch alike).
    if kind == "plain":
        return system._plain_backend()
    why_not_fused = _why_not_fused(system)
    if kind in ("fused", "generated"):
        if why_not_fused:
            raise BackendError(f"backend 'fused' cannot evaluate this system: {why_not_fused}")
        return system._fused_backend()
    if not why_not_fused and system._has_linear_block():
        return system._fused_backend()
    return system._plain_backend()


def _why_not_fused(system) -> str:
    """Why the fused plan cannot evaluate ``system`` ('' when it can)."""
    if system._staged():
        return ("some block is evaluated in stages (an output with direct feedthrough and one without, "
                "inside a loop), which only the plain plan does")
    if system.hybrid is not None and system.hybrid.sampled:
        return ("the system has discrete (sampled) blocks, whose held outputs only the plain plan "
                "(blockflow.runtime.hybrid) evaluates")
    return ""
