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


class SDEMethod:
    """One step of an SDE method; subclasses are the methods, each stating its step once.

    A step is at most one stage and an end point (Rößler's stochastic Runge–Kutta form, [R10]_):
    ``g_e`` the diffusion at the step's end (:attr:`end_diffusion`, additive noise; else ``g``),
    the stage ``Y = stage_drift(x, f, h)`` with ``stage_noise(Y, g, g_e, h, ΔW, I10)`` on the noise
    rows, ``f_s``, ``g_s`` at ``(t + stage_time h, Y)``, the end point ``end_drift(x, f, f_s, h)``
    with ``end_noise(·, g, g_e, g_s, h, ΔW, I10)`` on the noise rows, and the embedded error estimate
    ``error_drift``, ``error_noise`` likewise. Each formula is a static function of floats that
    uses only arithmetic and numpy's elementary functions: :meth:`step` applies it to arrays (numpy
    broadcasts it over rows and columns), and the compiled backend compiles it (a numba ``cfunc``)
    and calls it row by row, so one definition gives both, bit for bit (a method a user registers
    is compiled too). A noise row's formula gets the drift part's value first (``y``, ``e``) and
    adds to it, so the order of the additions is the method's own.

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
        The method has an embedded error estimate (``error_drift``, ``error_noise``): without
        ``dt`` it runs adaptive.
    stage_time : float or None
        ``c`` of the stage at ``t + c h``; None: the step has no stage.
    end_diffusion : bool
        The formulas use ``g_e``, the diffusion at the step's end (for additive noise: not an
        evaluation of the drift, and not counted in ``nfev``).
    """

    name: ClassVar[str] = ""
    additive_only: ClassVar[bool] = False
    embedded: ClassVar[bool] = False
    stage_time: ClassVar[float | None] = None
    end_diffusion: ClassVar[bool] = False
    stage_drift: ClassVar = None
    stage_noise: ClassVar = None
    end_drift: ClassVar = None
    end_noise: ClassVar = None
    error_drift: ClassVar = None
    error_noise: ClassVar = None

    def __init__(self, model: SDEModel, *, adaptive: bool = False) -> None:
        self.model = model
        self.adaptive = adaptive

    @classmethod
    def formulas(cls, noisy: bool, additive: bool) -> type[SDEMethod]:
        """The class whose formulas make the step for this noise (the method itself; Milstein's is
        Euler–Maruyama's without state-dependent noise).

        Parameters
        ----------
        noisy : bool
            The noise is on.
        additive : bool
            The noise does not depend on the state.

        Returns
        -------
        type
        """
        return cls

    def step(self, start: Start, inc: Increment) -> Trial:
        """The end point of one step, from the method's formulas (see the class docstring).

        Parameters
        ----------
        start : Start
            ``t``, ``x`` and ``f``, ``g`` there (not written into).
        inc : Increment
            ``h``, ``t_next``, ``ΔW`` and ``I10`` of the step.

        Returns
        -------
        Trial
            The end point, the step's stage (its other evaluation point) and, when
            :attr:`adaptive`, the embedded error estimate.
        """
        model = self.model
        form = self.formulas(model.noisy, model.additive)
        if form.end_drift is None or form.end_noise is None:
            raise TypeError(f"SDE method {self.name!r}: define end_drift and end_noise (or override step)")
        rows = model.noise_rows
        t, x, f, g = start
        h, dw, i10 = inc.h, inc.dw, inc.i10
        g_end = model.diffusion_at(inc.t_next, x, g) if form.end_diffusion else g
        f_stage, g_stage, probes = f, g, []
        if form.stage_time is not None:
            stage = _fresh(form.stage_drift(x, f, h), x)
            stage[rows] = form.stage_noise(stage[rows], g, g_end, h, dw, i10)
            t_stage = t + form.stage_time * h
            f_stage, g_stage = model.drift_diffusion(t_stage, stage)
            probes = [(t_stage, stage)]
        x_new = _fresh(form.end_drift(x, f, f_stage, h), x)
        x_new[rows] = form.end_noise(x_new[rows], g, g_end, g_stage, h, dw, i10)
        error = None
        if self.adaptive:
            error = _fresh(form.error_drift(x, f, f_stage, h), x)
            error[rows] = form.error_noise(error[rows], g, g_end, g_stage, h, dw, i10)
        return Trial(x_new, probes, error)


def _fresh(value, x: np.ndarray) -> np.ndarray:
    """A formula's value over every row as a new float array of ``x``'s shape (the step writes
    its noise rows into it; a formula may return ``x`` itself, or a scalar)."""
    if isinstance(value, np.ndarray) and value.shape == x.shape and value.dtype == np.float64 \
            and not np.may_share_memory(value, x):
        return value
    return np.array(np.broadcast_to(value, x.shape), dtype=float)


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

    @staticmethod
    def end_drift(x, f, f_stage, h):
        return x + h * f

    @staticmethod
    def end_noise(y, g, g_end, g_stage, h, dw, i10):
        return y + g * dw


@register
class Milstein(EM):
    """Derivative-free Milstein for diagonal noise, fixed step.

    .. math::

        x_{k+1} = x_k + f h + g ΔW + (g(Υ) - g(x_k)) \\frac{ΔW^2 - h}{2 \\sqrt{h}},
        \\qquad Υ = x_k + f h + g \\sqrt{h}

    Strong order 1.0 ([KP92]_, eq. 11.1.5). For additive noise (or without
    noise) the correction is zero and the step is Euler–Maruyama's (its
    formulas, without the stage).

    Parameters
    ----------
    model, adaptive
        As for :class:`SDEMethod`.
    """

    name = "Milstein"
    stage_time = 0.0

    @classmethod
    def formulas(cls, noisy: bool, additive: bool) -> type[SDEMethod]:
        return cls if noisy and not additive else EM

    @staticmethod
    def stage_drift(x, f, h):
        return x + h * f

    @staticmethod
    def stage_noise(y, g, g_end, h, dw, i10):
        return y + g * np.sqrt(h)

    @staticmethod
    def end_noise(y, g, g_end, g_stage, h, dw, i10):
        return y + g * dw + (g_stage - g) * (dw * dw - h) / (2.0 * np.sqrt(h))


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
    stage_time = 0.75
    end_diffusion = True

    @staticmethod
    def stage_drift(x, f, h):
        return x + 0.75 * (h * f)

    @staticmethod
    def stage_noise(y, g, g_end, h, dw, i10):
        return y + 1.5 * (i10 / h) * g_end

    @staticmethod
    def end_drift(x, f, f_stage, h):
        return x + (h * f) / 3.0 + 2.0 * (h * f_stage) / 3.0

    @staticmethod
    def end_noise(y, g, g_end, g_stage, h, dw, i10):
        return y + ((i10 / h) * (g - g_end) + dw * g_end)

    @staticmethod
    def error_drift(x, f, f_stage, h):
        return (2.0 / 3.0) * (h * f_stage - h * f)

    @staticmethod
    def error_noise(e, g, g_end, g_stage, h, dw, i10):
        return e + (i10 / h) * (g - g_end)
