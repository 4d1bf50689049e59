"""Parameter overrides keep the block's own invariants (issue 19, item 11).

``params=`` and ``grid(...)`` hold every override -- one value, a batch, a
grid -- to the rules the constructor holds its arguments to, those between
two parameters included (``Block.check_params``); a refusal is a
``ParameterError`` that names the block, the parameters and values, and in
a batch the first variant that breaks the rule.
"""

import numpy as np
import pytest

from blockflow import Diagram, ParameterError, grid, simulate
from blockflow.testing import check_block
from blocks import (
    PID,
    DeadZone,
    DiscretePID,
    Integrator,
    Pulse,
    Quantizer,
    RateLimiter,
    Relay,
    Saturation,
    Sensor,
    Sine,
)


def loop(block) -> Diagram:
    """``block`` (driven by a sine when it has an input) into an integrator."""
    d = Diagram()
    d.add("b", block)
    if block.inputs:
        d.add("src", Sine())
        d.connect("src.y", "b.u")
    d.add("out", Integrator())
    d.connect("b.y", "out.u")
    return d


#: (id, block, parameter overridden, a value the rule refuses, the message's words)
CASES = [
    ("Saturation", lambda: Saturation(-1.0, 1.0), "lower", 2.0, "got lower=2 and upper=1{v}, expected lower < upper"),
    ("DeadZone", lambda: DeadZone(-0.5, 0.5), "upper", -0.5, "got lower=-0.5 and upper=-0.5{v}, expected lower < upper"),
    ("Relay", lambda: Relay(1.0, 0.0), "off_threshold", 2.0,
     "got off_threshold=2 and on_threshold=1{v}, expected off_threshold <= on_threshold"),
    ("RateLimiter", lambda: RateLimiter(2.0, -1.0), "falling", 3.0,
     "got falling=3 and rising=2{v}, expected falling < rising"),
    ("RateLimiter-symmetric", lambda: RateLimiter(2.0), "rising", -1.0,
     "got rising=-1{v}, expected rising > 0 (falling is -rising"),
    ("PID-limits", lambda: PID(1.0, 1.0, limits=(-1.0, 1.0)), "upper", -2.0,
     "got lower=-1 and upper=-2{v}, expected lower < upper"),
    ("PID-kp", lambda: PID(1.0, 1.0, limits=(-1.0, 1.0)), "kp", 0.0,
     "got kp=0{v}, expected kp != 0: the default kb = |ki/kp|"),
    ("PID-kd", lambda: PID(1.0, 1.0, 0.1, limits=(-1.0, 1.0)), "kd", 0.0,
     "got kd=0{v}, expected kd != 0: the default kb = sqrt(|ki/kd|)"),
    ("DiscretePID", lambda: DiscretePID(2.0, 1.0, 0.0, 0.1, limits=(-1.0, 1.0)), "lower", 1.0,
     "got lower=1 and upper=1{v}, expected lower < upper"),
    ("Pulse", lambda: Pulse(1.0, 1.0, 0.5), "width", 1.5, "got period=1 and width=1.5{v}, expected 0 < width < period"),
    ("Quantizer", lambda: Quantizer(0.5), "step", -0.5, "parameter 'step': got -0.5{v}, expected a value > 0"),
    ("Sensor", lambda: Sensor(tau=0.1), "tau", -0.1, "parameter 'tau': got -0.1{v}, expected a value > 0"),
]
IDS = [case[0] for case in CASES]


def words(template: str, variant: int | None) -> str:
    return template.format(v="" if variant is None else f" in variant {variant}")


@pytest.mark.parametrize(("case", "make", "name", "bad", "message"), CASES, ids=IDS)
def test_one_value_that_breaks_the_rule_is_refused(case, make, name, bad, message):
    with pytest.raises(ParameterError) as e:
        simulate(loop(make()), (0, 0.5), params={f"b.{name}": bad})
    assert "params: block 'b': " in str(e.value) and words(message, None) in str(e.value)
    assert e.value.block == "b" and e.value.variant is None
    assert e.value.name.startswith("b.")


@pytest.mark.parametrize(("case", "make", "name", "bad", "message"), CASES, ids=IDS)
def test_a_batch_names_the_variant_that_breaks_the_rule(case, make, name, bad, message):
    block = make()
    good = float(block.param_values()[name])
    with pytest.raises(ParameterError) as e:
        simulate(loop(block), (0, 0.5), params={f"b.{name}": np.array([good, good, bad, good])})
    assert words(message, 2) in str(e.value)
    assert e.value.block == "b" and e.value.variant == 2


@pytest.mark.parametrize(("case", "make", "name", "bad", "message"), CASES, ids=IDS)
def test_a_grid_names_the_variant_and_its_point(case, make, name, bad, message):
    block = make()
    good = float(block.param_values()[name])
    other = "src.omega" if block.inputs else "b.amplitude"
    points = grid({f"b.{name}": [good, bad], other: [1.0, 2.0, 3.0]})
    with pytest.raises(ParameterError) as e:
        simulate(loop(block), (0, 0.5), params=points)
    assert words(message, 3) in str(e.value)                 # C order: point (1, 0) is flat variant 3
    assert "(grid point (1, 0): " in str(e.value)
    assert e.value.variant == 3


@pytest.mark.parametrize(("case", "make", "name", "bad", "message"), CASES, ids=IDS)
def test_values_the_rule_accepts_still_run_and_the_defaults_pass_check_block(case, make, name, bad, message):
    block = make()
    good = float(block.param_values()[name])
    res = simulate(loop(block), (0, 0.5), params={f"b.{name}": np.array([good, good])})
    assert res.status == "success" and res.batch_shape == (2,)
    check_block(block, rules=("declarations",))


def test_the_constructor_and_an_override_refuse_by_the_same_rule():
    with pytest.raises(ParameterError, match=r"Saturation: got lower=2 and upper=1, expected lower < upper"):
        Saturation(2.0, 1.0)
    with pytest.raises(ParameterError, match=r"PID: got lower=1 and upper=-1, expected lower < upper"):
        PID(1.0, limits=(1.0, -1.0))
    with pytest.raises(ParameterError, match=r"Relay: got off_threshold=2 and on_threshold=1"):
        Relay(1.0, 2.0)
    # The order is the block's own: Relay's is not strict, so off = on is a valid override.
    res = simulate(loop(Relay(1.0, 0.0)), (0, 0.5), params={"b.off_threshold": 1.0})
    assert res.status == "success"


def test_an_element_of_a_vector_parameter_breaks_the_rule_in_one_variant():
    d = Diagram()
    d.add("src", Sine(amplitude=[1.0, 3.0]))
    d.add("b", Saturation([-1.0, -2.0], [1.0, 2.0], width=2))
    d.add("out", Integrator(width=2))
    d.connect("src.y", "b.u")
    d.connect("b.y", "out.u")
    upper = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, -3.0]])       # element 1 of variant 2 is below its lower
    with pytest.raises(ParameterError, match=r"got lower=\[-1, -2\] and upper=\[1, -3\] in variant 2") as e:
        simulate(d, (0, 0.5), params={"b.upper": upper})
    assert e.value.variant == 2 and e.value.name == "b.upper"


def test_a_batch_of_valid_bounds_gives_the_runs_of_blocks_built_with_them():
    lower = np.array([-1.0, -0.5, -0.2])
    batch = simulate(loop(Saturation(-1.0, 1.0)), (0, 3), params={"b.lower": lower}, t_eval=[0.0, 1.5, 3.0])
    for v, lo in enumerate(lower):
        alone = simulate(loop(Saturation(lo, 1.0)), (0, 3), t_eval=[0.0, 1.5, 3.0])
        np.testing.assert_allclose(batch.x[..., v], alone.x, rtol=1e-12, atol=1e-12)


def test_check_block_finds_a_rule_that_refuses_the_blocks_own_defaults_as_a_batch():
    from blockflow import Block
    from blockflow.testing import BlockCheckError

    class Window(Block):
        """y = u, with a rule that reads its parameters as Python floats (no batch axis)."""

        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1)
            self.add_param("lo", 0.0)
            self.add_param("hi", 1.0)
            self.check_params(self.param_values())

        def check_params(self, p):
            if not float(p["lo"]) < float(p["hi"]):
                raise ParameterError("Window: lo >= hi", name="hi")

        def output(self, t, x, u, p):
            return {"y": u["u"]}

    with pytest.raises(BlockCheckError, match=r"check_params refuses its defaults as a batch of 2 variants") as e:
        check_block(Window())
    assert e.value.rule == "declarations"
