"""Garbage in a file is a FileFormatError (or a valid diagram), never another exception."""

import copy
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import blocks
from blockflow import Diagram, FileFormatError
from blockflow.io.convert import to_python

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False)
    | st.sampled_from(["", "Gain", "Diagram", "sin(t)", "u[0]", "__import__", "k.u", "r.y", "array", "expr",
                       "tf", "function", "float", "inf", "block", "type", "args"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(["format", "blocks", "wires", "inputs", "outputs", "settings", "type", "args", "params",
                         "states", "k", "r", "func", "array", "dtype", "shape", "expr", "tf", "num", "den", "dt",
                         "tspan", "float", "block", "dict", "function"]), inner, max_size=4),
    max_leaves=12)


def valid() -> dict:
    inner = Diagram()
    inner.add("plant", blocks.TransferFunction([2.0], [1.0, 1.0]))
    inner.expose_input("u", "plant.u")
    inner.expose_output("y", "plant.y")
    d = Diagram()
    d.add("r", blocks.Source("sin(3*t)"))
    d.add("k", blocks.Gain(2.0))
    d.add("loop", inner)
    d.connect("r.y", "k.u")
    d.connect("k.y", "loop.u")
    return d.to_dict(settings={"tspan": [0, 1], "params": {"k.k": 3.0}})


def paths(data, prefix=()):
    """Every place in ``data``: tuples of keys and indices."""
    yield prefix
    if isinstance(data, dict):
        for k, v in data.items():
            yield from paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from paths(v, (*prefix, i))


PLACES = list(paths(valid()))


def accepted_or_refused(data) -> None:
    try:
        d = Diagram.from_dict(data)
    except FileFormatError:
        return
    json.dumps(d.to_dict())                     # what loads is a diagram that can be written again
    to_python(d)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(JSON)
def test_random_data(data):
    accepted_or_refused(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PLACES[1:]), JSON)
def test_a_valid_file_with_one_place_replaced(place, garbage):
    data = copy.deepcopy(valid())
    node = data
    for key in place[:-1]:
        node = node[key]
    node[place[-1]] = garbage
    accepted_or_refused(data)


def test_an_array_tag_with_an_unhashable_dtype_is_refused_with_its_place():
    """Found by the test above: ``{"array": None, "dtype": []}`` once raised a bare TypeError."""
    data = copy.deepcopy(valid())
    data["blocks"]["r"]["args"]["func"] = {"array": None, "dtype": []}
    with pytest.raises(FileFormatError, match=r"blocks\.r\.args\.func\.dtype"):
        Diagram.from_dict(data)
