"""The blockflow standard block library."""

from .adaptive import GradientAdapter
from .linear import Integrator, StateSpace, TransferFunction
from .math import DotProduct, Function, Gain, Product, Sum
from .noise import Noise
from .routing import Demux, Mux
from .sensors import Sensor
from .sources import Constant, Sine, Source, Step

__all__ = [
    "Constant",
    "Demux",
    "DotProduct",
    "Function",
    "Gain",
    "GradientAdapter",
    "Integrator",
    "Mux",
    "Noise",
    "Product",
    "Sensor",
    "Sine",
    "Source",
    "StateSpace",
    "Step",
    "Sum",
    "TransferFunction",
]
