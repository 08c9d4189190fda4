"""The paper's robot and mounting: the KUKA LBR iiwa 7 R800 of Table 1 and eqs. (1)-(2)
(see docs/concepts/model.md for every choice the paper leaves open and why)."""

from __future__ import annotations

import math

import numpy as np

from dualarm.model.arm import Arm
from dualarm.model.plausible import MAX_ANGLE
from dualarm.model.transforms import rot_y, rot_z, trans

__all__ = ["IIWA7_ALPHA_DEG", "IIWA7_D", "IIWA7_LIMIT_DEG", "PAPER_L", "PAPER_MOUNT_TILT",
           "PAPER_RADIUS", "PAPER_THETA", "PAPER_THRESHOLD", "PAPER_TOOL_LENGTH", "iiwa7",
           "paper_base_transforms"]

#: Table 1: d (m), alpha (deg), limits (deg); a = 0 for every link.
IIWA7_D = (0.340, 0.0, 0.400, 0.0, 0.400, 0.0, 0.0)
IIWA7_ALPHA_DEG = (-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0)
IIWA7_LIMIT_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)

PAPER_L = 0.3341  # m, eqs. (1)-(2)
PAPER_THETA = math.radians(45.0)  # rad, eqs. (1)-(2)
# The choices below are ours (docs/concepts/model.md): the paper leaves them open.
PAPER_MOUNT_TILT = math.radians(90.0)  # rad, T_L^L0 / T_R^R0: base z-axis horizontal
PAPER_TOOL_LENGTH = 0.200  # m, frame 7 -> E: 0.126 m flange + handle
PAPER_RADIUS = 0.070  # m, largest link radius of an LBR iiwa 7
PAPER_THRESHOLD = 0.200  # m, df


def iiwa7(*, tool_length: float = PAPER_TOOL_LENGTH, name: str = "arm") -> Arm:
    """KUKA LBR iiwa 7 R800 from the paper's Table 1, with a tool ``Tz(tool_length)``."""
    lim = np.radians(IIWA7_LIMIT_DEG)
    return Arm.from_dh(d=IIWA7_D, a=np.zeros(7), alpha=np.radians(IIWA7_ALPHA_DEG),
                       lower=-lim, upper=lim, tool=trans(0.0, 0.0, tool_length), name=name)


def paper_base_transforms(*, L: float = PAPER_L, theta: float = PAPER_THETA,
                          tilt: float = PAPER_MOUNT_TILT) -> tuple[np.ndarray, np.ndarray]:
    """Transforms O_base -> O_L0 and O_base -> O_R0 (each (4, 4)).

    O_base: x to the patient's right, y forward (away from the patient), z up. The origin
    is the point each base is ``L/2`` from, not the midpoint of the bases: the bases sit
    at (-L/2 cos theta, L/2 sin theta, 0) and (L/2 cos theta, L/2 sin theta, 0), i.e.
    (-0.118, 0.118, 0) and (0.118, 0.118, 0) m for the paper's values, so the origin is
    0.118 m behind the midpoint of the bases (docs/concepts/model.md). Eqs. (1)-(2) with the signs
    restored so that the two robots are mirror images about the x = 0 plane:

        T_base^L = Rot(Z, -theta) Tran(-L/2, 0, 0),  T_base^R = Rot(Z, theta) Tran(L/2, 0, 0)

    and the mounting transforms T_L^L0 = Rot(Y, -tilt), T_R^R0 = Rot(Y, tilt), which tilt
    each robot's base z-axis by ``tilt`` away from vertical, outward and forward.

    ``L`` in m, ``theta`` and ``tilt`` in rad: an angle beyond a full turn (e.g. 45 for
    45 degrees) is refused as a unit mistake (ValueError), as a non-finite value is.
    """
    for name, v in (("L", L), ("theta", theta), ("tilt", tilt)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(v):
            raise ValueError(f"Expected `{name}` to be a finite number, got {v!r}")
    for name, v in (("theta", theta), ("tilt", tilt)):
        if abs(v) > MAX_ANGLE:
            raise ValueError(f"`{name}` = {v:g} rad is beyond a full turn (angles are in "
                             f"rad: degrees given? math.radians({v:g}) = "
                             f"{math.radians(v):.6g})")
    T_l = rot_z(-theta) @ trans(-L / 2, 0.0, 0.0) @ rot_y(-tilt)
    T_r = rot_z(theta) @ trans(L / 2, 0.0, 0.0) @ rot_y(tilt)
    return T_l, T_r
