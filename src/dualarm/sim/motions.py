"""Motions I, II, III of the paper's test (section 4, figs. 12-21), scripted.

Each motion starts both arms in its own initial pose and moves the tester's two hands (the
anchors of :class:`~dualarm.sim.tester.TesterHand`) along straight lines from the initial
end-effector positions toward each other, holds, and brings them back apart. The hand
paths overshoot on purpose: without the monitor (K stays 100 N/m) they drive the arms into
contact; with it the arms stiffen at dc < df and stop approaching.

=======  =====================================  ============================================
motion   intended collision situation (sec. 3)  arms
=======  =====================================  ============================================
I        end effector - link                    left hand pushed onto the right forearm
II       link - link                            the two forearms pushed against each other
III      end effector - end effector            the two hands pushed together
=======  =====================================  ============================================

Paths are in O_base (x to the patient's right, y forward, z up). Poses and the pair that
is actually closest are listed in docs/guides/simulation.md.

Two tables, one per arm (:data:`MOTION_TABLES`; :func:`motion_table` picks the one whose
key segment lengths match the system's arms, :func:`get_motion` takes ``system=``):

``"iiwa7"`` (:data:`MOTIONS`)
    The paper's LBR iiwa 7 R800 (Table 1, |AB|, |BC|, |CD| = 0.34, 0.40, 0.40 m, E 0.2 m
    past the flange on the handle); the default for any other arm. Poses chosen to start
    near the paper's dc = 0.55 m with the intended pair closest (on the paper system:
    I 0.515 m, II 0.448 m - the crossing forearms of II cannot start farther while the
    hands stay above each other, the upper arms BC-B'C' close in at about 0.47 m -,
    III 0.552 m).
``"iiwa14"`` (:data:`MOTIONS_IIWA14`)
    The LBR iiwa 14 of pybullet_data (0.36, 0.42, 0.40 m, E at the flange): the first
    poses (:data:`MOTIONS_FIRST`, start dc 0.39-0.42 m on the paper system) and motion
    II's path; the hand offsets of motions I and III are 1.3x those, because with the
    first offsets and the monitor off the iiwa 14's meshes do not touch (measured: motion
    I ends at 0.056 m between the link hulls, motion III at 0.07 m) - E sits 0.2 m nearer
    the wrist, so the hands must travel farther to bring the wrists together. With 1.3x,
    monitor off, they touch with the intended links (I: left link 7 on right link 5, III:
    link 7 on link 7'). No pose of the iiwa 14 on the paper mounting starts near 0.55 m:
    dc <= 0.2705 m for every configuration (AB-B'C' cannot be farther than the segment AB
    from the fixed point B', 0.5529 m, minus the radii 0.150 + 0.132 m).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from dualarm.sim.model import ARM_LENGTHS, arm_model

__all__ = ["ARM_LENGTHS", "MOTIONS", "MOTIONS_FIRST", "MOTIONS_IIWA14", "MOTION_TABLES",
           "POSE_CHANGES", "Motion", "get_motion", "min_jerk", "motion_table", "session"]


def min_jerk(s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] and its derivative."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


@dataclass(frozen=True)
class Motion:
    """A scripted test motion.

    Attributes
    ----------
    name : str
        "I", "II" or "III".
    situation : str
        The collision situation it is meant to reach, e.g. "end effector - link".
    intended_pairs : tuple of str
        Pair codes (dualarm.logs.pair_code) that count as that situation, e.g. "DE-C'D'".
    q_left, q_right : tuple of 7 floats, deg
        Initial joint angles.
    waypoints : tuple of (t, left offset, right offset)
        Times (s, increasing, first 0) and hand offsets (m, (3,), O_base) from the initial
        end-effector positions; the anchors move between waypoints with a minimum-jerk
        profile.
    """

    name: str
    situation: str
    intended_pairs: tuple[str, ...]
    q_left_deg: tuple[float, ...]
    q_right_deg: tuple[float, ...]
    waypoints: tuple[tuple[float, tuple[float, float, float], tuple[float, float, float]], ...]

    @property
    def q_left(self) -> np.ndarray:
        """Initial left joint angles, shape (7,), rad."""
        return np.radians(self.q_left_deg)

    @property
    def q_right(self) -> np.ndarray:
        """Initial right joint angles, shape (7,), rad."""
        return np.radians(self.q_right_deg)

    @property
    def duration(self) -> float:
        """Length of the scripted path, s."""
        return float(self.waypoints[-1][0])

    def offsets(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hand offsets and their velocities at time t (s).

        Returns left offset, right offset (3,) m and left, right velocity (3,) m/s; the last
        waypoint is held after the end.
        """
        wp = self.waypoints
        if t <= wp[0][0]:
            z = np.zeros(3)
            return np.asarray(wp[0][1], float), np.asarray(wp[0][2], float), z, z.copy()
        for (t0, l0, r0), (t1, l1, r1) in itertools.pairwise(wp):
            if t < t1:
                h = t1 - t0
                s, ds = min_jerk((t - t0) / h)
                out = []
                for a, b in ((l0, l1), (r0, r1)):
                    a = np.asarray(a, float)
                    b = np.asarray(b, float)
                    out.append((a + (b - a) * s, (b - a) * ds / h))
                return out[0][0], out[1][0], out[0][1], out[1][1]
        z = np.zeros(3)
        return np.asarray(wp[-1][1], float), np.asarray(wp[-1][2], float), z, z.copy()


    def paths(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`offsets` for many times at once.

        t : array_like, shape (n,), s. Returns left, right offsets and velocities, each
        (n, 3), m and m/s.
        """
        t = np.asarray(t, dtype=np.float64)
        ts = np.array([w[0] for w in self.waypoints])
        lv = np.array([w[1] for w in self.waypoints], dtype=np.float64)
        rv = np.array([w[2] for w in self.waypoints], dtype=np.float64)
        # segment k runs from waypoint k to k + 1 (as in offsets: the first t1 > t)
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
        h = ts[k + 1] - ts[k]
        s, ds = min_jerk((t - ts[k]) / h)
        inside = (t > ts[0]) & (t < ts[-1])
        s = np.where(t >= ts[-1], 1.0, np.where(inside, s, 0.0))[:, None]
        ds = np.where(inside, ds / h, 0.0)[:, None]
        out = []
        for v in (lv, rv):
            a, b = v[k], v[k + 1]
            out.append((a + (b - a) * s, (b - a) * ds))
        return out[0][0], out[1][0], out[0][1], out[1][1]

    def variant(self, *, approach_time: float | None = None, scale: float = 1.0,
                cycles: int = 1, name: str | None = None) -> Motion:
        """This motion with another approach time, scaled hand offsets, repeated cycles.

        approach_time : s, the duration of the push (waypoint 1 -> 2; nominal 5.5 s);
        scale : the hand offsets times this (an anchor farther away: a harder push, up to
        the hand's f_max); cycles : the whole waypoint list this many times in a row.
        """
        if not (scale > 0 and math.isfinite(scale)):
            raise ValueError(f"Expected `scale` > 0, got {scale!r}")
        if not (isinstance(cycles, int) and cycles >= 1):
            raise ValueError(f"Expected `cycles` to be an int >= 1, got {cycles!r}")
        wp = list(self.waypoints)
        durs = [b[0] - a[0] for a, b in itertools.pairwise(wp)]
        if approach_time is not None:
            if not (approach_time > 0 and math.isfinite(approach_time)):
                raise ValueError(f"Expected `approach_time` > 0 s, got {approach_time!r}")
            durs[1] = float(approach_time)
        out = [(0.0, _scale(wp[0][1], scale), _scale(wp[0][2], scale))]
        t = 0.0
        for _c in range(cycles):
            for k, h in enumerate(durs):
                t += h
                out.append((t, _scale(wp[k + 1][1], scale), _scale(wp[k + 1][2], scale)))
        m = Motion(name=name or self.name, situation=self.situation,
                   intended_pairs=self.intended_pairs, q_left_deg=self.q_left_deg,
                   q_right_deg=self.q_right_deg, waypoints=tuple(out))
        _check_motion(m)
        return m


def _scale(v, k: float) -> tuple[float, float, float]:
    return (float(v[0]) * k, float(v[1]) * k, float(v[2]) * k)


def _mirror(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (-v[0], v[1], v[2])


def _cycle(t_hold: float, t_in: float, t_stay: float, t_out: float, left, right):
    z = (0.0, 0.0, 0.0)
    t1 = t_hold
    t2 = t1 + t_in
    t3 = t2 + t_stay
    t4 = t3 + t_out
    return ((0.0, z, z), (t1, z, z), (t2, left, right), (t3, left, right), (t4, z, z),
            (t4 + 1.0, z, z))


#: The first poses (start dc 0.389, 0.404, 0.419 m on the paper system), the base of the
#: LBR iiwa 14 table (whose start is set by its shoulders, module docstring) and of the
#: force-against-dc figure (docs/results.md).
MOTIONS_FIRST: dict[str, Motion] = {
    "I": Motion(
        name="I", situation="end effector - link",
        intended_pairs=("DE-B'C'", "DE-C'D'", "BC-D'E'", "CD-D'E'"),
        q_left_deg=(90.0, -28.0, 0.0, -93.7, 0.0, 69.3, 0.0),
        q_right_deg=(-90.0, -80.0, 0.0, -35.0, 0.0, 90.0, 0.0),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.55, 0.0, 0.0), (-0.1, 0.0, 0.0))),
    "II": Motion(
        name="II", situation="link - link",
        intended_pairs=("BC-B'C'", "BC-C'D'", "CD-B'C'", "CD-C'D'"),
        q_left_deg=(41.0, 96.7, -84.2, 49.3, -8.8, 90.0, 0.0),
        q_right_deg=(41.0, 96.7, 95.8, -49.3, -8.8, -90.0, 0.0),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.0, 0.0, -0.45), (0.0, 0.0, 0.45))),
    "III": Motion(
        name="III", situation="end effector - end effector",
        intended_pairs=("DE-D'E'",),
        q_left_deg=(90.0, 15.0, 0.0, -41.4, 0.0, 78.6, 0.0),
        q_right_deg=(-90.0, -15.0, 0.0, 41.4, 0.0, -78.6, 0.0),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.35, 0.0, 0.0), (-0.35, 0.0, 0.0))),
}


#: The paper's iiwa 7 table: poses starting nearer the paper's dc = 0.55 m (measured in
#: docs/results.md: I 0.515 m, II 0.448 m, III 0.552 m).
MOTIONS: dict[str, Motion] = {
    "I": Motion(
        name="I", situation="end effector - link",
        intended_pairs=("DE-B'C'", "DE-C'D'", "BC-D'E'", "CD-D'E'"),
        q_left_deg=(76.9, -27.5, 3.8, -92.2, 1.7, 71.5, -4.4),
        q_right_deg=(-82.5, -62.6, 10.3, -42.9, 6.7, 97.7, 0.2),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.65, 0.0, 0.0), (-0.15, 0.0, 0.0))),
    "II": Motion(
        name="II", situation="link - link",
        intended_pairs=("BC-B'C'", "BC-C'D'", "CD-B'C'", "CD-C'D'"),
        q_left_deg=(38.7, 95.7, -83.9, 38.5, -7.9, 70.6, 0.0),
        q_right_deg=(38.7, 95.7, 96.1, -38.5, -7.9, -70.6, 0.0),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.0, 0.0, -0.55), (0.0, 0.0, 0.55))),
    "III": Motion(
        name="III", situation="end effector - end effector",
        intended_pairs=("DE-D'E'",),
        q_left_deg=(90.0, 10.1, 0.0, -40.9, 0.0, 80.4, 0.0),
        q_right_deg=(-90.0, -10.1, 0.0, 40.9, 0.0, -80.4, 0.0),
        waypoints=_cycle(0.5, 5.5, 1.5, 5.0, (0.42, 0.0, 0.0), (-0.42, 0.0, 0.0))),
}


def _scaled(m: Motion, k: float) -> Motion:
    """Motion ``m`` with every hand offset times ``k`` (same poses, same times)."""
    return Motion(name=m.name, situation=m.situation, intended_pairs=m.intended_pairs,
                  q_left_deg=m.q_left_deg, q_right_deg=m.q_right_deg,
                  waypoints=tuple((t, _scale(a, k), _scale(b, k)) for t, a, b in m.waypoints))


#: Motions for the LBR iiwa 14 (pybullet_data): see the module docstring for why I and III
#: push 1.3x farther.
MOTIONS_IIWA14: dict[str, Motion] = {
    "I": _scaled(MOTIONS_FIRST["I"], 1.3),
    "II": MOTIONS_FIRST["II"],
    "III": _scaled(MOTIONS_FIRST["III"], 1.3),
}

#: Motion tables by arm.
MOTION_TABLES: dict[str, dict[str, Motion]] = {"iiwa7": MOTIONS, "iiwa14": MOTIONS_IIWA14}
def motion_table(system=None) -> str:
    """Name of the motion table (MOTION_TABLES) for ``system``'s arms: the left arm's model
    (:func:`dualarm.sim.model.arm_model`: |AB|, |BC|, |CD| of ``ARM_LENGTHS`` within
    1 mm); "iiwa7" for ``None`` or any other arm."""
    if system is None:
        return "iiwa7"
    return arm_model(system.left)


#: Joint-angle changes (deg, added to both arms' initial poses) of the sessions' initial
#: poses 1..4 of each motion (pose 1 = the motion's own).
POSE_CHANGES: tuple[tuple[float, ...], ...] = (
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (6.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, -6.0, 0.0, 0.0, 0.0),
    (0.0, 5.0, 0.0, 0.0, 0.0, -5.0, 0.0),
)


def session(name: str, pose: int, *, cycles: int = 3, system=None) -> Motion:
    """The paper's multi-cycle runs: motion ``name`` from initial pose ``pose`` (1..4),
    ``cycles`` push cycles (3: 40.5 s, like the paper's I1-I4, II1-II4, III1-III4 of about
    37 s). Named e.g. "I2". The poses differ by POSE_CHANGES from the motion's own (of the
    table of ``system``, :func:`motion_table`)."""
    base = get_motion(name, system=system)
    if not (isinstance(pose, int) and 1 <= pose <= len(POSE_CHANGES)):
        raise ValueError(f"Expected `pose` in 1..{len(POSE_CHANGES)}, got {pose!r}")
    dq = POSE_CHANGES[pose - 1]
    m = Motion(name=f"{base.name}{pose}", situation=base.situation,
               intended_pairs=base.intended_pairs,
               q_left_deg=tuple(a + b for a, b in zip(base.q_left_deg, dq, strict=True)),
               q_right_deg=tuple(a + b for a, b in zip(base.q_right_deg, dq, strict=True)),
               waypoints=base.waypoints)
    return m.variant(cycles=cycles, name=m.name)


def get_motion(name: str | Motion, *, system=None) -> Motion:
    """A motion by name ("I", "II", "III", or a session "I1".."III4"; case-insensitive) or
    the Motion itself. By name, from the table for ``system``'s arms (:func:`motion_table`;
    None: the paper's iiwa 7 table)."""
    if isinstance(name, Motion):
        return name
    table = MOTION_TABLES[motion_table(system)]
    key = str(name).upper()
    if key in table:
        return table[key]
    for m in sorted(table, key=len, reverse=True):
        rest = key[len(m):]
        if key.startswith(m) and rest.isdigit() and 1 <= int(rest) <= len(POSE_CHANGES):
            return session(m, int(rest), system=system)
    raise ValueError(f"Expected `motion` to be one of {sorted(MOTIONS)} or a session like "
                     f"'I2', got {name!r}")


def _check_motion(m: Motion) -> None:
    ts = [w[0] for w in m.waypoints]
    if ts[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(ts)):
        raise ValueError(f"motion {m.name}: waypoint times must start at 0 and increase")
    if not all(math.isfinite(v) for v in (*m.q_left_deg, *m.q_right_deg)):
        raise ValueError(f"motion {m.name}: initial pose is not finite")


for _m in (*MOTIONS_FIRST.values(), *MOTIONS.values(), *MOTIONS_IIWA14.values()):
    _check_motion(_m)
