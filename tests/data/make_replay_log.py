"""Generate the small recorded joint logs used by tests/analysis/test_replay.py (run once, commit).

    python tests/data/make_replay_log.py

``replay_small.csv``: 200 rows at 200 Hz, t (s), q_left_1..7, q_right_1..7 (rad), the two
resultant forces (N, made up) and a sequence number, as a real robot's recorder would
write them (9 decimals, its own column order). The arms move smoothly from apart to a
near pose (dc < df), back, and close again. ``replay_small_deg.csv``: the same angles in
degrees, only t and the joint angles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dualarm import DualArmSystem

HERE = Path(__file__).resolve().parent


def near_pose(system: DualArmSystem) -> tuple[np.ndarray, np.ndarray]:
    """A pose pair with dc ~ -0.05 m, by a seeded random search within the limits."""
    rng = np.random.default_rng(2024)
    lo, hi = system.left.lower, system.left.upper
    ql = rng.uniform(0.8 * lo, 0.8 * hi, (20000, 7))
    qr = rng.uniform(0.8 * lo, 0.8 * hi, (20000, 7))
    dc = system.min_distance(ql, qr).clearance
    i = int(np.argmin(np.abs(dc + 0.05)))
    return ql[i], qr[i]


def main() -> None:
    system = DualArmSystem.paper()
    ql_near, qr_near = near_pose(system)
    n = 200
    t = 12.5 + np.arange(n) * 0.005                       # a recorder's clock, s
    s = 0.55 + 0.45 * np.sin(np.linspace(0, 2 * np.pi, n) * 0.9) ** 2
    ql = s[:, None] * ql_near
    qr = s[:, None] * qr_near
    dc = system.min_distance(ql, qr).clearance
    f_left = 2.0 + 30.0 * np.clip(0.25 - dc, 0, None) / 0.25
    f_right = 1.5 + 25.0 * np.clip(0.25 - dc, 0, None) / 0.25
    cols = (["seq", "t"] + [f"q_left_{i}" for i in range(1, 8)]
            + [f"q_right_{i}" for i in range(1, 8)] + ["force_left", "force_right"])
    rows = [",".join([str(k), f"{t[k]:.3f}"] + [f"{v:.9f}" for v in ql[k]]
                     + [f"{v:.9f}" for v in qr[k]] + [f"{f_left[k]:.3f}", f"{f_right[k]:.3f}"])
            for k in range(n)]
    (HERE / "replay_small.csv").write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n")
    cols = (["t"] + [f"q_left_{i}" for i in range(1, 8)] + [f"q_right_{i}" for i in range(1, 8)])
    rows = [",".join([f"{t[k]:.3f}"] + [f"{v:.9f}" for v in np.degrees(ql[k])]
                     + [f"{v:.9f}" for v in np.degrees(qr[k])]) for k in range(n)]
    (HERE / "replay_small_deg.csv").write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n")
    print(f"dc from {dc.max():.3f} to {dc.min():.3f} m; {np.count_nonzero(dc < 0.2)} rows "
          "below df")


if __name__ == "__main__":
    main()
