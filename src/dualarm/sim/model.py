"""A MuJoCo model (MJCF) of both arms, generated from a :class:`~dualarm.DualArmSystem`.

Layout per arm (``p`` = ``"left"`` or ``"right"``)::

    worldbody
      body  {p}_base      fixed, pose = system.base_{p} (O_base -> arm base, frame 0)
        geom {p}_AB       capsule A..B (rigid on the base)
        body {p}_link1    frame 1 of the DH chain, hinge {p}_j1 about z_0
          body {p}_link2  frame 2, hinge {p}_j2 about z_1, site {p}_B, geom {p}_BC
            ...
              body {p}_link7   frame 7, site {p}_E at the tool transform
      body  {p}_hand      mocap body: the tester's hand (visual only, no contact)

Each body's frame *is* the DH frame (body i = frame i), so key point sites sit at body
origins (B = frame 2, C = frame 4, D = frame 6) and E at ``frame 7 * tool``. A hinge of
body i rotates about z_{i-1} through the origin of frame i-1, both expressed in frame i at
q = 0: with ``A_i(q) = Rz(q) A_i(0)`` that is exactly the standard DH joint.

Each key segment is a capsule of radius ``system.radii[arm, seg]`` placed in the first body
(counting from the segment's start point) in which both of its end points are fixed; for the
LBR iiwa (all a = 0) that is BC in link 2, CD in link 4, DE in link 6, AB on the base. A DH
table for which some segment is not rigid in any body raises ``ValueError``.

Contacts: left geoms have ``contype=1, conaffinity=2``, right geoms ``contype=2,
conaffinity=1``, so MuJoCo generates left-right contacts only (no self contacts within an
arm). The hands have ``contype=conaffinity=0``.

Masses (kg) per link follow the LBR iiwa 7 R800 (about 22 kg in total, ``LINK_MASSES``);
each link's centre of mass is midway between its frame origin and the next one's, with the
inertia of a solid cylinder (radius 0.06 m, length 0.2 m). Joint damping 0.5 N m s/rad,
armature 0.1 kg m^2 (rotor inertia reflected through the gear), torque limits of the
LBR iiwa 7 (``TORQUE_LIMITS``). Timestep 1 ms (the 1 kHz control rate), gravity on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualarm.kinematics import KEY_FRAMES, SEGMENTS, dh_transforms
from dualarm.system import DualArmSystem

__all__ = [
    "ARMS",
    "LINK_MASSES",
    "TORQUE_LIMITS",
    "ModelSpec",
    "build_mjcf",
    "build_model",
    "segment_bodies",
]

ARMS: tuple[str, ...] = ("left", "right")
#: kg, links 1..7 of the LBR iiwa 7 R800 (iiwa_stack description; base 3.4 kg not moving).
LINK_MASSES: tuple[float, ...] = (3.4525, 3.4821, 4.05623, 3.4822, 2.1633, 2.3466, 3.129)
#: N m, joints 1..7 of the LBR iiwa 7 R800 (KUKA data sheet).
TORQUE_LIMITS: tuple[float, ...] = (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0)


@dataclass(frozen=True)
class ModelSpec:
    """Physical parameters of the generated model (SI units).

    Attributes
    ----------
    timestep : float, s
        Integration step (1 ms = the control period).
    joint_damping : float, N m s/rad
    armature : float, kg m^2
    link_masses : tuple of 7 floats, kg
    torque_limits : tuple of 7 floats, N m
    inertia_radius, inertia_length : float, m
        Solid cylinder used for each link's inertia.
    gravity : float, m/s^2
        Magnitude, along -z of O_base.
    """

    timestep: float = 0.001
    joint_damping: float = 0.5
    armature: float = 0.1
    link_masses: tuple[float, ...] = LINK_MASSES
    torque_limits: tuple[float, ...] = TORQUE_LIMITS
    inertia_radius: float = 0.06
    inertia_length: float = 0.2
    gravity: float = 9.81


def _fmt(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(v))


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _arm_frames(arm, q) -> np.ndarray:
    """Frames 0..7 and the tool frame (index 8) for q (7,), shape (9, 4, 4)."""
    F = arm.frames(q, check_limits=False)
    return np.concatenate([F, (F[-1] @ arm.tool)[None]], axis=0)


def segment_bodies(arm) -> tuple[int, ...]:
    """For each key segment AB, BC, CD, DE: the body (DH frame index) it is rigid in.

    The first frame m, from the segment's start point's frame on, in which both end points
    have constant coordinates (checked over random joint angles). Raises ValueError if none.
    """
    rng = np.random.default_rng(0)
    qs = rng.uniform(-np.pi, np.pi, size=(6, 7))
    frames = np.stack([_arm_frames(arm, q) for q in qs])  # (6, 9, 4, 4)
    key_idx = (*KEY_FRAMES[:-1], 8)  # the tool frame holds E
    out = []
    for s, name in enumerate(SEGMENTS):
        i0, i1 = KEY_FRAMES[s], KEY_FRAMES[s + 1]
        found = None
        for m in range(i0, i1 + 1):
            loc = []
            for k in (key_idx[s], key_idx[s + 1]):
                p = np.linalg.solve(frames[:, m], frames[:, k][..., :, 3:4])[..., :3, 0]
                loc.append(p)
            if all(np.ptp(p, axis=0).max() < 1e-12 for p in loc):
                found = m
                break
        if found is None:
            raise ValueError(f"key segment {name} of the {arm.name} arm is not rigid in any "
                             "single link for this DH table; the MuJoCo model needs it to be")
        out.append(found)
    return tuple(out)


def build_mjcf(system: DualArmSystem, spec: ModelSpec | None = None) -> str:
    """MJCF text of both arms of ``system`` (see the module docstring for the layout)."""
    spec = spec or ModelSpec()
    radii = np.asarray(system.radii, dtype=np.float64)
    parts = [
        '<mujoco model="dualarm">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{spec.timestep:.17g}" gravity="0 0 {-spec.gravity:.17g}" '
        'integrator="implicitfast"/>',
        f'  <default><joint damping="{spec.joint_damping:.17g}" '
        f'armature="{spec.armature:.17g}"/></default>',
        "  <worldbody>",
    ]
    actuators = []
    for a_idx, (side, arm, base) in enumerate(
            (s, system.left if s == "left" else system.right,
              system.base_left if s == "left" else system.base_right) for s in ARMS):
        contype, conaff = (1, 2) if side == "left" else (2, 1)
        rgba = "0.85 0.45 0.2 1" if side == "left" else "0.2 0.45 0.85 1"
        seg_body = segment_bodies(arm)
        F0 = _arm_frames(arm, np.zeros(7))  # frames at q = 0, in the arm base
        A0 = dh_transforms(arm.theta_offset, arm.d, arm.a, arm.alpha)  # (7, 4, 4)
        key_idx = (*KEY_FRAMES[:-1], 8)

        def geom_for(body: int, *, side=side, F0=F0, seg_body=seg_body, key_idx=key_idx,
                     contype=contype, conaff=conaff, rgba=rgba, a_idx=a_idx,
                     indent: str = "") -> list[str]:
            lines = []
            for s, m in enumerate(seg_body):
                if m != body:
                    continue
                inv = np.linalg.inv(F0[m])
                p0 = (inv @ F0[key_idx[s]][:, 3])[:3]
                p1 = (inv @ F0[key_idx[s + 1]][:, 3])[:3]
                lines.append(
                    f'{indent}<geom name="{side}_{SEGMENTS[s]}" type="capsule" '
                    f'fromto="{_fmt(p0)} {_fmt(p1)}" size="{radii[a_idx, s]:.17g}" '
                    f'contype="{contype}" conaffinity="{conaff}" rgba="{rgba}" mass="0"/>')
            return lines

        R = base[:3, :3]
        parts.append(f'    <body name="{side}_base" pos="{_fmt(base[:3, 3])}" '
                     f'quat="{_fmt(_quat(R))}">')
        parts.append(f'      <site name="{side}_A" size="0.01"/>')
        parts += geom_for(0, indent="      ")
        indent = "      "
        for i in range(7):
            Ai = A0[i]
            Ai_inv = np.linalg.inv(Ai)
            axis = Ai_inv[:3, :3] @ np.array([0.0, 0.0, 1.0])
            pos = Ai_inv[:3, 3]
            nxt = F0[i + 2] if i < 6 else F0[8]
            com = 0.5 * (np.linalg.inv(F0[i + 1]) @ nxt[:, 3])[:3]
            mass = spec.link_masses[i]
            r, L = spec.inertia_radius, spec.inertia_length
            it = mass * (3 * r * r + L * L) / 12.0
            ia = mass * r * r / 2.0
            parts.append(f'{indent}<body name="{side}_link{i + 1}" pos="{_fmt(Ai[:3, 3])}" '
                         f'quat="{_fmt(_quat(Ai[:3, :3]))}">')
            ind2 = indent + "  "
            parts.append(f'{ind2}<inertial pos="{_fmt(com)}" mass="{mass:.17g}" '
                         f'diaginertia="{it:.17g} {it:.17g} {ia:.17g}"/>')
            lo, up = arm.lower[i], arm.upper[i]
            rng = f' range="{lo:.17g} {up:.17g}"' if np.isfinite(lo) and np.isfinite(up) else ""
            parts.append(f'{ind2}<joint name="{side}_j{i + 1}" type="hinge" '
                         f'axis="{_fmt(axis)}" pos="{_fmt(pos)}"{rng}/>')
            if i + 1 in (2, 4, 6):
                parts.append(f'{ind2}<site name="{side}_{"BCD"[(i - 1) // 2]}" size="0.01"/>')
            if i == 6:
                parts.append(f'{ind2}<site name="{side}_E" pos="{_fmt(arm.tool[:3, 3])}" '
                             f'quat="{_fmt(_quat(arm.tool[:3, :3]))}" size="0.01"/>')
            parts += geom_for(i + 1, indent=ind2)
            indent = ind2
        for i in range(7, -1, -1):
            parts.append("      " + "  " * i + "</body>")
        for i in range(7):
            tl = spec.torque_limits[i]
            actuators.append(f'    <motor name="{side}_m{i + 1}" joint="{side}_j{i + 1}" '
                             f'ctrlrange="{-tl:.17g} {tl:.17g}"/>')
        e0 = (base @ F0[8])[:3, 3]
        parts.append(f'    <body name="{side}_hand" mocap="true" pos="{_fmt(e0)}">')
        parts.append('      <geom type="sphere" size="0.03" contype="0" conaffinity="0" '
                     'rgba="0.9 0.8 0.6 0.6"/>')
        parts.append("    </body>")
    parts.append("  </worldbody>")
    parts.append("  <actuator>")
    parts += actuators
    parts.append("  </actuator>")
    parts.append("</mujoco>")
    return "\n".join(parts) + "\n"


def build_model(system: DualArmSystem, spec: ModelSpec | None = None):
    """Compile the MJCF of :func:`build_mjcf`; returns a ``mujoco.MjModel``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_mjcf(system, spec))
