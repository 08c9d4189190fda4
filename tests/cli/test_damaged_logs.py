"""Damaged logs in every command that reads one: one line naming the file, never a
traceback; a cut last line keeps the complete rows and says which line was dropped."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.logs import read_log, write_log
from tests.support import DATA


def _full_log():
    """A full log (t, angles, dc, state, ...) of 200 rows."""
    from dualarm.analysis.replay import replay
    from dualarm.distance.system import DualArmSystem

    return replay(read_log(DATA / "replay_small.csv"), DualArmSystem.paper())


def _damaged_parquet(tmp_path):
    """A Parquet log with a valid footer and a corrupt data page."""
    log = _full_log()
    p = tmp_path / "bad.parquet"
    write_log(p, log)
    data = bytearray(p.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 64] = bytes(b ^ 0x5A for b in data[mid:mid + 64])
    p.write_bytes(bytes(data))
    return p


def _damaged_csv(tmp_path):
    write_log(tmp_path / "good.csv", _full_log())
    lines = (tmp_path / "good.csv").read_text().splitlines()
    lines[50] = lines[50].replace(",", ",\x00x", 1)
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _argv(command: str, path, tmp_path) -> list[str]:
    return {"replay": ["replay", str(path), "--out", str(tmp_path / "o"), "--no-figures"],
            "plot": ["plot", str(path), "--out", str(tmp_path / "f")],
            "feed": ["feed", "--arm", "left", "--from", str(path), "--protocol", "1"],
            "analyze": ["analyze", str(path), "--out", str(tmp_path / "a"), "--no-figures",
                        "--workers", "1"],
            "view": ["view", str(path), "--listen", "127.0.0.1:0", "--duration", "0.2"],
            }[command]


@pytest.mark.parametrize("kind", ["parquet", "csv"])
@pytest.mark.parametrize("command", ["replay", "plot", "feed", "analyze", "view"])
def test_a_damaged_log_is_one_line_naming_the_file(command, kind, tmp_path, capsys):
    if command == "analyze":
        pytest.importorskip("distributed")
    if command == "view":
        pytest.importorskip("viser")
    path = _damaged_parquet(tmp_path) if kind == "parquet" else _damaged_csv(tmp_path)
    rc = main(_argv(command, path, tmp_path))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    if command == "analyze":     # the session's line, and exit 1
        assert rc == 1
        line = [ln for ln in out.splitlines() if "could not read" in ln]
        assert len(line) == 1 and str(path) in line[0], out
        return
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0], err
    assert ("row group 1 of 1 is damaged" if kind == "parquet" else
            "bad.csv:51: column 2 (q_left_1): not a number") in lines[0]
    assert not (tmp_path / "o" / "replay.parquet").exists()


@pytest.mark.parametrize("command", ["replay", "plot", "feed", "analyze", "view"])
def test_a_cut_last_line_is_dropped_and_said_in_one_line(command, tmp_path, capsys):
    if command == "view":
        pytest.importorskip("viser")
    if command == "analyze":
        pytest.importorskip("distributed")
    src = tmp_path / "src"
    assert main(["replay", str(DATA / "replay_small.csv"), "--out", str(src),
                 "--no-figures", "--preset", "paper"]) == 0
    full = (src / "replay.csv").read_bytes()
    cut = tmp_path / "cut.csv"
    cut.write_bytes(full[:-30])
    capsys.readouterr()
    main(_argv(command, cut, tmp_path))
    out, err = capsys.readouterr()
    warn = [ln for ln in err.splitlines() if "dropped the last line" in ln]
    assert len(warn) == 1 and "Traceback" not in err
    assert warn[0].startswith(f"dualarm {command}: warning: {cut}:202: dropped the last "
                              "line: the file ends inside it")
    if command == "replay":
        assert "replayed 199 rows" in out
        back = read_log(tmp_path / "o" / "replay.csv")
        np.testing.assert_array_equal(back.t, read_log(src / "replay.csv").t[:199])
    if command == "analyze":
        assert "analyzed 1 of 1 sessions, 199 rows" in out


def test_analyze_says_which_sessions_are_probably_in_degrees(tmp_path, capsys):
    """A session in degrees read as rad faults on joint limits in most rows: analyze names
    it, suggests --degrees and exits 1, as replay does; with --degrees it is judged."""
    pytest.importorskip("distributed")
    from dualarm.logs import LogWriter

    path = tmp_path / "deg.csv"
    with LogWriter(path) as w:
        for i in range(100):
            w.append(t=i * 0.002, q_left=np.full(7, 30.0 + 0.01 * i), q_right=np.full(7, -30.0))
    rc = main(["analyze", str(path), "--out", str(tmp_path / "a"), "--no-figures",
               "--workers", "1"])
    out, err = capsys.readouterr()
    assert rc == 1
    note = next(line for line in out.splitlines() if line.startswith("  note: deg: "))
    assert "most rows fault on joint limits, angles beyond ±2π rad" in note
    assert "analyze it with --degrees" in note
    assert "1 of 1 sessions have no verdict or one in doubt" in err
    rc = main(["analyze", str(path), "--out", str(tmp_path / "b"), "--no-figures",
               "--workers", "1", "--degrees"])
    out, _ = capsys.readouterr()
    assert rc == 0 and "probably in degrees" not in out


def test_a_failed_command_leaves_no_empty_out_directory(tmp_path, capsys):
    """--out DIR is created for the outputs; when the command fails before writing any, the
    directories it created are removed again (one that existed stays)."""
    bad = tmp_path / "bad.csv"
    bad.write_text("t,dc\n0.0,0.5\n0.1,abc\n")
    out = tmp_path / "new" / "deeper"
    assert main(["replay", str(bad), "--out", str(out)]) == 2
    assert "bad.csv" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert main(["replay", str(bad), "--out", str(kept)]) == 2
    assert kept.is_dir()
