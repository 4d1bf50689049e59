"""The file format's optional layout section: positions and collapsed subsystems, round-tripped and checked."""

import json

import pytest
from file_cases import lag_loop

import blockflow
from blockflow.errors import FileFormatError


def nested():
    inner = lag_loop()
    outer = blockflow.Diagram()
    outer.add("loop", inner)
    return outer


def test_layout_round_trips_through_a_file(tmp_path):
    d = nested()
    d.layout = {"positions": {"loop": [10, 20.5], "loop.plant": [300, 40]}, "collapsed": ["loop"]}
    blockflow.save(d, tmp_path / "d.json")
    again = blockflow.load(tmp_path / "d.json")
    assert again.layout == {"positions": {"loop": [10.0, 20.5], "loop.plant": [300.0, 40.0]}, "collapsed": ["loop"]}
    assert again.to_dict() == d.to_dict()
    assert again.copy().layout == again.layout


def test_a_diagram_without_layout_writes_none():
    assert "layout" not in nested().to_dict()


def test_positions_of_removed_blocks_are_dropped_on_write():
    d = lag_loop()
    first = next(iter(d.blocks))
    d.layout = {"positions": {first: [1, 2], "gone": [3, 4]}}
    assert d.to_dict()["layout"] == {"positions": {first: [1.0, 2.0]}}


@pytest.mark.parametrize("layout, place", [
    ({"positions": {"nope": [1, 2]}}, "layout.positions.nope"),
    ({"positions": {"loop": [1]}}, "layout.positions.loop"),
    ({"positions": {"loop": [1, "2"]}}, "layout.positions.loop"),
    ({"positions": {"loop": [1, True]}}, "layout.positions.loop"),
    ({"positions": [1, 2]}, "layout.positions"),
    ({"collapsed": "loop"}, "layout.collapsed"),
    ({"collapsed": ["loop.plant"]}, "layout.collapsed"),
    ({"zoom": 2}, "layout.zoom"),
    ([1], "layout"),
])
def test_a_bad_layout_is_a_file_format_error_naming_the_place(tmp_path, layout, place):
    data = nested().to_dict()
    data["layout"] = layout
    path = tmp_path / "d.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=place.replace(".", r"\.")):
        blockflow.load(path)


def test_infinite_positions_are_refused():
    data = nested().to_dict()
    data["layout"] = {"positions": {"loop": [float("inf"), 0]}}
    with pytest.raises(FileFormatError, match="finite"):
        blockflow.Diagram.from_dict(data)
