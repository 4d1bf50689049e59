"""What `blockflow blocks` shows, for every library block."""

import inspect

import pytest

import blocks
from blockflow import Block
from blockflow.io.catalog import default_instance, describe, details, one_entry, parse_sections


@pytest.mark.parametrize("name", blocks.__all__)
def test_every_library_block_is_described(name):
    cls = getattr(blocks, name)
    if not (isinstance(cls, type) and issubclass(cls, Block)):
        pytest.skip(f"{name} is not a block class")
    info = describe(name, cls)
    assert info.summary == inspect.getdoc(cls).splitlines()[0]
    assert info.signature.startswith(f"{name}(")
    ports = info.sections["Ports"]
    assert ports and all(e.kind in ("input", "output") for e in ports), ports
    # the documented arguments are the constructor's (tests/core/test_docstrings.py holds the docstrings to it)
    documented = [n.strip() for e in info.sections.get("Parameters", []) for n in e.names.split(",")]
    assert documented == list(inspect.signature(cls).parameters)
    text = one_entry(info)
    assert text.splitlines()[0] == f"{name}: {info.summary.replace('``', '`')}"
    assert "ports: " in text and "arguments: " in text
    assert details(info).startswith(f"{name} ({cls.__module__}.{cls.__qualname__})")


def test_details_of_a_default_instance_list_its_declarations():
    text = details(describe("Sum", blocks.Sum))
    assert "Sum(signs='++', width=1)" in text
    assert "ports: u0[1] (input), u1[1] (input), y[1] (output)" in text
    text = details(describe("Sensor", blocks.Sensor))        # needs tau: no default instance
    assert "With the default arguments" not in text and "tau : time constant" in text
    assert "parameters (blockflow run --set BLOCK.NAME=VALUE): " in details(describe("Integrator",
                                                                                      blocks.Integrator))


def test_a_user_block_without_sections_is_described_from_an_instance():
    class Doubler(Block):
        """Twice the input."""

        def __init__(self, width: int = 2):
            super().__init__()
            self.add_input("u", width)
            self.add_output("y", width)
            self.add_param("k", 2.0)

        def output(self, t, x, u, p):
            return {"y": p["k"] * u["u"]}

    assert isinstance(default_instance(Doubler), Doubler)
    text = one_entry(describe("Doubler", Doubler))
    assert text.splitlines() == ["Doubler: Twice the input.", "    Doubler(width=2)",
                                 "    ports: u[2] (input), y[2] (output)"]
    assert "parameters (blockflow run --set BLOCK.NAME=VALUE): k=2" in details(describe("Doubler", Doubler))


def test_sections_keep_continuation_lines():
    summary, body, sections = parse_sections("One line.\n\nx' = u\n\nPorts\n-----\nu : input, width 1,\n"
                                             "    more text\ny : output\n\nNotes\n-----\nskipped\n")
    assert summary == "One line." and body == "x' = u"
    assert [(e.names, e.text, e.kind) for e in sections["Ports"]] == [("u", "input, width 1, more text", "input"),
                                                                       ("y", "output", "output")]
    assert "Notes" not in sections
