"""Tests of blocks.nonlinear: Saturation, DeadZone, RateLimiter, Relay, Switch, Abs, Sign, MinMax, Quantizer.

Two parts: the blocks' functions called directly (output by mode, guards,
on_event, on_restart, deriv; scalar and batched; bad arguments), then whole
simulations against analytic answers (an integrator behind each block
integrates the discontinuous signal exactly, the kinks being located).
"""

import numpy as np
import pytest

from blockflow import BlockflowError, Diagram, ParameterError, simulate
from blockflow.testing import check_block, eval_output
from blocks import Constant, Integrator, Sine, Source, StateSpace, Step
from blocks.nonlinear import (
    TINY,
    Abs,
    DeadZone,
    MinMax,
    Quantizer,
    RateLimiter,
    Relay,
    Saturation,
    Sign,
    Switch,
)

T0 = 0.0


def widths(block):
    return ({n: p.width for n, p in block.inputs.items()}, {n: p.width for n, p in block.outputs.items()})


def events(block):
    return {name: ev.direction for name, ev in block.events.items()}


def call(block, method, x, params=None, event=None, **u):
    """``block.<method>(t, x, u, p)`` on float arrays (``x`` and ``u`` as given, scalars broadcast)."""
    p = block.param_values()
    p.update({k: np.asarray(v, dtype=float) for k, v in (params or {}).items()})
    x = np.asarray(x, dtype=float)
    u = {k: np.asarray(v, dtype=float) for k, v in u.items()}
    batch = next((a.shape[1:] for a in (x, *u.values()) if a.ndim == 2), ())
    u = {k: np.broadcast_to(v if v.ndim else v[None], (block.inputs[k].width, *batch)) for k, v in u.items()}
    fn = getattr(block, method)
    return fn(T0, x, u, p, event) if method == "on_event" else fn(T0, x, u, p)


def check_columns(block, X, params=None, **U):
    """Every hybrid function, batched, equals the single-sample result column by column (exactly)."""
    p = block.param_values()
    p.update({k: np.asarray(v, dtype=float) for k, v in (params or {}).items()})
    U = {k: np.asarray(v, dtype=float) for k, v in U.items()}
    B = X.shape[1]

    def column(j):
        pj = {k: (v[..., j] if np.ndim(v) > block.params[k].default.ndim else v) for k, v in p.items()}
        return X[:, j], {k: v[:, j] for k, v in U.items()}, pj

    y = block.output(T0, X, U, p)
    g = block.guards(T0, X, U, p)
    restart = block.on_restart(T0, X, U, p)
    assert restart.shape == X.shape
    hit = {name: block.on_event(T0, X, U, p, name) for name in block.events}
    dx = block.deriv(T0, X, U, p) if block.n_continuous else None
    for j in range(B):
        x, u, pj = column(j)
        y1 = block.output(T0, x, u, pj)
        for port in block.outputs:
            assert np.shape(y[port]) == (block.outputs[port].width, B)
            np.testing.assert_array_equal(y[port][:, j], y1[port])
        g1 = block.guards(T0, x, u, pj)
        assert sorted(g) == sorted(g1) == sorted(block.events)
        for name in block.events:
            assert np.shape(g[name]) == (B,) and np.ndim(g1[name]) == 0
            np.testing.assert_array_equal(g[name][j], g1[name])
            np.testing.assert_array_equal(hit[name][:, j], block.on_event(T0, x, u, pj, name))
        np.testing.assert_array_equal(restart[:, j], block.on_restart(T0, x, u, pj))
        if dx is not None:
            np.testing.assert_array_equal(dx[:, j], block.deriv(T0, x, u, pj))


# =====================================================================================
# The blocks' functions
# =====================================================================================
class TestSaturation:
    def test_ports(self):
        b = Saturation(-1.0, 2.0)
        assert widths(b) == ({"u": 1}, {"y": 1})
        assert b.outputs["y"].depends_on == ("u",)
        assert b.states["m"].discrete and b.n_continuous == 0 and list(b.x0) == [0.0]
        assert list(b.params) == ["lower", "upper"]
        assert events(b) == {"upper": 0, "lower": 0}
        b3 = Saturation([-1.0, -2.0, -3.0], 1.0, width=3)
        assert widths(b3) == ({"u": 3}, {"y": 3})
        assert events(b3) == {f"{s}{i}": 0 for s in ("upper", "lower") for i in range(3)}

    def test_output_is_the_mode(self):
        b = Saturation(-1.0, 2.0)
        # The mode decides, not the input: mode 0 passes u even beyond the bound (until the event).
        for m, want in ((-1, -1.0), (0, 5.0), (1, 2.0)):
            np.testing.assert_array_equal(eval_output(b, x=[m], u=5.0)["y"], [want])
        y = call(Saturation([-1.0, -2.0], [1.0, 2.0], 2), "output", [1, -1], u=[0.0, 0.0])["y"]
        np.testing.assert_array_equal(y, [1.0, -2.0])

    def test_guards(self):
        b = Saturation(-1.0, 2.0)
        g = call(b, "guards", [0], u=0.5)
        assert g == {"upper": -1.5, "lower": 1.5}
        # On a surface a guard reads the side of the current mode.
        assert call(b, "guards", [0], u=2.0)["upper"] == -TINY
        assert call(b, "guards", [1], u=2.0)["upper"] == TINY
        assert call(b, "guards", [0], u=-1.0)["lower"] == TINY
        assert call(b, "guards", [-1], u=-1.0)["lower"] == -TINY
        g3 = call(Saturation(-1.0, [1.0, 2.0, 3.0], 3), "guards", [0, 0, 0], u=[0.0, 1.0, 4.0])
        assert [g3[f"upper{i}"] for i in range(3)] == [-1.0, -1.0, 1.0]
        assert [g3[f"lower{i}"] for i in range(3)] == [1.0, 2.0, 5.0]

    @pytest.mark.parametrize(("event", "m", "u", "want"), [
        ("upper", 0, 2.0 + 1e-12, 1), ("upper", 1, 2.0 - 1e-12, 0),
        ("upper", 0, 2.0, 1), ("upper", 1, 2.0, 0),            # exact tie: the crossing advances the mode
        ("lower", 0, -1.0 - 1e-12, -1), ("lower", -1, -1.0 + 1e-12, 0),
        ("lower", 0, -1.0, -1), ("lower", -1, -1.0, 0),
        ("upper", 1, 3.0, 1), ("upper", 0, 1.0, 0),             # reported again: same mode
    ])
    def test_on_event(self, event, m, u, want):
        np.testing.assert_array_equal(call(Saturation(-1.0, 2.0), "on_event", [m], event=event, u=u), [want])

    def test_on_event_changes_one_element(self):
        b = Saturation(-1.0, 1.0, width=3)
        np.testing.assert_array_equal(call(b, "on_event", [0, 0, 0], event="upper1", u=[5.0, 5.0, 5.0]), [0, 1, 0])
        np.testing.assert_array_equal(call(b, "on_event", [1, 1, 0], event="lower2", u=-5.0), [1, 1, -1])
        with pytest.raises(BlockflowError, match="no event 'upper'"):
            call(b, "on_event", [0, 0, 0], event="upper", u=0.0)

    @pytest.mark.parametrize(("m", "u", "want"), [
        (0, 3.0, 1), (-1, 3.0, 1), (1, 0.0, 0), (-1, 0.5, 0), (0, -2.0, -1), (1, -2.0, -1),
        (0, 2.0, 0), (1, 2.0, 1), (-1, 2.0, 0),                  # on the upper surface: keep, or the nearest
        (0, -1.0, 0), (-1, -1.0, -1), (1, -1.0, 0),              # on the lower surface
    ])
    def test_on_restart(self, m, u, want):
        np.testing.assert_array_equal(call(Saturation(-1.0, 2.0), "on_restart", [m], u=u), [want])

    def test_batch(self, rng):
        b = Saturation([-1.0, -0.5], [1.0, 0.5], width=2)
        X = rng.choice([-1.0, 0.0, 1.0], size=(2, 6))
        U = np.array([[2.0, 1.0, -1.0, 0.0, 0.7, -3.0], [0.5, -0.5, 0.1, 0.9, -0.9, 0.5]])
        check_columns(b, X, u=U)
        check_columns(Saturation(-1.0, 1.0), X[:1], params={"upper": np.linspace(0.5, 2.0, 6)}, u=U[:1])

    def test_contract(self):
        check_block(Saturation(-1.0, 1.0), discrete={"m": (-1, 0, 1)})
        check_block(Saturation([-1.0, 0.0], [0.5, 2.0], width=2), discrete={"m": (-1, 0, 1)})

    def test_describe(self):
        assert Saturation(-1.0, 2.0).describe() == "clip u to [-1, 2]"

    @pytest.mark.parametrize(("args", "match"), [
        ((1.0, 1.0), r"Saturation: got lower=1 and upper=1, expected lower < upper"),
        ((2.0, 1.0), r"lower < upper"),
        (([0.0, 3.0], [1.0, 2.0], 2), r"lower < upper"),
        (([0.0, 1.0], 2.0), r"Saturation parameter 'lower': got 2 values.*width=2"),
        ((np.nan, 1.0), r"Saturation parameter 'lower'.*finite"),
        (("a", 1.0), r"Saturation parameter 'lower'"),
        ((-1.0, 1.0, 0), r"Saturation parameter 'width'"),
        ((-1.0, [[1.0]]), r"Saturation parameter 'upper'"),
    ])
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            Saturation(*args)


class TestDeadZone:
    def test_ports(self):
        b = DeadZone(-0.5, 1.0)
        assert widths(b) == ({"u": 1}, {"y": 1}) and b.outputs["y"].depends_on == ("u",)
        assert list(b.params) == ["lower", "upper"] and events(b) == {"upper": 0, "lower": 0}

    def test_output_is_the_mode(self):
        b = DeadZone(-0.5, 1.0)
        for m, want in ((-1, 3.5), (0, 0.0), (1, 2.0)):
            np.testing.assert_array_equal(eval_output(b, x=[m], u=3.0)["y"], [want])

    def test_modes(self):
        b = DeadZone(-0.5, 1.0)
        np.testing.assert_array_equal(call(b, "on_restart", [0], u=1.5), [1])
        np.testing.assert_array_equal(call(b, "on_restart", [1], u=1.0), [1])
        np.testing.assert_array_equal(call(b, "on_event", [1], event="upper", u=0.9), [0])
        np.testing.assert_array_equal(call(b, "on_event", [0], event="lower", u=-0.6), [-1])
        assert call(b, "guards", [0], u=0.0) == {"upper": -1.0, "lower": 0.5}

    def test_batch(self, rng):
        X = rng.choice([-1.0, 0.0, 1.0], size=(3, 5))
        check_columns(DeadZone(-0.5, 1.0, width=3), X, u=rng.normal(size=(3, 5)))
        check_block(DeadZone(-0.5, 1.0), discrete={"m": (-1, 0, 1)})

    def test_rejects_bad_params(self):
        with pytest.raises(ParameterError, match=r"DeadZone: got lower=1 and upper=0"):
            DeadZone(1.0, 0.0)
        with pytest.raises(ParameterError, match=r"DeadZone parameter 'width'"):
            DeadZone(-1.0, 1.0, width=1.5)


class TestRateLimiter:
    def test_ports(self):
        b = RateLimiter(2.0, td=0.1, initial=0.5)
        assert widths(b) == ({"u": 1}, {"y": 1}) and b.outputs["y"].depends_on == ()
        assert [(s.name, s.discrete) for s in b.states.values()] == [("y", False), ("m", True)]
        assert b.n_continuous == 1 and list(b.x0) == [0.5, 0.0]
        assert list(b.params) == ["rising", "td"]                 # falling = -rising follows a sweep
        assert events(b) == {"rising": 0, "falling": 0}
        b2 = RateLimiter([1.0, 2.0], falling=-3.0, width=2)
        assert list(b2.params) == ["rising", "falling", "td"] and b2.n_continuous == 2
        assert sorted(events(b2)) == ["falling0", "falling1", "rising0", "rising1"]

    def test_output_and_deriv_by_mode(self):
        b = RateLimiter(2.0, falling=-1.0, td=0.1)
        np.testing.assert_array_equal(eval_output(b, x=[0.3, 1], u=5.0)["y"], [0.3])
        for m, want in ((1, 2.0), (-1, -1.0), (0, (5.0 - 0.3) / 0.1)):
            np.testing.assert_allclose(call(b, "deriv", [0.3, m], u=5.0), [want], rtol=0, atol=0)

    def test_symmetric_default_follows_rising(self):
        b = RateLimiter(2.0, td=0.1)
        np.testing.assert_array_equal(call(b, "deriv", [0.0, -1], params={"rising": 3.0}, u=0.0), [-3.0])
        g = call(b, "guards", [0.0, 0], params={"rising": 3.0}, u=0.1)
        np.testing.assert_allclose([g["rising"], g["falling"]], [1.0 - 3.0, 1.0 + 3.0])

    def test_guards_events_restart(self):
        b = RateLimiter(2.0, falling=-1.0, td=0.1)
        g = call(b, "guards", [0.0, 0], u=0.1)                   # (u - y)/td = 1
        np.testing.assert_allclose([g["rising"], g["falling"]], [-1.0, 2.0])
        np.testing.assert_array_equal(call(b, "on_restart", [0.0, 0], u=1.0), [0.0, 1])
        np.testing.assert_array_equal(call(b, "on_restart", [0.0, 0], u=-1.0), [0.0, -1])
        np.testing.assert_array_equal(call(b, "on_restart", [0.0, 1], u=0.2), [0.0, 1])      # tie: keep
        np.testing.assert_array_equal(call(b, "on_restart", [0.5, 1], u=0.5), [0.5, 0])
        np.testing.assert_array_equal(call(b, "on_event", [0.0, 1], event="rising", u=0.1), [0.0, 0])
        np.testing.assert_array_equal(call(b, "on_event", [0.0, 0], event="falling", u=-0.2), [0.0, -1])
        assert call(b, "guards", [0.0, 1], u=0.2)["rising"] == TINY

    def test_batch(self, rng):
        b = RateLimiter([1.0, 2.0], falling=[-1.0, -0.5], td=0.2, width=2)
        X = np.vstack([rng.normal(size=(2, 5)), rng.choice([-1.0, 0.0, 1.0], size=(2, 5))])
        check_columns(b, X, u=rng.normal(size=(2, 5)))
        check_columns(RateLimiter(1.0), X[[0, 2]], params={"td": np.linspace(0.1, 1.0, 5)}, u=rng.normal(size=(1, 5)))
        check_block(RateLimiter(2.0, td=0.5), discrete={"m": (-1, 0, 1)})

    def test_describe(self):
        assert RateLimiter(2.0, td=0.1).describe() == "rate in [-2, 2], td=0.1"

    @pytest.mark.parametrize(("args", "kwargs", "match"), [
        ((0.0,), {}, r"RateLimiter: got rising=0, expected rising > 0 \(falling is -rising: falling < rising"),
        ((-1.0,), {}, r"falling < rising"),
        ((1.0, 1.0), {}, r"falling < rising"),
        ((1.0,), {"td": 0.0}, r"RateLimiter parameter 'td'.*> 0"),
        ((1.0,), {"td": -1.0}, r"RateLimiter parameter 'td'"),
        ((1.0,), {"initial": [1.0, 2.0]}, r"RateLimiter parameter 'initial'"),
        (([1.0, 2.0],), {}, r"RateLimiter parameter 'rising': got 2 values"),
    ])
    def test_rejects_bad_params(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            RateLimiter(*args, **kwargs)


class TestRelay:
    def test_ports(self):
        b = Relay(1.0, 0.0)
        assert widths(b) == ({"u": 1}, {"y": 1}) and b.outputs["y"].depends_on == ()
        assert list(b.params) == ["on_threshold", "off_threshold", "on_value", "off_value"]
        assert events(b) == {"on": 1, "off": -1} and list(b.x0) == [0.0]
        assert list(Relay(1.0, 0.0, initial=True).x0) == [1.0]
        assert list(Relay(1.0, 0.0, width=2, initial=[1, 0]).x0) == [1.0, 0.0]
        assert events(Relay(1.0, 0.0, width=2)) == {"on0": 1, "on1": 1, "off0": -1, "off1": -1}

    def test_output_is_the_mode(self):
        b = Relay(1.0, 0.0, on_value=5.0, off_value=-2.0)
        np.testing.assert_array_equal(eval_output(b, x=[1], u=-9.0)["y"], [5.0])
        np.testing.assert_array_equal(eval_output(b, x=[0], u=9.0)["y"], [-2.0])
        b3 = Relay(1.0, 0.0, on_value=5.0, off_value=-2.0, width=3)
        y = b3.output(T0, np.array([1.0, 0.0, 1.0]), {}, b3.param_values())["y"]    # reads no input
        assert y.shape == (3,) and list(y) == [5.0, -2.0, 5.0]

    def test_guards(self):
        b = Relay(1.0, 0.0)
        assert call(b, "guards", [0], u=0.5) == {"on": -0.5, "off": 1.0}    # off: only 'on' can fire
        assert call(b, "guards", [1], u=0.5) == {"on": -1.0, "off": 0.5}    # on: only 'off' can fire
        assert call(b, "guards", [0], u=1.0)["on"] == -TINY
        assert call(b, "guards", [1], u=0.0)["off"] == TINY

    def test_events_and_restart(self):
        b = Relay(1.0, 0.0)
        np.testing.assert_array_equal(call(b, "on_event", [0], event="on", u=1.0), [1])
        np.testing.assert_array_equal(call(b, "on_event", [1], event="off", u=0.0), [0])
        for m, u, want in ((0, 1.5, 1), (1, -0.5, 0), (0, 0.5, 0), (1, 0.5, 1), (0, 1.0, 0), (1, 0.0, 1)):
            np.testing.assert_array_equal(call(b, "on_restart", [m], u=u), [want])
        ideal = Relay(0.5, 0.5)
        np.testing.assert_array_equal(call(ideal, "on_restart", [1], u=0.5), [1])
        np.testing.assert_array_equal(call(ideal, "on_restart", [1], u=0.4), [0])

    def test_batch(self, rng):
        b = Relay([1.0, 0.5], [0.0, 0.5], on_value=[2.0, 3.0], width=2)
        X = rng.choice([0.0, 1.0], size=(2, 6))
        check_columns(b, X, u=rng.normal(0.5, 1.0, size=(2, 6)))
        check_columns(Relay(1.0, 0.0), X[:1], params={"on_value": np.arange(6.0)}, u=rng.normal(size=(1, 6)))
        check_block(Relay(1.0, -1.0), discrete={"m": (0, 1)})

    def test_describe(self):
        assert Relay(1.0, 0.0).describe() == "on at u >= 1 (y=1), off at u <= 0 (y=0)"

    @pytest.mark.parametrize(("args", "kwargs", "match"), [
        ((0.0, 1.0), {}, r"Relay: got off_threshold=1 and on_threshold=0, expected off_threshold <= on_threshold"),
        ((1.0, 0.0), {"initial": 2}, r"Relay parameter 'initial'.*0/1"),
        ((1.0, 0.0), {"initial": [0, 1]}, r"Relay parameter 'initial'"),
        ((1.0, 0.0), {"on_value": np.inf}, r"Relay parameter 'on_value'.*finite"),
        ((1.0, 0.0), {"width": 0}, r"Relay parameter 'width'"),
    ])
    def test_rejects_bad_params(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            Relay(*args, **kwargs)


class TestSwitch:
    def test_ports(self):
        b = Switch(0.5, width=2)
        assert widths(b) == ({"u0": 2, "u1": 2, "u2": 2}, {"y": 2})
        assert b.outputs["y"].depends_on == ("u0", "u2")        # the control makes no feedthrough
        assert list(b.x0) == [1.0, 1.0] and events(b) == {"threshold0": 0, "threshold1": 0}
        assert events(Switch()) == {"threshold": 0}

    def test_output_is_the_mode(self):
        b = Switch(0.5)
        np.testing.assert_array_equal(eval_output(b, x=[1], u0=3.0, u1=-10.0, u2=4.0)["y"], [3.0])
        np.testing.assert_array_equal(eval_output(b, x=[0], u0=3.0, u1=10.0, u2=4.0)["y"], [4.0])

    def test_modes(self):
        b = Switch(0.5)
        assert call(b, "guards", [1], u0=0, u1=2.0, u2=0)["threshold"] == 1.5
        assert call(b, "guards", [1], u0=0, u1=0.5, u2=0)["threshold"] == TINY
        assert call(b, "guards", [0], u0=0, u1=0.5, u2=0)["threshold"] == -TINY
        for m, u1, want in ((1, 0.0, 0), (0, 1.0, 1), (1, 0.5, 1), (0, 0.5, 0)):
            np.testing.assert_array_equal(call(b, "on_restart", [m], u0=0, u1=u1, u2=0), [want])
        for m, u1, want in ((1, 0.4, 0), (0, 0.6, 1), (1, 0.5, 0), (0, 0.5, 1)):
            np.testing.assert_array_equal(call(b, "on_event", [m], event="threshold", u0=0, u1=u1, u2=0), [want])

    def test_batch(self, rng):
        X = rng.choice([0.0, 1.0], size=(2, 5))
        U = {f"u{i}": rng.normal(size=(2, 5)) for i in range(3)}
        check_columns(Switch([0.0, 0.5], width=2), X, **U)
        check_block(Switch(0.2), discrete={"m": (0, 1)})

    def test_rejects_bad_params(self):
        with pytest.raises(ParameterError, match=r"Switch parameter 'threshold'"):
            Switch("x")
        with pytest.raises(ParameterError, match=r"Switch parameter 'threshold': got 3 values"):
            Switch([0.0, 1.0, 2.0], width=2)


class TestAbsSign:
    def test_ports(self):
        a, s = Abs(width=2), Sign()
        assert widths(a) == ({"u": 2}, {"y": 2}) and a.outputs["y"].depends_on == ("u",)
        assert widths(s) == ({"u": 1}, {"y": 1}) and s.outputs["y"].depends_on == ()
        assert list(a.x0) == [1.0, 1.0] and list(s.x0) == [0.0]
        assert events(a) == {"zero0": 0, "zero1": 0} and events(s) == {"zero": 0}
        assert a.params == {} and s.params == {}

    def test_output_is_the_mode(self):
        np.testing.assert_array_equal(eval_output(Abs(), x=[-1], u=2.0)["y"], [-2.0])
        np.testing.assert_array_equal(eval_output(Abs(), x=[1], u=-2.0)["y"], [-2.0])
        np.testing.assert_array_equal(eval_output(Sign(width=3), x=[-1, 0, 1], u=[5.0, 5.0, -5.0])["y"], [-1.0, 0.0, 1.0])

    def test_abs_modes(self):
        b = Abs()
        assert call(b, "guards", [1], u=-0.5) == {"zero": -0.5}
        assert call(b, "guards", [1], u=0.0) == {"zero": TINY} and call(b, "guards", [-1], u=0.0) == {"zero": -TINY}
        for m, u, want in ((1, -1e-300, -1), (-1, 1e-300, 1), (1, 0.0, -1), (-1, 0.0, 1)):
            np.testing.assert_array_equal(call(b, "on_event", [m], event="zero", u=u), [want])
        for m, u, want in ((1, -2.0, -1), (-1, 2.0, 1), (-1, 0.0, -1), (1, 0.0, 1)):
            np.testing.assert_array_equal(call(b, "on_restart", [m], u=u), [want])

    def test_sign_modes(self):
        b = Sign()
        # sign(0) = 0, as numpy: the restart at u = 0 keeps mode 0 ...
        np.testing.assert_array_equal(call(b, "on_restart", [0], u=0.0), [0])
        np.testing.assert_array_equal(call(b, "on_restart", [0], u=-3.0), [-1])
        np.testing.assert_array_equal(call(b, "on_restart", [1], u=0.0), [1])
        # ... whose guard fires when u leaves 0 either way.
        assert call(b, "guards", [0], u=0.0)["zero"] == TINY
        assert call(b, "guards", [0], u=1e-3)["zero"] < 0 and call(b, "guards", [0], u=-1e-3)["zero"] < 0
        assert call(b, "guards", [1], u=0.25)["zero"] == 0.25
        for m, u, want in ((0, 1e-9, 1), (0, -1e-9, -1), (1, -1e-9, -1), (-1, 0.0, 1)):
            np.testing.assert_array_equal(call(b, "on_event", [m], event="zero", u=u), [want])

    def test_batch(self, rng):
        U = np.array([[1.0, -1.0, 0.0, 2.0, -0.0], [0.0, 0.5, -0.5, 0.0, 3.0]])
        check_columns(Abs(width=2), rng.choice([-1.0, 1.0], size=(2, 5)), u=U)
        check_columns(Sign(width=2), rng.choice([-1.0, 0.0, 1.0], size=(2, 5)), u=U)
        check_block(Abs(), discrete={"s": (-1, 1)})
        check_block(Sign(width=2), discrete={"s": (-1, 0, 1)})

    def test_describe_and_bad_width(self):
        assert Abs().describe() == "|u|" and Sign().describe() == "sign(u)"
        with pytest.raises(ParameterError, match=r"Abs parameter 'width'"):
            Abs(0)
        with pytest.raises(ParameterError, match=r"Sign parameter 'width'"):
            Sign(True)


class TestMinMax:
    def test_ports(self):
        b = MinMax("max", 3)
        assert widths(b) == ({"u0": 1, "u1": 1, "u2": 1}, {"y": 1})
        assert b.outputs["y"].depends_on == ("u0", "u1", "u2")
        assert events(b) == {"u0": 1, "u1": 1, "u2": 1} and b.params == {}
        assert events(MinMax("min", 2, width=2)) == {"u0_0": 1, "u0_1": 1, "u1_0": 1, "u1_1": 1}

    def test_output_is_the_mode(self):
        b = MinMax("max", 3)
        for m, want in ((0, 1.0), (1, 5.0), (2, -3.0)):
            np.testing.assert_array_equal(eval_output(b, x=[m], u0=1.0, u1=5.0, u2=-3.0)["y"], [want])
        y = call(MinMax("min", 2, width=2), "output", [1, 0], u0=[1.0, 2.0], u1=[3.0, 4.0])["y"]
        np.testing.assert_array_equal(y, [3.0, 2.0])

    def test_guards(self):
        g = call(MinMax("max", 3), "guards", [1], u0=1.0, u1=2.0, u2=2.5)
        assert g == {"u0": -1.0, "u1": -TINY, "u2": 0.5}        # the active input's own guard never fires
        g = call(MinMax("min", 2), "guards", [0], u0=1.0, u1=1.0)
        assert g == {"u0": -TINY, "u1": -TINY}                   # a tie reads 'behind': armed
        g = call(MinMax("min", 2), "guards", [0], u0=1.0, u1=0.25)
        assert g["u1"] == 0.75

    def test_events_and_restart(self):
        b = MinMax("max", 3)
        np.testing.assert_array_equal(call(b, "on_event", [0], event="u2", u0=1.0, u1=0.0, u2=1.0 + 1e-12), [2])
        np.testing.assert_array_equal(call(b, "on_event", [0], event="u2", u0=1.0, u1=0.0, u2=1.0), [2])
        np.testing.assert_array_equal(call(b, "on_event", [0], event="u2", u0=1.0, u1=0.0, u2=0.5), [0])
        np.testing.assert_array_equal(call(b, "on_restart", [0], u0=0.0, u1=2.0, u2=2.0), [1])   # lowest index
        np.testing.assert_array_equal(call(b, "on_restart", [2], u0=0.0, u1=2.0, u2=2.0), [2])   # tie: keep
        np.testing.assert_array_equal(call(b, "on_restart", [1], u0=3.0, u1=2.0, u2=2.0), [0])
        w2 = MinMax("min", 2, width=2)
        np.testing.assert_array_equal(call(w2, "on_event", [0, 0], event="u1_1", u0=[0.0, 0.0], u1=[1.0, -1.0]),
                                      [0, 1])
        np.testing.assert_array_equal(call(w2, "on_restart", [0, 0], u0=[0.0, 0.0], u1=[1.0, -1.0]), [0, 1])

    def test_batch(self, rng):
        U = {f"u{j}": rng.normal(size=(2, 6)) for j in range(3)}
        U["u2"][:, 0] = U["u1"][:, 0]                               # a tie
        check_columns(MinMax("max", 3, width=2), rng.choice([0.0, 1.0, 2.0], size=(2, 6)), **U)
        check_columns(MinMax("min", 3, width=2), rng.choice([0.0, 1.0, 2.0], size=(2, 6)), **U)
        check_block(MinMax("max", 3), discrete={"m": (0, 1, 2)})
        check_block(MinMax("min", 1))

    def test_describe(self):
        assert MinMax("max", 3).describe() == "max(u0..u2)"

    @pytest.mark.parametrize(("args", "match"), [
        (("mean", 2), r"MinMax parameter 'kind': got 'mean', expected 'min' or 'max'"),
        (("max", 0), r"MinMax parameter 'n'"),
        (("max", 2.0), r"MinMax parameter 'n'"),
        (("max", 2, 0), r"MinMax parameter 'width'"),
    ])
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            MinMax(*args)


class TestQuantizer:
    def test_ports(self):
        b = Quantizer(0.5)
        assert widths(b) == ({"u": 1}, {"y": 1}) and b.outputs["y"].depends_on == ()
        assert list(b.params) == ["step"] and events(b) == {"up": 1, "down": -1}
        assert events(Quantizer(0.5, width=2)) == {"up0": 1, "up1": 1, "down0": -1, "down1": -1}

    def test_output_is_the_level(self):
        np.testing.assert_array_equal(eval_output(Quantizer(0.5, width=3), x=[-2, 0, 3], u=7.0)["y"], [-1.0, 0.0, 1.5])

    def test_restart_matches_numpy_round(self, rng):
        b = Quantizer(0.25, width=1)
        u = np.concatenate([rng.normal(scale=3.0, size=200), np.arange(-8, 9) * 0.125])   # half-way points too
        x = np.zeros((1, u.size))
        k = b.on_restart(T0, x, {"u": u[None]}, b.param_values())[0]
        beyond = np.abs(u) > 0.125                                 # at u = +-step/2 level 0 is kept (a tie)
        np.testing.assert_array_equal(k[beyond], np.round(u / 0.25)[beyond])
        np.testing.assert_array_equal(k[~beyond], 0.0)

    def test_guards_and_events(self):
        b = Quantizer(0.5)
        g = call(b, "guards", [2], u=1.1)                           # level 2 (y = 1): thresholds 1.25, 0.75
        np.testing.assert_allclose([g["up"], g["down"]], [1.1 - 1.25, 1.1 - 0.75])
        assert call(b, "guards", [2], u=1.25)["up"] == -TINY and call(b, "guards", [2], u=0.75)["down"] == TINY
        np.testing.assert_array_equal(call(b, "on_event", [2], event="up", u=1.25), [3])
        np.testing.assert_array_equal(call(b, "on_event", [2], event="down", u=0.75), [1])
        np.testing.assert_array_equal(call(b, "on_event", [2], event="up", u=1.0), [2])
        np.testing.assert_array_equal(call(b, "on_restart", [2], u=1.25), [2])       # tie: keep
        np.testing.assert_array_equal(call(b, "on_restart", [3], u=1.25), [3])
        np.testing.assert_array_equal(call(b, "on_restart", [0], u=1.25), [2])       # beyond: round half to even

    def test_batch(self, rng):
        X = rng.integers(-3, 4, size=(2, 6)).astype(float)
        check_columns(Quantizer([0.5, 1.0], width=2), X, u=rng.normal(scale=2.0, size=(2, 6)))
        check_columns(Quantizer(1.0), X[:1], params={"step": np.linspace(0.1, 1.0, 6)}, u=rng.normal(size=(1, 6)))
        check_block(Quantizer(0.5), discrete={"k": (-2, -1, 0, 1, 2)})

    def test_describe(self):
        assert Quantizer(0.5).describe() == "step * round(u/step), step=0.5"

    @pytest.mark.parametrize("step", [0.0, -1.0, np.nan, "a", [[1.0]]])
    def test_rejects_bad_params(self, step):
        with pytest.raises(ParameterError, match=r"Quantizer parameter 'step'"):
            Quantizer(step)


# =====================================================================================
# Simulations against analytic answers (the hybrid engine: docs/hybrid.md)
# =====================================================================================
OPTIONS = {"method": "DOP853", "rtol": 1e-10, "atol": 1e-12}
TOL = 1e-8      # the kinks are located to a few rounding units: only the smooth pieces' error is left


def exact_integral(times, kinks, piece):
    """``int_0^t f`` for each ``t``: ``f`` is smooth between the sorted ``kinks`` and
    ``piece(a, b)`` gives its closed-form integral over ``[a, b]`` (one branch)."""
    out = []
    for t in times:
        edges = [0.0, *[k for k in kinks if 0.0 < k < t], t]
        out.append(sum(piece(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)))
    return np.array(out)


def integrate(source, block, t_eval, inputs="u", **options):
    """``source -> block -> Integrator``; the integrator's state at ``t_eval`` and the result."""
    d = Diagram()
    d.add("b", block)
    d.add("int", Integrator(block.outputs["y"].width))
    d.connect("b.y", "int.u")
    for port, src in (source.items() if isinstance(source, dict) else [(inputs, source)]):
        d.add(f"src_{port}", src)
        d.connect(f"src_{port}.y", f"b.{port}")
    res = simulate(d, (0.0, float(t_eval[-1])), t_eval=t_eval, **{**OPTIONS, **options})
    assert res.status == "success", res.message
    return res.state("int"), res


def event_times(res, name):
    return np.array([e.t for e in res.events if e.name == name])


T = np.linspace(0.0, 10.0, 41)


def test_saturated_sine_is_integrated_exactly():
    lo, hi = -0.5, 0.5
    k = np.arange(4)
    kinks = np.sort(np.concatenate([np.pi / 6 + 2 * np.pi * k, 5 * np.pi / 6 + 2 * np.pi * k,
                                    7 * np.pi / 6 + 2 * np.pi * k, 11 * np.pi / 6 + 2 * np.pi * k]))

    def piece(a, b):
        s = np.sin(0.5 * (a + b))
        return hi * (b - a) if s > hi else lo * (b - a) if s < lo else np.cos(a) - np.cos(b)

    x, res = integrate(Sine(), Saturation(lo, hi), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)
    inside = kinks[kinks < T[-1]]
    np.testing.assert_allclose(sorted([e.t for e in res.events]), inside, rtol=0, atol=1e-12)
    assert [e.name for e in res.events][:4] == ["b.upper", "b.upper", "b.lower", "b.lower"]


def test_saturated_ramp_is_integrated_exactly():
    # u = t - 1 starts below the lower bound (the restart at t0 sets the mode), then crosses both.
    t = np.linspace(0.0, 3.0, 31)
    def F(s):
        return np.where(s < 0.5, -0.5 * s, np.where(s < 1.5, -0.25 + 0.5 * ((s - 1.0) ** 2 - 0.25),
                                                    -0.25 + 0.5 * (s - 1.5)))
    x, res = integrate(Source(lambda s: s - 1.0), Saturation(-0.5, 0.5), t)
    np.testing.assert_allclose(x[0], F(t), rtol=0, atol=1e-12)
    np.testing.assert_allclose([e.t for e in res.events], [0.5, 1.5], rtol=0, atol=1e-13)


def test_saturation_input_jump_sets_the_mode_by_restart():
    # A step from 0 to 2 at t = 1 jumps over the upper bound without any crossing: the restart at the
    # breakpoint sets the mode, so the integral is 0 before the step and (t - 1) after it.
    t = np.linspace(0.0, 3.0, 31)
    x, _ = integrate(Step(1.0, 0.0, 2.0), Saturation(-1.0, 1.0), t)
    np.testing.assert_allclose(x[0], np.maximum(t - 1.0, 0.0), rtol=0, atol=1e-12)


def test_saturation_sweep_equals_each_variant():
    uppers = np.array([0.3, 0.5, 0.9])
    x, _ = integrate(Sine(), Saturation(-1.0, 0.5), T, params={"b.upper": uppers})
    for j, hi in enumerate(uppers):
        a = np.arcsin(hi)
        kinks = np.sort(np.concatenate([a + 2 * np.pi * np.arange(3), np.pi - a + 2 * np.pi * np.arange(3)]))

        def piece(a_, b_, hi=hi):
            return hi * (b_ - a_) if np.sin(0.5 * (a_ + b_)) > hi else np.cos(a_) - np.cos(b_)

        np.testing.assert_allclose(x[0, :, j], exact_integral(T, kinks, piece), rtol=0, atol=TOL)


def test_dead_zone_is_integrated_exactly():
    lo, hi = -0.5, 1.0
    a_hi, a_lo = np.arcsin(hi / 2), np.arcsin(-lo / 2)
    k = 2 * np.pi * np.arange(3)
    kinks = np.sort(np.concatenate([a_hi + k, np.pi - a_hi + k, np.pi + a_lo + k, 2 * np.pi - a_lo + k]))

    def piece(a, b):
        u = 2 * np.sin(0.5 * (a + b))
        base = 2 * (np.cos(a) - np.cos(b))
        return base - hi * (b - a) if u > hi else base - lo * (b - a) if u < lo else 0.0

    x, _ = integrate(Sine(amplitude=2.0), DeadZone(lo, hi), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)


def rate_limited_step(t, A, y0, rate, td):
    """Step response of the slew-rate limiter from y0 to the constant A, limited at ``rate`` (sign of A - y0)."""
    t1 = (A - y0) / rate - td                    # the ramp ends where (A - y)/td = rate
    return np.where(t < t1, y0 + rate * t, A - rate * td * np.exp(-(t - t1) / td)), t1


@pytest.mark.parametrize(("A", "y0", "rising", "falling", "td"), [
    (1.0, 0.0, 2.0, None, 0.1), (-0.5, 1.0, 2.0, -1.0, 0.1), (3.0, 0.5, 4.0, -0.5, 0.05),
])
def test_rate_limiter_step_response(A, y0, rising, falling, td):
    t = np.linspace(0.0, 2.0, 81)
    rate = rising if A > y0 else (-rising if falling is None else falling)
    want, t1 = rate_limited_step(t, A, y0, rate, td)
    d = Diagram()
    d.add("u", Constant(A))
    d.add("rl", RateLimiter(rising, falling=falling, td=td, initial=y0))
    d.connect("u.y", "rl.u")
    res = simulate(d, (0.0, 2.0), t_eval=t, **OPTIONS)
    assert res.status == "success", res.message
    np.testing.assert_allclose(res.signal("rl.y")[0], want, rtol=0, atol=TOL)
    surface = "rl.rising" if A > y0 else "rl.falling"
    assert [e.name for e in res.events] == [surface]
    np.testing.assert_allclose(res.events[0].t, t1, rtol=0, atol=1e-12)


def test_rate_limiter_tracks_within_limits():
    # A slow input (rate 0.5 < 2): lag only, y = u - td * slope after the transient, never an event.
    t = np.linspace(0.0, 3.0, 31)
    d = Diagram()
    d.add("u", Source(lambda s: 0.5 * s))
    d.add("rl", RateLimiter(2.0, td=0.1))
    d.connect("u.y", "rl.u")
    res = simulate(d, (0.0, 3.0), t_eval=t, **OPTIONS)
    want = 0.5 * (t - 0.1 * (1.0 - np.exp(-t / 0.1)))
    np.testing.assert_allclose(res.signal("rl.y")[0], want, rtol=0, atol=TOL)
    assert res.events == []


def test_relay_thermostat_switching_times():
    # x' = -x + r, with r = 2 while the relay is off and 0 while on; on when x rises to 1.5, off when it falls
    # to 0.5. From x = 0: heating until 2(1 - e^-t) = 1.5 (t = ln 4), then each half period lasts ln 3.
    d = Diagram()
    d.add("plant", StateSpace([[-1.0]], [[1.0]], [[1.0]]))
    d.add("relay", Relay(1.5, 0.5, on_value=0.0, off_value=2.0))
    d.connect("plant.y", "relay.u")
    d.connect("relay.y", "plant.u")
    t = np.linspace(0.0, 8.0, 161)
    # An event time is off by the state's error over the slope there (x' = 0.5 at the first crossing),
    # so the solver runs at rtol 1e-12 for event times good to 1e-10.
    res = simulate(d, (0.0, 8.0), t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    assert res.status == "success", res.message
    want = np.log(4.0) + np.log(3.0) * np.arange(7)
    np.testing.assert_allclose([e.t for e in res.events], want, rtol=0, atol=1e-10)
    assert [e.name for e in res.events] == ["relay.on", "relay.off"] * 3 + ["relay.on"]
    # The state between the events: exponentials toward 2 (heating) or 0.
    edges = np.concatenate([[0.0], want, [np.inf]])
    x = np.empty_like(t)
    for k in range(len(edges) - 1):
        sel = (t >= edges[k]) & (t < edges[k + 1])
        start = 0.0 if k == 0 else (1.5 if k % 2 else 0.5)
        target = 2.0 if k % 2 == 0 else 0.0
        x[sel] = target + (start - target) * np.exp(-(t[sel] - edges[k]))
    np.testing.assert_allclose(res.state("plant")[0], x, rtol=0, atol=TOL)


def test_switch_is_integrated_exactly():
    # y = 1 where cos t >= 0, else t: int_0^t y.
    kinks = np.pi / 2 + np.pi * np.arange(4)

    def piece(a, b):
        return (b - a) if np.cos(0.5 * (a + b)) >= 0 else 0.5 * (b * b - a * a)

    src = {"u0": Constant(1.0), "u1": Sine(phase=np.pi / 2), "u2": Source(lambda s: s)}
    x, res = integrate(src, Switch(0.0), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)
    np.testing.assert_allclose([e.t for e in res.events], kinks[kinks < 10.0], rtol=0, atol=1e-12)


def test_abs_of_an_input_leaving_zero_downward():
    # -sin t starts on the surface (u = 0, mode +1) and leaves it downward: the tie must not stick.
    kinks = np.pi * np.arange(1, 4)
    x, _ = integrate(Source(lambda s: -np.sin(s)), Abs(), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, lambda a, b: abs(np.cos(a) - np.cos(b))),
                               rtol=0, atol=TOL)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_sign_of_an_input_leaving_zero(sign):
    kinks = np.pi * np.arange(1, 4)

    def piece(a, b):
        return (b - a) * np.sign(sign * np.sin(0.5 * (a + b)))

    x, _ = integrate(Source(lambda s: sign * np.sin(s)), Sign(), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)


def test_sign_of_zero_is_zero():
    x, res = integrate(Constant(0.0), Sign(), T)
    np.testing.assert_array_equal(x[0], 0.0)
    assert res.events == []


@pytest.mark.parametrize("kind", ["max", "min"])
def test_min_max_envelope_is_integrated_exactly(kind):
    # max(sin t, cos t) and min: the inputs cross at pi/4 + k pi.
    kinks = np.pi / 4 + np.pi * np.arange(4)
    pick = max if kind == "max" else min

    def piece(a, b):
        m = 0.5 * (a + b)
        if pick(np.sin(m), np.cos(m)) == np.sin(m):
            return np.cos(a) - np.cos(b)
        return np.sin(b) - np.sin(a)

    src = {"u0": Sine(), "u1": Sine(phase=np.pi / 2)}
    x, res = integrate(src, MinMax(kind, 2), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)
    np.testing.assert_allclose([e.t for e in res.events], kinks[kinks < 10.0], rtol=0, atol=1e-12)


def test_max_with_zero_from_a_tie():
    # max(sin t, 0) (a half-wave rectifier) starts on a tie: both inputs 0 at t = 0.
    kinks = np.pi * np.arange(1, 4)

    def piece(a, b):
        return np.cos(a) - np.cos(b) if np.sin(0.5 * (a + b)) > 0 else 0.0

    x, _ = integrate({"u0": Constant(0.0), "u1": Sine()}, MinMax("max", 2), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)


def test_quantizer_staircase_integral():
    # u = 0.8 t, step 0.5: the level k holds on [(k - 1/2) step, (k + 1/2) step) / 0.8.
    step, slope = 0.5, 0.8
    t = np.linspace(0.0, 4.0, 41)
    kinks = (np.arange(8) + 0.5) * step / slope

    def piece(a, b):
        return step * np.round(slope * 0.5 * (a + b) / step) * (b - a)

    x, res = integrate(Source(lambda s: slope * s), Quantizer(step), t)
    np.testing.assert_allclose(x[0], exact_integral(t, kinks, piece), rtol=0, atol=1e-12)
    np.testing.assert_allclose([e.t for e in res.events], kinks[kinks < 4.0], rtol=0, atol=1e-12)
    assert {e.name for e in res.events} == {"b.up"}


def test_quantizer_of_a_sine_goes_up_and_down():
    step = 0.25
    # Thresholds (k + 1/2) step crossed by sin t, in time order.
    a = np.arcsin((np.arange(-4, 4) + 0.5) * step)
    kinks = np.sort(np.concatenate([a + 2 * np.pi * n for n in range(2)] + [np.pi - a + 2 * np.pi * n for n in range(2)]))
    kinks = kinks[kinks > 0]

    def piece(a_, b_):
        return step * np.round(np.sin(0.5 * (a_ + b_)) / step) * (b_ - a_)

    x, res = integrate(Sine(), Quantizer(step), T)
    np.testing.assert_allclose(x[0], exact_integral(T, kinks, piece), rtol=0, atol=TOL)
    assert {e.name for e in res.events} == {"b.up", "b.down"}
