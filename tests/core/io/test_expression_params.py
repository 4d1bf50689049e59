"""Parameters of an expression: ``Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1})``.

The names an expression reads besides ``t`` and the inputs are the block's
own parameters: checked like any other, overridden and swept at simulate
time, compiled with ``backend="numba"``, and written to files.
"""

import json

import numpy as np
import pytest

import blocks
from blockflow import Diagram, ParameterError, load, save, simulate
from blockflow.testing import check_block, eval_output

OMEGAS = np.array([1.0, 2.0, 16.1])
GAINS = np.array([1.0, 2.0, 3.0])


def integrated(source: blocks.Source) -> Diagram:
    """``i' = k n(t)``: the integral of a source, scaled by a Function's parameter."""
    d = Diagram()
    d.add("n", source)
    d.add("f", blocks.Function("k*u[0]", params={"k": 2.0}))
    d.add("i", blocks.Integrator())
    d.connect("n.y", "f.u")
    d.connect("f.y", "i.u")
    return d


def closed_form(k, a, w, t1: float = 5.0):
    """``∫_0^t1 k a sin(w t) dt``."""
    return k * a * (1 - np.cos(w * t1)) / w


def test_the_parameters_are_the_blocks_and_the_values_numpys():
    s = blocks.Source("a*sin(w*t) + b", params={"a": 0.5, "w": 16.1, "b": -1.0})
    assert list(s.params) == ["a", "w", "b"]
    t = np.array([0.0, 0.3, 1.7])
    np.testing.assert_array_equal(eval_output(s, t)["y"][0], 0.5 * np.sin(16.1 * t) - 1.0)
    np.testing.assert_array_equal(eval_output(s, 0.3, params={"a": 2.0})["y"], [2 * np.sin(16.1 * 0.3) - 1.0])
    f = blocks.Function("k*u0[0]*u1[1] + c*t", inputs=(1, 2), with_time=True, params={"k": 3.0, "c": 0.5})
    y = eval_output(f, 2.0, u0=[2.0], u1=[1.0, 4.0])["y"]
    np.testing.assert_array_equal(y, [3.0 * 2.0 * 4.0 + 0.5 * 2.0])
    assert "a=0.5" in repr(s) and "k=3" in repr(f)


def test_check_block_passes_with_its_forms():
    check_block(blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1}))
    check_block(blocks.Function("k*u[0]**2 + c", params={"k": 0.3, "c": 1.0}))
    check_block(blocks.Function("[k*u[0], c*u[1]]", inputs=2, params={"k": 0.3, "c": 1.0}))


@pytest.mark.parametrize("backend", ["python", "numba"])
def test_overridden_and_swept_as_any_parameter(backend):
    d = integrated(blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1}))
    res = simulate(d, (0, 5), rtol=1e-10, atol=1e-12, backend=backend)
    np.testing.assert_allclose(res.state("i")[0, -1], closed_form(2.0, 0.5, 16.1), rtol=1e-7)
    res = simulate(d, (0, 5), rtol=1e-10, atol=1e-12, params={"n.a": 1.0, "f.k": 3.0}, backend=backend)
    np.testing.assert_allclose(res.state("i")[0, -1], closed_form(3.0, 1.0, 16.1), rtol=1e-7)
    res = simulate(d, (0, 5), rtol=1e-10, atol=1e-12, params={"n.w": OMEGAS, "f.k": GAINS}, backend=backend,
                   t_eval=[0.0, 5.0])
    np.testing.assert_allclose(res.state("i")[0, -1], closed_form(GAINS, 0.5, OMEGAS), rtol=1e-7)
    np.testing.assert_array_equal(res.signal("n.y")[0, -1], 0.5 * np.sin(OMEGAS * 5.0))


def test_same_numbers_as_the_library_sine_on_both_backends():
    with_params = integrated(blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1}))
    sine = integrated(blocks.Sine(amplitude=0.5, omega=16.1))
    for backend in ("python", "numba"):
        a = simulate(with_params, (0, 5), rtol=1e-10, atol=1e-12, backend=backend)
        b = simulate(sine, (0, 5), rtol=1e-10, atol=1e-12, backend=backend)
        assert a.nfev == b.nfev and np.array_equal(a.x, b.x), backend


def test_a_file_keeps_them_and_an_edited_value_takes_effect(tmp_path):
    d = integrated(blocks.Source("a*sin(w*t)", params={"a": 0.5, "w": 16.1}))
    save(d, tmp_path / "d.json")
    loaded = load(tmp_path / "d.json")
    assert str(loaded) == str(d)
    a = simulate(d, (0, 5), rtol=1e-10, atol=1e-12)
    b = simulate(loaded, (0, 5), rtol=1e-10, atol=1e-12)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x)
    data = json.loads((tmp_path / "d.json").read_text())
    entry = data["blocks"]["n"] if isinstance(data["blocks"], dict) else data["blocks"][0]
    entry["params"]["w"] = 2.0                      # a user edits the file
    (tmp_path / "e.json").write_text(json.dumps(data))
    edited = load(tmp_path / "e.json")
    assert float(edited.blocks["n"].params["w"].default) == 2.0
    res = simulate(edited, (0, 5), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.state("i")[0, -1], closed_form(2.0, 0.5, 2.0), rtol=1e-7)


@pytest.mark.parametrize("make, match", [
    (lambda: blocks.Source(lambda t: t, params={"a": 1.0}), "read by an expression func"),
    (lambda: blocks.Source("a*t", params={"t": 1.0}), "'t' is taken"),
    (lambda: blocks.Source("a*t", params={"sin": 1.0}), "'sin' is taken"),
    (lambda: blocks.Source("a*t", params={"pi": 1.0}), "'pi' is taken"),
    (lambda: blocks.Function("k*u[0]", params={"u": 1.0}), "'u' is taken"),
    (lambda: blocks.Source("a*t", params={"__a": 1.0}), "not an identifier"),
    (lambda: blocks.Source("a*t", params={"a b": 1.0}), "not an identifier"),
    (lambda: blocks.Source("a*t", params=[("a", 1.0)]), "expected a dict"),
    (lambda: blocks.Source("a*t", params={"a": [1.0, 2.0]}), "'a'"),
    (lambda: blocks.Source("a*t", params={"a": "one"}), "'a'"),
    (lambda: blocks.Source("a*t*b", params={"a": 1.0}), "unknown name 'b'"),
])
def test_refusals_say_what_to_change(make, match):
    with pytest.raises(ParameterError, match=match):
        make()


def test_a_positive_domain_is_not_implied():
    """Any real value is a valid expression parameter; non-finite ones are refused like other parameters."""
    s = blocks.Source("a*t", params={"a": -3.0})
    assert eval_output(s, 2.0)["y"][0] == -6.0
    with pytest.raises(ParameterError):
        blocks.Source("a*t", params={"a": np.nan})
