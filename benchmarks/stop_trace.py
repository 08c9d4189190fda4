"""One campaign cell as a time series: what the protective stop does to a fast push.

    python benchmarks/stop_trace.py MOTION POLICY FORCE_N APPROACH [--every 0.05]

Runs the cell of ``dualarm campaign`` (iiwa14 preset, mesh contacts, reacting person,
hand offsets x3: :func:`dualarm.sim.campaign.run_one`'s setup) and records, per tick and
arm, which control law ran (the impedance law or the stop's hold), the largest
|tau| / tau_max over the joints and the largest joint speed. Prints the state changes, a
line every ``--every`` s (state, fault, dc, K, hand forces, commanded repulsion, largest
|tau|/tau_max, largest |qdot|) and, per arm, the fraction of hold ticks with each joint at
its torque limit. A measurement (docs/guides/simulation.md, "The protective stop's hold"),
not a test.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("motion", choices=("I", "II", "III"))
    ap.add_argument("policy")
    ap.add_argument("force", type=float)
    ap.add_argument("approach", choices=("nominal", "fast"))
    ap.add_argument("--every", type=float, default=0.05, metavar="S")
    args = ap.parse_args()

    from dualarm.geometry.presets import preset
    from dualarm.sim import controller
    from dualarm.sim.campaign import OFFSET_SCALE, RunSpec
    from dualarm.sim.motions import get_motion
    from dualarm.sim.run import simulate
    from dualarm.sim.tester import HandParams

    rec: dict[tuple[float, str], tuple[bool, float, float, np.ndarray]] = {}
    base = controller.CartesianImpedance

    class Traced(base):
        def _note(self, data, law, tau):
            at = np.abs(tau) >= self.tau_max * (1 - 1e-9)
            rec[(round(float(data.time), 6), self.side)] = (
                law, float(np.max(np.abs(tau) / self.tau_max)),
                float(np.max(np.abs(data.qvel[self.dof]))), at)

        def hold(self, data, *a, **kw):
            tau = super().hold(data, *a, **kw)
            self._note(data, True, tau)
            return tau

        def torque(self, data, *a, **kw):
            tau = super().torque(data, *a, **kw)
            self._note(data, False, tau)
            return tau

    import dualarm.sim.run as run_mod

    run_mod.CartesianImpedance = Traced
    system = preset("iiwa14").system
    spec = RunSpec(args.motion, args.policy, args.force, args.approach, "meshes", "person",
                   "iiwa14")
    from dualarm.sim.campaign import APPROACH_TIMES

    mo = get_motion(args.motion, system=system).variant(
        approach_time=APPROACH_TIMES[args.approach], scale=OFFSET_SCALE)
    applied = args.policy != "none"
    t0 = time.perf_counter()
    res = simulate(system, mo, args.policy if applied else "paper", monitor=applied,
                   duration=spec.duration, progress=False,
                   hand=HandParams.person(args.force), geometry="meshes")
    s = res.summary()
    print(f"{args.motion} {args.policy} {args.force:g} N {args.approach}: contact "
          f"{res.contact} (first {res.first_contact:.3f} s, {sorted(res.contact_pairs)}), "
          f"min hull gap {res.min_geom_distance:.3f} m, min dc {s['dc_min']:.3f} m, "
          f"stop {s['stop_time']:.3f} s, wall {time.perf_counter() - t0:.1f} s")
    log = res.log
    st = np.asarray(log.state, dtype=object)
    prev = None
    for k in range(len(log)):
        if (st[k], log.fault[k]) != prev:
            print(f"  t = {log.t[k]:.3f} s -> {st[k]} {log.fault[k]} dc = {log.dc[k]:.3f} m "
                  f"K = {log.stiffness_left[k]:.0f} N/m")
            prev = (st[k], log.fault[k])
    step = max(1, round(args.every / (log.t[1] - log.t[0])))
    print("| t (s) | state | fault | dc (m) | K (N/m) | F hands (N) | repulsion (N) | law | "
          "max tau/tau_max | max qdot (rad/s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k in range(0, len(log), step):
        t = round(float(log.t[k]), 6)
        r = [rec.get((t, side)) for side in ("left", "right")]
        law = "/".join("hold" if x and x[0] else "imp" for x in r if x)
        tq = max((x[1] for x in r if x), default=float("nan"))
        qd = max((x[2] for x in r if x), default=float("nan"))
        print(f"| {t:.2f} | {st[k]} | {log.fault[k]} | {log.dc[k]:+.3f} | "
              f"{log.stiffness_left[k]:.0f} | {log.force_left[k]:.0f}/{log.force_right[k]:.0f}"
              f" | {np.linalg.norm(res.repulsion_left[k]):.1f} | {law} | {tq:.2f} | "
              f"{qd:.2f} |")
    for side in ("left", "right"):
        at = np.array([v[3] for (_, sd), v in rec.items() if sd == side and v[0]])
        if at.size:
            print(f"{side}: {len(at)} hold ticks; fraction at the torque limit per joint "
                  f"1..7: {np.round(at.mean(axis=0), 2).tolist()}")


if __name__ == "__main__":
    main()
