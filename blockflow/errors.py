"""The exception hierarchy.

Every error blockflow raises on purpose is a :class:`BlockflowError`. The
messages follow one template: what was done, where (block and port), what was
given, what was expected, and how to fix it.
"""

from __future__ import annotations


class BlockflowError(Exception):
    """Base class of every error raised by blockflow."""


class WiringError(BlockflowError):
    """A diagram is wired wrongly: unknown block or port, input wired twice."""


class WidthMismatchError(WiringError):
    """Two ports of different widths were connected."""


class DuplicateNameError(WiringError):
    """Two blocks (or ports, states, parameters) share one name."""


class UnconnectedInputError(WiringError):
    """An input port is not wired to anything when the diagram is compiled."""


class AlgebraicLoopError(BlockflowError):
    """The diagram has a loop of direct-feedthrough ports."""


class ParameterError(BlockflowError, ValueError):
    """A block parameter (or a simulate option) has an invalid value."""


class BlockEvaluationError(BlockflowError):
    """Code inside a block raised, or returned a value of the wrong shape.

    Attributes
    ----------
    block : str
        Hierarchical name of the block.
    t : float or ndarray
        The time at which it was evaluated.
    inputs : dict
        The block's inputs at that time, by port name.
    """

    def __init__(self, message: str, *, block: str = "", t=None, inputs=None):
        super().__init__(message)
        self.block = block
        self.t = t
        self.inputs = dict(inputs or {})


class DivergenceError(BlockflowError):
    """A simulation left its bound. Raised only where a caller asks for it;
    :func:`blockflow.simulate` reports divergence as a status instead."""
