"""A link of an arm: its collision geometry (:class:`LinkGeometry`) and its covering in the
per-link model (:class:`LinkCapsule`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LinkCapsule", "LinkGeometry"]


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """One link of a URDF arm and its collision geometry.

    Attributes
    ----------
    name : str
    frame : int
        Index into :meth:`Arm.frames` of the chain frame the link is rigid in.
    origin : ndarray, shape (4, 4)
        The link frame in that chain frame.
    meshes : tuple of (vertices (V, 3) float64 m, faces (F, 3) int64)
        Collision geometry in the LINK frame (URDF collision origin and scale applied,
        primitives triangulated).
    covers : str
        "" for a link rigid in its chain frame; for the links that move off the chain (a
        gripper's fingers: :mod:`dualarm.model.urdf`), how this one mesh contains them at
        every position of their joints (its frame is then the parent chain link's).
    """

    name: str
    frame: int
    origin: np.ndarray = field(repr=False)
    meshes: tuple = field(default=(), repr=False)
    covers: str = ""


@dataclass(frozen=True, eq=False)
class LinkCapsule:
    """One link of the per-link model: a capsule fixed in the link's chain frame, and
    optionally a convex polytope, both containing the link's collision meshes.

    Attributes
    ----------
    link : str
        The link's name.
    frame : int
        The chain frame (index into :meth:`Arm.frames`) the link is rigid in; ``start``,
        ``end`` and ``hull`` are in that frame.
    start, end : ndarray, shape (3,), m
        The capsule's segment (equal: a sphere).
    radius : float, m
        The capsule's radius: every vertex of the link's convex hull is within it of the
        segment (plus the fit's epsilon).
    hull : ndarray, shape (V, 3), m, or None
        Vertices of a convex polytope that contains the link's convex hull (up to
        ``hull_slack``), or None when the link is checked by its capsule only.
    hull_slack : float, m
        How far the link's hull may reach outside the polytope (containment check plus
        the fit's epsilon); subtracted from every distance to it.
    segment : int
        The key segment (0 = AB .. 3 = DE) the link belongs to, for names in the paper's
        terms.
    """

    link: str
    frame: int
    start: np.ndarray = field(repr=False)
    end: np.ndarray = field(repr=False)
    radius: float = 0.0
    hull: np.ndarray | None = field(default=None, repr=False)
    hull_slack: float = 0.0
    segment: int = 0

    def __post_init__(self) -> None:
        """Every field checked (ValueError, one line naming the link): a NaN or negative
        radius or slack, or a non-finite segment, would drop the link out of dc or read it
        farther away than it is."""
        who = f"link {self.link!r}"
        if not isinstance(self.link, str) or not self.link:
            raise ValueError(f"Expected `link` to be a non-empty string, got {self.link!r}")
        for key, lo, hi in (("frame", 0, 1 << 20), ("segment", 0, 3)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{who}: `{key}` must be an integer in {lo}..{hi}, got {v!r}")
        for key in ("start", "end"):
            try:
                arr = np.array(getattr(self, key), dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{who}: `{key}` must be 3 numbers (m)") from None
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{who}: `{key}` must be 3 finite numbers (m), got "
                                 f"{arr.tolist()}")
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)
        for key in ("radius", "hull_slack"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{who}: `{key}` must be a finite number >= 0 (m), got {v!r}")
            object.__setattr__(self, key, float(v))
        if self.hull is not None:
            try:
                hull = np.array(self.hull, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{who}: `hull` must be numbers (m)") from None
            if hull.ndim != 2 or hull.shape[1] != 3 or len(hull) < 1 or \
                    not np.all(np.isfinite(hull)):
                raise ValueError(f"{who}: `hull` must be (V, 3) finite numbers (m), V >= 1, "
                                 f"got shape {hull.shape}")
            hull.setflags(write=False)
            object.__setattr__(self, "hull", hull)

    def to_dict(self) -> dict:
        """Plain description (lists, SI units); :meth:`from_dict` reads it."""
        out = {"link": self.link, "frame": int(self.frame),
               "start": [float(v) for v in self.start], "end": [float(v) for v in self.end],
               "radius": float(self.radius), "segment": int(self.segment)}
        if self.hull is not None:
            out["hull_slack"] = float(self.hull_slack)
            out["hull"] = [[float(v) for v in row] for row in self.hull]
        return out

    @classmethod
    def from_dict(cls, data: dict, *, where: str = "link") -> LinkCapsule:
        """Inverse of :meth:`to_dict`; ValueError (one line, naming ``where``) on bad
        input."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a table, got {type(data).__name__}")
        known = {"link", "frame", "start", "end", "radius", "segment", "hull", "hull_slack"}
        extra = sorted(set(data) - known)
        if extra:
            raise ValueError(f"{where}: unknown key(s) {', '.join(extra)}")
        for key in ("link", "frame", "start", "end", "radius"):
            if key not in data:
                raise ValueError(f"{where}: missing `{key}`")
        name = data["link"]
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: `link` must be a non-empty string, got {name!r}")

        def integer(key, lo, hi, default=None):
            v = data.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{where}: `{key}` must be an integer in {lo}..{hi}, got {v!r}")
            return int(v)

        def vector(key, shape):
            try:
                arr = np.array(data[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: `{key}` must be numbers (m)") from None
            if arr.ndim != len(shape) or (shape[-1] and arr.shape[-1] != shape[-1]) or (
                    len(shape) == 1 and arr.shape != shape):
                want = "(V, 3)" if len(shape) == 2 else str(shape)
                raise ValueError(f"{where}: `{key}` must have shape {want}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{where}: `{key}` has NaN or inf")
            arr.setflags(write=False)
            return arr

        def number(key, default=None):
            v = data.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    np.isfinite(v) and v >= 0):
                raise ValueError(f"{where}: `{key}` must be a finite number >= 0 (m), got {v!r}")
            return float(v)

        hull = None
        if "hull" in data:
            hull = vector("hull", (0, 3))
            if len(hull) < 1:
                raise ValueError(f"{where}: `hull` needs at least one vertex")
        return cls(link=name, frame=integer("frame", 0, 1 << 20),
                   start=vector("start", (3,)), end=vector("end", (3,)),
                   radius=number("radius"), hull=hull,
                   hull_slack=number("hull_slack", 0.0) if hull is not None else 0.0,
                   segment=integer("segment", 0, 3, 0))
