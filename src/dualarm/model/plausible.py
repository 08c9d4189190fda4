"""Plausibility bounds of a system's numbers: beyond them a value is taken for a unit mistake.

The library is in SI units (m, rad). A value far beyond what any arm of this kind has is
almost always a value in other units: millimetres for metres (an arm 340 m long, a base
300 m from the origin, a radius of 70 m), degrees for radians (a DH twist of 90, joint
limits of ±170). Such a system would put the arms far apart, or nowhere, and the monitor
would judge a robot that is not there. The bounds are defined here once;
:class:`dualarm.distance.system.DualArmSystem` refuses a value beyond them unless its name
is in ``allow_out_of_range``, and the config file (:mod:`dualarm.config`) applies the same
bounds with the file's ``allow_out_of_range``; a monitor
(:class:`dualarm.monitor.CollisionMonitor`) also refuses a system that cannot protect
(:func:`unprotective`: r or df near 0) unless the system waives it.

Names (the same in Python and in config files): ``"left"`` / ``"right"`` (the arm's chain
length, its DH twists and offsets, its joint limits), ``"base_left"`` / ``"base_right"``
(or ``"mounting"`` for both; the base's distance from O_base), ``"radius"`` (the
compensation radii), ``"threshold"`` (df), ``"links"`` (a per-link system's capsules: their
radii and segment ends).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_ANGLE", "MAX_ARM_LENGTH", "MAX_MOUNT_OFFSET", "MAX_RADIUS", "MAX_THRESHOLD",
           "MIN_RADIUS", "MIN_THRESHOLD", "PLAUSIBILITY_NAMES", "chain_length", "implausible",
           "unprotective", "waived", "waivers_needed"]

MAX_ARM_LENGTH = 5.0  # m: the joint offsets and the tool offset of one arm, summed
MAX_RADIUS = 0.5  # m: a compensation or link radius
MAX_THRESHOLD = 1.0  # m: df
MAX_MOUNT_OFFSET = 5.0  # m: distance of an arm base from O_base
#: rad: a DH twist or offset, a revolute joint limit (a full turn; 1e-4 of it above, for
#: limits written as a rounded 2π)
MAX_ANGLE = 2 * math.pi * (1 + 1e-4)
#: Floors of a monitored system (a monitor's system below them cannot protect): a radius
#: below MIN_RADIUS under-covers any industrial arm's link (0.007 written for 0.07, or the
#: paper's d uncompensated, r = 0); df below MIN_THRESHOLD leaves no distance to stiffen in
#: (df = 0 stiffens only at contact).
MIN_RADIUS = 0.02  # m
MIN_THRESHOLD = 0.02  # m
#: The names that waive a bound.
PLAUSIBILITY_NAMES = ("left", "right", "base_left", "base_right", "mounting", "radius",
                      "threshold", "links")


def chain_length(arm) -> float:
    """Sum of the lengths of an arm's joint offsets and its tool offset, m (an upper bound
    on its reach from its base)."""
    if arm.kind == "dh":
        offsets = float(np.sum(np.abs(arm.d)) + np.sum(np.abs(arm.a)))
    else:
        offsets = float(np.sum(np.linalg.norm(np.asarray(arm.origins)[:, :3, 3], axis=1)))
    return offsets + float(np.linalg.norm(np.asarray(arm.tool)[:3, 3]))


def _arm(arm, side: str) -> str | None:
    length = chain_length(arm)
    if length > MAX_ARM_LENGTH:
        return (f"the {side} arm is {length:g} m long (joint offsets + tool), above the "
                f"plausible {MAX_ARM_LENGTH:g} m (lengths are in m: millimetres given?)")
    if arm.kind == "dh":
        for key in ("alpha", "theta_offset"):
            v = np.asarray(getattr(arm, key), dtype=np.float64)
            if v.size and float(np.abs(v).max()) > MAX_ANGLE:
                j = int(np.argmax(np.abs(v))) + 1
                return (f"the {side} arm's DH {key} of joint {j} is {float(v[j - 1]):g} rad, "
                        f"beyond a full turn (angles are in rad: degrees given?)")
    revolute = ~np.asarray(arm.prismatic, dtype=bool)
    for key in ("lower", "upper"):
        v = np.asarray(getattr(arm, key), dtype=np.float64)
        bad = revolute & np.isfinite(v) & (np.abs(v) > MAX_ANGLE)
        if bad.any():
            j = int(np.argmax(bad)) + 1
            return (f"the {side} arm's {key} limit of joint {j} is {float(v[j - 1]):g} rad, "
                    f"beyond a full turn (angles are in rad: degrees given?)")
    return None


def implausible(system) -> dict[str, str]:
    """The values of ``system`` beyond their plausibility bound: {name: what is wrong}
    (empty if none).

    ``system``: a :class:`dualarm.distance.system.DualArmSystem` (read: ``left``,
    ``right``, ``base_left``, ``base_right``, ``radii`` and ``links`` (every compensation
    and link radius, m), ``threshold``). The names are those of
    :data:`PLAUSIBILITY_NAMES` (a base under its own name; ``"mounting"`` waives both).
    """
    out: dict[str, str] = {}
    for side in ("left", "right"):
        why = _arm(getattr(system, side), side)
        if why:
            out[side] = why
    for name in ("base_left", "base_right"):
        off = float(np.linalg.norm(np.asarray(getattr(system, name))[:3, 3]))
        if off > MAX_MOUNT_OFFSET:
            out[name] = (f"the {name.removeprefix('base_')} arm's base is {off:g} m from "
                         f"O_base, above the plausible {MAX_MOUNT_OFFSET:g} m (lengths are in "
                         f"m: millimetres given?)")
    r = float(np.max(system.radii))
    if r > MAX_RADIUS and system.links is None:   # a per-link system's are for views only
        out["radius"] = (f"a radius of {r:g} m is above the plausible {MAX_RADIUS:g} m "
                         "(lengths are in m: millimetres given?)")
    for side, caps in zip(("left", "right"), system.links or (), strict=False):
        for c in caps:
            far = max(float(np.linalg.norm(c.start)), float(np.linalg.norm(c.end)))
            if c.radius > MAX_RADIUS or far > MAX_ARM_LENGTH:
                what = (f"radius {c.radius:g} m is above the plausible {MAX_RADIUS:g} m"
                        if c.radius > MAX_RADIUS else
                        f"segment end {far:g} m from its frame is beyond the plausible "
                        f"{MAX_ARM_LENGTH:g} m")
                out.setdefault("links", f"the {side} link {c.link!r}: {what} (lengths are "
                               "in m: millimetres given?)")
    if system.threshold > MAX_THRESHOLD:
        out["threshold"] = (f"the threshold df = {system.threshold:g} m is above the "
                            f"plausible {MAX_THRESHOLD:g} m (lengths are in m: millimetres "
                            "given?)")
    return out


def unprotective(system) -> dict[str, str]:
    """What makes ``system`` unable to protect as a monitor's system: {name: why}; df below
    :data:`MIN_THRESHOLD`, a key-segment radius below :data:`MIN_RADIUS`, a per-link
    system's link radius below it (``"links"``; a fit that proves one adds the waiver)."""
    out: dict[str, str] = {}
    if system.threshold < MIN_THRESHOLD:
        out["threshold"] = (f"the threshold df = {system.threshold:g} m is below "
                            f"{MIN_THRESHOLD:g} m: the monitor would stiffen only at or just "
                            "before contact")
    if system.links is None:
        r = float(np.min(system.radii))
        if r < MIN_RADIUS:
            out["radius"] = (f"a radius of {r:g} m is below {MIN_RADIUS:g} m: it does not "
                             "cover an arm's link (dc = d - 2r would read the arms farther "
                             "apart than their housings are)")
    else:
        small = [(side, c) for side, caps in zip(("left", "right"), system.links, strict=True)
                 for c in caps if c.radius < MIN_RADIUS]
        if small:
            side, c = min(small, key=lambda x: x[1].radius)
            out["links"] = (f"the {side} link {c.link!r} has a radius of {c.radius:g} m, below "
                            f"{MIN_RADIUS:g} m: a slip (0.007 for 0.07) unless a fit proved "
                            "it")
    return out


def waivers_needed(system) -> dict[str, str]:
    """The names ``system`` must be built with (``allow_out_of_range``) to be built and
    monitored: :func:`implausible` and :func:`unprotective`, {name: why}. A fit adds them to
    what it returns (its values are proven, not typed); a log's recorded system is read
    back with them."""
    return {**unprotective(system), **implausible(system)}


def waived(name: str, allow) -> bool:
    """Whether ``allow`` (names) waives the bound of ``name`` (``"mounting"`` waives both
    bases)."""
    return name in allow or (name.startswith("base_") and "mounting" in allow)
