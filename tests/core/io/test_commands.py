"""The pieces of the command line, in process: the summary, plot names, check's walk."""

import pytest
from file_cases import lag_loop

from blockflow import BlockflowError, Diagram, simulate
from blockflow.io.commands import leaf_blocks, plot_names, summary
from blocks import Constant, Integrator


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
