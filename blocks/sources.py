"""Sources: blocks without inputs whose output is a function of time.

When ``t`` is an array of shape ``(B,)`` (one time per batch column) each
source returns ``(width, B)``; for a float ``t``, ``(width,)``. Parameters
that are arrays give one value per output element.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from blockflow import Block, LinearForm, ParameterError, ScalarForm, TimeSignal

from ._util import as_width, check_array, check_count, common_width, fmt, lift, unbatched


class _TimeFunction(Block):
    """A source whose parameters are each a scalar or an array of one common width."""

    def __init__(self, **values: Any) -> None:
        super().__init__()
        owner = type(self).__name__
        arrays = {name: check_array(owner, name, value, max_ndim=1) for name, value in values.items()}
        self._width = common_width(owner, arrays)
        self._names = tuple(arrays)
        self._ndims = [a.ndim for a in arrays.values()]
        self.add_output("y", self._width)
        for name, value in arrays.items():
            self.add_param(name, value)

    def _lifted(self, t, p, x=None) -> list[np.ndarray]:
        return lift(t, [p[name] for name in self._names], self._ndims, x)

    def _default(self, name: str) -> str:
        return fmt(self.param_values()[name])


def _field(p, name: str) -> str:
    """The scalar form field of a one-element parameter: ``{p[name]}``, or ``{p[name][0]}`` for an array."""
    return f"{{p[{name}]}}" if np.ndim(p[name]) == 0 else f"{{p[{name}][0]}}"


class Constant(_TimeFunction):
    """Constant signal: ``y = value``.

    Ports
    -----
    y : output, width 1 for a scalar ``value``, else ``len(value)``

    Parameters
    ----------
    value : scalar or 1-D array
    """

    def __init__(self, value: Any) -> None:
        super().__init__(value=value)

    def output(self, t, x, u, p):
        (value,) = self._lifted(t, p, x)
        return {"y": as_width(value, self._width, t, x)}

    def linear_form(self, p):
        if not unbatched(self, p):
            return None
        value = np.broadcast_to(p["value"], (self._width,))
        return LinearForm(C={"y": np.zeros((self._width, 0))}, D={}, y0={"y": np.array(value)})

    def describe(self) -> str:
        return f"value={self._default('value')}"


class Step(_TimeFunction):
    """Step: ``y = initial`` for ``t < time``, ``y = final`` for ``t >= time``.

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

    def scalar_form(self, p):
        if self._width != 1 or not unbatched(self, p):
            return None
        time, initial, final = (_field(p, k) for k in ("time", "initial", "final"))
        return ScalarForm(outputs={"y": [f"({final} if {{t}} >= {time} else {initial})"]})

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

    def scalar_form(self, p):
        if self._width != 1 or not unbatched(self, p):
            return None
        a, w, ph, b = (_field(p, k) for k in ("amplitude", "omega", "phase", "bias"))
        return ScalarForm(outputs={"y": [f"{b} + {a} * math.sin({w} * {{t}} + {ph})"]})

    def describe(self) -> str:
        d = self._default
        return f"{d('bias')} + {d('amplitude')} sin({d('omega')} t + {d('phase')})"


class Source(TimeSignal):
    """Any function of time: ``y = func(t)``.

    ``func`` is called with a float ``t`` while integrating and with an array
    of times of shape ``(B,)`` when signals are recomputed after a solve or in
    batch runs. It may return a scalar (broadcast to the width), ``width``
    values, a ``(width, B)`` array, a list such as ``[np.sin(t), 1.0]`` or,
    for width 1, ``(B,)`` (e.g. ``np.sin(3 * t)``). A function that only
    handles floats (``lambda t: 1.0 if t < 2 else 0.0``) is then called once
    per time. ``func`` is called once with ``t = 0.0`` when the block is made,
    to infer the width when it is None. The block has no parameters.

    Ports
    -----
    y : output, width ``width``

    Parameters
    ----------
    func : callable of t
    width : output width, inferred from ``func(0.0)`` when None
    """

    def __init__(self, func: Callable[[Any], Any], width: int | None = None) -> None:
        if not callable(func):
            raise ParameterError(f"Source parameter 'func': got {func!r}, expected a callable of t",
                                 name="func", value=func, block="Source")
        if width is not None:
            check_count("Source", "width", width)
        super().__init__(func, width)

    def describe(self) -> str:
        return f"func={getattr(self.func, '__name__', repr(self.func))}"
