"""check_block and the eval_* helpers on the hybrid contract: discrete states, sample times, events,
restarts and breakpoints (docs/hybrid.md). Good hybrid blocks pass; one broken block per rule and check,
each failing with the rule named."""

import numpy as np
import pytest

from blockflow import Block, BlockEvaluationError, BlockflowError
from blockflow.testing import (
    RULES,
    BlockCheckError,
    check_batch,
    check_block,
    eval_breakpoints,
    eval_deriv,
    eval_event,
    eval_guards,
    eval_output,
    eval_restart,
    eval_update,
)


# -- good hybrid blocks -------------------------------------------------------------------
class DiscreteCounter(Block):
    """x[k+1] = x[k] + u[k],  y[k] = x[k], every `period` seconds (the issue's example)."""

    def __init__(self, period=0.1):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("x", 1, initial=0.0)
        self.set_sample_time(period, offset=0.0)

    def output(self, t, x, u, p):
        return {"y": x}

    def update(self, t, x, u, p):
        return x + u["u"]


class Ball(Block):
    """h'' = -g; at h = 0 falling, v <- -e v (the issue's example)."""

    def __init__(self, h0=1.0, e=0.8, g=9.81):
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[h0, 0.0])          # [h, v]
        self.add_param("e", e)
        self.add_param("g", g)
        self.add_event("impact", direction=-1)

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] * np.ones_like(x[1])])

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])


class ClampedIntegrator(Block):
    """x' = u while free (mode 0), 0 while clamped at `upper` (mode 1); events 'hit' and 'release'.

    Continuous x, then the discrete mode: deriv returns one value, update/on_event two.
    """

    def __init__(self, upper=1.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1, initial=0.0)
        self.add_discrete_state("mode", 1, initial=0.0)
        self.add_param("upper", upper)
        self.add_event("hit", direction=+1)
        self.add_event("release", direction=-1)

    def output(self, t, x, u, p):
        return {"y": x[:1]}

    def deriv(self, t, x, u, p):
        return np.where(x[1:] > 0.5, 0.0, u["u"])

    def guards(self, t, x, u, p):
        return {"hit": x[0] - p["upper"], "release": u["u"][0]}

    def on_event(self, t, x, u, p, name):
        if name == "hit":
            return np.stack([np.broadcast_to(p["upper"], x[0].shape), np.ones_like(x[1])])
        return np.stack([x[0], np.zeros_like(x[1])])

    def on_restart(self, t, x, u, p):
        v = u["u"][0]
        mode = np.where(v < 0.0, 0.0, np.where((x[0] >= p["upper"]) & (v > 0.0), 1.0, x[1]))
        return np.stack([x[0], mode])


class Relay(Block):
    """y = on if mode else off; mode set by the events 'rise' (u up through on_th), 'fall' (u down through off_th)."""

    def __init__(self, on_th=0.5, off_th=-0.5):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_discrete_state("mode", 1, initial=0.0)
        self.add_param("on_th", on_th)
        self.add_param("off_th", off_th)
        self.add_event("rise", direction=+1)
        self.add_event("fall", direction=-1)

    def output(self, t, x, u, p):
        return {"y": np.where(x > 0.5, 1.0, 0.0)}

    def guards(self, t, x, u, p):
        return {"rise": u["u"][0] - p["on_th"], "fall": u["u"][0] - p["off_th"]}

    def on_event(self, t, x, u, p, name):
        return np.ones_like(x) if name == "rise" else np.zeros_like(x)

    def on_restart(self, t, x, u, p):
        return np.where(u["u"] > p["on_th"], 1.0, np.where(u["u"] < p["off_th"], 0.0, x))


class StepAt(Block):
    """y = initial for t < time, final for t >= time; declares the jump as a breakpoint."""

    def __init__(self, time=1.0, initial=0.0, final=1.0):
        super().__init__()
        self.add_output("y", 1)
        self.add_param("time", time)
        self.add_param("initial", initial)
        self.add_param("final", final)

    def output(self, t, x, u, p):
        batch = np.broadcast_shapes(np.shape(t), np.shape(p["time"]), x.shape[1:])
        y = np.where(np.asarray(t) >= p["time"], p["final"], p["initial"])
        return {"y": np.broadcast_to(y, batch)[None]}

    def breakpoints(self, t0, t1, p):
        times = np.unique(np.ravel(p["time"]))
        return times[(times > t0) & (times <= t1)]


class PulseTrain(Block):
    """y = amplitude on [k period, k period + width), 0 elsewhere; edges from the integer k, in
    output() exactly as in breakpoints()."""

    def __init__(self, period=0.3, width=0.1, amplitude=2.0):
        super().__init__()
        self.period, self.width = float(period), float(width)
        self.add_output("y", 1)
        self.add_param("amplitude", amplitude)

    def _count(self, t):
        n = np.floor(t / self.period)
        n = np.where((n + 1) * self.period <= t, n + 1, n)
        return np.where(n * self.period > t, n - 1, n)

    def output(self, t, x, u, p):
        n = self._count(t)
        y = np.where(t < n * self.period + self.width, p["amplitude"], 0.0)
        return {"y": np.broadcast_to(y, np.broadcast_shapes(np.shape(y), x.shape[1:]))[None]}

    def breakpoints(self, t0, t1, p):
        k = np.arange(np.floor(t0 / self.period) - 1, np.ceil(t1 / self.period) + 2)
        edges = np.concatenate([k * self.period, k * self.period + self.width])
        return np.sort(edges[(edges > t0) & (edges <= t1)])


class Hold(Block):
    """A zero-order hold: no state, y[k] = u[k] held (a sampled block without states needs no update)."""

    def __init__(self, period=0.1):
        super().__init__()
        self.add_input("u", 2)
        self.add_output("y", 2)
        self.set_sample_time(period, offset=0.05)

    def output(self, t, x, u, p):
        return {"y": u["u"]}


GOOD = [DiscreteCounter(), DiscreteCounter(0.01), Ball(), Ball(h0=2.0, e=0.5), ClampedIntegrator(), Relay(),
        StepAt(), StepAt(time=0.0), PulseTrain(), Hold()]


@pytest.mark.parametrize("block", GOOD, ids=[type(b).__name__ for b in GOOD])
def test_good_hybrid_blocks_pass(block):
    check_block(block)


def test_modes_drawn_from_given_values():
    check_block(Relay(), discrete={"mode": (0.0, 1.0)})
    check_block(ClampedIntegrator(), discrete={"mode": (0.0, 1.0)}, u={"u": 0.5})


def test_rules_keep_their_order_and_hybrid_comes_last():
    assert RULES[:7] == ("declarations", "shapes", "depends_on", "batch", "purity", "diffusion", "traceable")
    assert RULES[-1] == "hybrid"


def broken(rule, match, block, **kwargs):
    with pytest.raises(BlockCheckError, match=match) as info:
        check_block(block, **kwargs)
    assert info.value.rule == rule, str(info.value)
    assert f"check_block({type(block).__name__}): rule '{rule}' broken" in str(info.value)
    return str(info.value)


# -- declarations -------------------------------------------------------------------------
def test_declarations_sampled_block_with_a_continuous_state():
    class Mixed(DiscreteCounter):
        def __init__(self):
            super().__init__()
            self.add_state("z", 1)

        def deriv(self, t, x, u, p):
            return -x[1:]

    msg = broken("declarations", "a discrete block has discrete states only", Mixed())
    assert "['z']" in msg and "add_discrete_state" in msg


def test_declarations_sampled_block_without_update():
    class NoUpdate(DiscreteCounter):
        update = Block.update

    broken("declarations", r"declares a sample time and discrete states \['x'\] but does not implement "
           r"update\(t, x, u, p\)", NoUpdate())


def test_declarations_discrete_state_that_never_changes():
    class Forgot(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1, depends_on=())
            self.add_discrete_state("x", 1, initial=2.0)

        def output(self, t, x, u, p):
            return {"y": x}

    broken("declarations", "discrete state 'x' never changes: declare set_sample_time or add_event", Forgot())


def test_declarations_events_but_no_on_event_for_a_discrete_state():
    class Deaf(Relay):
        on_event = Block.on_event
        on_restart = Block.on_restart

    broken("declarations", r"discrete state 'mode' never changes: events \['rise', 'fall'\] are declared but "
           r"on_event", Deaf())


def test_declarations_events_without_guards():
    class Blind(Ball):
        guards = Block.guards

    broken("declarations", r"declares events \['impact'\] but does not implement guards\(t, x, u, p\)", Blind())


def test_declarations_deriv_required_for_continuous_states_only():
    class NoDeriv(ClampedIntegrator):
        deriv = Block.deriv

    # Names the continuous state only (a block with discrete states only needs no deriv).
    broken("declarations", r"declares states \['x'\] but does not implement deriv", NoDeriv())


def test_declarations_event_table_edited_by_hand():
    block = Ball()
    block._events["impact"] = type(block._events["impact"])("impact", 2)
    broken("declarations", "event 'impact' is declared as", block)


# -- shapes: deriv gives the continuous states' derivatives only ----------------------------
def test_shapes_deriv_of_every_state():
    class Whole(ClampedIntegrator):
        def deriv(self, t, x, u, p):
            return np.stack([np.where(x[1] > 0.5, 0.0, u["u"][0]), np.zeros_like(x[1])])

    broken("shapes", r"deriv\(\): returned shape \(2,\), expected shape \(1,\)", Whole())


def test_eval_deriv_has_the_continuous_shape():
    np.testing.assert_array_equal(eval_deriv(ClampedIntegrator(), x=[0.2, 0.0], u=3.0), [3.0])
    np.testing.assert_array_equal(eval_deriv(ClampedIntegrator(), x=[[0.2, 1.0], [0.0, 1.0]], u=3.0),
                                  [[3.0, 0.0]])
    assert eval_deriv(DiscreteCounter(), u=1.0).shape == (0,)


# -- hybrid: update, on_event, on_restart return the whole state vector ---------------------
def test_hybrid_update_of_part_of_the_state():
    class Part(DiscreteCounter):
        def __init__(self):
            super().__init__()
            self.add_discrete_state("k", 1)

        def output(self, t, x, u, p):
            return {"y": x[:1]}

        def update(self, t, x, u, p):
            return x[:1] + u["u"]

    msg = broken("hybrid", r"update\(\): returned shape \(1,\), expected shape \(2,\)", Part())
    assert "whole new state vector" in msg


def test_hybrid_on_event_of_the_continuous_part_only():
    class Half(ClampedIntegrator):
        def on_event(self, t, x, u, p, name):
            return x[:1]

    broken("hybrid", r"on_event\(t, x, u, p, 'hit'\): returned shape \(1,\), expected shape \(2,\)", Half())


def test_hybrid_on_restart_shape():
    class Mode(Relay):
        def on_restart(self, t, x, u, p):
            return np.concatenate([x, x])

    broken("hybrid", r"on_restart\(\): returned shape \(2,\), expected shape \(1,\)", Mode())


def test_hybrid_on_event_called_with_every_declared_name():
    class OneName(ClampedIntegrator):
        def on_event(self, t, x, u, p, name):
            return {"hit": np.stack([np.broadcast_to(p["upper"], x[0].shape), np.ones_like(x[1])])}[name]

    broken("hybrid", r"on_event\(t, x, u, p, 'release'\) raised KeyError", OneName())


# -- hybrid: guards ------------------------------------------------------------------------
def test_hybrid_guards_names():
    class Renamed(ClampedIntegrator):
        def guards(self, t, x, u, p):
            return {"hit": x[0] - p["upper"], "let_go": u["u"][0]}

    broken("hybrid", r"returned guards \['hit', 'let_go'\], expected exactly the declared events "
           r"\['hit', 'release'\]; missing \['release'\]; undeclared \['let_go'\]", Renamed())


def test_hybrid_guards_not_a_dict():
    class Bare(Ball):
        def guards(self, t, x, u, p):
            return x[0]

    broken("hybrid", r"guards\(\) returned a float64, expected a dict", Bare())


def test_hybrid_guard_of_the_wrong_shape():
    class Vector(Ball):
        def guards(self, t, x, u, p):
            return {"impact": x}

    msg = broken("hybrid", r"guards\(\) guard 'impact': returned shape \(2,\), expected a scalar", Vector())
    assert "x[0]" in msg


def test_hybrid_guard_of_a_one_element_slice_is_accepted():
    class Slice(Ball):
        def guards(self, t, x, u, p):
            return {"impact": x[:1]}          # (1,), and (1, B) in a batch

    check_block(Slice())
    assert eval_guards(Slice(), x=[[1.0, 2.0], [0.0, 0.0]])["impact"].shape == (2,)


def test_hybrid_guard_that_is_a_condition():
    class Condition(Ball):
        def guards(self, t, x, u, p):
            return {"impact": x[0] < 0.0}

    broken("hybrid", "returned a boolean; a guard is a number whose sign changes", Condition())


def test_hybrid_guard_not_finite():
    class Log(Ball):
        def guards(self, t, x, u, p):
            return {"impact": np.log(x[0] - 1.0)}   # -inf at the base point h = 1

    broken("hybrid", r"guard 'impact' is -inf at t=", Log())


# -- hybrid: on_restart keeps continuous states and is idempotent ---------------------------
def test_hybrid_on_restart_moves_a_continuous_state():
    class Snaps(ClampedIntegrator):
        def on_restart(self, t, x, u, p):
            mode = super().on_restart(t, x, u, p)[1]
            return np.stack([np.minimum(x[0], p["upper"]), mode])

    broken("hybrid", r"on_restart\(\) changed the continuous states", Snaps(), x=[2.0, 0.0])


def test_hybrid_on_restart_that_toggles():
    class Toggles(Relay):
        def on_restart(self, t, x, u, p):
            return 1.0 - x                    # advances the mode: on_event's job

    msg = broken("hybrid", r"on_restart\(\) is not idempotent", Toggles())
    assert "on_event's job" in msg


# -- hybrid: breakpoints -------------------------------------------------------------------
def test_hybrid_breakpoints_outside_the_span():
    class Unfiltered(StepAt):
        def breakpoints(self, t0, t1, p):
            return np.array([float(p["time"]), 20.0])

    broken("hybrid", r"breakpoints\(-5.0, 10.0, p\) returned \[20\.\], outside the span \(t0, t1\]", Unfiltered())


def test_hybrid_breakpoints_closed_at_t0():
    class Closed(StepAt):
        def breakpoints(self, t0, t1, p):
            times = np.ravel(p["time"])
            return times[(times >= t0) & (times < t1)]      # [t0, t1) instead of (t0, t1]

    msg = broken("hybrid", r"breakpoints\(-5.0, 1.0, p\) gave \[\], but breakpoints\(-5.0, 10.0, p\) has \[1\.\] "
                 "in that span", Closed())
    assert "open at t0 and closed at t1" in msg


def test_hybrid_breakpoints_shape_and_values():
    class Nested(StepAt):
        def breakpoints(self, t0, t1, p):
            return [[1.0], [2.0]]

    broken("hybrid", r"returned shape \(2, 1\), expected a 1-D array of times", Nested())

    class Infinite(StepAt):
        def breakpoints(self, t0, t1, p):
            return [1.0, np.inf]

    broken("hybrid", "the times must be finite", Infinite())

    class Words(StepAt):
        def breakpoints(self, t0, t1, p):
            return "1.0"

    broken("hybrid", "expected a 1-D array of times", Words())


def test_hybrid_output_jumps_just_after_the_breakpoint():
    class Late(StepAt):
        def output(self, t, x, u, p):
            batch = np.broadcast_shapes(np.shape(t), np.shape(p["time"]), x.shape[1:])
            y = np.where(np.asarray(t) > p["time"], p["final"], p["initial"])      # > instead of >=
            return {"y": np.broadcast_to(y, batch)[None]}

    broken("hybrid", r"output 'y' jumps near the breakpoint t_b = 1.0, but just after it", Late())


def test_hybrid_output_jumps_before_the_breakpoint():
    class Early(StepAt):
        def output(self, t, x, u, p):
            batch = np.broadcast_shapes(np.shape(t), np.shape(p["time"]), x.shape[1:])
            y = np.where(np.asarray(t) >= p["time"] - 5e-10, p["final"], p["initial"])
            return {"y": np.broadcast_to(y, batch)[None]}

    msg = broken("hybrid", r"output 'y' jumps near the breakpoint t_b = 1.0, but before it", Early())
    assert "np.where(t >= t_b, after, before)" in msg


def test_hybrid_a_kink_at_a_breakpoint_is_no_jump():
    class Ramp(StepAt):
        def output(self, t, x, u, p):
            batch = np.broadcast_shapes(np.shape(t), np.shape(p["time"]), x.shape[1:])
            y = 3.0 * np.maximum(np.asarray(t) - p["time"], 0.0)
            return {"y": np.broadcast_to(y, batch)[None]}

    check_block(Ramp())


# -- purity of the new methods -------------------------------------------------------------
def test_purity_update_in_place():
    class InPlace(DiscreteCounter):
        def update(self, t, x, u, p):
            x += u["u"]
            return x

    broken("purity", r"update\(\) wrote into x in place", InPlace())


def test_purity_on_event_counts_on_self():
    class Counting(Ball):
        def __init__(self):
            super().__init__()
            self.bounces = 0

        def on_event(self, t, x, u, p, name):
            self.bounces += 1
            return super().on_event(t, x, u, p, name)

    msg = broken("purity", r"on_event\(t, x, u, p, 'impact'\) changed attribute 'bounces'", Counting())
    assert "add_state" in msg


def test_purity_random_guard():
    class Jittery(Ball):
        def guards(self, t, x, u, p):
            return {"impact": x[0] + 1e-9 * np.random.default_rng().normal()}

    broken("purity", r"two calls of guards\(\) with the same arguments gave .* for guard 'impact'", Jittery())


def test_purity_on_restart_writes_into_an_input():
    class Clips(Relay):
        def on_restart(self, t, x, u, p):
            v = u["u"]
            v[...] = np.clip(v, -1.0, 1.0)
            return super().on_restart(t, x, u, p)

    broken("purity", r"on_restart\(\) wrote into an input u\[...\] in place", Clips())


def test_purity_breakpoints_cache():
    class Caching(StepAt):
        def breakpoints(self, t0, t1, p):
            self._last = (t0, t1)
            return super().breakpoints(t0, t1, p)

    broken("purity", r"breakpoints\(\) (set a new|changed) attribute '_last'", Caching())


# -- batch of the new methods --------------------------------------------------------------
def test_batch_update_float_cast():
    class Floaty(DiscreteCounter):
        def update(self, t, x, u, p):
            return np.array([float(x[0]) + float(u["u"][0])])

    msg = broken("batch", r"update\(\) raised TypeError", Floaty())
    assert "no float() casts" in msg


def test_batch_guard_of_the_first_column():
    class FirstColumn(Ball):
        def guards(self, t, x, u, p):
            return {"impact": x[0] if x.ndim == 1 else x[0, 0]}

    broken("batch", r"guards\(\) with batch \(7,\) guard 'impact': returned shape \(\), expected shape \(7,\)",
           FirstColumn())


def test_batch_on_event_reduced_over_the_batch():
    class Mean(Ball):
        def on_event(self, t, x, u, p, name):
            return np.stack([x[0], -p["e"] * np.mean(x[1], keepdims=True) * np.ones_like(x[1])])

    broken("batch", r"on_event\(t, x, u, p, 'impact'\) with B = 7 .*: column 0 is", Mean())


def test_batch_breakpoints_of_one_variant():
    class FirstVariant(StepAt):
        def breakpoints(self, t0, t1, p):
            times = np.ravel(p["time"])[:1]
            return times[(times > t0) & (times <= t1)]

    msg = broken("batch", r"breakpoints\(-5.0, 10.0, p\) with B = 7 \(parameters swept\) gave", FirstVariant())
    assert "every variant" in msg


def test_check_batch_covers_the_hybrid_methods():
    rng = np.random.default_rng(1)
    x = np.vstack([rng.normal(size=(1, 4)), np.array([[0.0, 1.0, 1.0, 0.0]])])
    check_batch(ClampedIntegrator(), rng.uniform(size=4), x, u=rng.normal(size=(1, 4)))

    class Sum(ClampedIntegrator):
        def on_restart(self, t, x, u, p):
            return np.stack([x[0], np.broadcast_to(np.sum(x[1]), x[1].shape)])

    with pytest.raises(BlockCheckError, match=r"on_restart\(\) with B = 4: column 0 is"):
        check_batch(Sum(), 0.0, x, u=rng.normal(size=(1, 4)))


# -- the discrete= keyword -----------------------------------------------------------------
class Indexed(Relay):
    """Reads a table by its mode: any mode outside {0, 1} raises (as a mode index would)."""

    def output(self, t, x, u, p):
        m = np.asarray(x[0])
        if not np.all((m == 0.0) | (m == 1.0)):
            raise IndexError(f"mode {m} is no index")
        return {"y": np.array([0.0, 1.0])[m.astype(int)][None]}


def test_discrete_states_keep_their_base_value_unless_told():
    untraced = tuple(rule for rule in RULES if rule != "traceable")     # a mode read as an index does not trace
    check_block(Indexed(), rules=untraced)                    # modes are not perturbed at random
    check_block(Indexed(), discrete={"mode": [0.0, 1.0]}, rules=untraced)
    broken("shapes", "mode 5.0 is no index", Indexed(), discrete={"mode": [0.0, 1.0, 5.0]}, seed=3)


def test_discrete_keyword_is_checked():
    with pytest.raises(BlockflowError, match=r"no discrete state 'x'; discrete states are \['mode'\]"):
        check_block(ClampedIntegrator(), discrete={"x": [0.0]})
    with pytest.raises(BlockflowError, match="must give finite values"):
        check_block(Relay(), discrete={"mode": []})


# -- the eval_* helpers ---------------------------------------------------------------------
def test_eval_update_counter():
    c = DiscreteCounter()
    np.testing.assert_array_equal(eval_update(c, x=[2.0], u=0.5), [2.5])
    np.testing.assert_array_equal(eval_output(c, x=[2.0], u=0.5)["y"], [2.0])
    np.testing.assert_array_equal(eval_update(c, x=[[1.0, 2.0]], u=1.0), [[2.0, 3.0]])


def test_eval_guards_and_event_of_the_ball():
    ball = Ball(e=0.5)
    g = eval_guards(ball, x=[0.25, -1.0])
    assert list(g) == ["impact"] and g["impact"].shape == ()
    assert g["impact"] == 0.25
    np.testing.assert_array_equal(eval_guards(ball, x=[[0.25, -0.5], [-1.0, 1.0]])["impact"], [0.25, -0.5])
    np.testing.assert_array_equal(eval_event(ball, "impact", x=[0.0, -3.0]), [0.0, 1.5])
    np.testing.assert_array_equal(eval_event(ball, "impact", x=[0.0, -3.0], params={"e": 1.0}), [0.0, 3.0])
    with pytest.raises(BlockflowError, match=r"no event 'bounce'; events are \['impact'\]"):
        eval_event(ball, "bounce")

    class Missing(Ball):
        def guards(self, t, x, u, p):
            return {}

    with pytest.raises(BlockEvaluationError, match="one guard per declared event"):
        eval_guards(Missing())


def test_eval_restart_sets_the_mode_from_the_input():
    relay = Relay()
    np.testing.assert_array_equal(eval_restart(relay, x=[0.0], u=1.0), [1.0])
    np.testing.assert_array_equal(eval_restart(relay, x=[1.0], u=0.0), [1.0])      # between: kept
    np.testing.assert_array_equal(eval_restart(relay, x=[[1.0, 0.0]], u=[[-1.0, 0.5]]), [[0.0, 0.0]])


def test_eval_breakpoints():
    np.testing.assert_array_equal(eval_breakpoints(StepAt(time=2.0), 0.0, 5.0), [2.0])
    assert eval_breakpoints(StepAt(time=2.0), 2.0, 5.0).size == 0               # open at t0
    np.testing.assert_array_equal(eval_breakpoints(StepAt(time=2.0), 0.0, 2.0), [2.0])   # closed at t1
    np.testing.assert_allclose(eval_breakpoints(PulseTrain(), 0.0, 0.7), [0.1, 0.3, 0.4, 0.6, 0.7], atol=1e-15)
    np.testing.assert_array_equal(eval_breakpoints(StepAt(), 0.0, 5.0, params={"time": 3.0}), [3.0])

    class Unfiltered(StepAt):
        def breakpoints(self, t0, t1, p):
            return [0.0, 1.0]

    with pytest.raises(BlockCheckError, match="outside the span"):
        eval_breakpoints(Unfiltered(), 0.0, 5.0)
