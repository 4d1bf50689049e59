"""The fused plan (linear blocks folded into matrices) against the plain plan."""


import numpy as np
import pytest

from blockflow import Diagram, compile, simulate
from blockflow.runtime.fused import FusedPlan
from blocks import (
    Constant,
    Demux,
    DotProduct,
    Function,
    Gain,
    Integrator,
    Mux,
    Product,
    Sensor,
    Sine,
    StateSpace,
    Sum,
    TransferFunction,
)
from examples import mrac


def random_diagram(rng, n_blocks):
    """Width-1 blocks wired at random; feedback only from outputs without feedthrough."""
    d = Diagram()
    d.add("src", Sine(omega=rng.uniform(0.5, 3)))
    d.add("const", Constant(rng.normal()))
    forward = ["src.y", "const.y"]       # outputs a later block may read
    stateful = []                        # outputs without feedthrough (safe for feedback)
    pending = []                         # inputs to wire at the end
    makers = [
        lambda: Gain(rng.normal()),
        lambda: Sum("+-"),
        lambda: Sum("++-"),
        lambda: Product("**"),
        lambda: Function(np.tanh),
        lambda: Sensor(rng.uniform(0.1, 2)),
        lambda: Integrator(),
        lambda: TransferFunction([1.0], [1.0, rng.uniform(0.5, 3)]),
        lambda: TransferFunction([rng.normal(), 1.0], [1.0, 2.0, rng.uniform(1, 3)]),
        lambda: TransferFunction([1.0, 2.0], [1.0, 3.0]),          # proper: feedthrough
        lambda: StateSpace([[-1.0, 0.5], [0.0, -2.0]], [[1.0], [1.0]], [[1.0, -1.0]], [[0.3]]),
        lambda: DotProduct(1),
    ]
    for i in range(n_blocks):
        block = makers[rng.integers(len(makers))]()
        name = f"b{i}"
        d.add(name, block)
        for port in block.inputs:
            pending.append((f"{name}.{port}", list(forward)))
        for port, out in block.outputs.items():
            forward.append(f"{name}.{port}")
            if not out.depends_on:
                stateful.append(f"{name}.{port}")
    for dst, earlier in pending:
        choices = earlier + stateful
        d.connect(choices[rng.integers(len(choices))], dst)
    return d


@pytest.mark.parametrize("seed", range(12))
def test_fused_equals_plain_on_random_diagrams(seed):
    rng = np.random.default_rng(seed)
    system = compile(random_diagram(rng, int(rng.integers(3, 25))))
    plain = system.without_fusion()
    assert system.backend(batched=True).name == "fused"
    assert isinstance(system.backend(batched=True).plan, FusedPlan)
    for _ in range(5):
        x = rng.normal(size=system.n_states)
        t = rng.uniform(0, 10)
        np.testing.assert_allclose(system.rhs(t, x), plain.rhs(t, x), rtol=1e-12, atol=1e-12)
        fused_sig, plain_sig = system.signals(t, x), plain.signals(t, x)
        for name in plain_sig:
            np.testing.assert_allclose(fused_sig[name], plain_sig[name], rtol=1e-12, atol=1e-12, err_msg=name)
    xb = rng.normal(size=(system.n_states, 6))
    tb = rng.uniform(0, 10, size=6)
    np.testing.assert_allclose(system.rhs(tb, xb), plain.rhs(tb, xb), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("plant", ["nominal", "truth"])
def test_fused_equals_plain_on_mrac(plant):
    tf = mrac.NOMINAL_PLANT if plant == "nominal" else mrac.TRUTH_PLANT
    system = compile(mrac.rohrs_diagram(tf))
    plain = system.without_fusion()
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(scale=3, size=system.n_states)
        t = rng.uniform(0, 100)
        np.testing.assert_allclose(system.rhs(t, x), plain.rhs(t, x), rtol=1e-13, atol=1e-13)
    res = simulate(system, (0, 20), t_eval=[20.0], rtol=1e-9, atol=1e-11)
    ref = simulate(plain, (0, 20), t_eval=[20.0], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-8, atol=1e-9)


def test_parameter_overrides_reach_the_fused_matrices():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Gain(2.0))
    d.add("lag", Sensor(0.5))
    d.connect("c.y", "g.u")
    d.connect("g.y", "lag.u")
    system = compile(d)
    x = np.array([0.25])
    np.testing.assert_allclose(system.rhs(0.0, x), [(2.0 - 0.25) / 0.5])
    changed = system.with_params({"g.k": 5.0, "lag.tau": 2.0, "c.value": 3.0})
    np.testing.assert_allclose(changed.rhs(0.0, x), [(15.0 - 0.25) / 2.0])
    # A batch of gains cannot be one matrix: those blocks are evaluated as calls.
    batched = system.with_params({"g.k": np.array([1.0, 2.0, 3.0])})
    np.testing.assert_allclose(batched.rhs(0.0, np.full((1, 3), 0.25)), [[1.5, 3.5, 5.5]])


def test_mux_demux_and_mimo_in_segments():
    d = Diagram()
    d.add("a", Sine(omega=1.0))
    d.add("b", Constant(2.0))
    d.add("mux", Mux(2))
    d.add("ss", StateSpace(-np.eye(2), np.eye(2), [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], np.ones((3, 2))))
    d.add("demux", Demux((1, 2)))
    d.add("g", Gain(np.array([[1.0, -1.0]])))
    d.add("int", Integrator())
    d.add("prod", Product("**"))
    for src, dst in [("a.y", "mux.u0"), ("b.y", "mux.u1"), ("mux.y", "ss.u"), ("ss.y", "demux.u"),
                     ("demux.y1", "g.u"), ("g.y", "prod.u0"), ("demux.y0", "prod.u1"), ("prod.y", "int.u")]:
        d.connect(src, dst)
    system = compile(d)
    plain = system.without_fusion()
    x = np.array([0.3, -0.2, 0.7])
    np.testing.assert_allclose(system.rhs(0.4, x), plain.rhs(0.4, x), rtol=1e-14)
    np.testing.assert_allclose(system.signals(0.4, x)["demux.y1"], plain.signals(0.4, x)["demux.y1"])


@pytest.mark.parametrize("seed", range(8))
def test_the_fused_path_equals_plain(seed):
    rng = np.random.default_rng(100 + seed)
    system = compile(random_diagram(rng, int(rng.integers(3, 25))))
    plain = system.without_fusion()
    fused = system.with_backend("fused")
    for _ in range(5):
        x = rng.normal(size=system.n_states)
        t = float(rng.uniform(0, 10))
        np.testing.assert_allclose(fused.rhs(t, x), plain.rhs(t, x), rtol=1e-12, atol=1e-12)


def test_large_diagrams_keep_the_sparse_plan():
    d = Diagram()
    d.add("step", Constant(1.0))
    previous = "step.y"
    for i in range(300):
        d.add(f"lag{i}", Sensor(1.0))
        d.connect(previous, f"lag{i}.u")
        previous = f"lag{i}.y"
    system = compile(d)
    assert system.backend(batched=False).name == "fused" and isinstance(system.backend(False).plan, FusedPlan)
    # Linear throughout: one constant Jacobian, exact (x' = (u - x)/1 along the chain).
    jac = system.linear_jacobian().toarray()
    np.testing.assert_array_equal(np.diag(jac), -1.0)
    np.testing.assert_array_equal(np.diag(jac, -1), 1.0)
    assert np.count_nonzero(jac) == 300 + 299
    x = np.linspace(0, 1, 300)
    np.testing.assert_allclose(system.rhs(0.0, x), system.without_fusion().rhs(0.0, x), rtol=1e-14)
