"""Fleet analysis throughput: synthetic sessions through ``dualarm.analysis.fleet`` on Dask.

    python benchmarks/bench_analyze.py [--rows-total 100000000] [--sessions 100]
                                       [--workers 1,2] [--check] [--keep DIR]

Generates ``--sessions`` joint-only Parquet session logs (t and the 14 joint angles, 1 kHz,
smooth random motion within 90 % of the limits of the paper's arms, as
benchmarks/bench_replay.py) with ``--rows-total`` rows in all into a temporary directory
(after checking the free disk space: about 125 bytes a row), waits for the kernel to write
them back to disk (``os.sync``), then runs :func:`dualarm.analysis.fleet.analyze` on a
local Dask cluster of 1 and 2 worker processes (one thread each) and reports rows/s and
the peak resident memory of each worker (VmHWM, queried on the workers after the run).
``--check`` also replays every session alone in this process and compares the per-session
numbers (rows, min dc and its time and pair, time below df, detections, faults): they must
be identical.
Prints a Markdown table and writes it to benchmarks/results/analyze.md (an existing one
only with ``--overwrite``). Not a test.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dualarm import DualArmSystem
from dualarm.analysis.fleet import analyze
from dualarm.analysis.replay import Summary, replay
from dualarm.logs import REPLAY_COLUMNS, LogFileWriter, open_log, read_log

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _host import save_result  # noqa: E402  (benchmarks/ is the script's directory)
from bench_replay import trajectories  # noqa: E402

BYTES_PER_ROW = 125  # Parquet, 15 float64 columns, snappy (measured: 124 B/row)


def generate(out: Path, sessions: int, rows_total: int, system: DualArmSystem) -> list[Path]:
    per = rows_total // sessions
    paths = []
    for k in range(sessions):
        p = out / f"session_{k:04d}.parquet"
        rng = np.random.default_rng(1000 + k)
        with LogFileWriter(p, columns=REPLAY_COLUMNS) as w:
            for s in range(0, per, 1_000_000):  # at most 10^6 rows in memory
                m = min(1_000_000, per - s)
                log = trajectories(system, m, rng)
                log.t = log.t + s * 1e-3
                w.write(log)
        paths.append(p)
    return paths


def _warm() -> int:
    """Load the compiled kernels on a worker (numba cache) before the clock starts."""
    system = DualArmSystem.paper()
    log = trajectories(system, 5000, np.random.default_rng(0))
    acc = Summary(threshold=system.threshold)
    acc.add(replay(log, system))
    return acc.rows


def _worker_peak_mb() -> float:
    """The worker's peak resident memory, MB: VmHWM of its address space on Linux (reset
    by exec; ``ru_maxrss`` is kept across exec, so a worker started by a process holding a
    generated session would report that process's peak), else ``ru_maxrss``."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run(paths: list[Path], out: Path, system: DualArmSystem, workers: int) -> dict:
    """analyze on a fresh local cluster with the workers' environment of ``dualarm analyze``
    (worker_environ); wall time and the workers' peak memory."""
    import dask
    from distributed import Client, LocalCluster

    from dualarm.analysis.fleet import worker_environ

    environ = {f"distributed.nanny.pre-spawn-environ.{k}": v
               for k, v in worker_environ(workers).items()}
    with dask.config.set(environ), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         dashboard_address=None, silence_logs=50) as cluster, \
            Client(cluster) as client:
        client.run(_warm)  # workers up and kernels loaded before the clock starts
        t0 = time.perf_counter()
        rows = analyze([str(p) for p in paths], out, system=system,
                       scheduler=cluster.scheduler_address, figures=False)
        wall = time.perf_counter() - t0
        peaks = client.run(_worker_peak_mb)
    return {"wall": wall, "rows": rows, "peaks": sorted(peaks.values())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows-total", type=int, default=100_000_000)
    ap.add_argument("--sessions", type=int, default=100)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--check", action="store_true",
                    help="compare with replaying each session alone")
    ap.add_argument("--keep", metavar="DIR", help="generate into DIR and keep it")
    ap.add_argument("--result", default="analyze.md", metavar="NAME",
                    help="file name in benchmarks/results/ (default analyze.md)")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace the results file with this run")
    args = ap.parse_args()
    system = DualArmSystem.paper()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_analyze_"))
    work.mkdir(parents=True, exist_ok=True)
    need = args.rows_total * BYTES_PER_ROW
    free = shutil.disk_usage(work).free
    if need > 0.8 * free:
        raise SystemExit(f"{args.rows_total:,} rows need about {need / 1e9:.1f} GB, "
                         f"{free / 1e9:.1f} GB free in {work}: use --rows-total smaller")
    t0 = time.perf_counter()
    paths = generate(work / "sessions", args.sessions, args.rows_total, system)
    t_gen = time.perf_counter() - t0
    # the kernel writes the new files back to disk for a while after they are closed:
    # let it finish first, so the analysis does not share the cores with that write-back
    # (an analysis reads sessions recorded long before)
    t0 = time.perf_counter()
    os.sync()
    t_sync = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in paths)
    n = sum(int(open_log(p).num_rows) for p in paths)
    results = {}
    for w in (int(x) for x in args.workers.split(",")):
        results[w] = run(paths, work / f"out{w}", system, w)
        print(f"{w} worker(s): {results[w]['wall']:.1f} s, "
              f"{n / results[w]['wall']:,.0f} rows/s", file=sys.stderr)
    check = ""
    if args.check:
        first = next(iter(results.values()))["rows"]
        bad = 0
        for p, r in zip(paths, first, strict=True):
            acc = Summary(threshold=system.threshold)
            acc.add(replay(read_log(p), system))
            ref = acc.result()
            same = (r["rows"] == ref["rows"] and r["min_dc_m"] == ref["min_dc"]
                    and r["min_dc_t_s"] == ref["min_dc_t"]
                    and r["min_dc_pair"] == ref["min_dc_pair"]
                    and r["time_below_df_s"] == ref["time_below_df_s"]
                    and r["detections"] == ref["detections"]
                    and r["faults"] == ref["fault_rows"]
                    and json.loads(r["faults_by_reason"]) == ref["faults"])
            bad += not same
        others = [v["rows"] for v in results.values()]
        agree = all(o == others[0] for o in others)
        check = (f"Check: {len(paths) - bad} of {len(paths)} sessions identical to replaying "
                 f"each alone; worker counts agree: {agree}.")
        print(check, file=sys.stderr)
    load = os.getloadavg()[0]
    cmd = (f"python benchmarks/bench_analyze.py --rows-total {args.rows_total} "
           f"--sessions {args.sessions} --workers {args.workers}"
           + (" --check" if args.check else ""))
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# Fleet analysis benchmark: {n:,} rows in {len(paths)} sessions", "",
             f"`{cmd}`, ended {when}, on {os.cpu_count()} CPUs "
             f"({platform.processor() or platform.machine()}), Python "
             f"{platform.python_version()}; load average {load:.1f} at the end. Input: "
             f"{size / 1e9:.2f} GB of Parquet "
             f"(generated in {t_gen:.0f} s, written back to disk in {t_sync:.0f} s before "
             "the runs).", "",
             "| workers | time (s) | rows/s | peak memory per worker (MB) |",
             "|---:|---:|---:|---|"]
    for w, r in results.items():
        lines.append(f"| {w} | {r['wall']:.1f} | {n / r['wall']:,.0f} | "
                     f"{', '.join(f'{p:.0f}' for p in r['peaks'])} |")
    if check:
        lines += ["", check]
    text = "\n".join(lines) + "\n"
    print(text)
    save_result(args.result, text, overwrite=args.overwrite)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
