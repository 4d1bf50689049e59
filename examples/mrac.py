"""Model-reference adaptive control and Rohrs' example, built from blocks.
=======================================================================

The loop (see ``docs/mrac.md``): a reference model 3/(s+3), a plant, a
first-order sensor, the control law u = θᵀ[r, yp] and the gradient
adaptation θ' = -γ e [r, ŷ] with e = ŷ - ym. Swapping the nominal plant
2/(s+1) for the truth plant with unmodelled dynamics is one line
(``d.replace("feedback_loop.plant_model", ...)``).

Run ``python examples/mrac.py --out figures`` to write the figures:

* S1: nominal plant, r = sin 3t, γ = 1.5, white noise σ = 0.2 on the sensor
  state (an SDE) -- tracking is good, θ converges near (1.5, -1);
* S2: truth plant, same inputs -- θ moves further away, tracking stays good;
  for both, one path as in the seed and an ensemble of paths (mean ± 2σ of θ);
* S3: nominal plant, r = 2, n = 0.5 sin(16.1 t), γ = 3.35 -- tracking looks
  fine while θ drifts (insufficient excitation);
* S4: truth plant, same inputs -- the drift ends in a burst; simulated to
  t = 100 the run stops with status "diverged".
"""

from __future__ import annotations

import argparse
from pathlib import Path

import control as ct
import numpy as np

from blockflow import Diagram, SimulationResult, simulate
from blocks import Constant, DotProduct, GradientAdapter, Mux, Sensor, Source, Sum, TransferFunction

s = ct.tf("s")
AM, BM = 3.0, 3.0          # reference model bm/(s + am)
AP, BP = 1.0, 2.0          # nominal plant bp/(s + ap)
REFERENCE_MODEL = BM / (s + AM)
NOMINAL_PLANT = BP / (s + AP)
TRUTH_PLANT = NOMINAL_PLANT * 229 / (s**2 + 30 * s + 229)
SENSOR_TAU = 0.005
THETA_IDEAL = (BM / BP, (AP - AM) / BP)   # (θr*, θy*) = (1.5, -1)


def feedback_loop(plant, gamma: float, sigma: float | None = None) -> Diagram:
    """The adaptive loop as a subsystem: inputs r, ym, n; outputs yp, y_hat.

    ``sigma`` adds white noise of that intensity to the sensor state.
    """
    loop = Diagram()
    loop.add("parameter_estimates", GradientAdapter(2, gamma=gamma))
    loop.add("sensor", Sensor(tau=SENSOR_TAU, noise=sigma))
    loop.add("plant_model", TransferFunction(plant))
    loop.add("regressor", Mux(2))                 # w = [r, yp] for the control law
    loop.add("control", DotProduct(2))            # u = θᵀ w
    loop.add("measurement", Sum("++"))            # ŷ = sensor output + n
    loop.add("error", Sum("+-"))                  # e = ŷ - ym
    loop.add("adaptation_regressor", Mux(2))      # [r, ŷ] for the adaptation law
    loop.connect("parameter_estimates.theta", "control.u0")
    loop.connect("regressor.y", "control.u1")
    loop.connect("control.y", "plant_model.u")
    loop.connect("plant_model.y", "regressor.u1")
    loop.connect("plant_model.y", "sensor.u")
    loop.connect("sensor.y", "measurement.u0")
    loop.connect("measurement.y", "error.u0")
    loop.connect("measurement.y", "adaptation_regressor.u1")
    loop.connect("error.y", "parameter_estimates.e")
    loop.connect("adaptation_regressor.y", "parameter_estimates.w")
    loop.expose_input("r", ["regressor.u0", "adaptation_regressor.u0"])
    loop.expose_input("ym", "error.u1")
    loop.expose_input("n", "measurement.u1")
    loop.expose_output("yp", "plant_model.y")
    loop.expose_output("y_hat", "measurement.y")
    return loop


def mrac_diagram(plant=NOMINAL_PLANT, *, r=None, n=None, gamma: float = 1.5, sigma: float | None = None) -> Diagram:
    """The whole MRAC diagram, with the seed's hierarchy.

    ``r`` and ``n`` are source blocks (default: r = sin 3t, n = 0); ``sigma``
    is the intensity of the white noise on the sensor state (None: no noise).
    The sources are expressions (``Source("sin(3*t)")``), not lambdas, so
    that the diagram can be saved to a file (``blockflow.save``).
    """
    d = Diagram()
    d.add("r", r if r is not None else Source("sin(3*t)"))
    d.add("n", n if n is not None else Constant(0.0))
    d.add("reference_model", TransferFunction(REFERENCE_MODEL))
    d.add("feedback_loop", feedback_loop(plant, gamma, sigma))
    d.connect("r.y", "reference_model.u")
    d.connect("r.y", "feedback_loop.r")
    d.connect("reference_model.y", "feedback_loop.ym")
    d.connect("n.y", "feedback_loop.n")
    return d


def rohrs_diagram(plant=NOMINAL_PLANT) -> Diagram:
    """S3/S4 inputs: constant r = 2 and measurement 'noise' n = 0.5 sin(16.1 t), γ = 3.35."""
    return mrac_diagram(plant, r=Constant(2.0), n=Source("0.5*sin(16.1*t)"), gamma=3.35)


def plot_scenario(res, title: str, path: Path):
    """The seed's two panels: tracking on top, parameter estimates below."""
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 8), sharex=True, layout="constrained")
    res.plot(["reference_model.y", "feedback_loop.sensor.y"], ax=top, title="Reference Model Tracking",
             labels=["reference model ym", "sensor output"], ylabel="output")
    res.plot("feedback_loop.parameter_estimates", ax=bottom, title="Parameter Estimate Tracking",
             labels=["θr", "θy"], ylabel="θ")
    for value, label, color in zip(THETA_IDEAL, ("θr truth", "θy truth"), ("C0", "C1"), strict=True):
        bottom.axhline(value, linestyle="--", color=color, label=label)
    bottom.legend(loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_ensemble(res, title: str, path: Path):
    """θ over an ensemble: mean ± 2σ bands and the ideal values."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    res.plot_band("feedback_loop.parameter_estimates", ax=ax, k=2, labels=["θr", "θy"], ylabel="θ",
                  title="Parameter Estimate Tracking")
    for value, label, color in zip(THETA_IDEAL, ("θr truth", "θy truth"), ("C0", "C1"), strict=True):
        ax.axhline(value, linestyle="--", color=color, label=label)
    ax.legend(loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG figures (default: figures/)")
    parser.add_argument("--paths", type=int, default=200, help="paths in the S1/S2 ensembles (default: 200)")
    parser.add_argument("--backend", default="auto", choices=("python", "numba", "auto"),
                        help="simulate's backend (default auto: compiled where the diagram traces, else the reference)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    backend = args.backend
    options = dict(rtol=1e-8, atol=1e-10, backend=backend)

    for name, plant, title in (("s1_nominal_noise", NOMINAL_PLANT, "S1: nominal plant, sensor noise σ = 0.2"),
                               ("s2_truth_noise", TRUTH_PLANT, "S2: truth plant, sensor noise σ = 0.2")):
        d = mrac_diagram(plant, sigma=0.2)            # sin 3t, γ = 1.5: an SDE, integrated as one
        one = simulate(d, (0, 30), seed=1, backend=backend)
        theta = one.state("feedback_loop.parameter_estimates")[:, -1]
        print(f"{name[:2].upper()} one path ({one.method}):  {one.status}; θ(30) = ({theta[0]:.3f}, {theta[1]:.3f})")
        plot_scenario(one, f"{title} (one path)", out / f"{name}.png")
        many = simulate(d, (0, 30), method="EM", dt=1e-3, n_paths=args.paths, seed=1, backend=backend)
        mean, std = (f(many, "feedback_loop.parameter_estimates")[:, -1] for f in (SimulationResult.mean,
                                                                                    SimulationResult.std))
        print(f"{name[:2].upper()} {args.paths} paths (EM, dt = {many.dt:.3g}): θ(30) = ({mean[0]:.3f} ± {std[0]:.3f}, "
              f"{mean[1]:.3f} ± {std[1]:.3f})")
        plot_ensemble(many, f"{title}: {args.paths} paths", out / f"{name}_ensemble.png")

    d = rohrs_diagram(NOMINAL_PLANT)
    s3 = simulate(d, (0, 100), t_eval=np.arange(0, 100.001, 0.01), **options)
    theta = s3.state("feedback_loop.parameter_estimates")[:, -1]
    print(f"S3 nominal plant, r = 2:  {s3.status}; θ(100) = ({theta[0]:.2f}, {theta[1]:.2f})")
    plot_scenario(s3, "S3: nominal plant, constant input (parameter drift)", out / "s3_nominal_rohrs.png")

    d.replace("feedback_loop.plant_model", TransferFunction(TRUTH_PLANT))   # the one-line plant swap
    s4 = simulate(d, (0, 72.9), t_eval=np.arange(0, 72.9, 0.01), **options)
    theta = s4.state("feedback_loop.parameter_estimates")[:, -1]
    print(f"S4 truth plant, r = 2:    {s4.status} to t = 72.9; θ(72.9) = ({theta[0]:.2f}, {theta[1]:.2f})")
    plot_scenario(s4, "S4: truth plant, constant input (Rohrs' burst)", out / "s4_truth_rohrs.png")
    past = simulate(d, (0, 100), **options)
    print(f"S4 run on to t = 100:     {past.status}: {past.message}")
    print(f"figures written to {out}/")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
