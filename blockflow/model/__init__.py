"""What users build: blocks, diagrams and signals.

This package is also the public toolkit of block authors (the standard
library in ``blocks/`` uses nothing else): :func:`opaque` for a call inside
a block method that the compiler's tracer should not follow (a user's
function, a table lookup); :func:`real_array` and
:data:`MAX_WIDTH` (and ``check_array``, ``check_count``,
``check_initial``, ``finite_array``, ``is_int``, ``fmt``) check constructor arguments with the engine's rules and
messages; :func:`fit` and :func:`probe` shape what user functions return;
:func:`block_function` turns a ``func`` given as an expression string (and
the ``params`` it names) into the callable a block calls.
"""

from ..errors import FormError
from .block import Block, Event, InputPort, LinearForm, OutputPort, Param, SampleTime, ScalarForm, State
from .checks import (
    MAX_WIDTH,
    check_array,
    check_count,
    check_initial,
    finite_array,
    fmt,
    is_int,
    is_number,
    real_array,
)
from .diagram import Diagram
from .opaque_calls import opaque
from .shapes import conform, fit, probe
from .signals import Constant, ConstantSignal, Source, TimeSignal, as_source, block_function, call_function

__all__ = [
    "MAX_WIDTH",
    "block_function",
    "call_function",
    "Block",
    "Constant",
    "ConstantSignal",
    "Diagram",
    "Event",
    "FormError",
    "InputPort",
    "LinearForm",
    "OutputPort",
    "Param",
    "SampleTime",
    "ScalarForm",
    "Source",
    "State",
    "TimeSignal",
    "as_source",
    "check_array",
    "check_count",
    "check_initial",
    "conform",
    "finite_array",
    "fit",
    "fmt",
    "is_int",
    "is_number",
    "opaque",
    "probe",
    "real_array",
]
