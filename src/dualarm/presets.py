"""The seed paper's robots and mounting (see docs/model.md for every choice and why).

- :func:`iiwa7` is the KUKA LBR iiwa 7 R800 of the seed's Table 1.
- :data:`PRESETS` names the systems a config can start from (``[system] preset``):
  "paper" (r = 0.07 m, the paper's 9 pairs), "iiwa7-covered" (Table 1 with the radii that
  cover the LBR iiwa 7 housings, every pair), "iiwa14" (the pybullet_data LBR iiwa 14 URDF
  on the paper mounting, radii fitted to its meshes).
- :func:`paper_base_transforms` is eqs. (1)-(2) composed with the mounting transforms
  T_L^L0, T_R^R0 that the paper leaves open.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm.kinematics import Arm

__all__ = [
    "IIWA7_COVERED_RADII",
    "PAPER_L",
    "PAPER_MOUNT_TILT",
    "PAPER_RADIUS",
    "PAPER_THETA",
    "PAPER_THRESHOLD",
    "PAPER_TOOL_LENGTH",
    "PRESETS",
    "Preset",
    "iiwa7",
    "iiwa14_urdf",
    "paper_base_transforms",
    "preset",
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

    O_base: x to the patient's right, y forward (away from the patient), z up. The origin
    is the point each base is ``L/2`` from, not the midpoint of the bases: the bases sit
    at (-L/2 cos theta, L/2 sin theta, 0) and (L/2 cos theta, L/2 sin theta, 0), i.e.
    (-0.118, 0.118, 0) and (0.118, 0.118, 0) m for the paper's values, so the origin is
    0.118 m behind the midpoint of the bases (docs/model.md). Eqs. (1)-(2) with the signs
    restored so that the two robots are mirror images about the x = 0 plane:

        T_base^L = Rot(Z, -theta) Tran(-L/2, 0, 0),  T_base^R = Rot(Z, theta) Tran(L/2, 0, 0)

    and the mounting transforms T_L^L0 = Rot(Y, -tilt), T_R^R0 = Rot(Y, tilt), which tilt
    each robot's base z-axis by ``tilt`` away from vertical, outward and forward.
    """
    T_l = rot_z(-theta) @ trans(-L / 2, 0.0, 0.0) @ rot_y(-tilt)
    T_r = rot_z(theta) @ trans(L / 2, 0.0, 0.0) @ rot_y(tilt)
    return T_l, T_r


# -- named presets ---------------------------------------------------------------------------

#: Per-segment radii (m) that cover the LBR iiwa 7 R800 collision meshes of the
#: ``lbr_description`` package (issue 7's measurement: AB, BC, CD, DE). Those meshes are not
#: installable here, so this preset is NOT validated in this repository (docs/geometry.md).
IIWA7_COVERED_RADII = (0.130, 0.115, 0.115, 0.099)


@dataclass(frozen=True)
class Preset:
    """A named starting point of a config: the system and the tables that go with it.

    system : DualArmSystem
    sections : default ``[monitor]``/``[service]``/``[sim]`` tables (usually empty)
    """

    name: str
    system: object
    sections: dict = field(default_factory=dict)


def _paper() -> Preset:
    from dualarm.system import DualArmSystem

    return Preset("paper", DualArmSystem.paper())


def _iiwa7_covered() -> Preset:
    from dualarm.system import DualArmSystem

    radius = np.array([IIWA7_COVERED_RADII, IIWA7_COVERED_RADII])
    return Preset("iiwa7-covered", DualArmSystem.paper(radius=radius, pairs="all"))


def iiwa14_urdf() -> str:
    """Path of the LBR iiwa 14 URDF shipped with pybullet (``pybullet_data``)."""
    try:
        import pybullet_data
    except ImportError:
        raise ValueError('the iiwa14 preset needs pybullet_data: pip install pybullet') \
            from None
    return str(Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf")


#: Links of the pybullet_data LBR iiwa 14 chain.
IIWA14_BASE_LINK = "lbr_iiwa_link_0"
IIWA14_TIP_LINK = "lbr_iiwa_link_7"


def _iiwa14() -> Preset:
    from dualarm.geometry import fit_system
    from dualarm.kinematics import Arm
    from dualarm.system import DualArmSystem

    path = iiwa14_urdf()
    left = Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="left")
    right = Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="right")
    system = fit_system(left, right, template=DualArmSystem.paper()).system
    return Preset("iiwa14", system)


#: The preset of the commands that claim safety (``monitor``, ``ros2``) when neither
#: ``--preset`` nor ``--config`` is given: radii that cover the LBR iiwa 7 housings.
SAFETY_PRESET = "iiwa7-covered"

#: Named presets: name -> builder (``[system] preset = "..."``, ``--preset``).
PRESETS: dict = {"paper": _paper, "iiwa7-covered": _iiwa7_covered, "iiwa14": _iiwa14}

_CACHE: dict[str, Preset] = {}


def preset(name: str) -> Preset:
    """The named :class:`Preset` (built once per process)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    if name not in _CACHE:
        _CACHE[name] = PRESETS[name]()
    return _CACHE[name]
