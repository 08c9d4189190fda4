"""Speed of the per-link kernel against the key-segment kernel, one thread.

Run:  python benchmarks/bench_links_speed.py [--runs 5] [--batch 100000] [--single 5000]
      [--bands 0,0.1] [--jit]

Systems: the preset ``iiwa7-covered`` (key segments, the reference) and the per-link
presets ``iiwa7-links`` and ``iiwa14-links`` at each refinement band B (``DualArmSystem(...,
refine_band=B)``, the presets' default 0.1 m), and their capsules alone (no polytope);
``iiwa7-links`` also without its handle link (the meshes' fit alone) at its band.
Configurations: uniform in the joint limits of each system's arms (seed 1), the paper
mounting. Each run times, interleaved (system after system, repeat after repeat), the
compiled single-configuration call (``SystemKernel.evaluate_one``, ahead-of-time build when
it matches the sources, else JIT; ``--jit``: always JIT) over ``--single`` configurations
and a batch of ``--batch`` (``evaluate_serial``), each the best of 5, CPU time of this
thread (so time the shared machine gives to other processes is not counted). A run's ratio
is a system's time over the reference's in that run; printed: the ratios' minimum, median
and maximum over the runs, and the load average before and after.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import time

import numba
import numpy as np

#: the kernel's key-point output, not wanted
NO_KEYS = np.empty((0, 2, 5, 3))


def systems(bands):
    from dualarm.geometry.presets import preset, preset_links

    out = [("iiwa7-covered (key segments)", preset("iiwa7-covered").system)]
    for name in ("iiwa7-links", "iiwa14-links"):
        s = preset(name).system
        caps = tuple(tuple(_no_hull(c) for c in side) for side in s.links)
        out.append((f"{name} capsules", s.replace(links=caps)))
        for b in bands:
            out.append((f"{name} B={b:g}", s.replace(refine_band=b)))
        if name == "iiwa7-links":  # its meshes' fit without the handle link, preset band
            fitted = preset_links(name)
            out.append((f"{name} fit alone (no handle) B={s.refine_band:g}",
                        s.replace(links=(fitted, fitted))))
    return out


def _no_hull(c):
    from dataclasses import replace

    return replace(c, hull=None, hull_slack=0.0)


def main() -> int:
    from dualarm.distance import _kernels as K

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--single", type=int, default=5000)
    ap.add_argument("--bands", default="0,0.1")
    ap.add_argument("--jit", action="store_true")
    args = ap.parse_args()
    numba.set_num_threads(1)
    bands = [float(x) for x in args.bands.split(",")]
    load0 = os.getloadavg()
    rows = []
    for label, s in systems(bands):
        rng = np.random.default_rng(1)
        ql = rng.uniform(s.left.lower, s.left.upper, (args.batch, s.left.n_joints))
        qr = rng.uniform(s.right.lower, s.right.upper, (args.batch, s.right.n_joints))
        k = s.kernel
        one = K.evaluate_one if args.jit else k.evaluate_one
        rows.append(dict(label=label, ql=ql, qr=qr, one=one, cfg=k.single_config(),
                         buf=k.new_buffer(), params=k._params, pairs=k._pairs,
                         outf=np.empty((args.batch, 8)),
                         outi=np.empty((args.batch, 4), dtype=np.int64),
                         single=[], batch=[], npairs=k._pairs.shape[0]))
    ints = np.array([0, 1, 1, 1], dtype=np.int64)
    for r in rows:  # compile / warm up
        r["one"](r["ql"][0], r["qr"][0], r["cfg"], r["buf"])
        K.evaluate_serial(r["ql"][:10], r["qr"][:10], r["params"], r["pairs"], ints,
                          r["outf"], r["outi"], NO_KEYS)
    ns = min(args.single, args.batch)
    for _ in range(args.runs):
        best = {id(r): [math.inf, math.inf] for r in rows}
        for _rep in range(5):
            for r in rows:
                one, ql, qr, cfg, buf = r["one"], r["ql"], r["qr"], r["cfg"], r["buf"]
                t0 = time.thread_time()
                for i in range(ns):
                    one(ql[i], qr[i], cfg, buf)
                t = (time.thread_time() - t0) / ns
                best[id(r)][0] = min(best[id(r)][0], t)
                t0 = time.thread_time()
                K.evaluate_serial(ql, qr, r["params"], r["pairs"], ints, r["outf"],
                                  r["outi"], NO_KEYS)
                t = (time.thread_time() - t0) / args.batch
                best[id(r)][1] = min(best[id(r)][1], t)
        for r in rows:
            r["single"].append(best[id(r)][0])
            r["batch"].append(best[id(r)][1])
    load1 = os.getloadavg()
    ref = rows[0]
    print(f"`python benchmarks/bench_links_speed.py --runs {args.runs} --batch {args.batch} "
          f"--single {args.single} --bands {args.bands}{' --jit' if args.jit else ''}`; "
          f"{datetime.date.today().isoformat()}; {platform.machine()}, {os.cpu_count()} "
          f"cores; load {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} before, "
          f"{load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f} after; numba threads 1; "
          f"kernel {'jit' if args.jit else 'evaluate_one of SystemKernel'}.")
    print()
    print("| system | pairs | single (us), best run | single ratio min / median / max | "
          "batch (us/config), best run | batch ratio min / median / max |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        rs = np.array(r["single"]) / np.array(ref["single"])
        rb = np.array(r["batch"]) / np.array(ref["batch"])
        print(f"| {r['label']} | {r['npairs']} | {min(r['single']) * 1e6:.2f} | "
              f"{rs.min():.2f} / {np.median(rs):.2f} / {rs.max():.2f} | "
              f"{min(r['batch']) * 1e6:.3f} | "
              f"{rb.min():.2f} / {np.median(rb):.2f} / {rb.max():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
