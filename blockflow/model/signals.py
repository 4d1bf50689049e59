"""Sources the engine needs itself, and the conversion of user inputs
(blocks, functions of t, constants) into source blocks.

:class:`Source` (any function of time) and :class:`Constant` feed a
diagram's exposed inputs when :func:`blockflow.simulate` is given
``inputs=``; they are the library's ``blocks.Source`` and ``blocks.Constant``
too (one class each), and keep their old engine names ``TimeSignal`` and
``ConstantSignal``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import FileFormatError, ParameterError
from ..io.expressions import CONSTANTS, FUNCTIONS, Expression
from .block import Block
from .checks import check_array, check_count, fmt
from .opaque_calls import opaque
from .shapes import fit, probe


def call_function(block: Block, func: Any, args: Sequence[Any], x: np.ndarray, size: int) -> Any:
    """``func(*args)`` as a ``Source`` or ``Function`` calls its function, numbers or traced.

    On numbers (the plain plan) it is the call itself. While the compiler
    traces the block (``x`` holds the tracer's symbols) an
    :class:`~blockflow.Expression` is numpy code and traces through, its
    parameters symbols like every other; any other callable is not traced
    but becomes one opaque node of the graph, calling ``func`` on the
    arguments (``size`` values: one for a scalar-valued function, else the
    width), which the compiled backend compiles with numba where it can.

    Parameters
    ----------
    block : Block
        The calling block (its class names the node).
    func : callable
        The block's function.
    args : sequence
        The arguments: ``t``, inputs, parameter values.
    x : ndarray
        The block's states, only looked at for their dtype (object while traced).
    size : int
        How many values ``func`` returns.

    Returns
    -------
    object
        What ``func`` returned, or the traced array of the opaque node's ``size`` values.
    """
    if not x.dtype.hasobject or isinstance(func, Expression):
        return func(*args)
    name = getattr(func, "__name__", type(func).__name__)
    return opaque(func, *args, size=size, label=f"{type(block).__name__}.func {name}")


def block_function(block: Block, func: Any, args: Sequence[str], params: Mapping[str, Any] | None
                   ) -> tuple[Any, tuple[str, ...]]:
    """A ``Source``'s or ``Function``'s ``func`` as the block calls it; the parameters it names, declared.

    A string (or an :class:`~blockflow.Expression`) becomes an expression of
    ``args`` followed by the parameter names, so ``"a*sin(w*t)"`` with
    ``params={"a": 0.5, "w": 16.1}`` reads the block's parameters ``a`` and
    ``w`` (overridable at simulate time, swept like any other parameter),
    which are declared on ``block`` here. A callable is returned as it is;
    it takes no parameters.

    Parameters
    ----------
    block : Block
        The block being constructed; its parameters are added to it.
    func : callable, str or Expression
        What the user gave.
    args : sequence of str
        The names the block passes first, in call order (``t``, its inputs).
    params : mapping of str to float, or None
        The expression's scalar parameters by name.

    Returns
    -------
    func : callable
        The callable, or an :class:`~blockflow.Expression` of ``(*args, *names)``.
    names : tuple of str
        The parameter names, in the order they follow ``args``.

    Raises
    ------
    ParameterError
        If a parameter name is not an identifier, is taken by an argument, a
        constant or a function of the language, or its value is not a real
        scalar; if parameters are given with a callable; or if the expression
        is not one of the language.
    """
    owner = type(block).__name__
    names: tuple[str, ...] = ()
    if params is not None:
        if not isinstance(params, Mapping):
            raise ParameterError(f"{owner} parameter 'params': got {params!r}, expected a dict of names to "
                                 "numbers, e.g. {'a': 0.5, 'w': 16.1}", name="params", value=params, block=owner)
        names = tuple(params)
        for name in names:
            taken = name in args or name in CONSTANTS or name in FUNCTIONS
            if not isinstance(name, str) or not name.isidentifier() or name.startswith("__") or taken:
                raise ParameterError(
                    f"{owner} parameter 'params': the name {name!r} "
                    + ("is taken by an argument, a constant or a function of the expression language"
                       if taken else "is not an identifier") + "; choose another", name="params", value=name,
                    block=owner)
    if isinstance(func, str | Expression):
        try:
            func = Expression(func.text if isinstance(func, Expression) else func, (*args, *names))
        except FileFormatError as exc:
            raise ParameterError(f"{owner} parameter 'func': {exc}", name="func", value=func, block=owner) from None
    elif names:
        raise ParameterError(f"{owner} parameter 'params': parameters are read by an expression func, got the "
                             f"callable {func!r}; write func as an expression string such as 'a*sin(w*t)'",
                             name="params", value=params, block=owner)
    for name in names:
        check_array(owner, name, params[name], max_ndim=0)
        block.add_param(name, params[name])
    return func, names


class Source(Block):
    """Any function of time: ``y = func(t)``.

    ``func`` is called with a float ``t`` while integrating and with an array
    of times of shape ``(B,)`` when signals are recomputed after a solve or in
    batch runs. It may return a scalar (broadcast to the width), ``width``
    values, a ``(width, B)`` array, a list such as ``[np.sin(t), 1.0]`` or,
    for width 1, ``(B,)`` (e.g. ``np.sin(3 * t)``). A function that only
    handles floats (``lambda t: 1.0 if t < 2 else 0.0``) raises on an array
    of times, and is then called once per time (with a
    :class:`~blockflow.errors.BlockflowWarning`). ``func`` is called once
    with ``t = 0.0`` when the block is made, to infer the width when it is
    None. Its parameters are those an expression ``func`` names
    (``params``); a callable ``func`` has none. It is ``blocks.Source`` and
    ``blockflow.TimeSignal`` (the engine feeds a diagram's exposed inputs
    given as functions with it).

    A function that jumps (a pulse written as a lambda, a table of steps)
    says where with ``breakpoints``: the solver lands on each of those times
    and restarts there, as at a ``Step``, so a short pulse is never stepped
    over and the values recorded on each side of the jump are the function's
    own. Without them an adaptive step may cross a 50 ms pulse without ever
    evaluating inside it. As for ``Step``, ``func`` at a breakpoint gives the
    value after the jump (``1.0 if 2 <= t < 2.05 else 0.0`` jumps at 2 and
    2.05).

    When the compiler traces the block, an expression ``func`` (a string)
    is numpy code and traces into the block's graph, its parameters
    symbols; a Python callable is not looked into: it is one opaque node
    of the graph, called with the time's value.

    Ports
    -----
    y : output, width ``width``

    Parameters
    ----------
    func : callable or str
        ``func(t)`` returns a scalar (broadcast to ``width``) or ``width`` values.
        A string is an expression of ``t`` in blockflow's small language
        (``"0.5*sin(16.1*t)"``, see :mod:`blockflow.io.expressions`): it can
        be saved to a file, and it runs compiled with ``backend="numba"``.
    width : int, optional
        Output width; inferred from ``func(0.0)`` when omitted.
    breakpoints : sequence of float or callable, optional
        The times where ``func`` jumps: finite times, or a function
        ``breakpoints(t0, t1)`` giving those of the span ``(t0, t1]`` (for a
        periodic signal). None (the default): ``func`` is continuous.
    params : dict of str to float, optional
        Scalar parameters that an expression ``func`` names:
        ``Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1})`` has the
        parameters ``a`` and ``w``, overridable and sweepable at simulate
        time like any other (``params={"n.w": 16.1}``) and written to files.
    """

    def __init__(self, func: Callable[[Any], Any] | str, width: int | None = None, breakpoints: Any = None,
                 params: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        owner = type(self).__name__
        # A string is an expression of t (and of the parameters it names), which a file can hold.
        func, self._param_names = block_function(self, func, ("t",), params)
        if not callable(func):
            raise ParameterError(f"{owner} parameter 'func': got {func!r}, expected a callable of t or an "
                                 "expression string such as '0.5*sin(16.1*t)'", name="func", value=func, block=owner)
        if width is not None:
            check_count(owner, "width", width)
        defaults = tuple(self.params[name].default for name in self._param_names)
        call = "func(0.0" + "".join(f", {name}" for name in self._param_names) + ")"
        width, scalar_valued = probe(owner, func, (0.0, *defaults), width, call)
        self.func = func
        self._scalar_valued = scalar_valued
        self._breakpoints = _check_breakpoints(owner, breakpoints)
        self.add_output("y", int(width), depends_on=())

    @property
    def has_breakpoints(self) -> bool:
        """True when the source was given ``breakpoints``."""
        return self._breakpoints is not None

    def breakpoints(self, t0, t1, p):
        """The given times in ``(t0, t1]`` (or what the given function returns for the span).

        Parameters
        ----------
        t0, t1 : float
            The span.
        p : mapping
            The parameters (a Source has none).

        Returns
        -------
        ndarray
            The times where ``func`` jumps.
        """
        found = self._breakpoints
        if callable(found):
            return found(t0, t1)
        if found is None:
            return np.zeros(0)
        return found[(found > t0) & (found <= t1)]

    def output(self, t, x, u, p):
        width = self._outputs["y"].width
        if self._param_names:
            return {"y": self._with_params(t, x, p, width)}
        if x.dtype.hasobject:       # traced: the function is one opaque node (an expression traces through)
            value = call_function(self, self.func, (t,), x, 1 if self._scalar_valued else width)
        else:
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

    def _with_params(self, t, x, p, width: int) -> np.ndarray:
        # func(t, a, w, ...): a parameter batch (B,) broadcasts like an array of times.
        values = [p[name] for name in self._param_names]
        batch = np.broadcast_shapes(np.shape(t), *(np.shape(v) for v in values))
        y = self._shaped(self.func(t, *values), batch, width)
        if x.ndim > y.ndim:      # one time and one parameter value for a whole batch (SDE paths)
            y = np.broadcast_to(y.reshape(width, *(1,) * (x.ndim - 1)), (width, *x.shape[1:]))
        return y

    def _shaped(self, value, batch: tuple[int, ...], width: int) -> np.ndarray:
        return fit(value, width, batch, self._scalar_valued, f"{type(self).__name__} output 'y'")

    def describe(self) -> str:
        if isinstance(self.func, Expression):
            text = f"y = {self.func.text}"
            if self._param_names:
                text += " with " + ", ".join(f"{n}={fmt(self.params[n].default)}" for n in self._param_names)
        else:
            text = f"func={getattr(self.func, '__name__', repr(self.func))}"
        if self._breakpoints is not None:
            found = self._breakpoints
            text += f", breakpoints={getattr(found, '__name__', 'given') if callable(found) else fmt(found)}"
        return text


def _check_breakpoints(owner: str, value: Any):
    """``breakpoints`` as given: None, a callable of the span, or a sorted 1-D array of finite times."""
    if value is None or callable(value):
        return value
    expected = "a sequence of finite times, or a function breakpoints(t0, t1) giving the times in (t0, t1]"
    try:
        if isinstance(value, (str, bytes, dict)) or np.iscomplexobj(value) or np.asarray(value).dtype == bool:
            raise TypeError                  # True is no time
        times = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError, OverflowError):      # an int past float64 is no time either
        raise ParameterError(f"{owner} parameter 'breakpoints': got {value!r}, expected {expected}",
                             name="breakpoints", value=value, block=owner) from None
    if times.ndim != 1 or not np.all(np.isfinite(times)):
        raise ParameterError(f"{owner} parameter 'breakpoints': got {value!r}, expected {expected}",
                             name="breakpoints", value=value, block=owner)
    return np.unique(times)


class Constant(Block):
    """Constant signal: ``y = value``.

    It is ``blocks.Constant`` and ``blockflow.ConstantSignal`` (the engine
    feeds a diagram's exposed inputs given as numbers with it).

    Ports
    -----
    y : output, width 1 for a scalar ``value``, else ``len(value)``

    Parameters
    ----------
    value : scalar or 1-D array
        Overridable at simulate time (``params={"c.value": ...}``), with a
        trailing batch axis for a parameter batch.
    """

    def __init__(self, value: Any) -> None:
        super().__init__()
        value = check_array(type(self).__name__, "value", value, max_ndim=1)
        self._width = value.size
        self._scalar = value.ndim == 0
        self.add_output("y", self._width, depends_on=())
        self.add_param("value", value)

    def output(self, t, x, u, p):
        value = p["value"]
        if self._scalar:
            value = value[np.newaxis, ...]          # (1,) or, batched, (1, B)
        batch = np.broadcast_shapes(value.shape[1:], np.shape(t), np.shape(x)[1:])
        if batch and value.ndim == 1:
            value = value[:, np.newaxis]
        return {"y": np.broadcast_to(value, (self._width, *batch))}

    def describe(self) -> str:
        return f"value={fmt(self._params['value'].default)}"


#: The names the engine's sources had before they were the library's (kept for old code).
TimeSignal = Source
ConstantSignal = Constant


def as_source(name: str, value: Any, width: int) -> Block:
    """Turn what a user passes for diagram input ``name`` into a source block.

    Parameters
    ----------
    name : str
        The diagram's exposed input, for messages.
    value : Block, callable or array_like
        A source block (no inputs, an output ``y``), a function of ``t``
        (a :class:`Source`) or a number or vector (a :class:`Constant`).
    width : int
        The input's width, which the source's output must have.

    Returns
    -------
    Block

    Raises
    ------
    ParameterError
        If ``value`` is none of these, or has another width.
    """
    if isinstance(value, Block):
        block = value
    elif callable(value):
        block = Source(value, width=width)
    else:
        try:
            block = Constant(value)
        except (TypeError, ValueError, OverflowError):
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


__all__ = ["Constant", "ConstantSignal", "Source", "TimeSignal", "as_source"]
