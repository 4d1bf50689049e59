"""Loading never executes code: hostile and broken files are refused with the place in the file.

Each case would create the file SENTINEL if anything in it ran; the test
asserts the FileFormatError, its place, and that the sentinel is absent.
"""

import json

import pytest

from blockflow import FileFormatError, load

yaml = pytest.importorskip("yaml")

PAYLOAD = "__import__('pathlib').Path('{sentinel}').write_text('ran')"


def base() -> dict:
    """A valid file: a source driving a gain."""
    return {"format": 1,
            "blocks": {"r": {"type": "Source", "args": {"func": "sin(3*t)"}},
                       "k": {"type": "Gain", "args": {"k": 2.0}}},
            "wires": [["r.y", "k.u"]]}


def with_source(func) -> dict:
    data = base()
    data["blocks"]["r"]["args"]["func"] = func
    return data


def cases(sentinel: str) -> dict:
    """name -> (file data or YAML text, the place the error names, a pattern of its message)."""
    code = PAYLOAD.format(sentinel=sentinel)
    plain = f"open('{sentinel}', 'w')"          # no dunder: refused for its structure
    unknown_type = base()
    unknown_type["blocks"]["k"]["type"] = "os.system"
    dunder_type = base()
    dunder_type["blocks"]["k"] = {"type": "__builtins__", "args": {"k": code}}
    newer = {**base(), "format": 2}
    no_format = base()
    del no_format["format"]
    no_type = base()
    no_type["blocks"]["k"] = {"args": {"k": 2.0}}
    bad_port = base()
    bad_port["wires"] = [["r.y", "k.nope"]]
    bad_args = base()
    bad_args["blocks"]["k"]["args"] = [code]
    bad_param = base()
    bad_param["blocks"]["k"]["params"] = {"k": code}
    unknown_arg = base()
    unknown_arg["blocks"]["k"]["args"] = {"k": 2.0, "__class__": code}
    unknown_tag = base()
    unknown_tag["blocks"]["k"]["args"] = {"k": {"pickle": "gASV..."}}
    bad_tf = base()
    bad_tf["blocks"]["k"] = {"type": "TransferFunction", "args": {"num": {"tf": {"num": [1.0, 2.0, code],
                                                                                  "den": [1.0, 1.0]}}}}
    bad_setting = {**base(), "settings": {"tspan": [0, 1], "callback": code}}
    return {
        "expression calling __import__": (with_source(code), "blocks.r.args",
                                          r"'__import__' is not a name of the language"),
        "expression attribute chain": (with_source("sin.__globals__['__builtins__']"), "blocks.r.args",
                                       r"attribute access"),
        "expression lambda": (with_source(f"(lambda: {plain})()"), "blocks.r.args", r"a lambda is code"),
        "expression comprehension": (with_source(f"[{plain} for x in [1]]"), "blocks.r.args", r"comprehensions"),
        "expression calling open": (with_source(plain), "blocks.r.args", r"'open' is not a function of the language"),
        "tagged expression": (with_source({"expr": code}), "blocks.r.args.func.expr", r"'__import__'"),
        "unregistered function": (with_source({"function": "os.system"}), "blocks.r.args.func.function",
                                  r"no function 'os.system' is registered"),
        "unknown block type": (unknown_type, "blocks.k.type", r"no block type 'os.system' is registered"),
        "dunder block type": (dunder_type, "blocks.k.type", r"no block type '__builtins__'"),
        "newer format": (newer, "format", r"format 2, newer than the 1"),
        "missing format": (no_format, "format", r"missing"),
        "missing type": (no_type, "blocks.k", r"expected a dict with a 'type'"),
        "wire to an unknown port": (bad_port, "wires[0]", r"Gain 'k' has no input 'nope'"),
        "arguments not a dict": (bad_args, "blocks.k.args", r"expected a dict of the constructor's keyword"),
        "parameter a string": (bad_param, "blocks.k.params.k", r"expected a number or an array"),
        "unknown constructor argument": (unknown_arg, "blocks.k.args", r"unexpected keyword argument '__class__'"),
        "unknown tag": (unknown_tag, "blocks.k.args.k", r"no value a file holds"),
        "code in a transfer function": (bad_tf, "blocks.k.args.num.tf.num[2]", r"expected a float element"),
        "unknown setting": (bad_setting, "settings.callback", r"unknown run setting 'callback'"),
        "YAML python/object tag": (f"!!python/object/apply:os.system ['touch {sentinel}']\n", None,
                                   r"not a safe YAML diagram file"),
        "YAML python/name in a value": ("format: 1\nblocks:\n  k: {type: Gain, args: {k: !!python/name:os.system }}\n",
                                        None, r"not a safe YAML diagram file"),
        "YAML alias bomb": ("format: 1\na: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n"
                            "c: &c [*b, *b, *b, *b, *b, *b, *b, *b]\nblocks: {}\n", None, r"YAML aliases"),
        "repeated key": ('{"format": 1, "blocks": {"k": {"type": "Gain", "args": {"k": 1.0}}, '
                         '"k": {"type": "Gain", "args": {"k": 2.0}}}}', None, r"the key 'k' appears twice"),
        "nested too deeply": ('{"format": 1, "blocks": ' + "[" * 100_000 + "]" * 100_000 + "}", None,
                              r"nested too deeply|expected a dict of name -> block"),
        "power bomb": (with_source("9**9**9**9"), "blocks.r.args", r"OverflowError|result out of range|overflow"),
    }


NAMES = sorted(cases("x"))


@pytest.mark.parametrize("name", NAMES)
def test_hostile_file_is_refused_and_nothing_runs(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sentinel = tmp_path / "SENTINEL"
    data, place, pattern = cases(str(sentinel))[name]
    text = data if isinstance(data, str) else json.dumps(data)
    yaml_text = isinstance(data, str) and not text.lstrip().startswith("{")
    path = tmp_path / ("hostile.yaml" if yaml_text else "hostile.json")
    path.write_text(text)
    with pytest.raises(FileFormatError, match=pattern) as info:
        load(path)
    assert str(path) in str(info.value)
    if place is not None:
        assert info.value.place == place
        assert f": {place}: " in str(info.value)
    assert not sentinel.exists()
    assert not (tmp_path / "ran").exists()


def test_there_are_at_least_twelve_distinct_cases():
    assert len(NAMES) >= 12


def test_a_valid_file_loads(tmp_path):
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(base()))
    d = load(path)
    assert list(d.blocks) == ["r", "k"] and d.settings == {}


def test_numbers_too_big_for_a_file(tmp_path):
    path = tmp_path / "big.json"
    path.write_text('{"format": 1, "blocks": {"c": {"type": "Constant", "args": {"value": ' + "9" * 5000 + "}}}}")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        load(path)
    path.write_text(json.dumps({"format": 1, "blocks": {"c": {"type": "Constant", "args": {
        "value": {"dtype": "int", "array": [10**30]}}}}}))
    with pytest.raises(FileFormatError, match=r"blocks.c.args.value.array: not a rectangular array of numbers"):
        load(path)
