"""What every command shares: the one-line user error, argument types, the system and
preset options, output directories."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def parse_joints(text: str, name: str, *, degrees: bool) -> np.ndarray:
    """Parse ``"Q1,..,Q7"`` into a (7,) array in rad (an empty field is an error)."""
    parts = text.replace(" ", "").split(",")
    if "" in parts and text.strip() != "":
        k = parts.index("")
        raise CLIError(f"{name}: empty field {k + 1} in {text!r}; expected 7 comma-separated "
                       "joint angles")
    parts = [p for p in parts if p != ""]
    if len(parts) != 7:
        raise CLIError(f"{name} needs 7 comma-separated joint angles, got {len(parts)}: {text!r}")
    try:
        q = np.array([float(p) for p in parts])
    except ValueError as exc:
        raise CLIError(f"{name}: not a number in {text!r}") from exc
    if not np.all(np.isfinite(q)):
        raise CLIError(f"{name}: NaN or inf in {text!r}")
    return np.radians(q) if degrees else q


def positive_arg(text: str) -> float:
    """argparse type: a finite number > 0 (a duration, a rate)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def positive_int_arg(text: str) -> int:
    """argparse type: an integer >= 1 (a count)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def watchdog_timeout_arg(text: str) -> float:
    """argparse type of a ``--timeout S`` watchdog: > 0 and at most the plausible
    dualarm.config.MAX_TIMEOUT s, as in a config file (5 meant as ms would let a 5 s old
    joint state count as fresh)."""
    from dualarm.config import MAX_TIMEOUT

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") \
            from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got "
                                         f"{text!r}")
    if v > MAX_TIMEOUT:
        raise argparse.ArgumentTypeError(
            f"{text} s is above the plausible {MAX_TIMEOUT:g} s for a watchdog (the unit is "
            f"s: 5 ms is 0.005)")
    return v


def check_out_dir(path) -> Path:
    """The ``--out DIR`` of a command, created if missing; a clear error if it is a file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CLIError(f"--out {path}: is a file, expected a directory (created if missing)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {path}: cannot create the directory: {exc.strerror}") from exc
    return p


def load_system_arg(path, *, preset: str | None = None):
    """The config in effect for ``--config PATH`` over ``--preset NAME`` (None: the file's
    ``[system] preset``, else dualarm.geometry.presets.DEFAULT_PRESET, the one default
    system of every command)."""
    from dualarm.config import load_config
    from dualarm.geometry.presets import DEFAULT_PRESET

    try:
        return load_config(path, preset=preset, default_preset=DEFAULT_PRESET)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


def add_preset_arg(parser, *, default: str | None = None) -> None:
    """Add ``--preset NAME`` (dualarm.geometry.presets.PRESETS) to a command's parser.

    ``default``: the preset used when neither ``--preset`` nor ``--config`` is given
    (None: dualarm.geometry.presets.DEFAULT_PRESET); read it back with :func:`preset_arg`.
    """
    from dualarm.geometry.presets import DEFAULT_PRESET, PRESETS

    default = default or DEFAULT_PRESET
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="system the config starts from (default: the file's "
                             f"[system] preset, else {default})")
    parser.set_defaults(_preset_default=default)


def preset_arg(args: argparse.Namespace) -> str | None:
    """The preset of a command with :func:`add_preset_arg`: ``--preset``, else the
    command's default when no ``--config`` is given (a file names its own)."""
    if getattr(args, "preset", None) is not None:
        return args.preset
    if getattr(args, "config", None) is None:
        return getattr(args, "_preset_default", None)
    return None


def check_limits_arg(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, flag: str, *,
                     degrees: bool) -> None:
    """CLIError naming the flag, the joint and the limits in the user's unit (deg with
    ``--degrees``) when a joint of ``q`` (7,) rad is outside [lower, upper] rad."""
    bad = np.flatnonzero((q < lower) | (q > upper))
    if bad.size:
        j = int(bad[0])
        conv = np.degrees if degrees else (lambda v: v)
        unit = "deg" if degrees else "rad"
        hint = ("; in degrees? pass --degrees" if not degrees and abs(q[j]) > math.pi
                else "")
        raise CLIError(f"{flag} joint {j + 1} = {conv(q[j]):.6g} {unit} is outside its limits "
                       f"[{conv(lower[j]):.6g}, {conv(upper[j]):.6g}] {unit} (pass "
                       f"--no-check-limits to skip this check{hint})")


def pair_code(left_segment, right_segment) -> str:
    """The pair name the command line prints: the log's form, e.g. ``CD-C'D'``."""
    from dualarm.logs import pair_code as code

    return code(int(left_segment), int(right_segment))
