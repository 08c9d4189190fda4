"""TOML system description: load, validate, dump.

A config file overrides any part of a preset (default: the paper preset,
:meth:`DualArmSystem.paper`; ``[system] preset = "..."`` picks another one from
:data:`dualarm.geometry.presets.PRESETS`); what it does not name keeps the preset's value. Lengths
are in metres; angles are in degrees in the file, in keys that end in ``_deg``, and
converted to radians once, here.

Layout (every key optional)::

    radius = 0.07              # m, or a 2 x 4 array: left AB..DE, right A'B'..D'E'
    threshold = 0.2            # m, df
    pairs = "paper"            # "paper", "all", or [[left, right], ...] segment indices
    allow_out_of_range = []    # keys whose plausibility bound is waived, e.g. ["radius"]
    model = "key-segments"     # or "per-link" (then [[links.left]] / [[links.right]])
    refine_band = inf          # m, per-link: pairs are refined below df + refine_band
    skip_pairs = []            # per-link: [[left link, right link], ...] not checked, e.g.
                               # [["lbr_link_0", "lbr_link_1"], ...]: shoulder pairs only,
                               # proven farther apart than df (else refused)

    [[links.left]]             # per-link model, one table per link (written by dualarm fit
    link = "link_1"            # --model per-link; docs/concepts/geometry.md)
    frame = 1                  # the chain frame the link is rigid in
    start = [0, 0, 0.1]        # m: the capsule's segment and radius, in that frame
    end = [0, 0, 0.3]
    radius = 0.08
    segment = 1                # key segment it belongs to (0 = AB .. 3 = DE), for names
    hull = [[...], ...]        # optional: vertices of a polytope around the link (m)
    hull_slack = 1e-06         # m, subtracted from every distance to the polytope

    [system]
    preset = "paper"           # the base the rest of the file overrides

    [mounting]                 # eqs. (1)-(2) + the mounting tilt (docs/concepts/model.md)
    L = 0.3341                 # m
    theta_deg = 45.0
    tilt_deg = 90.0

    base_left = [[...], ...]   # or give the 4 x 4 transforms O_base -> arm base directly
    base_right = [[...], ...]  # (top-level keys; a file gives these or [mounting])

    [left]                     # and [right]: the arm's DH table, or a URDF chain:
                               # urdf = "robot.urdf" (relative: to this file's folder),
                               # base_link, tip_link, key_links, package_dirs, tool
    d = [0.34, 0, 0.4, 0, 0.4, 0, 0]
    a = [0, 0, 0, 0, 0, 0, 0]
    alpha_deg = [-90, 90, 90, -90, -90, 90, 0]
    theta_offset_deg = [0, 0, 0, 0, 0, 0, 0]
    lower_deg = [-170, -120, -170, -120, -170, -120, -175]
    upper_deg = [170, 120, 170, 120, 170, 120, 175]
    tool_length = 0.2          # m, tool = Tz(tool_length); or tool = 4 x 4 transform

    [monitor]  policy, k_safe, k_stiff, band, width, rate,   (MonitorSettings)
               reaction_time, brake_decel, margin, rep_distance, rep_full, rep_force,
               rep_damping, rep_rate, stop_distance, hold_time, stop_speed
    [service]  listen, timeout, idle, log_queue, allow_remote, status_interval,
               fault_hold
    [sim]      hand_stiffness, ..., joint_damping, armature  (SimSettings)

Every value of every section goes through one checker (:func:`check_value`), driven by
the :class:`Key` metadata of the section's frozen dataclass: booleans and strings are not
numbers, values have hard bounds (e.g. >= 0) and *plausibility* bounds that catch unit
mistakes: too large (an arm longer than 5 m, a radius above 0.5 m, a watchdog timeout above
1 s: millimetres for metres, milliseconds for seconds) and too small (a radius below
0.02 m, which under-covers any arm link: 0.007 written for 0.07; a threshold below 0.02 m,
which leaves no distance to stiffen in, e.g. ``threshold = 0``; radians in a ``*_deg`` key:
every value of ``alpha_deg``, ``lower_deg``, ``upper_deg``, ``[mounting] theta_deg`` or
``tilt_deg`` within ±2π while some is not 0, not ``theta_offset_deg``, where a calibration
offset of a degree or two is as common; a joint limit beyond ±360°). A value beyond a
plausibility bound is rejected with the unit named unless its key is listed in
``allow_out_of_range`` (``"radius"``, ``"threshold"``, ``"left"`` / ``"right"`` for the
arms' lengths and angles, ``"mounting"``, ``"service.timeout"``, ...; a name that is no key
is refused). ``[service] listen`` must be ``HOST:PORT`` (IPv6 ``[::1]:PORT``).

The checked sections are in :attr:`Config.monitor`, :attr:`Config.service`,
:attr:`Config.sim` (defaults filled in) and, as written in the file, in
:attr:`Config.sections` (what the modules that own them read).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.geometry import presets as P
from dualarm.model.arm import Arm
from dualarm.model.paper import PAPER_L, PAPER_MOUNT_TILT, PAPER_THETA, iiwa7, paper_base_transforms
from dualarm.model.plausible import (
    MAX_ANGLE,
    MAX_MOUNT_OFFSET,
    MAX_RADIUS,
    MAX_THRESHOLD,
    MIN_RADIUS,
    MIN_THRESHOLD,
    PLAUSIBILITY_NAMES,
    implausible,
    waived,
)
from dualarm.model.transforms import trans
from dualarm.monitor.policy import MAX_FAULT_HOLD
from dualarm.names import POLICIES, SETPOINT_MODES

__all__ = ["Config", "Key", "MonitorSettings", "ServiceSettings", "SimSettings",
           "build_settings", "check_value", "config_to_toml", "load_config", "parse_config"]

#: Plausibility bounds (SI) beyond which a value is taken for a unit mistake: those of a
#: system (an arm's length, a base's offset, radii, df, angles) are
#: :mod:`dualarm.model.plausible`'s, the same for a file and for Python.
MAX_TIMEOUT = 1.0  # s
#: The largest config file read (bytes): a fitted per-link system is about 100 kB.
MAX_CONFIG_BYTES = 16 << 20
#: Degree keys whose values are tens of degrees: all within ±DEG_KEY_RADIANS_MAX (and not
#: all 0) is taken for radians written into them.
DEGREE_KEYS = ("alpha_deg", "lower_deg", "upper_deg", "theta_deg", "tilt_deg")
DEG_KEY_RADIANS_MAX = 2 * math.pi
#: A joint limit beyond this (deg) is implausible (more than a full turn either way).
MAX_JOINT_LIMIT_DEG = math.degrees(MAX_ANGLE)

_TOP_KEYS = {"radius", "threshold", "pairs", "mounting", "base_left", "base_right", "left",
             "right", "system", "allow_out_of_range", "model", "refine_band", "links",
             "skip_pairs"}
_SECTIONS = ("monitor", "service", "sim")
_MOUNT_KEYS = {"L", "theta_deg", "tilt_deg"}
#: The mounting's angles: each may be waived alone (``"mounting.tilt_deg"``: a real tilt of
#: a few degrees looks like radians) without waiving the check of L.
_MOUNT_ANGLE_KEYS = ("theta_deg", "tilt_deg")
_ARM_KEYS = {"d", "a", "alpha_deg", "theta_offset_deg", "lower_deg", "upper_deg", "tool",
             "tool_length"}
_URDF_KEYS = {"urdf", "base_link", "tip_link", "key_links", "package_dirs", "tool",
              "tool_length", "geometry_sha256"}


@dataclass(frozen=True)
class Key:
    """How one config value is checked.

    kind : "number", "int", "bool", "str" or "choice"
    unit : SI unit named in messages ("m", "s", "N/m", ...)
    lo : hard lower bound (inclusive; ``lo_open``: exclusive)
    hi : plausibility upper bound (waived by ``allow_out_of_range``)
    low : plausibility lower bound (waived by ``allow_out_of_range``); ``low_why``: what a
        smaller value means, for the message
    finite : whether inf is refused
    choices : the allowed strings of a "choice"
    doc : what the value means, for docs/reference/config.md
    """

    kind: str = "number"
    unit: str = ""
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    choices: tuple[str, ...] = ()
    finite: bool = True
    low: float | None = None
    low_why: str = ""
    doc: str = ""


def _where(source: str, where: str) -> str:
    return f"{source}: {where}"


def check_value(value, key: Key, where: str, *, source: str = "config",
                allow: Collection[str] = ()):
    """Check one value against ``key``; return it converted (float, int, bool or str).

    ``where`` names it in messages (``"[service] timeout"``); ``allow``: the names of
    ``allow_out_of_range`` (plausibility bounds waived). Raises ValueError, one line,
    starting with ``source``.
    """
    loc = _where(source, where)
    if key.kind in ("number", "int"):
        v = _number(value, key, loc)
        _check_bounds(v, key, loc, where_key(where), allow)
        return v
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{loc} must be true or false, got {_show(value)}")
        return value
    if key.kind in ("str", "choice"):
        if not isinstance(value, str):
            raise ValueError(f"{loc} must be a string, got {_show(value)}")
        if key.kind == "choice" and value not in key.choices:
            raise ValueError(f"{loc} must be one of {list(key.choices)}, got {value!r}")
        return value
    raise AssertionError(key.kind)  # pragma: no cover


def _number(value, key: Key, loc: str) -> float | int:
    """``value`` as the float (or int) of a "number" (or "int") key; finite unless the key
    takes inf."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                         np.floating)):
        what = "a number" if key.kind == "number" else "an integer"
        unit = f" (in {key.unit})" if key.unit else ""
        raise ValueError(f"{loc} must be {what}{unit}, got {_show(value)}")
    if key.kind == "int" and not isinstance(value, (int, np.integer)):
        raise ValueError(f"{loc} must be an integer, got {value!r}")
    v = float(value) if key.kind == "number" else int(value)
    if math.isnan(v) or (key.finite and math.isinf(v)):
        raise ValueError(f"{loc} must be finite, got {v}")
    return v


def _check_bounds(v: float, key: Key, loc: str, name: str, allow: Collection[str]) -> None:
    """The hard lower bound, then the plausibility bounds (waived when ``name`` is in
    ``allow``)."""
    if key.lo is not None and (v < key.lo or (key.lo_open and v == key.lo)):
        op = ">" if key.lo_open else ">="
        raise ValueError(f"{loc} must be {op} {key.lo:g}{_unit(key)}, got {v:g}")
    if name in allow:
        return
    waive = f'add "{name}" to allow_out_of_range to accept it'
    if key.hi is not None and v > key.hi:
        raise ValueError(
            f"{loc} = {v:g}{_unit(key)} is above the plausible {key.hi:g}{_unit(key)} "
            f"(values are in {key.unit or 'SI units'}: a unit mistake?); {waive}")
    if key.low is not None and v < key.low:
        why = f" ({key.low_why})" if key.low_why else ""
        raise ValueError(f"{loc} = {v:g}{_unit(key)} is below the plausible "
                         f"{key.low:g}{_unit(key)}{why}; {waive}")


def _check_degrees(values, where: str, source: str, allow: Collection[str]) -> None:
    """Radians written into a degree key (:data:`DEGREE_KEYS`): every value within
    ±DEG_KEY_RADIANS_MAX and some value not 0. ``values`` in degrees as written."""
    v = np.abs(np.asarray(values, dtype=np.float64)).ravel()
    v = v[np.isfinite(v)]
    name = where_key(where)
    if v.size and 0 < float(v.max()) <= DEG_KEY_RADIANS_MAX and name not in allow:
        raise ValueError(
            f"{_where(source, where)}: every value is within ±{DEG_KEY_RADIANS_MAX:.4g} "
            f"(largest {float(v.max()):g}): radians in a degree key? (*_deg keys are in "
            f'degrees, e.g. 90 for a right angle); add "{name}" to allow_out_of_range to '
            "accept it")


def where_key(where: str) -> str:
    """``"[service] timeout"`` -> ``"service.timeout"``; ``"radius"`` -> ``"radius"``;
    ``"[left] d"`` -> ``"left"`` (the name used in ``allow_out_of_range``)."""
    if where.startswith("["):
        sec, _, rest = where[1:].partition("]")
        if sec in ("left", "right", "mounting"):
            return sec
        return f"{sec}.{rest.strip()}" if rest.strip() else sec
    return where.split("[")[0].strip()


def _unit(key: Key) -> str:
    return f" {key.unit}" if key.unit else ""


def _show(value) -> str:
    kind = type(value).__name__
    return f"{value!r} ({'boolean' if isinstance(value, bool) else kind})"


def _k(default, **kw):
    return field(default=default, metadata={"key": Key(**kw)})


@dataclass(frozen=True)
class MonitorSettings:
    """``[monitor]``: the stiffness policy (dualarm.monitor.StiffnessPolicy; the same
    names, units and defaults; the policy's own cross-checks, e.g. rep_distance >
    rep_full, are applied by :func:`parse_config`)."""

    policy: str = _k("paper", kind="choice", choices=POLICIES,
        doc="stiffness policy (docs/guides/simulation.md, policies)")
    k_safe: float = _k(100.0, unit="N/m", lo=0.0, hi=1e5,
        doc="stiffness per axis while safe (the paper's 100 N/m)")
    k_stiff: float = _k(3000.0, unit="N/m", lo=0.0, hi=1e5,
        doc="stiffness per axis when detected or at a fault (the paper's 3000 N/m)")
    band: float = _k(0.02, unit="m", lo=0.0, hi=1.0,
        doc="hysteresis band above df (`hysteresis`, `speed-aware`, `combined`)")
    width: float = _k(0.05, unit="m", lo=0.0, hi=1.0,
        doc="ramp width above df (`smooth`, `combined`)")
    rate: float = _k(30000.0, unit="N/m/s", lo=0.0,
        doc="largest change of the commanded stiffness per second (`smooth`, `combined`)")
    reaction_time: float = _k(0.1, unit="s", lo=0.0, hi=2.0,
        doc="T_r of the speed-aware threshold: measurement to the robots' reaction")
    brake_decel: float = _k(2.0, unit="m/s^2", lo=0.0, lo_open=True, hi=100.0,
        doc="deceleration a of the closing motion once the robots react (stopping "
        "distance v²/2a)")
    margin: float = _k(0.0, unit="m", lo=0.0, hi=1.0,
        doc="extra distance C added to the speed-aware threshold")
    rep_distance: float = _k(0.30, unit="m", lo=0.0, hi=2.0,
        doc="dc at which the repulsion force starts")
    rep_full: float = _k(0.05, unit="m", lo=0.0, hi=2.0,
        doc="dc at which the repulsion reaches `rep_force`")
    rep_force: float = _k(100.0, unit="N", lo=0.0, hi=1000.0,
        doc="largest repulsion force on each arm")
    rep_damping: float = _k(200.0, unit="N s/m", lo=0.0, hi=1e4,
        doc="damping of the closing speed along the witness direction")
    rep_rate: float = _k(2000.0, unit="N/s", lo=0.0, hi=1e6,
        doc="largest change of the repulsion force vector per second")
    stop_distance: float = _k(0.10, unit="m", lo=0.0, hi=1.0,
        doc="protective stop when dc falls below it while closing")
    hold_time: float = _k(1.0, unit="s", lo=0.0, hi=3600.0,
        doc="shortest time a protective stop is held")
    stop_speed: float = _k(0.005, unit="m/s", lo=0.0, hi=1.0,
        doc="dc counts as falling when the closing speed exceeds this")


@dataclass(frozen=True)
class ServiceSettings:
    """``[service]``: the UDP monitor service (dualarm monitor; ``timeout`` and ``idle``
    also for dualarm ros2, whose watchdog follows each stream where the file has no
    ``timeout``; ``fault_hold`` also for dualarm ros2 and replay, whose default is
    dualarm.monitor.DEFAULT_FAULT_HOLD)."""

    listen: str = _k("127.0.0.1:47474", kind="str",
        doc="HOST:PORT the monitor binds (port 0: any free port)")
    timeout: float = _k(0.005, unit="s", lo=0.0, lo_open=True, hi=MAX_TIMEOUT,
        doc="watchdog: an arm whose last joint state is older than this is `fault` (stiff)")
    idle: float = _k(1.0, unit="s", lo=0.0, lo_open=True, hi=3600.0,
        doc="watchdog ticks stop when neither arm was heard for this long")
    log_queue: int = _k(120_000, kind="int", lo=1,
        doc="capacity of the log queue in rows (a full queue is counted and reported)")
    allow_remote: bool = _k(False, kind="bool",
        doc="bind to a non-loopback address (needs keys)")
    status_interval: float = _k(1.0, unit="s", lo=0.0, lo_open=True, hi=3600.0,
        doc="period of the status line on stderr")
    fault_hold: float = _k(0.25, unit="s", lo=0.0, hi=MAX_FAULT_HOLD,
        doc="a fault keeps the stiff command at least this long after it clears (at most "
            "10 s, not waivable: a log records it and its replay takes the same bound)")


@dataclass(frozen=True)
class SimSettings:
    """``[sim]``: the MuJoCo simulation (dualarm.sim.options.SIM_KEYS)."""

    hand_stiffness: float = _k(500.0, unit="N/m", lo=0.0, hi=1e5,
        doc="stiffness of the tester's hand")
    hand_damping: float = _k(30.0, unit="N s/m", lo=0.0, hi=1e4,
        doc="damping of the tester's hand")
    hand_f_max: float = _k(60.0, unit="N", lo=0.0, lo_open=True, finite=False,
        doc="largest force the tester exerts (inf: unbounded)")
    zeta: float = _k(0.7, lo=0.0, hi=10.0,
        doc="damping ratio of the Cartesian impedance")
    null_damping: float = _k(2.0, unit="N m s/rad", lo=0.0,
        doc="joint damping in the null space")
    null_stiffness: float = _k(5.0, unit="N m/rad", lo=0.0,
        doc="posture spring towards the initial joint angles, in the null space")
    tau_home: float = _k(1.0, unit="s", lo=0.0, hi=3600.0,
        doc="relaxation time of the set point back to the initial one (`continuous`)")
    setpoint: str = _k("continuous", kind="choice",
                       choices=SETPOINT_MODES,
        doc="impedance set point: `continuous` (shifted so the force does not jump "
        "at a switch) or `fixed`")
    joint_damping: float = _k(0.5, unit="N m s/rad", lo=0.0,
        doc="MuJoCo joint damping")
    armature: float = _k(0.1, unit="kg m^2", lo=0.0,
        doc="MuJoCo joint armature (rotor inertia)")


#: The checked sections and their settings records.
SETTINGS = {"monitor": MonitorSettings, "service": ServiceSettings, "sim": SimSettings}


def build_settings(cls, table, *, section: str, source: str = "config",
                   allow: Collection[str] = ()):
    """Build the frozen settings dataclass ``cls`` from a config table, every value checked
    by :func:`check_value` (unknown keys rejected, defaults filled in)."""
    if not isinstance(table, dict):
        raise ValueError(f"{source}: [{section}] must be a table, got {_show(table)}")
    keys = {f.name: f.metadata["key"] for f in fields(cls)}
    _unknown(table, set(keys), f"[{section}]", source)
    return cls(**{name: check_value(v, keys[name], f"[{section}] {name}", source=source,
                                    allow=allow) for name, v in table.items()})


def settings_table(settings) -> dict:
    """The settings as a plain table (every key, defaults included)."""
    return {f.name: getattr(settings, f.name) for f in fields(settings)}


@dataclass(frozen=True)
class Config:
    """A loaded configuration.

    system : the DualArmSystem
    sections : the ``[monitor]``, ``[service]``, ``[sim]`` tables as given in the file
        (checked), for the modules that own them
    monitor, service, sim : the same sections as checked dataclasses, defaults filled in
    preset : name of the preset the file overrides
    allow_out_of_range : the file's ``allow_out_of_range`` (keys whose plausibility bounds
        are waived)
    """

    system: DualArmSystem
    sections: dict[str, dict] = field(default_factory=dict)
    monitor: MonitorSettings = field(default_factory=MonitorSettings)
    service: ServiceSettings = field(default_factory=ServiceSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    preset: str = "paper"
    allow_out_of_range: frozenset[str] = frozenset()


def _unknown(keys, allowed, where: str, source: str) -> None:
    extra = sorted(set(keys) - set(allowed))
    if extra:
        raise ValueError(f"{source}: unknown key(s) {extra} in {where}; expected some of "
                         f"{sorted(allowed)}")


def _numbers(value, where: str, source: str, *, unit: str = "", lo=None, hi=None,
             allow: Collection[str] = (), finite: bool = True) -> np.ndarray:
    """A number or a (nested) list of numbers, each checked by :func:`check_value`."""
    key = Key(unit=unit, lo=lo, hi=hi, finite=finite)
    if isinstance(value, (list, tuple)):
        out = [_numbers(v, where, source, unit=unit, lo=lo, hi=hi, allow=allow, finite=finite)
               for v in value]
        try:
            return np.array(out, dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{source}: {where} is a ragged array") from exc
    if isinstance(value, np.ndarray):
        return _numbers(value.tolist(), where, source, unit=unit, lo=lo, hi=hi, allow=allow,
                        finite=finite)
    return np.asarray(check_value(value, key, where, source=source, allow=allow))


def _tool(table: dict, base_tool, name: str, source: str, allow) -> np.ndarray:
    if "tool" in table and "tool_length" in table:
        raise ValueError(f"{source}: [{name}] gives both `tool` and `tool_length`; use one")
    if "tool" in table:
        return _numbers(table["tool"], f"[{name}] tool", source)
    if "tool_length" in table:
        return trans(0.0, 0.0, float(_numbers(table["tool_length"], f"[{name}] tool_length",
                                                source, unit="m")))
    return base_tool


def _resolve(path: str, base_dir: Path | None) -> str:
    """``path`` as an absolute path: relative to ``base_dir`` (the file's folder), else to
    the working directory. Absolute, so that what ``config --show`` writes of the system
    names the same file wherever it is read from."""
    p = Path(path).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    return os.path.abspath(p)


def _arm_from_urdf(table: dict, name: str, source: str, allow,
                   base_dir: Path | None) -> Arm:
    _unknown(table, _URDF_KEYS, f"[{name}]", source)
    for k in ("urdf", "base_link", "tip_link"):
        if k not in table:
            raise ValueError(f"{source}: [{name}] reads a URDF: `{k}` is required")
        check_value(table[k], Key(kind="str"), f"[{name}] {k}", source=source)
    pkg = table.get("package_dirs", [])
    if not isinstance(pkg, list) or not all(isinstance(p, str) for p in pkg):
        raise ValueError(f"{source}: [{name}] package_dirs must be a list of strings")
    key_links = table.get("key_links")
    if key_links is not None:
        if not isinstance(key_links, list) or len(key_links) != 5:
            raise ValueError(f"{source}: [{name}] key_links must be a list of 5 entries "
                             "(a link name or [link name, [x, y, z]])")
        key_links = [k if isinstance(k, str) else (k[0], tuple(_numbers(
            k[1], f"[{name}] key_links", source, unit="m"))) for k in key_links]
    tool = _tool(table, None, name, source, allow)
    src = {"urdf": _resolve(table["urdf"], base_dir), "base_link": table["base_link"],
           "tip_link": table["tip_link"]}
    if key_links is not None:
        src["key_links"] = [k if isinstance(k, str) else [k[0], list(k[1])]
                            for k in key_links]
    if pkg:
        src["package_dirs"] = [_resolve(p, base_dir) for p in pkg]
    if tool is not None:
        src["tool"] = [[float(v) for v in row] for row in tool]
    try:
        arm = Arm.from_urdf(src["urdf"], src["base_link"], src["tip_link"],
                            key_links=key_links, tool=tool,
                            package_dirs=tuple(src.get("package_dirs", ())), name=name)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{source}: [{name}]: {exc}") from exc
    want = table.get("geometry_sha256")
    if want is not None:
        check_value(want, Key(kind="str"), f"[{name}] geometry_sha256", source=source)
        got = arm.geometry_sha256()
        if got != want:
            raise ValueError(
                f"{source}: [{name}] the URDF {src['urdf']} or its meshes changed since this "
                f"file was written (geometry_sha256 {got[:12]}... instead of {want[:12]}...): "
                "radii or links fitted to the old geometry may not cover the new one; re-run "
                "`dualarm fit` (or delete the geometry_sha256 line to accept the change)")
    return arm


def _arm_from_table(table: dict, base: Arm, name: str, source: str, allow: Collection[str]) -> Arm:
    _unknown(table, _ARM_KEYS, f"[{name}]", source)

    def get(key, default, deg=False, unit="m"):
        if key not in table:
            return default
        v = _numbers(table[key], f"[{name}] {key}", source, unit="deg" if deg else unit,
                     finite=key not in ("lower_deg", "upper_deg"))
        if key in DEGREE_KEYS:
            _check_degrees(v, f"[{name}] {key}", source, allow)
        if key in ("lower_deg", "upper_deg") and name not in allow:
            big = np.abs(np.asarray(v, dtype=np.float64))
            big = big[np.isfinite(big)]
            if big.size and float(big.max()) > MAX_JOINT_LIMIT_DEG:
                raise ValueError(
                    f"{source}: [{name}] {key}: {float(big.max()):g} deg is beyond the "
                    f"plausible ±{MAX_JOINT_LIMIT_DEG:.4g} deg of a joint limit (values are in "
                    f'degrees); add "{name}" to allow_out_of_range to accept it')
        return np.radians(v) if deg else v

    tool = _tool(table, base.tool, name, source, allow)
    if not all(hasattr(base, k) for k in ("d", "a", "alpha")):
        base = iiwa7(name=name)  # the base preset's arm is not a DH table: Table 1's
    kw = dict(d=get("d", base.d), a=get("a", base.a),
              alpha=get("alpha_deg", base.alpha, deg=True),
              theta_offset=get("theta_offset_deg", base.theta_offset, deg=True),
              lower=get("lower_deg", base.lower, deg=True),
              upper=get("upper_deg", base.upper, deg=True))
    lo, up = np.asarray(kw["lower"]), np.asarray(kw["upper"])
    if lo.shape == up.shape and np.any(lo > up):
        j = int(np.argmax(lo > up))
        where = " and ".join(k for k in ("lower_deg", "upper_deg") if k in table) or "limits"
        raise ValueError(f"{source}: [{name}] {where}: joint {j + 1} has lower "
                         f"{math.degrees(lo[j]):g} deg above upper {math.degrees(up[j]):g} deg")
    try:
        arm = Arm.from_dh(**kw, tool=tool, name=name)
    except ValueError as exc:
        raise ValueError(f"{source}: [{name}]: {exc}") from exc
    return arm


def parse_config(data: dict, *, source: str = "config",
                 base_dir: str | Path | None = None,
                 default_preset: str = P.DEFAULT_PRESET) -> Config:
    """Build a :class:`Config` from a parsed TOML table, over a preset.

    ``base_dir``: folder that relative URDF paths are resolved from. ``default_preset``:
    the base when the table has no ``[system] preset`` (default
    :data:`dualarm.geometry.presets.DEFAULT_PRESET`, the default system of every
    command). Raises ValueError (one line) naming ``source`` and the key at fault.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a table at the top level")
    _unknown(data, _TOP_KEYS | set(_SECTIONS), "the top level", source)
    allow = _allow_list(data, source)
    preset_name, preset = _preset_of(data, source, default_preset)
    kw = {**_mounting_kw(data, source, allow), **_placement_kw(data, source, allow)}
    kw.update(_links_model(data, source, allow))
    kw.update(_arms_kw(data, preset.system, source, allow,
                       Path(base_dir) if base_dir is not None else None))
    system = _checked_system(preset.system, kw, source, allow)
    if system.model != "per-link":
        given = [k for k in ("refine_band", "skip_pairs") if k in data]
        if given:
            raise ValueError(f'{source}: {given[0]} belongs to the per-link model; this system '
                             'has key segments (model = "per-link" and [[links.*]], or a '
                             "per-link preset)")
    sections, settings = _settings(data, preset, source, allow)
    return Config(system=system, sections=sections, preset=preset_name,
                  allow_out_of_range=allow, **settings)


def _allow_list(data: dict, source: str) -> frozenset[str]:
    """``allow_out_of_range``: the keys whose plausibility bounds are waived."""
    allow_list = data.get("allow_out_of_range", [])
    if not isinstance(allow_list, list) or not all(isinstance(a, str) for a in allow_list):
        raise ValueError(f"{source}: allow_out_of_range must be a list of key names, got "
                         f"{_show(allow_list)}")
    names = (_TOP_KEYS - {"system", "allow_out_of_range"}) | {
        f"{sec}.{f.name}" for sec, cls in SETTINGS.items() for f in fields(cls)} | {
        f"mounting.{k}" for k in _MOUNT_ANGLE_KEYS}
    unknown = sorted(set(allow_list) - names)
    if unknown:   # a misspelt waiver waives nothing: say so instead of ignoring it
        raise ValueError(f"{source}: allow_out_of_range names no key: {unknown}; expected "
                         f'e.g. "radius", "threshold", "left", "mounting", "service.timeout"')
    return frozenset(allow_list)


def _table(data: dict, name: str, source: str) -> dict:
    """The table ``[name]`` of ``data`` ({} when absent)."""
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise ValueError(f"{source}: [{name}] must be a table, got {_show(table)}")
    return table


def _preset_of(data: dict, source: str, default_preset: str) -> tuple[str, P.Preset]:
    """``[system] preset`` (default ``default_preset``) and the preset it names."""
    sys_table = _table(data, "system", source)
    _unknown(sys_table, {"preset"}, "[system]", source)
    name = check_value(sys_table.get("preset", default_preset),
                       Key(kind="choice", choices=tuple(P.PRESETS)), "[system] preset",
                       source=source)
    try:
        return name, P.preset(name)
    except ValueError as exc:
        raise ValueError(f"{source}: [system] preset: {exc}") from exc


def _mounting_kw(data: dict, source: str, allow: Collection[str]) -> dict:
    """``base_left``/``base_right`` of ``[mounting]`` (eqs. 1-2; {} when absent)."""
    mount = _table(data, "mounting", source)
    _unknown(mount, _MOUNT_KEYS, "[mounting]", source)
    if not mount:
        return {}
    given = [k for k in ("base_left", "base_right") if k in data]
    if given:  # one of them would be ignored: say so instead
        raise ValueError(f"{source}: the mounting is given twice, by [mounting] and by "
                         f"{' and '.join(given)}: keep one (what `dualarm config --show` "
                         "writes has base_left/base_right; delete them to use [mounting])")
    mk = {}
    for k, v in mount.items():
        key = (Key(unit="m", lo=0.0, hi=MAX_MOUNT_OFFSET) if k == "L" else Key(unit="deg"))
        mk[k] = check_value(v, key, f"[mounting] {k}", source=source, allow=allow)
        if k in DEGREE_KEYS:
            if f"mounting.{k}" not in allow:
                try:
                    _check_degrees(mk[k], f"[mounting] {k}", source, allow)
                except ValueError as exc:
                    raise ValueError(f'{exc} (or "mounting.{k}", this angle alone, if '
                                     f"{mk[k]:g} deg is meant)") from None
            if abs(mk[k]) > MAX_JOINT_LIMIT_DEG:
                raise ValueError(f"{source}: [mounting] {k} = {mk[k]:g} deg is beyond a full "
                                 "turn (values are in degrees)")
    T_l, T_r = paper_base_transforms(
        L=mk.get("L", PAPER_L),
        theta=math.radians(mk.get("theta_deg", math.degrees(PAPER_THETA))),
        tilt=math.radians(mk.get("tilt_deg", math.degrees(PAPER_MOUNT_TILT))))
    return {"base_left": T_l, "base_right": T_r}


#: ``radius`` and ``threshold``: m, >= 0, within the plausibility bounds.
_RADIUS_KEY = Key(unit="m", lo=0.0, hi=MAX_RADIUS, low=MIN_RADIUS,
                  low_why="it under-covers any arm link: values are in m, 0.07 is 7 cm")
_THRESHOLD_KEY = Key(unit="m", lo=0.0, hi=MAX_THRESHOLD, low=MIN_THRESHOLD,
                     low_why="the monitor would stiffen the arms only at contact")


def _placement_kw(data: dict, source: str, allow: Collection[str]) -> dict:
    """``base_left``/``base_right`` given as transforms, ``radius``, ``threshold``,
    ``pairs`` (the keys present)."""
    kw: dict = {}
    for key in ("base_left", "base_right"):
        if key in data:
            kw[key] = _numbers(data[key], key, source)
    if "radius" in data:
        r = _checked_numbers(data["radius"], _RADIUS_KEY, "radius", source, allow)
        kw["radius"] = float(r) if r.ndim == 0 else r
    if "threshold" in data:
        kw["threshold"] = float(_checked_numbers(data["threshold"], _THRESHOLD_KEY,
                                                 "threshold", source, allow))
    if "pairs" in data:
        kw["pairs"] = _pairs_value(data["pairs"], source)
    return kw


def _checked_numbers(value, key: Key, where: str, source: str,
                     allow: Collection[str]) -> np.ndarray:
    """A number or a (nested) list of numbers, each checked against ``key``."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        out = [_checked_numbers(v, key, where, source, allow) for v in value]
        try:
            return np.array(out, dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{source}: {where} is a ragged array") from exc
    return np.asarray(check_value(value, key, where, source=source, allow=allow))


def _pairs_value(pairs, source: str):
    """``pairs``: a name or a list of [left, right] integer index pairs."""
    if isinstance(pairs, str):
        return pairs
    if not isinstance(pairs, list) or not all(
            isinstance(p, list) and len(p) == 2
            and all(isinstance(i, int) and not isinstance(i, bool) for i in p)
            for p in pairs):
        raise ValueError(f"{source}: Expected `pairs` to be one of ['all', 'paper'] "
                         f"or a list of [left, right] integer index pairs in 0..3, "
                         f"got {pairs!r}")
    return pairs


def _skip_pairs_value(value, source: str) -> tuple[tuple[str, str], ...]:
    """``skip_pairs``: a list of [left link, right link] name pairs."""
    if not isinstance(value, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(n, str) and n for n in p)
            for p in value):
        raise ValueError(f"{source}: skip_pairs must be a list of [left link, right link] "
                         f"name pairs, e.g. [[\"lbr_link_1\", \"lbr_link_1\"]], got "
                         f"{_show(value)}")
    return tuple((a, b) for a, b in value)


def _links_model(data: dict, source: str, allow) -> dict:
    """``model``, ``refine_band``, ``skip_pairs`` and ``[[links.left]]``/``[[links.right]]``
    as DualArmSystem keywords (only those the file gives; a file that gives its own links
    leaves out only the pairs its ``skip_pairs`` names)."""
    from dualarm.distance.system import MODELS
    from dualarm.model.links import LinkCapsule

    kw: dict = {}
    model = data.get("model")
    if model is not None:
        model = check_value(model, Key(kind="choice", choices=MODELS), "model", source=source)
    if "refine_band" in data:
        v = data["refine_band"]
        if isinstance(v, float) and math.isinf(v) and v > 0:
            kw["refine_band"] = math.inf
        else:
            kw["refine_band"] = check_value(v, Key(unit="m", lo=0.0, hi=MAX_THRESHOLD),
                                            "refine_band", source=source, allow=allow)
    links = data.get("links")
    if links is not None and model != "per-link":
        raise ValueError(f'{source}: [[links.*]] tables need model = "per-link"')
    skip = _skip_pairs_value(data["skip_pairs"], source) if "skip_pairs" in data else None
    if model == "key-segments":
        if skip:
            raise ValueError(f'{source}: skip_pairs needs model = "per-link" (key segments: '
                             "use `pairs`)")
        kw["links"] = None
    elif model == "per-link":
        if not isinstance(links, dict) or set(links) != {"left", "right"}:
            raise ValueError(f'{source}: model = "per-link" needs [[links.left]] and '
                             "[[links.right]] tables (one per link), e.g. from `dualarm fit "
                             "--model per-link`")
        sides = []
        for side in ("left", "right"):
            rows = links[side]
            if not isinstance(rows, list) or not rows:
                raise ValueError(f"{source}: [[links.{side}]] must be a non-empty array of "
                                 "tables")
            caps = tuple(LinkCapsule.from_dict(row, where=f"{source}: [[links.{side}]] #{k + 1}")
                         for k, row in enumerate(rows))
            for k, c in enumerate(caps):
                if c.radius < MIN_RADIUS and "links" not in allow:
                    raise ValueError(
                        f"{source}: [[links.{side}]] #{k + 1} ({c.link}) radius = {c.radius:g} m "
                        f"is below the plausible {MIN_RADIUS:g} m (it under-covers any arm "
                        'link: values are in m, 0.07 is 7 cm); add "links" to '
                        "allow_out_of_range to accept it")
            sides.append(caps)
        kw["links"] = tuple(sides)
        kw["skip_pairs"] = skip or ()
    elif skip is not None:
        kw["skip_pairs"] = skip
    return kw


def _arms_kw(data: dict, base: DualArmSystem, source: str, allow: Collection[str],
             base_dir: Path | None) -> dict:
    """The ``[left]`` / ``[right]`` arms given (a DH table over the preset's, or a URDF)."""
    kw = {}
    for side in ("left", "right"):
        if side not in data:
            continue
        table = _table(data, side, source)
        if "urdf" in table:
            kw[side] = _arm_from_urdf(table, side, source, allow, base_dir)
        else:
            kw[side] = _arm_from_table(table, getattr(base, side), side, source, allow)
    return kw


def _checked_system(base: DualArmSystem, kw: dict, source: str,
                    allow: Collection[str]) -> DualArmSystem:
    """The preset's system with ``kw`` replaced; a value beyond its plausibility bound
    (:mod:`dualarm.model.plausible`) is refused in the file's words unless ``allow``
    waives it."""
    system_allow = frozenset(allow) & set(PLAUSIBILITY_NAMES)
    try:
        return base.replace(**kw, allow_out_of_range=system_allow)
    except ValueError as exc:
        first = exc
    try:  # which plausibility bound, if any, refused it
        loose = base.replace(**kw, allow_out_of_range=PLAUSIBILITY_NAMES)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc
    for name, why in implausible(loose).items():
        if not waived(name, allow):
            raise ValueError(f'{source}: {why}; add "{name}" to allow_out_of_range to '
                             "accept it") from first
    raise ValueError(f"{source}: {first}") from first  # pragma: no cover


def _settings(data: dict, preset: P.Preset, source: str, allow: Collection[str]
              ) -> tuple[dict[str, dict], dict]:
    """(the ``[monitor]``/``[service]``/``[sim]`` tables as given, in file order; their
    checked dataclasses, defaults filled in)."""
    sections, settings = {}, {}
    for name in _SECTIONS:
        table = data.get(name, preset.sections.get(name))
        if table is None:
            settings[name] = SETTINGS[name]()
            continue
        settings[name] = build_settings(SETTINGS[name], table, section=name, source=source,
                                        allow=allow)
        sections[name] = dict(table)
    _check_monitor(settings["monitor"], "monitor" in sections, source)
    if settings["service"].fault_hold > MAX_FAULT_HOLD:   # a hard bound: never waived
        raise ValueError(f"{source}: [service] fault_hold = {settings['service'].fault_hold:g}"
                         f" s is above the largest fault hold, {MAX_FAULT_HOLD:g} s (a log "
                         "records it, and its replay takes the same bound)")
    if "service" in sections:
        from dualarm._checks import split_hostport

        try:
            split_hostport(settings["service"].listen, "[service] listen")
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None
    order = [k for k in data if k in _SECTIONS]  # keep file order
    return {k: sections[k] for k in order + [k for k in sections if k not in order]}, settings


def _check_monitor(mon: MonitorSettings, given: bool, source: str) -> None:
    """k_stiff >= k_safe and, for a ``[monitor]`` table given, the policy's own
    constraints (rep_distance > rep_full, smooth: width > 0, ...)."""
    if mon.k_stiff < mon.k_safe:
        raise ValueError(f"{source}: [monitor] k_stiff ({mon.k_stiff:g} N/m) must be >= "
                         f"k_safe ({mon.k_safe:g} N/m)")
    if given:  # the defaults are StiffnessPolicy's (tests/test_config.py)
        from dualarm.monitor import StiffnessPolicy

        try:
            StiffnessPolicy.from_dict(settings_table(mon))
        except ValueError as exc:
            raise ValueError(f"{source}: [monitor] {exc}") from None


def load_config(path: str | Path | None, *, preset: str | None = None,
                default_preset: str = P.DEFAULT_PRESET) -> Config:
    """Read a TOML config file (``None``: the preset alone). Errors name the file and line.

    ``preset``: a name of :data:`dualarm.geometry.presets.PRESETS` used as the base (the file's
    ``[system] preset`` must agree if it gives one); else the file's ``[system] preset``,
    else ``default_preset`` (default :data:`dualarm.geometry.presets.DEFAULT_PRESET`, as
    on the command line).

    Returns
    -------
    Config
        ``.system`` (the DualArmSystem), ``.preset`` (its base preset's name), the
        ``[monitor]``, ``[service]`` and ``[sim]`` settings and ``.sections`` (the tables
        the file gave).

    Raises
    ------
    ValueError
        One line naming the file (and line, where there is one): a file that cannot be
        read or is not UTF-8 TOML, an unknown key or section, a value of the wrong type,
        unit or range.
    """
    if path is None:
        data: dict = {}
        source, base_dir = "preset", None
    else:
        path = Path(path)
        try:
            from dualarm._files import special_kind

            kind = special_kind(path)
            if kind:
                raise ValueError(f"cannot read config file {path}: {kind}, not a regular "
                                 "file")
            with open(path, "rb") as f:
                raw = f.read(MAX_CONFIG_BYTES + 1)
            if len(raw) > MAX_CONFIG_BYTES:
                raise ValueError(f"{path}: larger than {MAX_CONFIG_BYTES >> 20} MiB: not a "
                                 "system description")
            text = raw.decode("utf-8")
        except OSError as exc:
            raise ValueError(f"cannot read config file {path}: {exc.strerror}") from exc
        except UnicodeDecodeError as exc:   # TOML is UTF-8
            line = path.read_bytes()[:exc.start].count(b"\n") + 1
            raise ValueError(f"{path}:{line}: not UTF-8 text (byte {exc.object[exc.start]:#04x}"
                             "); a TOML file is UTF-8") from None
        if text.startswith("\ufeff"):
            raise ValueError(f"{path}: the file starts with a UTF-8 byte-order mark (bytes EF BB "
                             "BF), which TOML does not allow: save it as UTF-8 without one")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from exc
        source, base_dir = str(path), path.parent
    if preset is not None:
        given = data.get("system", {}).get("preset") if isinstance(data.get("system"),
                                                                   dict) else None
        if given is not None and given != preset:
            raise ValueError(f"{source}: [system] preset = {given!r} disagrees with "
                             f"--preset {preset}")
        data = {**data, "system": {**data.get("system", {}), "preset": preset}}
    return parse_config(data, source=source, base_dir=base_dir,
                        default_preset=default_preset)


def _degrees(v: float) -> float:
    """v (rad) in degrees: the shortest of a few nearby values whose radians (as the
    reader converts them) are v bit for bit, else the nearest (about 9 % of arbitrary
    radians have no such degree value: they read back within one ulp; an angle given in
    degrees, as in every preset, reads back exactly)."""
    dg = math.degrees(v)
    for c in (round(dg, 12), dg, math.nextafter(dg, -math.inf), math.nextafter(dg, math.inf)):
        if float(np.radians(c)) == v:
            return c
    return dg


def _arm_table(arm: Arm) -> dict:
    def deg(x):
        return [_degrees(float(v)) for v in x]
    return {"d": [float(v) for v in arm.d], "a": [float(v) for v in arm.a],
            "alpha_deg": deg(arm.alpha), "theta_offset_deg": deg(arm.theta_offset),
            "lower_deg": deg(arm.lower), "upper_deg": deg(arm.upper),
            "tool": [[float(v) for v in row] for row in arm.tool]}


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)  # the shortest form that reads back as the same bits
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, np.ndarray):
        return _fmt(v.tolist())
    if isinstance(v, (list, tuple)):
        items = [_fmt(x) for x in v]
        if v and isinstance(v[0], (list, tuple, np.ndarray)) and not isinstance(v[0], str):
            return "[\n    " + ",\n    ".join(items) + ",\n]"
        return "[" + ", ".join(items) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _emit(table: dict) -> str:
    lines = [f"{k} = {_fmt(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {_fmt(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


def _implausible_keys(system: DualArmSystem) -> set[str]:
    """The ``allow_out_of_range`` names a file describing ``system`` needs to load: its
    values beyond the plausibility bounds (e.g. a system built in Python with r = 0)."""
    keys = set(implausible(system))
    r = np.asarray(system.radii, dtype=np.float64)
    if np.any(r < MIN_RADIUS):
        keys.add("radius")
    if any(c.radius < MIN_RADIUS for side in system.links or () for c in side):
        keys.add("links")
    if system.threshold < MIN_THRESHOLD:
        keys.add("threshold")
    for side in ("left", "right"):
        arm = getattr(system, side)
        if arm.kind != "urdf":
            try:
                for key, v in _arm_table(arm).items():
                    if key in DEGREE_KEYS:
                        _check_degrees(v, f"[{side}] {key}", "", ())
            except ValueError:
                keys.add(side)
    return keys


def config_to_toml(config: Config | DualArmSystem, *, defaults: bool = True) -> str:
    """The full description in effect, as TOML that :func:`load_config` reads back.

    ``defaults``: also write every ``[monitor]``, ``[service]``, ``[sim]`` key the file left
    at its default (what ``dualarm config --show`` prints); else only the keys given.
    """
    if isinstance(config, DualArmSystem):
        config = Config(system=config)
    s = config.system
    d = s.to_dict()
    out: dict = {"radius": d["radius"], "threshold": d["threshold"], "pairs": d["pairs"],
                 "base_left": d["base_left"], "base_right": d["base_right"]}
    if "links" in d:
        out["model"] = d["model"]
        out["refine_band"] = d["refine_band"]
        out["skip_pairs"] = d.get("skip_pairs", [])
    allow = sorted(set(config.allow_out_of_range) | _implausible_keys(s))
    if allow:  # what is written loads back, whatever the system
        out["allow_out_of_range"] = allow
    for side in ("left", "right"):
        arm = getattr(s, side)
        if arm.kind == "urdf":
            out[side] = {k: v for k, v in arm.to_dict().items()
                         if k != "name" and not (k == "package_dirs" and not v)}
            out[side]["geometry_sha256"] = arm.geometry_sha256()
        else:
            out[side] = _arm_table(arm)
    for name in _SECTIONS:
        if defaults:
            out[name] = {**settings_table(getattr(config, name)),
                         **config.sections.get(name, {})}
        elif name in config.sections:
            out[name] = dict(config.sections[name])
    head = ("# dualarm system description (SI units; angles in degrees in *_deg keys)\n"
            "# radius, threshold: m; base_*: 4 x 4 transforms O_base -> arm base frame\n")
    text = head + _emit(out)
    if "links" in d:
        for side in ("left", "right"):
            for row in d["links"][side]:
                text += f"\n[[links.{side}]]\n" + "".join(
                    f"{k} = {_fmt(v)}\n" for k, v in row.items())
    return text
