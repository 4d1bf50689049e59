"""Headless Chromium for the end-to-end tests of ``blockflow serve``'s page, driven by playwright.

The browser is Debian's ``chromium`` (``apt-get install chromium``; ``.ci/run``
installs it when missing), or the one ``BLOCKFLOW_CHROMIUM`` names; playwright's
own browser downloads are never used. Where neither playwright nor a Chromium
can be had, every test here is skipped with a message saying what to install.

Each module starts one server (:class:`blockflow.io.serve.server.Server`, in
this process, on a free port of 127.0.0.1) on a copy of its diagram file,
and one browser page.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]
ROOT = Path(__file__).resolve().parents[2]
ADAPTER = "feedback_loop.parameter_estimates"
#: Set to 1 to copy the screenshots the tests take into docs/figures/.
UPDATE_FIGURES = os.environ.get("BLOCKFLOW_UPDATE_FIGURES") == "1"


def chromium() -> str | None:
    """The Chromium executable to drive, or None."""
    named = os.environ.get("BLOCKFLOW_CHROMIUM")
    if named:
        return named
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="session")
def browser():
    """A headless Chromium, or a skip that says what is missing."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip('no playwright: pip install -e ".[test]" (or pip install playwright) to run the browser tests')
    executable = chromium()
    if executable is None:
        pytest.skip("no Chromium: apt-get install chromium (.ci/run does), or set BLOCKFLOW_CHROMIUM to a "
                    "Chromium executable, to run the browser tests")
    with sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=executable, args=ARGS)
        except Exception as exc:          # a Chromium that cannot start here (no display libraries, ...)
            pytest.skip(f"Chromium {executable} does not start: {str(exc).splitlines()[0]}")
        yield b
        b.close()


def serve_copy(tmp_path_factory, source: Path, name: str):
    """A started server on a copy of ``source`` (named ``name``) in a fresh folder."""
    from blockflow.io.serve.server import Server

    folder = tmp_path_factory.mktemp("served")
    target = folder / name
    shutil.copy(source, target)
    return Server(target).start()


def open_page(browser, server):
    """A page (1500 x 1000) showing the server's diagram, ready (its first view drawn)."""
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    page.errors = []
    page.on("pageerror", lambda exc: page.errors.append(str(exc)))
    page.goto(server.url)
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    return page


def select_block(page, path: str) -> None:
    """Click block ``path`` (its inspector opens)."""
    node = page.evaluate(f"window.blockflow.idOf[{path!r}]")
    page.click(f"#node-{node} .bf-name")
    page.wait_for_function(f"() => window.blockflow.selected === {path!r}")


def run(page, t_end: float, signals: list[str], timeout: float = 120_000) -> dict:
    """Set t end and the signals, press Run, wait for the plot; the reply the page plotted."""
    page.fill("#t-end", str(t_end))
    for box in page.query_selector_all("#signals input"):
        box.set_checked(box.get_attribute("value") in signals)
    page.evaluate("() => { document.getElementById('run-status').dataset.pageS = ''; }")
    page.click("#run")
    page.wait_for_function("() => document.getElementById('run-status').dataset.pageS > 0 || "
                           "document.getElementById('run-status').className === 'error'", timeout=timeout)
    return page.evaluate("() => window.blockflow.reply")


def plotted(page) -> dict:
    """What the plot holds: its x values and each series' label -> values (read from uPlot)."""
    return page.evaluate("""() => {
        const u = window.blockflow.plot;
        const out = {t: u.data[0], series: {}, x_max: u.scales.x.max};
        u.series.slice(1).forEach((s, i) => { out.series[s.label] = u.data[i + 1]; });
        return out;
    }""")


def save_figure(page, path: Path, name: str) -> Path:
    """A full-page screenshot at ``path``; copied to docs/figures/NAME with BLOCKFLOW_UPDATE_FIGURES=1."""
    page.screenshot(path=str(path), full_page=True)
    if UPDATE_FIGURES:
        shutil.copy(path, ROOT / "docs" / "figures" / name)
    return path
