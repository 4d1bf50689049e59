"""Diagram files: :func:`save` and :func:`load`, JSON or YAML.

The file is the dict of :meth:`Diagram.to_dict <blockflow.Diagram.to_dict>`
(see :mod:`blockflow.io.format`) written as JSON (``.json``) or YAML
(``.yaml``/``.yml``, with PyYAML: ``pip install -e ".[yaml]"``). Loading
never executes code from the file: JSON is parsed by :mod:`json`, YAML by
PyYAML's safe loader (no ``!!python/...`` tags, and here no aliases and no
repeated keys either), block types and functions are looked up by name in
:mod:`blockflow.io.registry`, and expressions are checked by
:mod:`blockflow.io.expressions`.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import BlockflowError, FileFormatError, OptionalDependencyError
from ..model.diagram import Diagram

_JSON = (".json",)
_YAML = (".yaml", ".yml")


def _kind(path: Path, where: str) -> str:
    suffix = path.suffix.lower()
    if suffix in _JSON:
        return "json"
    if suffix in _YAML:
        return "yaml"
    raise FileFormatError(f"{where}: {str(path)!r} has the suffix {suffix!r}; expected .json, .yaml or .yml",
                          place=None)


def _yaml(where: str):
    try:
        return importlib.import_module("yaml")
    except ImportError:
        raise OptionalDependencyError(f"{where}: YAML files need PyYAML, an optional dependency of blockflow: "
                                      'pip install -e ".[yaml]" (or pip install pyyaml); or use a .json file'
                                      ) from None


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    found: dict[str, Any] = {}
    for key, value in pairs:
        if key in found:
            raise FileFormatError(f"the key {key!r} appears twice in one object; each name may appear once")
        found[key] = value
    return found


def _safe_loader(yaml):
    """PyYAML's SafeLoader without aliases (``*a``: a few lines can stand for billions of nodes) and
    without repeated keys."""

    class Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise FileFormatError(f"line {event.start_mark.line + 1}: YAML aliases (*{event.anchor}) are not "
                                      "accepted in a diagram file; write the value out")
            return super().compose_node(parent, index)

        def construct_mapping(self, node, deep=False):
            keys = [self.construct_object(k, deep=deep) for k, _ in node.value]
            repeated = next((k for i, k in enumerate(keys) if k in keys[:i]), None)
            if repeated is not None:
                raise FileFormatError(f"line {node.start_mark.line + 1}: the key {repeated!r} appears twice; each "
                                      "name may appear once")
            return super().construct_mapping(node, deep=deep)

    return Loader


def parse(text: str, kind: str, where: str = "load") -> Any:
    """The data of a file's text, JSON or YAML (see the module docstring for what is refused).

    Parameters
    ----------
    text : str
    kind : str
        ``"json"`` or ``"yaml"``.
    where : str
        For messages (the file's name).

    Returns
    -------
    object
    """
    yaml = _yaml(where) if kind == "yaml" else None
    try:
        if yaml is None:
            return json.loads(text, object_pairs_hook=_no_duplicates)
        return yaml.load(text, Loader=_safe_loader(yaml))          # a SafeLoader: safe_load's rules
    except FileFormatError as exc:
        raise FileFormatError(f"{where}: {exc}", place=exc.place) from None
    except RecursionError:
        raise FileFormatError(f"{where}: the file is nested too deeply to be a diagram") from None
    except ValueError as exc:        # JSONDecodeError, or an integer of more than 4300 digits
        raise FileFormatError(f"{where}: not valid {'JSON' if yaml is None else 'YAML'}: {exc}") from None
    except Exception as exc:
        if yaml is not None and isinstance(exc, yaml.YAMLError):
            raise FileFormatError(f"{where}: not a safe YAML diagram file: {exc}") from None
        raise


def dumps(data: Mapping[str, Any], kind: str, where: str = "save") -> str:
    """A diagram's dict as JSON or YAML text.

    Parameters
    ----------
    data : mapping
    kind : str
        ``"json"`` or ``"yaml"``.
    where : str
        For messages.

    Returns
    -------
    str
    """
    if kind == "json":
        return _json(data, 0) + "\n"
    yaml = _yaml(where)
    return yaml.safe_dump(dict(data), sort_keys=False, allow_unicode=True, default_flow_style=None, width=100)


#: JSON lines are kept under this width: a value that fits is written on one line.
_WIDTH = 110


def _json(value: Any, indent: int, lead: int = 0) -> str:
    """Indented JSON in which every value that fits in its line is written on one line (readable files);
    ``lead``: the characters before the value on its line."""
    flat = json.dumps(value, allow_nan=False)
    if lead + len(flat) <= _WIDTH or not isinstance(value, dict | list) or not value:
        return flat
    pad = " " * (indent + 2)
    if isinstance(value, list):
        items = [pad + _json(v, indent + 2, indent + 2) for v in value]
    else:
        items = [f"{pad}{json.dumps(k)}: {_json(v, indent + 2, indent + 4 + len(json.dumps(k)))}"
                 for k, v in value.items()]
    opening, closing = "[]" if isinstance(value, list) else "{}"
    return opening + "\n" + ",\n".join(items) + "\n" + " " * indent + closing


def save(diagram: Diagram, path: str | Path, *, settings: Mapping[str, Any] | None = None) -> None:
    """Write ``diagram`` to ``path``, JSON (``.json``) or YAML (``.yaml``, ``.yml``).

    Parameters
    ----------
    diagram : Diagram
    path : str or Path
    settings : mapping, optional
        Run settings to store (keys among ``tspan``, ``method``, ``rtol``,
        ``atol``, ``t_eval``, ``params``, ``keep``, ``dt``, ``seed``,
        ``n_paths``, ``x0``); default: ``diagram.settings``.

    Raises
    ------
    FileFormatError
        If a block cannot be written (a lambda, an unregistered class) or
        the suffix is unknown; nothing is written then.
    OptionalDependencyError
        For YAML without PyYAML (the extra ``yaml``).
    """
    if not isinstance(diagram, Diagram):
        raise BlockflowError(f"save: got a {type(diagram).__name__}, expected a Diagram")
    path = Path(path)
    kind = _kind(path, "save")
    try:
        text = dumps(diagram.to_dict(settings), kind)
    except FileFormatError as exc:
        raise FileFormatError(f"save {str(path)!r}: {exc}", place=exc.place) from None
    path.write_text(text, encoding="utf-8")


def load(path: str | Path) -> Diagram:
    """Read a diagram from ``path`` (JSON or YAML); never executes code from the file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Diagram
        With ``settings``: the file's run settings (``{}`` when it has none).

    Raises
    ------
    FileFormatError
        If the file is not a valid diagram file; the message names the place
        in the file (``blocks.plant.args.num[2]``).
    OptionalDependencyError
        For YAML without PyYAML (the extra ``yaml``).
    OSError
        If the file cannot be read (``FileNotFoundError``, ...), as ``open`` raises it.
    """
    path = Path(path)
    where = f"load {str(path)!r}"
    kind = _kind(path, where)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FileFormatError(f"{where}: the file is not UTF-8 text") from None
    data = parse(text, kind, where)
    try:
        return Diagram.from_dict(data)
    except FileFormatError as exc:
        raise FileFormatError(f"{where}: {exc}", place=exc.place) from None
