"""pathsim's hybrid examples as models: in blockflow (library blocks), in pathsim, and their references.

bdsim's are in ``hybrid_models_bdsim.py``, the stick-slip with events in ``hybrid_models_stickslip.py``.

Each model is pathsim's own example (``pathsim/examples``),
rebuilt in blockflow from library blocks, with the same equations:

* **thermostat** (pathsim ``examples_event/example_thermostat.py``):
  ``x' = -a x + a T + H q``, heater ``q`` off when x rises through 25, on
  when it falls through 23, x(0) = 15, heater on, 30 s. Reference: the exact
  switching times (piecewise exponentials). Error: the largest switching-time
  difference (and a different number of switches is reported).
* **DC motor with an anti-windup PID** (pathsim ``example_dcmotor.py``):
  ``L i' = V - R i - K_e ω``, ``J ω' = K_t i - B ω + T_load``, set point
  50/100/75/50 rad/s stepping at 5, 15, 25 s, load steps at 10, 12, 20 s,
  pathsim's ``AntiWindupPID(8, 15, 0.2, f_max=100, Ks=10, limits=±24)``
  into ``Clip(±24)``. pathsim's PID is ``y = Kp u + Kd f (u - x1) + Ki x2``,
  ``x1' = f (u - x1)``, ``x2' = u - Ks (y - clip(y))``: blockflow's ``PID``
  with ``tf = 1/f`` and back-calculation ``kb = Ki Ks`` is the same system.
  Reference: the same equations by hand under ``solve_ivp(DOP853)`` at
  rtol = atol = 1e-12, the span cut at every step of the sources, dense.
  Error: the largest |ω| difference at every time the run recorded (its
  steps: no interpolation enters).
* **ABS braking** (pathsim ``example_abs_braking.py``): wheel and car
  integrators, Pacejka friction, the slip clipped to [0, 1], a bang-bang
  brake (released at slip 0.17, applied at 0.13), the example's 5 s (1,574
  switches). Reference: the equations by hand under ``solve_ivp(DOP853)`` at
  rtol = atol = 1e-12, split at every switch. Error: the largest |v|
  difference on t = 0.05, 0.1, ..., 5 (blockflow records there with
  ``t_eval``; pathsim's recorded steps are interpolated linearly, its steps
  are short: dt <= 1e-3 around the events); the switches' count and times
  against the reference beside it. pathsim's two events are bidirectional
  ``ZeroCrossing``: each threshold fires on the way up and on the way down,
  so it locates two crossings per switch (3,146 in 5 s), half of them
  actions that change nothing (releasing a released brake); the switches
  (what blockflow's ``Relay`` counts) are the actions that change the brake.
* **stick-slip** (pathsim ``example_stickslip.py``, smooth tanh friction: no
  events, stiff): a box on a spring on a belt moving 3 sin(2π t/50), 100 s.
  Reference: the equations by hand under ``solve_ivp(Radau)`` at 1e-11,
  dense. Error: the largest |x| difference at every time the run recorded. The event
  version (``examples_event/example_stickslip_event.py``) is in ``hybrid_models_stickslip.py``.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings

import numpy as np

# -- thermostat (pathsim) -----------------------------------------------------------------------

TH_A, TH_T, TH_H, TH_UP, TH_DOWN, TH_X0, TH_END = 0.45, 15.0, 5.0, 25.0, 23.0, 15.0, 30.0


def thermostat_switches() -> np.ndarray:
    """The exact switching times in (0, 30]: exponentials towards T + H/a (on) and T (off)."""
    on_eq, off_eq = TH_T + TH_H / TH_A, TH_T
    t = math.log((TH_X0 - on_eq) / (TH_UP - on_eq)) / TH_A
    times, on = [], True
    while t <= TH_END:
        times.append(t)
        on = not on
        t += (math.log((TH_DOWN - on_eq) / (TH_UP - on_eq)) if on else
              math.log((TH_UP - off_eq) / (TH_DOWN - off_eq))) / TH_A
    return np.array(times)


def thermostat_blockflow():
    """x' = -a x + a T + q as ``TransferFunction(1/(s + a), x0)`` on ``a T + q``; q from a ``Relay`` on -x."""
    import blockflow
    from blocks import Constant, Gain, Relay, Sum, TransferFunction

    d = blockflow.Diagram()
    d.add("ambient", Constant(TH_A * TH_T))
    d.add("heat", Sum("++"))
    d.add("room", TransferFunction([1.0], [1.0, TH_A], x0=TH_X0))
    d.add("minus", Gain(-1.0))
    # on when -x rises to -23 (x falls to 23), off when it falls to -25 (x rises to 25)
    d.add("heater", Relay(on_threshold=-TH_DOWN, off_threshold=-TH_UP, on_value=TH_H, off_value=0.0, initial=True))
    d.connect("ambient.y", "heat.u0")
    d.connect("heater.y", "heat.u1")
    d.connect("heat.y", "room.u")
    d.connect("room.y", "minus.u")
    d.connect("minus.y", "heater.u")
    return d


def thermostat_error_blockflow(res) -> tuple[float, str]:
    return _switch_error(np.array([e.t for e in res.events]))


def _switch_error(times: np.ndarray) -> tuple[float, str]:
    exact = thermostat_switches()
    if times.size != exact.size:
        k = min(times.size, exact.size)
        err = float(np.max(np.abs(times[:k] - exact[:k]))) if k else math.inf
        return err, f"{times.size} switches, exact {exact.size}"
    return float(np.max(np.abs(times - exact))), f"{times.size} switches"


def thermostat_pathsim(settings: dict) -> tuple[float, str]:
    """pathsim's example; ``settings``: Solver name, Simulation keyword arguments, the events' tolerance."""
    from pathsim import Connection, Simulation
    from pathsim import solvers as ps_solvers
    from pathsim.blocks import Adder, Amplifier, Constant, Integrator
    from pathsim.events import ZeroCrossingDown, ZeroCrossingUp

    integ, feedback, heater = Integrator(TH_X0), Amplifier(-TH_A), Constant(TH_H)
    ambient, add = Constant(TH_A * TH_T), Adder()
    connections = [Connection(integ, feedback), Connection(feedback, add), Connection(heater, add[1]),
                   Connection(ambient, add[2]), Connection(add, integ)]

    def up(t):
        *_, x = integ()
        return x - TH_UP

    def down(t):
        *_, x = integ()
        return x - TH_DOWN

    extra = {"tolerance": settings["event_tolerance"]} if "event_tolerance" in settings else {}
    e1 = ZeroCrossingUp(func_evt=up, func_act=lambda t: heater.off(), **extra)
    e2 = ZeroCrossingDown(func_evt=down, func_act=lambda t: heater.on(), **extra)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        sim = Simulation([integ, feedback, heater, ambient, add], connections, [e1, e2], log=False,
                         Solver=getattr(ps_solvers, settings["solver"]), **settings.get("sim", {}))
        sim.run(TH_END)
    return _switch_error(np.sort(np.array([*e1, *e2], dtype=float)))


# -- DC motor with an anti-windup PID (pathsim) ----------------------------------------------------------

M_R, M_L, M_KE, M_J, M_B, M_KT = 1.0, 0.001, 0.1, 0.01, 0.001, 0.1
M_KP, M_KI, M_KD, M_F, M_KS, M_V = 8.0, 15.0, 0.2, 100.0, 10.0, 24.0
M_SET = ([50.0, 100.0, 75.0, 50.0], [0.0, 5.0, 15.0, 25.0])
M_LOAD = ([0.0, -0.05, 0.0, -0.02, 0.0], [0.0, 10.0, 12.0, 20.0, 30.0])
M_END = 30.0


def _staircase(levels, times, t):
    return levels[int(np.searchsorted(times, t, side="right")) - 1]


def motor_blockflow():
    """Set point and load as sums of ``Step``; ``PID(limits=±24, kb=Ki Ks)``; the motor as a ``StateSpace``."""
    import blockflow
    from blocks import PID, Mux, StateSpace, Step, Sum

    d = blockflow.Diagram()
    for name, (levels, times) in (("setpoint", M_SET), ("load", M_LOAD)):
        d.add(name, Sum(len(levels)))
        for j, (t, level) in enumerate(zip(times, levels, strict=True)):
            d.add(f"{name}{j}", Step(t, 0.0, level - (levels[j - 1] if j else 0.0)))
            d.connect(f"{name}{j}.y", f"{name}.u{j}")
    d.add("error", Sum("+-"))
    d.add("pid", PID(M_KP, M_KI, M_KD, tf=1.0 / M_F, limits=(-M_V, M_V), kb=M_KI * M_KS))
    d.add("inputs", Mux((1, 1)))
    a = [[-M_R / M_L, -M_KE / M_L], [M_KT / M_J, -M_B / M_J]]
    d.add("motor", StateSpace(a, [[1.0 / M_L, 0.0], [0.0, 1.0 / M_J]], [[0.0, 1.0]], [[0.0, 0.0]]))
    d.connect("setpoint.y", "error.u0")
    d.connect("motor.y", "error.u1")
    d.connect("error.y", "pid.u")
    d.connect("pid.y", "inputs.u0")
    d.connect("load.y", "inputs.u1")
    d.connect("inputs.y", "motor.u")
    return d


def motor_reference():
    """ω(t) from the equations by hand, DOP853 at 1e-12, cut at every source step: a function of t (dense)."""
    from scipy.integrate import solve_ivp

    def rhs(t, x, r, load):
        i, w, x1, x2 = x
        u = r - w
        y = M_KP * u + M_KD * M_F * (u - x1) + M_KI * x2
        v = min(max(y, -M_V), M_V)
        return [(v - M_R * i - M_KE * w) / M_L, (M_KT * i - M_B * w + load) / M_J, M_F * (u - x1),
                u - M_KS * (y - v)]

    cuts = np.array(sorted({0.0, *M_SET[1], *M_LOAD[1][:-1], M_END}))
    x, pieces = np.zeros(4), []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True,
                        args=(_staircase(*M_SET, a), _staircase(*M_LOAD, a)))
        pieces.append(sol.sol)
        x = sol.y[:, -1]

    def omega(t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.searchsorted(cuts, t, side="right") - 1, 0, len(pieces) - 1)
        return np.array([pieces[j](tj)[1] for j, tj in zip(k, t, strict=True)])

    return omega


def motor_error_blockflow(res, reference) -> tuple[float, str]:
    keep = res.t <= M_END
    w = res.signal("motor.y")[0][keep]
    return float(np.max(np.abs(w - reference(res.t[keep])))), f"{res.status}, {len(res.events)} events"


def motor_pathsim(settings: dict, reference: np.ndarray) -> tuple[float, str]:
    """pathsim's example (its blocks and connections), ω read from a ``Scope``."""
    from pathsim import Connection, Simulation
    from pathsim import solvers as ps_solvers
    from pathsim.blocks import Adder, Amplifier, AntiWindupPID, Clip, Integrator, Scope, StepSource

    spt = StepSource(amplitude=M_SET[0], tau=M_SET[1])
    lod = StepSource(amplitude=M_LOAD[0], tau=M_LOAD[1])
    err = Adder("+-")
    pid = AntiWindupPID(M_KP, M_KI, M_KD, f_max=M_F, Ks=M_KS, limits=[-M_V, M_V])
    sat = Clip(min_val=-M_V, max_val=M_V)
    v_r, v_l, emf, v_sum, i_int = Amplifier(-M_R), Amplifier(1 / M_L), Amplifier(-M_KE), Adder("+++"), Integrator(0)
    t_m, t_f, t_sum, alp, omg = Amplifier(M_KT), Amplifier(-M_B), Adder("+++"), Amplifier(1 / M_J), Integrator(0)
    sco = Scope()
    blocks = [spt, lod, err, pid, sat, v_r, v_l, emf, v_sum, i_int, t_m, t_f, t_sum, alp, omg, sco]
    connections = [
        Connection(spt, err), Connection(omg, err[1], sco), Connection(err, pid), Connection(pid, sat),
        Connection(sat, v_sum[0]), Connection(i_int, v_r), Connection(v_r, v_sum[1]), Connection(omg, emf),
        Connection(emf, v_sum[2]), Connection(v_sum, v_l), Connection(v_l, i_int),
        Connection(i_int, t_m), Connection(t_m, t_sum[0]), Connection(omg, t_f), Connection(t_f, t_sum[1]),
        Connection(lod, t_sum[2]), Connection(t_sum, alp), Connection(alp, omg)]
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        sim = Simulation(blocks, connections, log=False, Solver=getattr(ps_solvers, settings["solver"]),
                         **settings.get("sim", {}))
        sim.run(M_END)
    t, data = sco.read()
    t, w = np.asarray(t), np.asarray(data)[0]
    keep = t <= M_END
    return float(np.max(np.abs(w[keep] - reference(t[keep])))), f"{t.size:,} recorded steps"


# -- ABS braking (pathsim) --------------------------------------------------------------------------------

ABS_M, ABS_R, ABS_J, ABS_B, ABS_C, ABS_D = 1500.0, 0.3, 1.0, 10.0, 1.9, 1.0
ABS_FZ = ABS_M * 9.81 / 4
ABS_OPT, ABS_BAND, ABS_T, ABS_V0, ABS_END = 0.15, 0.02, 2000.0, 30.0, 5.0
ABS_GRID = np.round(np.arange(1, 101) * 0.05, 12)


def abs_blockflow():
    """pathsim's ABS: wheel ``J ω' = R F - T_b``, car ``M v' = -F``, F = D sin(C arctan(B λ)) F_z, slip
    λ = clip((v - R clip(ω, 0, 1000)) / v, 0, 1), the brake released when λ rises to 0.17 and applied
    when it falls to 0.13 (a ``Relay``); ω's and λ's clips are ``Saturation`` blocks (v stays far above
    pathsim's 0.1 m/s guard in these 5 s, so that branch is left out)."""
    import blockflow
    from blocks import Function, Gain, Integrator, Relay, Saturation, Sum

    d = blockflow.Diagram()
    d.add("wheel", Integrator(initial=ABS_V0 / ABS_R))
    d.add("car", Integrator(initial=ABS_V0))
    d.add("wheel_clip", Saturation(0.0, 1000.0))
    d.add("slip_ratio", Function(f"(u0[0] - {ABS_R}*u1[0]) / u0[0]", inputs=(1, 1)))
    d.add("slip", Saturation(0.0, 1.0))
    d.add("friction", Function(f"{ABS_D * ABS_FZ}*sin({ABS_C}*arctan({ABS_B}*u[0]))", inputs=1))
    d.add("brake", Relay(on_threshold=ABS_OPT + ABS_BAND, off_threshold=ABS_OPT - ABS_BAND, on_value=0.0,
                         off_value=ABS_T))
    d.add("torque", Sum("+-"))
    d.add("wheel_acc", Gain(1.0 / ABS_J))
    d.add("wheel_torque", Gain(ABS_R))
    d.add("car_acc", Gain(-1.0 / ABS_M))
    for src, dst in [("wheel.y", "wheel_clip.u"), ("car.y", "slip_ratio.u0"), ("wheel_clip.y", "slip_ratio.u1"),
                     ("slip_ratio.y", "slip.u"), ("slip.y", "friction.u"), ("slip.y", "brake.u"),
                     ("friction.y", "wheel_torque.u"), ("wheel_torque.y", "torque.u0"), ("brake.y", "torque.u1"),
                     ("torque.y", "wheel_acc.u"), ("wheel_acc.y", "wheel.u"), ("friction.y", "car_acc.u"),
                     ("car_acc.y", "car.u")]:
        d.connect(src, dst)
    return d


def _abs_slip(x):
    return min(max((x[1] - ABS_R * min(max(x[0], 0.0), 1000.0)) / x[1], 0.0), 1.0)


def abs_reference() -> tuple[np.ndarray, np.ndarray]:
    """(the brake's switching times, v on ``ABS_GRID``): the equations by hand under ``solve_ivp(DOP853)`` at
    rtol = atol = 1e-12, split at every switch (each phase one smooth field, its end located by
    ``solve_ivp``'s event on the one threshold that can switch the brake in that phase)."""
    from scipy.integrate import solve_ivp

    def rhs(t, x, torque):
        force = ABS_D * math.sin(ABS_C * math.atan(ABS_B * _abs_slip(x))) * ABS_FZ
        return [(ABS_R * force - torque) / ABS_J, -force / ABS_M]

    def release(t, x, torque):
        return _abs_slip(x) - (ABS_OPT + ABS_BAND)

    def apply(t, x, torque):
        return _abs_slip(x) - (ABS_OPT - ABS_BAND)

    release.terminal, release.direction, apply.terminal, apply.direction = True, 1, True, -1
    t, x, braking, switches, v = 0.0, np.array([ABS_V0 / ABS_R, ABS_V0]), True, [], np.empty(ABS_GRID.size)
    while t < ABS_END:
        sol = solve_ivp(rhs, (t, ABS_END), x, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True,
                        events=release if braking else apply, args=(ABS_T if braking else 0.0,))
        end = sol.t_events[0][0] if sol.t_events[0].size else ABS_END
        inside = (ABS_GRID >= t) & (ABS_GRID <= end)
        if inside.any():
            v[inside] = sol.sol(ABS_GRID[inside])[1]
        if end < ABS_END:
            switches.append(end)
            braking = not braking
        t, x = end, sol.sol(end)
    return np.array(switches), v


def _abs_error(v, switches, reference, located: int | None = None) -> tuple[float, str]:
    exact, speed = reference
    k = min(switches.size, exact.size)
    dt = float(np.max(np.abs(switches[:k] - exact[:k]))) if k else math.inf
    count = f"{switches.size} brake switches" + ("" if switches.size == exact.size else f" (reference {exact.size})")
    if located is not None:
        count = f"{located} crossings located, {count}"
    return float(np.max(np.abs(v - speed))), f"{count}, switching times to {dt:.2g}"


def abs_error_blockflow(res, reference) -> tuple[float, str]:
    """v on ``ABS_GRID`` (the run records there: ``t_eval``) against the reference; every event is a switch."""
    v = np.interp(ABS_GRID, res.t, res.signal("car.y")[0])
    err, info = _abs_error(v, np.array([e.t for e in res.events]), reference)
    return err, f"{res.status}, {info}"


def abs_pathsim(settings: dict, reference) -> tuple[float, str]:
    """pathsim's example (its blocks, connections and events), v read from a ``Scope``.

    Its two events are bidirectional ``ZeroCrossing``: ``slip - 0.17`` fires when the slip rises through
    0.17 (the release) and again when it falls back through 0.17 just after (its action, releasing a
    released brake, changes nothing), ``0.13 - slip`` likewise at 0.13. Every crossing is located (a step
    cut) and counted in the events; only the actions that change the brake are switches, the thing
    blockflow's ``Relay`` counts (its guards are one-sided and only the switch that can happen is armed)."""
    from pathsim import Connection, Simulation
    from pathsim import solvers as ps_solvers
    from pathsim.blocks import Adder, Amplifier, Clip, Constant, Function, Integrator, Scope
    from pathsim.events import ZeroCrossing

    def mu(slip):
        return ABS_D * np.sin(ABS_C * np.arctan(ABS_B * slip))

    def slip_of(v, omega):
        if v < 0.1:
            return 0.0
        return np.clip((v - ABS_R * max(0, omega)) / v, 0, 1)

    omg_raw, omg_clp, omg_acc = Integrator(ABS_V0 / ABS_R), Clip(min_val=0, max_val=1000), Amplifier(1 / ABS_J)
    vel, vel_acc = Integrator(ABS_V0), Amplifier(-1 / ABS_M)
    slp, frc = Function(slip_of), Function(lambda s: mu(s) * ABS_FZ)
    brk, brk_neg, whl_trq, trq_sum = Constant(ABS_T), Amplifier(-1), Amplifier(ABS_R), Adder("++")
    sco = Scope()
    blocks = [omg_raw, omg_clp, omg_acc, vel, vel_acc, slp, frc, brk, brk_neg, whl_trq, trq_sum, sco]
    connections = [
        Connection(omg_acc, omg_raw), Connection(omg_raw, omg_clp), Connection(trq_sum, omg_acc),
        Connection(vel_acc, vel), Connection(vel, slp[0], sco), Connection(omg_clp, slp[1]),
        Connection(slp, frc), Connection(frc, whl_trq, vel_acc), Connection(brk, brk_neg),
        Connection(brk_neg, trq_sum[1]), Connection(whl_trq, trq_sum[0])]
    switches = []

    def set_brake(t, value):
        if brk.value != value:
            switches.append(float(t))
        brk.value = value

    tol = settings.get("event_tolerance", 1e-4)
    high = ZeroCrossing(func_evt=lambda t: slp.outputs[0] - (ABS_OPT + ABS_BAND),
                        func_act=lambda t: set_brake(t, 0), tolerance=tol)
    low = ZeroCrossing(func_evt=lambda t: (ABS_OPT - ABS_BAND) - slp.outputs[0],
                       func_act=lambda t: set_brake(t, ABS_T), tolerance=tol)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        sim = Simulation(blocks, connections, [high, low], log=False,
                         Solver=getattr(ps_solvers, settings["solver"]), **settings.get("sim", {}))
        sim.run(ABS_END)
    t, data = sco.read()
    v = np.interp(ABS_GRID, np.asarray(t), np.asarray(data)[0])
    return _abs_error(v, np.array(switches), reference, located=len([*high]) + len([*low]))


# -- stick-slip, smooth friction (pathsim) -------------------------------------------------------------

SS_M, SS_K, SS_D, SS_MU, SS_G, SS_V, SS_T = 20.0, 70.0, 10.0, 1.5, 9.81, 3.0, 50.0
SS_END = 2 * SS_T


def stickslip_blockflow():
    """pathsim's ``example_stickslip.py``: ``m x'' = -k x - d x' - μ m g tanh(1000 (x' - v_belt))``,
    v_belt = 3 sin(2π t / 50): a ``Sine``, a ``Function`` for the friction, two ``Integrator`` blocks."""
    import blockflow
    from blocks import Function, Integrator, Sine

    d = blockflow.Diagram()
    d.add("belt", Sine(SS_V, 2 * math.pi / SS_T))
    d.add("force", Function(f"-({SS_K}*u0[0] + {SS_D}*u1[0] + {SS_MU * SS_M * SS_G}*tanh(1000*(u1[0] - u2[0])))"
                            f" / {SS_M}", inputs=(1, 1, 1)))
    d.add("velocity", Integrator())
    d.add("position", Integrator())
    d.connect("position.y", "force.u0")
    d.connect("velocity.y", "force.u1")
    d.connect("belt.y", "force.u2")
    d.connect("force.y", "velocity.u")
    d.connect("velocity.y", "position.u")
    return d


def stickslip_reference():
    """x(t) (dense): the equations by hand under ``solve_ivp(Radau)`` at rtol 1e-11, atol 1e-12."""
    from scipy.integrate import solve_ivp

    def rhs(t, x):
        v_rel = x[1] - SS_V * math.sin(2 * math.pi * t / SS_T)
        return [x[1], -(SS_K * x[0] + SS_D * x[1] + SS_MU * SS_M * SS_G * math.tanh(1000 * v_rel)) / SS_M]

    sol = solve_ivp(rhs, (0.0, SS_END), [0.0, 0.0], method="Radau", rtol=1e-11, atol=1e-12, dense_output=True)
    return lambda t: sol.sol(np.asarray(t, dtype=float))[0]


def stickslip_error_blockflow(res, reference) -> tuple[float, str]:
    return (float(np.max(np.abs(res.signal("position.y")[0] - reference(res.t)))),
            f"{res.status}, method {res.method}")


def stickslip_pathsim(settings: dict, reference: np.ndarray) -> tuple[float, str]:
    """pathsim's example: a ``Source`` for the belt, an ``ODE`` block, ``GEAR52A``."""
    from pathsim import Connection, Simulation
    from pathsim import solvers as ps_solvers
    from pathsim.blocks import ODE, Scope, Source

    def f(x, u, t):
        v_rel = x[1] - u[0]
        return np.array([x[1], -(SS_K * x[0] + SS_D * x[1] + SS_MU * SS_M * SS_G * np.tanh(1000 * v_rel)) / SS_M])

    src = Source(lambda t: SS_V * np.sin(2 * np.pi * t / SS_T))
    ode = ODE(f, np.zeros(2))
    sco = Scope()
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        sim = Simulation([src, ode, sco], [Connection(src, ode), Connection(ode, sco)], log=False,
                         Solver=getattr(ps_solvers, settings["solver"]), **settings.get("sim", {}))
        sim.run(SS_END)
    t, data = sco.read()
    t = np.asarray(t)
    return float(np.max(np.abs(np.asarray(data)[0] - reference(t)))), f"{t.size:,} recorded steps"
