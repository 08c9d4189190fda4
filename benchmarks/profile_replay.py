"""Where the time of ``dualarm replay`` goes: the command under cProfile, grouped by phase.

    python benchmarks/profile_replay.py LOG [--figures] [--format csv|parquet] [--runs N]

Runs ``python -m cProfile -m dualarm replay LOG --out TMP --no-figures`` (with ``--figures``:
with the figures) as a new process ``--runs`` times (default 1) and prints, per phase, the
inclusive time of the functions that make it (median over the runs):

- imports: every module import of the process (``importlib._bootstrap._find_and_load``),
- numba cache: loading the JIT kernels from numba's cache on their first call
  (``Dispatcher._compile_for_args``; inside "monitor" and "write" as well),
- read: iterating the log reader (pyarrow's CSV reader or the Parquet row groups, and the
  conversion to Log chunks),
- monitor: ``CollisionMonitor.run`` (distance kernel with the key points of both arms,
  policy kernel, fault codes),
- chunk rest: the rest of ``_replay_chunk`` (copies, fault names, the output Log),
- summary: ``Summary.add``,
- write: ``LogFileWriter.write`` and ``close`` (formatting and writing replay.csv / .parquet),
- figures: ``FigureData.add`` and ``FigureData.write``,
- total: the whole process under the profiler.

cProfile slows Python-level code (not the compiled kernels), so these add up to more than
the command's own wall time; use them for the shares, and bench_replay.py for the times.
Generate a 10^6-row input with ``python benchmarks/bench_replay.py --keep DIR`` (its
``input.csv`` / ``input.parquet``). Not a test.
"""

from __future__ import annotations

import argparse
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

#: phase -> (file name ending, function name) pairs whose inclusive times add up.
PHASES = {
    "imports": [("<frozen importlib._bootstrap>", "_find_and_load")],
    "numba cache": [("numba/core/dispatcher.py", "_compile_for_args")],
    "read": [("dualarm/logs/io.py", "__iter__")],
    "monitor": [("dualarm/monitor/monitor.py", "run")],
    "chunk rest": [("dualarm/analysis/replay.py", "_replay_chunk")],
    "summary": [("dualarm/analysis/replay.py", "add")],
    "write": [("dualarm/logs/io.py", "write"), ("dualarm/logs/io.py", "close")],
    "figures": [("dualarm/plots.py", "add"), ("dualarm/plots.py", "write")],
}


def phase_times(path: Path) -> dict[str, float]:
    """Inclusive seconds per phase of one cProfile output."""
    st = pstats.Stats(str(path)).stats
    out = dict.fromkeys(PHASES, 0.0)
    for (fname, _line, func), (_cc, _nc, _tt, ct, _callers) in st.items():
        for phase, keys in PHASES.items():
            if any(fname.endswith(end) and func == name for end, name in keys):
                out[phase] += ct
    out["chunk rest"] -= out["monitor"]
    out["total"] = max(ct for (_f, _l, func), (_c, _n, _t, ct, _cl) in st.items()
                       if func == "<module>")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--figures", action="store_true", help="with the figures")
    ap.add_argument("--format", choices=("csv", "parquet"), default=None)
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix="profile_replay_") as tmp:
        for k in range(args.runs):
            prof = Path(tmp) / f"run{k}.prof"
            cmd = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "dualarm",
                   "replay", args.log, "--out", str(Path(tmp) / f"out{k}")]
            cmd += [] if args.figures else ["--no-figures"]
            cmd += ["--format", args.format] if args.format else []
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            runs.append(phase_times(prof))
    load = os.getloadavg()[0]
    print(f"`dualarm replay {Path(args.log).name}"
          f"{'' if args.figures else ' --no-figures'}"
          f"{' --format ' + args.format if args.format else ''}` under cProfile, "
          f"median of {len(runs)} run(s); load average {load:.1f} at the end\n")
    print("| phase | seconds (inclusive) | share of total |")
    print("|---|---:|---:|")
    total = statistics.median(r["total"] for r in runs)
    for phase in [*PHASES, "total"]:
        v = statistics.median(r[phase] for r in runs)
        print(f"| {phase} | {v:.2f} | {100 * v / total:.0f} % |")


if __name__ == "__main__":
    main()
