"""How near the handles come in a campaign cell judged by a per-link model.

    python benchmarks/handle_gap.py [--preset iiwa7-links] [--policy paper] [--force 60]
                                    [--approach fast] [--motions I,II,III]

Runs each cell of ``dualarm campaign`` (the preset's own contact geometry, ``links`` for
``iiwa7-links``; reacting person, hand offsets x3: :func:`dualarm.sim.campaign.run_one`'s
setup) and evaluates the key segments of ``iiwa7-covered`` on the run's joint angles: the
smallest clearance of its covering capsules and where, and the smallest distance between
the two tool axes D-E and D'-E' (radius 0). The per-link model's fitted links end at the
flange face; its handle link (a capsule to E, 0.0735 m beyond it) and the key segments' DE
cover the handle, so the shape gap's pair shows whether the handles are what the per-link
monitor sees. A measurement (docs/results.md, "Campaign on `iiwa7-links` beside
`iiwa7-covered`"), not a test.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="iiwa7-links")
    ap.add_argument("--policy", default="paper")
    ap.add_argument("--force", type=float, default=60.0)
    ap.add_argument("--approach", choices=("nominal", "fast"), default="fast")
    ap.add_argument("--motions", default="I,II,III")
    args = ap.parse_args()

    from dualarm.logs import pair_code
    from dualarm.sim.campaign import APPROACH_TIMES, OFFSET_SCALE, RunSpec, campaign_system
    from dualarm.sim.model import default_geometry
    from dualarm.sim.motions import get_motion
    from dualarm.sim.run import simulate
    from dualarm.sim.tester import HandParams

    system = campaign_system(args.preset)
    covered = campaign_system("iiwa7-covered")
    tools = covered.replace(radius=0.0, pairs=[(3, 3)])  # D-E against D'-E', radius 0
    geometry = default_geometry(system)
    for m in args.motions.split(","):
        spec = RunSpec(m, args.policy, args.force, args.approach, geometry, "person",
                       args.preset)
        mo = get_motion(m, system=system).variant(
            approach_time=APPROACH_TIMES[args.approach], scale=OFFSET_SCALE)
        res = simulate(system, mo, args.policy, monitor=args.policy != "none",
                       duration=spec.duration, progress=False,
                       hand=HandParams.person(args.force).with_(react=True),
                       geometry=geometry)
        log = res.log
        c = np.asarray(covered.min_distance(log.q_left, log.q_right,
                                            check_limits=False).clearance)
        k = int(np.argmin(c))
        w = covered.min_distance(log.q_left[k], log.q_right[k], check_limits=False)
        axes = np.asarray(tools.min_distance(log.q_left, log.q_right,
                                             check_limits=False).distance)
        print(f"{m} {args.policy} {args.force:g} N {args.approach} on {args.preset}: "
              f"contact {res.contact}, shape gap {res.min_geom_distance:.3f} m "
              f"({res.min_geom_pair}), dc min {np.nanmin(log.dc):.3f} m; iiwa7-covered "
              f"capsules min {c[k]:.3f} m on {pair_code(*map(int, w.pair))} at "
              f"t = {log.t[k]:.2f} s; tool axes D-E / D'-E' min {axes.min():.3f} m")


if __name__ == "__main__":
    main()
