"""The seed paper's robots and mounting (see docs/model.md for every choice and why).

- :func:`iiwa7` is the KUKA LBR iiwa 7 R800 of the seed's Table 1.
- :func:`paper_base_transforms` is eqs. (1)-(2) composed with the mounting transforms
  T_L^L0, T_R^R0 that the paper leaves open.
"""

from __future__ import annotations

import math

import numpy as np

from dualarm.kinematics import Arm

__all__ = [
    "PAPER_L",
    "PAPER_MOUNT_TILT",
    "PAPER_RADIUS",
    "PAPER_THETA",
    "PAPER_THRESHOLD",
    "PAPER_TOOL_LENGTH",
    "iiwa7",
    "paper_base_transforms",
    "rot_y",
    "rot_z",
    "trans",
]

#: Table 1: d (m), alpha (deg), limits (deg); a = 0 for every link.
IIWA7_D = (0.340, 0.0, 0.400, 0.0, 0.400, 0.0, 0.0)
IIWA7_ALPHA_DEG = (-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0)
IIWA7_LIMIT_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)

PAPER_L = 0.3341  # m, eqs. (1)-(2)
PAPER_THETA = math.radians(45.0)  # rad, eqs. (1)-(2)
# The choices below are ours (docs/model.md): the paper leaves them open.
PAPER_MOUNT_TILT = math.radians(90.0)  # rad, T_L^L0 / T_R^R0: base z-axis horizontal
PAPER_TOOL_LENGTH = 0.200  # m, frame 7 -> E: 0.126 m flange + handle
PAPER_RADIUS = 0.070  # m, largest link radius of an LBR iiwa 7
PAPER_THRESHOLD = 0.200  # m, df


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


def iiwa7(*, tool_length: float = PAPER_TOOL_LENGTH, name: str = "arm") -> Arm:
    """KUKA LBR iiwa 7 R800 from the seed's Table 1, with a tool ``Tz(tool_length)``."""
    lim = np.radians(IIWA7_LIMIT_DEG)
    return Arm.from_dh(d=IIWA7_D, a=np.zeros(7), alpha=np.radians(IIWA7_ALPHA_DEG),
                       lower=-lim, upper=lim, tool=trans(0.0, 0.0, tool_length), name=name)


def paper_base_transforms(*, L: float = PAPER_L, theta: float = PAPER_THETA,
                          tilt: float = PAPER_MOUNT_TILT) -> tuple[np.ndarray, np.ndarray]:
    """Transforms O_base -> O_L0 and O_base -> O_R0 (each (4, 4)).

    O_base: x to the patient's right, y forward (away from the patient), z up, origin
    midway between the two robot bases. Eqs. (1)-(2) with the signs restored so that the
    two robots are mirror images about the x = 0 plane:

        T_base^L = Rot(Z, -theta) Tran(-L/2, 0, 0),  T_base^R = Rot(Z, theta) Tran(L/2, 0, 0)

    and the mounting transforms T_L^L0 = Rot(Y, -tilt), T_R^R0 = Rot(Y, tilt), which tilt
    each robot's base z-axis by ``tilt`` away from vertical, outward and forward.
    """
    T_l = rot_z(-theta) @ trans(-L / 2, 0.0, 0.0) @ rot_y(-tilt)
    T_r = rot_z(theta) @ trans(L / 2, 0.0, 0.0) @ rot_y(tilt)
    return T_l, T_r
