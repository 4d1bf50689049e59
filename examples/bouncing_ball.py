"""A bouncing ball: state events with a reset, and the Zeno accumulation of its impacts.
=====================================================================================

The ball of the hybrid issue (a ``Block`` with ``add_event``): height h and
velocity v, h'' = -g, and at every impact (h falls through 0) v <- -e v,
with restitution e = 0.8, dropped from h0 = 1 m. Analytically the first
impact is at t1 = sqrt(2 h0 / g), the ball then leaves the ground at
v1 = e sqrt(2 g h0), e² v1, ..., so that the k-th flight lasts
2 e^k sqrt(2 g h0) / g and the impacts accumulate at

    t_inf = t1 (1 + e) / (1 - e)   (4.0637 s here),

infinitely many impacts in finite time: a Zeno execution. Two runs:

* to t = 3.5 s, before the accumulation: status ``"success"``, every
  impact in ``res.events``;
* to t = 6 s, past it: blockflow stops the run at the accumulation with
  status ``"zeno"`` and a message naming the event, keeping everything up
  to there (no hang, no endless sequence of ever shorter steps).

Both runs' impact times are compared with the analytic sequence.

Run ``python examples/bouncing_ball.py --out figures`` (about a second)
to print the comparison and write ``bouncing_ball.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from blockflow import Block, Diagram, SimulationResult, register_block, simulate

H0, E, G = 1.0, 0.8, 9.81
OPTIONS = dict(rtol=1e-10, atol=1e-12)


@register_block          # a file may name it: blockflow.save / load
class Ball(Block):
    """A ball bouncing on the ground: ``h'' = -g``; at ``h = 0`` falling, ``v <- -e v``.

    Ports
    -----
    h : output, width 1, ``depends_on=()``: the height

    States
    ------
    x : continuous, 2 elements ``[h, v]``, initial ``[h0, 0]``

    Parameters
    ----------
    h0 : initial height (constructor argument)
    e : restitution coefficient, 0 < e < 1
    g : gravity

    Notes
    -----
    Event ``impact`` (direction -1, guard ``h``): the velocity is reversed
    and scaled by ``e``, the height kept.
    """

    def __init__(self, h0: float = H0, e: float = E, g: float = G) -> None:
        super().__init__()
        self.add_output("h", 1, depends_on=())
        self.add_state("x", 2, initial=[h0, 0.0])
        self.add_param("e", e, positive=True)
        self.add_param("g", g, positive=True)
        self.add_event("impact", direction=-1)

    def output(self, t, x, u, p):
        return {"h": x[:1]}

    def deriv(self, t, x, u, p):
        return np.stack([x[1], -p["g"] * np.ones_like(x[1])])

    def guards(self, t, x, u, p):
        return {"impact": x[0]}

    def on_event(self, t, x, u, p, name):
        return np.stack([x[0], -p["e"] * x[1]])

    def describe(self) -> str:
        return "h'' = -g, v <- -e v at h = 0"


def ball_diagram(h0: float = H0, e: float = E, g: float = G) -> Diagram:
    """A diagram of one ball (block ``ball``, event ``ball.impact``)."""
    d = Diagram()
    d.add("ball", Ball(h0, e, g))
    return d


def analytic_impacts(n: int, h0: float = H0, e: float = E, g: float = G) -> np.ndarray:
    """The first ``n`` impact times: t1 = sqrt(2 h0/g), then flights of 2 e^k sqrt(2 g h0)/g."""
    t1 = np.sqrt(2 * h0 / g)
    flights = 2 * e ** np.arange(1, n) * np.sqrt(2 * g * h0) / g
    return t1 + np.concatenate([[0.0], np.cumsum(flights)])


def zeno_time(h0: float = H0, e: float = E, g: float = G) -> float:
    """Where the impacts accumulate: t1 (1 + e) / (1 - e)."""
    return float(np.sqrt(2 * h0 / g) * (1 + e) / (1 - e))


def impacts(res: SimulationResult) -> np.ndarray:
    """The impact times of a run, from ``res.events``."""
    return np.array([ev.t for ev in res.events if ev.name == "ball.impact"])


def run(t_end: float, n_plot: int = 4001) -> SimulationResult:
    """The ball from 0 to ``t_end`` (recorded on a grid of ``n_plot`` times for the figure)."""
    return simulate(ball_diagram(), (0, t_end), t_eval=np.linspace(0, t_end, n_plot), **OPTIONS)


def plot(short: SimulationResult, long: SimulationResult, path: Path) -> None:
    """Height with the impacts marked, and the impact times against the analytic ones."""
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(9, 10), layout="constrained")
    t_inf = zeno_time()
    long.plot("ball.h", ax=ax1, labels=["height h (run to t = 6: stops as Zeno)"], ylabel="h [m]", color="C0")
    ax1.plot(short.t, short.signal("ball.h")[0], color="C1", linestyle="--", linewidth=1.0,
             label=f"height h (run to t = {short.t[-1]:g}: success)")
    t_long = impacts(long)
    ax1.plot(t_long, np.zeros_like(t_long), "v", color="C3", markersize=4, label="impacts (res.events)")
    ax1.axvline(t_inf, color="k", linestyle=":", label=f"accumulation point t∞ = {t_inf:.4f} s")
    ax1.axvline(long.t_stop, color="C3", linestyle="--", linewidth=0.8,
                label=f"run stopped: status '{long.status}' at t = {long.t_stop:.6f}")
    ax1.set(title=f"Bouncing ball, e = {E}, h0 = {H0} m: {t_long.size} impacts before the Zeno stop",
            xlabel="t [s]")
    ax1.legend(loc="upper right", fontsize=8)

    k = np.arange(1, t_long.size + 1)
    exact = analytic_impacts(t_long.size)
    t_short = impacts(short)
    ax2.semilogy(k, np.maximum(np.abs(t_long - exact), 1e-17), "o", markersize=3,
                 label="run to t = 6 (Zeno stop)")
    ax2.semilogy(k[:t_short.size], np.maximum(np.abs(t_short - exact[:t_short.size]), 1e-17), "x",
                 label=f"run to t = {short.t[-1]:g}")
    ax2.set(title="Impact times against the analytic sequence", xlabel="impact k",
            ylabel="|t_k - t_k analytic| [s]")
    ax2.legend(loc="upper left", fontsize=8)

    flights = np.diff(t_long)
    ax3.semilogy(k[1:], flights, "o", markersize=3, label="flight time t_(k+1) - t_k (simulated)")
    ax3.semilogy(k[1:], np.diff(exact), "-", color="k", linewidth=0.8,
                 label="2 e^k sqrt(2 g h0) / g (analytic)")
    ax3.set(title="Flights shrink geometrically (ratio e): the impacts accumulate", xlabel="impact k",
            ylabel="flight time [s]")
    ax3.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG figure (default: figures/)")
    parser.add_argument("--quick", action="store_true", help="a coarser recording grid (the same runs)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n_plot = 801 if args.quick else 4001

    short = run(3.5, n_plot)
    long = run(6.0, n_plot)
    t_inf = zeno_time()
    for res, span in ((short, 3.5), (long, 6.0)):
        t = impacts(res)
        error = np.max(np.abs(t - analytic_impacts(t.size)))
        print(f"to t = {span:g}: status {res.status!r}, {t.size} impacts, max |t_k - analytic| = {error:.1e} s")
        print(f"    message: {res.message}")
    t = impacts(long)
    print(f"Zeno stop at t = {long.t_stop:.9f} (last impact {t[-1]:.9f}); accumulation point t∞ = {t_inf:.9f}, "
          f"{t_inf - long.t_stop:.2e} s later; last flight {t[-1] - t[-2]:.2e} s")
    print("  k   simulated t_k       analytic t_k")
    exact = analytic_impacts(t.size)
    for i in (*range(5), t.size - 1):
        print(f"{i + 1:3d}   {t[i]:.15f}   {exact[i]:.15f}")
    plot(short, long, out / "bouncing_ball.png")
    print(f"figure written to {out}/bouncing_ball.png")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
