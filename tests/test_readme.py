"""The README: its Python snippet runs as written, its links resolve, and it stays short.

The manual is the documentation site in ``docs/`` (its pages' snippets run in
``tests/docs/test_docs.py``); the README keeps what a newcomer needs first.
"""

import re
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).parents[1]
README = ROOT / "README.md"
#: The two set-up commands, exactly: .ci/run runs the second one.
COMMANDS = ['pip install -e . && python examples/mrac.py --out figures',
            'pip install -e ".[test]" && python -m pytest -q']


def test_readme_snippets_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 1
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, str(README), "exec"), namespace)
    plt.close("all")
    nominal, res = namespace["nominal"], namespace["res"]
    # S3: the nominal plant tracks while θ drifts (the founding example's θ(100) = (25.68, -25.60)).
    assert nominal.status == "success"
    np.testing.assert_allclose(nominal.state("adapter")[:, -1], [25.68, -25.60], atol=0.01)
    # S4: the truth plant bursts; the run stops there and keeps what it computed.
    assert res.status == "diverged" and 71 < res.t_stop < 75
    assert np.all(np.isfinite(res.x))
    # The swapped plant's three states in the flat vector, in insertion order.
    assert namespace["system"].state_labels == ["reference_model.x[0]", "plant.x[0]", "plant.x[1]", "plant.x[2]",
                                                "sensor.x[0]", "adapter.theta[0]", "adapter.theta[1]"]
    assert "diverged at t = " in capsys.readouterr().out


def test_readme_is_short_and_keeps_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    commands = re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)
    assert commands[:2] == COMMANDS
    assert "Sphinx" in text and "sphinx-build docs docs/_build/html" in text


def test_readme_links_resolve():
    """Every relative link (docs pages, figures) points at a file of the repository."""
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README.read_text())
    local = [link for link in links if "://" not in link]
    assert any(link.startswith("docs/") and link.endswith(".md") for link in local)
    missing = [link for link in local if not (ROOT / link).is_file()]
    assert not missing, f"README links to files that do not exist: {missing}"
