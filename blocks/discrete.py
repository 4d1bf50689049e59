"""Discrete-time blocks: ZeroOrderHold, UnitDelay, DiscreteStateSpace,
DiscreteTransferFunction, DiscreteIntegrator, DiscretePID.

Every block here runs at the sample hits ``t_k = offset + k * period``
(``Block.set_sample_time``). At a hit, with its inputs sampled there, the
engine computes the outputs ``y[k] = output(t_k, x[k], u[k])`` and then the
new state ``x[k+1] = update(t_k, x[k], u[k])``; the outputs are held at
``y[k]`` until the next hit. This is python-control's convention for a
discrete system (``y[k] = C x[k] + D u[k]``, ``x[k+1] = A x[k] + B u[k]``),
so a ``DiscreteStateSpace`` matches ``control.forced_response`` of the same
system sample for sample. ``period`` and ``offset`` are constructor
arguments (structure, shared by every variant of a batch), not parameters.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from blockflow import Block, ParameterError
from blockflow.model import is_number, real_array

from ._util import check_array, check_count, check_initial, fmt, lift, matvec
from .linear import _group, _normalised, _poly, _scaled_realisation, _state_space_matrices


def _broadcast(*arrays: np.ndarray) -> list[np.ndarray]:
    """Arrays of one common shape (writable copies), e.g. ``(w,)`` and ``(w, B)`` -> both ``(w, B)``."""
    return [a.copy() for a in np.broadcast_arrays(*arrays)]


def _like(value: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``value`` with the batch shape of ``value`` and ``x`` together (an update returns x's shape)."""
    shape = np.broadcast_shapes(np.shape(value), np.shape(x))
    return np.broadcast_to(value, shape).copy()


def _timing(period: float, offset: float) -> str:
    return f"T={period:g}" + (f", offset={offset:g}" if offset else "")


def _set_timing(block: Block, owner: str, period: Any, offset: Any) -> float:
    """Check ``period`` and ``offset`` with the library's messages, declare the sample time; the period."""
    per = check_array(owner, "period", period, max_ndim=0)
    if not per > 0:
        raise ParameterError(f"{owner} parameter 'period': got {period!r}, expected a sample period > 0",
                             name="period", value=period, block=owner)
    off = check_array(owner, "offset", offset, max_ndim=0)
    if not 0 <= off < per:
        raise ParameterError(f"{owner} parameter 'offset': got {offset!r}, expected 0 <= offset < period "
                             f"({float(per):g})", name="offset", value=offset, block=owner)
    return block.set_sample_time(float(per), float(off)).period


def _sample_period(owner: str, name: str, sys: control.LTI, period: Any) -> Any:
    """The sample period of a discrete-time python-control system (its ``dt``).

    A continuous system (dt 0 or None) is refused (discretise it first), and
    so is ``dt=True`` (discrete, period unspecified) unless ``period`` is given.
    A numeric ``dt`` and a ``period`` that differs from it are refused too.
    """
    dt = sys.dt
    kind = type(sys).__name__
    if dt is True:
        if period is None:
            raise ParameterError(
                f"{owner}: got a discrete-time control.{kind} with an unspecified sample time (dt=True); "
                f"pass the sample period, {owner}(sys, period=0.1), or build the system with its period, "
                "e.g. dt=0.1",
                name="period", value=None, block=owner,
            )
        return period
    if dt is None or dt == 0:
        what = "a control.{} with no timebase (dt=None)" if dt is None else "a continuous-time control.{} (dt=0)"
        raise ParameterError(
            f"{owner}: got {what.format(kind)}, expected a discrete-time system "
            "with a sample period dt > 0; discretise it first, e.g. control.sample_system(sys, 0.1) "
            "(zero-order hold), or use the continuous block "
            f"({'StateSpace' if isinstance(sys, control.StateSpace) else 'TransferFunction'})",
            name=name, value=sys, block=owner,
        )
    if period is not None and not _same_number(period, dt):
        raise ParameterError(
            f"{owner} parameter 'period': got {period!r}, but the control.{kind} has its own sample "
            f"period dt={dt:g}; leave period out (it is taken from dt) or pass the same value",
            name="period", value=period, block=owner,
        )
    return float(dt)


def _same_number(a: Any, b: float) -> bool:
    try:
        return is_number(a) and float(a) == float(b)
    except (TypeError, ValueError):
        return False


def _required_period(owner: str, period: Any, what: str) -> Any:
    if period is None:
        raise ParameterError(
            f"{owner} parameter 'period': is required with {what}; pass the sample period, "
            f"e.g. period=0.1 (or a discrete-time python-control system, whose dt is the period)",
            name="period", value=None, block=owner,
        )
    return period


def _unpack_state_space(owner: str, sys: control.LTI, B: Any, C: Any, D: Any, period: Any) -> tuple:
    """Matrices and period of a discrete-time ``control.StateSpace`` given as ``A``."""
    if not isinstance(sys, control.StateSpace):
        raise ParameterError(
            f"{owner}: got a control.{type(sys).__name__}, expected a discrete-time control.StateSpace "
            "(use DiscreteTransferFunction for a transfer function, or convert with control.ss)",
            name="A", value=sys, block=owner,
        )
    extra = next((name for name, v in (("B", B), ("C", C), ("D", D)) if v is not None), None)
    if extra is not None:
        raise ParameterError(
            f"{owner}: give either a control.StateSpace or matrices A, B, C, D, not both "
            f"(got {extra}={({'B': B, 'C': C, 'D': D}[extra])!r} besides the system); "
            "pass a period as a keyword, period=...",
            name=extra, value={"B": B, "C": C, "D": D}[extra], block=owner,
        )
    return sys.A, sys.B, sys.C, sys.D, _sample_period(owner, "A", sys, period)


def _unpack_transfer_function(owner: str, sys: control.LTI, den: Any, period: Any) -> tuple:
    """Coefficients and period of a SISO discrete-time ``control.TransferFunction`` given as ``num``."""
    if not isinstance(sys, control.TransferFunction):
        raise ParameterError(
            f"{owner}: got a control.{type(sys).__name__}, expected a discrete-time control.TransferFunction "
            "or coefficient lists (use DiscreteStateSpace for state-space models)",
            name="num", value=sys, block=owner,
        )
    if den is not None:
        raise ParameterError(
            f"{owner}: give either a control.TransferFunction or num and den, not both; "
            "pass a period as a keyword, period=...",
            name="den", value=den, block=owner,
        )
    if (sys.ninputs, sys.noutputs) != (1, 1):
        raise ParameterError(
            f"{owner}: got a MIMO transfer function ({sys.noutputs} outputs, {sys.ninputs} inputs), "
            "expected SISO; use DiscreteStateSpace for MIMO systems",
            name="num", value=sys, block=owner,
        )
    return sys.num[0][0], sys.den[0][0], _sample_period(owner, "num", sys, period)


class ZeroOrderHold(Block):
    """Zero-order hold: samples its input every ``period`` and holds it.

    ``y[k] = u[k]`` at each hit ``t_k = offset + k * period``; between hits
    ``y(t) = u(t_k)`` for ``t_k <= t < t_(k+1)``. Before the first hit
    (``offset`` after the start) the output is held at the input's value at
    the start. The input is read at the hit (feedthrough), so a hold alone
    does not break an algebraic loop; a :class:`UnitDelay` does.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; ``depends_on=("u",)`` (read at the hits)

    States
    ------
    none

    Parameters
    ----------
    period : sample period, > 0 (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)
    width : number of elements (constructor argument)
    """

    def __init__(self, period: float, offset: float = 0.0, width: int = 1) -> None:
        super().__init__()
        width = check_count("ZeroOrderHold", "width", width)
        self.add_input("u", width)
        self.add_output("y", width, depends_on=("u",))
        _set_timing(self, "ZeroOrderHold", period, offset)

    def output(self, t, x, u, p):
        return {"y": u["u"]}

    def describe(self) -> str:
        st = self.sample_time
        return f"ZOH, {_timing(st.period, st.offset)}"


class UnitDelay(Block):
    """Unit delay: ``y[k] = x[k]``, ``x[k+1] = u[k]`` (that is ``y[k] = u[k-1]``, ``z^-1``).

    The output is the input of the previous hit, so ``y[0] = initial``. It
    does not read its input at the hit (``depends_on=()``): a unit delay
    breaks an algebraic loop.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; ``depends_on=()``

    States
    ------
    x : discrete, ``width`` elements, initial value ``initial``: the input of the previous hit

    Parameters
    ----------
    period : sample period, > 0 (constructor argument)
    initial : ``y[0]``, scalar or (width,) (constructor argument)
    width : number of elements (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)
    """

    def __init__(self, period: float, initial: Any = 0.0, width: int = 1, offset: float = 0.0) -> None:
        super().__init__()
        width = check_count("UnitDelay", "width", width)
        self.add_input("u", width)
        self.add_output("y", width, depends_on=())
        self.add_discrete_state("x", width, initial=check_initial("UnitDelay", "initial", initial, width))
        _set_timing(self, "UnitDelay", period, offset)

    def output(self, t, x, u, p):
        return {"y": x}

    def update(self, t, x, u, p):
        return _like(u["u"], x)

    def describe(self) -> str:
        st = self.sample_time
        return f"1/z, {_timing(st.period, st.offset)}"


class DiscreteStateSpace(Block):
    """Discrete-time linear state-space system.

    ``x[k+1] = A x[k] + B u[k]``,  ``y[k] = C x[k] + D u[k]``, at the hits
    ``t_k = offset + k * period``, outputs held in between: python-control's
    convention, so the block matches ``control.forced_response`` of
    ``control.ss(A, B, C, D, period)`` sample for sample.

    Give the four matrices and the period, or one discrete-time
    ``control.StateSpace`` as the first argument (its ``dt`` is the period;
    ``dt=True``, discrete with the period unspecified, needs ``period=``; a
    continuous system is refused: discretise it with
    ``control.sample_system``). A 1-D ``B`` is a column and a 1-D ``C`` or
    ``D`` a row; ``D`` None is zero. With ``n = 0`` states (``A`` of shape
    (0, 0)) the block is the sampled gain ``y[k] = D u[k]``.

    The matrices are the block's parameters, overridable at simulate time
    (``params={"ctrl.A": ...}``, or swept with a trailing batch axis):
    ``A``, ``B``, ``C`` when n > 0, ``D`` only when not all zero (whether
    the output reads its input is structure: it decides ``depends_on``).

    Ports
    -----
    u : input, width m
    y : output, width p; ``depends_on=("u",)`` only when D is not all zero
        (``()`` otherwise: the block then breaks an algebraic loop)

    States
    ------
    x : discrete, n elements (labels ``x[0] ... x[n-1]``), initial value ``x0``; none when n = 0

    Parameters
    ----------
    A : (n, n) array, or a discrete-time ``control.StateSpace`` (then B, C, D are left out)
    B, C : (n, m), (p, n) arrays
    D : (p, m) array, or None for zero
    period : sample period, > 0; taken from ``dt`` for a ``control.StateSpace``
        (constructor argument)
    x0 : initial state, scalar or (n,) (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)
    """

    def __init__(self, A: Any, B: Any = None, C: Any = None, D: Any = None, period: Any = None,
                 x0: Any = 0.0, offset: float = 0.0) -> None:
        super().__init__()
        owner = type(self).__name__
        if isinstance(A, control.LTI):
            A, B, C, D, period = _unpack_state_space(owner, A, B, C, D, period)
        else:
            period = _required_period(owner, period, "matrices A, B, C, D")
        A, B, C, D = _state_space_matrices(owner, A, B, C, D)
        n, m, q = A.shape[0], B.shape[1], C.shape[0]
        x0 = check_initial(owner, "x0", x0, n)
        self._feedthrough = bool(np.any(D))
        self._shape = (n, m, q)

        self.add_input("u", m)
        self.add_output("y", q, depends_on=("u",) if self._feedthrough else ())
        if n:
            self.add_discrete_state("x", n, initial=x0)
            self.add_param("A", A)
            self.add_param("B", B)
            self.add_param("C", C)
        if self._feedthrough:
            self.add_param("D", D)
        _set_timing(self, owner, period, offset)

    def output(self, t, x, u, p):
        n, _, q = self._shape
        y = matvec(p["C"], x) if n else np.zeros((q, *np.shape(x)[1:]))
        if self._feedthrough:
            y = y + matvec(p["D"], u["u"])
        return {"y": y}

    def update(self, t, x, u, p):
        if not self._shape[0]:
            return x
        return matvec(p["A"], x) + matvec(p["B"], u["u"])

    def to_control(self) -> control.StateSpace:
        """The discrete-time ``control.StateSpace`` (``dt`` = the period) with the default parameter values."""
        n, m, q = self._shape
        prm = self.param_values()
        return control.ss(
            prm.get("A", np.zeros((n, n))),
            prm.get("B", np.zeros((n, m))),
            prm.get("C", np.zeros((q, n))),
            prm.get("D", np.zeros((q, m))),
            self.sample_time.period,
        )

    def describe(self) -> str:
        n, m, q = self._shape
        st = self.sample_time
        when = _timing(st.period, st.offset)
        if not n:
            gain = f"y = Du, D={fmt(self.param_values()['D'])}" if self._feedthrough else "y = 0"
            return f"{gain}, {when}"
        eq = "y = Cx + Du" if self._feedthrough else "y = Cx"
        return f"x[k+1] = Ax + Bu, {eq} (n={n}, m={m}, p={q}), {when}"


def _zgroup(c: np.ndarray) -> str:
    """A polynomial in z, highest power first, parenthesised when it has several terms."""
    return _group(c).replace("s", "z")


class DiscreteTransferFunction(DiscreteStateSpace):
    """SISO discrete-time transfer function ``num(z)/den(z)``.

    ``num`` and ``den`` are coefficient lists in ``z``, highest power first
    (python-control's convention: ``DiscreteTransferFunction([1], [1, -0.5],
    0.1)`` is ``1/(z - 0.5)``, ``y[k] = 0.5 y[k-1] + u[k-1]``), or ``num`` is
    a SISO discrete-time ``control.TransferFunction`` (its ``dt`` is the
    period; ``dt=True`` needs ``period=``; a continuous one is refused:
    discretise it with ``control.sample_system``).

    It is realised in the scaled observable canonical form of
    :class:`blocks.TransferFunction` (with ``den`` monic,
    ``num = d den + (b1 z^(n-1) + ... + bn)``)::

        x[k+1] = A x[k] + B u[k],   y[k] = x[k][0] + d u[k]
        A[i, 0] = -a_(i+1) / s_i,   A[i, i+1] = s_(i+1) / s_i,   B[i] = b_(i+1) / s_i

    with ``s_k`` powers of two (exact in floating point; see
    :class:`blocks.TransferFunction` for how they are chosen), so the
    sequence ``y[k]`` is that of ``control.forced_response`` of
    ``control.tf(num, den, period)`` from rest, to rounding. The block's
    parameters (overridable at simulate time) are the matrices of that
    realisation: ``A``, ``B``, ``C`` (n > 0) and ``D = [[d]]`` (d != 0 only).

    Ports
    -----
    u : input, width 1
    y : output, width 1; ``depends_on=()`` when strictly proper (deg num < deg den),
        ``("u",)`` when d != 0

    States
    ------
    x : discrete, n = deg(den) elements, the scaled coordinates above; ``x[0]``
        is y when strictly proper

    Parameters
    ----------
    num : coefficient list in z, highest power first, or a SISO discrete-time
        ``control.TransferFunction`` (constructor argument)
    den : coefficient list in z, highest power first; left out with a
        ``control.TransferFunction`` (constructor argument)
    period : sample period, > 0; taken from ``dt`` for a ``control.TransferFunction``
        (constructor argument)
    x0 : initial state in the scaled coordinates, scalar or (n,) (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)

    Attributes
    ----------
    num, den : the normalised coefficients (den monic, leading zeros of num removed)
    scaling : the diagonal of ``S`` (powers of two, ``scaling[0] = 1``)
    """

    def __init__(self, num: Any, den: Any = None, period: Any = None, x0: Any = 0.0,
                 offset: float = 0.0) -> None:
        owner = type(self).__name__
        if isinstance(num, control.LTI):
            num, den, period = _unpack_transfer_function(owner, num, den, period)
        else:
            period = _required_period(owner, period, "coefficient lists num and den")
        num, den = _normalised(owner, num, den)
        self.num, self.den = num, den
        self.num.setflags(write=False)
        self.den.setflags(write=False)
        A, B, C, d, scaling = _scaled_realisation(num, den)
        self.scaling = scaling
        self.scaling.setflags(write=False)
        super().__init__(A, B, C, [[d]], period, x0=x0, offset=offset)

    def to_control(self) -> control.TransferFunction:
        """The discrete-time ``control.TransferFunction`` ``num/den`` (normalised), ``dt`` = the period."""
        return control.tf(self.num, self.den, self.sample_time.period)

    def describe(self) -> str:
        st = self.sample_time
        when = _timing(st.period, st.offset)
        if self.den.size == 1:
            return f"{_poly(self.num)}, {when}"
        return f"{_zgroup(self.num)}/{_zgroup(self.den)}, {when}"


_INTEGRATION = ("forward", "backward", "trapezoidal")


class DiscreteIntegrator(Block):
    """Discrete-time integrator (accumulator) of ``gain * u``, with period ``T``.

    The state ``x[k]`` is the integral of the samples before hit k
    (``x[0] = initial``); ``K`` is ``gain``:

    * ``method="forward"`` (forward Euler, the default):
      ``y[k] = x[k]``, ``x[k+1] = x[k] + K T u[k]``;  ``K T / (z - 1)``.
      The output does not read the input at the hit (``depends_on=()``),
      so it breaks an algebraic loop. ``y[0] = initial``.
    * ``method="backward"`` (backward Euler):
      ``y[k] = x[k] + K T u[k]``, ``x[k+1] = y[k]``;  ``K T z / (z - 1)``.
      Feedthrough: ``y[0] = initial + K T u[0]``.
    * ``method="trapezoidal"`` (Tustin):
      ``y[k] = x[k] + K T u[k] / 2``, ``x[k+1] = x[k] + K T u[k]``,
      that is ``y[k] = y[k-1] + K T (u[k] + u[k-1]) / 2``;
      ``K T (z + 1) / (2 (z - 1))``. Feedthrough: ``y[0] = initial + K T u[0] / 2``.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; ``depends_on=()`` for "forward", ``("u",)`` otherwise

    States
    ------
    x : discrete, ``width`` elements, initial value ``initial``: ``x[k] = initial + K T (u[0] + ... + u[k-1])``

    Parameters
    ----------
    period : sample period T, > 0 (constructor argument)
    gain : K, scalar or (width,); a parameter (overridable, sweepable)
    initial : initial state ``x[0]``, scalar or (width,) (constructor argument)
    width : number of elements (constructor argument)
    method : "forward", "backward" or "trapezoidal" (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)
    """

    def __init__(self, period: float, gain: Any = 1.0, initial: Any = 0.0, width: int = 1,
                 method: str = "forward", offset: float = 0.0) -> None:
        super().__init__()
        owner = "DiscreteIntegrator"
        width = check_count(owner, "width", width)
        if not isinstance(method, str) or method not in _INTEGRATION:
            raise ParameterError(
                f"{owner} parameter 'method': got {method!r}, expected one of "
                f"{', '.join(map(repr, _INTEGRATION))}",
                name="method", value=method, block=owner,
            )
        gain_arr = check_array(owner, "gain", gain, max_ndim=1)
        if gain_arr.ndim == 1 and gain_arr.shape != (width,):
            raise ParameterError(
                f"{owner} parameter 'gain': got shape {gain_arr.shape}, expected a scalar or shape ({width},) "
                "(one gain per element)",
                name="gain", value=gain, block=owner,
            )
        self.method = method
        self._ndim = gain_arr.ndim
        self.add_input("u", width)
        self.add_output("y", width, depends_on=() if method == "forward" else ("u",))
        self.add_discrete_state("x", width, initial=check_initial(owner, "initial", initial, width))
        self.add_param("gain", gain_arr)
        self._T = _set_timing(self, owner, period, offset)
        self._weight = {"forward": 0.0, "backward": 1.0, "trapezoidal": 0.5}[method]

    def _step(self, t, x, u, p) -> np.ndarray:
        (gain,) = lift(t, [p["gain"]], [self._ndim], x)
        return gain * self._T * u["u"]

    def output(self, t, x, u, p):
        if self.method == "forward":
            return {"y": x}
        return {"y": x + self._weight * self._step(t, x, u, p)}

    def update(self, t, x, u, p):
        return x + self._step(t, x, u, p)

    def describe(self) -> str:
        st = self.sample_time
        k = fmt(self.param_values()["gain"])
        tf = {"forward": "K T/(z - 1)", "backward": "K T z/(z - 1)", "trapezoidal": "K T (z + 1)/(2 (z - 1))"}
        return f"{tf[self.method]}, K={k}, {_timing(st.period, st.offset)}"


def _limits(owner: str, limits: Any) -> tuple[float, float]:
    """``limits`` as (lower, upper) floats, ``-inf``/``inf`` for an unbounded side."""
    if limits is None:
        return -np.inf, np.inf
    expected = "None or a pair (lower, upper) of numbers with lower < upper (-np.inf or np.inf: unbounded)"
    pair = real_array(limits, owner=owner, name="limits", finite=False, expected=expected)
    if pair.shape != (2,) or np.any(np.isnan(pair)):
        raise ParameterError(f"{owner} parameter 'limits': got {limits!r}, expected {expected}",
                             name="limits", value=limits, block=owner)
    lo, hi = float(pair[0]), float(pair[1])
    if not lo < hi and not (np.isfinite(lo) and np.isfinite(hi)):
        # Two finite bounds are the parameters lower and upper, held in order by DiscretePID.check_params.
        raise ParameterError(
            f"{owner} parameter 'limits': got lower {lo:g} >= upper {hi:g}, expected lower < upper",
            name="limits", value=limits, block=owner,
        )
    return lo, hi


class DiscretePID(Block):
    """Discrete PID controller in parallel form, with output limits and clamping anti-windup.

    On the error input ``e[k] = u[k]`` (usually ``r - y``), with period ``T``::

        P[k] = kp e[k]
        I[k] = i[k],                     i[k+1] = i[k] + ki T e[k]   (forward Euler)
        D[k] = kd (e[k] - e[k-1]) / T                               (backward difference)
        v[k] = P[k] + I[k] + D[k],       y[k] = clip(v[k], lower, upper)

    Without limits this is the linear controller
    ``kp + ki T/(z - 1) + kd (z - 1)/(T z)`` (:meth:`to_control`).

    * First sample: the previous error starts at ``e[-1] = 0`` (the state
      ``e_prev``, initial 0: the loop at rest before the first hit, as a
      python-control simulation from zero state), so a nonzero ``e[0]``
      gives the derivative kick ``kd e[0] / T``. To start without it, set
      ``e_prev`` to ``e[0]`` with ``x0=`` at simulate time.
    * Anti-windup (clamping, or conditional integration): while the output
      is saturated, the integrator does not integrate in the direction that
      deepens the saturation. At a hit where ``v[k] > upper`` and
      ``ki T e[k] > 0``, or ``v[k] < lower`` and ``ki T e[k] < 0``,
      ``i[k+1] = i[k]``; otherwise it integrates as above (also when
      ``v[k]`` is exactly at a limit, and always when limits is None). So
      the integrator unwinds as soon as the error changes sign.

    Ports
    -----
    u : input, width ``width``: the error e
    y : output, width ``width``: the control; ``depends_on=("u",)`` (P and D read e[k])

    States
    ------
    integral : discrete, ``width`` elements, initial 0: the integrator i[k]
    e_prev : discrete, ``width`` elements, initial 0: the previous error e[k-1]

    Parameters
    ----------
    kp, ki, kd : gains (scalars); parameters (overridable, sweepable)
    period : sample period T, > 0 (constructor argument)
    limits : None, or (lower, upper) with lower < upper; ``-np.inf`` or ``np.inf`` leaves
        that side unbounded; the finite bounds are parameters ``lower`` and ``upper``
    width : number of elements, each with its own PID (constructor argument)
    offset : time of the first hit, ``0 <= offset < period`` (constructor argument)
    """

    def __init__(self, kp: Any, ki: Any, kd: Any, period: float, limits: Any = None, width: int = 1,
                 offset: float = 0.0) -> None:
        super().__init__()
        owner = "DiscretePID"
        width = check_count(owner, "width", width)
        gains = {name: check_array(owner, name, value, max_ndim=0)
                 for name, value in (("kp", kp), ("ki", ki), ("kd", kd))}
        lower, upper = _limits(owner, limits)
        self._lower, self._upper = bool(np.isfinite(lower)), bool(np.isfinite(upper))
        self.add_input("u", width)
        self.add_output("y", width, depends_on=("u",))
        self.add_discrete_state("integral", width, initial=0.0)
        self.add_discrete_state("e_prev", width, initial=0.0)
        for name, value in gains.items():
            self.add_param(name, value)
        if self._lower:
            self.add_param("lower", lower)
        if self._upper:
            self.add_param("upper", upper)
        self.check_params(self.param_values())
        self._T = _set_timing(self, owner, period, offset)
        self._width = width

    def check_params(self, p):
        if self._lower and self._upper:
            self.require_params(p, p["lower"] < p["upper"], ("lower", "upper"),
                                "lower < upper (limits=(lower, upper))")

    def _unclipped(self, x, e, p) -> tuple[np.ndarray, np.ndarray]:
        w = self._width
        integral, e_prev = x[:w], x[w:]
        v = p["kp"] * e + integral + p["kd"] * (e - e_prev) / self._T
        return v, integral

    def _clip(self, v, p) -> np.ndarray:
        if self._lower:
            v = np.maximum(v, p["lower"])
        if self._upper:
            v = np.minimum(v, p["upper"])
        return v

    def output(self, t, x, u, p):
        v, _ = self._unclipped(x, u["u"], p)
        return {"y": self._clip(v, p)}

    def update(self, t, x, u, p):
        e = u["u"]
        v, integral = self._unclipped(x, e, p)
        step = p["ki"] * self._T * e
        hold = np.zeros(np.shape(v), dtype=bool)
        if self._upper:
            hold = np.logical_or(hold, np.logical_and(v > p["upper"], step > 0))
        if self._lower:
            hold = np.logical_or(hold, np.logical_and(v < p["lower"], step < 0))
        new_integral = np.where(hold, integral, integral + step)
        return np.concatenate(_broadcast(new_integral, e), axis=0)

    def to_control(self) -> control.TransferFunction:
        """The linear controller without limits, ``kp + ki T/(z - 1) + kd (z - 1)/(T z)``, with ``dt = T``.

        It has the block's default gains; from rest (``e[-1] = 0``) and
        inside the limits the block's output is this system's.
        """
        prm = self.param_values()
        kp, ki, kd = (float(prm[k]) for k in ("kp", "ki", "kd"))
        T = self._T
        if kd == 0:             # (kp (z - 1) + ki T) / (z - 1)
            return control.tf([kp, ki * T - kp], [1.0, -1.0], T)
        # over the common denominator z (z - 1)
        num = [kp + kd / T, ki * T - kp - 2 * kd / T, kd / T]
        return control.tf(num, [1.0, -1.0, 0.0], T)

    def describe(self) -> str:
        prm = self.param_values()
        text = f"kp={fmt(prm['kp'])}, ki={fmt(prm['ki'])}, kd={fmt(prm['kd'])}"
        if self._lower or self._upper:
            lo = fmt(prm["lower"]) if self._lower else "-inf"
            hi = fmt(prm["upper"]) if self._upper else "inf"
            text += f", limits [{lo}, {hi}]"
        st = self.sample_time
        return f"{text}, {_timing(st.period, st.offset)}"
