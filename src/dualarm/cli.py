"""The ``dualarm`` command line: thin over the library.

Core commands live here (``distance``, ``config``). Other modules add theirs through a
``register(subparsers)`` function (see ``_COMMAND_MODULES``); their heavy imports happen
only when their command runs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

_COMMAND_MODULES = ("dualarm.sim.cli", "dualarm.replay", "dualarm.service.cli",
                    "dualarm.service.ros2", "dualarm.geometry_cli", "dualarm.analyze",
                    "dualarm.sim.campaign", "dualarm.view.cli")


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
    ``[system] preset``, else the paper preset)."""
    from dualarm.config import load_config

    try:
        return load_config(path, preset=preset)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


def add_preset_arg(parser, *, default: str | None = None) -> None:
    """Add ``--preset NAME`` (dualarm.presets.PRESETS) to a command's parser.

    ``default``: the preset used when neither ``--preset`` nor ``--config`` is given
    (None: paper); read it back with :func:`preset_arg`.
    """
    from dualarm.presets import PRESETS

    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="system the config starts from (default: the file's "
                             f"[system] preset, else {default or 'paper'})")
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


def _cmd_distance(args: argparse.Namespace) -> int:
    cfg = load_system_arg(args.config, preset=args.preset)
    system = cfg.system
    ql = parse_joints(args.left, "--left", degrees=args.degrees)
    qr = parse_joints(args.right, "--right", degrees=args.degrees)
    if not args.no_check_limits:
        for flag, arm, q in (("--left", system.left, ql), ("--right", system.right, qr)):
            check_limits_arg(q, arm.lower, arm.upper, flag, degrees=args.degrees)
    try:
        res = system.min_distance(ql, qr, method=args.method, m=args.parts[0],
                                  n=args.parts[1], check_limits=not args.no_check_limits)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    below = bool(res.below_threshold)
    if args.json:
        out = {"d": float(res.distance), "dc": float(res.clearance),
               "threshold": system.threshold, "below_threshold": below,
               "pair": [int(v) for v in res.pair], "pair_name": pair_code(*res.pair),
               "left_point": [float(v) for v in res.left_point],
               "right_point": [float(v) for v in res.right_point],
               "method": args.method, "units": "m"}
        print(json.dumps(out, ensure_ascii=False))
        return 0

    def vec(p):
        return "[" + ", ".join(f"{v:+.4f}" for v in p) + "] m"
    verdict = "BELOW THRESHOLD (detection: stiffen)" if below else "above threshold"
    print(f"d  = {float(res.distance):.4f} m   centre-line distance ({args.method})")
    print(f"dc = {float(res.clearance):.4f} m   d - r_i - r_j; df = {system.threshold:.4f} m:"
          f" {verdict}")
    print(f"closest pair : {pair_code(*res.pair)}")
    print(f"left witness : {vec(res.left_point)}  (O_base)")
    print(f"right witness: {vec(res.right_point)}  (O_base)")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    from dualarm import kernel_info
    from dualarm.config import config_to_toml

    cfg = load_system_arg(args.config, preset=args.preset)
    info = kernel_info()
    sys.stdout.write(f"# kernel of one configuration: {info['detail']}; batches: JIT "
                     "(numba)\n" + config_to_toml(cfg))
    return 0


def _parts(text: str) -> tuple[int, int]:
    try:
        m, n = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected M,N (two integers), got {text!r}") from exc
    if m < 1 or n < 1:
        raise argparse.ArgumentTypeError(f"M and N must be >= 1, got {text!r}")
    return m, n


#: Commands defined in this module: ``dualarm distance ...`` and ``dualarm config ...`` parse
#: without importing the other command modules (some of them import numba, which the
#: ahead-of-time distance kernel does not need; see dualarm._aot).
_CORE_COMMANDS = ("distance", "config")


def build_parser(*, core_only: bool = False) -> argparse.ArgumentParser:
    """The argument parser with every available command (``core_only``: only those of
    this module, :data:`_CORE_COMMANDS`)."""
    p = argparse.ArgumentParser(
        prog="dualarm",
        description="Self-collision monitoring for dual-arm rehabilitation robots "
                    "(key point-key line segment model, exact minimum distance).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    d = sub.add_parser("distance", help="minimum distance between the two arms at one pose",
                       description="Minimum distance d, clearance dc = d - 2r, the closest "
                                   "pair and the witness points for one configuration.")
    d.add_argument("--left", required=True, metavar="Q1,..,Q7", help="left joint angles")
    d.add_argument("--right", required=True, metavar="Q1,..,Q7", help="right joint angles")
    d.add_argument("--degrees", action="store_true", help="angles are in degrees (default rad)")
    d.add_argument("--config", metavar="FILE", help="TOML system description (default: paper)")
    add_preset_arg(d)
    d.add_argument("--json", action="store_true", help="print JSON")
    d.add_argument("--method", choices=("exact", "sampled"), default="exact")
    d.add_argument("--parts", type=_parts, default=(100, 100), metavar="M,N",
                   help="parts per segment for --method sampled (default 100,100)")
    d.add_argument("--no-check-limits", action="store_true",
                   help="accept joint angles outside the limits")
    d.set_defaults(func=_cmd_distance)

    c = sub.add_parser("config", help="print the system description in effect (TOML), "
                                      "every section, defaults included")
    c.add_argument("--show", action="store_true", help="print it (the default action)")
    c.add_argument("--config", metavar="FILE", help="TOML file that overrides the paper preset")
    add_preset_arg(c)
    c.set_defaults(func=_cmd_config)

    for name in () if core_only else _COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # that part of the package is not installed in this tree
            raise
        mod.register(sub)
    return p


_NEGATIVE_LIST = re.compile(r"^-[0-9.]")


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--left -0.5,0,..`` -> ``--left=-0.5,0,..``: argparse would read the value as an
    option because it starts with '-'."""
    out: list[str] = []
    it = iter(argv)
    for tok in it:
        if tok in _JOINT_FLAGS:
            nxt = next(it, None)
            if nxt is not None and _NEGATIVE_LIST.match(nxt):
                out.append(f"{tok}={nxt}")
                continue
            out.append(tok)
            if nxt is not None:
                out.append(nxt)
            continue
        out.append(tok)
    return out


_JOINT_FLAGS = ("--left", "--right")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dualarm`` command; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(core_only=bool(argv) and argv[0] in _CORE_COMMANDS)
    args = parser.parse_args(_join_negative_values(argv))
    try:
        return int(args.func(args) or 0)
    except CLIError as exc:
        print(f"dualarm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dualarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `dualarm distance ... | head`: the reader left
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


__all__ = ["CLIError", "add_preset_arg", "build_parser", "check_limits_arg", "check_out_dir",
           "load_system_arg", "main", "pair_code", "parse_joints", "positive_arg",
           "positive_int_arg", "preset_arg", "watchdog_timeout_arg"]
