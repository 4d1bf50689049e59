"""Pickling the model for the workers, and, when it does not pickle, finding the block that does not.

A dask Client gets cloudpickle (lambdas and classes of ``__main__`` travel by
value), every other process executor the standard pickle; a diagram travels
without the system ``simulate`` keeps on it.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from dataclasses import replace
from typing import TYPE_CHECKING

from ..errors import DistributedError
from ..model.diagram import Diagram
from ..runtime.system import System
from .worker import _Payload

if TYPE_CHECKING:
    from .executors import _Runner


def _rebuild_diagram(state: dict) -> Diagram:
    diagram = Diagram.__new__(Diagram)
    diagram.__dict__.update(state)
    return diagram


def _diagram_reduction(obj):
    """A diagram without the system ``simulate`` keeps on it (caches and generated code need not travel)."""
    if isinstance(obj, Diagram):
        state = dict(obj.__dict__)
        state["_compiled"] = None
        return _rebuild_diagram, (state,)
    return NotImplemented


class _Pickler(pickle.Pickler):
    def reducer_override(self, obj):
        return _diagram_reduction(obj)


def _dumps(obj, cloud: bool) -> bytes:
    buffer = io.BytesIO()
    if cloud:
        import cloudpickle

        class CloudPickler(cloudpickle.Pickler):
            def reducer_override(self, obj):
                found = _diagram_reduction(obj)
                return super().reducer_override(obj) if found is NotImplemented else found

        CloudPickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    else:
        _Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buffer.getvalue()


def _payload(model, inputs, system: System, runner: _Runner) -> _Payload:
    """The model as the workers get it; refused here, naming the block, when it cannot be pickled."""
    if runner.pickler is None:
        return _Payload(system)
    cloud = runner.pickler == "cloudpickle"
    shipped = replace(model, _shared=None) if isinstance(model, System) else model   # a System without caches
    try:
        data = _dumps((shipped, inputs), cloud)
    except Exception as exc:
        raise _unpicklable(system, inputs, runner, exc) from None
    return _Payload(data, hashlib.sha256(data).hexdigest())


def _unpicklable(system: System, inputs, runner: _Runner, exc: Exception) -> DistributedError:
    """The error for a model that does not pickle: the first block (or input) that does not, and what in it."""
    cloud = runner.pickler == "cloudpickle"
    how = "cloudpickle (dask)" if cloud else "the standard pickle"
    advice = ("make it picklable (no open files, locks or generators in it)" if cloud else
              "define the function at module level (importable by name on the workers), or use a dask Client, "
              "which pickles lambdas")
    suspects = [(f"block '{path}' ({type(block).__name__})", path, block) for path, block in system.leaves]
    suspects += [(f"input '{name}'", None, value) for name, value in (inputs or {}).items()]
    for what, path, obj in suspects:
        try:
            _dumps(obj, cloud)
        except Exception as inner:
            culprit = _culprit(obj, cloud) or f"{type(inner).__name__}: {inner}"
            return DistributedError(
                f"simulate: executor={runner.label} sends the model to worker processes with {how}, and "
                f"{what} cannot be pickled: {culprit}; {advice}", block=path)
    return DistributedError(f"simulate: executor={runner.label} sends the model to worker processes with {how}, "
                            f"and it cannot be pickled ({type(exc).__name__}: {exc}); {advice}")


def _culprit(obj, cloud: bool) -> str | None:
    """In words, the attribute of ``obj`` that does not pickle (``"its attribute 'func' is a lambda"``)."""
    for name, value in getattr(obj, "__dict__", {}).items():
        try:
            _dumps(value, cloud)
        except Exception:
            return f"its attribute {name!r} is {_describe(value)}"
    return None


def _describe(value) -> str:
    qualname = getattr(value, "__qualname__", "")
    if callable(value) and getattr(value, "__name__", "") == "<lambda>":
        return "a lambda"
    if callable(value) and "<locals>" in qualname:
        return f"a function defined inside another function ({qualname})"
    return f"a {type(value).__name__}, which does not pickle"

