"""The protective stop's hold stiffness against the hardest campaign cells (results.md).

Run:  python benchmarks/hold_stiffness.py [--stiffness 1500,6000]

Single runs of the campaign's cells `combined`, fast approach, 300 N, `iiwa14` meshes, the
reacting person (``dualarm.sim.campaign.run_one``), with
``ImpedanceGains.hold_stiffness`` set; prints one Markdown row per stiffness: the min hull
gap (m) of motions I, II, III, or TOUCH with the time of the first contact.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stiffness", default="1500,6000", help="N m/rad, comma-separated")
    args = ap.parse_args()
    from dualarm.sim.campaign import RunSpec, campaign_system, run_one
    from dualarm.sim.controller import ImpedanceGains

    load = os.getloadavg()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {load[0]:.2f}")
    system = campaign_system("iiwa14", None)
    print("| hold stiffness | I @ 300 N | II @ 300 N | III @ 300 N |")
    print("|---|---|---|---|")
    default = ImpedanceGains().hold_stiffness
    for k in (float(v) for v in args.stiffness.split(",")):
        gains = dataclasses.replace(ImpedanceGains(), hold_stiffness=k)
        cells = []
        for m in ("I", "II", "III"):
            row = run_one(RunSpec(m, "combined", 300.0, "fast", "meshes", "person", "iiwa14"),
                          system, gains=gains)
            cells.append(f"**TOUCH** ({row['first_contact_s']:.3f} s)" if row["contact"]
                         else f"{row['min_clearance_m']:.3f}")
        name = f"{k:g} N m/rad" + (" (the default)" if k == default else "")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    load = os.getloadavg()
    print(f"load after {load[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
