"""Diagrams for the file tests: every library block with representative arguments, and the examples'."""

from __future__ import annotations

import control as ct
import numpy as np

import blocks
from blockflow import Diagram, register_function


def ramp_up(t):
    """A registered function for Source/Function in files: ``min(t, 1)``."""
    return np.minimum(t, 1.0)


register_function("tests.ramp_up", ramp_up)


def lag_loop() -> Diagram:
    """r -> error -> gain -> plant 1/(s+1), fed back: one state (the command line's tests run it)."""
    d = Diagram()
    d.add("r", blocks.Constant(1.0))
    d.add("error", blocks.Sum("+-"))
    d.add("gain", blocks.Gain(2.0))
    d.add("plant", blocks.TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "error.u0")
    d.connect("plant.y", "error.u1")
    d.connect("error.y", "gain.u")
    d.connect("gain.y", "plant.u")
    return d

S = ct.tf("s")

#: name -> a block made with representative constructor arguments (control objects, expression strings,
#: arrays, tuples, registered functions); every name of blocks.__all__ appears at least once.
BLOCKS = {
    "Abs": lambda: blocks.Abs(),
    "Clock": lambda: blocks.Clock(),
    "Constant": lambda: blocks.Constant([1.0, -2.0]),
    "DeadZone": lambda: blocks.DeadZone(-0.5, 0.25),
    "Demux": lambda: blocks.Demux((1, 2)),
    "DiscreteIntegrator": lambda: blocks.DiscreteIntegrator(0.1, gain=2.0, initial=0.5, method="backward"),
    "DiscretePID": lambda: blocks.DiscretePID(1.0, 0.5, 0.1, 0.1, limits=(-1.0, 1.0)),
    "DiscreteStateSpace": lambda: blocks.DiscreteStateSpace(ct.ss([[0.5, 0.1], [0.0, 0.8]], [[1.0], [0.5]],
                                                                  [[1.0, 0.0]], [[0.0]], 0.1)),
    "DiscreteStateSpace/arrays": lambda: blocks.DiscreteStateSpace([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1,
                                                                   x0=0.25, offset=0.05),
    "DiscreteTransferFunction": lambda: blocks.DiscreteTransferFunction(ct.tf([1.0, 0.2], [1.0, -0.5, 0.06], 0.1)),
    "DiscreteTransferFunction/lists": lambda: blocks.DiscreteTransferFunction([1.0], [1.0, -0.5], 0.1),
    "DotProduct": lambda: blocks.DotProduct(2),
    "Function": lambda: blocks.Function("u[0]*u[1]", inputs=2),
    "Function/time": lambda: blocks.Function("[u0[0]*t, sin(u1[0])]", inputs=(1, 1), with_time=True),
    "Function/registered": lambda: blocks.Function(ramp_up),
    "Gain": lambda: blocks.Gain(np.array([[1.0, 2.0], [0.5, -1.0]])),
    "GradientAdapter": lambda: blocks.GradientAdapter(2, 1.5, initial=[0.1, -0.2]),
    "Integrator": lambda: blocks.Integrator(width=2, initial=[1.0, -1.0]),
    "LookupTable": lambda: blocks.LookupTable([0.0, 1.0, 2.0], [0.0, 1.0, 4.0]),
    "MinMax": lambda: blocks.MinMax("max", 2),
    "Mux": lambda: blocks.Mux((1, 2)),
    "Noise": lambda: blocks.Noise(0.3, 0.2),
    "PID": lambda: blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0), kb=0.5),
    "Product": lambda: blocks.Product("*/"),
    "Pulse": lambda: blocks.Pulse(1.0, 1.0, 0.3, delay=0.1),
    "Quantizer": lambda: blocks.Quantizer(0.5),
    "Ramp": lambda: blocks.Ramp(2.0, 1.0),
    "RateLimiter": lambda: blocks.RateLimiter(1.0),
    "Relay": lambda: blocks.Relay(0.5, -0.5),
    "Saturation": lambda: blocks.Saturation(-0.5, 0.75),
    "Sensor": lambda: blocks.Sensor(0.1, noise=0.2),
    "Sign": lambda: blocks.Sign(),
    "Sine": lambda: blocks.Sine(2.0, 3.0, 0.1, 0.5),
    "Source": lambda: blocks.Source("0.5*sin(16.1*t)"),
    "Source/vector": lambda: blocks.Source("[sin(t), where(t < 1, 0, 1)]", breakpoints=[1.0]),
    "Source/registered": lambda: blocks.Source(ramp_up),
    "StateSpace": lambda: blocks.StateSpace(ct.ss([[-1.0, 2.0], [0.0, -3.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])),
    "StateSpace/arrays": lambda: blocks.StateSpace(np.array([[-1.0]]), [[1.0]], [[2.0]], [[0.5]], x0=0.3),
    "Step": lambda: blocks.Step(0.5, 0.0, 2.0),
    "Sum": lambda: blocks.Sum("+-+"),
    "Switch": lambda: blocks.Switch(),
    "TransferFunction": lambda: blocks.TransferFunction(2 / (S + 1) * 229 / (S**2 + 30 * S + 229)),
    "TransferFunction/lists": lambda: blocks.TransferFunction([1.0], [1.0, 3.0, 2.0], x0=[0.1, 0.0]),
    "UnitDelay": lambda: blocks.UnitDelay(0.1, initial=1.0),
    "ZeroOrderHold": lambda: blocks.ZeroOrderHold(0.1, width=2),
}


def one_block(block) -> Diagram:
    """``block`` as ``"b"``, every input driven by a sine of its width (distinct frequencies)."""
    d = Diagram()
    d.add("b", block)
    for k, (port, spec) in enumerate(block.inputs.items()):
        w = spec.width
        amplitude = 0.8 if w == 1 else np.linspace(0.5, 1.5, w)
        d.add(f"in_{port}", blocks.Sine(amplitude=amplitude, omega=1.0 + 0.7 * k, bias=0.1 * k))
        d.connect(f"in_{port}.y", f"b.{port}")
    return d


def _examples():
    from examples import bouncing_ball, digital_mrac, mrac, rohrs_map, thermostat

    def swapped():
        d = mrac.rohrs_diagram(mrac.NOMINAL_PLANT)
        d.replace("feedback_loop.plant_model", blocks.TransferFunction(mrac.TRUTH_PLANT))   # as examples/mrac.py
        return d

    opts = {"rtol": 1e-8, "atol": 1e-10}
    return {
        # name -> (diagram factory, simulate options)
        "MRAC S1": (lambda: mrac.mrac_diagram(mrac.NOMINAL_PLANT, sigma=0.2), {"tspan": (0, 2), "seed": 1}),
        "MRAC S2": (lambda: mrac.mrac_diagram(mrac.TRUTH_PLANT, sigma=0.2), {"tspan": (0, 2), "seed": 1}),
        "MRAC S3": (lambda: mrac.rohrs_diagram(mrac.NOMINAL_PLANT), {"tspan": (0, 30), **opts}),
        "MRAC S4": (lambda: mrac.rohrs_diagram(mrac.TRUTH_PLANT), {"tspan": (0, 100), **opts}),
        "MRAC S4, plant swapped": (swapped, {"tspan": (0, 100), **opts}),
        "digital MRAC": (lambda: digital_mrac.digital_rohrs_diagram(0.05, 10.0), {"tspan": (0, 4), **opts}),
        "thermostat": (thermostat.thermostat_diagram, {"tspan": (0, 8), **thermostat.OPTIONS}),
        "bouncing ball": (bouncing_ball.ball_diagram, {"tspan": (0, 3), **bouncing_ball.OPTIONS}),
        "Rohrs map loop": (rohrs_map.map_diagram, {"tspan": (0, 30), **opts}),
    }


def examples() -> dict:
    """The examples' diagrams: name -> (factory, simulate options with ``tspan``)."""
    return _examples()
