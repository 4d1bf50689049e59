"""Calling an SDE method's step formulas by address, so that one compiled SDE kernel serves every method.

A method of :mod:`blockflow.solvers.sde_methods` states its step once, as six
functions of floats (:data:`FORMULAS`); the numpy loop applies them to arrays
(numpy broadcasts them), and the kernels of :mod:`.sde` call them, state row
by state row, as numba ``cfunc``\\ s by their addresses (:func:`addresses`):
the kernel's own signature stays the same for every method, so numba compiles
and caches it once per machine, and each method's formulas once per method
(a method registered by a user included). The registered methods' formulas
are also written out inline (:mod:`.sde_unrolled`, by :mod:`.sde_codegen`):
the last entry of :func:`addresses` (:data:`METHOD`) names the method's
generated loops, found by :func:`fingerprint`, or is -1 (by address).

:func:`call_formula` calls such a function from compiled code:
``call_formula(addr, (a, b, c))`` is ``f(a, b, c)`` for a cfunc ``double f(double, double, double)``.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
import textwrap

import numpy as np
from llvmlite import ir
from numba import cfunc, types
from numba.core.errors import TypingError
from numba.extending import intrinsic

from . import sde_unrolled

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
#: Where :func:`addresses` puts the index of the method's generated loops in ``sde_unrolled.METHODS`` (-1: none).
METHOD = len(FORMULAS)

_compiled: dict = {}
_generated: dict = {}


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


def formula_text(function) -> str | None:
    """The source of a formula (dedented, its decorators included); None where it reads a global other
    than the modules ``np`` (numpy) and ``math``, or has no source to read (its text would not say all it
    computes)."""
    code = getattr(function, "__code__", None)
    if code is None:
        return None
    known = {"np": np, "math": math}
    names = getattr(function, "__globals__", {})
    # co_names holds the globals read and the attributes (np.sqrt's "sqrt"): every global must be np or math.
    if code.co_freevars or any(name in names and names[name] is not known.get(name) for name in code.co_names):
        return None
    try:
        return textwrap.dedent(inspect.getsource(function))
    except (OSError, TypeError):
        return None


def fingerprint(method) -> str:
    """A digest of what ``method``'s step computes: the text of each formula, the stage's time and whether
    it reads the diffusion at the step's end (the generated loops are for exactly these)."""
    parts = [repr(getattr(method, "stage_time", None)), repr(bool(getattr(method, "end_diffusion", False)))]
    for name, _ in FORMULAS:
        function = getattr(method, name, None)
        text = "-" if function is None else formula_text(function)
        if text is None:
            return ""
        parts.append(f"{name}:{text}")
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]


def generated_id(method) -> int:
    """The index of ``method``'s loops in :data:`.sde_unrolled.METHODS` (its formulas the generated ones),
    else -1."""
    key = (method, *(getattr(method, name, None) for name, _ in FORMULAS))
    found = _generated.get(key)
    if found is None:
        mark = fingerprint(method)
        found = _generated[key] = sde_unrolled.FINGERPRINTS.index(mark) if mark in sde_unrolled.FINGERPRINTS else -1
    return found


def addresses(method) -> np.ndarray:
    """The int64 addresses of ``method``'s formulas in the order of :data:`FORMULAS` (0 where it has none),
    then (:data:`METHOD`) the index of its generated loops or -1 (:func:`generated_id`)."""
    out = np.zeros(len(FORMULAS) + 1, dtype=np.int64)
    for i, (name, arguments) in enumerate(FORMULAS):
        function = getattr(method, name, None)
        if function is not None:
            out[i] = compiled_formula(function, len(arguments)).address
    out[METHOD] = generated_id(method)
    return out
