"""Static math blocks: Gain, Sum, Product, DotProduct, Function."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from blockflow import Block, Expression, ParameterError
from blockflow.model import block_function, call_function, fit, probe

from ._util import MAX_PORTS, check_array, check_count, check_widths, fmt, is_int, matvec


class Gain(Block):
    """Static gain: ``y = k u`` (scalar k, elementwise) or ``y = k @ u`` (matrix k).

    Ports
    -----
    u : input, width ``width`` (scalar k, default 1) or n (k of shape (m, n))
    y : output, width ``width`` or m; depends on ``u``

    Parameters
    ----------
    k : scalar, or (m, n) matrix
    width : port width for a scalar k; for a matrix k it may be given and must equal n
    """

    def __init__(self, k: Any, width: int | None = None) -> None:
        super().__init__()
        given = k
        k = check_array("Gain", "k", k, max_ndim=2)
        if k.ndim == 1:
            raise ParameterError(
                f"Gain parameter 'k': got shape {k.shape}, expected a scalar or an (m, n) matrix "
                "(for an elementwise gain per channel pass np.diag(k))",
                name="k", value=given, block="Gain",
            )
        if k.ndim == 2:
            n_in, n_out = k.shape[1], k.shape[0]
            if width is not None and check_count("Gain", "width", width) != n_in:
                raise ParameterError(
                    f"Gain parameter 'width': got {width}, expected None or {n_in} (the columns of k)",
                    name="width", value=width, block="Gain",
                )
        else:
            n_in = n_out = 1 if width is None else check_count("Gain", "width", width)
        self._matrix = k.ndim == 2
        self.add_input("u", n_in)
        self.add_output("y", n_out)
        self.add_param("k", k)

    def output(self, t, x, u, p):
        if self._matrix:
            return {"y": matvec(p["k"], u["u"])}
        return {"y": p["k"] * u["u"]}

    def describe(self) -> str:
        k = self.param_values()["k"]
        return f"k=({k.shape[0]}x{k.shape[1]} matrix)" if self._matrix else f"k={fmt(k)}"


def _signs(owner: str, name: str, value: Any, chars: str, count_char: str, also: str = "") -> str:
    """Normalise an operator spec: a string over ``chars``, or an int k (k copies of ``count_char``)."""
    if is_int(value):
        return count_char * check_count(owner, name, value, maximum=MAX_PORTS)
    if isinstance(value, str) and value and set(value) <= set(chars):
        return value
    raise ParameterError(
        f"{owner} parameter {name!r}: got {value!r}, expected a non-empty string of "
        f"{' and '.join(repr(c) for c in chars)}{also} or a positive integer count",
        name=name, value=value, block=owner,
    )


class Sum(Block):
    """Signed sum: ``y = s0 u0 + s1 u1 + ...`` with each sign ``s_i`` = +1 or -1.

    Ports
    -----
    u0 ... u{k-1} : inputs, width ``width``, one per sign
    y : output, width ``width``; depends on every input

    Parameters
    ----------
    signs : a string of '+' and '-' (``"+-"`` gives ``u0 - u1``), a sequence of
        +1/-1, or an int k meaning k '+' signs
    width : width of every port
    """

    def __init__(self, signs: Any = "++", width: int = 1) -> None:
        super().__init__()
        if not isinstance(signs, (str, int, np.integer)):
            try:
                values = list(signs)
            except Exception:       # not iterable, or an object whose iteration raises
                values = []
            valid = values and all(
                not isinstance(v, (bool, np.bool_))
                and isinstance(v, (int, float, np.number))
                and v in (1, -1)
                for v in values
            )
            signs = "".join("+" if v == 1 else "-" for v in values) if valid else signs
        self.signs = _signs("Sum", "signs", signs, "+-", "+", also=", a sequence of +1/-1,")
        width = check_count("Sum", "width", width)
        self._terms = [(f"u{i}", s == "+") for i, s in enumerate(self.signs)]
        for name, _ in self._terms:
            self.add_input(name, width)
        self.add_output("y", width)

    def output(self, t, x, u, p):
        (first, plus), *rest = self._terms
        y = u[first] if plus else -u[first]
        for name, plus in rest:
            y = y + u[name] if plus else y - u[name]
        return {"y": y}

    def describe(self) -> str:
        return f"signs {self.signs!r}"


class Product(Block):
    """Elementwise product and quotient of the inputs: ``y = u0 * u1 * ...``.

    An input whose operator is '/' divides instead (Simulink style), so
    ``"*/"`` gives ``u0 / u1`` and a leading '/' gives ``1/u0``.

    Ports
    -----
    u0 ... u{k-1} : inputs, width ``width``, one per operator
    y : output, width ``width``; depends on every input

    Parameters
    ----------
    ops : a string of '*' and '/', or an int k meaning k '*'
    width : width of every port
    """

    def __init__(self, ops: Any = "**", width: int = 1) -> None:
        super().__init__()
        self.ops = _signs("Product", "ops", ops, "*/", "*")
        width = check_count("Product", "width", width)
        self._terms = [(f"u{i}", op == "*") for i, op in enumerate(self.ops)]
        for name, _ in self._terms:
            self.add_input(name, width)
        self.add_output("y", width)

    def output(self, t, x, u, p):
        (first, times), *rest = self._terms
        y = u[first] if times else 1.0 / u[first]
        for name, times in rest:
            y = y * u[name] if times else y / u[name]
        return {"y": y}

    def describe(self) -> str:
        return f"ops {self.ops!r}"


class DotProduct(Block):
    """Inner product: ``y = sum_i u0[i] u1[i]``.

    Ports
    -----
    u0, u1 : inputs, width ``width``
    y : output, width 1; depends on both inputs

    Parameters
    ----------
    width : width of the two inputs
    """

    def __init__(self, width: int = 1) -> None:
        super().__init__()
        width = check_count("DotProduct", "width", width)
        self.add_input("u0", width)
        self.add_input("u1", width)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        return {"y": (u["u0"] * u["u1"]).sum(axis=0, keepdims=True)}

    def describe(self) -> str:
        return "u0 . u1"


class Function(Block):
    """Static nonlinear map: ``y = func(u)``.

    With several input ports it is ``y = func(u0, u1, ...)``, and with
    ``with_time`` the time comes first: ``y = func(t, u)``.

    ``func`` receives arrays of shape ``(width,)`` or ``(width, B)`` (and ``t``
    a float or ``(B,)``) and must broadcast over the trailing batch axis. It
    may return a scalar, a list, or an array of shape ``(width,)`` /
    ``(width, B)``; a function whose value has one element may also return
    one value per batch column (``(B,)``, e.g. ``lambda u: u[0] * u[1]``).
    When ``width`` is None it is found by calling ``func`` once on zeros
    (and ``t = 0.0``).

    When the compiler traces the block, an expression ``func`` (a string)
    is numpy code and traces into the block's graph, its parameters
    symbols; a Python callable is not looked into: it is one opaque node
    of the graph, called with the inputs' values.

    Ports
    -----
    u : input of width ``inputs`` when ``inputs`` is an int, or
    u0, u1, ... : inputs of the widths in the tuple ``inputs``
    y : output, width ``width``; depends on every input

    Parameters
    ----------
    func : callable or str
        A string is an expression of the inputs (``u``, or ``u0``, ``u1``, ...;
        and ``t`` with ``with_time``) in blockflow's small language, e.g.
        ``"u[0]*u[1]"``: it can be saved to a file and runs compiled.
    inputs : int (one port ``u``) or tuple of port widths
    width : output width, inferred when None; a single-element result is broadcast to it
    with_time : True or False: pass ``t`` as the first argument
    params : dict of str to float, optional
        Scalar parameters that an expression ``func`` names:
        ``Function("k*u[0]**2", params={"k": 0.3})`` has the parameter ``k``,
        overridable and sweepable at simulate time and written to files.
    """

    def __init__(
        self,
        func: Callable[..., Any],
        inputs: int | tuple[int, ...] = 1,
        width: int | None = None,
        with_time: bool = False,
        params: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(with_time, (bool, np.bool_)):
            raise ParameterError(f"Function parameter 'with_time': got {with_time!r}, expected True or False",
                                 name="with_time", value=with_time, block="Function")
        if is_int(inputs):
            widths = {"u": check_count("Function", "inputs", inputs)}
        else:
            widths = {f"u{i}": w for i, w in enumerate(check_widths("Function", "inputs", inputs))}
        # A string is an expression of the inputs (and t, and the parameters it names), which a file can hold.
        func, self._param_names = block_function(self, func, (("t",) if with_time else ()) + tuple(widths), params)
        if not callable(func):
            raise ParameterError(f"Function parameter 'func': got {func!r}, expected a callable or an expression "
                                 "string such as 'u[0]*u[1]'", name="func", value=func, block="Function")
        if width is not None:
            check_count("Function", "width", width)
        self.func = func
        self._with_time = bool(with_time)
        self._names = tuple(widths)
        defaults = tuple(self.params[name].default for name in self._param_names)
        args = tuple(np.zeros(w) for w in widths.values())
        call = ("func(" + ", ".join(["0.0"] * self._with_time + ["zeros"] * len(args) + list(self._param_names))
                + ")")
        width, self._single = probe("Function", func, ((0.0,) if self._with_time else ()) + args + defaults,
                                    width, call)
        for name, w in widths.items():
            self.add_input(name, w)
        self.add_output("y", width)
        self._width = width

    def output(self, t, x, u, p):
        args = [u[name] for name in self._names]
        values = [p[name] for name in self._param_names]
        if x.dtype.hasobject:       # traced: the function is one opaque node (an expression traces through)
            value = call_function(self, self.func, ([t] if self._with_time else []) + args + values, x,
                                  1 if self._single else self._width)
        else:
            value = self.func(t, *args, *values) if self._with_time else self.func(*args, *values)
        batch = args[0].shape[1:]
        if values:          # a parameter batch (B,) makes a batch of an unbatched input too
            batch = np.broadcast_shapes(batch, *(np.shape(v) for v in values))
        # constant=False: a result without the batch axis may be a reduction over it (np.linalg.norm).
        return {"y": fit(value, self._width, batch, self._single, "Function output 'y'", constant=False)}

    def describe(self) -> str:
        if isinstance(self.func, Expression):
            given = ", ".join(f"{n}={fmt(self.params[n].default)}" for n in self._param_names)
            return f"y = {self.func.text}" + (f" with {given}" if given else "")
        return f"func={getattr(self.func, '__name__', repr(self.func))}"
