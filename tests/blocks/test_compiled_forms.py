"""The forms library blocks give the compiled backend: compiled_form (Source, Function) and
diffusion_form (Noise, Sensor), checked against the blocks' own output and diffusion, and run."""

import numpy as np
import pytest

from blockflow import Diagram, ScalarForm, simulate
from blockflow.testing import BlockCheckError, check_block
from blocks import Function, Integrator, Noise, Sensor, Source

FORM_RULES = ("compiled_form", "diffusion_form")


@pytest.mark.parametrize("block", [
    Source(lambda t: np.sin(3 * t)),
    Source(lambda t: 2.0, width=3),                       # a scalar broadcast to the width
    Source(lambda t: np.array([np.sin(t), np.cos(t)])),
    Function(lambda u: u[0] * u[1], inputs=2),
    Function(lambda t, u: t * u, inputs=2, with_time=True),
    Function(lambda u0, u1: u0 - u1, inputs=(2, 2)),
    Noise(0.5, 2.0, width=2),
    Sensor(0.1, width=2, noise=0.3),
], ids=lambda b: repr(b)[:40])
def test_library_forms_give_the_blocks_own_numbers(block):
    check_block(block, rules=FORM_RULES)


def test_a_wrong_diffusion_form_is_caught():
    s = Sensor(0.1, noise=0.3)
    s.diffusion_form = lambda p: ["2 * {p[noise]}"]
    with pytest.raises(BlockCheckError, match=r"diffusion_form.*\[0\.3\].*\[0\.6\]"):
        check_block(s, rules=FORM_RULES)


def test_a_wrong_compiled_form_is_caught():
    f = Function(lambda u: 2 * u, inputs=2)
    f.compiled_form = lambda p: ScalarForm(outputs={"y": ["_element({f}(np.array([{u[0]}, {u[1]}])), 1)", "0.0"]},
                                           names={"f": f.func})
    with pytest.raises(BlockCheckError, match="rule 'compiled_form' broken"):
        check_block(f, rules=FORM_RULES)


def test_nan_on_both_sides_agrees_and_on_one_side_is_caught():
    # check_block draws random inputs: sqrt of a negative one is NaN in output() and in the form alike
    with np.errstate(invalid="ignore"):
        check_block(Function(lambda u: np.sqrt(u)), rules=FORM_RULES)
        check_block(Function("sqrt(u[0])"), rules=FORM_RULES)
        f = Function(lambda u: np.sqrt(np.abs(u)))
        f.compiled_form = lambda p: ScalarForm(outputs={"y": ["np.sqrt({u[0]})"]})
        with pytest.raises(BlockCheckError, match=r"rule 'compiled_form' broken.*nan"):
            check_block(f, rules=FORM_RULES, u={"u": -1.0})


def test_a_sensor_without_noise_has_no_diffusion_form():
    assert Sensor(0.1).diffusion_form({"tau": np.array(0.1)}) is None


def test_function_and_source_run_compiled_as_in_python():
    pytest.importorskip("numba")
    d = Diagram()
    d.add("r", Source(lambda t: np.array([np.sin(t), 0.5 * t])))
    d.add("f", Function(lambda u: np.array([u[0] * u[1], u[0] + u[1]]), inputs=2))
    d.add("i", Integrator(width=2))
    d.connect("r.y", "f.u")
    d.connect("f.y", "i.u")
    t = np.linspace(0, 2, 21)
    python = simulate(d, (0, 2), t_eval=t, rtol=1e-10, atol=1e-12)
    numba = simulate(d, (0, 2), t_eval=t, rtol=1e-10, atol=1e-12, backend="numba")
    np.testing.assert_allclose(numba.x, python.x, rtol=1e-9, atol=1e-12)
    # x1 = ∫ sin t + t/2 = 1 - cos t + t²/4
    np.testing.assert_allclose(numba.x[1], 1 - np.cos(t) + t**2 / 4, rtol=1e-8, atol=1e-10)
