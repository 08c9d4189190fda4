"""How often the paper's 9 pairs miss what every pair sees, on random configurations.

    python benchmarks/pair_sets.py [--n 200000] [--seed 0]

Configurations uniform in the joint limits of ``DualArmSystem.paper()``; prints the share
in which a pair with AB or A'B' is the closest with every pair (``pairs="all"``), and the
share in which the paper's 9 pairs report dc >= df where every pair reports dc < df. A
count, not a time: the machine's load does not change it. Not a test.
"""

from __future__ import annotations

import argparse

import numpy as np

from dualarm import DualArmSystem


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    paper = DualArmSystem.paper()
    every = paper.replace(pairs="all")
    rng = np.random.default_rng(args.seed)
    ql = rng.uniform(paper.left.lower, paper.left.upper, (args.n, 7))
    qr = rng.uniform(paper.right.lower, paper.right.upper, (args.n, 7))
    a = every.min_distance(ql, qr)
    b = paper.min_distance(ql, qr)
    pair = np.asarray(a.pair)
    shoulder = (pair[:, 0] == 0) | (pair[:, 1] == 0)
    df = paper.threshold
    miss = (np.asarray(b.clearance) >= df) & (np.asarray(a.clearance) < df)
    print(f"{args.n} configurations (seed {args.seed}): AB or A'B' in the closest pair with "
          f"every pair {100 * shoulder.mean():.1f} %; the paper's 9 pairs dc >= df where "
          f"every pair gives dc < df {100 * miss.mean():.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
