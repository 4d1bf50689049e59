"""Capped runs in fresh processes, for the hybrid benchmarks (``bench_hybrid.py``).

Some hybrid runs take minutes today (a ``ZeroOrderHold(1e-6)`` over 1 s:
about 15 minutes on the Python backend). Each such contender runs in a
child process that

1. warms up (one short run, untimed: numba compiles or loads here),
2. times a short span (``probe``, a fraction of the full one) and prints it,
3. stops there when the full run, extrapolated from the probe, would exceed
   1.5 times the cap (the rate then comes from the probe and a run twice as
   long, so that the fixed cost of a run is not extrapolated with it);
   otherwise times the full run ``repeats`` times (once, if it takes more
   than a sixth of the cap).

The parent kills the child once the full run has taken longer than the cap
and reports "> cap". A row then gives the extrapolated time and says so.

    python benchmarks/hybrid_runs.py SCENARIO JSON      # the child (run by ``capped``)
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


# -- the scenarios (run in the child) --------------------------------------------------------------


def _digital_mrac(h, limit):
    from examples.digital_mrac import digital_rohrs_diagram

    return digital_rohrs_diagram(h, limit)


def _zoh_diagram(period: float):
    """A sine sampled by ``ZeroOrderHold(period)`` into a first-order lag 1/(0.1 s + 1)."""
    from blockflow import Diagram
    from blocks import Sine, TransferFunction, ZeroOrderHold

    d = Diagram()
    d.add("sine", Sine(1.0, 2 * math.pi))
    d.add("hold", ZeroOrderHold(period))
    d.add("lag", TransferFunction([1.0], [0.1, 1.0]))
    d.connect("sine.y", "hold.u")
    d.connect("hold.y", "lag.u")
    return d


SCENARIOS = {
    # name: (diagram builder, simulate options)
    "mrac": (lambda a: _digital_mrac(a.get("h"), a.get("limit")), {"rtol": 1e-7, "atol": 1e-9}),
    "zoh": (lambda a: _zoh_diagram(a["period"]), {}),
}


def _simulate(name: str, args: dict, t1: float):
    import blockflow

    build, options = SCENARIOS[name]
    options = dict(options)
    if args.get("backend"):
        options["backend"] = args["backend"]
    start = time.perf_counter()
    res = blockflow.simulate(build(args), (0.0, t1), **options)
    elapsed = time.perf_counter() - start
    return elapsed, {"status": res.status, "nfev": res.nfev, "n_steps": getattr(res, "n_steps", None),
                     "backend": getattr(res, "backend", None), "t_stop": float(res.t_stop),
                     "events": len(getattr(res, "events", []) or [])}


def child(name: str, args: dict) -> None:
    """The child process: warm-up, probe, then (if under the cap) the full run."""
    t_full, probe, cap = args["t1"], args["probe"], args["cap"]
    try:
        _simulate(name, args, args.get("warmup", probe))
        elapsed, info = _simulate(name, args, probe)
        if elapsed * t_full / probe > 1.5 * cap:
            # The rate from two spans, so that the run's fixed cost is not extrapolated with it.
            twice, _ = _simulate(name, args, 2 * probe)
            rate = max(twice - elapsed, 0.0) / probe
            extrapolated = elapsed + rate * (t_full - probe)
        else:
            extrapolated = elapsed * t_full / probe
    except Exception as exc:
        print("RESULT " + json.dumps({"error": f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]}), flush=True)
        return
    print("PROBE " + json.dumps({"time": elapsed, "extrapolated": extrapolated, **info}), flush=True)
    if extrapolated > 1.5 * cap:
        print("RESULT " + json.dumps({"skipped": True}), flush=True)
        return
    times = []
    repeats = args.get("repeats", 1) if extrapolated < cap / 6 else 1      # one run of a slow one is enough
    for _ in range(repeats):
        print("START", flush=True)
        elapsed, info = _simulate(name, args, t_full)
        times.append(elapsed)
    print("RESULT " + json.dumps({"times": times, **info}), flush=True)


# -- the parent ------------------------------------------------------------------------------------


@dataclass
class Capped:
    """What a capped contender gave: full-run times, or the probe's extrapolation, or an error."""

    times: list[float] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    probe: dict = field(default_factory=dict)
    over_cap: bool = False
    error: str | None = None

    @property
    def median(self) -> float | None:
        if not self.times:
            return None
        s = sorted(self.times)
        m = len(s) // 2
        return s[m] if len(s) % 2 else 0.5 * (s[m - 1] + s[m])


def capped(name: str, args: dict, cap: float, env: dict | None = None) -> Capped:
    """Run scenario ``name`` in a child (see the module docstring); kill it ``cap`` s into a full run."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(HERE), env.get("PYTHONPATH", "")])
    args = dict(args, cap=cap)
    proc = subprocess.Popen([sys.executable, str(Path(__file__)), name, json.dumps(args)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = Capped()
    errors: list[str] = []
    threading.Thread(target=lambda: errors.extend(proc.stderr), daemon=True).start()
    timer = None
    for line in proc.stdout:
        if line.startswith("PROBE "):
            out.probe = json.loads(line[6:])
        elif line.startswith("START"):
            if timer is not None:
                timer.cancel()
            timer = threading.Timer(cap, proc.kill)
            timer.start()
        elif line.startswith("RESULT "):
            result = json.loads(line[7:])
            out.error = result.pop("error", None)
            out.over_cap = bool(result.pop("skipped", False))
            out.times = result.pop("times", [])
            out.info = result
    proc.wait()
    if timer is not None:
        timer.cancel()
    if not out.times and not out.over_cap and out.error is None:
        if proc.returncode and out.probe:         # killed at the cap during a full run
            out.over_cap = True
        else:
            tail = "".join(errors).strip().splitlines() or ["no output"]
            out.error = f"the child exited with {proc.returncode}: {tail[-1]}"[:300]
    return out


if __name__ == "__main__":
    sys.path[:0] = [str(REPO), str(HERE)]
    child(sys.argv[1], json.loads(sys.argv[2]))
