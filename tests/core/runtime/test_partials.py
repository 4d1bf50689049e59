"""One block's partial derivatives: traced (shared per structure) or central differences."""

import numpy as np
import pytest

from blockflow import Block, BlockflowError
from blockflow.compiler.graph import evaluate
from blockflow.runtime.partials import difference_values, hook_partials
from blocks import Gain, Product, StateSpace


class TwoPorts(Block):
    """y = u0 * x (reads u0 only), z = x (reads nothing); a Python if makes it untraceable."""

    def __init__(self):
        super().__init__()
        self.add_input("u0", 1)
        self.add_input("u1", 1)
        self.add_output("y", 1, depends_on=("u0",))
        self.add_output("z", 1, depends_on=())
        self.add_state("x", 1, initial=2.0)

    def output(self, t, x, u, p):
        if x[0] > 100:
            return {"y": x, "z": x}
        return {"y": u["u0"] * x, "z": x}

    def deriv(self, t, x, u, p):
        return u["u1"] - x


def test_blocks_of_one_structure_share_their_partials():
    a, b = hook_partials(Gain(2.0), "output"), hook_partials(Gain(-5.0), "output")
    assert a is b and a.method == "traced"
    assert a.rows == (("y", 0),) and a.variables == (("u", "u", 0),)
    (node,) = a.nodes
    assert evaluate([node], {("p", "k", 0): -5.0})[0] == -5.0


def test_product_entries_are_the_other_factor():
    hp = hook_partials(Product("**"), "output")
    assert hp.variables == (("u", "u0", 0), ("u", "u1", 0))
    values = evaluate(list(hp.nodes), {("u", "u0", 0): 3.0, ("u", "u1", 0): 7.0})
    assert [float(v) for v in values] == [7.0, 3.0]


def test_a_zero_parameter_keeps_its_entry_and_a_structural_zero_has_none():
    A = np.array([[-1.0, 0.0], [2.0, -3.0]])
    hp = hook_partials(StateSpace(A, np.array([[1.0], [0.0]]), np.eye(2), np.zeros((2, 1))), "deriv", ("x", "u", "p"))
    # With the parameters as symbols every A[i, j] is a coefficient; B's zero too: all entries are there.
    assert set(hp.variables) >= {("x", 0), ("x", 1), ("u", "u", 0), ("p", "A", 1)}
    assert hook_partials(Gain(2.0), "output", ("x",)).rows == ()


def test_a_block_that_does_not_trace_gets_the_declared_pattern_and_differences():
    block = TwoPorts()
    out = hook_partials(block, "output")
    assert out.method == "differences" and "does not trace" in out.reason
    # y reads x and u0 (its depends_on), z only x: u1 appears nowhere.
    assert list(zip(out.rows, out.variables, strict=True)) == [
        (("y", 0), ("x", 0)), (("y", 0), ("u", "u0", 0)), (("z", 0), ("x", 0))]
    values = difference_values(block, out, 0.0, np.array([2.0]), {"u0": np.array([3.0]), "u1": np.array([1.0])}, {})
    np.testing.assert_allclose(values, [3.0, 2.0, 1.0], rtol=1e-12)
    deriv = hook_partials(block, "deriv")
    assert deriv.method == "traced" and deriv.variables == (("x", 0), ("u", "u1", 0))


def test_bad_hook_is_refused():
    with pytest.raises(BlockflowError, match="hook 'update', expected 'output' or 'deriv'"):
        hook_partials(Gain(1.0), "update")
