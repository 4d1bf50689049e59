"""An expression graph written out as straight-line scalar code (Python or numba).

:func:`emit` turns the output nodes of a traced hook into the text of
statements ``name = expression`` (for the subexpressions used more than
once) and one expression per output, in one of two dialects:

* ``"python"``: plain Python on floats (and bools), run by the
  interpreter;
* ``"numba"``: the same shape of code, to be placed inside a function
  compiled with ``numba.njit(error_model="numpy")``; there every
  template with a conditional (``where``, ``maximum``, ``sign``, a truth
  value made a float, ...) is a call of a small compiled function
  bound in ``globals`` (``{prefix}_h0``), so the code has no branches:
  numba's compile time grows faster than linearly with the branches of
  one function (2000 nodes of ``where``: 80 s inline, 26 s as calls).

A node used once is written inline in its user's text; a node used more
than once (or by a template that names its argument more than once), an
opaque call, and a node whose inline text would nest deeper than
:data:`MAX_DEPTH` get a temporary ``{prefix}{k}``. Leaves are written as
``name_of(leaf)``, constants as their exact ``repr`` (``inf``/``nan`` as
names bound in ``globals``). Everything else the text names is bound in
:attr:`Emitted.globals` under ``{prefix}_{what}`` (helpers, numpy's
functions) or ``{prefix}f{k}`` (opaque functions).

The value of the emitted code is what :func:`graph.evaluate` gives on
float64 scalars, bit for bit (signed zeros included; any NaN for NaN, its
sign too, since ``copysign`` shows it: the code's own NaNs are the
hardware's ``0/0``, as numpy's):

* ``+ - *``, comparisons: the operators (IEEE); truth values are Python
  bools, used as 1/0 in arithmetic like numpy's (``(1.0 if c else 0.0)``
  where numpy makes a float of one); ``where(c, a, b)`` is
  ``(a if c else b)`` (``c`` true when nonzero, NaN included);
  ``logical_*`` on ``(v != 0)``;
* ``a / b``: the operator; at ``b == 0`` (Python raises) numpy's value,
  ``nan`` for ``0/0`` and ``nan/0``, else ``+-inf`` by the signs;
  numba's ``error_model="numpy"`` gives the same itself;
* ``floor_divide``/``remainder``: Python's float ``//`` and ``%`` are
  numpy's (the same algorithm: ``fmod`` and a sign correction); at
  ``b == 0`` numpy's ``a / b`` and ``nan``. numba's ``//`` and ``%`` are
  numpy's at every edge too (its ``np.floor_divide`` and ``np.remainder``
  are not: ``inf // 2`` and the sign of a zero remainder); ``fmod``:
  ``math.fmod``, ``nan`` where it raises;
* ``maximum``/``minimum``: NaN propagates, a tie gives the second
  argument (numpy's rule, so ``maximum(0.0, -0.0)`` is ``-0.0``);
  ``fmax``/``fmin``: a NaN is ignored, a tie gives the first argument
  (numpy's scalar rule; numpy's SIMD array loop gives the second, which
  differs only for ``0.0`` against ``-0.0``);
* ``absolute``, ``copysign``, ``sqrt`` (``nan`` below 0, ``-0.0`` kept),
  ``square`` (``a * a``), ``reciprocal`` (``1 / a``), ``sign`` (``nan`` for
  NaN, ``0.0`` for both zeros), ``heaviside``, ``isnan``/``isinf``/
  ``isfinite``, ``deg2rad``/``rad2deg`` (numpy's ``a * (pi/180)``):
  exact formulas; ``floor``/``ceil``/``trunc``/``rint``: exact (the
  sign of a zero result that of the argument, as numpy);
* numpy's types of truth values: an operation on truth values only
  (``True + True`` is ``True`` in numpy, ``sin(True)`` a float16,
  ``power(True, True)`` an int8) is its value for each combination of
  the arguments, computed by numpy, selected by the arguments; in the
  ``"python"`` dialect an operation on such float16 (int8) values is
  computed by numpy's function on the values cast back to float16, as
  numpy does (the ``"numba"`` dialect computes those in float64: the one
  place it is not numpy's type rule);
* the transcendental functions (``exp`` ... ``arctanh``, ``cbrt``,
  ``power``, ``arctan2``, ``hypot``): in the ``"python"`` dialect numpy's
  own scalar function (``float(np.sin(a))``), so the value is numpy's by
  construction -- numpy's loops are not the C library's where numpy uses
  its own SIMD code (SVML on AVX-512 machines: ``math.exp`` differs from
  ``np.exp`` in the last bit on a few percent of arguments there).
  numpy's warnings (``log(-1)``, ``exp(1000)``) then follow
  ``np.errstate``, as in :func:`graph.evaluate`: run the code under
  ``np.errstate(all="ignore")``. In the ``"numba"`` dialect numba's
  ``np.sin`` is the C library's: equal to numpy's where numpy calls the C
  library, otherwise each within its error bound of the correctly
  rounded value (numpy's float64 SIMD functions: 1 ulp, ``cbrt`` and
  ``tanh`` 2, by numpy's validation tables), so a few ulp apart --
  measured on an AVX-512 machine: 3 ulp (``cbrt``), 2 (``tanh``,
  ``sinh``), 1 for the others; and at one special value numpy's
  AVX-512 ``power`` is not C's: ``(-inf) ** 0.5`` is NaN there, ``inf``
  in C (and numba);
* an opaque call: its function bound in ``globals``, called with the
  arguments' texts into a temporary, each result indexed (``_e0[1]``).
  In the ``"numba"`` dialect a Python function (or numba dispatcher) is
  compiled with :func:`blockflow.compiled.userfunc.compile_user` (Python's
  error model, as a block's function in the compiled backend) and its
  result read with an ``_item`` helper that accepts a number, an array or
  a tuple; the partial derivatives of an opaque call
  (:func:`blockflow.compiler.derivative.partials_opaque`) are compiled as
  the same central differences of the compiled function.
"""

from __future__ import annotations

import itertools
import math
import string
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import blockflow.compiler.graph as graph

from ..compiler.graph import BOOLEAN, OPS, Node
from ..errors import GraphError
from .emit_calls import callable_for, numba_helper, numba_item

#: Deepest nesting of an inline expression before a temporary is made (Python's parser has limits).
MAX_DEPTH = 24
DIALECTS = ("python", "numba")

_FIELDS: dict[str, list[str]] = {}          # template -> its named fields (helpers)
_LOGICAL = frozenset({"logical_and", "logical_or", "logical_xor", "logical_not"})
_COMPARE = frozenset({"less", "less_equal", "greater", "greater_equal", "equal", "not_equal"})
#: Functions the python dialect computes with numpy's own scalar function (numba: its np.* function).
_NUMPY = ("exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "sin", "cos", "tan", "arcsin",
          "arccos", "arctan", "sinh", "cosh", "tanh", "arcsinh", "arccosh", "arctanh", "cbrt",
          "power", "arctan2", "hypot")


def _F(name) -> str:
    """The format field ``{name}`` of a template."""
    return "{" + str(name) + "}"


def _call_text(op: str) -> str:
    """``{np_op}({0}, ...)``: numpy's function of ``op`` called with its arguments."""
    return _F("np_" + op) + "(" + ", ".join(_F(k) for k in range(OPS[op][0])) + ")"


_BOTH = {
    "add": "({0} + {1})", "subtract": "({0} - {1})", "multiply": "({0} * {1})",
    "maximum": "({0} if {0} > {1} or {0} != {0} else {1})",
    "minimum": "({0} if {0} < {1} or {0} != {0} else {1})",
    "fmax": "({0} if {0} >= {1} or {1} != {1} else {1})",
    "fmin": "({0} if {0} <= {1} or {1} != {1} else {1})",
    "copysign": "{copysign}({0}, {1})",
    "heaviside": "(0.0 if {0} < 0.0 else 1.0 if {0} > 0.0 else {1} if {0} == 0.0 else {0})",
    "less": "({0} < {1})", "less_equal": "({0} <= {1})", "greater": "({0} > {1})",
    "greater_equal": "({0} >= {1})", "equal": "({0} == {1})", "not_equal": "({0} != {1})",
    "logical_and": "({0} & {1})", "logical_or": "({0} | {1})", "logical_xor": "({0} != {1})",
    "logical_not": "(not {0})",
    "negative": "(-{0})", "positive": "{0}", "absolute": "abs({0})",
    "sign": "(1.0 if {0} > 0.0 else -1.0 if {0} < 0.0 else 0.0 if {0} == 0.0 else {0})",
    "square": "({0} * {0})",
    "deg2rad": "({0} * " + repr(math.pi / 180.0) + ")", "rad2deg": "({0} * " + repr(180.0 / math.pi) + ")",
    "isnan": "({0} != {0})", "isinf": "(abs({0}) == {inf})", "isfinite": "({0} - {0} == 0.0)",
    "where": "({1} if {0} else {2})",
}

_PYTHON = {
    **_BOTH,
    "divide": "({0} / {1} if {1} else {div0}({0}, {1}))",
    "reciprocal": "(1.0 / {0} if {0} else {div0}(1.0, {0}))",
    "floor_divide": "({0} // {1} if {1} else {div0}({0}, {1}))",
    "remainder": "({0} % {1} if {1} else {nan})",
    "fmod": "{fmod}({0}, {1})",
    "sqrt": "({sqrt}({0}) if {0} >= 0.0 else {nan})",
    **{op: _F(op) + "({0})" for op in ("floor", "ceil", "trunc", "rint")},
    **{op: "float(" + _call_text(op) + ")" for op in _NUMPY},
}

_NUMBA = {
    **_BOTH,
    "divide": "({0} / {1})", "reciprocal": "(1.0 / {0})",
    # numba's float // and % are Python's, and numpy's at a zero divisor under error_model="numpy"
    # (its np.floor_divide and np.remainder are not numpy's at infinities and signed zeros).
    "floor_divide": "({0} // {1})", "remainder": "({0} % {1})",
    # (A template with a conditional becomes a call of a small compiled function: see _branch_call.
    # numba's np.maximum and np.sign are not numpy's at signed zeros; its np.fmax and np.fmin are.)
    "fmax": "{np_fmax}({0}, {1})", "fmin": "{np_fmin}({0}, {1})",
    **{op: _call_text(op) for op in (*_NUMPY, "fmod", "sqrt", "floor", "ceil", "trunc", "rint")},
}


# -- the python dialect's helpers -----------------------------------------------------------------
with np.errstate(all="ignore"):
    #: The NaN the hardware makes (0/0; negative on x86), as numpy's operations give it: its sign
    #: shows through copysign, so the code's own NaNs are this one.
    NAN = float(np.float64(0.0) / np.float64(0.0))


def _div0(a, b):
    """``a / b`` for ``b == 0``, as numpy (Python raises): NaN for 0/0 and NaN/0, else +-inf."""
    if a != a or a == 0:
        return NAN
    return math.copysign(math.inf, a) * math.copysign(1.0, b)


def _fmod(a, b):
    """``math.fmod`` (exact, as C's and numpy's), NaN where Python raises (``fmod(inf, b)``, ``fmod(a, 0)``)."""
    try:
        return math.fmod(a, b)
    except ValueError:
        return NAN


_BIG = 2.0 ** 52          # from here on every float is an integer


def _rounder(to_int: Callable[[float], int], name: str) -> Callable[[float], float]:
    def rounded(a):
        if -_BIG < a < _BIG:
            r = float(to_int(a))
            return r if r else math.copysign(0.0, a)   # a zero result keeps the argument's sign (numpy)
        return a                                         # an integer already, inf or NaN
    rounded.__name__ = name
    rounded.__doc__ = f"numpy's {name} of a float, exactly (Python's rounding functions give ints)."
    return rounded


#: Operations whose result on float16 (int8) values is exact, so computed as on floats.
_EXACT = frozenset({"where", "maximum", "minimum", "fmax", "fmin", "negative", "positive", "absolute",
                    "copysign", "heaviside", "sign", "floor", "ceil", "trunc", "rint"})

_PY_HELPERS = {
    "inf": math.inf, "nan": NAN, "div0": _div0, "fmod": _fmod, "sqrt": math.sqrt,
    "copysign": math.copysign, "floor": _rounder(math.floor, "floor"), "ceil": _rounder(math.ceil, "ceil"),
    "trunc": _rounder(math.trunc, "trunc"), "rint": _rounder(round, "rint"),
    **{f"np_{op}": fn for op, (_, fn) in OPS.items()},
}
_NB_HELPERS = {
    "inf": math.inf, "nan": NAN, "copysign": math.copysign,
    **{f"np_{op}": getattr(np, op) for op in (*_NUMPY, "fmod", "sqrt", "floor", "ceil", "trunc", "rint",
                                              "fmax", "fmin")},
}


@dataclass
class Emitted:
    """The code of a graph (see :func:`emit`).

    Attributes
    ----------
    lines : list of str
        Statements ``name = expression``, in order, without indentation.
    results : list of str
        One expression per output (a name, a leaf's text, a literal, or a
        small expression), valid after ``lines``.
    globals : dict of str to object
        The names the text refers to besides the leaves (helpers, numpy
        functions, opaque functions), to put in the code's namespace.
    """

    lines: list[str]
    results: list[str]
    globals: dict[str, Any] = field(default_factory=dict)


def emit(outputs: Sequence[Node], name_of: Callable[[tuple], str], *, prefix: str = "_e",
         dialect: str = "python") -> Emitted:
    """Straight-line code computing ``outputs`` (rules and exactness in the module docstring).

    Parameters
    ----------
    outputs : sequence of Node
        The nodes to compute.
    name_of : callable
        ``name_of(leaf_name) -> str``: the text of a leaf (``"x3"``,
        ``"k[12]"``, ``"t"``); it must be an atom (a name, an indexed name).
    prefix : str
        The start of every name the code makes (temporaries ``{prefix}3``,
        globals ``{prefix}_nan``, ``{prefix}f0``); an identifier that the
        leaves' texts do not start with.
    dialect : {"python", "numba"}
        Plain Python, or code for a ``numba.njit(error_model="numpy")``
        function.

    Returns
    -------
    Emitted
        ``lines``, ``results`` and ``globals``.

    Raises
    ------
    GraphError
        An output that is not a node, a bad prefix or dialect.
    OptionalDependencyError
        The numba dialect with an opaque call, without numba installed.
    """
    outputs = list(outputs)
    for i, n in enumerate(outputs):
        if not isinstance(n, Node):
            raise GraphError(f"emit: outputs[{i}] is {type(n).__name__} {n!r}, expected a graph Node",
                             where="emit(outputs=...)")
    if dialect not in DIALECTS:
        raise GraphError(f"emit: dialect={dialect!r}, expected one of {DIALECTS}", where="emit(dialect=...)")
    if not (isinstance(prefix, str) and prefix.isidentifier()):
        raise GraphError(f"emit: prefix={prefix!r}, expected an identifier such as '_e'", where="emit(prefix=...)")
    return _Writer(name_of, prefix, dialect).write(outputs)


class _Writer:
    def __init__(self, name_of, prefix: str, dialect: str) -> None:
        self.name_of, self.prefix, self.dialect = name_of, prefix, dialect
        self.templates = _PYTHON if dialect == "python" else _NUMBA
        self.helpers = _PY_HELPERS if dialect == "python" else _NB_HELPERS
        # a truth value where numpy has a float (numba has no float(bool))
        self.as_float = "float({0})" if dialect == "python" else "(1.0 if {0} else 0.0)"
        self.branchy: dict[tuple, str] = {}
        self.globals: dict[str, Any] = {}
        self.lines: list[str] = []
        self.count = itertools.count()
        self.calls = itertools.count()

    def write(self, outputs: list[Node]) -> Emitted:
        nodes = graph.order(outputs)
        plan, kind, uses = {}, {}, {}
        for n in outputs:
            uses[id(n)] = uses.get(id(n), 0) + 1
        for node in nodes:              # pass 1: a template per node, and how often each node is named
            if node.op in ("const", "sym"):
                continue
            plan[id(node)], kind[id(node)] = self._plan(node, kind)
            for k, a in enumerate(node.args):
                uses[id(a)] = uses.get(id(a), 0) + plan[id(node)][0].count(_F(k))
        text, depth = {}, {}
        for node in nodes:              # pass 2: the texts, temporaries where needed
            nid = id(node)
            if node.op == "const":
                text[nid], depth[nid] = self._literal(node.value), 0
                continue
            if node.op == "sym":
                text[nid], depth[nid] = str(self.name_of(node.value)), 0
                continue
            template, coerce = plan[nid]
            args = [self._fill(self.as_float, [text[id(a)]]) if c else text[id(a)]
                    for a, c in zip(node.args, coerce, strict=True)]
            t = self._fill(template, args)
            d = 1 + max((depth[id(a)] for a in node.args), default=0)
            if uses.get(nid, 0) > 1 or d > MAX_DEPTH or node.op == "call":
                name = f"{self.prefix}{next(self.count)}"
                self.lines.append(f"{name} = {t}")
                t, d = name, 0
            text[nid], depth[nid] = t, d
        return Emitted(self.lines, [text[id(n)] for n in outputs], self.globals)

    # -- pass 1 ------------------------------------------------------------------------------------
    def _plan(self, node: Node, kind: dict) -> tuple[tuple[str, tuple], str]:
        """``((template, coerce flags), kind)``: ``kind`` the numpy dtype character of the node's value
        in :func:`graph.evaluate` ("d" float64, "?" a truth value, "e" float16 ...)."""
        op, args = node.op, node.args
        kinds = [kind.get(id(a), "d") for a in args]
        if op == "call":
            return (self._call(node), (False,) * len(args)), "call"
        if op == "item":
            item = f"{{0}}[{node.value}]" if self.dialect == "python" else f"{{item}}({{0}}, {node.value})"
            return (item, (False,)), "d"
        if all(k == "?" for k in kinds):
            table = _table(op, len(args), self._literal)
            if table is not None:
                return (table[0], (False,) * len(args)), table[1]
        if op in _LOGICAL:
            truth = [_F(k) if kinds[k] == "?" else f"({_F(k)} != 0.0)" for k in range(len(args))]
            return (self.templates[op].format(*truth), (False,) * len(args)), "?"
        if op in BOOLEAN:
            return (self.templates[op], (False,) * len(args)), "?"
        values = kinds[1:] if op == "where" else kinds
        if op == "where" and values == ["?", "?"]:
            return (self.templates[op], (False,) * 3), "?"
        coerce = tuple(k == "?" and (op != "where" or i > 0) for i, k in enumerate(kinds))
        if self.dialect == "python" and any(k not in "?d" for k in values):
            result = _numpy_kind(op, kinds)
            if result is not None and result != "d":
                return self._narrow(op, kinds, coerce, result)
        template = self.templates[op]
        if op == "divide" and self.dialect == "python" and args[1].op == "const" and args[1].value != 0.0:
            template = "({0} / {1})"       # a nonzero constant divisor cannot raise
        return (template, coerce), "d"

    def _narrow(self, op: str, kinds: list[str], coerce: tuple, result: str):
        """numpy computes on float16 (or int8) values in that type (``sin(True)`` is a float16): so does
        the code, with numpy's function on the values cast back, except where the value is exact in any
        precision (a selection, a sign, a rounding). The value is held as a Python float (int, bool)."""
        if op in _EXACT:
            return (self.templates[op], coerce), result
        cast = [_F("as_" + np.dtype(k).name) + "(" + _F(i) + ")" for i, k in enumerate(kinds)]
        back = "bool" if result == "?" else "float" if np.dtype(result).kind == "f" else "int"
        return (f"{back}({_F('np_' + op)}({', '.join(cast)}))", (False,) * len(kinds)), result

    def _call(self, node: Node) -> str:
        name = f"{self.prefix}f{next(self.calls)}"
        self.globals[name] = callable_for(node.value, self.dialect, len(node.args))
        if self.dialect == "numba":
            self.globals[f"{self.prefix}_item"] = numba_item()
        return name + "(" + ", ".join(_F(k) for k in range(len(node.args))) + ")"

    # -- pass 2 ------------------------------------------------------------------------------------
    def _fill(self, template: str, args: list[str]) -> str:
        fields = _FIELDS.get(template)
        if fields is None:
            fields = _FIELDS[template] = [f for _, f, _, _ in string.Formatter().parse(template)
                                          if f and not f.isdigit()]
        if self.dialect == "numba" and " if " in template:
            return self._branch_call(template, fields, args)
        return template.format(*args, **{f: self._global(f) for f in fields})

    def _branch_call(self, template: str, fields: list[str], args: list[str]) -> str:
        """A template with a conditional as a call of a small compiled function: numba's compile time
        grows faster than linearly with the branches of one function (a selection in a call is one)."""
        key = (template, len(args))
        if key not in self.branchy:
            name = f"{self.prefix}_h{len(self.branchy)}"
            # the fields' objects, and the constants' names already in the text (a table's inf)
            values = {**self.globals, **{f: self.globals[self._global(f)] for f in fields}}
            self.globals[name] = numba_helper(template, len(args), values)
            self.branchy[key] = name
        return f"{self.branchy[key]}({', '.join(args)})"

    def _global(self, what: str) -> str:
        name = f"{self.prefix}_{what}"
        if name not in self.globals:
            self.globals[name] = (numba_item() if what == "item" else np.dtype(what[3:]).type
                                  if what.startswith("as_") else self.helpers[what])
        return name

    def _literal(self, value: float) -> str:
        if value != value:            # the sign of a NaN shows through copysign: kept
            same = math.copysign(1.0, value) == math.copysign(1.0, NAN)
            return self._global("nan") if same else f"(-{self._global('nan')})"
        if math.isinf(value):
            return self._global("inf") if value > 0 else f"(-{self._global('inf')})"
        text = repr(float(value))
        return f"({text})" if text.startswith("-") else text


def _numpy_kind(op: str, kinds: list[str]) -> str | None:
    """The dtype character of numpy's result of ``op`` on values of the dtypes ``kinds`` (None: numpy
    has no loop for them, and raises, as evaluate does)."""
    try:
        with np.errstate(all="ignore"):
            return np.asarray(OPS[op][1](*(np.ones((), dtype=k)[()] for k in kinds))).dtype.char
    except TypeError:
        return None


def _table(op: str, arity: int, literal: Callable[[float], str]) -> tuple[str, str] | None:
    """``(template, kind)`` of ``op`` on truth values only: numpy's value for each combination,
    selected by the arguments; None where numpy has no such loop (it raises, as evaluate does)."""
    if op in ("where", "call", "item") or op in _LOGICAL or op in _COMPARE:
        return None
    fn = OPS[op][1]
    values = {}
    with np.errstate(all="ignore"):
        for combo in itertools.product((True, False), repeat=arity):
            try:
                values[combo] = fn(*(np.bool_(c) for c in combo))
            except TypeError:
                return None
    dtypes = {np.asarray(v).dtype.char for v in values.values()}
    if len(dtypes) != 1:
        return None
    (kind,) = dtypes
    texts = {c: (repr(bool(v)) if kind == "?" else literal(float(v))) for c, v in values.items()}
    if arity == 1:
        return _pick("{0}", texts[(True,)], texts[(False,)]), kind
    inner = {a: _pick("{1}", texts[(a, True)], texts[(a, False)]) for a in (True, False)}
    return _pick("{0}", inner[True], inner[False]), kind


def _pick(cond: str, yes: str, no: str) -> str:
    """``(yes if cond else no)``, or ``yes`` where both are the same text."""
    return yes if yes == no else f"({yes} if {cond} else {no})"
