"""The MRAC loop and the chain of lags in the peer libraries, built as their docs show.

One block per element of the loop, as a user of each library would draw it:
the reference model, plant and sensor as transfer-function blocks, θᵀw as two
products and a sum, ŷ and e as sums, and the gradient adapter as, per
parameter, a product e·wᵢ integrated with gain -γ. Each builder makes a fresh
model per call (so no state can leak between repeats; building costs
milliseconds) and returns θ at the end and the number of rhs evaluations.

Solvers, as close to blockflow's "RK45" as each library allows:
* bdsim: ``sim.run(..., solver="RK45", solver_args={rtol, atol, max_step=inf})``
  -- scipy's solve_ivp underneath, the same algorithm and error norm (bdsim's
  own default max_step is T/100; inf is solve_ivp's default).
* python-control: ``input_output_response(..., solve_ivp_method="RK45",
  solve_ivp_kwargs={rtol, atol})`` -- solve_ivp as well.
* pathsim: its own ``RKDP54`` (Dormand–Prince 5(4), the pair RK45 uses) with
  ``tolerance_lte_rel`` / ``tolerance_lte_abs``; its error norm is the max over
  states (scipy's is an RMS), it does not reuse the FSAL stage, and its first
  step is its default dt = 0.01.
"""

from __future__ import annotations

import contextlib
import io
import warnings

import numpy as np
from reference import ATOL, GAMMA, RTOL, Scenario
from timing import Outcome


def missing(library: str) -> str | None:
    """None when ``library`` imports, else the reason for the table."""
    try:
        __import__(library)
    except Exception as exc:      # ImportError, or a broken install
        return f"not installed ({type(exc).__name__}: {exc})"[:160]
    return None


class _Counter:
    """A function of t that counts its calls: one per evaluation of the whole diagram."""

    def __init__(self, func):
        self.func, self.calls = func, 0

    def __call__(self, t):
        self.calls += 1
        return self.func(t)


def _noise(t):
    return 0.5 * np.sin(16.1 * t)


# -- bdsim -----------------------------------------------------------------------

_BDSIM = None


def _bdsim():
    """One BDSim runner for all runs (it loads its block library once)."""
    global _BDSIM
    if _BDSIM is None:
        import bdsim

        with contextlib.redirect_stdout(io.StringIO()):      # it reports toolboxes it did not find
            _BDSIM = bdsim.BDSim(sysargs=False, graphics=False, animation=False, progress=False, quiet=True)
    return _BDSIM


def _bdsim_run(bd, t1):
    sim = _bdsim()
    with contextlib.redirect_stdout(io.StringIO()):       # it reports (unconnected outputs, stats) to stdout
        bd.compile(verbose=False)
        # max_step: bdsim's default is T/100; solve_ivp's (and blockflow's) is unbounded.
        out = sim.run(bd, t1, solver="RK45", solver_args=dict(rtol=RTOL, atol=ATOL, max_step=np.inf))
    return out


def bdsim_mrac(sc: Scenario) -> Outcome:
    bd = _bdsim().blockdiagram()
    num, den = sc.plant_tf
    r = bd.CONSTANT(2.0)
    n = bd.WAVEFORM(wave="sine", freq=16.1, unit="rad/s", amplitude=0.5)
    reference_model = bd.LTI_SISO(3, [1, 3])
    plant = bd.LTI_SISO(num, den)
    sensor = bd.LTI_SISO(1, [0.005, 1])
    theta_r = bd.INTEGRATOR(gain=-GAMMA)           # θ' = -γ e w, one integrator per parameter
    theta_y = bd.INTEGRATOR(gain=-GAMMA)
    th_r_r, th_y_yp, u = bd.PROD("**"), bd.PROD("**"), bd.SUM("++")     # u = θᵀ [r, yp]
    y_hat, e = bd.SUM("++"), bd.SUM("+-")
    e_r, e_yhat = bd.PROD("**"), bd.PROD("**")
    for src, dst in [(r, reference_model), (r, th_r_r[0]), (theta_r, th_r_r[1]),
                     (plant, th_y_yp[0]), (theta_y, th_y_yp[1]), (th_r_r, u[0]), (th_y_yp, u[1]),
                     (u, plant), (plant, sensor), (sensor, y_hat[0]), (n, y_hat[1]),
                     (y_hat, e[0]), (reference_model, e[1]),
                     (e, e_r[0]), (r, e_r[1]), (e_r, theta_r),
                     (e, e_yhat[0]), (y_hat, e_yhat[1]), (e_yhat, theta_y)]:
        bd.connect(src, dst)
    out = _bdsim_run(bd, sc.t1)
    x = dict(zip(out.xnames, out.x[-1], strict=True))
    theta = np.array([x[f"{theta_r.name}:x_0"], x[f"{theta_y.name}:x_0"]])
    return Outcome(int(out.stats.ydot_calls), theta, "scipy solve_ivp RK45")


def bdsim_chain(n_lags: int, t1: float = 10.0) -> Outcome:
    bd = _bdsim().blockdiagram()
    prev = bd.STEP(T=0.0)
    lags = []
    for _ in range(n_lags):
        lag = bd.LTI_SISO(1, [1, 1])
        bd.connect(prev, lag)
        lags.append(lag)
        prev = lag
    out = _bdsim_run(bd, t1)
    x = dict(zip(out.xnames, out.x[-1], strict=True))
    return Outcome(int(out.stats.ydot_calls), np.array([x[f"{lag.name}:x_0"] for lag in lags]))


# -- pathsim ---------------------------------------------------------------------


def _pathsim_run(blocks, connections, t1):
    from pathsim import Simulation
    from pathsim.solvers import RKDP54

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(blocks, connections, Solver=RKDP54, tolerance_lte_rel=RTOL,
                         tolerance_lte_abs=ATOL, log=False)
        sim.run(t1)
    return sim


def pathsim_mrac(sc: Scenario) -> Outcome:
    from pathsim import Connection
    from pathsim.blocks import (
        Adder,
        Amplifier,
        Constant,
        Integrator,
        Multiplier,
        Source,
        TransferFunctionNumDen,
    )

    num, den = sc.plant_tf
    clock = _Counter(_noise)
    r, n = Constant(2.0), Source(clock)
    reference_model = TransferFunctionNumDen(Num=[3.0], Den=[1.0, 3.0])
    plant = TransferFunctionNumDen(Num=num, Den=den)
    sensor = TransferFunctionNumDen(Num=[1.0], Den=[0.005, 1.0])
    th_r_r, th_y_yp, u = Multiplier(), Multiplier(), Adder("++")         # u = θᵀ [r, yp]
    y_hat, e = Adder("++"), Adder("+-")
    e_r, e_yhat = Multiplier(), Multiplier()
    gain_r, gain_y = Amplifier(-GAMMA), Amplifier(-GAMMA)
    theta_r, theta_y = Integrator(), Integrator()                         # θ' = -γ e w
    blocks = [r, n, reference_model, plant, sensor, th_r_r, th_y_yp, u, y_hat, e, e_r, e_yhat,
              gain_r, gain_y, theta_r, theta_y]
    connections = [
        Connection(r, reference_model, th_r_r[0], e_r[1]), Connection(theta_r, th_r_r[1]),
        Connection(plant, th_y_yp[0], sensor), Connection(theta_y, th_y_yp[1]),
        Connection(th_r_r, u[0]), Connection(th_y_yp, u[1]), Connection(u, plant),
        Connection(sensor, y_hat[0]), Connection(n, y_hat[1]),
        Connection(y_hat, e[0], e_yhat[1]), Connection(reference_model, e[1]),
        Connection(e, e_r[0], e_yhat[0]), Connection(e_r, gain_r), Connection(gain_r, theta_r),
        Connection(e_yhat, gain_y), Connection(gain_y, theta_y),
    ]
    _pathsim_run(blocks, connections, sc.t1)
    theta = np.array([np.ravel(theta_r.state)[0], np.ravel(theta_y.state)[0]])
    return Outcome(clock.calls, theta, "pathsim RKDP54")


def pathsim_chain(n_lags: int, t1: float = 10.0) -> Outcome:
    from pathsim import Connection
    from pathsim.blocks import Source, TransferFunctionNumDen

    clock = _Counter(lambda t: 1.0)          # the unit step from t = 0 (and an evaluation counter)
    step = Source(clock)
    lags = [TransferFunctionNumDen(Num=[1.0], Den=[1.0, 1.0]) for _ in range(n_lags)]
    chain = [step, *lags]
    connections = [Connection(a, b) for a, b in zip(chain[:-1], chain[1:], strict=True)]
    _pathsim_run(chain, connections, t1)
    # TransferFunctionNumDen's output is C x; for 1/(s+1), the state up to the sign of C.
    return Outcome(clock.calls, np.array([float(np.ravel(lag.outputs.to_array())[0]) for lag in lags]))


# -- python-control ----------------------------------------------------------------


def control_mrac(sc: Scenario) -> Outcome:
    import control as ct

    num, den = sc.plant_tf
    calls = [0]

    def adapt(t, x, u, params):         # θ' = -γ e [r, ŷ]; called once per rhs evaluation
        calls[0] += 1
        e, r, y_hat = u
        return -GAMMA * e * np.array([r, y_hat])

    blocks = [
        ct.tf([3], [1, 3], inputs="r", outputs="ym", name="reference_model"),
        ct.tf(num, den, inputs="u", outputs="yp", name="plant"),
        ct.tf([1], [0.005, 1], inputs="yp", outputs="ys", name="sensor"),
        ct.nlsys(None, lambda t, x, u, p: _noise(t), inputs=0, outputs="n", name="noise"),
        ct.summing_junction(["ys", "n"], "yhat", name="measurement"),
        ct.summing_junction(["yhat", "-ym"], "e", name="error"),
        ct.nlsys(None, lambda t, x, u, p: u[0] * u[2] + u[1] * u[3],          # u = θᵀ [r, yp]
                 inputs=["th_r", "th_y", "r", "yp"], outputs="u", name="control"),
        ct.nlsys(adapt, lambda t, x, u, p: x, inputs=["e", "r", "yhat"], states=2,
                 outputs=["th_r", "th_y"], name="adapter"),
    ]
    loop = ct.interconnect(blocks, inputs="r", outputs=["th_r", "th_y"])
    resp = ct.input_output_response(loop, [0.0, sc.t1], 2.0, solve_ivp_method="RK45",
                                    solve_ivp_kwargs=dict(rtol=RTOL, atol=ATOL))
    return Outcome(calls[0], np.asarray(resp.outputs)[:, -1].copy(), "scipy solve_ivp RK45")
