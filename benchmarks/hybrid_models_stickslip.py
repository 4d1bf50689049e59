"""pathsim's stick-slip with events as a model: in blockflow, in pathsim, and its exact reference.

pathsim ``examples/examples_event/example_stickslip_event.py``: a box of
mass m = 20 on a spring (k = 70) and damper (d = 10), on a belt moving at
v_b = 2 sin(2π t/50), Coulomb friction F_c = μ m g (μ = 1.5), 100 s, two
modes switched by ``ZeroCrossing`` events:

* **stick**: the box moves with the belt, ``x' = v_b``; it breaks loose when
  the spring and damper force ``f = -k x - d v_b`` reaches the friction,
  ``F_c - |f|`` falling through 0 (the example's guard: the belt's
  acceleration ``m v_b'``, at most 5 N against F_c = 294 N, is not in it);
* **slip**: ``m v' = f + F_c sign(v_b - v)`` with ``f = -k x - d v``; the
  box sticks again when ``v - v_b`` crosses 0.

blockflow: the belt is a ``Sine``, the spring and damper ``Gain`` and
``Sum`` blocks, the position an ``Integrator``; the box's velocity and its
mode are a small custom block, ``BeltFriction`` (the library has no
stick-slip friction yet). Its friction direction is a mode too (set when
the box breaks loose, from the sign of ``f``), so a step never integrates
across the sign's jump.

Reference: exact. Each stick phase is ``x(t) = x_s + ∫ v_b`` in closed
form; each slip phase a damped oscillator about ``F_c s / k`` in closed
form; the switching times are the roots of the guards, found by a fine scan
and ``brentq`` to 1e-15. Error: the largest |x| difference at every time
the run recorded (its steps), with the switching times' largest difference
reported beside it.

pathsim's runs are the example's blocks, connections and events, started
stuck (the example starts with every block on and both guards fire within
its first microseconds, leaving it stuck: the same run without those two
events). With ``RKDP54`` instead of the example's ``RKBS32`` (lte rel 1e-6,
abs 1e-8, event tolerance 1e-6 or 1e-4) pathsim's box sticks again at once
each time it breaks loose (switches at 5.77828 and 5.77828, 43.936 and
43.936, ...; error 28): its ``v - v_b`` guard starts at zero there. The
tighter pathsim row therefore keeps ``RKBS32``.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings

import numpy as np

import blockflow
from blockflow import Block

SE_M, SE_K, SE_D, SE_MU, SE_G, SE_V, SE_T = 20.0, 70.0, 10.0, 1.5, 9.81, 2.0, 50.0
SE_FC = SE_MU * SE_M * SE_G
SE_END = 2 * SE_T
_W = 2 * math.pi / SE_T


class BeltFriction(Block):
    """A box's velocity on a moving belt with Coulomb friction: stick and slip modes switched by events.

    Ports
    -----
    vb : input, width 1: the belt's velocity
    f : input, width 1: the other forces on the box (spring, damper)
    v : output, width 1, ``depends_on=("vb",)``: the box's velocity (``vb`` while stuck)

    States
    ------
    v : continuous, 1 element: the velocity while slipping, initial ``v0``
    m : discrete, 1 element: 0 stuck, +1 slipping with the belt faster (friction forward), -1 slipping
        with the box faster; initial 0

    Parameters
    ----------
    mass : the box's mass, > 0
    f_c : the friction force while slipping and the largest while stuck, > 0

    Notes
    -----
    Events: ``slip`` (direction -1, guard ``f_c - |f|`` while stuck, +1 while
    slipping): the mode becomes ``-sign(f)``, the velocity state ``vb``;
    ``stick`` (direction -1, guard ``m (vb - v)`` while slipping, +1 while
    stuck): the mode becomes 0. As in pathsim's example, the force needed to
    keep the box stuck is taken as ``|f|`` (the belt's acceleration is not in it).
    """

    def __init__(self, mass: float, f_c: float, v0: float = 0.0) -> None:
        super().__init__()
        self.add_input("vb", 1)
        self.add_input("f", 1)
        self.add_output("v", 1, depends_on=("vb",))
        self.add_state("v", 1, initial=v0)
        self.add_discrete_state("m", 1, initial=0.0)
        self.add_param("mass", mass, positive=True)
        self.add_param("f_c", f_c, positive=True)
        self.add_event("slip", direction=-1)
        self.add_event("stick", direction=-1)

    def output(self, t, x, u, p):
        return {"v": np.where(x[1:2] == 0.0, u["vb"], x[0:1])}

    def deriv(self, t, x, u, p):
        # stuck: the state waits (it is set to vb when the box breaks loose)
        return np.where(x[1:2] == 0.0, 0.0 * x[0:1], (u["f"] + p["f_c"] * x[1:2]) / p["mass"])

    def guards(self, t, x, u, p):
        m, vb, f = x[1], u["vb"][0], u["f"][0]
        stuck = m == 0.0
        return {"slip": np.where(stuck, p["f_c"] - np.abs(f), 1.0 + 0.0 * m),
                "stick": np.where(stuck, 1.0 + 0.0 * m, m * (vb - x[0]))}

    def on_event(self, t, x, u, p, name):
        vb, f = u["vb"][0], u["f"][0]
        if name == "slip":
            return np.stack([vb + 0.0 * x[0], -np.sign(f) + 0.0 * x[1]])
        return np.stack([x[0], 0.0 * x[1]])

    def describe(self) -> str:
        return "stick-slip Coulomb friction on a belt (v = vb stuck; m v' = f + f_c sign(vb - v) slipping)"


def stickslip_event_blockflow() -> blockflow.Diagram:
    """The example as a diagram: ``Sine`` belt, ``BeltFriction``, an ``Integrator`` for x, spring and damper
    as ``Gain`` into a ``Sum``."""
    from blocks import Gain, Integrator, Sine, Sum

    d = blockflow.Diagram()
    d.add("belt", Sine(SE_V, _W))
    d.add("box", BeltFriction(SE_M, SE_FC))
    d.add("position", Integrator())
    d.add("spring", Gain(-SE_K))
    d.add("damper", Gain(-SE_D))
    d.add("force", Sum("++"))
    for src, dst in [("belt.y", "box.vb"), ("box.v", "position.u"), ("position.y", "spring.u"),
                     ("box.v", "damper.u"), ("spring.y", "force.u0"), ("damper.y", "force.u1"),
                     ("force.y", "box.f")]:
        d.connect(src, dst)
    return d


# -- the exact reference ----------------------------------------------------------------------------


def _belt(t):
    return SE_V * np.sin(_W * t)


def _stuck(ts: float, xs: float):
    """x(t) stuck from (ts, xs): xs + ∫ v_b."""
    return lambda t: xs + SE_V / _W * (math.cos(_W * ts) - np.cos(_W * t))


def _slipping(ts: float, xs: float, vs: float, s: float):
    """(x(t), v(t)) slipping from (ts, xs, vs) with friction F_c s: a damped oscillator about F_c s / k."""
    gamma = SE_D / (2 * SE_M)
    wd = math.sqrt(SE_K / SE_M - gamma ** 2)
    c1 = xs - SE_FC * s / SE_K
    c2 = (vs + gamma * c1) / wd

    def state(t):
        tau = t - ts
        e, c, n = np.exp(-gamma * tau), np.cos(wd * tau), np.sin(wd * tau)
        return (SE_FC * s / SE_K + e * (c1 * c + c2 * n),
                e * ((wd * c2 - gamma * c1) * c + (-gamma * c2 - wd * c1) * n))

    return state


def _first_root(g, t0: float, t1: float, step: float = 1e-3) -> float | None:
    """The first root of g in (t0, t1]: a scan at ``step`` (g positive at its start), then brentq."""
    from scipy.optimize import brentq

    grid = np.append(np.arange(t0 + step, t1, step), t1)
    values = g(grid)
    below = np.flatnonzero(values <= 0.0)
    if below.size == 0:
        return None
    k = below[0]
    a = grid[k - 1] if k else t0 + 1e-12
    return float(brentq(g, a, grid[k], xtol=1e-15, rtol=4 * np.finfo(float).eps))


def stickslip_event_reference():
    """The exact run: (switching times, x as a function of t)."""
    t, x, pieces, switches = 0.0, 0.0, [], []
    while t < SE_END:
        pos = _stuck(t, x)
        end = _first_root(lambda s, p=pos: SE_FC - np.abs(SE_K * p(s) + SE_D * _belt(s)), t, SE_END)
        pieces.append((t, pos))
        if end is None:
            break
        t, x = end, float(pos(end))
        switches.append(t)
        s = -math.copysign(1.0, -SE_K * x - SE_D * float(_belt(t)))
        state = _slipping(t, x, float(_belt(t)), s)
        end = _first_root(lambda q, f=state, s=s: s * (_belt(q) - f(q)[1]), t, SE_END)
        pieces.append((t, lambda q, f=state: f(q)[0]))
        if end is None:
            break
        t, x = end, float(state(end)[0])
        switches.append(t)
    starts = np.array([a for a, _ in pieces])

    def position(times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        k = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(pieces) - 1)
        out = np.empty_like(times)
        for j in np.unique(k):
            out[k == j] = pieces[j][1](times[k == j])
        return out

    return np.array(switches), position


def _error(t, x, switches_run, reference) -> tuple[float, str]:
    switches, position = reference
    keep = t <= SE_END
    err = float(np.max(np.abs(x[keep] - position(t[keep]))))
    n = min(switches.size, switches_run.size)
    dt = float(np.max(np.abs(switches_run[:n] - switches[:n]))) if n else math.inf
    count = f"{switches_run.size} switches" + ("" if switches_run.size == switches.size else
                                               f", exact {switches.size}")
    return err, f"{count}, switching times to {dt:.2g}"


def stickslip_event_error_blockflow(res, reference) -> tuple[float, str]:
    switches = np.array([e.t for e in res.events])
    err, info = _error(res.t, res.signal("position.y")[0], switches, reference)
    return err, f"{res.status}, {info}"


def stickslip_event_pathsim(settings: dict, reference) -> tuple[float, str]:
    """pathsim's example (its blocks, connections and events), x read from its ``Scope``; ``settings``:
    Solver name, Simulation keyword arguments, the events' tolerance (the example's 1e-3 by default)."""
    from pathsim import Connection, Simulation
    from pathsim import solvers as ps_solvers
    from pathsim.blocks import Adder, Amplifier, Function, Integrator, Scope, Source, Switch
    from pathsim.events import ZeroCrossing

    src, vel, pos = Source(lambda t: SE_V * np.sin(_W * t)), Integrator(0.0), Integrator(0.0)
    damp, spring, accel = Amplifier(-SE_D), Amplifier(-SE_K), Amplifier(1 / SE_M)
    coulomb, total, switch = Function(lambda v, vb: SE_FC * np.sign(vb - v)), Adder(), Switch(0)
    sco = Scope()
    connections = [
        Connection(vel, switch[1], coulomb[0]), Connection(src, switch[0], coulomb[1], sco[0]),
        Connection(switch, pos, damp, sco[1]), Connection(pos, spring, sco[2]), Connection(damp, total[0]),
        Connection(spring, total[1]), Connection(coulomb, total[2]), Connection(total, accel),
        Connection(accel, vel)]

    def to_stick(t):
        switch.select(0)
        vel.off()
        coulomb.off()
        stick.off()
        slip.on()

    def to_slip(t):
        switch.select(1)
        vel.on()
        coulomb.on()
        _, v_box, _ = switch()
        vel.engine.set(v_box)
        stick.on()
        slip.off()

    tol = settings.get("event_tolerance", 1e-3)
    stick = ZeroCrossing(func_evt=lambda t: switch()[1] - src()[1], func_act=to_stick, tolerance=tol)
    slip = ZeroCrossing(func_evt=lambda t: SE_FC - abs(total()[1]), func_act=to_slip, tolerance=tol)
    # the example starts with every block and event on, and both guards fire within the first
    # microseconds, leaving it stuck: it starts stuck here (the same run without those two events)
    to_stick(0.0)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        sim = Simulation([src, vel, pos, damp, spring, accel, coulomb, total, switch, sco], connections,
                         [stick, slip], log=False, Solver=getattr(ps_solvers, settings["solver"]),
                         **settings.get("sim", {}))
        sim.run(SE_END)
    t, data = sco.read()
    times = np.sort(np.array([*stick, *slip], dtype=float))
    return _error(np.asarray(t), np.asarray(data)[2], times, reference)
