"""Damaged logs: how many mutants of each format each reader refuses, reads, or misreads.

    python benchmarks/fuzz_logs.py [--mutants 500] [--seed 15] [--no-checksums]

Runs :func:`tests.logs.test_damaged.fuzz` (one 600-row full log as CSV and as Parquet with
snappy and zstd pages; each mutant cut, byte-flipped, page-zeroed or with its end cut off;
read with ``read_log`` and streamed with ``open_log``) and prints one line per format:
the reads, the ``LogFormatError`` count, any other exception (an escape, by type), and
"misread" (``read_log`` results whose values differ from the original rows).
``--no-checksums``: the Parquet originals without page checksums (another writer's files).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.logs.test_damaged import fuzz


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=int, default=500, help="mutants per format")
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--no-checksums", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        counts = fuzz(Path(d), args.mutants, args.seed, checksums=not args.no_checksums)
    for fmt, c in counts.items():
        reads = sum(v for k, v in c.items() if k != "misread")
        escapes = {k: v for k, v in c.items() if k not in ("ok", "LogFormatError", "misread")}
        print(f"{fmt}: {reads} reads, LogFormatError {c['LogFormatError']}, read {c['ok']} "
              f"(misread {c['misread']}), escapes {sum(escapes.values())} {escapes or ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
