"""Diagram -> System: :func:`compile` and its stages (flatten, schedule, lay out)."""

from .build import compile
from .layout import StateLayout

__all__ = ["StateLayout", "compile"]
