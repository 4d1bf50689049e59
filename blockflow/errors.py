"""The exception hierarchy.

Every error blockflow raises on purpose is a :class:`BlockflowError`. The
messages follow one template: what was done, where (block and port), what was
given, what was expected, and how to fix it. What a message names is also an
attribute (``err.block``, ``err.port``, ``err.chain``, ``err.name``, ...), so
that tools and tests read it instead of parsing text; an attribute the raiser
did not know is None.
"""

from __future__ import annotations

from typing import Any


class BlockflowError(Exception):
    """Base class of every error raised by blockflow."""


class BlockflowWarning(UserWarning):
    """Base class of blockflow's warnings.

    For example, a block that is evaluated one sample at a time because its
    code does not broadcast over a batch.
    """


class WiringError(BlockflowError):
    """A diagram is wired wrongly: unknown block or port, input wired twice.

    Parameters
    ----------
    message : str
        The message.
    block, port : str or None
        Kept as the attributes of the same name.

    Attributes
    ----------
    block : str or None
        The block the error is about (hierarchical name where known).
    port : str or None
        The port of that block, if one is concerned.
    """

    def __init__(self, message: str = "", *, block: str | None = None, port: str | None = None) -> None:
        super().__init__(message)
        self.block = block
        self.port = port


class WidthMismatchError(WiringError):
    """Two ports of different widths were connected.

    Parameters
    ----------
    message : str
        The message.
    source, destination : str or None
        Kept as the attributes of the same name.
    source_width, destination_width : int or None
        Kept as the attributes of the same name.
    block, port : str or None
        As for :class:`WiringError`; by default the block and port of
        ``destination``.

    Attributes
    ----------
    source, destination : str or None
        The two ports, ``"block.port"``.
    source_width, destination_width : int or None
        Their widths.
    """

    def __init__(self, message: str = "", *, source: str | None = None, destination: str | None = None,
                 source_width: int | None = None, destination_width: int | None = None,
                 block: str | None = None, port: str | None = None) -> None:
        if block is None and destination is not None and "." in destination:
            block, port = destination.rsplit(".", 1)
        super().__init__(message, block=block, port=port)
        self.source = source
        self.destination = destination
        self.source_width = source_width
        self.destination_width = destination_width


class DuplicateNameError(WiringError):
    """Two blocks (or ports, states, parameters) share one name.

    Parameters
    ----------
    message : str
        The message.
    block, port : str or None
        As for :class:`WiringError`.
    """


class UnconnectedInputError(WiringError):
    """Input ports are not wired to anything when the diagram is compiled.

    Parameters
    ----------
    message : str
        The message.
    inputs : list of str or None
        Kept as the attribute ``inputs`` (None: an empty list).

    Attributes
    ----------
    inputs : list of str
        Every unwired input, ``"block.port"`` (diagram inputs by their name).
    block, port : str or None
        The first of them.
    """

    def __init__(self, message: str = "", *, inputs: list[str] | None = None) -> None:
        inputs = list(inputs or [])
        block, port = (inputs[0].rsplit(".", 1) if inputs and "." in inputs[0] else (None, None))
        super().__init__(message, block=block, port=port)
        self.inputs = inputs


class AlgebraicLoopError(BlockflowError):
    """The diagram has a loop of direct-feedthrough ports.

    Parameters
    ----------
    message : str
        The message.
    chain : list of str or None
        Kept as the attribute ``chain`` (None: an empty list).

    Attributes
    ----------
    chain : list of str
        The ports of the loop in signal order, ``["sum.y", "gain.u", "gain.y",
        "sum.u1"]`` (the loop closes back to the first).
    """

    def __init__(self, message: str = "", *, chain: list[str] | None = None) -> None:
        super().__init__(message)
        self.chain = list(chain or [])


class ParameterError(BlockflowError, ValueError):
    """A block parameter (or a simulate option) has an invalid value.

    Parameters
    ----------
    message : str
        The message.
    name : str or None
        Kept as the attribute of the same name.
    value : object
        Kept as the attribute of the same name.
    block : str or None
        Kept as the attribute of the same name.
    variant : int or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    name : str or None
        The parameter or option (``"tau"``, ``"seed"``, ``"x0"``, ``"adapter.gamma"``).
    value : object
        The value that was given (in a batch: the refused variant's).
    block : str or None
        The block (or block class) whose parameter it is, if any.
    variant : int or None
        In a parameter batch (or grid), the flat index of the first variant
        whose value breaks the rule; None otherwise.
    """

    def __init__(self, message: str = "", *, name: str | None = None, value: Any = None,
                 block: str | None = None, variant: int | None = None) -> None:
        super().__init__(message)
        self.name = name
        self.value = value
        self.block = block
        self.variant = variant


class BlockEvaluationError(BlockflowError):
    """Code inside a block raised, or returned a value of the wrong shape.

    Parameters
    ----------
    message : str
        The message.
    block : str
        Kept as the attribute of the same name.
    t : float or ndarray, optional
        Kept as the attribute of the same name.
    inputs : dict, optional
        Kept (copied) as the attribute of the same name; None is ``{}``.
    stage : str or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    block : str
        Hierarchical name of the block.
    t : float or ndarray
        The time at which it was evaluated.
    inputs : dict
        The block's inputs at that time, by port name.
    stage : str or None
        What was being evaluated: ``"output"``, ``"deriv"`` or ``"diffusion"``.
    """

    def __init__(self, message: str, *, block: str = "", t=None, inputs=None, stage: str | None = None):
        super().__init__(message)
        self.block = block
        self.t = t
        self.inputs = dict(inputs or {})
        self.stage = stage


class _DivergenceError(BlockflowError):
    """Never raised: :func:`blockflow.simulate` reports divergence as status
    ``"diverged"`` and keeps what it computed. ``blockflow.DivergenceError``
    still names this class, with a DeprecationWarning, so that old code that
    catches it keeps importing."""


def __getattr__(name: str):
    if name == "DivergenceError":           # never raised; kept importable for old code
        import warnings

        warnings.warn("blockflow.DivergenceError is never raised (simulate reports divergence as status "
                      "'diverged') and will be removed", DeprecationWarning, stacklevel=2)
        return _DivergenceError
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class OptionalDependencyError(BlockflowError, ImportError):
    """An optional dependency is not installed; the message says which extra to install.

    It is an ``ImportError`` too, so ``except ImportError`` guards still catch it.
    """


class DistributedError(BlockflowError):
    """A run could not be distributed: the model cannot be sent, or a chunk was lost.

    Parameters
    ----------
    message : str
        The message.
    block : str or None
        Kept as the attribute of the same name.
    chunk : int or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    block : str or None
        The block that cannot be pickled (hierarchical name), if that is the reason.
    chunk : int or None
        The number of the chunk that was lost, if that is the reason (the message says its variants).
    """

    def __init__(self, message: str = "", *, block: str | None = None, chunk: int | None = None):
        super().__init__(message)
        self.block = block
        self.chunk = chunk


class DistributedExtraError(BlockflowError, ImportError):
    """dask (``distributed``) is needed and not installed; the message says how to install it."""


class VariantError(BlockflowError):
    """One column of a distributed batch raised (a block's code, for that variant or path).

    Parameters
    ----------
    message : str
        The message.
    index : int or None
        Kept as the attribute of the same name.
    path : int or None
        Kept as the attribute of the same name.
    grid_index : tuple of int or None
        Kept as the attribute of the same name.
    params : dict or None
        Kept as the attribute of the same name (None: ``{}``).
    error : Exception or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    index : int or None
        The flat variant index (the trailing batch axis of ``params``, the
        grid's C order); None when no parameter is batched.
    path : int or None
        The SDE path (its global number, ``first_path`` included); None
        without an ensemble.
    grid_index : tuple of int or None
        ``grid.index(index)`` for a grid sweep.
    params : dict
        The variant's values of the swept parameters, ``{"r.value": 2.5}``.
    error : Exception or None
        What the worker raised (also the ``__cause__``).
    """

    def __init__(self, message: str = "", *, index: int | None = None, path: int | None = None,
                 grid_index: tuple[int, ...] | None = None, params: dict | None = None,
                 error: Exception | None = None) -> None:
        super().__init__(message)
        self.index = index
        self.path = path
        self.grid_index = grid_index
        self.params = dict(params or {})
        self.error = error


class FileFormatError(BlockflowError, ValueError):
    """A diagram file (or the dict read from one) that cannot be loaded or written.

    Raised for a bad or hostile file -- an unknown block type, an expression
    outside blockflow's small language, a wrong ``format``, a missing key, a
    wire to an unknown port -- and by ``save`` for a block that cannot be
    written (a lambda). Loading never executes code from the file.

    Parameters
    ----------
    message : str
        The message; it starts with the place in the file.
    place : str or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    place : str or None
        Where in the file: ``"blocks.plant.args.num[2]"``, ``"wires[3]"``.
    """

    def __init__(self, message: str = "", *, place: str | None = None) -> None:
        super().__init__(message)
        self.place = place


class FormError(BlockflowError):
    """A block's traced math cannot be used as written.

    An output reads an input its port does not list in ``depends_on``
    (found at compile, from the block's trace).

    (Before blockflow traced the numpy methods, blocks restated their math
    as linear and scalar forms; this error named a form that did not fit.)

    Parameters
    ----------
    message : str
        The message.
    block : str
        Kept as the attribute of the same name.
    port : str or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    block : str
        The block (hierarchical name where known).
    port : str or None
        The port concerned, if any.
    """

    def __init__(self, message: str, *, block: str = "", port: str | None = None) -> None:
        super().__init__(message)
        self.block = block
        self.port = port


class GraphError(BlockflowError, ValueError):
    """A form derived from an expression graph (``blockflow.compiler.affine``, ``.derivative``,
    ``blockflow.runtime.emit``) was asked for with a bad argument: an output that is not a node,
    a leaf name of the wrong shape, an unknown dialect, a parameter value missing.

    Parameters
    ----------
    message : str
        The message: the function, the value given, what was expected.
    where : str or None
        Kept as the attribute of the same name.

    Attributes
    ----------
    where : str or None
        The function and argument: ``"affine(variables=...)"``, ``"emit(dialect=...)"``.
    """

    def __init__(self, message: str = "", *, where: str | None = None) -> None:
        super().__init__(message)
        self.where = where
