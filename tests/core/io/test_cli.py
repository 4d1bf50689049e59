"""The command line, run as ``python -m blockflow`` in a subprocess (and in process where that is enough).

Each subprocess pays blockflow's import (about a second), so the cases that
only need the parser or the error path run ``main()`` in process.
"""

import csv
import os
import subprocess
import sys
from pathlib import Path

import file_cases
import numpy as np
import pytest

import blockflow
from blockflow import Block, Diagram, simulate
from blockflow.io.cli import main
from blocks import Constant, Gain, Integrator, TransferFunction

ROOT = Path(__file__).resolve().parents[3]


def cli(*args, cwd):
    """``python -m blockflow ARGS`` with the repository on the path; the completed process."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("MPLBACKEND", "Agg")
    return subprocess.run([sys.executable, "-m", "blockflow", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def lag_loop() -> Diagram:
    """file_cases' lag loop with the plant's output exposed as y."""
    d = file_cases.lag_loop()
    d.expose_output("y", "plant.y")
    return d


SETTINGS = {"tspan": [0.0, 3.0], "t_eval": np.linspace(0, 3, 31).tolist(), "rtol": 1e-9, "atol": 1e-12}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A folder with the lag loop saved (with settings), a diverging loop and broken files."""
    where = tmp_path_factory.mktemp("cli")
    blockflow.save(lag_loop(), where / "loop.json", settings=SETTINGS)
    runaway = Diagram()                          # x' = 3 x from x = 1: past the bound 1e6 before t = 10
    runaway.add("i", Integrator(initial=1.0))
    runaway.add("k", Gain(3.0))
    runaway.connect("i.y", "k.u")
    runaway.connect("k.y", "i.u")
    blockflow.save(runaway, where / "runaway.json", settings={"tspan": [0.0, 10.0]})
    unwired = Diagram()
    unwired.add("r", Constant(1.0))
    unwired.add("p", TransferFunction([1.0], [1.0, 1.0]))
    blockflow.save(unwired, where / "unwired.json", settings={"tspan": [0.0, 1.0]})
    text = (where / "loop.json").read_text().replace('"TransferFunction"', '"__import__"', 1)
    (where / "hostile.json").write_text(text)
    (where / "bad.json").write_text('{"format": 1, "blocks": {')
    return where


def expected(path, **params):
    d = blockflow.load(path)
    return simulate(d, **{**d.settings, **({"params": params} if params else {})})


def one_error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("blockflow: error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_run_with_set_writes_the_csv_of_simulate_with_params(files):
    done = cli("run", "loop.json", "--set", "gain.k=5", "--out", "res.csv", cwd=files)
    assert done.returncode == 0, done.stderr
    res = expected(files / "loop.json", **{"gain.k": 5.0})
    assert done.stdout.splitlines()[0] == "status: success (integration finished)"
    assert f"nfev:   {res.nfev}" in done.stdout and "wrote res.csv" in done.stdout
    with open(files / "res.csv") as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == list(res.to_dict())
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, 0], res.t)
    np.testing.assert_array_equal(table[:, 1:1 + len(res.state_labels)].T, res.x)
    np.testing.assert_array_equal(table[:, rows[0].index("gain.y")], res.signal("gain.y")[0])
    plain = expected(files / "loop.json")
    assert abs(plain.x[0, -1] - res.x[0, -1]) > 0.1          # --set changed the run: 2/3 -> 5/6


def test_run_writes_npz_and_a_plot(files):
    done = cli("run", "loop.json", "--out", "res.npz", "--plot", "sig.png", cwd=files)
    assert done.returncode == 0, done.stderr
    res = expected(files / "loop.json")
    with np.load(files / "res.npz") as data:
        assert list(data.files) == list(res.to_dict())
        for name, value in res.to_dict().items():
            np.testing.assert_array_equal(data[name], value)
    assert (files / "sig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote sig.png" in done.stdout


def test_run_t_end_method_and_netcdf(files, capsys):
    xr = pytest.importorskip("xarray")
    assert main(["run", str(files / "loop.json"), "--t-end", "1.5", "--method", "LSODA", "--out",
                 str(files / "res.nc")]) == 0
    out = capsys.readouterr().out
    assert "method: LSODA" in out and "span:   0 .. 1.5 s, 16 samples" in out
    with xr.open_dataset(files / "res.nc") as ds:
        np.testing.assert_allclose(ds["time"].values, np.linspace(0, 1.5, 16), rtol=0, atol=1e-12)
        assert ds.attrs["method"] == "LSODA" and ds.attrs["status"] == "success"
        assert list(ds["state"].values) == ["plant.x[0]"]


def test_a_diverging_run_exits_1_and_keeps_its_results(files, capsys):
    assert main(["run", str(files / "runaway.json"), "--out", str(files / "runaway.npz")]) == 1
    assert capsys.readouterr().out.startswith("status: diverged (diverged at t = ")
    with np.load(files / "runaway.npz") as data:
        assert data["t"][-1] < 10.0 and np.all(np.isfinite(data["i.x[0]"]))


def test_check_reports_every_block(files):
    done = cli("check", "loop.json", cwd=files)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.splitlines() == ["ok    compile: 4 blocks, 1 states", "ok    r (Constant)", "ok    error (Sum)",
                                        "ok    gain (Gain)", "ok    plant (TransferFunction)",
                                        "4 blocks checked, 0 failures"]


def test_check_reports_a_wiring_failure(files, capsys):
    assert main(["check", str(files / "unwired.json")]) == 1
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("FAIL  compile: ") and "p.u" in out
    assert out.splitlines()[1:] == ["ok    r (Constant)", "ok    p (TransferFunction)", "2 blocks checked, 1 failure"]


class Leaky(Block):
    """Writes to itself while it runs: breaks the purity rule.

    Ports
    -----
    y : output, width 1

    Parameters
    ----------
    value : the output
    """

    def __init__(self, value: float = 1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_param("value", value)
        self.calls = 0

    def output(self, t, x, u, p):
        self.calls += 1
        return {"y": p["value"] + 0 * np.asarray(t)}


def test_check_reports_a_broken_block_by_hierarchical_name(tmp_path, capsys):
    blockflow.register_block(Leaky, name="tests.Leaky")
    inner = Diagram()
    inner.add("leak", Leaky(2.0))
    inner.expose_output("y", "leak.y")
    d = Diagram()
    d.add("sub", inner)
    d.add("sink", Gain(1.0))
    d.connect("sub.y", "sink.u")
    blockflow.save(d, tmp_path / "leaky.json")
    assert main(["check", str(tmp_path / "leaky.json")]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("ok    compile")
    assert lines[1].startswith("FAIL  sub.leak (Leaky): ") and "purity" in lines[1]
    assert lines[2] == "ok    sink (Gain)" and lines[-1] == "2 blocks checked, 1 failure"


def test_draw_writes_the_picture(files):
    done = cli("draw", "loop.json", "-o", "loop.svg", cwd=files)
    assert done.returncode == 0, done.stderr
    text = (files / "loop.svg").read_text()
    assert text.startswith("<?xml") and "<svg" in text and text.rstrip().endswith("</svg>")


def test_blocks_lists_the_registry(files):
    import blocks

    done = cli("blocks", cwd=files)
    assert done.returncode == 0, done.stderr
    listed = [line.split(":")[0] for line in done.stdout.splitlines() if line and not line.startswith(" ")]
    assert set(blocks.__all__) <= set(listed)
    assert "TransferFunction(num, den=None, x0=0.0)" in done.stdout


def test_blocks_name_in_detail_and_unknown(capsys):
    assert main(["blocks", "Sum"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Sum (blocks.math.Sum)") and "u0 ... u{k-1} : inputs, width `width`" in out
    assert "ports: u0[1] (input), u1[1] (input), y[1] (output)" in out
    assert main(["blocks", "TransferFuncton"]) == 2
    assert "did you mean TransferFunction, " in one_error_line(capsys.readouterr().err)


def test_convert_gives_a_script_that_simulates_to_the_same_numbers(files):
    done = cli("convert", "loop.json", "-o", "loop_script.py", cwd=files)
    assert done.returncode == 0, done.stderr
    probe = ("import runpy, numpy as np; from blockflow import simulate; ns = runpy.run_path('loop_script.py'); "
             "d = ns['d']; res = simulate(d, **d.settings); np.save('script_x.npy', res.x)")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    ran = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=files, env=env,
                         timeout=300)
    assert ran.returncode == 0, ran.stderr
    np.testing.assert_array_equal(np.load(files / "script_x.npy"), expected(files / "loop.json").x)


@pytest.mark.parametrize(("args", "message"), [
    (["run", "missing.json"], "missing.json: no such file"),
    (["check", "hostile.json"], "__import__"),
])
def test_errors_are_one_line_and_exit_2(files, args, message):
    done = cli(*args, cwd=files)
    assert done.returncode == 2
    assert message in one_error_line(done.stderr)
    assert done.stdout == ""


@pytest.mark.parametrize(("args", "message"), [
    (["run", "{loop}", "--set", "gain.nope=2"], "nope"),
    (["run", "{loop}", "--set", "nobody.k=2"], "nobody"),
    (["run", "{loop}", "--out", "res.txt"], "unknown suffix '.txt', expected one of .csv, .npz, .nc"),
    (["run", "{loop}", "--plot", "sig.nope"], "unknown image suffix '.nope'"),
    (["draw", "{loop}", "-o", "d.nope"], "unknown image suffix '.nope'"),
    (["run", "{loop}", "--set", "gain.k=abc"], "'abc' is not a number or a list of numbers"),
    (["run", "{loop}", "--set", "gain.k"], "expected BLOCK.PARAM=VALUE"),
    (["run", "{loop}", "--t-end", "x"], "argument --t-end: expected a number"),
    (["run", "{loop}", "--plot", "s.png", "--signals", "plant.nope"], "'plant.nope' is neither"),
    (["run", "{runaway}", "--t-end", "-1"], "--t-end -1.0: expected a finite time after"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["run", "{loop}", "--out", "nowhere/res.csv"], "the folder 'nowhere' does not exist"),
    (["run", "{loop}", "--method", "Foo"], "method 'Foo' is not known"),
    (["run", "{bad}"], "not valid JSON"),
    (["convert", "{loop}", "-o", "script.txt"], "expected a Python file name ending in .py"),
])
def test_usage_errors_in_process(files, args, message, capsys):
    args = [a.format(loop=files / "loop.json", runaway=files / "runaway.json", bad=files / "bad.json") for a in args]
    assert main(args) == 2
    assert message in one_error_line(capsys.readouterr().err)


def test_debug_raises_the_error(files):
    with pytest.raises(blockflow.BlockflowError, match="no such file"):
        main(["--debug", "run", str(files / "missing.json")])
    with pytest.raises(blockflow.BlockflowError, match="no such file"):
        main(["run", str(files / "missing.json"), "--debug"])


@pytest.mark.parametrize("command", ["run", "check", "draw", "blocks", "convert"])
def test_help_of_each_command(command, capsys):
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: blockflow {command}") and f"example:\n  blockflow {command}" in out


def test_progress_goes_to_stderr(files, capsys):
    assert main(["run", str(files / "loop.json"), "--progress"]) == 0
    captured = capsys.readouterr()
    assert "t = 3 / 3" in captured.err and captured.out.startswith("status: success")


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage: blockflow" in capsys.readouterr().err


def test_the_example_file_is_the_rohrs_example():
    """examples/files/rohrs.json is S4 of examples/mrac.py with its run settings; to write it again::

        python -c "import blockflow; from examples.mrac import rohrs_diagram, TRUTH_PLANT; blockflow.save(
            rohrs_diagram(TRUTH_PLANT), 'examples/files/rohrs.json',
            settings={'tspan': [0, 100], 'rtol': 1e-8, 'atol': 1e-10})"
    """
    from examples.mrac import TRUTH_PLANT, rohrs_diagram

    settings = {"tspan": [0, 100], "rtol": 1e-8, "atol": 1e-10}
    loaded = blockflow.load(ROOT / "examples" / "files" / "rohrs.json")
    assert loaded.settings == settings
    assert loaded.to_dict() == rohrs_diagram(TRUTH_PLANT).to_dict(settings=settings)



def test_run_reads_yaml_and_a_set_list_runs_a_batch(tmp_path, capsys):
    pytest.importorskip("yaml")
    blockflow.save(lag_loop(), tmp_path / "loop.yaml", settings=SETTINGS)
    assert main(["run", str(tmp_path / "loop.yaml"), "--set", "gain.k=[1, 2, 5]", "--out",
                 str(tmp_path / "batch.npz")]) == 0
    assert "31 samples, batch (3,)" in capsys.readouterr().out
    with np.load(tmp_path / "batch.npz") as data:
        final = data["plant.x[0]"][-1]
    np.testing.assert_allclose(final, [k / (1 + k) * (1 - np.exp(-(1 + k) * 3)) for k in (1, 2, 5)], rtol=1e-6)


def test_the_console_script_is_main():
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"blockflow": "blockflow.io.cli:main"}
    assert "blockflow.io" in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]


def test_import_registers_a_users_blocks(tmp_path):
    """A user block (the thermostat's Room) runs from a file once --import has registered it."""
    from examples.thermostat import thermostat_diagram

    blockflow.save(thermostat_diagram(), tmp_path / "thermostat.json", settings={"tspan": [0.0, 5.0]})
    done = cli("run", "thermostat.json", "--out", "thermo.npz", cwd=tmp_path)
    assert done.returncode == 2 and "no block type 'Room' is registered" in one_error_line(done.stderr)
    done = cli("run", "thermostat.json", "--import", "examples.thermostat", "--out", "thermo.npz", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    res = expected(tmp_path / "thermostat.json")          # this process imported examples.thermostat above
    with np.load(tmp_path / "thermo.npz") as data:
        assert list(data.files) == list(res.to_dict())
        for name, value in res.to_dict().items():
            np.testing.assert_array_equal(data[name], value)


def test_import_of_a_missing_module_is_a_usage_error(files, capsys):
    assert main(["check", str(files / "loop.json"), "--import", "no_such_module_here"]) == 2
    assert "--import 'no_such_module_here': cannot import it" in one_error_line(capsys.readouterr().err)


def test_check_passes_every_library_block_and_example_as_a_file(tmp_path, capsys):
    """No false alarms: `blockflow check` on each library block (file_cases.BLOCKS) and each example diagram."""
    from file_cases import BLOCKS, examples, one_block

    diagrams = {name: one_block(make()) for name, make in BLOCKS.items()}
    diagrams.update({name: make() for name, (make, _) in examples().items()})
    failed = {}
    for k, (name, d) in enumerate(diagrams.items()):
        path = tmp_path / f"case{k}.json"
        blockflow.save(d, path)
        code = main(["check", str(path)])
        out = capsys.readouterr().out
        if code != 0 or "FAIL" in out:
            failed[name] = out
    assert not failed
    assert len(diagrams) >= 45


def test_convert_without_output_prints_the_script_and_draw_writes_png(files, capsys):
    assert main(["convert", str(files / "loop.json")]) == 0
    source = capsys.readouterr().out
    namespace: dict = {"__name__": "converted"}
    exec(compile(source, "converted", "exec"), namespace)
    assert namespace["d"].to_dict() == blockflow.load(files / "loop.json").to_dict()
    assert main(["draw", str(files / "loop.json"), "-o", str(files / "loop.png")]) == 0
    assert (files / "loop.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
