"""blockflow: block diagrams of dynamical systems, simulated as one ODE or SDE.

>>> from blockflow import Diagram, compile, simulate
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

from .block import Block, InputPort, LinearForm, OutputPort, Param, ScalarForm, State
from .compiler import compile
from .diagram import Diagram
from .errors import (
    AlgebraicLoopError,
    BlockEvaluationError,
    BlockflowError,
    BlockflowWarning,
    DivergenceError,
    DuplicateNameError,
    ParameterError,
    UnconnectedInputError,
    WidthMismatchError,
    WiringError,
)
from .forms import FormError
from .layout import StateLayout
from .linearize import linearize
from .result import SimulationResult
from .simulate import simulate
from .sources import ConstantSignal, TimeSignal
from .system import System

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
    "DivergenceError",
    "DuplicateNameError",
    "FormError",
    "InputPort",
    "LinearForm",
    "OutputPort",
    "Param",
    "ParameterError",
    "ScalarForm",
    "SimulationResult",
    "State",
    "StateLayout",
    "System",
    "TimeSignal",
    "UnconnectedInputError",
    "WidthMismatchError",
    "WiringError",
    "__version__",
    "compile",
    "linearize",
    "simulate",
]
