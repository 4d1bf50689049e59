"""Rendering a block's :class:`~blockflow.block.ScalarForm` into Python text.

A scalar form's expressions name inputs by port (``{u0[1]}``), the block's
states as ``{x[i]}``, time as ``{t}`` and objects of ``names`` by key
(``{f}``). :func:`render` fills those fields in, for the code generator,
the fused plan's source functions and ``check_block``, and turns every way a
form can be wrong -- a field that is not there, an index past a port's
width, the wrong number of expressions, text that is not an expression, an
input port that a reserved field hides -- into a :class:`FormError` naming
the block.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import BlockflowError

#: Fields a form uses for the state and time; an input port may not be named so.
RESERVED = ("x", "t")


class FormError(BlockflowError):
    """A block's linear or scalar form cannot be used as written.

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


def _where(path: str, block) -> str:
    return f"block '{path}' ({type(block).__name__})"


def fields(path: str, block, form, inputs: Mapping[str, Sequence[str]], state: Sequence[str], t: str,
           names: Mapping[str, str]) -> dict:
    """The format fields of ``form``: inputs by port, ``x``, ``t`` and ``names``.

    ``path`` is the block's name in the diagram, for messages;
    ``names`` maps each key of ``form.names`` to the text that stands for it.
    """
    where = _where(path, block)
    hidden = sorted(set(block.inputs) & (set(RESERVED) | set(form.names)))
    if hidden:
        port = hidden[0]
        raise FormError(
            f"{where}: its scalar_form cannot name input port {port!r}: in a form {{x}} is the block's "
            f"state, {{t}} the time and the keys of names {sorted(form.names)} are objects. Rename the "
            "input port, or rename the key in names", block=path, port=port)
    return {**inputs, **names, "x": list(state), "t": t}


def render(path: str, block, expressions: Sequence[str], width: int, values: Mapping, what: str) -> list[str]:
    """Fill ``values`` into each expression; exactly ``width`` are expected."""
    where = _where(path, block)
    expressions = list(expressions)
    if len(expressions) != width:
        raise FormError(f"{where}: scalar_form gives {len(expressions)} expressions for {what}, "
                        f"expected {width} (one per element)", block=path)
    out = []
    for expr in expressions:
        try:
            text = expr.format(**values)
            compile(text, "<scalar form>", "eval")
        except (KeyError, IndexError, ValueError, AttributeError, TypeError, SyntaxError) as exc:
            raise FormError(
                f"{where}: scalar_form expression {expr!r} for {what} cannot be used "
                f"({type(exc).__name__}: {exc}); fields are the input ports {{port[i]}}, the state {{x[i]}}, "
                "the time {t} and the keys of names", block=path) from None
        out.append(text)
    return out


def _shape_of(where: str, path: str, what: str, value, shape: tuple[int, ...]) -> None:
    got = np.shape(value)
    if tuple(got) != shape and not (len(shape) == 1 and tuple(got) in ((shape[0], 1), (1, shape[0]))):
        raise FormError(f"{where}: linear_form {what} has shape {tuple(got)}, expected {shape}", block=path)


def check(path: str, block, p) -> None:
    """Check ``block``'s linear and scalar forms for parameters ``p`` against
    its ports and states (at compile, so that a form that does not fit is an
    error naming the block before anything runs)."""
    where = f"block '{path}' ({type(block).__name__})"
    try:
        linear = block.linear_form(p)
        scalar = None if linear is not None else block.scalar_form(p)
    except BlockflowError:
        raise
    except Exception as exc:
        raise FormError(f"{where}: linear_form(p) or scalar_form(p) raised {type(exc).__name__}: {exc}",
                        block=path) from exc
    n = block.n_states
    if linear is not None:
        ins, outs = block.inputs, block.outputs
        for port, c in linear.C.items():
            if port not in outs:
                raise FormError(f"{where}: linear_form C names unknown output {port!r}", block=path, port=port)
            if n:
                _shape_of(where, path, f"C[{port!r}]", c, (outs[port].width, n))
        for (o, k), d in linear.D.items():
            if o not in outs or k not in ins:
                raise FormError(f"{where}: linear_form D names unknown ports ({o!r}, {k!r})", block=path)
            _shape_of(where, path, f"D[({o!r}, {k!r})]", d, (outs[o].width, ins[k].width))
        if n and linear.A is not None:
            _shape_of(where, path, "A", linear.A, (n, n))
            for k, b in (linear.B or {}).items():
                if k not in ins:
                    raise FormError(f"{where}: linear_form B names unknown input {k!r}", block=path, port=k)
                _shape_of(where, path, f"B[{k!r}]", b, (n, ins[k].width))
        return
    if scalar is None:
        return
    names = {key: key for key in scalar.names}
    inputs = {port: [f"u{i}" for i in range(ip.width)] for port, ip in block.inputs.items()}
    values = fields(path, block, scalar, inputs, [f"x{i}" for i in range(n)], "t", names)
    for port, out in block.outputs.items():
        render(path, block, scalar.outputs.get(port, ()), out.width, values, f"output {port!r}")
    if scalar.derivs:
        render(path, block, scalar.derivs, n, values, "derivs")
