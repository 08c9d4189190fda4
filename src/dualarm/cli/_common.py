"""What every command shares: the one-line user error, argument types, the option groups
every command spells the same way (the system, figures, overwriting, JSON output), output
directories and the overwrite rule.

One word per idea on the command line: ``--config``/``--preset``/``--policy`` (the system
and policy that judge), ``--no-figures`` (older ``--no-plots``/``--no-figure`` accepted),
``--overwrite`` (older ``--force`` of ``fit`` accepted), ``--json`` (machine-readable output
on stdout) and ``--json-file FILE`` (the same written to FILE). One overwrite rule: an
output that exists is refused, naming the files, unless ``--overwrite``; a live log
(``monitor --log``, ``ros2 --log``) and a key file are never replaced.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import ModuleType

import numpy as np

#: ``help=`` of an alias: accepted, not shown by ``--help``.
HIDDEN = argparse.SUPPRESS


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def flag_words(message: str, flags: Mapping[str, str]) -> str:
    """``message`` (a library error) with the parameter names of ``flags`` written as the
    command-line flags that set them: ```name``` (back-quoted) and, for a snake_case name,
    ``name[i]`` and a bare ``name`` before a quoted value, "and", "are" or "to be"
    (``key_links`` -> ``--key-links``). Names inside a list of values (e.g. link names)
    are left alone."""
    for name, flag in flags.items():
        message = message.replace(f"`{name}`", flag)
        if "_" in name:
            message = re.sub(rf"(?<![\w'\"-]){re.escape(name)}(?=\[| '| and | are | to be )",
                             flag, message)
    return message


def user_error(exc: BaseException, flags: Mapping[str, str] | None = None, *,
               prefix: str = "") -> CLIError:
    """A library error as a one-line :class:`CLIError` whose parameter names are the
    command's flags (:func:`flag_words`)."""
    return CLIError(prefix + flag_words(" ".join(str(exc).split()), flags or {}))


def parse_joints(text: str, name: str, *, degrees: bool, n: int = 7) -> np.ndarray:
    """Parse ``"Q1,..,Qn"`` into an (n,) array in rad (an empty field is an error)."""
    parts = text.replace(" ", "").split(",")
    if "" in parts and text.strip() != "":
        k = parts.index("")
        raise CLIError(f"{name}: empty field {k + 1} in {text!r}; expected {n} "
                       "comma-separated joint angles")
    parts = [p for p in parts if p != ""]
    if len(parts) != n:
        raise CLIError(f"{name} needs {n} comma-separated joint angles (the system's arm "
                       f"has {n} joints), got {len(parts)}: {text!r}")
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


_FAULT_HOLD_HELP = ("after a fault clears, keep the fault state and the stiff command S s "
                    "(default: [service] fault_hold of --config, else 0.25; 0: none)")


def add_fault_hold_arg(parser, *, help: str = _FAULT_HOLD_HELP) -> None:
    """Add ``--fault-hold S`` (the monitor's fault hold; read it with :func:`fault_hold_of`)."""
    parser.add_argument("--fault-hold", type=fault_hold_type, default=None, metavar="S",
                        help=help)


def fault_hold_type(text: str) -> float:
    """argparse type of ``--fault-hold S``: a finite number of seconds in [0,
    dualarm.monitor.MAX_FAULT_HOLD]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") \
            from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds >= 0, got "
                                         f"{text!r}")
    from dualarm.monitor import MAX_FAULT_HOLD

    if v > MAX_FAULT_HOLD:
        raise argparse.ArgumentTypeError(f"{text} s is above the largest fault hold, "
                                         f"{MAX_FAULT_HOLD:g} s (the unit is s: 250 ms is "
                                         "0.25)")
    return v


def fault_hold_of(args: argparse.Namespace, cfg) -> float:
    """The fault hold of a command with :func:`add_fault_hold_arg`, s: ``--fault-hold``,
    else the config's ``[service] fault_hold`` (its default: DEFAULT_FAULT_HOLD)."""
    v = getattr(args, "fault_hold", None)
    return float(cfg.service.fault_hold if v is None else v)


#: The ``--out`` directories this process created (see :func:`remove_unused_out_dirs`).
_CREATED_DIRS: list[Path] = []


def keep_chunks_on_heap() -> None:
    """For a command that streams a long log in chunks (replay): ask glibc's malloc to keep
    blocks up to 64 MiB on the heap and not to return freed memory below 256 MiB to the
    system, so that every chunk's arrays reuse the previous chunk's pages instead of being
    mapped and page-faulted afresh (a 10^6-row CSV replay spent 0.9-1.3 s of system time
    on them, 0.4 s with these settings). Nothing happens where malloc is not glibc's or
    the call is refused."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD
    mallopt(-3, 64 << 20)   # M_MMAP_THRESHOLD


def note_jit_kernels(command: str) -> None:
    """One line on stderr when this process computes with numba's JIT kernels instead of
    the ahead-of-time module (missing, stale, built for another CPU, or ``DUALARM_KERNEL=jit``):
    the first call of each kernel then compiles it, which takes seconds to a minute, and a
    user waiting on a silent command should know why."""
    from dualarm import kernel_info

    info = kernel_info()
    if info["single"] == "jit":
        import sys

        print(f"dualarm {command}: note: {info['detail']}; the first call of each kernel "
              "compiles it (seconds to a minute), numba caches it for the next runs",
              file=sys.stderr)


def check_out_dir(path) -> Path:
    """The ``--out DIR`` of a command, created if missing; a clear error if it is a file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CLIError(f"--out {path}: is a file, expected a directory (created if missing)")
    missing = [d for d in (p, *p.parents) if not d.exists()][::-1]   # outermost first
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {path}: cannot create the directory: {exc.strerror}") from exc
    _CREATED_DIRS.extend(missing)
    return p


def remove_unused_out_dirs() -> None:
    """Remove the ``--out`` directories this process created and left empty (a command
    that failed before writing anything leaves no trace)."""
    while _CREATED_DIRS:
        try:
            _CREATED_DIRS.pop().rmdir()   # only if empty
        except OSError:
            pass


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


def require_seven_joints(system) -> None:
    """CLIError when an arm of ``system`` has other than 7 joints: the logs (q_*_1..7), the
    monitor's protocol and its answers carry 7 angles per arm."""
    n = (system.left.n_joints, system.right.n_joints)
    if n != (7, 7):
        raise CLIError(f"this system's arms have {n[0]} and {n[1]} joints; the logs and the "
                       "monitor's protocol carry 7 angles per arm (`dualarm fit`, `validate` "
                       "and `distance` take any arm)")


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


def need(module: str, *, extra: str, what: str, package: str | None = None,
         plural: bool = False) -> ModuleType:
    """:func:`dualarm._optional.require` as a one-line :class:`CLIError`."""
    from dualarm._optional import require

    try:
        return require(module, extra=extra, what=what, package=package, plural=plural)
    except ImportError as exc:
        raise CLIError(str(exc)) from None


def add_system_args(parser, *, default_preset: str | None = None,
                    config_help: str = "TOML system description (docs: config keys)",
                    policy: bool = False,
                    policy_help: str = "stiffness policy (default: [monitor] of --config, "
                                       "else paper)",
                    fault_hold: bool = False, fault_hold_help: str = _FAULT_HOLD_HELP):
    """The system (and policy) options every command that judges spells the same way:
    ``--config FILE``, ``--preset NAME`` and, with ``policy``, ``--policy P`` (one of
    dualarm.names.POLICIES), with ``fault_hold`` ``--fault-hold S``
    (:func:`add_fault_hold_arg`), in one group "system". Returns the group.

    ``default_preset``: the preset when neither ``--preset`` nor ``--config`` is given
    (None: dualarm.geometry.presets.DEFAULT_PRESET; read it back with :func:`preset_arg`).
    """
    from dualarm.geometry.presets import DEFAULT_PRESET

    default_preset = default_preset or DEFAULT_PRESET
    g = parser.add_argument_group("system", "what judges: the system description" + (
        " and the stiffness policy" if policy else ""))
    g.add_argument("--config", metavar="FILE", help=config_help)
    add_preset_arg(g, default=default_preset)
    parser.set_defaults(_preset_default=default_preset)
    if policy:
        from dualarm.names import POLICIES

        g.add_argument("--policy", choices=POLICIES, default=None, help=policy_help)
    if fault_hold:
        add_fault_hold_arg(g, help=fault_hold_help)
    return g


def add_figures_arg(parser, *, help: str) -> None:
    """``--no-figures`` (dest ``no_figures``); the older ``--no-plots`` and ``--no-figure``
    are accepted and hidden from ``--help``."""
    parser.add_argument("--no-figures", action="store_true", help=help)
    for old in ("--no-plots", "--no-figure"):
        parser.add_argument(old, dest="no_figures", action="store_true", help=HIDDEN)


def add_overwrite_arg(parser, *, help: str, aliases: tuple[str, ...] = ()) -> None:
    """``--overwrite`` (dest ``overwrite``); ``aliases`` (hidden, e.g. ``--force``)
    are accepted and hidden from ``--help``."""
    parser.add_argument("--overwrite", action="store_true", help=help)
    for old in aliases:
        parser.add_argument(old, dest="overwrite", action="store_true", help=HIDDEN)


def add_json_file_arg(parser, *, help: str, aliases: tuple[str, ...] = ()) -> None:
    """``--json-file FILE`` (dest ``json_file``); ``aliases`` (hidden, e.g.
    ``--stats-json``) are accepted and hidden from ``--help``."""
    parser.add_argument("--json-file", metavar="FILE", default=None, help=help)
    for old in aliases:
        parser.add_argument(old, dest="json_file", metavar="FILE", help=HIDDEN)


def refuse_existing(paths: Iterable[str | os.PathLike], *, overwrite: bool,
                    noun: str = "an output", hint: str = "choose another --out") -> None:
    """The one overwrite rule: a one-line CLIError naming the files of ``paths`` that exist
    and ``--overwrite``, unless ``overwrite``.

    ``noun``: what the files are ("a log", "a report"); ``hint``: the other way out. With
    ``overwrite`` only regular files are replaced: a device (``/dev/full``), a FIFO, a
    folder or a socket at one of the paths (or behind a symlink there) is refused, since
    replacing it would destroy it.
    """
    from dualarm._files import special_kind

    paths = [Path(p) for p in paths]
    if overwrite:
        for p in paths:
            kind = special_kind(p)
            if kind:
                raise CLIError(f"{p} is {kind}, not a regular file: --overwrite replaces only "
                               f"files ({hint})")
        return
    existing = [p for p in paths if p.exists()]
    if existing:
        more = f" and {len(existing) - 3} more" if len(existing) > 3 else ""
        verb = "exists" if len(existing) == 1 else "exist"
        raise CLIError(f"{', '.join(str(f) for f in existing[:3])}{more} {verb}; {noun} is "
                       f"never overwritten unless you pass --overwrite (or {hint})")


def git_worktree_of(path: str | os.PathLike) -> Path | None:
    """The git working tree that contains ``path`` (a folder above it with ``.git``), or
    None. A cheap check: no git command is run."""
    p = Path(path).expanduser().absolute().parent
    for d in (p, *p.parents):
        if (d / ".git").exists():
            return d
    return None


def add_joint_names_args(parser) -> None:
    """``--left-joints`` / ``--right-joints``: the JointState names of each arm's joints
    (``replay`` of a bag, ``ros2``); read them back with :func:`joint_names_arg`."""
    for side in ("left", "right"):
        parser.add_argument(f"--{side}-joints", metavar="N1,..,N7", default=None,
                            help=f"JointState names of the {side} arm's joints 1..7 (default: "
                                 "matched by name, docs/guides/ros2.md)")


def joint_names_arg(args: argparse.Namespace) -> dict[str, list[str]]:
    """``{"left": [...], "right": [...]}`` of the sides given by :func:`add_joint_names_args`."""
    names = {}
    for side in ("left", "right"):
        text = getattr(args, f"{side}_joints", None)
        if text is not None:
            names[side] = [s.strip() for s in text.split(",") if s.strip()]
    return names
