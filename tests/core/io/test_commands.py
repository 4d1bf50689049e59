"""The pieces of the command line, in process: --set values, run options, plot names, check's walk."""

import numpy as np
import pytest

from blockflow import BlockflowError, Diagram, ParameterError, simulate
from blockflow.io.commands import leaf_blocks, parse_sets, parse_value, plot_names, run_options, summary
from blocks import Constant, Gain, Integrator, Sum, TransferFunction


def lag_loop() -> Diagram:
    """r -> error -> gain -> plant 1/(s+1), fed back: one state."""
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("error", Sum("+-"))
    d.add("gain", Gain(2.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "error.u0")
    d.connect("plant.y", "error.u1")
    d.connect("error.y", "gain.u")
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
    options = run_options({"tspan": [0, 3]}, sets=parse_sets(["gain.k=5"]))
    mine = simulate(d, **options)
    theirs = simulate(lag_loop(), (0, 3), params={"gain.k": 5.0})
    np.testing.assert_array_equal(mine.x, theirs.x)
    assert not np.allclose(mine.x[:, -1], simulate(lag_loop(), (0, 3)).x[:, -1])


def test_summary_names_status_span_steps_and_nfev():
    res = simulate(lag_loop(), (0, 2))
    text = summary(res)
    assert text.splitlines()[0] == f"status: success ({res.message})"
    assert f"0 .. 2 s, {res.t.size} samples" in text and f"nfev:   {res.nfev}" in text
    assert f"steps:  {res.n_steps}" in text


def test_plot_names_default_to_exposed_outputs_then_states():
    d = lag_loop()
    res = simulate(d, (0, 1))
    assert plot_names(res, d, None) == (["plant.x[0]"], None)
    assert plot_names(res, d, "plant.y, gain.y") == (["plant.y", "gain.y"], None)
    with pytest.raises(BlockflowError, match="neither an output port nor a state"):
        plot_names(res, d, "plant.nope")
    top = lag_loop()
    top.expose_output("out", "plant.y")
    res = simulate(top, (0, 1))
    assert plot_names(res, top, None) == (["plant.y"], ["out"])


def test_leaf_blocks_by_hierarchical_name():
    inner = Diagram()
    inner.add("i", Integrator())
    inner.expose_input("u", "i.u")
    inner.expose_output("y", "i.y")
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("sub", inner)
    d.connect("r.y", "sub.u")
    assert [name for name, _ in leaf_blocks(d)] == ["r", "sub.i"]
    assert isinstance(leaf_blocks(d)[1][1], Integrator)
