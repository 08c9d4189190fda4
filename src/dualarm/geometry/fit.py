"""Segment radii fitted to an arm's collision meshes (the key-segment model).

:func:`fit_radii` gives each key segment (AB, BC, CD, DE) of a URDF arm a radius such that
the capsule (segment, radius) contains every collision-mesh vertex of every link it covers
for EVERY joint configuration within the limits; :func:`fit_system` does it for both arms
of a :class:`~dualarm.distance.system.DualArmSystem`. The method and its proof are in
docs/concepts/geometry.md; in short:

- key point k (fixed in frame ``key_frames[k]``) is also fixed in a neighbouring frame when
  the revolute joint between them has its axis through the point; a segment is fixed in
  every frame where both its ends are (:func:`segment_frames`);
- a link rigid in a frame where a segment is fixed has constant vertex distances to it: the
  exact maximum is taken;
- a link one joint away from such a frame moves each vertex on a circle (revolute) or a
  line (prismatic) relative to the segment: the maximum over the joint range is bounded by
  sampling the joint with step h and adding the Lipschitz term rho*h/2 (rho = the vertex's
  distance from the axis; 1*h/2 for a prismatic joint), because the distance to a segment
  is 1-Lipschitz in the point;
- a capsule is convex, so it contains a mesh when it contains the vertices of the mesh's
  convex hull (only those are used), and then it contains the hull too.

:func:`dualarm.geometry.validate.validate` checks the result against exact mesh distances;
:mod:`dualarm.geometry.links` fits the per-link model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dualarm.model.arm import Arm
from dualarm.model.transforms import apply_transform, invert_transform, rotations_about

#: The plausibility names of what a fit computes (its radii and link capsules): a fitted
#: system waives those its proven values need, and nothing else.
FITTED_NAMES = ("radius", "links")

__all__ = ["FITTED_NAMES", "FIT_EPSILON", "FitResult", "LinkFit", "SystemFit", "fit_radii",
           "fit_system", "fitted_system", "format_fit_table", "hull_vertices",
           "link_hull_points", "point_segment_distance", "segment_frames"]

SEGMENTS = ("AB", "BC", "CD", "DE")
#: Added to every fitted radius (m): absorbs the floating-point error of the kinematics.
FIT_EPSILON = 1e-6
#: Default joint-angle sampling step (rad) for links one joint away from their segment.
FIT_STEP = math.radians(0.25)
#: A key point is on a joint axis when closer than this (m).
ON_AXIS_TOL = 1e-9


# -- small geometry ---------------------------------------------------------------------------

def point_segment_distance(v, p0, p1) -> np.ndarray:
    """Distance (m) of points ``v`` (..., 3) to the segment p0-p1 (each (..., 3))."""
    v, p0, p1 = (np.asarray(x, dtype=np.float64) for x in (v, p0, p1))
    d = p1 - p0
    dd = np.sum(d * d, axis=-1)
    w = v - p0
    t = np.where(dd > 0, np.sum(w * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(w - t[..., None] * d, axis=-1)


def hull_vertices(vertices) -> np.ndarray:
    """The vertices of the convex hull of ``vertices`` (V, 3) (all of them if degenerate)."""
    v = np.unique(np.asarray(vertices, dtype=np.float64), axis=0)
    if len(v) < 5:
        return v
    try:
        from scipy.spatial import ConvexHull

        return v[ConvexHull(v).vertices]
    except Exception:  # flat or degenerate point set: every vertex is kept (still sound)
        return v


def _off_axis(p: np.ndarray, axis: np.ndarray) -> float:
    """Distance of point p from the line through the origin along ``axis``."""
    return float(np.linalg.norm(p - float(p @ axis) * axis))


# -- where key points and segments are fixed --------------------------------------------------

def _fixed_positions(arm: Arm, k: int) -> dict[int, np.ndarray]:
    """{frame: position (3,)} of key point k in every chain frame it is fixed in."""
    n = arm.n_joints
    f0 = int(arm.key_frames[k])
    out = {f0: np.asarray(arm.key_offsets[k], dtype=np.float64)}
    # frame n + 1 (tip @ tool) is rigid with frame n
    tip = arm.origins[n] @ arm.tool
    if f0 == n + 1:
        out[n] = apply_transform(tip, out[n + 1])
    # downward: frame g -> g - 1 through joint g (index g - 1), fixed if p is on its axis
    g = min(f0, n)
    while g >= 1 and g in out:
        j = g - 1
        p = out[g]
        if arm.joint_types[j] != "revolute" or _off_axis(p, arm.axes[j]) > ON_AXIS_TOL:
            break
        out[g - 1] = apply_transform(arm.origins[j], p)  # rotation about the axis leaves p in place
        g -= 1
    # upward: frame g -> g + 1 through joint g + 1 (index g)
    g = f0 if f0 <= n else n
    while g < n and g in out:
        j = g
        # in the joint frame of joint j + 1
        p = apply_transform(invert_transform(arm.origins[j]), out[g])
        if arm.joint_types[j] != "revolute" or _off_axis(p, arm.axes[j]) > ON_AXIS_TOL:
            break
        out[g + 1] = p
        g += 1
    if n in out and n + 1 not in out:
        out[n + 1] = apply_transform(invert_transform(tip), out[n])
    return out


def segment_frames(arm: Arm) -> list[dict[int, tuple[np.ndarray, np.ndarray]]]:
    """For each segment AB..DE: {frame: (start, end)} in every frame it is fixed in."""
    pts = [_fixed_positions(arm, k) for k in range(5)]
    return [{f: (pts[s][f], pts[s + 1][f]) for f in sorted(set(pts[s]) & set(pts[s + 1]))}
            for s in range(4)]


# -- the fit ------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkFit:
    """How one link is covered.

    link : link name; frame : its chain frame
    segment : index 0..3 (AB..DE) of the covering segment
    radius : radius (m) the segment needs to contain the link for every configuration
    how : "fixed in frame f" or "turns about joint j (step h, + rho*h/2 <= x mm)"
    candidates : {segment index: radius needed} for every segment that could cover it
    """

    link: str
    frame: int
    segment: int
    radius: float
    how: str
    candidates: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FitResult:
    """Radii of one arm's segments and how each link is covered.

    radii : ndarray (4,), m (each = max over its links + epsilon; 0 if it covers none)
    links : tuple of LinkFit
    epsilon, step : the epsilon (m) and joint sampling step (rad) used
    """

    arm: str
    radii: np.ndarray
    links: tuple
    epsilon: float
    step: float

    def margin(self, link: LinkFit) -> float:
        """Segment radius minus the radius the link needs (m)."""
        return float(self.radii[link.segment] - link.radius)


def link_hull_points(link) -> np.ndarray:
    """Hull vertices of all of a link's meshes, in the link's chain frame (V, 3)."""
    verts = [np.asarray(v, dtype=np.float64) for v, _f in link.meshes if len(v)]
    if not verts:
        return np.zeros((0, 3))
    v = hull_vertices(np.concatenate(verts))
    return apply_transform(np.asarray(link.origin), v)


def _angles(lo: float, hi: float, step: float) -> tuple[np.ndarray, float]:
    """Samples covering [lo, hi] with spacing h <= step (both ends included)."""
    m = max(1, math.ceil((hi - lo) / step))
    return np.linspace(lo, hi, m + 1), (hi - lo) / m


def _moving_bound(pts: np.ndarray, seg: tuple, joint_frame_T: np.ndarray, axis: np.ndarray,
                  kind: str, lo: float, hi: float, step: float, *,
                  segment_moves: bool) -> tuple[float, float]:
    """Upper bound over the joint range of max_v dist(v, segment) when one joint separates
    the link's frame and the segment's frame.

    ``segment_moves`` False: the link is in frame g, the segment fixed in frame g - 1, and
    points of frame g are, in frame g - 1, ``joint_frame_T @ M(q) @ v``.
    ``segment_moves`` True: the segment is fixed in frame g + 1 and the link in frame g;
    ``joint_frame_T`` maps the joint frame to frame g: the link's points in frame g + 1
    coordinates are ``M(q)^-1 @ inv(joint_frame_T) @ v``.
    Returns (bound, the Lipschitz term added).
    """
    p0, p1 = seg
    if segment_moves:
        # everything in the joint frame of joint g + 1: v_j = inv(T) v; seg fixed in g+1
        v = apply_transform(invert_transform(joint_frame_T), pts)
        s0, s1 = p0, p1
        sign = -1.0
    else:
        v = pts
        # in the joint frame of joint g: the segment is at inv(T) seg
        Ti = invert_transform(joint_frame_T)
        s0, s1 = apply_transform(Ti, p0), apply_transform(Ti, p1)
        sign = 1.0
    if not (math.isfinite(lo) and math.isfinite(hi)):
        if kind == "prismatic":
            return math.inf, math.inf
        lo, hi = -math.pi, math.pi
    if kind == "revolute" and hi - lo > 2 * math.pi:
        lo, hi = -math.pi, math.pi
    qs, h = _angles(lo, hi, step)
    if kind == "revolute":
        rho = np.linalg.norm(v - np.outer(v @ axis, axis), axis=1)
        lip = rho * h / 2
    else:
        lip = np.full(len(v), h / 2)
    best = np.full(len(v), -np.inf)
    for chunk in np.array_split(qs, max(1, len(qs) // 64)):
        if kind == "revolute":
            R = rotations_about(axis, sign * chunk)  # (m, 3, 3)
            w = np.einsum("mij,vj->mvi", R, v)
        else:
            w = v[None, :, :] + sign * chunk[:, None, None] * axis
        dist = point_segment_distance(w, s0, s1)  # (m, V)
        best = np.maximum(best, dist.max(axis=0))
    bound = best + lip
    i = int(np.argmax(bound))
    return float(bound[i]), float(lip.max())


def fit_radii(arm: Arm, *, step: float = FIT_STEP, epsilon: float = FIT_EPSILON) -> FitResult:
    """Per-segment radii (m) that contain every collision-mesh vertex of every link of
    ``arm`` for every joint configuration in its limits.

    Parameters
    ----------
    arm : Arm with ``links`` (a URDF arm)
    step : joint sampling step, rad (m for prismatic joints), for links one joint away
        from their segment's frame; the bound adds rho*step/2 (docs/concepts/geometry.md)
    epsilon : m, added to each radius

    Raises ValueError when the arm has no link geometry or a link is more than one joint
    away from every frame a segment is fixed in (choose other ``key_links``).
    """
    if not isinstance(arm, Arm):
        raise ValueError(f"Expected an Arm, got {type(arm).__name__}")
    if not arm.links:
        raise ValueError(f"the {arm.name} arm has no link geometry (a DH arm): fit needs a "
                         "URDF arm")
    if not arm.has_meshes:  # else every radius would be 0: a monitor of points
        raise ValueError(f"the {arm.name} arm's links have no collision meshes (the URDF "
                         "has no <collision> elements): fit needs them")
    if not (step > 0 and math.isfinite(step)):
        raise ValueError(f"Expected `step` > 0, got {step!r}")
    seg_frames = segment_frames(arm)
    n = arm.n_joints
    fits = []
    for link in arm.links:
        pts = link_hull_points(link)
        g = int(link.frame)
        cand: dict[int, tuple[float, str]] = {}
        if len(pts) == 0:
            continue
        for s, frames in enumerate(seg_frames):
            opts = []
            g_eff = n if g == n + 1 else g
            pts_g = pts if g != n + 1 else apply_transform(arm.origins[n] @ arm.tool, pts)
            if g in frames or g_eff in frames:
                f = g if g in frames else g_eff
                p = pts if f == g else pts_g
                r = float(point_segment_distance(p, *frames[f]).max())
                opts.append((r, f"fixed in frame {f}"))
            # segment one joint below: joint g_eff (index g_eff - 1) joins g_eff - 1 and g_eff
            if g_eff >= 1 and (g_eff - 1) in frames:
                j = g_eff - 1
                r, lip = _moving_bound(pts_g, frames[g_eff - 1], arm.origins[j], arm.axes[j],
                                       arm.joint_types[j], arm.lower[j] + arm.offsets[j],
                                       arm.upper[j] + arm.offsets[j], step,
                                       segment_moves=False)
                opts.append((r, f"turns about joint {j + 1} ({arm.joint_names[j]}); "
                                f"Lipschitz term {lip * 1e3:.3f} mm"))
            # segment one joint above: joint g_eff + 1 (index g_eff) joins g_eff and g_eff + 1
            if g_eff < n and (g_eff + 1) in frames:
                j = g_eff
                r, lip = _moving_bound(pts_g, frames[g_eff + 1], arm.origins[j], arm.axes[j],
                                       arm.joint_types[j], arm.lower[j] + arm.offsets[j],
                                       arm.upper[j] + arm.offsets[j], step,
                                       segment_moves=True)
                opts.append((r, f"turns about joint {j + 1} ({arm.joint_names[j]}); "
                                f"Lipschitz term {lip * 1e3:.3f} mm"))
            if opts:
                cand[s] = min(opts)
        if not cand or all(not math.isfinite(v[0]) for v in cand.values()):
            raise ValueError(
                f"the {arm.name} arm's link {link.name!r} (frame {g}) is more than one joint "
                "away from every frame a key segment is fixed in: no radius bounds it; choose "
                "key points (`key_links`) so that each link is next to a segment")
        s_best = min(cand, key=lambda s: cand[s][0])
        fits.append(LinkFit(link=link.name, frame=g, segment=s_best, radius=cand[s_best][0],
                            how=cand[s_best][1],
                            candidates={s: v[0] for s, v in cand.items()}))
    radii = np.zeros(4)
    for lf in fits:
        radii[lf.segment] = max(radii[lf.segment], lf.radius + epsilon)
    radii.setflags(write=False)
    return FitResult(arm=arm.name, radii=radii, links=tuple(fits), epsilon=epsilon,
                     step=step)


@dataclass(frozen=True)
class SystemFit:
    """Result of :func:`fit_system`.

    system : the DualArmSystem with the fitted per-segment radii, pairs "all"
    left, right : FitResult of each arm
    base_clearance : m, the constant distance between the AB and A'B' capsules (not
        checked by the monitor: both are fixed to the bases); < 0 means they overlap
    """

    system: object
    left: FitResult
    right: FitResult
    base_clearance: float

    @property
    def base_overlap(self) -> bool:
        """Whether the AB and A'B' capsules overlap (the bases are mounted too close)."""
        return self.base_clearance < 0


def fit_system(left: Arm, right: Arm | None = None, *, template=None,
               step: float = FIT_STEP, epsilon: float = FIT_EPSILON) -> SystemFit:
    """Both arms with radii fitted to their meshes, on ``template``'s mounting and
    threshold (default: the paper preset), checking every pair but AB-A'B' (pairs "all").

    ``right`` defaults to ``left`` renamed "right".
    """
    from dataclasses import replace

    from dualarm.distance.system import DualArmSystem

    if right is None:
        right = replace(left, name="right")
    template = template if template is not None else DualArmSystem.paper()
    fl = fit_radii(left, step=step, epsilon=epsilon)
    same = (left.kind == "urdf" and right.kind == "urdf"
            and {k: v for k, v in left.source.items() if k != "name"}
            == {k: v for k, v in right.source.items() if k != "name"}
            and np.array_equal(left.tool, right.tool))
    if same:  # the same chain from the same file: the same fit
        from dataclasses import replace as _replace

        fr = _replace(fl, arm=right.name)
    else:
        fr = fit_radii(right, step=step, epsilon=epsilon)
    from dualarm.distance.segment import segment_distance

    kl = segment_frames(left)[0]
    kr = segment_frames(right)[0]
    if 0 not in kl or 0 not in kr:
        # AB moves with joint 1: AB-A'B' is not constant and must be checked too
        pairs = [(i, j) for i in range(4) for j in range(4)]
        base_clearance = math.nan
    else:
        # AB and A'B' are fixed in frame 0 of their arm: their distance is constant
        pairs = "all"
        ab_l = [apply_transform(np.asarray(template.base_left), p) for p in kl[0]]
        ab_r = [apply_transform(np.asarray(template.base_right), p) for p in kr[0]]
        d = float(np.asarray(segment_distance(ab_l[0], ab_l[1], ab_r[0], ab_r[1])[0]))
        base_clearance = d - fl.radii[0] - fr.radii[0]
    # the template gives the mounting and df; a per-link template's links (and the link
    # pairs it leaves out) are its own arms', not these: a key-segment system
    # the fitted radii are proven, not typed: they are waived where the bounds refuse them
    # (the template's own values are checked as they are)
    system = template.replace(
        left=left, right=right, radius=np.stack([fl.radii, fr.radii]), pairs=pairs,
        links=None, allow_out_of_range=template.allow_out_of_range | set(FITTED_NAMES))
    system = fitted_system(system)
    return SystemFit(system=system, left=fl, right=fr, base_clearance=base_clearance)


def fitted_system(system):
    """``system`` (a fitted DualArmSystem) with exactly the waivers its computed values
    need below their floors (a radius of 0 proven enough); a computed value above its
    plausibility bound is refused instead (ValueError naming it): a fitted radius beyond
    0.5 m is a unit mistake (meshes in millimetres: a missing ``<mesh scale>``), not a
    shape to waive."""
    from dualarm.model.plausible import implausible

    too_big = {k: v for k, v in implausible(system).items() if k in FITTED_NAMES}
    if too_big:
        raise ValueError("the fit computed values no arm has: " + "; ".join(too_big.values())
                         + " (are the meshes in millimetres? a URDF <mesh scale=\"0.001 "
                         "0.001 0.001\"> scales them to m)")
    return system.with_waivers_needed(FITTED_NAMES)


def format_fit_table(fit: SystemFit) -> str:
    """A Markdown table per link: covering segment, radius needed, margin (mm)."""
    lines = ["| arm | link | frame | covering segment | radius needed (m) | margin (mm) | how |",
             "|---|---|---|---|---|---|---|"]
    for res in (fit.left, fit.right):
        for lf in res.links:
            lines.append(f"| {res.arm} | {lf.link} | {lf.frame} | {SEGMENTS[lf.segment]} | "
                         f"{lf.radius:.4f} | {res.margin(lf) * 1e3:.1f} | {lf.how} |")
    lines.append("")
    for res in (fit.left, fit.right):
        lines.append(f"{res.arm} radii (m): " + ", ".join(
            f"{s} {r:.4f}" for s, r in zip(SEGMENTS, res.radii, strict=True))
            + f"  (epsilon {res.epsilon:g} m, joint step {math.degrees(res.step):g} deg)")
    verdict = "OVERLAP: the bases are mounted too close" if fit.base_overlap else "ok"
    lines.append(f"constant AB-A'B' clearance: {fit.base_clearance:.4f} m ({verdict}; this "
                 "pair is not checked by the monitor)")
    return "\n".join(lines)
