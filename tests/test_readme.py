"""The README's Python snippets run as written, in order, in one namespace."""

import re
from pathlib import Path

import matplotlib.pyplot as plt

README = Path(__file__).parents[1] / "README.md"


def test_readme_snippets_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 4
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, str(README), "exec"), namespace)
    plt.close("all")
    res = namespace["res"]
    assert res.status == "diverged" and 71 < res.t_stop < 75
    assert namespace["system"].state_labels[:3] == ["reference_model.x[0]", "plant.x[0]", "sensor.x[0]"]
    assert "diverged at t = " in capsys.readouterr().out
