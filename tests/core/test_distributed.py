"""simulate(..., executor=): a batch split into chunks on a dask cluster or a concurrent.futures pool.

The reference is always the local run of the same call: the distributed
result must equal it (to rounding; SDE paths bit for bit) whatever the
executor, the chunk size or the worker count, also when a worker process is
killed mid-run. One LocalCluster of two worker processes serves the module.
"""

from __future__ import annotations

import concurrent.futures as cf
import inspect
import multiprocessing
import os
import signal
import sys
from functools import cache

import numpy as np
import pytest
from toy_blocks import Add, Const, Lag

import blockflow
from blockflow import Block, Diagram, ParameterError, simulate
from blockflow.distributed import (
    DISTRIBUTED_EXTRA,
    MIN_CHUNK,
    DistributedError,
    DistributedExtraError,
    VariantError,
    default_chunk_size,
    local_cluster,
    plan_chunks,
    require_distributed,
)
from blocks import Relay, Sensor, Sine, Source

distributed = pytest.importorskip("distributed")

SPAN = (0.0, 2.0)
T_EVAL = np.linspace(*SPAN, 41)
TAUS = np.linspace(0.5, 2.0, 7)
# Steps of one fixed size (each step's error far below the tolerances, so none is rejected): every
# column takes the same steps whether it runs alone, in a chunk or in the whole batch, with lockstep
# batches too.
FIXED_STEPS = {"first_step": 1 / 64, "max_step": 1 / 64, "rtol": 1e-3, "atol": 1e-3, "t_eval": T_EVAL}
# An SDE ensemble on fixed Euler-Maruyama steps.
EM = {"method": "EM", "dt": 2.0 / 256, "seed": 7}


# -- blocks for the faults (module level: the workers import them by name) ------------------------------------
class KillOnce(Block):
    """``y = 0``; in a worker process, once (a marker file says it happened), kills that process
    halfway through the span for a variant whose parameter ``die`` is 1. Never in this process."""

    def __init__(self, marker: str | None):
        super().__init__()
        self.add_output("y", 1)
        self.add_param("die", 0.0)
        self.marker = marker and str(marker)         # None: kill every time
        self.home = os.getpid()          # the process that made it (a worker that imports this module has another)

    def output(self, t, x, u, p):
        dying = np.any(np.asarray(p["die"]) == 1.0) and np.any(np.asarray(t) >= 1.0)
        if dying and os.getpid() != self.home and not (self.marker and os.path.exists(self.marker)):
            if self.marker:
                with open(self.marker, "w"):
                    pass
            os.kill(os.getpid(), signal.SIGKILL)
        zero = np.zeros(1)
        return {"y": np.broadcast_to(zero[:, None], (1, *x.shape[1:])) if x.ndim > 1 else zero}


class Fragile(Block):
    """``y = u``, but raises for a variant whose parameters ``bad`` and ``worse`` are 1 once t > 0.5."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)
        self.add_param("bad", 0.0)
        self.add_param("worse", 1.0)

    def output(self, t, x, u, p):
        if np.any((np.asarray(p["bad"]) == 1.0) & (np.asarray(p["worse"]) == 1.0)) and np.any(np.asarray(t) > 0.5):
            raise ValueError("fragile: this variant is bad")
        return {"y": u["u"]}


def lag_loop(extra: Block | None = None, name: str = "extra") -> Diagram:
    """A constant through a lag, optionally through ``extra`` (a block with input u) or beside it (a source)."""
    d = Diagram()
    d.add("c", Const(1.0))
    d.add("lag", Lag(tau=1.0))
    if extra is None:
        d.connect("c.y", "lag.u")
    elif extra.inputs:
        d.add(name, extra)
        d.connect("c.y", f"{name}.u")
        d.connect(f"{name}.y", "lag.u")
    else:
        d.add(name, extra)
        d.add("sum", Add())
        d.connect("c.y", "sum.u0")
        d.connect(f"{name}.y", "sum.u1")
        d.connect("sum.y", "lag.u")
    return d


def noisy_lag() -> Diagram:
    d = Diagram()
    d.add("c", Const(1.0))
    d.add("sensor", Sensor(tau=0.5, noise=0.3))
    d.connect("c.y", "sensor.u")
    return d


# -- what exists yet (other parts of the issue land beside this one) -------------------------------------------
@cache
def own_steps() -> bool:
    """Every column of an ODE batch on its own steps: column 1 of a batch equals its run alone."""
    d = lag_loop()
    batch = simulate(d, SPAN, params={"lag.tau": np.array([0.01, 2.0])}, t_eval=T_EVAL)
    alone = simulate(d, SPAN, params={"lag.tau": np.array([2.0])}, t_eval=T_EVAL)
    return batch.x.shape == (1, T_EVAL.size, 2) and np.allclose(batch.x[..., 1], alone.x[..., 0], rtol=1e-12,
                                                                  atol=1e-15)


@cache
def first_path_works() -> bool:
    if "first_path" not in inspect.signature(simulate).parameters:
        return False
    try:
        simulate(noisy_lag(), SPAN, n_paths=2, first_path=3, **EM)
    except TypeError:
        return False
    return True


@cache
def own_path_steps() -> bool:
    """Every SDE path on its own adaptive steps: path 1 of an ensemble equals its run alone."""
    if not first_path_works():
        return False
    d = noisy_lag()
    both = simulate(d, SPAN, n_paths=2, seed=3, params={"sensor.tau": np.array([0.05])})
    alone = simulate(d, SPAN, n_paths=1, first_path=1, seed=3, params={"sensor.tau": np.array([0.05])})
    return np.array_equal(both.x[..., 0, 1], alone.x[..., 0])


def needs_first_path():
    if not first_path_works():
        pytest.skip("simulate(first_path=) is not there yet: chunks of an ensemble's paths need it")


def needs_keep():
    if "keep" not in inspect.signature(simulate).parameters or not hasattr(blockflow.SimulationResult, "select"):
        pytest.skip("simulate(keep=) is not there yet")


def make_grid(axes):
    """``blockflow.grid(axes)`` (imported from its module: the package may not export it yet)."""
    grid = pytest.importorskip("blockflow.grid", reason="blockflow.grid is not there yet")
    return grid.grid(axes)


# -- executors ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool whose workers fork from a server that has imported blockflow and this module once.

    Not plain fork: this process runs the dask client's threads, and a forked child may inherit a
    lock one of them held; not spawn: each worker would import everything again (seconds apiece).
    """
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["numpy", "scipy.integrate", "blockflow", "blocks", __name__])
    return cf.ProcessPoolExecutor(workers, mp_context=context)


@pytest.fixture(scope="module")
def pool2():
    with process_pool(2) as pool:
        yield pool


def assert_same(res, ref, *, exact: bool = False):
    """The distributed result ``res`` equals the local ``ref``: every array, the shapes, the status."""
    assert res.batch_shape == ref.batch_shape
    assert res.status == ref.status
    np.testing.assert_array_equal(res.t, ref.t)
    assert res.x.shape == ref.x.shape
    if exact:
        np.testing.assert_array_equal(res.x, ref.x)
    else:
        np.testing.assert_allclose(res.x, ref.x, rtol=1e-12, atol=1e-14)
    if ref.diverged_at is None:
        assert res.diverged_at is None
    else:
        np.testing.assert_array_equal(res.diverged_at, ref.diverged_at)
    assert res.system.param_batch == ref.system.param_batch


# -- chunks -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("variants", "paths", "size"), [(7, 1, 1), (7, 1, 3), (7, 1, 100), (1, 10, 3),
                                                         (3, 4, 5), (3, 4, 4), (3, 10, 4), (1, 1, 16),
                                                         (256, 1, 64)])
def test_chunks_are_rectangles_covering_every_column_once_in_order(variants, paths, size):
    chunks = plan_chunks(variants, paths, size)
    covered = []
    for chunk in chunks:
        (p0, p1) = chunk.paths
        assert len(chunk.variants) == 1 or (p0, p1) == (0, paths)      # a rectangle: one variant, or all paths
        cols = [v * paths + k for v in chunk.variants for k in range(p0, p1)]
        np.testing.assert_array_equal(chunk.columns, cols)
        assert [chunk.column(i) for i in range(chunk.size)] == [divmod(c, paths) for c in cols]
        assert chunk.size <= max(size, paths)
        covered += cols
    assert covered == list(range(variants * paths))
    sizes = [c.size for c in chunks]
    assert max(sizes) - min(sizes) <= max(1, paths if paths < size else 1)


def test_chunks_are_ranges_in_column_order():
    chunks = plan_chunks(256, 1, 64)
    assert [(c.variants.start, c.variants.stop) for c in chunks] == [(0, 64), (64, 128), (128, 192), (192, 256)]
    assert [c.describe() for c in plan_chunks(2, 10, 4)][:2] == ["chunk 0 (variant 0, paths 0 to 3)",
                                                                 "chunk 1 (variant 0, paths 4 to 6)"]


def test_default_chunk_size_is_one_chunk_per_worker_above_a_floor():
    assert default_chunk_size(10_000, 2) == 5000          # one chunk per worker
    assert default_chunk_size(2304, 2) == 1152             # the 48 x 48 map
    assert default_chunk_size(2305, 2) == 1153             # rounded up: never a third, tiny chunk
    assert default_chunk_size(100, 2) == MIN_CHUNK         # few columns: not below the floor
    assert default_chunk_size(5, 8) == MIN_CHUNK


# -- results equal the local run ----------------------------------------------------------------------------------
def test_parameter_batch_on_dask_equals_the_local_run(client):
    d = lag_loop()
    params = {"lag.tau": TAUS}
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)
    res = simulate(d, SPAN, params=params, executor=client, chunk_size=3, **FIXED_STEPS)
    assert_same(res, ref)
    np.testing.assert_allclose(res.signal("lag.y"), ref.signal("lag.y"), rtol=1e-12, atol=1e-14)
    assert res.nfev > 0 and res.method == "RK45"


def test_parameter_batch_on_own_steps_equals_the_local_run(client):
    if not own_steps():
        pytest.skip("ODE batches still share their steps: chunks of a batch step differently from the whole")
    d = lag_loop()
    params = {"lag.tau": np.geomspace(0.01, 3.0, 9)}
    ref = simulate(d, SPAN, params=params)                  # default tolerances and report times
    res = simulate(d, SPAN, params=params, executor=client, chunk_size=2)
    assert_same(res, ref)


def test_grid_on_dask_equals_the_local_run(client):
    d = lag_loop(KillOnce("/nonexistent/never"), "k")       # a second parameter to sweep (die = 0 or 2: no kill)
    g = make_grid({"lag.tau": [0.5, 1.0, 2.0], "k.die": [0.0, 2.0]})
    ref = simulate(d, SPAN, params=g, **FIXED_STEPS)
    res = simulate(d, SPAN, params=g, executor=client, chunk_size=4, **FIXED_STEPS)
    assert res.batch_shape == (3, 2) and res.grid == g
    assert_same(res, ref)
    np.testing.assert_allclose(res.state("lag")[0, -1], 1 - np.exp(-2.0 / np.array([0.5, 1.0, 2.0]))[:, None]
                               * np.ones(2), rtol=1e-3)


def test_sde_ensemble_on_dask_is_bit_for_bit_the_local_run(client):
    d = noisy_lag()
    params = {"sensor.tau": np.array([0.25, 0.5, 1.0])}
    ref = simulate(d, SPAN, params=params, n_paths=8, **EM)
    res = simulate(d, SPAN, params=params, n_paths=8, executor=client, chunk_size=8, **EM)   # by variants
    assert res.batch_shape == (3, 8) and res.seed == EM["seed"] and res.n_paths == 8
    assert_same(res, ref, exact=True)
    assert res.system.param_batch == 24                     # each variant repeated for its paths, as locally
    np.testing.assert_array_equal(res.signal("sensor.y"), ref.signal("sensor.y"))


def test_sde_paths_split_over_chunks_are_bit_for_bit_the_local_run(client):
    needs_first_path()
    d = noisy_lag()
    params = {"sensor.tau": np.array([0.25, 1.0])}
    ref = simulate(d, SPAN, params=params, n_paths=10, **EM)
    res = simulate(d, SPAN, params=params, n_paths=10, executor=client, chunk_size=3, **EM)
    assert_same(res, ref, exact=True)
    ref = simulate(d, SPAN, n_paths=5, first_path=4, **EM)   # a slice of a larger ensemble
    res = simulate(d, SPAN, n_paths=5, first_path=4, executor=client, chunk_size=2, **EM)
    assert_same(res, ref, exact=True)
    assert res.first_path == 4


def test_an_adaptive_ensemble_split_over_chunks_is_bit_for_bit_the_local_run(client):
    if not own_path_steps():
        pytest.skip("adaptive SDE paths still share their steps: chunks of paths step differently")
    d = noisy_lag()
    params = {"sensor.tau": np.array([0.25, 1.0])}
    ref = simulate(d, SPAN, params=params, n_paths=12, seed=3)             # adaptive SRA1
    assert ref.method == "SRA1" and ref.dt is None
    for size in (1, 5, 12):
        res = simulate(d, SPAN, params=params, n_paths=12, seed=3, executor=client, chunk_size=size)
        assert_same(res, ref, exact=True)


def test_events_come_back_with_their_columns(client):
    d = Diagram()
    d.add("src", Sine(omega=1.0))
    d.add("relay", Relay(0.5, -0.5))
    d.add("lag", Lag())
    d.connect("src.y", "relay.u")
    d.connect("relay.y", "lag.u")
    params = {"src.omega": np.array([1.0, 2.0, 3.0, 4.0, 5.0])}
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)
    res = simulate(d, SPAN, params=params, executor=client, chunk_size=2, **FIXED_STEPS)
    # (The states are not compared here: a local hybrid batch restarts every column at any column's
    # event, so its steps depend on which columns share the batch.)
    assert res.batch_shape == ref.batch_shape and res.status == ref.status
    assert [(e.name, e.index) for e in res.events] == [(e.name, e.index) for e in ref.events]
    assert {e.index for e in ref.events} == {0, 1, 2, 3, 4}
    np.testing.assert_allclose([e.t for e in res.events], [e.t for e in ref.events], rtol=1e-12)
    np.testing.assert_array_equal(res.held, ref.held)
    np.testing.assert_array_equal(res.signal("relay.y"), ref.signal("relay.y"))


def test_chunk_size_and_worker_count_do_not_change_the_result(client, pool2):
    d = lag_loop()
    params = {"lag.tau": TAUS}
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)
    with process_pool(1) as pool1:
        runs = [simulate(d, SPAN, params=params, executor=executor, chunk_size=size, **FIXED_STEPS)
                for executor in (pool1, pool2, client) for size in (1, 3, None)]
    for res in runs:            # the same to rounding (batched products of another width may round otherwise)
        assert_same(res, ref)
        np.testing.assert_allclose(res.x, runs[0].x, rtol=1e-12, atol=1e-14)


def test_an_ensemble_with_chunks_of_any_size_is_the_same(client):
    d = noisy_lag()
    params = {"sensor.tau": np.array([0.25, 0.5, 1.0])}
    ref = simulate(d, SPAN, params=params, n_paths=4, **EM)
    sizes = (1, 3, 4, None) if first_path_works() else (4, 8, None)
    for size in sizes:
        assert_same(simulate(d, SPAN, params=params, n_paths=4, executor=client, chunk_size=size, **EM), ref,
                    exact=True)


def _compiled_on_workers():
    import blockflow.distributed

    return list(blockflow.distributed._SYSTEMS)


def test_each_worker_compiles_a_model_once_not_once_per_chunk(client):
    d = lag_loop(Fragile(), "f")                 # a model no other test sends to dask with these values
    d.replace("c", Const(0.25))
    before = client.run(_compiled_on_workers)
    simulate(d, SPAN, params={"lag.tau": np.linspace(0.5, 2.0, 12)}, executor=client, chunk_size=1, **FIXED_STEPS)
    after = client.run(_compiled_on_workers)
    new = {worker: [key for key in keys if key not in before.get(worker, [])] for worker, keys in after.items()}
    assert all(len(keys) <= 1 for keys in new.values()) and sum(map(len, new.values())) >= 1
    assert len({key for keys in new.values() for key in keys}) == 1      # one model: one digest


def test_a_thread_pool_runs_the_chunks(client):
    d = lag_loop()
    params = {"lag.tau": TAUS}
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)
    with cf.ThreadPoolExecutor(2) as pool:
        assert_same(simulate(d, SPAN, params=params, executor=pool, chunk_size=2, **FIXED_STEPS), ref)


def test_a_compiled_system_and_per_variant_x0_travel(pool2):
    system = blockflow.compile(lag_loop())
    x0 = {"lag": np.linspace(-1.0, 1.0, TAUS.size)[None, :]}
    ref = simulate(system, SPAN, params={"lag.tau": TAUS}, x0=x0, **FIXED_STEPS)
    res = simulate(system, SPAN, params={"lag.tau": TAUS}, x0=x0, executor=pool2, chunk_size=2, **FIXED_STEPS)
    assert_same(res, ref)
    np.testing.assert_allclose(res.x[0, 0], np.linspace(-1.0, 1.0, TAUS.size))


def test_kept_names_are_computed_on_the_workers(client):
    needs_keep()
    d = lag_loop()
    params = {"lag.tau": TAUS}
    ref = simulate(d, SPAN, params=params, keep=["lag.y"], **FIXED_STEPS)
    res = simulate(d, SPAN, params=params, keep=["lag.y"], executor=client, chunk_size=3, **FIXED_STEPS)
    assert res.kept is not None and res.kept.states == ref.kept.states
    assert set(res.kept.signals) == set(ref.kept.signals)
    np.testing.assert_allclose(res.signal("lag.y"), ref.signal("lag.y"), rtol=1e-12, atol=1e-14)
    assert res.x.shape == ref.x.shape


# -- faults -------------------------------------------------------------------------------------------------------
def _killing_run(executor, marker):
    d = lag_loop(KillOnce(marker), "k")
    die = np.zeros(TAUS.size)
    die[4] = 1.0                                             # the variant whose chunk dies, once
    params = {"lag.tau": TAUS, "k.die": die}
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)   # here it never kills
    res = simulate(d, SPAN, params=params, executor=executor, chunk_size=2, **FIXED_STEPS)
    return res, ref


def test_a_killed_dask_worker_costs_a_retry_and_the_result_is_whole(client, tmp_path):
    marker = tmp_path / "killed"
    res, ref = _killing_run(client, marker)
    assert marker.exists()                                   # a worker did die
    assert_same(res, ref)


def test_a_killed_pool_worker_costs_a_retry_and_the_result_is_whole(tmp_path):
    marker = tmp_path / "killed"
    with process_pool(2) as pool:
        res, ref = _killing_run(pool, marker)
    assert marker.exists()
    assert_same(res, ref)


def test_a_chunk_that_kills_every_worker_is_an_error_naming_it():
    d = lag_loop(KillOnce(None), "k")
    die = np.zeros(TAUS.size)
    die[6] = 1.0
    with process_pool(1) as pool, pytest.raises(DistributedError) as info:
        simulate(d, SPAN, params={"lag.tau": TAUS, "k.die": die}, executor=pool, chunk_size=4, **FIXED_STEPS)
    assert info.value.chunk == 1 and "chunk 1 (variants 4 to 6) was lost" in str(info.value)


@pytest.mark.parametrize("where", ["dask", "pool"])
def test_a_variant_that_raises_is_named_with_its_values(client, pool2, where):
    d = lag_loop(Fragile(), "f")
    bad = np.zeros(TAUS.size)
    bad[[3, 5]] = 1.0               # in chunks 1 and 2 of [0, 3), [3, 5), [5, 7): the first is reported
    with pytest.raises(VariantError) as info:
        simulate(d, SPAN, params={"lag.tau": TAUS, "f.bad": bad}, executor=client if where == "dask" else pool2,
                 chunk_size=3, **FIXED_STEPS)
    err = info.value
    assert err.index == 3 and err.path is None
    assert err.params["lag.tau"] == pytest.approx(TAUS[3]) and err.params["f.bad"] == 1.0
    assert "variant 3 of 7" in str(err) and "fragile: this variant is bad" in str(err)
    assert isinstance(err.error, blockflow.BlockEvaluationError) and err.error.block == "f"


def test_a_grid_point_that_raises_is_named_by_its_grid_index(client):
    d = lag_loop(Fragile(), "f")
    g = make_grid({"f.worse": [0.0, 1.0], "f.bad": [0.0, 2.0, 1.0]})       # only point (1, 2) raises
    with pytest.raises(VariantError) as info:
        simulate(d, SPAN, params=g, executor=client, chunk_size=2, **FIXED_STEPS)
    assert info.value.index == 5 and info.value.grid_index == (1, 2)
    assert info.value.params == {"f.worse": 1.0, "f.bad": 1.0}
    assert "variant 5 of 6, grid index (1, 2) (f.worse=1, f.bad=1)" in str(info.value)


def test_an_invalid_option_raises_as_a_local_run_does(client):
    with pytest.raises(ParameterError, match="rtol"):
        simulate(lag_loop(), SPAN, params={"lag.tau": TAUS}, executor=client, rtol=-1.0)


def test_a_lambda_is_refused_up_front_by_a_process_pool_and_travels_to_dask(client, pool2):
    d = lag_loop(Source(lambda t: 0.5 * np.ones_like(t)), "src")
    params = {"lag.tau": TAUS}
    with pytest.raises(DistributedError) as info:
        simulate(d, SPAN, params=params, executor=pool2, **FIXED_STEPS)
    assert info.value.block == "src"
    assert "block 'src' (Source)" in str(info.value) and "a lambda" in str(info.value)
    assert "module level" in str(info.value) and "dask" in str(info.value)
    ref = simulate(d, SPAN, params=params, **FIXED_STEPS)
    assert_same(simulate(d, SPAN, params=params, executor=client, chunk_size=3, **FIXED_STEPS), ref)


def test_executor_and_chunk_size_are_checked():
    d = lag_loop()
    with pytest.raises(ParameterError, match="expected a dask.distributed.Client or a concurrent.futures"):
        simulate(d, SPAN, params={"lag.tau": TAUS}, executor="tcp://127.0.0.1:8786")
    with cf.ThreadPoolExecutor(1) as pool:
        for bad in (0, -3, 2.5, True):
            with pytest.raises(ParameterError, match="chunk_size"):
                simulate(d, SPAN, params={"lag.tau": TAUS}, executor=pool, chunk_size=bad)


def test_without_dask_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)      # import distributed now raises ImportError
    for call in (require_distributed, local_cluster):
        with pytest.raises(DistributedExtraError) as info:
            call()
        assert DISTRIBUTED_EXTRA in str(info.value) and isinstance(info.value, ImportError)


# -- progress -----------------------------------------------------------------------------------------------------
def test_progress_shows_chunks_done_only_when_asked(client, capsys):
    d = lag_loop()
    simulate(d, SPAN, params={"lag.tau": TAUS}, executor=client, chunk_size=2, progress=True, **FIXED_STEPS)
    err = capsys.readouterr().err
    assert "4 / 4 chunks" in err and "dask, 2 workers" in err
    simulate(d, SPAN, params={"lag.tau": TAUS}, executor=client, chunk_size=2, **FIXED_STEPS)
    assert capsys.readouterr().err == ""
