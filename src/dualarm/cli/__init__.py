"""The ``dualarm`` command line: thin over the library.

Each module of this package adds its commands through ``register(subparsers)`` and imports
the library inside its command bodies, so building the parser imports neither numba nor
an optional extra. The library never imports this package.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

from dualarm.cli import analysis, core, geometry, ros2, service, sim, view
from dualarm.cli._common import CLIError, note_jit_kernels, remove_unused_out_dirs

#: The command modules, in the order their commands appear in ``dualarm --help``.
_COMMAND_MODULES = (core, sim, analysis, service, ros2, geometry, view)

#: Commands that compute no distance (``config --show`` names the kernels itself).
_NO_KERNEL = frozenset({"config", "feed", "keygen"})


class _Parser(argparse.ArgumentParser):
    """argparse with the commands' one-line errors: ``dualarm COMMAND: error: MESSAGE``
    (exit 2), the usage left to ``--help``. ``commands``: the command parsers by name."""

    commands: dict[str, argparse.ArgumentParser]

    def __init__(self, *args, **kwargs) -> None:
        # no prefixes of options: `--force` would be `--force-limit` in one command and
        # `--forces` in another, `--json` the hidden `--json-file`; each option is spelt out
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")

    def unrecognized(self, extra: list[str]) -> NoReturn:
        """The error for arguments the command does not know, with the closest option."""
        import difflib

        known = [o for a in self._actions if a.help is not argparse.SUPPRESS
                 for o in a.option_strings]   # hidden aliases are not suggested
        hints = []
        for tok in extra:
            if tok.startswith("--"):
                # a close spelling only (`--config` is not `--no-figures`: ratio 0.6)
                close = difflib.get_close_matches(tok.split("=", 1)[0], known, n=1,
                                                  cutoff=0.65)
                if close:
                    hints.append(f"{tok}: did you mean {close[0]}?")
        self.error("unrecognized arguments: " + " ".join(extra)
                   + (f" ({'; '.join(hints)})" if hints else ""))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every command."""
    p = _Parser(
        prog="dualarm",
        description="Self-collision monitoring for dual-arm rehabilitation robots "
                    "(key point-key line segment model, exact minimum distance).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in _COMMAND_MODULES:
        mod.register(sub)
    p.commands = dict(sub.choices)
    return p


_NEGATIVE_LIST = re.compile(r"^-[0-9.]")
_JOINT_FLAGS = ("--left", "--right")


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dualarm`` command; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(_join_negative_values(argv))
    if extra:
        parser.commands[args.command].unrecognized(extra)
    if args.command not in _NO_KERNEL:
        note_jit_kernels(args.command)
    try:
        return int(args.func(args) or 0)
    except CLIError as exc:
        remove_unused_out_dirs()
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
    except OSError as exc:   # a full disk, a read-only folder: one line, not a traceback
        remove_unused_out_dirs()
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dualarm {args.command}: error: {where}{exc.strerror or exc}",
              file=sys.stderr)
        return 2


__all__ = ["CLIError", "build_parser", "main"]
