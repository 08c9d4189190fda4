"""The serial chain of a URDF (parsed with yourdfpy, meshes with trimesh), for
:meth:`dualarm.model.arm.Arm.from_urdf`.

The serial chain from ``base_link`` to ``tip_link`` becomes the chain representation of
:mod:`dualarm.model.arm`: one movable joint per revolute / continuous / prismatic joint
(continuous = revolute without limits), fixed joints folded into the neighbouring fixed
transforms. Frame 0 is the base link's frame, frame i (1..n) the child link of the i-th
movable joint, frame n + 1 the tip link composed with the tool.

Every link of the chain and every link attached to one by fixed joints (on or off the chain)
is returned as a :class:`~dualarm.model.links.LinkGeometry` with its collision meshes in the
link frame (URDF ``<collision><origin>`` and mesh ``scale`` applied; box, cylinder and sphere
primitives triangulated with trimesh).

**Links that move off the chain** (a gripper's fingers, the rest of an arm beyond a
``tip_link`` chosen before its end): the monitor does not know their joints, so each
subtree that hangs off a chain link (not the base link) by a movable joint is returned as
one :class:`~dualarm.model.links.LinkGeometry`, named after the joint's child link, rigid in
the chain link's frame, whose one mesh contains the subtree's collision meshes at every
position its joints can take: behind one prismatic joint with limits and only fixed joints
below it, the convex hull of the meshes at both limits (exact: a translated convex body
stays in the hull of its two end positions); otherwise a cube around a ball that contains
the subtree for any joint values (the ball's radius adds, along every path, the distances
of the joint origins, the prismatic travels and the farthest mesh vertex; a floating or
planar joint there is refused: its links could be anywhere). Subtrees that hang off the
base link (or off a link fixed to it) by a movable joint — another branch of the robot,
e.g. a second arm — are left out and named in ``UrdfChain.left_out``.

Mesh files: ``package://PKG/REST`` is looked up in each of ``package_dirs`` (a directory
named ``PKG`` itself, or a directory that contains ``PKG``); ``file://`` and plain relative
paths are taken from the URDF's folder. xacro is not expanded (pass the expanded URDF).

Errors are one-line ``ValueError`` messages naming the file and the element.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm._optional import require
from dualarm.model.links import LinkGeometry

__all__ = ["UrdfChain", "read_urdf_chain", "resolve_mesh_path"]

def _import(name: str):
    return require(name, extra="urdf", what="URDF arms", plural=True)


def resolve_mesh_path(filename: str, urdf_dir: Path, package_dirs=()) -> Path | None:
    """The file a URDF mesh ``filename`` refers to, or None when no candidate exists."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, sub = rest.partition("/")
        for d in package_dirs:
            d = Path(d)
            cands = [d / sub] if d.name == pkg else []
            cands.append(d / pkg / sub)
            for c in cands:
                if c.is_file():
                    return c
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    p = Path(filename)
    if not p.is_absolute():
        p = urdf_dir / p
    return p if p.is_file() else None


def _mesh_file(filename: str, path: Path, package_dirs) -> Path | None:
    """The mesh file of the URDF ``path``: relative to its folder, and for a symbolic link
    to the URDF, then to the folder of the file it points to."""
    f = resolve_mesh_path(filename, path.parent, package_dirs)
    if f is None and path.is_symlink():
        f = resolve_mesh_path(filename, path.resolve().parent, package_dirs)
    return f


def _origin(x) -> np.ndarray:
    return np.eye(4) if x is None else np.asarray(x, dtype=np.float64)


def _collision_meshes(link, path: Path, package_dirs) -> tuple:
    trimesh = _import("trimesh")
    out = []
    for k, col in enumerate(link.collisions):
        g = col.geometry
        where = f"{path}: link '{link.name}' collision {k}"
        if g.mesh is not None:
            f = _mesh_file(g.mesh.filename, path, package_dirs)
            if f is None:
                hint = (" (package:// is resolved from `package_dirs`)"
                        if g.mesh.filename.startswith("package://") else "")
                raise ValueError(f"{where}: mesh file '{g.mesh.filename}' not found{hint}")
            try:
                m = trimesh.load(str(f), force="mesh", process=False)
            except Exception as exc:  # any loader failure is a bad file
                raise ValueError(f"{where}: cannot read mesh '{f}': {exc}") from exc
            V = np.asarray(getattr(m, "vertices", np.empty((0, 3))), dtype=np.float64)
            F = np.asarray(getattr(m, "faces", np.empty((0, 3))), dtype=np.int64)
            if V.size == 0:
                raise ValueError(f"{where}: mesh '{f}' has no vertices")
            if g.mesh.scale is not None:
                V = V * np.broadcast_to(np.asarray(g.mesh.scale, dtype=np.float64), (3,))
        elif g.box is not None:
            m = trimesh.creation.box(extents=np.asarray(g.box.size, dtype=np.float64))
            V, F = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
        elif g.cylinder is not None:
            m = trimesh.creation.cylinder(radius=float(g.cylinder.radius),
                                          height=float(g.cylinder.length), sections=32)
            V, F = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
        elif g.sphere is not None:
            m = trimesh.creation.icosphere(subdivisions=2, radius=float(g.sphere.radius))
            V, F = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
        else:
            raise ValueError(f"{where}: unsupported collision geometry")
        if not np.all(np.isfinite(V)):
            raise ValueError(f"{where}: mesh has NaN or inf vertices")
        T = _origin(col.origin)
        V = V @ T[:3, :3].T + T[:3, 3]
        V.setflags(write=False)
        F = np.ascontiguousarray(F, dtype=np.int64)
        F.setflags(write=False)
        out.append((V, F))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class UrdfChain:
    """The serial chain of a URDF between two links: the numbers of
    :meth:`dualarm.model.arm.Arm.from_chain` (``origins`` (n + 1, 4, 4), ``axes`` (n, 3),
    ``joint_types``, ``lower``/``upper`` (n,) rad or m, ``joint_names``, ``links``,
    ``key_frames``/``key_offsets`` or None for the default key points), ``source``, the
    reference a config file stores, ``moving``: (link, how it is covered) of each subtree
    that moves off the chain (among ``links``), and ``left_out``: the subtrees off the base
    that are not (module docstring)."""

    origins: np.ndarray
    axes: np.ndarray
    joint_types: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    joint_names: tuple[str, ...]
    links: tuple[LinkGeometry, ...]
    key_frames: tuple[int, ...] | None
    key_offsets: np.ndarray | None
    source: dict
    moving: tuple[tuple[str, str], ...] = ()
    left_out: tuple[str, ...] = ()


def read_urdf_chain(path, base_link: str, tip_link: str, *, key_links=None,
                    package_dirs=()) -> UrdfChain:
    """Read the serial chain ``base_link`` -> ``tip_link`` of a URDF file.

    Parameters
    ----------
    path : str or Path
        The (expanded) URDF file.
    base_link, tip_link : str
        The chain runs from ``base_link`` (frame 0) to ``tip_link`` (frame n + 1).
    key_links : sequence of 5, optional
        Key points A..E: each a link name (the link's origin) or ``(link name, (x, y, z))``,
        a point in that link's frame (m). Default: where joint axes meet
        (:func:`dualarm.model.arm.default_key_points`, needs n >= 6).
    package_dirs : sequence of paths
        Where ``package://`` mesh references are looked up.

    Raises
    ------
    ValueError
        One line naming the file and the element: a link that does not exist, no serial
        chain between the two links, an unsupported joint type (floating, planar, mimic), a
        missing mesh file or a mesh with no vertices.
    """
    path = Path(path)
    robot = _load_robot(path)
    link_map = {lk.name: lk for lk in robot.links}
    for nm, what in ((base_link, "base_link"), (tip_link, "tip_link")):
        if nm not in link_map:
            raise ValueError(f"{path}: {what} '{nm}' is not a link of the URDF "
                             f"(links: {', '.join(sorted(link_map))})")
    parent_of, children = _tree(robot, path)
    chain = _serial_chain(parent_of, base_link, tip_link, path)
    joints, link_frame = _chain_joints(chain, base_link, tip_link, path)
    _add_fixed_links(link_frame, children)
    loaded: dict[str, tuple] = {}

    def meshes(ln: str) -> tuple:   # each link's meshes read once
        if ln not in loaded:
            loaded[ln] = _collision_meshes(link_map[ln], path, package_dirs)
        return loaded[ln]

    links = tuple(LinkGeometry(name=ln, frame=fr, origin=_ro(T), meshes=meshes(ln))
                  for ln, (fr, T) in link_frame.items())
    moving, left_out, extra = _moving_subtrees(link_frame, children, meshes, path)
    links += extra
    n = len(joints.axes)
    key_frames = key_offsets = None
    if key_links is not None:
        key_frames, key_offsets = _key_links(list(key_links), link_frame, base_link,
                                             tip_link, path)
    elif n < 6:
        raise ValueError(f"{path}: the chain '{base_link}' -> '{tip_link}' has {n} movable "
                         "joints; the default key points need 6 or more: pass `key_links`")
    source = {"kind": "urdf", "urdf": str(path), "base_link": base_link, "tip_link": tip_link,
              "geometry_sha256": _files_sha256(path, list(link_frame),
                                               [m[0] for m in moving], link_map, children,
                                               package_dirs),
              "key_links": None if key_links is None else tuple(
                  e if isinstance(e, str) else (e[0], tuple(float(v) for v in e[1]))
                  for e in key_links),
              "package_dirs": tuple(str(d) for d in package_dirs)}
    return UrdfChain(origins=np.array(joints.origins), axes=np.array(joints.axes),
                     joint_types=tuple(joints.types), lower=tuple(joints.lower),
                     upper=tuple(joints.upper), joint_names=tuple(joints.names), links=links,
                     key_frames=key_frames, key_offsets=key_offsets, source=source,
                     moving=moving, left_out=left_out)


def _load_robot(path: Path):
    yourdfpy = _import("yourdfpy")
    if not path.is_file():
        from dualarm._files import special_kind

        raise ValueError(f"{path}: no such URDF file" if not path.exists() else
                         f"{path}: {special_kind(path)}, not a regular file")
    try:   # a mesh or another file given by mistake: one line, not the parser's noise
        with open(path, "rb") as f:
            data = f.read(64 << 20)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    if not data.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"<") or b"<robot" not in data:
        raise ValueError(f"{path}: not a URDF file (an XML document with a <robot> element)")
    import xml.etree.ElementTree as ET

    try:   # yourdfpy's parser recovers from a cut or damaged file, dropping what it lost
        ET.fromstring(data)
    except ET.ParseError as exc:
        raise ValueError(f"{path}: not well-formed XML ({exc}): a cut or damaged URDF "
                         "would lose links or their collision geometry") from None
    try:
        urdf = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                                  build_collision_scene_graph=False,
                                  load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises many types on bad XML
        raise ValueError(f"{path}: cannot parse URDF: {exc}") from exc
    return urdf.robot


def _tree(robot, path: Path) -> tuple[dict, dict]:
    """(child link -> its joint, parent link -> its joints); a link with two parents is an
    error."""
    parent_of: dict[str, object] = {}
    children: dict[str, list] = {}
    for j in robot.joints:
        if j.child in parent_of:
            raise ValueError(f"{path}: link '{j.child}' is the child of two joints "
                             f"('{parent_of[j.child].name}', '{j.name}'): not a tree")
        parent_of[j.child] = j
        children.setdefault(j.parent, []).append(j)
    return parent_of, children


def _serial_chain(parent_of: dict, base_link: str, tip_link: str, path: Path) -> list:
    """The joints from ``base_link`` down to ``tip_link``, in order."""
    chain = []
    cur = tip_link
    seen = set()
    while cur != base_link:
        if cur in seen or cur not in parent_of:
            raise ValueError(f"{path}: no serial chain from base_link '{base_link}' to "
                             f"tip_link '{tip_link}' ('{tip_link}' does not descend from "
                             f"'{base_link}')")
        seen.add(cur)
        j = parent_of[cur]
        chain.append(j)
        cur = j.parent
    chain.reverse()
    if not chain:
        raise ValueError(f"{path}: base_link and tip_link are the same link '{base_link}'")
    return chain


@dataclass
class _Joints:
    origins: list = field(default_factory=list)
    axes: list = field(default_factory=list)
    types: list = field(default_factory=list)
    lower: list = field(default_factory=list)
    upper: list = field(default_factory=list)
    names: list = field(default_factory=list)


def _chain_joints(chain: list, base_link: str, tip_link: str, path: Path
                  ) -> tuple[_Joints, dict[str, tuple[int, np.ndarray]]]:
    """The movable joints of the chain (fixed joints folded into the next origin) and each
    chain link's (frame index, transform in that frame)."""
    out = _Joints()
    link_frame: dict[str, tuple[int, np.ndarray]] = {base_link: (0, np.eye(4))}
    acc = np.eye(4)
    for j in chain:
        T = _origin(j.origin)
        if j.mimic is not None:
            raise ValueError(f"{path}: joint '{j.name}' is a mimic joint (not supported in "
                             "the arm chain)")
        if j.type == "fixed":
            acc = acc @ T
            link_frame[j.child] = (len(out.axes), acc.copy())
            continue
        if j.type not in ("revolute", "continuous", "prismatic"):
            raise ValueError(f"{path}: joint '{j.name}' has type '{j.type}'; supported: "
                             "revolute, continuous, prismatic, fixed")
        ax = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
        if not np.all(np.isfinite(ax)) or np.linalg.norm(ax) < 1e-12:
            raise ValueError(f"{path}: joint '{j.name}' has a zero or invalid axis {ax}")
        out.origins.append(acc @ T)
        out.axes.append(ax / np.linalg.norm(ax))
        out.types.append("prismatic" if j.type == "prismatic" else "revolute")
        lo, up = -np.inf, np.inf
        if j.type != "continuous":
            # the URDF specification: <limit> is required for revolute and prismatic joints,
            # its lower and upper default to 0 (an unlimited joint is "continuous")
            if j.limit is None:
                raise ValueError(f"{path}: {j.type} joint '{j.name}' has no <limit> (URDF "
                                 "requires one; an unlimited revolute joint is 'continuous')")
            lo = 0.0 if j.limit.lower is None else float(j.limit.lower)
            up = 0.0 if j.limit.upper is None else float(j.limit.upper)
        out.lower.append(lo)
        out.upper.append(up)
        out.names.append(j.name)
        acc = np.eye(4)
        link_frame[j.child] = (len(out.axes), np.eye(4))
    out.origins.append(acc)
    if not out.axes:
        raise ValueError(f"{path}: the chain '{base_link}' -> '{tip_link}' has no movable "
                         "joint")
    return out, link_frame


def _add_fixed_links(link_frame: dict, children: dict) -> None:
    """Add the links fixed to a chain link, off the chain, to ``link_frame``."""
    stack = list(link_frame)
    while stack:
        ln = stack.pop()
        fr, T = link_frame[ln]
        for j in children.get(ln, []):
            if j.type == "fixed" and j.child not in link_frame:
                link_frame[j.child] = (fr, T @ _origin(j.origin))
                stack.append(j.child)


def _files_sha256(path: Path, links: list[str], roots: list[str], link_map: dict,
                  children: dict, package_dirs) -> str:
    """SHA-256 of the URDF's bytes and of every collision mesh file of ``links`` and of
    the subtrees below ``roots`` (the links that move off the chain), in that order: the
    files a fit of the chain depends on."""
    import hashlib

    names = list(links)
    stack = list(reversed(roots))
    while stack:
        ln = stack.pop()
        names.append(ln)
        stack.extend(reversed([j.child for j in children.get(ln, [])]))
    h = hashlib.sha256(path.read_bytes())
    for ln in dict.fromkeys(names):
        for col in link_map[ln].collisions:
            g = col.geometry
            if g.mesh is not None:
                f = _mesh_file(g.mesh.filename, path, package_dirs)
                if f is not None:
                    h.update(g.mesh.filename.encode() + b"\0")
                    h.update(f.read_bytes())
    return h.hexdigest()


def _moving_subtrees(link_frame: dict, children: dict, meshes, path: Path) -> tuple:
    """The subtrees that hang off the chain's links by movable joints (module docstring):
    ``(moving, left_out, links)``: (child link, how it is covered) per covered subtree, the
    subtrees' child links left out (off the base link), their LinkGeometry."""
    trimesh = _import("trimesh")
    moving, left_out, out = [], [], []
    for ln, (fr, T) in list(link_frame.items()):
        for j in children.get(ln, []):
            if j.type == "fixed" or j.child in link_frame:
                continue
            if fr == 0:   # off the base or a link fixed to it: another branch of the robot
                left_out.append(j.child)
                continue
            if j.type in ("floating", "planar"):
                raise ValueError(f"{path}: joint '{j.name}' below the chain is {j.type}: "
                                 "the links below it could be anywhere and cannot be "
                                 "bounded")
            sub = _subtree_meshes(j.child, children, meshes, path)
            if not sub["has_geometry"]:
                continue
            J = _origin(j.origin)
            ax = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), np.float64)
            ax = ax / max(np.linalg.norm(ax), 1e-300)
            lo = hi = None
            if j.limit is not None and j.limit.lower is not None and j.limit.upper is not None:
                lo, hi = float(j.limit.lower), float(j.limit.upper)
            if j.type == "prismatic" and sub["rigid"] and lo is not None \
                    and np.isfinite(lo) and np.isfinite(hi) and lo <= hi:
                pts = np.concatenate([(J[:3, :3] @ (sub["points"] + ax * s).T).T + J[:3, 3]
                                      for s in (lo, hi)])
                hull = trimesh.convex.convex_hull(pts)
                how = f"swept over prismatic '{j.name}' {lo:g}..{hi:g} m (exact)"
            else:
                travel = 0.0
                if j.type == "prismatic":
                    travel = max(abs(lo), abs(hi)) if lo is not None and \
                        np.isfinite(lo) and np.isfinite(hi) else math.inf
                R = sub["reach"] + travel
                if not math.isfinite(R):
                    raise ValueError(f"{path}: joint '{j.name}' off the chain is prismatic "
                                     "without finite limits: its links cannot be bounded")
                c = J[:3, 3]
                corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1)
                                    for z in (-1, 1)], dtype=np.float64)
                hull = trimesh.convex.convex_hull(c + R * corners)
                how = (f"bounded for every position of '{j.name}' and the joints below it "
                       f"(a cube of half-side {R:.3g} m)")
            out.append(LinkGeometry(name=j.child, frame=fr, origin=_ro(T), meshes=(
                (np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int64)),),
                covers=how))
            moving.append((j.child, how))
    return tuple(moving), tuple(left_out), tuple(out)


def _subtree_meshes(root: str, children: dict, meshes, path: Path) -> dict:
    """The collision vertices below ``root`` (in its frame, when only fixed joints are
    below it: ``rigid``), whether any link has geometry, and ``reach``: a bound on the
    distance from ``root``'s origin of any vertex for any values of the joints below."""
    def reach(ln: str) -> float:
        r = 0.0
        for V, _ in meshes(ln):
            if len(V):
                r = max(r, float(np.linalg.norm(V, axis=1).max()))
        for j in children.get(ln, []):
            if j.type in ("floating", "planar"):
                raise ValueError(f"{path}: joint '{j.name}' below the chain is {j.type}: "
                                 "the links below it could be anywhere and cannot be "
                                 "bounded")
            off = float(np.linalg.norm(_origin(j.origin)[:3, 3]))
            travel = 0.0
            if j.type == "prismatic":
                lim = j.limit
                vals = [] if lim is None else [v for v in (lim.lower, lim.upper)
                                               if v is not None]
                travel = max((abs(float(v)) for v in vals), default=math.inf) \
                    if len(vals) == 2 else math.inf
            r = max(r, off + travel + reach(j.child))
        return r

    pts, rigid, has = [], True, False
    stack = [(root, np.eye(4))]
    while stack:
        ln, T = stack.pop()
        for V, _ in meshes(ln):
            if len(V):
                has = True
                pts.append((T[:3, :3] @ V.T).T + T[:3, 3])
        for j in children.get(ln, []):
            if j.type != "fixed":
                rigid = False
            stack.append((j.child, T @ _origin(j.origin)))
    return {"points": np.concatenate(pts) if pts else np.empty((0, 3)), "rigid": rigid,
            "has_geometry": has, "reach": reach(root)}


def _key_links(key_links: list, link_frame: dict, base_link: str, tip_link: str,
               path: Path) -> tuple[tuple[int, ...], np.ndarray]:
    """Frames and offsets (5, 3) m of the key points named by ``key_links``."""
    if len(key_links) != 5:
        raise ValueError(f"Expected `key_links` to have 5 entries (A..E), got "
                         f"{len(key_links)}")
    frames, offsets = [], []
    for k, entry in enumerate(key_links):
        if isinstance(entry, str):
            ln, p = entry, np.zeros(3)
        else:
            try:
                ln, p = entry
                p = np.asarray(p, dtype=np.float64).reshape(3)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"Expected `key_links[{k}]` to be a link name or "
                                 f"(link name, (x, y, z)), got {entry!r}") from exc
            if not np.all(np.isfinite(p)):
                raise ValueError(f"`key_links[{k}]` contains NaN or inf")
        if ln not in link_frame:
            raise ValueError(f"{path}: key_links[{k}] link '{ln}' is not on the chain "
                             f"'{base_link}' -> '{tip_link}' nor fixed to it")
        fr, T = link_frame[ln]
        frames.append(fr)
        offsets.append(T[:3, :3] @ p + T[:3, 3])
    return tuple(frames), np.array(offsets)


def _ro(T: np.ndarray) -> np.ndarray:
    T = np.array(T, dtype=np.float64)
    T.setflags(write=False)
    return T

