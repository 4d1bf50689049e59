"""A hybrid diagram in the page: the thermostat's relay events come back with the run and are marked."""

import pytest
from conftest import open_page, run

import blockflow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from blockflow.io.serve.server import Server
    from examples.thermostat import thermostat_diagram

    path = tmp_path_factory.mktemp("thermostat") / "thermostat.json"
    blockflow.save(thermostat_diagram(), path, settings={"tspan": [0, 8]})
    s = Server(path).start()
    yield s
    s.close()


def test_the_relays_events_are_listed_and_marked(browser, server):
    page = open_page(browser, server)
    try:
        reply = run(page, 8, ["room.T", "heater.y"])
        res = blockflow.simulate(blockflow.load(server.session.path), (0, 8))
        assert reply["status"] == "success"
        assert [e["t"] for e in reply["events"]] == [float(e.t) for e in res.events] and res.events
        assert f"{len(res.events)} events" in page.text_content("#run-message")
        assert page.errors == []
    finally:
        page.close()
