"""Serial arms from a standard DH table: batched forward kinematics and key points.

Convention (standard DH): ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
``theta_i = q_i + theta_offset_i``. Frame 0 is the arm's own base frame (the paper's O_L0).

Shape rule: ``q`` is ``(..., n_joints)`` in rad; results keep the leading dimensions.

Key points of the seed paper (section 3), in the arm's base frame:
A = base origin, B = origin of frame 2 (shoulder), C = frame 4 (elbow), D = frame 6
(wrist), E = frame 7 composed with the tool transform (end effector).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dualarm._checks import check_finite_array, check_rigid_transform
from dualarm._tolerances import TOL

__all__ = ["KEY_POINTS", "SEGMENTS", "Arm", "dh_transforms"]

#: Names of the key points, in the order of ``Arm.key_points``.
KEY_POINTS: tuple[str, ...] = ("A", "B", "C", "D", "E")
#: Names of the key segments, indexed 0..3.
SEGMENTS: tuple[str, ...] = ("AB", "BC", "CD", "DE")
#: Frame index of each key point A..E (E additionally composed with the tool).
KEY_FRAMES: tuple[int, ...] = (0, 2, 4, 6, 7)


def dh_transforms(theta, d, a, alpha) -> np.ndarray:
    """Standard DH link transforms ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``.

    Parameters
    ----------
    theta : array_like, shape (..., n), rad
    d, a : array_like, shape (n,), m
    alpha : array_like, shape (n,), rad

    Returns
    -------
    ndarray, shape (..., n, 4, 4)
    """
    theta = np.asarray(theta, dtype=np.float64)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    T = np.zeros((*theta.shape, 4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm: DH table, joint limits and tool transform.

    Build one with :meth:`Arm.from_dh`. All arrays are read-only.

    Attributes
    ----------
    d, a : ndarray, shape (n,), m
    alpha, theta_offset : ndarray, shape (n,), rad
    lower, upper : ndarray, shape (n,), rad
        Joint limits (``-inf`` / ``inf`` where unlimited).
    tool : ndarray, shape (4, 4)
        Transform from the last DH frame to the end effector.
    name : str
        Used in error messages.
    """

    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    theta_offset: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    tool: np.ndarray = field(repr=False)
    name: str = "arm"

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

        Key points need frames 2, 4, 6 and 7, so ``n`` must be 7.
        """
        d = check_finite_array(d, "d", ndim=1)
        n = d.shape[0]
        if n != 7:
            raise ValueError(f"Expected `d` to have shape (7,) (a 7-DOF arm), got {d.shape}")

        def vec(x, nm, default):
            if x is None:
                return np.full(n, default, dtype=np.float64)
            arr = np.asarray(x, dtype=np.float64)
            if arr.shape != (n,):
                raise ValueError(f"Expected `{nm}` to have shape ({n},), got {arr.shape}")
            if nm in ("lower", "upper"):
                if np.any(np.isnan(arr)):
                    raise ValueError(f"`{nm}` contains NaN")
                return arr.copy()
            return check_finite_array(arr, nm).copy()

        a_ = vec(a, "a", 0.0)
        alpha_ = vec(alpha, "alpha", 0.0)
        off = vec(theta_offset, "theta_offset", 0.0)
        lo = vec(lower, "lower", -np.inf)
        up = vec(upper, "upper", np.inf)
        if np.any(lo > up):
            j = int(np.argmax(lo > up)) + 1
            raise ValueError(f"Expected `lower` <= `upper`, joint {j} has {lo[j-1]} > {up[j-1]}")
        T = np.eye(4) if tool is None else check_rigid_transform(tool, "tool").copy()
        arrays = [d.copy(), a_, alpha_, off, lo, up, T]
        for arr in arrays:
            arr.setflags(write=False)
        return cls(*arrays, name=name)

    @property
    def n_joints(self) -> int:
        """Number of joints (7)."""
        return int(self.d.shape[0])

    def check_q(self, q, *, check_limits: bool = True, name: str | None = None) -> np.ndarray:
        """Validate joint angles ``q`` (shape (..., n), rad) and return them as float64.

        Raises ValueError on a wrong shape, NaN/inf, or (with ``check_limits``) an angle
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
                raise ValueError(
                    f"{self.name} arm joint {j + 1} = {val:.6g} rad is outside its limits "
                    f"[{self.lower[j]:.6g}, {self.upper[j]:.6g}] rad "
                    f"(pass check_limits=False to skip this check)")
        return q

    def frames(self, q, *, check_limits: bool = True) -> np.ndarray:
        """Forward kinematics: all DH frames in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., n), rad

        Returns
        -------
        ndarray, shape (..., n + 1, 4, 4)
            Frame 0 (identity) to frame n; the tool is not applied.
        """
        q = self.check_q(q, check_limits=check_limits)
        A = dh_transforms(q + self.theta_offset, self.d, self.a, self.alpha)
        out = np.empty((*q.shape[:-1], self.n_joints + 1, 4, 4))
        out[..., 0, :, :] = np.eye(4)
        for i in range(self.n_joints):
            out[..., i + 1, :, :] = out[..., i, :, :] @ A[..., i, :, :]
        return out

    def end_effector(self, q, *, check_limits: bool = True) -> np.ndarray:
        """End-effector pose (frame n composed with the tool), shape (..., 4, 4)."""
        return self.frames(q, check_limits=check_limits)[..., -1, :, :] @ self.tool

    def key_points(self, q, *, check_limits: bool = True) -> np.ndarray:
        """Key points A, B, C, D, E in the arm's base frame.

        Parameters
        ----------
        q : array_like, shape (..., 7), rad

        Returns
        -------
        ndarray, shape (..., 5, 3), m
        """
        F = self.frames(q, check_limits=check_limits)
        pts = F[..., list(KEY_FRAMES[:-1]), :, :][..., :3, 3]
        e = (F[..., -1, :, :] @ self.tool)[..., None, :3, 3]
        return np.concatenate([pts, e], axis=-2)

    def to_dict(self) -> dict:
        """Plain description (lists, SI units) for config files."""
        def lst(x):
            return [float(v) for v in x]
        return {"name": self.name, "d": lst(self.d), "a": lst(self.a), "alpha": lst(self.alpha),
                "theta_offset": lst(self.theta_offset), "lower": lst(self.lower),
                "upper": lst(self.upper), "tool": [lst(row) for row in self.tool]}
