"""Sources: blocks without inputs whose output is a function of time.

When ``t`` is an array of shape ``(B,)`` (one time per batch column) each
source returns ``(width, B)``; for a float ``t``, ``(width,)``. Parameters
that are arrays give one value per output element.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blockflow import Block, ScalarForm
from blockflow.model import Constant, Source  # noqa: F401  (one class each, shared with the engine)

from ._util import as_width, check_array, common_width, fmt, lift, unbatched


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
