"""A MuJoCo model (MJCF) of both arms, generated from a :class:`~dualarm.DualArmSystem`.

Layout per arm (``p`` = ``"left"`` or ``"right"``), from the arm's chain
(:class:`dualarm.model.arm.Arm`: ``origins``, ``axes``, ``offsets``, ``tool``)::

    worldbody
      body  {p}_base      fixed, pose = system.base_{p} (O_base -> arm base, chain frame 0)
        body {p}_link1    chain frame 1: origins[0] @ M(axes[0], offsets[0]) at q = 0,
                          joint {p}_j1 (hinge, or slide for a prismatic joint) about axes[0]
          body {p}_link2  chain frame 2 ...
            ...
              body {p}_link<n>   chain frame n; the end effector (frame n + 1 =
                                 origins[n] @ tool) is fixed in it
      body  {p}_hand      mocap body: the tester's hand (visual only, no contact)

Body i *is* chain frame i, so ``frame i+1 = frame i @ origins[i] @ M(axes[i], q_i +
offsets[i])`` is exactly MuJoCo's body-plus-joint transform. Key point sites ``{p}_A`` ..
``{p}_E`` sit at ``key_offsets`` in the bodies of ``key_frames`` (frame n + 1: in body n).

Contact geometry (``geometry``):

``"capsules"``
    Each key segment is a capsule of radius ``system.radii[arm, seg]`` placed in the first
    body (counting from the segment's start point's frame) in which both of its end points
    are fixed; for the LBR iiwa DH table that is AB on the base, BC in link 3, CD in link 5,
    DE in link 7. An arm for which some segment is not rigid in any body raises
    ``ValueError``.
``"meshes"``
    Every collision mesh of ``Arm.links`` (URDF arms) is a MuJoCo mesh geom in the body of
    its link; the capsules stay as visual geoms (no contact). MuJoCo collides the *convex
    hull* of a mesh; the hull contains the mesh, so a hull contact is conservative: "the
    arms touch" may be reported a little early (by at most the hull's bulge over the mesh's
    concave parts), never late.
``"links"``
    The shapes of the per-link model (:func:`link_shapes`: ``system.links``, or, for a
    system without them, those of the per-link preset with the same arms and mounting,
    e.g. ``iiwa7-links`` for ``iiwa7-covered``): each link with a polytope gets one convex
    mesh geom, its polytope cut by support planes of its capsule until no vertex is more
    than :data:`CLIP_TOLERANCE` (0.5 mm) outside the capsule (:func:`link_contact_shape`);
    a link without a polytope gets its capsule. Each shape contains the link's convex hull,
    so a contact is conservative with respect to the housings; and it lies within the
    link's polytope and within 0.5 mm of its capsule, the region the per-link dc bounds, so
    when two shapes touch the per-link dc of that pair is at most the two overhangs
    (<= 1 mm): "the arms touch" means the model's shapes touch. The key-segment capsules
    stay as visual geoms (no contact).

Contacts: left geoms have ``contype=1, conaffinity=2``, right geoms ``contype=2,
conaffinity=1``, so MuJoCo generates left-right contacts only (no self contacts within an
arm). The two base bodies are fixed to the world: MuJoCo never collides two bodies welded
to the world, and an explicit ``<exclude body1="left_base" body2="right_base"/>`` says so
in the MJCF (their distance is a constant of the mounting: 0.065 m between the LBR iiwa 14
base-link hulls, 0.096 m between the AB capsules of the paper preset). The hands have
``contype=conaffinity=0``.

Physics per arm (``ModelSpec``; ``None`` fields are taken from the arm, :func:`arm_model`):

- **Torque limits** (N m, joints 1..7, the actuators' ``ctrlrange``): the LBR iiwa 7 R800's
  176, 176, 110, 110, 110, 40, 40 (``TORQUE_LIMITS``, KUKA's LBR iiwa data sheet) for the
  paper's DH arm and any arm not recognised; the LBR iiwa 14 R820's 320, 320, 176, 176,
  110, 40, 40 (``TORQUE_LIMITS_IIWA14``, KUKA's LBR iiwa data sheet, the same source) for
  an arm whose key segments are the iiwa 14's (|AB|, |BC|, |CD| = 0.36, 0.42, 0.40 m:
  ``ARM_LENGTHS``), e.g. the ``iiwa14`` preset (pybullet_data's ``kuka_iiwa/model.urdf``
  says ``effort="300"`` for every joint, which is not the robot's figure, so the URDF's
  efforts are not used).
- **Masses and inertias**: for an arm built from a URDF whose moving links all have a
  positive ``<inertial>`` mass, each body gets the mass, centre of mass and full inertia
  tensor of the URDF links fixed in it (``<inertial>`` read with yourdfpy, moved into the
  body frame, combined by the parallel-axis theorem): for pybullet_data's LBR iiwa 14
  links 1..7: 4, 4, 3, 2.7, 1.7, 1.8, 0.3 kg (17.5 kg). Otherwise (DH arms such as the
  paper preset, or ``ModelSpec(link_masses=...)`` given) the LBR iiwa 7 R800's masses
  (``LINK_MASSES``, kg, from the iiwa_stack description; about 22 kg in total), each
  link's centre of mass midway between its joint (body origin) and the next joint, with
  the inertia of a solid cylinder (radius 0.06 m, length 0.2 m).

Joint damping 0.5 N m s/rad, armature 0.1 kg m^2 (rotor inertia reflected through the
gear), for every arm. Timestep 1 ms (the 1 kHz control rate), gravity on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.model.arm import SEGMENTS

__all__ = [
    "ARMS",
    "ARM_LENGTHS",
    "CLIP_TOLERANCE",
    "GEOMETRIES",
    "LINK_MASSES",
    "TORQUE_LIMITS",
    "TORQUE_LIMITS_BY_ARM",
    "TORQUE_LIMITS_IIWA14",
    "ModelSpec",
    "arm_model",
    "build_mjcf",
    "build_model",
    "default_geometry",
    "has_meshes",
    "link_contact_shape",
    "link_inertials",
    "link_shapes",
    "segment_bodies",
    "shoulder_bodies",
]

ARMS: tuple[str, ...] = ("left", "right")
#: Contact geometry of the model: key-segment capsules, the links' collision meshes, or the
#: per-link model's shapes.
GEOMETRIES: tuple[str, ...] = ("capsules", "meshes", "links")
#: m: how far the "links" contact shapes may reach outside their capsules.
CLIP_TOLERANCE = 5e-4
#: kg, links 1..7 of the LBR iiwa 7 R800 (iiwa_stack description; base 3.4 kg not moving).
LINK_MASSES: tuple[float, ...] = (3.4525, 3.4821, 4.05623, 3.4822, 2.1633, 2.3466, 3.129)
#: N m, joints 1..7 of the LBR iiwa 7 R800 (KUKA's LBR iiwa data sheet: max. torque).
TORQUE_LIMITS: tuple[float, ...] = (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0)
#: N m, joints 1..7 of the LBR iiwa 14 R820 (KUKA's LBR iiwa data sheet: max. torque).
TORQUE_LIMITS_IIWA14: tuple[float, ...] = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
#: Torque limits by arm model (:func:`arm_model`).
TORQUE_LIMITS_BY_ARM: dict[str, tuple[float, ...]] = {"iiwa7": TORQUE_LIMITS,
                                                      "iiwa14": TORQUE_LIMITS_IIWA14}
#: Key segment lengths |AB|, |BC|, |CD| (m) at q = 0 that identify an arm model: the
#: paper's LBR iiwa 7 R800 (Table 1) and pybullet_data's LBR iiwa 14.
ARM_LENGTHS: dict[str, tuple[float, float, float]] = {"iiwa7": (0.34, 0.40, 0.40),
                                                      "iiwa14": (0.36, 0.42, 0.40)}


def arm_model(arm) -> str:
    """The arm model ("iiwa7" or "iiwa14") whose |AB|, |BC|, |CD| (:data:`ARM_LENGTHS`)
    match ``arm``'s key segments at q = 0 within 1 mm; "iiwa7" for any other arm."""
    kp = np.asarray(arm.key_points(np.zeros(arm.n_joints), check_limits=False))
    lengths = np.linalg.norm(np.diff(kp[:4], axis=0), axis=1)
    for name, ref in ARM_LENGTHS.items():
        if np.allclose(lengths, ref, atol=1e-3):
            return name
    return "iiwa7"


@dataclass(frozen=True)
class ModelSpec:
    """Physical parameters of the generated model (SI units).

    Attributes
    ----------
    timestep : float, s
        Integration step (1 ms = the control period).
    joint_damping : float, N m s/rad
    armature : float, kg m^2
    link_masses : tuple of 7 floats, kg, or None
        None (default): the URDF's ``<inertial>`` elements for a URDF arm that has them,
        else :data:`LINK_MASSES` (module docstring). Given: these masses with the
        cylinder inertia, for every arm.
    torque_limits : tuple of 7 floats, N m, or None
        None (default): :data:`TORQUE_LIMITS_BY_ARM` of :func:`arm_model` (the iiwa 14's
        for the iiwa14 preset, the iiwa 7's otherwise). Given: these, for every arm.
    inertia_radius, inertia_length : float, m
        Solid cylinder used for each link's inertia (when the masses are not the URDF's).
    gravity : float, m/s^2
        Magnitude, along -z of O_base.
    """

    timestep: float = 0.001
    joint_damping: float = 0.5
    armature: float = 0.1
    link_masses: tuple[float, ...] | None = None
    torque_limits: tuple[float, ...] | None = None
    inertia_radius: float = 0.06
    inertia_length: float = 0.2
    gravity: float = 9.81


def _fmt(v) -> str:
    # repr of a Python float is the shortest text that reads back to the same double
    return " ".join(map(repr, np.ravel(np.asarray(v, dtype=np.float64)).tolist()))


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _arm_frames(arm, q) -> np.ndarray:
    """Chain frames 0..n+1 of ``arm`` (``Arm.frames``) for q (n,), shape (n + 2, 4, 4)."""
    return arm.frames(q, check_limits=False)


def _body_of_frame(arm, k: int) -> tuple[int, np.ndarray]:
    """The MuJoCo body (chain frame index 0..n) holding chain frame k, and frame k in it."""
    n = arm.n_joints
    if k <= n:
        return k, np.eye(4)
    return n, np.asarray(arm.origins[n]) @ np.asarray(arm.tool)


def _key_local(arm) -> list[tuple[int, np.ndarray]]:
    """(body, position (3,) m in that body) of each key point A..E."""
    out = []
    for k, off in zip(arm.key_frames, arm.key_offsets, strict=True):
        body, T = _body_of_frame(arm, int(k))
        out.append((body, (T @ np.r_[off, 1.0])[:3]))
    return out


def segment_bodies(arm) -> tuple[int, ...]:
    """For each key segment AB, BC, CD, DE: the body (chain frame index) it is rigid in.

    The first chain frame m, from the segment's start point's frame on, in which both end
    points have constant coordinates (checked over random joint values). Raises ValueError
    if none.
    """
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(arm.lower), arm.lower, -np.pi)
    hi = np.where(np.isfinite(arm.upper), arm.upper, np.pi)
    qs = rng.uniform(lo, hi, size=(6, arm.n_joints))
    frames = np.stack([_arm_frames(arm, q) for q in qs])  # (6, n + 2, 4, 4)
    kp = np.stack([arm.key_points(q, check_limits=False) for q in qs])  # (6, 5, 3)
    kb = [b for b, _ in _key_local(arm)]
    out = []
    for s, name in enumerate(SEGMENTS):
        found = None
        for m in range(min(kb[s], kb[s + 1]), max(kb[s], kb[s + 1]) + 1):
            loc = []
            for k in (s, s + 1):
                ph = np.concatenate([kp[:, k], np.ones((6, 1))], axis=1)[..., None]
                loc.append(np.linalg.solve(frames[:, m], ph)[..., :3, 0])
            if all(np.ptp(p, axis=0).max() < 1e-12 for p in loc):
                found = m
                break
        if found is None:
            raise ValueError(f"key segment {name} of the {arm.name} arm is not rigid in any "
                             "single link for this arm; the MuJoCo model needs it to be")
        out.append(found)
    return tuple(out)


def shoulder_bodies(arm, *, tol: float = 1e-9) -> tuple[int, ...]:
    """The bodies (chain frame indices) that only turn about the line AB: the base (0) and
    links 1..j when joints 1..j all have their axes on the line through A and B
    (:func:`dualarm.distance.shoulders.shoulder_frames`).

    Their hull-to-hull gap to the other arm's shoulder bodies can change only by the links'
    asymmetry about that axis: a constant of the mounting, like the AB-A'B' capsule pair
    (measured for the LBR iiwa 14 of pybullet_data on the paper mounting: link 1 - base'
    0.2191-0.2195 m, link 1 - link 1' 0.3372-0.3384 m over 400 random configurations).
    Prismatic joints end the run.
    """
    from dualarm.distance.shoulders import shoulder_frames

    return shoulder_frames(arm, tol=tol)


def link_inertials(arm) -> list[tuple[float, np.ndarray, np.ndarray]] | None:
    """Mass, centre of mass and inertia of each moving body from the arm's URDF.

    For a URDF arm (``arm.source["kind"] == "urdf"``): for bodies 1..n (chain frames), the
    ``<inertial>`` elements of the URDF links fixed in that body (``Arm.links``: name,
    frame, pose), read with yourdfpy, moved into the body frame and summed (parallel-axis
    theorem). Returns a list of n tuples (mass kg, centre of mass (3,) m in the body frame,
    inertia (3, 3) kg m^2 about the centre of mass, body axes), or None when the arm is
    not a URDF arm or some moving body has no positive mass there.
    """
    src = getattr(arm, "source", None)
    if not src or src.get("kind") != "urdf" or not getattr(arm, "links", ()):
        return None
    import yourdfpy

    urdf = yourdfpy.URDF.load(str(src["urdf"]), build_scene_graph=False, load_meshes=False,
                              build_collision_scene_graph=False,
                              load_collision_meshes=False)
    by_name = {lk.name: lk for lk in urdf.robot.links}
    n = arm.n_joints
    parts: list[list[tuple[float, np.ndarray, np.ndarray]]] = [[] for _ in range(n + 1)]
    for link in arm.links:
        ul = by_name.get(link.name)
        ine = getattr(ul, "inertial", None)
        if ine is None or ine.mass is None or not float(ine.mass) > 0:
            continue
        body, T = _body_of_frame(arm, int(link.frame))
        To = np.asarray(T) @ np.asarray(link.origin) @ (
            np.asarray(ine.origin, dtype=np.float64) if ine.origin is not None else np.eye(4))
        Ic = np.asarray(ine.inertia, dtype=np.float64)
        parts[body].append((float(ine.mass), To[:3, 3].copy(),
                            To[:3, :3] @ Ic @ To[:3, :3].T))
    out = []
    for body in range(1, n + 1):
        if not parts[body]:
            return None
        m = sum(p[0] for p in parts[body])
        c = sum(p[0] * p[1] for p in parts[body]) / m
        inertia = np.zeros((3, 3))
        for mi, ci, Ii in parts[body]:
            r = ci - c
            inertia += Ii + mi * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
        out.append((m, c, inertia))
    return out


def _mesh_assets(arm, side: str) -> tuple[list[str], dict[int, list[str]]]:
    """MJCF mesh assets of ``arm.links`` and, per body, the mesh geoms' (name, pose) lines.

    Each collision mesh becomes one MuJoCo mesh (MuJoCo collides its convex hull, which
    contains the mesh: a hull contact is conservative).
    """
    assets: list[str] = []
    geoms: dict[int, list[tuple[str, np.ndarray]]] = {}
    for li, link in enumerate(arm.links):
        body, T = _body_of_frame(arm, int(link.frame))
        pose = T @ np.asarray(link.origin)
        for mi, (verts, _faces) in enumerate(link.meshes):
            v = np.asarray(verts, dtype=np.float64)
            if v.shape[0] < 4:
                continue
            name = f"{side}_mesh{li}_{mi}"
            vw = (pose[:3, :3] @ v.T).T + pose[:3, 3]  # in the body frame
            assets.append(f'    <mesh name="{name}" vertex="{_fmt(vw)}"/>')
            geoms.setdefault(body, []).append((name, link.name))
    return assets, geoms


def _link_assets(arm, caps, side: str) -> tuple[list[str], dict[int, list[str]]]:
    """MJCF mesh assets of the per-link model ``caps`` of one arm, and per body the geom
    lines' parts (name, attributes): a convex mesh per polytope (:func:`link_contact_shape`),
    a capsule per link without one. Names: ``{side}_poly_{link}``, ``{side}_cap_{link}``."""
    assets: list[str] = []
    geoms: dict[int, list[tuple[str, str]]] = {}
    for c in caps:
        body, T = _body_of_frame(arm, int(c.frame))
        if c.hull is not None and len(c.hull) >= 4:
            V, _ = link_contact_shape(c)
            name = f"{side}_poly_{c.link}"
            vb = (T[:3, :3] @ V.T).T + T[:3, 3]
            assets.append(f'    <mesh name="{name}" vertex="{_fmt(vb)}"/>')
            geoms.setdefault(body, []).append((name, f'type="mesh" mesh="{name}"'))
        else:
            a = (T @ np.r_[np.asarray(c.start, dtype=np.float64), 1.0])[:3]
            b = (T @ np.r_[np.asarray(c.end, dtype=np.float64), 1.0])[:3]
            if np.allclose(a, b, rtol=0, atol=1e-12):
                shape = f'type="sphere" pos="{_fmt(a)}" size="{float(c.radius):.17g}"'
            else:
                shape = (f'type="capsule" fromto="{_fmt(a)} {_fmt(b)}" '
                         f'size="{float(c.radius):.17g}"')
            geoms.setdefault(body, []).append((f"{side}_cap_{c.link}", shape))
    return assets, geoms


def has_meshes(arm) -> bool:
    """True if ``arm`` has collision meshes (:attr:`dualarm.model.arm.Arm.has_meshes`)."""
    return bool(getattr(arm, "has_meshes", False))


def default_geometry(system) -> str:
    """The contact geometry the commands use when none is asked for: "meshes" when both
    arms have collision meshes (the real shapes), else "links" for a per-link system (its
    model's shapes), else "capsules"."""
    if has_meshes(system.left) and has_meshes(system.right):
        return "meshes"
    return "links" if getattr(system, "links", None) is not None else "capsules"


def _same_chain(a, b) -> bool:
    """Whether arms ``a`` and ``b`` have the same chain frames (8 random configurations)."""
    if a.n_joints != b.n_joints:
        return False
    rng = np.random.default_rng(0)
    lo = np.maximum(np.where(np.isfinite(a.lower), a.lower, -np.pi),
                    np.where(np.isfinite(b.lower), b.lower, -np.pi))
    hi = np.minimum(np.where(np.isfinite(a.upper), a.upper, np.pi),
                    np.where(np.isfinite(b.upper), b.upper, np.pi))
    q = np.vstack([np.zeros(a.n_joints), rng.uniform(lo, hi, (8, a.n_joints))])
    return bool(np.allclose(a.frames(q, check_limits=False), b.frames(q, check_limits=False),
                            rtol=0, atol=1e-12))


def link_shapes(system) -> tuple[tuple, tuple]:
    """The per-link model whose shapes the "links" contact geometry uses: (left, right)
    tuples of LinkCapsule.

    ``system.links`` for a per-link system; otherwise the links of the per-link preset
    (dualarm.geometry.presets.PRESET_LINKS) whose arms have the same chain frames and
    whose mounting is the same (``iiwa7-links`` for Table 1's arms on the paper mounting:
    ``paper``, ``iiwa7-covered``). ValueError when there is none.
    """
    if getattr(system, "links", None) is not None:
        return system.links
    from dualarm.geometry.presets import PRESET_LINKS, preset

    for name in PRESET_LINKS:
        if name == "iiwa14-links" and system.left.kind != "urdf":
            continue  # its arms are the iiwa 14 URDF's (reading it costs a second)
        try:
            other = preset(name).system
        except ValueError:  # a preset that cannot be built here (pybullet_data absent)
            continue
        if (np.allclose(other.base_left, system.base_left, rtol=0, atol=1e-12)
                and np.allclose(other.base_right, system.base_right, rtol=0, atol=1e-12)
                and _same_chain(other.left, system.left)
                and _same_chain(other.right, system.right)):
            return other.links
    raise ValueError("contact geometry 'links' needs a per-link model of these arms: a "
                     "per-link system (`dualarm fit --model per-link`, or a preset such as "
                     "iiwa7-links) or arms and a mounting of such a preset")


def link_contact_shape(c, *, tol: float = CLIP_TOLERANCE) -> tuple[np.ndarray, float]:
    """The convex contact shape of one link of the per-link model (a LinkCapsule with a
    polytope): vertices (k, 3), m, in the link's chain frame, and its overhang (m): how far
    its farthest vertex is outside the link's capsule (<= ``tol``).

    The shape is the link's polytope cut by support planes of its capsule: while a vertex
    is more than ``tol`` outside the capsule, the plane through the capsule's surface point
    nearest to it, normal to the capsule there, is added (it contains the capsule, since
    the segment lies on its side of the plane through the vertex's nearest segment point).
    So the shape contains the polytope's intersection with the capsule, hence the link's
    hull, and lies within the polytope and within the overhang of the capsule.
    """
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    from dualarm.geometry.fit import point_segment_distance

    H = np.asarray(c.hull, dtype=np.float64)
    a, b = np.asarray(c.start, dtype=np.float64), np.asarray(c.end, dtype=np.float64)
    r = float(c.radius)
    centre = H.mean(axis=0)
    halfspaces = [ConvexHull(H).equations]
    W = H
    for _ in range(200):
        W = W[ConvexHull(W).vertices]
        out = point_segment_distance(W, a, b) - r
        worst = float(out.max())
        if worst <= tol:
            return W, max(worst, 0.0)
        ab = b - a
        L2 = float(ab @ ab)
        rows = []
        for v in W[out > tol]:
            s = 0.0 if L2 == 0.0 else min(1.0, max(0.0, float((v - a) @ ab) / L2))
            p = a + s * ab
            n = (v - p) / np.linalg.norm(v - p)
            rows.append(np.r_[n, -(n @ p + r)])
        halfspaces.append(np.array(rows))
        W = HalfspaceIntersection(np.vstack(halfspaces), centre).intersections
    raise ValueError(  # pragma: no cover - each cut removes the worst vertex
        f"link {c.link}: its polytope could not be cut to its capsule")


def build_mjcf(system: DualArmSystem, spec: ModelSpec | None = None, *,
               geometry: str = "capsules") -> str:
    """MJCF text of both arms of ``system`` (see the module docstring for the layout).

    ``geometry``: "capsules" (contact geoms = the key-segment capsules of radius
    ``system.radii``), "meshes" (contact geoms = the convex hulls of the arms' collision
    meshes, ``Arm.links`` of URDF arms) or "links" (contact geoms = the per-link model's
    shapes, :func:`link_shapes`); with meshes or links the capsules are kept as visual geoms
    without contact.
    """
    if geometry not in GEOMETRIES:
        raise ValueError(f"Expected `geometry` to be one of {GEOMETRIES}, got {geometry!r}")
    spec = spec or ModelSpec()
    key = (id(system), spec, geometry)
    try:
        hit = _MJCF_CACHE.get(key)
    except TypeError:  # a spec with unhashable fields (lists): not cached
        return _build_mjcf(system, spec, geometry)
    if hit is not None and hit[0] is system:
        return hit[1]
    text = _build_mjcf(system, spec, geometry)
    if len(_MJCF_CACHE) >= 8:
        _MJCF_CACHE.pop(next(iter(_MJCF_CACHE)))
    _MJCF_CACHE[key] = (system, text)
    return text


#: MJCF texts already generated: (id(system), spec, geometry) -> (system, text). A
#: DualArmSystem and its arms are immutable (frozen, read-only arrays), so the same system
#: object gives the same text; the campaign builds one model per run from the same system
#: (the iiwa 14's mesh vertices are 5.5 MB of MJCF, about 0.35 s to write).
_MJCF_CACHE: dict = {}


def _build_mjcf(system: DualArmSystem, spec: ModelSpec, geometry: str) -> str:
    radii = np.asarray(system.radii, dtype=np.float64)
    arms = {"left": system.left, "right": system.right}
    bases = {"left": system.base_left, "right": system.base_right}
    if geometry == "meshes":
        for side, arm in arms.items():
            if not has_meshes(arm):
                raise ValueError(f"the {side} arm has no collision meshes (Arm.links is empty "
                                 "for DH arms): use `geometry` capsules or links, or a URDF arm")
    shapes = dict(zip(ARMS, link_shapes(system), strict=True)) if geometry == "links" else {}
    asset_lines: list[str] = []
    parts = [
        '<mujoco model="dualarm">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{spec.timestep:.17g}" gravity="0 0 {-spec.gravity:.17g}" '
        'integrator="implicitfast"/>',
        f'  <default><joint damping="{spec.joint_damping:.17g}" '
        f'armature="{spec.armature:.17g}"/></default>',
        "ASSETS",
        "  <worldbody>",
    ]
    actuators = []
    for a_idx, side in enumerate(ARMS):
        arm, base = arms[side], bases[side]
        n = arm.n_joints
        inertials = None if spec.link_masses is not None else link_inertials(arm)
        masses = spec.link_masses if spec.link_masses is not None else LINK_MASSES
        limits = (spec.torque_limits if spec.torque_limits is not None
                  else TORQUE_LIMITS_BY_ARM[arm_model(arm)])
        if (inertials is None and n != len(masses)) or n != len(limits):
            raise ValueError(f"the {side} arm has {n} joints; ModelSpec gives masses and "
                             f"torque limits for {len(masses)} and {len(limits)}")
        contype, conaff = (1, 2) if side == "left" else (2, 1)
        rgba = "0.85 0.45 0.2 1" if side == "left" else "0.2 0.45 0.85 1"
        seg_body = segment_bodies(arm)
        keys = _key_local(arm)
        F0 = _arm_frames(arm, np.zeros(n))  # chain frames at q = 0, in the arm base
        meshes: dict[int, list] = {}
        links: dict[int, list] = {}
        if geometry == "meshes":
            assets, meshes = _mesh_assets(arm, side)
            asset_lines += assets
        elif geometry == "links":
            assets, links = _link_assets(arm, shapes[side], side)
            asset_lines += assets
        cap_contact = geometry == "capsules"

        def geoms_for(body: int, indent: str, *, side=side, F0=F0, seg_body=seg_body,
                      contype=contype, conaff=conaff, rgba=rgba, a_idx=a_idx, keys=keys,
                      meshes=meshes, links=links, cap_contact=cap_contact) -> list[str]:
            lines = []
            inv = np.linalg.inv(F0[body])
            for s, m in enumerate(seg_body):
                if m != body:
                    continue
                ends = []
                for k in (s, s + 1):
                    kb, kl = keys[k]
                    ends.append((inv @ F0[kb] @ np.r_[kl, 1.0])[:3])
                ct = (f'contype="{contype}" conaffinity="{conaff}"' if cap_contact
                      else 'contype="0" conaffinity="0" group="2"')
                a = "1" if cap_contact else "0.25"
                lines.append(
                    f'{indent}<geom name="{side}_{SEGMENTS[s]}" type="capsule" '
                    f'fromto="{_fmt(ends[0])} {_fmt(ends[1])}" size="{radii[a_idx, s]:.17g}" '
                    f'{ct} rgba="{rgba[:-1]}{a}" mass="0"/>')
            for name, link in meshes.get(body, []):
                lines.append(f'{indent}<geom name="{name}" type="mesh" mesh="{name}" '
                             f'contype="{contype}" conaffinity="{conaff}" rgba="{rgba}" '
                             f'mass="0"/><!-- {link} -->')
            for name, shape in links.get(body, []):
                lines.append(f'{indent}<geom name="{name}" {shape} contype="{contype}" '
                             f'conaffinity="{conaff}" rgba="{rgba}" mass="0"/>')
            return lines

        def sites_for(body: int, indent: str, *, side=side, keys=keys) -> list[str]:
            return [f'{indent}<site name="{side}_{"ABCDE"[k]}" pos="{_fmt(p)}" size="0.01"/>'
                    for k, (b, p) in enumerate(keys) if b == body]

        R = base[:3, :3]
        parts.append(f'    <body name="{side}_base" pos="{_fmt(base[:3, 3])}" '
                     f'quat="{_fmt(_quat(R))}">')
        parts += sites_for(0, "      ")
        parts += geoms_for(0, "      ")
        indent = "      "
        for i in range(n):
            # body i+1 = chain frame i+1: origins[i] @ M(axis, offset) in body i at q = 0
            T = np.linalg.inv(F0[i]) @ F0[i + 1]
            parts.append(f'{indent}<body name="{side}_link{i + 1}" pos="{_fmt(T[:3, 3])}" '
                         f'quat="{_fmt(_quat(T[:3, :3]))}">')
            ind2 = indent + "  "
            if inertials is not None:
                mass, com, Ib = inertials[i]
                full = (Ib[0, 0], Ib[1, 1], Ib[2, 2], Ib[0, 1], Ib[0, 2], Ib[1, 2])
                parts.append(f'{ind2}<inertial pos="{_fmt(com)}" mass="{mass:.17g}" '
                             f'fullinertia="{_fmt(full)}"/>')
            else:
                nxt = F0[i + 2] if i + 2 <= n + 1 else F0[n + 1]
                com = 0.5 * (np.linalg.inv(F0[i + 1]) @ nxt[:, 3])[:3]
                mass = masses[i]
                r, L = spec.inertia_radius, spec.inertia_length
                it = mass * (3 * r * r + L * L) / 12.0
                ia = mass * r * r / 2.0
                parts.append(f'{ind2}<inertial pos="{_fmt(com)}" mass="{mass:.17g}" '
                             f'diaginertia="{it:.17g} {it:.17g} {ia:.17g}"/>')
            lo, up = arm.lower[i], arm.upper[i]
            rng = f' range="{lo:.17g} {up:.17g}"' if np.isfinite(lo) and np.isfinite(up) else ""
            jt = "slide" if arm.joint_types[i] == "prismatic" else "hinge"
            ref = f' ref="{0.0:.17g}"'
            parts.append(f'{ind2}<joint name="{side}_j{i + 1}" type="{jt}" '
                         f'axis="{_fmt(arm.axes[i])}" pos="0 0 0"{ref}{rng}/>')
            parts += sites_for(i + 1, ind2)
            parts += geoms_for(i + 1, ind2)
            indent = ind2
        for i in range(n, -1, -1):
            parts.append("      " + "  " * i + "</body>")
        for i in range(n):
            tl = limits[i]
            actuators.append(f'    <motor name="{side}_m{i + 1}" joint="{side}_j{i + 1}" '
                             f'ctrlrange="{-tl:.17g} {tl:.17g}"/>')
        e0 = (base @ F0[n + 1])[:3, 3]
        parts.append(f'    <body name="{side}_hand" mocap="true" pos="{_fmt(e0)}">')
        parts.append('      <geom type="sphere" size="0.03" contype="0" conaffinity="0" '
                     'rgba="0.9 0.8 0.6 0.6"/>')
        parts.append("    </body>")
    parts.append("  </worldbody>")
    parts.append('  <contact><exclude body1="left_base" body2="right_base"/></contact>')
    parts.append("  <actuator>")
    parts += actuators
    parts.append("  </actuator>")
    parts.append("</mujoco>")
    k = parts.index("ASSETS")
    parts[k:k + 1] = ["  <asset>", *asset_lines, "  </asset>"] if asset_lines else []
    return "\n".join(parts) + "\n"


def build_model(system: DualArmSystem, spec: ModelSpec | None = None, *,
                geometry: str = "capsules"):
    """Compile the MJCF of :func:`build_mjcf`; returns a ``mujoco.MjModel``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_mjcf(system, spec, geometry=geometry))
