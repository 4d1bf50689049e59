"""The registry: library blocks by class name, user blocks, entry points, functions."""

import importlib.metadata

import pytest

import blocks
from blockflow import (
    Block,
    BlockflowError,
    Diagram,
    DuplicateNameError,
    FileFormatError,
    load,
    register_block,
    register_function,
    save,
)
from blockflow.io import registry


class Twice(Block):
    """y = 2 u (a user block for these tests)."""

    def __init__(self, width: int = 1) -> None:
        super().__init__()
        self.add_input("u", width)
        self.add_output("y", width)

    def output(self, t, x, u, p):
        return {"y": 2 * u["u"]}


@pytest.fixture
def clean(monkeypatch):
    """The registry's tables as they are, restored after the test."""
    monkeypatch.setattr(registry, "_blocks", dict(registry.registered_blocks()))
    monkeypatch.setattr(registry, "_functions", dict(registry._functions))
    monkeypatch.setattr(registry, "_loaded", dict(registry._loaded))
    monkeypatch.setattr(registry, "_broken", {})


def test_every_library_block_by_class_name():
    found = registry.registered_blocks()
    for name in blocks.__all__:
        assert found[name] is getattr(blocks, name)
        assert registry.block_class(name) is getattr(blocks, name)
    assert registry.type_name(blocks.Gain(2.0)) == "Gain"


def test_register_block_plain_named_and_as_decorator(clean):
    assert register_block(Twice) is Twice and registry.block_class("Twice") is Twice
    register_block(Twice)                                          # the same class again: fine
    assert register_block(name="tests.Double")(Twice) is Twice
    assert registry.block_class("tests.Double") is Twice

    @register_block
    class Thrice(Twice):
        pass

    assert registry.registered_blocks()["Thrice"] is Thrice


def test_register_block_refusals(clean):
    with pytest.raises(BlockflowError, match="expected a subclass of blockflow.Block"):
        register_block(Twice())
    with pytest.raises(BlockflowError, match="expected a subclass"):
        register_block(int)
    with pytest.raises(DuplicateNameError, match="'Gain' already names blocks.math.Gain"):
        register_block(Twice, "Gain")
    with pytest.raises(BlockflowError, match="name 'my block' is not valid"):
        register_block(Twice, "my block")
    with pytest.raises(BlockflowError, match="'__class__' is not valid"):
        register_block(Twice, "__class__")
    with pytest.raises(BlockflowError, match="'Diagram' is the type of a subsystem"):
        register_block(Twice, "Diagram")


def test_a_user_block_round_trips_once_registered(clean, tmp_path):
    d = Diagram()
    d.add("src", blocks.Constant([1.0, 2.0]))
    d.add("twice", Twice(width=2))
    d.connect("src.y", "twice.u")
    with pytest.raises(FileFormatError, match=r"blocks.twice: the block class .*Twice is not registered.*"
                                              r"register_block\(Twice\)"):
        save(d, tmp_path / "d.json")
    assert not (tmp_path / "d.json").exists()                      # nothing written
    register_block(Twice)
    save(d, tmp_path / "d.json")
    back = load(tmp_path / "d.json")
    assert type(back.blocks["twice"]) is Twice and back.blocks["twice"].inputs["u"].width == 2


def test_unknown_type_lists_the_known_ones(clean):
    with pytest.raises(KeyError, match=r"no block type 'Nope' is registered; library and registered types are "
                                       r"\['Abs', "):
        registry.block_class("Nope")


class _Point:
    """A stand-in for an importlib.metadata entry point."""

    def __init__(self, name, value, obj):
        self.name, self.value, self._obj = name, value, obj

    def load(self):
        if isinstance(self._obj, Exception):
            raise self._obj
        return self._obj


def test_entry_points_are_read_once_on_the_first_lookup_that_needs_them(clean, monkeypatch):
    calls = []

    def points(group):
        calls.append(group)
        return [_Point("plugin.Twice", "plugin:Twice", Twice),
                _Point("plugin.Broken", "plugin:Broken", ImportError("no module named plugin"))]

    monkeypatch.setattr(registry, "entry_points", points)
    monkeypatch.setitem(registry._loaded, "entry_points", False)
    assert registry.block_class("Gain") is blocks.Gain and calls == []       # a library name: not read
    assert registry.block_class("plugin.Twice") is Twice and calls == ["blockflow.blocks"]
    with pytest.raises(KeyError, match=r"entry points that failed to load: \{'plugin.Broken': "
                                       r"'plugin:Broken: ImportError: no module named plugin'\}"):
        registry.block_class("plugin.Broken")
    assert calls == ["blockflow.blocks"]                                      # read once


def test_the_real_entry_point_group_is_queried():
    assert registry.ENTRY_POINT_GROUP == "blockflow.blocks"
    assert isinstance(list(importlib.metadata.entry_points(group=registry.ENTRY_POINT_GROUP)), list)


def test_register_function(clean, tmp_path):
    def bump(t):
        return 1.0 + 0.0 * t

    assert register_function("tests.bump", bump) is bump
    assert registry.registered_function("tests.bump") is bump and registry.function_name(bump) == "tests.bump"
    with pytest.raises(DuplicateNameError, match="'tests.bump' already names"):
        register_function("tests.bump", lambda t: t)
    with pytest.raises(BlockflowError, match="expected a function"):
        register_function("tests.x", 3.0)
    d = Diagram()
    d.add("r", blocks.Source(bump))
    save(d, tmp_path / "f.json")
    assert '"function": "tests.bump"' in (tmp_path / "f.json").read_text()
    assert load(tmp_path / "f.json").blocks["r"].func is bump
