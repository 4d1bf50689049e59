"""Correctness of the hybrid loop where several things happen at once (issue 19, part II).

Each test is a reproducer built as a new user would build it, checked
against an analytic answer or an independent run:

* a state event at an instant that is also a sample hit, a breakpoint or a
  ``tstops`` time fires there (``docs/hybrid.md``: the events located at ``t``
  come first in the order of one instant);
* a diverging variant of a hybrid batch stops only itself;
* a guard that is NaN, or an ``on_event`` / ``update`` that returns None, is
  a ``BlockEvaluationError`` naming the block, the method and t;
* the two records of a jump are each computed from one side of it.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blockflow import Block, Diagram, ScalarForm, simulate
from blocks import Integrator, Step, ZeroOrderHold

BACKENDS = ["python", "numba"]


# ----------------------------------------------------------------------------------------
# Blocks
# ----------------------------------------------------------------------------------------
class Alarm(Block):
    """A clock with an alarm at ``at``: ``c' = 1`` from ``c(0) = 0``, ``y = c``.

    Event ``ring`` (``direction`` and ``terminal`` as given) on the guard

    * ``kind="cross"``: ``g = sign (t - at)`` (crosses zero at ``at``);
    * ``kind="reach"``: ``g = sign min(t - at, 0)`` (reaches zero at ``at`` and stays there);
    * ``kind="state"``: ``g = sign (c - at)`` (the state reaches ``at`` at ``t = at``);

    ``on_event``: ``c <- c + jump``. Compiled forms for ``backend="numba"``.
    """

    def __init__(self, at=1.0, kind="cross", sign=1.0, direction=0, terminal=False, jump=10.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("c", 1, initial=0.0)
        self.add_param("at", at)
        self.add_param("jump", jump)
        self.kind, self.sign = kind, sign
        self.add_event("ring", direction=direction, terminal=terminal)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.ones_like(x)

    def guards(self, t, x, u, p):
        s = {"cross": t - p["at"], "reach": np.minimum(t - p["at"], 0.0), "state": x[0] - p["at"]}[self.kind]
        return {"ring": self.sign * (s + 0.0 * x[0])}

    def on_event(self, t, x, u, p, name):
        return x + p["jump"]

    def compiled_form(self, p):
        return ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=["1.0"])

    def guard_form(self, p):
        s = {"cross": "({t} - {p[at]})", "reach": "min({t} - {p[at]}, 0.0)", "state": "({x[0]} - {p[at]})"}
        return {"ring": f"{self.sign} * {s[self.kind]}"}


def alarm_diagram(alarm, instant):
    """The alarm alone, or with an unrelated instant at t = 1: a sample hit (a ZeroOrderHold of the
    clock every 0.25 s) or a breakpoint (a Step at 1 into an integrator); ``tstops`` are the run's."""
    d = Diagram()
    d.add("alarm", alarm)
    if instant == "hit":
        d.add("zoh", ZeroOrderHold(0.25))
        d.connect("alarm.y", "zoh.u")
    elif instant == "breakpoint":
        d.add("step", Step(time=1.0))
        d.add("area", Integrator())
        d.connect("step.y", "area.u")
    return d


def run_alarm(alarm, instant, backend="python", **options):
    tstops = [1.0] if instant == "tstop" else ()
    return simulate(alarm_diagram(alarm, instant), (0.0, 2.0), backend=backend, tstops=tstops,
                    rtol=1e-10, atol=1e-12, **options)


# ----------------------------------------------------------------------------------------
# 3. No state event is lost at a coincident instant
# ----------------------------------------------------------------------------------------
def fires(kind, sign, direction):
    """Whether the guard fires at t = 1 (a rising guard for sign +1, a falling one for -1)."""
    return direction == 0 or direction == sign


INSTANTS = [None, "hit", "breakpoint", "tstop"]
EVENTS = [(kind, sign, direction) for kind in ("cross", "reach", "state") for sign in (1.0, -1.0)
          for direction in (0, 1, -1)]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("instant", INSTANTS)
@pytest.mark.parametrize(("kind", "sign", "direction"), EVENTS)
def test_an_event_at_a_hit_breakpoint_or_tstop_fires_there(backend, instant, kind, sign, direction):
    res = run_alarm(Alarm(kind=kind, sign=sign, direction=direction), instant, backend)
    assert res.status == "success"
    c_end = res.state("alarm")[0, -1]
    if fires(kind, sign, direction):
        assert [ev.name for ev in res.events] == ["alarm.ring"]
        assert res.events[0].t == pytest.approx(1.0, abs=1e-12)
        assert c_end == pytest.approx(12.0, abs=1e-9)         # c = t, plus the jump of 10 at t = 1
    else:
        assert res.events == []
        assert c_end == pytest.approx(2.0, abs=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("instant", INSTANTS)
def test_a_terminal_event_at_a_coincident_instant_ends_the_run_there(backend, instant):
    res = run_alarm(Alarm(terminal=True), instant, backend)
    assert res.status == "terminated"
    assert res.t_stop == pytest.approx(1.0, abs=1e-12)
    assert [ev.t for ev in res.events] == [pytest.approx(1.0, abs=1e-12)]
    assert res.t[-1] == pytest.approx(1.0, abs=1e-12)
    assert res.state("alarm")[0, -1] == pytest.approx(11.0, abs=1e-9)      # the jump applied at the stop


@pytest.mark.parametrize("instant", INSTANTS)
def test_each_variant_of_a_batch_fires_at_a_coincident_instant(instant):
    # Variant 0 rings at the instant t = 1, variant 1 at 1.5 (nothing else happens there); variant 2 at 1
    # and stops there. Each equals a separate run of its own.
    at = np.array([1.0, 1.5, 1.0])
    t_eval = np.linspace(0.0, 2.0, 9)
    alarm = Alarm(direction=1)
    res = run_alarm(alarm, instant, params={"alarm.at": at}, t_eval=t_eval)
    assert res.status == "success"
    assert sorted((ev.index, ev.t) for ev in res.events) == [(0, pytest.approx(1.0)), (1, pytest.approx(1.5)),
                                                              (2, pytest.approx(1.0))]
    expected = np.stack([t_eval + 10.0 * (t_eval >= a) for a in at], axis=1)
    np.testing.assert_allclose(res.state("alarm")[0], expected, atol=1e-9)
    for b, a in enumerate(at):
        one = run_alarm(Alarm(direction=1, at=a), instant, t_eval=t_eval)
        np.testing.assert_allclose(res.state("alarm")[0, :, b], one.state("alarm")[0], atol=1e-9)


@pytest.mark.parametrize("instant", INSTANTS)
def test_a_terminal_event_at_a_coincident_instant_stops_only_its_variant(instant):
    at = np.array([1.0, 1.5])
    res = run_alarm(Alarm(terminal=True), instant, params={"alarm.at": at}, t_eval=np.linspace(0, 2, 5))
    assert [(ev.index, ev.t) for ev in res.events] == [(0, pytest.approx(1.0)), (1, pytest.approx(1.5))]
    c = res.state("alarm")[0]
    np.testing.assert_allclose(c[:3, 0], [0.0, 0.5, 11.0], atol=1e-9)     # stopped at 1 (after its jump)
    assert np.all(np.isnan(c[3:, 0]))


@pytest.mark.parametrize("instant", ["hit", "breakpoint", "tstop"])
def test_the_compiled_backend_runs_an_event_batch_each_variant_at_its_own_instant(instant):
    params = {"alarm.at": np.array([1.0, 1.5])}
    numba = run_alarm(Alarm(), instant, "numba", params=params)
    python = run_alarm(Alarm(), instant, "python", params=params)
    expected = [(0, pytest.approx(1.0)), (1, pytest.approx(1.5))]
    assert sorted((ev.index, ev.t) for ev in numba.events) == sorted((ev.index, ev.t) for ev in python.events)
    assert sorted((ev.index, ev.t) for ev in numba.events) == expected
    assert numba.backend == "numba"


class NoisyAlarm(Alarm):
    """:class:`Alarm` as an SDE (noise of intensity 0 on ``c``, so that the answer is exact)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.add_noise("c")

    def diffusion(self, t, x, u, p):
        return 0.0 * x


@pytest.mark.parametrize("instant", INSTANTS)
@pytest.mark.parametrize("direction", [0, 1, -1])
@pytest.mark.parametrize("n_paths", [1, 2])
def test_an_sde_event_at_a_coincident_instant_fires_there(instant, direction, n_paths):
    d = alarm_diagram(NoisyAlarm(direction=direction), instant)
    res = simulate(d, (0.0, 2.0), method="EM", dt=1e-3, seed=0, n_paths=n_paths,
                   tstops=[1.0] if instant == "tstop" else ())
    if direction >= 0:
        assert sorted(ev.t for ev in res.events) == [pytest.approx(1.0, abs=1e-12)] * n_paths
        np.testing.assert_allclose(res.state("alarm")[0, -1], 12.0, atol=1e-9)
    else:
        assert res.events == []
        np.testing.assert_allclose(res.state("alarm")[0, -1], 2.0, atol=1e-9)


def test_an_event_at_a_hit_is_processed_before_the_hit():
    # docs/hybrid.md, one instant: the events at t, then the hits. The hold at t = 1 samples the clock after its
    # jump (11), and the held value before it (0.75) is the one of the hit at 0.75.
    res = run_alarm(Alarm(), "hit", t_eval=[0.99, 1.0, 1.2])
    np.testing.assert_allclose(res.signal("zoh.y")[0], [0.75, 11.0, 11.0], atol=1e-9)


def test_the_alarm_against_scipy_split_at_the_event():
    # The independent reference: scipy on each side of t = 1, the jump applied by hand.
    t_eval = np.linspace(0.0, 2.0, 21)
    res = run_alarm(Alarm(kind="cross"), "hit", t_eval=t_eval)
    first = solve_ivp(lambda t, c: [1.0], (0.0, 1.0), [0.0], dense_output=True, rtol=1e-10, atol=1e-12)
    second = solve_ivp(lambda t, c: [1.0], (1.0, 2.0), first.y[:, -1] + 10.0, dense_output=True, rtol=1e-10,
                       atol=1e-12)
    expected = np.where(t_eval < 1.0, first.sol(np.minimum(t_eval, 1.0))[0], second.sol(np.maximum(t_eval, 1.0))[0])
    np.testing.assert_allclose(res.state("alarm")[0], expected, atol=1e-9)


# ----------------------------------------------------------------------------------------
# 12. No data lost when one variant of a hybrid batch diverges
# ----------------------------------------------------------------------------------------
class Growth(Block):
    """``x' = k x`` from ``x(0) = 1``; ``y = x``."""

    def __init__(self, k=1.0):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=1.0)
        self.add_param("k", k)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return p["k"] * x


def growth_diagram(extra):
    """``x' = k x`` alone, or with an unrelated Saturation or ZeroOrderHold reading it."""
    from blocks import Saturation

    d = Diagram()
    d.add("g", Growth())
    if extra is not None:
        d.add("other", Saturation(-1.0, 1.0) if extra == "saturation" else ZeroOrderHold(0.5))
        d.connect("g.y", "other.u")
    return d


T_EVAL = np.arange(21.0)
T_BOUND = np.log(1e6) / 2              # where e^{2t} reaches the divergence bound 1e6


@pytest.mark.parametrize("extra", [None, "saturation", "zoh", "tstops"])
def test_a_diverging_variant_of_a_hybrid_batch_stops_only_itself(extra):
    d = growth_diagram(None if extra == "tstops" else extra)
    res = simulate(d, (0.0, 20.0), t_eval=T_EVAL, params={"g.k": np.array([-1.0, 2.0])},
                   tstops=[5.0] if extra == "tstops" else (), rtol=1e-10, atol=1e-12)
    assert res.status == "diverged"
    assert "of 2 variants, 1 diverged" in res.message and "variant 1" in res.message
    assert res.t.size == 21
    assert np.isnan(res.diverged_at[0])
    assert res.diverged_at[1] == pytest.approx(T_BOUND, abs=1e-6)
    x = res.state("g")[0]
    np.testing.assert_allclose(x[:, 0], np.exp(-T_EVAL), rtol=1e-7, atol=1e-12)      # to the end
    alive = T_EVAL <= T_BOUND
    np.testing.assert_allclose(x[alive, 1], np.exp(2 * T_EVAL[alive]), rtol=1e-7)
    assert np.all(np.isnan(x[~alive, 1]))


@pytest.mark.parametrize("extra", [None, "zoh"])
def test_a_hybrid_batch_whose_every_variant_diverges_ends_at_the_last(extra):
    res = simulate(growth_diagram(extra), (0.0, 20.0), t_eval=T_EVAL, params={"g.k": np.array([1.0, 2.0])},
                   tstops=[5.0], rtol=1e-10, atol=1e-12)
    assert res.status == "diverged"
    np.testing.assert_allclose(res.diverged_at, [2 * T_BOUND, T_BOUND], atol=1e-6)
    assert res.t_stop == pytest.approx(2 * T_BOUND, abs=1e-6)
    x = res.state("g")[0]
    np.testing.assert_allclose(x[:14, 0], np.exp(T_EVAL[:14]), rtol=1e-7)
    assert np.all(np.isnan(x[14:, 0]))


@pytest.mark.parametrize("extra", ["saturation", "zoh"])
def test_a_batch_of_one_diverging_variant_keeps_its_last_step_as_a_run_of_one(extra):
    # The step that crossed the bound is kept up to the crossing, batch or not (the samples at
    # t = 6 and 7 < T_BOUND were lost when the last column of a batch stopped).
    one = simulate(growth_diagram(extra), (0.0, 20.0), t_eval=T_EVAL, params={"g.k": 2.0}, rtol=1e-10, atol=1e-12)
    batch = simulate(growth_diagram(extra), (0.0, 20.0), t_eval=T_EVAL, params={"g.k": np.array([2.0])},
                     rtol=1e-10, atol=1e-12)
    assert one.status == batch.status == "diverged"
    alive = T_EVAL <= T_BOUND
    np.testing.assert_array_equal(batch.t, T_EVAL[alive])           # every time before the crossing, as one
    np.testing.assert_array_equal(one.t, T_EVAL[alive])
    np.testing.assert_allclose(batch.state("g")[0, :, 0], np.exp(2 * T_EVAL[alive]), rtol=1e-7)
    np.testing.assert_allclose(batch.state("g")[0, :, 0], one.state("g")[0], rtol=1e-12)


def test_a_diverging_variant_without_t_eval_keeps_the_others_steps():
    res = simulate(growth_diagram("zoh"), (0.0, 20.0), params={"g.k": np.array([-1.0, 2.0])})
    assert res.t[-1] == 20.0
    np.testing.assert_allclose(res.state("g")[0, -1, 0], np.exp(-20.0), rtol=1e-4)
    assert res.diverged_at[1] == pytest.approx(T_BOUND, abs=1e-4)


class NoisyGrowth(Growth):
    """``dx = k x dt + s dW`` from ``x(0) = 1``."""

    def __init__(self, k=1.0, s=0.0):
        super().__init__(k)
        self.add_noise("x")
        self.add_param("s", s)

    def diffusion(self, t, x, u, p):
        return p["s"] * np.ones_like(x)


@pytest.mark.parametrize("extra", [None, "saturation", "zoh", "tstops"])
def test_a_diverging_variant_of_a_hybrid_sde_batch_stops_only_itself(extra):
    d = growth_diagram(None if extra == "tstops" else extra)
    d.replace("g", NoisyGrowth(s=0.01))
    res = simulate(d, (0.0, 20.0), method="EM", dt=1e-3, t_eval=T_EVAL, params={"g.k": np.array([-1.0, 2.0])},
                   seed=1, tstops=[5.0] if extra == "tstops" else ())
    assert res.status == "diverged"
    assert res.t.size == 21
    assert np.isnan(res.diverged_at[0])
    assert res.diverged_at[1] == pytest.approx(T_BOUND, abs=0.02)
    assert np.all(np.isfinite(res.state("g")[0, :, 0]))
    assert np.all(np.isnan(res.state("g")[0, T_EVAL > 7.0, 1]))


# ----------------------------------------------------------------------------------------
# 14. A NaN guard or a missing return names the block
# ----------------------------------------------------------------------------------------
class Tank(Block):
    """A draining tank: ``v' = -1`` from ``v(0) = 1``; event ``low`` on the guard ``sqrt(v - floor) + offset``
    (NaN once the level is below ``floor``); ``on_event`` refills it (``v <- v + 1``), or returns nothing when
    ``forget_return`` (a user's missing ``return``)."""

    def __init__(self, offset=1.0, floor=0.0, forget_return=False):
        super().__init__()
        self.add_output("v", 1, depends_on=())
        self.add_state("v", 1, initial=1.0)
        self.add_param("offset", offset)
        self.add_param("floor", floor)
        self.add_event("low", direction=-1)
        self.forget_return = forget_return

    def output(self, t, x, u, p):
        return {"v": x}

    def deriv(self, t, x, u, p):
        return -np.ones_like(x)

    def guards(self, t, x, u, p):
        return {"low": np.sqrt(x[0] - p["floor"]) + p["offset"]}

    def on_event(self, t, x, u, p, name):
        if not self.forget_return:
            return x + 1.0

    def compiled_form(self, p):
        return ScalarForm(outputs={"v": ["{x[0]}"]}, derivs=["-1.0"])

    def guard_form(self, p):
        return {"low": "math.sqrt({x[0]} - {p[floor]}) + {p[offset]}"}


class ForgetfulCounter(Block):
    """A discrete counter every 0.1 s whose ``update`` forgets its ``return``."""

    def __init__(self):
        super().__init__()
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("n", 1, initial=0.0)
        self.set_sample_time(0.1)

    def output(self, t, x, u, p):
        return {"y": x}

    def update(self, t, x, u, p):
        x + 1.0           # noqa: B018  (the bug: no return)


def tank(**kwargs):
    d = Diagram()
    d.add("tank", Tank(**kwargs))
    return d


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("instant", [None, "tstop"])
def test_a_guard_that_turns_nan_is_an_error_naming_the_block_the_event_and_t(instant, backend):
    # The Python loop sees the NaN at the first point of a step where the guard is looked at; the compiled
    # segments check guards in compiled code, and the loop sees it at the segment's end (here t = 3).
    from blockflow import BlockEvaluationError

    with pytest.raises(BlockEvaluationError, match=r"block 'tank' \(Tank\): guards\(\) returned NaN for event "
                                                   r"'low' at t=") as info:
        simulate(tank(), (0.0, 3.0), tstops=[0.5] if instant else (), backend=backend)
    assert info.value.block == "tank" and info.value.stage == "guards"
    assert 1.0 < info.value.t <= 3.0                    # the level is below 0 after t = 1


def test_a_guard_nan_from_the_start_is_an_error_at_t0():
    from blockflow import BlockEvaluationError

    with pytest.raises(BlockEvaluationError, match=r"guards\(\) returned NaN for event 'low' at t=0") as info:
        simulate(tank(floor=2.0), (0.0, 3.0))
    assert info.value.t == 0.0


def test_a_guard_nan_in_one_variant_names_the_variant():
    from blockflow import BlockEvaluationError

    with pytest.raises(BlockEvaluationError, match=r"'low' at t=0 \(variant 1\)"):
        simulate(tank(), (0.0, 3.0), params={"tank.floor": np.array([0.0, 2.0])})


def test_a_guard_nan_past_the_event_that_fires_first_is_no_error():
    # sqrt(v) - 0.5 falls through 0 at v = 1/4 (t = 3/4), and the refill keeps the level above 0: the
    # NaN at points of a step past the crossing is never looked at. Events every second from then.
    res = simulate(tank(offset=-0.5), (0.0, 3.0), rtol=1e-10, atol=1e-12)
    assert res.status == "success"
    np.testing.assert_allclose([ev.t for ev in res.events], [0.75, 1.75, 2.75], atol=1e-9)


@pytest.mark.parametrize(("batched", "t_event"), [(False, "0.75"), (True, "0.64")])
def test_an_on_event_without_return_is_an_error_naming_the_block(batched, t_event):
    # The level falls to (-offset)^2: at t = 0.75 for offset -0.5, 0.64 for -0.6 (the batch's first event).
    from blockflow import BlockEvaluationError

    params = {"tank.offset": np.array([-0.5, -0.6])} if batched else {}
    with pytest.raises(BlockEvaluationError, match=r"block 'tank' \(Tank\): on_event\(\) returned None at "
                                                   rf"t={t_event}.*is a return missing") as info:
        simulate(tank(offset=-0.5, forget_return=True), (0.0, 3.0), params=params)
    assert info.value.block == "tank" and info.value.stage == "on_event"


def test_an_update_without_return_is_an_error_naming_the_block():
    from blockflow import BlockEvaluationError

    d = Diagram()
    d.add("count", ForgetfulCounter())
    with pytest.raises(BlockEvaluationError, match=r"block 'count' \(ForgetfulCounter\): update\(\) returned None "
                                                   r"at t=0,") as info:
        simulate(d, (0.0, 1.0))
    assert info.value.stage == "update" and info.value.t == 0.0


# ----------------------------------------------------------------------------------------
# 16. Values recorded at a jump are values the system takes
# ----------------------------------------------------------------------------------------
def clipped_step(final=10.0):
    """Step(0.5 -> final at t = 1) -> Saturation(-1, 1) -> Integrator."""
    from blocks import Saturation

    d = Diagram()
    d.add("step", Step(time=1.0, initial=0.5, final=final))
    d.add("sat", Saturation(-1.0, 1.0))
    d.add("area", Integrator())
    d.connect("step.y", "sat.u")
    d.connect("sat.y", "area.u")
    return d


def at_one(res, name):
    """The two records of ``name`` at t = 1 (before the jump, after it)."""
    k = np.flatnonzero(res.t == 1.0)
    assert k.size == 2
    return res.signal(name)[0, k]


@pytest.mark.parametrize("backend", BACKENDS)
def test_both_records_of_a_breakpoint_are_each_from_one_side(backend):
    res = simulate(clipped_step(), (0.0, 2.0), backend=backend, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(at_one(res, "step.y"), [0.5, 10.0])
    np.testing.assert_array_equal(at_one(res, "sat.y"), [0.5, 1.0])       # never 10: the clip's input before, mode before
    np.testing.assert_array_equal(at_one(res, "area.y"), at_one(res, "area.y")[[0, 0]])  # continuous
    assert res.state("area")[0, -1] == pytest.approx(0.5 + 1.0, abs=1e-9)
    assert np.all(np.abs(res.signal("sat.y")) <= 1.0)


def test_both_records_of_a_breakpoint_in_a_batch():
    # The reference steps a batch together and records every shared step, both sides of a jump included.
    res = simulate(clipped_step(), (0.0, 2.0), params={"step.final": np.array([10.0, -10.0])}, backend="python")
    k = np.flatnonzero(res.t == 1.0)
    np.testing.assert_array_equal(res.signal("sat.y")[0, k], [[0.5, 0.5], [1.0, -1.0]])
    np.testing.assert_allclose(res.state("area")[0, -1], [1.5, -0.5], atol=1e-6)
    # The compiled batch has no common steps: at a time of t_eval on the jump it records the right side.
    res = simulate(clipped_step(), (0.0, 2.0), params={"step.final": np.array([10.0, -10.0])}, backend="numba",
                   t_eval=[0.5, 1.0, 2.0])
    np.testing.assert_array_equal(res.signal("sat.y")[0, 1], [1.0, -1.0])
    np.testing.assert_allclose(res.state("area")[0, -1], [1.5, -0.5], atol=1e-6)


def test_both_records_of_a_hit_hold_the_value_of_their_side():
    # The hold samples a ramp y = t every 0.5 s; at the hit t = 1 the left record holds y[1] = 0.5, the right
    # one y[2] = 1, and the clip reads them on the same sides.
    from blocks import Ramp, Saturation

    d = Diagram()
    d.add("ramp", Ramp(slope=1.0))
    d.add("zoh", ZeroOrderHold(0.5))
    d.add("sat", Saturation(-0.75, 0.75))
    d.add("area", Integrator())
    d.connect("ramp.y", "zoh.u")
    d.connect("zoh.y", "sat.u")
    d.connect("sat.y", "area.u")
    res = simulate(d, (0.0, 2.0))
    np.testing.assert_array_equal(at_one(res, "zoh.y"), [0.5, 1.0])
    np.testing.assert_array_equal(at_one(res, "sat.y"), [0.5, 0.75])
    assert res.state("area")[0, -1] == pytest.approx(0.0 * 0.5 + 0.5 * 0.5 + 0.75 * 0.5 + 0.75 * 0.5, abs=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_pulse_source_with_breakpoints_records_both_sides(backend):
    from blocks import Saturation, Source

    d = Diagram()
    d.add("pulse", Source(lambda t: np.where((t >= 1.0) & (t < 1.05), 5.0, 0.0), breakpoints=[1.0, 1.05]))
    d.add("sat", Saturation(-1.0, 1.0))
    d.add("area", Integrator())
    d.connect("pulse.y", "sat.u")
    d.connect("sat.y", "area.u")
    res = simulate(d, (0.0, 2.0), backend=backend)
    np.testing.assert_array_equal(at_one(res, "sat.y"), [0.0, 1.0])
    k = np.flatnonzero(res.t == 1.05)
    np.testing.assert_array_equal(res.signal("sat.y")[0, k], [1.0, 0.0])
    assert res.state("area")[0, -1] == pytest.approx(0.05, abs=1e-12)


def test_an_on_event_without_return_names_the_block_on_the_compiled_backend_too():
    from blockflow import BlockEvaluationError

    with pytest.raises(BlockEvaluationError, match=r"block 'tank' \(Tank\): on_event\(\) returned None at t=0\.75"):
        simulate(tank(offset=-0.5, forget_return=True), (0.0, 3.0), backend="numba")
