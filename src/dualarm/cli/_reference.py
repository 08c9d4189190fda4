"""The command-line and config references (docs/reference/cli.md, config.md), generated from
the argparse definitions and the config checker's key tables, and an audit of the help
texts.

    python -m dualarm.cli._reference            # print the CLI reference (Markdown)
    python -m dualarm.cli._reference --write    # write docs/reference/cli.md and config.md
    python -m dualarm.cli._reference --audit    # every command, option and help text;
                                                # exit 1 if a help text is missing

tests/cli/test_reference.py fails when a committed file differs from the generated one.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

__all__ = ["CommandOption", "config_reference", "iter_options", "reference",
           "undocumented"]

#: Width of the usage blocks (independent of the terminal, so the file is reproducible).
WIDTH = 100
#: The file written by ``--write``, relative to the repository root.
REFERENCE_PATH = Path("docs") / "reference" / "cli.md"
#: The config reference written by ``--write``, relative to the repository root.
CONFIG_REFERENCE_PATH = Path("docs") / "reference" / "config.md"

_HEAD = """\
# Command-line reference

Every `dualarm` command and option, generated from the argparse definitions by
`python -m dualarm.cli._reference --write` (do not edit by hand: `tests/cli/test_reference.py`
fails when this file differs from the generated one). `dualarm COMMAND --help` prints the
same.

**One word per idea.** `--config FILE` / `--preset NAME` / `--policy P`: the system and the
stiffness policy that judge. `--no-figures`: write no figures. `--overwrite`: replace
outputs that exist. `--json`: print machine-readable output on stdout; `--json-file FILE`:
write it to FILE. `--degrees`: joint angles in degrees (default rad). Older spellings are
accepted and listed under each command ("alias"); they do not appear in `--help`.

**One overwrite rule.** An output that exists is refused, with one line naming the files
and `--overwrite`, unless `--overwrite` is given. Two kinds of file are never replaced,
even with `--overwrite`: a live log (`dualarm monitor --log`, `dualarm ros2 --log`), which
is the only record of what the monitor did, and a key file (`dualarm keygen --out`), which
the arm controllers hold a copy of (remove it first to make new keys). `loadtest --markdown-file`
appends to its file.

**Errors** are one line on stderr, `dualarm COMMAND: error: ...`, naming the flag, file,
line or key at fault; the exit status is 2.
"""


class CommandOption(NamedTuple):
    """One option (or positional argument) of one command."""

    command: str
    flags: tuple[str, ...]
    metavar: str
    help: str
    group: str
    dest: str

    @property
    def hidden(self) -> bool:
        """An alias, accepted but not shown by ``--help``."""
        return self.help == argparse.SUPPRESS


def _subcommands(parser: argparse.ArgumentParser
                 ) -> Iterator[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of every command, in ``dualarm --help`` order."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, helps.get(name, ""), sub


def _metavar(action: argparse.Action) -> str:
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        m = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar)
    elif action.choices is not None:
        m = "{" + ",".join(str(c) for c in action.choices) + "}"
    else:
        m = action.dest.upper() if action.option_strings else action.dest
    if action.nargs == "?":
        return f"[{m}]"
    if action.nargs in ("+", "*"):
        return f"{m} [{m} ...]"
    return m


def iter_options(parser: argparse.ArgumentParser) -> Iterator[CommandOption]:
    """Every option and positional argument of every command (``-h`` excluded)."""
    for name, _, sub in _subcommands(parser):
        for group in sub._action_groups:
            for action in group._group_actions:
                if isinstance(action, argparse._HelpAction):
                    continue
                yield CommandOption(name, tuple(action.option_strings), _metavar(action),
                                    action.help or "", group.title or "", action.dest)


def undocumented(parser: argparse.ArgumentParser) -> list[str]:
    """What has no description: commands without help or description, options with an
    empty help, hidden options that are no alias of a shown one."""
    bad = []
    for name, helptext, sub in _subcommands(parser):
        if not helptext.strip():
            bad.append(f"dualarm {name}: no one-line help")
        if not (sub.description or "").strip():
            bad.append(f"dualarm {name}: no description")
    opts = list(iter_options(parser))
    shown = {(o.command, o.dest) for o in opts if not o.hidden}
    for o in opts:
        what = f"dualarm {o.command} {' '.join(o.flags) or o.dest}"
        if o.hidden:
            if (o.command, o.dest) not in shown:
                bad.append(f"{what}: hidden, and no shown option has its dest {o.dest!r}")
        elif not o.help.strip():
            bad.append(f"{what}: no help text")
    return bad


def _cell(text: str) -> str:
    """Help text as one line of Markdown: ``|``, ``*``, ``<`` and ``>`` escaped."""
    text = " ".join(text.split())
    for ch, esc in (("|", "\\|"), ("*", "\\*"), ("<", "&lt;"), (">", "&gt;")):
        text = text.replace(ch, esc)
    return text


def _sentence(text: str) -> str:
    text = _cell(text)
    return (text[:1].upper() + text[1:] + ("" if text.endswith(".") else ".")) if text else ""


def _usage(sub: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter(sub.prog, width=WIDTH)
    formatter.add_usage(sub.usage, sub._actions, sub._mutually_exclusive_groups)
    return formatter.format_help().strip()


def _command_section(name: str, helptext: str, sub: argparse.ArgumentParser,
                     opts: list[CommandOption]) -> list[str]:
    lines = [f"## `dualarm {name}`", "", _sentence(helptext), ""]
    if sub.description:
        lines += [_cell(sub.description), ""]
    lines += ["```", _usage(sub), "```", ""]
    older = {}
    for o in opts:
        if o.hidden:
            older.setdefault(o.dest, []).extend(o.flags)
    group = None
    for o in opts:
        if o.hidden:
            continue
        if o.group != group:
            group = o.group
            lines += ["", f"**{group}**", "", "| option | description |", "|---|---|"]
        inv = ", ".join(f"`{f}{' ' + o.metavar if o.metavar else ''}`" for f in o.flags) \
            or f"`{o.metavar}`"
        old = older.get(o.dest) if o.flags else None
        text = _cell(o.help) + (f" (alias: {', '.join(f'`{f}`' for f in old)})"
                                if old else "")
        lines.append(f"| {inv} | {text} |")
    return [*lines, ""]


def reference(parser: argparse.ArgumentParser | None = None) -> str:
    """docs/reference/cli.md as text."""
    if parser is None:
        from dualarm.cli import build_parser

        parser = build_parser()
    commands = list(_subcommands(parser))
    opts = list(iter_options(parser))
    lines = [_HEAD, "## Commands", "", "| command | what it does |", "|---|---|"]
    lines += [f"| [`{n}`](#dualarm-{n}) | {_cell(h)} |" for n, h, _ in commands]
    lines.append("")
    for name, helptext, sub in commands:
        lines += _command_section(name, helptext, sub, [o for o in opts if o.command == name])
    text = "\n".join(lines)
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text.rstrip() + "\n"


_CONFIG_HEAD = """\
# Config file reference

A system description is a TOML file: `dualarm config --show` prints the one in effect,
every key with its value; `--config FILE` reads one; `dualarm fit` writes a complete one.
A file overrides any part of the system it starts from (`[system] preset`, else the
default preset `iiwa7-covered`, in every command that takes `--config` (all but
`campaign`, which takes `--preset`, `feed`, `loadtest` and `keygen`) and in
`dualarm.config.load_config`);
what it does not name keeps that system's value. Lengths are in metres, angles in degrees
in the keys that end in `_deg` (converted to radians once, when the file is read),
everything else SI. Numbers are written in their shortest exact form, so what `config
--show` or `fit` writes reads back as the same system, bit for bit (a DH angle set in
radians in Python, within one ulp).

Every value goes through one checker: booleans and strings are not numbers, values have
hard bounds, and *plausibility* bounds catch unit mistakes (millimetres for metres,
milliseconds for seconds, radians in a `_deg` key (not `theta_offset_deg`, where a
calibration offset of a degree or two is as common: check offsets by hand), a joint limit
beyond ±360°, a radius of
0.007 m). A value beyond a plausibility bound is a one-line error naming the key and the
unit unless the key is listed in `allow_out_of_range` (e.g. `allow_out_of_range =
["radius", "service.timeout"]`; a name that is no key is refused; `"mounting.tilt_deg"` or
`"mounting.theta_deg"` waives one mounting angle, e.g. a real tilt of 5°, and not the
check of `L`). The bounds of the
system's numbers (an arm longer than 5 m, a base more than 5 m from O_base, a radius above
0.5 m, df above 1 m, angles beyond a full turn) are the same in Python:
`DualArmSystem(..., allow_out_of_range=["radius"])` waives one, with the same names
(`dualarm.model.plausible`).

On a per-link system (`model = "per-link"`) dc comes from the links: `radius` and `pairs`
are its key segments' for the views and the paper's pair names only, and change no dc.

Generated by `python -m dualarm.cli._reference --write` from `dualarm.config` (do not edit by
hand: `tests/cli/test_reference.py` fails when this file differs from the generated one).

"""

#: The system part of a config file: (key, meaning); a test checks that every key the
#: checker knows is named here.
CONFIG_SYSTEM_KEYS = (
    ("`radius`", "m; one number, or a 2 × 4 array: left AB..DE, right A'B'..D'E'"),
    ("`threshold`", "df, m"),
    ("`pairs`", '`"paper"` (the paper\'s 9 pairs), `"all"`, or `[[left, right], ...]` '
                "segment indices 0..3"),
    ("`allow_out_of_range`", "keys whose plausibility bound is waived"),
    ("`model`", '`"key-segments"` (one capsule per key segment, `radius` and `pairs`) or '
                '`"per-link"` (then `[[links.left]]` and `[[links.right]]`; '
                "docs/concepts/geometry.md)"),
    ("`refine_band`", "m, per-link: a pair with a polytope is refined (GJK) when its "
                      "capsule clearance is below df + refine_band; `inf`: always"),
    ("`skip_pairs`", "per-link: `[[left link, right link], ...]`, pairs not checked besides "
                     "those of two links fixed to the bases, e.g. the shoulder pairs of a "
                     "fixed mounting (`dualarm fit --skip-pairs`, which prints their smallest "
                     "distance); only shoulder pairs whose proven distance over the joint "
                     "limits is above df, else the file is refused; a file with its own "
                     "`[[links.*]]` leaves out only those it names"),
    ("`links`: `[[links.left]]`, `[[links.right]]`",
     "per-link: one table per link: `link`, `frame` (its chain frame), `start`, `end`, "
     "`radius` (m, the capsule in that frame), `segment` (0..3, for names), optional "
     "`hull` (polytope vertices, m) and `hull_slack` (m)"),
    ("`[system]` `preset`", "the system this file starts from: `paper`, `iiwa7-covered`, "
                          "`iiwa14`, `iiwa7-links`, `iiwa14-links`"),
    ("`[mounting]` `L`, `theta_deg`, `tilt_deg`", "eqs. (1)–(2) and the mounting tilt (m, deg; "
                                                "docs/concepts/model.md)"),
    ("`base_left`, `base_right`", "4 × 4 transforms O_base → arm base (instead of "
                                  "`[mounting]`: a file with both is refused)"),
    ("`[left]`, `[right]` (DH)", "`d`, `a` (m), `alpha_deg`, `theta_offset_deg`, `lower_deg`, "
                                 "`upper_deg` (deg), `tool_length` (m, tool = "
                                 "Tz(tool_length)) or `tool` (4 × 4)"),
    ("`[left]`, `[right]` (URDF)", "`urdf` (a path, relative to the file's folder; "
                                   "`config --show` writes it absolute), "
                                   "`base_link`, `tip_link`, `key_links`, `package_dirs`, "
                                   "`tool`, `tool_length`, `geometry_sha256` (written by "
                                   "`fit` and `config --show`: a URDF or mesh changed "
                                   "since is refused)"),
)


def _rst(text: str) -> str:
    """A docstring's reST roles and double backquotes as Markdown code."""
    import re

    text = re.sub(r":(?:func|class|meth|attr|data|mod):`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _bounds(key) -> str:
    parts = []
    if key.lo is not None:
        parts.append(f"{'>' if key.lo_open else '≥'} {key.lo:g}")
    if key.low is not None:
        parts.append(f"plausible ≥ {key.low:g}")
    if key.hi is not None:
        parts.append(f"plausible ≤ {key.hi:g}")
    if key.choices:
        parts.append(" / ".join(f"`{c}`" for c in key.choices))
    return ", ".join(parts)


def config_reference() -> str:
    """docs/reference/config.md as text."""
    from dataclasses import MISSING, fields

    from dualarm import config as C

    lines = [_CONFIG_HEAD, "## The system", "", "| key | meaning |", "|---|---|"]
    lines += [f"| {k} | {m} |" for k, m in CONFIG_SYSTEM_KEYS]
    lines.append("")
    for section, cls in C.SETTINGS.items():
        doc = _rst(" ".join((cls.__doc__ or "").split()))
        lines += [f"## `[{section}]`", "", _cell(doc), "",
                  "| key | default | unit | bounds | meaning |", "|---|---|---|---|---|"]
        for f in fields(cls):
            key = f.metadata["key"]
            default = f.default if f.default is not MISSING else ""
            shown = f'"{default}"' if isinstance(default, str) else (
                str(default).lower() if isinstance(default, bool) else f"{default:g}"
                if isinstance(default, float) else str(default))
            lines.append(f"| `{f.name}` | `{shown}` | {key.unit} | {_cell(_bounds(key))} | "
                         f"{_cell(key.doc)} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _audit(parser: argparse.ArgumentParser) -> int:
    for o in iter_options(parser):
        flags = ", ".join(o.flags) or o.dest
        shown = "(alias, hidden)" if o.hidden else o.help
        print(f"{o.command:<9} {flags + ' ' + o.metavar:<44} {shown}")
    bad = undocumented(parser)
    for b in bad:
        print(f"MISSING: {b}", file=sys.stderr)
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m dualarm.cli._reference [--write | --audit]``."""
    from dualarm.cli import build_parser

    p = argparse.ArgumentParser(prog="python -m dualarm.cli._reference",
                                description="The generated command-line reference.")
    p.add_argument("--write", action="store_true",
                   help=f"write {REFERENCE_PATH} and {CONFIG_REFERENCE_PATH} under the "
                        "current directory")
    p.add_argument("--audit", action="store_true",
                   help="list every option with its help; exit 1 if one has none")
    args = p.parse_args(argv)
    parser = build_parser()
    if args.audit:
        return _audit(parser)
    text = reference(parser)
    if args.write:
        REFERENCE_PATH.parent.mkdir(parents=True, exist_ok=True)
        REFERENCE_PATH.write_text(text, encoding="utf-8")
        CONFIG_REFERENCE_PATH.write_text(config_reference(), encoding="utf-8")
        print(f"wrote {REFERENCE_PATH}, {CONFIG_REFERENCE_PATH}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
