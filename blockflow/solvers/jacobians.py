"""What the implicit methods (BDF, Radau, LSODA) are told about the Jacobian.

* Every block traces (:attr:`~blockflow.runtime.system.System.jacobian_kind`):
  ``jac=`` the exact Jacobian from the graph
  (:mod:`~blockflow.runtime.jacobian`), as a constant matrix when it does
  not depend on ``(t, x)`` (every block affine), else as a function of
  ``(t, y)``; sparse (``scipy.sparse.csc_matrix``) above
  :data:`~blockflow.runtime.jacobian.DENSE_UP_TO` states for BDF and Radau,
  dense for LSODA (whose Fortran code takes dense matrices only; a
  non-constant one only above that size: below it LSODA's own
  differences are cheaper than the assembly). A batch
  of B variants integrated as one ODE gets the block-diagonal Jacobian of
  its ``n * B`` states.
* Otherwise (some block does not trace, or a hybrid batch, whose columns
  stop on their own): BDF and Radau get ``jac_sparsity=`` the structural pattern
  (``kron(pattern, I_B)`` for a batch) and difference the right-hand side
  themselves; a diagram that is linear throughout keeps the fused plan's
  constant matrix; LSODA gets nothing and differences its dense Jacobian.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

#: The methods that take a Jacobian.
WITH_JACOBIAN = ("BDF", "Radau", "LSODA")


def jacobian_options(system, method: str, batch: int = 0, *, cont: np.ndarray | None = None,
                     full: Callable | None = None, held: Callable | None = None, left=None) -> dict:
    """The ``jac`` / ``jac_sparsity`` options of ``method`` for ``system``.

    Parameters
    ----------
    system : System
        The compiled system.
    method : str
        A ``solve_ivp`` method; others get ``{}``.
    batch : int
        The number of variants integrated as one ODE (0: one run).
    cont : ndarray, optional
        The continuous states the solver integrates (a hybrid run), all when None.
    full : callable, optional
        ``full(y)``: the whole state from the integrated part ``y`` (with ``cont``).
    held : callable, optional
        ``held()``: the held outputs of sampled blocks now (a hybrid run with sample times).
    left : (float, float), optional
        ``(t_b, t_left)``: a hybrid segment ending at ``t_b``, whose blocks are seen at
        ``t_left`` (just before) when the solver asks at ``t_b`` or past it.

    Returns
    -------
    dict
        The options to pass to the solver.
    """
    if method not in WITH_JACOBIAN:
        return {}
    from ..runtime.jacobian import DENSE_UP_TO

    n = (system.n_states if cont is None else cont.size) * max(batch, 1)
    kind = system.jacobian_kind
    # A hybrid batch stops columns on their own (their derivative is then zero): it keeps the pattern.
    # LSODA calls jac= at every Jacobian update of its nonstiff-to-stiff switching; for a small system an
    # exact Jacobian assembled in Python costs more than LSODA's own n differences of a cheap rhs (MRAC S3:
    # 679 ms against 143 ms in the benchmarks), so it gets a callable only where differencing is dear.
    small_lsoda = method == "LSODA" and kind == "exact" and n <= DENSE_UP_TO
    if kind != "differences" and not (batch and cont is not None) and not small_lsoda:
        sparse = method != "LSODA" and n > DENSE_UP_TO
        jac = _exact(system, cont, full, held, left, sparse, batch)
        if kind == "constant":
            matrix = jac(0.0 if left is None else left[1], None)
            return {"jac": (lambda t, y: matrix) if method == "LSODA" else matrix}
        return {"jac": jac}
    if method == "LSODA":
        return {}
    linear = system.linear_jacobian() if cont is None else None
    if linear is not None and not batch:
        return {"jac": linear}          # a linear diagram: the fused plan's constant matrix
    pattern = system.jacobian_sparsity()
    if cont is not None:
        pattern = pattern[cont][:, cont]
    return {"jac_sparsity": sp.kron(pattern, sp.identity(batch), format="csc") if batch else sp.csc_matrix(pattern)}


def _exact(system, cont, full, held, left, sparse: bool, batch: int):
    """``jac(t, y)``: the exact Jacobian of the integrated states (``y=None``: anywhere, for a constant
    one); a batch's ``y`` is the ``n * B`` states, element ``i * B + b``."""
    shape = (system.n_states, batch) if batch else (system.n_states,)

    def jac(t, y):
        if left is not None and t >= left[0]:
            t = left[1]
        x = np.zeros(shape) if y is None else (y.reshape(shape) if full is None else full(y))
        J = system.jacobian(t, x, held=None if held is None else held(), sparse=True)
        if cont is not None:
            J = J[cont][:, cont]
        J = J.tocsc()
        if not np.all(np.isfinite(J.data)):
            J = _finite(J, system, t, x, cont is None and not batch)
        return J if sparse else J.toarray()
    return jac


def _finite(J: sp.csc_matrix, system, t, x, differences: bool) -> sp.csc_matrix:
    """``J`` with its entries that are not finite (a derivative that is infinite where it is taken,
    ``sqrt`` at 0) replaced: by forward differences of the right-hand side for a plain run, else by 0
    (a Newton matrix needs finite entries; an approximate one still converges, in more iterations)."""
    J = J.tolil()
    rows, cols = np.nonzero(~np.isfinite(J.toarray()))
    if differences:
        f0 = system.rhs(t, x)
        for j in np.unique(cols):
            h = np.sqrt(np.finfo(float).eps) * max(1.0, abs(x[j]))
            xh = x.copy()
            xh[j] += h
            column = (system.rhs(t, xh) - f0) / (xh[j] - x[j])
            for i in rows[cols == j]:
                J[i, j] = column[i] if np.isfinite(column[i]) else 0.0
    else:
        for i, j in zip(rows, cols, strict=True):
            J[i, j] = 0.0
    return J.tocsc()
