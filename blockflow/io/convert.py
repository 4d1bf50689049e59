"""A diagram (or a diagram file's dict) as the Python script that builds it.

:func:`to_python` writes readable code: the imports, one ``d.add(...)`` per
block with its constructor arguments as literals (``np.array([...])`` for
arrays, ``ct.tf(...)`` for python-control systems, expression strings),
``d.connect(...)`` in the diagram's order, the exposed ports, each
subsystem built in its own variable first, and the run settings with a
``simulate(d, **settings)`` footer. Running the script builds a diagram
whose ``to_dict()`` equals the original's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ..errors import FileFormatError
from . import registry
from .encoding import build_block, encode, fail
from .format import FORMAT, decode_settings, edits, encode_settings
from .registry import DIAGRAM_TYPE

_RESERVED = {"d", "np", "ct", "blocks", "settings", "simulate", "Diagram", "expression", "with_defaults",
             "registered_function", "block_class", "res"}


class _Writer:
    def __init__(self) -> None:
        self.imports: set[str] = set()
        self.lines: list[str] = []
        self.used: set[str] = set(_RESERVED)

    # -- values ---------------------------------------------------------------------------------------
    def value(self, data: Any) -> str:
        """The Python literal of an encoded value (see :mod:`blockflow.io.encoding`)."""
        if data is None or isinstance(data, bool | int | str):
            return repr(data)
        if isinstance(data, float):
            return repr(data) if math.isfinite(data) else f"float({str(data)!r})"
        if isinstance(data, list):
            return "[" + ", ".join(self.value(v) for v in data) + "]"
        tag, inner = next(iter(data.items()))
        if tag == "float":
            return f"float({inner!r})"
        if tag == "array":
            self.imports.add("import numpy as np")
            dtype = data.get("dtype", "float")
            if "shape" in data:
                return f"np.zeros({tuple(data['shape'])!r}, dtype={dtype})"
            return f"np.array({self.value(inner)}" + ("" if dtype == "float" else f", dtype={dtype}") + ")"
        if tag == "dict":
            return "{" + ", ".join(f"{k!r}: {self.value(v)}" for k, v in inner.items()) + "}"
        if tag == "expr":
            self.imports.add("from blockflow import expression")
            return f"expression({inner!r})"
        if tag == "function":
            return self.function(inner)
        if tag in ("tf", "ss"):
            self.imports.add("import control as ct")
            keys = ("num", "den") if tag == "tf" else ("A", "B", "C", "D")
            args = [self.value(inner[k]) for k in keys]
            dt = inner.get("dt", 0)
            if dt is None or dt is True or (dt is not False and dt != 0):     # 0: continuous, the default
                args.append(repr(dt))
            return f"ct.{tag}({', '.join(args)})"
        return self.call(inner)

    def function(self, name: str) -> str:
        func = registry.registered_function(name)
        module, qualname = getattr(func, "__module__", None), getattr(func, "__qualname__", "")
        if module and module != "__main__" and qualname.isidentifier():
            alias = self.unique(qualname)
            self.imports.add(f"from {module} import {qualname}" + (f" as {alias}" if alias != qualname else ""))
            return alias
        self.imports.add("from blockflow.io.registry import registered_function")
        return f"registered_function({name!r})       # registered by the code that made the diagram"

    def cls(self, name: str) -> str:
        cls = registry.block_class(name)
        if _in_library(cls, name):
            self.imports.add("import blocks")
            return f"blocks.{name}"
        module, qualname = cls.__module__, cls.__qualname__
        if module != "__main__" and qualname.isidentifier():
            alias = self.unique(qualname)
            self.imports.add(f"from {module} import {qualname}" + (f" as {alias}" if alias != qualname else ""))
            return alias
        self.imports.add("from blockflow.io.registry import block_class")
        return f"block_class({name!r})"

    def call(self, data: Mapping[str, Any]) -> str:
        args = data.get("args", {})
        return f"{self.cls(data['type'])}(" + ", ".join(f"{k}={self.value(v)}" for k, v in args.items()) + ")"

    def unique(self, name: str) -> str:
        if name not in self.used:
            self.used.add(name)
            return name
        k = 2
        while f"{name}_{k}" in self.used:
            k += 1
        self.used.add(f"{name}_{k}")
        return f"{name}_{k}"

    # -- diagrams -------------------------------------------------------------------------------------
    def block(self, data: Mapping[str, Any], place: str) -> str:
        text = self.call(data)
        changed = edits(build_block(data, place), data, place)     # what the file edited after construction
        if changed["params"] or changed["states"]:
            self.imports.add("from blockflow.io.format import with_defaults")
            parts = [f"{section}={self.value(_encoded(values))}" for section, values in changed.items() if values]
            text = f"with_defaults({text}, {', '.join(parts)})"
        return text

    def diagram(self, data: Mapping[str, Any], var: str, place: str) -> None:
        adds = []
        for name, node in data.get("blocks", {}).items():
            where = f"{place}.blocks.{name}" if place else f"blocks.{name}"
            if not isinstance(node, Mapping):
                raise fail(where, "expected a block: a dict with a 'type'")
            if node.get("type") == DIAGRAM_TYPE:
                inner = self.unique(name if var == "d" else f"{var}_{name}")
                self.diagram(node, inner, where)
                adds.append(f"{var}.add({name!r}, {inner})")
            else:
                adds.append(f"{var}.add({name!r}, {self.block(node, where)})")
        self.lines.append(f"{var} = Diagram()")
        self.lines.extend(adds)
        self.lines.extend(f"{var}.connect({src!r}, {dst!r})" for src, dst in data.get("wires", []))
        for name, targets in data.get("inputs", {}).items():
            self.lines.append(f"{var}.expose_input({name!r}, {targets!r})")
        for name, source in data.get("outputs", {}).items():
            self.lines.append(f"{var}.expose_output({name!r}, {source!r})")
        self.lines.append("")


def _in_library(cls: type, name: str) -> bool:
    """True when ``name`` is the standard library's name of ``cls`` (``blocks.<name>``)."""
    import importlib

    library = importlib.import_module("blocks")
    return name in library.__all__ and getattr(library, name) is cls


def _encoded(values: Mapping[str, Any]) -> dict:
    """Decoded values as encoded data again (for the literal writer)."""
    return {"dict": {k: encode(v, k) for k, v in values.items()}}


def to_python(diagram_or_dict) -> str:
    """The Python source of a script that builds the same diagram.

    Parameters
    ----------
    diagram_or_dict : Diagram or dict
        A diagram, or the dict of a diagram file (``Diagram.to_dict()``,
        or ``json.load`` of a file).

    Returns
    -------
    str
        A script: imports, the diagram built in ``d`` (subsystems first, in
        variables of their own), ``d.settings = settings`` and, run as a
        program, ``simulate(d, **settings)``.

    Raises
    ------
    FileFormatError
        If the diagram cannot be written (a lambda) or the dict is not a
        valid diagram (it is loaded first, so every check of
        :meth:`Diagram.from_dict <blockflow.Diagram.from_dict>` applies).
    """
    from ..model.diagram import Diagram

    if isinstance(diagram_or_dict, Diagram):
        data = diagram_or_dict.to_dict()
    elif isinstance(diagram_or_dict, Mapping):
        data = dict(diagram_or_dict)
        Diagram.from_dict(data)                 # every check of a file, before any code is written
    else:
        raise FileFormatError(f"to_python: got a {type(diagram_or_dict).__name__}, expected a Diagram or the dict "
                              f"of a diagram file ('format': {FORMAT})")
    w = _Writer()
    w.diagram(data, "d", "")
    settings = decode_settings(data["settings"]) if "settings" in data else {}
    encoded = encode_settings(settings)
    text = "{" + ", ".join(f"{k!r}: {w.value(_plain(k, v))}" for k, v in encoded.items()) + "}"
    head = ['"""A blockflow diagram as Python (written by blockflow.io.convert.to_python)."""', ""]
    imports = sorted(i for i in w.imports if i.startswith("import ") and i != "import blocks")
    froms = sorted(i for i in w.imports if i.startswith("from "))
    head += imports + ([""] if imports else []) + (["import blocks"] if "import blocks" in w.imports else [])
    head += ["from blockflow import Diagram, simulate"] + froms + [""]
    tail = [f"settings = {text}", "d.settings = settings", "", 'if __name__ == "__main__":']
    if "tspan" in settings:
        tail.append("    res = simulate(d, **settings)")
    else:
        tail.append("    res = simulate(d, (0.0, 10.0), **settings)      # the file stores no tspan")
    tail.append("    print(res)")
    return "\n".join(head + w.lines + tail) + "\n"


def _plain(key: str, value: Any) -> Any:
    """A setting's encoded value; the dicts of ``params`` and ``x0`` as tagged dicts (literals)."""
    if key in ("params", "x0") and isinstance(value, dict) and not (len(value) == 1 and next(iter(value)) in
                                                                    ("array", "dict", "float")):
        return {"dict": value}
    return value


__all__ = ["to_python"]
