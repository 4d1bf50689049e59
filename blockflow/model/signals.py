"""Signals given as functions of time, and the conversion of user inputs
(blocks, functions of t, constants) into source blocks.

:class:`TimeSignal` is the engine's own source block: it feeds a diagram's
exposed inputs when :func:`blockflow.simulate` is given ``inputs=``, and the
library's ``blocks.Source`` is built on it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import ParameterError
from .block import Block, ScalarForm
from .checks import real_array
from .shapes import fit, probe


def _scalar(value) -> float:
    """A function's one-element result as a float (generated code); anything
    else raises, and the plain plan then names the block."""
    if isinstance(value, (float, int)):    # numpy's float64 is a float too
        return float(value)
    if np.iscomplexobj(value):
        raise ValueError(f"returned complex {value!r}, expected a real number")
    arr = np.asarray(value, dtype=float)
    if arr.size != 1:
        raise ValueError(f"returned {arr.size} values, expected one")
    return float(arr.reshape(-1)[0])


class TimeSignal(Block):
    """A signal given as any function of time, ``y = func(t)``.

    ``func`` is called with a float ``t`` during integration and, when signals
    are recomputed after a solve, with an array of times; a function that only
    handles floats (``lambda t: 1.0 if t < 2 else 0.0``) raises there, and
    is then called once per sample (with a
    :class:`~blockflow.errors.BlockflowWarning`).

    Ports
    -----
    y : width (output; no inputs)

    Parameters
    ----------
    func : callable
        ``func(t)`` returns a scalar (broadcast to ``width``) or ``width`` values.
    width : int, optional
        Output width; inferred from ``func(0.0)`` when omitted.
    """

    def __init__(self, func: Callable[[Any], Any], width: int | None = None) -> None:
        super().__init__()
        owner = type(self).__name__
        if not callable(func):
            raise ParameterError(f"{owner} parameter 'func': got {func!r}, expected a callable of t")
        width, scalar_valued = probe(owner, func, (0.0,), width, "func(0.0)")
        self.func = func
        self._scalar_valued = scalar_valued
        self.add_output("y", int(width), depends_on=())

    def output(self, t, x, u, p):
        width = self._outputs["y"].width
        value = self.func(t)
        if t.__class__ is float or np.ndim(t) == 0:
            if value.__class__ is float and width == 1 and x.ndim == 1:   # the common case, kept cheap
                return {"y": np.array((value,))}
            y = self._shaped(value, (), width)
            if x.ndim > 1:   # one time for a whole batch (a parameter batch, SDE paths)
                y = np.broadcast_to(y[:, np.newaxis], (width, *x.shape[1:]))
            return {"y": y}
        # An array of times; a function that does not broadcast over it raises,
        # and the engine then calls it once per time.
        return {"y": self._shaped(value, np.shape(t), width)}

    def scalar_form(self, p):
        if self._outputs["y"].width != 1 or not self._scalar_valued:
            return None
        return ScalarForm(outputs={"y": ["{scalar}({f}({t}))"]}, names={"f": self.func, "scalar": _scalar})

    def _shaped(self, value, batch: tuple[int, ...], width: int) -> np.ndarray:
        return fit(value, width, batch, self._scalar_valued, f"{type(self).__name__} output 'y'")

    def describe(self) -> str:
        return getattr(self.func, "__name__", "function of t")


class ConstantSignal(Block):
    """A constant signal, ``y = value``.

    Ports
    -----
    y : len(value) (output; no inputs)

    Parameters
    ----------
    value : float or array
    """

    def __init__(self, value: Any) -> None:
        super().__init__()
        value = np.atleast_1d(real_array(value, owner=type(self).__name__, name="value",
                                         expected="a real number or vector"))
        if value.ndim != 1 or value.size == 0:
            raise ParameterError(
                f"{type(self).__name__}: parameter 'value' got shape {value.shape}, expected a scalar or a vector",
                name="value", value=value, block=type(self).__name__)
        self.add_output("y", value.size, depends_on=())
        self.add_param("value", value)

    def output(self, t, x, u, p):
        value = p["value"]
        if x.ndim > value.ndim:   # a batch run with one value for all columns
            value = np.broadcast_to(value[:, np.newaxis], (value.shape[0], *x.shape[1:]))
        return {"y": value}

    def describe(self) -> str:
        return np.array2string(self._params["value"].default, precision=4)


def as_source(name: str, value: Any, width: int) -> Block:
    """Turn what a user passes for diagram input ``name`` into a source block."""
    if isinstance(value, Block):
        block = value
    elif callable(value):
        block = TimeSignal(value, width=width)
    else:
        try:
            block = ConstantSignal(value)
        except (TypeError, ValueError):
            raise ParameterError(
                f"input {name!r}: got {value!r}, expected a source block, a function of t or a number"
            ) from None
    if block.inputs or "y" not in block.outputs:
        raise ParameterError(
            f"input {name!r}: {type(block).__name__} is not a source; expected a block with no inputs and an output 'y'"
        )
    if block.outputs["y"].width != width:
        raise ParameterError(
            f"input {name!r}: the source has width {block.outputs['y'].width}, expected width {width}"
        )
    return block


__all__ = ["ConstantSignal", "TimeSignal", "as_source"]
