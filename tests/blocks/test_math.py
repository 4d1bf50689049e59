"""Tests of blocks.math: Gain, Sum, Product, DotProduct, Function."""

import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import DotProduct, Function, Gain, Product, Sum

K32 = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]


def port_widths(block):
    return ({n: p.width for n, p in block.inputs.items()}, {n: p.width for n, p in block.outputs.items()})


class TestGain:
    def test_ports(self):
        assert port_widths(Gain(2.0)) == ({"u": 1}, {"y": 1})
        assert port_widths(Gain(2.0, width=3)) == ({"u": 3}, {"y": 3})
        assert port_widths(Gain(K32)) == ({"u": 2}, {"y": 3})
        assert port_widths(Gain(K32, width=2)) == ({"u": 2}, {"y": 3})
        assert Gain(2.0).outputs["y"].depends_on == ("u",)
        assert list(Gain(2.0).params) == ["k"]

    def test_output(self):
        np.testing.assert_allclose(eval_output(Gain(2.5, 3), u=[1.0, 2.0, -4.0])["y"], [2.5, 5.0, -10.0])
        np.testing.assert_allclose(eval_output(Gain(K32), u=[2.0, 1.0])["y"], [4.0, 10.0, 16.0])
        np.testing.assert_allclose(eval_output(Gain(2.5), params={"k": -2.0}, u=3.0)["y"], [-6.0])

    def test_deriv(self):
        assert eval_deriv(Gain(2.0), u=1.0).shape == (0,)

    def test_x0(self):
        assert Gain(2.0).n_states == 0 and Gain(2.0).x0.shape == (0,)

    def test_batch(self, check_batch, rng):
        check_batch(Gain(1.5, 2), 0.0, None, u=rng.normal(size=(2, 4)))
        check_batch(Gain(K32), 0.0, None, u=rng.normal(size=(2, 4)))

    def test_batched_parameter(self, rng):
        # A sweep of a scalar k over B values arrives as shape (B,).
        u, k = rng.normal(size=(2, 3)), np.array([1.0, -2.0, 0.5])
        np.testing.assert_allclose(Gain(1.0, 2).output(0.0, np.zeros((0, 3)), {"u": u}, {"k": k})["y"], u * k)
        kb = rng.normal(size=(3, 2, 4))
        ub = rng.normal(size=(2, 4))
        y = Gain(K32).output(0.0, np.zeros((0, 4)), {"u": ub}, {"k": kb})["y"]
        np.testing.assert_allclose(y[:, 1], kb[:, :, 1] @ ub[:, 1])

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Gain(2.0), u=1.0)
        check_feedthrough(Gain(K32), u=[1.0, 1.0])

    def test_describe(self):
        assert Gain(2.0).describe() == "k=2"
        assert "3x2" in repr(Gain(K32))

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            (([1.0, 2.0],), r"Gain parameter 'k'.*\(2,\).*np.diag"),
            ((np.nan,), r"Gain parameter 'k'.*finite"),
            (("abc",), r"Gain parameter 'k'"),
            ((np.ones((2, 2, 2)),), r"Gain parameter 'k'.*\(2, 2, 2\)"),
            ((K32, 3), r"Gain parameter 'width'.*3.*2"),
            ((2.0, 0), r"Gain parameter 'width'"),
        ],
    )
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            Gain(*args)


class TestSum:
    def test_ports(self):
        block = Sum("+-+", width=2)
        assert port_widths(block) == ({"u0": 2, "u1": 2, "u2": 2}, {"y": 2})
        assert block.outputs["y"].depends_on == ("u0", "u1", "u2")
        assert block.params == {}
        assert Sum(3).signs == "+++"
        assert Sum([1, -1, -1]).signs == "+--"
        assert Sum(np.array([-1.0, 1.0])).signs == "-+"
        assert Sum().signs == "++"

    def test_output(self):
        y = eval_output(Sum("+-+", 2), u0=[1.0, 2.0], u1=[3.0, 5.0], u2=[10.0, 20.0])["y"]
        np.testing.assert_allclose(y, [8.0, 17.0])
        np.testing.assert_allclose(eval_output(Sum("-"), u0=2.0)["y"], [-2.0])
        np.testing.assert_allclose(eval_output(Sum([-1, -1]), u0=2.0, u1=3.0)["y"], [-5.0])

    def test_deriv(self):
        assert eval_deriv(Sum("+-"), u0=1.0, u1=2.0).shape == (0,)

    def test_x0(self):
        assert Sum("+-").x0.shape == (0,)

    def test_batch(self, check_batch, rng):
        check_batch(
            Sum("+-+", 2),
            0.0,
            None,
            u0=rng.normal(size=(2, 3)),
            u1=rng.normal(size=(2, 3)),
            u2=rng.normal(size=(2, 3)),
        )

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Sum("+-"), u0=1.0, u1=2.0)

    def test_describe(self):
        assert Sum("+-").describe() == "signs '+-'"

    @pytest.mark.parametrize("signs", ["", "+x", "+ -", [1, 2], [], [True, -1], 0, -2, 2.5, None, ["+", "-"]])
    def test_rejects_bad_params(self, signs):
        with pytest.raises(ParameterError, match=r"Sum parameter 'signs'"):
            Sum(signs)
        with pytest.raises(ParameterError, match=r"Sum parameter 'width'"):
            Sum("++", width=0)


class TestProduct:
    def test_ports(self):
        block = Product("*/*", width=2)
        assert port_widths(block) == ({"u0": 2, "u1": 2, "u2": 2}, {"y": 2})
        assert block.outputs["y"].depends_on == ("u0", "u1", "u2")
        assert Product(3).ops == "***"
        assert Product().ops == "**"

    def test_output(self):
        y = eval_output(Product("*/*", 2), u0=[2.0, 3.0], u1=[4.0, 6.0], u2=[10.0, 1.0])["y"]
        np.testing.assert_allclose(y, [5.0, 0.5])
        np.testing.assert_allclose(eval_output(Product("/"), u0=4.0)["y"], [0.25])
        np.testing.assert_allclose(eval_output(Product("//"), u0=4.0, u1=0.5)["y"], [0.5])

    def test_deriv(self):
        assert eval_deriv(Product("**"), u0=1.0, u1=2.0).shape == (0,)

    def test_x0(self):
        assert Product("**").x0.shape == (0,)

    def test_batch(self, check_batch, rng):
        check_batch(
            Product("*/", 3), 0.0, None, u0=rng.normal(size=(3, 4)), u1=rng.uniform(1, 2, size=(3, 4))
        )

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Product("*/"), u0=1.5, u1=2.0)

    def test_describe(self):
        assert Product("*/").describe() == "ops '*/'"

    @pytest.mark.parametrize("ops", ["", "*+", "x", 0, [1, 1], None])
    def test_rejects_bad_params(self, ops):
        with pytest.raises(ParameterError, match=r"Product parameter 'ops'"):
            Product(ops)
        with pytest.raises(ParameterError, match=r"Product parameter 'width'"):
            Product("**", width=-1)


class TestDotProduct:
    def test_ports(self):
        assert port_widths(DotProduct(3)) == ({"u0": 3, "u1": 3}, {"y": 1})
        assert DotProduct().outputs["y"].depends_on == ("u0", "u1")

    def test_output(self):
        np.testing.assert_allclose(
            eval_output(DotProduct(3), u0=[1.0, 2.0, 3.0], u1=[4.0, -5.0, 6.0])["y"], [12.0]
        )

    def test_deriv(self):
        assert eval_deriv(DotProduct(2), u0=1.0, u1=1.0).shape == (0,)

    def test_x0(self):
        assert DotProduct(2).x0.shape == (0,)

    def test_batch(self, check_batch, rng):
        check_batch(DotProduct(3), 0.0, None, u0=rng.normal(size=(3, 5)), u1=rng.normal(size=(3, 5)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(DotProduct(2), u0=[1.0, 2.0], u1=[3.0, 4.0])

    def test_rejects_bad_params(self):
        with pytest.raises(ParameterError, match=r"DotProduct parameter 'width'"):
            DotProduct(0)


def product_of_two(u):
    return u[0] * u[1]


class TestFunction:
    def test_ports(self):
        square = Function(np.square, 2)
        assert port_widths(square) == ({"u": 2}, {"y": 2})
        assert square.outputs["y"].depends_on == ("u",)
        assert port_widths(Function(product_of_two, 2)) == ({"u": 2}, {"y": 1})
        two = Function(lambda a, b: a * b, (1, 2))
        assert port_widths(two) == ({"u0": 1, "u1": 2}, {"y": 2})
        assert two.outputs["y"].depends_on == ("u0", "u1")
        assert port_widths(Function(lambda u: 1.0, 1, width=3)) == ({"u": 1}, {"y": 3})
        assert port_widths(Function(lambda u: [u[0], 2 * u[0]])) == ({"u": 1}, {"y": 2})
        assert Function(np.sin).params == {}

    def test_output(self):
        np.testing.assert_allclose(eval_output(Function(np.square, 2), u=[2.0, 3.0])["y"], [4.0, 9.0])
        np.testing.assert_allclose(eval_output(Function(product_of_two, 2), u=[2.0, 3.0])["y"], [6.0])
        two = Function(lambda a, b: a * b, (1, 2))
        np.testing.assert_allclose(eval_output(two, u0=2.0, u1=[3.0, -1.0])["y"], [6.0, -2.0])
        np.testing.assert_allclose(
            eval_output(Function(lambda u: 1.0, 1, width=3), u=0.0)["y"], [1.0, 1.0, 1.0]
        )
        timed = Function(lambda t, u: t * u, 1, with_time=True)
        np.testing.assert_allclose(eval_output(timed, 2.0, u=3.0)["y"], [6.0])

    def test_deriv(self):
        assert eval_deriv(Function(np.sin), u=1.0).shape == (0,)

    def test_x0(self):
        assert Function(np.sin).n_states == 0

    def test_batch(self, check_batch, rng):
        check_batch(Function(np.square, 2), 0.0, None, u=rng.normal(size=(2, 4)))
        # returns (B,) for a (2, B) input: one value per column
        check_batch(Function(product_of_two, 2), 0.0, None, u=rng.normal(size=(2, 4)))
        check_batch(
            Function(lambda a, b: a * b, (1, 2)),
            0.0,
            None,
            u0=rng.normal(size=(1, 3)),
            u1=rng.normal(size=(2, 3)),
        )
        check_batch(Function(lambda u: [u[0], 1.0]), 0.0, None, u=rng.normal(size=(1, 3)))
        timed = Function(lambda t, u: t * u, 1, with_time=True)
        check_batch(timed, np.array([0.5, 1.0, 2.0]), None, u=rng.normal(size=(1, 3)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Function(lambda a, b: a * b, (1, 2)), u0=2.0, u1=[3.0, 1.0])

    def test_describe(self):
        assert Function(product_of_two, 2).describe() == "func=product_of_two"

    @pytest.mark.parametrize(
        ("args", "kwargs", "match"),
        [
            ((3.0,), {}, r"Function parameter 'func'.*callable"),
            ((lambda u: 1 / 0,), {}, r"Function parameter 'func'.*ZeroDivisionError"),
            ((lambda u: "abc",), {}, r"Function parameter 'func'.*returned 'abc'"),
            ((lambda u: np.ones((2, 2)),), {}, r"Function parameter 'func'.*1-D"),
            ((lambda: 1.0,), {}, r"Function parameter 'func'.*TypeError"),
            ((np.sin, 0), {}, r"Function parameter 'inputs'"),
            ((np.sin, ()), {}, r"Function parameter 'inputs'"),
            ((np.sin, (1, 0)), {}, r"Function parameter 'inputs'"),
            ((np.sin, 2), {"width": 3}, r"Function parameter 'width'.*3.*2 values"),
            ((np.sin, 1), {"width": 0}, r"Function parameter 'width'"),
        ],
    )
    def test_rejects_bad_params(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            Function(*args, **kwargs)
