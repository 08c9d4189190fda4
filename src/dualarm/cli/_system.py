"""Which system a command judges a log with, and the one line that says so.

A log that records its system (dualarm.logs.LogSystem) is judged with it by default;
``--config`` / ``--preset`` on such a log is used, and the line says what differs from
the recorded one. A log that records none (a bag, a CSV from elsewhere) is judged with the
command's system (the default preset unless ``--config`` / ``--preset``), and the line says
which.
"""

from __future__ import annotations

import sys
import warnings
from typing import NamedTuple

from dualarm.cli._common import CLIError


class Judge(NamedTuple):
    """system: the DualArmSystem to judge with; record: its dualarm.logs.LogSystem (what
    an output log records); line: the one-line statement for the user."""

    system: object
    record: object
    line: str


def system_flag(args) -> str:
    """The system option as given on the command line (``--config F`` / ``--preset N``),
    "" for none."""
    if getattr(args, "config", None) is not None:
        return f"--config {args.config}"
    if getattr(args, "preset", None) is not None:
        return f"--preset {args.preset}"
    return ""


def judging_system(args, cfg, recorded, *, source) -> Judge:
    """The system of a command reading ``source`` whose file records ``recorded`` (a
    LogSystem or None); ``cfg``: the command's dualarm.config.Config (from --config /
    --preset / the default preset). The line names the file by its name (the command's
    other lines give the path)."""
    from pathlib import Path

    from dualarm.cli._common import require_seven_joints
    from dualarm.logs import log_system

    source = Path(source).name
    flag = system_flag(args)
    require_seven_joints(recorded.system if recorded is not None and not flag
                         else cfg.system)
    if recorded is not None and not flag:
        return Judge(recorded.system, recorded,
                     f"system: {recorded.label}, recorded in {source}"
                     f"{_waived(recorded.system)}")
    mine = log_system(cfg.system, name=cfg.preset if args.config is None else None)
    who = f"from {flag}" if flag else "the default"
    warn = _waived(cfg.system)
    if recorded is None:
        return Judge(cfg.system, mine, f"system: {mine.label}, {who}: {source} records no "
                                       f"system{warn}")
    diffs = recorded.differences(mine)
    if not diffs:
        return Judge(cfg.system, mine, f"system: {mine.label}, {who}, as recorded in "
                                       f"{source}{warn}")
    return Judge(cfg.system, mine, f"system: {mine.label}, {who}, NOT the one recorded in "
                                   f"{source} ({recorded.label}): they differ in "
                                   f"{', '.join(diffs)}{warn}")


def _waived(system) -> str:
    """The warnings of a system that was built with a plausibility check waived (a radius
    of 0 m, a df beyond the usual range), for the system line: the same words whether it
    comes from a log or from --config."""
    from dualarm.model.plausible import waivers_needed

    return "".join(f"; WARNING: {why} (it was built with \"{name}\" waived)"
                   for name, why in sorted(waivers_needed(system).items()))


def _radii_text(r) -> str:
    return "/".join(f"{float(v):.3f}" for v in r)


def system_summary(args, cfg) -> tuple[str, str, str]:
    """The system a command without a log judges with (``monitor``, ``ros2``,
    ``distance``): (where it comes from and its digest, in the words a log's record uses,
    e.g. ``preset iiwa7-covered (sha256 1a2b3c4d5e6f)`` or ``fitted.toml: a system that is
    no preset (sha256 ...)``; what it is, e.g. its radii, df and pairs; its full sha256)."""
    from dualarm.logs import log_system

    rec = log_system(cfg.system, name=cfg.preset if args.config is None else None)
    head = f"{args.config}: {rec.label}" if args.config else rec.label
    system = cfg.system
    if system.model == "per-link":   # its own elements: the links (answers, log, stream)
        from dualarm.distance.shoulders import skipped_text

        nl, nr = (len(v) for v in system.element_names)
        what = (f"per-link model, {nl} + {nr} links, {len(system.element_pairs)} pairs, "
                f"df {system.threshold:g} m, refine band {system.refine_band:g} m")
        skipped = skipped_text(system)
        what += f"; {skipped}" if skipped else ""
    else:
        what = (f"radii left {_radii_text(system.radii[0])}, right "
                f"{_radii_text(system.radii[1])} m (AB, BC, CD, DE), df "
                f"{system.threshold:g} m, {len(system.pairs)} pairs")
    return head, what, rec.digest


def limit_notes(s: dict, judged_by: str, *, degrees: bool, bag: bool,
                command: str = "replay") -> list[str]:
    """Why most rows fault on joint limits: degrees (an angle beyond 2 pi rad) or another
    robot than the one judged (every angle within 2 pi); never --degrees for a bag."""
    if not (s.get("probably_degrees") or s.get("probably_other_robot")):
        return []
    head = (f"note: {s['limit_fault_rows']} of {s['rows']} rows fault on joint limits "
            f"(largest |angle| {s['max_abs_q']:.3f} rad)")
    if s.get("probably_other_robot"):
        return [f"{head}; every angle is within ±2π rad, so the data is probably of another "
                f"robot than the one judged ({judged_by}): {command} it with that "
                "robot's --config or --preset"]
    if bag:
        return [f"{head}, beyond ±2π: not revolute joint angles in rad (JointState positions "
                "are rad): check the topics and the joint mapping (--left-joints, "
                "--right-joints)"]
    if degrees:
        return [f"{head}; the angles may be in another unit or the wrong arm model"]
    return [f"{head}; the log is probably in degrees: {command} it with --degrees"]


def say_warnings(who: str, notes) -> None:
    """Each reader warning (a dropped line, ...) as one line on stderr."""
    for w in notes:
        print(f"dualarm {who}: warning: {w}", file=sys.stderr, flush=True)


def read_log_arg(path, *, required, who: str):
    """dualarm.logs.read_log for a command: CLIError (one line) for a bad file, each
    warning printed as one line (not as a Python warning)."""
    from dualarm.logs import LogFormatError, LogWarning, read_log

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)
            log = read_log(path, required=required)
    except (LogFormatError, ImportError) as exc:
        raise CLIError(str(exc)) from exc
    say_warnings(who, log.warnings)
    return log
