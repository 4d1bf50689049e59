"""``blockflow serve FILE [--port N]``: the URL printed, exit codes 0 (stopped) and 2 (bad file or port)."""

import json
import os
import signal
import subprocess
import sys
import urllib.request

import pytest
from serve_cases import ROHRS, ROOT

from blockflow.io.cli import main


def test_a_missing_file_is_exit_code_2(tmp_path, capsys):
    assert main(["serve", str(tmp_path / "nope.json")]) == 2
    assert "blockflow: error:" in capsys.readouterr().err


def test_a_bad_file_is_exit_code_2(tmp_path, capsys):
    (tmp_path / "bad.json").write_text('{"format": 1, "blocks": {"x": {"type": "NoSuchBlock"}}}')
    assert main(["serve", str(tmp_path / "bad.json")]) == 2
    assert "NoSuchBlock" in capsys.readouterr().err


@pytest.mark.parametrize("port", ["-1", "70000", "x"])
def test_a_bad_port_is_exit_code_2(port, capsys):
    assert main(["serve", str(ROHRS), "--port", port]) == 2
    assert "port" in capsys.readouterr().err


def test_serve_prints_the_url_answers_and_stops_on_ctrl_c(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.Popen([sys.executable, "-m", "blockflow", "serve", str(ROHRS)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        assert " at http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" at ")[1].split()[0]
        with urllib.request.urlopen(url + "api/diagram", timeout=60) as response:
            assert len(json.load(response)["blocks"]) == 11
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    assert code == 0
    assert "stopped" in proc.stdout.read()
