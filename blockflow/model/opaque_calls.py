"""Opaque calls: a function inside a block method that the compiler's tracer does not follow.

A block method is numpy code, and the compiler traces it into an expression
graph (:mod:`blockflow.compiler.tracer`). A call that is not numpy
arithmetic -- a user's Python function (``Source``, ``Function``), a table
lookup in scipy (``LookupTable``) -- is written ``opaque(func, *args,
size=..., label=...)``: on numbers it is ``func(*args)``; while the method
is traced it is one node of the graph, which calls ``func`` on the
arguments' values (the compiled backend compiles it with numba where it
can).

The tracer lives in the compiler, which builds on the model: it registers
its implementation here (:func:`register_opaque`) when it is imported, so
that block code, which imports only the model, reaches it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..errors import BlockflowError

_implementation: Callable[..., Any] | None = None


def register_opaque(implementation: Callable[..., Any]) -> None:
    """Install the tracer's opaque call (``blockflow.compiler.tracer.opaque``); done by the tracer itself.

    Parameters
    ----------
    implementation : callable
        ``implementation(func, *args, size=, label=)``: ``func(*args)`` on
        numbers, one graph node on traced arguments.
    """
    global _implementation
    _implementation = implementation


def opaque(func: Callable[..., Any], *args: Any, size: int, label: str) -> Any:
    """Call ``func(*args)`` inside a block method without tracing into it.

    Outside tracing this is ``func(*args)``. While the method is traced,
    the call is one node of the expression graph that calls ``func`` with
    the arguments' values (shaped as given, with a trailing batch axis in
    a batch) and reads ``size`` values from its result.

    Parameters
    ----------
    func : callable
        A function of arrays returning ``size`` values (shape ``(size,)``,
        or ``(size, B)`` for arguments with a batch axis).
    *args : array_like
        Its arguments: numbers or arrays (traced or not).
    size : int
        How many values ``func`` returns.
    label : str
        Its name in messages and generated code.

    Returns
    -------
    object
        ``func(*args)``; while tracing, a ``(size,)`` traced array.

    Raises
    ------
    BlockflowError
        If an argument is traced but the tracer was never imported (it
        registers itself; tracing without it cannot happen through
        :func:`blockflow.compiler.tracer.trace_block`).
    """
    if _implementation is not None:
        return _implementation(func, *args, size=size, label=label)
    if any(getattr(getattr(a, "dtype", None), "hasobject", False) for a in args):
        raise BlockflowError(f"opaque({label!r}): traced arguments, but the tracer (blockflow.compiler.tracer) "
                             "is not loaded; trace blocks with blockflow.compiler.tracer.trace_block")
    return func(*args)
