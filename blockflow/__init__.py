"""blockflow: block diagrams of dynamical systems, simulated as one ODE or SDE.

>>> from blockflow import Diagram, compile, simulate
"""

from .block import Block, InputPort, LinearForm, OutputPort, Param, ScalarForm, State
from .compiler import compile
from .diagram import Diagram
from .errors import (
    AlgebraicLoopError,
    BlockEvaluationError,
    BlockflowError,
    DivergenceError,
    DuplicateNameError,
    ParameterError,
    UnconnectedInputError,
    WidthMismatchError,
    WiringError,
)
from .layout import StateLayout
from .linearize import linearize
from .result import SimulationResult
from .simulate import simulate
from .sources import ConstantSignal, TimeSignal
from .system import System

__all__ = [
    "AlgebraicLoopError",
    "Block",
    "BlockEvaluationError",
    "BlockflowError",
    "ConstantSignal",
    "Diagram",
    "DivergenceError",
    "DuplicateNameError",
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
    "compile",
    "linearize",
    "simulate",
]
