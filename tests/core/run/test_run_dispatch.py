"""The dispatch table: every kind of run has one runner, and the result says which backend ran and why."""

import warnings

import numpy as np
import pytest

from blockflow import BlockflowWarning, Diagram, compile, simulate
from blockflow.compiled import NotCompilable
from blockflow.run import runners
from blockflow.run.dispatch import TABLE, RunKind, choose
from blockflow.run.options import RunOptions
from blocks import Gain, Sensor, Step, TransferFunction, ZeroOrderHold


def lag():
    d = Diagram()
    d.add("r", Step())
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "lag.u")
    return d


def sampled():
    d = lag()
    d.add("zoh", ZeroOrderHold(0.1))
    d.connect("lag.y", "zoh.u")
    return d


def static():
    d = Diagram()
    d.add("r", Step())
    d.add("g", Gain(2.0))
    d.connect("r.y", "g.u")
    return d


def route(model, **options):
    system = compile(model) if isinstance(model, Diagram) else model
    if "params" in options:
        system = system.with_params(options.pop("params"))
    return choose(system, RunOptions.build((0.0, 1.0), **options).for_system(system))


def test_every_kind_has_one_runner():
    kinds = {RunKind(e, t, s, b) for e in ("ode", "sde") for t in ("smooth", "hybrid") for s in ("one", "batch")
             for b in ("numba", "python")}
    kinds |= {RunKind("static", "smooth", s, "python") for s in ("one", "batch")}
    assert set(TABLE) == kinds
    assert TABLE[RunKind("ode", "smooth", "one", "python")] is runners.ode
    assert TABLE[RunKind("ode", "hybrid", "batch", "python")] is runners.hybrid
    # The table decides smooth or hybrid once: the compiled runners do not decide again.
    assert TABLE[RunKind("ode", "smooth", "batch", "numba")] is runners.compiled_ode
    assert TABLE[RunKind("ode", "hybrid", "one", "numba")] is runners.compiled_hybrid
    assert TABLE[RunKind("sde", "smooth", "one", "numba")] is runners.sde
    assert TABLE[RunKind("sde", "hybrid", "batch", "numba")] is runners.sde_hybrid


def test_the_smooth_compiled_loop_refuses_a_hybrid_system():
    from blockflow.compiled import prepare
    from blockflow.compiled.ode_run import solve_ode_compiled
    from blockflow.runtime.backend import BackendError

    system = compile(sampled())
    with pytest.raises(BackendError, match="solve_hybrid_compiled"):
        solve_ode_compiled(prepare(system, "numba", "RK45", hybrid=True), system, (0.0, 1.0), system.x0)


@pytest.mark.parametrize("model, options, kind, words", [
    (lag, {}, ("ode", "smooth", "one", "numba"), "compiled"),
    (lag, {"backend": "python"}, ("ode", "smooth", "one", "python"), "backend='python' asked for"),
    (lag, {"method": "BDF"}, ("ode", "smooth", "one", "python"), "method 'BDF' has no compiled loop"),
    (lag, {"method": "dopri5"}, ("ode", "smooth", "one", "numba"), "compiled"),        # the RK45 loop
    (lag, {"params": {"lag.den": np.array([[1.0, 1.0], [1.0, 2.0]]).T}}, ("ode", "smooth", "batch", "numba"),
     "compiled"),
    (lag, {"tstops": [0.5]}, ("ode", "hybrid", "one", "numba"), "compiled"),
    (sampled, {"params": {"lag.den": np.array([[1.0, 1.0], [1.0, 2.0]]).T}}, ("ode", "hybrid", "batch", "numba"),
     "compiled"),
    (static, {}, ("static", "smooth", "one", "python"), "no states to integrate"),
])
def test_the_route_and_its_reason(model, options, kind, words):
    chosen = route(model(), **options)
    assert tuple(chosen.kind) == kind and chosen.backend == kind[3]
    assert words in chosen.reason
    assert (chosen.model is None) == (kind[3] == "python")


def test_a_system_that_asks_for_a_plan_by_name_runs_the_reference():
    for kind in ("plain", "fused"):
        chosen = route(compile(lag()).with_backend(kind))
        assert chosen.backend == "python" and f"its {kind!r} plan" in chosen.reason
    assert route(compile(lag()).with_backend("plain"), backend="numba").backend == "numba"   # numba insists


def test_an_sde_run_is_routed_by_its_noise():
    d = Diagram()
    d.add("r", Step())
    d.add("s", Sensor(tau=0.1, noise=0.2))
    d.connect("r.y", "s.u")
    assert tuple(route(d, n_paths=8, seed=1).kind) == ("sde", "smooth", "batch", "numba")
    assert tuple(route(d, noise=False).kind) == ("ode", "smooth", "one", "numba")
    # A hybrid SDE runs compiled too (the hybrid driver's SDE segment).
    assert tuple(route(d, tstops=[0.5], seed=1).kind) == ("sde", "hybrid", "one", "numba")


def test_the_result_says_which_backend_ran_and_why_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlockflowWarning)
        compiled = simulate(lag(), (0, 1), backend="auto")
        reference = simulate(lag(), (0, 1), backend="auto", method="LSODA")
    assert (compiled.backend, compiled.backend_reason) == ("numba", "compiled")
    assert reference.backend == "python" and "method 'LSODA'" in reference.backend_reason
    assert "backend='numba'" in repr(compiled) and compiled.select("lag").backend == "numba"
    python = simulate(lag(), (0, 1), backend="python")
    assert python.backend == "python" and python.backend_reason.startswith("backend='python'")
    np.testing.assert_allclose(compiled.x, python.x, rtol=1e-12, atol=1e-15)   # RK45: scipy's steps
    assert compiled.nfev == python.nfev


def test_numba_asked_for_that_cannot_run_still_raises():
    with pytest.raises(NotCompilable, match="method 'LSODA' has no compiled loop"):
        simulate(lag(), (0, 1), backend="numba", method="LSODA")


def test_a_broken_numba_install_runs_the_reference_and_says_why(monkeypatch):
    import blockflow.compiled as compiled

    monkeypatch.setattr(compiled, "numba_available", lambda: False)
    res = simulate(lag(), (0, 1), backend="auto")
    assert res.backend == "python" and "numba cannot be imported" in res.backend_reason


def test_dopri5_is_rk45_on_the_reference_path():
    """The Fortran codes are gone: "dopri5" / "dop853" are solve_ivp's RK45 / DOP853 there."""
    for name, twin in (("dopri5", "RK45"), ("dop853", "DOP853")):
        named = simulate(lag(), (0, 3), method=name, backend="python", rtol=1e-8, atol=1e-10)
        plain = simulate(lag(), (0, 3), method=twin, backend="python", rtol=1e-8, atol=1e-10)
        assert named.method == name and named.nfev == plain.nfev
        np.testing.assert_array_equal(named.x, plain.x)
