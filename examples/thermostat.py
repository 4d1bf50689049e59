"""A relay thermostat with hysteresis: state events of a library block, against the analytic switching times.
==========================================================================================================

A room loses heat to the outside and is heated by an on/off heater:

    T' = (T_out - T) / tau + k q,     q in {0, 1},

with T_out = 5 °C, tau = 2 h, k = 12.5 °C/h (heater on, the room would
settle at T_out + k tau = 30 °C). ``blocks.Relay`` switches the heater on
the error e = T_set - T with hysteresis ±1 °C around T_set = 20 °C: on when
e rises to +1 (T falls to 19 °C), off when e falls to -1 (T rises to 21 °C).
The room starts cold, T(0) = 10 °C (the relay is on from the start: e is
beyond its on threshold).

Between switches T relaxes exponentially towards 30 °C (on) or 5 °C (off),
so the switching times are known in closed form: from T_a to T_b towards
T_eq takes tau ln((T_a - T_eq) / (T_b - T_eq)): the first switch-off at
tau ln(20/9), then off for tau ln(16/14) and on for tau ln(11/9) in turn,
a limit cycle of period 0.668404 h with the heater on 60.04 % of the time
(the mean power that holds the cycle's mean temperature, 20.011 °C:
(20.011 - T_out) / (k tau)).

Run ``python examples/thermostat.py --out figures`` (a second or two) to
print the comparison and write ``thermostat.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from blockflow import Block, Diagram, SimulationResult, register_block, simulate
from blocks import Constant, Relay, Sum

T_OUT, TAU, K = 5.0, 2.0, 12.5      # °C, h, °C/h
T_SET, BAND = 20.0, 1.0             # set point, hysteresis half-width (°C)
T0 = 10.0
T_END = 8.0                         # h
OPTIONS = dict(rtol=1e-10, atol=1e-12)


@register_block          # a file may name it: blockflow.save / load
class Room(Block):
    """A room as a first-order thermal model: ``T' = (T_out - T) / tau + k q``.

    Ports
    -----
    q : input, width 1: the heater power (0 off, 1 full)
    T : output, width 1, ``depends_on=()``: the room temperature

    States
    ------
    T : continuous, 1 element, initial ``T0``

    Parameters
    ----------
    T0 : initial temperature (constructor argument)
    tau : thermal time constant, > 0
    k : heating rate at full power (temperature per unit time)
    T_out : outside temperature
    """

    def __init__(self, T0: float = T0, tau: float = TAU, k: float = K, T_out: float = T_OUT) -> None:
        super().__init__()
        self.add_input("q", 1)
        self.add_output("T", 1, depends_on=())
        self.add_state("T", 1, initial=T0)
        self.add_param("tau", tau, positive=True)
        self.add_param("k", k)
        self.add_param("T_out", T_out)

    def output(self, t, x, u, p):
        return {"T": x}

    def deriv(self, t, x, u, p):
        return (p["T_out"] - x) / p["tau"] + p["k"] * u["q"]

    def describe(self) -> str:
        return "T' = (T_out - T)/tau + k q"


def thermostat_diagram() -> Diagram:
    """Set point, error e = T_set - T, ``Relay`` heater (events ``heater.on``/``heater.off``), room."""
    d = Diagram()
    d.add("setpoint", Constant(T_SET))
    d.add("error", Sum("+-"))
    d.add("heater", Relay(on_threshold=BAND, off_threshold=-BAND, on_value=1.0, off_value=0.0))
    d.add("room", Room())
    d.connect("setpoint.y", "error.u0")
    d.connect("room.T", "error.u1")
    d.connect("error.y", "heater.u")
    d.connect("heater.y", "room.q")
    return d


def _span(t_a: float, t_b: float, t_eq: float) -> float:
    """How long T takes from ``t_a`` to ``t_b`` relaxing towards ``t_eq``: tau ln((t_a - t_eq)/(t_b - t_eq))."""
    return float(TAU * np.log((t_a - t_eq) / (t_b - t_eq)))


def analytic_cycle() -> tuple[float, float]:
    """The limit cycle's heating and cooling spans: 19 -> 21 °C towards 30 °C, 21 -> 19 °C towards T_out."""
    return _span(T_SET - BAND, T_SET + BAND, T_OUT + K * TAU), _span(T_SET + BAND, T_SET - BAND, T_OUT)


def analytic_switches(t_end: float = T_END) -> list[tuple[float, str]]:
    """The switching times in (0, t_end] as ``(t, "heater.on" | "heater.off")``, in closed form."""
    heating, cooling = analytic_cycle()
    out, t = [], _span(T0, T_SET + BAND, T_OUT + K * TAU)      # heating from T0 to the off threshold
    on = False
    while t <= t_end:
        out.append((float(t), "heater.on" if on else "heater.off"))
        t += heating if on else cooling
        on = not on
    return out


def run(t_end: float = T_END, n_plot: int = 2001) -> SimulationResult:
    """The thermostat from 0 to ``t_end`` hours."""
    return simulate(thermostat_diagram(), (0, t_end), t_eval=np.linspace(0, t_end, n_plot), **OPTIONS)


def plot(res: SimulationResult, path: Path) -> None:
    """Temperature with thresholds and switching events, heater power below."""
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, layout="constrained",
                                   height_ratios=[2.2, 1.0])
    res.plot("room.T", ax=ax1, labels=["room temperature T"], ylabel="T [°C]")
    ax1.axhline(T_SET + BAND, color="C3", linestyle="--", linewidth=0.8, label=f"off threshold {T_SET + BAND:g} °C")
    ax1.axhline(T_SET - BAND, color="C2", linestyle="--", linewidth=0.8, label=f"on threshold {T_SET - BAND:g} °C")
    on = [ev.t for ev in res.events if ev.name == "heater.on"]
    off = [ev.t for ev in res.events if ev.name == "heater.off"]
    ax1.plot(on, np.full(len(on), T_SET - BAND), "^", color="C2", label="heater.on events (res.events)")
    ax1.plot(off, np.full(len(off), T_SET + BAND), "v", color="C3", label="heater.off events (res.events)")
    exact = analytic_switches(res.t[-1])
    ax1.plot([t for t, _ in exact], [T_SET + (BAND if n == "heater.off" else -BAND) for t, n in exact], "k+",
             markersize=9, label="analytic switching times")
    ax1.set(xlabel="t [h]", title=f"Relay thermostat, hysteresis ±{BAND:g} °C around {T_SET:g} °C (T_out = {T_OUT:g} °C, "
                  f"tau = {TAU:g} h)", ylim=(8.0, 23.5))
    ax1.legend(loc="lower right", fontsize=8, ncol=2)
    res.plot("heater.y", ax=ax2, labels=["heater power q"], ylabel="q", color="C1", drawstyle="steps-post")
    for t in on:
        ax2.axvline(t, color="C2", linewidth=0.5)
    for t in off:
        ax2.axvline(t, color="C3", linewidth=0.5)
    ax2.set(title="Heater (relay output); vertical lines: on (green) / off (red) events", xlabel="t [h]",
            ylim=(-0.1, 1.15))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder for the PNG figure (default: figures/)")
    parser.add_argument("--quick", action="store_true", help="a coarser recording grid (the same run)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    res = run(T_END, 401 if args.quick else 2001)
    exact = analytic_switches(T_END)
    got = [(ev.t, ev.name) for ev in res.events]
    names_agree = [n for _, n in got] == [n for _, n in exact]
    error = np.max(np.abs(np.array([t for t, _ in got]) - np.array([t for t, _ in exact]))) if names_agree else np.nan
    print(f"{res.status}: {len(got)} switching events in {T_END:g} h (analytic: {len(exact)}); "
          f"same order of on/off: {names_agree}; max |t - t analytic| = {error:.1e} h")
    print("  event         simulated t [h]     analytic t [h]")
    for (t, name), (t_ref, _) in list(zip(got, exact, strict=False))[:6]:
        print(f"  {name:12}  {t:.12f}     {t_ref:.12f}")
    t_on = np.array([t for t, n in got if n == "heater.on"])
    t_off = np.array([t for t, n in got if n == "heater.off"])
    cycles = min(t_on.size, t_off.size - 1)
    on_time = t_off[1:cycles + 1] - t_on[:cycles]
    period = np.diff(t_off)
    heating, cooling = analytic_cycle()
    print(f"limit cycle: period {period.mean():.6f} h (analytic {heating + cooling:.6f}), heater on "
          f"{np.mean(on_time / period[:cycles]):.6f} of it (analytic {heating / (heating + cooling):.6f})")
    plot(res, out / "thermostat.png")
    print(f"figure written to {out}/thermostat.png")
    return 0


if __name__ == "__main__":
    # Exit with main()'s status when it is not 0: the docs' gallery runs this file as __main__
    # inside the Sphinx build, where a SystemExit(0) would end the build.
    if status := main():
        raise SystemExit(status)
