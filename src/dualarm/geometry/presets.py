"""The paper's robots and mounting (see docs/concepts/model.md for every choice and why).

- :data:`PRESETS` names the systems a config can start from (``[system] preset``):
  "paper" (r = 0.07 m, the paper's 9 pairs), "iiwa7-covered" (Table 1 with the radii that
  cover the LBR iiwa 7 housings, every pair), "iiwa14" (the pybullet_data LBR iiwa 14 URDF
  on the paper mounting, radii fitted to its meshes), and the per-link models
  "iiwa7-links" (Table 1's arms, one capsule and one polytope per link fitted to the LBR
  iiwa 7 R800 collision meshes of lbr_description) and "iiwa14-links" (the pybullet_data
  iiwa 14).
- Fitted parameters are data, not re-fitted when a preset is used: the iiwa 14's radii
  (:data:`IIWA14_FITTED_RADII`) and the per-link models' JSON files in ``data/``
  (:func:`fit_preset_links` re-fits them; tests/test_config.py checks that a re-fit gives
  the stored numbers). Regenerate a file with
  ``python -c "from dualarm.geometry.presets import write_preset_links as w; w('iiwa7-links',
  urdf='../shared/data/lbr_iiwa7/iiwa7.urdf')"``.
- The paper's arm and mounting are in :mod:`dualarm.model.paper`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm._optional import require
from dualarm.distance.system import DualArmSystem
from dualarm.model.arm import Arm
from dualarm.model.links import LinkCapsule

__all__ = [
    "DEFAULT_PRESET",
    "IIWA7_COVERED_RADII",
    "IIWA7_FLANGE_FACE",
    "IIWA7_HANDLE_RADIUS",
    "IIWA7_LINKS_SKIP_PAIRS",
    "IIWA14_FITTED_RADII",
    "IIWA14_JOINT_NAMES",
    "PRESETS",
    "PRESET_LINKS",
    "SAFETY_PRESET",
    "Preset",
    "built_presets",
    "fit_preset_links",
    "iiwa7_handle",
    "iiwa14_urdf",
    "preset",
    "preset_links",
    "presets_like",
    "write_preset_links",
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


#: Key-segment radii AB, BC, CD, DE (m) of the "iiwa14" preset: ``fit_system`` of the
#: pybullet_data LBR iiwa 14 URDF at its defaults (joint step 0.25 deg, epsilon 1e-6 m), as
#: ``dualarm fit`` computes them; stored so that the preset is not re-fitted on every use.
IIWA14_FITTED_RADII = (0.15014142768865654, 0.13224706346159876, 0.11453103869038732,
                       0.09246675535895577)


def _iiwa14_arms() -> tuple[Arm, Arm]:
    path = iiwa14_urdf()
    return (Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="left"),
            Arm.from_urdf(path, IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="right"))


def _iiwa14() -> Preset:
    left, right = _iiwa14_arms()
    radius = np.array([IIWA14_FITTED_RADII, IIWA14_FITTED_RADII])
    return Preset("iiwa14", DualArmSystem.paper(left=left, right=right, radius=radius,
                                                pairs="all"))


# -- per-link presets ------------------------------------------------------------------------

#: Folder of the per-link presets' fitted parameters.
PRESET_DATA = Path(__file__).resolve().parent / "data"
#: The per-link presets: name -> (data file, robot, how the meshes are fitted).
PRESET_LINKS: dict[str, dict] = {
    "iiwa7-links": {
        "file": "iiwa7_links.json",
        "robot": "KUKA LBR iiwa 7 R800, Table 1's kinematics (dualarm.model.paper.iiwa7)",
        "meshes": "collision meshes of lbr_description (lbr-stack/lbr_fri_ros2_stack, "
                  "Apache-2.0, commit 218d723), chain lbr_link_0 -> lbr_link_ee of the "
                  "flattened iiwa7.urdf",
        "base_link": "lbr_link_0", "tip_link": "lbr_link_ee"},
    "iiwa14-links": {
        "file": "iiwa14_links.json",
        "robot": "KUKA LBR iiwa 14 of pybullet_data (kuka_iiwa/model.urdf)",
        "meshes": "pybullet_data kuka_iiwa/model.urdf collision meshes, chain "
                  "lbr_iiwa_link_0 -> lbr_iiwa_link_7",
        "base_link": IIWA14_BASE_LINK, "tip_link": IIWA14_TIP_LINK},
}
#: How the per-link presets are fitted (geometry.links.fit_links) and refined.
PRESET_FIT = {"hulls": "all", "max_vertices": 64, "epsilon": 1e-6}
PRESET_REFINE_BAND = 0.10


def fit_preset_links(name: str, *, urdf: str | None = None) -> tuple[LinkCapsule, ...]:
    """Re-fit the per-link model of preset ``name`` from the robot's meshes: ``urdf`` is
    the LBR iiwa 7's flattened URDF for "iiwa7-links" (the meshes are not shipped),
    pybullet_data's for "iiwa14-links" (default). Slow (tens of seconds)."""
    from dualarm.geometry.links import fit_links, transfer_links
    from dualarm.model.paper import iiwa7

    spec = PRESET_LINKS[name]
    if name == "iiwa14-links":
        urdf = urdf or iiwa14_urdf()
    elif urdf is None:
        raise ValueError(f"fit_preset_links({name!r}) needs the `urdf` of the meshes")
    arm = Arm.from_urdf(urdf, spec["base_link"], spec["tip_link"], name="left")
    caps = fit_links(arm, **PRESET_FIT)
    if name == "iiwa7-links":  # the URDF's chain frames as Table 1's (same kinematics)
        caps = transfer_links(caps, arm, iiwa7(name="left"))
    return caps


def write_preset_links(name: str, *, urdf: str | None = None, path=None) -> Path:
    """Fit (:func:`fit_preset_links`) and write the data file of preset ``name``."""
    caps = fit_preset_links(name, urdf=urdf)
    spec = PRESET_LINKS[name]
    out = Path(path) if path is not None else PRESET_DATA / spec["file"]
    doc = {"preset": name, "robot": spec["robot"], "meshes": spec["meshes"],
           "fit": PRESET_FIT, "units": "m, chain frames of the preset's arms",
           "links": [c.to_dict() for c in caps]}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return out


def preset_links(name: str) -> tuple[LinkCapsule, ...]:
    """The stored per-link model (one arm's links) of preset ``name``: the fit of the
    meshes, without the handle that ``iiwa7-links`` adds on top (:func:`iiwa7_handle`)."""
    spec = PRESET_LINKS[name]
    path = PRESET_DATA / spec["file"]
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"the {name} preset's data {path} does not read: {exc}") from exc
    return tuple(LinkCapsule.from_dict(row, where=f"{path} link {k + 1}")
                 for k, row in enumerate(doc["links"]))


#: The link pairs the "iiwa7-links" preset leaves out besides the two bases: its shoulder
#: pairs (dualarm.geometry.links.shoulder_pairs), which only joint 1 of each arm moves. On
#: the paper mounting their polytopes are at least 0.235 m apart (link 0 - link 1') and
#: 0.352 m (link 1 - link 1') over the joint limits (``shoulder_pair_distances``,
#: docs/concepts/geometry.md): above df, so they can never start a detection, but checked
#: they would hold dc at or below 0.243 m in every configuration. The system proves the
#: bound when it is built and refuses a df at or above it (``DualArmSystem.skipped``).
IIWA7_LINKS_SKIP_PAIRS = (("lbr_link_0", "lbr_link_1"), ("lbr_link_1", "lbr_link_0"),
                          ("lbr_link_1", "lbr_link_1"))


#: m beyond chain frame 7 where the LBR iiwa 7's link 7 ends: the media flange's face (the
#: farthest point of the lbr_description link 7 collision mesh along the tool axis; the
#: URDF's lbr_link_ee is 0.126 m beyond frame 7). The fitted links of ``iiwa7-links`` end
#: here; on Table 1's arms E is ``PAPER_TOOL_LENGTH`` = 0.200 m beyond frame 7, so 0.0735 m
#: of the tool is beyond it.
IIWA7_FLANGE_FACE = 0.1265
#: m, radius of the handle link of ``iiwa7-links`` (geometry.links.handle_link, link
#: "handle" in frame 8, E's frame: from the flange face to E). A model choice, not a fit:
#: there is no mesh of the handle or of the hand on it. It is the radius of the DE capsule
#: of ``iiwa7-covered`` (the default system), which covers the same region, so beyond the
#: flange face the per-link model is nowhere looser than the default. It holds for a
#: handle and hand within 0.099 m of the tool axis between the flange face and E (and
#: within 0.099 m of E beyond it); a wider hand, a longer handle or a held object is not
#: covered, by either model.
IIWA7_HANDLE_RADIUS = IIWA7_COVERED_RADII[3]


def iiwa7_handle() -> LinkCapsule:
    """The handle link of ``iiwa7-links``: a capsule of radius
    :data:`IIWA7_HANDLE_RADIUS` in frame 8 (E) of Table 1's arm, from the flange face
    (:data:`IIWA7_FLANGE_FACE` beyond frame 7) to E; no polytope."""
    from dualarm.geometry.links import handle_link
    from dualarm.model.paper import PAPER_TOOL_LENGTH, iiwa7

    length = PAPER_TOOL_LENGTH - IIWA7_FLANGE_FACE
    return handle_link(iiwa7(), length=length, radius=IIWA7_HANDLE_RADIUS, offset=-length)


def _iiwa7_links() -> Preset:
    # the meshes' fit (data/iiwa7_links.json) and, on top of it, the handle (no mesh)
    caps = (*preset_links("iiwa7-links"), iiwa7_handle())
    radius = np.array([IIWA7_COVERED_RADII, IIWA7_COVERED_RADII])
    return Preset("iiwa7-links", DualArmSystem.paper(
        radius=radius, pairs="all", links=(caps, caps), refine_band=PRESET_REFINE_BAND,
        skip_pairs=IIWA7_LINKS_SKIP_PAIRS))


def _iiwa14_links() -> Preset:
    left, right = _iiwa14_arms()
    caps = preset_links("iiwa14-links")
    radius = np.array([IIWA14_FITTED_RADII, IIWA14_FITTED_RADII])
    return Preset("iiwa14-links", DualArmSystem.paper(
        left=left, right=right, radius=radius, pairs="all", links=(caps, caps),
        refine_band=PRESET_REFINE_BAND))


#: The system of every command when neither ``--preset`` nor ``--config`` is given (and
#: the base of a config file without ``[system] preset`` on the command line): the
#: paper's LBR iiwa 7 R800, Table 1, the paper mounting, radii that cover its housings,
#: every moving pair.
DEFAULT_PRESET = "iiwa7-covered"
#: The same name as :data:`DEFAULT_PRESET`.
SAFETY_PRESET = DEFAULT_PRESET

#: Named presets: name -> builder (``[system] preset = "..."``, ``--preset``).
PRESETS: dict = {"paper": _paper, "iiwa7-covered": _iiwa7_covered, "iiwa14": _iiwa14,
                 "iiwa7-links": _iiwa7_links, "iiwa14-links": _iiwa14_links}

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


#: The joint names of the pybullet_data LBR iiwa 14 (``iiwa14``, ``iiwa14-links``).
IIWA14_JOINT_NAMES = tuple(f"lbr_iiwa_joint_{k}" for k in range(1, 8))
#: What each preset is made of, known without building it (tests/test_config.py checks it
#: against the built presets): its model and its arms' joint names (None: DH arms).
_KINDS = {"paper": ("key-segments", None), "iiwa7-covered": ("key-segments", None),
          "iiwa7-links": ("per-link", None), "iiwa14": ("key-segments", IIWA14_JOINT_NAMES),
          "iiwa14-links": ("per-link", IIWA14_JOINT_NAMES)}


def presets_like(model: str, joint_names: tuple[str, ...] | None) -> tuple[str, ...]:
    """The presets whose system has this ``model`` ("key-segments" or "per-link") and arms
    with these joint names (None: DH arms): the only ones a system like that can equal."""
    return tuple(n for n, kind in _KINDS.items()
                 if kind == (model, None if joint_names is None else tuple(joint_names)))
