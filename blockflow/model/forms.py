"""A block's math stated once: its :class:`~blockflow.model.block.LinearForm`
and :class:`~blockflow.model.block.ScalarForm`, their one evaluator and
their one renderer.

A linear form is read through :func:`linear_parts` (its matrices in one
fixed order and shape) everywhere: the fused plan and the code generator
take their coefficients from it, :func:`linear_values` evaluates it (for
``check_block`` and the tests).

A scalar form's expressions name inputs by port (``{u0[1]}``), the block's
states as ``{x[i]}``, time as ``{t}``, parameters as ``{p[name]}`` (a
scalar) or ``{p[name][i]}`` (element ``i`` of the flattened array), and
objects of ``names`` by key (``{f}``). :func:`render` fills those fields in,
for the code generator, the fused plan's source functions and
:func:`scalar_values`, and turns every way a form can be wrong -- a field
that is not there, an index past a port's width, the wrong number of
expressions, text that is not an expression, an input port that a reserved
field hides -- into a :class:`FormError` naming the block.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import BlockflowError

#: Fields a form uses for the state, time and parameters; an input port may not be named so.
RESERVED = ("x", "t", "p")


class FormError(BlockflowError):
    """A block's linear or scalar form cannot be used as written.

    Parameters
    ----------
    message : str
        The message.
    block : str
        Kept as the attribute of the same name.
    port : str or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    block : str
        The block (hierarchical name where known).
    port : str or None
        The port concerned, if any.
    """

    def __init__(self, message: str, *, block: str = "", port: str | None = None) -> None:
        super().__init__(message)
        self.block = block
        self.port = port


def where(path: str, block) -> str:
    """How messages name a block: ``block 'plant' (TransferFunction)``."""
    return f"block '{path}' ({type(block).__name__})"


def fields(path: str, block, form, inputs: Mapping[str, Sequence[str]], state: Sequence[str], t: str,
           names: Mapping[str, str], params: Mapping[str, Any] | None = None) -> dict:
    """The format fields of ``form``: inputs by port, ``x``, ``t``, ``p`` and ``names``.

    ``path`` is the block's name in the diagram, for messages;
    ``names`` maps each key of ``form.names`` to the text that stands for it;
    ``params`` maps each parameter to the text of a scalar or a list of texts
    (its flattened elements), see :func:`param_fields`.
    """
    named = where(path, block)
    hidden = sorted(set(block.inputs) & (set(RESERVED) | set(form.names)))
    if hidden:
        port = hidden[0]
        raise FormError(
            f"{named}: its scalar_form cannot name input port {port!r}: in a form {{x}} is the block's "
            f"state, {{t}} the time, {{p}} the parameters and the keys of names {sorted(form.names)} are "
            "objects. Rename the input port, or rename the key in names", block=path, port=port)
    return {**inputs, **names, "x": list(state), "t": t, "p": dict(params or {})}


def render(path: str, block, expressions: Sequence[str], width: int, values: Mapping, what: str) -> list[str]:
    """Fill ``values`` into each expression; exactly ``width`` are expected."""
    named = where(path, block)
    expressions = list(expressions)
    if len(expressions) != width:
        raise FormError(f"{named}: scalar_form gives {len(expressions)} expressions for {what}, "
                        f"expected {width} (one per element)", block=path)
    out = []
    for expr in expressions:
        try:
            text = expr.format(**values)
            compile(text, "<scalar form>", "eval")
        except (KeyError, IndexError, ValueError, AttributeError, TypeError, SyntaxError) as exc:
            raise FormError(
                f"{named}: scalar_form expression {expr!r} for {what} cannot be used "
                f"({type(exc).__name__}: {exc}); fields are the input ports {{port[i]}}, the state {{x[i]}}, "
                "the time {t}, the parameters {p[name]} or {p[name][i]} and the keys of names",
                block=path) from None
        out.append(text)
    return out


def param_fields(block, p: Mapping[str, np.ndarray], name_of) -> dict:
    """``{p[...]}`` fields: each parameter as ``name_of(param, i)`` for a
    scalar, or a list of those for the elements of an array (flattened)."""
    out = {}
    for name in block.params:
        size = int(np.size(p[name]))
        names = [name_of(name, i) for i in range(size)]
        out[name] = names[0] if np.ndim(p[name]) == 0 else names
    return out


def _part(what, value, shape: tuple[int, int], *, column: bool = False) -> np.ndarray:
    """``value`` as a float matrix of exactly ``shape``; a ``column`` (``y0``,
    ``x_const``) may also be given as a vector."""
    m = np.asarray(value, dtype=float)
    if m.shape != shape and not (column and m.shape == shape[:1]):
        raise FormError(f"linear_form(): {what!r} has shape {m.shape}, expected {shape}")
    return m.reshape(shape)


def linear_parts(block, form) -> list[tuple[tuple, np.ndarray]]:
    """The matrices of ``form``, each 2-D, in one fixed order:
    ``("C", port)``, ``("y0", port)``, ``("D", (port, input))`` for each output
    port, then ``("A", None)``, ``("B", input)``, ``("x_const", None)``.

    Parts that are absent are left out; ``y0`` and ``x_const`` are columns.
    Every user of a linear form reads it through this function; a matrix
    of the wrong shape is a :class:`FormError`.
    """
    n = block.n_states
    parts = []
    for port, out in block.outputs.items():
        if n and port in form.C:
            parts.append((("C", port), _part(port, form.C[port], (out.width, n))))
        if form.y0 is not None and port in form.y0:
            parts.append((("y0", port), _part(port, form.y0[port], (out.width, 1), column=True)))
        for (o, k), d in form.D.items():
            if o == port:
                parts.append((("D", (o, k)), _part((o, k), d, (out.width, block.inputs[k].width))))
    if n and form.A is not None:
        parts.append((("A", None), _part("A", form.A, (n, n))))
        for k, b in (form.B or {}).items():
            parts.append((("B", k), _part(k, b, (n, block.inputs[k].width))))
        if form.x_const is not None:
            parts.append((("x_const", None), _part("x", form.x_const, (n, 1), column=True)))
    return parts


def linear_values(block, form, x: np.ndarray, u: Mapping[str, np.ndarray]) -> tuple[dict, np.ndarray | None]:
    """``(outputs, dx)`` of a linear form at state ``x`` and inputs ``u``
    (``dx`` None for a block without a state equation)::

        y_o = C[o] x + sum_k D[(o, k)] u_k + y0[o],     x' = A x + sum_k B[k] u_k + x_const
    """
    x = np.asarray(x, dtype=float)
    y = {port: np.zeros((out.width, *x.shape[1:])) for port, out in block.outputs.items()}
    dx = np.zeros(x.shape) if block.n_states and form.A is not None else None
    for (kind, key), m in linear_parts(block, form):
        if kind == "C":
            y[key] = y[key] + m @ x
        elif kind == "y0":
            y[key] = y[key] + (m if x.ndim > 1 else m[:, 0])
        elif kind == "D":
            y[key[0]] = y[key[0]] + m @ np.asarray(u[key[1]], dtype=float)
        elif kind == "A":
            dx = dx + m @ x
        elif kind == "B":
            dx = dx + m @ np.asarray(u[key], dtype=float)
        else:
            dx = dx + (m if x.ndim > 1 else m[:, 0])
    return y, dx


def element(value, i: int) -> float:
    """Element ``i`` of a number or an array: ``_element`` of compiled forms, in Python."""
    return float(np.asarray(value, dtype=float).ravel()[i])


@dataclass(frozen=True)
class ScalarFormLike:
    """Expressions read as a scalar form's (``diffusion_form``: its expressions as ``derivs``)."""

    outputs: Mapping[str, Sequence[str]]
    derivs: Sequence[str] = ()
    names: Mapping[str, Any] = field(default_factory=dict)


def scalar_values(path: str, block, form, t: float, x, u: Mapping, p: Mapping, *,
                  stage: str = "both", width: int | None = None) -> tuple[dict | None, np.ndarray | None]:
    """``(outputs, dx)`` of a scalar form at one sample, by evaluating its
    rendered expressions (``dx`` None when the form gives no ``derivs``).

    ``stage`` is ``"output"`` or ``"deriv"`` to evaluate one of them only
    (``u`` then needs only the inputs that one reads); the other is None.
    ``width`` is the number of ``derivs`` expected (default: the block's
    states). Expressions may use ``math``, ``np`` and ``_element`` (the
    helpers compiled forms use).
    """
    env = {"math": math, "np": np, "_element": element, "_x": [float(e) for e in np.reshape(x, -1)],
           "_t": float(t)}
    inputs = {}
    for port, value in u.items():
        env[f"_u_{port}"] = [float(e) for e in np.reshape(value, -1)]
        inputs[port] = [f"_u_{port}[{i}]" for i in range(np.size(value))]
    for name in block.params:
        env[f"_p_{name}"] = [float(e) for e in np.reshape(p[name], -1)]
    local = {key: f"_n_{key}" for key in form.names}
    env.update({local[key]: obj for key, obj in form.names.items()})
    values = fields(path, block, form, inputs, [f"_x[{i}]" for i in range(block.n_states)], "_t", local,
                    param_fields(block, p, lambda name, i: f"_p_{name}[{i}]"))

    def run(exprs, width, what):
        return np.array([eval(e, env, {}) for e in render(path, block, exprs, width, values, what)],  # noqa: S307
                        dtype=float)

    y = dx = None
    if stage != "deriv":
        y = {port: run(form.outputs.get(port, ()), out.width, f"output {port!r}")
             for port, out in block.outputs.items()}
    if stage != "output" and block.n_states and form.derivs:
        dx = run(form.derivs, block.n_states if width is None else width, "derivs")
    return y, dx


def check(path: str, block, p) -> tuple:
    """Check ``block``'s linear and scalar forms for parameters ``p`` against
    its ports and states (at compile, so that a form that does not fit is an
    error naming the block before anything runs); return ``(linear, scalar)``,
    the forms (None where the block gives none; ``scalar`` is None when
    ``linear`` is not)."""
    named = where(path, block)
    try:
        linear = block.linear_form(p)
        scalar = None if linear is not None else block.scalar_form(p)
    except BlockflowError:
        raise
    except Exception as exc:
        raise FormError(f"{named}: linear_form(p) or scalar_form(p) raised {type(exc).__name__}: {exc}",
                        block=path) from exc
    n = block.n_states
    if linear is not None:
        ins, outs = block.inputs, block.outputs
        for port in linear.C:
            if port not in outs:
                raise FormError(f"{named}: linear_form C names unknown output {port!r}", block=path, port=port)
        for o, k in linear.D:
            if o not in outs or k not in ins:
                raise FormError(f"{named}: linear_form D names unknown ports ({o!r}, {k!r})", block=path)
            if k not in outs[o].depends_on:
                # The schedule evaluates o before k's source may be known: the form would read a stale value.
                raise FormError(f"{named}: linear_form D[({o!r}, {k!r})] is given, but output {o!r} does not "
                                f"list {k!r} in depends_on; add it there or drop the entry", block=path, port=o)
        for k in (linear.B or {}) if n and linear.A is not None else ():      # B is read only with A
            if k not in ins:
                raise FormError(f"{named}: linear_form B names unknown input {k!r}", block=path, port=k)
        try:
            linear_parts(block, linear)           # the shapes, by the rule every user reads the form with
        except FormError as exc:
            raise FormError(f"{named}: {exc}", block=path) from None
        return linear, None
    if scalar is None:
        return None, None
    names = {key: key for key in scalar.names}
    inputs = {port: [f"u{i}" for i in range(ip.width)] for port, ip in block.inputs.items()}
    values = fields(path, block, scalar, inputs, [f"x{i}" for i in range(n)], "t", names,
                    param_fields(block, p, lambda name, i: f"p{i}"))
    for port, out in block.outputs.items():
        render(path, block, scalar.outputs.get(port, ()), out.width, values, f"output {port!r}")
    if scalar.derivs:
        render(path, block, scalar.derivs, n, values, "derivs")
    return None, scalar
