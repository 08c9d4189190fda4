"""TOML system description: load, validate, dump.

A config file overrides any part of the paper preset (:meth:`DualArmSystem.paper`); what it
does not name keeps the preset's value. Lengths are in metres; angles are in degrees in
the file, in keys that end in ``_deg``, and converted to radians once, here.

Layout (every key optional)::

    radius = 0.07              # m, or a 2 x 4 array: left AB..DE, right A'B'..D'E'
    threshold = 0.2            # m, df
    pairs = "paper"            # "paper", "all", or [[left, right], ...] segment indices

    [mounting]                 # eqs. (1)-(2) + the mounting tilt (docs/model.md)
    L = 0.3341                 # m
    theta_deg = 45.0
    tilt_deg = 90.0

    base_left = [[...], ...]   # or give the 4 x 4 transforms O_base -> arm base directly
    base_right = [[...], ...]  # (top-level keys; they win over [mounting])

    [left]                     # and [right]: the arm's DH table
    d = [0.34, 0, 0.4, 0, 0.4, 0, 0]
    a = [0, 0, 0, 0, 0, 0, 0]
    alpha_deg = [-90, 90, 90, -90, -90, 90, 0]
    theta_offset_deg = [0, 0, 0, 0, 0, 0, 0]
    lower_deg = [-170, -120, -170, -120, -170, -120, -175]
    upper_deg = [170, 120, 170, 120, 170, 120, 175]
    tool_length = 0.2          # m, tool = Tz(tool_length); or tool = 4 x 4 transform

Other tables (``[monitor]``, ``[sim]``, ``[service]``) are passed through untouched in
:attr:`Config.sections` for the modules that own them.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm import presets as P
from dualarm.kinematics import Arm
from dualarm.system import DualArmSystem

__all__ = ["Config", "config_to_toml", "load_config", "parse_config"]

_TOP_KEYS = {"radius", "threshold", "pairs", "mounting", "base_left", "base_right", "left",
             "right"}
_SECTIONS = {"monitor", "sim", "service"}
_MOUNT_KEYS = {"L", "theta_deg", "tilt_deg"}
_ARM_KEYS = {"d", "a", "alpha_deg", "theta_offset_deg", "lower_deg", "upper_deg", "tool",
             "tool_length"}


@dataclass(frozen=True)
class Config:
    """A loaded configuration: the system and the other tables of the file."""

    system: DualArmSystem
    sections: dict[str, dict] = field(default_factory=dict)


def _unknown(keys, allowed, where: str, source: str) -> None:
    extra = sorted(set(keys) - allowed)
    if extra:
        raise ValueError(f"{source}: unknown key(s) {extra} in {where}; expected some of "
                         f"{sorted(allowed)}")


def _arm_from_table(table: dict, base: Arm, name: str, source: str) -> Arm:
    _unknown(table, _ARM_KEYS, f"[{name}]", source)
    if "tool" in table and "tool_length" in table:
        raise ValueError(f"{source}: [{name}] gives both `tool` and `tool_length`; use one")

    def get(key, default, deg=False):
        if key not in table:
            return default
        try:
            v = np.asarray(table[key], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: [{name}].{key} must be numbers, got "
                             f"{table[key]!r}") from exc
        return np.radians(v) if deg else v

    tool = base.tool
    if "tool" in table:
        tool = get("tool", None)
    elif "tool_length" in table:
        tool = P.trans(0.0, 0.0, float(get("tool_length", 0.0)))
    try:
        return Arm.from_dh(d=get("d", base.d), a=get("a", base.a),
                           alpha=get("alpha_deg", base.alpha, deg=True),
                           theta_offset=get("theta_offset_deg", base.theta_offset, deg=True),
                           lower=get("lower_deg", base.lower, deg=True),
                           upper=get("upper_deg", base.upper, deg=True),
                           tool=tool, name=name)
    except ValueError as exc:
        raise ValueError(f"{source}: [{name}]: {exc}") from exc


def parse_config(data: dict, *, source: str = "config") -> Config:
    """Build a :class:`Config` from a parsed TOML table, over the paper preset.

    Raises ValueError naming ``source`` and the key at fault.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a table at the top level")
    _unknown(data, _TOP_KEYS | _SECTIONS, "the top level", source)
    preset = DualArmSystem.paper()
    kw: dict = {}
    mount = data.get("mounting", {})
    if not isinstance(mount, dict):
        raise ValueError(f"{source}: [mounting] must be a table")
    _unknown(mount, _MOUNT_KEYS, "[mounting]", source)
    if mount:
        try:
            T_l, T_r = P.paper_base_transforms(
                L=float(mount.get("L", P.PAPER_L)),
                theta=math.radians(float(mount.get("theta_deg", math.degrees(P.PAPER_THETA)))),
                tilt=math.radians(float(mount.get("tilt_deg",
                                                  math.degrees(P.PAPER_MOUNT_TILT)))))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: [mounting] values must be numbers: {exc}") from exc
        kw["base_left"], kw["base_right"] = T_l, T_r
    for key in ("base_left", "base_right", "radius", "threshold", "pairs"):
        if key in data:
            kw[key] = data[key]
    for side in ("left", "right"):
        if side in data:
            table = data[side]
            if not isinstance(table, dict):
                raise ValueError(f"{source}: [{side}] must be a table")
            kw[side] = _arm_from_table(table, getattr(preset, side), side, source)
    try:
        system = preset.replace(**kw)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc
    for k in sorted(_SECTIONS):
        if k in data and not isinstance(data[k], dict):
            raise ValueError(f"{source}: [{k}] must be a table, got {data[k]!r}")
    sections = {k: dict(v) for k, v in data.items() if k in _SECTIONS}  # keep file order
    return Config(system=system, sections=sections)


def load_config(path: str | Path | None) -> Config:
    """Read a TOML config file (``None``: the paper preset). Errors name the file and line."""
    if path is None:
        return Config(system=DualArmSystem.paper())
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read config file {path}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from exc
    return parse_config(data, source=str(path))


def _arm_table(arm: Arm) -> dict:
    def deg(x):
        return [round(math.degrees(float(v)), 12) for v in x]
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
        v = round(v, 15) + 0.0  # drop -0.0 and 1e-17 round-off
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        items = [_fmt(x) for x in v]
        if v and isinstance(v[0], (list, tuple, np.ndarray)):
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


def config_to_toml(config: Config | DualArmSystem) -> str:
    """The full description in effect, as TOML that :func:`load_config` reads back."""
    if isinstance(config, DualArmSystem):
        config = Config(system=config)
    s = config.system
    d = s.to_dict()
    out: dict = {"radius": d["radius"], "threshold": d["threshold"], "pairs": d["pairs"],
                 "base_left": d["base_left"], "base_right": d["base_right"],
                 "left": _arm_table(s.left), "right": _arm_table(s.right)}
    out.update(config.sections)
    head = ("# dualarm system description (SI units; angles in degrees in *_deg keys)\n"
            "# radius, threshold: m; base_*: 4 x 4 transforms O_base -> arm base frame\n")
    return head + _emit(out)
