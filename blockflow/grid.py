"""Grids of parameter values: :class:`Grid` and :func:`grid`, defined in :mod:`blockflow.model.grid`.

Kept at this path so that ``from blockflow.grid import Grid`` (documented) keeps working.
"""

from .model.grid import Grid, grid

__all__ = ["Grid", "grid"]
