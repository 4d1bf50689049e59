"""S4 in the page (the MRAC file as it is): the run to t = 100 diverges at t ≈ 73; progress, cancel, a sweep."""

import pytest
from conftest import ADAPTER, ROOT, open_page, plotted, run, save_figure, serve_copy

import blockflow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = serve_copy(tmp_path_factory, ROOT / "examples" / "files" / "rohrs.json", "rohrs.json")
    yield s
    s.close()


@pytest.fixture
def page(browser, server):
    p = open_page(browser, server)
    yield p
    assert p.errors == []
    p.close()


def test_s4_to_100_shows_the_divergence_at_73(page, tmp_path):
    reply = run(page, 100, [f"{ADAPTER}.theta", "feedback_loop.plant_model.y", "reference_model.y"])
    assert reply["status"] == "diverged"
    assert page.text_content("#run-status") == "diverged"
    assert page.text_content("#run-message").startswith("diverged at t = 73.1")
    shown = plotted(page)
    assert 72.5 < shown["t"][-1] < 73.5 and shown["x_max"] == 100        # the plot stops at the divergence
    res = blockflow.simulate(blockflow.load(ROOT / "examples" / "files" / "rohrs.json"), (0, 100), rtol=1e-8,
                             atol=1e-10)
    assert res.status == "diverged" and reply["t_stop"] == pytest.approx(res.t_stop, abs=1e-9)
    assert shown["series"]["feedback_loop.plant_model.y"] == res.get("feedback_loop.plant_model.y")[0].tolist()
    page.select_option("#y-scale", "asinh")
    save_figure(page, tmp_path / "run.png", "serve_run.png")


def test_progress_is_shown_and_cancel_ends_the_run(page, server):
    # A sweep of 400 variants takes long enough here to be seen running, and cancelled.
    page.fill("#sweep", f"{ADAPTER}.gamma = [" + ", ".join(f"{1 + i / 100:g}" for i in range(400)) + "]")
    page.fill("#t-end", "100")
    page.click("#run")
    page.wait_for_function("() => document.getElementById('progress').value > 0", timeout=120_000)
    assert page.text_content("#run-status").startswith("running: t = ")
    page.click("#cancel")
    page.wait_for_function("() => document.getElementById('run-status').textContent === 'cancelled'")
    assert not page.is_disabled("#run")
    # the next run runs (in a fresh worker)
    page.fill("#sweep", "")
    assert run(page, 5, ["reference_model.y"])["status"] == "success"


def test_a_sweep_plots_one_line_per_variant(page):
    page.fill("#sweep", f"{ADAPTER}.gamma = [1.5, 3.35]")
    reply = run(page, 30, [f"{ADAPTER}.theta"])
    assert reply["batch"] == 2
    labels = list(plotted(page)["series"])
    assert labels == [f"{ADAPTER}.theta[0] (gamma=1.5)", f"{ADAPTER}.theta[0] (gamma=3.35)",
                      f"{ADAPTER}.theta[1] (gamma=1.5)", f"{ADAPTER}.theta[1] (gamma=3.35)"]
    res = blockflow.simulate(blockflow.load(ROOT / "examples" / "files" / "rohrs.json"), (0, 30), rtol=1e-8,
                             atol=1e-10, params={f"{ADAPTER}.gamma": [1.5, 3.35]})
    for k, gamma in enumerate(("1.5", "3.35")):
        assert plotted(page)["series"][f"{ADAPTER}.theta[0] (gamma={gamma})"] == \
            res.get(f"{ADAPTER}.theta")[0, :, k].tolist()


def test_a_bad_sweep_is_refused_and_nothing_runs(page, server):
    page.fill("#sweep", f"{ADAPTER}.gamma = [-1, 2]")
    page.fill("#t-end", "10")
    page.click("#run")
    page.wait_for_selector("#error:not([hidden])")
    assert "gamma" in page.text_content("#error")
