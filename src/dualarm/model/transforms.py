"""Rigid transforms: the one module of rotations and translations of dualarm.

Homogeneous transforms are (4, 4) float64 arrays; rotations (3, 3); angles in rad, lengths
in m. Batched functions broadcast over leading dimensions.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["apply_transform", "dh_fixed", "dh_transforms", "invert_transform",
           "joint_motions", "rot_y", "rot_z", "rotations_about", "trans", "z_to"]


def rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation about z, shape (4, 4)."""
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def rot_y(angle: float) -> np.ndarray:
    """Homogeneous rotation about y, shape (4, 4)."""
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def trans(x: float, y: float, z: float) -> np.ndarray:
    """Homogeneous translation, shape (4, 4), m."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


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


def dh_fixed(d: float, a: float, alpha: float) -> np.ndarray:
    """``Tz(d) Tx(a) Rx(alpha)``, shape (4, 4)."""
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a], [0.0, c, -s, 0.0], [0.0, s, c, d],
                     [0.0, 0.0, 0.0, 1.0]])


def joint_motions(axes: np.ndarray, prismatic: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``M(axes[i], x[..., i])`` for every joint, shape (..., n, 4, 4).

    axes : (n, 3) unit vectors; prismatic : (n,) bool; x : (..., n) rad or m.
    """
    x = np.asarray(x, dtype=np.float64)
    n = axes.shape[0]
    out = np.zeros((*x.shape, 4, 4))
    out[..., 3, 3] = 1.0
    c = np.where(prismatic, 1.0, np.cos(x))
    s = np.where(prismatic, 0.0, np.sin(x))
    ux, uy, uz = axes[:, 0], axes[:, 1], axes[:, 2]
    v = 1.0 - c
    # Rodrigues: R = c I + s [u]x + (1 - c) u u^T (exact identity for prismatic joints)
    out[..., 0, 0] = c + v * ux * ux
    out[..., 0, 1] = v * ux * uy - s * uz
    out[..., 0, 2] = v * ux * uz + s * uy
    out[..., 1, 0] = v * uy * ux + s * uz
    out[..., 1, 1] = c + v * uy * uy
    out[..., 1, 2] = v * uy * uz - s * ux
    out[..., 2, 0] = v * uz * ux - s * uy
    out[..., 2, 1] = v * uz * uy + s * ux
    out[..., 2, 2] = c + v * uz * uz
    t = np.where(prismatic, x, 0.0)
    out[..., :3, 3] = t[..., None] * axes.reshape((1,) * (x.ndim - 1) + (n, 3))
    return out


def rotations_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about the unit ``axis`` by ``angle`` (m,), shape (m, 3, 3)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    R = np.empty((*np.shape(angle), 3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R


def apply_transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``T`` (4, 4) applied to points ``p`` (..., 3), same shape."""
    return p @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """The inverse of a rigid transform ``T`` (4, 4)."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def z_to(u: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) taking z to the unit vector u (the identity, exactly, for u = z)."""
    u = np.asarray(u, dtype=np.float64)
    u = u / np.linalg.norm(u)
    if u[0] == 0.0 and u[1] == 0.0:
        return np.eye(3) if u[2] > 0 else np.diag([1.0, -1.0, -1.0])
    v = np.array([-u[1], u[0], 0.0])  # z x u
    c = u[2]
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + (K @ K) * (1.0 / (1.0 + c))
