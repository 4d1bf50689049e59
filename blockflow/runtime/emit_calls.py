"""What code written by :mod:`blockflow.runtime.emit` calls: opaque functions, in each dialect.

In the ``"python"`` dialect an opaque function is wrapped to give a flat
list of Python floats. In the ``"numba"`` dialect it is compiled with
:func:`blockflow.compiled.userfunc.compile_user` (Python's error model, as
a block's function in the compiled backend), its results read with
:func:`numba_item` (a number, an array or a tuple), and the partial
derivatives of an opaque call (:func:`blockflow.compiler.derivative.partials_opaque`)
are generated as the same central differences of the compiled function.
"""

from __future__ import annotations

import inspect
import math
import string
import types
from collections.abc import Callable

import numpy as np

import blockflow.compiler.graph as graph

from ..errors import GraphError, OptionalDependencyError


def callable_for(opaque: graph.Opaque, dialect: str, n_args: int) -> Callable:
    """What emitted code calls for an opaque function.

    Parameters
    ----------
    opaque : graph.Opaque
        The function of a ``call`` node.
    dialect : {"python", "numba"}
        The dialect of the code.
    n_args : int
        The number of arguments of the call.

    Returns
    -------
    callable
        In Python a wrapper giving the ``opaque.size`` results as a flat list of floats; in
        numba a dispatcher: the function compiled as a block's function in the compiled backend
        (a ufunc or a builtin numba knows as it is), or for the partials of an opaque call the
        same central differences, generated and compiled.

    Raises
    ------
    GraphError
        In numba, a function that is not a Python function, a dispatcher, a ufunc or a builtin.
    OptionalDependencyError
        In numba, without numba installed.
    """
    func, size = opaque.func, opaque.size
    if dialect == "python":
        def flat(*args):
            value = np.asarray(func(*args))
            if value.dtype.kind not in "biuf":      # complex, objects: the plain plan says what is wrong
                raise TypeError(f"{opaque.label} returned {value.dtype} values, expected real numbers")
            return value.astype(float).reshape(-1)[:size].tolist()
        flat.__name__ = f"flat_{opaque.label}"
        return flat
    _require_numba(f"emit(dialect='numba') of the opaque function {opaque.label!r}")
    from ..compiled.userfunc import compile_user
    central = getattr(func, "central_differences", None)
    if central is not None:                 # an opaque call's partials (compiler.derivative)
        return _numba_partials(*central, n_args)
    if getattr(func, "numba_form", None) is not None:      # the tracer's call of a user's function
        return compile_user(func.numba_form())
    if inspect.isfunction(func) or hasattr(func, "py_func"):
        return compile_user(func)
    if isinstance(func, np.ufunc | types.BuiltinFunctionType):
        return func
    raise GraphError(f"emit(dialect='numba'): the opaque function {opaque.label!r} is a "
                     f"{type(func).__name__}, which numba cannot compile; give a plain Python function, "
                     "or use dialect='python'", where="emit(dialect=...)")


def _numba_partials(func, m: int, cols: tuple[int, ...], n_args: int):
    """The central differences of :func:`blockflow.compiler.derivative.partials_opaque` compiled:
    the same steps and formula, ``func`` compiled as a block's function."""
    import numba

    from ..compiled.userfunc import compile_user
    from ..compiler.derivative import STEP

    names = [f"a{i}" for i in range(n_args)]
    body = [f"out = np.empty({m * len(cols)})"]
    for k, j in enumerate(cols):
        moved = lambda v, j=j: ", ".join(v if i == j else n for i, n in enumerate(names))   # noqa: E731
        body += [f"h = {STEP!r} * max(1.0, abs(a{j}))", f"up = a{j} + h", f"down = a{j} - h",
                 f"fp = f({moved('up')})", f"fm = f({moved('down')})",
                 f"for i in range({m}):", f"    out[{k * m} + i] = (item(fp, i) - item(fm, i)) / (up - down)"]
    text = f"def partials({', '.join(names)}):\n" + "".join(f"    {line}\n" for line in body) + "    return out\n"
    numba_form = getattr(func, "numba_form", None)      # the tracer's call of a user's function
    space = {"np": np, "f": compile_user(numba_form() if numba_form is not None else func), "item": numba_item()}
    exec(text, space)       # noqa: S102 - generated from numbers and names only
    return numba.njit(error_model="numpy")(space["partials"])


def _require_numba(what: str) -> None:
    try:
        import numba  # noqa: F401
    except ImportError:
        raise OptionalDependencyError(f"{what} needs numba, a dependency of blockflow that cannot be "
                                      "imported here: reinstall it (pip install --force-reinstall numba)") from None


_item_func = None


def numba_item() -> Callable:
    """The helper ``item(v, i)`` of numba code: element ``i`` of what an opaque function returned.

    Returns
    -------
    callable
        A function numba compiles by the type of ``v`` (a number: itself; an array: its
        flattened element ``i``; a tuple: element ``i``), giving a float; it is registered
        with numba once, on the first call, and cannot be called from Python.
    """
    global _item_func
    if _item_func is None:
        from numba import types as nt
        from numba.extending import overload

        def item(v, i):
            """Element ``i`` of a number, an array or a tuple, as a float (numba only)."""
            raise TypeError("item() is numba's: compiled code calls it (an overload), Python does not")

        @overload(item)
        def _item_typed(v, i):
            if isinstance(v, nt.Number):
                return lambda v, i: float(v)
            if isinstance(v, nt.Array):
                if v.ndim == 0:
                    return lambda v, i: float(v[()])
                return lambda v, i: float(v.flat[i])
            return lambda v, i: float(v[i])
        _item_func = item
    return _item_func


_helpers: dict[tuple, Callable] = {}


def numba_helper(template: str, n_args: int, values: dict) -> Callable:
    """A compiled function computing ``template`` (an emit template with a conditional, such as
    ``"({0} if {0} > {1} or {0} != {0} else {1})"``) of its arguments, for numba code.

    Parameters
    ----------
    template : str
        The expression: arguments ``{0}``, ``{1}``, ...; named fields for the objects it uses.
    n_args : int
        The number of arguments (some may be unused by the template).
    values : dict
        The objects the text names, by name: the named fields (``{"inf": math.inf}``) and any
        global already written into it; the same for one template.

    Returns
    -------
    callable
        A dispatcher compiled with ``error_model="numpy"``, made once per template.
    """
    key = (template, n_args)
    if key not in _helpers:
        import numba

        names = [f"a{k}" for k in range(n_args)]
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f and not f.isdigit()]
        text = f"def helper({', '.join(names)}):\n    return {template.format(*names, **{f: f for f in fields})}\n"
        space = dict(values)
        exec(text, space)       # noqa: S102 - one of emit's own templates
        _helpers[key] = numba.njit(error_model="numpy")(space["helper"])
    return _helpers[key]


def regrouped(func, shapes: list[tuple[int, ...]], size: int):
    """A Python function of the flattened arguments of ``func`` (shapes ``shapes``) that calls ``func``
    with them regrouped and returns its ``size`` values as a float array: what the compiled model calls
    for an opaque call of the tracer (:func:`blockflow.compiler.opaque.opaque`). Compiled by numba with
    the model (``func`` with :func:`~blockflow.compiled.userfunc.compile_user`)."""
    from ..compiled.userfunc import compile_user

    names, args, k = [], [], 0
    for shape in shapes:
        n = math.prod(shape)
        elements = [f"a{k + i}" for i in range(n)]
        names += elements
        k += n
        if shape == ():
            args.append(elements[0])
        else:
            text = f"np.array([{', '.join(elements)}{',' if n == 1 else ''}])"
            args.append(text if len(shape) == 1 else f"{text}.reshape({shape})")
    label = getattr(func, "__name__", "f")
    source = (f"def regrouped_{label if label.isidentifier() else 'f'}({', '.join(names)}):\n"
              f"    r = _user({', '.join(args)})\n"
              f"    out = np.empty({size})\n"
              f"    for i in range({size}):\n"
              f"        out[i] = _element(r, i)\n"
              f"    return out\n")
    # numpy's ufuncs and math's builtins are numba's own; a Python function is compiled as a user's.
    user = func if isinstance(func, np.ufunc | types.BuiltinFunctionType) else compile_user(func)
    namespace = {"np": np, "_user": user, "_element": numba_item()}
    exec(compile(source, f"<blockflow opaque call of {label}>", "exec"), namespace)   # noqa: S102 - our own
    out = next(v for key, v in namespace.items() if key.startswith("regrouped_"))
    out.__blockflow_target__ = func            # the user's function: what the cache key follows
    return out
