"""The first run of each command in a fresh process: ahead-of-time kernels vs numba's JIT.

    python benchmarks/bench_first_call.py [--repeat 5] [--cold 2]

Runs ``dualarm distance --left 0,0,0,0,0,0,0 --right 0,0,0,0,0,0,0`` (through
``python -c "from dualarm.cli import main; ..."``, what the console script does) as a fresh
process, and reports its wall time and CPU time (user + sys of the child, from
``os.wait4``):

- ``aot``: the ahead-of-time module ``dualarm._kernels_aot`` (built at install;
  the row says "not built" and is skipped when ``dualarm.kernel_info()`` does not report it);
- ``jit, cache warm``: ``DUALARM_KERNEL=jit`` with a numba cache that already holds the
  kernel (a temporary ``NUMBA_CACHE_DIR`` filled by the first cold run);
- ``jit, cache cold``: ``DUALARM_KERNEL=jit`` with an empty temporary ``NUMBA_CACHE_DIR``:
  the first call after an install without the AOT module.

Also ``python -c "import dualarm"`` alone, and whether numba was imported in each case.
Then every command of :data:`COMMANDS` (``distance`` on the default and on the
``iiwa7-links`` preset, ``config``, ``replay`` of the 200-row
``tests/data/replay_small.csv`` without and with its figures, and ``--help`` of ``analyze``,
``validate``, ``simulate``) as a fresh process with an empty ``NUMBA_CACHE_DIR`` (each run
its own): the first run after an install, with the kernels this install has
(``dualarm.kernel_info()``), and those that run JIT kernels again with a warm numba cache.
The machine's load average (1 min) before and after is printed: wall times on a loaded
machine are longer than on an idle one, CPU times much less so. Prints a Markdown table and
writes it to benchmarks/results/first_call.md (an existing one only with ``--overwrite``).
Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _host import save_result  # benchmarks/ is the script's directory

import dualarm

HERE = Path(__file__).resolve().parent
SRC = str(Path(dualarm.__file__).resolve().parents[1])
ARGS = ["distance", "--left", "0,0,0,0,0,0,0", "--right", "0,0,0,0,0,0,0"]
DISTANCE = (f"import sys\nfrom dualarm.cli import main\nrc = main({ARGS!r})\n"
            "print('numba' in sys.modules, file=sys.stderr)\nraise SystemExit(rc)\n")
IMPORT = "import sys, dualarm\nprint('numba' in sys.modules, file=sys.stderr)\n"
ROOT = Path(__file__).resolve().parents[1]
SMALL_LOG = ROOT / "tests" / "data" / "replay_small.csv"
#: (name, arguments of dualarm ("{out}" is a new directory for each run), whether it runs
#: JIT kernels: then also timed with a warm numba cache, as after the install's warm step).
COMMANDS = (
    ("`dualarm distance`", ARGS, False),
    ("`dualarm distance --preset iiwa7-links`", [*ARGS, "--preset", "iiwa7-links"], True),
    ("`dualarm config`", ["config"], False),
    ("`dualarm replay` (200 rows, `--no-figures`)",
     ["replay", str(SMALL_LOG), "--out", "{out}", "--no-figures"], True),
    ("`dualarm replay` (200 rows, with its 3 figures)",
     ["replay", str(SMALL_LOG), "--out", "{out}"], True),
    ("`dualarm analyze --help`", ["analyze", "--help"], False),
    ("`dualarm validate --help`", ["validate", "--help"], False),
    ("`dualarm simulate --help`", ["simulate", "--help"], False),
)


def command_code(argv: list[str]) -> str:
    """``python -c`` code running ``dualarm ARGV`` as the console script does."""
    return ("import sys\nfrom dualarm.cli import main\ntry:\n"
            f"    rc = main({argv!r})\nexcept SystemExit as exc:\n"
            "    rc = exc.code or 0\nprint('numba' in sys.modules, file=sys.stderr)\n"
            "raise SystemExit(rc)\n")


def run_command(argv: list[str], **env) -> tuple[float, float, bool]:
    with tempfile.TemporaryDirectory() as out:
        return run(command_code([a.replace("{out}", str(Path(out) / "o")) for a in argv]),
                   **env)


def run(code: str, **env) -> tuple[float, float, bool]:
    """(wall s, child CPU s, numba imported) of ``python -c code`` in a fresh process."""
    e = {k: v for k, v in os.environ.items()
         if k not in ("DUALARM_KERNEL", "NUMBA_CACHE_DIR")}
    e["PYTHONPATH"] = SRC + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env)
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", code], env=e, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    err = p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"the command failed ({p.returncode}): {err.strip()}")
    return wall, usage.ru_utime + usage.ru_stime, err.strip().splitlines()[-1] == "True"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of the warm cases")
    ap.add_argument("--cold", type=int, default=2, help="runs with an empty numba cache")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace benchmarks/results/first_call.md with this run")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    rows = []

    def row(name: str, samples: list[tuple[float, float, bool]], note: str = "") -> None:
        walls = [s[0] for s in samples]
        cpus = [s[1] for s in samples]
        rows.append((name, len(samples), min(walls), statistics.median(walls),
                     statistics.median(cpus), "yes" if samples[0][2] else "no", note))

    run(IMPORT)  # the interpreter's files in the page cache
    row("`import dualarm`", [run(IMPORT) for _ in range(args.repeat)])
    info = dualarm.kernel_info()
    if info["single"] == "aot":
        run(DISTANCE)
        row("`dualarm distance`, aot", [run(DISTANCE) for _ in range(args.repeat)])
    else:
        rows.append(("`dualarm distance`, aot", 0, None, None, None, "", info["detail"]))
    with tempfile.TemporaryDirectory() as warm_dir:
        cold = []
        for k in range(args.cold):
            with tempfile.TemporaryDirectory() as d:
                cold.append(run(DISTANCE, DUALARM_KERNEL="jit",
                                NUMBA_CACHE_DIR=warm_dir if k == 0 else d))
        warm = [run(DISTANCE, DUALARM_KERNEL="jit", NUMBA_CACHE_DIR=warm_dir)
                for _ in range(args.repeat)]
    row("`dualarm distance`, jit, cache warm", warm)
    row("`dualarm distance`, jit, cache cold", cold, "empty NUMBA_CACHE_DIR")
    kinds = f"single {info['single']}, batch {info['batch']}"
    cmd_rows = []
    for name, argv, jit in COMMANDS:
        samples = []
        for _ in range(args.cold):
            with tempfile.TemporaryDirectory() as d:
                samples.append(run_command(argv, NUMBA_CACHE_DIR=d))
        cmd_rows.append((name, samples, "empty NUMBA_CACHE_DIR"))
        if jit:
            with tempfile.TemporaryDirectory() as d:
                run_command(argv, NUMBA_CACHE_DIR=d)
                warm = [run_command(argv, NUMBA_CACHE_DIR=d) for _ in range(args.cold)]
            cmd_rows.append((name, warm, "numba cache warm"))
    load1 = os.getloadavg()[0]
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip()
                   for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    lines = [
        "# First run of a command in a fresh process",
        "",
        f"`python benchmarks/bench_first_call.py --repeat {args.repeat} --cold {args.cold}` "
        f"on {os.cpu_count()} CPUs ({cpu}), Python {platform.python_version()}; load "
        f"average (1 min) {load0:.1f} before, {load1:.1f} after. Single-configuration "
        f"kernel in this install: {info['detail']}.",
        "",
        "| case | runs | wall min (s) | wall median (s) | CPU median (s) | numba imported "
        "| notes |",
        "|---|---:|---:|---:|---:|---|---|",
    ]
    for name, n, wmin, wmed, cmed, numba, note in rows:
        if n == 0:
            lines.append(f"| {name} | 0 | | | | | {note} |")
        else:
            lines.append(f"| {name} | {n} | {wmin:.2f} | {wmed:.2f} | {cmed:.2f} | {numba} "
                         f"| {note} |")
    lines += ["", f"Every command's first run in a fresh process, kernels of this install: "
              f"{kinds}:", "",
              "| command | runs | wall min (s) | wall median (s) | CPU median (s) "
              "| numba imported | notes |",
              "|---|---:|---:|---:|---:|---|---|"]
    for name, samples, note in cmd_rows:
        walls = [x[0] for x in samples]
        cpus = [x[1] for x in samples]
        lines.append(f"| {name} | {len(samples)} | {min(walls):.2f} | "
                     f"{statistics.median(walls):.2f} | {statistics.median(cpus):.2f} | "
                     f"{'yes' if samples[0][2] else 'no'} | {note} |")
    text = "\n".join(lines) + "\n"
    print(text)
    save_result("first_call.md", text, overwrite=args.overwrite)


if __name__ == "__main__":
    main()
