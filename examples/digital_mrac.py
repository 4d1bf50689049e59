"""Digital MRAC: Rohrs' S4 with the control and adaptation laws sampled every h and an actuator limit.
===================================================================================================

The loop is the founding example's (``examples/mrac.py``, ``docs/mrac.md``),
taken from ``rohrs_diagram(TRUTH_PLANT)`` and edited, never rewritten:

* sampled: ``ZeroOrderHold(h)`` blocks on the plant input and on the two
  inputs of the adaptation law (the error e and the regressor [r, ŷ]). The
  plant sees the zero-order-held control u[k] = θ[k]ᵀ [r, yp(t_k)], and θ
  integrates the held product between hits, so that exactly

      θ[k+1] = θ[k] - γ h e[k] [r, ŷ[k]]

  (the gradient law sampled with forward Euler): a digital controller;
* limited: ``Saturation(-10, 10)`` in front of the plant (after the hold),
  ``|u| <= 10``, ten times the steady-state control u = 1 and below the peaks
  ``|u| ≈ 17`` of the adaptation transient, so it acts both early and at the
  burst.

Rohrs' S4 (r = 2, n = 0.5 sin 16.1t, γ = 3.35) is run for the continuous
loop and for h = 0.01 and 0.05, each with and without the limit. The burst
time is the criterion of ``examples/rohrs_linear_analysis.py``: the first
time after the initial transient (t > 10 s) that tracking is lost,
``|e| = |ŷ - ym| > 1``; a run that diverges before t = 10 bursts in the
transient (its divergence time), and one whose ``|e|`` still exceeds 1 in
[5, 10] never tracks. For each sample period the table also gives θy*(h),
the θy below which the loop with θ frozen is unstable (the truth plant
discretised with a ZOH, ``control.sample_system``, in positive feedback
with θy; for the continuous loop ``rohrs_linear_analysis``'s -17.03), and when θy
first passes it.

Each runs to t = 80 (past the continuous bursts) at rtol 1e-7, atol 1e-9
(the table is the same, to the digits printed, with rtol 1e-8, atol 1e-10). Run
``python examples/digital_mrac.py --out figures`` (1 to 1.5 min; a
sampled run restarts the solver at each of its 8,000 or 1,600 hits) to
print the table and write ``digital_mrac.png``; ``--quick`` is a smoke run
(the continuous loop and h = 0.05 to t = 30 at rtol 1e-6, under 10 s).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import control as ct
import numpy as np

if __package__ in (None, ""):       # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from blockflow import Diagram, SimulationResult, simulate  # noqa: E402
from blocks import Saturation, ZeroOrderHold  # noqa: E402
from examples.mrac import TRUTH_PLANT, rohrs_diagram  # noqa: E402

PERIODS = (None, 0.01, 0.05)        # None: the continuous loop
QUICK_PERIODS = (None, 0.05)        # --quick: the cheap ones (h = 0.01 costs 10,000 restarts per 100 s)
LIMIT = 10.0                        # the actuator limit |u| <= LIMIT
SETTLE = 10.0                       # the end of the initial transient
LOST = 1.0                          # tracking is lost when |e| exceeds this
LOOP = "feedback_loop"
ADAPTER = f"{LOOP}.parameter_estimates"
ERROR = f"{LOOP}.error.y"
OUTPUT = f"{LOOP}.plant_model.y"


def digital_rohrs_diagram(h: float | None = None, limit: float | None = None, plant=TRUTH_PLANT) -> Diagram:
    """``examples.mrac.rohrs_diagram(plant)`` sampled every ``h`` (None: continuous), actuator clipped to ±``limit``.

    The loop subsystem is copied and edited: a ``ZeroOrderHold(h)`` between
    the control law and the plant (``control_hold``) and on the adaptation
    law's inputs e and [r, ŷ] (``error_hold``, ``regressor_hold``); a
    ``Saturation(-limit, limit)`` (``actuator``) right in front of the plant.
    """
    d = rohrs_diagram(plant)
    loop = d.blocks[LOOP].copy()
    source = loop.disconnect("plant_model.u")              # the control law's output, "control.y"
    if h is not None:
        loop.add("control_hold", ZeroOrderHold(h))
        loop.connect(source, "control_hold.u")
        source = "control_hold.y"
        for port, hold, width in (("e", "error_hold", 1), ("w", "regressor_hold", 2)):
            feed = loop.disconnect(f"parameter_estimates.{port}")
            loop.add(hold, ZeroOrderHold(h, width=width))
            loop.connect(feed, f"{hold}.u")
            loop.connect(f"{hold}.y", f"parameter_estimates.{port}")
    if limit is not None:
        loop.add("actuator", Saturation(-limit, limit))
        loop.connect(source, "actuator.u")
        source = "actuator.y"
    loop.connect(source, "plant_model.u")
    d.replace(LOOP, loop)
    return d


def critical_theta_y(h: float | None, plant=TRUTH_PLANT, lo: float = 0.0, hi: float = -40.0,
                     tol: float = 1e-6) -> float:
    """θy*(h): below it the loop u = θr r + θy yp with θ frozen is unstable (bisection).

    The plant is discretised with a zero-order hold at ``h``
    (``control.sample_system``; the continuous plant for ``h=None``) and put
    in positive feedback with θy; unstable means a pole in the right half
    plane (outside the unit circle).
    """
    sys_ = plant if h is None else ct.sample_system(plant, h, method="zoh")

    def growth(theta_y: float) -> float:
        poles = ct.feedback(sys_, theta_y, sign=1).poles()
        return float(np.max(poles.real) if h is None else np.max(np.abs(poles)) - 1.0)

    if growth(lo) >= 0 or growth(hi) < 0:
        return float("nan")
    while lo - hi > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if growth(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def first_above(t: np.ndarray, v: np.ndarray, level: float, after: float = -np.inf) -> float | None:
    """The first time after ``after`` that ``v`` exceeds ``level`` (linear between samples), or None."""
    above = (v > level) & (t > after)
    if not above.any():
        return None
    i = int(np.argmax(above))
    if i == 0 or t[i - 1] <= after or v[i - 1] > level:
        return float(t[i])
    return float(t[i - 1] + (level - v[i - 1]) / (v[i] - v[i - 1]) * (t[i] - t[i - 1]))


@dataclass
class Burst:
    """When (and how) a run loses tracking; see the module docstring.

    ``kind`` is ``"tracking lost"`` (``t``: the first |e| > 1 after t = 10),
    ``"in the transient"`` (``t``: the divergence time, before t = 10),
    ``"never tracks"`` (|e| > 1 somewhere in [5, 10]: not settled after the
    transient; ``t`` None) or
    ``"none"`` (tracking kept to the end; ``t`` None).
    """

    t: float | None
    kind: str


def burst(res: SimulationResult) -> Burst:
    """The burst of one run (the criterion of the module docstring)."""
    if res.status == "diverged" and res.t_stop <= SETTLE:
        return Burst(float(res.t_stop), "in the transient")
    t, e = res.t, np.abs(res.signal(ERROR)[0])
    if np.max(e[(t >= SETTLE / 2) & (t <= SETTLE)]) > LOST:
        return Burst(None, "never tracks")
    lost = first_above(t, e, LOST, after=SETTLE)
    return Burst(lost, "tracking lost") if lost is not None else Burst(None, "none")


@dataclass
class Variant:
    """One run of the comparison: its sample period, limit, result and measurements."""

    h: float | None
    limit: float | None
    res: SimulationResult
    critical: float               # θy*(h)
    crossing: float | None        # when θy first passes θy*(h)
    burst: Burst

    @property
    def name(self) -> str:
        rate = "continuous" if self.h is None else f"h = {self.h:g}"
        return rate + ("" if self.limit is None else f", |u| <= {self.limit:g}")

    @property
    def ending(self) -> str:
        if self.res.status == "diverged":
            return f"diverged at t = {self.res.t_stop:.2f}"
        late = self.res.t > SETTLE
        return (f"{self.res.status} to t = {self.res.t_stop:g}, after t = {SETTLE:g} "
                f"yp in [{np.min(self.res.signal(OUTPUT)[0][late]):.2f}, {np.max(self.res.signal(OUTPUT)[0][late]):.2f}]")


def compare(periods=PERIODS, limits=(None, LIMIT), t_end: float = 80.0, rtol: float = 1e-7,
            atol: float = 1e-9) -> list[Variant]:
    """Run S4 for every sample period (None: continuous) and limit (None: unlimited); measure each run."""
    variants = []
    for h in periods:
        critical = critical_theta_y(h)
        for limit in limits:
            res = simulate(digital_rohrs_diagram(h, limit), (0, t_end), rtol=rtol, atol=atol)
            theta_y = res.state(ADAPTER)[1]
            variants.append(Variant(h, limit, res, critical, first_above(res.t, -theta_y, -critical),
                                    burst(res)))
    return variants


def table(variants: list[Variant]) -> str:
    """The burst times as a text table."""
    def num(v):
        return "-" if v is None else f"{v:.2f}"

    lines = [f"{'S4 variant':22} {'θy*(h)':>8} {'θy < θy* at':>12} {'burst':>8}  {'(criterion)':18} end of the run"]
    for v in variants:
        lines.append(f"{v.name:22} {v.critical:8.2f} {num(v.crossing):>12} {num(v.burst.t):>8}  "
                     f"{'(' + v.burst.kind + ')':18} {v.ending}")
    return "\n".join(lines)


def plot(variants: list[Variant], path: Path) -> None:
    """One figure: tracking for each variant (a grid, rates by row, limit by column) and θy for all."""
    import matplotlib.pyplot as plt

    periods = list(dict.fromkeys(v.h for v in variants))
    limits = list(dict.fromkeys(v.limit for v in variants))
    fig = plt.figure(figsize=(6.2 * len(limits), 3.0 * len(periods) + 3.6), layout="constrained")
    grid = fig.add_gridspec(len(periods) + 1, len(limits), height_ratios=[1.0] * len(periods) + [1.3])
    t_end = max(v.res.t[-1] for v in variants)
    for v in variants:
        ax = fig.add_subplot(grid[periods.index(v.h), limits.index(v.limit)])
        v.res.plot(["reference_model.y", OUTPUT], ax=ax, labels=["reference model ym", "plant output yp"],
                   ylabel="output", linewidth=0.8)
        if v.burst.t is not None:
            ax.axvline(v.burst.t, color="C3", linestyle="--",
                       label=f"burst, t = {v.burst.t:.2f}" + (" (diverged)" if v.burst.kind != "tracking lost"
                                                              else " (|e| > 1)"))
        verdict = {"tracking lost": f"tracking lost at t = {v.burst.t or 0:.2f}",
                   "in the transient": f"diverges in the transient, t = {v.burst.t or 0:.2f}",
                   "never tracks": "never tracks (bounded)", "none": "tracks to the end"}[v.burst.kind]
        ax.set(title=f"{v.name}: {verdict}", xlabel="t [s]", xlim=(0, t_end), ylim=(-3.5, 5.0))
        ax.legend(loc="lower center", fontsize=8, ncol=3)
    ax = fig.add_subplot(grid[-1, :])
    colors = {h: f"C{i}" for i, h in enumerate(periods)}
    for v in variants:
        ax.plot(v.res.t, v.res.state(ADAPTER)[1], color=colors[v.h], linestyle="-" if v.limit is None else ":",
                label=f"θy, {v.name}")
    for h in periods:
        critical = next(v.critical for v in variants if v.h == h)
        ax.axhline(critical, color=colors[h], linestyle="--", linewidth=0.8,
                   label=f"θy*({'continuous' if h is None else f'h = {h:g}'}) = {critical:.2f}")
    ax.set(title="Parameter drift θy and the frozen-loop stability limit θy*(h)", xlabel="t [s]", ylabel="θy",
           xlim=(0, t_end), ylim=(-45.0, 2.0))
    ax.legend(loc="lower left", fontsize=8, ncol=3)
    fig.suptitle("Rohrs' S4, digital: control and adaptation sampled every h (ZOH), actuator limit |u| <= "
                 f"{LIMIT:g}")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG figure (default: figures/)")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke run: the continuous loop and h = 0.05 only, to t = 30, rtol 1e-6")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    options = dict(periods=QUICK_PERIODS, t_end=30.0, rtol=1e-6, atol=1e-8) if args.quick else {}
    variants = compare(**options)
    print(table(variants))
    plot(variants, out / "digital_mrac.png")
    print(f"figure written to {out}/digital_mrac.png")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
