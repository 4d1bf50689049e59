"""The API's handlers (a Session without HTTP) and the server's refusals (with HTTP, on 127.0.0.1)."""

import http.client
import json
import shutil
import time

import pytest
from serve_cases import ADAPTER, ROHRS

import blockflow
from blockflow.errors import BlockflowError, ParameterError
from blockflow.io.serve.api import Session, edit, palette, save_path
from blockflow.io.serve.server import Refused, Server, check_origin, decode_body


@pytest.fixture
def session(tmp_path):
    path = tmp_path / "rohrs.json"
    shutil.copy(ROHRS, path)
    s = Session(path, worker=False)
    yield s
    s.close()


def test_the_view_names_the_file_and_tracks_unsaved_edits(session):
    view = session.view()
    assert view["file"] == "rohrs.json" and view["dirty"] is False
    view = session.edit({"op": "set_value", "path": ADAPTER, "section": "params", "name": "gamma", "value": 1.5})
    assert view["dirty"] is True
    assert session.save({"name": None})["file"] == "rohrs.json"
    assert session.view()["dirty"] is False


def test_save_as_writes_beside_the_file_and_loads_in_python(session, tmp_path):
    session.edit({"op": "add", "name": "g", "type": "Gain", "args": {"k": 2.0}})
    session.edit({"op": "layout", "positions": {"g": [100, 200]}})
    reply = session.save({"name": "edited.json"})
    assert reply["saved"] == str(tmp_path / "edited.json")
    d = blockflow.load(tmp_path / "edited.json")
    assert "g" in d.blocks and d.layout == {"positions": {"g": [100.0, 200.0]}}


@pytest.mark.parametrize("name", ["../x.json", "/tmp/x.json", "sub/x.json", "x.py", ".hidden.json", 3])
def test_save_refuses_names_outside_the_folder_or_of_another_kind(tmp_path, name):
    with pytest.raises(BlockflowError):
        save_path(tmp_path / "rohrs.json", name)


@pytest.mark.parametrize("request_", [{"op": "exec"}, {"op": "set_value", "path": ADAPTER}, {"op": "remove",
                                      "path": "r", "extra": 1}, "remove", None])
def test_edit_refuses_unknown_ops_keys_and_shapes(request_):
    with pytest.raises(BlockflowError):
        edit(json.loads(ROHRS.read_text()), request_)


def test_a_refused_edit_leaves_the_diagram_as_it_was(session):
    before = session.view()
    with pytest.raises(ParameterError):
        session.edit({"op": "set_value", "path": ADAPTER, "section": "params", "name": "gamma", "value": -1})
    assert session.view() == before


def test_the_palette_lists_the_registry_with_signatures():
    entries = {p["type"]: p for p in palette()}
    assert entries["Gain"]["signature"].startswith("Gain(k")
    assert "GradientAdapter" in entries


@pytest.mark.parametrize("host, origin, site, method", [
    ("evil.example:8000", None, None, "GET"), ("127.0.0.1:9", None, None, "GET"), (None, None, None, "GET"),
    ("127.0.0.1:8000", "http://evil.example", None, "POST"),
    ("127.0.0.1:8000", "http://127.0.0.1:8001", None, "POST"),
    ("localhost:8000", None, "cross-site", "POST"),
])
def test_check_origin_refuses_other_hosts_and_cross_origin_posts(host, origin, site, method):
    with pytest.raises(Refused):
        check_origin(host, origin, site, 8000, method)


def test_check_origin_lets_the_page_through():
    check_origin("127.0.0.1:8000", "http://127.0.0.1:8000", "same-origin", 8000, "POST")
    check_origin("localhost:8000", None, None, 8000, "GET")


@pytest.mark.parametrize("raw", [b"NaN", b'{"t_end": Infinity}', b"\xff", b"{"])
def test_bodies_are_strict_json(raw):
    with pytest.raises(Refused):
        decode_body(raw)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("serve")
    shutil.copy(ROHRS, folder / "rohrs.json")
    s = Server(folder / "rohrs.json").start()
    yield s
    s.close()


def request(server, method, path, body=None, headers=None):
    port = server.httpd.server_address[1]
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    base = {"Host": f"127.0.0.1:{port}"}
    if body is not None:
        base["Content-Type"] = "application/json"
    conn.request(method, path, body=None if body is None else json.dumps(body).encode(), headers={**base, **(headers or {})})
    response = conn.getresponse()
    data = response.read()
    conn.close()
    return response.status, dict(response.getheaders()), data


def test_the_server_binds_localhost_on_a_free_port(server):
    assert server.httpd.server_address[0] == "127.0.0.1"
    assert server.url.startswith("http://127.0.0.1:") and server.httpd.server_address[1] > 0


def test_the_page_and_its_vendored_scripts_are_served_with_a_strict_policy(server):
    status, headers, page = request(server, "GET", "/")
    assert status == 200 and b"/static/app.js" in page
    assert "default-src 'self'" in headers["Content-Security-Policy"]
    for src in (b"/static/vendored/drawflow/drawflow.min.js", b"/static/vendored/uplot/uPlot.iife.min.js"):
        assert src in page
        assert request(server, "GET", src.decode())[0] == 200
    assert b"http" not in page.replace(b'http-equiv', b'')        # no script or sheet from elsewhere


@pytest.mark.parametrize("path", ["/static/../server.py", "/static/%2e%2e/api.py", "/etc/passwd", "/static/"])
def test_files_outside_static_are_not_served(server, path):
    assert request(server, "GET", path)[0] == 404


def test_a_foreign_host_header_is_refused(server):
    status, _, data = request(server, "GET", "/api/diagram", headers={"Host": "rebound.example"})
    assert status == 403 and b"refused" in data


def test_posts_must_be_same_origin_json(server):
    port = server.httpd.server_address[1]
    assert request(server, "POST", "/api/save", {"name": None}, {"Origin": "http://evil.example"})[0] == 403
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    conn.request("POST", "/api/save", body=b"{}", headers={"Host": f"127.0.0.1:{port}", "Content-Type": "text/plain"})
    assert conn.getresponse().status == 415
    conn.close()


def test_an_api_error_is_its_class_and_message(server):
    status, _, data = request(server, "POST", "/api/edit", {"op": "set_value", "path": ADAPTER, "section": "params",
                                                             "name": "gamma", "value": -1})
    error = json.loads(data)["error"]
    assert status == 400 and error["kind"] == "ParameterError" and ">= 0" in error["message"]


def test_a_run_over_http_reports_progress_then_the_reply(server):
    status, _, data = request(server, "POST", "/api/run", {"t_end": 100, "signals": [f"{ADAPTER}.theta"]})
    assert status == 200
    run = json.loads(data)["run"]
    deadline = time.monotonic() + 120
    while True:
        state = json.loads(request(server, "GET", f"/api/run/{run}")[2])
        if state["state"] != "running" or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert state["state"] == "done"
    assert state["reply"]["status"] == "diverged" and 72 < state["reply"]["t_stop"] < 74
    assert state["server_s"] >= state["reply"]["simulate_s"] > 0


def test_a_client_from_another_address_is_refused():
    import types

    from blockflow.io.serve.server import Handler

    fake = types.SimpleNamespace(client_address=("192.168.1.7", 5555), headers={"Host": "127.0.0.1:8000"},
                                 server=types.SimpleNamespace(server_address=("127.0.0.1", 8000)))
    with pytest.raises(Refused, match="only this machine"):
        Handler._check(fake, "GET")
    fake.client_address = ("127.0.0.1", 5555)
    Handler._check(fake, "GET")


def test_a_yaml_file_is_served_and_saved_as_yaml(tmp_path):
    pytest.importorskip("yaml")
    blockflow.save(blockflow.load(ROHRS), tmp_path / "rohrs.yaml")
    s = Session(tmp_path / "rohrs.yaml", worker=False)
    s.edit({"op": "set_value", "path": ADAPTER, "section": "params", "name": "gamma", "value": 2.0})
    s.save({"name": None})
    s.save({"name": "copy.json"})
    for name in ("rohrs.yaml", "copy.json"):
        d = blockflow.load(tmp_path / name)
        assert float(d.blocks["feedback_loop"].blocks["parameter_estimates"].params["gamma"].default) == 2.0
    assert (tmp_path / "rohrs.yaml").read_text().lstrip().startswith("format:")
