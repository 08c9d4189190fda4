"""The command-line vocabulary: every option described, one word per idea, aliases
hidden but accepted, and docs/reference/cli.md generated from the parser."""

from __future__ import annotations

import re

import pytest

from dualarm.cli import build_parser
from dualarm.cli._reference import REFERENCE_PATH, iter_options, reference, undocumented
from tests.support import ROOT

#: Older spellings: accepted, hidden from --help, and the option they spell.
OLDER = [
    (["replay", "L", "--out", "D", "--no-plots"], "no_figures", True),
    (["replay", "L", "--out", "D", "--no-figure"], "no_figures", True),
    (["simulate", "--no-plots"], "no_figures", True),
    (["analyze", "L", "--out", "D", "--no-figure"], "no_figures", True),
    (["campaign", "--out", "D", "--no-figure"], "no_figures", True),
    (["fit", "U", "--base-link", "a", "--tip-link", "b", "--out", "x", "--force"],
     "overwrite", True),
    (["monitor", "--stats-json", "s.json"], "json_file", "s.json"),
    (["loadtest", "--json", "r.json"], "json", "r.json"),
]


def test_every_command_and_option_has_a_description():
    assert undocumented(build_parser()) == []


def test_a_missing_help_text_is_found():
    import argparse

    p = argparse.ArgumentParser(prog="dualarm")
    sub = p.add_subparsers(dest="command")
    c = sub.add_parser("x", help="a command", description="A command.")
    c.add_argument("--bare")
    c.add_argument("--orphan", help=argparse.SUPPRESS)
    sub.add_parser("y")
    assert sorted(undocumented(p)) == [
        "dualarm x --bare: no help text",
        "dualarm x --orphan: hidden, and no shown option has its dest 'orphan'",
        "dualarm y: no description", "dualarm y: no one-line help"]


@pytest.mark.parametrize("argv, dest, value", OLDER)
def test_older_spellings_are_accepted_and_hidden(argv, dest, value):
    parser = build_parser()
    assert getattr(parser.parse_args(argv), dest) == value
    sub = parser._subparsers._group_actions[0].choices[argv[0]]
    old = next(a for a in argv if a.startswith("--") and a not in ("--out", "--base-link",
                                                                    "--tip-link"))
    if old != "--json":  # loadtest --json is shown: without FILE it prints to stdout
        assert re.search(rf"{old}(?![\w-])", sub.format_help()) is None


def test_one_word_per_idea():
    """No command shows an alias; every no-figures option is --no-figures, every
    overwrite option --overwrite, every JSON file option --json-file."""
    opts = [o for o in iter_options(build_parser()) if not o.hidden]
    shown = {f for o in opts for f in o.flags}
    assert not shown & {"--no-plots", "--no-figure", "--force", "--stats-json"}
    for o in opts:
        if o.dest == "no_figures":
            assert o.flags == ("--no-figures",), o
        if o.dest == "overwrite":
            assert o.flags == ("--overwrite",), o
        if o.dest == "json_file":
            assert o.flags == ("--json-file",), o
    commands_with = {o.command for o in opts if o.dest == "no_figures"}
    assert commands_with == {"simulate", "campaign", "replay", "analyze"}
    writers = {o.command for o in opts if o.dest == "overwrite"}
    assert writers == {"simulate", "campaign", "replay", "plot", "analyze", "fit", "validate",
                       "monitor", "loadtest"}


def test_live_logs_and_key_files_say_they_are_never_replaced():
    opts = {(o.command, o.flags[0]): o.help for o in iter_options(build_parser()) if o.flags}
    assert "never replaced" in opts[("monitor", "--log")]
    assert "never replaced" in opts[("ros2", "--log")]
    assert "never overwritten" in opts[("keygen", "--out")]


def test_the_committed_reference_is_the_generated_one():
    """docs/reference/cli.md == `python -m dualarm.cli._reference`; after changing an
    option, run `python -m dualarm.cli._reference --write`."""
    path = ROOT / REFERENCE_PATH
    assert path.read_text(encoding="utf-8") == reference(), (
        f"{REFERENCE_PATH} is stale: run `python -m dualarm.cli._reference --write`")


def test_reference_lists_every_command_and_shown_option():
    text = reference()
    opts = list(iter_options(build_parser()))
    for o in opts:
        if o.flags and not o.hidden:
            assert f"`{o.flags[0]}" in text, o
    assert "alias: `--no-plots`, `--no-figure`" in text
    assert "alias: `--force`" in text and "alias: `--stats-json`" in text


def test_the_committed_config_reference_is_the_generated_one():
    from dualarm.cli._reference import CONFIG_REFERENCE_PATH, config_reference

    path = ROOT / CONFIG_REFERENCE_PATH
    assert path.read_text(encoding="utf-8") == config_reference(), (
        f"{CONFIG_REFERENCE_PATH} is stale: run `python -m dualarm.cli._reference --write`")


def test_the_config_reference_names_every_key_the_checker_knows():
    from dataclasses import fields

    from dualarm import config as C
    from dualarm.cli._reference import config_reference

    text = config_reference()
    known = set(C._TOP_KEYS) | C._MOUNT_KEYS | C._ARM_KEYS | C._URDF_KEYS | {"preset"}
    missing = sorted(k for k in known if f"`{k}`" not in text and f"[{k}]" not in text)
    assert missing == []
    for section, cls in C.SETTINGS.items():
        assert f"## `[{section}]`" in text
        for f in fields(cls):
            key = f.metadata["key"]
            assert key.doc, f"[{section}] {f.name} has no description"
            assert f"| `{f.name}` |" in text
