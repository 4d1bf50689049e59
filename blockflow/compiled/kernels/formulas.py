"""Calling an SDE method's step formulas by address, so that one compiled SDE kernel serves every method.

A method of :mod:`blockflow.solvers.sde_methods` states its step once, as six
functions of floats (:data:`FORMULAS`); the numpy loop applies them to arrays
(numpy broadcasts them), and the kernels of :mod:`.sde` call them, state row
by state row, as numba ``cfunc``\\ s by their addresses (:func:`addresses`):
the kernel's own signature stays the same for every method, so numba compiles
and caches it once per machine, and each method's formulas once per method
(a method registered by a user included).

:func:`call_formula` calls such a function from compiled code:
``call_formula(addr, (a, b, c))`` is ``f(a, b, c)`` for a cfunc ``double f(double, double, double)``.
"""

from __future__ import annotations

import os

import numpy as np
from llvmlite import ir
from numba import cfunc, types
from numba.core.errors import TypingError
from numba.extending import intrinsic

#: The step formulas, in the order of the addresses, with their arguments (floats, one state row).
FORMULAS = (
    ("stage_drift", ("x", "f", "h")),
    ("stage_noise", ("y", "g", "g_end", "h", "dw", "i10")),
    ("end_drift", ("x", "f", "f_stage", "h")),
    ("end_noise", ("y", "g", "g_end", "g_stage", "h", "dw", "i10")),
    ("error_drift", ("x", "f", "f_stage", "h")),
    ("error_noise", ("e", "g", "g_end", "g_stage", "h", "dw", "i10")),
)
STAGE_DRIFT, STAGE_NOISE, END_DRIFT, END_NOISE, ERROR_DRIFT, ERROR_NOISE = range(len(FORMULAS))

_compiled: dict = {}


@intrinsic
def call_formula(typingctx, addr, args):
    """``f(*args)`` for the cfunc ``double f(double, ...)`` at address ``addr``; ``args`` a tuple of floats."""
    if not (isinstance(args, types.BaseTuple) and all(a == types.float64 for a in args)):
        raise TypingError(f"call_formula: the arguments must be a tuple of float64, got {args}")
    count = len(args)

    def codegen(context, builder, signature, llargs):
        address, values = llargs
        double = ir.DoubleType()
        fn = builder.inttoptr(address, ir.FunctionType(double, [double] * count).as_pointer())
        return builder.call(fn, [builder.extract_value(values, i) for i in range(count)])

    return types.float64(types.int64, args), codegen


def compiled_formula(function, arity: int):
    """``function`` as a cfunc ``double(double x arity)``, compiled (or loaded from numba's cache) once."""
    found = _compiled.get(function)
    if found is None:
        signature = types.float64(*([types.float64] * arity))
        # numba caches a function beside its source file; one defined without a file (exec'd, a notebook
        # cell numba cannot locate) is compiled in every process instead.
        cache = os.path.isfile(getattr(getattr(function, "__code__", None), "co_filename", ""))
        found = _compiled[function] = cfunc(signature, cache=cache, error_model="numpy")(function)
    return found


def addresses(method) -> np.ndarray:
    """The int64 addresses of ``method``'s formulas in the order of :data:`FORMULAS` (0 where it has none)."""
    out = np.zeros(len(FORMULAS), dtype=np.int64)
    for i, (name, arguments) in enumerate(FORMULAS):
        function = getattr(method, name, None)
        if function is not None:
            out[i] = compiled_formula(function, len(arguments)).address
    return out
