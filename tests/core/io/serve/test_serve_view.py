"""What the page draws: blocks, ports, wires through subsystems, collapsed subsystems, the layout."""

import pytest
from serve_cases import ADAPTER, rohrs_data

from blockflow.io.serve.layout import auto_layout
from blockflow.io.serve.view import graph_view, plot_names


def test_the_mrac_file_expanded_has_11_blocks_and_15_wires():
    view = graph_view(rohrs_data())
    assert len(view["blocks"]) == 11
    assert len(view["wires"]) == 15
    pairs = {(w["src"], w["dst"]) for w in view["wires"]}
    # r drives two blocks inside the loop through the exposed input 'r': two wires drawn, both marked.
    assert ("r.y", "feedback_loop.regressor.u0") in pairs
    assert ("r.y", "feedback_loop.adaptation_regressor.u0") in pairs
    through = {(w["src"], w["dst"]): w["through"] for w in view["wires"]}
    assert through[("r.y", "reference_model.u")] is False
    assert through[("r.y", "feedback_loop.regressor.u0")] is True
    assert view["subsystems"] == [{"path": "feedback_loop", "name": "feedback_loop", "parent": "",
                                   "collapsed": False}]


def test_blocks_carry_type_ports_widths_params_states_and_args():
    blocks = {b["path"]: b for b in graph_view(rohrs_data())["blocks"]}
    adapter = blocks[ADAPTER]
    assert adapter["type"] == "GradientAdapter"
    assert adapter["inputs"] == [{"name": "e", "width": 1}, {"name": "w", "width": 2}]
    assert adapter["outputs"] == [{"name": "theta", "width": 2}]
    assert adapter["params"] == {"gamma": 3.35}
    assert adapter["states"] == {"theta": [0.0, 0.0]}
    assert adapter["args"] == {"n": 2, "gamma": 3.35}


def test_a_collapsed_subsystem_is_one_block_with_its_exposed_ports():
    data = rohrs_data()
    data["layout"] = {"collapsed": ["feedback_loop"]}
    view = graph_view(data)
    assert [b["path"] for b in view["blocks"]] == ["r", "n", "reference_model", "feedback_loop"]
    loop = view["blocks"][-1]
    assert loop["kind"] == "subsystem"
    assert [p["name"] for p in loop["inputs"]] == ["r", "ym", "n"]
    assert [p["name"] for p in loop["outputs"]] == ["yp", "y_hat"]
    assert len(view["wires"]) == 4 and not any(w["through"] for w in view["wires"])


def test_stored_positions_win_over_the_automatic_layout():
    data = rohrs_data()
    data["layout"] = {"positions": {"r": [5.0, 7.0]}}
    blocks = {b["path"]: b for b in graph_view(data)["blocks"]}
    assert (blocks["r"]["x"], blocks["r"]["y"]) == (5.0, 7.0)
    assert (blocks["n"]["x"], blocks["n"]["y"]) != (5.0, 7.0)


def test_plot_names_are_outputs_and_states():
    import blockflow

    names = plot_names(blockflow.Diagram.from_dict(rohrs_data()))
    assert "reference_model.y" in names and f"{ADAPTER}.theta" in names and "feedback_loop.sensor.x" in names
    assert len(names) == len(set(names))


def test_layout_sources_left_sinks_right_and_the_feedback_wire_points_back():
    # r -> sum -> plant -> out, plant -> sum (feedback)
    nodes = ["out", "plant", "sum", "r"]
    wires = [("r.y", "sum.u0"), ("sum.y", "plant.u"), ("plant.y", "sum.u1"), ("plant.y", "out.u")]
    at = auto_layout(nodes, wires)
    assert at["r"][0] < at["sum"][0] < at["plant"][0] <= at["out"][0]
    assert at["plant"][0] > at["sum"][0]          # the wire plant -> sum runs right to left


def test_layout_keeps_every_block_apart_and_groups_in_their_own_band():
    data = rohrs_data()
    view = graph_view(data)
    points = {(b["x"], b["y"]) for b in view["blocks"]}
    assert len(points) == len(view["blocks"])
    top = max(b["y"] for b in view["blocks"] if b["parent"] == "")
    inner = min(b["y"] for b in view["blocks"] if b["parent"] == "feedback_loop")
    assert inner > top


@pytest.mark.parametrize("n", [1, 40])
def test_layout_of_a_chain_is_one_row(n):
    nodes = [f"b{i}" for i in range(n)]
    wires = [(f"b{i}.y", f"b{i + 1}.u") for i in range(n - 1)]
    at = auto_layout(nodes, wires)
    assert len({y for _, y in at.values()}) == 1
    assert [at[b][0] for b in nodes] == sorted(at[b][0] for b in nodes)
