"""A user's function that raises in compiled code fails the run as it does on the Python backend.

numba loses an exception raised inside a parallel loop (the batch kernels'
``prange``), so a raise must not leave the model's functions. Each call of
a user's function in the documented shape ``_element(f(...), i)`` is
written as a call of a generated wrapper (:func:`wrap_calls`,
:func:`wrapper_text`) that calls it inside ``try``; a raise records the
column's first failure in its row of ``k`` (the block, ``t`` and ``x``, at
:attr:`.writer.ModelCode.fail_slot`) and gives NaN, which stops the step
(where a NaN does not reach the outputs the column runs on, and is still
raised at the end). A user's function
called in another shape puts the model function's whole body inside
``try`` instead (slower: numba optimises a ``try`` body less). After the
kernel, :func:`raise_failure` raises the recorded failure as the Python
backend's :class:`~blockflow.errors.BlockEvaluationError`.
"""

from __future__ import annotations

import ast

import numpy as np


def wrap_calls(line: str, users: dict[str, int]) -> tuple[str, bool]:
    """``line`` (``    target = expression``) with every ``_element(f(args), i)`` of a user's function ``f``
    (global name -> leaf in ``users``) a call of its wrapper; and whether ``f`` is still used otherwise."""
    if not any(name in line for name in users):
        return line, False
    target, expression = line.split(" = ", 1)
    tree = ast.parse(expression, mode="eval")

    class Calls(ast.NodeTransformer):
        def visit_Call(self, node):
            self.generic_visit(node)
            inner = node.args[0] if len(node.args) == 2 and not node.keywords else None
            if (isinstance(node.func, ast.Name) and node.func.id == "_element" and isinstance(inner, ast.Call)
                    and isinstance(inner.func, ast.Name) and inner.func.id in users and not inner.keywords):
                extra = [ast.Name("t"), ast.Name("x"), ast.Name("k"), ast.Constant(users[inner.func.id]),
                         node.args[1]]
                return ast.Call(ast.Name(f"{inner.func.id}__guarded"), extra + inner.args, [])
            return node

    tree = ast.fix_missing_locations(Calls().visit(tree))
    text = ast.unparse(tree)
    left = any(isinstance(n, ast.Name) and n.id in users for n in ast.walk(tree))
    return f"{target} = {text}", left


def wrapper_text(name: str) -> str:
    """The generated wrapper of user's function ``name`` (see the module docstring)."""
    return f'''@njit(cache=True, error_model="numpy")
def {name}__guarded(t, x, k, at, i, *args):
    v = np.nan
    try:
        v = _element({name}(*args), i)
    except Exception:
        _failed(t, x, k, FAIL_SLOT, at)
    return v
'''


def guarded_body(lines: list[str], outputs: list[str], whole: bool) -> list[str]:
    """A model function's body that calls a user's function; for ``whole``, inside ``try``, its outputs
    NaN after a raise."""
    nan = [f"        {name}[:] = np.nan" for name in outputs]
    if whole:
        return ["    at = -1", "    try:", *(f"    {line}" for line in lines or ["    pass"]), "    except Exception:",
                "        _failed(t, x, k, FAIL_SLOT, at)", *nan]
    # The wrapper's NaN reaches the outputs; a test of k[FAIL_SLOT] here would cost S3 2.5x (measured),
    # and the run raises the recorded failure after the kernel in any case.
    return lines or ["    pass"]


# -- a user's function that raised in compiled code ------------------------------------------------
def raise_failure(model, system, K) -> None:
    """Raise the first failure of a user's function that a run recorded in its ``k`` rows ``K`` (see
    :func:`.writer.write_model`), as the :class:`~blockflow.errors.BlockEvaluationError` of the Python
    backend; nothing when none raised."""
    code = getattr(model, "code", None)          # a hand-written model (the kernels' tests) has none
    slot = -1 if code is None else code.fail_slot
    if slot < 0:
        return
    K = np.atleast_2d(K)
    rows = np.flatnonzero(K[:, slot] != 0)
    if not rows.size:
        return
    row = K[rows[np.argmin(K[rows, slot + 1])]]          # the earliest failure of any column
    n = int(model.module.N_STATES)
    raise _failure(system, int(row[slot]) - 1, float(row[slot + 1]), row[slot + 2:slot + 2 + n].copy())


def _failure(system, leaf: int, t: float, x: np.ndarray):
    from ..errors import BlockEvaluationError
    from ..runtime.plan import _short

    if not system.param_batch and system.hybrid is None:
        try:                            # the Python backend at the same (t, x): its own error, word for word
            system.backend(batched=False).rhs(t, x)
        except BlockEvaluationError as exc:
            return exc
    if leaf < 0:
        return BlockEvaluationError(f"a user's function raised in compiled code at t={_short(t)}", t=t)
    path, block = system.leaves[leaf]
    head = f"block '{path}' ({type(block).__name__})"
    func = getattr(block, "func", None)
    if callable(func) and not block.inputs:           # a function of t alone: ask Python what it raises
        try:
            func(t)
        except Exception as exc:
            return BlockEvaluationError(f"{head} raised {type(exc).__name__} in output() at t={_short(t)} with "
                                        f"inputs {{}}: {exc}", block=path, t=t, stage="output")
    return BlockEvaluationError(
        f"{head}: its function raised in compiled code at t={_short(t)}, where numba runs it with Python's error "
        "model (a division by zero raises, as on Python numbers; on numpy numbers the Python backend gives inf or "
        "NaN), bounds checks and a checked int(); backend='python' runs it", block=path, t=t)
