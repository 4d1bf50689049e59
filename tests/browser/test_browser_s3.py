"""S3 in the page: gamma set to 1.5 in the inspector, run to t = 30; the plotted θ(30) is simulate's to 1e-9."""

import sys
from pathlib import Path

import pytest
from conftest import ADAPTER, ROOT, open_page, plotted, run, select_block

import blockflow

sys.path.insert(0, str(ROOT / "tests" / "core" / "io" / "serve"))
from serve_cases import s3_file  # noqa: E402


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from blockflow.io.serve.server import Server

    s = Server(s3_file(Path(tmp_path_factory.mktemp("s3")))).start()
    yield s
    s.close()


@pytest.fixture
def page(browser, server):
    p = open_page(browser, server)
    yield p
    assert p.errors == []
    p.close()


def test_gamma_15_run_to_30_plots_theta_as_simulate_does(page, server):
    select_block(page, ADAPTER)
    page.fill("#value-params-gamma", "1.5")
    page.press("#value-params-gamma", "Enter")
    page.wait_for_function(f"() => window.blockflow.view.blocks.find(b => b.path === {ADAPTER!r}).params.gamma === 1.5")
    reply = run(page, 30, [f"{ADAPTER}.theta"])
    assert reply["status"] == "success"
    shown = plotted(page)
    assert shown["t"][-1] == 30.0
    theta_page = [shown["series"][f"{ADAPTER}.theta[{i}]"][-1] for i in range(2)]
    # The reference: the file as Python loads it, gamma given as simulate's override.
    d = blockflow.load(server.session.path)
    res = blockflow.simulate(d, (0, 30), rtol=1e-8, atol=1e-10, params={f"{ADAPTER}.gamma": 1.5})
    theta = res.get(f"{ADAPTER}.theta")[:, -1]
    assert abs(theta_page[0] - theta[0]) <= 1e-9 and abs(theta_page[1] - theta[1]) <= 1e-9
    assert theta[0] > 1.0                  # the drift under way: a value that could differ
