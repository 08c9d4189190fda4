"""Serial arms as one chain representation: fixed transforms and joint motions.

An :class:`Arm` is a chain of ``n`` movable joints (revolute or prismatic). In the arm's
base frame (frame 0)::

    frame i + 1 = frame i @ origins[i] @ M(axes[i], q_i + offsets[i])      (i = 0 .. n-1)
    frame n + 1 = frame n @ origins[n] @ tool                              (end effector)

``M(u, x)`` is the rotation by ``x`` rad about the unit axis ``u`` (revolute) or the
translation by ``x`` m along it (prismatic). So joint ``i + 1``'s axis passes through the
origin of frame ``i + 1`` along ``axes[i]`` (in frame ``i + 1`` coordinates, and in the
frame ``frame i @ origins[i]`` too).

Arms are built from a standard DH table (:meth:`Arm.from_dh`), from a URDF
(:meth:`Arm.from_urdf`, see :mod:`dualarm.model.urdf`) or from the chain numbers themselves
(:meth:`Arm.from_chain`). Everything downstream (the compiled kernel, key points, the
simulation) uses the chain only.

DH convention (standard): ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
``theta_i = q_i + theta_offset_i``. As a chain: ``origins[0] = I``, ``origins[i] = Tz(d_i)
Tx(a_i) Rx(alpha_i)`` (1-based DH row i, i = 1..n), every axis z. So chain frame ``k`` is DH
frame ``k - 1`` rotated by joint ``k`` (``frames[k] @ origins[k]`` is DH frame ``k``).

Shape rule: ``q`` is ``(..., n_joints)`` (rad or m); results keep the leading dimensions.

Key points (the paper's A..E), in the arm's base frame: each is a point
``key_offsets[k]`` fixed in chain frame ``key_frames[k]``. For a DH arm they are the
paper's: A = base origin, B = origin of DH frame 2 (shoulder), C = DH frame 4 (elbow),
D = DH frame 6 (wrist), E = DH frame 7 composed with the tool (chain frames 0, 3, 5, 7, 8,
offsets 0). For a URDF arm see :func:`default_key_points` (docs/concepts/model.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dualarm._checks import check_finite_array, check_rigid_transform
from dualarm._tolerances import TOL
from dualarm.model.links import LinkGeometry
from dualarm.model.transforms import dh_fixed, dh_transforms, joint_motions
from dualarm.model.urdf import read_urdf_chain

__all__ = ["KEY_POINTS", "SEGMENTS", "Arm", "LinkGeometry", "default_key_points",
           "dh_transforms"]

#: Names of the key points, in the order of ``Arm.key_points``.
KEY_POINTS: tuple[str, ...] = ("A", "B", "C", "D", "E")
#: Names of the key segments, indexed 0..3.
SEGMENTS: tuple[str, ...] = ("AB", "BC", "CD", "DE")
#: DH frame index of each key point A..E of a DH arm (E additionally composed with the
#: tool). In chain frames these are ``Arm.key_frames`` = (0, 3, 5, 7, 8).
KEY_FRAMES: tuple[int, ...] = (0, 2, 4, 6, 7)
#: Chain frames of the key points of a DH arm (offsets zero).
_DH_KEY_FRAMES: tuple[int, ...] = (0, 3, 5, 7, 8)
JOINT_TYPES: tuple[str, ...] = ("revolute", "prismatic")


def _closest_between_lines(p1, u1, p2, u2) -> np.ndarray:
    """Midpoint of the common perpendicular of lines p1 + s u1 and p2 + t u2 (unit u).

    For (nearly) parallel lines the midpoint of p1 and p2's projections onto each other's
    line, which for parallel lines is the midpoint of p1 and p2 shifted onto the mid-line.
    """
    w = p1 - p2
    b = float(u1 @ u2)
    denom = 1.0 - b * b
    if denom <= TOL.parallel_sin_sq:
        c1 = p2 + float((p1 - p2) @ u2) * u2  # p1 projected onto line 2
        c2 = p1 + float((p2 - p1) @ u1) * u1  # p2 projected onto line 1
        return 0.5 * (c1 + c2)
    d = float(u1 @ w)
    e = float(u2 @ w)
    s = (b * e - d) / denom
    t = (e - b * d) / denom
    return 0.5 * ((p1 + s * u1) + (p2 + t * u2))


def default_key_points(origins: np.ndarray, axes: np.ndarray
                       ) -> tuple[tuple[int, ...], np.ndarray]:
    """The default key points of a chain (``n >= 6`` movable joints).

    A = the point of joint 1's axis nearest the origin of frame 0 (fixed in frame 0);
    B, C, D = where the axes of joints (1, 2), (3, 4), (5, 6) meet, or the midpoint of their
    common perpendicular when they do not (fixed in frames 1, 3, 5); for parallel axes the
    midpoint of the two joint origins' projections onto each other's axis; E = the end
    effector (frame n + 1, the tip with the tool).

    Returns (key_frames (5,), key_offsets (5, 3) m).
    """
    n = axes.shape[0]
    if n < 6:
        raise ValueError(f"the default key points need at least 6 movable joints, the chain "
                         f"has {n}; pass `key_links`")
    offs = np.zeros((5, 3))
    p = origins[0][:3, 3]
    u = origins[0][:3, :3] @ axes[0]
    offs[0] = p - float(p @ u) * u
    for k, j in enumerate((1, 3, 5)):  # joint j (1-based) and j + 1, in frame j
        p2 = origins[j][:3, 3]
        u2 = origins[j][:3, :3] @ axes[j]
        offs[k + 1] = _closest_between_lines(np.zeros(3), axes[j - 1], p2, u2)
    return (0, 1, 3, 5, n + 1), offs


def _ro(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm: the chain, joint limits, tool, key points and (URDF) link geometry.

    Build one with :meth:`Arm.from_dh`, :meth:`Arm.from_urdf`, :meth:`Arm.from_chain` or
    :meth:`Arm.from_dict`. All arrays are read-only; units SI.

    Attributes
    ----------
    n_joints : int
        Movable joints n.
    joint_names, joint_types : tuple of str, (n,)
        ``"revolute"`` or ``"prismatic"``.
    lower, upper : ndarray, shape (n,), rad or m
        Joint limits (``-inf`` / ``inf`` where unlimited).
    origins : ndarray, shape (n + 1, 4, 4)
    axes : ndarray, shape (n, 3), unit vectors
    offsets : ndarray, shape (n,), rad or m
    tool : ndarray, shape (4, 4)
        Tip -> end effector.
    key_frames : tuple of int, (5,)
    key_offsets : ndarray, shape (5, 3), m
    links : tuple of LinkGeometry
        URDF arms only (``()`` for a DH or chain arm).
    name : str
        Used in error messages.
    """

    joint_names: tuple
    joint_types: tuple
    lower: np.ndarray
    upper: np.ndarray
    origins: np.ndarray = field(repr=False)
    axes: np.ndarray = field(repr=False)
    offsets: np.ndarray = field(repr=False)
    tool: np.ndarray = field(repr=False)
    key_frames: tuple
    key_offsets: np.ndarray = field(repr=False)
    links: tuple = field(default=(), repr=False)
    name: str = "arm"
    source: dict = field(default=None, repr=False)  # how it was built (for to_dict)

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_chain(cls, *, origins, axes, joint_types=None, offsets=None, lower=None,
                   upper=None, tool=None, key_frames=None, key_offsets=None,
                   joint_names=None, links=(), name: str = "arm", _source=None) -> Arm:
        """Build an arm from the chain numbers (see the module docstring).

        Parameters
        ----------
        origins : array_like, shape (n + 1, 4, 4)
            Rigid transforms.
        axes : array_like, shape (n, 3)
            Joint axes (normalised here; zero vectors rejected).
        joint_types : sequence of "revolute" / "prismatic", (n,), optional (all revolute)
        offsets, lower, upper : array_like, shape (n,), optional
            Defaults 0, -inf, inf. ``lower <= upper``.
        tool : array_like, shape (4, 4), optional
        key_frames, key_offsets : (5,) ints in 0..n+1 and (5, 3) m, optional
            Default :func:`default_key_points`.
        joint_names : sequence of str, optional (``joint_1``..)
        links : sequence of LinkGeometry
        """
        Os = check_finite_array(origins, "origins", ndim=3)
        if Os.shape[1:] != (4, 4) or Os.shape[0] < 2:
            raise ValueError(f"Expected `origins` to have shape (n + 1, 4, 4) with n >= 1, "
                             f"got {Os.shape}")
        for i in range(Os.shape[0]):
            check_rigid_transform(Os[i], f"origins[{i}]")
        n = Os.shape[0] - 1
        ax = check_finite_array(axes, "axes", ndim=2)
        if ax.shape != (n, 3):
            raise ValueError(f"Expected `axes` to have shape ({n}, 3), got {ax.shape}")
        norm = np.linalg.norm(ax, axis=1)
        if np.any(norm < 1e-12):
            j = int(np.argmax(norm < 1e-12)) + 1
            raise ValueError(f"joint {j} has a zero axis")
        ax = ax / norm[:, None]
        types = ("revolute",) * n if joint_types is None else tuple(joint_types)
        if len(types) != n or any(t not in JOINT_TYPES for t in types):
            raise ValueError(f"Expected `joint_types` to be {n} of {JOINT_TYPES}, got {types}")
        names = tuple(f"joint_{i + 1}" for i in range(n)) if joint_names is None \
            else tuple(str(s) for s in joint_names)
        if len(names) != n:
            raise ValueError(f"Expected {n} joint names, got {len(names)}")

        def vec(x, nm, default):
            if x is None:
                return np.full(n, default, dtype=np.float64)
            try:
                arr = np.asarray(x, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"Expected `{nm}` to be numeric, got "
                                 f"{type(x).__name__}") from exc
            if arr.shape != (n,):
                raise ValueError(f"Expected `{nm}` to have shape ({n},), got {arr.shape}")
            if nm in ("lower", "upper"):
                if np.any(np.isnan(arr)):
                    raise ValueError(f"`{nm}` contains NaN")
                return arr.copy()
            return check_finite_array(arr, nm).copy()

        off = vec(offsets, "offsets", 0.0)
        lo = vec(lower, "lower", -np.inf)
        up = vec(upper, "upper", np.inf)
        if np.any(lo > up):
            j = int(np.argmax(lo > up)) + 1
            raise ValueError(f"Expected `lower` <= `upper`, joint {j} has {lo[j-1]} > {up[j-1]}")
        T = np.eye(4) if tool is None else check_rigid_transform(tool, "tool").copy()
        if key_frames is None:
            kf, ko = default_key_points(Os, ax)
        else:
            kf = tuple(int(k) for k in key_frames)
            if len(kf) != 5 or any(not (0 <= k <= n + 1) for k in kf):
                raise ValueError(f"Expected `key_frames` to be 5 frame indices in 0..{n + 1}, "
                                 f"got {kf}")
            ko = np.zeros((5, 3)) if key_offsets is None else check_finite_array(
                key_offsets, "key_offsets", last=(5, 3), ndim=2)
        return cls(joint_names=names, joint_types=types, lower=_ro(lo), upper=_ro(up),
                   origins=_ro(Os), axes=_ro(ax), offsets=_ro(off), tool=_ro(T),
                   key_frames=kf, key_offsets=_ro(ko), links=tuple(links), name=name,
                   source=_source)

    @classmethod
    def from_dh(cls, *, d, a, alpha, theta_offset=None, lower=None, upper=None, tool=None,
                name: str = "arm") -> Arm:
        """Build an arm from a standard DH table.

        Parameters
        ----------
        d, a : array_like, shape (n,), m
        alpha : array_like, shape (n,), rad
        theta_offset : array_like, shape (n,), rad, optional
            Added to each joint angle (default zeros).
        lower, upper : array_like, shape (n,), rad, optional
            Joint limits (default unlimited). ``lower <= upper`` is required.
        tool : array_like, shape (4, 4), optional
            Rigid transform from the last frame to the end effector (default identity).
        name : str
            Name used in error messages (e.g. ``"left"``).

        Notes
        -----
        Key points need DH frames 2, 4, 6 and 7, so ``n`` must be 7.
        """
        d = check_finite_array(d, "d", ndim=1)
        n = d.shape[0]
        if n != 7:
            raise ValueError(f"Expected `d` to have shape (7,) (a 7-DOF arm), got {d.shape}")

        def vec(x, nm):
            if x is None:
                return np.zeros(n)
            arr = check_finite_array(x, nm)
            if arr.shape != (n,):
                raise ValueError(f"Expected `{nm}` to have shape ({n},), got {arr.shape}")
            return arr.copy()

        a_ = vec(a, "a")
        alpha_ = vec(alpha, "alpha")
        off = vec(theta_offset, "theta_offset")
        origins = np.empty((n + 1, 4, 4))
        origins[0] = np.eye(4)
        for i in range(n):
            origins[i + 1] = dh_fixed(d[i], a_[i], alpha_[i])
        dh = {"d": _ro(d), "a": _ro(a_), "alpha": _ro(alpha_), "theta_offset": _ro(off)}
        return cls.from_chain(origins=origins, axes=np.tile([0.0, 0.0, 1.0], (n, 1)),
                              offsets=off, lower=lower, upper=upper, tool=tool,
                              key_frames=_DH_KEY_FRAMES, key_offsets=np.zeros((5, 3)),
                              name=name, _source={"kind": "dh", **dh})

    @classmethod
    def from_urdf(cls, path, base_link: str, tip_link: str, *, key_links=None, tool=None,
                  package_dirs=(), name: str = "arm") -> Arm:
        """Build an arm from the serial chain ``base_link`` -> ``tip_link`` of a URDF.

        Frame 0 is the base link's frame, frame i (1..n) the child link of the i-th movable
        joint, frame n + 1 the tip link composed with ``tool`` ((4, 4), default identity).
        ``key_links`` and ``package_dirs``: see :func:`dualarm.model.urdf.read_urdf_chain`
        (needs ``pip install "dualarm[urdf]"``); its errors are one-line ``ValueError``
        messages naming the file and the element.
        """
        c = read_urdf_chain(path, base_link, tip_link, key_links=key_links,
                            package_dirs=package_dirs)
        return cls.from_chain(origins=c.origins, axes=c.axes, joint_types=c.joint_types,
                              lower=c.lower, upper=c.upper, tool=tool,
                              key_frames=c.key_frames, key_offsets=c.key_offsets,
                              joint_names=c.joint_names, links=c.links, name=name,
                              _source=c.source)

    @classmethod
    def from_dict(cls, data: dict, *, name: str | None = None) -> Arm:
        """Inverse of :meth:`to_dict`: a DH table (``d``, ``a``, ``alpha`` ...), a URDF
        reference (``urdf``, ``base_link``, ``tip_link`` ...) or a chain (``origins``,
        ``axes`` ...). Angles in rad, lengths in m."""
        if not isinstance(data, dict):
            raise ValueError(f"Expected an arm description (a table), got {type(data).__name__}")
        nm = name if name is not None else str(data.get("name", "arm"))
        kinds = [k for k in ("urdf", "d", "origins") if k in data]
        if len(kinds) != 1:
            raise ValueError("an arm description needs exactly one of `urdf` (a URDF file), "
                             "`d` (a DH table) or `origins` (a chain)")
        known = {"urdf": {"urdf", "base_link", "tip_link", "key_links", "tool",
                          "package_dirs", "name"},
                 "d": {"d", "a", "alpha", "theta_offset", "lower", "upper", "tool", "name"},
                 "origins": {"origins", "axes", "joint_types", "offsets", "lower", "upper",
                             "tool", "key_frames", "key_offsets", "joint_names", "name"}}
        unknown = sorted(set(data) - known[kinds[0]])
        if unknown:
            raise ValueError(f"unknown key(s) in the arm description: {', '.join(unknown)}")
        if kinds[0] == "urdf":
            for key in ("base_link", "tip_link"):
                if key not in data:
                    raise ValueError(f"a URDF arm description needs `{key}`")
            key_links = data.get("key_links")
            if key_links is not None:
                key_links = [k if isinstance(k, str) else (k[0], tuple(k[1]))
                             for k in key_links]
            return cls.from_urdf(data["urdf"], data["base_link"], data["tip_link"],
                                 key_links=key_links, tool=data.get("tool"),
                                 package_dirs=tuple(data.get("package_dirs", ())), name=nm)
        if kinds[0] == "d":
            return cls.from_dh(d=data["d"], a=data.get("a"), alpha=data.get("alpha"),
                               theta_offset=data.get("theta_offset"), lower=data.get("lower"),
                               upper=data.get("upper"), tool=data.get("tool"), name=nm)
        kw = {k: data[k] for k in known["origins"] if k in data and k != "name"}
        return cls.from_chain(**kw, name=nm)

    # -- description ---------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        """Number of movable joints n."""
        return int(self.axes.shape[0])

    @property
    def kind(self) -> str:
        """``"dh"``, ``"urdf"`` or ``"chain"``: how the arm was described."""
        return self.source["kind"] if self.source else "chain"

    def _dh(self, key: str) -> np.ndarray:
        if self.kind != "dh":
            raise AttributeError(f"the {self.name} arm is a {self.kind} arm: it has no DH "
                                 f"`{key}`")
        return self.source[key]

    d = property(lambda self: self._dh("d"), doc="DH d (n,), m (DH arms only).")
    a = property(lambda self: self._dh("a"), doc="DH a (n,), m (DH arms only).")
    alpha = property(lambda self: self._dh("alpha"), doc="DH alpha (n,), rad (DH arms only).")
    theta_offset = property(lambda self: self._dh("theta_offset"),
                            doc="DH theta offsets (n,), rad (DH arms only).")

    @property
    def prismatic(self) -> np.ndarray:
        """(n,) bool: which joints are prismatic."""
        return np.array([t == "prismatic" for t in self.joint_types], dtype=bool)

    # -- kinematics ----------------------------------------------------------------------
    def check_q(self, q, *, check_limits: bool = True, name: str | None = None) -> np.ndarray:
        """Validate joint values ``q`` (shape (..., n), rad or m) and return them as float64.

        Raises ValueError on a wrong shape, NaN/inf, or (with ``check_limits``) a value
        outside ``[lower - tol, upper + tol]`` with ``tol = TOL.joint_limit``, naming the arm
        and the joint.
        """
        label = name or f"q_{self.name}"
        q = check_finite_array(q, label, last=(self.n_joints,))
        if check_limits:
            bad = (q < self.lower - TOL.joint_limit) | (q > self.upper + TOL.joint_limit)
            if np.any(bad):
                idx = np.argwhere(bad)[0]
                j = int(idx[-1])
                val = float(q[tuple(idx)])
                unit = "m" if self.joint_types[j] == "prismatic" else "rad"
                raise ValueError(
                    f"{self.name} arm joint {j + 1} = {val:.6g} {unit} is outside its limits "
                    f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}] {unit} "
                    f"(pass check_limits=False to skip this check)")
        return q

    def frames(self, q, *, check_limits: bool = True) -> np.ndarray:
        """Forward kinematics (NumPy reference): every chain frame in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., n), rad or m

        Returns
        -------
        ndarray, shape (..., n + 2, 4, 4)
            0 = base, 1..n after each movable joint, n + 1 = tip @ tool (end effector).
        """
        q = self.check_q(q, check_limits=check_limits)
        n = self.n_joints
        M = joint_motions(self.axes, self.prismatic, q + self.offsets)
        out = np.empty((*q.shape[:-1], n + 2, 4, 4))
        out[..., 0, :, :] = np.eye(4)
        for i in range(n):
            out[..., i + 1, :, :] = (out[..., i, :, :] @ self.origins[i]) @ M[..., i, :, :]
        out[..., n + 1, :, :] = (out[..., n, :, :] @ self.origins[n]) @ self.tool
        return out

    def end_effector(self, q, *, check_limits: bool = True) -> np.ndarray:
        """End-effector pose (tip composed with the tool) in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., n), rad (m for prismatic joints)

        Returns
        -------
        ndarray, shape (..., 4, 4): homogeneous transforms, translation in m
        """
        return self.frames(q, check_limits=check_limits)[..., -1, :, :]

    def key_points(self, q, *, check_limits: bool = True) -> np.ndarray:
        """Key points A, B, C, D, E in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., n), rad or m

        Returns
        -------
        ndarray, shape (..., 5, 3), m
        """
        F = self.frames(q, check_limits=check_limits)[..., list(self.key_frames), :, :]
        return (F[..., :3, :3] @ self.key_offsets[..., None])[..., 0] + F[..., :3, 3]

    @property
    def has_meshes(self) -> bool:
        """True when a link of :attr:`links` has collision geometry (a URDF arm whose file
        has ``<collision>`` elements); a DH arm, or a URDF without them, has none."""
        return any(len(lk.meshes) for lk in self.links)

    def link_poses(self, q, *, check_limits: bool = True) -> np.ndarray:
        """Pose of every link of :attr:`links` in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., n), rad (m for prismatic joints)

        Returns
        -------
        ndarray, shape (..., len(links), 4, 4): homogeneous transforms, translation in m
        """
        F = self.frames(q, check_limits=check_limits)
        idx = [lk.frame for lk in self.links]
        org = np.array([lk.origin for lk in self.links]).reshape(-1, 4, 4)
        return F[..., idx, :, :] @ org

    def geometry_sha256(self) -> str | None:
        """SHA-256 (hex) of the files a URDF arm was read from — the URDF and every
        collision mesh file of its links, their bytes — or None for another arm. A config
        file written from a URDF arm records it, so a URDF or a mesh edited after a fit is
        found when the file is read (:func:`dualarm.config.load_config`)."""
        return (self.source or {}).get("geometry_sha256") if self.kind == "urdf" else None

    def to_dict(self) -> dict:
        """Plain description (lists, SI units) for config files; :meth:`from_dict` reads it.

        DH arms: ``name, d, a, alpha, theta_offset, lower, upper, tool``. URDF arms:
        ``name, urdf, base_link, tip_link, key_links, package_dirs, tool`` (the file is
        re-read). Other arms: the chain (``origins, axes, joint_types, ...``). Infinite
        limits are written as ``inf`` floats.
        """
        def lst(x):
            return [float(v) for v in x]

        def mat(T):
            return [lst(row) for row in T]

        if self.kind == "dh":
            s = self.source
            return {"name": self.name, "d": lst(s["d"]), "a": lst(s["a"]),
                    "alpha": lst(s["alpha"]), "theta_offset": lst(s["theta_offset"]),
                    "lower": lst(self.lower), "upper": lst(self.upper),
                    "tool": mat(self.tool)}
        if self.kind == "urdf":
            s = self.source
            out = {"name": self.name, "urdf": s["urdf"], "base_link": s["base_link"],
                   "tip_link": s["tip_link"], "package_dirs": list(s["package_dirs"]),
                   "tool": mat(self.tool)}
            if s["key_links"] is not None:
                out["key_links"] = [k if isinstance(k, str) else [k[0], lst(k[1])]
                                    for k in s["key_links"]]
            return out
        return {"name": self.name, "origins": [mat(T) for T in self.origins],
                "axes": mat(self.axes), "joint_types": list(self.joint_types),
                "offsets": lst(self.offsets), "lower": lst(self.lower),
                "upper": lst(self.upper), "tool": mat(self.tool),
                "key_frames": list(self.key_frames), "key_offsets": mat(self.key_offsets),
                "joint_names": list(self.joint_names)}
