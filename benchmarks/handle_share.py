"""Where the handle link of ``iiwa7-links`` is the closest pair, and what ``validate`` says
of the detections with and without it.

    python benchmarks/handle_share.py [--samples 20000] [--seed 3] [--validate 1000]
                                      [--urdf ../shared/data/lbr_iiwa7/iiwa7.urdf]

1. ``--samples`` random in-limit configurations (seeded): how many have dc < df, in how
   many of those a handle is in the closest pair, and how many the meshes' fit alone (the
   preset without its handle) detects.
2. ``--validate`` configurations (``dualarm validate``'s draw, seed 0) on the LBR iiwa 7
   meshes (``--urdf``; skipped when absent): the detections split by whether a handle is
   in the closest pair, each with its false-stiffening rate against the meshes (which have
   no handle) and its conservatism. A measurement (docs/concepts/geometry.md, "The
   handle"), not a test.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--validate", type=int, default=1000, metavar="N")
    ap.add_argument("--urdf", default=str(ROOT / ".." / "shared" / "data" / "lbr_iiwa7" /
                                          "iiwa7.urdf"))
    args = ap.parse_args()

    from dualarm.geometry.links import HANDLE_LINK
    from dualarm.geometry.presets import preset, preset_links

    s = preset("iiwa7-links").system
    fitted = preset_links("iiwa7-links")
    s0 = s.replace(links=(fitted, fitted))
    df = s.threshold
    handle = [names.index(HANDLE_LINK) for names in s.element_names]

    rng = np.random.default_rng(args.seed)
    ql = rng.uniform(s.left.lower, s.left.upper, (args.samples, 7))
    qr = rng.uniform(s.right.lower, s.right.upper, (args.samples, 7))
    r = s.min_distance(ql, qr)
    dc, el = np.asarray(r.clearance), np.asarray(r.elements)
    dc0 = np.asarray(s0.min_distance(ql, qr).clearance)
    on = (el[:, 0] == handle[0]) | (el[:, 1] == handle[1])
    near = dc < df
    print(f"{args.samples} random configurations (seed {args.seed}), df {df:g} m: "
          f"{int(near.sum())} with dc < df, a handle in the closest pair of "
          f"{int((near & on).sum())}; the fit alone detects {int((dc0 < df).sum())}, "
          f"{int((near & (dc0 >= df)).sum())} are detected only with the handle; "
          f"dc with the handle above the fit's: {int((dc > dc0).sum())}")

    urdf = Path(args.urdf)
    if args.validate <= 0:
        return
    if not urdf.is_file():
        print(f"validate skipped: the LBR iiwa 7 meshes are absent: {urdf}")
        return
    import math

    from dualarm.geometry.links import carry_meshes
    from dualarm.geometry.validate import validate
    from dualarm.model.arm import Arm

    left = Arm.from_urdf(str(urdf), "lbr_link_0", "lbr_link_ee", name="left")
    right = Arm.from_urdf(str(urdf), "lbr_link_0", "lbr_link_ee", name="right")
    # what `dualarm validate --urdf` does on the system's own robot: the URDF's meshes on
    # the system's arms
    on_urdf = s.replace(left=carry_meshes(left, s.left), right=carry_meshes(right, s.right))
    rep = validate(on_urdf, samples=args.validate, seed=0)
    rng = np.random.default_rng(0)  # validate's draw, to know each configuration's pair

    def draw(arm):
        lo = np.where(np.isfinite(arm.lower), arm.lower, -math.pi)
        hi = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
        return rng.uniform(lo, hi, (args.validate, arm.n_joints))

    vl, vr = draw(on_urdf.left), draw(on_urdf.right)
    r = on_urdf.min_distance(vl, vr)
    assert np.array_equal(np.asarray(r.clearance), rep.dc)
    el = np.asarray(r.elements)
    on = (el[:, 0] == handle[0]) | (el[:, 1] == handle[1])
    near = rep.dc < df
    for name, m in (("all detections", near), ("a handle in the pair", near & on),
                    ("no handle in the pair", near & ~on)):
        n = int(m.sum())
        if not n:
            print(f"{name}: none")
            continue
        cons = (rep.true - rep.dc)[m]
        print(f"{name}: {n}, true >= df {100 * np.mean(rep.true[m] >= df):.1f} %, "
              f">= df + 5 cm {100 * np.mean(rep.true[m] >= df + 0.05):.1f} %, conservatism "
              f"mean {1e3 * cons.mean():.1f} mm, p95 {1e3 * np.percentile(cons, 95):.1f} mm")


if __name__ == "__main__":
    main()
