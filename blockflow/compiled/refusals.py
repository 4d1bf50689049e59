"""What the compiled backend cannot run: :class:`NotCompilable`, and how its messages name a block."""

from __future__ import annotations

from ..errors import BlockflowError

__all__ = ["NotCompilable", "where"]


class NotCompilable(BlockflowError):
    """A diagram (a block of it) that the compiled backend cannot evaluate; the message says which and why.

    Attributes
    ----------
    block : str or None
        The block's name, where one block is the reason.
    """

    def __init__(self, message: str, *, block: str | None = None) -> None:
        super().__init__(message)
        self.block = block


def where(path: str, block) -> str:
    """How messages name a block: ``block 'plant' (TransferFunction)``."""
    return f"block '{path}' ({type(block).__name__})"
