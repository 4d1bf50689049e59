"""Diagram -> System: :func:`compile` and its stages (flatten, schedule, lay out, trace).

:func:`compile` and :class:`StateLayout` are loaded on first use: the
runtime reads this package's expression graph and tracer while
:mod:`.build` makes the runtime's :class:`~blockflow.System`, so this
``__init__`` imports nothing, and loading a module of the package never
loads the compile pipeline with it.
"""

from __future__ import annotations

import importlib

__all__ = ["StateLayout", "compile"]

_LAZY = {"compile": ".build", "StateLayout": ".layout"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
