"""The command line, through dualarm.cli.main (no subprocess)."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.cli import CLIError, main
from dualarm.cli._common import parse_joints
from dualarm.config import parse_config
from dualarm.geometry.presets import DEFAULT_PRESET, preset
from dualarm.logs import pair_code
from tests.support import DATA

LEFT_DEG = "0,30,0,-60,0,45,0"
RIGHT_DEG = "0,-30,0,60,0,-45,0"
PAPER = DualArmSystem.paper()
#: The system of every command without --preset/--config.
DEFAULT = preset(DEFAULT_PRESET).system


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_a_config_file_is_named_as_a_log_records_it(tmp_path, capsys):
    """A file's system is a preset when it equals one, else "a system that is no preset",
    the words of a replay's record (not the base preset it was built on)."""
    from dualarm.logs import log_system

    same = tmp_path / "same.toml"
    same.write_text('[system]\npreset = "paper"\n')
    other = tmp_path / "other.toml"
    other.write_text('threshold = 0.25\n')
    for path, want in ((same, "preset paper"), (other, "a system that is no preset")):
        code, out, _ = run(capsys, "distance", "--config", str(path), "--left", LEFT_DEG,
                           "--right", RIGHT_DEG, "--degrees")
        assert code == 0
        assert out.splitlines()[0].startswith(f"system       : {path}: {want} (sha256 ")
    digest = log_system(DualArmSystem.paper(), name="paper").digest
    assert f"(sha256 {digest[:12]})" in run(capsys, "distance", "--config", str(same),
                                            "--left", LEFT_DEG, "--right", RIGHT_DEG,
                                            "--degrees")[1]


def test_distance_text_degrees(capsys):
    code, out, err = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG,
                         "--degrees")
    assert code == 0 and err == ""
    from dualarm.logs import log_system

    digest = log_system(DEFAULT, name=DEFAULT_PRESET).digest
    # the first line names the system judged with, as monitor, ros2 and the log readers do
    assert out.splitlines()[0] == f"system       : preset {DEFAULT_PRESET} (sha256 {digest[:12]})"
    res = DEFAULT.min_distance(np.radians([0, 30, 0, -60, 0, 45, 0]),
                             np.radians([0, -30, 0, 60, 0, -45, 0]))
    assert f"d  = {float(res.distance):.4f} m" in out
    assert f"dc = {float(res.clearance):.4f} m" in out
    i, j = (int(v) for v in res.pair)
    assert f"closest pair : {pair_code(i, j)}" in out  # the log's form, e.g. BC-B'C'
    assert "left witness : [" in out and "right witness: [" in out
    verdict = "BELOW THRESHOLD" if res.below_threshold else "above threshold"
    assert verdict in out


def test_distance_json_matches_library(capsys):
    ql, qr = np.array([-0.1, 0.5, -0.2, -1.0, 0.3, 0.8, 0.0]), np.zeros(7)
    # a value that starts with '-' is still read as the joint list, not as an option
    code, out, _ = run(capsys, "distance", "--left", ",".join(repr(float(v)) for v in ql),
                       "--right", ",".join(repr(float(v)) for v in qr), "--json")
    assert code == 0
    data = json.loads(out)
    res = DEFAULT.min_distance(ql, qr)
    assert data["d"] == float(res.distance)
    assert data["dc"] == float(res.clearance)
    assert data["pair"] == [int(v) for v in res.pair]
    assert data["pair_name"] == pair_code(*(int(v) for v in res.pair))
    assert data["left_point"] == [float(v) for v in res.left_point]
    assert data["right_point"] == [float(v) for v in res.right_point]
    assert data["below_threshold"] == bool(res.below_threshold)
    assert data["threshold"] == DEFAULT.threshold
    assert data["method"] == "exact" and data["units"] == "m"
    from dualarm.logs import log_system

    digest = log_system(DEFAULT, name=DEFAULT_PRESET).digest
    assert data["system_sha256"] == digest
    assert data["system"] == f"preset {DEFAULT_PRESET} (sha256 {digest[:12]})"


def test_degrees_flag_converts(capsys):
    _, a, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG, "--degrees",
                  "--json")
    def rad(text):
        return ",".join(repr(float(v)) for v in np.radians([float(x) for x in text.split(",")]))

    _, b, _ = run(capsys, "distance", "--left", rad(LEFT_DEG), "--right", rad(RIGHT_DEG),
                  "--json")
    assert json.loads(a)["d"] == pytest.approx(json.loads(b)["d"], abs=1e-15)


def test_sampled_method(capsys):
    code, out, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG,
                       "--degrees", "--json", "--method", "sampled", "--parts", "10,20")
    assert code == 0
    sampled = json.loads(out)
    _, out, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG,
                    "--degrees", "--json")
    assert sampled["method"] == "sampled"
    assert sampled["d"] >= json.loads(out)["d"] - 1e-12


@pytest.mark.parametrize("left, match", [
    ("1,2,3", r"--left needs 7 comma-separated joint angles \(the system.s arm has 7 "
              r"joints\), got 3"),
    ("1,2,3,4,5,6,7,8", r"--left needs 7 comma-separated joint angles \(the system.s arm "
                        r"has 7 joints\), got 8"),
    ("a,b,c,d,e,f,g", r"--left: not a number"),
    ("0,0,0,nan,0,0,0", r"--left: NaN or inf"),
    ("0,0,0,inf,0,0,0", r"--left: NaN or inf"),
    ("0,3,0,0,0,0,0", r"--left joint 2 = 3 rad is outside its limits"),
])
def test_bad_joints_exit_2(capsys, left, match):
    code, out, err = run(capsys, "distance", "--left", left, "--right", "0,0,0,0,0,0,0")
    assert code == 2 and out == ""
    assert err.startswith("dualarm distance: error: ")
    assert len(err.strip().splitlines()) == 1
    import re
    assert re.search(match, err)


def test_no_check_limits(capsys):
    code, out, _ = run(capsys, "distance", "--left", "0,3,0,0,0,0,0", "--right",
                       "0,0,0,0,0,0,0", "--no-check-limits", "--json")
    assert code == 0 and np.isfinite(json.loads(out)["d"])


def test_bad_parts_is_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["distance", "--left", LEFT_DEG, "--right", RIGHT_DEG, "--parts", "0,5"])
    assert exc.value.code == 2
    assert "M and N must be >= 1" in capsys.readouterr().err


def test_config_show_loads_back(capsys):
    for argv in (["config", "--show"], ["config"]):
        code, out, _ = run(capsys, *argv)
        assert code == 0
        system = parse_config(tomllib.loads(out)).system
        q = np.random.default_rng(50).uniform(-1, 1, (10, 7))
        assert np.allclose(system.min_distance(q, q[::-1]).clearance,
                           DEFAULT.min_distance(q, q[::-1]).clearance, atol=1e-12)


def test_config_override(tmp_path, capsys):
    path = tmp_path / "r.toml"
    path.write_text("radius = 0.05\nthreshold = 0.5\n", encoding="utf-8")
    code, out, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG,
                       "--degrees", "--json", "--config", str(path))
    assert code == 0
    data = json.loads(out)
    assert data["dc"] == pytest.approx(data["d"] - 0.1, abs=1e-15)
    assert data["threshold"] == 0.5
    code, out, _ = run(capsys, "config", "--show", "--config", str(path))
    shown = tomllib.loads(out)
    assert shown["radius"] == 0.05 and shown["threshold"] == 0.5
    assert shown["left"]["d"] == [float(v) for v in PAPER.left.d]


def test_bad_config_file_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("radious = 0.05\n", encoding="utf-8")
    for argv in (["distance", "--left", LEFT_DEG, "--right", RIGHT_DEG, "--config", str(path)],
                 ["config", "--show", "--config", str(path)]):
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == ""
        assert str(path) in err and "unknown key" in err
    code, _, err = run(capsys, "config", "--config", str(tmp_path / "missing.toml"))
    assert code == 2 and "cannot read config file" in err


def test_parse_joints():
    assert np.allclose(parse_joints(" 0, 90 ,0,0,0,0,180", "--left", degrees=True),
                       np.radians([0, 90, 0, 0, 0, 0, 180]))
    assert np.array_equal(parse_joints("1,2,3,4,5,6,7", "--x", degrees=False),
                          np.arange(1.0, 8.0))
    with pytest.raises(CLIError, match="--x: empty field 8"):  # not silently
        parse_joints("1,2,3,4,5,6,7,", "--x", degrees=False)


def test_one_pair_name_form_in_distance_json_and_logs(capsys):
    _, out, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right", RIGHT_DEG,
                    "--degrees", "--json")
    name = json.loads(out)["pair_name"]
    assert "–" not in name and name in {pair_code(i, j) for i in range(4) for j in range(4)}


def test_out_of_limit_joint_in_degrees_names_the_flag(capsys):
    code, out, err = run(capsys, "distance", "--left", LEFT_DEG, "--right",
                         "0,200,0,-60,0,45,0", "--degrees")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert ("--right joint 2 = 200 deg is outside its limits [-120, 120] deg "
            "(pass --no-check-limits to skip this check)") in err
    assert "check_limits=False" not in err and "rad" not in err
    code, _, err = run(capsys, "distance", "--left", "0,0,0,0,0,0,3.1", "--right",
                       "0,0,0,0,0,0,0")
    assert code == 2 and "--left joint 7 = 3.1 rad is outside its limits" in err
    code, out, _ = run(capsys, "distance", "--left", LEFT_DEG, "--right",
                       "0,200,0,-60,0,45,0", "--degrees", "--no-check-limits")
    assert code == 0 and "dc =" in out


def test_empty_field_in_a_joint_list_is_rejected(capsys):
    for bad in ("0,30,0,-60,0,45,0,", "0,30,,-60,0,45,0", ",0,30,0,-60,0,45,0"):
        code, _, err = run(capsys, "distance", "--left", bad, "--right", RIGHT_DEG,
                           "--degrees")
        assert code == 2 and "--left: empty field" in err, bad


def test_simulate_help_says_all_as_the_readme():
    from dualarm.cli import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices["simulate"]
    assert "{I,II,III,all,I1..III4}" in sub.format_usage()  # no upper-case ALL


@pytest.mark.parametrize("command", ["monitor", "ros2"])
def test_safety_commands_default_to_the_covered_preset(command, tmp_path):
    """monitor and ros2 claim safety: without --preset and --config they use the radii that
    cover the LBR iiwa 7 housings, not the paper's r = 0.07 m; a config file names its own."""
    from dualarm.cli import build_parser
    from dualarm.cli._common import load_system_arg, preset_arg
    from dualarm.geometry.presets import SAFETY_PRESET

    parser = build_parser()
    args = parser.parse_args([command])
    assert preset_arg(args) == SAFETY_PRESET == "iiwa7-covered"
    system = load_system_arg(args.config, preset=preset_arg(args)).system
    np.testing.assert_allclose(system.radii, [[0.130, 0.115, 0.115, 0.099]] * 2)
    assert len(system.pairs) == 15  # every pair but the constant AB-A'B'
    assert preset_arg(parser.parse_args([command, "--preset", "paper"])) == "paper"
    cfg = tmp_path / "system.toml"
    cfg.write_text("threshold = 0.25\n")
    assert preset_arg(parser.parse_args([command, "--config", str(cfg)])) is None
    # a file without [system] preset starts from the same default system
    fsys = load_system_arg(str(cfg), preset=None)
    assert fsys.preset == SAFETY_PRESET and fsys.system.threshold == 0.25
    np.testing.assert_array_equal(fsys.system.radii, system.radii)


_EVERY_COMMAND = [
    ["distance", "--left", "0,0,0,0,0,0,0", "--right", "0,0,0,0,0,0,0"], ["config"],
    ["fit", "U", "--base-link", "a", "--tip-link", "b", "--out", "F"], ["validate"],
    ["simulate"], ["campaign", "--out", "D"], ["monitor"], ["ros2"],
    ["replay", "LOG", "--out", "D"], ["plot", "LOG", "--out", "D"],
    ["analyze", "LOG", "--out", "D"], ["view", "LOG"]]


@pytest.mark.parametrize("argv", _EVERY_COMMAND, ids=lambda a: a[0])
def test_every_command_defaults_to_one_system(argv):
    """One default system: every command without --preset/--config judges with
    DEFAULT_PRESET (feed sends joint angles; the monitor it feeds judges)."""
    from dualarm.cli import build_parser
    from dualarm.cli._common import load_system_arg, preset_arg
    from dualarm.geometry.presets import DEFAULT_PRESET

    args = build_parser().parse_args(argv)
    if argv[0] == "campaign":
        assert args.preset == DEFAULT_PRESET
        return
    name = preset_arg(args) or args.preset
    assert load_system_arg(getattr(args, "config", None), preset=name).preset == \
        DEFAULT_PRESET == "iiwa7-covered"


def test_monitor_timeout_in_ms_is_refused_like_in_a_config(capsys):
    """--timeout 5 (meant as 5 ms) would let a 5 s old joint state count as fresh."""
    for argv in (["monitor", "--protocol", "1", "--timeout", "5"], ["ros2", "--timeout", "5"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "above the plausible 1 s" in capsys.readouterr().err


def test_angles_in_degrees_without_the_flag_get_a_hint(capsys):
    assert main(["distance", "--left", "0,30,0,-60,0,45,0", "--right",
                 "0,-30,0,60,0,-45,0"]) == 2
    err = capsys.readouterr().err
    assert "joint 2 = 30 rad is outside its limits" in err and "pass --degrees" in err


@pytest.mark.parametrize("argv", [["replay", "LOG", "--out", "D"], ["plot", "LOG", "--out", "D"],
                                  ["analyze", "LOG", "--out", "D"], ["view", "LOG"]])
def test_commands_that_judge_recorded_sessions_default_to_the_monitors_preset(argv):
    """A replay, fleet analysis or view of a monitor's log judges it with the monitor's
    default system, so it gives what the monitor commanded; --preset paper reproduces the
    paper instead."""
    from dualarm.cli import build_parser
    from dualarm.cli._common import preset_arg
    from dualarm.geometry.presets import SAFETY_PRESET

    parser = build_parser()
    assert preset_arg(parser.parse_args(argv)) == SAFETY_PRESET
    assert preset_arg(parser.parse_args([*argv, "--preset", "paper"])) == "paper"


def test_default_replay_equals_the_default_monitor(tmp_path):
    """dualarm replay of a joint log, with no --config/--preset, gives the dc of the
    monitor's default (covered) system row by row."""

    from dualarm.geometry.presets import SAFETY_PRESET, preset
    from dualarm.logs import read_log

    log = DATA / "replay_small.csv"
    assert main(["replay", str(log), "--no-plots", "--out", str(tmp_path)]) == 0
    out = read_log(tmp_path / "replay.csv")
    rec = read_log(log)
    ref = preset(SAFETY_PRESET).system.min_distance(rec.q_left, rec.q_right)
    np.testing.assert_allclose(out.dc, ref.clearance, atol=1e-6)


@pytest.mark.parametrize("argv, want", [
    (["replay", "x.csv", "--out", "o", "--overwirte"],
     "dualarm replay: error: unrecognized arguments: --overwirte (--overwirte: did you mean "
     "--overwrite?)"),
    (["simulate", "--moton", "I"], "dualarm simulate: error: unrecognized arguments: --moton I"),
    (["distance", "--preset", "iiwa7", "--left", "0,0,0,0,0,0,0", "--right", "0,0,0,0,0,0,0"],
     "dualarm distance: error: argument --preset: invalid choice: 'iiwa7'"),
    (["simulate", "--motion", "IV"],
     "dualarm simulate: error: argument --motion: expected I, II, III, all or a session"),
    (["frobnicate"], "dualarm: error: argument COMMAND: invalid choice: 'frobnicate'"),
    # no option prefixes: `--force` is not `--force-limit`, `--json` not `--json-file`
    (["simulate", "--force", "1"], "dualarm simulate: error: unrecognized arguments: --force "
     "1 (--force: did you mean --force-limit?)"),
    (["monitor", "--json", "f"], "dualarm monitor: error: unrecognized arguments: --json f "
     "(--json: did you mean --json-file?)"),
    # a far spelling gets no suggestion (`--config` is no `--no-figures`)
    (["campaign", "--out", "o", "--config", "x.toml"], "dualarm campaign: error: "
     "unrecognized arguments: --config x.toml (see"),
    # a hidden alias is accepted but never suggested
    (["replay", "x.csv", "--out", "o", "--no-figur"], "dualarm replay: error: unrecognized "
     "arguments: --no-figur (--no-figur: did you mean --no-figures?)"),
])
def test_argument_errors_are_one_line_naming_the_command(capsys, argv, want):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.count("\n") == 1 and err.startswith(want), err
    assert "usage:" not in err and err.rstrip().endswith("--help`)")
