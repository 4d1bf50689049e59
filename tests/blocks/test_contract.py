"""Every block of the standard library keeps the block contract (blockflow.testing.check_block)."""

import control as ct
import numpy as np
import pytest

import blocks
from blockflow import ConstantSignal, TimeSignal
from blockflow.testing import BlockCheckError, check_block

s = ct.tf("s")

# Several configurations per block: widths, feedthrough or not, parameters.
# The optional second item is the base point (keyword arguments of check_block).
CASES = {
    "Abs": [(blocks.Abs(), {"discrete": {"s": (-1, 1)}})],
    "DeadZone": [(blocks.DeadZone(-0.5, 0.5), {"discrete": {"m": (-1, 0, 1)}})],
    "MinMax": [(blocks.MinMax("max", 2), {"discrete": {"m": (0, 1)}}),
               (blocks.MinMax("min", 3, width=2), {"discrete": {"m": (0, 1, 2)}})],
    "PID": [blocks.PID(1.0, 0.5, 0.1), (blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0)), {"discrete": {"m": (-1, 0, 1)}})],
    "Quantizer": [blocks.Quantizer(0.5)],
    "RateLimiter": [(blocks.RateLimiter(1.0), {"discrete": {"m": (-1, 0, 1)}})],
    "Relay": [(blocks.Relay(1.0, 0.0), {"discrete": {"m": (0, 1)}})],
    "Saturation": [(blocks.Saturation(-1.0, 1.0), {"discrete": {"m": (-1, 0, 1)}})],
    "Sign": [(blocks.Sign(), {"discrete": {"s": (-1, 0, 1)}})],
    "Switch": [(blocks.Switch(), {"discrete": {"m": (0, 1)}})],
    "Clock": [blocks.Clock()],
    "Constant": [blocks.Constant(1.5), blocks.Constant([1.0, -2.0, 3.0])],
    "Demux": [blocks.Demux(2), blocks.Demux((1, 3))],
    "DiscreteIntegrator": [blocks.DiscreteIntegrator(0.1), blocks.DiscreteIntegrator(0.2, gain=2.0, width=2,
                                                                                     method="trapezoidal")],
    "DiscretePID": [blocks.DiscretePID(1, 2, 0.1, 0.1, limits=(-1, 1)), blocks.DiscretePID(1.0, 0.5, 0.0, 0.05)],
    "DiscreteStateSpace": [blocks.DiscreteStateSpace([[0.5, 0.1], [0.0, 0.8]], [[1.0], [0.5]], [[1.0, 0.0]],
                                                     [[0.2]], 0.1)],
    "DiscreteTransferFunction": [blocks.DiscreteTransferFunction([1.0], [1.0, -0.5], 0.1),
                                 blocks.DiscreteTransferFunction([1.0, 0.5], [1.0, -0.2], 0.05)],
    "DotProduct": [blocks.DotProduct(1), blocks.DotProduct(3)],
    "Function": [blocks.Function(np.sin), blocks.Function(lambda a, b: a * b, inputs=(2, 2)),
                 blocks.Function(lambda t, u: np.cos(t) * u, with_time=True),
                 blocks.Function(lambda u: u[0] * u[1], inputs=2)],
    "Gain": [blocks.Gain(2.0), blocks.Gain(-0.5, width=3), blocks.Gain([[1.0, 2.0], [3.0, 4.0], [0.0, 1.0]])],
    "GradientAdapter": [blocks.GradientAdapter(2, 3.35), blocks.GradientAdapter(1, 0.0, initial=1.0)],
    "Integrator": [blocks.Integrator(), blocks.Integrator(3, initial=[1.0, 2.0, 3.0])],
    "LookupTable": [blocks.LookupTable([0.0, 1.0, 2.0], [0.0, 1.0, 4.0], width=2),
                    (blocks.LookupTable(([0, 1, 2], [0, 10]), [[0, 1], [2, 3], [4, 8]]), {"u": {"u": [0.5, 4.0]}})],
    "Mux": [blocks.Mux(2), blocks.Mux((2, 1, 3))],
    "Noise": [blocks.Noise(), blocks.Noise(0.2, 0.5, width=2)],
    "Product": [blocks.Product(), (blocks.Product("*/", width=2), {"u": {"u1": 3.0}}),
                (blocks.Product("/*"), {"u": {"u0": -4.0}})],
    "Pulse": [blocks.Pulse(2.0, 1.0, 0.3, delay=0.2)],
    "Ramp": [blocks.Ramp(2.0, 1.0, -1.0)],
    "Sensor": [blocks.Sensor(0.005), blocks.Sensor(0.1, width=2), blocks.Sensor(0.01, noise=0.2)],
    "Sine": [blocks.Sine(), blocks.Sine(amplitude=[1.0, 2.0], omega=3.0, phase=0.5, bias=-1.0)],
    "Source": [blocks.Source(np.cos), blocks.Source(lambda t: [np.sin(t), 1.0])],
    "StateSpace": [blocks.StateSpace([[-1.0, 2.0], [0.0, -3.0]], [[1.0, 0.0], [2.0, 1.0]],
                                     [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]),
                   blocks.StateSpace([[0.0, 1.0], [-2.0, -3.0]], [0.0, 1.0], [1.0, 0.0], x0=[1.0, -1.0]),
                   blocks.StateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[1.0, -1.0]])],
    "Step": [blocks.Step(), blocks.Step(time=[1.0, 2.0], initial=0.5, final=[1.0, -1.0])],
    "Sum": [blocks.Sum("+-"), blocks.Sum(3, width=2), blocks.Sum([1, -1, -1])],
    "TransferFunction": [blocks.TransferFunction([2.0], [1.0, 1.0]),
                         blocks.TransferFunction(2 / (s + 1) * 229 / (s**2 + 30 * s + 229)),
                         blocks.TransferFunction([1.0, 2.0], [1.0, 1.0]), blocks.TransferFunction([3.0], [1.0])],
    "UnitDelay": [blocks.UnitDelay(0.1), blocks.UnitDelay(0.2, initial=[1.0, 2.0], width=2)],
    "ZeroOrderHold": [blocks.ZeroOrderHold(0.1), blocks.ZeroOrderHold(0.1, offset=0.05, width=3)],
}
ENGINE = [TimeSignal(np.sin), TimeSignal(lambda t: [t, 2.0 * t]), ConstantSignal([1.0, 2.0])]


def _cases():
    for name, items in sorted(CASES.items()):
        for k, item in enumerate(items):
            block, point = item if isinstance(item, tuple) else (item, {})
            yield pytest.param(block, point, id=f"{name}-{k}")
    for k, block in enumerate(ENGINE):
        yield pytest.param(block, {}, id=f"{type(block).__name__}-{k}")


def test_every_library_block_is_covered():
    assert sorted(CASES) == sorted(blocks.__all__), "add the new block to CASES in tests/blocks/test_contract.py"
    for name, items in CASES.items():
        for item in items:
            assert type(item[0] if isinstance(item, tuple) else item).__name__ == name


@pytest.mark.parametrize(("block", "point"), list(_cases()))
def test_check_block(block, point):
    check_block(block, **point)


def test_a_source_with_scalar_only_code_breaks_the_batch_rule():
    # The engine evaluates such a function once per sample (with a warning
    # that points here); check_block says why.
    with pytest.raises(BlockCheckError, match="rule 'batch' broken"):
        check_block(blocks.Source(lambda t: 1.0 if t < 2 else 0.0))
