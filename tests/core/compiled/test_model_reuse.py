"""Systems derived from one compile share the generated model code of their pattern.

``simulate(system, params=...)`` and ``with_params`` make a new system; its
compiled model is the code written for the pattern with only ``k`` written
anew (``blockflow.compiled._model_of``, ``writer.model_values``). Checked
here against the independent reference, a model written from scratch for the
derived system (``write_model``): the same text and every value of ``k``
equal, and the runs equal a fresh compile's exactly.
"""

import numpy as np
import pytest

pytest.importorskip("numba")

import blockflow.compiled as compiled  # noqa: E402
from blockflow import Diagram, compile, simulate  # noqa: E402
from blockflow.compiled.writer import write_model  # noqa: E402
from blocks import Gain, Saturation, Sensor, Step, Sum, TransferFunction, ZeroOrderHold  # noqa: E402


def chain(n: int = 6, tau: float = 1.0) -> Diagram:
    d = Diagram()
    d.add("r", Step(1.0))
    for i in range(n):
        d.add(f"lag{i}", Sensor(tau))
    d.connect("r.y", "lag0.u")
    for i in range(1, n):
        d.connect(f"lag{i - 1}.y", f"lag{i}.u")
    return d


def sampled_loop(upper: float = 0.5, period: float = 0.1) -> Diagram:
    """A saturated, sampled feedback loop: hits, events and held outputs (the driver fills k's places)."""
    d = Diagram()
    d.add("r", Step(1.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(4.0))
    d.add("sat", Saturation(-upper, upper))
    d.add("zoh", ZeroOrderHold(period))
    d.add("p", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "e.u0")
    d.connect("e.y", "k.u")
    d.connect("k.y", "sat.u")
    d.connect("sat.y", "zoh.u")
    d.connect("zoh.y", "p.u")
    d.connect("p.y", "e.u1")
    return d


def _written_anew(system) -> np.ndarray:
    return write_model(system).k


@pytest.mark.parametrize("first, overrides", [
    ({}, {"lag3.tau": 0.25}),
    ({}, {"lag0.tau": 2.0, "lag5.tau": 0.5}),
    # A batch axis is a pattern of its own (written once), then served to other batched values.
    ({"lag2.tau": np.array([0.5, 1.0, 2.0])}, {"lag2.tau": np.array([3.0, 0.25, 1.5])}),
], ids=["one", "two", "batch"])
def test_a_derived_system_reuses_the_code_with_its_own_values(first, overrides, monkeypatch):
    base = compile(chain())
    model = compiled._model_of(base.with_params(first))
    derived = base.with_params(overrides)
    reference = write_model(derived)
    calls = []
    monkeypatch.setattr(compiled, "write_model", lambda s: calls.append(s) or write_model(s))
    reused = compiled._model_of(derived)
    assert calls == [], "the derived system's model was written anew"
    assert reused.module is model.module
    assert reused.code.source == reference.source
    assert reused.k.shape == reference.k.shape
    assert np.array_equal(reused.k, reference.k)
    assert not np.array_equal(reused.k, model.k)


def test_values_follow_the_system_not_the_first_one_written():
    """Derived from a derived system, and back to the base values: k is the system's own each time."""
    base = compile(chain())
    compiled._model_of(base)
    first = base.with_params({"lag1.tau": 3.0})
    second = first.with_params({"lag4.tau": 0.1})
    back = second.with_params({"lag1.tau": 1.0, "lag4.tau": 1.0})
    for system in (first, second, back):
        assert np.array_equal(compiled._model_of(system).k, _written_anew(system))
    assert np.array_equal(compiled._model_of(back).k, compiled._model_of(base).k)


def test_a_hybrid_system_reuses_the_code_and_runs_as_a_fresh_compile():
    base = compile(sampled_loop())
    simulate(base, (0.0, 3.0))
    changed = {"sat.upper": 0.8, "k.k": 2.5}
    reused = simulate(base, (0.0, 3.0), params=changed)
    fresh = simulate(compile(sampled_loop(upper=0.8)).with_params({"k.k": 2.5}), (0.0, 3.0))
    assert reused.backend == fresh.backend == "numba"
    assert np.array_equal(compiled._model_of(base.with_params(changed)).k,
                          _written_anew(base.with_params(changed)))
    assert np.array_equal(reused.t, fresh.t)
    assert np.array_equal(reused.x, fresh.x)
    assert [(e.t, e.name) for e in reused.events] == [(e.t, e.name) for e in fresh.events]


def test_a_batch_of_initial_states_gets_one_row_per_variant():
    base = compile(chain())
    compiled._model_of(base)
    batch = base.with_batch(4)
    assert np.array_equal(compiled._model_of(batch).k, _written_anew(batch))
    assert compiled._model_of(batch).k.shape[0] == 4
