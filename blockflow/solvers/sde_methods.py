"""The SDE methods as data: one class per method, behind the one loop of
:mod:`blockflow.solvers.sde`.

A method is a subclass of :class:`SDEMethod`, registered in
:data:`SDE_METHODS` with :func:`register`. Its :meth:`~SDEMethod.step`
maps the start of a step (``t``, ``x`` and ``f``, ``g`` there) and the
Brownian increment over it to the step's end point; the loop does the rest
(step sizes, the divergence guard, recording, counting). A method with an
embedded error estimate (``embedded = True``) also runs adaptive, without
``dt``, and then returns the estimate with its end point.

Notation, for ``dx = f(t, x) dt + g(t, x) dW`` (Itô, diagonal noise, ``g``
on the rows :attr:`SDEModel.noise_rows` of ``x``): ``h`` the step,
``ΔW = W(t + h) - W(t)``, ``I10 = ∫_t^{t+h} (W_r - W_t) dr``.

References
----------
.. [KP92] P. E. Kloeden, E. Platen, *Numerical Solution of Stochastic
   Differential Equations*, Springer, 1992.
.. [R10] A. Rößler, "Runge–Kutta methods for the strong approximation of
   solutions of stochastic differential equations", SIAM J. Numer. Anal.
   48(3), 2010.
.. [RN17] C. Rackauckas, Q. Nie, "Adaptive methods for stochastic
   differential equations via natural embeddings and rejection sampling
   with memory", Discrete Contin. Dyn. Syst. B 22(7), 2017.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar, NamedTuple

import numpy as np


class Start(NamedTuple):
    """The start of a step: time, state ``(n, B)``, and ``f``, ``g`` there.

    ``t`` is a float when the columns share their steps, and ``(B,)`` when every
    column is on steps of its own (the adaptive loop); every method takes both.
    """

    t: float | np.ndarray
    x: np.ndarray
    f: np.ndarray
    g: np.ndarray


class Increment(NamedTuple):
    """The step: its length, its end, and the Brownian increments over it.

    ``t_next`` is on the Brownian grid; ``t + h`` may differ from it in the
    last bit. ``dw`` is ``ΔW`` and ``i10`` is ``I10``, each ``(n_noise, B)``.
    ``h`` and ``t_next`` are floats, or ``(B,)`` when every column has its own
    step (a column that does not step this time gets a step of no consequence).
    """

    h: float | np.ndarray
    t_next: float | np.ndarray
    dw: np.ndarray
    i10: np.ndarray


class Trial(NamedTuple):
    """What a step proposes.

    Attributes
    ----------
    x : ndarray
        The end point ``(n, B)``; the loop may overwrite stopped columns.
    probes : list of (t, x)
        The step's other evaluation points (stages), where a non-finite value
        may have arisen; the divergence guard looks there first.
    error : ndarray or None
        The embedded local error estimate ``(n, B)``, in adaptive runs.
    """

    x: np.ndarray
    probes: tuple | list = ()
    error: np.ndarray | None = None


class SDEModel:
    """The drift and diffusion of a compiled System, as the step classes see them.

    Parameters
    ----------
    system : System
        Compiled, already repeated for the paths (``repeat_batch``).
    batch : int
        The number of columns integrated at once.
    noisy : bool
        False integrates the deterministic part: ``g`` is zero.

    Attributes
    ----------
    noise_rows : ndarray
        The rows of ``x`` that carry noise; ``g`` has one row for each.
    noisy : bool
        Whether ``g`` is the system's diffusion (else zero).
    additive : bool
        The noise does not depend on the state.
    nfev : int
        Drift evaluations so far (:meth:`drift_diffusion` calls).
    """

    def __init__(self, system, batch: int, noisy: bool) -> None:
        self.noise_rows = system.noise_index
        self.noisy = noisy
        self.additive = system.is_additive
        self.nfev = 0
        self._n_noise = system.n_noise
        # One path with additive noise: the drift through the single-sample rhs
        # (generated code where there is some) and g without an evaluation pass.
        self._single = batch == 1 and (self.additive or not noisy)
        self._one = system.backend(batched=False).rhs if self._single else None
        self._batched = system.backend(batched=True) if noisy or not self._single else None

    def drift_diffusion(self, t, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``f(t, x)`` and ``g(t, x)``: one evaluation, counted in :attr:`nfev`.

        Parameters
        ----------
        t : float or ndarray
            The time, or ``(B,)`` times (one per column).
        x : ndarray
            ``(n, B)`` states.

        Returns
        -------
        f, g : ndarray
            ``(n, B)`` drift and ``(n_noise, B)`` diffusion (zero when not :attr:`noisy`).
        """
        self.nfev += 1
        if self._single:
            f = self._one(t if np.ndim(t) == 0 else float(t[0]), x[:, 0])[:, None]
            g = self._batched.additive_diffusion(t, x) if self.noisy else np.zeros((self._n_noise, 1))
            return f, g
        f, g = self._batched.drift_diffusion(t, x)
        return f, (g if self.noisy else np.zeros_like(g))

    def diffusion_at(self, t, x: np.ndarray, g_now: np.ndarray) -> np.ndarray:
        """Additive noise: ``g(t)`` without an evaluation pass (not counted in :attr:`nfev`).

        Parameters
        ----------
        t : float or ndarray
            The time, or ``(B,)`` times.
        x : ndarray
            ``(n, B)`` states (additive noise does not depend on them).
        g_now : ndarray
            Returned as it is when not :attr:`noisy`.

        Returns
        -------
        ndarray
            ``(n_noise, B)``.
        """
        return self._batched.additive_diffusion(t, x) if self.noisy else g_now


class SDEMethod(ABC):
    """One step of an SDE method; subclasses are the methods.

    Parameters
    ----------
    model : SDEModel
        Where the step evaluates ``f`` and ``g``.
    adaptive : bool
        Return the embedded error estimate with each step (only for a method
        with ``embedded = True``).

    Attributes
    ----------
    name : str
        What ``simulate(method=...)`` calls it.
    additive_only : bool
        The method needs noise that does not depend on the state.
    embedded : bool
        The method has an embedded error estimate: without ``dt`` it runs
        adaptive.
    """

    name: ClassVar[str] = ""
    additive_only: ClassVar[bool] = False
    embedded: ClassVar[bool] = False

    def __init__(self, model: SDEModel, *, adaptive: bool = False) -> None:
        self.model = model
        self.adaptive = adaptive

    @abstractmethod
    def step(self, start: Start, inc: Increment) -> Trial:
        """The end point of one step; every method defines it.

        Parameters
        ----------
        start : Start
            ``t``, ``x`` and ``f``, ``g`` there (do not write into them).
        inc : Increment
            ``h``, ``t_next``, ``ΔW`` and ``I10`` of the step.

        Returns
        -------
        Trial
            The end point, the step's other evaluation points and, when
            :attr:`adaptive`, the embedded error estimate.
        """


#: The SDE methods by name, in the order they were registered: ``simulate``
#: accepts every name in it.
SDE_METHODS: dict[str, type[SDEMethod]] = {}


def register(method: type[SDEMethod]) -> type[SDEMethod]:
    """Add ``method`` to :data:`SDE_METHODS` under its ``name``; use as a class decorator.

    Parameters
    ----------
    method : type
        A subclass of :class:`SDEMethod` with a ``name``.

    Returns
    -------
    type
        ``method`` itself.

    Raises
    ------
    TypeError
        ``method`` is not such a class.
    """
    if not (isinstance(method, type) and issubclass(method, SDEMethod) and method.name):
        raise TypeError(f"register: expected an SDEMethod subclass with a name, got {method!r}")
    SDE_METHODS[method.name] = method
    return method


@register
class EM(SDEMethod):
    """Euler–Maruyama, fixed step.

    .. math:: x_{k+1} = x_k + f h + g ΔW

    Strong order 1.0 for additive noise, 0.5 otherwise.

    Parameters
    ----------
    model, adaptive
        As for :class:`SDEMethod`.
    """

    name = "EM"

    def step(self, start: Start, inc: Increment) -> Trial:
        x_new = start.x + inc.h * start.f
        x_new[self.model.noise_rows] += start.g * inc.dw
        return Trial(x_new)


@register
class Milstein(EM):
    """Derivative-free Milstein for diagonal noise, fixed step.

    .. math::

        x_{k+1} = x_k + f h + g ΔW + (g(Υ) - g(x_k)) \\frac{ΔW^2 - h}{2 \\sqrt{h}},
        \\qquad Υ = x_k + f h + g \\sqrt{h}

    Strong order 1.0 ([KP92]_, eq. 11.1.5). For additive noise (or without
    noise) the correction is zero and the step is Euler–Maruyama's.

    Parameters
    ----------
    model, adaptive
        As for :class:`SDEMethod`.
    """

    name = "Milstein"

    def step(self, start: Start, inc: Increment) -> Trial:
        trial = super().step(start, inc)
        model = self.model
        if not model.noisy or model.additive:
            return trial
        t, x, f, g = start
        h, dw = inc.h, inc.dw
        root_h = np.sqrt(h)
        support = x + h * f
        support[model.noise_rows] += g * root_h
        _, g_support = model.drift_diffusion(t, support)
        trial.x[model.noise_rows] += (g_support - g) * (dw * dw - h) / (2.0 * root_h)
        return Trial(trial.x, [(t, support)])


@register
class SRA1(SDEMethod):
    """Rößler's stochastic Runge–Kutta method SRA1 for additive noise.

    With ``χ = I10 / h``, ``g_0 = g(t)``, ``g_1 = g(t + h)``:

    .. math::

        k_1 &= h f(t, x_k), \\qquad
        k_2 = h f\\big(t + \\tfrac34 h,\\; x_k + \\tfrac34 k_1 + \\tfrac32 χ g_1\\big),

        x_{k+1} &= x_k + \\tfrac13 k_1 + \\tfrac23 k_2 + χ (g_0 - g_1) + g_1 ΔW

    Strong order 1.5 ([R10]_). Its embedded Euler–Maruyama solution gives
    the local error estimate ``⅔ (k_2 - k_1) + χ (g_0 - g_1)`` (cf.
    [RN17]_): without ``dt`` the loop steps adaptively on it, retrying a
    rejected step shorter on the same Brownian path.

    Parameters
    ----------
    model, adaptive
        As for :class:`SDEMethod`.
    """

    name = "SRA1"
    additive_only = True
    embedded = True

    def step(self, start: Start, inc: Increment) -> Trial:
        model, rows = self.model, self.model.noise_rows
        t, x, f, g = start
        h = inc.h
        chi2 = inc.i10 / h
        g_b = model.diffusion_at(inc.t_next, x, g)
        k1 = h * f
        stage = x + 0.75 * k1
        stage[rows] += 1.5 * chi2 * g_b
        f2, _ = model.drift_diffusion(t + 0.75 * h, stage)
        k2 = h * f2
        correction = chi2 * (g - g_b)
        x_new = x + k1 / 3.0 + 2.0 * k2 / 3.0
        x_new[rows] += correction + inc.dw * g_b
        error = None
        if self.adaptive:
            error = (2.0 / 3.0) * (k2 - k1)
            error[rows] += correction
        return Trial(x_new, [(t + 0.75 * h, stage)], error)
