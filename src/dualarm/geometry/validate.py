"""The model's dc checked against the exact distance between the arms' collision meshes.

:func:`validate` measures, on random in-limit configurations or the rows of a log, the
exact distance between the two arms' collision meshes (coal, non-convex BVH models) and
compares it with the model's dc: over-estimates (must be none), conservatism near df, and
the false-stiffening rate (configurations the monitor stiffens in, dc < df, whose meshes
are in truth at least df apart). docs/concepts/geometry.md.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

from dualarm._optional import require
from dualarm.geometry.fit import FitResult, fit_radii, link_hull_points
from dualarm.model.arm import Arm

__all__ = ["FALSE_STIFFENING_MARGIN", "ValidationReport", "format_validation", "scatter_plot",
           "validate"]

#: Slack (m) on the convex-hull lower bound used to skip exact mesh distances.
HULL_TOL = 1e-6
#: The second false-stiffening figure counts configurations at least this much beyond df.
FALSE_STIFFENING_MARGIN = 0.05


# -- validation against the meshes ------------------------------------------------------

@dataclass(frozen=True)
class ValidationReport:
    """Model dc against the exact mesh-to-mesh distance.

    n : configurations; over : how many had dc > true distance (+ ``tolerance``)
    worst_over : m, max(dc - true) (negative: never over)
    conservatism_mean, conservatism_p95 : m, true - dc among configurations with dc < df
        (nan if none); n_near : their count
    false_stiffening : share of those n_near configurations (the monitor stiffens) whose
        true distance is >= df (nan if none)
    false_stiffening_far : share of them whose true distance is >= df +
        ``FALSE_STIFFENING_MARGIN`` (0.05 m)
    base_group_min : m, min true distance between the links not in dc because both are
        fixed relative to each other (key segments: the links both covered by AB / A'B';
        per-link: the links fixed to the two bases); nan if no such links
    skipped_min : m, per-link: min true distance over the pairs of the system's
        ``skip_pairs`` (not in dc either; the system proves them above df,
        ``DualArmSystem.skipped``); nan if it has none
    throughput : configurations per second (coal + model)
    model : the system's distance model ("key-segments" or "per-link")
    dc, true : ndarray (n,), m
    """

    n: int
    over: int
    worst_over: float
    n_near: int
    conservatism_mean: float
    conservatism_p95: float
    base_group_min: float
    throughput: float
    threshold: float
    tolerance: float
    dc: np.ndarray = field(repr=False)
    true: np.ndarray = field(repr=False)
    false_stiffening: float = math.nan
    false_stiffening_far: float = math.nan
    model: str = "key-segments"
    skipped_min: float = math.nan

    @property
    def over_fraction(self) -> float:
        """Fraction of configurations where dc over-estimates the true distance."""
        return self.over / self.n if self.n else math.nan


def _coal():
    return require("coal", extra="urdf", what="validate")


class _MeshArm:
    """coal BVH models of one arm's links (built once), with bounding spheres."""

    def __init__(self, arm: Arm, covering: dict[str, int]):
        coal = _coal()
        self.arm = arm
        self.objs, self.idx, self.centres, self.radii, self.ab = [], [], [], [], []
        self.hulls = []
        for i, link in enumerate(arm.links):
            verts = [np.asarray(v, dtype=np.float64) for v, _f in link.meshes if len(v)]
            if not verts:
                continue
            allv, allf, off = [], [], 0
            for v, f in link.meshes:
                if len(v) == 0:
                    continue
                allv.append(np.asarray(v, dtype=np.float64))
                allf.append(np.asarray(f, dtype=np.int64) + off)
                off += len(v)
            allv = np.ascontiguousarray(np.concatenate(allv))
            allf = np.ascontiguousarray(np.concatenate(allf))
            m = coal.BVHModelOBBRSS()
            m.beginModel(len(allf), len(allv))
            m.addVertices(allv)
            m.addTriangles(allf)
            m.endModel()
            m.buildConvexHull(False, "Qt")
            self.hulls.append(coal.CollisionObject(m.convex, coal.Transform3s()))
            c = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
            self.objs.append(coal.CollisionObject(m, coal.Transform3s()))
            self.idx.append(i)
            self.centres.append(c)
            self.radii.append(float(np.linalg.norm(allv - c, axis=1).max()))
            self.ab.append(covering.get(link.name) == 0)
        self.centres = np.array(self.centres)
        self.radii = np.array(self.radii)
        self.ab = np.array(self.ab, dtype=bool)

    def poses(self, base: np.ndarray, q: np.ndarray) -> np.ndarray:
        return base @ self.arm.link_poses(q, check_limits=False)[..., self.idx, :, :]


_MESH_CACHE: dict = {}


def _mesh_arm(arm: Arm, covering: dict[str, int]) -> _MeshArm:
    """coal models of ``arm``'s links, built once per arm object (they are immutable)."""
    key = (id(arm), tuple(sorted(covering.items())))
    hit = _MESH_CACHE.get(key)
    if hit is None or hit.arm is not arm:
        if len(_MESH_CACHE) > 16:
            _MESH_CACHE.clear()
        hit = _MESH_CACHE[key] = _MeshArm(arm, covering)
    return hit


_COVER_CACHE: dict = {}


def _arm_fingerprint(arm: Arm) -> bytes:
    """sha256 of what a fit of ``arm`` depends on: its chain, limits, key points and the
    links' hull points (two arms of one robot share it)."""
    h = hashlib.sha256(repr((arm.joint_types, arm.key_frames)).encode())
    for a in (arm.origins, arm.axes, arm.offsets, arm.lower, arm.upper, arm.tool,
              arm.key_offsets):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    for link in arm.links:
        h.update(repr((link.name, int(link.frame))).encode())
        h.update(np.ascontiguousarray(link_hull_points(link)).tobytes())
    return h.digest()


def _covering(arm: Arm, fit: FitResult | None) -> dict[str, int]:
    """{link name: covering segment} (from ``fit``, else from a coarse fit, made once per
    robot in a process)."""
    if fit is None:
        key = _arm_fingerprint(arm)
        hit = _COVER_CACHE.get(key)
        if hit is not None:
            return dict(hit)
        try:
            fit = fit_radii(arm)  # the default step: the assignment `dualarm fit` makes
        except ValueError:
            return {}
        out = {lf.link: lf.segment for lf in fit.links}
        if len(_COVER_CACHE) > 16:
            _COVER_CACHE.clear()
        _COVER_CACHE[key] = out
        return dict(out)
    return {lf.link: lf.segment for lf in fit.links}


def _set(obj, T: np.ndarray) -> None:
    coal = _coal()
    obj.setTransform(coal.Transform3s(np.ascontiguousarray(T[:3, :3]),
                                      np.ascontiguousarray(T[:3, 3])))


def _true_distance(L: _MeshArm, R: _MeshArm, Tl: np.ndarray, Tr: np.ndarray,
                   group: np.ndarray | None = None) -> tuple[float, float, float]:
    """(min distance over the checked link pairs, min over the pairs fixed relative to
    each other, min over the skipped pairs), m.

    ``group`` (links of L x links of R, int): 0 checked, 1 fixed relative to each other,
    2 skipped (``skip_pairs``); default the AB x A'B' group (``_MeshArm.ab``) as 1."""
    coal = _coal()
    cl = np.einsum("kij,kj->ki", Tl[:, :3, :3], L.centres) + Tl[:, :3, 3]
    cr = np.einsum("kij,kj->ki", Tr[:, :3, :3], R.centres) + Tr[:, :3, 3]
    lower = (np.linalg.norm(cl[:, None] - cr[None], axis=2) - L.radii[:, None]
             - R.radii[None])
    if group is None:
        group = (L.ab[:, None] & R.ab[None]).astype(np.int8)
    best = {0: math.inf, 1: math.inf, 2: math.inf}
    present = [g for g in best if (group == g).any()]
    for i, j in zip(*np.unravel_index(np.argsort(lower, axis=None), lower.shape), strict=True):
        if lower[i, j] >= max(best[g] for g in present):
            break  # no pair left can lower either minimum
        g = int(group[i, j])
        if lower[i, j] >= best[g]:
            continue
        # the convex hulls' distance is a lower bound of the meshes' (GJK, to HULL_TOL)
        _set(L.hulls[i], Tl[i])
        _set(R.hulls[j], Tr[j])
        dh = coal.distance(L.hulls[i], R.hulls[j], coal.DistanceRequest(), coal.DistanceResult())
        if dh - HULL_TOL >= best[g]:
            continue
        _set(L.objs[i], Tl[i])
        _set(R.objs[j], Tr[j])
        d = coal.distance(L.objs[i], R.objs[j], coal.DistanceRequest(), coal.DistanceResult())
        best[g] = min(best[g], max(float(d), 0.0))
    return best[0], best[1], best[2]


def validate(system, *, samples: int | None = None, q_left=None, q_right=None,
             seed: int = 0, fits: tuple[FitResult, FitResult] | None = None,
             tolerance: float = 1e-9) -> ValidationReport:
    """Compare the model's dc with the exact distance between the arms' collision meshes.

    Parameters
    ----------
    system : DualArmSystem whose arms are URDF arms (with ``links``)
    samples : N random configurations, uniform within the joint limits (seeded), or
    q_left, q_right : array_like (N, n) rad, e.g. the rows of a log
    fits : the FitResult of each arm, to know which links the AB segments cover (default:
        computed; key-segment model only); the AB x A'B' link group is reported apart
        (``base_group_min``). For the per-link model the group is the pairs of links fixed
        to the two bases (frame 0) and the system's ``skip_pairs``.
    tolerance : m; dc > true + tolerance counts as an over-estimate

    The true distance is the minimum of coal.distance over every left-link x right-link
    pair (non-convex BVHModelOBBRSS), pairs pruned only by a bounding-sphere lower bound
    that cannot hide a smaller distance.
    """
    left, right = system.left, system.right
    for arm in (left, right):
        if not arm.links:
            raise ValueError(f"the {arm.name} arm has no collision meshes (a DH arm): "
                             "validate needs URDF arms")
        if not arm.has_meshes:
            raise ValueError(f"the {arm.name} arm's links have no collision meshes (the "
                             "URDF has no <collision> elements): validate needs them")
    if (samples is None) == (q_left is None):
        raise ValueError("give either `samples` or `q_left` and `q_right`")
    if samples is not None:
        if isinstance(samples, bool) or int(samples) != samples or samples < 1:
            raise ValueError(f"Expected `samples` to be an integer >= 1, got {samples!r}")
        rng = np.random.default_rng(seed)

        def draw(arm):
            lo = np.where(np.isfinite(arm.lower), arm.lower, -math.pi)
            hi = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
            return rng.uniform(lo, hi, (int(samples), arm.n_joints))
        ql, qr = draw(left), draw(right)
    else:
        ql = left.check_q(q_left, name="q_left")
        qr = right.check_q(q_right, name="q_right")
        ql, qr = np.broadcast_arrays(ql, qr)
        ql = ql.reshape(-1, left.n_joints)
        qr = qr.reshape(-1, right.n_joints)
    per_link = getattr(system, "model", "key-segments") == "per-link"
    if per_link:
        cover_l = {lk.name: 0 for lk in left.links if lk.frame == 0}
        cover_r = {lk.name: 0 for lk in right.links if lk.frame == 0}
    else:
        fl, fr = fits if fits is not None else (None, None)
        cover_l, cover_r = _covering(left, fl), _covering(right, fr)
    L = _mesh_arm(left, cover_l)
    R = _mesh_arm(right, cover_r)
    group = None
    if per_link:  # the bases' pairs and the system's skip_pairs are not in dc
        skip = set(getattr(system, "skip_pairs", ()))
        skipped = np.array([[(left.links[i].name, right.links[j].name) in skip
                             for j in R.idx] for i in L.idx],
                           dtype=bool).reshape(len(L.idx), len(R.idx))
        group = np.where(L.ab[:, None] & R.ab[None], 1, np.where(skipped, 2, 0)
                         ).astype(np.int8)
    t0 = time.perf_counter()
    dc = np.asarray(system.min_distance(ql, qr).clearance, dtype=np.float64).reshape(-1)
    Pl = L.poses(np.asarray(system.base_left), ql)
    Pr = R.poses(np.asarray(system.base_right), qr)
    true = np.empty(len(ql))
    gmin = np.empty(len(ql))
    smin = np.empty(len(ql))
    for k in range(len(ql)):
        true[k], gmin[k], smin[k] = _true_distance(L, R, Pl[k], Pr[k], group)
    elapsed = time.perf_counter() - t0
    diff = dc - true
    near = dc < system.threshold
    cons = (true - dc)[near]
    df = float(system.threshold)
    fs = float(np.mean(true[near] >= df)) if near.any() else math.nan
    fs_far = (float(np.mean(true[near] >= df + FALSE_STIFFENING_MARGIN)) if near.any()
              else math.nan)
    gmin = float(np.min(gmin)) if np.isfinite(gmin).any() else math.nan
    smin = float(np.min(smin)) if np.isfinite(smin).any() else math.nan
    return ValidationReport(
        n=len(ql), over=int(np.sum(diff > tolerance)), worst_over=float(diff.max()),
        n_near=int(near.sum()),
        conservatism_mean=float(cons.mean()) if len(cons) else math.nan,
        conservatism_p95=float(np.percentile(cons, 95)) if len(cons) else math.nan,
        base_group_min=gmin, throughput=len(ql) / elapsed if elapsed > 0 else math.inf,
        threshold=df, tolerance=tolerance, dc=dc, true=true, false_stiffening=fs,
        false_stiffening_far=fs_far, model=getattr(system, "model", "key-segments"),
        skipped_min=smin)


def format_validation(rep: ValidationReport, *, title: str = "model") -> str:
    """The report as Markdown lines."""
    verdict = ("CONSERVATIVE: dc never exceeded the mesh distance" if rep.over == 0 else
               "NOT CONSERVATIVE: dc over-estimated the mesh distance")
    group = ("link pairs fixed to the two bases" if rep.model == "per-link"
             else "AB x A'B' link group")
    skipped = ([] if math.isnan(rep.skipped_min) else
               [f"- link pairs of skip_pairs (not in dc; proven farther apart than df): min "
                f"mesh distance {rep.skipped_min:.4f} m"])
    if rep.n_near:
        near = [f"- conservatism (true - dc) among the {rep.n_near} configurations with dc < "
                f"df = {rep.threshold:g} m: mean {rep.conservatism_mean * 1e3:.1f} mm, 95th "
                f"percentile {rep.conservatism_p95 * 1e3:.1f} mm",
                f"- false stiffening: of the {rep.n_near} configurations with dc < df, "
                f"{100 * rep.false_stiffening:.1f} % have a true distance >= df and "
                f"{100 * rep.false_stiffening_far:.1f} % >= df + "
                f"{FALSE_STIFFENING_MARGIN * 100:g} cm"]
    else:   # nothing to average: say so instead of "nan"
        near = [f"- conservatism and false stiffening: no configuration with dc < df = "
                f"{rep.threshold:g} m"]
    return "\n".join([
        f"## {title}: {verdict}",
        f"- model: {rep.model}",
        f"- configurations: {rep.n}",
        f"- dc > true distance: {rep.over} ({100 * rep.over_fraction:.2f} %); largest "
        f"dc - true {rep.worst_over * 1e3:+.1f} mm"
        + (" (no over-estimate)" if rep.worst_over <= rep.tolerance else ""),
        *near,
        f"- {group} (not in dc): min mesh distance {rep.base_group_min:.4f} m",
        *skipped,
        f"- throughput: {rep.throughput:.0f} configurations/s (coal + model)",
    ])


def scatter_plot(rep: ValidationReport, path, *, title: str = "model") -> None:
    """Write a PNG: dc against the true mesh distance (left), and the true distance of the
    configurations with dc < df, where the monitor stiffens (right: the false stiffenings
    are those at or beyond df)."""
    from dualarm._figures import new_figure, save_png, ticks

    fig = new_figure(figsize=(10, 5), dpi=120)
    ax, bx = fig.subplots(1, 2)
    df = rep.threshold
    over = rep.dc > rep.true + rep.tolerance
    ax.scatter(rep.true[~over], rep.dc[~over], s=2, c="tab:blue", label="dc <= true")
    if over.any():
        ax.scatter(rep.true[over], rep.dc[over], s=2, c="tab:red", label="dc > true")
    hi = float(max(rep.true.max(), rep.dc.max(), 0.1))
    lo = float(min(rep.dc.min(), 0.0))
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="dc = true")
    ax.axhline(df, color="tab:orange", lw=0.8, label=f"df = {df:g} m")
    ax.fill_between([df, hi], lo, df, color="tab:orange", alpha=0.12,
                    label="false stiffening (dc < df <= true)")
    ax.set_xlabel("true mesh distance (m, coal)")
    ax.set_ylabel("model dc (m)")
    ax.set_title(f"{title}: {rep.over}/{rep.n} over-estimates")
    ax.legend(loc="upper left", fontsize=8)
    near = rep.dc < df
    t = rep.true[near]
    if len(t):
        top = max(float(t.max()), df + 2 * FALSE_STIFFENING_MARGIN)
        bx.hist(t, bins=np.linspace(0.0, top, 41), color="tab:blue")
    bx.axvline(df, color="tab:orange", lw=1.0, label=f"df = {df:g} m")
    bx.axvline(df + FALSE_STIFFENING_MARGIN, color="tab:red", lw=1.0,
               label=f"df + {FALSE_STIFFENING_MARGIN * 100:g} cm")
    bx.set_xlabel("true mesh distance (m) where dc < df")
    bx.set_ylabel("configurations")
    bx.yaxis.set_major_locator(ticks(integer=True))  # counts
    bx.set_title(f"false stiffening {100 * rep.false_stiffening:.1f} % (>= df), "
                 f"{100 * rep.false_stiffening_far:.1f} % (>= df + "
                 f"{FALSE_STIFFENING_MARGIN * 100:g} cm) of {rep.n_near}", fontsize=9)
    bx.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    save_png(fig, path)
