"""The documentation site: it builds with warnings as errors, and every Python block on its pages runs.

The site is built from a fresh copy of ``docs/`` and ``examples/`` in a
temporary folder, so nothing is cached between runs (sphinx-gallery skips an
example whose output it already has) and the build writes nothing into the
repository. The pages' ```python blocks are executed in order, one namespace
per page, as a reader would paste them; a few of the values the pages state
are then checked.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

import blockflow
import blocks

ROOT = Path(__file__).parents[2]
DOCS = ROOT / "docs"
#: The Markdown pages (the generated gallery and the build are not pages of the repository).
PAGES = sorted(p for p in DOCS.rglob("*.md") if not {"_build", "gallery"} & set(p.relative_to(DOCS).parts))
#: The examples the gallery executes (docs/conf.py's EXECUTED).
EXECUTED = ("bouncing_ball", "thermostat", "rohrs_linear_analysis", "mrac")
#: Exported names that are data, not classes or functions (as in tests/core/test_docstrings.py).
DATA = {"__version__", "MAX_WIDTH", "RULES"}


def _page_id(page: Path) -> str:
    return str(page.relative_to(DOCS))


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The HTML site, built with ``-W --keep-going`` from a copy of docs/ and examples/."""
    src = tmp_path_factory.mktemp("src")
    shutil.copytree(DOCS, src / "docs", ignore=shutil.ignore_patterns("_build", "gallery", "__pycache__"))
    shutil.copytree(ROOT / "examples", src / "examples", ignore=shutil.ignore_patterns("__pycache__", "figures"))
    out = src / "html"
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                          str(src / "docs"), str(out)], env=env, cwd=src, capture_output=True, text=True)
    assert run.returncode == 0, f"sphinx-build failed:\n{run.stdout[-4000:]}\n{run.stderr[-8000:]}"
    return out


def test_the_site_builds(site: Path) -> None:
    for page in PAGES:
        assert (site / page.relative_to(DOCS)).with_suffix(".html").is_file(), page
    assert (site / "reference" / "blocks.html").is_file() and (site / "reference" / "api.html").is_file()


def test_the_block_reference_has_every_block(site: Path) -> None:
    """One entry per block of ``blocks.__all__``, with its Ports and States sections rendered."""
    html = (site / "reference" / "blocks.html").read_text()
    missing = [name for name in blocks.__all__ if f'id="blocks.{name}"' not in html]
    assert not missing, f"blocks without an entry in docs/reference/blocks.rst: {missing}"
    entries = re.split(r'<dt class="sig sig-object py" id="blocks\.', html)[1:]
    assert len(entries) == len(blocks.__all__)
    for entry in entries:
        name = entry.split('"', 1)[0]
        doc = getattr(blocks, name).__doc__
        for section in ("Ports", "States"):
            if re.search(rf"^\s*{section}\n\s*-+\n", doc, flags=re.M):
                assert f'<p class="rubric">{section}</p>' in entry, f"{name}: its {section} section is not shown"
        assert "Parameters" in entry, name


def test_the_api_reference_has_every_public_name(site: Path) -> None:
    html = (site / "reference" / "api.html").read_text()
    names = [name for name in blockflow.__all__ if name not in DATA]
    missing = [name for name in names if f'id="blockflow.{name}"' not in html]
    assert not missing, f"public names of blockflow without an entry in docs/reference/api.rst: {missing}"
    testing = [name for name in blockflow.testing.__all__ if name not in DATA]
    missing = [name for name in testing if f'id="blockflow.testing.{name}"' not in html]
    assert not missing, f"names of blockflow.testing without an entry in docs/reference/api.rst: {missing}"


def test_the_gallery_runs_the_fast_examples_and_writes_only_into_the_build(site: Path) -> None:
    for name in EXECUTED:
        page = (site / "gallery" / f"{name}.html").read_text()
        assert "sphx-glr-script-out" in page, f"{name}: no output, so it did not run"
        written = sorted((site / "_example_figures" / name).glob("*.png"))
        assert written, f"{name}: wrote no figure into the build"
        # The page shows each figure the script wrote.
        assert page.count(f"sphx_glr_{name}_") >= len(written), name
    # The others are shown, not run.
    assert "sphx-glr-script-out" not in (site / "gallery" / "rohrs_map.html").read_text()
    # Nothing went into the copied sources' examples/ (the examples' default --out figures).
    copied_examples = site.parent / "examples"
    assert not list(copied_examples.rglob("*.png"))


def test_the_gallery_pages_show_what_the_runs_printed(site: Path) -> None:
    ball = (site / "gallery" / "bouncing_ball.html").read_text().replace("&#39;", "'")
    assert "status 'zeno', 55 impacts" in ball
    mrac = (site / "gallery" / "mrac.html").read_text()
    assert "S4 run on to t = 100:     diverged" in mrac


# -- every code block of every page --------------------------------------------------------------

def _python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


def _getting_started(ns: dict) -> None:
    np.testing.assert_allclose(ns["y"][-1], 8 / 9, atol=1e-4)      # the closed loop's DC gain


def _tutorial(ns: dict) -> None:
    assert ns["res"].status == "diverged" and 71 < ns["res"].t_stop < 75      # the truth plant bursts
    assert ns["many"].state("adapter").shape[2] == 100


def _hybrid(ns: dict) -> None:
    np.testing.assert_array_equal(ns["count_run"].signal("counter.y")[0], [0, 0, 1, 9, 10])
    assert len(ns["ball_run"].events) == 9 and ns["zeno_run"].status == "zeno"
    assert sorted({ev.index for ev in ns["sweep_run"].events}) == [0, 1]


def _scale(ns: dict) -> None:
    assert ns["sweep"].batch_shape == (3, 2) and ns["drops"].batch_shape == (3,)
    np.testing.assert_allclose(ns["first"], np.sqrt(2 * np.array([0.5, 1.0, 2.0]) / 9.81), rtol=1e-6)


#: What a few pages state, checked on the namespace their blocks leave.
CHECKS = {"getting_started.md": _getting_started, "tutorial.md": _tutorial, "hybrid.md": _hybrid,
          "scale.md": _scale}


def test_every_page_with_code_is_checked() -> None:
    """The pages with Python blocks are those below; a new page needs none of its own test."""
    with_code = {_page_id(p) for p in PAGES if _python_blocks(p)}
    assert with_code >= set(CHECKS)
    assert len(with_code) >= 5


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_page_code_runs(page: Path, tmp_path, monkeypatch) -> None:
    code_blocks = _python_blocks(page)
    if not code_blocks:
        pytest.skip("no Python blocks")
    monkeypatch.chdir(tmp_path)                 # a block that writes a file writes it here
    namespace: dict = {"__name__": "__docs__"}
    try:
        for k, code in enumerate(code_blocks):
            exec(compile(code, f"{page} (python block {k + 1})", "exec"), namespace)
    finally:
        plt.close("all")
    check = CHECKS.get(_page_id(page))
    if check is not None:
        check(namespace)


# -- users see only the repository -----------------------------------------------------------------

#: Design notes that live outside the repository; nothing in it may point at them.
OUTSIDE = re.compile(r"HYBRID\.md|DESIGN\.md|STYLE\.md|MRAC\.md|seed-mrac|\.\./shared|shared/")


def test_nothing_points_outside_the_repository() -> None:
    """Docstrings, comments, pages and tests point at the docs, never at notes users do not have."""
    files = [ROOT / "README.md", *ROOT.glob("*.toml")]
    for folder in ("blockflow", "blocks", "examples", "tests", "docs", "benchmarks"):
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in {".py", ".md", ".rst", ".txt"}
                  and not {"_build", "gallery"} & set(p.relative_to(ROOT).parts)]
    found = [f"{p.relative_to(ROOT)}:{n}: {line.strip()}"
             for p in files if p != Path(__file__)
             for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if OUTSIDE.search(line)]
    assert not found, "references to files outside the repository:\n" + "\n".join(found)
