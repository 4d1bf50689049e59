"""Every library block traces: each hook the engine calls on it becomes one expression graph (the compiler
runs the numpy method once on symbols), and the graph gives the numbers of the method bit for bit.

The cases are every block of ``blocks.__all__`` with the constructor arguments of the file tests
(``file_cases.BLOCKS``) and more configurations: widths above 1, per-element parameters, PID with limits,
Product with quotients, n-D tables, pulse trains of several elements, callables beside expressions.
"""

import control as ct
import numpy as np
import pytest
from file_cases import BLOCKS

import blocks
from blockflow import ConstantSignal, TimeSignal
from blockflow.compiler.graph import leaves, order
from blockflow.compiler.tracer import trace_block
from blockflow.testing import BlockCheckError, check_traceable

s = ct.tf("s")
MODES3, ON_OFF = {"discrete": {"m": (-1, 0, 1)}}, {"discrete": {"m": (0, 1)}}

#: name -> (block factory, check_traceable's base point and modes)
MORE = {
    "Abs/3": (lambda: blocks.Abs(width=3), {"discrete": {"s": (-1, 1)}}),
    "Clock": (lambda: blocks.Clock(), {}),
    "Constant/scalar": (lambda: blocks.Constant(1.5), {}),
    "DeadZone/3": (lambda: blocks.DeadZone([-1.0, 0.0, 0.25], [0.5, 2.0, 3.0], width=3), MODES3),
    "Demux/3": (lambda: blocks.Demux((1, 3, 2)), {}),
    "DiscreteIntegrator/trapezoidal": (lambda: blocks.DiscreteIntegrator(0.2, gain=[2.0, -1.0], width=2,
                                                                         method="trapezoidal"), {}),
    "DiscreteIntegrator/forward": (lambda: blocks.DiscreteIntegrator(0.1), {}),
    "DiscretePID/2": (lambda: blocks.DiscretePID(1.0, 2.0, 0.1, 0.1, limits=(-1.0, 1.0), width=2), {}),
    "DiscretePID/unlimited": (lambda: blocks.DiscretePID(1.0, 0.5, 0.0, 0.05), {}),
    "DiscreteStateSpace/MIMO": (lambda: blocks.DiscreteStateSpace([[0.5, 0.1], [0.0, 0.8]], [[1.0, 0.0], [0.5, 2.0]],
                                                                  [[1.0, 0.0], [0.3, 1.0]], [[0.2, 0.0], [0.0, 0.0]],
                                                                  0.1), {}),
    "DiscreteStateSpace/static": (lambda: blocks.DiscreteStateSpace(np.zeros((0, 0)), np.zeros((0, 2)),
                                                                    np.zeros((1, 0)), [[1.0, -1.0]], 0.1), {}),
    "DotProduct/12": (lambda: blocks.DotProduct(12), {}),
    "Function/callable": (lambda: blocks.Function(lambda a, b: a * b, inputs=(2, 2)), {}),
    "Function/ufunc": (lambda: blocks.Function(np.sin), {}),
    "Function/time-callable": (lambda: blocks.Function(lambda t, u: np.cos(t) * u, with_time=True), {}),
    "Function/scalar-valued": (lambda: blocks.Function(lambda u: u[0] * u[1], inputs=2, width=3), {}),
    "Function/params": (lambda: blocks.Function("k*u[0]**2 + c", params={"k": 0.3, "c": -1.0}), {}),
    "Function/vector-expression": (lambda: blocks.Function("[u[0]*u[1], clip(u[1], -0.5, 0.5)]", inputs=2), {}),
    "Gain/scalar-3": (lambda: blocks.Gain(-0.5, width=3), {}),
    "Gain/matrix-3x4": (lambda: blocks.Gain(np.arange(12.0).reshape(3, 4) - 5.5), {}),
    "GradientAdapter/3": (lambda: blocks.GradientAdapter(3, 3.35, initial=[0.1, 0.2, -0.3]), {}),
    "Integrator/3": (lambda: blocks.Integrator(3, initial=[1.0, 2.0, 3.0]), {}),
    "LookupTable/3": (lambda: blocks.LookupTable([0.0, 1.0, 2.0, 4.0], [0.0, 1.0, 4.0, -2.0], width=3), {}),
    "LookupTable/2-D": (lambda: blocks.LookupTable(([0, 1, 2], [0, 10]), [[0, 1], [2, 3], [4, 8]]),
                        {"u": {"u": [0.5, 4.0]}}),
    "MinMax/min-3x2": (lambda: blocks.MinMax("min", 3, width=2), {"discrete": {"m": (0, 1, 2)}}),
    "MinMax/max-1": (lambda: blocks.MinMax("max", 1), {}),
    "Mux/3": (lambda: blocks.Mux((2, 1, 3)), {}),
    "Noise/2": (lambda: blocks.Noise(0.2, 0.5, width=2), {}),
    "PID/P": (lambda: blocks.PID(2.0), {}),
    "PID/PID": (lambda: blocks.PID(2.0, 1.0, 0.5), {}),
    "PID/limits": (lambda: blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0)), MODES3),
    "PID/limits-PI": (lambda: blocks.PID(1.0, 2.0, limits=(-0.5, 0.5)), MODES3),
    "PID/limits-PD": (lambda: blocks.PID(3.0, kd=0.2, limits=(-2.0, 2.0)), MODES3),
    "Product/3": (lambda: blocks.Product("*/*", width=3), {"u": {"u1": 3.0}}),
    "Product/reciprocal": (lambda: blocks.Product("/*"), {"u": {"u0": -4.0}}),
    "Product/4": (lambda: blocks.Product(4), {}),
    "Pulse/2": (lambda: blocks.Pulse([1.0, 2.0], 1.0, [0.3, 0.5], delay=[0.1, -0.2]), {}),
    "Quantizer/3": (lambda: blocks.Quantizer([0.5, 0.3, 2.0], width=3), {"discrete": {"k": (-2, 0, 1)}}),
    "Ramp/2": (lambda: blocks.Ramp([1.0, -2.0], start=[0.5, 1.5], initial=1.0), {}),
    "RateLimiter/3": (lambda: blocks.RateLimiter([2.0, 4.0, 1.0], [-1.0, -2.0, -0.5], td=0.25, width=3), MODES3),
    "Relay/3": (lambda: blocks.Relay([1.0, 0.0, 2.0], [-1.0, 0.0, 0.5], on_value=[1.0, 2.0, 3.0], width=3), ON_OFF),
    "Saturation/3": (lambda: blocks.Saturation([-1.0, 0.0, 0.25], [0.5, 2.0, 3.0], width=3), MODES3),
    "Sensor/2": (lambda: blocks.Sensor(0.1, width=2), {}),
    "Sensor/noisy-2": (lambda: blocks.Sensor(0.1, width=2, noise=0.3), {}),
    "Sign/3": (lambda: blocks.Sign(width=3), {"discrete": {"s": (-1, 0, 1)}}),
    "Sine/2": (lambda: blocks.Sine(amplitude=[1.0, 2.0], omega=3.0, phase=0.5, bias=-1.0), {}),
    "Source/callable": (lambda: blocks.Source(np.cos), {}),
    "Source/list": (lambda: blocks.Source(lambda t: [np.sin(t), 1.0]), {}),
    "Source/broadcast": (lambda: blocks.Source(lambda t: 2.0 * t, width=3), {}),
    "Source/scalar-code": (lambda: blocks.Source(lambda t: 1.0 if t < 2 else 0.0), {}),
    "Source/params": (lambda: blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1}), {}),
    "StateSpace/MIMO": (lambda: blocks.StateSpace([[-1.0, 2.0], [0.0, -3.0]], [[1.0, 0.0], [2.0, 1.0]],
                                                  [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                                                  [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]), {}),
    "StateSpace/static": (lambda: blocks.StateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                                                    [[1.0, -1.0]]), {}),
    "Step/2": (lambda: blocks.Step(time=[1.0, 2.0], initial=0.5, final=[1.0, -1.0]), {}),
    "Sum/3x2": (lambda: blocks.Sum(3, width=2), {}),
    "Sum/signs": (lambda: blocks.Sum([1, -1, -1]), {}),
    "Switch/3": (lambda: blocks.Switch([0.2, -1.0, 3.0], width=3), ON_OFF),
    "TransferFunction/biproper": (lambda: blocks.TransferFunction([1.0, 2.0], [1.0, 1.0]), {}),
    "TransferFunction/static": (lambda: blocks.TransferFunction([3.0], [1.0]), {}),
    "TransferFunction/order-5": (lambda: blocks.TransferFunction(1e4 / (s + 10) ** 5 * (s + 3)), {}),
    "UnitDelay/2": (lambda: blocks.UnitDelay(0.2, initial=[1.0, 2.0], width=2), {}),
    "ZeroOrderHold/3": (lambda: blocks.ZeroOrderHold(0.1, offset=0.05, width=3), {}),
    "engine/TimeSignal": (lambda: TimeSignal(lambda t: [t, 2.0 * t]), {}),
    "engine/ConstantSignal": (lambda: ConstantSignal([1.0, 2.0]), {}),
}
#: Modes drawn for the file cases' event blocks (their discrete states otherwise keep the base value).
FILE_MODES = {"Abs": {"discrete": {"s": (-1, 1)}}, "Sign": {"discrete": {"s": (-1, 0, 1)}},
              "DeadZone": MODES3, "Saturation": MODES3, "RateLimiter": MODES3, "PID": MODES3,
              "MinMax": ON_OFF, "Relay": ON_OFF, "Switch": ON_OFF, "Quantizer": {"discrete": {"k": (-1, 0, 2)}}}
CASES = {**{name: (make, FILE_MODES.get(name, {})) for name, make in BLOCKS.items()}, **MORE}


def test_the_cases_cover_the_library():
    covered = {type(make()).__name__ for make, _ in CASES.values()}
    assert set(blocks.__all__) <= covered


def test_every_library_block_traces():
    """The list of every hook of every case that does not trace, empty."""
    failures = []
    for name, (make, _) in CASES.items():
        trace = trace_block(make())
        failures += [f"{name}: {hook}: {exc}" for hook, exc in trace.failures.items()]
        for hook in trace.hooks():
            assert trace.traced(hook), f"{name}: {hook}"
    assert not failures, "hooks that do not trace:\n" + "\n".join(failures)


def test_the_blocks_of_the_issue_trace_every_hook():
    # Product, LookupTable, Pulse and PID(limits=...) had no compiled form; now each hook has a graph.
    expected = {"Product": ("output",), "LookupTable": ("output",), "Pulse": ("output",),
                "PID": ("output", "deriv", "guards", "on_event", "on_restart")}
    for name, hooks in expected.items():
        block = {"Product": blocks.Product("*/"), "LookupTable": blocks.LookupTable([0, 1, 2], [0, 1, 4]),
                 "Pulse": blocks.Pulse(1.0, 1.0, 0.3, delay=0.1),
                 "PID": blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0))}[name]
        trace = trace_block(block)
        assert trace.hooks() == hooks and not trace.failures, name
    assert set(trace_block(blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0))).on_event) == {"upper", "lower"}


@pytest.mark.parametrize("name", sorted(CASES))
def test_graph_equals_numpy_bit_for_bit(name):
    make, point = CASES[name]
    check_traceable(make(), n_points=6, seed=7, **point)


def test_parameters_are_symbols_and_constructor_arguments_constants():
    # One trace per structure: the bounds and gains are leaves, so other values share it.
    assert trace_block(blocks.Saturation(-1.0, 1.0)) is trace_block(blocks.Saturation(-2.0, 3.0))
    assert trace_block(blocks.TransferFunction([1.0], [1.0, 3.0])) is trace_block(blocks.TransferFunction([2.0], [1.0, 5.0]))
    assert trace_block(blocks.Saturation(-1.0, 1.0)) is not trace_block(blocks.Saturation(-1.0, 1.0, width=2))
    gain = trace_block(blocks.Gain(2.5, width=2))
    assert leaves(gain.outputs["y"]) == {("p", "k", 0), ("u", "u", 0), ("u", "u", 1)}
    # An expression's parameters are symbols too (the numbers 0.5 and 16.1 appear nowhere in the graph).
    source = blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1})
    graph = trace_block(source).outputs["y"]
    assert leaves(graph) == {("t",), ("p", "a", 0), ("p", "w", 0)}
    assert not [n for n in order(graph) if n.op in ("call", "item")]       # traced through, no opaque call
    assert {n.value for n in order(graph) if n.op == "const"} == set()
    check_traceable(source, params={"a": -2.0, "w": 3.0}, n_points=4)
    function = blocks.Function("k*u[0]**2 + c", params={"k": 0.3, "c": -1.0})
    assert leaves(trace_block(function).outputs["y"]) == {("u", "u", 0), ("p", "k", 0), ("p", "c", 0)}
    check_traceable(function, params={"k": 5.0, "c": 0.25}, n_points=4)


def test_blocks_with_slice_attributes_share_one_trace():
    # A slice attribute (PID's state slices, Demux's port slices) is static configuration with a value.
    assert trace_block(blocks.PID(1.0, 0.5, limits=(-1, 1))) is trace_block(blocks.PID(4.0, 2.0, limits=(0, 3)))
    assert trace_block(blocks.Demux((1, 2))) is trace_block(blocks.Demux((1, 2)))


def calls(nodes):
    """The opaque call nodes ``nodes`` depend on."""
    return [n for n in order(nodes) if n.op == "call"]


def test_a_user_function_is_one_opaque_node():
    # Source: one call of the function of t, its values read by item nodes.
    f = trace_block(blocks.Source(lambda t: [np.sin(t), 1.0])).outputs["y"]
    (call,) = calls(f)
    assert [n.op for n in f] == ["item", "item"] and all(n.args == (call,) for n in f)
    assert leaves(f) == {("t",)} and "Source" in call.value.label
    # A scalar-valued function broadcast to the width: one value, read three times.
    f = trace_block(blocks.Source(lambda t: 2.0 * t, width=3)).outputs["y"]
    assert len(calls(f)) == 1 and f[0] is f[1] is f[2]
    # Function: one call on every input element; the with_time argument first.
    f = trace_block(blocks.Function(lambda a, b: a * b, inputs=(2, 2))).outputs["y"]
    (call,) = calls(f)
    assert [a.value for a in call.args] == [("u", "u0", 0), ("u", "u0", 1), ("u", "u1", 0), ("u", "u1", 1)]
    f = trace_block(blocks.Function(lambda t, u: np.cos(t) * u, with_time=True)).outputs["y"]
    assert [a.value for a in calls(f)[0].args] == [("t",), ("u", "u", 0)]
    # An expression traces through: no call.
    assert not calls(trace_block(blocks.Function("u[0]*u[1]", inputs=2)).outputs["y"])


def test_a_table_lookup_is_one_opaque_node_per_element():
    f = trace_block(blocks.LookupTable([0.0, 1.0, 2.0], [0.0, 1.0, 4.0], width=3)).outputs["y"]
    found = calls(f)
    assert len(found) == 3
    for i, call in enumerate(found):     # element i reads its own input and the table (a parameter: symbols)
        assert [a.value for a in call.args] == [("p", "values", k) for k in range(3)] + [("u", "u", i)]
    nd = trace_block(blocks.LookupTable(([0, 1, 2], [0, 10]), [[0, 1], [2, 3], [4, 8]])).outputs["y"]
    assert len(calls(nd)) == 1 and len(calls(nd)[0].args) == 6 + 2
    # The table is a parameter: overridden values are read through the graph as through the method.
    table = blocks.LookupTable([0.0, 1.0, 2.0], [0.0, 1.0, 4.0], width=2)
    check_traceable(table, params={"values": [1.0, -1.0, 0.5]}, n_points=4)


def batch_matches_columns(block):
    """The graph's numpy evaluation broadcasts over a trailing batch axis of the leaves (as the plain
    plan's vectorised recording does): each column equals the single sample, also through opaque calls."""
    from blockflow.compiler.graph import evaluate
    from blockflow.testing.traceable import leaf_values

    rng = np.random.default_rng(3)
    trace = trace_block(block)
    p = block.param_values()
    pts = []
    for _ in range(5):
        x = block.x0.copy()
        x[block.continuous_index()] += rng.normal(size=block.n_continuous)
        pts.append((rng.uniform(0, 3), x, {n: rng.normal(size=port.width) for n, port in block.inputs.items()}))
    nodes = trace.outputs["y"]
    singles = np.array([evaluate(nodes, leaf_values(t, x, u, p)) for t, x, u in pts], dtype=float).T
    batched = {("t",): np.array([t for t, _, _ in pts])}
    for i in range(block.n_states):
        batched["x", i] = np.array([x[i] for _, x, _ in pts])
    for n, port in block.inputs.items():
        for i in range(port.width):
            batched["u", n, i] = np.array([u[n][i] for _, _, u in pts])
    for n, v in p.items():
        for i, value in enumerate(np.asarray(v, dtype=float).reshape(-1)):
            batched["p", n, i] = value
    got = evaluate(nodes, batched)
    np.testing.assert_array_equal(np.array([np.broadcast_to(g, (5,)) for g in got], dtype=float), singles)


@pytest.mark.parametrize("block", [blocks.PID(1.0, 0.5, 0.1, limits=(-1.0, 1.0)),
                                   blocks.LookupTable([0, 1, 2], [0, 1, 4], width=2),
                                   blocks.Pulse(1.0, 1.0, 0.3, delay=0.1), blocks.Source(lambda t: [np.sin(t), t]),
                                   blocks.Function(lambda a, b: a * b, inputs=(2, 2))], ids=repr)
def test_a_graph_evaluated_in_a_batch_matches_column_by_column(block):
    batch_matches_columns(block)


def test_a_scalar_valued_function_evaluated_in_a_batch():
    # np.sin(3 * t) of a batch of times is (B,): one value per column, not B values of one sample.
    batch_matches_columns(blocks.Source(lambda t: np.sin(3 * t)))


def test_a_library_block_broken_on_purpose_is_caught():
    class Casting(blocks.Saturation):
        def output(self, t, x, u, p):
            lo = float(p["lower"])                   # not traceable
            return {"y": np.maximum(u["u"], lo)}

    with pytest.raises(BlockCheckError, match=r"rule 'traceable' broken: 1 hook\(s\) do not trace") as info:
        check_traceable(Casting(-1.0, 1.0))
    assert "Casting" in str(info.value) and "test_traced.py" in str(info.value) and 'float(p["lower"])' in str(info.value)


def test_a_structural_zero_plus_a_negative_zero():
    # A static StateSpace starts from zeros and adds D u; at u = 0, D = -1 gives -0.0, and 0.0 + -0.0 = +0.0.
    block = blocks.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[-1.0]])
    check_traceable(block, u={"u": 0.0}, n_points=0)
