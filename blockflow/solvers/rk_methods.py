"""Explicit Runge–Kutta methods as data: a tableau, an error estimator and a dense-output rule.

Each method is written once, as an :class:`ExplicitRK`; the compiled loop
(:mod:`blockflow.compiled.kernels.rk`) reads its tables and serves every
method with one stage loop, one error norm and one dense output. The
coefficients are scipy's own (``scipy.integrate._ivp.rk``), read at import,
so a compiled run takes the steps of ``solve_ivp`` with the same method.

Two error estimators and two dense-output rules cover scipy's methods:

* ``error="embedded"``: ``err = h K^T E`` and the RMS norm of
  ``err / scale`` (RK23, RK45);
* ``error="dop853"``: the 5th-order estimate corrected by the 3rd-order one
  (``E5 = E``, ``E3``), as ``DOP853._estimate_error_norm``;
* ``dense="polynomial"``: ``y(t) = y_old + h Q [x, x^2, ...]`` with
  ``Q = K^T P`` and ``x = (t - t_old) / h`` (RK23's cubic Hermite, RK45's quartic);
* ``dense="dop853"``: three extra stages (``A_extra``, ``c_extra``), then
  scipy's ``Dop853DenseOutput`` polynomial with ``F3..F6 = h D K``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate._ivp import rk as _scipy_rk

from ..errors import ParameterError

__all__ = ["ALIASES", "RK_METHODS", "ExplicitRK", "rk_method"]

#: The error estimators and dense-output rules the compiled loop implements.
ERRORS = ("embedded", "dop853")
DENSE_RULES = ("polynomial", "dop853")


@dataclass(frozen=True, eq=False)
class ExplicitRK:
    """One explicit Runge–Kutta pair with its error estimator and dense output.

    Attributes
    ----------
    name : str
        The method's name (``simulate``'s ``method=``).
    order, error_order : int
        The order of the step and of the error estimator (the step-size
        exponent is ``-1 / (error_order + 1)``).
    A : ndarray
        ``(s, s)`` stage weights, strictly lower triangular.
    b : ndarray
        ``(s,)`` solution weights.
    c : ndarray
        ``(s,)`` stage times (``c[0] = 0``).
    E : ndarray
        ``(s + 1,)`` error weights over the stages and ``f(t + h, y_new)``
        (DOP853: the 5th-order estimator ``E5``).
    error : str
        ``"embedded"`` or ``"dop853"`` (see the module docstring).
    dense : str
        ``"polynomial"`` or ``"dop853"``.
    P : ndarray or None
        ``(s + 1, d)`` the dense output's coefficients (``dense="polynomial"``).
    E3 : ndarray or None
        ``(s + 1,)`` DOP853's 3rd-order error weights.
    A_extra, c_extra, D : ndarray or None
        DOP853's extra stages ``(3, s + 4)``, their times ``(3,)`` and the
        dense output's ``D`` ``(4, s + 4)``.
    """

    name: str
    order: int
    error_order: int
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    E: np.ndarray
    error: str = "embedded"
    dense: str = "polynomial"
    P: np.ndarray | None = None
    E3: np.ndarray | None = None
    A_extra: np.ndarray | None = None
    c_extra: np.ndarray | None = None
    D: np.ndarray | None = None

    def __post_init__(self) -> None:
        s = self.n_stages
        if self.A.shape != (s, s) or self.c.shape != (s,) or self.E.shape != (s + 1,):
            raise ParameterError(f"ExplicitRK {self.name!r}: A {self.A.shape}, b {self.b.shape}, c {self.c.shape}, "
                                 f"E {self.E.shape} do not fit {s} stages (expected A ({s}, {s}), c ({s},), "
                                 f"E ({s + 1},))", name="tableau", value=self.name)
        if np.any(np.triu(self.A) != 0):
            raise ParameterError(f"ExplicitRK {self.name!r}: A has entries on or above its diagonal; an explicit "
                                 "method's stage weights are strictly lower triangular", name="A", value=self.name)
        if self.error not in ERRORS or self.dense not in DENSE_RULES:
            raise ParameterError(f"ExplicitRK {self.name!r}: error={self.error!r}, dense={self.dense!r}; expected "
                                 f"error in {ERRORS} and dense in {DENSE_RULES}", name="error", value=self.error)
        need = {"polynomial": ("P",), "dop853": ("A_extra", "c_extra", "D")}[self.dense]
        need += ("E3",) if self.error == "dop853" else ()
        missing = [name for name in need if getattr(self, name) is None]
        if missing:
            raise ParameterError(f"ExplicitRK {self.name!r}: error={self.error!r} and dense={self.dense!r} need "
                                 f"{missing}", name="tableau", value=self.name)

    @property
    def n_stages(self) -> int:
        """The stages of one step attempt (``f(t + h, y_new)`` not counted)."""
        return int(self.b.size)

    @property
    def n_extra(self) -> int:
        """The stages the dense output adds (DOP853: 3)."""
        return 0 if self.A_extra is None else int(self.A_extra.shape[0])


def _float(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def _square(A, s: int) -> np.ndarray:
    """``A`` as ``(s, s)``, the columns scipy leaves out (RK45's last, always zero) filled with zeros."""
    out = np.zeros((s, s))
    out[:, :A.shape[1]] = A
    return out


def _from_scipy(cls, *, dop853: bool = False) -> ExplicitRK:
    """The :class:`ExplicitRK` of scipy's solver class ``cls`` (its coefficients exactly)."""
    s = int(cls.n_stages)
    common = dict(name=cls.__name__, order=int(cls.order), error_order=int(cls.error_estimator_order),
                  A=_square(_float(cls.A), s), b=_float(cls.B), c=_float(cls.C))
    if not dop853:
        return ExplicitRK(E=_float(cls.E), P=_float(cls.P), **common)
    return ExplicitRK(E=_float(cls.E5), E3=_float(cls.E3), error="dop853", dense="dop853",
                      A_extra=_float(cls.A_EXTRA), c_extra=_float(cls.C_EXTRA), D=_float(cls.D), **common)


#: The explicit methods the compiled loop runs, by name.
RK_METHODS: dict[str, ExplicitRK] = {
    "RK23": _from_scipy(_scipy_rk.RK23),
    "RK45": _from_scipy(_scipy_rk.RK45),
    "DOP853": _from_scipy(_scipy_rk.DOP853, dop853=True),
}
#: Other names of registered methods (the Fortran codes' names, served by the same tableaux).
ALIASES = {"dopri5": "RK45", "dop853": "DOP853"}


def rk_method(name: str) -> ExplicitRK:
    """The registered method ``name`` (an alias such as ``"dopri5"`` gives its method).

    Parameters
    ----------
    name : str
        A key of :data:`RK_METHODS` or :data:`ALIASES`.

    Returns
    -------
    ExplicitRK

    Raises
    ------
    ParameterError
        ``name`` is not a registered explicit method.
    """
    found = RK_METHODS.get(ALIASES.get(name, name))
    if found is None:
        raise ParameterError(f"rk_method: {name!r} is not an explicit Runge–Kutta method of blockflow; "
                             f"expected one of {sorted(RK_METHODS) + sorted(ALIASES)}", name="method", value=name)
    return found
