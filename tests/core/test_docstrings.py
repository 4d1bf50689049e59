"""Docstrings: every public class and function has a numpydoc docstring that matches its signature.

The idea is python-control's ``control/tests/docstrings_test.py``: walk the
public API, and for every callable compare the parameters its signature takes
with those its docstring documents. This version parses the numpydoc sections
itself (no ``numpydoc`` dependency) and asks for the exact list, in order.

What is checked
---------------
The public API: the names in ``blockflow.__all__``, ``blockflow.model.__all__``,
``blockflow.testing.__all__`` and ``blocks.__all__``, plus
``blockflow.runtime.backend`` (``choose_backend``, ``Backend``,
``BackendError``), ``blockflow.analysis.drawing`` (``draw``, ``to_dot``),
``blockflow.results.plotting`` (``plot_result``, ``plot_band``) and
``LinearizedSystem``, the class :func:`blockflow.linearize` returns. The few
exported names that are data, not classes or functions (``DATA``:
``__version__``, ``MAX_WIDTH``, ``RULES``), have no docstring of their own and
are skipped; any other export that is neither fails. An object exported under
two names (``blocks.Constant`` is ``blockflow.ConstantSignal``) is checked once.
``blockflow.solvers`` is checked apart, in :func:`test_solver_docstrings`
(``solve_ode``, ``solve_sde``), and so is anything defined there and reached
through the names above.

For a class, its members are checked too: every public method, classmethod,
staticmethod and property defined in the class or in any of its bases that
belongs to blockflow or ``blocks`` (a private base's public members are part of
the subclass's API). Members inherited from ``object``, ``Exception`` or a third
party base (``control.StateSpace``) are not ours and are skipped. Private names
(a leading underscore) and dunders are skipped: ``__init__`` is documented in
the class docstring, as numpydoc asks.

The rules
---------
1. There is a docstring, and it opens with a one-line summary: a non-empty
   first line followed by a blank line (or nothing).
2. Every section header is a known numpydoc section (or the block library's
   ``Ports`` and ``States``), appears once, and is
   underlined by dashes as long as the header.
3. If a function or method takes parameters, its ``Parameters`` section (with
   ``Other Parameters``, if any, after it) lists exactly the parameters of its
   signature, in the signature's order, none missing and none extra. ``self``
   and ``cls`` are not listed. ``*args`` and ``**kwargs`` are part of the
   signature and are listed as ``*args`` / ``**kwargs``, as numpydoc shows --
   even when they are only passed on, the docstring says where they go. A
   callable without parameters has no ``Parameters`` section.
4. A class's constructor parameters (``inspect.signature(cls)``: a dataclass's
   fields, an exception's keywords, a library block's arguments) are listed
   the same way in the *class* docstring, as numpydoc asks; ``Attributes``
   may say more about what the object keeps. A block's declared parameters
   (``add_param``, overridable at simulate time) are usually its constructor
   arguments of the same name; where they are not (``TransferFunction``'s
   ``A, B, C, D`` come from ``num, den``) the prose says so. A class whose
   constructor comes from outside blockflow (``Exception``,
   ``typing.Protocol``, ``control.StateSpace``) has none of its own to list.
   The ``Name(field: type, ...)`` text a dataclass makes up is no docstring.
5. Entries are lines at the section's indentation, ``name : type`` or just
   ``name``; ``a, b : type`` documents both ``a`` and ``b``. Anything else at
   that indentation is an error, which catches ``name: type`` (a numpydoc
   typo) and descriptions that lost their indentation.
6. A property needs only rule 1 (a summary line).
7. An override without a docstring of its own -- a library block's
   ``output``, ``deriv``, ``diffusion``, ``guards``, ``on_event``,
   ``describe`` -- is checked against the docstring of the method it overrides
   in a blockflow base class, which documents the contract: its signature must
   still match that docstring (``output(self, t, x, u, p)``, same names, same
   order). An override with a docstring of its own is checked against it.
8. A parameter whose name starts with an underscore is private, as the names
   are (``System``'s ``_shared`` field carries caches between systems derived
   from one compile): it is not listed, and listing it is an error.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import re
from dataclasses import dataclass

import pytest

import blockflow
import blockflow.analysis.drawing
import blockflow.analysis.linearize
import blockflow.model
import blockflow.results.plotting
import blockflow.runtime.backend
import blockflow.testing
import blocks

#: The numpydoc sections, plus the block library's Ports and States.
SECTIONS = {
    "Parameters", "Other Parameters", "Returns", "Yields", "Receives", "Raises", "Warns", "Warnings",
    "See Also", "Notes", "References", "Examples", "Attributes", "Methods", "Ports", "States",
}
_ENTRY_NAME = re.compile(r"\*{0,2}[A-Za-z_]\w*")
_PROJECT = ("blockflow", "blocks")
#: Exported names that are data, not classes or functions: they have no docstring of their own.
DATA = {"__version__", "MAX_WIDTH", "RULES"}


def _ours(module: str | None) -> bool:
    return bool(module) and module.split(".")[0] in _PROJECT


def _in_solvers(obj) -> bool:
    return (getattr(obj, "__module__", None) or "").startswith("blockflow.solvers")


# -- a small numpydoc parser ---------------------------------------------------------------------

@dataclass
class Parsed:
    """A docstring cut into its summary and sections, with the problems found on the way."""

    lines: list[str]
    sections: dict[str, list[str]]
    problems: list[str]


def parse(doc: str) -> Parsed:
    """Cut a docstring into sections: a header line, then a line of dashes under it."""
    lines = inspect.cleandoc(doc).splitlines()
    problems: list[str] = []
    headers = []
    for i in range(len(lines) - 1):
        head, rule = lines[i], lines[i + 1]
        if head.strip() and rule.strip() and set(rule.strip()) == {"-"}:
            headers.append(i)
            name = head.strip()
            if name not in SECTIONS:
                problems.append(f"unknown section {name!r} (numpydoc sections: {sorted(SECTIONS)})")
            if len(rule.strip()) != len(name):
                problems.append(f"section {name!r}: the dashes under it are {len(rule.strip())} long, "
                                f"expected {len(name)}")
            if len(head) - len(head.lstrip()) != len(rule) - len(rule.lstrip()):
                problems.append(f"section {name!r}: the dashes are not aligned with the header")
    sections: dict[str, list[str]] = {}
    for k, i in enumerate(headers):
        end = headers[k + 1] if k + 1 < len(headers) else len(lines)
        name = lines[i].strip()
        if name in sections:
            problems.append(f"section {name!r} appears twice")
        sections[name] = lines[i:end]
    return Parsed(lines, sections, problems)


def entries(section: list[str], problems: list[str]) -> list[str]:
    """The names a Parameters-like section documents, in order (``a, b : t`` gives two)."""
    header = section[0]
    indent = len(header) - len(header.lstrip())
    names = []
    for line in section[2:]:
        if not line.strip() or len(line) - len(line.lstrip()) > indent:
            continue
        text = line.strip()
        left = text.split(" : ", 1)[0] if " : " in text else text
        parts = [part.strip() for part in left.split(",")]
        if not all(_ENTRY_NAME.fullmatch(part) for part in parts):
            problems.append(f"section {header.strip()!r}: {text!r} is not an entry 'name : type' "
                            "(a description must be indented under its entry)")
            continue
        names.extend(parts)
    return names


def summary_problems(parsed: Parsed) -> list[str]:
    """Rule 1: a non-empty first line, then a blank line or nothing."""
    lines = parsed.lines
    if not lines or not lines[0].strip():
        return ["the docstring does not open with a summary line"]
    if len(lines) > 1 and lines[1].strip():
        return [f"the summary is not one line: {lines[0].strip()!r} goes on with {lines[1].strip()!r}"]
    if lines[0].strip() in parsed.sections:
        return ["the docstring opens with a section, not a summary line"]
    return []


def documented(parsed: Parsed) -> list[str] | None:
    """The documented parameters (Parameters then Other Parameters), None without a section."""
    found = [parsed.sections[s] for s in ("Parameters", "Other Parameters") if s in parsed.sections]
    if not found:
        return None
    return [name for section in found for name in entries(section, parsed.problems)]


def expected_names(sig: inspect.Signature, skip_first: bool) -> list[str]:
    """The parameter names a docstring must list for ``sig``."""
    params = list(sig.parameters.values())
    if skip_first and params:
        params = params[1:]
    prefix = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}
    return [prefix.get(p.kind, "") + p.name for p in params if not p.name.startswith("_")]


def parameter_problems(parsed: Parsed, expected: list[str]) -> list[str]:
    """Rules 3 and 5: the Parameters section lists ``expected``, exactly and in order."""
    listed = documented(parsed)
    if listed is None:
        return [f"takes {expected} but has no 'Parameters' section"] if expected else []
    if not expected:
        return [f"takes no parameters but documents {listed}"]
    if listed == expected:
        return []
    problems = []
    missing = [n for n in expected if n not in listed]
    extra = [n for n in listed if n not in expected]
    twice = sorted({n for n in listed if listed.count(n) > 1})
    if missing:
        problems.append(f"parameters not documented: {missing}")
    if extra:
        problems.append(f"documents parameters the signature does not take: {extra}")
    if twice:
        problems.append(f"documents parameters twice: {twice}")
    if not problems:
        problems.append(f"documents the parameters in the order {listed}, the signature's order is {expected}")
    return problems


def check(doc: str | None, expected: list[str] | None) -> list[str]:
    """Every problem of one docstring; ``expected`` None checks the summary only (a property)."""
    if not doc or not doc.strip():
        return ["has no docstring"]
    parsed = parse(doc)
    problems = summary_problems(parsed)
    if expected is not None:
        problems += parameter_problems(parsed, expected)
    return problems + parsed.problems


# -- the public API ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Item:
    """One docstring to check: what it documents and the parameters it must list."""

    name: str
    doc: str | None
    expected: list[str] | None
    solvers: bool


def _signature(obj) -> inspect.Signature | None:
    try:
        return inspect.signature(obj)
    except (TypeError, ValueError):     # a builtin without a signature: nothing to compare
        return None


def _qualified(cls: type) -> str:
    """``module.Class`` (a class made inside a function by its own name, not ``f.<locals>.Class``)."""
    qualname = cls.__name__ if "<locals>" in cls.__qualname__ else cls.__qualname__
    return f"{cls.__module__}.{qualname}"


def _constructor_is_ours(cls: type) -> bool:
    """Rule 4: the constructor comes from a blockflow class (dataclasses included)."""
    for klass in cls.__mro__:
        if klass is object:
            return False
        for name in ("__init__", "__new__"):
            fn = klass.__dict__.get(name)
            if fn is not None:
                fn = getattr(fn, "__func__", fn)
                return _ours(getattr(fn, "__module__", None)) and _ours(klass.__module__)
    return False


def _inherited_doc(cls: type, name: str) -> str | None:
    """Rule 7: the docstring of ``name`` in the first blockflow class of ``cls``'s MRO that has one."""
    for klass in cls.__mro__:
        if not _ours(klass.__module__) or name not in klass.__dict__:
            continue
        attr = klass.__dict__[name]
        if isinstance(attr, property):
            target = attr.fget
        elif isinstance(attr, functools.cached_property):
            target = attr.func
        else:
            target = getattr(attr, "__func__", attr)
        doc = getattr(target, "__doc__", None)
        if doc and doc.strip():
            return doc
    return None


def _member(owner: type, name: str, attr, solvers: bool) -> Item | None:
    """The Item for one member ``name`` that class ``owner`` defines."""
    qual = f"{_qualified(owner)}.{name}"
    if isinstance(attr, (property, functools.cached_property)):
        fget = getattr(attr, "fget", None) or getattr(attr, "func", None)
        doc = getattr(fget, "__doc__", None) or _inherited_doc(owner, name)
        return Item(qual, doc, None, solvers)
    if isinstance(attr, staticmethod):
        fn, skip = attr.__func__, False
    elif isinstance(attr, classmethod):
        fn, skip = attr.__func__, True
    elif inspect.isfunction(attr):
        fn, skip = attr, True
    else:
        return None                     # data: a dataclass default, a constant, a nested class
    sig = _signature(fn)
    expected = expected_names(sig, skip) if sig is not None else None
    doc = fn.__doc__ if fn.__doc__ and fn.__doc__.strip() else _inherited_doc(owner, name)
    return Item(qual, doc, expected, solvers)


def _class_doc(cls: type) -> str | None:
    """The class's own docstring; the ``Name(field: type, ...)`` a dataclass makes up is none."""
    doc = cls.__dict__.get("__doc__")
    if dataclasses.is_dataclass(cls) and doc and doc.startswith(f"{cls.__name__}("):
        return None
    return doc


def _class_items(cls: type, seen: set) -> list[Item]:
    """The class's docstring (rule 4) and those of its members and its blockflow bases' members."""
    solvers = _in_solvers(cls)
    sig = _signature(cls) if _constructor_is_ours(cls) else None
    items = [Item(_qualified(cls), _class_doc(cls),
                  expected_names(sig, False) if sig is not None else [], solvers)]
    for owner in cls.__mro__:
        if not _ours(owner.__module__):
            continue
        for name, attr in owner.__dict__.items():
            if name.startswith("_") or (owner, name) in seen:
                continue
            seen.add((owner, name))
            item = _member(owner, name, attr, solvers or _in_solvers(owner))
            if item is not None:
                items.append(item)
    return items


def _roots() -> list[tuple[str, object]]:
    """(name, object) for every public name the API exports."""
    named = [
        (blockflow, blockflow.__all__),
        (blockflow.model, blockflow.model.__all__),
        (blockflow.testing, blockflow.testing.__all__),
        (blocks, blocks.__all__),
        (blockflow.runtime.backend, ["choose_backend", "Backend", "BackendError"]),
        (blockflow.analysis.drawing, ["draw", "to_dot"]),
        (blockflow.results.plotting, ["plot_result", "plot_band"]),
        (blockflow.analysis.linearize, ["LinearizedSystem"]),
    ]
    return [(f"{module.__name__}.{name}", getattr(module, name)) for module, names in named for name in names]


def _solver_roots() -> list[tuple[str, object]]:
    import blockflow.solvers.ode
    import blockflow.solvers.sde

    return [("blockflow.solvers.ode.solve_ode", blockflow.solvers.ode.solve_ode),
            ("blockflow.solvers.sde.solve_sde", blockflow.solvers.sde.solve_sde)]


def collect(roots: list[tuple[str, object]]) -> list[Item]:
    """Every docstring to check under ``roots``, each object once."""
    items: list[Item] = []
    done: set[int] = set()
    seen: set = set()
    for name, obj in roots:
        if id(obj) in done or name.rsplit(".", 1)[-1] in DATA:
            continue
        done.add(id(obj))
        if inspect.isclass(obj):
            items += _class_items(obj, seen)
        else:
            sig = _signature(obj)
            items.append(Item(name, obj.__doc__, expected_names(sig, False) if sig is not None else None,
                              _in_solvers(obj)))
    return items


API = [item for item in collect(_roots()) if not item.solvers]
SOLVERS = collect(_solver_roots()) + [item for item in collect(_roots()) if item.solvers]


@pytest.mark.parametrize("item", API, ids=[item.name for item in API])
def test_docstring(item: Item) -> None:
    problems = check(item.doc, item.expected)
    assert not problems, f"{item.name}:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize("item", SOLVERS, ids=[item.name for item in SOLVERS])
def test_solver_docstrings(item: Item) -> None:
    problems = check(item.doc, item.expected)
    assert not problems, f"{item.name}:\n  " + "\n  ".join(problems)


def test_exports_are_classes_functions_or_known_data() -> None:
    """Every exported name is checked: a class, a function, or one of the few data names."""
    odd = [name for name, obj in _roots()
           if not (inspect.isclass(obj) or inspect.isfunction(obj)) and name.rsplit(".", 1)[-1] not in DATA]
    assert not odd, f"exported names that are neither classes nor functions (add them to DATA if data): {odd}"


def test_the_api_is_collected() -> None:
    """The walk finds the API: every exported class and function, and the members of classes."""
    names = {item.name for item in API}
    assert names >= {
        "blockflow.simulate", "blockflow.model.diagram.Diagram.connect", "blockflow.model.block.Block.output",
        "blockflow.model.block.Block.n_states", "blockflow.model.block.LinearForm", "blockflow.errors.WiringError",
        "blockflow.runtime.system.System.rhs", "blockflow.testing.eval_output",
        "blockflow.runtime.backend.Backend.rhs", "blockflow.runtime.backend.choose_backend",
        "blockflow.analysis.drawing.draw", "blockflow.results.plotting.plot_band",
        "blockflow.analysis.linearize.LinearizedSystem", "blockflow.analysis.linearize._DottedNames.sample",
        "blocks.linear.StateSpace", "blocks.linear.StateSpace.output", "blocks.sensors.Sensor.diffusion",
    }
    assert len(API) > 150
    assert {item.name for item in SOLVERS} >= {"blockflow.solvers.ode.solve_ode",
                                                "blockflow.solvers.sde.solve_sde"}


# -- the checker itself --------------------------------------------------------------------------

GOOD = '''Add two numbers.

    Parameters
    ----------
    a, b : float
        The numbers.
    scale : float, optional
        A factor.

    Returns
    -------
    float
    '''


@pytest.mark.parametrize("doc, expected, problem", [
    (GOOD, ["a", "b", "scale"], None),
    (None, [], "has no docstring"),
    ("Add two\n    numbers.", [], "not one line"),
    (GOOD, ["a", "b"], "does not take: ['scale']"),
    (GOOD, ["a", "b", "scale", "c"], "not documented: ['c']"),
    (GOOD, ["b", "a", "scale"], "order"),
    ("Sum.\n\nParameters\n----------\na: float\n", ["a"], "is not an entry"),
    ("Sum.\n\nParameter\n---------\na : float\n", ["a"], "unknown section"),
    ("Sum.\n\nParameters\n---\na : float\n", ["a"], "dashes"),
    ("Sum.\n\nParameters\n----------\na : float\nthe a.\n", ["a"], "is not an entry"),
    ("Sum.", ["a"], "no 'Parameters' section"),
    ("Sum.\n\nParameters\n----------\na : float\n", [], "takes no parameters"),
    ("Sum.\n\nParameters\n----------\n*args, **kwargs\n    Passed on.\n", ["*args", "**kwargs"], None),
    ("Sum.\n\nParameters\n----------\nargs\n", ["*args"], "not documented: ['*args']"),
])
def test_checker(doc, expected, problem) -> None:
    problems = check(doc, expected)
    if problem is None:
        assert problems == []
    else:
        assert any(problem in p for p in problems), problems


def test_expected_names_skip_self_and_keep_stars() -> None:
    def f(self, a, *rest, b=1, **options): ...
    assert expected_names(inspect.signature(f), True) == ["a", "*rest", "b", "**options"]


def test_an_override_keeps_the_documented_signature() -> None:
    """Rule 7: an override without a docstring is checked against the base class's docstring."""

    class Renamed(blockflow.Block):
        """A block whose ``output`` renames an argument."""

        def output(self, t, x, inputs, p):
            return {}

        def deriv(self, t, x, u, p):
            return x

    Renamed.__module__ = "blockflow.tests_only"      # counted as blockflow's, as the library blocks are
    items = {item.name.rsplit(".", 1)[-1]: item for item in _class_items(Renamed, set())
             if item.name.startswith("blockflow.tests_only.Renamed.")}
    assert check(items["deriv"].doc, items["deriv"].expected) == []
    assert any("not documented: ['inputs']" in p for p in check(items["output"].doc, items["output"].expected))


def test_a_dataclass_without_docstring_has_none() -> None:
    @dataclass
    class Point:
        x: float

    Point.__module__ = "blockflow.tests_only"
    (item,) = [i for i in _class_items(Point, set()) if i.name.endswith("Point")]
    assert check(item.doc, item.expected) == ["has no docstring"]
