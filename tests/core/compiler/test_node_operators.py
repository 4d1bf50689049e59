"""A graph node's operators: a node without its traced array (an object array's element) still traces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blockflow.compiler.graph import NotTraceable, apply, const, evaluate, power, sym

X, Y = sym("x", 0), sym("x", 1)


def test_operators_build_the_ops():
    assert (X + Y) is apply("add", X, Y) and (2.0 + X) is apply("add", 2.0, X)
    assert (X - 1) is apply("subtract", X, 1.0) and (1 - X) is apply("subtract", 1.0, X)
    assert (X * Y) is apply("multiply", X, Y) and (X / Y) is apply("divide", X, Y)
    assert (X // Y) is apply("floor_divide", X, Y) and (X % 2) is apply("remainder", X, 2.0)
    assert (-X) is apply("negative", X) and (+X) is X and abs(X) is apply("absolute", X)
    assert (X < Y) is apply("less", X, Y) and (X >= 0) is apply("greater_equal", X, 0.0)
    assert ((X < 1) & (Y > 1)) is apply("logical_and", apply("less", X, 1.0), apply("greater", Y, 1.0))
    assert (~(X < 1)) is apply("logical_not", apply("less", X, 1.0))
    assert math.floor(X) is apply("floor", X) and round(X) is apply("rint", X)


def test_power_follows_numpys_fast_paths():
    assert X ** 2 is apply("square", X) and X ** 0.5 is apply("sqrt", X) and X ** -1 is apply("reciprocal", X)
    assert X ** 3 is apply("power", X, 3.0) and 2.0 ** X is apply("power", 2.0, X)
    a = np.array([-np.inf, -0.0, 0.0, 2.0, 9.0, -4.0])
    with np.errstate(all="ignore"):
        for e in (2, 0.5, -1, 3.0):
            got = np.array([evaluate([power(X, e)], {("x", 0): v})[0] for v in a])
            assert np.array_equal(np.signbit(got), np.signbit(a ** e))
            assert np.array_equal(got, a ** e, equal_nan=True)


def test_object_loops_call_the_methods():
    arr = np.array([X, Y], dtype=object)
    assert list(np.sin(arr)) == [apply("sin", X), apply("sin", Y)]
    assert list(np.sqrt(arr) * 2) == [apply("multiply", apply("sqrt", X), 2.0), apply("multiply", apply("sqrt", Y), 2.0)]
    assert list(np.arctan2(arr, arr)) == [apply("arctan2", X, X), apply("arctan2", Y, Y)]
    assert list(np.floor(arr)) == [apply("floor", X), apply("floor", Y)]


@pytest.mark.parametrize("convert, reason", [(bool, "Python bool"), (float, "to a float"), (int, "as an index"),
                                             (lambda n: [0, 1][n], "as an index"),
                                             (lambda n: n == 1.0, "compares a traced value with ==")])
def test_conversions_raise_with_a_reason(convert, reason):
    with pytest.raises(NotTraceable) as info:
        convert(X)
    assert reason in info.value.reason


def test_equality_between_nodes_is_identity():
    assert X == X and X != Y and (X == None) is False        # noqa: E711 (the None case is kept)
    assert {X: 1}[sym("x", 0)] == 1 and const(1.0) == const(1.0)
