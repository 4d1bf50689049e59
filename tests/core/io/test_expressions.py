"""blockflow's small expression language: values against numpy, the batch axis, what is refused."""

import pickle

import numpy as np
import pytest

import blocks
from blockflow import Diagram, Expression, FileFormatError, ParameterError, expression, simulate
from blockflow.io.expressions import FUNCTIONS, MAX_DEPTH

T = np.array([0.0, 0.3, 1.7, -2.5, 10.0])
U = np.array([[0.5, -1.5, 2.0, 0.0, 3.25], [1.0, 2.0, -0.5, 4.0, -1.0]])


@pytest.mark.parametrize("text, reference", [
    ("0.5*sin(16.1*t)", lambda t: 0.5 * np.sin(16.1 * t)),
    ("sin(3*t)", lambda t: np.sin(3 * t)),
    ("1 + 2*t - t**2/3", lambda t: 1 + 2 * t - t**2 / 3),
    ("-t + +t % 0.7 - t // 2", lambda t: -t + t % 0.7 - t // 2),
    ("where(t < 1, 0.0, exp(-t))", lambda t: np.where(t < 1, 0.0, np.exp(-t))),
    ("clip(t, -1, 2.5)", lambda t: np.clip(t, -1, 2.5)),
    ("minimum(t, 1) + maximum(t, 0) + abs(t) * sign(t)", lambda t: np.minimum(t, 1) + np.maximum(t, 0)
     + np.abs(t) * np.sign(t)),
    ("sqrt(abs(t)) + arctan2(t, 2) + hypot(t, 1) + cos(pi*t) + e", lambda t: np.sqrt(np.abs(t))
     + np.arctan2(t, 2) + np.hypot(t, 1) + np.cos(np.pi * t) + np.e),
    ("(0 <= t) * (t < 2)", lambda t: (0 <= t) * (t < 2)),
    ("0 <= t < 2", lambda t: np.logical_and(0 <= t, t < 2)),
    ("t == 0.3", lambda t: t == 0.3),
    ("logical_or(t > 5, logical_not(t != 0))", lambda t: np.logical_or(t > 5, np.logical_not(t != 0))),
])
def test_values_are_numpys_bit_for_bit(text, reference):
    f = expression(text)
    assert f.text == text
    for t in [*T, T]:                               # a float time, and a batch of times
        got, want = f(t), reference(t)
        assert np.shape(got) == np.shape(want)
        assert np.array_equal(got, want)


def test_inputs_index_and_broadcast_over_the_batch_axis():
    f = expression("u0[0]*u1[1] - 2*u1[0]", ("u0", "u1"))
    a, b = U[:, :3], U[:, 2:]                       # (2, 3) each: width 2, batch 3
    assert np.array_equal(f(a, b), a[0] * b[1] - 2 * b[0])
    assert np.array_equal(f(a[:, 0], b[:, 0]), a[0, 0] * b[1, 0] - 2 * b[0, 0])
    whole = expression("2*u + 1", ("u",))
    assert np.array_equal(whole(U), 2 * U + 1)
    vector = expression("[u[1], -u[0]]", ("u",))
    assert vector.is_vector and np.array_equal(np.asarray(vector(U)), np.stack([U[1], -U[0]]))


def test_every_function_of_the_whitelist_is_numpys():
    for name, (func, n) in FUNCTIONS.items():
        args = [np.array([0.25, 0.5]), np.array([0.75, 0.1]), np.array([0.6, 0.9])][:n]
        f = expression(f"{name}({', '.join(f'u{i}' for i in range(n))})", [f"u{i}" for i in range(n)])
        assert np.array_equal(f(*args), func(*args)), name


def test_numbers_are_floats_so_powers_never_build_big_integers():
    assert expression("2**3")(0.0) == 8.0 and isinstance(expression("7//2")(0.0), float)
    with pytest.raises(OverflowError):              # a float overflow at once, not a 10**10**8-digit integer
        expression("9**9**9**9")(0.0)


def test_equality_hash_repr_and_pickle_by_text():
    f = expression("sin(t)")
    assert f == Expression("sin(t)") and f != expression("cos(t)") and hash(f) == hash(Expression("sin(t)"))
    assert repr(f) == "expression('sin(t)')" and str(f) == "sin(t)"
    g = pickle.loads(pickle.dumps(f))
    assert g == f and g(1.0) == np.sin(1.0)


def test_wrong_number_of_arguments_is_a_type_error():
    with pytest.raises(TypeError, match=r"takes 1 argument\(s\) \(t\), got 2"):
        expression("t")(1.0, 2.0)


@pytest.mark.parametrize("text, match", [
    ("__import__('os')", r"'__import__' is not a name of the language"),
    ("np.sin(t)", r"attribute access is not part of the language"),
    ("t.real", r"'t.real' at column 1: attribute access"),
    ("sin.__globals__", r"attribute access"),
    ("lambda t: t", r"a lambda is code"),
    ("[x for x in (1, 2)]", r"comprehensions are not part of the language"),
    ("t and 1", r"'and'/'or' are not part of the language"),
    ("1 if t else 0", r"use where\(c, a, b\)"),
    ("x + 1", r"unknown name 'x'"),
    ("open('f')", r"'open' is not a function of the language"),
    ("sin(t, 2)", r"sin takes 1 argument, got 2"),
    ("sin(x=t)", r"keyword arguments"),
    ("sin(*t)", r"starred arguments"),
    ("'text'", r"only numbers are allowed as constants, got a str"),
    ("True + t", r"only numbers are allowed as constants, got a bool"),
    ("u[t]", r"only an input may be indexed|an index must be a constant integer"),
    ("t[0]", r"only an input may be indexed"),
    ("sin", r"'sin' is a function: call it"),
    ("not t", r"use logical_not"),
    ("t @ t", r"the operator MatMult"),
    ("t := 1", r"not an expression|':=' is not part of the language"),
    ("t +", r"not an expression \(invalid syntax"),
    ("{1: t}", r"dicts are not part of the language"),
])
def test_refusals_name_the_piece(text, match):
    with pytest.raises(FileFormatError, match=match) as info:
        expression(text, ("t", "u") if "u[" in text else ("t",))
    assert text.split("(")[0][:3] in str(info.value)


def test_depth_and_length_limits():
    with pytest.raises(FileFormatError, match=f"nested deeper than {MAX_DEPTH} levels"):
        expression("-" * (MAX_DEPTH + 5) + "t")
    with pytest.raises(FileFormatError, match="not an expression|nested deeper"):
        expression("(" * 2000 + "t" + ")" * 2000)
    with pytest.raises(FileFormatError, match="longer than"):
        expression("t+" * 6000 + "t")


def test_source_and_function_accept_strings():
    src = blocks.Source("0.5*sin(16.1*t)")
    assert isinstance(src.func, Expression) and src.func.args == ("t",)
    assert "y = 0.5*sin(16.1*t)" in repr(src)
    fn = blocks.Function("u0[0]*u1[0] + t", inputs=(1, 1), with_time=True)
    assert fn.func.args == ("t", "u0", "u1") and fn.outputs["y"].width == 1
    two = blocks.Function("[u[1], -u[0]]", inputs=2)
    assert two.outputs["y"].width == 2
    with pytest.raises(ParameterError, match=r"Source parameter 'func': expression 'sin\(u\)'.*unknown name 'u'") as info:
        blocks.Source("sin(u)")
    assert (info.value.name, info.value.value, info.value.block) == ("func", "sin(u)", "Source")
    with pytest.raises(ParameterError, match=r"Function parameter 'func': .*unknown name 'u'; the language has "
                                             r"numbers, the names u0, u1"):
        blocks.Function("u[0]", inputs=(1, 1))


def test_a_string_source_simulates_as_the_lambda_does():
    def run(source):
        d = Diagram()
        d.add("r", source)
        d.add("f", blocks.Function("u[0]**2", inputs=1))
        d.add("i", blocks.Integrator())
        d.connect("r.y", "f.u")
        d.connect("f.y", "i.u")
        return simulate(d, (0, 3), rtol=1e-9, atol=1e-12)

    a = run(blocks.Source("0.5*sin(16.1*t)"))
    b = run(blocks.Source(lambda t: 0.5 * np.sin(16.1 * t)))
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and a.nfev == b.nfev


def test_expressions_run_compiled_as_the_functions_they_stand_for():
    pytest.importorskip("numba")

    def run(source, function, vector, elementwise):
        d = Diagram()
        d.add("r", source)
        d.add("f", function)
        d.add("i", blocks.Integrator())
        d.add("v", vector)
        d.add("g", elementwise)
        d.add("j", blocks.Integrator(width=2))
        d.connect("r.y", "f.u")
        d.connect("f.y", "i.u")
        d.connect("v.y", "g.u")
        d.connect("g.y", "j.u")
        return simulate(d, (0, 3), rtol=1e-9, atol=1e-12, backend="numba")    # raises if it cannot compile

    a = run(blocks.Source("0.5*sin(16.1*t) + clip(t, 0, 1)"), blocks.Function("where(u[0] > 0, u[0]*u[0], -u[0])"),
            blocks.Source("[sin(t), 2*t]"), blocks.Function("u*u + 1", inputs=2))
    b = run(blocks.Source(lambda t: 0.5 * np.sin(16.1 * t) + min(max(t, 0.0), 1.0)),
            blocks.Function(lambda u: u[0] * u[0] if u[0] > 0 else -u[0]),
            blocks.Source(lambda t: [np.sin(t), 2 * t]), blocks.Function(lambda u: u * u + 1, inputs=2))
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x) and a.nfev == b.nfev
