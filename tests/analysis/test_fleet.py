"""Fleet analysis on Dask equals replaying each session alone; bad sessions, bad schedulers."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.analysis.fleet import SESSION_COLUMNS, analyze, expand_paths
from dualarm.analysis.replay import Summary, replay
from dualarm.cli import main
from dualarm.logs import REPLAY_COLUMNS, Log, read_log, write_log

pytest.importorskip("distributed")
pa = pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

from tests.support import DATA  # noqa: E402

SYSTEM = DualArmSystem.paper()



def session(rng: np.random.Generator, n: int) -> Log:
    """Smooth random joint motion within the limits, 1 kHz, that comes close sometimes."""
    log = Log.empty(n)
    log.t = np.arange(n) * 1e-3
    for side in ("left", "right"):
        arm = getattr(SYSTEM, side)
        mid, half = 0.5 * (arm.lower + arm.upper), 0.45 * (arm.upper - arm.lower)
        f = rng.uniform(0.5, 3.0, 7)
        ph = rng.uniform(0, 2 * np.pi, 7)
        setattr(log, f"q_{side}", mid + half * np.sin(2 * np.pi * f * log.t[:, None] + ph))
    log.present = REPLAY_COLUMNS
    return log


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    d = tmp_path_factory.mktemp("sessions")
    rng = np.random.default_rng(42)
    for k in range(5):
        ext = "parquet" if k % 2 else "csv"
        write_log(d / f"s{k}.{ext}", session(rng, 1500 + 300 * k), columns=REPLAY_COLUMNS)
    # a full log (as `dualarm replay` writes it) is taken as recorded
    write_log(d / "full.csv", replay(read_log(DATA / "replay_small.csv"), SYSTEM))
    (d / "broken.csv").write_text(",".join(REPLAY_COLUMNS) + "\n1,2,3\n")
    cols = {c: pa.array([0.0, 1.0]) for c in REPLAY_COLUMNS}
    cols["q_left_2"] = pa.array(["a", "b"])
    pq.write_table(pa.table(cols), d / "schema.parquet")
    (d / "notes.txt").write_text("not a log")
    return d


@pytest.fixture(scope="module")
def local_scheduler():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def alone(path: Path) -> dict:
    """Reference: the session replayed alone in this process, in one piece."""
    log = read_log(path, required=("t",))
    if "dc" not in log.present:
        log = replay(read_log(path), SYSTEM)
    acc = Summary(threshold=SYSTEM.threshold)
    acc.add(log)
    return acc.result()


def test_sessions_equal_replaying_each_alone(sessions, tmp_path, local_scheduler):
    rows = analyze([str(sessions)], tmp_path, system=SYSTEM, scheduler=local_scheduler,
                   chunk_rows=700)  # several chunks per session
    names = [r["session"] for r in rows]
    assert names == ["broken", "full", "s0", "s1", "s2", "s3", "s4", "schema"]
    by = {r["session"]: r for r in rows}
    for name in ("full", "s0", "s1", "s2", "s3", "s4"):
        path = next(sessions.glob(f"{name}.*"))
        ref = alone(path)
        r = by[name]
        assert r["error"] == ""
        assert r["rows"] == ref["rows"]
        assert r["min_dc_m"] == ref["min_dc"] and r["min_dc_t_s"] == ref["min_dc_t"]
        assert r["min_dc_pair"] == ref["min_dc_pair"]
        assert r["time_below_df_s"] == ref["time_below_df_s"]
        assert r["detections"] == ref["detections"]
        assert r["faults"] == ref["fault_rows"]
        assert json.loads(r["faults_by_reason"]) == ref["faults"]
        assert r["replayed"] == (name != "full")
    assert sum(by[n]["detections"] or 0 for n in by) >= 3  # the data has near misses
    assert by["broken"]["detections"] is None           # not read: no count, not 0
    # bad sessions: named, one line, nothing else lost
    assert re.search(r"broken\.csv:2: expected 15 fields, got 3", by["broken"]["error"])
    assert re.search(r"schema\.parquet: column 'q_left_2' has type string",
                     by["schema"]["error"])
    assert by["broken"]["rows"] == 0
    # the files
    table = pq.read_table(tmp_path / "sessions.parquet")
    assert table.column_names == list(SESSION_COLUMNS)
    assert table.column("session").to_pylist() == names
    assert table.column("min_dc_m").to_pylist()[2] == by["s0"]["min_dc_m"]
    md = (tmp_path / "sessions.md").read_text()
    assert "| s3 |" in md and "broken.csv:2" in md
    # each session's line names the system it was judged with, as sessions.parquet does
    assert "| judged with |" in md
    s0 = next(r for r in rows if r["session"] == "s0")
    assert s0["system"] and f"| {s0['system']} |" in md
    # ... and a session that could not be read none
    (broken,) = [ln for ln in md.splitlines() if ln.startswith("| broken |")]
    assert broken.split(" | ")[-2] == "—", broken
    fleet = (tmp_path / "fleet.md").read_text()
    total = sum(r["detections"] or 0 for r in rows)
    assert f"- detections (near misses): {total}" in fleet
    below = sum(r["time_below_df_s"] or 0.0 for r in rows)
    assert f"- time below df: {below:.3f} s" in fleet
    best = min((r for r in rows if math.isfinite(r["min_dc_m"])), key=lambda r: r["min_dc_m"])
    assert f"- minimum dc: {best['min_dc_m']:.4f} m in {best['session']}" in fleet
    assert "8 sessions (2 could not be read, 0 without a verdict or in doubt)" in fleet
    for fig in ("dc_histograms.png", "near_misses.png"):
        assert (tmp_path / fig).stat().st_size > 10_000


def test_near_misses_per_pair_add_up(sessions, tmp_path, local_scheduler):
    rows = analyze([str(sessions / "s*.*")], tmp_path, system=SYSTEM,
                   scheduler=local_scheduler, figures=False)
    assert [r["session"] for r in rows] == ["s0", "s1", "s2", "s3", "s4", "schema"]
    fleet = (tmp_path / "fleet.md").read_text()
    table = fleet.split("## Near misses per closest pair")[1].split("##")[0]
    counts = [int(m) for m in re.findall(r"^\| [^|]+ \| (\d+) \|$", table, re.M)]
    assert sum(counts) == sum(r["detections"] or 0 for r in rows) > 0


def test_cli_analyze_with_a_scheduler(sessions, tmp_path, local_scheduler, capsys):
    rc = main(["analyze", str(sessions / "s0.csv"), str(sessions / "s1.parquet"),
               str(sessions / "broken.csv"), "--out", str(tmp_path),
               "--scheduler", local_scheduler, "--no-figures"])
    assert rc == 1  # a session could not be read
    out = capsys.readouterr()
    assert "analyzed 2 of 3 sessions" in out.out
    assert f"could not read broken: {sessions / 'broken.csv'}:2: expected 15 fields" in out.out
    assert "1 of 3 sessions could not be read (exit status 1)" in out.err
    assert "analyze 3/3 sessions" in out.err  # the progress line
    assert (tmp_path / "sessions.parquet").exists()


def test_scheduler_of_worker_processes_gives_the_same_sessions(sessions, tmp_path,
                                                                local_scheduler):
    from distributed import LocalCluster

    paths = [str(sessions / "s0.csv"), str(sessions / "s3.parquet"), str(sessions / "full.csv")]
    threads = analyze(paths, tmp_path / "threads", system=SYSTEM, scheduler=local_scheduler,
                      figures=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=50) as cluster:
        rc = main(["analyze", *paths, "--out", str(tmp_path / "procs"), "--preset", "paper",
                   "--scheduler", cluster.scheduler_address, "--no-figures"])
    assert rc == 0
    got = pq.read_table(tmp_path / "procs" / "sessions.parquet").to_pylist()
    assert [r["session"] for r in got] == ["s0", "s3", "full"]
    for r, ref in zip(got, threads, strict=True):
        for c in ("rows", "min_dc_m", "min_dc_t_s", "min_dc_pair", "time_below_df_s",
                  "detections", "faults", "faults_by_reason", "replayed", "error"):
            assert r[c] == ref[c], c


def test_unreachable_scheduler_is_one_line(sessions, tmp_path, capsys):
    rc = main(["analyze", str(sessions / "s0.csv"), "--out", str(tmp_path),
               "--scheduler", "tcp://127.0.0.1:9"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("dualarm analyze: error: cannot reach the Dask scheduler at "
                          "tcp://127.0.0.1:9")


def test_no_sessions_and_out_a_file(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "none*.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "no session log in" in capsys.readouterr().err
    (tmp_path / "f").write_text("")
    assert main(["analyze", str(tmp_path), "--out", str(tmp_path / "f")]) == 2
    assert "is a file, expected a directory" in capsys.readouterr().err


def test_expand_paths(sessions):
    got = expand_paths([str(sessions / "s1.parquet"), str(sessions), "missing.csv"])
    assert got[0].name == "s1.parquet" and got[-1] == Path("missing.csv")
    assert sum(p.name == "s1.parquet" for p in got) == 1
    assert not any(p.suffix == ".txt" for p in got)


def test_full_logs_with_and_without_the_command_columns(tmp_path, local_scheduler):
    """Schema 2 logs (threshold, repulsion_*) and schema 1 logs (48 columns, also the
    simulation's Parquet with the command columns as text) are all summarised as recorded,
    CSV and Parquet alike, with the same result."""
    from dualarm.logs import COMMAND_COLUMNS, LOG_COLUMNS

    full = replay(read_log(DATA / "replay_small.csv"), SYSTEM, "combined")
    assert "stop" in set(full.state) and np.abs(full.repulsion_left).max() > 1.0
    old = tuple(c for c in LOG_COLUMNS if c not in COMMAND_COLUMNS)
    for ext in ("csv", "parquet"):
        write_log(tmp_path / f"new.{ext}", full)
        write_log(tmp_path / f"old.{ext}", full, columns=old)
    table = pq.read_table(tmp_path / "old.parquet")
    for c in COMMAND_COLUMNS:  # as the simulation wrote them before schema 2
        v = full.threshold if c == "threshold" else full.repulsion_left[:, "xyz".index(c[-1])]
        table = table.append_column(c, pa.array([f"{x:.6f}" for x in v], type=pa.string()))
    pq.write_table(table, tmp_path / "sim.parquet")
    assert set(pq.read_schema(tmp_path / "old.parquet").names) == {*old, "seq"}
    rows = analyze([str(tmp_path / "*.*")], tmp_path / "out", system=SYSTEM,
                   scheduler=local_scheduler, figures=False)
    assert sorted(Path(r["path"]).name for r in rows) == ["new.csv", "new.parquet", "old.csv",
                                                          "old.parquet", "sim.parquet"]
    ref = alone(tmp_path / "new.csv")
    assert ref["rows"] == 200 and ref["detections"] >= 1
    for r in rows:
        assert r["error"] == "" and not r["replayed"], r
        assert r["rows"] == ref["rows"] and r["detections"] == ref["detections"]
        assert r["stop_rows"] == ref["stop_rows"] > 50
        assert r["min_dc_m"] == pytest.approx(ref["min_dc"], abs=5e-7)
        assert r["faults"] == ref["fault_rows"]
    back = read_log(tmp_path / "sim.parquet")
    np.testing.assert_allclose(back.threshold, full.threshold, atol=5e-7)
    assert np.isnan(read_log(tmp_path / "old.parquet").threshold).all()


@pytest.mark.parametrize("ext", ["csv", "parquet"])
def test_a_schema_log_never_judged_is_replayed_not_reported_clean(tmp_path, ext):
    """write_log of a joint log has dc/state columns but empty: it must be judged (replayed),
    not summarised as a session with no detections; a log judged only in part is an error."""
    from dualarm.analysis.fleet import analyze_session

    joints = read_log(DATA / "replay_small.csv")
    path = tmp_path / f"unjudged.{ext}"
    write_log(path, joints)
    got = analyze_session(path, SYSTEM)
    ref = Summary(threshold=SYSTEM.threshold)
    ref.add(replay(joints, SYSTEM))
    ref = ref.result()
    assert got["error"] == "" and got["replayed"]
    assert got["min_dc"] == ref["min_dc"] and got["detections"] == ref["detections"] > 0
    part = replay(joints, SYSTEM)
    part.state[100:] = ""
    path2 = tmp_path / f"part.{ext}"
    write_log(path2, part)
    bad = analyze_session(path2, SYSTEM, chunk_rows=50)
    assert "have no state although others were judged" in bad["error"]


def test_worker_environ_keeps_chunks_on_the_heap_and_shares_the_cpus():
    from dualarm.analysis.fleet import worker_environ

    assert worker_environ(2, cpus=2) == {"MALLOC_MMAP_THRESHOLD_": 64 << 20,
                                         "NUMBA_NUM_THREADS": 1}
    assert worker_environ(1, cpus=2)["NUMBA_NUM_THREADS"] == 2
    assert worker_environ(4, cpus=2)["NUMBA_NUM_THREADS"] == 1
    assert worker_environ(2, cpus=8)["NUMBA_NUM_THREADS"] == 4


def test_the_local_clusters_workers_get_that_environment():
    import os

    from dualarm.analysis.fleet import _client, worker_environ

    client, cluster = _client(None, 1, True)
    try:
        got = client.run(lambda: {k: os.environ.get(k) for k in
                                  ("MALLOC_MMAP_THRESHOLD_", "NUMBA_NUM_THREADS")})
    finally:
        client.close()
        cluster.close()
    want = {k: str(v) for k, v in worker_environ(1).items()}
    assert list(got.values()) == [want]


def test_sessions_in_doubt_are_named_and_exit_1(tmp_path, capsys):
    """Angles of another robot (most rows beyond the iiwa's limits, all within ±2π) and a
    log in radians given --degrees: named, in sessions.md and fleet.md, exit status 1."""
    rng = np.random.default_rng(3)
    ok = session(rng, 400)
    other = session(rng, 400)
    other.q_left = other.q_left.copy()
    other.q_left[:, 1] = 2.6          # joint 2 beyond the iiwa's 2.094 rad, within 2π
    write_log(tmp_path / "ok.csv", ok, columns=REPLAY_COLUMNS)
    write_log(tmp_path / "other.csv", other, columns=REPLAY_COLUMNS)
    rc = main(["analyze", str(tmp_path / "ok.csv"), str(tmp_path / "other.csv"), "--out",
               str(tmp_path / "a"), "--preset", "paper", "--workers", "1", "--no-figures"])
    out, err = capsys.readouterr()
    assert rc == 1 and "1 of 2 sessions have no verdict or one in doubt" in err
    note = next(line for line in out.splitlines() if line.startswith("  note: other: "))
    assert "most rows fault on joint limits, every angle within ±2π rad: probably of " \
           "another robot than the one judged" in note
    fleet = (tmp_path / "a" / "fleet.md").read_text()
    assert "## Sessions without a verdict or in doubt" in fleet and "- other: " in fleet
    assert "probably of another robot" in (tmp_path / "a" / "sessions.md").read_text()
    t = pq.read_table(tmp_path / "a" / "sessions.parquet").to_pylist()
    assert [r["probably_other_robot"] for r in t] == [False, True]
    assert [(r["policy"], r["fault_hold_s"]) for r in t] == [("paper", 0.0)] * 2
    assert "replayed: policy paper, fault hold 0 s" in (tmp_path / "a" / "sessions.md"
                                                        ).read_text()
    # the same log in radians, analysed with --degrees: every angle tiny
    rc = main(["analyze", str(tmp_path / "ok.csv"), "--out", str(tmp_path / "b"), "--preset",
               "paper", "--workers", "1", "--no-figures", "--degrees"])
    out, err = capsys.readouterr()
    assert rc == 1 and "note: ok: every joint angle is within ±6.3° after --degrees: " \
                       "probably in radians" in out
    rc = main(["analyze", str(tmp_path / "ok.csv"), "--out", str(tmp_path / "c"), "--preset",
               "paper", "--workers", "1", "--no-figures"])
    assert rc == 0 and "note:" not in capsys.readouterr().out


def test_a_session_named_twice_counts_once_and_names_are_unique(tmp_path, capsys,
                                                                 monkeypatch):
    rng = np.random.default_rng(4)
    for sub in ("jan", "feb"):
        (tmp_path / sub / "p1").mkdir(parents=True)
        write_log(tmp_path / sub / "p1" / "s1.csv", session(rng, 300), columns=REPLAY_COLUMNS)
    write_log(tmp_path / "jan" / "p1" / "s1.parquet", session(rng, 300),
              columns=REPLAY_COLUMNS)
    (tmp_path / "link.csv").symlink_to(tmp_path / "jan" / "p1" / "s1.csv")
    monkeypatch.chdir(tmp_path)
    paths = ["jan/p1/s1.csv", str(tmp_path / "jan" / "p1" / "s1.csv"), "./jan/p1/s1.csv",
             "link.csv", "jan/p1/*", "feb/p1/s1.csv"]
    assert [str(p) for p in expand_paths(paths)] == ["jan/p1/s1.csv", "jan/p1/s1.parquet",
                                                     "feb/p1/s1.csv"]
    rc = main(["analyze", *paths, "--out", "a", "--preset", "paper", "--workers", "1",
               "--no-figures"])
    out = capsys.readouterr().out
    assert rc == 0 and "analyzed 3 of 3 sessions" in out
    assert "note: 4 of the paths name a session already given (each counted once)" in out
    t = pq.read_table(tmp_path / "a" / "sessions.parquet").to_pylist()
    assert [r["session"] for r in t] == ["jan/p1/s1", "s1.parquet", "feb/p1/s1"]
    assert [r["path"] for r in t] == ["jan/p1/s1.csv", "jan/p1/s1.parquet", "feb/p1/s1.csv"]


def test_a_scheduler_that_does_not_answer_or_has_no_worker_is_one_error(monkeypatch,
                                                                         tmp_path):
    import socket

    from distributed import LocalCluster

    from dualarm.analysis import fleet

    with pytest.raises(ConnectionError, match="--scheduler is empty"):
        analyze(["x.csv"], tmp_path, scheduler=" ")
    with pytest.raises(ConnectionError, match=r"port in 0\.\.65535"):
        analyze(["x.csv"], tmp_path, scheduler="tcp://127.0.0.1:99999")
    monkeypatch.setattr(fleet, "CONNECT_TIMEOUT", 1.0)
    monkeypatch.setattr(fleet, "WORKER_TIMEOUT", 0.5)
    with socket.socket() as quiet:     # accepts connections, never speaks Dask
        quiet.bind(("127.0.0.1", 0))
        quiet.listen()
        addr = f"tcp://127.0.0.1:{quiet.getsockname()[1]}"
        with pytest.raises(ConnectionError, match="nothing there answered as a scheduler"):
            analyze(["x.csv"], tmp_path, scheduler=addr)
    import threading

    with socket.socket() as web:       # answers at once, with an HTTP reply
        web.bind(("127.0.0.1", 0))
        web.listen()

        def reply():
            conn, _ = web.accept()
            with conn:
                conn.sendall(b"HTTP/1.0 426 Upgrade Required\r\nServer: keryx\r\n\r\n"
                             + b"x" * 64)
                conn.recv(1024)

        th = threading.Thread(target=reply, daemon=True)
        th.start()
        addr = f"tcp://127.0.0.1:{web.getsockname()[1]}"
        with pytest.raises(ConnectionError) as err:
            analyze(["x.csv"], tmp_path, scheduler=addr)
        assert ("nothing there answered as a scheduler" in str(err.value)
                or "not as a Dask scheduler" in str(err.value)), str(err.value)
        assert "EiB" not in str(err.value) and "allocate" not in str(err.value)
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster, \
            pytest.raises(ConnectionError, match=r"has no worker .* `dask worker "):
        analyze(["x.csv"], tmp_path, scheduler=cluster.scheduler_address)


def test_reports_that_exist_are_never_overwritten_unless_asked(tmp_path, capsys):
    rng = np.random.default_rng(5)
    write_log(tmp_path / "s.csv", session(rng, 300), columns=REPLAY_COLUMNS)
    out = tmp_path / "out"
    analyze([str(tmp_path / "s.csv")], out, system=SYSTEM, processes=False, workers=1)
    before = (out / "fleet.md").read_bytes()
    with pytest.raises(FileExistsError, match=r"fleet\.md"):
        analyze([str(tmp_path / "s.csv")], out, system=SYSTEM, processes=False, workers=1)
    assert (out / "fleet.md").read_bytes() == before
    analyze([str(tmp_path / "s.csv")], out, system=SYSTEM, processes=False, workers=1,
            overwrite=True)
    # the command: --overwrite --no-figures says the figures beside are not of this run
    rc = main(["analyze", str(tmp_path / "s.csv"), "--out", str(out), "--preset", "paper",
               "--workers", "1", "--no-figures", "--overwrite"])
    assert rc == 0
    assert "dc_histograms.png, near_misses.png in" in capsys.readouterr().out


def test_workers_with_a_scheduler_is_refused(tmp_path, capsys):
    rc = main(["analyze", str(tmp_path), "--out", str(tmp_path / "o"), "--workers", "3",
               "--scheduler", "tcp://127.0.0.1:1"])
    assert rc == 2 and "--workers is the size of the local cluster" in capsys.readouterr().err


def test_a_session_without_rows_is_not_read_not_judged(tmp_path):
    """A CSV with its header only and a Parquet log of 0 rows: "could not be read", as
    dualarm replay refuses them, never a session judged with no detections."""
    from dualarm.analysis.fleet import analyze_session

    log = Log.empty(0)
    write_log(tmp_path / "header_only.csv", log, columns=REPLAY_COLUMNS)
    write_log(tmp_path / "empty.parquet", log, columns=REPLAY_COLUMNS)
    for p in (tmp_path / "header_only.csv", tmp_path / "empty.parquet"):
        r = analyze_session(p, DualArmSystem.paper())
        assert r["error"].endswith("no rows after the header") and r["rows"] == 0, r["error"]


def test_a_folder_analyzed_into_itself_does_not_read_its_own_report(tmp_path):
    """`analyze DIR --out DIR --overwrite`: the second run's sessions are the logs, not the
    first run's sessions.parquet."""
    rng = np.random.default_rng(6)
    write_log(tmp_path / "s.csv", session(rng, 300), columns=REPLAY_COLUMNS)
    first = analyze([str(tmp_path)], tmp_path, system=SYSTEM, processes=False, workers=1,
                    figures=False)
    again = analyze([str(tmp_path)], tmp_path, system=SYSTEM, processes=False, workers=1,
                    figures=False, overwrite=True)
    assert [r["session"] for r in first] == [r["session"] for r in again] == ["s"]
    assert not again[0]["error"]


def test_a_full_log_that_says_safe_below_df_is_not_trusted(tmp_path):
    """A judged log whose states were edited to "safe" where dc < df: no policy gives
    that verdict, so the session is an error (replay it), never 0 detections."""
    from dualarm.analysis.fleet import analyze_session
    from dualarm.analysis.replay import replay

    rng = np.random.default_rng(7)
    judged = replay(session(rng, 400), SYSTEM, "paper")
    assert np.any(judged.state == "detected")
    write_log(tmp_path / "ok.csv", judged, system=SYSTEM)
    assert not analyze_session(tmp_path / "ok.csv", None)["error"]
    judged.state[judged.state == "detected"] = "safe"
    write_log(tmp_path / "edited.csv", judged, system=SYSTEM)
    r = analyze_session(tmp_path / "edited.csv", None)
    assert "rows say safe with dc below the df in effect" in r["error"]


@pytest.mark.parametrize("ext", ["csv", "parquet"])
def test_a_full_log_is_summarised_as_recorded_only_by_the_system_that_judged_it(tmp_path,
                                                                                 ext):
    """A full log whose rows were judged by the paper's system but that records no system
    (its system line lost) is replayed with the system it is credited to (given, or the
    default preset), never summarised with the paper's verdicts under another name; a
    policy given replays a log that records its system too."""
    from dualarm.analysis.fleet import analyze_session
    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.logs import log_system

    rng = np.random.default_rng(11)
    joints = session(rng, 600)
    judged = replay(joints, SYSTEM, "paper")
    write_log(tmp_path / f"paper.{ext}", judged)
    assert read_log(tmp_path / f"paper.{ext}").system.name == "paper"
    judged.system = None
    write_log(tmp_path / f"nosys.{ext}", judged)          # records no system
    assert read_log(tmp_path / f"nosys.{ext}").system is None
    default = preset(DEFAULT_PRESET).system

    def reference(system, policy="paper"):
        acc = Summary(threshold=system.threshold)
        acc.add(replay(joints, system, policy))
        return acc.result()

    cases = [("nosys", None, None, default), ("nosys", log_system(default), None, default),
             ("nosys", log_system(SYSTEM), None, SYSTEM),
             ("paper", None, "speed-aware", SYSTEM), ("paper", None, None, SYSTEM)]
    for name, given, policy, judge in cases:
        r = analyze_session(tmp_path / f"{name}.{ext}", given, policy)
        ref = reference(judge, policy or "paper")
        assert r["error"] == "", r
        assert r["replayed"] is (name == "nosys" or policy is not None), (name, given, policy)
        assert r["min_dc"] == pytest.approx(ref["min_dc"], abs=2e-6), (name, given, policy)
        assert r["detected_rows"] == ref["detected_rows"], (name, given, policy)
    # --degrees re-reads the angles, as `dualarm replay --degrees` does: replayed, and the
    # radians it finds named
    r = analyze_session(tmp_path / f"paper.{ext}", None, degrees=True)
    assert r["replayed"] and r["probably_radians"]
    # the paper's and the default's verdicts differ on these rows: the check can fail
    assert reference(default)["min_dc"] < reference(SYSTEM)["min_dc"] - 0.01
    assert reference(SYSTEM, "speed-aware")["detected_rows"] != \
        reference(SYSTEM)["detected_rows"]


def test_a_per_link_sessions_closest_links_are_reported_as_replay_names_them(tmp_path):
    from dualarm.analysis.fleet import analyze_session
    from dualarm.geometry.presets import preset
    from dualarm.logs import log_system

    links = log_system(preset("iiwa7-links").system, name="iiwa7-links")
    write_log(tmp_path / "s.csv", session(np.random.default_rng(5), 400),
              columns=REPLAY_COLUMNS)
    one = analyze_session(tmp_path / "s.csv", links)
    assert one["min_dc_link_pair"] and "'" in one["min_dc_link_pair"]
    rows = analyze([str(tmp_path / "s.csv")], tmp_path / "out", system=links,
                   processes=False, workers=1, figures=False)
    assert rows[0]["min_dc_link_pair"] == one["min_dc_link_pair"]
    assert rows[0]["min_dc_pair"] == one["min_dc_pair"]
    md = (tmp_path / "out" / "sessions.md").read_text()
    assert f"| {one['min_dc_link_pair']} (key segments {one['min_dc_pair']}) |" in md
    table = pq.read_table(tmp_path / "out" / "sessions.parquet")
    assert table.column("min_dc_link_pair").to_pylist() == [one["min_dc_link_pair"]]
