"""to_python: the generated script builds a diagram whose to_dict() equals the original's."""

import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from file_cases import BLOCKS, examples, one_block

import blocks
from blockflow import Diagram, FileFormatError
from blockflow.io.convert import to_python

ROOT = Path(__file__).parents[3]


def rebuilt(source: str, tmp_path) -> Diagram:
    path = tmp_path / "script.py"
    path.write_text(source)
    return runpy.run_path(str(path))["d"]          # run_name is not "__main__": the footer does not run


@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_every_library_block(name, tmp_path):
    d = one_block(BLOCKS[name]())
    assert rebuilt(to_python(d), tmp_path).to_dict() == d.to_dict()


EXAMPLES = examples()


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_diagrams(name, tmp_path):
    d = EXAMPLES[name][0]()
    source = to_python(d)
    assert source.count("= Diagram()") == 1 + sum(1 for n in d.blocks.values() if isinstance(n, Diagram))
    assert rebuilt(source, tmp_path).to_dict() == d.to_dict()


def test_literals_settings_and_edited_defaults(tmp_path):
    d = Diagram()
    d.add("r", blocks.Source("0.5*sin(16.1*t)"))
    d.add("k", blocks.Gain(np.array([[2.0]])))
    d.connect("r.y", "k.u")
    data = d.to_dict(settings={"tspan": [0, 2], "t_eval": np.linspace(0, 2, 5), "params": {"k.k": 3.0},
                               "rtol": 1e-9, "method": "RK45"})
    data["blocks"]["k"]["params"]["k"] = [[4.5]]            # edited in the file: the block's new default
    source = to_python(json.loads(json.dumps(data)))
    assert "blocks.Source(func='0.5*sin(16.1*t)')" in source
    assert "np.array([[2.0]])" in source and "with_defaults(" in source
    assert "np.array([0.0, 0.5, 1.0, 1.5, 2.0])" in source
    assert "res = simulate(d, **settings)" in source
    back = rebuilt(source, tmp_path)
    assert back.to_dict() == Diagram.from_dict(data).to_dict()
    assert back.blocks["k"].param_values()["k"].tolist() == [[4.5]]
    assert back.settings["params"] == {"k.k": 3.0}


def test_the_script_runs_as_a_program(tmp_path):
    d = Diagram()
    d.add("r", blocks.Step(1.0))
    d.add("plant", blocks.TransferFunction([2.0], [1.0, 1.0]))
    d.connect("r.y", "plant.u")
    d.settings = {"tspan": [0, 3]}
    path = tmp_path / "script.py"
    path.write_text(to_python(d))
    done = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, cwd=ROOT, timeout=300,
                          env={"PYTHONPATH": str(ROOT), "PATH": "", "MPLBACKEND": "Agg"})
    assert done.returncode == 0, done.stderr
    assert "success" in done.stdout


def test_refusals():
    d = Diagram()
    d.add("r", blocks.Source(lambda t: t))
    with pytest.raises(FileFormatError, match=r"blocks.r.args.func: a lambda cannot be written"):
        to_python(d)
    with pytest.raises(FileFormatError, match=r"blocks.k.type: no block type 'Nope'"):
        to_python({"format": 1, "blocks": {"k": {"type": "Nope"}}})
    with pytest.raises(FileFormatError, match="expected a Diagram or the dict"):
        to_python("d = 1")
