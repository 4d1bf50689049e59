"""Test-suite settings: draw figures off screen; mark the slow tests.

A test that took longer than ``SLOW_SECONDS`` in the recorded run
(``tests/durations.json``, written by ``tests/record_durations.py``) is
marked ``slow``: ``python -m pytest -q -m "not slow"`` is the quick loop.
"""

import json
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
_SLOW_SECONDS = 1.0


def _recorded() -> dict:
    path = _HERE / "durations.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def pytest_collection_modifyitems(config, items):
    recorded = _recorded()
    for item in items:
        rel = Path(item.path).resolve().relative_to(_ROOT).as_posix() if item.path else ""
        node = "::".join([rel, *item.nodeid.split("::")[1:]])
        if recorded.get(node, 0.0) > _SLOW_SECONDS:
            item.add_marker(pytest.mark.slow)
