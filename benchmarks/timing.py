"""Shared timing code: interleaved repeats, the machine header, the Markdown table.

Why interleaved: this machine is shared and noisy. Running all repeats of A
and then all of B lets a burst of load from someone else land on one
contender only; running A, B, A, B, ... spreads it over both, so the ratio
measured in one run stays meaningful even when absolute times drift.
"""

from __future__ import annotations

import datetime as _dt
import gc
import os
import platform
import subprocess
import sys
import time
import timeit
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def log(message: str) -> None:
    """Progress on stderr, so that stdout stays clean."""
    print(message, file=sys.stderr, flush=True)


@dataclass(frozen=True)
class Config:
    """Sizes and repeats; ``quick()`` is a smoke run (< 2 minutes), ``full()`` the real one."""

    quick: bool
    repeats: int              # cheap contenders (well under a second per call)
    slow_repeats: int         # peers, ensembles, the method sweep (seconds per call)
    timeit_repeats: int
    chain_sizes: tuple[int, ...]
    chain_peer_sizes: tuple[int, ...]
    compile_sizes: tuple[int, ...]
    ensemble_paths: tuple[int, ...]

    @classmethod
    def full(cls) -> Config:
        return cls(False, 5, 5, 7, (10, 100, 1000, 10000), (10, 100), (1000, 2000, 5000, 10000), (1, 100, 1000))

    @classmethod
    def smoke(cls) -> Config:
        return cls(True, 3, 1, 5, (10, 100, 1000), (10, 100), (1000, 10000), (1, 100))


@dataclass
class Section:
    """What one benchmark hands back: its rows and one-line verdicts on its targets."""

    title: str
    what: str
    rows: list
    summary: list[str] = field(default_factory=list)


# -- what a timed call returns and what the harness keeps --------------------


@dataclass
class Outcome:
    """What one timed call hands back: its rhs evaluations and a value to check."""

    nfev: int | None = None
    value: Any = None          # e.g. the final θ, compared against the baseline
    info: str = ""             # e.g. the solver a peer used


@dataclass
class Contender:
    """One thing to time: ``fn()`` runs it once (building its model included)."""

    name: str
    fn: Callable[..., Outcome]
    repeats: int
    warmup: bool = False       # one untimed call first (for the cheap ones: imports, caches)
    setup: Callable[[], Any] | None = None   # untimed; its result is fn's argument


@dataclass
class Measured:
    name: str
    times: list[float] = field(default_factory=list)
    outcome: Outcome | None = None      # from the last call
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None and bool(self.times)

    @property
    def median(self) -> float:
        s = sorted(self.times)
        m = len(s) // 2
        return s[m] if len(s) % 2 else 0.5 * (s[m - 1] + s[m])

    @property
    def lo(self) -> float:
        return min(self.times)

    @property
    def hi(self) -> float:
        return max(self.times)


def _call(c: Contender, m: Measured) -> float | None:
    """Run one call; on an exception keep its message and drop the contender."""
    # gc.collect() before the timer: garbage from the previous contender should not land on this one.
    try:
        args = () if c.setup is None else (c.setup(),)
        gc.collect()
        start = time.perf_counter()
        out = c.fn(*args)
        elapsed = time.perf_counter() - start
    except Exception as exc:       # the code under test is changing under us: report, don't crash
        m.error = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]
        log(f"    {c.name}: ERROR {m.error}")
        log("".join(traceback.format_exception(exc, limit=-3)))
        return None
    m.outcome = out if isinstance(out, Outcome) else Outcome(value=out)
    return elapsed


def interleaved(contenders: Sequence[Contender]) -> dict[str, Measured]:
    """Time every contender ``repeats`` times, round robin: A, B, C, A, B, C, ...

    A contender with fewer repeats drops out of the later rounds. Each
    contender's warm-up call (if asked for) runs before the first round.
    """
    results = {c.name: Measured(c.name) for c in contenders}
    for c in contenders:
        if c.warmup:
            _call(c, results[c.name])
    for k in range(max((c.repeats for c in contenders), default=0)):
        for c in contenders:
            m = results[c.name]
            if k >= c.repeats or m.error is not None:
                continue
            elapsed = _call(c, m)
            if elapsed is not None:
                m.times.append(elapsed)
                log(f"    round {k + 1}: {c.name}: {fmt_time(elapsed)}")
    return results


def timeit_interleaved(fns: dict[str, Callable[[], Any]], repeats: int,
                       target_s: float = 0.2) -> dict[str, Measured]:
    """Per-call time of cheap functions: ``timeit`` with many calls per repeat,
    the repeats interleaved. ``number`` is calibrated so that one repeat of the
    slowest function takes about ``target_s``; the same ``number`` for all."""
    timers = {name: timeit.Timer(fn) for name, fn in fns.items()}
    results = {name: Measured(name) for name in fns}
    per_call = 0.0
    for name, timer in timers.items():
        try:
            n, t = timer.autorange()      # also the warm-up
            per_call = max(per_call, t / n)
        except Exception as exc:
            results[name].error = f"{type(exc).__name__}: {exc}"[:300]
    number = max(1, int(target_s / max(per_call, 1e-9)))
    for _ in range(repeats):
        for name, timer in timers.items():
            if results[name].error is None:
                results[name].times.append(timer.timeit(number) / number)
    for m in results.values():
        m.outcome = Outcome(info=f"{number} calls per repeat")
    return results


# -- the machine ---------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git_commit() -> str:
    """The commit blockflow was measured at (read only: no index refresh)."""
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine_info() -> dict[str, str]:
    import numpy
    import scipy

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return {
        "date": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "CPU": _cpu_model(),
        "cores": f"{os.cpu_count()} (usable by this process: {affinity})",
        "load average at start (1, 5, 15 min)": load,
        "Python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "blockflow": f"{_version('blockflow')} at commit {_git_commit()} (working tree as found)",
        "peers": ", ".join(f"{d} {_version(d)}" for d in ("bdsim", "pathsim", "control")),
    }


# -- rows and the table -------------------------------------------------------


def fmt_time(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    if seconds >= 1:
        return f"{seconds:.3g} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.3g} ms"
    if seconds >= 1e-6:
        return f"{seconds * 1e6:.3g} µs"
    return f"{seconds * 1e9:.3g} ns"


@dataclass
class Row:
    benchmark: str
    contender: str
    median: float | None = None
    lo: float | None = None
    hi: float | None = None
    repeats: int = 0
    nfev: int | str | None = None
    ratio: float | None = None
    notes: str = ""
    baseline: bool = False


def row_from(benchmark: str, m: Measured, baseline: Measured | None, notes: str = "",
             is_baseline: bool = False) -> Row:
    """A table row; a failed contender keeps its error in the notes."""
    if not m.ok:
        return Row(benchmark, m.name, notes=f"**error**: {m.error or 'no timing'}. {notes}".strip())
    ratio = m.median / baseline.median if baseline is not None and baseline.ok else None
    nfev = m.outcome.nfev if m.outcome is not None else None
    return Row(benchmark, m.name, m.median, m.lo, m.hi, len(m.times), nfev, ratio, notes, is_baseline)


def missing_row(benchmark: str, contender: str, why: str) -> Row:
    return Row(benchmark, contender, notes=why)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[Row]) -> str:
    lines = ["| benchmark | contender | median | min–max | n | nfev | ratio | notes |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        span = f"{fmt_time(r.lo)} – {fmt_time(r.hi)}" if r.lo is not None else "—"
        ratio = "1 (baseline)" if r.baseline else (f"{r.ratio:.3g}x" if r.ratio is not None else "—")
        nfev = "—" if r.nfev is None else (f"{r.nfev:,}" if isinstance(r.nfev, int) else r.nfev)
        lines.append("| " + " | ".join(_cell(c) for c in (
            r.benchmark, r.contender, fmt_time(r.median), span, r.repeats or "—", nfev, ratio, r.notes)) + " |")
    return "\n".join(lines)
