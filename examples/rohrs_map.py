"""Rohrs' stability map: when does the adaptive loop burst, over reference amplitude and noise frequency?
======================================================================================================

The loop is S4's (``examples/mrac.py``, ``docs/mrac.md``): the truth plant
P(s) = 458/(s³ + 31 s² + 259 s + 229), the sensor S(s) = 1/(0.005 s + 1), the
control law u = θr r + θy yp, the measurement ŷ = S yp + n, the error
e = ŷ - ym and the gradient law θ' = -γ e [r, ŷ] with γ = 3.35 and θ(0) = 0,
driven by a constant reference r = r0 and the sensor "noise"
n = 0.5 sin(ω_n t). S4 is the point (r0, ω_n) = (2, 16.1): θy drifts down
until the frozen loop is unstable (θy < θy* ≈ -17, ``rohrs_linear_analysis.py``)
and the loop bursts at t ≈ 71 s. This example runs that loop over a grid of
(r0, ω_n), 100 s each, as one batched sweep (``--scheduler`` / ``--workers``:
on a Dask cluster), and records the burst time: the first t > 10 s with
``|e| > 1`` (as ``burst()`` in ``rohrs_linear_analysis.py``), or the time the run
diverged if that comes first.

**What averaging predicts.** With θ frozen the loop is linear and time
invariant. The noise enters after the loop (only the adaptation sees it), so
every signal is a DC level plus a sinusoid at ω_n: with P0 = P(0) = 2,

    ȳ = P0 θr r0 / (1 - θy P0),     ē = ȳ - r0                    (DC part)

and the error's sinusoid is n filtered by the *adaptive* sensitivity

    E(jω) = jω / (jω + γ k S(jω) H(jω)),   H = P / (1 - θy P),   k = r0² + ȳ (2ȳ - r0),

which is the adaptation law linearised about the frozen θ: a perturbation of
θ moves along v = [r0, 2ȳ - r0] (δθ' = -γ v δe) and enters the control as
c·δθ with c = [r0, ȳ], a loop of gain γ k around S H / s. Averaging θ' = -γ <e [r, ŷ]>
over a period of the noise (Åström 1983; Anderson et al. 1986; Rohrs et al. 1985)::

    θr' = -γ r0 ē,      θy' = -γ (ē ȳ + a² |E(jω_n)|² / 2),      a = 0.5.

Once ym = r0, θy' - θr' = -γ e² exactly, so the drift never stops: θr settles
on the operating line ȳ = r0 (θr = (1 - P0 θy)/P0) and θy slides down it at
``γ a² |E|² / 4``. The prediction is therefore *when* θy reaches θy* (the frozen
loop's instability, Rohrs' burst). At low ω_n, ``|E|`` is small (the adaptation
follows the slow noise): θy drifts slowly and does not get there by 100 s.
The same linearisation gives the operating point's own stability
(characteristic equation s + 2 γ r0² S(s) H(s) = 0, the adaptation closing a
loop of gain 2 γ r0² around S H / s): it holds only for θy in an interval that
shrinks as r0 grows and is empty above r0_max ≈ 2.34, where the loop has no
stable operating point and bursts within seconds. Where the operating point
at θy(0) = 0 is unstable, the growing oscillation pumps θy down into that
interval within seconds, so the averaged flow starts at the interval's upper
end. Predicted burst time: 0 above
r0_max, else the time the averaged θy crosses θy*, "none" after t1.

**The figure** (``rohrs_map.png``), r0 across, ω_n up (log scale), S4 the
star, the dotted line r0_max. Left: the simulated burst time in colour,
hatched grey where there was none by t1; the bold line is the averaging
prediction's boundary (burst by t1 on the coloured side), the dashed lines
its predicted burst times. Right: when θy first falls below θy* in the
simulation (colour) and in the averaged flow (lines): the averaging's part of
the story, on its own. The script prints the sweep's wall time, the fraction
of points that burst, how often the prediction agrees, and how close the
averaged θy* crossing time is to the simulated one.

**What it shows** (48 x 48, 100 s): the loop bursts at about 78 % of the
points and the prediction agrees at about 87 %. Right of r0_max ≈ 2.34 every
run diverges within 10 s. At low ω_n (below about 1 rad/s at r0 = 0.5 and
2.4 rad/s for r0 from 1 to 2) nothing bursts by 100 s, where the averaging
says the slow drift does not reach θy* in time. Between, the averaged θy*
crossing time is within about 2 s of the simulated one (median over the
~1500 points that cross; it is late near 15-16 rad/s at r0 ≈ 2, where the
frozen loop's lightly damped mode makes the loop's response too large for a
first-order average). What the prediction misses is the step from crossing
θy* to the burst: the unstable mode of the frozen loop (≈ 16-17 rad/s) has to
grow from what seeds it. Noise at that frequency seeds it at once (the burst
comes within a few seconds of the crossing, as in S4); noise far from it
seeds it weakly, so the burst comes 15-25 s after the crossing, and above
17 rad/s for r0 ≈ 0.5-1.7 about half the points cross θy* but do not burst by
100 s: most of the points where the prediction says "burst" and the
simulation does not.

Run ``python examples/rohrs_map.py --out docs/figures`` (48 x 48 points, 100 s
each); ``--workers 2`` starts a LocalCluster of 2 processes,
``--scheduler tcp://host:8786`` runs on an existing Dask cluster.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

if __package__ in (None, ""):       # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from blockflow import (  # noqa: E402
    Diagram,
    OptionalDependencyError,
    ParameterError,
    SimulationResult,
    grid,
    linearize,
    simulate,
)
from blocks import Constant, Sine  # noqa: E402
from examples.mrac import TRUTH_PLANT, mrac_diagram  # noqa: E402
from examples.rohrs_linear_analysis import ADAPTER, FROZEN, PLANT, critical_theta_y  # noqa: E402

GAMMA = 3.35                  # S3/S4's adaptation gain
NOISE_AMPLITUDE = 0.5         # n = 0.5 sin(ω_n t)
S4_POINT = (2.0, 16.1)        # (r0, ω_n) of S4
R_VALUE, N_OMEGA = "r.value", "n.omega"       # the swept parameters
ERROR = "feedback_loop.error.y"
SENSOR = "feedback_loop.sensor"
REFERENCE = "reference_model"
BURST_LEVEL, SETTLED = 1.0, 10.0       # a burst: |e| > 1 after t = 10 s (as rohrs_linear_analysis.burst)
R0_RANGE = (0.1, 3.0)                   # reference amplitudes (linear axis)
OMEGA_RANGE = (1.0, 40.0)               # noise frequencies in rad/s (log axis)
SAMPLE = 0.1                            # t_eval spacing, s: the resolution of the burst times
OPTIONS = dict(rtol=1e-8, atol=1e-10)   # S4's tolerances (mrac.py): late bursts grow from small seeds


def map_diagram(r0: float = S4_POINT[0], omega: float = S4_POINT[1], *, plant=TRUTH_PLANT,
                gamma: float = GAMMA, amplitude: float = NOISE_AMPLITUDE) -> Diagram:
    """S4's diagram with the noise as a ``Sine``, so that ``"r.value"`` and ``"n.omega"`` can be swept."""
    return mrac_diagram(plant, r=Constant(r0), n=Sine(amplitude=amplitude, omega=omega), gamma=gamma)


def axes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The map's grid: ``n`` amplitudes r0 (linear) and ``n`` noise frequencies ω_n (geometric)."""
    return np.linspace(*R0_RANGE, n), np.geomspace(*OMEGA_RANGE, n)


def _param(d: Diagram, block: str, name: str):
    """The value of parameter ``name`` of the block at the dotted path ``block`` in ``d``."""
    node = d
    for part in block.split("."):
        node = node.blocks[part]
    return node.param_values()[name]


def sweep(r0s, omegas, *, t1: float = 100.0, executor=None, progress=False, diagram: Diagram | None = None,
          backend: str = "auto") -> SimulationResult:
    """Run the loop at every (r0, ω_n) of the grid ``r0s x omegas`` over ``(0, t1)``, as one batched run
    (every point on its own steps), or in chunks on ``executor``; ``backend="numba"`` runs it compiled.

    Keeps the error and θ, sampled every ``SAMPLE`` s; the result's batch
    axes are ``(len(r0s), len(omegas))``.
    """
    d = map_diagram() if diagram is None else diagram
    r0s, omegas = np.asarray(r0s, float), np.asarray(omegas, float)
    t_eval = np.linspace(0.0, t1, int(round(t1 / SAMPLE)) + 1)
    extra = {} if executor is None else {"executor": executor}
    params = grid({R_VALUE: r0s, N_OMEGA: omegas})
    return simulate(d, (0.0, t1), params=params, t_eval=t_eval, keep=[ERROR, ADAPTER], progress=progress,
                    backend=backend, **extra, **OPTIONS)


def _diverged_at(res: SimulationResult) -> np.ndarray:
    """The time each column diverged (NaN where it did not), shaped ``batch_shape``."""
    if res.diverged_at is not None:
        return np.asarray(res.diverged_at, dtype=float).reshape(res.batch_shape)
    return np.full(res.batch_shape, res.t_stop if res.status == "diverged" else np.nan)


def burst_times(res: SimulationResult) -> np.ndarray:
    """The burst time of each column of ``res``, ``inf`` where there was none.

    The first sample time t > ``SETTLED`` with ``|e| > BURST_LEVEL``, or the
    time the column diverged if that is earlier (a loop without a stable
    operating point diverges within seconds, before t = 10 s).

    Returns
    -------
    ndarray
        Shaped ``res.batch_shape`` (a float for one run).
    """
    e = res.signal(ERROR)[0]                                   # (n_t, *batch_shape); NaN after divergence
    lost = (np.abs(e) > BURST_LEVEL) & (res.t > SETTLED).reshape((-1,) + (1,) * (e.ndim - 1))
    first = np.where(lost.any(axis=0), res.t[np.argmax(lost, axis=0)], np.inf)
    diverged = _diverged_at(res)
    times = np.fmin(first, np.where(np.isnan(diverged), np.inf, diverged))
    return times if times.ndim else float(times)


def crossing_times(res: SimulationResult, theta_y_star: float) -> np.ndarray:
    """When θy first falls below ``theta_y_star`` in each column (``inf`` if it does not), ``batch_shape``."""
    theta_y = res.state(ADAPTER)[1]
    below = theta_y < theta_y_star
    return np.where(below.any(axis=0), res.t[np.argmax(below, axis=0)], np.inf)


@dataclass(frozen=True)
class AveragedLoop:
    """The adaptive loop's averaged dynamics, from the frozen loop's realisation.

    ``A, B`` are the plant and sensor in series (their states, the wire into
    the plant cut: input u); ``C_plant`` reads yp, ``C_measured`` reads ŷ.
    So P(s) = C_plant (sI - A)⁻¹ B and S(s) P(s) = C_measured (sI - A)⁻¹ B.
    The equations are in the module docstring.
    """

    A: np.ndarray
    B: np.ndarray
    C_plant: np.ndarray
    C_measured: np.ndarray
    labels: tuple[str, ...]       # the states of A, as the diagram names them
    reference: tuple[np.ndarray, np.ndarray, tuple[str, ...]]    # the reference model's (A, B, labels)
    gamma: float
    amplitude: float
    theta_y_star: float

    @classmethod
    def of(cls, d: Diagram | None = None) -> AveragedLoop:
        """Linearise ``d`` (default :func:`map_diagram`) with θ frozen and the plant input cut."""
        d = map_diagram() if d is None else d
        gamma, amplitude = float(_param(d, ADAPTER, "gamma")), float(_param(d, "n", "amplitude"))
        lin = linearize(d, x={ADAPTER: [0.0, 0.0]}, inputs=[f"{PLANT}.u", f"{REFERENCE}.u"],
                        outputs=[f"{PLANT}.y", "feedback_loop.measurement.y"], params=FROZEN)
        labels = list(lin.state_labels)
        loop = [i for i, s in enumerate(labels) if s.startswith((PLANT + ".", SENSOR + "."))]
        ref = [i for i, s in enumerate(labels) if s.startswith(REFERENCE + ".")]
        return cls(A=lin.A[np.ix_(loop, loop)], B=lin.B[loop, 0], C_plant=lin.C[0, loop],
                   C_measured=lin.C[1, loop], labels=tuple(labels[i] for i in loop),
                   reference=(lin.A[np.ix_(ref, ref)], lin.B[ref, 1], tuple(labels[i] for i in ref)),
                   gamma=gamma, amplitude=amplitude, theta_y_star=critical_theta_y(d))

    def responses(self, omega) -> tuple[np.ndarray, np.ndarray]:
        """P(jω) and S(jω) P(jω), shaped like ``omega``."""
        omega = np.asarray(omega, dtype=float)
        eye = np.eye(self.A.shape[0])
        solved = np.linalg.solve(1j * omega.reshape(-1, 1, 1) * eye - self.A, np.broadcast_to(
            self.B[:, None], (omega.size, self.B.size, 1)))[..., 0]
        return (solved @ self.C_plant).reshape(omega.shape), (solved @ self.C_measured).reshape(omega.shape)

    @cached_property
    def dc_gain(self) -> float:
        """P(0), the plant's DC gain (2 for both plants of the founding example)."""
        return float(-self.C_plant @ np.linalg.solve(self.A, self.B))

    def operating_theta_r(self, theta_y):
        """θr on the operating line, where the loop's DC output ȳ equals r0: θr = (1 - P0 θy) / P0."""
        return (1.0 - self.dc_gain * np.asarray(theta_y)) / self.dc_gain

    def sensitivity(self, theta_r, theta_y, r0, omega, responses=None) -> np.ndarray:
        """E(jω): the error's response to the noise with the adaptation linearised about the frozen θ.

        ``responses`` = :meth:`responses` of ``omega`` (to reuse them).
        """
        p, sp = self.responses(omega) if responses is None else responses
        y_bar = self.dc_gain * theta_r * r0 / (1.0 - theta_y * self.dc_gain)
        k = r0**2 + y_bar * (2.0 * y_bar - r0)
        jw = 1j * np.asarray(omega)
        return jw / (jw + self.gamma * k * sp / (1.0 - theta_y * p))

    def drift(self, theta_r, theta_y, r0, omega, responses=None, *, first_order: bool = False):
        """The averaged adaptation (θr', θy') at frozen θ, for r = r0 and n = a sin(ω t).

        ``first_order=True`` leaves out the adaptation's own feedback on the
        noise (E = 1: plain frozen-θ averaging), to show what it adds.
        """
        p0 = self.dc_gain
        y_bar = p0 * theta_r * r0 / (1.0 - theta_y * p0)
        e_bar = y_bar - r0
        e2 = 1.0 if first_order else np.abs(self.sensitivity(theta_r, theta_y, r0, omega, responses))**2
        return -self.gamma * r0 * e_bar, -self.gamma * (e_bar * y_bar + 0.5 * self.amplitude**2 * e2)

    def operating_poles(self, theta_y, r0) -> np.ndarray:
        """Poles of the loop linearised at its operating point (θr on the operating line, ȳ = r0).

        The plant and sensor states with u = θy yp + 2 r0² ζ and the
        adaptation's one moving direction ζ' = -γ e (the other is neutral).
        Shaped ``broadcast(theta_y, r0).shape + (n + 1,)``.
        """
        theta_y, r0 = np.broadcast_arrays(np.asarray(theta_y, float), np.asarray(r0, float))
        n = self.A.shape[0]
        m = np.zeros(theta_y.shape + (n + 1, n + 1))
        m[..., :n, :n] = self.A + theta_y[..., None, None] * np.outer(self.B, self.C_plant)
        m[..., :n, n] = 2.0 * r0[..., None]**2 * self.B
        m[..., n, :n] = -self.gamma * self.C_measured
        return np.linalg.eigvals(m)

    def stable_interval(self, r0s, step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """For each r0: the highest and lowest θy in (θy*, 0] whose operating point is stable (NaN: none)."""
        theta_ys = np.arange(0.0, self.theta_y_star, -step)
        stable = np.all(self.operating_poles(theta_ys[None, :], np.asarray(r0s, float)[:, None]).real < 0, axis=-1)
        any_stable = stable.any(axis=1)
        upper = np.where(any_stable, theta_ys[np.argmax(stable, axis=1)], np.nan)
        lower = np.where(any_stable, theta_ys[stable.shape[1] - 1 - np.argmax(stable[:, ::-1], axis=1)], np.nan)
        return upper, lower

    def largest_stable_r0(self, lo: float, hi: float, tol: float = 1e-3) -> float:
        """The largest r0 with a stable operating point, by bisection: ``lo`` has one, ``hi`` has none."""
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.isfinite(self.stable_interval([mid])[0][0]) else (lo, mid)
        return 0.5 * (lo + hi)

    def flow(self, theta0, r0, omega, t1: float, dt: float = 0.05, *, max_move: float = 0.05,
             first_order: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Integrate the averaged adaptation from ``theta0`` = (θr, θy) to ``t1``.

        RK4, vectorised over the broadcast shape of ``theta0``, ``r0`` and
        ``omega``; each point takes steps of ``dt`` or less, so that θ moves at
        most ``max_move`` per step (near the edge of the stable interval the
        loop resonates with the noise, |E| is large and θy runs down fast).

        Returns
        -------
        theta : ndarray, ``(2, *shape)``
            θ at ``t1``.
        crossing : ndarray, ``shape``
            The first time θy < θy* (linear between steps), ``inf`` if not by ``t1``.
        """
        r0, omega = np.broadcast_arrays(np.asarray(r0, float), np.asarray(omega, float))
        shape = np.broadcast_shapes(r0.shape, *(np.shape(v) for v in theta0))
        r0, omega = np.broadcast_to(r0, shape), np.broadcast_to(omega, shape)
        theta = np.array([np.broadcast_to(np.asarray(v, float), shape) for v in theta0])
        responses = self.responses(omega)
        t = np.zeros(shape)
        crossing = np.where(theta[1] < self.theta_y_star, 0.0, np.inf)

        def rate(th):
            return np.array(self.drift(th[0], th[1], r0, omega, responses, first_order=first_order))

        with np.errstate(all="ignore"):        # a column that blew up reads NaN and stops below
            while True:
                k1 = rate(theta)
                speed = np.max(np.abs(k1), axis=0)
                h = np.minimum(np.minimum(dt, t1 - t), max_move / np.where(speed > 0, speed, np.inf))
                h = np.where(np.isfinite(speed) & (t < t1 * (1 - 1e-12)), h, 0.0)
                if not np.any(h > 0):
                    break
                k2 = rate(theta + 0.5 * h * k1)
                k3 = rate(theta + 0.5 * h * k2)
                k4 = rate(theta + h * k3)
                new = theta + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
                crossed = np.isinf(crossing) & (new[1] < self.theta_y_star)
                fraction = (theta[1] - self.theta_y_star) / (theta[1] - new[1])
                crossing = np.where(crossed, t + fraction * h, crossing)
                theta = np.where(h > 0, new, theta)
                t = t + h
        return theta, crossing

    def operating_point(self, r0: float, theta_y: float) -> dict[str, np.ndarray]:
        """``x0`` for the diagram at the operating point (r0, θy): θ on the operating line, the loop and
        the reference model at their DC steady state (an equilibrium when the noise is off)."""
        theta_r = float(self.operating_theta_r(theta_y))
        u = r0 * (theta_r + theta_y)                  # u = θr r0 + θy ȳ with ȳ = r0
        loop = -np.linalg.solve(self.A, self.B * u)
        a_ref, b_ref, ref_labels = self.reference
        x0 = {ADAPTER: np.array([theta_r, theta_y])}
        x0.update(dict(zip(self.labels, loop, strict=True)))
        x0.update(dict(zip(ref_labels, -np.linalg.solve(a_ref, b_ref * r0), strict=True)))
        return x0


@dataclass(frozen=True)
class Prediction:
    """What the averaging predicts on a grid (see the module docstring).

    ``time[i, j]``: the predicted burst time at (r0s[i], omegas[j]), 0 where
    the loop has no stable operating point, ``inf`` where none by ``t1``;
    ``crossing``: the averaged flow's θy* crossing time (``inf`` if none by
    ``t1``, NaN where there is no stable operating point to drift from);
    ``upper``, ``lower``: the stable interval of θy per r0 (NaN: none);
    ``r0_max``: the largest r0 with a stable operating point (NaN unless the
    grid has r0 on both sides of it).
    """

    r0s: np.ndarray
    omegas: np.ndarray
    t1: float
    time: np.ndarray
    crossing: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    theta_y_star: float
    r0_max: float

    @property
    def burst(self) -> np.ndarray:
        """Where a burst is predicted by ``t1``."""
        return self.time <= self.t1


def predicted(r0s, omegas, *, t1: float = 100.0, loop: AveragedLoop | None = None, dt: float = 0.05
              ) -> Prediction:
    """The averaging prediction on the grid ``r0s x omegas`` (vectorised: a few seconds for 48 x 48)."""
    loop = AveragedLoop.of() if loop is None else loop
    r0s, omegas = np.asarray(r0s, float), np.asarray(omegas, float)
    upper, lower = loop.stable_interval(r0s)
    has = np.isfinite(upper)                   # r0 with a stable operating point: the others burst at once
    r, w = np.meshgrid(r0s[has], omegas, indexing="ij")
    theta0 = np.zeros(2)                                      # the diagram's θ(0) (GradientAdapter's default)
    # Unstable at θy(0): the oscillation drives θy into the stable interval within seconds, so the
    # slow, averaged drift starts at its upper end, on the operating line.
    jump = upper[has] < theta0[1]
    start_y = np.where(jump, upper[has], theta0[1])[:, None] * np.ones_like(w)
    start_r = np.where(jump[:, None], loop.operating_theta_r(start_y), theta0[0])
    crossing = np.full((r0s.size, omegas.size), np.nan)
    crossing[has] = loop.flow((start_r, start_y), r, w, t1, dt)[1]
    time = np.where(has[:, None], crossing, 0.0)
    time = np.where(time <= t1, time, np.inf)
    r0_max = float("nan")
    if has.any() and not has.all():
        lo = r0s[has].max()
        beyond = r0s[~has & (r0s > lo)]
        if beyond.size:
            r0_max = loop.largest_stable_r0(lo, beyond.min())
    return Prediction(r0s, omegas, float(t1), time, crossing, upper, lower, loop.theta_y_star, r0_max)


def _edges(centres: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around grid centres (geometric midpoints on a log axis)."""
    c = np.log(centres) if log else centres
    mid = 0.5 * (c[1:] + c[:-1])
    edges = np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]]) if c.size > 1 else c + [-0.5, 0.5]
    return np.exp(edges) if log else edges


def _panel(ax, r0s, omegas, values, t1: float, predicted_times: np.ndarray, *, label: str, what: str):
    """One heat map: ``values`` (r0 x ω_n, ``inf`` = none by t1) in colour, hatched where none, and the
    averaging's ``predicted_times`` over it (the t1 boundary bold, 25/50/75 s dashed); returns the mesh
    and the legend handles."""
    from matplotlib import patheffects
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    bold = [patheffects.withStroke(linewidth=3.6, foreground="black")]
    thin = [patheffects.withStroke(linewidth=2.2, foreground="black")]
    x_edges, y_edges = _edges(r0s, False), _edges(omegas, True)
    none = ~np.isfinite(values)
    mesh = ax.pcolormesh(x_edges, y_edges, np.ma.masked_where(none, values).T, cmap="plasma", vmin=0.0,
                         vmax=t1)                            # pcolormesh: rows are y (ω_n)
    if none.any():                                           # pcolor's cells are polygons, which take a hatch
        ax.pcolor(x_edges, y_edges, np.ma.masked_where(~none, np.zeros_like(values)).T,
                  cmap=ListedColormap(["0.86"]), hatch="//", edgecolor="0.6", linewidth=0.0)
    handles = [Patch(facecolor="0.86", hatch="//", edgecolor="0.6", label=f"{what} by t = {t1:g} s")]
    field = np.where(np.isfinite(predicted_times), predicted_times, 2 * t1).T
    if r0s.size > 1 and omegas.size > 1 and field.min() < t1 < field.max():
        ax.contour(r0s, omegas, field, levels=[t1], colors="white", linewidths=2.0).set(path_effects=bold)
        handles.append(Line2D([], [], color="white", linewidth=2.0, path_effects=bold,
                              label=f"averaging: {label} by {t1:g} s on the coloured side"))
        levels = [level for level in (25, 50, 75) if level < t1 and field.min() < level < field.max()]
        if levels:
            lines = ax.contour(r0s, omegas, field, levels=levels, colors="white", linewidths=0.9,
                               linestyles="--")
            lines.set(path_effects=thin)
            ax.clabel(lines, fmt="%g s", fontsize=7)
            handles.append(Line2D([], [], color="white", linewidth=0.9, linestyle="--", path_effects=thin,
                                  label=f"averaging: predicted {label} time"))
    ax.plot(*S4_POINT, marker="*", markersize=16, color="white", markeredgecolor="black", linestyle="none")
    ax.set_yscale("log")
    ax.set(xlim=(x_edges[0], x_edges[-1]), ylim=(y_edges[0], y_edges[-1]), xlabel="reference amplitude r0 (-)",
           ylabel="noise frequency ω_n (rad/s)")
    return mesh, handles


def plot(r0s, omegas, times, crossings, prediction: Prediction, t1: float, path: Path) -> None:
    """The map: burst times with the prediction over them (left); when θy reaches θy*, simulated and
    averaged (right: what the averaging gets right, and so what the burst adds)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, (left, right) = plt.subplots(1, 2, figsize=(15, 7), layout="constrained", sharey=True)
    mesh, handles = _panel(left, r0s, omegas, times, t1, prediction.time, label="burst", what="no burst")
    left.set_title(f"Burst time: first |e| > {BURST_LEVEL:g} after t = {SETTLED:g} s, or divergence")
    crossing = np.where(np.isnan(prediction.crossing), 0.0, prediction.crossing)   # no operating point: at once
    _, more = _panel(right, r0s, omegas, crossings, t1, crossing, label="θy < θy*", what="θy stays above θy*")
    right.set_title(f"When θy first falls below θy* = {prediction.theta_y_star:.2f} (the frozen loop's edge)")
    right.set_ylabel("")
    fig.colorbar(mesh, ax=[left, right], label="time (s)", shrink=0.9)
    for ax in (left, right):
        if np.isfinite(prediction.r0_max):
            ax.axvline(prediction.r0_max, color="cyan", linestyle=":", linewidth=1.8)
    extra = [Line2D([], [], marker="*", markersize=12, color="white", markeredgecolor="black", linestyle="none",
                    label=f"S4 (r0 = {S4_POINT[0]:g}, ω_n = {S4_POINT[1]:g} rad/s)")]
    if np.isfinite(prediction.r0_max):
        extra.append(Line2D([], [], color="cyan", linestyle=":", linewidth=1.8,
                            label=f"no stable operating point for r0 > {prediction.r0_max:.2f}"))
    left.legend(handles=handles + extra, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize=8,
                frameon=False)
    right.legend(handles=more, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize=8,
                 frameon=False)
    fig.suptitle("Rohrs' example over reference amplitude and noise frequency (truth plant, γ = 3.35, r = r0, "
                 "n = 0.5 sin ω_n t, θ(0) = 0)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _executor(scheduler: str | None, workers: int | None):
    """``(client, close)``: a Dask client for ``--scheduler`` / ``--workers``, or ``(None, no-op)``."""
    if scheduler is None and workers is None:
        return None, lambda: None
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:          # dask is an optional extra
        raise OptionalDependencyError('rohrs_map: --scheduler/--workers need Dask: pip install -e ".[distributed]"') from exc
    if scheduler is not None:
        client = Client(scheduler)
        return client, client.close
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True)
    client = Client(cluster)

    def close():
        client.close()
        cluster.close()

    return client, close


def _seconds(t: float) -> str:
    return f"t = {t:.1f} s" if np.isfinite(t) else "none"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for rohrs_map.png (default: figures/)")
    parser.add_argument("--n", type=int, default=48, help="grid points per axis (default: 48)")
    parser.add_argument("--t1", type=float, default=100.0, help="simulated time per point, s (default: 100)")
    parser.add_argument("--backend", default="auto", choices=("python", "numba", "auto"),
                        help="simulate's backend (default auto: compiled where the diagram traces, else the reference)")
    cluster = parser.add_mutually_exclusive_group()
    cluster.add_argument("--scheduler", metavar="ADDRESS", help="run on the Dask cluster at ADDRESS")
    cluster.add_argument("--workers", type=int, metavar="K", help="start a LocalCluster of K worker processes")
    args = parser.parse_args(argv)
    if args.n < 2:
        raise ParameterError(f"rohrs_map: --n got {args.n}, expected at least 2 points per axis", name="n",
                             value=args.n)
    if not args.t1 > SETTLED:
        raise ParameterError(f"rohrs_map: --t1 got {args.t1:g}, expected more than the {SETTLED:g} s before a "
                             "burst counts", name="t1", value=args.t1)
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"rohrs_map: --workers got {args.workers}, expected at least 1", name="workers",
                             value=args.workers)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    r0s, omegas = axes(args.n)

    client, close = _executor(args.scheduler, args.workers)
    where = (f"on {args.scheduler}" if args.scheduler else f"on a LocalCluster of {args.workers} workers"
             if args.workers else "locally") + f" ({args.backend} backend)"
    try:
        start = time.perf_counter()
        res = sweep(r0s, omegas, t1=args.t1, executor=client, progress="auto", backend=args.backend)
        wall = time.perf_counter() - start
    finally:
        close()
    shape = (r0s.size, omegas.size)
    times = np.asarray(burst_times(res)).reshape(shape)
    print(f"sweep: {args.n} x {args.n} = {r0s.size * omegas.size} runs of {args.t1:g} s {where}: "
          f"wall time {wall:.1f} s")
    burst = np.isfinite(times)
    print(f"burst by t = {args.t1:g} s at {burst.mean():.1%} of the points "
          f"(r0 in [{r0s[0]:g}, {r0s[-1]:g}], ω_n in [{omegas[0]:g}, {omegas[-1]:g}] rad/s)")

    start = time.perf_counter()
    loop = AveragedLoop.of()
    prediction = predicted(r0s, omegas, t1=args.t1, loop=loop)
    print(f"averaging prediction: {time.perf_counter() - start:.1f} s; θy* = {loop.theta_y_star:.2f}; "
          f"no stable operating point for r0 > {prediction.r0_max:.3f}")
    print(f"prediction agrees (burst by t1 or not) at {np.mean(prediction.burst == burst):.1%} of the points "
          f"(burst predicted, none simulated: {np.mean(prediction.burst & ~burst):.1%}; "
          f"the reverse: {np.mean(~prediction.burst & burst):.1%})")
    simulated = np.asarray(crossing_times(res, loop.theta_y_star)).reshape(shape)
    both = np.isfinite(simulated) & np.isfinite(prediction.crossing)
    if both.any():
        gap = np.median(np.abs(prediction.crossing[both] - simulated[both]))
        print(f"θy reaches θy*: averaged vs simulated time, median |difference| {gap:.1f} s over the "
              f"{both.sum()} points where both get there by t1")
    i, j = np.argmin(np.abs(r0s - S4_POINT[0])), np.argmin(np.abs(omegas - S4_POINT[1]))
    print(f"nearest grid point to S4, (r0, ω_n) = ({r0s[i]:.2f}, {omegas[j]:.2f}): burst at "
          f"{_seconds(times[i, j])}, predicted {_seconds(prediction.time[i, j])}")
    path = out / "rohrs_map.png"
    plot(r0s, omegas, times, simulated, prediction, args.t1, path)
    print(f"figure written to {path}")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
