"""Facts of the per-link model of the LBR iiwa 7 that docs/concepts/geometry.md quotes.

Run:  python benchmarks/link_model_facts.py [--samples 200000] [--seed 0]
      (needs the LBR iiwa 7 meshes at ../shared/data/lbr_iiwa7; a few minutes on 2 cores)

Fits the per-link model of ``dualarm fit`` with its defaults to ``iiwa7.urdf`` on the
paper mounting (every link pair checked: the model of geometry.md's tables) and prints

1. per link, how far the farthest vertex of its 64-vertex polytope P lies from the link's
   convex hull (GJK between the vertex and the hull; an upper bound), and P's slack;
2. over ``--samples`` random in-limit configurations of both arms: the largest per-link
   dc (the shoulder pairs cap it), and among the configurations with dc < df the
   smallest dc of the shoulder pairs alone (are they ever the closest pair there?);
3. the share of configurations whose dc is below df + 0.05 m and df + 0.1 m (refined by
   a system with that band: every capsule clearance is at most its polytope's).

Prints only; the figures go into the docs by hand with this command, its date and load.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
URDF = HERE.parent.parent / "shared" / "data" / "lbr_iiwa7" / "iiwa7.urdf"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if not URDF.exists():
        print(f"{URDF} is absent: see docs/concepts/geometry.md, the LBR iiwa 7 meshes")
        return 1
    from dualarm.geometry.fit import link_hull_points
    from dualarm.geometry.links import (
        MAX_VERTICES,
        fit_links_system,
        outer_polytope,
        polytope_distance,
        shoulder_pairs,
    )
    from dualarm.model.arm import Arm

    load0 = os.getloadavg()
    t0 = time.time()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs, load {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f}")
    arm = Arm.from_urdf(URDF, "lbr_link_0", "lbr_link_ee", name="left")

    print(f"\n## 1. Polytopes of {MAX_VERTICES} vertices against the links' hulls")
    worst = []
    for link in arm.links:
        H = link_hull_points(link)
        if len(H) == 0:
            continue
        P, slack = outer_polytope(H, max_vertices=MAX_VERTICES)
        far = max(polytope_distance(w[None, :], H)[1] for w in P)
        worst.append(far)
        print(f"{link.name}: {len(H)} hull vertices, P {len(P)} vertices, farthest vertex "
              f"{far * 1e3:.1f} mm from the hull, slack {slack:.1e} m")
    print(f"farthest vertex over the links: {min(worst) * 1e3:.1f} - {max(worst) * 1e3:.1f} mm")

    fit = fit_links_system(arm)
    system = fit.system
    shoulders = shoulder_pairs(system)
    caps = [{c.link: c for c in side} for side in system.links]
    rng = np.random.default_rng(args.seed)
    lo, hi = system.left.lower, system.left.upper
    n = int(args.samples)
    ql = rng.uniform(lo, hi, (n, 7))
    qr = rng.uniform(lo, hi, (n, 7))
    dc = np.asarray(system.min_distance(ql, qr).clearance)
    df = system.threshold
    print(f"\n## 2. {n} random in-limit configurations, df = {df:g} m, pairs checked: "
          f"{len(system.element_pairs)}")
    print(f"largest dc: {dc.max():.4f} m (shoulder pairs {shoulders})")
    near = np.flatnonzero(dc < df)
    # each shoulder pair's own distance (its polytopes, GJK's certified lower bound less
    # both slacks) where the monitor's dc is below df: is a shoulder pair ever closest?
    Fl = system.left.frames(ql[near], check_limits=False)
    Fr = system.right.frames(qr[near], check_limits=False)
    smallest = np.inf
    for a, b in shoulders:
        ca, cb = caps[0][a], caps[1][b]
        for k in range(len(near)):
            Ta = system.base_left @ Fl[k, ca.frame]
            Tb = system.base_right @ Fr[k, cb.frame]
            lb = polytope_distance(ca.hull, cb.hull, pose_a=Ta, pose_b=Tb)[0]
            smallest = min(smallest, lb - ca.hull_slack - cb.hull_slack)
    print(f"dc < df in {len(near)} configurations; there the shoulder pairs' smallest "
          f"distance is {smallest:.4f} m (df {df:g} m)")
    print("\n## 3. Refined share (dc below df + band)")
    for band in (0.05, 0.1):
        print(f"band {band:g} m: at least {100 * np.mean(dc < df + band):.1f} % of the "
              "configurations are refined")
    load1 = os.getloadavg()
    print(f"\nrun time {time.time() - t0:.0f} s; load after {load1[0]:.2f} / {load1[1]:.2f} / "
          f"{load1[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
