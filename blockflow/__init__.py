"""blockflow: block diagrams of dynamical systems, simulated as one ODE or SDE.

>>> from blockflow import Diagram, compile, simulate
"""

import sys as _sys
from importlib import abc as _abc
from importlib import import_module as _import_module
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version
from importlib.util import spec_from_loader as _spec_from_loader

from .analysis.linearize import linearize
from .compiler.build import compile
from .compiler.layout import StateLayout
from .errors import (
    AlgebraicLoopError,
    BlockEvaluationError,
    BlockflowError,
    BlockflowWarning,
    DistributedError,
    DuplicateNameError,
    FileFormatError,
    FormError,
    OptionalDependencyError,
    ParameterError,
    UnconnectedInputError,
    VariantError,
    WidthMismatchError,
    WiringError,
)
from .grid import Grid, grid  # the module first, then the name: blockflow.grid is the function
from .io.expressions import Expression, expression
from .io.files import load, save
from .io.registry import register_block, register_function
from .model.block import Block, InputPort, LinearForm, OutputPort, Param, ScalarForm, State
from .model.diagram import Diagram
from .model.signals import ConstantSignal, TimeSignal
from .results.result import SimulationResult
from .runtime.system import System
from .simulate import simulate

# blockflow's modules were once side by side (``blockflow.drawing``, ``blockflow.checks``, ...);
# code that imports them by those paths keeps working. An old path whose module the names above
# loaded already is bound now; the others (the run pipeline, which loads the integrators) on first
# use, by :class:`_OldPaths` (``import blockflow.local_run``) or ``__getattr__`` (``blockflow.local_run``).
_OLD_PATHS = {
    "block": "model.block", "checks": "model.checks", "diagram": "model.diagram",
    "shapes": "model.shapes", "sources": "model.signals", "layout": "compiler.layout",
    "system": "runtime.system", "plan": "runtime.plan", "result": "results.result",
    "plotting": "results.plotting", "progress": "results.progress", "linearize": "analysis.linearize",
    "drawing": "analysis.drawing", "fused": "runtime.fused",
    "_contract": "testing.contract", "local_run": "run.local",
}


def _old_path(old: str):
    """The module of the old path ``blockflow.<old>`` (imported), registered under that name too."""
    module = _import_module(f"{__name__}.{_OLD_PATHS[old]}")
    module = _sys.modules.setdefault(f"{__name__}.{old}", module)
    globals().setdefault(old, module)      # not over a public name: blockflow.linearize is the function
    return module


class _OldPaths(_abc.MetaPathFinder, _abc.Loader):
    """``import blockflow.<old>`` of an old path not bound yet: the module of its new path."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, old = fullname.rpartition(".")
        if package != __name__ or old not in _OLD_PATHS:
            return None
        return _spec_from_loader(fullname, self)

    def create_module(self, spec):
        return _old_path(spec.name.rpartition(".")[2])   # the module itself: its attributes stay its own

    def exec_module(self, module):
        pass                                              # imported already by create_module


for _old, _new in _OLD_PATHS.items():
    if f"{__name__}.{_new}" in _sys.modules:
        _old_path(_old)
if not any(isinstance(finder, _OldPaths) for finder in _sys.meta_path):
    _sys.meta_path.append(_OldPaths())
del _old, _new


def __getattr__(name: str):
    if name in _OLD_PATHS:
        return _old_path(name)
    if name == "DivergenceError":           # never raised; kept importable for old code (with a warning)
        from . import errors

        return errors.__getattr__(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


try:
    __version__ = _version("blockflow")
except PackageNotFoundError:   # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = [
    "AlgebraicLoopError",
    "Block",
    "BlockEvaluationError",
    "BlockflowError",
    "BlockflowWarning",
    "ConstantSignal",
    "Diagram",
    "DistributedError",
    "DuplicateNameError",
    "Expression",
    "FileFormatError",
    "FormError",
    "Grid",
    "InputPort",
    "LinearForm",
    "OutputPort",
    "Param",
    "OptionalDependencyError",
    "ParameterError",
    "ScalarForm",
    "SimulationResult",
    "State",
    "StateLayout",
    "System",
    "TimeSignal",
    "UnconnectedInputError",
    "VariantError",
    "WidthMismatchError",
    "WiringError",
    "__version__",
    "compile",
    "expression",
    "grid",
    "linearize",
    "load",
    "register_block",
    "register_function",
    "save",
    "simulate",
]
