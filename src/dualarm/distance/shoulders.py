"""The shoulder pairs of a per-link model and their proven distance over the joint limits.

A link in a *shoulder frame* (:func:`shoulder_frames`: the base, and the frames that only
turn about the line AB) is posed by one angle about AB, so the distance between a left and
a right shoulder link is a function of at most two angles, whatever the rest of the arms
do. :func:`shoulder_bounds` grids those angles over the joint limits and proves a lower
bound for every angle in them; :func:`check_skip_pairs` is what
:class:`~dualarm.distance.system.DualArmSystem` runs on its ``skip_pairs``: a pair may be
left out of dc only when it is a shoulder pair whose proven bound is above df.
(docs/concepts/geometry.md, "The shoulder pairs".)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dualarm import _aot
from dualarm.model.arm import Arm
from dualarm.model.links import LinkCapsule
from dualarm.model.transforms import apply_transform

__all__ = ["CHECK_STEPS", "SHOULDER_STEP", "ShoulderPair", "check_skip_pairs",
           "shoulder_bounds", "shoulder_frames", "shoulder_link_pairs", "skipped_text"]

#: rad, grid step of :func:`shoulder_bounds` (1 degree).
SHOULDER_STEP = math.radians(1.0)
#: rad, the grid steps :func:`check_skip_pairs` tries for a pair that turns by two angles,
#: coarse first (about 0.1 s for the LBR iiwa's link 1 - link 1'), 1 degree only when the
#: coarse bound is not above df. A pair that turns by one angle is always gridded at 1 degree.
CHECK_STEPS: tuple[float, ...] = (math.radians(4.0), math.radians(1.0))

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])


@dataclass(frozen=True)
class ShoulderPair:
    """The distance of one shoulder pair over the joint limits (:func:`shoulder_bounds`).

    left, right : link names
    min_distance, max_distance : m, smallest and largest over the grid of angles
    lower_bound : m, proven: no angle within the limits gives less (the grid's minimum
        minus how far the links can move between grid points)
    checked : whether the system checks it (not in ``skip_pairs``)
    step : rad, the grid step of the angles that move the pair
    """

    left: str
    right: str
    min_distance: float
    max_distance: float
    lower_bound: float
    checked: bool
    step: float = SHOULDER_STEP


def shoulder_frames(arm: Arm, *, tol: float = 1e-9) -> tuple[int, ...]:
    """The chain frames of ``arm`` that only turn about the line AB: the base (0) and
    frames 1..j when joints 1..j all have their axes on the line through A and B (for the
    LBR iiwa: 0 and 1). Prismatic joints end the run.

    A link in one of them is posed by one angle, the sum of those joints' values, about
    that line: its distance to the other arm's shoulder links is a function of two angles
    (one when the other is the base), bounded over the joint limits
    (:func:`shoulder_bounds`).
    """
    n = arm.n_joints
    q0 = np.zeros(n)
    F = arm.frames(q0, check_limits=False)
    kp = arm.key_points(q0, check_limits=False)
    a, b = kp[0], kp[1]
    u = b - a
    L = float(np.linalg.norm(u))
    out = [0]
    if L <= tol:
        return tuple(out)
    u = u / L
    for i in range(n):
        if arm.joint_types[i] == "prismatic":
            break
        T = F[i] @ np.asarray(arm.origins[i])
        axis = T[:3, :3] @ np.asarray(arm.axes[i], dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        p = T[:3, 3] - a
        if (np.linalg.norm(np.cross(axis, u)) > 1e-6
                or np.linalg.norm(p - np.dot(p, u) * u) > 1e-6):
            break
        out.append(i + 1)
    return tuple(out)


def shoulder_link_pairs(left: Arm, right: Arm, links) -> tuple[tuple[str, str], ...]:
    """(left link, right link) names of the shoulder pairs of the per-link model ``links``
    ((left LinkCapsules, right LinkCapsules)) of these arms: both links in a shoulder frame
    (:func:`shoulder_frames`) but not both fixed to the bases (those are never checked)."""
    fl, fr = shoulder_frames(left), shoulder_frames(right)
    ll, rl = links
    return tuple((a.link, b.link) for a in ll for b in rl
                 if a.frame in fl and b.frame in fr and not (a.frame == 0 and b.frame == 0))


def _shape(c: LinkCapsule) -> tuple[np.ndarray, float]:
    """(points in the link's chain frame whose hull covers the link, inflation m)."""
    if c.hull is not None:
        return np.asarray(c.hull, dtype=np.float64), float(c.hull_slack)
    return np.array([c.start, c.end], dtype=np.float64), float(c.radius)


def _angles(arm: Arm, frame: int, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid of the angle that poses chain ``frame`` (the sum of joints 1..frame), and the
    poses (k, 4, 4) of that frame in the arm base for it (joint 1 = the angle, the others
    0: the joints turn about one line, so only the sum matters)."""
    n = arm.n_joints
    if frame == 0:
        theta = np.zeros(1)
    else:
        lo = float(np.sum(np.where(np.isfinite(arm.lower[:frame]), arm.lower[:frame],
                                   -math.pi)))
        hi = float(np.sum(np.where(np.isfinite(arm.upper[:frame]), arm.upper[:frame],
                                   math.pi)))
        if hi - lo >= 2 * math.pi:
            lo, hi = -math.pi, math.pi
        k = max(2, math.ceil((hi - lo) / step) + 1)
        theta = np.linspace(lo, hi, k)
    q = np.zeros((len(theta), n))
    q[:, 0] = theta
    return theta, arm.frames(q, check_limits=False)[:, frame]


def _lower_distances(A: np.ndarray, B: np.ndarray, Ta: np.ndarray, Tb: np.ndarray
                     ) -> np.ndarray:
    """Certified GJK lower bounds of the distance (m) between conv(A) posed by each of the
    transforms Ta (k_a, 4, 4) and conv(B) posed by each of Tb (k_b, 4, 4): (k_a, k_b). A (n_a,
    3), B (n_b, 3) points. One compiled call (ahead of time where installed: no numba)."""
    VA = np.ascontiguousarray(A, dtype=np.float64).reshape(-1)
    VB = np.ascontiguousarray(B, dtype=np.float64).reshape(-1)
    TA = np.ascontiguousarray(np.asarray(Ta, dtype=np.float64)[:, :3, :]).reshape(-1)
    TB = np.ascontiguousarray(np.asarray(Tb, dtype=np.float64)[:, :3, :]).reshape(-1)
    if VA.size == 0 or VB.size == 0 or VA.size % 3 or VB.size % 3:
        raise ValueError("Expected two non-empty point sets of shape (n, 3)")
    out = np.empty((TA.size // 12, TB.size // 12))
    _aot.kernels().hull_distance_grid(VA, TA, VB, TB, out)
    return out


def _reach(arm: Arm, c: LinkCapsule, P: tuple[np.ndarray, float]) -> float:
    """The farthest reach (m) of the link's inflated shape from the line AB."""
    q0 = np.zeros(arm.n_joints)
    kp = arm.key_points(q0, check_limits=False)
    a, u = kp[0], kp[1] - kp[0]
    u = u / np.linalg.norm(u)
    X = apply_transform(arm.frames(q0, check_limits=False)[c.frame], P[0]) - a
    return float(np.linalg.norm(X - np.outer(X @ u, u), axis=1).max()) + P[1]


def _bound(left: Arm, right: Arm, base_left, base_right, cl: LinkCapsule, cr: LinkCapsule,
           step: float, checked: bool) -> ShoulderPair:
    Pl, Pr = _shape(cl), _shape(cr)
    tl, Tl = _angles(left, cl.frame, step)
    tr, Tr = _angles(right, cr.frame, step)
    Tl = np.asarray(base_left, dtype=np.float64) @ Tl
    Tr = np.asarray(base_right, dtype=np.float64) @ Tr
    d = _lower_distances(Pl[0], Pr[0], Tl, Tr) - Pl[1] - Pr[1]
    hl = float(tl[1] - tl[0]) if len(tl) > 1 else 0.0
    hr = float(tr[1] - tr[0]) if len(tr) > 1 else 0.0
    lip = (_reach(left, cl, Pl) * hl + _reach(right, cr, Pr) * hr) / 2
    return ShoulderPair(left=cl.link, right=cr.link, min_distance=float(d.min()),
                        max_distance=float(d.max()), lower_bound=float(d.min()) - lip,
                        checked=checked, step=step)


def shoulder_bounds(left: Arm, right: Arm, base_left, base_right, links, *,
                    pairs=None, skip=(), step: float = SHOULDER_STEP
                    ) -> tuple[ShoulderPair, ...]:
    """The distance of shoulder pairs over the joint limits, m.

    ``links``: (left LinkCapsules, right LinkCapsules) of the per-link model of these arms
    on the mounting ``base_left``, ``base_right`` ((4, 4) each); ``pairs``: the (left link,
    right link) names (default every shoulder pair, :func:`shoulder_link_pairs`; each must
    be one); ``skip``: the pairs the system leaves out (for ``ShoulderPair.checked``).

    Each link's shape is its polytope (its capsule when it has none), the distance the
    certified GJK lower bound minus the slacks. The pose of a shoulder link depends on one
    angle (:func:`shoulder_frames`); the angles are gridded with ``step`` (rad, at most)
    over the sums of the joints' limits, and since a point at distance rho from the line AB
    moves by at most rho |delta| when the angle changes by delta, ``lower_bound`` = the
    grid's minimum - (rho_left h_left + rho_right h_right) / 2 (h: the grids' steps, rho:
    the shape's farthest reach from the line, its inflation added) holds for every angle in
    the limits.
    """
    if not (step > 0 and math.isfinite(step)):
        raise ValueError(f"Expected `step` > 0 (rad), got {step!r}")
    every = shoulder_link_pairs(left, right, links)
    pairs = every if pairs is None else tuple(tuple(p) for p in pairs)
    ll = {c.link: c for c in links[0]}
    rl = {c.link: c for c in links[1]}
    skip = set(skip)
    out = []
    for a, b in pairs:
        if (a, b) not in every:
            raise ValueError(f"[{a!r}, {b!r}] is not a shoulder pair of these arms (its "
                             "distance changes with joints that do not turn about AB)")
        out.append(_bound(left, right, base_left, base_right, ll[a], rl[b], step,
                          (a, b) not in skip))
    return tuple(out)


_CHECKED: dict = {}


def _key(left: Arm, right: Arm, base_left, base_right, cl: LinkCapsule, cr: LinkCapsule):
    """What a pair's bound depends on, as a hashable value (the cache of check_skip_pairs)."""
    def arm(a: Arm) -> tuple:
        return (np.asarray(a.origins).tobytes(), np.asarray(a.axes).tobytes(),
                tuple(a.joint_types), np.asarray(a.lower).tobytes(),
                np.asarray(a.upper).tobytes())

    def cap(c: LinkCapsule) -> tuple:
        P = _shape(c)
        return (c.frame, P[0].tobytes(), P[1])

    return (arm(left), arm(right), np.asarray(base_left, dtype=np.float64).tobytes(),
            np.asarray(base_right, dtype=np.float64).tobytes(), cap(cl), cap(cr))


def check_skip_pairs(left: Arm, right: Arm, base_left, base_right, links, skip,
                     threshold: float) -> tuple[ShoulderPair, ...]:
    """The proven distance of each pair a per-link system leaves out (``skip``, (left link,
    right link) names), or ValueError naming the first pair that may not be left out: one
    that is not a shoulder pair (no bound: its distance depends on the motion) or whose
    proven lower bound is not above ``threshold`` (df, m: left out, it could be nearer than
    df while dc reads more).

    A pair that one angle moves is gridded at 1 degree, one that two angles move first at
    4 degrees and at 1 degree when that bound is not above df (:data:`CHECK_STEPS`); the
    bounds are kept per geometry, so systems that differ only in df compute them once.
    """
    every = shoulder_link_pairs(left, right, links)
    ll = {c.link: c for c in links[0]}
    rl = {c.link: c for c in links[1]}
    out = []
    for a, b in skip:
        if (a, b) not in every and not (ll[a].frame == 0 and rl[b].frame == 0):
            named = ", ".join(f"{x}-{y}'" for x, y in every) or "none"  # the right one primed
            raise ValueError(
                f"`skip_pairs` [{a!r}, {b!r}] is not a shoulder pair (its distance changes "
                "with joints that do not turn about AB, so nothing bounds it): it must be "
                f"checked; the shoulder pairs of these arms: {named}")
        cl, cr = ll[a], rl[b]
        if cl.frame == 0 and cr.frame == 0:
            continue  # fixed to the two bases: never checked anyway
        two = cl.frame != 0 and cr.frame != 0
        steps = CHECK_STEPS if two else (SHOULDER_STEP,)
        for step in steps:
            key = (*_key(left, right, base_left, base_right, cl, cr), step)
            if key not in _CHECKED:
                _CHECKED[key] = _bound(left, right, base_left, base_right, cl, cr, step,
                                       False)
            sp = _CHECKED[key]
            if sp.lower_bound > threshold:
                break
        if not sp.lower_bound > threshold:
            raise ValueError(
                f"`skip_pairs` [{a!r}, {b!r}]: these links can come within "
                f"{sp.lower_bound:.4f} m of each other (proven over the joint limits), not "
                f"more than df = {threshold:g} m: left out, the monitor could read safe "
                "while they are nearer than df; check the pair (take it out of skip_pairs) "
                "or lower df")
        out.append(sp)
    return tuple(out)


def skipped_text(system) -> str:
    """One phrase naming the link pairs ``system`` leaves out (``skip_pairs``) and their
    proven distance, e.g. "leaves out 3 shoulder pairs, proven over the joint limits at
    least lbr_link_0-lbr_link_1' 0.2341 m, ... apart (df 0.2 m)"; "" when it leaves none
    out."""
    pairs = getattr(system, "skipped", ())
    if not pairs:
        return ""
    each = ", ".join(f"{p.left}-{p.right}' {p.lower_bound:.4f} m" for p in pairs)
    return (f"leaves out {len(pairs)} shoulder pair{'s' if len(pairs) > 1 else ''}, proven "
            f"over the joint limits at least {each} apart (df {system.threshold:g} m)")
