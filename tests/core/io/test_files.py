"""save / load, JSON and YAML: the format, run settings, edited values, refusals."""

import json

import control as ct
import numpy as np
import pytest

import blockflow
import blocks
from blockflow import BlockflowError, Diagram, FileFormatError, OptionalDependencyError, load, save, simulate
from blockflow.io import encoding, files
from blockflow.io.format import FORMAT

yaml = pytest.importorskip("yaml")


def loop() -> Diagram:
    """A step into a plant inside a subsystem with exposed ports."""
    inner = Diagram()
    inner.add("plant", blocks.TransferFunction([2.0], [1.0, 1.0]))
    inner.add("k", blocks.Gain(0.5))
    inner.connect("plant.y", "k.u")
    inner.expose_input("u", "plant.u")
    inner.expose_output("y", "k.y")
    d = Diagram()
    d.add("r", blocks.Step(1.0))
    d.add("sub", inner)
    d.connect("r.y", "sub.u")
    return d


def test_the_dict_layout():
    data = loop().to_dict()
    assert list(data) == ["format", "blocks", "wires"] and data["format"] == FORMAT == 1
    assert list(data["blocks"]) == ["r", "sub"]
    assert data["blocks"]["r"] == {"type": "Step", "args": {"time": 1.0},
                                   "params": {"time": 1.0, "initial": 0.0, "final": 1.0}}
    sub = data["blocks"]["sub"]
    assert sub["type"] == "Diagram" and sub["inputs"] == {"u": ["plant.u"]} and sub["outputs"] == {"y": "k.y"}
    assert sub["wires"] == [["plant.y", "k.u"]] and data["wires"] == [["r.y", "sub.u"]]
    assert json.loads(json.dumps(data)) == data                       # plain JSON data


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".yml"])
def test_save_load_and_settings(suffix, tmp_path):
    d = loop()
    settings = {"tspan": [0, 4], "method": "RK45", "rtol": 1e-9, "atol": 1e-12, "t_eval": np.linspace(0, 4, 9),
                "params": {"sub.k.k": 0.25}, "keep": ["sub.y"]}
    save(d, tmp_path / f"loop{suffix}", settings=settings)
    back = load(tmp_path / f"loop{suffix}")
    assert str(back) == str(d)
    assert set(back.settings) == set(settings) and back.settings["params"] == {"sub.k.k": 0.25}
    assert np.array_equal(back.settings["t_eval"], settings["t_eval"]) and d.settings == {}
    ran = simulate(back, **back.settings)                                 # the CLI's call
    want = simulate(d, **settings)
    assert np.array_equal(ran.t, want.t) and np.array_equal(ran.x, want.x)
    copied = back.copy()
    assert list(copied.settings) == list(back.settings) and copied.settings["keep"] == ["sub.y"]
    assert np.array_equal(copied.settings["t_eval"], back.settings["t_eval"])
    copied.settings["params"]["sub.k.k"] = 9.0
    assert back.settings["params"]["sub.k.k"] == 0.25                     # an independent copy


def test_settings_on_the_diagram_are_written_and_overridden(tmp_path):
    d = loop()
    d.settings = {"tspan": [0, 1], "seed": 3}
    save(d, tmp_path / "a.json")
    assert load(tmp_path / "a.json").settings == {"tspan": [0, 1], "seed": 3}
    save(d, tmp_path / "b.json", settings={"tspan": [0, 2]})
    assert load(tmp_path / "b.json").settings == {"tspan": [0, 2]}
    assert "settings" not in loop().to_dict() and load_text({"format": 1, "blocks": {}}).settings == {}


def load_text(data, tmp_path=None):
    return Diagram.from_dict(json.loads(json.dumps(data)))


def test_simulate_never_reads_the_settings():
    d = loop()
    d.settings = {"tspan": [0, 1], "rtol": 1e-3, "params": {"sub.k.k": 100.0}}
    a, b = simulate(d, (0, 2)), simulate(loop(), (0, 2))
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x)


def test_settings_refusals(tmp_path):
    with pytest.raises(FileFormatError, match=r"settings.callback: unknown run setting 'callback'"):
        save(loop(), tmp_path / "x.json", settings={"callback": print})
    with pytest.raises(FileFormatError, match=r"settings.tspan: got \[0\], expected \[t0, t1\]"):
        load_text({"format": 1, "blocks": {}, "settings": {"tspan": [0]}})
    with pytest.raises(FileFormatError, match=r"settings.seed: got 1.5, expected an integer"):
        load_text({"format": 1, "blocks": {}, "settings": {"seed": 1.5}})
    assert not (tmp_path / "x.json").exists()


def test_an_edited_parameter_becomes_the_default(tmp_path):
    data = loop().to_dict()
    data["blocks"]["sub"]["blocks"]["plant"]["params"]["num"] = [0.0, 6.0]       # 6/(s+1): the realisation follows
    data["blocks"]["sub"]["blocks"]["plant"]["states"] = {"x": [0.5]}
    data["blocks"]["r"]["params"]["final"] = 2.0
    (tmp_path / "e.json").write_text(json.dumps(data))
    back = load(tmp_path / "e.json")
    want = Diagram()
    want.add("r", blocks.Step(1.0, final=2.0))
    inner = loop().blocks["sub"]
    inner.replace("plant", blocks.TransferFunction([6.0], [1.0, 1.0], x0=0.5))
    want.add("sub", inner)
    want.connect("r.y", "sub.u")
    a, b = simulate(back, (0, 3)), simulate(want, (0, 3))
    assert np.array_equal(a.t, b.t) and np.array_equal(a.x, b.x)
    assert back.blocks["sub"].blocks["plant"].param_values()["B"].tolist() == [[6.0]]


@pytest.mark.parametrize("edit, place, match", [
    (("r", "params", "final"), "blocks.r", r"Step parameter 'final': got 'x'|expected a number"),
    (("r", "params", "nope"), "blocks.r.params.nope", r"Step has no param 'nope'; it has \['time', 'initial'"),
    (("r", "states", "x"), "blocks.r.states.x", r"Step has no state 'x'"),
])
def test_edited_values_are_checked(edit, place, match):
    data = loop().to_dict()
    name, section, key = edit
    data["blocks"][name].setdefault(section, {})[key] = "x" if key == "final" else 1.0
    with pytest.raises(FileFormatError, match=match) as info:
        Diagram.from_dict(data)
    assert info.value.place.startswith(place)


def test_an_edit_that_breaks_a_rule_between_parameters():
    d = Diagram()
    d.add("sat", blocks.Saturation(-1.0, 1.0))
    data = d.to_dict()
    data["blocks"]["sat"]["params"]["lower"] = 2.0
    with pytest.raises(FileFormatError, match=r"blocks.sat: Saturation: .*lower=2 and upper=1.*lower < upper"):
        Diagram.from_dict(data)


def test_save_refuses_a_lambda_naming_block_and_argument(tmp_path):
    d = loop()
    d.replace("sub.k", blocks.Function(lambda u: 2 * u))
    with pytest.raises(FileFormatError, match=r"save '.*bad.json': blocks.sub.blocks.k.args.func: a lambda cannot be "
                                              r"written to a file .*expression string .*register_function"):
        save(d, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()

    def local(t):
        return t
    d2 = Diagram()
    d2.add("r", blocks.Source(local))
    with pytest.raises(FileFormatError, match=r"the function .*local, which is not registered"):
        d2.to_dict()


def test_values_in_the_file():
    cases = [float("inf"), -np.inf, np.array([[1, 2], [3, 4]]), np.array([True, False]), np.zeros((0, 2)),
             {"a": 1.5}, (1, 2), blockflow.expression("sin(t)"), ct.tf([1.0], [1.0, 2.0], 0.1),
             ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]]), blocks.Gain(3.0), np.float64(0.1), np.int64(3)]
    for value in cases:
        data = encoding.encode(value, "v")
        json.dumps(data, allow_nan=False)
        back = encoding.decode(json.loads(json.dumps(data)), "v")
        if isinstance(value, np.ndarray):
            assert back.dtype == value.dtype and back.shape == value.shape and np.array_equal(back, value)
        elif isinstance(value, ct.TransferFunction | ct.StateSpace):
            assert type(back) is type(value) and back.dt == value.dt
            assert np.array_equal(ct.ss(back).A, ct.ss(value).A)
        elif isinstance(value, blocks.Gain):
            assert type(back) is blocks.Gain and back.param_values()["k"] == 3.0
        elif isinstance(value, tuple):
            assert back == list(value)
        else:
            assert back == value
    assert np.isnan(encoding.decode(encoding.encode(float("nan"), "v"), "v"))
    with pytest.raises(FileFormatError, match=r"v: a complex .* cannot be written"):
        encoding.encode(1j, "v")
    with pytest.raises(FileFormatError, match=r"v\[1\]: a object"):
        encoding.encode([1, object()], "v")


def test_file_refusals(tmp_path, monkeypatch):
    with pytest.raises(FileFormatError, match=r"has the suffix '.txt'; expected .json, .yaml or .yml"):
        save(loop(), tmp_path / "d.txt")
    with pytest.raises(BlockflowError, match="save: got a Step, expected a Diagram"):
        save(blocks.Step(), tmp_path / "d.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(FileFormatError, match=r"not valid JSON"):
        load(tmp_path / "bad.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FileFormatError, match="not UTF-8"):
        load(tmp_path / "bin.json")
    (tmp_path / "top.json").write_text(json.dumps({"format": 1, "blocks": {}, "extra": 1}))
    with pytest.raises(FileFormatError, match=r"extra: unknown key 'extra'"):
        load(tmp_path / "top.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(FileFormatError, match=r"file: got \[1, 2\], expected a dict"):
        load(tmp_path / "list.json")


def test_yaml_without_pyyaml_names_the_extra(tmp_path, monkeypatch):
    real = files.importlib.import_module

    def no_yaml(name, *args):
        if name == "yaml":
            raise ImportError("No module named 'yaml'")
        return real(name, *args)

    monkeypatch.setattr(files.importlib, "import_module", no_yaml)
    with pytest.raises(OptionalDependencyError, match=r'pip install -e "\.\[yaml\]"'):
        save(loop(), tmp_path / "d.yaml")
    save(loop(), tmp_path / "d.json")                     # JSON needs nothing
    (tmp_path / "d.yml").write_text("format: 1\nblocks: {}\n")
    with pytest.raises(ImportError, match=r"\[yaml\]"):
        load(tmp_path / "d.yml")


def test_yaml_is_readable_text(tmp_path):
    save(loop(), tmp_path / "d.yaml", settings={"tspan": [0, 5]})
    text = (tmp_path / "d.yaml").read_text()
    assert text.startswith("format: 1\nblocks:\n  r:\n    type: Step\n")
    assert "settings:\n  tspan: [0, 5]\n" in text and "!!" not in text


def test_json_is_indented_with_short_values_on_one_line(tmp_path):
    from examples.mrac import rohrs_diagram

    d = rohrs_diagram()
    save(d, tmp_path / "r.json")
    text = (tmp_path / "r.json").read_text()
    assert json.loads(text) == d.to_dict()
    lines = text.splitlines()
    assert lines[:3] == ['{', '  "format": 1,', '  "blocks": {']
    assert '    "n": {"type": "Source", "args": {"func": "0.5*sin(16.1*t)"}},' in lines
    assert max(len(line) for line in lines) <= 110
