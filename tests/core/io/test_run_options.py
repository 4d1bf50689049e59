"""blockflow run's options: --set values (never evaluated), the file's settings overridden."""

import numpy as np
import pytest

from blockflow import BlockflowError, Diagram, ParameterError, simulate
from blockflow.io.run_options import parse_sets, parse_value, run_options
from blocks import Gain, Integrator


def lag_loop() -> Diagram:
    """x' = -k x from x = 1 (an integrator fed back through a gain of -k)."""
    d = Diagram()
    d.add("plant", Integrator(initial=1.0))
    d.add("gain", Gain(-2.0))
    d.connect("plant.y", "gain.u")
    d.connect("gain.y", "plant.u")
    return d


@pytest.mark.parametrize(("text", "expected"), [("2.5", 2.5), ("-1e-3", -1e-3), ("3", 3.0), ("1.", 1.0),
                                                ("[1, 2, 4]", [1.0, 2.0, 4.0]), ("(1, 2)", [1.0, 2.0]),
                                                ("[[1, 2], [3, 4]]", [[1.0, 2.0], [3.0, 4.0]])])
def test_values_are_numbers_or_lists(text, expected):
    value = parse_value(text, "--set x.k")
    np.testing.assert_array_equal(value, expected)
    assert np.asarray(value).dtype == float


@pytest.mark.parametrize("text", ["", "abc", "true", "'2'", "[1, 'a']", "[]", "[[1], [2, 3]]", "{'a': 1}",
                                  "__import__('os').system('echo hi')", "1 +", "[1, 2"])
def test_other_values_are_refused_without_evaluating(text):
    with pytest.raises(ParameterError, match="not a number or a list of numbers"):
        parse_value(text, "--set x.k")


def test_sets_by_name_later_wins():
    sets = parse_sets(["gain.k=3", "plant.x0=[1]", "gain.k = 4"])
    assert sets["gain.k"] == 4.0 and list(sets) == ["gain.k", "plant.x0"]


@pytest.mark.parametrize("item", ["gain.k", "k=2", ".k=2", "gain.=2", "gain k=2"])
def test_set_needs_block_param_and_value(item):
    with pytest.raises(ParameterError, match="expected BLOCK.PARAM=VALUE"):
        parse_sets([item])


def test_run_options_override_the_settings():
    settings = {"tspan": [0, 10], "method": "RK45", "params": {"gain.k": 1.0, "r.value": 2.0}, "rtol": 1e-8}
    options = run_options(settings, t_end=5.0, method="LSODA", sets={"gain.k": 3.0}, progress=True)
    assert options == {"tspan": (0.0, 5.0), "method": "LSODA", "params": {"gain.k": 3.0, "r.value": 2.0},
                       "rtol": 1e-8, "progress": True}
    assert settings["params"] == {"gain.k": 1.0, "r.value": 2.0}        # the diagram's settings are not touched
    assert run_options({"tspan": [1, 3]}) == {"tspan": [1, 3]}


def test_t_end_extends_an_even_t_eval_and_cuts_another():
    even = run_options({"tspan": [0, 1], "t_eval": np.linspace(0, 1, 11).tolist()}, t_end=2.0)["t_eval"]
    np.testing.assert_allclose(even, np.linspace(0, 2, 21), rtol=0, atol=1e-12)
    uneven = run_options({"tspan": [0, 4], "t_eval": [0, 1, 3, 4]}, t_end=2.0)["t_eval"]
    np.testing.assert_array_equal(uneven, [0, 1, 2])


def test_a_span_is_needed():
    with pytest.raises(BlockflowError, match="no run setting 'tspan' and no --t-end"):
        run_options({})
    assert run_options({}, t_end=3.0)["tspan"] == (0.0, 3.0)
    with pytest.raises(ParameterError, match="after the span's start 5"):
        run_options({"tspan": [5, 9]}, t_end=2.0)
    with pytest.raises(BlockflowError, match=r"\['bogus'\] are not run settings"):
        run_options({"tspan": [0, 1], "bogus": 1})


def test_set_gives_what_simulate_params_gives():
    d = lag_loop()
    options = run_options({"tspan": [0, 3]}, sets=parse_sets(["gain.k=-5"]))
    mine = simulate(d, **options)
    theirs = simulate(lag_loop(), (0, 3), params={"gain.k": -5.0})
    assert mine.status == "success"
    np.testing.assert_array_equal(mine.x, theirs.x)
    assert mine.x[0, -1] < 1e-5 < simulate(lag_loop(), (0, 3)).x[0, -1]     # e^-15 (k = -5), not e^-6 (k = -2)
