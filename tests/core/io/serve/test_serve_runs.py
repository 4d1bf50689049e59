"""Run requests as data, the reply the page plots, and the worker process (progress, cancel)."""

import math

import numpy as np
import pytest
from serve_cases import ADAPTER, rohrs_data

import blockflow
from blockflow.errors import ParameterError
from blockflow.io.serve.runs import Worker, result_reply, run_request
from blockflow.io.serve.view import plot_names

SETTINGS = {"tspan": [0, 100], "rtol": 1e-8, "atol": 1e-10}
NAMES = plot_names(blockflow.Diagram.from_dict(rohrs_data()))


def test_a_request_overrides_the_files_settings():
    options, names = run_request({"t_end": 30, "method": "DOP853", "signals": [f"{ADAPTER}.theta"],
                                  "sweep": {f"{ADAPTER}.gamma": [1.5, 3.35]}}, SETTINGS, NAMES)
    assert options["tspan"] == (0.0, 30.0) and options["method"] == "DOP853" and options["rtol"] == 1e-8
    assert np.array_equal(options["params"][f"{ADAPTER}.gamma"], [1.5, 3.35])
    assert names == [f"{ADAPTER}.theta"]


@pytest.mark.parametrize("request_", [
    [1], {"t_end": "30"}, {"t_end": float("inf")}, {"t_end": True}, {"t_end": -1}, {"method": "import os"},
    {"signals": "r.y"}, {"signals": ["nope.y"]}, {"sweep": {"gamma": [1]}}, {"sweep": {f"{ADAPTER}.gamma": "1"}},
    {"sweep": {f"{ADAPTER}.gamma": []}}, {"sweep": [1]}, {"code": "print(1)"},
])
def test_a_bad_request_is_refused_before_anything_runs(request_):
    with pytest.raises(ParameterError):
        run_request(request_, SETTINGS, NAMES)


def test_the_reply_of_a_diverged_run_ends_at_its_stop():
    d = blockflow.Diagram.from_dict(rohrs_data())
    res = blockflow.simulate(d, (0, 100), rtol=1e-8, atol=1e-10)
    reply = result_reply(res, [f"{ADAPTER}.theta"], {})
    assert reply["status"] == "diverged" and 72 < reply["t_stop"] < 74
    assert [s["label"] for s in reply["series"]] == [f"{ADAPTER}.theta[0]", f"{ADAPTER}.theta[1]"]
    assert reply["t"][-1] == pytest.approx(reply["t_stop"])
    assert reply["series"][0]["values"] == res.get(f"{ADAPTER}.theta")[0].tolist()


def test_a_sweep_gives_one_line_per_variant_and_nulls_after_a_columns_divergence():
    d = blockflow.Diagram.from_dict(rohrs_data())
    options = {"params": {f"{ADAPTER}.gamma": np.array([0.5, 3.35])}}
    res = blockflow.simulate(d, (0, 100), rtol=1e-8, atol=1e-10, **options)
    reply = result_reply(res, ["reference_model.y"], options)
    assert [s["label"] for s in reply["series"]] == ["reference_model.y (gamma=0.5)", "reference_model.y (gamma=3.35)"]
    assert reply["batch"] == 2
    for series, column in zip(reply["series"], range(2), strict=True):
        values = res.get("reference_model.y")[0, :, column]
        assert series["values"] == [v if math.isfinite(v) else None for v in values.tolist()]


def test_the_default_names_are_the_states():
    d = blockflow.Diagram.from_dict(rohrs_data())
    res = blockflow.simulate(d, (0, 1))
    labels = [s["label"] for s in result_reply(res, [], {})["series"]]
    assert labels == res.state_labels


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


def test_the_worker_runs_reports_progress_and_matches_simulate(worker):
    data = rohrs_data()
    request = {"t_end": 100, "signals": [f"{ADAPTER}.theta"]}
    seen = []
    outcome = worker.run(data, request, lambda t, t1: seen.append((t, t1)))
    assert outcome[0] == "done"
    reply = outcome[1]
    options, _ = run_request(request, SETTINGS, NAMES)
    res = blockflow.simulate(blockflow.Diagram.from_dict(data), **options)
    assert reply["series"][1]["values"] == res.get(f"{ADAPTER}.theta")[1].tolist()
    assert seen and all(t1 == 100 for _, t1 in seen) and seen[-1][0] == pytest.approx(reply["t_stop"], abs=0.01)


def test_the_worker_reports_a_failing_run_and_lives_on(worker):
    data = rohrs_data()
    outcome = worker.run(data, {"t_end": 1, "method": "NoSuchMethod"}, lambda t, t1: None)
    assert outcome[0] == "error" and "NoSuchMethod" in outcome[2]
    assert worker.run(data, {"t_end": 1}, lambda t, t1: None)[0] == "done"


def test_the_worker_imports_the_modules_of_registered_blocks():
    from blockflow.io.serve.runs import _user_modules
    from examples.thermostat import thermostat_diagram  # registers its own block types

    assert "examples.thermostat" in _user_modules()
    assert not any(m.split(".")[0] in ("blockflow", "blocks") for m in _user_modules())
    w = Worker()                         # a fresh one: it imports examples.thermostat before its first job
    try:
        outcome = w.run(thermostat_diagram().to_dict(), {"t_end": 2}, lambda t, t1: None)
    finally:
        w.close()
    assert outcome[0] == "done" and outcome[1]["status"] == "success"


def test_cancel_ends_a_run_in_progress():
    import threading

    w = Worker()
    data = rohrs_data()
    data["settings"] = {"tspan": [0, 100], "rtol": 1e-12, "atol": 1e-14}
    # A sweep of many variants at tight tolerance: long enough to be cancelled mid-way.
    request = {"t_end": 100, "sweep": {f"{ADAPTER}.gamma": list(np.linspace(0.1, 3, 200))}}
    outcome = {}
    started = threading.Event()
    thread = threading.Thread(target=lambda: outcome.setdefault("r", w.run(data, request,
                                                                           lambda t, t1: started.set())))
    thread.start()
    assert started.wait(120)
    w.cancel()
    thread.join(30)
    assert outcome["r"] == ("cancelled", None)
    assert w.process.poll() is not None


def test_the_reply_lists_a_hybrid_runs_events():
    from examples.thermostat import thermostat_diagram

    res = blockflow.simulate(thermostat_diagram(), (0, 8))
    reply = result_reply(res, [], {})
    assert reply["events"] and len(reply["events"]) == len(res.events)
    assert [e["t"] for e in reply["events"]] == [float(e.t) for e in res.events]
    assert all(0 < e["t"] <= 8 and e["name"] for e in reply["events"])
