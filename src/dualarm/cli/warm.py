"""Fill numba's cache with every kernel the commands compile, so that their first run after
an install loads compiled code instead of compiling it.

    python -m dualarm.cli.warm         # once, after `pip install`

The distance kernels, the policy loop and the CSV formatter are built ahead of time
(dualarm._aot), so is the proof of the shoulder pairs a per-link preset leaves out; what
is left for numba's JIT is the fit's capsule radius grid and GJK (``dualarm fit``,
``dualarm validate``) and the JIT fallbacks of the ahead-of-time kernels. This runs each
of them once through the public calls the commands use (a replay of a small generated log,
a monitor tick of every policy, a capsule fit of a few points, the distance of two cubes,
one distance on every preset whose robot is installed, ``dualarm.distance.system.warm_up``),
with ``cache=True`` writing the result next to the sources (``__pycache__``) or into
``NUMBA_CACHE_DIR``. Numba re-validates each entry against its source file, so an edited
kernel is compiled again on its next call.
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _joint_log(path: Path, n: int = 60) -> None:
    """A small joint log of the paper's arms moving towards each other and back (rad)."""
    t = 1.0 + np.arange(n) * 0.005
    s = 0.2 + 0.8 * np.sin(np.linspace(0.0, np.pi, n)) ** 2
    q = np.array([0.3, 0.9, 0.0, -1.2, 0.0, 0.8, 0.0])
    cols = (["t"] + [f"q_left_{i}" for i in range(1, 8)]
            + [f"q_right_{i}" for i in range(1, 8)])
    rows = [",".join([f"{t[k]:.3f}"] + [f"{v:.6f}" for v in s[k] * q]
                     + [f"{v:.6f}" for v in s[k] * q]) for k in range(n)]
    path.write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n")


def warm(*, quiet: bool = False) -> float:
    """Run every JIT kernel once; returns the seconds it took."""
    from dualarm.cli import main
    from dualarm.distance.system import warm_up
    from dualarm.geometry.links import fit_capsule, polytope_distance
    from dualarm.geometry.presets import DEFAULT_PRESET, PRESETS, preset
    from dualarm.monitor import CollisionMonitor
    from dualarm.names import POLICIES

    t0 = time.perf_counter()
    warm_up()
    system = preset(DEFAULT_PRESET).system
    q = np.zeros(7)
    for policy in POLICIES:
        mon = CollisionMonitor(system, policy)
        mon.step(0.0, q, q)
        mon.step(0.001, q, q)
    fit_capsule(np.random.default_rng(0).normal(size=(40, 3)) * (0.05, 0.05, 0.2))
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    polytope_distance(cube, cube + 2.0)  # GJK of `fit` and `validate`
    for name in PRESETS:
        try:
            built = preset(name).system
        except (ImportError, OSError, ValueError):  # its robot's files are not installed
            continue
        built.min_distance(q, q)
    with tempfile.TemporaryDirectory(prefix="dualarm-warm-") as tmp:
        log = Path(tmp) / "joints.csv"
        _joint_log(log)
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            for k, fmt in enumerate(("csv", "parquet")):
                code = main(["replay", str(log), "--out", str(Path(tmp) / f"r{k}"),
                             "--format", fmt, "--no-figures"])
                if code != 0:
                    raise RuntimeError(f"the warm-up replay exited {code}: "
                                       f"{sink.getvalue().strip()[-300:]}")
    dt = time.perf_counter() - t0
    if not quiet:
        print(f"dualarm: numba's cache filled in {dt:.1f} s")
    return dt


if __name__ == "__main__":
    try:
        warm()
    except Exception as exc:  # the install goes on: the kernels compile on first use
        print(f"WARNING: dualarm: numba's cache was not filled "
              f"({type(exc).__name__}: {exc}); the first run of a command compiles",
              file=sys.stderr)
