"""The seed paper's robots and mounting (see docs/concepts/model.md for every choice and why).

- :data:`PRESETS` names the systems a config can start from (``[system] preset``):
  "paper" (r = 0.07 m, the paper's 9 pairs), "iiwa7-covered" (Table 1 with the radii that
  cover the LBR iiwa 7 housings, every pair), "iiwa14" (the pybullet_data LBR iiwa 14 URDF
  on the paper mounting, radii fitted to its meshes).
- The paper's arm and mounting are in :mod:`dualarm.model.paper`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm._optional import require
from dualarm.distance.system import DualArmSystem
from dualarm.geometry.fit import fit_system
from dualarm.model.arm import Arm

__all__ = [
    "DEFAULT_PRESET",
    "IIWA7_COVERED_RADII",
    "PRESETS",
    "SAFETY_PRESET",
    "Preset",
    "built_presets",
    "iiwa14_urdf",
    "preset",
]

# -- named presets ---------------------------------------------------------------------------

#: Per-segment radii (m) that cover the LBR iiwa 7 R800 collision meshes of the
#: ``lbr_description`` package (AB, BC, CD, DE), measured against them with exact mesh
#: distances (docs/concepts/geometry.md).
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
    return Preset("paper", DualArmSystem.paper())


def _iiwa7_covered() -> Preset:
    radius = np.array([IIWA7_COVERED_RADII, IIWA7_COVERED_RADII])
    return Preset("iiwa7-covered", DualArmSystem.paper(radius=radius, pairs="all"))


def iiwa14_urdf() -> str:
    """Path of the LBR iiwa 14 URDF shipped with pybullet (``pybullet_data``)."""
    try:
        pybullet_data = require("pybullet_data", extra=None, what="the iiwa14 preset",
                                install="pip install pybullet")
    except ImportError as exc:  # a preset that cannot be built is a config error
        raise ValueError(str(exc)) from None
    return str(Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf")


#: Links of the pybullet_data LBR iiwa 14 chain.
IIWA14_BASE_LINK = "lbr_iiwa_link_0"
IIWA14_TIP_LINK = "lbr_iiwa_link_7"


def _iiwa14() -> Preset:
    path = iiwa14_urdf()
    left = Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="left")
    right = Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="right")
    system = fit_system(left, right, template=DualArmSystem.paper()).system
    return Preset("iiwa14", system)


#: The system of every command when neither ``--preset`` nor ``--config`` is given (and
#: the base of a config file without ``[system] preset`` on the command line): the
#: paper's LBR iiwa 7 R800, Table 1, the paper mounting, radii that cover its housings,
#: every moving pair.
DEFAULT_PRESET = "iiwa7-covered"
#: The same name as :data:`DEFAULT_PRESET`.
SAFETY_PRESET = DEFAULT_PRESET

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


def built_presets() -> tuple[str, ...]:
    """The names of the presets already built in this process (cheap to compare with)."""
    return tuple(_CACHE)
