"""What the benchmarks print about the machine they ran on, and where they save it."""

from __future__ import annotations

import platform
import sys
from pathlib import Path

#: Where the benchmarks save their tables (tracked: the figures of docs/results.md).
RESULTS = Path(__file__).resolve().parent / "results"


def save_result(name: str, text: str, *, overwrite: bool) -> None:
    """Write a benchmark's table to benchmarks/results/NAME. An existing file is replaced
    only with ``overwrite`` (``--overwrite``), the commands' one overwrite rule; else one
    line says so (the table is printed either way)."""
    path = RESULTS / name
    if path.exists() and not overwrite:
        print(f"not replacing {path}: pass --overwrite to save this run there",
              file=sys.stderr)
        return
    RESULTS.mkdir(exist_ok=True)
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
