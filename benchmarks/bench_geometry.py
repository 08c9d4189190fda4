"""The distance models against exact mesh distances, and the speed of their kernels.

Run:  python benchmarks/bench_geometry.py [--samples N] [--robots iiwa7,iiwa14,panda,xarm6]
      [--overwrite] (without it an existing benchmarks/results/geometry.md is kept)
      (needs coal, pybullet and the LBR iiwa 7 meshes at ../shared/data/lbr_iiwa7 for
      iiwa7; a robot whose data is absent is left out and named)

For every robot, both arms from its URDF on the paper mounting (df = 0.2 m), it fits

- key-segments: one radius per key segment (``fit_system``, ``dualarm fit``);
- per-link capsules: one capsule per link in its own frame (``--hulls none``);
- per-link, fixed links exact: + the polytope of the links fixed to the base, always
  refined (``--hulls fixed --refine-band inf``);
- per-link, refined below df: a polytope per link, pairs refined when their capsule
  clearance is below df (``--hulls all --refine-band 0``);
- per-link, refined below df + 0.1 m (``--hulls all --refine-band 0.1``, the fit's
  default);

and validates each with ``validate`` (coal, N random in-limit configurations, seed 0):
over-estimates, worst dc - true, mean / 95th percentile of true - dc where dc < df, false
stiffening (share of those configurations whose true distance is >= df, >= df + 5 cm).
Then it times each model's kernel on one thread (CPU time of this thread, so the figure
does not count time the shared machine gave to other processes): one configuration through
the compiled single-configuration call (``SystemKernel.evaluate_one``, no Python wrapper)
and a batch of 20 000 (``evaluate_serial``), the best of 5, on the same random
configurations.

Prints Markdown and writes benchmarks/results/geometry.md.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
from _host import save_result  # benchmarks/ is the script's directory

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "data"
N_TIME = 20000
SEED = 0


def robots():
    import pybullet_data

    d = Path(pybullet_data.getDataPath())
    return {
        "iiwa7": dict(urdf=SHARED / "lbr_iiwa7" / "iiwa7.urdf", base="lbr_link_0",
                      tip="lbr_link_ee", dirs=(), keys=None,
                      label="LBR iiwa 7 R800 (lbr_description meshes)"),
        "iiwa14": dict(urdf=d / "kuka_iiwa" / "model.urdf", base="lbr_iiwa_link_0",
                       tip="lbr_iiwa_link_7", dirs=(), keys=None,
                       label="LBR iiwa 14 (pybullet_data)"),
        "panda": dict(urdf=d / "franka_panda" / "panda.urdf", base="panda_link0",
                      tip="panda_link8", dirs=(str(d / "franka_panda"),),
                      keys=("panda_link0", "panda_link2", "panda_link4", "panda_link5",
                            "panda_link8"),
                      label="Franka Panda (pybullet_data; key segments with key links)"),
        "xarm6": dict(urdf=d / "xarm" / "xarm6_robot.urdf", base="link_base", tip="link6",
                      dirs=(str(d / "xarm"),), keys=None,
                      label="UFACTORY xArm 6 (pybullet_data)"),
    }


def arms(spec, keys=None):
    from dualarm import Arm

    return [Arm.from_urdf(str(spec["urdf"]), spec["base"], spec["tip"], key_links=keys,
                          package_dirs=spec["dirs"], name=side) for side in ("left", "right")]


def models(spec):
    """(name, system or the reason it could not be built) per model."""
    from dualarm.geometry.fit import fit_system
    from dualarm.geometry.links import fit_links_system

    out = []
    try:
        out.append(("key-segments", fit_system(*arms(spec, spec["keys"])).system))
    except ValueError as exc:
        out.append(("key-segments", f"fit fails: {exc}"))
    left, right = arms(spec)
    full = fit_links_system(left, right, key_segments=False)
    caps = tuple(tuple(replace(c, hull=None, hull_slack=0.0) for c in side)
                 for side in full.system.links)
    fixed = tuple(tuple(c if c.frame == 0 else replace(c, hull=None, hull_slack=0.0)
                        for c in side) for side in full.system.links)
    s = full.system
    out.append(("per-link capsules", s.replace(links=caps)))
    out.append(("per-link, fixed links exact", s.replace(links=fixed, refine_band=math.inf)))
    out.append(("per-link, refined below df", s.replace(refine_band=0.0)))
    out.append(("per-link, refined below df + 0.1 m", s.replace(refine_band=0.1)))
    return out


def timing(system):
    from dualarm.distance import _kernels as K

    rng = np.random.default_rng(1)
    ql = rng.uniform(system.left.lower, system.left.upper, (N_TIME, system.left.n_joints))
    qr = rng.uniform(system.right.lower, system.right.upper, (N_TIME, system.right.n_joints))
    k = system.kernel
    one, cfg, buf = K.evaluate_one, k.single_config(), k.new_buffer()
    ints = np.array([0, 1, 1, 1], dtype=np.int64)
    outf = np.empty((N_TIME, 8))
    outi = np.empty((N_TIME, 4), dtype=np.int64)
    one(ql[0], qr[0], cfg, buf)
    K.evaluate_serial(ql[:10], qr[:10], k._params, k._pairs, ints, outf, outi,
                      np.empty((0, 2, 5, 3)))
    ts, tb = [], []
    for _ in range(5):
        t0 = time.thread_time()
        for i in range(5000):
            one(ql[i], qr[i], cfg, buf)
        ts.append((time.thread_time() - t0) / 5000)
        t0 = time.thread_time()
        K.evaluate_serial(ql, qr, k._params, k._pairs, ints, outf, outi,
                          np.empty((0, 2, 5, 3)))
        tb.append((time.thread_time() - t0) / N_TIME)
    return min(ts), min(tb)


def main() -> int:
    from dualarm.geometry.validate import validate

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--robots", default="iiwa7,iiwa14,panda,xarm6")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace benchmarks/results/geometry.md with this run")
    args = ap.parse_args()
    numba.set_num_threads(1)
    load0 = os.getloadavg()
    t_start = time.time()
    specs = robots()
    lines = ["# Distance models against exact mesh distances", "",
             f"`python benchmarks/bench_geometry.py --samples {args.samples}`; "
             f"{datetime.date.today().isoformat()}; {platform.machine()}, "
             f"{os.cpu_count()} cores; load average before the run "
             f"{load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} (1 / 5 / 15 min; the "
             "machine is shared); numba threads 1.", "",
             f"Each robot: both arms from its URDF on the paper mounting, df = 0.2 m, "
             f"{args.samples} random in-limit configurations (seed {SEED}), exact mesh "
             "distance by coal. Conservatism = true - dc where dc < df; false stiffening = "
             "share of the configurations with dc < df whose true distance is >= df "
             "(>= df + 5 cm). Kernel: CPU time of one thread, best of 5; the key-segment "
             "kernel on the same robot is the reference (ratio).", ""]
    for name in args.robots.split(","):
        spec = specs[name]
        if not Path(spec["urdf"]).is_file():
            lines += [f"## {name}: absent ({spec['urdf']})", ""]
            continue
        lines += [f"## {spec['label']}", "",
                  "| model | pairs | dc > true | worst dc - true (mm) | dc < df | "
                  "conservatism mean / p95 (mm) | false stiffening >= df / >= df + 5 cm | "
                  "single config (us) | batch (us/config) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        ref = None
        for label, system in models(spec):
            if isinstance(system, str):
                lines.append(f"| {label} | {system} | | | | | | | |")
                continue
            rep = validate(system, samples=args.samples, seed=SEED)
            ts, tb = timing(system)
            if ref is None and label == "key-segments":
                ref = (ts, tb)
            ratio = (f" ({ts / ref[0]:.2f}x)", f" ({tb / ref[1]:.2f}x)") if ref else ("", "")
            npairs = len(system.element_pairs)
            lines.append(
                f"| {label} | {npairs} | {rep.over} | {rep.worst_over * 1e3:+.2f} | "
                f"{rep.n_near} | {rep.conservatism_mean * 1e3:.1f} / "
                f"{rep.conservatism_p95 * 1e3:.1f} | {100 * rep.false_stiffening:.1f} % / "
                f"{100 * rep.false_stiffening_far:.1f} % | {ts * 1e6:.2f}{ratio[0]} | "
                f"{tb * 1e6:.3f}{ratio[1]} |")
            print(lines[-1], flush=True)
        lines.append("")
    load1 = os.getloadavg()
    lines += [f"Run time {time.time() - t_start:.0f} s; load average after "
              f"{load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f}.", ""]
    text = "\n".join(lines)
    print(text)
    save_result("geometry.md", text, overwrite=args.overwrite)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
