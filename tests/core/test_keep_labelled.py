"""keep= / SimulationResult.select, and results as labelled data (to_xarray, to_pandas).

A closed loop with a subsystem over a 3 x 4 grid (ODE), a noisy loop over a
3 x 4 grid with 5 paths each (SDE), a plain batch, one run and a hybrid
(sampled) diagram. The references are the full result's own arrays, and the
blocks' equations for the signals recomputed on every grid point.
"""

import inspect
import sys

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

import blockflow
from blockflow import BlockflowError, Diagram, ParameterError, SimulationResult, simulate
from blockflow.grid import grid
from blockflow.results.labelled import OptionalDependencyError
from blockflow.results.result import Kept
from blocks import Constant, Gain, GradientAdapter, Noise, Sine, Sum, TransferFunction, ZeroOrderHold

R = np.array([0.5, 1.0, 2.0])
K = np.array([1.0, 2.0, 4.0, 8.0])
STD = np.array([0.1, 0.2, 0.3, 0.4])
T = np.linspace(0.0, 3.0, 7)


def loop_diagram() -> Diagram:
    """r -> e = r - y -> loop (k, then plant 1/((s+1)(s+2))) -> y, the loop a subsystem exposing u and y."""
    inner = Diagram()
    inner.add("k", Gain(2.0))
    inner.add("plant", TransferFunction([1.0], [1.0, 3.0, 2.0]))
    inner.connect("k.y", "plant.u")
    inner.expose_input("u", "k.u")
    inner.expose_output("y", "plant.y")
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("e", Sum("+-"))
    d.add("loop", inner)
    d.connect("r.y", "e.u0")
    d.connect("e.y", "loop.u")
    d.connect("loop.y", "e.u1")
    return d


def noisy_diagram() -> Diagram:
    """s = r + n (n an Ornstein-Uhlenbeck noise), k = 2 s, plant 1/(s+1) driven by k."""
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("n", Noise(std=0.3, tau=0.2))
    d.add("s", Sum("++"))
    d.add("k", Gain(2.0))
    d.add("plant", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "s.u0")
    d.connect("n.y", "s.u1")
    d.connect("s.y", "k.u")
    d.connect("k.y", "plant.u")
    return d


def run_grid(d, g, **options):
    """``simulate(d, span, params=g)``; until simulate takes a Grid, the flat batch reshaped by hand."""
    if "keep" in inspect.signature(simulate).parameters:
        return simulate(d, (0.0, float(T[-1])), params=g, t_eval=T, **options)
    res = simulate(d, (0.0, float(T[-1])), params=g.flat(), t_eval=T, **options)
    paths = (res.n_paths,) if res.n_paths > 1 else ()
    shape = g.shape + paths
    return SimulationResult(res.t, res.x.reshape(res.x.shape[0], res.t.size, *shape), res.system, res.status,
                            res.message, nfev=res.nfev, method=res.method, batch_shape=shape, seed=res.seed,
                            n_paths=res.n_paths, grid=g,
                            diverged_at=None if res.diverged_at is None else res.diverged_at.reshape(shape))


@pytest.fixture(scope="module")
def ode():
    g = grid({"r.value": R, "loop.k.k": K})
    return g, run_grid(loop_diagram(), g, rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def sde():
    g = grid({"r.value": R, "n.std": STD})
    return g, run_grid(noisy_diagram(), g, n_paths=5, seed=11, dt=2.0**-6)


# -- the batch shaped by the grid; signals recomputed on every grid point ---------------------------------

def test_grid_result_is_shaped_by_the_grid(ode, sde):
    g, res = ode
    assert res.batch_shape == (3, 4) and res.grid == g
    assert res.x.shape == (2, T.size, 3, 4) and res.signal("e.y").shape == (1, T.size, 3, 4)
    gs, noisy = sde
    assert noisy.batch_shape == (3, 4, 5) and noisy.n_paths == 5
    assert noisy.state("n").shape == (1, T.size, 3, 4, 5)


def test_signals_of_every_grid_point_follow_the_blocks_equations(ode, sde):
    g, res = ode
    y = res.signal("loop.y")[0]
    np.testing.assert_allclose(res.signal("loop.plant.y")[0], y)
    np.testing.assert_allclose(res.signal("e.y")[0], R[None, :, None] - y, atol=1e-14)
    np.testing.assert_allclose(res.signal("loop.k.y")[0], K[None, None, :] * res.signal("e.y")[0], atol=1e-14)
    _, noisy = sde
    s = noisy.signal("s.y")[0]                          # (n_t, 3, 4, 5): r + n on every point and path
    np.testing.assert_allclose(s, R[None, :, None, None] + noisy.state("n")[0], atol=1e-14)
    np.testing.assert_allclose(noisy.signal("k.y")[0], 2 * s, atol=1e-14)


def test_statistics_over_paths_keep_the_grid_axes(sde):
    _, res = sde
    values = res.get("s.y")
    assert res.mean("s.y").shape == (1, T.size, 3, 4)
    np.testing.assert_allclose(res.mean("s.y"), values.mean(axis=-1))
    np.testing.assert_allclose(res.std("n"), res.state("n").std(axis=-1, ddof=1))
    np.testing.assert_allclose(res.quantile("plant", [0.1, 0.9]),
                               np.quantile(res.state("plant"), [0.1, 0.9], axis=-1))
    # The OU noise from 0 is linear in std, and every grid point sees the seed's same paths: on fixed steps
    # n / std is one array whatever the point, so the n.std axis holds what its coordinate says.
    unit = res.state("n")[0] / STD[None, None, :, None]
    np.testing.assert_allclose(unit, np.broadcast_to(unit[:, :1, :1], unit.shape), rtol=1e-12, atol=1e-15)
    assert np.std(unit[-1, 0, 0]) > 0.1                 # the paths differ from one another


# -- to_xarray -----------------------------------------------------------------------------------------------

def test_to_xarray_of_a_grid(ode):
    g, res = ode
    ds = res.to_xarray()
    assert ds.states.dims == ("state", "time", "r.value", "loop.k.k")
    assert ds.signals.dims == ("signal", "time", "r.value", "loop.k.k")
    np.testing.assert_array_equal(ds.time, res.t)
    for name, coord in g.coords().items():
        np.testing.assert_array_equal(ds[name].values, coord)
    assert list(ds.state.values) == res.state_labels == ["loop.plant.x[0]", "loop.plant.x[1]"]
    assert list(ds.signal.values) == ["r.y", "e.y", "loop.k.y", "loop.plant.y"]
    np.testing.assert_array_equal(ds.states.values, res.x)
    np.testing.assert_array_equal(ds.signals.sel(signal="e.y").values, res.signal("e.y")[0])
    # Selecting by parameter values picks that grid point.
    point = ds.signals.sel({"signal": "loop.plant.y", "r.value": 2.0, "loop.k.k": 4.0}).values
    np.testing.assert_array_equal(point, res.signal("loop.y")[0, :, 2, 2])
    assert ds.attrs["status"] == res.status and ds.attrs["method"] == "RK45"
    assert ds.attrs["message"] == res.message and "seed" not in ds.attrs
    res.x[0, 0, 0, 0] += 1.0                             # the Dataset is a copy
    assert ds.states.values[0, 0, 0, 0] != res.x[0, 0, 0, 0]
    res.x[0, 0, 0, 0] -= 1.0


def test_to_xarray_of_an_ensemble_on_a_grid(sde):
    g, res = sde
    ds = res.to_xarray()
    assert ds.states.dims == ("state", "time", "r.value", "n.std", "path")
    assert ds.signals.sizes["path"] == 5
    np.testing.assert_array_equal(ds.path.values, np.arange(5))
    np.testing.assert_array_equal(ds["n.std"].values, STD)
    np.testing.assert_array_equal(ds.signals.sel(signal="s.y").values, res.signal("s.y")[0])
    np.testing.assert_array_equal(ds.states.sel(state="n.x[0]").values, res.state("n.x[0]")[0])
    assert ds.attrs["seed"] == 11
    assert ds.diverged_at.dims == ("r.value", "n.std", "path")
    np.testing.assert_array_equal(ds.diverged_at.values, res.diverged_at)
    # Paths are labelled by their global index in the seed's ensemble.
    shifted = SimulationResult(res.t, res.x, res.system, res.status, res.message, method=res.method,
                               batch_shape=res.batch_shape, n_paths=5, seed=11, grid=g, first_path=40)
    np.testing.assert_array_equal(shifted.to_xarray().path.values, 40 + np.arange(5))


def test_to_xarray_of_a_plain_batch_an_ensemble_and_one_run():
    d = loop_diagram()
    batch = simulate(d, (0, 3), params={"loop.k.k": K}, t_eval=T)
    ds = batch.to_xarray()
    assert ds.states.dims == ("state", "time", "variant")
    np.testing.assert_array_equal(ds.variant.values, np.arange(4))
    np.testing.assert_array_equal(ds.signals.sel(signal="loop.k.y").values, batch.signal("loop.k.y")[0])
    one = simulate(d, (0, 3), t_eval=T).to_xarray()
    assert one.states.dims == ("state", "time") and one.signals.dims == ("signal", "time")
    paths = simulate(noisy_diagram(), (0, 1), n_paths=3, seed=2, t_eval=[0.0, 0.5, 1.0])
    pds = paths.to_xarray()
    assert pds.signals.dims == ("signal", "time", "path")
    np.testing.assert_array_equal(pds.signals.sel(signal="n.y").values, paths.signal("n.y")[0])
    both = simulate(noisy_diagram(), (0, 1), params={"n.std": STD}, n_paths=3, seed=2, t_eval=[0.0, 1.0])
    bds = both.to_xarray()
    assert bds.states.dims == ("state", "time", "variant", "path") and bds.states.shape == (2, 2, 4, 3)
    np.testing.assert_array_equal(bds.states.sel(state="n.x[0]").values, both.state("n")[0])
    bdf = both.to_pandas()
    assert list(bdf.columns) == ["name", "kind", "time", "variant", "path", "value"] and len(bdf) == 7 * 2 * 12


def test_a_wide_signal_has_one_row_per_element():
    d = Diagram()
    d.add("c", Constant([1.0, -2.0]))
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.add("pick", Gain([[0.0, 1.0]]))
    d.connect("c.y", "pick.u")
    d.connect("pick.y", "lag.u")
    values = grid({"c.value": [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]})
    res = simulate(d, (0, 1), t_eval=[0.0, 1.0], params=values)
    assert res.batch_shape == (3,)
    ds = res.to_xarray()
    expected = [f"{n}[{i}]" if v.shape[0] > 1 else n
                for n, v in res.signals().items() for i in range(v.shape[0])]
    assert list(ds.signal.values) == expected and {"c.y[0]", "c.y[1]", "pick.y", "lag.y"} == set(expected)
    np.testing.assert_array_equal(ds["c.value"].values, [0, 1, 2])          # a vector axis is indexed
    np.testing.assert_array_equal(ds.signals.sel(signal="c.y[1]").values[0], [2.0, 4.0, 6.0])
    np.testing.assert_array_equal(ds.signals.sel(signal="pick.y").values, res.signal("pick.y")[0])


# -- to_pandas -----------------------------------------------------------------------------------------------

def _names_and_rows(res):
    """(name, kind, rows (n_t, *batch)) for every state label and signal element, from the result itself."""
    out = [(label, "state", res.x[i]) for i, label in enumerate(res.state_labels)]
    for name, value in res.signals().items():
        for i, row in enumerate(value):
            out.append((name if value.shape[0] == 1 else f"{name}[{i}]", "signal", row))
    return out


@pytest.mark.parametrize("which", ["ode", "sde"])
def test_to_pandas_is_one_row_per_name_time_and_point(which, request):
    g, res = request.getfixturevalue(which)
    df = res.to_pandas()
    axes = list(g.names) + (["path"] if res.n_paths > 1 else [])
    assert list(df.columns) == ["name", "kind", "time", *axes, "value"]
    size = int(np.prod(res.batch_shape))
    expected = _names_and_rows(res)
    assert len(df) == sum(rows.size for _, _, rows in expected) == len(expected) * T.size * size
    for name, kind, rows in expected:
        part = df[(df.name == name) & (df.kind == kind)]
        np.testing.assert_array_equal(part.value.to_numpy(), rows.ravel())
        np.testing.assert_array_equal(part.time.to_numpy(), np.repeat(res.t, size))
    # One point read back by its parameter values, through a pivot.
    wide = df[df.kind == "signal"].pivot(index=["time", *axes], columns="name", values="value")
    at = (res.t[3], R[1], g.coords()[g.names[1]][2]) + ((4,) if res.n_paths > 1 else ())
    where = (slice(None), 3, 1, 2) + ((4,) if res.n_paths > 1 else ())
    assert wide.loc[at, "r.y"] == pytest.approx(R[1])
    assert wide.loc[at, "plant.y" if which == "sde" else "loop.plant.y"] == \
        res.signal("plant.y" if which == "sde" else "loop.y")[where][0]


def test_to_pandas_of_one_run_has_no_batch_columns():
    res = simulate(loop_diagram(), (0, 3), t_eval=T)
    df = res.to_pandas()
    assert list(df.columns) == ["name", "kind", "time", "value"]
    assert len(df) == (2 + 4) * T.size
    np.testing.assert_array_equal(df[df.name == "loop.plant.y"].value.to_numpy(), res.signal("loop.y")[0])
    batch = simulate(loop_diagram(), (0, 3), params={"loop.k.k": K}, t_eval=T).to_pandas()
    assert list(batch.columns) == ["name", "kind", "time", "variant", "value"]
    assert batch.variant.tolist()[:8] == [0, 1, 2, 3] * 2


def test_a_state_and_an_output_with_one_label_are_told_apart_by_kind():
    # A GradientAdapter's state and output are both theta: "a.theta[0]" is a state label and a signal element.
    d = Diagram()
    d.add("e", Constant(0.5))
    d.add("w", Constant([1.0, -1.0]))
    d.add("a", GradientAdapter(2, gamma=2.0))
    d.connect("e.y", "a.e")
    d.connect("w.y", "a.w")
    res = simulate(d, (0, 1), t_eval=[0.0, 0.5, 1.0])
    df = res.to_pandas()
    assert len(df) == (2 + 1 + 2 + 2) * 3
    part = df[df.name == "a.theta[0]"]
    assert part.kind.tolist() == ["state"] * 3 + ["signal"] * 3
    np.testing.assert_array_equal(part.value.to_numpy(),
                                  np.r_[res.state("a.theta[0]")[0], res.signal("a.theta")[0]])
    # theta' = -gamma e w: the values are the block's, not a mix-up of rows.
    np.testing.assert_allclose(part.value.to_numpy()[:3], -2.0 * 0.5 * 1.0 * res.t, atol=1e-9)


# -- select / keep ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("keep, states, signals", [
    ("loop.plant", ["loop.plant.x[0]", "loop.plant.x[1]"], ["loop.plant.y"]),
    ("loop", ["loop.plant.x[0]", "loop.plant.x[1]"], ["loop.k.y", "loop.plant.y"]),
    ("loop.plant.x", ["loop.plant.x[0]", "loop.plant.x[1]"], []),
    ("loop.plant.x[1]", ["loop.plant.x[1]"], []),
    ("e.y", [], ["e.y"]),
    ("e", [], ["e.y"]),
    ("loop.y", [], ["loop.plant.y"]),                   # an alias keeps its leaf port
    (["loop.plant.x[1]", "e.y", "loop.plant.x[0]", "e"], ["loop.plant.x[0]", "loop.plant.x[1]"], ["e.y"]),
])
def test_select_keeps_the_states_and_signals_a_name_stands_for(ode, keep, states, signals):
    _, res = ode
    kept = res.select(keep)
    assert kept.kept.states == states and list(kept.kept.signals) == signals
    assert kept.state_labels == states and kept.x.shape == (len(states), T.size, 3, 4)
    assert kept.held is None and kept.grid is res.grid and kept.batch_shape == res.batch_shape
    for label in states:
        np.testing.assert_array_equal(kept.state(label), res.state(label))
    for name in signals:
        np.testing.assert_array_equal(kept.signal(name), res.signal(name))
    assert "kept: " in repr(kept)


def test_a_kept_result_answers_like_the_full_one(ode, sde):
    _, res = ode
    kept = res.select(["loop.plant", "e.y", "loop.y"])
    np.testing.assert_array_equal(kept.state("loop.plant"), res.state("loop.plant"))
    np.testing.assert_array_equal(kept.state("loop.plant.x"), res.state("loop.plant.x"))
    np.testing.assert_array_equal(kept.signal("loop.y"), res.signal("loop.y"))      # through the alias
    np.testing.assert_array_equal(kept.get("loop.plant.y"), res.get("loop.plant.y"))
    np.testing.assert_array_equal(kept.get("loop.plant"), res.get("loop.plant"))
    assert kept.labels_of("loop.plant") == res.labels_of("loop.plant")
    full = res.to_dict()
    small = kept.to_dict()
    assert set(small) == {"t", "loop.plant.x[0]", "loop.plant.x[1]", "e.y", "loop.plant.y"}
    for name, value in small.items():
        np.testing.assert_array_equal(value, full[name])
    ds = kept.to_xarray()
    assert list(ds.signal.values) == ["e.y", "loop.plant.y"] and ds.states.shape == (2, T.size, 3, 4)
    np.testing.assert_array_equal(ds.signals.values,
                                  np.concatenate([res.signal("e.y"), res.signal("loop.y")]))
    assert len(kept.to_pandas()) == 4 * T.size * 12
    fig = kept.plot("loop.y")
    assert len(fig.axes[0].lines) == 12                # one thin line per grid point
    # An ensemble: statistics over the paths of what was kept.
    _, noisy = sde
    small = noisy.select(["n", "s.y"])
    np.testing.assert_array_equal(small.mean("s.y"), noisy.mean("s.y"))
    np.testing.assert_array_equal(small.std("n"), noisy.std("n"))
    np.testing.assert_array_equal(small.quantile("n.y", 0.5), noisy.quantile("n.y", 0.5))
    assert small.to_xarray().states.dims == ("state", "time", "r.value", "n.std", "path")


def test_names_not_kept_are_refused_naming_what_was_kept(ode):
    _, res = ode
    kept = res.select(["loop.plant.x[1]", "e.y"])
    with pytest.raises(BlockflowError, match=r"\['loop.plant.x\[0\]'\] were not kept.*kept the states "
                                             r"\['loop.plant.x\[1\]'\] and the signals \['e.y'\]"):
        kept.state("loop.plant")
    with pytest.raises(BlockflowError, match="signal 'loop.y' was not kept.*'e.y'"):
        kept.signal("loop.y")
    with pytest.raises(BlockflowError, match="neither a kept output port nor a kept state"):
        kept.get("loop.k.y")
    with pytest.raises(ParameterError, match="'r' was not kept"):
        kept.select("r")
    with pytest.raises(BlockflowError, match="no output port 'nope.y'"):
        kept.signal("nope.y")
    # Selecting from a kept result selects among what it kept: of loop.plant only x[1] is here.
    again = kept.select("loop.plant")
    assert again.kept.states == ["loop.plant.x[1]"] and again.kept.signals == {}
    np.testing.assert_array_equal(again.state("loop.plant.x[1]"), res.state("loop.plant.x[1]"))


@pytest.mark.parametrize("keep, match", [
    ("nope", r"keep names 'nope', which is no block.*blocks are \['r', 'e', 'loop.k', 'loop.plant'\]"),
    ("loop.plant.x[7]", "keep names 'loop.plant.x\\[7\\]'"),
    ("loop.plant.z", "states are \\['loop.plant.x'\\]"),
    ([], "expected a name"),
    (3, "keep got 3"),
    (["e", 3], "keep got \\['e', 3\\]"),
    ("r.value", "keep names 'r.value'"),              # a parameter is not something a run keeps
])
def test_bad_keep_names_are_refused(ode, keep, match):
    _, res = ode
    with pytest.raises(ParameterError, match=match):
        res.select(keep)


def test_keep_in_simulate_is_select():
    if "keep" not in inspect.signature(simulate).parameters:
        pytest.skip("simulate has no keep= yet")
    g = grid({"r.value": R, "loop.k.k": K})
    full = simulate(loop_diagram(), (0, 3), params=g, t_eval=T)
    kept = simulate(loop_diagram(), (0, 3), params=g, t_eval=T, keep=["loop.y", "loop.plant.x[0]"])
    assert kept.kept.states == ["loop.plant.x[0]"] and list(kept.kept.signals) == ["loop.plant.y"]
    np.testing.assert_array_equal(kept.signal("loop.y"), full.signal("loop.y"))
    np.testing.assert_array_equal(kept.x, full.select(["loop.y", "loop.plant.x[0]"]).x)


def test_kept_signals_of_a_sampled_block_are_its_held_outputs():
    d = Diagram()
    d.add("s", Sine(1.0, 1.0))
    d.add("zoh", ZeroOrderHold(0.5))
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("s.y", "zoh.u")
    d.connect("zoh.y", "lag.u")
    g = grid({"s.amplitude": [1.0, 2.0], "s.omega": [1.0, 3.0, 5.0]})
    t = np.array([0.1, 0.3, 0.6, 0.9, 1.2, 1.7])
    res = simulate(d, (0, 2), params=g, t_eval=t)
    assert res.held is not None
    kept = res.select(["zoh", "lag"])
    flat = g.flat()
    amp, omega = flat["s.amplitude"].reshape(g.shape), flat["s.omega"].reshape(g.shape)
    last_hit = np.floor(t / 0.5) * 0.5
    held = amp * np.sin(omega * last_hit[:, None, None])           # u at the last hit, not at t
    np.testing.assert_allclose(kept.signal("zoh.y")[0], held, atol=1e-15)
    assert np.max(np.abs(held - amp * np.sin(omega * t[:, None, None]))) > 0.5    # the hold is seen
    np.testing.assert_array_equal(kept.signal("lag.y"), res.signal("lag.y"))


# -- the optional dependencies ---------------------------------------------------------------------------

@pytest.mark.parametrize("module, method", [("xarray", "to_xarray"), ("pandas", "to_pandas")])
def test_missing_extra_says_what_to_install(ode, monkeypatch, module, method):
    _, res = ode
    monkeypatch.setitem(sys.modules, module, None)           # import of it now fails
    expected = r"needs " + module + r'.*pip install -e "\.\[labelled\]"'
    with pytest.raises(OptionalDependencyError, match=expected):
        getattr(res, method)()
    assert issubclass(OptionalDependencyError, blockflow.BlockflowError)
    assert issubclass(OptionalDependencyError, ImportError)


def test_inconsistent_grid_or_kept_is_refused(ode):
    g, res = ode
    with pytest.raises(ParameterError, match=r"batch_shape \(12,\) does not match the grid \(3, 4\)"):
        SimulationResult(res.t, res.x.reshape(2, T.size, 12), res.system, "success", "", batch_shape=(12,),
                         grid=g)
    with pytest.raises(ParameterError, match="x has 2 rows for 1 kept states"):
        SimulationResult(res.t, res.x, res.system, "success", "", batch_shape=(3, 4), grid=g,
                         kept=Kept(["loop.plant.x[0]"], {}))
