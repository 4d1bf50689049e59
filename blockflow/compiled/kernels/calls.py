"""Calling a model's compiled functions by address, so that the kernels compile once per machine.

A kernel that received a model function as a numba dispatcher (an argument
or a global) would be compiled anew for every diagram structure and in
every process. Instead the model's functions are numba ``cfunc``\\ s with
fixed C signatures, compiled (and cached) with the model's own small
module, and a kernel receives their *addresses* as int64 values. Its own
signature is then the same for every diagram, so numba compiles and
caches it once.

The two C signatures (every pointer a ``double *`` to C-contiguous data)::

    void f(double t, double *a, double *b, double *c)             # rhs(t, x, k, dx), guards(t, x, k, g)
    void f(double t, double *a, double *b, double *c, double *d)  # drift_diffusion(t, x, k, dx, g),
                                                                  # instants f(t, xb, u, k, out)

:func:`call4` and :func:`call5` call such a function from compiled code
with numpy arrays; the arrays must be C-contiguous (a typing error
otherwise, at compile time: a column slice ``X[:, j]`` must be copied).
The callee cannot raise: a model reports a failure in its ``k`` (see
:data:`blockflow.compiled.writer.ModelCode.fail_slot`).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core.errors import TypingError
from numba.extending import intrinsic

__all__ = ["SIGNATURE4", "SIGNATURE5", "call4", "call5"]

_double_p = types.CPointer(types.float64)
#: The cfunc signature of ``rhs`` and ``guards``.
SIGNATURE4 = types.void(types.float64, _double_p, _double_p, _double_p)
#: The cfunc signature of ``drift_diffusion`` and of the instants (``update``, ``on_event``, ``on_restart``).
SIGNATURE5 = types.void(types.float64, _double_p, _double_p, _double_p, _double_p)


def _check(arrays) -> None:
    for i, a in enumerate(arrays):
        if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.layout == "C"):
            raise TypingError(f"calls: argument {i + 1} must be a C-contiguous float64 array, got {a}")


def _codegen(n_arrays: int):
    def codegen(context, builder, signature, args):
        addr, t, *arrays = args
        double = ir.DoubleType()
        fnty = ir.FunctionType(ir.VoidType(), [double] + [double.as_pointer()] * n_arrays)
        fn = builder.inttoptr(addr, fnty.as_pointer())
        data = [context.make_array(ty)(context, builder, value).data
                for ty, value in zip(signature.args[2:], arrays, strict=True)]
        builder.call(fn, [t, *data])
        return context.get_dummy_value()

    return codegen


@intrinsic
def call4(typingctx, addr, t, a, b, c):
    """``f(t, a, b, c)`` for the cfunc at address ``addr`` (:data:`SIGNATURE4`)."""
    _check((a, b, c))
    return types.void(types.int64, types.float64, a, b, c), _codegen(3)


@intrinsic
def call5(typingctx, addr, t, a, b, c, d):
    """``f(t, a, b, c, d)`` for the cfunc at address ``addr`` (:data:`SIGNATURE5`)."""
    _check((a, b, c, d))
    return types.void(types.int64, types.float64, a, b, c, d), _codegen(4)
