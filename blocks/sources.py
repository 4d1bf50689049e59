"""Sources: blocks without inputs whose output is a function of time.

When ``t`` is an array of shape ``(B,)`` (one time per batch column) each
source returns ``(width, B)``; for a float ``t``, ``(width,)``. Parameters
that are arrays give one value per output element.

Sources whose output jumps (:class:`Step`, :class:`Pulse`) or kinks
(:class:`Ramp`) declare those times with ``breakpoints(t0, t1, p)``: the
solver lands on each and restarts there. Their ``output`` is consistent with
those times to the last bit: the value after the jump at the breakpoint
itself, the value before it at every earlier time (``nextafter(t_b, -inf)``
included).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blockflow import Block, ParameterError
from blockflow.model import Constant, Source  # noqa: F401  (one class each, shared with the engine)

from ._util import as_width, check_array, common_width, fmt, lift


class _TimeFunction(Block):
    """A source whose parameters are each a scalar or an array of one common width."""

    #: Parameters whose every value (overrides included) must be > 0.
    _positive: tuple[str, ...] = ()

    def __init__(self, **values: Any) -> None:
        super().__init__()
        owner = type(self).__name__
        arrays = {name: check_array(owner, name, value, max_ndim=1) for name, value in values.items()}
        self._width = common_width(owner, arrays)
        self._names = tuple(arrays)
        self._ndims = [a.ndim for a in arrays.values()]
        self.add_output("y", self._width)
        for name, value in arrays.items():
            self.add_param(name, value, positive=name in self._positive)

    def _lifted(self, t, p, x=None) -> list[np.ndarray]:
        return lift(t, [p[name] for name in self._names], self._ndims, x)

    def _default(self, name: str) -> str:
        return fmt(self.param_values()[name])


def _in_span(times: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The distinct values of ``times`` (any shape: elements, batch variants) in ``(t0, t1]``, sorted."""
    times = np.asarray(times, dtype=float).ravel()
    return np.unique(times[(times > t0) & (times <= t1)])


class Step(_TimeFunction):
    """Step: ``y = initial`` for ``t < time``, ``y = final`` for ``t >= time``.

    The step time is a breakpoint (the solver lands on it and restarts): at
    ``t = time`` exactly the output is ``final``, at every earlier time
    ``initial``. With one step time per element, or swept over a batch, every
    one of them is a breakpoint.

    Ports
    -----
    y : output, width 1, or the length of the array parameters

    Parameters
    ----------
    time : step time, scalar or one per element
    initial : value before the step, scalar or array
    final : value from the step time on, scalar or array
    """

    def __init__(self, time: Any = 0.0, initial: Any = 0.0, final: Any = 1.0) -> None:
        super().__init__(time=time, initial=initial, final=final)

    def output(self, t, x, u, p):
        time, initial, final = self._lifted(t, p, x)
        return {"y": as_width(np.where(t >= time, final, initial), self._width, t, x)}

    def breakpoints(self, t0, t1, p):
        return _in_span(p["time"], t0, t1)

    def describe(self) -> str:
        return f"{self._default('initial')} -> {self._default('final')} at t={self._default('time')}"


class Sine(_TimeFunction):
    """Sine wave: ``y = bias + amplitude sin(omega t + phase)``.

    ``omega`` is the angular frequency in rad/s (``2 pi f`` for ``f`` in Hz)
    and ``phase`` is in rad.

    Ports
    -----
    y : output, width 1, or the length of the array parameters

    Parameters
    ----------
    amplitude, omega, phase, bias : scalars, or arrays of one length (one value per element)
    """

    def __init__(self, amplitude: Any = 1.0, omega: Any = 1.0, phase: Any = 0.0, bias: Any = 0.0) -> None:
        super().__init__(amplitude=amplitude, omega=omega, phase=phase, bias=bias)

    def output(self, t, x, u, p):
        amplitude, omega, phase, bias = self._lifted(t, p, x)
        return {"y": as_width(bias + amplitude * np.sin(omega * t + phase), self._width, t, x)}

    def describe(self) -> str:
        d = self._default
        return f"{d('bias')} + {d('amplitude')} sin({d('omega')} t + {d('phase')})"


class Ramp(_TimeFunction):
    """Ramp: ``y = initial + slope max(t - start, 0)``.

    ``y = initial`` up to ``t = start``, then rising (or falling, for a
    negative ``slope``) at ``slope`` per second. The output is continuous; its
    kink at ``start`` is a breakpoint, so that the solver lands on it and an
    integrator behind the ramp is integrated exactly.

    Ports
    -----
    y : output, width 1, or the length of the array parameters

    Parameters
    ----------
    slope : rate of change after the start, per second; scalar or one per element
    start : time the ramp starts, scalar or one per element
    initial : value up to the start, scalar or one per element
    """

    def __init__(self, slope: Any, start: Any = 0.0, initial: Any = 0.0) -> None:
        super().__init__(slope=slope, start=start, initial=initial)

    def output(self, t, x, u, p):
        slope, start, initial = self._lifted(t, p, x)
        return {"y": as_width(initial + slope * np.maximum(t - start, 0.0), self._width, t, x)}

    def breakpoints(self, t0, t1, p):
        return _in_span(p["start"], t0, t1)

    def describe(self) -> str:
        d = self._default
        return f"{d('initial')} + {d('slope')} max(t - {d('start')}, 0)"


#: The most edges of one pulse train in a time span (each is a solver restart).
MAX_EDGES = 10**7


def _rise(k, period, delay):
    """Time of rising edge ``k`` of a pulse train: ``delay + k period``, from the integer ``k``.

    The one expression that :meth:`Pulse.output` and :meth:`Pulse.breakpoints`
    both evaluate, so that an edge time is the same float in both.
    """
    return k * period + delay


def _fall(k, period, width, delay):
    """Time of falling edge ``k``: rising edge ``k`` plus the pulse width."""
    return _rise(k, period, delay) + width


def _last_edge(t, edge, guess):
    """The largest integer ``k`` (as a float) with ``edge(k) <= t``.

    ``guess`` is the real quotient that ``k`` is the floor of (``(t - delay) / period``
    for the rising edges); its rounding puts the floor at most one off, and
    comparing against the exact edge expression (twice each way) corrects it.
    ``edge`` is non-decreasing in ``k``, so the result is exact.
    """
    k = np.floor(guess)
    for _ in range(2):
        k = np.where(edge(k) > t, k - 1.0, k)
    for _ in range(2):
        k = np.where(edge(k + 1.0) <= t, k + 1.0, k)
    return k


class Pulse(_TimeFunction):
    """Pulse train: ``y = amplitude`` during each pulse, ``y = 0`` between them.

    Pulse ``k = 0, 1, 2, ...`` rises at ``r_k = delay + k period`` and falls at
    ``f_k = r_k + width``::

        y = amplitude  for  r_k <= t < f_k  (some k >= 0),
        y = 0          otherwise (before ``delay`` too).

    ``width`` is the pulse duration in seconds (not a percentage, and not a
    port width), ``0 < width < period``. Every rising and falling edge is a
    breakpoint: the solver lands on each and restarts, so a 0.01 s pulse in a
    100 s run is integrated exactly. Edge times are computed from the integer
    ``k`` (never by adding up periods), the same way in ``output`` and
    ``breakpoints``: at an edge time ``output`` gives the value after the
    jump, at every earlier time (``nextafter(edge, -inf)`` included) the value
    before it. The baseline between pulses is 0; add a :class:`Constant` for
    another.

    Ports
    -----
    y : output, width 1, or the length of the array parameters

    Parameters
    ----------
    amplitude : value during a pulse, scalar or one per element
    period : time from one rising edge to the next, > 0; scalar or one per element
    width : pulse duration in seconds, ``0 < width < period``; scalar or one per element
    delay : time of the first rising edge (any real number; a negative delay
        starts the train before t = 0), scalar or one per element
    """

    _positive = ("period", "width")

    def __init__(self, amplitude: Any, period: Any, width: Any, delay: Any = 0.0) -> None:
        super().__init__(amplitude=amplitude, period=period, width=width, delay=delay)
        self.check_params(self.param_values())

    def check_params(self, p):
        _, period, width, _ = self._lifted(0.0, p)
        self.require_params(p, width < period, ("period", "width"),
                            "0 < width < period (width is the pulse duration in seconds)")

    def output(self, t, x, u, p):
        amplitude, period, width, delay = self._lifted(t, p, x)
        k = _last_edge(t, lambda k: _rise(k, period, delay), (t - delay) / period)
        on = np.logical_and(k >= 0.0, t < _fall(k, period, width, delay))
        return {"y": as_width(np.where(on, amplitude, 0.0), self._width, t, x)}

    def breakpoints(self, t0, t1, p):
        self.check_params(p)            # breakpoints may be asked with any p
        _, period, width, delay = np.broadcast_arrays(*self._lifted(0.0, p))
        # One list of edges per distinct (period, width, delay): a batch that sweeps only the amplitude
        # has one.
        timings = np.unique(np.stack([period.ravel(), width.ravel(), delay.ravel()], axis=1), axis=0)
        t0, t1 = float(t0), float(t1)
        found = [np.zeros(0)]
        for per, wid, dly in timings:
            edges = [(lambda k, per=per, dly=dly: _rise(k, per, dly), dly),
                     (lambda k, per=per, wid=wid, dly=dly: _fall(k, per, wid, dly), dly + wid)]
            for edge, first in edges:
                lo = max(_last_edge(t0, edge, (t0 - first) / per) + 1, 0.0)
                hi = _last_edge(t1, edge, (t1 - first) / per)
                if hi - lo + 1 > MAX_EDGES:
                    raise ParameterError(
                        f"Pulse: period {per:g} gives {hi - lo + 1:.3g} edges in ({t0:g}, {t1:g}], more than the "
                        f"{MAX_EDGES:,} a run may stop at; use a longer period or a shorter span",
                        name="period", value=per, block="Pulse")
                lo, hi = int(lo), int(hi)
                if hi >= lo:
                    found.append(edge(np.arange(lo, hi + 1, dtype=float)))
        return np.unique(np.concatenate(found))

    def describe(self) -> str:
        d = self._default
        return f"{d('amplitude')} for {d('width')} s every {d('period')} s from t={d('delay')}"


class Clock(_TimeFunction):
    """Clock: ``y = t``, the simulation time.

    The constructor takes no arguments (so the docstring has no Parameters
    section); in a batch each column gets its own time.

    Ports
    -----
    y : output, width 1
    """

    def __init__(self) -> None:
        super().__init__()

    def output(self, t, x, u, p):
        return {"y": as_width(np.asanyarray(t)[np.newaxis, ...], 1, t, x)}

    def describe(self) -> str:
        return "y = t"
