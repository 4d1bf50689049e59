"""linearize: LTI interconnections against python-control, names, cut semantics, nonlinear Jacobians."""

import control as ct
import numpy as np
import pytest

from blockflow import BlockflowError, Diagram, ParameterError, UnconnectedInputError, WiringError, linearize
from blocks import Constant, Function, Gain, Integrator, Product, StateSpace, Step, Sum, TransferFunction
from examples import mrac, rohrs_linear_analysis


def random_ss(rng, n, m=1, p=1, feedthrough=False, scale=1.0):
    """A random stable state-space system; ``scale`` spreads the magnitudes of the entries."""
    A = rng.normal(size=(n, n)) - 3.0 * n * np.eye(n)
    S = np.diag(scale ** rng.uniform(-1, 1, size=n))
    A = S @ A @ np.linalg.inv(S)
    B = rng.normal(size=(n, m)) * scale ** rng.uniform(-1, 1)
    C = rng.normal(size=(p, n)) * scale ** rng.uniform(-1, 1)
    D = rng.normal(size=(p, m)) if feedthrough else np.zeros((p, m))
    return ct.ss(A, B, C, D)


def assert_same_system(lin, ref, rtol=1e-9):
    for name in "ABCD":
        got, want = getattr(lin, name), getattr(ref, name)
        assert got.shape == want.shape, name
        np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * max(1.0, np.abs(want).max()), err_msg=name)


def loop_diagram(c, p, k):
    d = Diagram()
    d.add("step", Step())
    d.add("error", Sum("+-"))
    d.add("controller", StateSpace(c))
    d.add("plant", StateSpace(p))
    d.add("feedback", Gain(k))
    for src, dst in [("step.y", "error.u0"), ("error.y", "controller.u"), ("controller.y", "plant.u"),
                     ("plant.y", "feedback.u"), ("feedback.y", "error.u1")]:
        d.connect(src, dst)
    return d


@pytest.mark.parametrize("seed", range(5))
def test_series_equals_control(seed):
    rng = np.random.default_rng(seed)
    g1 = random_ss(rng, int(rng.integers(1, 4)), feedthrough=bool(seed % 2))
    g2 = random_ss(rng, int(rng.integers(1, 4)))
    d = Diagram()
    d.add("src", Constant(1.0))
    d.add("g1", StateSpace(g1))
    d.add("g2", StateSpace(g2))
    d.connect("src.y", "g1.u")
    d.connect("g1.y", "g2.u")
    x = rng.normal(size=g1.nstates + g2.nstates)       # linear: the operating point does not matter
    lin = linearize(d, x=x, inputs=["g1.u"], outputs=["g2.y"])
    assert_same_system(lin, ct.series(g1, g2))


@pytest.mark.parametrize("seed", range(5))
def test_feedback_equals_control(seed):
    rng = np.random.default_rng(100 + seed)
    c = random_ss(rng, int(rng.integers(1, 3)), feedthrough=True)
    p = random_ss(rng, int(rng.integers(1, 4)))
    k = rng.uniform(0.2, 1.5)
    lin = linearize(loop_diagram(c, p, k), inputs=["error.u0"], outputs=["plant.y"])
    ref = ct.feedback(ct.series(c, p), k)
    assert_same_system(lin, ref)
    np.testing.assert_allclose(np.sort_complex(lin.poles()), np.sort_complex(ref.poles()), rtol=1e-8)


def test_transfer_functions_agree_in_frequency():
    g1, g2, k = ct.tf([1.0, 2.0], [1.0, 3.0]), ct.tf([2.0], [1.0, 1.0, 4.0]), 0.7
    d = Diagram()
    d.add("step", Step())
    d.add("error", Sum("+-"))
    d.add("controller", TransferFunction(g1))
    d.add("plant", TransferFunction(g2))
    d.add("feedback", Gain(k))
    for src, dst in [("step.y", "error.u0"), ("error.y", "controller.u"), ("controller.y", "plant.u"),
                     ("plant.y", "feedback.u"), ("feedback.y", "error.u1")]:
        d.connect(src, dst)
    lin = linearize(d, inputs=["error.u0"], outputs=["plant.y"])
    closed = ct.feedback(ct.series(g1, g2), k)
    for s in (0.3j, 1.0 + 2.0j, 5.0j, 0.0):
        np.testing.assert_allclose(lin(s), closed(s), rtol=1e-10)
    # The loop transfer function: cut inside the loop at the plant input, read the controller output.
    open_loop = linearize(d, inputs=["plant.u"], outputs=["controller.y"])
    for s in (0.3j, 2.0j):
        np.testing.assert_allclose(open_loop(s), -(g1 * g2 * k)(s), rtol=1e-10)


@pytest.mark.parametrize("seed", range(6))
def test_badly_scaled_mimo_system_is_exact(seed):
    # Entries spread over eight decades; far from the operating point 0 the rounding of F's
    # large terms limits any difference quotient, so each row is compared at the scale of that
    # row of the Jacobian (the gradient of one equation).
    rng = np.random.default_rng(200 + seed)
    sys = random_ss(rng, 4, m=2, p=3, feedthrough=True, scale=1e4)
    d = Diagram()
    d.add("plant", StateSpace(sys))
    at_rest = linearize(d, inputs=["plant.u"], outputs=["plant.y"])
    for name in "ABCD":
        np.testing.assert_allclose(getattr(at_rest, name), getattr(sys, name), rtol=1e-12, atol=0, err_msg=name)
    lin = linearize(d, x=rng.normal(size=4) * 1e3, u={"plant.u": [1e3, -2e3]}, inputs=["plant.u"],
                    outputs=["plant.y"])
    for got, want in ((np.hstack([lin.A, lin.B]), np.hstack([sys.A, sys.B])),
                      (np.hstack([lin.C, lin.D]), np.hstack([sys.C, sys.D]))):
        scale = np.abs(want).max(axis=1, keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-9 * scale + 1e-9 * np.abs(want))
    assert lin.input_labels == ["plant.u[0]", "plant.u[1]"]
    assert lin.output_labels == ["plant.y[0]", "plant.y[1]", "plant.y[2]"]


def test_nonlinear_accuracy_across_scales():
    for func, slope, u0 in [(np.sin, np.cos, 0.7), (np.exp, np.exp, 3.0), (np.sqrt, lambda u: 0.5 / np.sqrt(u), 1e-4),
                            (np.tanh, lambda u: 1 - np.tanh(u) ** 2, 1e-3), (lambda u: np.sin(100 * u),
                                                                             lambda u: 100 * np.cos(100 * u), 0.3)]:
        d = Diagram()
        d.add("src", Constant(u0))
        d.add("f", Function(func))
        d.connect("src.y", "f.u")
        lin = linearize(d, inputs=["f.u"], outputs=["f.y"])
        np.testing.assert_allclose(lin.D, [[slope(u0)]], rtol=1e-9)


def test_names_follow_the_diagram():
    c, p = ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.5]]), ct.ss([[-2.0, 1.0], [0.0, -3.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0)
    d = loop_diagram(c, p, 0.5)
    lin = linearize(d, inputs=["error.u0"], outputs=["plant.y", "feedback.y", "plant.x[1]", "controller"])
    assert lin.state_labels == ["controller.x[0]", "plant.x[0]", "plant.x[1]"]
    assert lin.input_labels == ["error.u0"]
    assert lin.output_labels == ["plant.y", "feedback.y", "plant.x[1]", "controller.x[0]"]
    np.testing.assert_allclose(lin.C[2:], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    sub = lin["feedback.y", "error.u0"]
    assert sub.output_labels == ["feedback.y"] and sub.input_labels == ["error.u0"]
    np.testing.assert_allclose(sub.C, lin.C[1:2])
    plain = lin.plain()
    assert plain.input_labels == ["error_u0"] and plain.state_labels == lin.state_labels
    assert ct.tf(plain).num[0][0].size > 0          # python-control's conversions work on plain()
    mag, _, _ = ct.frequency_response(lin, [1.0])   # and frequency responses (Bode plots) on lin itself
    assert np.isfinite(mag).all()


def test_wire_is_cut_and_operating_value_is_what_it_carried():
    d = Diagram()
    d.add("src", Constant(3.0))
    d.add("square", Function(lambda u: u**2))
    d.add("int", Integrator())
    d.connect("src.y", "square.u")
    d.connect("square.y", "int.u")
    lin = linearize(d, inputs=["square.u"], outputs=["square.y"])
    np.testing.assert_allclose(lin.D, [[6.0]], rtol=1e-10)     # d(u^2)/du at u = 3, the wire's value
    np.testing.assert_allclose(lin.B, [[6.0]], rtol=1e-10)
    lin = linearize(d, u={"square.u": 1.0}, inputs=["square.u"], outputs=["square.y"])
    np.testing.assert_allclose(lin.D, [[2.0]], rtol=1e-10)
    assert d.wires == [("src.y", "square.u"), ("square.y", "int.u")]     # the diagram is not changed


def test_nonlinear_jacobian():
    # Pendulum: th'' = -sin(th) - 0.3 th' + u*th, states [th, w] as two integrators.
    d = Diagram()
    d.add("th", Integrator(initial=0.7))
    d.add("w", Integrator(initial=-0.2))
    d.add("sin", Function(lambda th, w, u: -np.sin(th) - 0.3 * w + u * th, inputs=(1, 1, 1)))
    d.add("u", Constant(0.4))
    for src, dst in [("w.y", "th.u"), ("th.y", "sin.u0"), ("w.y", "sin.u1"), ("u.y", "sin.u2"),
                     ("sin.y", "w.u")]:
        d.connect(src, dst)
    lin = linearize(d, inputs=["sin.u2"], outputs=["sin.y"])
    th = 0.7
    np.testing.assert_allclose(lin.A, [[0.0, 1.0], [-np.cos(th) + 0.4, -0.3]], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lin.B, [[0.0], [th]], atol=1e-10)
    np.testing.assert_allclose(lin.D, [[th]], atol=1e-10)


def test_product_of_states():
    # x1' = x1 * x2, x2' = -x2 (Product block): A = [[x2, x1], [0, -1]]
    d = Diagram()
    d.add("x1", Integrator(initial=2.0))
    d.add("x2", Integrator(initial=-3.0))
    d.add("prod", Product())
    d.add("neg", Gain(-1.0))
    for src, dst in [("x1.y", "prod.u0"), ("x2.y", "prod.u1"), ("prod.y", "x1.u"), ("x2.y", "neg.u"),
                     ("neg.y", "x2.u")]:
        d.connect(src, dst)
    lin = linearize(d, x=[1.5, 0.5], inputs=[], outputs=["x1", "x2"])
    np.testing.assert_allclose(lin.A, [[0.5, 1.5], [0.0, -1.0]], rtol=1e-10, atol=1e-12)
    assert lin.B.shape == (2, 0) and lin.output_labels == ["x1.x[0]", "x2.x[0]"]


def test_exposed_inputs_and_unwired_ports():
    loop = Diagram()
    loop.add("plant", TransferFunction([2.0], [1.0, 1.0]))
    loop.add("gain", Gain(3.0))
    loop.add("sum", Sum("++"))
    loop.connect("gain.y", "sum.u1")
    loop.connect("sum.y", "plant.u")
    loop.expose_input("r", "sum.u0")
    loop.expose_input("d", "gain.u")
    loop.expose_output("y", "plant.y")
    lin = linearize(loop)                      # defaults: the exposed inputs and outputs
    assert lin.input_labels == ["r", "d"] and lin.output_labels == ["y"]
    np.testing.assert_allclose(lin.B, [[2.0, 6.0]])
    only_r = linearize(loop, inputs=["r"], u={"d": 5.0})
    np.testing.assert_allclose(only_r.B, [[2.0]])
    plant = Diagram()
    plant.add("p", TransferFunction([1.0], [1.0, 2.0]))
    np.testing.assert_allclose(linearize(plant, inputs=["p.u"], outputs=["p.y"]).A, [[-2.0]])
    with pytest.raises(UnconnectedInputError, match="'p.u'"):
        linearize(plant, inputs=[], outputs=["p.y"])


def test_subsystem_ports_and_plant_swap():
    d = mrac.rohrs_diagram(mrac.NOMINAL_PLANT)
    frozen = {"feedback_loop.parameter_estimates.gamma": 0.0}
    options = dict(inputs=["feedback_loop.r"], outputs=["feedback_loop.yp"], params=frozen)
    theta = {"feedback_loop.parameter_estimates": [1.5, -1.0]}
    lin5 = linearize(d, x=theta, **options)
    assert lin5.nstates == 5 and lin5.output_labels == ["feedback_loop.yp"]
    # u = θr r + θy yp around the plant 2/(s+1): closed loop 3/(s+3), the ideal match.
    np.testing.assert_allclose(lin5(1j), 3 / (1j + 3), rtol=1e-9)
    d.replace("feedback_loop.plant_model", TransferFunction(mrac.TRUTH_PLANT))
    for theta_y in (-1.0, -10.0, -17.5):
        lin7 = linearize(d, x={"feedback_loop.parameter_estimates": [1.5, theta_y]}, **options)
        assert lin7.nstates == 7
        assert lin7.state_labels[-3:] == [f"feedback_loop.plant_model.x[{i}]" for i in range(3)]
        ref = ct.feedback(mrac.TRUTH_PLANT, theta_y, sign=1) * 1.5
        np.testing.assert_allclose(lin7(2j), ref(2j), rtol=1e-8)
        extra = [0.0, 0.0, -3.0, -200.0]       # frozen θ, the reference model, the sensor
        want = np.sort_complex(np.concatenate([ref.poles(), extra]))
        np.testing.assert_allclose(np.sort_complex(lin7.poles()), want, atol=1e-7)
    leaf = linearize(d, x=theta, inputs=["feedback_loop.regressor.u0"], outputs=["feedback_loop.control.y"],
                     params=frozen)
    np.testing.assert_allclose(leaf.D, [[1.5]], rtol=1e-10)      # control.y = θr r + θy yp


def test_errors_name_the_port():
    d = loop_diagram(ct.ss([[-1.0]], [[1.0]], [[1.0]], 0), ct.ss([[-2.0]], [[1.0]], [[1.0]], 0), 1.0)
    with pytest.raises(WiringError, match=r"'plant' has no input 'v'; its inputs are \['u'\]"):
        linearize(d, inputs=["plant.v"], outputs=["plant.y"])
    with pytest.raises(WiringError, match=r"'plant' has no input 'y'.*outputs go in outputs="):
        linearize(d, inputs=["plant.y"], outputs=["plant.y"])
    with pytest.raises(WiringError, match=r"no block 'plnt'"):
        linearize(d, inputs=["plnt.u"], outputs=["plant.y"])
    with pytest.raises(WiringError, match=r"output 'plant.z'"):
        linearize(d, inputs=["plant.u"], outputs=["plant.z"])
    with pytest.raises(WiringError, match=r"no input 'r'"):
        linearize(d, inputs=["r"], outputs=["plant.y"])
    with pytest.raises(ParameterError, match=r"u names \['gain.u'\]"):
        linearize(d, inputs=["plant.u"], outputs=["plant.y"], u={"gain.u": 1.0})
    with pytest.raises(ParameterError, match="distinct"):
        linearize(d, inputs=["plant.u", "plant.u"], outputs=["plant.y"])
    with pytest.raises(BlockflowError, match="expected a Diagram"):
        linearize(StateSpace([[-1.0]], [[1.0]], [[1.0]]))
    with pytest.raises(ParameterError, match="step"):
        linearize(d, inputs=["plant.u"], outputs=["plant.y"], step=0.0)


def test_rohrs_example_finds_the_routh_hurwitz_limit():
    d = mrac.rohrs_diagram(mrac.TRUTH_PLANT)
    routh = (229.0 - 31.0 * 259.0) / 458.0       # s^3 + 31 s^2 + 259 s + 229 - 458 θy: stable iff 31 * 259 > 229 - 458 θy
    assert abs(rohrs_linear_analysis.critical_theta_y(d) - routh) < 1e-5
    gm, _, _ = rohrs_linear_analysis.loop_margins(d, -1.0)
    np.testing.assert_allclose(gm, routh / -1.0, rtol=1e-6)   # the gain margin shrinks as 1/|θy|
    assert np.isnan(rohrs_linear_analysis.critical_theta_y(mrac.rohrs_diagram(mrac.NOMINAL_PLANT)))   # never, nominally


def test_a_domain_edge_keeps_the_small_step():
    # sqrt(u) near u = 0.02: the larger trial steps leave the domain (NaN or a raising block).
    class Root(Function):
        pass

    d = Diagram()
    d.add("src", Constant(0.02))
    d.add("root", Function(np.sqrt))
    d.connect("src.y", "root.u")
    lin = linearize(d, inputs=["root.u"], outputs=["root.y"])
    np.testing.assert_allclose(lin.D, [[0.5 / np.sqrt(0.02)]], rtol=1e-9)

    def strict_sqrt(u):
        if np.any(u < 0):
            raise ValueError("negative")
        return np.sqrt(u)

    d.replace("root", Function(strict_sqrt))
    lin = linearize(d, inputs=["root.u"], outputs=["root.y"])
    np.testing.assert_allclose(lin.D, [[0.5 / np.sqrt(0.02)]], rtol=1e-9)
