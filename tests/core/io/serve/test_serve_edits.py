"""The page's edits as functions of file data: each checked by the rules Python code meets."""

import numpy as np
import pytest
from serve_cases import ADAPTER, rohrs_data

import blockflow
from blockflow.errors import BlockflowError, FileFormatError, ParameterError, WidthMismatchError, WiringError
from blockflow.io.serve import edits


def test_set_a_parameter_changes_the_default_and_leaves_the_rest():
    data = rohrs_data()
    new = edits.set_value(data, ADAPTER, "params", "gamma", 1.5)
    assert new["blocks"]["feedback_loop"]["blocks"]["parameter_estimates"]["params"] == {"gamma": 1.5}
    assert data["blocks"]["feedback_loop"]["blocks"]["parameter_estimates"]["params"] == {"gamma": 3.35}
    d = blockflow.Diagram.from_dict(new)
    assert float(d.blocks["feedback_loop"].blocks["parameter_estimates"].params["gamma"].default) == 1.5
    assert new["wires"] == data["wires"] and new["settings"] == data["settings"]


def test_set_an_initial_state():
    new = edits.set_value(rohrs_data(), ADAPTER, "states", "theta", [1.5, -1.0])
    assert new["blocks"]["feedback_loop"]["blocks"]["parameter_estimates"]["states"] == {"theta": [1.5, -1.0]}


@pytest.mark.parametrize("value, match", [(-1, "expected a value >= 0"), ("abc", "got a str"),
                                          ([1, 2], "expected shape"), (None, "got None")])
def test_a_bad_parameter_value_is_the_blocks_own_parameter_error(value, match):
    with pytest.raises(ParameterError, match=match) as info:
        edits.set_value(rohrs_data(), ADAPTER, "params", "gamma", value)
    assert "GradientAdapter parameter 'gamma'" in str(info.value)


def test_a_derived_parameter_follows_its_source():
    # Changing a transfer function's denominator re-realises A, B, C as the block's own rules say.
    new = edits.set_value(rohrs_data(), "reference_model", "params", "den", [1.0, 5.0])
    block = blockflow.Diagram.from_dict(new).blocks["reference_model"]
    assert np.allclose(block.params["A"].default, [[-5.0]])


@pytest.mark.parametrize("path, section, name", [("nope", "params", "gamma"), (ADAPTER, "params", "nope"),
                                                 (ADAPTER, "wires", "gamma"), ("feedback_loop", "params", "x")])
def test_unknown_names_are_refused(path, section, name):
    with pytest.raises(BlockflowError):
        edits.set_value(rohrs_data(), path, section, name, 1.0)


def test_add_wire_a_gain_between_two_blocks():
    data = edits.disconnect(rohrs_data(), "r.y", "reference_model.u")
    data = edits.add_block(data, "", "g", "Gain", {"k": 1.0})
    data = edits.connect(data, "r.y", "g.u")
    data = edits.connect(data, "g.y", "reference_model.u")
    d = blockflow.Diagram.from_dict(data)
    assert "g" in d.blocks and d.source_of("reference_model.u") == "g.y"
    res = blockflow.simulate(d, (0, 1))
    assert res.status == "success"


def test_connect_checks_widths_and_free_inputs_as_python_does():
    with pytest.raises(WidthMismatchError, match="width 2"):
        edits.connect(rohrs_data(), f"{ADAPTER}.theta", "feedback_loop.sensor.u")
    with pytest.raises(WiringError, match="already"):
        edits.connect(rohrs_data(), "n.y", "reference_model.u")
    with pytest.raises(WiringError, match="different subsystems"):
        edits.connect(rohrs_data(), f"{ADAPTER}.theta", "reference_model.u")


def test_disconnect_refuses_a_wire_drawn_through_a_subsystem():
    with pytest.raises(WiringError, match="collapse the subsystem"):
        edits.disconnect(rohrs_data(), "r.y", "feedback_loop.regressor.u0")


def test_remove_a_block_takes_its_wires_and_position():
    data = rohrs_data()
    data["layout"] = {"positions": {"n": [1, 2], "r": [3, 4]}}
    new = edits.remove_block(data, "n")
    assert "n" not in new["blocks"] and all("n.y" != w[0] for w in new["wires"])
    assert new["layout"] == {"positions": {"r": [3.0, 4.0]}}
    with pytest.raises(WiringError, match="exposed port"):
        edits.remove_block(rohrs_data(), "feedback_loop.error")


@pytest.mark.parametrize("name", ["", "1x", "a b", "class", "r"])
def test_add_refuses_bad_or_taken_names(name):
    with pytest.raises(BlockflowError):
        edits.add_block(rohrs_data(), "", name, "Gain", {"k": 1.0})


def test_add_refuses_unknown_types_and_bad_arguments():
    with pytest.raises(FileFormatError, match="no block type|not registered|unknown"):
        edits.add_block(rohrs_data(), "", "g", "NoSuchBlock", {})
    with pytest.raises(FileFormatError, match="k"):
        edits.add_block(rohrs_data(), "", "g", "Gain", {"kk": 1.0})


def test_set_args_rebuilds_the_block():
    new = edits.set_args(rohrs_data(), "r", {"value": 3.0})
    assert new["blocks"]["r"]["args"] == {"value": 3.0}
    with pytest.raises(FileFormatError):
        edits.set_args(rohrs_data(), "r", {"value": "__import__('os')"})


def test_layout_is_validated_merged_and_cleared():
    data = edits.set_layout(rohrs_data(), {"r": [10, 20]}, ["feedback_loop"])
    data = edits.set_layout(data, {"n": [30, 40]})
    assert data["layout"] == {"positions": {"r": [10.0, 20.0], "n": [30.0, 40.0]}, "collapsed": ["feedback_loop"]}
    for positions, collapsed in [({"zz": [1, 2]}, None), ({"r": [1, float("nan")]}, None), (None, ["r"])]:
        with pytest.raises(FileFormatError):
            edits.set_layout(data, positions, collapsed)
    assert edits.clear_positions(data)["layout"] == {"collapsed": ["feedback_loop"]}
