"""Writes :mod:`.rk_unrolled`: each registered method's stages, error norm and dense output, unrolled.

The one explicit Runge–Kutta loop (:mod:`.rk`) reads a method's tables;
for the methods of :data:`blockflow.solvers.rk_methods.RK_METHODS` it runs
this straight-line code instead, written from the same tables (each
coefficient as its ``repr``, the zero ones left out, every sum in tableau
order: the arithmetic of the table-driven loop), because numba compiles a
loop over a table into code about twice as slow as the unrolled sums on the
MRAC loops. A method registered later runs the table-driven loop.

Run ``python -m blockflow.compiled.kernels.rk_codegen`` after a change of
the registered tableaux; a test checks that :mod:`.rk_unrolled` is this
module's output.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ...solvers.rk_methods import RK_METHODS, ExplicitRK

_DECORATOR = '@njit(cache=True, no_cpython_wrapper=True, error_model="numpy", _nrt=False)'
TARGET = Path(__file__).with_name("rk_unrolled.py")


def fingerprint(method: ExplicitRK) -> str:
    """A digest of every coefficient of ``method`` (the generated code is for exactly these)."""
    parts = [method.A, method.b, method.c, method.E, method.P, method.E3, method.A_extra, method.c_extra, method.D]
    text = ";".join("-" if a is None else ",".join(repr(float(v)) for v in np.ravel(a)) for a in parts)
    return hashlib.sha256(f"{method.error};{method.dense};{method.error_order};{text}".encode()).hexdigest()[:16]


def _sum(terms: list[tuple[str, float]]) -> str:
    """``a*w + b*w' + ...`` over the nonzero weights, in order (``0.0`` when every weight is zero)."""
    used = [f"{name} * {float(w)!r}" for name, w in terms if w != 0.0]
    return " + ".join(used) if used else "0.0"


def _stage_lines(rows: np.ndarray, c: np.ndarray, r: int, base: str, t: str, scratch: str) -> list[str]:
    """Stage ``r``: its state into ``scratch`` (an array name, or ``Q[0]``), then ``K[r] = f(...)``."""
    terms = [(f"K[{j}, i]", rows[r, j]) for j in range(r)]
    element = "Q[0, i]" if scratch == "Q[0]" else f"{scratch}[i]"
    return ["    for i in range(n):",
            f"        {element} = {base}[i] + ({_sum(terms)}) * h",
            f"    _rhs(fns, {t} + {float(c[r])!r} * h, {scratch}, k, K[{r}], t_limit)"]


def _stages(key: str, m: ExplicitRK) -> list[str]:
    s = m.n_stages
    lines = ["", "", _DECORATOR, f"def _{key}_stages(fns, t, y, f, h, k, t_limit, K, y_new, f_new):",
             "    n = y.size", "    for i in range(n):", "        K[0, i] = f[i]"]
    for r in range(1, s):
        lines += _stage_lines(m.A, m.c, r, "y", "t", "y_new")
    b = _sum([(f"K[{j}, i]", m.b[j]) for j in range(s)])
    lines += ["    for i in range(n):", f"        y_new[i] = y[i] + h * ({b})",
              "    _rhs(fns, t + h, y_new, k, f_new, t_limit)",
              "    for i in range(n):", f"        K[{s}, i] = f_new[i]"]
    return lines


def _error(key: str, m: ExplicitRK) -> list[str]:
    rows = m.n_stages + 1
    e = _sum([(f"K[{j}, i]", m.E[j]) for j in range(rows)])
    lines = ["", "", _DECORATOR, f"def _{key}_error(K, h, y, y_new, rtol, atol):", "    n = y.size",
             "    s1 = 0.0", *(["    s3 = 0.0"] if m.error == "dop853" else []), "    for i in range(n):",
             "        a_old, a_new = abs(y[i]), abs(y_new[i])",
             "        scale = atol[i] + (a_new if a_new > a_old or a_new != a_new else a_old) * rtol"]
    if m.error == "embedded":
        return lines + [f"        e = ({e}) * h / scale", "        s1 += e * e",
                        "    return math.sqrt(s1) / math.sqrt(n)"]
    e3 = _sum([(f"K[{j}, i]", m.E3[j]) for j in range(rows)])
    return lines + [f"        e5 = ({e}) / scale", f"        e3 = ({e3}) / scale",
                    "        s1 += e5 * e5", "        s3 += e3 * e3", "    return dop853_norm(h, s1, s3, n)"]


def _dense(key: str, m: ExplicitRK) -> list[str]:
    s = m.n_stages
    lines = ["", "", _DECORATOR, f"def _{key}_dense(fns, t_old, h, y_old, y_new, k, t_limit, K, Q):",
             "    n = y_old.size"]
    if m.dense == "polynomial":
        lines.append("    for i in range(n):")
        for d in range(m.P.shape[1]):
            lines.append(f"        Q[{d}, i] = {_sum([(f'K[{j}, i]', m.P[j, d]) for j in range(s + 1)])}")
        return lines
    rows = s + 1 + m.n_extra
    A = np.zeros((rows, rows))
    A[s + 1:, :m.A_extra.shape[1]] = m.A_extra
    c = np.zeros(rows)
    c[s + 1:] = m.c_extra
    for r in range(s + 1, rows):
        lines += _stage_lines(A, c, r, "y_old", "t_old", "Q[0]")       # Q[0] is scratch until F is written
    lines += ["    for i in range(n):", "        f_old = K[0, i]", "        delta = y_new[i] - y_old[i]",
              "        Q[0, i] = delta", "        Q[1, i] = h * f_old - delta",
              f"        Q[2, i] = 2 * delta - h * (K[{s}, i] + f_old)"]
    for d in range(m.D.shape[0]):
        lines.append(f"        Q[{3 + d}, i] = h * ({_sum([(f'K[{j}, i]', m.D[d, j]) for j in range(rows)])})")
    return lines


def _dispatch(keys: list[str]) -> list[str]:
    """``stages`` / ``error`` / ``dense``: the unrolled code of method ``method_id``; False (or -1.0)
    for another id (the table-driven loop runs it)."""
    out = []
    for part, args, none in (("stages", "fns, t, y, f, h, k, t_limit, K, y_new, f_new", "False"),
                             ("error", "K, h, y, y_new, rtol, atol", "-1.0"),
                             ("dense", "fns, t_old, h, y_old, y_new, k, t_limit, K, Q", "False")):
        out += ["", "", _DECORATOR, f"def {part}(method_id, {args}):"]
        for i, key in enumerate(keys):
            call = f"_{key}_{part}({args})"
            out += [f"    {'if' if i == 0 else 'elif'} method_id == {i}:",
                    f"        return {call}" if part == "error" else f"        {call}\n        return True"]
        out.append(f"    return {none}")
    return out


def source() -> str:
    """The text of :mod:`.rk_unrolled`."""
    keys = [name.lower() for name in RK_METHODS]
    lines = ['"""Generated by blockflow.compiled.kernels.rk_codegen from the registered tableaux: do not edit.',
             "",
             "Each method's stages, error norm and dense output, unrolled (see :mod:`.rk_codegen`); the",
             ':func:`stages`, :func:`error` and :func:`dense` of ``method_id`` (its index in :data:`METHODS`).',
             '"""', "", "# ruff: noqa: E501", "import math", "", "from numba import njit", "",
             "from .ode_support import _rhs, dop853_norm", "",
             f"METHODS = {tuple(RK_METHODS)!r}",
             f"FINGERPRINTS = {tuple(fingerprint(m) for m in RK_METHODS.values())!r}"]
    for key, m in zip(keys, RK_METHODS.values(), strict=True):
        lines += _stages(key, m) + _error(key, m) + _dense(key, m)
    lines += _dispatch(keys)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    TARGET.write_text(source())
