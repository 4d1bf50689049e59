"""Discontinuous blocks with state events: Saturation, DeadZone, RateLimiter,
Relay, Switch, Abs, Sign, MinMax, Quantizer.

Each block keeps its active branch as a *mode*, a discrete state with one
element per signal element, and declares a guard on every switching surface
(see ``docs/hybrid.md``). Within a solver step the mode is frozen, so the block is
one smooth function there: the output is computed from the mode, never from a
comparison of the raw input, and an integrator behind the block integrates
each branch exactly, the kink located by the engine's event search instead of
being smeared across a step.

Conventions shared by every block here:

* Event names. A block of width 1 names its events by their surface
  (``"upper"``); with ``width > 1`` each element has its own events, named by
  the surface followed by the element index (``"upper0"``, ``"upper1"``, ...).
  :class:`MinMax`, whose surfaces are named by inputs, separates the element
  with an underscore (``"u1_0"``: input ``u1`` takes over in element 0).
* ``on_event`` advances the mode of the element whose guard crossed: to the
  branch on the side of the surface the input is on at the event time (just
  past the crossing), and, on an exact tie (the guard exactly 0 there), to
  the branch across the surface from the current one. The mode a crossing
  leads to is therefore the same whether an event is reported once or again
  while its guard leaves zero.
* On its surface a guard is exactly 0; there it reads instead the side of
  the current mode, as plus or minus the smallest normal float
  (``numpy.finfo(float).tiny``). An engine does not arm a guard that starts
  a segment at exactly 0 (it would fire again just after its own event), so
  without this an input starting on a surface (``Abs`` of ``-sin t``,
  ``max(sin t, 0)``) and leaving it to the other side of the mode would
  never switch; with it the guard is armed at once and the departure fires.
  Everywhere else the guard is the plain signed distance to the surface.
* ``on_restart`` (at the start of a run and after every jump of an input)
  sets the mode from the inputs where they lie strictly beyond a surface; on
  an exact tie it keeps the mode (where the current mode is not one of the
  branches that meet there, it takes the nearest of those).
* Parameters (bounds, thresholds, rates, values) are scalars or arrays of
  ``width`` values, one per element, and can be swept like every parameter.
  Their domains are checked when the block is made (``lower < upper``, a
  positive ``td`` or ``step``), and by the same rules when they are
  overridden (one value, a batch, a grid): ``check_params`` holds the orders
  between two parameters, and a refusal names the variant.
* Traced. The numpy methods are the blocks' only statement of their math:
  they keep the batch rule (``np.where`` on modes and comparisons, no
  ``float()`` or Python ``if`` on a value, new arrays instead of writes into
  the inputs), so the compiler traces them once into an expression graph,
  from which the compiled backend takes outputs, derivatives, guards and
  the mode changes of ``on_event`` and ``on_restart``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blockflow import Block, BlockflowError, ParameterError

from ._util import MAX_PORTS, check_array, check_count, check_initial, fmt


def _replace(x: np.ndarray, row: int, value: np.ndarray) -> np.ndarray:
    """A copy of ``x`` (batched to the shape of ``value``) with row ``row`` set to ``value``.

    ``x`` is an input (read-only): the row is written into a copy.
    """
    shape = (x.shape[0], *np.broadcast_shapes(x.shape[1:], np.shape(value)))
    out = np.broadcast_to(x, shape).copy()
    out[row] = value
    return out


#: What a guard reads on its surface (see the module notes): the side of the current mode, this far off.
TINY = np.finfo(float).tiny


def _sided(g, above):
    """The guard ``g``, with an exact 0 read as just ``above`` (True) or below (False) the surface."""
    return np.where(g == 0, np.where(above, TINY, -TINY), g)


def _across(m):
    """The sign mode across the surface from ``m``: ``-m``, with mode 0 kept +0 (``0.0 - m``, written so
    that no constant 0 is folded into the trace: ``0 - m`` is not ``-m`` for ``m = 0``)."""
    return np.where(m == 0, 0.0, -m)


def _band_guards(m, v, lo, hi):
    """Guards of a clip of ``v`` to ``[lo, hi]`` (mode ``m``): ``(v - hi, v - lo)``, ties on the mode's side."""
    return _sided(v - hi, m > 0), _sided(v - lo, m >= 0)


def _band_mode(m, v, lo, hi):
    """The mode of a three-branch clip of ``v`` to ``[lo, hi]`` after a restart.

    Strictly above ``hi`` it is +1, strictly below ``lo`` -1, strictly inside
    0; on a surface (``v == hi`` or ``v == lo``) the current mode is kept where
    it is one of the two branches that meet there, else the nearest of them.
    """
    floor = np.where(v > hi, 1.0, np.where(v > lo, 0.0, -1.0))
    ceil = np.where(v < lo, -1.0, np.where(v < hi, 0.0, 1.0))
    return np.clip(m, floor, ceil)


def _band_event(m, g, upper: bool):
    """The mode after the ``upper`` (``lower``) surface of a clip is crossed; ``g`` its guard."""
    if upper:
        return np.where(g > 0, 1.0, np.where(g < 0, 0.0, np.where(m == 1, 0.0, 1.0)))
    return np.where(g < 0, -1.0, np.where(g > 0, 0.0, np.where(m == -1, 0.0, -1.0)))


class _Elementwise(Block):
    """Shared machinery: width, per-element parameters, per-element event names."""

    def _setup(self, width: int, **values: Any) -> dict[str, np.ndarray]:
        """Check ``width`` and the parameters (scalars or ``width`` values); return them as arrays."""
        owner = type(self).__name__
        self._width = check_count(owner, "width", width)
        self._ndims: dict[str, int] = {}
        arrays = {}
        for name, value in values.items():
            arr = check_array(owner, name, value, max_ndim=1)
            if arr.ndim == 1 and arr.shape[0] != self._width:
                raise ParameterError(
                    f"{owner} parameter {name!r}: got {arr.shape[0]} values, expected a scalar or {self._width} "
                    f"(one per element; width={self._width}, pass width={arr.shape[0]} for {arr.shape[0]} elements)",
                    name=name, value=value, block=owner)
            self._ndims[name] = arr.ndim
            arrays[name] = arr
        self._event_of: dict[str, tuple[str, int]] = {}
        return arrays

    def _add_events(self, surfaces, sep: str = "") -> None:
        """Declare each ``(surface, direction)`` once per element (see the module notes for names)."""
        self._names: dict[str, list[str]] = {}
        for surface, direction in surfaces:
            names = [surface] if self._width == 1 else [f"{surface}{sep}{i}" for i in range(self._width)]
            self._names[surface] = names
            for i, name in enumerate(names):
                self.add_event(name, direction=direction)
                self._event_of[name] = (surface, i)

    def _event(self, name: str) -> tuple[str, int]:
        if name not in self._event_of:
            raise BlockflowError(f"{type(self).__name__}: no event {name!r}; events are {list(self._event_of)}")
        return self._event_of[name]

    def _batched(self, x, u, p) -> bool:
        return (np.ndim(x) > 1 or any(np.ndim(v) > 1 for v in u.values())
                or any(np.ndim(p[name]) > nd for name, nd in self._ndims.items()))

    def _ordered(self, p, low: str, high: str, *, strict: bool = True) -> None:
        """Refuse ``p[low] >= p[high]`` (``>`` unless ``strict``) in any element or variant: the
        constructor's rule, and that of every override (see :meth:`~blockflow.Block.check_params`)."""
        b = any(np.ndim(p[name]) > self._ndims[name] for name in (low, high))
        lo, hi = self._param(p, low, b), self._param(p, high, b)
        ok, rel = (lo < hi, "<") if strict else (lo <= hi, "<=")
        self.require_params(p, ok, (low, high), f"{low} {rel} {high} (element by element)")

    def _param(self, p, name: str, batched: bool) -> np.ndarray:
        """Parameter ``name`` shaped ``(1 or width,)``, or ``(1 or width, 1 or B)`` in a batch."""
        v = np.asanyarray(p[name])         # an array already (a traced one stays traced)
        if self._ndims[name] == 0:
            v = v[np.newaxis, ...]
        if batched and v.ndim == 1:
            v = v[:, np.newaxis]
        return v

    @staticmethod
    def _signal(a, batched: bool) -> np.ndarray:
        a = np.asanyarray(a)
        return a[:, np.newaxis] if batched and a.ndim == 1 else a

    def _full(self, a: np.ndarray, *like: np.ndarray) -> np.ndarray:
        """``a`` broadcast to ``(width,)`` or ``(width, B)``."""
        batch = np.broadcast_shapes(a.shape[1:], *(np.shape(b)[1:] for b in like))
        return np.broadcast_to(a, (self._width, *batch))

    def _rows(self, surface: str, g: np.ndarray) -> dict[str, np.ndarray]:
        """The guard of each element's event on ``surface``, from the full ``(width, ...)`` array ``g``."""
        return {name: g[i] for i, name in enumerate(self._names[surface])}

    def _default(self, name: str) -> str:
        return fmt(self.param_values()[name])

class _Band(_Elementwise):
    """A clip of ``u`` to ``[lower, upper]`` with mode -1 / 0 / +1 (below, inside, above)."""

    def __init__(self, lower: Any, upper: Any, width: int) -> None:
        super().__init__()
        arrays = self._setup(width, lower=lower, upper=upper)
        w = self._width
        self.add_input("u", w)
        self.add_output("y", w, depends_on=("u",))
        self.add_discrete_state("m", w, initial=0.0)
        self.add_param("lower", arrays["lower"])
        self.add_param("upper", arrays["upper"])
        self.check_params(self.param_values())
        self._add_events([("upper", 0), ("lower", 0)])

    def check_params(self, p):
        self._ordered(p, "lower", "upper")

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        return (self._signal(x, b), self._signal(u["u"], b), self._param(p, "lower", b),
                self._param(p, "upper", b))

    def guards(self, t, x, u, p):
        m, v, lo, hi = self._parts(x, u, p)
        g_hi, g_lo = _band_guards(m, v, lo, hi)
        return {**self._rows("upper", self._full(g_hi, m)), **self._rows("lower", self._full(g_lo, m))}

    def on_event(self, t, x, u, p, name):
        surface, i = self._event(name)
        m, v, lo, hi = self._parts(x, u, p)
        bound = hi if surface == "upper" else lo
        g = self._full(v - bound, m)[i]
        return _replace(m, i, _band_event(m[i], g, surface == "upper"))

    def on_restart(self, t, x, u, p):
        m, v, lo, hi = self._parts(x, u, p)
        return self._full(_band_mode(m, v, lo, hi), m, v)

class Saturation(_Band):
    """Saturation: ``y = min(max(u, lower), upper)``, element by element, by mode.

    The active branch of each element is its mode ``m``: ``y = upper`` for
    ``m = +1``, ``y = lower`` for ``m = -1``, ``y = u`` for ``m = 0``. The
    mode changes only at the events on ``u = upper`` and ``u = lower`` (and
    at restarts), so between events the output is smooth and an integrator
    behind the block integrates the clipped signal exactly.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; depends on ``u``

    States
    ------
    m : discrete, ``width`` modes in {-1, 0, +1} (below, inside, above); initial 0,
        set from ``u`` at the start of the run

    Parameters
    ----------
    lower, upper : the bounds, scalars or ``width`` values, ``lower < upper``
    width : number of elements (constructor argument)

    Notes
    -----
    Events, direction 0 (module notes for the names with ``width > 1``):
    ``upper`` (guard ``u - upper``: mode 0 <-> +1) and ``lower`` (guard
    ``u - lower``: mode 0 <-> -1).
    """

    def __init__(self, lower: Any, upper: Any, width: int = 1) -> None:
        super().__init__(lower, upper, width)

    def output(self, t, x, u, p):
        m, v, lo, hi = self._parts(x, u, p)
        return {"y": self._full(np.where(m > 0, hi, np.where(m < 0, lo, v)), m, v)}

    def describe(self) -> str:
        return f"clip u to [{self._default('lower')}, {self._default('upper')}]"


class DeadZone(_Band):
    """Dead zone: ``y = u - upper`` above ``upper``, ``u - lower`` below ``lower``, 0 between, by mode.

    The output is ``u - sat(u)`` for the saturation of :class:`Saturation`,
    with the same modes and events: ``y = u - upper`` for ``m = +1``,
    ``y = u - lower`` for ``m = -1``, ``y = 0`` for ``m = 0``.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; depends on ``u``

    States
    ------
    m : discrete, ``width`` modes in {-1, 0, +1} (below, inside, above); initial 0,
        set from ``u`` at the start of the run

    Parameters
    ----------
    lower, upper : the edges of the zone, scalars or ``width`` values, ``lower < upper``
    width : number of elements (constructor argument)

    Notes
    -----
    Events, direction 0: ``upper`` (guard ``u - upper``) and ``lower``
    (guard ``u - lower``), as for :class:`Saturation`.
    """

    def __init__(self, lower: Any, upper: Any, width: int = 1) -> None:
        super().__init__(lower, upper, width)

    def output(self, t, x, u, p):
        m, v, lo, hi = self._parts(x, u, p)
        return {"y": self._full(np.where(m > 0, v - hi, np.where(m < 0, v - lo, 0.0)), m, v)}

    def describe(self) -> str:
        return f"dead zone [{self._default('lower')}, {self._default('upper')}]"


class RateLimiter(_Elementwise):
    """Slew-rate limiter (Modelica's ``SlewRateLimiter``): ``y' = clip((u - y)/td, falling, rising)``.

    The output follows the input with a first-order lag of time constant
    ``td`` (small) whenever that needs a rate inside ``[falling, rising]``,
    and moves at the limiting rate otherwise. The active branch of the clip
    is the mode: ``y' = rising`` (``m = +1``), ``y' = falling``
    (``m = -1``), ``y' = (u - y)/td`` (``m = 0``).

    Why a state and a lag: a rate limiter that gives ``y = u`` exactly while
    the input's rate is within the limits would have to switch to
    ``y' = u'`` there, and a block sees ``u``, never ``u'``. The lag makes the
    limiter a proper continuous system (``y`` is a state, the output has no
    feedthrough, so it breaks algebraic loops); its tracking error is ``td``
    times the input's rate.

    Step response from ``y = 0`` to a step of height ``A > rising td`` at
    ``t = 0``: a ramp ``y = rising t`` until ``(A - y)/td = rising``, i.e.
    until ``t1 = A/rising - td``, then the exponential approach
    ``y = A - rising td exp(-(t - t1)/td)`` (rate ``rising`` at ``t1``: the
    two pieces join smoothly).

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``, ``depends_on=()``

    States
    ------
    y : continuous, ``width`` elements, initial value ``initial``
    m : discrete, ``width`` modes in {-1, 0, +1} (falling limit, lag, rising limit)

    Parameters
    ----------
    rising : the largest rate, a scalar or ``width`` values
    falling : the smallest rate (< ``rising``); None (default): ``-rising``, which
        then follows ``rising`` when it is swept (no ``falling`` parameter is declared)
    td : the lag's time constant, > 0
    width : number of elements (constructor argument)
    initial : initial output, scalar or (width,) (constructor argument)

    Notes
    -----
    Events, direction 0: ``rising`` (guard ``(u - y)/td - rising``: mode
    0 <-> +1) and ``falling`` (guard ``(u - y)/td - falling``: mode 0 <-> -1).

    References
    ----------
    Modelica Standard Library, ``Modelica.Blocks.Nonlinear.SlewRateLimiter``.
    """

    def __init__(self, rising: Any, falling: Any = None, td: Any = 1e-3, width: int = 1,
                 initial: Any = 0.0) -> None:
        super().__init__()
        owner = type(self).__name__
        values = {"rising": rising, "td": td} if falling is None else {"rising": rising, "falling": falling, "td": td}
        arrays = self._setup(width, **values)
        self._symmetric = falling is None
        w = self._width
        self.add_input("u", w)
        self.add_output("y", w, depends_on=())
        self.add_state("y", w, initial=check_initial(owner, "initial", initial, w))
        self.add_discrete_state("m", w, initial=0.0)
        self.add_param("rising", arrays["rising"])
        if not self._symmetric:
            self.add_param("falling", arrays["falling"])
        self.add_param("td", arrays["td"], positive=True)
        self.check_params(self.param_values())
        self._add_events([("rising", 0), ("falling", 0)])

    def check_params(self, p):
        if not self._symmetric:
            self._ordered(p, "falling", "rising")
            return
        b = np.ndim(p["rising"]) > self._ndims["rising"]
        self.require_params(p, self._param(p, "rising", b) > 0, ("rising",),
                            "rising > 0 (falling is -rising: falling < rising, element by element)")

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        x = self._signal(x, b)
        w = self._width
        rising = self._param(p, "rising", b)
        falling = -rising if self._symmetric else self._param(p, "falling", b)
        return x[:w], x[w:], rising, falling, self._param(p, "td", b), b

    def _rate(self, x, u, p):
        y, m, rising, falling, td, b = self._parts(x, u, p)
        return y, m, (self._signal(u["u"], b) - y) / td, rising, falling, b

    def output(self, t, x, u, p):
        return {"y": x[:self._width]}

    def deriv(self, t, x, u, p):
        y, m, v, rising, falling, _ = self._rate(x, u, p)
        return self._full(np.where(m > 0, rising, np.where(m < 0, falling, v)), y, v)

    def guards(self, t, x, u, p):
        y, m, v, rising, falling, _ = self._rate(x, u, p)
        g_rise, g_fall = _band_guards(m, v, falling, rising)
        return {**self._rows("rising", self._full(g_rise, y, v)), **self._rows("falling", self._full(g_fall, y, v))}

    def on_event(self, t, x, u, p, name):
        surface, i = self._event(name)
        y, m, v, rising, falling, b = self._rate(x, u, p)
        g = self._full(v - (rising if surface == "rising" else falling), y, v)[i]
        return _replace(self._signal(x, b), self._width + i, _band_event(m[i], g, surface == "rising"))

    def on_restart(self, t, x, u, p):
        y, m, v, rising, falling, b = self._rate(x, u, p)
        m_new = self._full(_band_mode(m, v, falling, rising), y, v)
        return np.concatenate([self._full(y, m_new), m_new])

    def describe(self) -> str:
        falling = f"-{self._default('rising')}" if self._symmetric else self._default("falling")
        return f"rate in [{falling}, {self._default('rising')}], td={self._default('td')}"


def _relay_initial(owner: str, value: Any, width: int) -> np.ndarray:
    try:
        booleans = np.asarray(value).dtype == bool           # False/True read as off/on
    except (TypeError, ValueError):
        booleans = False
    try:
        arr = check_initial(owner, "initial", np.asarray(value, dtype=float) if booleans else value, width)
    except ParameterError as exc:                            # the message and error name what was given
        raise ParameterError(str(exc), name="initial", value=value, block=owner) from None
    if not np.all((arr == 0) | (arr == 1)):
        raise ParameterError(f"{owner} parameter 'initial': got {value!r}, expected False/True (0/1: off/on), "
                             "a scalar or one per element", name="initial", value=value, block=owner)
    return arr


class Relay(_Elementwise):
    """Relay with hysteresis: on when ``u`` rises to ``on_threshold``, off when it falls to ``off_threshold``.

    ``y = on_value`` while the relay is on (mode ``m = 1``), ``off_value``
    while it is off (``m = 0``). The output is a function of the mode only:
    it changes only at events, so it has no direct feedthrough
    (``depends_on=()``) and a relay breaks an algebraic loop. Between the
    thresholds the relay keeps its state (hysteresis); with
    ``on_threshold == off_threshold`` it is an ideal relay.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``, ``depends_on=()``

    States
    ------
    m : discrete, ``width`` modes, 1 (on) or 0 (off); initial ``initial``, which
        only counts where ``u`` starts between the thresholds (beyond them the
        mode is set from ``u``)

    Parameters
    ----------
    on_threshold, off_threshold : scalars or ``width`` values, ``on_threshold >= off_threshold``
    on_value, off_value : the output when on and off, scalars or ``width`` values
    width : number of elements (constructor argument)
    initial : False/True or 0/1 (off/on), scalar or one per element (constructor argument)

    Notes
    -----
    Events: ``on`` (direction +1, guard ``u - on_threshold`` while off) and
    ``off`` (direction -1, guard ``u - off_threshold`` while on). The guard
    of the switch that cannot happen in the current state is held at a
    constant (-1 for ``on`` while on, +1 for ``off`` while off), so that an
    input wandering across the threshold it already passed fires nothing.
    """

    def __init__(self, on_threshold: Any, off_threshold: Any, on_value: Any = 1.0, off_value: Any = 0.0,
                 width: int = 1, initial: Any = False) -> None:
        super().__init__()
        owner = type(self).__name__
        arrays = self._setup(width, on_threshold=on_threshold, off_threshold=off_threshold, on_value=on_value,
                             off_value=off_value)
        w = self._width
        self.add_input("u", w)
        self.add_output("y", w, depends_on=())
        self.add_discrete_state("m", w, initial=_relay_initial(owner, initial, w))
        for name, arr in arrays.items():
            self.add_param(name, arr)
        self.check_params(self.param_values())
        self._add_events([("on", 1), ("off", -1)])

    def check_params(self, p):
        self._ordered(p, "off_threshold", "on_threshold", strict=False)

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        return (self._signal(x, b), self._signal(u["u"], b), self._param(p, "on_threshold", b),
                self._param(p, "off_threshold", b))

    def output(self, t, x, u, p):
        b = self._batched(x, {}, p)
        m = self._signal(x, b)
        y = np.where(m > 0.5, self._param(p, "on_value", b), self._param(p, "off_value", b))
        return {"y": self._full(y, m)}

    def guards(self, t, x, u, p):
        m, v, on, off = self._parts(x, u, p)
        g_on = np.where(m > 0.5, -1.0, _sided(v - on, False))
        g_off = np.where(m > 0.5, _sided(v - off, True), 1.0)
        return {**self._rows("on", self._full(g_on, m, v)), **self._rows("off", self._full(g_off, m, v))}

    def on_event(self, t, x, u, p, name):
        surface, i = self._event(name)
        m, v, on, off = self._parts(x, u, p)
        return _replace(m, i, np.full(np.shape(m[i]), 1.0 if surface == "on" else 0.0))

    def on_restart(self, t, x, u, p):
        m, v, on, off = self._parts(x, u, p)
        return self._full(np.where(v > on, 1.0, np.where(v < off, 0.0, m)), m, v)

    def describe(self) -> str:
        d = self._default
        return (f"on at u >= {d('on_threshold')} (y={d('on_value')}), "
                f"off at u <= {d('off_threshold')} (y={d('off_value')})")


class Switch(_Elementwise):
    """Switch: ``y = u0`` where ``u1 >= threshold``, else ``y = u2``, element by element, by mode.

    The mode ``m`` is 1 (pass ``u0``) or 0 (pass ``u2``); it changes only at
    the events on ``u1 = threshold`` (and at restarts). The output reads
    ``u0`` and ``u2``, not the control input ``u1``: a signal that only
    controls the switch does not make a feedthrough path.

    Ports
    -----
    u0 : input, width ``width``: passed where the control is at or above the threshold
    u1 : input, width ``width``: the control
    u2 : input, width ``width``: passed where the control is below the threshold
    y : output, width ``width``; depends on ``u0`` and ``u2``

    States
    ------
    m : discrete, ``width`` modes, 1 (``u0``) or 0 (``u2``); initial 1, so that a
        control starting exactly at the threshold passes ``u0``

    Parameters
    ----------
    threshold : scalar or ``width`` values
    width : number of elements (constructor argument)

    Notes
    -----
    Events: ``threshold`` (direction 0, guard ``u1 - threshold``: mode 1 <-> 0).
    """

    def __init__(self, threshold: Any = 0.0, width: int = 1) -> None:
        super().__init__()
        arrays = self._setup(width, threshold=threshold)
        w = self._width
        for name in ("u0", "u1", "u2"):
            self.add_input(name, w)
        self.add_output("y", w, depends_on=("u0", "u2"))
        self.add_discrete_state("m", w, initial=1.0)
        self.add_param("threshold", arrays["threshold"])
        self._add_events([("threshold", 0)])

    def _control(self, x, u, p):
        b = self._batched(x, u, p)
        m = self._signal(x, b)
        g = self._full(self._signal(u["u1"], b) - self._param(p, "threshold", b), m)
        return m, g

    def output(self, t, x, u, p):
        b = self._batched(x, u, p)
        m = self._signal(x, b)
        u0, u2 = self._signal(u["u0"], b), self._signal(u["u2"], b)
        return {"y": self._full(np.where(m > 0.5, u0, u2), m, u0, u2)}

    def guards(self, t, x, u, p):
        m, g = self._control(x, u, p)
        return self._rows("threshold", _sided(g, m > 0.5))

    def on_event(self, t, x, u, p, name):
        _, i = self._event(name)
        m, g = self._control(x, u, p)
        return _replace(m, i, np.where(g[i] > 0, 1.0, np.where(g[i] < 0, 0.0, 1.0 - m[i])))

    def on_restart(self, t, x, u, p):
        m, g = self._control(x, u, p)
        return self._full(np.where(g > 0, 1.0, np.where(g < 0, 0.0, m)), g)

    def describe(self) -> str:
        return f"u0 if u1 >= {self._default('threshold')} else u2"


class _SignMode(_Elementwise):
    """A mode ``s`` that follows the sign of ``u``, with one event per element at ``u = 0``."""

    def __init__(self, width: int, initial: float) -> None:
        super().__init__()
        self._setup(width)
        self.add_input("u", self._width)
        self.add_discrete_state("s", self._width, initial=initial)

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        m = self._signal(x, b)
        return m, self._full(self._signal(u["u"], b), m)

    def guards(self, t, x, u, p):
        m, v = self._parts(x, u, p)
        # Mode 0 (Sign only: u was exactly 0 at a restart): a guard positive on the surface that a
        # departure to either side makes negative.
        return self._rows("zero", np.where(m == 0, TINY - np.abs(v), _sided(v, m > 0)))

    def on_restart(self, t, x, u, p):
        m, v = self._parts(x, u, p)
        return self._full(np.where(v > 0, 1.0, np.where(v < 0, -1.0, m)), v)

class Abs(_SignMode):
    """Absolute value: ``y = s u`` with the mode ``s = +1`` or ``-1``, the sign of ``u``.

    The mode changes only at the events on ``u = 0`` (and at restarts), so
    an integrator behind the block integrates ``|u|`` exactly across the
    kink.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``; depends on ``u``

    States
    ------
    s : discrete, ``width`` modes in {-1, +1}; initial +1 (at ``u = 0`` either gives 0)

    Parameters
    ----------
    width : number of elements (constructor argument)

    Notes
    -----
    Events: ``zero`` (direction 0, guard ``u``: ``s -> -s``).
    """

    def __init__(self, width: int = 1) -> None:
        super().__init__(width, 1.0)
        self.add_output("y", self._width, depends_on=("u",))
        self._add_events([("zero", 0)])

    def output(self, t, x, u, p):
        m, v = self._parts(x, u, p)
        return {"y": m * v}

    def on_event(self, t, x, u, p, name):
        _, i = self._event(name)
        m, v = self._parts(x, u, p)
        return _replace(m, i, np.where(v[i] > 0, 1.0, np.where(v[i] < 0, -1.0, _across(m[i]))))

    def describe(self) -> str:
        return "|u|"


class Sign(_SignMode):
    """Sign: ``y = s``, the mode ``s`` in {-1, 0, +1} following the sign of ``u`` (``sign(0) = 0``, as numpy).

    The output is a function of the mode only: it changes only at the events
    on ``u = 0`` (and at restarts), so it has no direct feedthrough
    (``depends_on=()``). The mode is 0 only where ``u`` is exactly 0 at a
    restart (an input held at 0 gives 0); a crossing of zero sets it to the
    sign of ``u`` just past the crossing.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``, ``depends_on=()``

    States
    ------
    s : discrete, ``width`` modes in {-1, 0, +1}; initial 0, set from ``u`` at the start of the run

    Parameters
    ----------
    width : number of elements (constructor argument)

    Notes
    -----
    Events: ``zero`` (direction 0, guard ``u``: ``s`` becomes the sign of
    ``u`` just past the crossing; on an exact zero there, ``-s``). In mode
    0 the guard is ``tiny - |u|``, so that ``u`` leaving 0 to either side
    fires and sets the mode to its sign.
    """

    def __init__(self, width: int = 1) -> None:
        super().__init__(width, 0.0)
        self.add_output("y", self._width, depends_on=())
        self._add_events([("zero", 0)])

    def output(self, t, x, u, p):
        return {"y": x}

    def on_event(self, t, x, u, p, name):
        _, i = self._event(name)
        m, v = self._parts(x, u, p)
        return _replace(m, i, np.where(v[i] > 0, 1.0, np.where(v[i] < 0, -1.0, _across(m[i]))))

    def describe(self) -> str:
        return "sign(u)"


class MinMax(_Elementwise):
    """Minimum or maximum of ``n`` inputs, element by element: ``y = u_k``, ``k`` the active input (the mode).

    The mode of each element is the index ``k`` of the input that is
    smallest (``kind="min"``) or largest (``kind="max"``). It changes only
    when another input overtakes the active one (an event) and at restarts,
    so an integrator behind the block integrates the envelope exactly. On
    ties the active input stays; at a restart where several inputs are
    strictly beyond the active one, the lowest index among the extreme ones
    is taken.

    Ports
    -----
    u0 ... u{n-1} : inputs, width ``width``
    y : output, width ``width``; depends on every input

    States
    ------
    m : discrete, ``width`` modes, the index of the active input; initial 0,
        set from the inputs at the start of the run

    Parameters
    ----------
    kind : "min" or "max" (constructor argument)
    n : number of inputs, >= 1 (constructor argument)
    width : number of elements (constructor argument)

    Notes
    -----
    Events: one per input ``j`` (and element): ``u{j}`` (``u{j}_{i}`` with
    ``width > 1``), direction +1, guard ``u_j - u_k`` for ``"max"``
    (``u_k - u_j`` for ``"min"``), ``k`` the active input: it rises through
    zero when ``u_j`` overtakes, and the mode becomes ``j``. The guard of the
    active input itself is 0.
    """

    def __init__(self, kind: str, n: int, width: int = 1) -> None:
        super().__init__()
        if not isinstance(kind, str) or kind not in ("min", "max"):     # an array's `in` would be elementwise
            raise ParameterError(f"MinMax parameter 'kind': got {kind!r}, expected 'min' or 'max'",
                                 name="kind", value=kind, block="MinMax")
        self.kind = kind
        self._n = check_count("MinMax", "n", n, maximum=MAX_PORTS)
        self._setup(width)
        w = self._width
        self._inputs_names = [f"u{j}" for j in range(self._n)]
        for name in self._inputs_names:
            self.add_input(name, w)
        self.add_output("y", w, depends_on=tuple(self._inputs_names))
        self.add_discrete_state("m", w, initial=0.0)
        self._add_events([(name, 1) for name in self._inputs_names], sep="_" if w > 1 else "")

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        m = self._signal(x, b)
        vals = [self._signal(u[name], b) for name in self._inputs_names]
        active = vals[-1]
        for j in range(self._n - 2, -1, -1):
            active = np.where(m == j, vals[j], active)
        return m, vals, self._full(active, m, *vals)

    def _lead(self, v, active):
        """How far ``v`` is beyond the active input, in the direction of the extreme sought."""
        return v - active if self.kind == "max" else active - v

    def output(self, t, x, u, p):
        return {"y": self._parts(x, u, p)[2]}

    def guards(self, t, x, u, p):
        m, vals, active = self._parts(x, u, p)
        g = {}
        for name, v in zip(self._inputs_names, vals, strict=True):
            g.update(self._rows(name, self._full(_sided(self._lead(v, active), False), active)))
        return g

    def on_event(self, t, x, u, p, name):
        j_name, i = self._event(name)
        j = self._inputs_names.index(j_name)
        m, vals, active = self._parts(x, u, p)
        g = self._full(self._lead(vals[j], active), active)[i]
        return _replace(m, i, np.where(g >= 0, float(j), m[i]))

    def on_restart(self, t, x, u, p):
        m, vals, active = self._parts(x, u, p)
        # The extreme input and its index, as np.argmax/np.argmin give them (the lowest index among
        # equal values; the first NaN, which they take as the extreme), one comparison per input.
        full = [self._full(v, active) for v in vals]
        best, extreme = 0.0, full[0]
        for j in range(1, self._n):
            v = full[j]
            beyond = v > extreme if self.kind == "max" else v < extreme
            better = np.logical_or(beyond, np.logical_and(np.isnan(v), np.logical_not(np.isnan(extreme))))
            best = np.where(better, float(j), best)
            extreme = np.where(better, v, extreme)
        return np.where(self._lead(extreme, active) > 0, best, self._full(m, active))

    def describe(self) -> str:
        return f"{self.kind}(u0..u{self._n - 1})"


class Quantizer(_Elementwise):
    """Quantizer: ``y = step k`` with the level ``k`` (the mode) = ``round(u/step)``, element by element.

    ``round`` is numpy's, half to even, at the start of a run and where the
    input jumps; while ``u`` moves continuously the level changes at the
    events ``u = (k + 1/2) step`` (up) and ``u = (k - 1/2) step`` (down), and
    an input that stops exactly on a half-way point keeps the level it
    came from. An integrator behind the block integrates the staircase
    exactly.

    Ports
    -----
    u : input, width ``width``
    y : output, width ``width``, ``depends_on=()`` (the output is a function of the level)

    States
    ------
    k : discrete, ``width`` levels (integers stored as floats); initial 0, set
        from ``u`` at the start of the run

    Parameters
    ----------
    step : the quantization interval, > 0, a scalar or ``width`` values
    width : number of elements (constructor argument)

    Notes
    -----
    Events: ``up`` (direction +1, guard ``u - (k + 1/2) step``: ``k -> k + 1``)
    and ``down`` (direction -1, guard ``u - (k - 1/2) step``: ``k -> k - 1``).
    """

    def __init__(self, step: Any, width: int = 1) -> None:
        super().__init__()
        arrays = self._setup(width, step=step)
        w = self._width
        self.add_input("u", w)
        self.add_output("y", w, depends_on=())
        self.add_discrete_state("k", w, initial=0.0)
        self.add_param("step", arrays["step"], positive=True)
        self._add_events([("up", 1), ("down", -1)])

    def _parts(self, x, u, p):
        b = self._batched(x, u, p)
        k = self._signal(x, b)
        v = self._signal(u["u"], b)
        return k, self._full(v, k), self._param(p, "step", b)

    def output(self, t, x, u, p):
        b = self._batched(x, {}, p)
        k = self._signal(x, b)
        return {"y": self._full(k * self._param(p, "step", b), k)}

    def guards(self, t, x, u, p):
        k, v, step = self._parts(x, u, p)
        return {**self._rows("up", self._full(_sided(v - (k + 0.5) * step, False), v)),
                **self._rows("down", self._full(_sided(v - (k - 0.5) * step, True), v))}

    def on_event(self, t, x, u, p, name):
        surface, i = self._event(name)
        k, v, step = self._parts(x, u, p)
        if surface == "up":
            g = self._full(v - (k + 0.5) * step, v)[i]
            new = np.where(g >= 0, k[i] + 1.0, k[i])
        else:
            g = self._full(v - (k - 0.5) * step, v)[i]
            new = np.where(g <= 0, k[i] - 1.0, k[i])
        return _replace(k, i, new)

    def on_restart(self, t, x, u, p):
        k, v, step = self._parts(x, u, p)
        level = np.rint(v / step)          # np.round to 0 decimals (half to even)
        # One correction keeps the level consistent with the thresholds the guards use.
        level = np.where(v > (level + 0.5) * step, level + 1.0, np.where(v < (level - 0.5) * step, level - 1.0, level))
        beyond = np.logical_or(v > (k + 0.5) * step, v < (k - 0.5) * step)
        return self._full(np.where(beyond, level, k), v)

    def describe(self) -> str:
        return f"step * round(u/step), step={self._default('step')}"
