"""Linear time-invariant blocks: StateSpace, TransferFunction, Integrator."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import control
import numpy as np
import scipy.linalg

from blockflow import Block, ParameterError

from ._util import check_count, check_initial, finite_array, fmt, matvec, real_array


def _continuous(owner: str, name: str, sys: control.LTI) -> None:
    if sys.isdtime(strict=True):
        raise ParameterError(
            f"{owner}: got a discrete-time {type(sys).__name__} (dt={sys.dt!r}), "
            "expected a continuous-time system (dt=0)",
            name=name, value=sys, block=owner,
        )


def _matrix(owner: str, name: str, value: Any, vector_as: str) -> np.ndarray:
    """A finite 2-D float matrix; a scalar is 1x1, a 1-D array a column or a row."""
    arr = finite_array(owner, name, value, "a real matrix")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1) if vector_as == "column" else arr.reshape(1, -1)
    if arr.ndim != 2:
        raise ParameterError(f"{owner} parameter {name!r}: got shape {arr.shape}, expected a 2-D matrix",
                             name=name, value=value, block=owner)
    return arr


def _unpack_state_space(owner: str, sys: control.LTI, B: Any, C: Any, D: Any) -> tuple:
    """The matrices of a continuous-time ``control.StateSpace`` given as ``A`` (and no B, C, D)."""
    if not isinstance(sys, control.StateSpace):
        raise ParameterError(
            f"{owner}: got a {type(sys).__name__}, expected a control.StateSpace "
            "(use the TransferFunction block, or convert with control.ss)",
            name="A", value=sys, block=owner,
        )
    extra = next((name for name, v in (("B", B), ("C", C), ("D", D)) if v is not None), None)
    if extra is not None:
        raise ParameterError(
            f"{owner}: give either a control.StateSpace or matrices A, B, C, D, not both",
            name=extra, value={"B": B, "C": C, "D": D}[extra], block=owner,
        )
    _continuous(owner, "A", sys)
    return sys.A, sys.B, sys.C, sys.D


def _shape_error(owner: str, name: str, shape: tuple, expected: str, given: Any) -> ParameterError:
    return ParameterError(f"{owner} parameter {name!r}: got shape {shape}, expected {expected}",
                          name=name, value=given, block=owner)


def _state_space_matrices(owner: str, A: Any, B: Any, C: Any, D: Any) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` as float matrices of consistent shapes ``(n, n), (n, m), (p, n), (p, m)``.

    ``D`` None is zero; a 1-D ``B`` is a column and a 1-D ``A``, ``C`` or ``D`` a row.
    """
    given = {"A": A, "B": B, "C": C, "D": D}
    A = _matrix(owner, "A", A, "row")
    for name, value in (("B", B), ("C", C)):
        if value is None:
            raise ParameterError(
                f"{owner} parameter {name!r}: is required with matrix A (or pass a control.StateSpace)",
                name=name, value=None, block=owner,
            )
    B = _matrix(owner, "B", B, "column")
    C = _matrix(owner, "C", C, "row")
    n = A.shape[0]
    if A.shape != (n, n):
        raise _shape_error(owner, "A", A.shape, "a square (n, n) matrix", given["A"])
    if B.shape[0] != n or B.shape[1] == 0:
        raise _shape_error(owner, "B", B.shape, f"shape ({n}, m) with m >= 1", given["B"])
    if C.shape[1] != n or C.shape[0] == 0:
        raise _shape_error(owner, "C", C.shape, f"shape (p, {n}) with p >= 1", given["C"])
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else _matrix(owner, "D", D, "row")
    if D.shape != (p, m):
        raise _shape_error(owner, "D", D.shape, f"shape ({p}, {m})", given["D"])
    return A, B, C, D


class StateSpace(Block):
    """Linear state-space system.

    ``x' = A x + B u``,  ``y = C x + D u``.

    Give the four matrices, or one continuous-time ``control.StateSpace`` as
    the first argument. A 1-D ``B`` is a column and a 1-D ``C`` or ``D`` a
    row; ``D`` defaults to zero. With ``n = 0`` states (``A`` of shape (0, 0))
    the block is the static gain ``y = D u``.

    Ports
    -----
    u : input, width m
    y : output, width p; depends on ``u`` only when D is not all zero
        (``depends_on=()`` otherwise)

    States
    ------
    x : n states, labels ``x[0] ... x[n-1]``; none when n = 0

    Parameters
    ----------
    A, B, C : (n, n), (n, m), (p, n) arrays; declared only when n > 0
    D : (p, m) array; declared only when not all zero
    x0 : initial state, scalar or (n,) (a constructor argument, not a parameter)
    """

    def __init__(self, A: Any, B: Any = None, C: Any = None, D: Any = None, x0: Any = 0.0) -> None:
        super().__init__()
        owner = type(self).__name__
        if isinstance(A, control.LTI):
            A, B, C, D = _unpack_state_space(owner, A, B, C, D)
        A, B, C, D = _state_space_matrices(owner, A, B, C, D)
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        x0 = check_initial(owner, "x0", x0, n)
        self._feedthrough = bool(np.any(D))
        self._shape = (n, m, p)

        self.add_input("u", m)
        self.add_output("y", p, depends_on=("u",) if self._feedthrough else ())
        if n:
            self.add_state("x", n, initial=x0)
            self.add_param("A", A)
            self.add_param("B", B)
            self.add_param("C", C)
        if self._feedthrough:
            self.add_param("D", D)

    def output(self, t, x, u, p):
        if self._shape[0]:
            y = matvec(p["C"], x)
        else:
            y = np.zeros((self._shape[2], *x.shape[1:]))
        if self._feedthrough:
            y = y + matvec(p["D"], u["u"])
        return {"y": y}

    def deriv(self, t, x, u, p):
        if not self._shape[0]:
            return np.zeros_like(x)
        return matvec(p["A"], x) + matvec(p["B"], u["u"])

    def to_control(self) -> control.StateSpace:
        """The ``control.StateSpace`` with the default parameter values."""
        n, m, p = self._shape
        prm = self.param_values()
        return control.ss(
            prm.get("A", np.zeros((n, n))),
            prm.get("B", np.zeros((n, m))),
            prm.get("C", np.zeros((p, n))),
            prm.get("D", np.zeros((p, m))),
        )

    def describe(self) -> str:
        n, m, p = self._shape
        eq = "y = Cx + Du" if self._feedthrough else "y = Cx"
        if not n:
            return f"y = Du, D={fmt(self.param_values()['D'])}" if self._feedthrough else "y = 0"
        return f"x' = Ax + Bu, {eq} (n={n}, m={m}, p={p})"


#: What TransferFunction accepts, for its messages.
_TF_ACCEPTS = ("coefficient lists num and den, highest power first, e.g. TransferFunction([1], [1, 1]) "
               "for 1/(s + 1), or one SISO continuous-time control.TransferFunction such as "
               "control.tf([1], [1, 1])")


def _coefficients(owner: str, name: str, value: Any) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise ParameterError(
            f"{owner} parameter {name!r}: got the string {value!r}; text is not parsed, expected {_TF_ACCEPTS}",
            name=name, value=value, block=owner,
        )
    arr = np.atleast_1d(finite_array(owner, name, value, "a list of real coefficients, highest power first"))
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(
            f"{owner} parameter {name!r}: got shape {arr.shape}, expected a non-empty 1-D list of "
            "coefficients, highest power first",
            name=name, value=value, block=owner,
        )
    return arr


def _poly(c: np.ndarray) -> str:
    """A polynomial in s, highest power first: [1, -2, 3] -> 's^2 - 2 s + 3'."""
    text = ""
    n = len(c) - 1
    for i, a in enumerate(c):
        if a == 0:
            continue
        k = n - i
        power = "" if k == 0 else ("s" if k == 1 else f"s^{k}")
        coef = "" if (abs(a) == 1 and k > 0) else f"{abs(a):g}"
        term = f"{coef} {power}".strip()
        if text:
            text += f" {'-' if a < 0 else '+'} {term}"
        else:
            text = ("-" if a < 0 else "") + term
    return text or "0"


def _group(c: np.ndarray) -> str:
    text = _poly(c)
    return f"({text})" if np.count_nonzero(c) > 1 else text


def _scaling(den: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The diagonal of S for the observable canonical form ``A`` of the monic
    ``den`` (see :class:`TransferFunction`): powers of two, first entry 1."""
    n = den.size - 1
    if n < 2:
        return np.ones(n)
    a = np.abs(den[1:])
    if a[-1] > 0:
        omega = a[-1] ** (1.0 / n)
    else:
        rates = [a[k - 1] ** (1.0 / k) for k in range(1, n + 1) if a[k - 1] > 0]
        omega = max(rates, default=1.0)
    with np.errstate(all="ignore"):
        scaling = 2.0 ** np.round(np.arange(n) * np.log2(omega))
        scaled = A * scaling[np.newaxis, :] / scaling[:, np.newaxis]
        if np.all(np.isfinite(scaled)):
            _, (balance, _) = scipy.linalg.matrix_balance(scaled, permute=False, separate=True)
            scaling = scaling * balance
        scaling = 2.0 ** np.round(np.log2(scaling / scaling[0]))    # exact powers of two
        scaled = A * scaling[np.newaxis, :] / scaling[:, np.newaxis]
    if not (np.all(np.isfinite(scaling)) and np.all(scaling > 0) and np.all(np.isfinite(scaled))):
        return np.ones(n)   # coefficients so extreme that scaling would overflow: leave them
    return scaling


def _unpack_transfer_function(owner: str, sys: control.LTI, den: Any) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients of a SISO continuous-time ``control.TransferFunction`` given as ``num``."""
    if not isinstance(sys, control.TransferFunction):
        raise ParameterError(
            f"{owner}: got a {type(sys).__name__}, expected a control.TransferFunction or "
            "coefficient lists (use the StateSpace block for state-space models)",
            name="num", value=sys, block=owner,
        )
    if den is not None:
        raise ParameterError(
            f"{owner}: give either a control.TransferFunction or num and den, not both",
            name="den", value=den, block=owner,
        )
    if (sys.ninputs, sys.noutputs) != (1, 1):
        raise ParameterError(
            f"{owner}: got a MIMO transfer function ({sys.noutputs} outputs, {sys.ninputs} inputs), "
            "expected SISO; use the StateSpace block for MIMO systems",
            name="num", value=sys, block=owner,
        )
    _continuous(owner, "num", sys)
    return sys.num[0][0], sys.den[0][0]


def _normalised(owner: str, num: Any, den: Any) -> tuple[np.ndarray, np.ndarray]:
    """``num`` and ``den`` checked and divided by ``den[0]`` (monic), leading zeros of ``num`` removed."""
    given_num, given_den = num, den
    num = _coefficients(owner, "num", num)
    if den is None:
        raise ParameterError(f"{owner} parameter 'den': is required with coefficient list num; "
                             f"expected {_TF_ACCEPTS}", name="den", value=None, block=owner)
    den = _coefficients(owner, "den", den)
    if den[0] == 0:
        raise ParameterError(
            f"{owner} parameter 'den': got {fmt(den)}, expected a nonzero leading coefficient den[0] "
            "(highest power first; drop leading zeros)",
            name="den", value=given_den, block=owner,
        )
    num = np.trim_zeros(num, "f")
    if num.size == 0:
        num = np.zeros(1)
    if num.size > den.size:
        raise ParameterError(
            f"{owner} parameter 'num': got degree {num.size - 1} over denominator degree "
            f"{den.size - 1}, expected a proper transfer function (deg num <= deg den)",
            name="num", value=given_num, block=owner,
        )
    return num / den[0], den / den[0]


def _scaled_realisation(num: np.ndarray, den: np.ndarray) -> tuple:
    """``(A, B, C, d, scaling)``: the scaled observable-canonical realisation of the monic ``num/den``."""
    n = den.size - 1
    padded = np.concatenate([np.zeros(n + 1 - num.size), num])
    d = padded[0]
    b = (padded - d * den)[1:]
    A = np.eye(n, k=1)
    A[:, :1] = -den[1:, np.newaxis]
    scaling = _scaling(den, A)
    A = A * scaling[np.newaxis, :] / scaling[:, np.newaxis]
    return A, (b / scaling).reshape(n, 1), np.eye(1, n), d, scaling


#: The parameters of TransferFunction's realisation and its coefficients: two descriptions of one
#: system, kept consistent by TransferFunction.derived_params.
_REALISATION = ("A", "B", "C", "D")
_COEFFICIENTS = ("num", "den")


def _lifted(value: np.ndarray, base_ndim: int, batched: bool) -> np.ndarray:
    """``value`` with a trailing batch axis (of length 1 when it has none) in a batched computation."""
    return value[..., np.newaxis] if batched and value.ndim == base_ndim else value


def _charpoly(M: np.ndarray) -> np.ndarray:
    """The characteristic polynomial ``det(sI - M)``, highest power first, of ``M`` (n, n) or (n, n, B):
    coefficients (n + 1,) or (n + 1, B), from the eigenvalues (as ``np.poly``), vectorised over B."""
    n = M.shape[0]
    roots = np.linalg.eigvals(np.moveaxis(M, (0, 1), (-2, -1)))      # (n,) or (B, n)
    c = np.ones((1, *roots.shape[:-1]), dtype=complex)
    for k in range(n):                                                   # c(s) <- c(s) (s - r_k)
        c = np.concatenate([c, np.zeros_like(c[:1])]) - roots[..., k] * np.concatenate([np.zeros_like(c[:1]), c])
    return c.real   # complex roots come in conjugate pairs: the imaginary parts are rounding


def _variants(mask: np.ndarray) -> str:
    """Where ``mask`` (a scalar, or one flag per batch column) is true, for a message."""
    if mask.ndim == 0:
        return ""
    cols = np.flatnonzero(mask)
    shown = ", ".join(map(str, cols[:8])) + (", ..." if cols.size > 8 else "")
    return f" in batch column(s) {shown}"


class TransferFunction(StateSpace):
    """SISO transfer function ``num(s)/den(s)``, realised in scaled observable canonical form.

    With ``den`` made monic, ``s^n + a1 s^(n-1) + ... + an``, and
    ``num = d den + (b1 s^(n-1) + ... + bn)``, the observable canonical form
    is ::

        w' = A_o w + B_o u,   y = w[0] + d u
        A_o = [[-a1, 1, 0, ..., 0],
               [-a2, 0, 1, ..., 0],
               ...
               [-an, 0, 0, ..., 0]],   B_o = [b1, ..., bn]^T,   C_o = [1, 0, ..., 0]

    Its states grow like ``omega^k`` for a bandwidth ``omega`` (``w[k]`` holds
    sums of ``a_i y^(k-i)``), so a filter at 10^4 rad/s has states near 10^28
    for an output of 1. The block's states are therefore the scaled
    coordinates ``x = S^-1 w``, ``S = diag(s_0, ..., s_{n-1})``::

        x' = A x + B u,   y = x[0] + d u
        A[i, j] = A_o[i, j] s_j / s_i,   B[i] = b_(i+1) / s_i,   C = [1, 0, ..., 0],   D = d

    that is ``A[i, 0] = -a_(i+1) / s_i`` and ``A[i, i+1] = s_(i+1) / s_i``.
    Every ``s_k`` is a power of two, so the scaling is exact in floating point
    and the transfer function is exactly the same. ``s_0 = 1``: for a strictly
    proper transfer function the first state is still the output. ``S`` is
    chosen so that the entries of ``A`` are balanced (states of the size of
    the output):

    1. ``s_k = 2^round(k log2(omega))`` with ``omega = |an|^(1/n)`` (the
       geometric mean of the pole magnitudes), or, when ``an = 0``, the
       largest ``|ak|^(1/k)``;
    2. then the matrix so scaled is balanced (``scipy.linalg.matrix_balance``
       without permutation: LAPACK's radix-2 balancing, which equalises the
       norms of each row and column) and the product of both scalings is
       divided by its first entry.

    The truth plant ``458/(s^3 + 31 s^2 + 259 s + 229)``, for example, gets
    ``S = diag(1, 16, 64)``::

        A = [[-31,       16, 0],
             [-259/16,    0, 4],
             [-229/64,    0, 0]],   B = [0, 0, 458/64]^T

    ``scaling`` holds the diagonal of ``S`` (``w = scaling * x``). A constant
    (``n = 0``) is the static gain ``y = d u``; with ``n = 1`` there is
    nothing to scale (``S = [1]``).

    ``num`` and ``den`` are coefficient lists, highest power first, or ``num``
    is a SISO continuous-time ``control.TransferFunction`` (and ``den`` is
    left out). For MIMO systems use :class:`StateSpace`.

    The block's parameters (``params={"plant.den": ...}`` at simulate time)
    describe the system twice, and an override of one description sets the
    other (:meth:`derived_params`). Both in one call are taken as given when
    they agree (a system's own ``params`` passed back, or sliced by batch
    column: their realisations in the coordinates below equal to ``1e-8``
    of their largest entry) and refused with a ``ParameterError`` otherwise:

    * ``num``, ``den``: the coefficients, highest power first, each of
      ``n + 1``: ``den`` as normalised (monic), ``num`` padded with leading
      zeros (``[0, 0, 0, 458]`` for the truth plant above). An override
      keeps the degree: ``den`` is ``(n + 1,)``, or ``(n + 1, B)`` for a
      batch, with ``den[0] != 0`` in every variant (not necessarily 1);
      ``num`` is ``(n + 1,)`` or ``(n + 1, B)``, and fewer coefficients
      are padded with leading zeros where that cannot be misread as a
      sweep of a scalar: one number (``params={"plant.num": 916}``) and
      ``(k, B)`` with ``k <= n + 1`` (a gain sweep: ``(1, B)``). A block
      built strictly proper has no D path (``y`` does not depend on ``u``),
      so its ``num[0]`` stays 0. Every variant ``j`` gets the realisation
      of ``num/den`` in the block's coordinates::

          a = den[1:] / den[0],   c = num / den[0],   d = c[0],   b = c[1:] - d a
          A[i, 0] = -a_(i+1) / s_i,   A[i, i+1] = s_(i+1) / s_i,   B[i] = b_(i+1) / s_i,
          C = [1, 0, ..., 0],   D = [[d]]

      ``S`` is the block's own, chosen at construction for its ``den``, so
      ``x0`` and the states keep their meaning (``w = S x``) in every
      variant; a block built with a variant's coefficients may choose
      another ``S`` (the same transfer function and output ``y = x[0]``,
      other coordinates for ``x[1:]``). A den far from the block's leaves
      its states less well balanced.
    * ``A``, ``B``, ``C`` (n > 0 only) and ``D = [[d]]`` (only when d != 0
      at construction): the matrices of the realisation. Override them
      and ``num``, ``den`` follow (``den`` monic)::

          den = det(sI - A),   num = det(sI - A + B C) - den + d den

      read off exactly while ``A`` and ``C`` keep the form above (only
      ``A[:, 0]``, ``B`` and ``D`` changed), from the eigenvalues otherwise
      (to rounding). A later ``num`` or ``den`` override then realises the
      transfer function in the form above again.

    Ports
    -----
    u : input, width 1
    y : output, width 1; ``depends_on=()`` if strictly proper, ``("u",)`` if d != 0

    States
    ------
    x : n = deg(den) states, the scaled coordinates above; ``x[0]`` is y when
        strictly proper

    Parameters
    ----------
    num : coefficient list, highest power first, or a SISO continuous-time
        ``control.TransferFunction`` (constructor argument); also a
        parameter, (n + 1,), beside A, B, C, D (see above)
    den : coefficient list, highest power first; left out with a
        ``control.TransferFunction`` (constructor argument); also a
        parameter, (n + 1,), monic by default (see above)
    x0 : initial state in the scaled coordinates, scalar or (n,) (constructor argument)

    Attributes
    ----------
    num, den : the normalised coefficients the block was built with (den monic, leading zeros of num
        removed); ``params`` holds the values of a run
    scaling : the diagonal of ``S``, powers of two, ``scaling[0] = 1`` (shape (n,))
    """

    def __init__(self, num: Any, den: Any = None, x0: Any = 0.0) -> None:
        owner = type(self).__name__
        if isinstance(num, control.LTI):
            num, den = _unpack_transfer_function(owner, num, den)
        num, den = _normalised(owner, num, den)
        self.num = num
        self.den = den
        self.num.setflags(write=False)
        self.den.setflags(write=False)
        A, B, C, d, scaling = _scaled_realisation(self.num, self.den)
        self.scaling = scaling
        self.scaling.setflags(write=False)
        super().__init__(A, B, C, [[d]], x0=x0)
        self.add_param("num", np.concatenate([np.zeros(den.size - num.size), num]))
        self.add_param("den", den)

    # -- the coefficients as parameters ----------------------------------------------------
    def check_param_value(self, name: str, value: Any, *, batch: bool = False) -> np.ndarray:
        """Validate an override; ``num`` and ``den`` by the rules of the class docstring.

        ``den``: ``(n + 1,)``, or ``(n + 1, B)`` for a batch, with ``den[0] != 0``
        in every variant. ``num``: ``(n + 1,)`` or ``(n + 1, B)``, with
        ``num[0] = 0`` in every variant when the block was built strictly
        proper; fewer coefficients are padded with leading zeros where that
        cannot be misread as a sweep of a scalar: one number (a constant
        numerator) and ``(k, B)`` with ``k <= n + 1``. Other parameters:
        :meth:`Block.check_param_value`.

        Parameters
        ----------
        name : str
            A declared parameter.
        value : float or array_like
            The override.
        batch : bool
            Accept one trailing batch axis.

        Returns
        -------
        ndarray
            The value, read-only; ``num`` padded to ``n + 1`` rows.

        Raises
        ------
        ParameterError
            If there is no such parameter or the value breaks a rule.
        """
        if name not in _COEFFICIENTS:
            return super().check_param_value(name, value, batch=batch)
        owner, n = type(self).__name__, self._shape[0]
        where, attrs = f"{owner} parameter {name!r}", {"name": name, "value": value, "block": owner}
        arr = real_array(value, owner=owner, name=name, finite=False,
                         expected="a list of real coefficients, highest power first")
        if name == "num" and arr.size == 1 and arr.ndim <= 1:
            arr = arr.reshape(1)                        # one number: a constant numerator
        fits = 1 <= arr.ndim <= (2 if batch else 1) and 0 not in arr.shape
        if fits:
            rows = arr.shape[0]
            fits = rows == n + 1 if name == "den" or (arr.ndim == 1 and rows > 1) else rows <= n + 1
        if not fits:
            raise ParameterError(f"{where}: got shape {arr.shape}, expected {self._coefficient_shapes(name, batch)}",
                                 **attrs)
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{where}: got {value!r}, expected finite values", **attrs)
        if name == "den":
            zero = arr[0] == 0
            if np.any(zero):
                raise ParameterError(f"{where}: got {value!r}, whose leading coefficient den[0] is 0"
                                     f"{_variants(zero)}; expected a nonzero den[0] (den of degree {n}, the "
                                     "degree the block was built with)", **attrs)
        else:
            arr = np.concatenate([np.zeros((n + 1 - arr.shape[0], *arr.shape[1:])), arr])
            improper = arr[0] != 0
            if not self._feedthrough and np.any(improper):
                raise ParameterError(
                    f"{where}: got {value!r}, whose coefficient of s^{n} (num[0] of the {n + 1}) is not 0"
                    f"{_variants(improper)}; expected 0: the block was built strictly proper (y does not depend "
                    "on u, there is no D path), so "
                    + (f"num may have degree at most {n - 1}" if n else "num stays 0")
                    + ". Build it with a biproper num to sweep its feedthrough", **attrs)
        arr.setflags(write=False)
        return arr

    def _coefficient_shapes(self, name: str, batch: bool) -> str:
        """What ``num`` or ``den`` may be, for a message."""
        size = self._shape[0] + 1
        if name == "den":
            return (f"({size},)" + (f" or ({size}, B) for a batch" if batch else "")
                    + f": the coefficients of a den of degree {size - 1}, highest power first (the degree the "
                    "block was built with: its number of states is fixed)")
        return (f"({size},)" + (f" or (k, B) with k <= {size} for a batch" if batch else "")
                + f", or one number: at most {size} coefficients, highest power first (deg num <= deg den = "
                f"{size - 1}, a proper transfer function); pad a shorter list with leading zeros "
                f"({[0] * (size - 1) + [1]} for 1)")

    def derived_params(self, p: Mapping[str, np.ndarray], changed: set[str]) -> dict[str, np.ndarray]:
        """The other description of the system: the realisation of new coefficients, or the reverse.

        ``num`` or ``den`` changed: ``A``, ``B``, ``C``, ``D`` of their
        realisation in the block's scaled coordinates; ``A``, ``B``, ``C``
        or ``D`` changed: ``num`` and ``den`` of the transfer function they
        realise (equations in the class docstring). Vectorised over a batch.

        Parameters
        ----------
        p : mapping of str to ndarray
            Every parameter of the block, the overrides included.
        changed : set of str
            The names overridden.

        Returns
        -------
        dict of str to ndarray

        Raises
        ------
        ParameterError
            If coefficients and matrices overridden in one call describe
            different transfer functions.
        """
        coefficients = sorted(changed & set(_COEFFICIENTS))
        realisation = [name for name in _REALISATION if name in changed]
        if coefficients and realisation:
            # Both descriptions given: accepted as they are when they agree (a system's own params passed
            # back, or sliced into chunks for workers); refused when they describe two systems.
            contradicting = self._contradicting(p)
            if np.any(contradicting):
                owner = type(self).__name__
                raise ParameterError(
                    f"{owner}: got overrides of {' and '.join(coefficients)} and of {', '.join(realisation)} in "
                    f"one call that describe different transfer functions{_variants(contradicting)}; expected "
                    "one description or the other (num and den determine A, B, C, D, and those determine num "
                    "and den), or both as a system's params give them",
                    name=realisation[0], value=p[realisation[0]], block=owner)
            return {}
        if coefficients:
            return self._realisation_of(p["num"], p["den"])
        if realisation:
            return self._coefficients_of(p)
        return {}

    def _contradicting(self, p: Mapping[str, np.ndarray]) -> np.ndarray:
        """Where (a flag, or one per variant) ``p``'s ``num/den`` is not the transfer function ``p``'s
        ``A, B, C, D`` realise.

        Both are compared as realisations in the block's scaled coordinates, whose entries ``S`` makes of
        one size: to ``1e-8`` of the largest (the eigenvalue route to the coefficients of a general ``A``
        rounds at about ``1e-15`` of it).
        """
        derived = self._coefficients_of(p)
        given, implied = self._realisation_of(p["num"], p["den"]), self._realisation_of(derived["num"], derived["den"])
        parts = [(given[name], implied[name]) for name in given if name != "C"]    # C is [1, 0, ...] in both
        size = max((v.shape[-1] for pair in parts for v in pair if v.ndim > 2), default=0)
        diff = scale = np.zeros(max(size, 1))
        for a, b in parts:
            a, b = (np.broadcast_to(_lifted(v, 2, True), (*v.shape[:2], max(size, 1))) for v in (a, b))
            diff = np.maximum(diff, np.abs(a - b).max(axis=(0, 1)))
            scale = np.maximum(scale, np.maximum(np.abs(a), np.abs(b)).max(axis=(0, 1)))
        bad = diff > 1e-8 * scale
        return bad if size else bad[0]

    def _realisation_of(self, num: np.ndarray, den: np.ndarray) -> dict[str, np.ndarray]:
        """``A, B, C, D`` of ``num/den`` (each (n + 1,) or (n + 1, B)) in the block's scaled coordinates.

        Every variant is normalised by its own ``den[0]``; the operations are the constructor's, so a
        variant gives the same bits as a block built with its coefficients (when that one gets the same
        scaling).
        """
        n = self._shape[0]
        batched = num.ndim > 1 or den.ndim > 1
        lead = den[0]
        c = _lifted(num, 1, batched) / _lifted(den, 1, batched)[0]             # num / den[0]
        d = c[0]
        out = {}
        if n:
            a = den[1:] / lead                                                  # den / den[0], without the 1
            s = self.scaling.reshape(n, *(1,) * (a.ndim - 1))
            A = np.zeros((n, n, *a.shape[1:]))
            A[:, 1:] = _lifted(self._params["A"].default[:, 1:], 2, a.ndim > 1)   # s_(i+1)/s_i, fixed
            A[:, 0] = -a / s
            a = _lifted(a, 1, batched)
            b = c[1:] - d * a
            out.update(A=A, B=(b / _lifted(self.scaling, 1, batched))[:, np.newaxis], C=np.eye(1, n))
        if self._feedthrough:
            out["D"] = d.reshape(1, 1, *d.shape)
        return out

    def _coefficients_of(self, p: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``num`` and ``den`` (den monic) of ``C (sI - A)^-1 B + D``, vectorised over a batch.

        Where ``A`` and ``C`` keep the block's scaled observable canonical structure (only the first
        column of ``A``, ``B`` and ``D`` changed), the coefficients are read off exactly; otherwise
        ``den = det(sI - A)`` and ``num = det(sI - A + B C) - den + D den`` from eigenvalues.
        """
        n = self._shape[0]
        params = self._params
        batched = any(p[name].ndim > params[name].default.ndim for name in _REALISATION if name in params)
        d = _lifted(p["D"], 2, batched)[0, 0] if self._feedthrough else np.zeros(())
        if not n:
            return {"num": d[np.newaxis], "den": np.ones(1)}
        A, B, C = p["A"], p["B"], p["C"]
        s = self.scaling
        template, first = params["A"].default, np.eye(1, n)
        if (np.array_equal(A[:, 1:], _lifted(template[:, 1:], 2, A.ndim > 2) + np.zeros_like(A[:, 1:]))
                and np.all(C == _lifted(first, 2, C.ndim > 2))):
            a = -A[:, 0] * s.reshape(n, *(1,) * (A.ndim - 2))                # exact: powers of two
            den = np.concatenate([np.ones((1, *a.shape[1:])), a])
            b = _lifted(B[:, 0], 1, batched) * _lifted(s, 1, batched)
        else:
            den = _charpoly(A)
            A_l, B_l, C_l = (_lifted(v, 2, batched) for v in (A, B, C))
            closed = A_l - B_l * C_l                                           # A - B C: (n, 1) times (1, n)
            b = (_charpoly(closed) - _lifted(den, 1, batched))[1:]
        num = d * _lifted(den, 1, batched) + np.concatenate([np.zeros_like(b[:1]), b])     # [d, b + d a]
        if batched:     # every variant, also where only a parameter num does not read (C above) is batched
            size = next(p[name].shape[-1] for name in _REALISATION
                        if name in params and p[name].ndim > params[name].default.ndim)
            num = np.broadcast_to(num, (n + 1, size)).copy()
        return {"num": num, "den": den}

    def to_control(self) -> control.TransferFunction:
        """The ``control.TransferFunction`` ``num/den`` (normalised)."""
        return control.tf(self.num, self.den)

    def describe(self) -> str:
        if self.den.size == 1:
            return _poly(self.num)
        return f"{_group(self.num)}/{_group(self.den)}"


class Integrator(Block):
    """Integrator: ``x' = u``, ``y = x``.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``, ``depends_on=()``

    States
    ------
    x : ``width`` states, initial value ``initial``

    Parameters
    ----------
    width : number of elements (constructor argument)
    initial : initial state, scalar or (width,) (constructor argument)
    """

    def __init__(self, width: int = 1, initial: Any = 0.0) -> None:
        super().__init__()
        width = check_count("Integrator", "width", width)
        self.add_input("u", width)
        self.add_output("y", width, depends_on=())
        self.add_state("x", width, initial=check_initial("Integrator", "initial", initial, width))

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return u["u"]

    def describe(self) -> str:
        return "1/s"
