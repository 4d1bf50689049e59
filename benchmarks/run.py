"""Run every benchmark and write the Markdown results.

    python benchmarks/run.py [--quick] [--out benchmarks/RESULTS.md] [--only rohrs,chain]

Each benchmark lives in its own bench_*.py; timing.py holds the shared
timing (interleaved repeats), the machine header and the table. The numbers
are ratios measured in one run on whatever machine runs this: compare rows
of the same run, not absolute times across runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))            # the bench_* modules import each other as plain modules

import matplotlib  # noqa: E402

matplotlib.use("Agg")                    # a peer may try to open a window

import bench_chain  # noqa: E402
import bench_compile  # noqa: E402
import bench_compiled  # noqa: E402
import bench_ensemble  # noqa: E402
import bench_hybrid  # noqa: E402
import bench_hybrid_peers  # noqa: E402
import bench_invariance  # noqa: E402
import bench_methods  # noqa: E402
import bench_params  # noqa: E402
import bench_rhs  # noqa: E402
import bench_rohrs  # noqa: E402
import bench_scale  # noqa: E402
import bench_stiff  # noqa: E402
from timing import Config, Section, log, machine_info, markdown_table  # noqa: E402

BENCHMARKS = {            # in the order they run and appear
    "rohrs": bench_rohrs,
    "methods": bench_methods,
    "rhs": bench_rhs,
    "chain": bench_chain,
    "compile": bench_compile,
    "ensemble": bench_ensemble,
    "params": bench_params,
    "scale": bench_scale,
    "compiled": bench_compiled,
    "stiff": bench_stiff,
    "hybrid": bench_hybrid,
    "invariance": bench_invariance,
    "hybrid_peers": bench_hybrid_peers,
}


def render(sections: list[Section], info: dict[str, str], cfg: Config, elapsed: float, argv: list[str]) -> str:
    rows = [row for s in sections for row in s.rows]
    lines = ["# blockflow benchmarks", "",
             f"`{' '.join(['python benchmarks/run.py', *argv])}`: "
             f"{'quick (smoke) run' if cfg.quick else 'full run'}, {elapsed / 60:.1f} min.", ""]
    lines += [f"- **{k}**: {v}" for k, v in info.items()]
    lines += ["", "Times are wall-clock medians over interleaved repeats (A, B, A, B, ...; `n` = repeats); "
              "*ratio* is to the row group's baseline measured in the same run; *nfev* is the number of "
              "right-hand-side evaluations (a faster row with a much smaller nfev integrated more loosely — "
              "see its θ error). The machine is shared and noisy: read ratios, not absolute times.", ""]
    summary = [line for s in sections for line in s.summary]
    if summary:
        lines += ["## Summary", ""] + [f"- {line}" for line in summary] + [""]
    lines += ["## Results", "", markdown_table(rows), ""]
    lines += ["## What each benchmark measures", ""]
    for s in sections:
        lines += [f"**{s.title}.** {' '.join(s.what.split())}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes (< 2 minutes)")
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS.md", help="Markdown file to write")
    parser.add_argument("--only", default="", help=f"comma-separated subset of {','.join(BENCHMARKS)}")
    args = parser.parse_args(argv)
    only = [b.strip() for b in args.only.split(",") if b.strip()]
    unknown = [b for b in only if b not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")
    cfg = Config.smoke() if args.quick else Config.full()
    warnings.filterwarnings("ignore", category=DeprecationWarning)

    info = machine_info()
    start = time.perf_counter()
    sections = []
    for name, module in BENCHMARKS.items():
        if only and name not in only:
            continue
        log(f"[{time.perf_counter() - start:6.1f} s] {name}")
        try:
            sections.append(module.run(cfg))
        except Exception as exc:          # one broken benchmark must not lose the others' results
            import traceback

            traceback.print_exc()
            sections.append(Section(name, f"**failed**: {type(exc).__name__}: {exc}", []))
    elapsed = time.perf_counter() - start
    if hasattr(os, "getloadavg"):
        info["load average at end (1, 5, 15 min)"] = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    text = render(sections, info, cfg, elapsed, argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    log(f"[{elapsed:6.1f} s] wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
