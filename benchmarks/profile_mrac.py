"""Where blockflow's time goes on S3 (RK45, rtol 1e-6): a profile, not a benchmark.

    python benchmarks/profile_mrac.py [--scenario S4] [--method RK45] [--html out.html]

Uses pyinstrument when installed (``pip install -e ".[bench]"``), else cProfile.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference import ATOL, RTOL, S3, S4  # noqa: E402

import blockflow  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", choices=("S3", "S4"), default="S3")
    parser.add_argument("--method", default="RK45")
    parser.add_argument("--html", type=Path, help="write pyinstrument's HTML report here")
    args = parser.parse_args(argv)
    sc = S3 if args.scenario == "S3" else S4
    d = sc.diagram()

    def work():
        return blockflow.simulate(d, (0.0, sc.t1), method=args.method, rtol=RTOL, atol=ATOL)

    work()     # warm-up: imports and caches stay out of the profile
    try:
        from pyinstrument import Profiler
    except ImportError:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        profiler.runcall(work)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)
        return 0
    profiler = Profiler(interval=0.0005)
    profiler.start()
    res = work()
    profiler.stop()
    print(f"{sc.name} {args.method}: nfev {res.nfev:,}, status {res.status}")
    print(profiler.output_text(unicode=True, color=False, show_all=False))
    if args.html:
        args.html.write_text(profiler.output_html(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
