"""Benchmark 5: ``blockflow.compile`` of the chain of N lags, N = 1000 ... 10,000, and the cold start.

(a) Only ``compile(d)`` is timed; each repeat builds a fresh Diagram first,
outside the timing (so nothing cached on a diagram can flatter a repeat).
The sizes are interleaved. Growth: time / (N log N), relative to the
smallest N; <= 1 means no worse than N log N (target: <= 2 s at 10,000).

(b) Cold start of a new diagram structure (issue 21), in fresh processes
sharing one fresh ``BLOCKFLOW_CACHE_DIR`` (with ``NUMBA_CACHE_DIR`` inside
it), on the default path and with ``backend="numba"``. The diagram is a
loop with k lags (``structure(k)``: a step set point, an error, a
``Saturation(-2, 2)``, k ``Sensor(0.5)`` lags in series, fed back), so each
k is a structure of its own. Two rounds (one with ``--quick``) of three processes: the first on an
empty cache (k = 3: kernels and model compiled), the second on a new
structure (k = 4 + round: its kernels cached, only its model code new;
target <= 2 s), the third on that same structure again (everything cached:
"warm", target <= 1 s). Each process also times ``import blockflow`` (target
<= 1 s) and a second ``simulate`` of a fresh diagram of its structure in the
same process.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from bench_chain import chain_diagram
from timing import (
    REPO,
    Config,
    Contender,
    Measured,
    Outcome,
    Row,
    Section,
    fmt_time,
    interleaved,
    log,
    row_from,
)

import blockflow

TARGET_S = 2.0
TARGET_NEW, TARGET_WARM, TARGET_IMPORT = 2.0, 1.0, 1.0


def _compile(d) -> Outcome:
    system = blockflow.compile(d)
    return Outcome(value=system.n_states)


def _compile_sizes(cfg: Config, rows: list, summary: list) -> None:
    sizes = sorted(cfg.compile_sizes)
    log(f"  compile N = {sizes}")
    contenders = [Contender(f"blockflow.compile, N={n}", _compile, cfg.repeats, setup=lambda n=n: chain_diagram(n))
                  for n in sizes]
    measured = interleaved(contenders)
    base = measured[contenders[0].name]
    growth = {}
    for n, c in zip(sizes, contenders, strict=True):
        m = measured[c.name]
        notes = []
        if m.ok:
            notes.append(f"{m.median / n * 1e6:.3g} µs/block")
            if m.outcome.value != n:
                notes.append(f"⚠ **{m.outcome.value} states, expected {n}**")
        if m.ok and base.ok:
            n0 = sizes[0]
            growth[n] = (m.median / (n * math.log(n))) / (base.median / (n0 * math.log(n0)))
            notes.append(f"t/(N log N) relative to N={n0}: {growth[n]:.3g}")
        rows.append(row_from("compile chain", m, base, "; ".join(notes), is_baseline=c is contenders[0]))
    top = measured[contenders[-1].name]
    if top.ok and base.ok and len(sizes) > 1:
        n0, n1 = sizes[0], sizes[-1]
        grew = top.median / base.median
        nlogn = n1 * math.log(n1) / (n0 * math.log(n0))
        shape = ", ".join(f"{growth[n]:.3g}" for n in sizes[1:] if n in growth)
        verdict = "no worse than N log N" if growth.get(n1, 0) <= 1.25 else "growing faster than N log N"
        summary.append(f"compile: {top.median:.3g} s at N={n1} ({'meets' if top.median <= TARGET_S else 'misses'} "
                       f"<= {TARGET_S:g} s); from N={n0} to {n1} the time grows {grew:.3g}x (N log N: "
                       f"{nlogn:.3g}x, N²: {(n1 / n0) ** 2:.3g}x); t/(N log N) relative to N={n0}: {shape} "
                       f"({verdict}).")


# -- (b) cold start of a new structure ------------------------------------------------------------

_CHILD = r"""
import json, sys, time
start = time.perf_counter()
import blockflow
imported = time.perf_counter()
from bench_compile import structure
k, options = int(sys.argv[1]), json.loads(sys.argv[2])
out = {"import_s": imported - start}
try:
    for key in ("first_s", "second_s"):
        d = structure(k)
        begin = time.perf_counter()
        res = blockflow.simulate(d, (0.0, 10.0), **options)
        out[key] = time.perf_counter() - begin
    out.update(status=res.status, nfev=res.nfev, backend=getattr(res, "backend", None))
except Exception as exc:
    out["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]
print("RESULT " + json.dumps(out))
"""


def structure(k: int):
    """A loop with ``k`` lags: step set point - output -> Saturation(-2, 2) -> k x Sensor(0.5) -> output."""
    from blocks import Saturation, Sensor, Step, Sum

    d = blockflow.Diagram()
    d.add("setpoint", Step())
    d.add("error", Sum("+-"))
    d.add("limit", Saturation(-2.0, 2.0))
    d.connect("setpoint.y", "error.u0")
    d.connect("error.y", "limit.u")
    prev = "limit.y"
    for i in range(k):
        d.add(f"lag{i}", Sensor(0.5))
        d.connect(prev, f"lag{i}.u")
        prev = f"lag{i}.y"
    d.connect(prev, "error.u1")
    return d


def _process(cache: str, k: int, options: dict) -> dict:
    """One fresh process on the cache ``cache``: its JSON, plus ``process_s`` timed from here."""
    env = dict(os.environ, BLOCKFLOW_CACHE_DIR=cache, NUMBA_CACHE_DIR=os.path.join(cache, "numba"))
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(REPO / "benchmarks"), env.get("PYTHONPATH", "")])
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(k), json.dumps(options)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    elapsed = time.perf_counter() - start
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"the process exited with {proc.returncode}: {tail}"[:300], "process_s": elapsed}
    return dict(json.loads(lines[-1][len("RESULT "):]), process_s=elapsed)


def _medians(runs: list[dict]):
    """``key -> the median of runs[i][key]``."""
    return lambda key: float(np.median([r[key] for r in runs]))


def _cold_start(cfg: Config, rows: list, summary: list) -> None:
    bench = "cold start, new structure (b)"
    rounds = 1 if cfg.quick else 2
    for label, options in (("default path", {}), ('backend="numba"', {"backend": "numba"})):
        runs = {"empty cache": [], "new structure, kernels cached": [], "same structure again (warm)": []}
        for r in range(rounds):
            with tempfile.TemporaryDirectory(prefix="bf_bench_cold_") as cache:
                for (name, got), k in zip(runs.items(), (3, 4 + r, 4 + r), strict=True):
                    got.append(_process(cache, k, options))
                    log(f"    {label}, round {r + 1}, {name} (k = {k}): "
                        f"{got[-1].get('first_s', float('nan')):.3g} s")
        for name, got in runs.items():
            m = Measured(f"{label}: {name}, first simulate")
            errors = [g["error"] for g in got if "error" in g]
            if errors:
                rows.append(Row(bench, m.name, notes=f"**error**: {errors[0]}"))
                continue
            m.times = [g["first_s"] for g in got]
            m.outcome = Outcome(got[-1].get("nfev"))
            med = _medians(got)
            ran = got[-1].get("backend")
            rows.append(row_from(bench, m, None, f"import blockflow {fmt_time(med('import_s'))}; second simulate in "
                                                 f"the process {fmt_time(med('second_s'))}; whole process "
                                                 f"{fmt_time(med('process_s'))}; {got[-1].get('status')}; "
                                                 + (f"ran: {ran}" if ran else "res.backend: not reported")))
        new, warm = runs["new structure, kernels cached"], runs["same structure again (warm)"]
        if all("error" not in g for g in new + warm):
            t_new = float(np.median([g["first_s"] for g in new]))
            t_warm = float(np.median([g["first_s"] for g in warm]))
            t_imp = float(np.median([g["import_s"] for g in new + warm]))
            summary.append(f"cold start ({label}): new structure, kernels cached {fmt_time(t_new)} "
                           f"({'meets' if t_new <= TARGET_NEW else 'misses'} <= {TARGET_NEW:g} s), warm "
                           f"{fmt_time(t_warm)} ({'meets' if t_warm <= TARGET_WARM else 'misses'} <= "
                           f"{TARGET_WARM:g} s); import blockflow {fmt_time(t_imp)} "
                           f"({'meets' if t_imp <= TARGET_IMPORT else 'misses'} <= {TARGET_IMPORT:g} s).")


def run(cfg: Config) -> Section:
    rows, summary = [], []
    _compile_sizes(cfg, rows, summary)
    _cold_start(cfg, rows, summary)
    return Section("5. compile and cold start", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
