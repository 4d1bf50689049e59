"""What ``blockflow blocks`` shows about a block type: summary, signature, ports, states, parameters.

The ports, states and constructor arguments come from the class docstring's
``Ports``, ``States`` and ``Parameters`` sections (every library block has
them; ``tests/core/test_docstrings.py`` enforces their form). When a type
can be built without arguments, the detailed view also lists what that
default instance declares: its ports with their widths, its states and the
parameters ``simulate(..., params=)`` (and ``blockflow run --set``) can
override, with their default values.
"""

from __future__ import annotations

import inspect
import re
import textwrap
from dataclasses import dataclass, field

import numpy as np

_SECTIONS = ("Ports", "States", "Parameters")
_KINDS = {"input": "input", "inputs": "input", "output": "output", "outputs": "output"}


@dataclass
class Entry:
    """One entry of a docstring section: ``names : text`` (continuation lines joined).

    Parameters
    ----------
    names : str
        The entry's name or names (``"u0, u1"``, ``"y0 ... y{k-1}"``).
    text : str
        What follows the colon, continuation lines included.
    """

    names: str
    text: str

    @property
    def kind(self) -> str:
        """``"input"`` or ``"output"`` for a port entry that says so, else ``""``."""
        first = re.split(r"[\s,;(]", self.text.strip(), maxsplit=1)[0] if self.text.strip() else ""
        return _KINDS.get(first, "")


@dataclass
class BlockInfo:
    """A block type described for the command line.

    Parameters
    ----------
    name : str
        The registered type name.
    cls : type
        The block class.
    summary : str
        The docstring's first line ("" without a docstring).
    signature : str
        The constructor call, ``"Gain(k, width=None)"``.
    sections : dict of str to list of Entry
        The ``Ports``, ``States`` and ``Parameters`` entries of the docstring.
    body : str
        The docstring between the summary and the first section (equations, prose).
    """

    name: str
    cls: type
    summary: str
    signature: str
    sections: dict[str, list[Entry]] = field(default_factory=dict)
    body: str = ""


def parse_sections(doc: str) -> tuple[str, str, dict[str, list[Entry]]]:
    """The summary line, the prose before the first section, and the entries of each section.

    Parameters
    ----------
    doc : str
        A cleaned docstring (``inspect.getdoc``).

    Returns
    -------
    summary : str
    body : str
    sections : dict of str to list of Entry
        Only the sections among ``Ports``, ``States``, ``Parameters`` that are present.
    """
    lines = doc.splitlines()
    summary = lines[0].strip() if lines else ""
    headers = [i for i in range(len(lines) - 1)
               if lines[i].strip() and re.fullmatch(r"-+", lines[i + 1].strip())
               and len(lines[i + 1].strip()) == len(lines[i].strip())]
    first = headers[0] if headers else len(lines)
    body = "\n".join(lines[1:first]).strip()
    sections: dict[str, list[Entry]] = {}
    for k, start in enumerate(headers):
        title = lines[start].strip()
        stop = headers[k + 1] if k + 1 < len(headers) else len(lines)
        if title in _SECTIONS:
            sections[title] = _entries(lines[start + 2:stop])
    return summary, body, sections


def _entries(lines: list[str]) -> list[Entry]:
    entries: list[Entry] = []
    for line in lines:
        if not line.strip():
            continue
        if not line.startswith((" ", "\t")):
            names, _, text = line.partition(" : ")
            entries.append(Entry(names.strip(), text.strip()))
        elif entries:                       # a continuation line of the entry above
            entries[-1].text = f"{entries[-1].text} {line.strip()}".strip()
    return entries


def describe(name: str, cls: type) -> BlockInfo:
    """Describe the block type ``cls`` registered as ``name``.

    Parameters
    ----------
    name : str
        The registered type name.
    cls : type
        The block class.

    Returns
    -------
    BlockInfo
    """
    summary, body, sections = parse_sections(inspect.getdoc(cls) or "")
    return BlockInfo(name, cls, summary, signature_of(name, cls), sections, body)


def signature_of(name: str, cls: type) -> str:
    """The constructor call as text, without annotations: ``"Gain(k, width=None)"``.

    Parameters
    ----------
    name : str
        The name to show (the registered type name).
    cls : type
        The block class.

    Returns
    -------
    str
    """
    try:
        signature = inspect.signature(cls)
    except (TypeError, ValueError):          # a class whose constructor cannot be introspected
        return f"{name}(...)"
    parts = []
    for param in signature.parameters.values():
        plain = param.replace(annotation=inspect.Parameter.empty)
        parts.append(str(plain))
    return f"{name}({', '.join(parts)})"


def default_instance(cls: type):
    """``cls()`` when the type can be built without arguments, else None.

    Parameters
    ----------
    cls : type
        The block class.

    Returns
    -------
    Block or None
    """
    try:
        signature = inspect.signature(cls)
    except (TypeError, ValueError):
        return None
    required = [p for p in signature.parameters.values()
                if p.default is inspect.Parameter.empty
                and p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)]
    if required:
        return None
    try:
        return cls()
    except Exception:         # a user block whose defaults do not build: the docstring has to do
        return None


def _plain(text: str) -> str:
    """Text for a terminal: rst literals in single backquotes (````y = k u```` reads ```y = k u```)."""
    return text.replace("``", "`")


def _names(entries: list[Entry], kinds: bool = False) -> str:
    return ", ".join(e.names + (f" ({e.kind})" if kinds and e.kind else "") for e in entries) or "-"


def one_entry(info: BlockInfo) -> str:
    """The block's lines in the ``blockflow blocks`` listing.

    Parameters
    ----------
    info : BlockInfo

    Returns
    -------
    str
    """
    lines = [f"{info.name}: {_plain(info.summary) or '(no docstring)'}", f"    {info.signature}"]
    sections = info.sections
    if "Ports" in sections or "States" in sections or "Parameters" in sections:
        lines.append(f"    ports: {_names(sections.get('Ports', []), kinds=True)}")
        states = [e for e in sections.get("States", []) if e.names != "none"]     # "none" says so in words
        if states:
            lines.append(f"    states: {_names(states)}")
        lines.append(f"    arguments: {_names(sections.get('Parameters', []))}")
    else:
        block = default_instance(info.cls)
        if block is not None:
            lines.append(f"    ports: {_instance_ports(block)}")
    return "\n".join(lines)


def details(info: BlockInfo) -> str:
    """Everything ``blockflow blocks NAME`` shows about one type.

    Parameters
    ----------
    info : BlockInfo

    Returns
    -------
    str
    """
    module = getattr(info.cls, "__module__", "?")
    lines = [f"{info.name} ({module}.{info.cls.__qualname__})", f"    {_plain(info.summary) or '(no docstring)'}",
             "", f"    {info.signature}"]
    if info.body:
        lines += ["", textwrap.indent(_plain(info.body), "    ")]
    for title in _SECTIONS:
        entries = info.sections.get(title)
        if entries:
            lines += ["", f"{title}:"]
            lines += [textwrap.fill(_plain(f"{e.names} : {e.text}" if e.text else e.names), width=100,
                                    initial_indent="    ",
                                    subsequent_indent="        ") for e in entries]
    block = default_instance(info.cls)
    if block is not None:
        lines += ["", f"With the default arguments, {info.name}() declares:",
                  f"    ports: {_instance_ports(block)}",
                  f"    states: {', '.join(f'{s.name}[{s.size}]' for s in block.states.values()) or '-'}",
                  f"    parameters (blockflow run --set BLOCK.NAME=VALUE): {_instance_params(block)}"]
    return "\n".join(lines)


def _instance_ports(block) -> str:
    ins = [f"{p.name}[{p.width}] (input)" for p in block.inputs.values()]
    outs = [f"{p.name}[{p.width}] (output)" for p in block.outputs.values()]
    return ", ".join(ins + outs) or "-"


def _instance_params(block) -> str:
    def value(default) -> str:
        arr = np.asarray(default)
        return f"{arr.item():g}" if arr.ndim == 0 and arr.dtype.kind in "fiu" else np.array2string(arr)

    return ", ".join(f"{p.name}={value(p.default)}" for p in block.params.values()) or "-"
