"""The Block base class: declarations, validation, description."""

import numpy as np
import pytest
from toy_blocks import Lag, Scale

from blockflow import Block, BlockflowError, DuplicateNameError, ParameterError


def test_declarations_are_recorded_in_order():
    b = Lag(tau=2.0, width=3, initial=[1.0, 2.0, 3.0])
    assert list(b.inputs) == ["u"] and b.inputs["u"].width == 3
    assert b.outputs["y"].depends_on == ()
    assert b.n_states == 3
    np.testing.assert_array_equal(b.x0, [1.0, 2.0, 3.0])
    assert b.state_labels == ["x[0]", "x[1]", "x[2]"]
    assert float(b.param_values()["tau"]) == 2.0


def test_default_depends_on_is_all_inputs():
    b = Scale()
    assert b.outputs["y"].depends_on == ("u",)


def test_several_states_get_consecutive_slices():
    class Two(Block):
        def __init__(self):
            super().__init__()
            self.add_state("a", 2)
            self.add_state("b", 1, initial=5.0)

    b = Two()
    assert b.state_slice("a") == slice(0, 2) and b.state_slice("b") == slice(2, 3)
    assert b.state_labels == ["a[0]", "a[1]", "b[0]"]
    np.testing.assert_array_equal(b.x0, [0, 0, 5])
    with pytest.raises(BlockflowError, match="no state 'c'"):
        b.state_slice("c")


def test_forgetting_super_init_is_explained():
    class Bad(Block):
        def __init__(self):
            self.add_input("u", 1)

    with pytest.raises(BlockflowError, match=r"must call super\(\).__init__\(\)"):
        Bad()


@pytest.mark.parametrize("width", [0, -1, 1.5, "2", True])
def test_bad_width_rejected(width):
    class B(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", width)

    with pytest.raises(ParameterError, match="width must be a positive integer"):
        B()


def test_duplicate_and_invalid_names_rejected():
    class Dup(Block):
        def __init__(self, kind):
            super().__init__()
            self.add_input("u", 1)
            if kind == "port":
                self.add_output("u", 1)
            elif kind == "bad":
                self.add_output("y.z", 1)

    with pytest.raises(DuplicateNameError, match="'u' is already declared"):
        Dup("port")
    with pytest.raises(BlockflowError, match="not valid"):
        Dup("bad")


def test_state_and_output_may_share_a_name():
    class Adapter(Block):
        def __init__(self):
            super().__init__()
            self.add_output("theta", 2, depends_on=())
            self.add_state("theta", 2)

    assert Adapter().state_labels == ["theta[0]", "theta[1]"]


def test_depends_on_unknown_input_rejected():
    class B(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1, depends_on=("v",))

    with pytest.raises(BlockflowError, match=r"unknown input\(s\) \['v'\]"):
        B()


def test_param_domain_and_shape_checked():
    with pytest.raises(ParameterError, match="'tau'.*expected a value > 0"):
        Lag(tau=0.0)
    b = Lag(tau=1.0)
    with pytest.raises(ParameterError, match=r"expected shape \(\)"):
        b.check_param_value("tau", [1.0, 2.0])
    with pytest.raises(ParameterError, match="finite"):
        b.check_param_value("tau", np.nan)
    with pytest.raises(ParameterError, match="expected a real number"):
        b.check_param_value("tau", "fast")


def test_initial_value_shape_checked():
    with pytest.raises(ParameterError, match=r"initial value has shape \(2,\)"):
        Lag(width=3, initial=[1.0, 2.0])


def test_param_values_are_read_only():
    p = Lag(tau=1.0).param_values()
    with pytest.raises(ValueError):
        p["tau"][...] = 5.0


def test_missing_implementations_are_explained():
    class NoOutput(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1)

    with pytest.raises(BlockflowError, match="does not implement output"):
        NoOutput().output(0.0, np.zeros(0), {}, {})


def test_repr_says_what_it_is():
    text = repr(Lag(width=2))
    assert text.startswith("Lag(") and "u[2] -> y[2]" in text and "states x[2]" in text
