"""simulate(..., executor=) when things go wrong: chunks that stop early, executors that are closed or empty.

The reference is the local run of the same call, whatever it gives: the
distributed result must equal it field by field. The executors here are
small (one dask worker thread in this process, thread pools): the faults,
not the speed, are what is tested.
"""

from __future__ import annotations

import concurrent.futures as cf
import re
import threading
import warnings
from functools import cache

import numpy as np
import pytest

from blockflow import BlockflowWarning, Diagram, ParameterError, simulate
from blocks import Gain, Integrator, Saturation, Sensor, Sine
from examples.bouncing_ball import ball_diagram

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0")
    client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def assert_same_run(res, ref):
    """``res`` (distributed) equals ``ref`` (local) field by field: t, x, status, t_stop, message,
    diverged_at, events, held."""
    assert res.batch_shape == ref.batch_shape
    np.testing.assert_array_equal(res.t, ref.t)
    assert res.x.shape == ref.x.shape
    np.testing.assert_array_equal(np.isnan(res.x), np.isnan(ref.x))      # the same columns stopped, as early
    np.testing.assert_allclose(res.x, ref.x, rtol=1e-6, atol=1e-8, equal_nan=True)
    assert res.status == ref.status
    assert res.t_stop == pytest.approx(ref.t_stop, rel=1e-9)
    if res.message != ref.message:
        # Several chunks: the run's message counts the columns and names the first one; what that
        # chunk said follows, with the same time as the local run's first stop.
        assert res.message.startswith(f"{ref.status} in "), res.message
        first = re.search(r"t = ([-+.e0-9]+)", ref.message).group(1)
        assert f"t = {first}" in res.message, (res.message, ref.message)
    if ref.diverged_at is None:
        assert res.diverged_at is None
    else:
        # A chunk of a hybrid batch takes steps of its own (the batch steps together): its crossing of
        # the bound agrees to the integration's error (rtol 1e-10); the EM tests check x bit for bit.
        np.testing.assert_allclose(res.diverged_at, ref.diverged_at, rtol=1e-9)
    # Each column's events in order (columns whose events coincide may come in either order: their
    # times are equal only to rounding).
    mine, local = (sorted(r.events, key=lambda e: (-1 if e.index is None else e.index, e.t)) for r in (res, ref))
    assert [(e.name, e.index) for e in mine] == [(e.name, e.index) for e in local]
    np.testing.assert_allclose([e.t for e in mine], [e.t for e in local], rtol=1e-9)
    if ref.held is None:
        assert res.held is None
    else:
        np.testing.assert_array_equal(res.held, ref.held)


# -- item 13: chunks that stop early ---------------------------------------------------------------------------
BALL_SPAN = (0.0, 6.0)
BALL = {"rtol": 1e-8, "atol": 1e-10, "t_eval": np.linspace(*BALL_SPAN, 61)}


def growth_diagram() -> Diagram:
    """``x' = k x`` (an integrator fed back through a gain) and, unrelated to it, a sine through a saturation."""
    d = Diagram()
    d.add("int", Integrator(initial=1.0))
    d.add("gain", Gain(1.0))
    d.connect("int.y", "gain.u")
    d.connect("gain.y", "int.u")
    d.add("src", Sine(omega=1.0))
    d.add("sat", Saturation(-0.5, 0.5))
    d.connect("src.y", "sat.u")
    return d


GROWTH_SPAN = (0.0, 10.0)
# Tight tolerances: a chunk of one variant takes other steps than the batch of two (the hybrid loop
# steps a batch together), so the two agree to the integration's error, here well below the test's 1e-6.
GROWTH = {"t_eval": np.linspace(*GROWTH_SPAN, 101), "rtol": 1e-10, "atol": 1e-12}


def noisy_growth() -> Diagram:
    """``dx = (k - 1) x / tau dt + sigma dW``: an Ornstein-Uhlenbeck path for k = 0, a diverging one for k = 4."""
    d = Diagram()
    d.add("sensor", Sensor(tau=0.5, noise=0.3))
    d.add("gain", Gain(0.0))
    d.connect("sensor.y", "gain.u")
    d.connect("gain.y", "sensor.u")
    return d


EM = {"method": "EM", "dt": 5.0 / 512, "seed": 7}


@cache
def hybrid_columns_stop_alone() -> bool:
    """A diverging variant of a hybrid batch stops only itself (issue 19, item 12, lands beside this)."""
    ref = simulate(growth_diagram(), GROWTH_SPAN, params={"gain.k": np.array([-1.0, 2.0])}, **GROWTH)
    return ref.t[-1] == GROWTH_SPAN[1]


@pytest.mark.parametrize("chunk_size", [1, 2])
def test_a_sweep_of_bouncing_balls_that_stop_as_zeno_is_the_local_run(client, chunk_size):
    d = ball_diagram()
    params = {"ball.e": np.array([0.5, 0.8, 0.9])}      # Zeno at 1.35 s and 4.06 s; 0.9 bounces past 6 s
    ref = simulate(d, BALL_SPAN, params=params, **BALL)
    assert ref.status == "zeno" and np.isnan(ref.x[0, -1, :2]).all()        # what the test is about
    res = simulate(d, BALL_SPAN, params=params, executor=client, chunk_size=chunk_size, **BALL)
    assert_same_run(res, ref)


def test_a_sweep_whose_every_chunk_stops_early_is_the_local_run(client):
    d = ball_diagram()
    params = {"ball.e": np.array([0.5, 0.8])}          # every chunk stops before t1, each at its own time
    ref = simulate(d, BALL_SPAN, params=params, **BALL)
    assert ref.t[-1] < BALL_SPAN[1]
    assert_same_run(simulate(d, BALL_SPAN, params=params, executor=client, chunk_size=1, **BALL), ref)


def test_kept_signals_of_chunks_that_stop_early_are_the_local_run(client):
    d = ball_diagram()
    params = {"ball.e": np.array([0.5, 0.8, 0.9])}
    ref = simulate(d, BALL_SPAN, params=params, keep=["ball.h"], **BALL)
    res = simulate(d, BALL_SPAN, params=params, keep=["ball.h"], executor=client, chunk_size=1, **BALL)
    assert_same_run(res, ref)
    h, h_ref = res.signal("ball.h"), ref.signal("ball.h")
    np.testing.assert_array_equal(np.isnan(h), np.isnan(h_ref))
    np.testing.assert_allclose(h, h_ref, rtol=1e-6, atol=1e-8, equal_nan=True)


@pytest.mark.parametrize("chunk_size", [1, 2])
def test_a_diverging_variant_beside_a_saturation_is_the_local_run(client, chunk_size):
    if chunk_size == 1 and not hybrid_columns_stop_alone():
        pytest.skip("a hybrid batch still stops every variant when one diverges (issue 19, item 12)")
    d = growth_diagram()
    params = {"gain.k": np.array([-1.0, 2.0])}         # k = 2 reaches the bound 1e6 at t = 6.9
    ref = simulate(d, GROWTH_SPAN, params=params, **GROWTH)
    assert ref.status == "diverged"
    res = simulate(d, GROWTH_SPAN, params=params, executor=client, chunk_size=chunk_size, **GROWTH)
    assert_same_run(res, ref)


@pytest.mark.parametrize(("k", "n_paths", "chunk_size"), [((0.0, 4.0), 1, 1), ((0.0, 4.0), 2, 1),
                                                         ((4.0,), 3, 1), ((4.0,), 3, 2)])
def test_a_diverging_em_path_is_the_local_run_bit_for_bit(client, k, n_paths, chunk_size):
    d = noisy_growth()
    params = {"gain.k": np.array(k)}
    ref = simulate(d, (0.0, 5.0), params=params, n_paths=n_paths, **EM)
    assert ref.status == "diverged" and np.isfinite(ref.diverged_at).any()
    res = simulate(d, (0.0, 5.0), params=params, n_paths=n_paths, executor=client, chunk_size=chunk_size, **EM)
    assert_same_run(res, ref)
    np.testing.assert_array_equal(res.x, ref.x)


# -- item 7: executors that are shut down ------------------------------------------------------------------------
SWEEP = {"params": {"ball.e": np.array([0.5, 0.6])}, "t_eval": np.linspace(0.0, 1.0, 11)}


@pytest.mark.parametrize("kind", [cf.ThreadPoolExecutor, cf.ProcessPoolExecutor])
def test_a_pool_after_shutdown_is_refused_saying_so(kind):
    pool = kind(1)
    pool.shutdown()
    with pytest.raises(ParameterError, match="shut down") as info:
        simulate(ball_diagram(), (0.0, 1.0), executor=pool, **SWEEP)
    assert info.value.name == "executor" and info.value.value is pool
    assert kind.__name__ in str(info.value)


def test_a_closed_dask_client_is_refused_saying_so():
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0")
    closed = distributed.Client(cluster)
    closed.close()
    try:
        with pytest.raises(ParameterError, match="shut down") as info:
            simulate(ball_diagram(), (0.0, 1.0), executor=closed, **SWEEP)
        assert info.value.name == "executor" and "dask Client" in str(info.value)
    finally:
        cluster.close()


# -- item 15: a cluster with no workers ----------------------------------------------------------------------------
def test_a_cluster_without_workers_warns_shows_it_and_runs_once_one_joins(capsys):
    cluster = distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=":0")
    client = distributed.Client(cluster)

    def add_a_worker():
        # Once the chunks are waiting on the scheduler (or after a minute, so that nothing hangs).
        for _ in range(600):
            if cluster.scheduler.tasks:
                break
            threading.Event().wait(0.1)
        cluster.scale(1)

    helper = threading.Thread(target=add_a_worker, daemon=True)
    try:
        ref = simulate(ball_diagram(), (0.0, 1.0), **SWEEP)
        helper.start()
        with pytest.warns(BlockflowWarning, match="no workers") as caught:
            res = simulate(ball_diagram(), (0.0, 1.0), executor=client, chunk_size=1, progress=True, **SWEEP)
        assert caught[0].filename == __file__          # it points at the call
        assert_same_run(res, ref)
        err = capsys.readouterr().err
        assert "dask, 0 workers" in err and "waiting: the cluster has no workers" in err
        assert "2 / 2 chunks" in err
    finally:
        helper.join(timeout=70)
        client.close()
        cluster.close()


def test_a_cluster_with_workers_does_not_warn(client, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlockflowWarning)
        simulate(ball_diagram(), (0.0, 1.0), executor=client, chunk_size=1, progress=True, **SWEEP)
    assert "waiting" not in capsys.readouterr().err
