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
    :mod:`~blockflow.runtime.codegen`: the one-sample right-hand side as one
    straight-line Python function; its other operations (outputs, noise
    terms, batches) are those of the fused plan (the plain plan when no block
    is linear) it is built beside.

:func:`choose_backend` is the one place that picks a backend for a system
and a call shape. A backend asked for by name that cannot serve the system
(``System.with_backend("generated")`` on a parameter batch, say) raises
:class:`BackendError` when it is chosen; nothing falls back silently.
Every backend reads the parameter values of its system at call time, so a
:meth:`~blockflow.System.with_params` copy refills values and rebuilds no
code or matrix structure.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import BlockflowError

#: The backends by name, in the order :func:`choose_backend` prefers them for one sample.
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


class GeneratedBackend(PlanBackend):
    """The generated one-sample rhs, beside the fused plan that serves everything else.

    Generated code computes on Python floats, where ``1.0 / 0.0`` or
    ``math.sqrt(-1.0)`` raise instead of giving inf or NaN as numpy does.
    Such a call is evaluated again by the plain plan: a block that raises
    there is named in a :class:`~blockflow.errors.BlockEvaluationError`,
    otherwise numpy's value (inf, NaN) is the result, as with every other
    backend.
    """

    def __init__(self, function, rest: PlanBackend, reference: PlanBackend) -> None:
        super().__init__("generated", rest.plan, rest.params)
        self.function, self.reference = function, reference

    def rhs(self, t, x):
        if x.ndim != 1:
            return self.plan.rhs(t, x, self.params)
        try:
            return self.function(t, x)
        except Exception:
            return self.reference.rhs(t, x)


def choose_backend(system, *, batched: bool, kind: str = "auto") -> PlanBackend:
    """The backend that evaluates ``system`` for calls of one shape.

    ``"auto"`` takes generated code for a small nonlinear diagram evaluated
    one sample at a time, the fused plan where some block is linear, and
    the plain plan otherwise.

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
    batched = batched or bool(system.param_batch)
    # Staged schedules, parameter batches: the reasons a backend cannot serve, from the system itself.
    if kind == "plain":
        return system._plain_backend()
    why_not_fused = system._why_not_fused()
    if kind == "fused":
        if why_not_fused:
            raise BackendError(f"backend 'fused' cannot evaluate this system: {why_not_fused}")
        return system._fused_backend()
    why_not_generated = why_not_fused or system._why_not_generated(batched, explicit=kind == "generated")
    if kind == "generated":
        if why_not_generated:
            raise BackendError(f"backend 'generated' cannot evaluate this system: {why_not_generated}")
        return system._generated_backend()
    if not why_not_generated:
        return system._generated_backend()
    if not why_not_fused and system._has_linear_block():
        return system._fused_backend()
    return system._plain_backend()
