"""Replay speed and memory: 10^6 rows of a recorded joint log, CSV and Parquet.

    python benchmarks/bench_replay.py [--rows 1000000] [--repeat 5] [--keep DIR]

Generates a replay-minimum log (t and the 14 joint angles, 9 decimals, like a real robot's
recorder) of smooth random joint trajectories within the limits of the paper's arms at
1 kHz, then times separately, in this process:

- read: ``dualarm.logs.read_log`` of the input CSV,
- compute: ``dualarm.analysis.replay.replay`` (key points, d, dc, pair, state, stiffness, faults),
- write: ``dualarm.logs.write_log`` of the full log (every schema column),
- figures: ``dualarm.plots.write_figures`` (three PNGs),

- read: ``read_log`` of the same log as Parquet,

and the whole command ``dualarm replay LOG --out DIR --no-figures`` (and with figures) as a
fresh process, from the CSV and from the Parquet input, ``--repeat`` times in interleaved
rounds (the median with the minimum and maximum; each output removed and the disk cache
written back with ``os.sync()`` between runs, outside the timing), with the process's peak resident
memory (``os.wait4``), which includes interpreter start-up, numba's cache and pyarrow
(about 220 MB for a 10^3-row log, also measured). The numba kernels are compiled (cached)
and matplotlib imported by a warm-up on a small log first. Prints a Markdown table and
writes it to benchmarks/results/replay.md (an existing one only with ``--overwrite``).
Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _host import save_result

from dualarm import DualArmSystem
from dualarm.analysis.replay import replay
from dualarm.logs import REPLAY_COLUMNS, Log, read_log, write_log
from dualarm.plots import write_figures

HERE = Path(__file__).resolve().parent


def trajectories(system: DualArmSystem, n: int, rng: np.random.Generator, dt: float = 1e-3
                 ) -> Log:
    """n rows of smooth random joint motion within 90 % of the limits, t at 1/dt Hz."""
    log = Log.empty(n)
    log.t = np.arange(n) * dt
    for side in ("left", "right"):
        arm = getattr(system, side)
        mid = 0.5 * (arm.lower + arm.upper)
        half = 0.45 * (arm.upper - arm.lower)
        q = np.zeros((n, 7))
        for _ in range(3):  # three sinusoids per joint, periods 4 .. 40 s
            f = rng.uniform(1 / 40, 1 / 4, 7)
            ph = rng.uniform(0, 2 * np.pi, 7)
            q += np.sin(2 * np.pi * f * log.t[:, None] + ph) / 3
        setattr(log, f"q_{side}", mid + half * q)
    return log


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


# Started from a small Python process: on Linux a child's ru_maxrss starts at its parent's
# resident size at fork, so the benchmark process itself must not be the parent.
_MEASURE = """
import os, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
_, status, usage = os.wait4(p.pid, 0)
print(os.waitstatus_to_exitcode(status), time.perf_counter() - t0, usage.ru_maxrss / 1024)
"""


def run_cli(args: list[str]) -> tuple[float, float]:
    """(wall time s, peak resident memory MB) of ``dualarm ARGS`` as a new process."""
    exe = shutil.which("dualarm") or str(Path(sys.executable).with_name("dualarm"))
    out = subprocess.run([sys.executable, "-c", _MEASURE, exe, *args], check=True,
                         capture_output=True, text=True).stdout.split()
    if int(out[0]):
        raise SystemExit(f"dualarm {' '.join(args)} failed with exit code {out[0]}")
    return float(out[1]), float(out[2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5,
                    help="runs of each command, in interleaved rounds (default 5)")
    ap.add_argument("--keep", metavar="DIR", help="keep the files in DIR")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace benchmarks/results/replay.md with this run")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    system = DualArmSystem.paper()
    rng = np.random.default_rng(0)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_replay_"))
    work.mkdir(parents=True, exist_ok=True)

    # warm-up: compile / load every kernel once (> 4096 rows: the parallel distance kernel)
    warm_in = trajectories(system, 10_000, rng)
    write_log(work / "warm.csv", warm_in, columns=REPLAY_COLUMNS)
    warm = replay(read_log(work / "warm.csv"), system)
    write_log(work / "warm_out.csv", warm)
    write_figures(warm, work / "warm", system=system)

    src = trajectories(system, args.rows, rng)
    inp = work / "input.csv"
    write_log(inp, src, columns=REPLAY_COLUMNS)
    inp_pq = work / "input.parquet"
    write_log(inp_pq, src, columns=REPLAY_COLUMNS)
    small = work / "small.csv"
    write_log(small, src.take(slice(0, 1000)), columns=REPLAY_COLUMNS)
    in_mb = inp.stat().st_size / 1e6
    pq_mb = inp_pq.stat().st_size / 1e6
    del src, warm_in, warm

    commands = (
        ("small", ["replay", str(small), "--no-figures"]),
        ("csv", ["replay", str(inp), "--no-figures"]),
        ("parquet", ["replay", str(inp_pq), "--no-figures"]),
        ("csv_fig", ["replay", str(inp)]),
        ("parquet_fig", ["replay", str(inp_pq)]))
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in commands}
    for r in range(max(1, args.repeat)):
        for name, argv in commands:
            out_dir = work / f"{name}_{r}"
            runs[name].append(run_cli([*argv, "--out", str(out_dir)]))
            if not args.keep:
                shutil.rmtree(out_dir, ignore_errors=True)
            os.sync()  # the next run does not share the disk with this one's write-back
    cli = {name: (float(np.median([w for w, _ in v])), min(w for w, _ in v),
                  max(w for w, _ in v), max(m for _, m in v)) for name, v in runs.items()}

    rec, t_read = timed(read_log, inp)
    _, t_read_pq = timed(read_log, inp_pq)
    res, t_comp = timed(replay, rec, system, "paper")
    out = work / "out" / "replay.csv"
    _, t_write = timed(write_log, out, res)
    out_mb = out.stat().st_size / 1e6
    _, t_fig = timed(write_figures, res, work / "out", system=system, title="benchmark")
    n = args.rows
    det = int(np.count_nonzero(res.state == "detected"))
    flt = int(np.count_nonzero(res.state == "fault"))
    del rec, res
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0]
    # (step, seconds, min, max or None, peak memory MB or None, notes)
    rows = [
        ("read_log (input CSV)", t_read, None, None, None, f"{in_mb:.0f} MB, 15 columns"),
        ("read_log (input Parquet)", t_read_pq, None, None, None,
         f"{pq_mb:.0f} MB, 15 columns"),
        ("replay (key points, distances, monitor)", t_comp, None, None, None,
         f"{det} detected, {flt} fault rows"),
        ("write_log (full log, CSV)", t_write, None, None, None,
         f"{out_mb:.0f} MB, 48 columns"),
        ("write_figures (3 PNGs)", t_fig, None, None, None, ""),
        ("`dualarm replay` of 10^3 rows (start-up)", *cli["small"], "baseline"),
        ("`dualarm replay CSV --no-figures`", *cli["csv"], "streamed, writes replay.csv"),
        ("`dualarm replay PARQUET --no-figures`", *cli["parquet"],
         "streamed, writes replay.parquet"),
        ("`dualarm replay CSV` with figures", *cli["csv_fig"], ""),
        ("`dualarm replay PARQUET` with figures", *cli["parquet_fig"], ""),
    ]
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# Replay benchmark: {n:,} rows", "",
             f"`python benchmarks/bench_replay.py --rows {n} --repeat {args.repeat}`, "
             f"{when}, on {os.cpu_count()} CPUs ({cpu}), Python {platform.python_version()}, "
             f"NumPy {np.__version__}; load average {load_before:.1f} before, {load:.1f} at "
             f"the end. The steps in this process ran once; each command "
             f"{args.repeat} times in interleaved rounds (median, min–max).", "",
             "| step | time (s) | min–max (s) | rows/s (median) | peak memory (MB) | notes |",
             "|---|---:|---:|---:|---:|---|"]
    for name, sec, lo, hi, mem, note in rows:
        rate = f"{(1000 if 'start-up' in name else n) / sec:,.0f}"
        mem_txt = "" if mem is None else f"{mem:.0f}"
        spread = "" if lo is None else f"{lo:.2f}–{hi:.2f}"
        lines.append(f"| {name} | {sec:.2f} | {spread} | {rate} | {mem_txt} | {note} |")
    text = "\n".join(lines) + "\n"
    print(text)
    save_result("replay.md", text, overwrite=args.overwrite)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
