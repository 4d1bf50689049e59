"""Tests of blocks.pid: the continuous PID controller (filtered derivative, limits, back-calculation).

The block's functions called directly, then loops with a first-order plant
against hand-written scipy integrations: a plain right-hand side without
limits, and one split at the saturation times (and at a set-point jump)
with limits.
"""

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from blockflow import Diagram, ParameterError, simulate
from blockflow.testing import check_block, eval_deriv, eval_output
from blocks import Constant, StateSpace, Step, Sum
from blocks.nonlinear import TINY
from blocks.pid import PID


def call(block, method, x, u, params=None, event=None):
    p = block.param_values()
    p.update({k: np.asarray(v, dtype=float) for k, v in (params or {}).items()})
    x, u = np.asarray(x, dtype=float), {"u": np.atleast_1d(np.asarray(u, dtype=float))}
    fn = getattr(block, method)
    return fn(0.0, x, u, p, event) if method == "on_event" else fn(0.0, x, u, p)


# =====================================================================================
# The block's functions
# =====================================================================================
class TestDeclarations:
    @pytest.mark.parametrize(("kwargs", "states", "params", "events"), [
        ({}, [], ["kp"], []),
        ({"ki": 1.0}, [("i", False)], ["kp", "ki"], []),
        ({"kd": 0.5}, [("d", False)], ["kp", "kd", "tf"], []),
        ({"ki": 1.0, "kd": 0.5}, [("i", False), ("d", False)], ["kp", "ki", "kd", "tf"], []),
        ({"ki": 1.0, "limits": (-1.0, 1.0)}, [("i", False), ("m", True)], ["kp", "ki", "lower", "upper"],
         ["upper", "lower"]),
        ({"ki": 1.0, "kd": 0.5, "limits": (-1.0, 1.0), "kb": 2.0}, [("i", False), ("d", False), ("m", True)],
         ["kp", "ki", "kd", "tf", "lower", "upper", "kb"], ["upper", "lower"]),
        ({"limits": (0.0, 1.0)}, [("m", True)], ["kp", "lower", "upper"], ["upper", "lower"]),
    ])
    def test_ports_states_params(self, kwargs, states, params, events):
        b = PID(2.0, **kwargs)
        assert list(b.inputs) == ["u"] and b.inputs["u"].width == 1
        assert list(b.outputs) == ["y"] and b.outputs["y"].depends_on == ("u",)
        assert [(s.name, s.discrete) for s in b.states.values()] == states
        assert np.all(b.x0 == 0.0)
        assert list(b.params) == params
        assert {n: e.direction for n, e in b.events.items()} == dict.fromkeys(events, 0)

    def test_describe(self):
        assert PID(2.0).describe() == "kp=2"
        assert PID(2.0, 1.0, 0.5, 0.02, limits=(-1, 1), kb=3.0).describe() == \
            "kp=2, ki=1, kd=0.5, tf=0.02, limits [-1, 1], kb=3"

    @pytest.mark.parametrize(("args", "kwargs", "match"), [
        ((np.nan,), {}, r"PID parameter 'kp'.*finite"),
        (([1.0, 2.0],), {}, r"PID parameter 'kp'.*scalar"),
        ((1.0,), {"ki": "a"}, r"PID parameter 'ki'"),
        ((1.0,), {"kd": 1.0, "tf": 0.0}, r"PID parameter 'tf': got 0, expected a value > 0"),
        ((1.0,), {"tf": -1.0}, r"PID parameter 'tf'"),
        ((1.0,), {"limits": (1.0, 1.0)}, r"PID: got lower=1 and upper=1, expected lower < upper \(limits=\(lower, upper\)\)"),
        ((1.0,), {"limits": (2.0, 1.0)}, r"lower < upper"),
        ((1.0,), {"limits": 1.0}, r"PID parameter 'limits'.*a pair"),
        ((1.0,), {"limits": (0.0, 1.0, 2.0)}, r"PID parameter 'limits'.*a pair"),
        ((1.0,), {"limits": (0.0, np.inf)}, r"PID parameter 'limits'.*finite"),
        ((1.0, 1.0), {"limits": (-1, 1), "kb": -1.0}, r"PID parameter 'kb': got -1, expected a value >= 0"),
        ((1.0, 1.0), {"kb": 1.0}, r"PID parameter 'kb': back-calculation needs output limits"),
        ((1.0,), {"limits": (-1, 1), "kb": 1.0}, r"needs output limits and an integral term"),
        ((0.0, 1.0), {"limits": (-1, 1)}, r"PID: got kp=0, expected kp != 0: the default kb.*undefined for kp = 0; give kb"),
    ])
    def test_rejects_bad_params(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=match):
            PID(*args, **kwargs)

    def test_integral_controller_with_limits_and_kb(self):
        b = PID(0.0, 1.0, limits=(-1, 1), kb=2.0)
        assert list(b.params) == ["kp", "ki", "lower", "upper", "kb"]


class TestEquations:
    def test_output_and_deriv(self):
        kp, ki, kd, tf = 2.0, 3.0, 0.5, 0.1
        b = PID(kp, ki, kd, tf)
        integ, z, e = 0.7, -0.2, 1.3
        v = kp * e + integ + kd * (e - z) / tf
        np.testing.assert_allclose(eval_output(b, x=[integ, z], u=e)["y"], [v], rtol=1e-15)
        np.testing.assert_allclose(eval_deriv(b, x=[integ, z], u=e), [ki * e, (e - z) / tf], rtol=1e-15)
        np.testing.assert_allclose(eval_output(PID(kp), u=e)["y"], [kp * e])

    def test_transfer_function_matches_control(self):
        # Without limits the block is linear, kp + ki/s + kd s/(tf s + 1): its matrices read off output
        # and deriv at unit states and input (exact: each entry is one product or quotient).
        kp, ki, kd, tf = 2.0, 3.0, 0.5, 0.1
        b = PID(kp, ki, kd, tf)
        eye = np.eye(2)
        A = np.column_stack([eval_deriv(b, x=eye[i], u=0.0) for i in range(2)])
        C = np.column_stack([eval_output(b, x=eye[i], u=0.0)["y"] for i in range(2)])
        B, D = eval_deriv(b, x=[0.0, 0.0], u=1.0)[:, None], eval_output(b, x=[0.0, 0.0], u=1.0)["y"][:, None]
        got = ct.ss2tf(ct.ss(A, B, C, D))
        s = ct.tf("s")
        want = kp + ki / s + kd * s / (tf * s + 1)
        w = np.logspace(-2, 3, 30)
        np.testing.assert_allclose(got(1j * w), want(1j * w), rtol=1e-12)

    def test_output_by_mode(self):
        b = PID(2.0, 1.0, limits=(-1.0, 1.5))
        for m, want in ((1, 1.5), (-1, -1.0), (0, 2.0 * 3.0 + 0.25)):
            np.testing.assert_array_equal(eval_output(b, x=[0.25, m], u=3.0)["y"], [want])

    def test_anti_windup(self):
        kp, ki, kd, tf = 2.0, 3.0, 0.5, 0.1
        lo, hi = -1.0, 1.5
        integ, z, e = 0.4, 0.1, 2.0
        v = kp * e + integ + kd * (e - z) / tf
        kb_default = np.sqrt(ki / kd)                              # 1/Tt, Tt = sqrt(Ti Td) = sqrt(kd/ki)
        b = PID(kp, ki, kd, tf, limits=(lo, hi))
        np.testing.assert_allclose(call(b, "deriv", [integ, z, 1], e), [ki * e + kb_default * (hi - v), (e - z) / tf])
        np.testing.assert_allclose(call(b, "deriv", [integ, z, -1], e), [ki * e + kb_default * (lo - v), (e - z) / tf])
        # Mode 0 (not yet switched, v beyond the limit): no back-calculation.
        np.testing.assert_allclose(call(b, "deriv", [integ, z, 0], e), [ki * e, (e - z) / tf])
        given = PID(kp, ki, kd, tf, limits=(lo, hi), kb=0.7)
        np.testing.assert_allclose(call(given, "deriv", [integ, z, 1], e)[0], ki * e + 0.7 * (hi - v))
        # Without a derivative term Tt = Ti = kp/ki, and the default follows a sweep of the gains.
        pi = PID(kp, ki, limits=(lo, hi))
        np.testing.assert_allclose(call(pi, "deriv", [integ, 1], e), [ki * e + ki / kp * (hi - (kp * e + integ))])
        np.testing.assert_allclose(call(pi, "deriv", [integ, 1], e, params={"kp": -4.0})[0],
                                   ki * e + ki / 4.0 * (hi - (-4.0 * e + integ)))

    def test_guards_events_restart(self):
        b = PID(2.0, 1.0, limits=(-1.0, 1.5))
        g = call(b, "guards", [0.25, 0], 0.5)                      # v = 1.25
        np.testing.assert_allclose([g["upper"], g["lower"]], [-0.25, 2.25])
        assert call(b, "guards", [0.5, 1], 0.5)["upper"] == TINY    # v = 1.5 on the surface, mode +1
        assert call(b, "guards", [0.5, 0], 0.5)["upper"] == -TINY
        np.testing.assert_array_equal(call(b, "on_event", [0.5, 0], 0.51, event="upper"), [0.5, 1])
        np.testing.assert_array_equal(call(b, "on_event", [0.5, 1], 0.49, event="upper"), [0.5, 0])
        np.testing.assert_array_equal(call(b, "on_event", [0.0, 0], -0.51, event="lower"), [0.0, -1])
        np.testing.assert_array_equal(call(b, "on_event", [0.5, 0], 0.5, event="upper"), [0.5, 1])   # exact tie
        for x, u, want in (([0.0, 0], 1.0, 1), ([0.0, 1], 0.0, 0), ([0.0, 0], -1.0, -1), ([0.5, 1], 0.5, 1),
                           ([0.5, 0], 0.5, 0), ([0.5, -1], 0.5, 0)):
            np.testing.assert_array_equal(call(b, "on_restart", x, u), [x[0], want])
        assert np.array_equal(call(PID(1.0, 1.0), "on_restart", [0.3], 2.0), [0.3])

    def test_batch(self, check_batch, rng):
        check_batch(PID(2.0, 1.0, 0.5), 0.0, rng.normal(size=(2, 5)), u=rng.normal(size=(1, 5)))
        b = PID(2.0, 1.0, 0.5, limits=(-1.0, 1.0))
        X = np.vstack([rng.normal(size=(2, 6)), rng.choice([-1.0, 0.0, 1.0], size=(1, 6))])
        U = {"u": rng.normal(size=(1, 6))}
        p = b.param_values()
        p["kp"] = np.linspace(0.5, 3.0, 6)
        y, g = b.output(0.0, X, U, p)["y"], b.guards(0.0, X, U, p)
        dx, r = b.deriv(0.0, X, U, p), b.on_restart(0.0, X, U, p)
        assert y.shape == (1, 6) and dx.shape == (2, 6) and r.shape == (3, 6) and g["upper"].shape == (6,)
        for j in range(6):
            pj = {**p, "kp": p["kp"][j]}
            xj, uj = X[:, j], {"u": U["u"][:, j]}
            np.testing.assert_array_equal(y[:, j], b.output(0.0, xj, uj, pj)["y"])
            np.testing.assert_array_equal(dx[:, j], b.deriv(0.0, xj, uj, pj))
            np.testing.assert_array_equal(r[:, j], b.on_restart(0.0, xj, uj, pj))
            for name in ("upper", "lower"):
                np.testing.assert_array_equal(g[name][j], b.guards(0.0, xj, uj, pj)[name])
                np.testing.assert_array_equal(b.on_event(0.0, X, U, p, name)[:, j], b.on_event(0.0, xj, uj, pj, name))

    @pytest.mark.parametrize("block", [
        PID(2.0), PID(2.0, 1.0), PID(2.0, 1.0, 0.5), PID(2.0, 1.0, 0.5, limits=(-1.0, 1.0)),
        PID(1.0, 2.0, limits=(-0.5, 0.5), kb=1.0), PID(3.0, kd=0.2, limits=(-2.0, 2.0)),
    ], ids=repr)
    def test_contract(self, block):
        discrete = {"m": (-1, 0, 1)} if "m" in block.states else None
        check_block(block, discrete=discrete)


# =====================================================================================
# Loops with a first-order plant against hand-written scipy integrations
# =====================================================================================
def loop(pid, t, setpoint=None):
    """r -> (r - x) -> pid -> plant x' = -x + y; ``setpoint`` (time, after) steps r from 1."""
    d = Diagram()
    d.add("r", Constant(1.0) if setpoint is None else Step(setpoint[0], 1.0, setpoint[1]))
    d.add("err", Sum("+-"))
    d.add("pid", pid)
    d.add("plant", StateSpace([[-1.0]], [[1.0]], [[1.0]]))
    for a, b in [("r.y", "err.u0"), ("err.y", "pid.u"), ("pid.y", "plant.u"), ("plant.y", "err.u1")]:
        d.connect(a, b)
    res = simulate(d, (0.0, float(t[-1])), t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    assert res.status == "success", res.message
    return res


REF = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-14}


def test_pid_loop_without_limits_matches_scipy():
    kp, ki, kd, tf = 2.0, 1.5, 0.3, 0.05
    t = np.linspace(0.0, 8.0, 161)

    def rhs(_, s):                                   # s = [I, z, x], e = 1 - x
        integ, z, x = s
        e = 1.0 - x
        return [ki * e, (e - z) / tf, -x + kp * e + integ + kd * (e - z) / tf]

    # The loop is linear: its exact solution (matrix exponential) is the reference. At rtol 1e-12
    # DOP853's global error is 2e-11 to 1.3e-10 here (scipy's hand-written rhs: 6e-11), at the
    # level of the comparison, so both runs use rtol 1e-13; the scipy run must agree too.
    a = np.array([[0.0, 0.0, -ki], [0.0, -1 / tf, -1 / tf], [1.0, -kd / tf, -1.0 - kp - kd / tf]])
    b = np.array([ki, 1 / tf, kp + kd / tf])
    rest = -np.linalg.solve(a, b)
    exact = np.array([rest - expm(a * tt) @ rest for tt in t]).T
    tight = {"method": "DOP853", "rtol": 1e-13, "atol": 1e-15}
    ref = solve_ivp(rhs, (0.0, 8.0), [0.0, 0.0, 0.0], t_eval=t, **tight).y
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("err", Sum("+-"))
    d.add("pid", PID(kp, ki, kd, tf))
    d.add("plant", StateSpace([[-1.0]], [[1.0]], [[1.0]]))
    for u, v in [("r.y", "err.u0"), ("err.y", "pid.u"), ("pid.y", "plant.u"), ("plant.y", "err.u1")]:
        d.connect(u, v)
    res = simulate(d, (0.0, 8.0), t_eval=t, **tight)
    assert res.status == "success", res.message
    for got, want, scipy_run in ((res.state("pid.i")[0], exact[0], ref[0]), (res.state("pid.d")[0], exact[1], ref[1]),
                                 (res.state("plant")[0], exact[2], ref[2])):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
        np.testing.assert_allclose(scipy_run, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
    e = 1.0 - ref[2]
    y = kp * e + ref[0] + kd * (e - ref[1]) / tf
    np.testing.assert_allclose(res.signal("pid.y")[0], y, rtol=1e-10, atol=1e-10 * (1 + kd / tf) * np.abs(y).max())


def limited_reference(kp, ki, kd, tf, lo, hi, kb, t_eval, setpoint=(np.inf, 1.0)):
    """The loop with limits, integrated by scipy one mode at a time: each piece ends at a saturation
    event (located by solve_ivp) or at the set-point jump, where the mode is set from v."""
    def v_of(s, r):
        integ, z, x = s
        e = r - x
        return kp * e + integ + kd * (e - z) / tf

    def f(mode, r):
        def rhs(_, s):
            integ, z, x = s
            e, v = r - x, v_of(s, r)
            y = hi if mode > 0 else lo if mode < 0 else v
            return [ki * e + kb * (y - v), (e - z) / tf, -x + y]
        return rhs

    def crossing(bound, direction, r):
        def g(_, s):
            return v_of(s, r) - bound
        g.terminal, g.direction = True, direction
        return g

    def restart_mode(mode, v):
        return 1 if v > hi else -1 if v < lo else 0 if lo < v < hi else mode

    T1 = float(t_eval[-1])
    s, t, mode, r = np.zeros(3), 0.0, 0, 1.0
    mode = restart_mode(mode, v_of(s, r))
    out, switches = np.full((3, t_eval.size), np.nan), []
    while True:
        stop = setpoint[0] if t < setpoint[0] < T1 else T1
        crossings = {0: [(hi, 1, 1), (lo, -1, -1)], 1: [(hi, -1, 0)], -1: [(lo, 1, 0)]}[mode]
        sol = solve_ivp(f(mode, r), (t, stop), s, dense_output=True,
                        events=[crossing(b, d, r) for b, d, _ in crossings], **REF)
        hit = [k for k, te in enumerate(sol.t_events) if te.size]
        t_end = sol.t_events[hit[0]][0] if hit else stop
        sel = (t_eval >= t) & (t_eval <= t_end)
        out[:, sel] = sol.sol(t_eval[sel])
        s, t = (sol.y_events[hit[0]][0] if hit else sol.y[:, -1]), t_end
        if hit:
            mode = crossings[hit[0]][2]
            switches.append((t, mode))
        elif t >= T1:
            return out, switches
        else:                                        # the set-point jump: modes from v, continuous states kept
            r = setpoint[1]
            mode = restart_mode(mode, v_of(s, r))


@pytest.mark.parametrize("kb", [None, 0.0, 1.0])
def test_pid_loop_with_limits_matches_split_scipy(kb):
    kp, ki, kd, tf, lo, hi = 3.0, 4.0, 0.2, 0.05, -1.2, 1.2
    t = np.linspace(0.0, 10.0, 201)
    gain = np.sqrt(ki / kd) if kb is None else kb
    ref, switches = limited_reference(kp, ki, kd, tf, lo, hi, gain, t)
    res = loop(PID(kp, ki, kd, tf, limits=(lo, hi), kb=kb), t)
    np.testing.assert_allclose(res.state("plant")[0], ref[2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.state("pid.i")[0], ref[0], rtol=0, atol=1e-9)
    assert switches and len(res.events) == len(switches)
    np.testing.assert_allclose([e.t for e in res.events], [s[0] for s in switches], rtol=0, atol=1e-9)
    assert np.all(res.signal("pid.y")[0] <= hi) and np.all(res.signal("pid.y")[0] >= lo)


def jump_run():
    """r steps from 1 to -0.5 at t = 5: v jumps below the lower limit, and the restart there sets the mode."""
    kp, ki, kd, tf, lo, hi = 3.0, 4.0, 0.2, 0.05, -1.2, 1.2
    t = np.linspace(0.0, 10.0, 201)
    ref, switches = limited_reference(kp, ki, kd, tf, lo, hi, np.sqrt(ki / kd), t, setpoint=(5.0, -0.5))
    res = loop(PID(kp, ki, kd, tf, limits=(lo, hi)), t, setpoint=(5.0, -0.5))
    return t, ref, switches, res


def test_pid_limits_with_a_set_point_jump():
    t, ref, _, res = jump_run()
    np.testing.assert_allclose(res.state("plant")[0], ref[2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.state("pid.i")[0], ref[0], rtol=0, atol=1e-9)
    y = res.signal("pid.y")[0]
    assert np.all(y[(t >= 5.0) & (t < 5.2)] == -1.2)             # saturated low from the jump on


def test_pid_set_point_jump_is_no_event():
    # The mode changes at the jump by the restart (no crossing); the events are the two crossings only.
    _, _, switches, res = jump_run()
    assert [e.name for e in res.events] == ["pid.upper", "pid.lower"]
    np.testing.assert_allclose([e.t for e in res.events], [s[0] for s in switches], rtol=0, atol=1e-9)


def test_back_calculation_reduces_the_overshoot():
    kp, ki, kd, tf, lo, hi = 3.0, 4.0, 0.2, 0.05, -1.2, 1.2
    t = np.linspace(0.0, 10.0, 1001)
    wound = loop(PID(kp, ki, kd, tf, limits=(lo, hi), kb=0.0), t).state("plant")[0]
    tracked = loop(PID(kp, ki, kd, tf, limits=(lo, hi)), t).state("plant")[0]
    free = loop(PID(kp, ki, kd, tf), t).signal("pid.y")[0]
    assert wound.max() - 1.0 > 0.15                              # integrator windup: a large overshoot
    assert tracked.max() - 1.0 < 0.2 * (wound.max() - 1.0)       # back-calculation removes most of it
    assert abs(tracked[-1] - 1.0) < 1e-3 and abs(wound[-1] - 1.0) < 1e-2
    assert free.max() > 2 * hi                                   # the limits matter: the free controller exceeds them
