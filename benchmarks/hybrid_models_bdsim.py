"""bdsim's hybrid examples as models: in blockflow (library blocks), in bdsim, and their references.

Each model is bdsim's own example (``bdsim/examples``), rebuilt in blockflow
with the same equations (pathsim's are in ``hybrid_models.py``):

* **bouncing ball** (bdsim ``examples/bouncing-ball.py``): h0 = 10 m,
  e = 0.8, g = 9.81, run 10 s instead of the example's 5 s (which hold only
  2 impacts; 10 s hold 7, still before the accumulation at 12.85 s). blockflow:
  ``examples.bouncing_ball.Ball`` (the library has no resetting integrator).
  Reference: the exact impact times. Error: the largest impact-time difference.
* **ZOH loop** (bdsim ``examples/eg1_zoh.py``): a unit step at t = 1 minus
  the plant output, gain 10, ``ZOH`` at 10 Hz, plant 0.5/(2 s + 1), 5 s.
  Reference: exact (the first-order plant between hits in closed form).
  Error: the largest |y| difference at the hits t = 0.1 k (y is continuous
  there, so the convention of what a hit reads does not enter), k = 1 ... 50.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings

import numpy as np

# -- bouncing ball and ZOH loop (bdsim) --------------------------------------------------------------

BALL_H0, BALL_E, BALL_G, BALL_END = 10.0, 0.8, 9.81, 10.0
ZOH_PERIOD, ZOH_END = 0.1, 5.0


def ball_impacts() -> np.ndarray:
    t1 = math.sqrt(2 * BALL_H0 / BALL_G)
    flights = 2 * BALL_E ** np.arange(1, 60) * math.sqrt(2 * BALL_G * BALL_H0) / BALL_G
    times = t1 + np.concatenate([[0.0], np.cumsum(flights)])
    return times[times <= BALL_END]


def _impact_error(times: np.ndarray) -> tuple[float, str]:
    exact = ball_impacts()
    k = min(times.size, exact.size)
    err = float(np.max(np.abs(times[:k] - exact[:k]))) if k else math.inf
    return err, f"{times.size} impacts" + ("" if times.size == exact.size else f", exact {exact.size}")


def ball_blockflow():
    import blockflow
    from examples.bouncing_ball import Ball

    d = blockflow.Diagram()
    d.add("ball", Ball(BALL_H0, BALL_E, BALL_G))
    return d


def ball_error_blockflow(res) -> tuple[float, str]:
    return _impact_error(np.array([e.t for e in res.events]))


_BDSIM = None


def _bdsim():
    global _BDSIM
    if _BDSIM is None:
        import bdsim

        with contextlib.redirect_stdout(io.StringIO()):
            _BDSIM = bdsim.BDSim(sysargs=False, graphics=False, animation=False, progress=False, quiet=True)
    return _BDSIM


def _bdsim_run(bd, t1: float, settings: dict, **kwargs):
    sim = _bdsim()
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bd.compile(verbose=False)
        return sim.run(bd, t1, solver=settings.get("solver", "RK45"), solver_args=dict(settings.get("args", {})),
                       **kwargs)


def ball_bdsim(settings: dict) -> tuple[float, str]:
    """bdsim's example: two integrators, gravity, an ``EVENT("-")`` block that scales the velocity by -e."""
    bd = _bdsim().blockdiagram()
    velocity = bd.INTEGRATOR(x0=0.0)
    position = bd.INTEGRATOR(x0=BALL_H0)
    gravity = bd.CONSTANT(-BALL_G)

    def impact(event_block, state_map):
        state_map[velocity] *= -BALL_E

    ground = bd.EVENT("-", impact)
    bd.connect(gravity, velocity)
    bd.connect(velocity, position)
    bd.connect(position, ground)
    out = _bdsim_run(bd, BALL_END, settings)
    names = list(out.xnames)
    v = out.x[:, names.index(f"{velocity.name}:x_0")]
    t = np.asarray(out.t)
    jumps = np.flatnonzero((v[:-1] < 0) & (v[1:] > 0))           # the velocity jumps up at an impact
    return _impact_error(t[jumps + 1] if jumps.size else np.zeros(0))


def zoh_exact() -> np.ndarray:
    """y at t = 0.1 k, k = 1 ... 50: y' = (0.5 u - y)/2 with u held from each hit, u = 10 (r - y), r = [t >= 1]."""
    decay = math.exp(-ZOH_PERIOD / 2.0)
    y, out = 0.0, []
    for k in range(int(round(ZOH_END / ZOH_PERIOD))):
        r = 1.0 if k * ZOH_PERIOD >= 1.0 - 1e-12 else 0.0
        u = 10.0 * (r - y)
        y = decay * y + (1 - decay) * 0.5 * u
        out.append(y)
    return np.array(out)


ZOH_GRID = np.round(np.arange(1, 51) * ZOH_PERIOD, 12)


def zoh_blockflow():
    import blockflow
    from blocks import Gain, Step, Sum, TransferFunction, ZeroOrderHold

    d = blockflow.Diagram()
    d.add("demand", Step(1.0))
    d.add("error", Sum("+-"))
    d.add("gain", Gain(10.0))
    d.add("zoh", ZeroOrderHold(ZOH_PERIOD))
    d.add("plant", TransferFunction([0.5], [2.0, 1.0]))
    d.connect("demand.y", "error.u0")
    d.connect("plant.y", "error.u1")
    d.connect("error.y", "gain.u")
    d.connect("gain.y", "zoh.u")
    d.connect("zoh.y", "plant.u")
    return d


def zoh_error_blockflow(res) -> tuple[float, str]:
    y = np.interp(ZOH_GRID, res.t, res.signal("plant.y")[0])
    return float(np.max(np.abs(y - zoh_exact()))), res.status


def zoh_bdsim(settings: dict) -> tuple[float, str]:
    """bdsim's example: STEP(T=1), SUM("+-"), GAIN(10), ZOH on a 10 Hz clock, LTI_SISO(0.5, [2, 1])."""
    bd = _bdsim().blockdiagram()
    clock = bd.clock(10, "Hz")
    demand, total, gain = bd.STEP(T=1), bd.SUM("+-"), bd.GAIN(10)
    plant = bd.LTI_SISO(0.5, [2, 1])
    zoh = bd.ZOH(clock=clock)
    bd.connect(demand, total[0])
    bd.connect(plant, total[1])
    bd.connect(total, gain)
    bd.connect(gain, zoh)
    bd.connect(zoh, plant)
    out = _bdsim_run(bd, ZOH_END, settings, watch=[plant])
    t, y = np.asarray(out.t), np.asarray(out.y0).ravel()
    return float(np.max(np.abs(np.interp(ZOH_GRID, t, y) - zoh_exact()))), f"{t.size:,} recorded times"
