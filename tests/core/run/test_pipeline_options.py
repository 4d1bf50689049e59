"""RunOptions: simulate's options checked once, frozen, completed for a system; deprecated lockstep."""

import dataclasses
import math
import pickle
import warnings

import numpy as np
import pytest

from blockflow import Diagram, ParameterError, compile, simulate
from blockflow.model.checks import real_array
from blockflow.run import options as options_module
from blockflow.run.options import MAX_PATHS, RunOptions
from blocks import Sensor, Step, TransferFunction


def lag_system():
    d = Diagram()
    d.add("r", Step())
    d.add("lag", TransferFunction([1.0], [1.0, 1.0]))
    d.connect("r.y", "lag.u")
    return compile(d)


def noisy_system():
    d = Diagram()
    d.add("r", Step())
    d.add("s", Sensor(tau=0.1, noise=0.2))         # additive noise on the sensor's state
    d.connect("r.y", "s.u")
    return compile(d)


def test_build_checks_and_freezes_every_option():
    options = RunOptions.build([0, 2], t_eval=[0.5, 1.0], tstops=[3.0, 1.0, 1.0, -1.0, 0.5], seed=np.int64(3),
                               n_paths=np.int64(4), keep=["lag", "r"], max_step=np.inf)
    assert options.tspan == (0.0, 2.0) and isinstance(options.t0, float)
    np.testing.assert_array_equal(options.tstops, [0.5, 1.0])        # inside the span, sorted, once each
    assert options.seed == 3 and type(options.seed) is int and options.n_paths == 4
    assert options.keep == ("lag", "r") and options.backend == "auto" and not options.resolved
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.rtol = 1.0
    again = pickle.loads(pickle.dumps(options))        # it travels to the workers of a distributed run
    np.testing.assert_array_equal(again.t_eval, options.t_eval)
    assert again.tspan == options.tspan


@pytest.mark.parametrize("option, value, words", [
    ("tspan", (1.0, 1.0), "tspan got"),
    ("n_paths", MAX_PATHS + 1, "n_paths got"),
    ("first_path", -1, "first_path got -1"),
    ("seed", np.random.default_rng(1), "seed got a Generator"),
    ("noise", "no", "noise got 'no'"),
    ("backend", "fortran", "backend got 'fortran'"),
    ("progress", "yes", "progress got 'yes'"),
    ("method", "RK99", "method 'RK99' is not known"),
    ("max_step", 0.0, "max_step got 0.0"),
    ("dt", -1.0, "dt got -1.0"),
    ("t_eval", [0.5, 0.2], "strictly increasing"),
    ("tstops", [[1.0]], "tstops got shape"),
    ("lockstep", "yes", "lockstep got 'yes'"),
])
def test_a_bad_option_is_refused_by_build_with_simulates_message(option, value, words):
    kwargs = {"tspan": (0.0, 1.0), option: value} if option != "tspan" else {"tspan": value}
    tspan = kwargs.pop("tspan")
    with pytest.raises(ParameterError, match=words) as built:
        RunOptions.build(tspan, **kwargs)
    with pytest.raises(ParameterError, match=words) as simulated:
        simulate(lag_system(), tspan, **kwargs)
    assert str(built.value) == str(simulated.value) and built.value.name == simulated.value.name


def test_for_system_resolves_the_method_and_the_tolerances():
    ode = RunOptions.build((0, 1)).for_system(lag_system())
    assert (ode.method, ode.rtol, ode.atol, ode.dt, ode.resolved, ode.sde) == ("RK45", 1e-6, 1e-9, None, True, False)
    sde = RunOptions.build((0, 1)).for_system(noisy_system())
    assert (sde.method, sde.rtol, sde.atol, sde.sde) == ("SRA1", 1e-3, 1e-3, True)      # additive: adaptive SRA1
    fixed = RunOptions.build((0, 2), method="EM").for_system(noisy_system())
    assert fixed.dt == 2.0 / 4096                                    # no error estimate: fixed steps
    deterministic = RunOptions.build((0, 1), noise=False).for_system(noisy_system())
    assert deterministic.method == "RK45"
    assert deterministic.for_system(noisy_system()).method == "RK45"      # resolving again changes nothing


@pytest.mark.parametrize("options, words", [
    ({"n_paths": 2}, "n_paths=2 needs an SDE method"),
    ({"dt": 0.1}, "dt is for SDE methods"),
    ({"first_path": 3}, "first_path=3 picks SDE paths"),
    ({"atol": [1e-6, 1e-6]}, r"atol got shape \(2,\), expected a number or shape \(1,\)"),
    ({"rtol": -1.0}, "rtol got -1.0"),
])
def test_for_system_refuses_what_the_system_cannot_take(options, words):
    built = RunOptions.build((0, 1), **options)          # these need the system to be judged
    with pytest.raises(ParameterError, match=words):
        built.for_system(lag_system())


def test_first_step_with_an_sde_method_is_refused():
    with pytest.raises(ParameterError, match="first_step is for ODE methods"):
        RunOptions.build((0, 1), first_step=0.1).for_system(noisy_system())


def test_lockstep_true_warns_at_the_callers_line_and_runs_every_column_alone():
    system = lag_system()
    dens = np.array([[1.0, 1.0], [1.0, 3.0]]).T
    own = simulate(system, (0, 2), params={"lag.den": dens}, backend="python")
    with pytest.warns(DeprecationWarning, match="lockstep=True is deprecated") as caught:
        mapped = simulate(system, (0, 2), params={"lag.den": dens}, backend="python", lockstep=True)
    assert caught[0].filename == __file__
    np.testing.assert_array_equal(mapped.x, own.x)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        simulate(system, (0, 1), lockstep=False, backend="python")          # False: nothing to say


# -- the scalar fast paths (a plain float skips the array checks) give what the array checks give ----------

_NUMBERS = [1e-6, 1.0, 0.0, -0.0, -1.0, 3, 0, -2, 2**53, 2**53 + 1, 2**60, 10**400, math.inf, -math.inf, math.nan,
            True, False, np.float64(1e-3), np.float32(0.5), np.int64(7), None, "1", [1.0], 1 + 0j]


def _outcome(fn, *args, **kwargs):
    """``("value", result)`` or ``("error", type, message)``."""
    try:
        return ("value", fn(*args, **kwargs))
    except Exception as exc:           # noqa: BLE001 -- the comparison is of whatever happens
        return ("error", type(exc), str(exc))


def _positive_by_arrays(name, value, finite=True):
    arr = real_array(value, owner="simulate", name=name, expected="a number > 0", finite=finite, option=True)
    if arr.ndim != 0 or not arr > 0:
        raise ParameterError(f"simulate: {name} got {value!r}, expected a number > 0", name=name, value=value)
    return float(arr)


@pytest.mark.parametrize("finite", [True, False])
@pytest.mark.parametrize("value", _NUMBERS, ids=repr)
def test_positive_options_are_checked_as_arrays_would_check_them(value, finite):
    fast = _outcome(options_module._positive, "rtol", value, finite=finite)
    assert fast == _outcome(_positive_by_arrays, "rtol", value, finite)
    if fast[0] == "value":
        assert type(fast[1]) is float


def _tspan_by_arrays(tspan):
    arr = real_array(tspan, owner="simulate", name="tspan", expected="(t0, t1), two finite times", option=True)
    if arr.shape != (2,) or not arr[1] > arr[0]:
        raise ParameterError(f"simulate: tspan got {tspan!r}, expected (t0, t1) with t0 < t1", name="tspan",
                             value=tspan)
    return float(arr[0]), float(arr[1])


@pytest.mark.parametrize("t0", [0, 0.0, -1.5, 2**53 + 1, math.nan, True, np.float64(0.0)], ids=repr)
@pytest.mark.parametrize("t1", [1e-6, 30, 2.0, -3.0, math.inf, 10**400, False], ids=repr)
@pytest.mark.parametrize("kind", [tuple, list])
def test_a_tspan_of_plain_numbers_is_checked_as_arrays_would_check_it(t0, t1, kind):
    tspan = kind((t0, t1))
    fast = _outcome(options_module.check_tspan, tspan)
    assert fast == _outcome(_tspan_by_arrays, tspan)
    if fast[0] == "value":
        assert all(type(t) is float for t in fast[1])


def _atol_by_arrays(atol):
    arr = real_array(atol, owner="simulate", name="atol", expected="a number > 0, or one per state", option=True)
    if arr.ndim != 0 or not np.all(arr > 0):
        raise ParameterError(f"simulate: atol got {atol!r}, expected values > 0", name="atol", value=atol)
    return float(arr)


@pytest.mark.parametrize("atol", [1e-9, 1.0, 0.0, -1e-9, math.inf, math.nan, 2, np.float64(1e-9), True], ids=repr)
def test_a_number_atol_is_checked_as_an_array_would_be(atol):
    fast = _outcome(options_module._check_tolerances, 1e-6, atol, 3, False)
    assert fast == _outcome(lambda: (1e-6, _atol_by_arrays(atol)))
    if fast[0] == "value":
        assert type(fast[1][1]) is float
