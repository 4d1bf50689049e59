"""Rohrs' example, linearised: why the adaptive loop with the truth plant bursts.
==============================================================================

Freeze the adaptation (γ = 0) with θ at a drifted value and linearise the
MRAC diagram of ``examples/mrac.py``: what is left is the fixed-gain loop
``u = θr r + θy yp`` around the plant. With the nominal plant 2/(s+1) that
loop is stable for every θy < 0.5; with the truth plant
2/(s+1) · 229/(s²+30s+229) (the same diagram after a one-line plant swap,
5 -> 7 states) a pair of closed-loop poles crosses into the right half plane
once θy drifts below about -17, at about 16 rad/s -- right where the
"noise" n = 0.5 sin(16.1 t) sits. The S4 simulation shows θy reaching that
value shortly before the burst.

Run ``python examples/rohrs_linear_analysis.py --out figures``: it prints a
summary and writes ``rohrs_linear_analysis.png`` (closed-loop poles as θy
drifts, the stability margin, and θy(t) in the S4 run).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import control as ct
import numpy as np

if __package__ in (None, ""):       # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from blockflow import linearize, simulate  # noqa: E402
from blocks import TransferFunction  # noqa: E402
from examples.mrac import NOMINAL_PLANT, TRUTH_PLANT, rohrs_diagram  # noqa: E402

ADAPTER = "feedback_loop.parameter_estimates"
FROZEN = {f"{ADAPTER}.gamma": 0.0}          # no adaptation: θ stays where x puts it
PLANT = "feedback_loop.plant_model"


def frozen_loop(d, theta):
    """The linearised diagram with θ frozen at ``theta``, from r into the loop to yp."""
    return linearize(d, x={ADAPTER: theta}, inputs=["feedback_loop.r"], outputs=["feedback_loop.yp"],
                     params=FROZEN)


def restrict(lin, prefix: str) -> ct.StateSpace:
    """The part of ``lin`` on the states of ``prefix``.

    With γ = 0 the θ rows of A are zero and nothing in the control loop reads
    the sensor or the reference model, so A is block triangular and these
    states carry the loop's poles (and, for a channel into the plant, its
    whole transfer function)."""
    idx = [i for i, label in enumerate(lin.state_labels) if label.startswith(prefix + ".")]
    return ct.ss(lin.A[np.ix_(idx, idx)], lin.B[idx], lin.C[:, idx], lin.D)


def loop_poles(d, theta_y: float, theta_r: float = 1.5) -> np.ndarray:
    return restrict(frozen_loop(d, [theta_r, theta_y]), PLANT).poles()


def critical_theta_y(d, lo: float = -1.0, hi: float = -40.0, tol: float = 1e-6) -> float:
    """The θy at which the frozen loop's rightmost pole crosses the imaginary axis (bisection)."""
    def growth(theta_y):
        return np.max(loop_poles(d, theta_y).real)

    if growth(lo) >= 0 or growth(hi) < 0:
        return float("nan")
    while lo - hi > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if growth(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def loop_margins(d, theta_y: float, theta_r: float = 1.5):
    """Gain and phase margins of the loop broken at the plant input.

    The linearisation input ``plant_model.u`` cuts that wire; the control
    output ``u = θr r + θy yp`` then returns θy P(s) du, a positive-feedback
    loop, so the negative-feedback loop gain is L = -θy P.
    """
    lin = linearize(d, x={ADAPTER: [theta_r, theta_y]}, inputs=[f"{PLANT}.u"], outputs=["feedback_loop.control.y"],
                    params=FROZEN)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gm, pm, wcg, wcp = ct.margin(-restrict(lin, PLANT))
    return gm, pm, wcg


def burst(res, critical: float):
    """From the S4 run: when θy first passes ``critical``, and when tracking is lost (|e| > 1 after t = 10)."""
    theta = res.state(ADAPTER)
    e = res.signal("feedback_loop.error.y")[0]
    cross = int(np.argmax(theta[1] < critical)) if np.any(theta[1] < critical) else None
    lost = np.nonzero((np.abs(e) > 1.0) & (res.t > 10.0))[0]
    return (None if cross is None else (res.t[cross], theta[:, cross]),
            None if lost.size == 0 else (res.t[lost[0]], theta[:, lost[0]]))


def plot(theta_ys, poles, critical, margins, res, crossing, lost, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
    pts = np.concatenate(poles)
    colors = np.repeat(theta_ys, [p.size for p in poles])
    sc = ax1.scatter(pts.real, pts.imag, c=colors, cmap="viridis", s=10)
    ax1.axvline(0.0, color="k", linewidth=0.8)
    fig.colorbar(sc, ax=ax1, label="θy (frozen)")
    ax1.set(title="Frozen-θ closed-loop poles, truth plant", xlabel="Re s", ylabel="Im s")
    growth = [np.max(p.real) for p in poles]
    ax2.plot(theta_ys, growth, label="max Re(pole)")
    ax2.plot(theta_ys, [20 * np.log10(m) for m in margins], label="gain margin (dB)")
    ax2.axhline(0.0, color="k", linewidth=0.8)
    ax2.axvline(critical, color="C3", linestyle="--", label=f"θy* = {critical:.2f}")
    ax2.set(title="Stability of the frozen loop", xlabel="θy", ylabel="1/s  |  dB")
    ax2.invert_xaxis()
    ax2.legend(loc="best")
    ax3.plot(res.t, res.state(ADAPTER)[1], label="θy(t), S4")
    ax3.axhline(critical, color="C3", linestyle="--", label="θy* (frozen loop unstable below)")
    if crossing:
        ax3.axvline(crossing[0], color="C3", linewidth=0.8, label=f"θy = θy* at t = {crossing[0]:.1f}")
    if lost:
        ax3.axvline(lost[0], color="k", linewidth=0.8, label=f"burst (|e| > 1) at t = {lost[0]:.1f}")
    ax3.set(title="Parameter drift in the S4 simulation", xlabel="t", ylabel="θy",
            ylim=(min(-25.0, critical * 1.4), 2.0))
    ax3.legend(loc="lower left", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG figure (default: figures/)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    d = rohrs_diagram(NOMINAL_PLANT)
    nominal = frozen_loop(d, [1.5, -1.0])
    print(f"nominal plant: {nominal.nstates} states; frozen loop at θ = (1.5, -1): poles "
          f"{np.round(restrict(nominal, PLANT).poles().real, 6)} (the reference model's -3); "
          f"stable for every θy < 0.5 (pole at 2 θy - 1)")

    d.replace(PLANT, TransferFunction(TRUTH_PLANT))          # the one-line plant swap
    theta_ys = np.linspace(-1.0, -20.0, 39)
    poles = [loop_poles(d, ty) for ty in theta_ys]
    reference = [ct.feedback(TRUTH_PLANT, ty, sign=1).poles() for ty in theta_ys]
    deviation = max(np.max(np.abs(np.sort_complex(p) - np.sort_complex(r))) for p, r in zip(poles, reference,
                                                                                           strict=True))
    critical = critical_theta_y(d)
    routh = (229.0 - 31.0 * 259.0) / 458.0                   # a b > c for s^3 + 31 s^2 + 259 s + (229 - 458 θy)
    at = loop_poles(d, critical)
    omega = np.max(np.abs(at[np.abs(at.real) < 1e-3].imag)) if np.any(np.abs(at.real) < 1e-3) else float("nan")
    print(f"truth plant: {frozen_loop(d, [1.5, -1.0]).nstates} states; frozen-loop poles match "
          f"control.feedback(P, θy, sign=+1) to {deviation:.1e}")
    print(f"frozen loop unstable for θy < θy* = {critical:.4f} (Routh-Hurwitz: {routh:.4f}); "
          f"the poles cross at ±{omega:.2f}j rad/s, next to the 16.1 rad/s of n(t)")
    print("   θy    rightmost poles            gain margin   phase margin")
    margins = []
    for ty in theta_ys:
        margins.append(loop_margins(d, ty)[0])
    for ty in (-1.0, -5.0, -10.0, -15.0, -17.0, -18.0, -20.0):
        p = loop_poles(d, ty)
        top = p[np.argmax(p.real)]
        gm, pm, _ = loop_margins(d, ty)
        print(f"{ty:7.1f}   {top.real:+8.3f} ± {abs(top.imag):6.3f}j      {gm:8.3f}      {pm:8.1f}°")

    res = simulate(d, (0, 100), rtol=1e-8, atol=1e-10)          # S4, run on past the burst
    crossing, lost = burst(res, critical)
    if crossing:
        print(f"S4 simulation: θy first passes θy* at t = {crossing[0]:.2f} (θ = ({crossing[1][0]:.2f}, "
              f"{crossing[1][1]:.2f}))")
    if lost:
        print(f"               tracking is lost (|e| > 1) at t = {lost[0]:.2f}, θy = {lost[1][1]:.2f}; "
              f"{res.status} at t = {res.t_stop:.2f}")
    plot(theta_ys, poles, critical, margins, res, crossing, lost, out / "rohrs_linear_analysis.png")
    print(f"figure written to {out}/rohrs_linear_analysis.png")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
