"""Expressions in blockflow's small language: functions a file may hold without holding code.

A file cannot carry a Python function (loading never executes code), so a
``Source`` or ``Function`` written to a file gives its function as an
expression such as ``"0.5*sin(16.1*t)"`` or ``"u[0]*u[1]"``. The language:

* numbers (``2``, ``0.5``, ``1e-3``) -- every number is a float;
* the names of the arguments (``t``, and a block's inputs ``u`` or
  ``u0``, ``u1``, ...), an input element by a constant index (``u[0]``);
* the block's scalar parameters, named in its ``params``
  (``Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1})``; see
  :func:`blockflow.model.block_function`);
* the constants ``pi``, ``e`` and ``inf``;
* ``+ - * / // % **``, unary ``-`` and ``+``, comparisons
  (``< <= > >= == !=``, chains included);
* calls of the functions in :data:`FUNCTIONS` (numpy's: ``sin``, ``exp``,
  ``where``, ``clip``, ``minimum``, ...), positional arguments only;
* a list ``[a, b]`` for a vector result.

The text is parsed with :func:`ast.parse` and every node is checked against
that whitelist; anything else (an attribute, a lambda, a comprehension,
``and``/``or``, a name such as ``__import__``) is refused with a
:class:`~blockflow.errors.FileFormatError` naming the offending piece.
The checked tree is turned once into nested Python closures that call the
numpy functions; nothing is ever passed to ``eval``. Being numpy code, an
expression traces like any block method: the compiler records it into the
block's expression graph (a block's parameters named in it as symbols),
from which the compiled code is derived.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import FileFormatError

#: The longest expression text accepted, in characters.
MAX_LENGTH = 10_000
#: The deepest nesting of an expression (parentheses, calls, operators).
MAX_DEPTH = 100

_UNARY = ("sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh", "exp", "expm1",
          "log", "log1p", "log10", "log2", "sqrt", "abs", "sign", "floor", "ceil", "logical_not")
_BINARY = ("arctan2", "hypot", "minimum", "maximum", "power", "fmod", "logical_and", "logical_or")
#: The functions an expression may call: name -> (the numpy function, its number of arguments).
FUNCTIONS: dict[str, tuple[Callable, int]] = {
    **{name: (getattr(np, name), 1) for name in _UNARY},
    **{name: (getattr(np, name), 2) for name in _BINARY},
    "where": (np.where, 3),
    "clip": (np.clip, 3),
}
#: The named constants.
CONSTANTS: dict[str, float] = {"pi": float(np.pi), "e": float(np.e), "inf": float(np.inf)}

_BINOPS = {ast.Add: (operator.add, "+"), ast.Sub: (operator.sub, "-"), ast.Mult: (operator.mul, "*"),
           ast.Div: (operator.truediv, "/"), ast.FloorDiv: (operator.floordiv, "//"),
           ast.Mod: (operator.mod, "%"), ast.Pow: (operator.pow, "**")}
_UNARYOPS = {ast.USub: (operator.neg, "-"), ast.UAdd: (operator.pos, "+")}
_COMPARE = {ast.Lt: (operator.lt, "<"), ast.LtE: (operator.le, "<="), ast.Gt: (operator.gt, ">"),
            ast.GtE: (operator.ge, ">="), ast.Eq: (operator.eq, "=="), ast.NotEq: (operator.ne, "!=")}
_HINTS = {
    ast.Attribute: "attribute access is not part of the language (write sin(t), not np.sin(t))",
    ast.Lambda: "a lambda is code; write the expression itself, e.g. 'sin(3*t)'",
    ast.BoolOp: "'and'/'or' are not part of the language; use logical_and(a, b) or where(...)",
    ast.IfExp: "'a if c else b' is not part of the language; use where(c, a, b)",
    ast.ListComp: "comprehensions are not part of the language",
    ast.GeneratorExp: "comprehensions are not part of the language",
    ast.Starred: "starred arguments are not part of the language",
    ast.Dict: "dicts are not part of the language",
    ast.NamedExpr: "':=' is not part of the language",
}


def _piece(node: ast.AST, text: str) -> str:
    segment = ast.get_source_segment(text, node)
    return repr(segment if segment is not None and len(segment) <= 60 else f"{(segment or '')[:57]}...")


class _Builder:
    """Checks one parsed expression and turns it into closures of the argument tuple ``a``."""

    def __init__(self, text: str, args: tuple[str, ...]) -> None:
        self.text, self.args = text, args
        self.index = {name: i for i, name in enumerate(args)}

    def fail(self, node: ast.AST, what: str) -> FileFormatError:
        col = getattr(node, "col_offset", None)
        at = f" at column {col + 1}" if col is not None else ""
        return FileFormatError(
            f"expression {self.text!r}: {_piece(node, self.text)}{at}: {what}; the language has numbers, the "
            f"names {', '.join(self.args) or '(none)'}, {', '.join(CONSTANTS)}, + - * / // % **, comparisons, "
            f"lists and the functions {', '.join(sorted(FUNCTIONS))}")

    def build(self, node: ast.AST, depth: int = 0) -> Callable:
        if depth > MAX_DEPTH:
            raise self.fail(node, f"nested deeper than {MAX_DEPTH} levels")
        method = getattr(self, f"_{type(node).__name__}", None)
        if method is None:
            hint = _HINTS.get(type(node), f"a {type(node).__name__} is not part of the language")
            raise self.fail(node, hint)
        return method(node, depth + 1)

    def _Constant(self, node, depth):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(node, f"only numbers are allowed as constants, got a {type(value).__name__}")
        value = float(value)          # no Python big integers (9**9**9 is a float overflow, at once)
        return lambda a: value

    def _Name(self, node, depth):
        if node.id in self.index:
            i = self.index[node.id]
            return lambda a: a[i]
        if node.id in CONSTANTS:
            value = CONSTANTS[node.id]
            return lambda a: value
        if node.id in FUNCTIONS:
            raise self.fail(node, f"{node.id!r} is a function: call it, e.g. {node.id}(t)")
        raise self.fail(node, f"unknown name {node.id!r}")

    def _BinOp(self, node, depth):
        if type(node.op) not in _BINOPS:
            raise self.fail(node, f"the operator {type(node.op).__name__} is not part of the language")
        op = _BINOPS[type(node.op)][0]
        left, right = self.build(node.left, depth), self.build(node.right, depth)
        return lambda a: op(left(a), right(a))

    def _UnaryOp(self, node, depth):
        if type(node.op) not in _UNARYOPS:
            raise self.fail(node, f"the operator {type(node.op).__name__} is not part of the language"
                            + ("; use logical_not(c)" if isinstance(node.op, ast.Not) else ""))
        op = _UNARYOPS[type(node.op)][0]
        inner = self.build(node.operand, depth)
        return lambda a: op(inner(a))

    def _Compare(self, node, depth):
        for cmp in node.ops:
            if type(cmp) not in _COMPARE:
                raise self.fail(node, f"the comparison {type(cmp).__name__} is not part of the language")
        terms = [self.build(n, depth) for n in (node.left, *node.comparators)]
        ops = [_COMPARE[type(cmp)][0] for cmp in node.ops]
        if len(ops) == 1:
            first, second, op = terms[0], terms[1], ops[0]
            return lambda a: op(first(a), second(a))

        def chain(a):              # a < b < c is (a < b) and (b < c), element by element
            values = [f(a) for f in terms]
            result = ops[0](values[0], values[1])
            for k in range(1, len(ops)):
                result = np.logical_and(result, ops[k](values[k], values[k + 1]))
            return result
        return chain

    def _Call(self, node, depth):
        if not isinstance(node.func, ast.Name):
            self.build(node.func, depth)            # an attribute, a lambda: refused with its own hint
        if not isinstance(node.func, ast.Name):
            raise self.fail(node, "only the language's functions may be called, by name")
        name = node.func.id
        if name not in FUNCTIONS:
            raise self.fail(node, f"{name!r} is not a function of the language")
        if node.keywords:
            raise self.fail(node, "keyword arguments are not part of the language")
        func, n = FUNCTIONS[name]
        if len(node.args) != n:
            raise self.fail(node, f"{name} takes {n} argument{'s' if n != 1 else ''}, got {len(node.args)}")
        parts = [self.build(arg, depth) for arg in node.args]
        if n == 1:
            only = parts[0]
            return lambda a: func(only(a))
        return lambda a: func(*[f(a) for f in parts])

    def _Subscript(self, node, depth):
        if not isinstance(node.value, ast.Name) or node.value.id not in self.index:
            self.build(node.value, depth)           # an attribute, an unknown name: refused as such
        if not (isinstance(node.value, ast.Name) and node.value.id in self.index and node.value.id != "t"):
            raise self.fail(node, "only an input may be indexed, by a constant, e.g. u[0]")
        index = node.slice
        if not (isinstance(index, ast.Constant) and type(index.value) is int and index.value >= 0):
            raise self.fail(node, "an index must be a constant integer >= 0, e.g. u[1]")
        i, k = self.index[node.value.id], index.value
        return lambda a: a[i][k]

    def _List(self, node, depth):
        if not node.elts:
            raise self.fail(node, "an empty list has no value")
        parts = [self.build(e, depth) for e in node.elts]
        return lambda a: [f(a) for f in parts]         # a list such as [sin(t), 1.0], as a Python function returns

    _Tuple = _List


class Expression:
    """A function written in blockflow's small language (see the module docstring).

    Call it with one value per name of ``args``, positionally, as a
    ``Source`` calls ``func(t)`` and a ``Function`` calls ``func(u0, u1)``;
    arrays broadcast over their trailing batch axis as numpy code does.

    Parameters
    ----------
    text : str
        The expression, e.g. ``"0.5*sin(16.1*t)"``.
    args : sequence of str
        The names the expression may use for its arguments, in call order.

    Attributes
    ----------
    text : str
        The expression as given.
    args : tuple of str
        The argument names.

    Raises
    ------
    FileFormatError
        If the text is not an expression of the language; the message names
        the offending piece.

    Examples
    --------
    >>> f = Expression("0.5*sin(16.1*t)")
    >>> float(f(0.0))
    0.0
    """

    def __init__(self, text: str, args: Sequence[str] = ("t",)) -> None:
        if not isinstance(text, str):
            raise FileFormatError(f"expression: got {text!r}, expected a string such as 'sin(3*t)'")
        args = tuple(args)
        if not all(isinstance(a, str) and a.isidentifier() for a in args) or len(set(args)) != len(args):
            raise FileFormatError(f"expression {text!r}: argument names {args!r} must be distinct identifiers")
        if len(text) > MAX_LENGTH:
            raise FileFormatError(f"expression of {len(text):,} characters: longer than the {MAX_LENGTH:,} "
                                  "accepted")
        try:
            tree = ast.parse(text.strip(), mode="eval")
        except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
            reason = exc.msg if isinstance(exc, SyntaxError) else "too deeply nested or not text"
            raise FileFormatError(f"expression {text!r}: not an expression ({reason}); expected e.g. "
                                  "'0.5*sin(16.1*t)'") from None
        self.text = text
        self.args = args
        self._tree = tree.body
        builder = _Builder(text.strip(), args)
        # Dunder names first: '__import__' is named as such, not the attribute chain around it.
        for node in ast.walk(tree.body):
            if isinstance(node, ast.Name) and node.id.startswith("__"):
                raise builder.fail(node, f"{node.id!r} is not a name of the language")
        self._call = builder.build(tree.body)

    def __call__(self, *values: Any) -> Any:
        if len(values) != len(self.args):
            raise TypeError(f"expression {self.text!r} takes {len(self.args)} argument(s) "
                            f"({', '.join(self.args)}), got {len(values)}")
        return self._call(values)

    def with_args(self, args: Sequence[str]) -> Expression:
        """The same text with other argument names (a block binds its own: ``t``, its inputs).

        Parameters
        ----------
        args : sequence of str
            The argument names, in call order.

        Returns
        -------
        Expression
        """
        return self if tuple(args) == self.args else Expression(self.text, args)

    @property
    def is_vector(self) -> bool:
        """True when the expression is a list ``[a, b, ...]`` (one value per element)."""
        return isinstance(self._tree, ast.List | ast.Tuple)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Expression) and other.text == self.text

    def __hash__(self) -> int:
        return hash(("Expression", self.text))

    def __reduce__(self):               # pickled by its text (the closures are rebuilt)
        return (Expression, (self.text, self.args))

    def __repr__(self) -> str:
        return f"expression({self.text!r})"

    def __str__(self) -> str:
        return self.text


def expression(text: str, args: Sequence[str] = ("t",)) -> Expression:
    """An :class:`Expression` made from ``text`` in blockflow's small language.

    ``Source("0.5*sin(16.1*t)")`` and ``Function("u[0]*u[1]", inputs=2)``
    accept the text directly; a block binds the argument names it calls
    with (``t`` for a source, its input ports for a function).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"where(t < 2, 1.0, 0.0)"``.
    args : sequence of str
        The argument names, in call order (default: ``("t",)``).

    Returns
    -------
    Expression

    Raises
    ------
    FileFormatError
        If the text is not an expression of the language.
    """
    return Expression(text, args)

