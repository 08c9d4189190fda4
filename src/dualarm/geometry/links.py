"""The per-link model fitted to an arm's collision meshes: one capsule per link, fixed in the
link's own frame, and a convex polytope around each link.

:func:`fit_links` gives every link with collision geometry

- a *capsule* (segment and radius) in the chain frame the link is rigid in: the segment
  is chosen to make the capsule small (least volume, :func:`fit_capsule`), and the radius
  is then computed exactly as the largest distance of the link's convex-hull vertices to
  that segment, plus ``epsilon``. The capsule and the link turn together, so it contains
  the link for every joint configuration with no sampling and no Lipschitz term;
- optionally a *polytope* (:func:`outer_polytope`): the intersection of half-spaces that
  each contain every hull vertex (their support planes), so it contains the hull, with at
  most ``max_vertices`` vertices (the hull itself when it has that few). Its vertices are
  computed in floating point and checked: every hull vertex is within ``slack`` of the
  polytope (GJK), and the kernel subtracts ``slack`` + ``epsilon`` from every distance to
  it.

The kernel (:mod:`dualarm.distance._kernels`) takes the capsules' clearance for every pair
and, for a pair with a polytope whose capsule clearance is below df + refine band, the
certified GJK lower bound of the distance between the polytopes (or a polytope and the
other link's capsule). The proof is in docs/concepts/geometry.md.

:func:`fit_links_system` fits both arms and builds the
:class:`~dualarm.distance.system.DualArmSystem`.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from dualarm.distance.shoulders import (
    SHOULDER_STEP,
    ShoulderPair,
    shoulder_bounds,
    shoulder_frames,
    shoulder_link_pairs,
)
from dualarm.geometry.fit import (
    FIT_EPSILON,
    FITTED_NAMES,
    fit_radii,
    fitted_system,
    link_hull_points,
    point_segment_distance,
    segment_frames,
)
from dualarm.model.arm import SEGMENTS, Arm
from dualarm.model.links import LinkCapsule
from dualarm.model.transforms import apply_transform

__all__ = ["HANDLE_LINK", "HULLS", "SHOULDER_STEP", "LinksFit", "ShoulderPair", "carry_meshes",
           "chain_transforms", "fit_capsule", "fit_links", "fit_links_system",
           "format_links_table", "handle_link", "outer_polytope", "polytope_distance",
           "shoulder_frames", "shoulder_pair_distances", "shoulder_pairs", "transfer_links"]

#: Which links get a polytope: every link, only those fixed to the base (frame 0), none.
HULLS: tuple[str, ...] = ("all", "fixed", "none")
#: Default most vertices of a link's polytope.
MAX_VERTICES = 64
#: Default refine band (m) of a fitted per-link system: pairs are refined below df + band.
REFINE_BAND = 0.10
#: Name of the handle link (:func:`handle_link`); the right arm's is printed ``handle'``.
HANDLE_LINK = "handle"


# -- capsule ------------------------------------------------------------------------------

def _line_capsule(X: np.ndarray, c: np.ndarray, u: np.ndarray, grid: int = 48
                  ) -> tuple[float, float, float, float]:
    """The least-volume capsule with its axis on the line c + t u that contains X, over a
    grid of radii: (volume, radius, t0, t1)."""
    w = X - c
    t = w @ u
    rho2 = np.maximum(np.einsum("ij,ij->i", w, w) - t * t, 0.0)
    rmin = math.sqrt(float(rho2.max()))
    span = max(float(t.max() - t.min()), 1e-9)
    rs = rmin + _grid_squares(grid) * 0.75 * span
    vol, k, t0, t1 = _radius_grid_kernel()(t, rho2, rs)
    return vol, float(rs[k]), t0, t1


@functools.cache
def _grid_squares(grid: int) -> np.ndarray:
    """linspace(0, 1, grid) ** 2 (read-only): the radii's grid, from rmin upwards."""
    g = np.linspace(0.0, 1.0, grid) ** 2
    g.flags.writeable = False
    return g


@functools.cache
def _radius_grid_kernel():
    """:func:`_radius_grid` compiled by numba, imported on the first fit (a preset or a
    fitted file loads without it)."""
    from numba import njit

    return njit(cache=True, nogil=True)(_radius_grid)


def _radius_grid(t, rho2, rs):  # pragma: no cover - compiled
    """For each radius r of ``rs``: the capsule's ends t0 = min(t + s), t1 = max(t - s)
    with s = sqrt(max(r^2 - rho2, 0)), and its volume; the first radius of least volume.

    With the points in ascending t, two exact shortcuts give the same result, bit for
    bit, as evaluating every point at every radius:

    - a point with t_i >= the current minimum cannot lower it (s >= 0), so each scan
      stops there (and likewise for the maximum);
    - t0 <= t_min + r and t1 >= t_max - r, so pi r^2 (max(t_max - t_min - 2 r, 0) + 4 r / 3)
      bounds the volume from below: a radius whose bound is not below the best volume
      found (with a margin of 1e-9 for rounding) cannot be the first of least volume.
    """
    order = np.argsort(t)
    t = t[order]
    rho2 = rho2[order]
    n = t.shape[0]
    t_min = t[0]
    t_max = t[n - 1]
    best_v = np.inf
    best_k = 0
    best_0 = 0.0
    best_1 = 0.0
    for k in range(rs.shape[0]):
        r = rs[k]
        r2 = r * r
        bound = math.pi * r2 * (max((t_max - r) - (t_min + r), 0.0) + 4.0 * r / 3.0)
        if bound * (1.0 - 1e-9) >= best_v:
            continue
        t0 = np.inf
        for i in range(n):
            if t[i] >= t0:
                break
            v = t[i] + math.sqrt(max(r2 - rho2[i], 0.0))
            if v < t0:
                t0 = v
        t1 = -np.inf
        for i in range(n - 1, -1, -1):
            if t[i] <= t1:
                break
            v = t[i] - math.sqrt(max(r2 - rho2[i], 0.0))
            if v > t1:
                t1 = v
        vol = math.pi * r2 * (max(t1 - t0, 0.0) + 4.0 * r / 3.0)
        if vol < best_v:
            best_v, best_k, best_0, best_1 = vol, k, t0, t1
    return best_v, best_k, best_0, best_1


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return u, e1, np.cross(u, e1)


def _spread(X: np.ndarray, k: int) -> np.ndarray:
    """k points of X spread over it (farthest-point order from the first point)."""
    if len(X) <= k:
        return X
    idx = [0]
    d = np.linalg.norm(X - X[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(X - X[i], axis=1))
    return X[idx]


#: Points the capsule's search uses at first (the final search and the radius use all).
_SEARCH_POINTS = 500


def fit_capsule(points, *, epsilon: float = FIT_EPSILON) -> tuple[np.ndarray, np.ndarray,
                                                                 float]:
    """A small capsule that contains ``points`` (V, 3), m: (start (3,), end (3,), radius).

    The segment minimises the capsule's volume (Nelder-Mead over the axis direction and
    position from the three principal axes, a grid over the radius); whatever it finds,
    the radius returned is the exact largest distance of the points to the segment plus
    ``epsilon``, so the capsule contains every point.
    """
    from scipy.optimize import minimize

    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or len(X) == 0:
        raise ValueError(f"Expected `points` to have shape (V, 3) with V >= 1, got {X.shape}")
    c0 = X.mean(axis=0)
    size = float(np.linalg.norm(X - c0, axis=1).max())  # m, the scale of the first steps
    best: tuple | None = None
    if len(X) >= 2:
        Xs = _spread(X, _SEARCH_POINTS)
        _, _, vt = np.linalg.svd(X - c0, full_matrices=False)
        for k in range(min(3, len(vt))):
            u0, e1, e2 = _basis(vt[k])

            def line(x, u0=u0, e1=e1, e2=e2):
                u = u0 + x[0] * e1 + x[1] * e2
                return c0 + x[2] * e1 + x[3] * e2, u / np.linalg.norm(u)

            simplex = np.vstack([np.zeros(4), np.diag([0.3, 0.3, 0.3 * size, 0.3 * size])])
            res = minimize(lambda x, line=line: _line_capsule(Xs, *line(x))[0], np.zeros(4),
                           method="Nelder-Mead",
                           options={"xatol": 1e-7, "fatol": 1e-13, "maxiter": 2000,
                                    "initial_simplex": simplex})
            if len(Xs) < len(X):  # polish on every point
                simplex = np.vstack([res.x, res.x + np.diag([0.02, 0.02, 0.02 * size,
                                                             0.02 * size])])
                res = minimize(lambda x, line=line: _line_capsule(X, *line(x))[0], res.x,
                               method="Nelder-Mead",
                               options={"xatol": 1e-7, "fatol": 1e-13, "maxiter": 400,
                                        "initial_simplex": simplex})
            if best is None or res.fun < best[0]:
                best = (float(res.fun), line(res.x))
    if best is None:
        a = b = c0
    else:
        c, u = best[1]
        _, _, t0, t1 = _line_capsule(X, c, u, grid=400)
        if t0 > t1:
            t0 = t1 = 0.5 * (t0 + t1)
        a, b = c + t0 * u, c + t1 * u
    r = float(point_segment_distance(X, a, b).max()) + epsilon
    return np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64), r


# -- polytope -----------------------------------------------------------------------------

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])


def polytope_distance(A, B, *, pose_a=None, pose_b=None) -> tuple[float, float]:
    """(certified lower bound, upper bound) of the distance (m) between conv(A) and
    conv(B), vertices (k, 3) each, optionally posed by (4, 4) transforms (GJK,
    :mod:`dualarm.distance._gjk`)."""
    from dualarm.distance._gjk import gjk  # numba: fitting and checks only

    def pose(T):
        if T is None:
            return _IDENTITY.copy()
        return np.ascontiguousarray(np.asarray(T, dtype=np.float64)[:3].ravel())
    Va = np.ascontiguousarray(np.asarray(A, dtype=np.float64).ravel())
    Vb = np.ascontiguousarray(np.asarray(B, dtype=np.float64).ravel())
    out = np.empty(8)
    gjk(Va, 0, len(Va) // 3, pose(pose_a), 0, Vb, 0, len(Vb) // 3, pose(pose_b), 0, 1.0, 0.0,
        0.0, 1e-12, 200, np.inf, np.empty((4, 10)), out)
    return float(out[0]), float(out[1])


def outer_polytope(points, *, max_vertices: int = MAX_VERTICES) -> tuple[np.ndarray, float]:
    """Vertices (k, 3), k <= ``max_vertices``, of a convex polytope that contains the
    convex hull of ``points`` (V, 3), and its containment slack (m): the largest distance
    of a hull vertex from the polytope as computed (floating point; about 1e-16 m).

    The polytope is the intersection of support half-spaces {x : n . x <= max_v n . v}:
    the bounding box's six, then, greedily, the facet plane of the hull that the
    polytope's vertices violate most, while the vertex count stays within
    ``max_vertices``. When the hull has at most ``max_vertices`` vertices it is returned
    itself (slack 0); a flat or degenerate point set is returned whole (slack 0).
    """
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    X = np.asarray(points, dtype=np.float64)
    if isinstance(max_vertices, bool) or int(max_vertices) != max_vertices or max_vertices < 8:
        raise ValueError(f"Expected `max_vertices` to be an integer >= 8, got {max_vertices!r}")
    try:
        hull = ConvexHull(X)
    except Exception:  # flat or degenerate: every point is kept (the support is still exact)
        return np.unique(X, axis=0), 0.0
    H = X[hull.vertices]
    if len(H) <= max_vertices:
        return H.copy(), 0.0
    c = H.mean(axis=0)
    Y = H - c
    eq = hull.equations
    _, idx = np.unique(np.round(eq, 9), axis=0, return_index=True)
    Fn = eq[idx, :3] / np.linalg.norm(eq[idx, :3], axis=1)[:, None]
    Fh = (Y @ Fn.T).max(axis=0)
    normals = list(np.vstack([np.eye(3), -np.eye(3)]))  # the bounding box first
    offsets = [float((Y @ d).max()) for d in normals]

    def vertices(ns, hs):
        A = np.column_stack([np.asarray(ns), -np.asarray(hs)])
        W = HalfspaceIntersection(A, np.zeros(3)).intersections
        return W[ConvexHull(W).vertices]

    W = vertices(normals, offsets)
    while True:
        viol = W @ Fn.T - Fh
        i, f = np.unravel_index(int(np.argmax(viol)), viol.shape)
        if viol[i, f] <= 1e-9:
            break
        W2 = vertices([*normals, Fn[f]], [*offsets, Fh[f]])
        if len(W2) > max_vertices:
            break
        normals.append(Fn[f])
        offsets.append(float(Fh[f]))
        W = W2
    # the check: each hull vertex outside a facet plane of conv(W) gets its distance to
    # conv(W) bounded from above by GJK (the upper bound is the length of a segment from it
    # to a point of conv(W))
    Wh = ConvexHull(W)
    out = (Y @ Wh.equations[:, :3].T + Wh.equations[:, 3]).max(axis=1)
    slack = 0.0
    for k in np.flatnonzero(out > 0.0):
        slack = max(slack, polytope_distance(Y[k][None], W)[1])
    return W + c, slack


# -- the fit ------------------------------------------------------------------------------

def _segment_of(arm: Arm, frame: int, seg_frames: list) -> int:
    """The key segment a link of chain frame ``frame`` belongs to: the first one fixed in
    that frame, else the last one whose start point is in a frame at or below it."""
    for s in range(4):
        if frame in seg_frames[s]:
            return s
    below = [s for s in range(4) if arm.key_frames[s] <= frame]
    return max(below) if below else 0


def handle_link(arm: Arm, *, length: float, radius: float, offset: float = 0.0,
                name: str = HANDLE_LINK) -> LinkCapsule:
    """A link with no mesh on the arm's tool axis: the handle the patient holds and the hand
    on it, as a capsule only (no polytope: its distance is the capsule's, a lower bound of
    the distance of anything inside it).

    The capsule is in the arm's last chain frame (index ``n_joints + 1``: E of a DH arm
    with a tool, the tip link of a URDF chain), its segment from z = ``offset`` to
    z = ``offset + length`` (m) on that frame's z axis, radius ``radius`` (m). Its radius is
    a model choice, not a fit: it holds only for a handle and hand within ``radius`` of the
    tool axis over that length. ValueError (one line) on a bad value.
    """
    for key, v in (("length", length), ("radius", radius)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (
                math.isfinite(v) and v > 0):
            raise ValueError(f"the handle's {key} must be a finite number > 0 (m), got {v!r}")
    if isinstance(offset, bool) or not isinstance(offset, (int, float, np.floating)) or \
            not math.isfinite(offset):
        raise ValueError(f"the handle's offset must be a finite number (m), got {offset!r}")
    frame = arm.n_joints + 1
    start = np.array([0.0, 0.0, float(offset)])
    end = np.array([0.0, 0.0, float(offset) + float(length)])
    start.setflags(write=False)
    end.setflags(write=False)
    return LinkCapsule(link=name, frame=frame, start=start, end=end, radius=float(radius),
                       segment=_segment_of(arm, frame, segment_frames(arm)))


#: Fits already made in this process, by the points' bytes: the same link (the left and
#: the right arm of one robot, a re-fit with other options) is fitted once. Bounded.
_FITS: dict[tuple, tuple] = {}
_FITS_MAX = 512


def _memo(kind: tuple, X: np.ndarray, fit):
    """``fit(X)`` (a tuple of arrays and floats), computed once per ``kind`` and points;
    every call gets its own copies of the arrays."""
    key = (*kind, X.shape, hashlib.sha256(np.ascontiguousarray(X).tobytes()).digest())
    got = _FITS.get(key)
    if got is None:
        got = tuple(fit(X))
        if len(_FITS) >= _FITS_MAX:
            _FITS.clear()
        _FITS[key] = got
    return tuple(v.copy() if isinstance(v, np.ndarray) else v for v in got)


def fit_links(arm: Arm, *, hulls: str = "all", max_vertices: int = MAX_VERTICES,
              epsilon: float = FIT_EPSILON) -> tuple[LinkCapsule, ...]:
    """One :class:`~dualarm.model.links.LinkCapsule` per link of ``arm`` that has collision
    geometry, in the order of ``arm.links``.

    Parameters
    ----------
    arm : Arm with ``links`` (a URDF arm)
    hulls : "all" (every link gets a polytope), "fixed" (only links rigid in frame 0, the
        base) or "none"
    max_vertices : most vertices of a polytope
    epsilon : m, added to every radius and every polytope's slack (absorbs the
        floating-point error of the kinematics)
    """
    if not isinstance(arm, Arm):
        raise ValueError(f"Expected an Arm, got {type(arm).__name__}")
    if not arm.links:
        raise ValueError(f"the {arm.name} arm has no link geometry (a DH arm): fit needs a "
                         "URDF arm")
    if hulls not in HULLS:
        raise ValueError(f"Expected `hulls` to be one of {HULLS}, got {hulls!r}")
    if not (epsilon >= 0 and math.isfinite(epsilon)):
        raise ValueError(f"Expected `epsilon` >= 0, got {epsilon!r}")
    seg_frames = segment_frames(arm)
    out = []
    for link in arm.links:
        X = link_hull_points(link)
        if len(X) == 0:
            continue
        a, b, r = _memo(("capsule", epsilon), X, lambda X: fit_capsule(X, epsilon=epsilon))
        g = int(link.frame)
        hull, slack = None, 0.0
        if hulls == "all" or (hulls == "fixed" and g == 0):
            if len(X) >= 4:
                hull, slack = _memo(("polytope", max_vertices), X,
                                    lambda X: outer_polytope(X, max_vertices=max_vertices))
            else:
                hull = X.copy()
            slack += epsilon
        out.append(LinkCapsule(link=link.name, frame=g, start=a, end=b, radius=r, hull=hull,
                               hull_slack=slack, segment=_segment_of(arm, g, seg_frames)))
    if not out:
        raise ValueError(f"the {arm.name} arm's links have no collision meshes")
    return tuple(out)


@dataclass(frozen=True)
class LinksFit:
    """Result of :func:`fit_links_system`.

    system : the per-link DualArmSystem
    left, right : tuples of LinkCapsule
    base_clearance : m, the constant distance between the two arms' links fixed to their
        bases (not checked by the monitor: it never changes); < 0: they overlap; nan when
        an arm has no such link
    key_segments : the key-segment fit (FitResult of each arm) that gave the system's
        ``radius``, or None when it failed (the template's radius is kept)
    shoulders : tuple of ShoulderPair, the distances of the shoulder pairs
        (:func:`shoulder_pair_distances`, computed when first read, about a second),
        checked or not (``system.skip_pairs``)
    """

    system: object
    left: tuple
    right: tuple
    base_clearance: float
    key_segments: tuple | None = field(default=None, repr=False)

    @functools.cached_property
    def shoulders(self) -> tuple:
        return shoulder_pair_distances(self.system)

    @property
    def base_overlap(self) -> bool:
        """Whether the two bases' geometry overlaps (the bases are mounted too close)."""
        return self.base_clearance < 0


def _fixed_shape(c: LinkCapsule, base: np.ndarray) -> tuple[np.ndarray, float]:
    """(points in O_base whose hull covers the link, inflation m) of a frame-0 link."""
    if c.hull is not None:
        return apply_transform(base, np.asarray(c.hull)), c.hull_slack
    return apply_transform(base, np.array([c.start, c.end])), c.radius


def fit_links_system(left: Arm, right: Arm | None = None, *, template=None,
                     hulls: str = "all", max_vertices: int = MAX_VERTICES,
                     refine_band: float = REFINE_BAND, epsilon: float = FIT_EPSILON,
                     key_segments: bool = True, skip_pairs=()) -> LinksFit:
    """Both arms' per-link model on ``template``'s mounting and threshold (default: the
    paper preset). ``right`` defaults to ``left`` renamed "right" (and then shares its
    fit). With ``key_segments`` the key-segment radii are fitted too (for the views and the
    simulation's capsules; kept from the template when that fit fails). ``skip_pairs``:
    the link pairs the system leaves out (``DualArmSystem``), or "shoulders" for
    :func:`shoulder_pairs` (default: none; the template's are not carried over).
    """
    from dataclasses import replace

    from dualarm.distance.system import DualArmSystem

    if right is None:
        right = replace(left, name="right")
    template = template if template is not None else DualArmSystem.paper()
    ll = fit_links(left, hulls=hulls, max_vertices=max_vertices, epsilon=epsilon)
    same = (left.kind == "urdf" and right.kind == "urdf"
            and {k: v for k, v in left.source.items() if k != "name"}
            == {k: v for k, v in right.source.items() if k != "name"})
    rl = ll if same else fit_links(right, hulls=hulls, max_vertices=max_vertices,
                                   epsilon=epsilon)
    base_clearance = math.nan
    for cl in (c for c in ll if c.frame == 0):
        for cr in (c for c in rl if c.frame == 0):
            A, ia = _fixed_shape(cl, np.asarray(template.base_left))
            B, ib = _fixed_shape(cr, np.asarray(template.base_right))
            d = polytope_distance(A, B)[0] - ia - ib
            base_clearance = d if math.isnan(base_clearance) else min(base_clearance, d)
    kw = {}
    fits = None
    if key_segments:
        try:
            fl = fit_radii(left, epsilon=epsilon)
            fr = fl if same else fit_radii(right, epsilon=epsilon)
        except ValueError:
            pass
        else:
            fits = (fl, fr)
            kw["radius"] = np.stack([fl.radii, fr.radii])
            kw["pairs"] = "all"
    system = template.replace(left=left, right=right, links=(ll, rl), refine_band=refine_band,
                              skip_pairs=(), allow_out_of_range=(template.allow_out_of_range
                                                                  | set(FITTED_NAMES)), **kw)
    if isinstance(skip_pairs, str):
        if skip_pairs != "shoulders":
            raise ValueError(f"Expected `skip_pairs` to be 'shoulders' or a list of (left "
                             f"link, right link) names, got {skip_pairs!r}")
        skip_pairs = shoulder_pairs(system)
    if skip_pairs:
        system = system.replace(skip_pairs=skip_pairs)
    system = fitted_system(system)   # proven values, not typed
    return LinksFit(system=system, left=ll, right=rl, base_clearance=base_clearance,
                    key_segments=fits)


# -- the shoulder pairs ---------------------------------------------------------------------

def shoulder_pairs(system) -> tuple[tuple[str, str], ...]:
    """(left link, right link) names of the per-link ``system``'s shoulder pairs: both
    links in a shoulder frame (:func:`shoulder_frames`) but not both fixed to the bases
    (those are never checked). On the paper mounting of two LBR iiwa: link 0 - link 1',
    link 1 - link 0', link 1 - link 1'. ValueError for a key-segment system."""
    if system.links is None:
        raise ValueError("shoulder pairs are link pairs of a per-link system; this one has "
                         "key segments")
    return shoulder_link_pairs(system.left, system.right, system.links)


def shoulder_pair_distances(system, *, step: float = SHOULDER_STEP
                            ) -> tuple[ShoulderPair, ...]:
    """The distance of each shoulder pair (:func:`shoulder_pairs`) of the per-link
    ``system`` over the joint limits, m, checked or not
    (:func:`dualarm.distance.shoulders.shoulder_bounds`: a grid of ``step`` rad and a
    proven lower bound)."""
    pairs = shoulder_pairs(system)
    return shoulder_bounds(system.left, system.right, system.base_left, system.base_right,
                           system.links, pairs=pairs, skip=system.skip_pairs, step=step)


def format_links_table(fit: LinksFit) -> str:
    """A Markdown table per link: frame, key segment, capsule radius and length, polytope
    vertices and slack."""
    lines = ["| arm | link | frame | key segment | capsule radius (m) | segment length (m) | "
             "polytope vertices | polytope slack (m) |",
             "|---|---|---|---|---|---|---|---|"]
    for side, caps in (("left", fit.left), ("right", fit.right)):
        for c in caps:
            length = float(np.linalg.norm(np.asarray(c.end) - np.asarray(c.start)))
            nv = "-" if c.hull is None else str(len(c.hull))
            slack = "-" if c.hull is None else f"{c.hull_slack:.1e}"
            lines.append(f"| {side} | {c.link} | {c.frame} | {SEGMENTS[c.segment]} | "
                         f"{c.radius:.4f} | {length:.4f} | {nv} | {slack} |")
    lines.append("")
    s = fit.system
    lines.append(f"model per-link: {len(s.element_pairs)} pairs, refined below df + "
                 f"{s.refine_band:g} m = {s.threshold + s.refine_band:g} m")
    if math.isnan(fit.base_clearance):
        lines.append("no link is fixed to both bases")
    else:
        verdict = "OVERLAP: the bases are mounted too close" if fit.base_overlap else "ok"
        lines.append(f"constant clearance between the links fixed to the bases: "
                     f"{fit.base_clearance:.4f} m ({verdict}; this pair is not checked by "
                     "the monitor)")
    if fit.shoulders:
        lines += ["", "shoulder pairs (only the rotation about AB / A'B' moves them; "
                  f"distance over the joint limits, grid {math.degrees(SHOULDER_STEP):g} deg):",
                  "", "| left link | right link | min (m) | max (m) | proven at least (m) | "
                  "checked |", "|---|---|---|---|---|---|"]
        for sp in fit.shoulders:
            lines.append(f"| {sp.left} | {sp.right}' | {sp.min_distance:.4f} | "
                         f"{sp.max_distance:.4f} | {sp.lower_bound:.4f} | "
                         f"{'yes' if sp.checked else 'no (skip_pairs)'} |")
    return "\n".join(lines)


def chain_transforms(source: Arm, target: Arm, *, samples: int = 64,
                     tol: float = 1e-12) -> np.ndarray:
    """The constant transforms T (n + 2, 4, 4) with chain frame k of ``source`` = chain
    frame k of ``target`` @ T[k], for two arms with the same kinematics described in two
    ways (a URDF and a DH table of one robot; their tools may differ). Checked on
    ``samples`` random in-limit configurations: ValueError if a T moves by more than ``tol``
    m, i.e. the arms are not the same robot."""
    if source.n_joints != target.n_joints:
        raise ValueError(f"the arms have {source.n_joints} and {target.n_joints} joints")
    rng = np.random.default_rng(0)
    lo = np.maximum(np.where(np.isfinite(target.lower), target.lower, -math.pi),
                    np.where(np.isfinite(source.lower), source.lower, -math.pi))
    hi = np.minimum(np.where(np.isfinite(target.upper), target.upper, math.pi),
                    np.where(np.isfinite(source.upper), source.upper, math.pi))
    q = np.vstack([np.zeros(target.n_joints), rng.uniform(lo, hi, (samples, target.n_joints))])
    T = np.linalg.inv(target.frames(q, check_limits=False)) @ source.frames(q,
                                                                            check_limits=False)
    moved = float(np.abs(T - T[0]).max())
    if moved > tol:
        raise ValueError(f"the two arms' kinematics differ: a chain frame of one moves by "
                         f"{moved:.3g} against the other's")
    return T[0]


def carry_meshes(source: Arm, target: Arm, **kw) -> Arm:
    """``target`` with the collision meshes of ``source`` (a URDF arm of the same robot):
    each link re-expressed in ``target``'s chain frames (:func:`chain_transforms`, ``kw``
    passed on), so the meshes sit where ``source`` puts them while the chain, tool and key
    points stay ``target``'s. ``validate --urdf`` judges a system with its own arms this
    way."""
    from dataclasses import replace

    if not source.links:
        raise ValueError(f"the {source.name} arm has no link geometry (a DH arm)")
    T = chain_transforms(source, target, **kw)
    links = tuple(replace(lk, origin=T[lk.frame] @ np.asarray(lk.origin))
                  for lk in source.links)
    return replace(target, links=links)


def transfer_links(caps, source: Arm, target: Arm, *, samples: int = 64,
                   tol: float = 1e-12) -> tuple[LinkCapsule, ...]:
    """``caps`` fitted in the chain frames of ``source`` re-expressed in the chain frames of
    ``target``, an arm with the same kinematics described another way (e.g. a URDF and a DH
    table of one robot): chain frame k of ``source`` is then a constant transform of chain
    frame k of ``target`` (:func:`chain_transforms`; ValueError if it is not); the key
    segments are those of ``target``.
    """
    from dataclasses import replace

    T = chain_transforms(source, target, samples=samples, tol=tol)
    seg_frames = segment_frames(target)
    out = []
    for c in caps:
        M = T[c.frame]
        out.append(replace(
            c, start=apply_transform(M, np.asarray(c.start)),
            end=apply_transform(M, np.asarray(c.end)),
            hull=None if c.hull is None else apply_transform(M, np.asarray(c.hull)),
            segment=_segment_of(target, c.frame, seg_frames)))
    return tuple(out)
