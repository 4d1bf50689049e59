"""The names a diagram file may use: block types and functions.

A file names a block's class by a type name (``"TransferFunction"``) and a
function by a registered name; loading looks both up here and never imports
or evaluates anything the file says. The names:

* every block of the standard library (``blocks.__all__``), by class name;
* user blocks registered with :func:`register_block` (also a decorator);
* blocks that installed packages declare in the entry point group
  ``blockflow.blocks`` (name -> Block subclass), read on the first lookup;
* functions registered with :func:`register_function`, which a ``Source``
  or ``Function`` in a file may name as ``{"function": "name"}``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from ..errors import BlockflowError, DuplicateNameError
from ..model.block import Block

#: The entry point group of block classes from other packages.
ENTRY_POINT_GROUP = "blockflow.blocks"
#: The type name of a subsystem in a file (no block may take it).
DIAGRAM_TYPE = "Diagram"

_blocks: dict[str, type] = {}
_functions: dict[str, Callable] = {}
_loaded = {"library": False, "entry_points": False}
#: Entry points that failed to load: name -> the reason (named when a lookup misses).
_broken: dict[str, str] = {}


def _check_name(kind: str, name: Any) -> str:
    parts = name.split(".") if isinstance(name, str) else [None]
    if not all(isinstance(p, str) and p.isidentifier() and not p.startswith("__") for p in parts):
        raise BlockflowError(f"register_{kind}: name {name!r} is not valid; expected an identifier such as "
                             "'MyPlant' (dotted parts allowed: 'mylib.MyPlant'), not starting with '__'")
    return name


def _add_block(cls: type, name: str) -> None:
    present = _blocks.get(name)
    if present is not None and present is not cls:
        raise DuplicateNameError(
            f"register_block: the name {name!r} already names {present.__module__}.{present.__qualname__}; "
            f"register {cls.__qualname__} under another name: register_block({cls.__qualname__}, name='...')")
    _blocks[name] = cls


def _library() -> None:
    """The standard library, imported on the first lookup (the engine does not import it otherwise)."""
    if _loaded["library"]:
        return
    _loaded["library"] = True
    library = importlib.import_module("blocks")
    for name in library.__all__:
        _add_block(getattr(library, name), name)


def _entry_points() -> None:
    if _loaded["entry_points"]:
        return
    _loaded["entry_points"] = True
    for point in entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = point.load()
            register_block(cls, point.name)
        except Exception as exc:          # a broken plugin must not stop files that do not use it
            _broken[point.name] = f"{point.value}: {type(exc).__name__}: {exc}"


def _load_all() -> None:
    _library()
    _entry_points()


def register_block(cls: type | None = None, name: str | None = None):
    """Register a block class under ``name`` (default: its class name) for diagram files.

    Usable as a decorator, plain (``@register_block``) or with a name
    (``@register_block(name="MyPlant")``).

    Parameters
    ----------
    cls : type
        A :class:`~blockflow.Block` subclass.
    name : str, optional
        The type name files use; an identifier (dotted parts allowed).

    Returns
    -------
    type
        ``cls`` (or, without ``cls``, a decorator that registers and returns it).

    Raises
    ------
    BlockflowError
        If ``cls`` is not a Block subclass or ``name`` is not valid.
    DuplicateNameError
        If ``name`` already names another class.
    """
    if cls is None:
        return lambda given: register_block(given, name)
    if not (isinstance(cls, type) and issubclass(cls, Block)) or cls is Block:
        raise BlockflowError(f"register_block: got {cls!r}, expected a subclass of blockflow.Block "
                             "(the class, not an instance)")
    name = _check_name("block", cls.__name__ if name is None else name)
    if name == DIAGRAM_TYPE:
        raise BlockflowError(f"register_block: {DIAGRAM_TYPE!r} is the type of a subsystem in a file; choose "
                             "another name")
    _library()            # a user class never takes a library name by accident
    _add_block(cls, name)
    return cls


def registered_blocks() -> dict[str, type]:
    """Every registered block class by type name: the library's, the user's, the entry points'.

    Returns
    -------
    dict of str to type
        A new dict, in registration order (the library first).
    """
    _load_all()
    return dict(_blocks)


def block_class(name: str) -> type:
    """The block class registered under ``name``.

    Parameters
    ----------
    name : str
        A type name.

    Returns
    -------
    type

    Raises
    ------
    KeyError
        If no class has that name; the message lists what would help.
    """
    _library()
    if name not in _blocks:
        _entry_points()
    if name not in _blocks:
        broken = f"; entry points that failed to load: {_broken}" if _broken else ""
        raise KeyError(f"no block type {name!r} is registered; library and registered types are "
                       f"{sorted(_blocks)} (register a class of your own with blockflow.register_block(cls)){broken}")
    return _blocks[name]


def type_name(block: Block) -> str | None:
    """The name ``block``'s class is registered under, or None.

    Parameters
    ----------
    block : Block

    Returns
    -------
    str or None
    """
    _load_all()
    cls = type(block)
    return next((name for name, found in _blocks.items() if found is cls), None)


def register_function(name: str, func: Callable) -> Callable:
    """Register a Python function under ``name``, so that a file may refer to it.

    A file cannot hold code; a ``Source`` or ``Function`` whose function is
    registered is written as ``{"function": name}`` and, on load, gets the
    function registered under that name in the loading process.

    Parameters
    ----------
    name : str
        An identifier (dotted parts allowed: ``"mylib.ramp"``).
    func : callable
        The function.

    Returns
    -------
    callable
        ``func``.

    Raises
    ------
    BlockflowError
        If ``func`` is not callable or ``name`` is not valid.
    DuplicateNameError
        If ``name`` already names another function.
    """
    name = _check_name("function", name)
    if not callable(func) or isinstance(func, type):
        raise BlockflowError(f"register_function: {name!r} got {func!r}, expected a function")
    present = _functions.get(name)
    if present is not None and present is not func:
        raise DuplicateNameError(f"register_function: the name {name!r} already names {present!r}; "
                                 "choose another name")
    _functions[name] = func
    return func


def registered_function(name: str) -> Callable:
    """The function registered under ``name``.

    Parameters
    ----------
    name : str

    Returns
    -------
    callable

    Raises
    ------
    KeyError
        If no function has that name.
    """
    if name not in _functions:
        raise KeyError(f"no function {name!r} is registered; registered functions are {sorted(_functions)} "
                       "(register one with blockflow.register_function(name, func) before loading)")
    return _functions[name]


def function_name(func: Any) -> str | None:
    """The name ``func`` is registered under, or None.

    Parameters
    ----------
    func : object

    Returns
    -------
    str or None
    """
    return next((name for name, found in _functions.items() if found is func), None)
