"""Record how long each test takes, for the ``slow`` marker (``tests/conftest.py``).

    python -m pytest -q --junitxml=junit.xml
    python tests/record_durations.py junit.xml
    python -m pytest -q -m "not slow" --junitxml=quick.xml     # then, to catch what moved
    python tests/record_durations.py junit.xml quick.xml

writes ``tests/durations.json``: test id -> seconds (rounded), the longest of
the runs given. A test recorded above :data:`SLOW_SECONDS` is marked ``slow``
when collected, so ``python -m pytest -q -m "not slow"`` runs the quick rest
(a test not recorded yet counts as quick until the file is recorded again).
The quick run is worth recording too: where a module's first test is slow, the
module's fixtures (and a worker's first load of the compiled kernels) are paid
by the next test that runs, which the full run recorded as quick.
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Where the durations are kept.
DURATIONS = Path(__file__).resolve().parent / "durations.json"
#: A test recorded as taking longer than this (seconds) is ``slow``.
SLOW_SECONDS = 1.0


def node_id(classname: str, name: str) -> str:
    """The pytest id of a JUnit test case: ``tests.a.test_b.TestC`` + ``test_d`` -> ``tests/a/test_b.py::TestC::test_d``."""
    parts = classname.split(".")
    for cut in range(len(parts), 0, -1):
        path = Path(*parts[:cut]).with_suffix(".py")
        if (ROOT / path).is_file():
            return "::".join([path.as_posix(), *parts[cut:], name])
    return "::".join([classname.replace(".", "/") + ".py", name])


def durations(junit: Path) -> dict[str, float]:
    """Every test case of a JUnit XML report, by id."""
    found = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        if not case.get("classname"):            # a file that did not collect
            continue
        found[node_id(case.get("classname", ""), case.get("name", ""))] = round(float(case.get("time", 0.0)), 2)
    return dict(sorted(found.items()))


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    found: dict[str, float] = {}
    for report in argv:
        for test, seconds in durations(Path(report)).items():
            found[test] = max(seconds, found.get(test, 0.0))
    found = dict(sorted(found.items()))
    DURATIONS.write_text(json.dumps(found, indent=0) + "\n")
    slow = sum(1 for t in found.values() if t > SLOW_SECONDS)
    print(f"{DURATIONS}: {len(found)} tests, {slow} slow (> {SLOW_SECONDS:g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
