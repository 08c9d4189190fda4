"""The CSV formatter alone: rows of a full log (every schema column) formatted in process.

    python benchmarks/bench_csv_format.py [--rows 100000] [--repeat 5]

Formats ``--rows`` rows of random numbers in every numeric column of the log schema (and
two words in its text columns) with ``dualarm.logs.csv.CsvFormat`` (the formatter of every
CSV the commands write), best of ``--repeat``, and prints the time per row and per field
and which build ran (``dualarm.kernel_info()["csv"]``). Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import dualarm
from dualarm.logs.csv import CsvFormat
from dualarm.logs.schema import LOG_COLUMNS


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    fmt = CsvFormat(tuple(LOG_COLUMNS))
    n = args.rows
    rng = np.random.default_rng(0)
    num = rng.normal(0, 1, (n, len(fmt.num_names)))
    words = [[b"AB-A'B'", b"DE-D'E'"] if c == "pair" else [b"safe", b"detected"]
             for c in fmt.text_names]
    codes = rng.integers(0, 2, (n, len(words)))
    fmt.format(num[:10], codes[:10], words)  # compiled or loaded once
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        out = fmt.format(num, codes, words)
        best = min(best, time.perf_counter() - t0)
    fields = n * len(fmt.columns)
    print(f"CsvFormat of {n:,} rows x {len(fmt.columns)} columns ({len(out) / 1e6:.0f} MB): "
          f"best of {args.repeat} {best * 1e3:.1f} ms, {best / fields * 1e9:.1f} ns per field; "
          f"build {dualarm.kernel_info()['csv']}; load {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
