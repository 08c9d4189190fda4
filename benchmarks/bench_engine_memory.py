"""RSS growth of the monitor's tick engine over many ticks (no sockets).

    python benchmarks/bench_engine_memory.py [--ticks 1000000]

Runs ``tests/service/test_engine.py``'s ``rss_growth`` in a fresh interpreter (the
allocator's state of a long-lived process would blur the figure) and prints the growth of
the resident set over the ticks after a warm-up of 50 000 ticks.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1_000_000, help="ticks measured (default 10^6)")
    args = ap.parse_args()
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import tests.service.test_engine as t; "
            f"print(*t.rss_growth({int(args.ticks)}))")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True,
                         text=True, check=True).stdout.split()
    wall = time.perf_counter() - t0
    grown, ticks = int(out[0]), int(out[1])
    print(f"ticks {ticks:,}: RSS grew by {grown / 1024:.0f} KiB ({grown / ticks:.3f} B per tick); "
          f"{wall:.1f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
