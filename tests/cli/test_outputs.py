"""One overwrite rule for every command that writes, key files kept out of source trees,
and errors that name the command's flags."""

from __future__ import annotations

import json
import math
import os
import stat

import pytest

from dualarm.cli import main
from dualarm.cli._common import flag_words, git_worktree_of
from tests.support import DATA

RAD = DATA / "replay_small.csv"
DEG = DATA / "replay_small_deg.csv"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _refused(code: int, err: str, *paths) -> None:
    """The rule's one line: exit 2, the files named, --overwrite named."""
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert "--overwrite" in err and "never overwritten" in err, err
    for p in paths:
        assert str(p) in err, (p, err)


# ------------------------------------------------------------------- --out DIR
@pytest.mark.parametrize("argv", [
    ["simulate", "--motion", "I", "--duration", "0.1"],
    ["campaign", "--quick"],
    ["plot", "{full}"],
    ["validate", "--samples", "5"],
    ["replay", str(RAD), "--no-figures"],
    ["analyze", str(RAD), "--no-figures"],
], ids=lambda a: a[0])
def test_an_out_dir_that_is_a_file_is_refused_at_once_in_one_line(tmp_path, capsys, argv):
    full = tmp_path / "r" / "replay.csv"
    if "{full}" in argv:
        assert run(capsys, "replay", RAD, "--no-figures", "--out", tmp_path / "r")[0] == 0
    afile = tmp_path / "afile"
    afile.write_bytes(b"not a directory")
    code, out, err = run(capsys, *[str(full) if a == "{full}" else a for a in argv],
                         "--out", afile)
    assert code == 2, err
    assert err.strip().splitlines() == [
        f"dualarm {argv[0]}: error: --out {afile}: is a file, expected a directory "
        "(created if missing)"], err
    assert afile.read_bytes() == b"not a directory"
    if argv[0] == "validate":   # refused before the work: no report printed
        assert "over-estimate" not in out


# ------------------------------------------------------------------- the overwrite rule
def test_replay_replaces_its_log_only_with_overwrite(tmp_path, capsys):
    argv = ["replay", RAD, "--preset", "paper", "--no-figures", "--out", tmp_path]
    assert run(capsys, *argv)[0] == 0
    first = (tmp_path / "replay.csv").read_bytes()
    deg = ["replay", DEG, "--degrees", "--preset", "paper", "--no-figures", "--out", tmp_path]
    code, _, err = run(capsys, *deg)
    _refused(code, err, tmp_path / "replay.csv")
    assert (tmp_path / "replay.csv").read_bytes() == first
    assert run(capsys, *deg, "--overwrite")[0] == 0
    assert (tmp_path / "replay.csv").read_bytes() != first  # the degrees log's rows


def test_replay_refuses_figures_that_exist(tmp_path, capsys):
    (tmp_path / "distance.png").write_bytes(b"an earlier figure")
    code, _, err = run(capsys, "replay", RAD, "--out", tmp_path)
    _refused(code, err, tmp_path / "distance.png")
    assert not (tmp_path / "replay.csv").exists()
    assert (tmp_path / "distance.png").read_bytes() == b"an earlier figure"
    # without figures the figure is no output of the run
    assert run(capsys, "replay", RAD, "--out", tmp_path, "--no-figures")[0] == 0


def test_plot_refuses_to_replace_figures_unless_overwrite(tmp_path, capsys):
    assert run(capsys, "replay", RAD, "--no-figures", "--out", tmp_path / "r")[0] == 0
    full = tmp_path / "r" / "replay.csv"
    out = tmp_path / "fig"
    out.mkdir()
    (out / "run_force.png").write_bytes(b"an earlier figure")
    code, _, err = run(capsys, "plot", full, "--out", out, "--prefix", "run_")
    _refused(code, err, out / "run_force.png")
    assert "--prefix" in err
    assert (out / "run_force.png").read_bytes() == b"an earlier figure"
    assert run(capsys, "plot", full, "--out", out, "--prefix", "run_", "--overwrite")[0] == 0
    assert (out / "run_force.png").read_bytes()[:4] == b"\x89PNG"


def test_analyze_refuses_reports_that_exist(tmp_path, capsys):
    (tmp_path / "fleet.md").write_text("an earlier report\n")
    code, _, err = run(capsys, "analyze", RAD, "--out", tmp_path, "--no-figures")
    _refused(code, err, tmp_path / "fleet.md")
    assert (tmp_path / "fleet.md").read_text() == "an earlier report\n"


def test_validate_refuses_a_report_that_exists(tmp_path, capsys):
    (tmp_path / "validate.md").write_text("an earlier report\n")
    code, _, err = run(capsys, "validate", "--out", tmp_path, "--samples", "1")
    _refused(code, err, tmp_path / "validate.md")


def test_fit_names_overwrite_and_accepts_force(tmp_path, capsys):
    out = tmp_path / "fitted.toml"
    out.write_text("# an earlier fit\n")
    for flag in ("--overwrite", "--force"):  # parsed, then refused at the URDF: not found
        code, _, err = run(capsys, "fit", tmp_path / "none.urdf", "--base-link", "a",
                           "--tip-link", "b", "--out", out, flag)
        assert code == 2 and "exists" not in err
    code, _, err = run(capsys, "fit", tmp_path / "none.urdf", "--base-link", "a",
                       "--tip-link", "b", "--out", out)
    _refused(code, err, out)
    assert out.read_text() == "# an earlier fit\n"


def test_overwrite_replaces_only_regular_files(tmp_path, capsys):
    """`--overwrite` onto a FIFO (a device such as /dev/full alike), directly or behind a
    symlink, is refused: replacing it would destroy it."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "link.toml"
    link.symlink_to(fifo)
    for out in (fifo, link):
        code, _, err = run(capsys, "fit", tmp_path / "none.urdf", "--base-link", "a",
                           "--tip-link", "b", "--out", out, "--overwrite")
        assert code == 2 and "not a regular file: --overwrite replaces only files" in err
        assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_monitor_json_file_is_refused_before_the_run(tmp_path, capsys):
    stats = tmp_path / "stats.json"
    stats.write_text("{}\n")
    for flag in ("--json-file", "--stats-json"):
        code, _, err = run(capsys, "monitor", "--protocol", "1", flag, stats,
                           "--duration", "0.1")
        _refused(code, err, stats)
    assert stats.read_text() == "{}\n"


def test_monitor_json_file_with_overwrite(tmp_path, capsys):
    stats = tmp_path / "stats.json"
    stats.write_text("{}\n")
    code, _, err = run(capsys, "monitor", "--protocol", "1", "--listen", "127.0.0.1:0",
                       "--json-file", stats, "--overwrite", "--duration", "0.2", "--quiet")
    assert code == 0, err
    summary = json.loads(stats.read_text())
    assert summary["received"] == 0 and "latency_us" in summary


def test_monitor_json_file_on_its_log_or_key_file_is_refused_even_with_overwrite(
        tmp_path, capsys):
    """The JSON written at exit would replace the session's log (or its key file): the
    same file by name, through a symlink or a hard link is refused before the run."""
    from dualarm.service import generate_keys, write_keys

    log = tmp_path / "run.csv"
    link = tmp_path / "link.json"
    link.symlink_to(log)
    for json_file, extra in ((log, ()), (link, ()), (log, ("--overwrite",))):
        code, _, err = run(capsys, "monitor", "--protocol", "1", "--listen", "127.0.0.1:0",
                           "--log", log, "--json-file", json_file, *extra,
                           "--duration", "0.1")
        assert code == 2 and "is the same file as --log" in err, err
        assert not log.exists()
    keys = write_keys(tmp_path / "keys", generate_keys())
    before = keys.read_bytes()
    hard = tmp_path / "hard.json"
    os.link(keys, hard)
    for json_file in (keys, hard):
        code, _, err = run(capsys, "monitor", "--key-file", keys, "--listen", "127.0.0.1:0",
                           "--json-file", json_file, "--overwrite", "--duration", "0.1")
        assert code == 2 and "is the same file as --key-file" in err, err
    assert keys.read_bytes() == before


def test_a_json_file_that_appears_during_the_run_is_kept(tmp_path, capsys):
    """Checked at the start, written at exit: a file made at the path meanwhile is not
    replaced without --overwrite; the JSON goes to stderr and the exit status says so."""
    from dualarm.cli.service import write_json

    p = tmp_path / "stats.json"
    assert write_json(p, {"ticks": 1}, overwrite=False)
    assert json.loads(p.read_text()) == {"ticks": 1}
    p.write_text("a file made meanwhile\n")
    assert not write_json(p, {"ticks": 2, "x": float("nan")}, overwrite=False)
    assert p.read_text() == "a file made meanwhile\n"
    err = capsys.readouterr().err
    assert "appeared during the run and is not replaced" in err
    assert json.loads(err.split("\n", 1)[1]) == {"ticks": 2, "x": None}
    assert [f.name for f in tmp_path.iterdir()] == ["stats.json"]  # no temporary left
    # with --overwrite the file is replaced whole; a symlink there is replaced, not
    # written through
    target = tmp_path / "old.csv"
    target.write_text("an earlier session\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert write_json(link, {"ticks": 3}, overwrite=True)
    assert target.read_text() == "an earlier session\n"
    assert json.loads(link.read_text()) == {"ticks": 3} and not link.is_symlink()
    # a folder gone by the end: the JSON on stderr, naming the path asked for
    capsys.readouterr()
    assert not write_json(tmp_path / "gone" / "s.json", {"ticks": 4}, overwrite=False)
    err = capsys.readouterr().err
    assert f"{tmp_path / 'gone' / 's.json'} cannot be written" in err and ".part" not in err
    assert json.loads(err.split("\n", 1)[1]) == {"ticks": 4}


def test_a_json_file_in_a_missing_folder_is_refused_before_the_run(tmp_path, capsys):
    for cmd in (["monitor", "--protocol", "1", "--listen", "127.0.0.1:0"],
                ["loadtest", "--duration", "1"]):
        code, _, err = run(capsys, *cmd, "--json-file", tmp_path / "nodir" / "j.json",
                           "--duration", "0.1")
        assert code == 2 and "the folder" in err and "does not exist" in err, err
    (tmp_path / "afile").write_text("x")
    code, _, err = run(capsys, "monitor", "--protocol", "1", "--json-file",
                       tmp_path / "afile" / "j.json", "--duration", "0.1")
    assert code == 2 and "afile is not a folder" in err, err


def test_a_live_log_is_never_replaced_even_with_overwrite(tmp_path, capsys):
    log = tmp_path / "run.csv"
    log.write_text("an earlier session\n")
    code, _, err = run(capsys, "monitor", "--protocol", "1", "--listen", "127.0.0.1:0",
                       "--log", log, "--overwrite", "--duration", "0.1")
    assert code == 2 and "--log" in err and "never overwritten" in err
    assert log.read_text() == "an earlier session\n"


def test_loadtest_json_file_is_refused_before_the_run(tmp_path, capsys):
    res = tmp_path / "load.json"
    res.write_text("{}\n")
    for argv in (["--json-file", res], ["--json", res]):
        code, _, err = run(capsys, "loadtest", "--duration", "1", *argv)
        _refused(code, err, res)


def test_campaign_refuses_its_report_unless_overwrite(tmp_path, capsys):
    (tmp_path / "campaign.md").write_text("an earlier campaign\n")
    code, _, err = run(capsys, "campaign", "--quick", "--out", tmp_path, "--quiet")
    _refused(code, err, tmp_path / "campaign.md")


# ------------------------------------------------------------------------------ keygen
def test_keygen_warns_inside_a_git_working_tree(tmp_path, capsys):
    repo = tmp_path / "repo"
    (repo / ".git").mkdir(parents=True)
    code, out, err = run(capsys, "keygen", "--out", repo / "keys")
    assert code == 0 and "wrote the left, right and status keys" in out
    assert len(err.strip().splitlines()) == 1
    assert "inside the git working tree" in err and str(repo) in err
    assert "~/.config/dualarm/keys" in err


def test_keygen_outside_a_working_tree_creates_a_private_folder(tmp_path, capsys):
    if git_worktree_of(tmp_path / "x") is not None:
        pytest.skip(f"the temporary folder {tmp_path} is inside a git working tree")
    path = tmp_path / "config" / "dualarm" / "keys"
    code, _, err = run(capsys, "keygen", "--out", path)
    assert code == 0 and err == ""
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
    code, _, err = run(capsys, "keygen", "--out", path)
    assert code == 2 and "never overwritten" in err


def test_git_worktree_of():
    from tests.support import ROOT

    if (ROOT / ".git").exists():
        assert git_worktree_of(ROOT / "keys") == ROOT
        assert git_worktree_of(ROOT / "a" / "b" / "keys") == ROOT


def test_keygen_help_suggests_a_path_outside_the_tree(capsys):
    with pytest.raises(SystemExit):
        main(["keygen", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "~/.config/dualarm/keys" in text and "/etc/dualarm/keys" in text


def test_gitignore_ignores_key_files():
    from tests.support import ROOT

    lines = (ROOT / ".gitignore").read_text().splitlines()
    assert "*.keys" in lines and "keys" in lines


# ------------------------------------------------------------------ errors name flags
def test_flag_words():
    flags = {"base_link": "--base-link", "key_links": "--key-links",
             "joint_names['left']": "--left-joints", "log": "--log"}
    assert flag_words("a.urdf: base_link 'x' is not a link (links: base_link, l1)",
                      flags) == "a.urdf: --base-link 'x' is not a link (links: base_link, l1)"
    assert flag_words("a.urdf: key_links[2] link 'y'", flags) == "a.urdf: --key-links[2] link 'y'"
    assert flag_words("`joint_names['left']` needs 7", flags) == "--left-joints needs 7"
    assert flag_words("the `log` file x exists; a log is", flags) == \
        "the --log file x exists; a log is"


def test_bag_errors_name_the_flags(tmp_path, capsys):
    code, _, err = run(capsys, "replay", tmp_path, "--left-topic", "/l", "--right-topic", "/r",
                       "--max-skew", "-1", "--out", tmp_path / "o")
    assert code == 2 and "--max-skew" in err and "max_skew" not in err


def test_simulate_errors_name_the_flags(tmp_path, capsys):
    pytest.importorskip("mujoco")
    code, _, err = run(capsys, "simulate", "--motion", "I", "--preset", "paper",
                       "--approach-time", "-1", "--out", tmp_path, "--quiet", "--no-figures")
    assert code == 2 and "--approach-time" in err and "approach_time" not in err


def test_plot_errors_name_the_flags(tmp_path, capsys):
    assert run(capsys, "replay", RAD, "--no-figures", "--out", tmp_path)[0] == 0
    code, _, err = run(capsys, "plot", tmp_path / "replay.csv", "--out", tmp_path / "f",
                       "--prefix", "a/b")
    assert code == 2 and "--prefix" in err and "`prefix`" not in err


def test_ros2_errors_name_the_flags(capsys):
    pytest.importorskip("cyclonedds")
    code, _, err = run(capsys, "ros2", "--domain", "999", "--duration", "0.1", "--loopback")
    assert code == 2 and "--domain" in err and "domain_id" not in err


def test_urdf_errors_name_the_flags(tmp_path, capsys):
    pytest.importorskip("yourdfpy")
    from dualarm.geometry.presets import IIWA14_BASE_LINK, iiwa14_urdf

    try:
        urdf = iiwa14_urdf()
    except ValueError as exc:
        pytest.skip(str(exc))
    code, _, err = run(capsys, "fit", urdf, "--base-link", IIWA14_BASE_LINK, "--tip-link",
                       "no_such_link", "--out", tmp_path / "x.toml")
    assert code == 2 and "--tip-link 'no_such_link'" in err
    code, _, err = run(capsys, "validate", "--urdf", urdf, "--base-link", IIWA14_BASE_LINK,
                       "--tip-link", "lbr_iiwa_link_7", "--key-links", "a,b,c,d,e",
                       "--samples", "1")
    assert code == 2 and "--key-links" in err and "key_links" not in err


def test_loadtest_json_prints_one_object_on_stdout(tmp_path, capsys, monkeypatch):
    """--json: stdout is the JSON alone (the tables go to stderr); --json-file FILE and the
    older --json FILE write the same object (NaN as null)."""
    from dualarm.service import loadtest as LT

    monkeypatch.setattr(LT, "run_load", lambda **kw: {"rate_hz": kw["rate"], "p99": math.nan})
    monkeypatch.setattr(LT, "run_faults", lambda **kw: {"scenarios": []})
    monkeypatch.setattr(LT, "format_load_table", lambda r: "| load table |")
    monkeypatch.setattr(LT, "format_fault_table", lambda r: "| fault table |")
    code, out, err = run(capsys, "loadtest", "--rate", "10", "--faults", "--json")
    assert code == 0
    assert json.loads(out) == {"load": {"rate_hz": 10.0, "p99": None},
                               "faults": {"scenarios": []}}
    assert "| load table |" in err and "| fault table |" in err
    for argv in (["--json-file", tmp_path / "a.json"], ["--json", tmp_path / "b.json"]):
        code, out, _ = run(capsys, "loadtest", "--rate", "10", *argv)
        assert code == 0 and "| load table |" in out
        assert json.loads(argv[1].read_text()) == {"load": {"rate_hz": 10.0, "p99": None}}


def test_a_six_joint_robot_is_fitted_and_measured_but_not_monitored(tmp_path, capsys):
    # the logs and the protocol carry 7 angles per arm: one clear line, no traceback
    pybullet_data = pytest.importorskip("pybullet_data")
    root = os.path.join(pybullet_data.getDataPath(), "xarm")
    cfg = tmp_path / "xarm.toml"
    assert run(capsys, "fit", os.path.join(root, "xarm6_robot.urdf"), "--base-link",
               "link_base", "--tip-link", "link6", "--package-dir", root, "--hulls", "none",
               "--out", cfg)[0] == 0
    code, out, err = run(capsys, "distance", "--config", cfg, "--left", "0,0.5,-1,0,0.8,0",
                         "--right", "0,0.5,-1,0,0.8,0")
    assert code == 0 and "dc = " in out, err
    code, _, err = run(capsys, "distance", "--config", cfg, "--left", "0,0,0,0,0,0,0",
                       "--right", "0,0,0,0,0,0")
    assert code == 2 and "--left needs 6 comma-separated joint angles" in err
    for argv in (["replay", RAD, "--no-figures", "--out", tmp_path / "r"],
                 ["analyze", RAD, "--no-figures", "--out", tmp_path / "a"],
                 ["monitor", "--protocol", "1", "--duration", "0.1"]):
        code, _, err = run(capsys, *argv, "--config", cfg)
        assert code == 2 and err.count("\n") == 1, err
        assert "arms have 6 and 6 joints; the logs and the monitor's protocol carry 7" in err
    assert not (tmp_path / "r").exists() and not (tmp_path / "a").exists()
    from dualarm.analysis.replay import replay
    from dualarm.config import load_config
    from dualarm.logs import read_log

    with pytest.raises(ValueError, match=r"two 7-joint arms .* arms of 6 and 6 joints"):
        replay(read_log(RAD), load_config(cfg).system)


def test_replay_overwrite_keeps_the_old_log_until_the_new_one_is_complete(tmp_path, capsys):
    argv = ["replay", RAD, "--preset", "paper", "--no-figures", "--out", tmp_path]
    assert run(capsys, *argv)[0] == 0
    old = (tmp_path / "replay.csv").read_bytes()
    bad = tmp_path / "bad.csv"
    lines = RAD.read_text().splitlines()
    lines[60] = lines[60].replace(lines[60].split(",")[3], "abc", 1)   # row 60: not a number
    bad.write_text("\n".join(lines) + "\n")
    code, _, err = run(capsys, "replay", bad, "--preset", "paper", "--no-figures", "--out",
                       tmp_path, "--overwrite")
    assert code == 2 and "not a number" in err
    assert (tmp_path / "replay.csv").read_bytes() == old        # nothing lost
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "replay.csv"]
    # a log replayed onto itself is refused, not deleted
    code, _, err = run(capsys, "replay", tmp_path / "replay.csv", "--no-figures", "--out",
                       tmp_path, "--overwrite")
    assert code == 2 and "replaying a log onto itself" in err
    assert (tmp_path / "replay.csv").read_bytes() == old
    # a good replay with --overwrite replaces it
    assert run(capsys, "replay", DEG, "--degrees", "--preset", "paper", "--no-figures",
               "--out", tmp_path, "--overwrite")[0] == 0
    assert (tmp_path / "replay.csv").read_bytes() != old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "replay.csv"]


def test_analyze_says_a_session_without_a_judged_row_is_no_verdict(tmp_path, capsys):
    lines = RAD.read_text().splitlines()
    j = lines[0].split(",").index("q_left_2")
    rows = [lines[0]]
    for line in lines[1:]:
        f = line.split(",")
        f[j] = "nan"            # every row a nonfinite fault
        rows.append(",".join(f))
    allnan = tmp_path / "allnan.csv"
    allnan.write_text("\n".join(rows) + "\n")
    code, out, err = run(capsys, "analyze", allnan, RAD, "--out", tmp_path / "a",
                         "--workers", "1", "--no-figures")
    assert code == 1
    assert "allnan: every row is a fault: nothing was judged" in out
    assert "1 of 2 sessions have no verdict or one in doubt" in err
    md = (tmp_path / "a" / "sessions.md").read_text().splitlines()
    row = next(line for line in md if line.startswith("| allnan |")).split(" | ")
    assert row[5:7] == ["—", "—"]             # time below df, detections: no verdict
    assert "nothing was judged" in row[-1]
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "a" / "sessions.parquet").to_pylist()
    assert t[0]["detections"] is None and t[1]["detections"] >= 0   # null, never a 0
    assert t[0]["time_below_df_s"] is None and t[0]["faults"] == t[0]["rows"] > 0


def test_analyze_refuses_a_full_log_with_verdicts_but_no_dc(tmp_path, capsys):
    # a row "safe" or "detected" without the dc it was judged on is a damaged log: the
    # session is an error, never "no detections"
    assert run(capsys, "replay", RAD, "--no-figures", "--out", tmp_path / "r")[0] == 0
    lines = (tmp_path / "r" / "replay.csv").read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    j = lines[head].split(",").index("dc")
    for k in range(head + 1, len(lines)):
        f = lines[k].split(",")
        f[j] = ""
        lines[k] = ",".join(f)
    damaged = tmp_path / "nodc.csv"
    damaged.write_text("\n".join(lines) + "\n")
    code, out, err = run(capsys, "analyze", damaged, "--out", tmp_path / "a", "--workers",
                         "1", "--no-figures")
    assert code == 1, err
    assert "rows have a state other than fault and no finite dc" in out


def test_analyze_names_a_folder_or_pattern_that_matches_no_log(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out, err = run(capsys, "analyze", RAD, empty, str(tmp_path / "none*.csv"),
                         "--out", tmp_path / "a", "--workers", "1", "--no-figures")
    assert code == 1
    assert f"note: {empty} matches no session log" in out
    assert "none*.csv matches no session log" in out
    assert "2 of 3 PATHS match no session log" in err


def test_a_monitor_log_without_its_header_is_an_exit_1_not_a_clean_run(tmp_path, capsys):
    """A disk full at the start: no tick was lost (none came), but the header could not be
    written, so the log is no readable log: the summary says so and the status is 1."""
    from dualarm.cli.service import _report_monitor_summary

    empty = tmp_path / "run.csv"
    empty.write_bytes(b"")
    summary = {"latency_us": {"p50": None, "p99": None, "max": None}, "drops": {},
               "duration_s": 1.0, "received": 0, "ticks": 0, "faults": {},
               "log": {"path": str(empty), "queued": 0, "written": 0, "not_logged": 0,
                       "error": "OSError: [Errno 28] No space left on device"}}
    assert _report_monitor_summary(summary) == 1
    assert "is empty: its header could not be written" in capsys.readouterr().err
    empty.write_text("t,q_left_1\n")   # the header written once space was freed
    assert _report_monitor_summary(summary) == 0
    summary["log"]["error"] = ""
    empty.write_bytes(b"")
    assert _report_monitor_summary(summary) == 0
