"""A block's constructor arguments, recorded as it is made, so that a file can rebuild it.

Every :class:`~blockflow.Block` subclass that defines ``__init__`` gets it
wrapped (``Block.__init_subclass__``): the outermost constructor of a new
block binds its call to its signature and keeps the arguments that were
given. ``TransferFunction(plant)`` runs ``StateSpace.__init__`` inside, and
the record is the ``TransferFunction`` call. :meth:`Block.arguments
<blockflow.Block.arguments>` returns it: ``type(b)(**b.arguments())`` is an
equivalent block.
"""

from __future__ import annotations

import copy
import functools
import inspect
import threading
from typing import Any

import numpy as np

#: Ids of the blocks whose outermost constructor is running, per thread (an inner ``__init__`` of a
#: base class records nothing).
_LOCAL = threading.local()

#: The record of a call that cannot be given as keywords (``*args``).
POSITIONAL_ONLY = object()


def _bound(signature: inspect.Signature, args: tuple, kwargs: dict) -> dict[str, Any] | object:
    """The call's arguments by name (``self`` left out); :data:`POSITIONAL_ONLY` when some cannot be
    passed by keyword."""
    try:
        bound = signature.bind(None, *args, **kwargs)
    except TypeError:
        return POSITIONAL_ONLY        # the constructor raises the same TypeError itself
    params = list(signature.parameters.values())[1:]
    found: dict[str, Any] = {}
    for param in params:
        if param.name not in bound.arguments:
            continue
        value = bound.arguments[param.name]
        if param.kind is param.VAR_KEYWORD:
            found.update(value)
        elif param.kind is param.VAR_POSITIONAL:
            if value:
                return POSITIONAL_ONLY
        elif param.kind is param.POSITIONAL_ONLY:
            return POSITIONAL_ONLY
        else:
            found[param.name] = value
    # Arrays and lists the caller may change later are kept as they were at the call.
    return {k: v.copy() if isinstance(v, np.ndarray) else copy.deepcopy(v) if isinstance(v, list | dict) else v
            for k, v in found.items()}


def recording(init):
    """``init`` wrapped so that the outermost constructor call records its arguments on the block.

    Parameters
    ----------
    init : function
        A Block subclass's ``__init__``.

    Returns
    -------
    function
        The wrapper (``inspect.signature`` sees ``init``'s signature).
    """
    if getattr(init, "_records_arguments", False):
        return init
    signature = inspect.signature(init)

    @functools.wraps(init)
    def constructor(self, *args, **kwargs):
        active = _LOCAL.__dict__.setdefault("ids", set())
        if id(self) in active:                  # a base class's __init__ inside the outermost one
            return init(self, *args, **kwargs)
        active.add(id(self))
        try:
            init(self, *args, **kwargs)
        finally:
            active.discard(id(self))
        # Kept after the constructor's own attributes, so that they come first in vars(block).
        self._arguments = _bound(signature, args, kwargs)

    constructor._records_arguments = True
    return constructor
