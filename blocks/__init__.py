"""The blockflow standard block library."""

from .adaptive import GradientAdapter
from .discrete import (
    DiscreteIntegrator,
    DiscretePID,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    UnitDelay,
    ZeroOrderHold,
)
from .linear import Integrator, StateSpace, TransferFunction
from .lookup import LookupTable
from .math import DotProduct, Function, Gain, Product, Sum
from .noise import Noise
from .nonlinear import Abs, DeadZone, MinMax, Quantizer, RateLimiter, Relay, Saturation, Sign, Switch
from .pid import PID
from .routing import Demux, Mux
from .sensors import Sensor
from .sources import Clock, Constant, Pulse, Ramp, Sine, Source, Step

__all__ = [
    "Abs",
    "Clock",
    "Constant",
    "DeadZone",
    "Demux",
    "DiscreteIntegrator",
    "DiscretePID",
    "DiscreteStateSpace",
    "DiscreteTransferFunction",
    "DotProduct",
    "Function",
    "Gain",
    "GradientAdapter",
    "Integrator",
    "LookupTable",
    "MinMax",
    "Mux",
    "Noise",
    "PID",
    "Product",
    "Pulse",
    "Quantizer",
    "Ramp",
    "RateLimiter",
    "Relay",
    "Saturation",
    "Sensor",
    "Sign",
    "Sine",
    "Source",
    "StateSpace",
    "Step",
    "Sum",
    "Switch",
    "TransferFunction",
    "UnitDelay",
    "ZeroOrderHold",
]
