"""Diagram files the serve tests share: the MRAC file and a small loop."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[4]
ROHRS = ROOT / "examples" / "files" / "rohrs.json"
ADAPTER = "feedback_loop.parameter_estimates"


def rohrs_data() -> dict:
    """The MRAC file (truth plant, Rohrs' inputs: S4) as file data."""
    return json.loads(ROHRS.read_text())


def s3_file(folder: Path) -> Path:
    """The MRAC file with the nominal plant (S3), written by blockflow.save from examples/mrac.py."""
    import blockflow
    from examples.mrac import NOMINAL_PLANT, rohrs_diagram

    d = rohrs_diagram(NOMINAL_PLANT)
    path = folder / "s3.json"
    blockflow.save(d, path, settings={"tspan": [0, 100], "rtol": 1e-8, "atol": 1e-10})
    return path
