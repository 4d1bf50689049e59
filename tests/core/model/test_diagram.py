"""Diagram building: add, connect, replace, expose; each wiring error."""

import networkx as nx
import pytest
from toy_blocks import Add, Const, Lag, Scale

from blockflow import (
    Diagram,
    DuplicateNameError,
    WidthMismatchError,
    WiringError,
)


def make():
    d = Diagram()
    d.add("src", Const(1.0))
    d.add("lag", Lag())
    d.connect("src.y", "lag.u")
    return d


def test_wires_are_recorded():
    d = make()
    assert d.wires == [("src.y", "lag.u")]
    assert d.source_of("lag.u") == "src.y"
    assert list(d.blocks) == ["src", "lag"]


def test_unknown_block_lists_the_blocks():
    d = make()
    with pytest.raises(WiringError, match=r"no block 'lagg' in this diagram; blocks are \['src', 'lag'\]"):
        d.connect("src.y", "lagg.u")


def test_unknown_port_lists_the_ports():
    d = make()
    with pytest.raises(WiringError, match=r"Lag 'lag' has no input 'v'; its inputs are \['u'\]"):
        d.connect("src.y", "lag.v")


def test_output_used_as_input_gets_a_hint():
    d = make()
    with pytest.raises(WiringError, match="'lag.y' is an output; wires go from an output to an input"):
        d.connect("src.y", "lag.y")


def test_malformed_reference():
    d = make()
    with pytest.raises(WiringError, match="expected 'block.port'"):
        d.connect("src", "lag.u")


def test_width_mismatch_names_both_ports_and_widths():
    d = Diagram()
    d.add("plant", Lag(width=3))
    d.add("sensor", Lag(width=1))
    with pytest.raises(WidthMismatchError, match=r"width mismatch: 'plant.y' \(width 3\) -> 'sensor.u' \(width 1\)"):
        d.connect("plant.y", "sensor.u")


def test_input_wired_twice():
    d = make()
    d.add("other", Const(2.0))
    with pytest.raises(WiringError, match="input 'lag.u' is already wired from 'src.y'"):
        d.connect("other.y", "lag.u")


def test_duplicate_block_name():
    d = make()
    with pytest.raises(DuplicateNameError, match="a block named 'lag' already exists"):
        d.add("lag", Lag())


def test_add_rejects_non_blocks_and_bad_names():
    d = Diagram()
    with pytest.raises(WiringError, match="expected a blockflow Block or Diagram"):
        d.add("x", 3.0)
    with pytest.raises(Exception, match="not valid"):
        d.add("a.b", Lag())


def test_fan_out_is_allowed():
    d = make()
    d.add("lag2", Lag())
    d.connect("src.y", "lag2.u")
    assert len(d.wires) == 2


def test_replace_keeps_wiring_and_allows_other_state_count():
    d = make()
    d.add("sink", Lag())
    d.connect("lag.y", "sink.u")
    d.replace("lag", Lag(width=1, tau=3.0))
    assert d.wires == [("src.y", "lag.u"), ("lag.y", "sink.u")]


def test_replace_checks_ports_and_widths():
    d = make()
    with pytest.raises(WidthMismatchError, match="'lag.u': wired with width 1, the new Lag has width 2"):
        d.replace("lag", Lag(width=2))
    with pytest.raises(WiringError, match="input 'lag.u' is wired, but the new Add has no input 'u'"):
        d.replace("lag", Add())
    with pytest.raises(WiringError, match="no block 'nope'"):
        d.replace("nope", Lag())


def test_replace_inside_subsystem_by_dotted_name():
    inner = Diagram()
    inner.add("plant_model", Lag())
    inner.expose_input("u", "plant_model.u")
    inner.expose_output("y", "plant_model.y")
    outer = Diagram()
    outer.add("src", Const(1.0))
    outer.add("loop", inner)
    outer.connect("src.y", "loop.u")
    new = Lag(tau=5.0)
    old = inner.blocks["plant_model"]
    outer.replace("loop.plant_model", new)
    assert outer.blocks["loop"].blocks["plant_model"] is new
    assert inner.blocks["plant_model"] is old          # the user's diagram is not changed behind their back
    with pytest.raises(WiringError, match="'src' is a Const, not a subsystem"):
        outer.replace("src.x", Lag())


def test_expose_checks():
    d = Diagram()
    d.add("a", Lag())
    d.add("b", Lag(width=2))
    with pytest.raises(WidthMismatchError, match="different widths"):
        d.expose_input("u", ["a.u", "b.u"])
    d.expose_input("u", "a.u")
    with pytest.raises(DuplicateNameError, match="already exposed"):
        d.expose_input("u", "b.u")
    with pytest.raises(WiringError, match="already driven by the exposed input 'u'"):
        d.expose_input("v", "a.u")
    with pytest.raises(WiringError, match="has no output 'z'"):
        d.expose_output("y", "a.z")
    d.expose_output("y", "b.y")
    assert d.input_widths() == {"u": 1} and d.output_widths() == {"y": 2}


def test_subsystem_cannot_contain_itself():
    d = Diagram()
    with pytest.raises(WiringError, match="cannot contain itself"):
        d.add("me", d)
    # A diagram is added as a copy, so no cycle can arise: d now holds a copy
    # of outer, whose copy of d was taken before.
    outer = Diagram()
    outer.add("inner", d)
    d.add("outer", outer)
    assert list(d.blocks["outer"].blocks["inner"].blocks) == []


def test_port_graph_has_wires_and_feedthrough():
    d = Diagram()
    d.add("g", Scale())
    d.add("lag", Lag())
    d.connect("g.y", "lag.u")
    d.connect("lag.y", "g.u")
    g = d.graph
    assert set(g.edges) == {("g.u", "g.y"), ("g.y", "lag.u"), ("lag.y", "g.u")}
    assert nx.is_directed_acyclic_graph(g)


def test_print_lists_blocks_wires_and_subsystems():
    inner = Diagram()
    inner.add("plant_model", Lag())
    inner.expose_input("u", "plant_model.u")
    d = make()
    d.add("loop", inner)
    text = str(d)
    for piece in ("src: Const", "lag: Lag(u[1] -> y[1]; states x[1])", "src.y -> lag.u",
                  "loop: subsystem", "plant_model: Lag", "input u -> plant_model.u"):
        assert piece in text
    assert repr(inner) == "Diagram(1 blocks, 0 wires; inputs u; outputs -)"
