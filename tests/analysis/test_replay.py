"""Replay of recorded joint logs equals the system and the monitor row by row; the CLI."""

from __future__ import annotations

import re

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.analysis.replay import replay, summarize
from dualarm.cli import main
from dualarm.logs import LOG_COLUMNS, read_log, write_log
from dualarm.monitor import POLICIES, CollisionMonitor, StiffnessPolicy
from tests.support import DATA

RAD = DATA / "replay_small.csv"
DEG = DATA / "replay_small_deg.csv"
SYSTEM = DualArmSystem.paper()


@pytest.fixture(scope="module")
def recorded():
    return read_log(RAD)


def test_recorded_log_is_what_the_test_needs(recorded):
    assert len(recorded) == 200
    assert np.isfinite(recorded.q_left).all() and np.isfinite(recorded.force_left).all()
    dc = SYSTEM.min_distance(recorded.q_left, recorded.q_right).clearance
    assert dc.max() > SYSTEM.threshold > dc.min()  # approaches below df and leaves again


def test_replay_equals_min_distance_row_by_row(recorded):
    out = replay(recorded, SYSTEM)
    ref = SYSTEM.min_distance(recorded.q_left, recorded.q_right)
    np.testing.assert_array_equal(out.d, ref.distance)
    np.testing.assert_array_equal(out.dc, ref.clearance)
    np.testing.assert_array_equal(out.pair, ref.pair)
    # and each row as a single configuration (the control loop's path)
    for k in range(0, 200, 7):
        one = SYSTEM.min_distance(recorded.q_left[k], recorded.q_right[k])
        assert out.d[k] == pytest.approx(float(one.distance), abs=1e-12)
        assert out.dc[k] == pytest.approx(float(one.clearance), abs=1e-12)
        assert tuple(out.pair[k]) == tuple(one.pair)
    kl, kr = SYSTEM.key_points(recorded.q_left, recorded.q_right)
    np.testing.assert_array_equal(out.key_left, kl[:, 1:])
    np.testing.assert_array_equal(out.key_right, kr[:, 1:])


@pytest.mark.parametrize("policy", ["paper", "hysteresis", "smooth",
                                    StiffnessPolicy("hysteresis", band=0.05)])
def test_replay_equals_monitor_run(recorded, policy):
    out = replay(recorded, SYSTEM, policy)
    tr = CollisionMonitor(SYSTEM, policy).run(recorded.t, recorded.q_left, recorded.q_right)
    np.testing.assert_array_equal(out.state, tr.state_names)
    np.testing.assert_array_equal(out.fault, tr.fault_names)
    np.testing.assert_array_equal(out.stiffness_left, tr.stiffness_left)
    np.testing.assert_array_equal(out.stiffness_right, tr.stiffness_right)
    assert set(out.state) == {"safe", "detected"}


@pytest.mark.parametrize("policy", POLICIES)
def test_replay_logs_the_commands_of_the_live_monitor(recorded, policy, tmp_path):
    """threshold and repulsion of a replay are what the live monitor commands tick by tick
    (CollisionMonitor.step, the service's path), for every policy."""
    out = replay(recorded, SYSTEM, policy)
    live = CollisionMonitor(SYSTEM, policy)
    steps = [live.step(float(t), ql, qr) for t, ql, qr in
             zip(recorded.t, recorded.q_left, recorded.q_right, strict=True)]
    np.testing.assert_allclose(out.threshold, [r.threshold for r in steps], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(out.repulsion_left, [r.force_left for r in steps], rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(out.repulsion_right, [r.force_right for r in steps], rtol=0,
                               atol=1e-9)
    assert list(out.state) == [r.state for r in steps]
    assert np.isfinite(out.threshold).all() and (out.threshold >= SYSTEM.threshold).all()
    np.testing.assert_array_equal(out.repulsion_right, -out.repulsion_left)
    if policy in ("repulsion", "combined"):  # the log goes below rep_distance = 0.3 m
        assert np.abs(out.repulsion_left).max() > 1.0
    else:
        assert not out.repulsion_left.any()
    if policy in ("speed-aware", "combined"):
        assert out.threshold.max() > SYSTEM.threshold + 1e-3
    else:
        assert (out.threshold == SYSTEM.threshold).all()
    write_log(tmp_path / "r.csv", out)
    back = read_log(tmp_path / "r.csv")
    np.testing.assert_allclose(back.threshold, out.threshold, atol=5e-7)
    np.testing.assert_allclose(back.repulsion_left, out.repulsion_left, atol=5e-5)


def test_replay_keeps_forces_time_and_extra_columns(recorded):
    out = replay(recorded, SYSTEM)
    np.testing.assert_array_equal(out.t, recorded.t)
    np.testing.assert_array_equal(out.force_left, recorded.force_left)
    np.testing.assert_array_equal(out.force_right, recorded.force_right)
    assert list(out.extra["seq"]) == [str(i) for i in range(200)]
    assert out.present == (*LOG_COLUMNS, "seq")
    recorded.validate()  # the input is not modified
    assert np.isnan(recorded.d).all()


def test_degrees_variant(recorded):
    deg = read_log(DEG)
    out = replay(deg, SYSTEM, degrees=True)
    ref = SYSTEM.min_distance(np.radians(deg.q_left), np.radians(deg.q_right))
    np.testing.assert_array_equal(out.dc, ref.clearance)
    np.testing.assert_array_equal(out.q_left, np.radians(deg.q_left))
    rad = replay(recorded, SYSTEM)
    np.testing.assert_allclose(out.dc, rad.dc, atol=1e-8, rtol=0)  # both files rounded
    np.testing.assert_array_equal(out.state, rad.state)
    assert np.isnan(out.force_left).all()


def test_bad_rows_become_faults_not_errors(recorded, tmp_path):
    lines = RAD.read_text().splitlines()
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    rows[10][header.index("q_left_3")] = ""       # missing value -> NaN
    rows[20][header.index("q_right_4")] = "3.0"   # beyond the 120 deg limit
    rows[30][header.index("t")] = rows[29][header.index("t")]  # time standing still
    path = tmp_path / "bad_rows.csv"
    path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    rec = read_log(path)
    out = replay(rec, SYSTEM)
    assert (out.state[10], out.fault[10]) == ("fault", "nonfinite_left")
    assert (out.state[20], out.fault[20]) == ("fault", "limit_right")
    assert (out.state[30], out.fault[30]) == ("fault", "time")
    assert np.isnan(out.key_left[10]).all() and np.isfinite(out.key_right[10]).all()
    assert np.isfinite(out.key_right[20]).all()  # key points even beyond the limits
    ref = SYSTEM.min_distance(rec.q_left[20], rec.q_right[20], check_limits=False)
    assert out.dc[20] == pytest.approx(float(ref.clearance), abs=1e-12)
    assert out.stiffness_left[[10, 20, 30]].tolist() == [3000.0] * 3
    assert np.count_nonzero(out.state == "fault") == 3


def test_replay_validation(recorded):
    with pytest.raises(ValueError, match="`system` to be a DualArmSystem"):
        replay(recorded, "paper")
    with pytest.raises(ValueError, match="`log` to be a Log"):
        replay({"t": []}, SYSTEM)
    with pytest.raises(ValueError, match="`kind` to be one of"):
        replay(recorded, SYSTEM, "sometimes")


def test_summary(recorded):
    s = summarize(replay(recorded, SYSTEM))
    assert s["rows"] == 200 and s["detections"] == 2 and s["fault_rows"] == 0
    assert s["min_dc"] == pytest.approx(float(np.min(SYSTEM.min_distance(
        recorded.q_left, recorded.q_right).clearance)))


# ------------------------------------------------------------------------ command line
def test_cli_replay_writes_log_and_figures(recorded, tmp_path, capsys):
    rc = main(["replay", str(RAD), "--preset", "paper", "--out", str(tmp_path / "out")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "replayed 200 rows" in out and "detections: 2" in out and "min dc" in out
    for name in ("replay.csv", "model3d.png", "distance.png", "force.png"):
        assert (tmp_path / "out" / name).stat().st_size > 1000
    back = read_log(tmp_path / "out" / "replay.csv")
    ref = replay(recorded, SYSTEM)
    np.testing.assert_allclose(back.dc, ref.dc, atol=5e-7, rtol=0)
    np.testing.assert_allclose(back.key_left, ref.key_left, atol=5e-7, rtol=0)
    np.testing.assert_array_equal(back.pair, ref.pair)
    assert list(back.state) == list(ref.state)
    assert back.present == (*LOG_COLUMNS, "seq")


def test_cli_replay_degrees_policy_no_plots(tmp_path):
    rc = main(["replay", str(DEG), "--preset", "paper",
               "--degrees", "--policy", "smooth", "--no-plots",
               "--out", str(tmp_path)])
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.csv"]
    back = read_log(tmp_path / "replay.csv")
    ref = replay(read_log(DEG), SYSTEM, "smooth", degrees=True)
    np.testing.assert_allclose(back.stiffness_left, ref.stiffness_left, atol=5e-4, rtol=0)


def test_cli_replay_config_monitor_table(tmp_path):
    cfg = tmp_path / "sys.toml"
    cfg.write_text('threshold = 0.25\n\n[monitor]\npolicy = "hysteresis"\nband = 0.03\n')
    assert main(["replay", str(RAD), "--config", str(cfg), "--no-plots",
                 "--out", str(tmp_path / "o")]) == 0
    back = read_log(tmp_path / "o" / "replay.csv")
    rec = read_log(RAD)
    from dualarm.geometry.presets import DEFAULT_PRESET, preset

    # a file without [system] preset starts from the default preset
    tr = CollisionMonitor(preset(DEFAULT_PRESET).system.replace(threshold=0.25),
                          StiffnessPolicy("hysteresis", band=0.03)).run(
        rec.t, rec.q_left, rec.q_right)
    assert list(back.state) == list(tr.state_names)
    # --policy overrides the table's policy and keeps its other values
    assert main(["replay", str(RAD), "--config", str(cfg), "--policy", "paper",
                 "--no-plots", "--out", str(tmp_path / "p")]) == 0
    back = read_log(tmp_path / "p" / "replay.csv")
    assert list(back.state) == list(np.where(back.dc < 0.25, "detected", "safe"))


def test_cli_plot(tmp_path, capsys):
    assert main(["replay", str(RAD), "--preset", "paper",
                 "--no-plots", "--out", str(tmp_path)]) == 0
    rc = main(["plot", str(tmp_path / "replay.csv"), "--out", str(tmp_path / "fig"),
               "--prefix", "motion_I_", "--title", "motion I"])
    assert rc == 0
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == ["motion_I_distance.png", "motion_I_force.png", "motion_I_model3d.png"]
    assert "wrote" in capsys.readouterr().out


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("content, match", [
    (None, "cannot read log"),
    ("", "empty file"),
    ("t,q_left_1\n0,1\n", "missing required column"),
    ("HEADER\n" + ",".join(["0"] * 15) + "\n1,2,3\n", r":3: expected 15 fields, got 3"),
    ("HEADER\n" + ",".join(["0"] * 14) + ",x\n", r":2: column 15 \(q_right_7\): not a number"),
    ("HEADER\n", "no rows"),
])
def test_cli_replay_bad_input_exit_2(tmp_path, capsys, content, match):
    path = tmp_path / "in.csv"
    if content is not None:
        header = RAD.read_text().splitlines()[0].split(",")[1:16]
        path.write_text(content.replace("HEADER", ",".join(header)))
    rc = main(["replay", str(path), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = _error(capsys)
    assert err.startswith("dualarm replay: error:")
    assert re.search(match, err), err


def test_cli_bad_config_and_plot_errors_exit_2(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[monitor]\npolicy = "fuzzy"\n')
    assert main(["replay", str(RAD), "--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "[monitor]" in _error(capsys)
    cfg.write_text('[monitor]\ngain = 2\n')
    assert main(["replay", str(RAD), "--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "unknown key" in _error(capsys)
    # plot needs a computed log (dc); a joint log gets a hint
    assert main(["plot", str(RAD), "--out", str(tmp_path)]) == 2
    assert "run `dualarm replay`" in _error(capsys)
    assert main(["plot", str(tmp_path / "nope.csv"), "--out", str(tmp_path)]) == 2
    assert "cannot read log" in _error(capsys)


def test_write_log_replay_minimum_columns(recorded, tmp_path):
    from dualarm.logs import REPLAY_COLUMNS

    write_log(tmp_path / "min.csv", recorded, columns=REPLAY_COLUMNS)
    header = (tmp_path / "min.csv").read_text().splitlines()[0].split(",")
    assert header == [*REPLAY_COLUMNS, "seq"]
    back = read_log(tmp_path / "min.csv")
    np.testing.assert_allclose(back.q_left, recorded.q_left, atol=5e-10, rtol=0)
    with pytest.raises(ValueError, match="`columns` to be log schema columns"):
        write_log(tmp_path / "x.csv", recorded, columns=("t", "speed"))


# ------------------------------------------------------------------ streaming, summary
def _assert_logs_equal(a, b):
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.numeric_matrix(), b.numeric_matrix())
    np.testing.assert_array_equal(a.pair, b.pair)
    assert list(a.state) == list(b.state) and list(a.fault) == list(b.fault)
    np.testing.assert_array_equal(a.stiffness_left, b.stiffness_left)


def _chunks(log, size):
    return [log.take(slice(s, s + size)) for s in range(0, len(log), size)]


@pytest.mark.parametrize("policy", ["paper", "hysteresis", "smooth"])
def test_stream_in_chunks_equals_whole_replay(recorded, policy):
    from dualarm.analysis.replay import replay_stream
    from dualarm.logs import concat_logs

    whole = replay(recorded, SYSTEM, policy)
    for size in (1, 7, 64):
        parts = list(replay_stream(_chunks(recorded, size), SYSTEM, policy))
        assert len(parts) == -(-200 // size)
        _assert_logs_equal(concat_logs(parts), whole)
    # a source of (t, q_left, q_right) tuples (e.g. a bag) gives the same rows
    tuples = [(c.t, c.q_left, c.q_right) for c in _chunks(recorded, 50)]
    got = concat_logs(list(replay_stream(tuples, SYSTEM, policy)))
    whole.force_left[:] = whole.force_right[:] = np.nan  # tuples carry no forces
    _assert_logs_equal(got, whole)


@pytest.mark.parametrize("policy", ["paper", "smooth"])
def test_summary_fast_path_without_key_points(recorded, policy):
    from dualarm.analysis.replay import Summary, replay_stream
    from dualarm.logs import concat_logs

    whole = replay(recorded, SYSTEM, policy)
    parts = list(replay_stream(_chunks(recorded, 64), SYSTEM, policy, key_points=False))
    for p in parts:
        assert np.isnan(p.key_left).all() and np.isnan(p.key_right).all()
        assert not p.key_left.flags.writeable  # views, no memory
    fast = concat_logs(parts)
    assert np.isfinite(whole.key_left).all()  # the full path computes them
    fast.key_left, fast.key_right = whole.key_left, whole.key_right
    _assert_logs_equal(fast, whole)
    np.testing.assert_array_equal(fast.threshold, whole.threshold)
    np.testing.assert_array_equal(fast.repulsion_left, whole.repulsion_left)
    a, b = Summary(threshold=SYSTEM.threshold), Summary(threshold=SYSTEM.threshold)
    for p in parts:
        a.add(p)
    b.add(whole)
    ra, rb = a.result(), b.result()
    np.testing.assert_array_equal(ra.pop("dc_hist"), rb.pop("dc_hist"))
    assert ra == rb and ra["rows"] == 200


def _brute_summary(log, df):
    """Reference: a plain loop over rows."""
    rows = len(log)
    below = 0.0
    episodes, cur = [], None
    best = (np.inf, np.nan)
    for i in range(rows):
        fault = log.state[i] == "fault"
        if not fault and np.isfinite(log.dc[i]):
            if log.dc[i] < best[0]:
                best = (log.dc[i], log.t[i])
            if log.dc[i] < df and i + 1 < rows:
                below += log.t[i + 1] - log.t[i]
        if log.state[i] == "detected":
            if cur is None:
                cur = [log.t[i], log.dc[i]]
            cur[1] = min(cur[1], log.dc[i])
        elif cur is not None:
            episodes.append(tuple(cur))
            cur = None
    if cur is not None:
        episodes.append(tuple(cur))
    return below, episodes, best


def test_summary_against_a_loop_and_whatever_the_chunks(recorded):
    from dualarm.analysis.replay import Summary

    rec = recorded.take(slice(None))
    rec.q_right = rec.q_right.copy()
    k = int(np.argmin(replay(rec, SYSTEM).dc))
    fr = slice(k - 5, k + 5)
    rec.q_right[fr, 6] = 3.1  # joint 7 beyond its 175 deg: faults at the closest approach
    out = replay(rec, SYSTEM, "hysteresis")
    below, episodes, best = _brute_summary(out, SYSTEM.threshold)
    ref = summarize(out, threshold=SYSTEM.threshold)
    assert ref["time_below_df_s"] == pytest.approx(below, abs=1e-9)
    assert ref["detections"] == len(episodes) >= 2
    assert [m[0] for m in ref["near_misses"]] == [e[0] for e in episodes]
    assert [m[1] for m in ref["near_misses"]] == [e[1] for e in episodes]
    assert (ref["min_dc"], ref["min_dc_t"]) == best
    assert ref["faults"] == {"limit_right": 10} and not ref["probably_degrees"]
    assert np.min(out.dc[fr]) < ref["min_dc"]  # the fault rows would have been smaller
    assert ref["dc_hist"].sum() == 190
    for size in (1, 3, 50, 199):
        acc = Summary(threshold=SYSTEM.threshold)
        for c in _chunks(out, size):
            acc.add(c)
        got = acc.result()
        np.testing.assert_array_equal(got.pop("dc_hist"), ref["dc_hist"])
        assert got == {k: v for k, v in ref.items() if k != "dc_hist"}


def test_summary_largest_angle_is_the_largest_finite_one(recorded):
    from dualarm.analysis.replay import Summary

    rec = recorded.take(slice(0, 40))
    rec.q_left = rec.q_left.copy()
    rec.q_right = rec.q_right.copy()
    rec.q_left[3, 2] = np.nan
    rec.q_left[5, 4] = -np.inf
    rec.q_right[7, 1] = 2.75
    out = replay(rec, SYSTEM)
    want = float(np.max(np.abs(np.where(np.isfinite(out.q_left), out.q_left, 0.0))))
    want = max(want, 2.75)
    acc = Summary(threshold=SYSTEM.threshold)
    for c in _chunks(out, 4):  # chunks with and without the non-finite rows
        acc.add(c)
    assert acc.result()["max_abs_q"] == want
    empty = Summary()
    nan_only = out.take(slice(3, 4))
    nan_only.q_left = np.full((1, 7), np.nan)
    nan_only.q_right = np.full((1, 7), np.inf)
    empty.add(nan_only)
    assert empty.result()["max_abs_q"] == 0.0


def test_degrees_log_without_degrees_says_so(capsys, tmp_path):
    # every row a fault: nothing was judged, exit status 1
    assert main(["replay", str(DEG), "--preset", "paper",
                 "--out", str(tmp_path), "--no-plots"]) == 1
    out, err = capsys.readouterr()
    assert "every row is a fault: nothing was judged (exit status 1)" in err
    assert "faults: 200 rows, the fault hold's included (limit_left: 200)" in out
    assert "probably in degrees: replay it with --degrees" in out
    assert "min dc: no row could be judged" in out and "min dc =" not in out
    assert main(["replay", str(DEG), "--preset", "paper",
                 "--degrees", "--out", str(tmp_path / "deg"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "probably in degrees" not in out and "min dc = -0.0586 m" in out


def test_replay_never_overwrites_its_log(tmp_path, capsys):
    assert main(["replay", str(RAD), "--preset", "paper", "--no-plots",
                 "--out", str(tmp_path)]) == 0
    before = (tmp_path / "replay.csv").read_bytes()
    capsys.readouterr()
    assert main(["replay", str(DEG), "--preset", "paper", "--degrees", "--no-plots",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "exists; a log is never overwritten" in err and err.count("\n") == 1
    assert (tmp_path / "replay.csv").read_bytes() == before


def test_live_missing_row_stays_missing(tmp_path):
    from dualarm.logs import LogWriter

    path = tmp_path / "live.csv"
    q = np.zeros(7)
    with LogWriter(path) as w:
        w.append(t=0.0, q_left=q, q_right=q, state="safe")
        w.append(t=0.001, q_left=None, q_right=q, state="fault", fault="missing_left")
        w.append(t=0.002, q_left=q, q_right=None, state="fault", fault="missing_right")
        w.append(t=0.003, q_left=np.full(7, np.nan), q_right=q, state="fault",
                 fault="nonfinite_left")
    out = replay(read_log(path), SYSTEM)
    assert list(out.fault) == ["", "missing_left", "missing_right", "nonfinite_left"]
    assert list(out.state) == ["safe", "fault", "fault", "fault"]


def test_replay_memory_is_bounded_by_the_chunk(tmp_path):
    """Peak traced memory of a streaming replay does not grow with the log's length."""
    import tracemalloc

    from dualarm.analysis.replay import run_replay
    from dualarm.logs import REPLAY_COLUMNS, open_log

    base = read_log(RAD)
    peaks = {}
    for reps in (4, 16):
        log = replay(base, SYSTEM)
        from dualarm.logs import concat_logs

        big = concat_logs([log] * reps)
        big.t = np.arange(len(big)) * 1e-3
        big.extra = {}
        src = tmp_path / f"in{reps}.csv"
        write_log(src, big, columns=REPLAY_COLUMNS)
        del big, log
        run_replay(open_log(src, chunk_rows=100), tmp_path / "warm.csv", SYSTEM)
        tracemalloc.start()
        s = run_replay(open_log(src, chunk_rows=100), tmp_path / f"out{reps}.csv", SYSTEM)
        peaks[reps] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert s["rows"] == 200 * reps
    assert peaks[16] < 1.25 * peaks[4], peaks  # 4x the rows, about the same peak


def test_cli_replay_parquet_in_and_out(tmp_path, capsys):
    write_log(tmp_path / "in.parquet", read_log(RAD))
    assert main(["replay", str(tmp_path / "in.parquet"), "--out", str(tmp_path / "o"),
                 "--no-plots"]) == 0
    pq_out = capsys.readouterr().out
    assert (tmp_path / "o" / "replay.parquet").exists()
    assert main(["replay", str(tmp_path / "in.parquet"), "--out", str(tmp_path / "o"),
                 "--no-plots", "--format", "csv", "--chunk-rows", "17"]) == 0
    csv_out = capsys.readouterr().out
    assert pq_out.split("\n")[1:-2] == csv_out.split("\n")[1:-2]  # same summary
    a = read_log(tmp_path / "o" / "replay.parquet")
    b = read_log(tmp_path / "o" / "replay.csv")
    np.testing.assert_allclose(a.dc, b.dc, atol=5e-7, rtol=0)
    assert list(a.state) == list(b.state)
    assert main(["plot", str(tmp_path / "o" / "replay.parquet"), "--out",
                 str(tmp_path / "f")]) == 0


def test_cli_out_is_a_file_and_huge_times(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["replay", str(RAD), "--preset", "paper", "--out", str(tmp_path / "file")]) == 2
    err = _error(capsys)
    assert "--out" in err and "is a file, expected a directory" in err
    lines = RAD.read_text().splitlines()
    header = lines[0].split(",")
    k = header.index("t")
    rows = [ln.split(",") for ln in lines[1:]]
    for i, r in enumerate(rows):
        r[k] = repr(1e300 * (1 + i * 1e-10))
    (tmp_path / "huge.csv").write_text("\n".join([lines[0]] + [",".join(r) for r in rows]))
    assert main(["replay", str(tmp_path / "huge.csv"), "--out", str(tmp_path / "h"),
                 "--no-plots"]) == 0
    out = capsys.readouterr().out
    times = [s for s in out.splitlines() if str(tmp_path) not in s]  # not the output's path
    assert "t = 1e+300 .. 1e+300 s" in out and max(len(s) for s in times) < 120


def test_feed_degrees_reads_the_degrees_log_in_rad(recorded):
    from dualarm.cli import build_parser
    from dualarm.service.feed import load_feed

    t, q = load_feed(DEG, "left", degrees=True)
    np.testing.assert_allclose(q, recorded.q_left, atol=1e-8, rtol=0)
    np.testing.assert_array_equal(t, recorded.t)
    args = build_parser().parse_args(["feed", "--arm", "left", "--from", str(DEG), "--degrees"])
    assert args.degrees is True


def test_summary_counts_protective_stops_as_acting_rows(recorded):
    """With the combined policy most rows of the approach are "stop": they belong to the
    detection episodes (the monitor acts) and are counted apart, whatever the chunks."""
    out = replay(recorded, SYSTEM, "combined")
    st = list(out.state)
    assert st.count("stop") > 50 and st.count("detected") > 0
    acting = [s in ("detected", "stop") for s in st]
    episodes = sum(1 for i, a in enumerate(acting) if a and (i == 0 or not acting[i - 1]))
    first = next(float(out.t[i]) for i, a in enumerate(acting) if a)
    for step in (len(out), 7):
        from dualarm.analysis.replay import Summary

        acc = Summary(threshold=SYSTEM.threshold)
        for s in range(0, len(out), step):
            acc.add(out.take(slice(s, s + step)))
        r = acc.result()
        assert r["stop_rows"] == st.count("stop")
        assert r["detected_rows"] == st.count("detected")
        assert r["detections"] == episodes >= 1 and r["first_detection_t"] == first


def test_cli_replay_says_the_protective_stops(tmp_path, capsys):
    assert main(["replay", str(RAD), "--preset", "paper",
                 "--out", str(tmp_path), "--policy", "combined",
                 "--no-plots"]) == 0
    out = capsys.readouterr().out
    s = summarize(replay(read_log(RAD), SYSTEM, "combined"))
    assert (f"detections: {s['detections']} ({s['detected_rows']} rows detected, "
            f"{s['stop_rows']} rows protective stop)") in out
    assert "policy combined" in out
    back = read_log(tmp_path / "replay.csv")
    assert np.abs(back.repulsion_left).max() > 1.0 and "stop" in set(back.state)


def test_a_radians_log_read_with_degrees_says_so(tmp_path, capsys):
    """--degrees on a log in radians shrinks every angle below 6.3 deg: the summary says the
    log is probably in radians (the mirror of the 'probably in degrees' note)."""
    assert main(["replay", str(RAD), "--preset", "paper", "--degrees", "--no-plots",
                 "--out", str(tmp_path / "a")]) == 0
    assert "probably in radians" in capsys.readouterr().out
    assert main(["replay", str(DEG), "--preset", "paper", "--degrees", "--no-plots",
                 "--out", str(tmp_path / "b")]) == 0
    assert "probably in radians" not in capsys.readouterr().out


def test_write_behind_keeps_the_order_and_raises_the_first_error():
    from dualarm.analysis.replay import _WriteBehind

    done = []
    wb = _WriteBehind(done.append, depth=1)
    for k in range(50):
        wb.put(k)
    wb.close()
    assert done == list(range(50))

    def write(k):
        if k == 3:
            raise OSError(28, "No space left on device")
        done.append(k)

    done.clear()
    wb = _WriteBehind(write, depth=1)
    with pytest.raises(OSError, match="No space left"):
        for k in range(50):
            wb.put(k)
        wb.close()
    with pytest.raises(OSError, match="No space left"):  # and again: the error is kept
        wb.close()
    assert done == [0, 1, 2]  # nothing after the failed write


def test_a_failed_write_leaves_no_output(tmp_path, monkeypatch):
    from dualarm.analysis.replay import run_replay
    from dualarm.logs import REPLAY_COLUMNS, LogFileWriter, open_log

    log = replay(read_log(RAD), SYSTEM)
    log.extra = {}
    src = tmp_path / "in.csv"
    write_log(src, log, columns=REPLAY_COLUMNS)
    real = LogFileWriter.write
    calls = []

    def failing(self, chunk):
        calls.append(len(chunk))
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real(self, chunk)

    monkeypatch.setattr(LogFileWriter, "write", failing)
    out = tmp_path / "out" / "replay.csv"
    with pytest.raises(OSError, match="No space left"):
        run_replay(open_log(src, chunk_rows=20), out, SYSTEM)
    assert not out.exists() and list(out.parent.glob("*")) == []


def test_a_replayed_log_carries_the_system_and_settings_that_judged_it(tmp_path):
    from dualarm.logs import log_system, read_log, write_log
    from dualarm.monitor import StiffnessPolicy, settings_from_record

    recorded = read_log(DATA / "replay_small.csv")
    out = replay(recorded, SYSTEM, "hysteresis", fault_hold=0.1)
    assert out.system.digest == log_system(SYSTEM).digest
    assert settings_from_record(out.system.monitor) == (StiffnessPolicy("hysteresis"), 0.1)
    write_log(tmp_path / "r.csv", out)          # written with it, read back with it
    back = read_log(tmp_path / "r.csv").system
    assert back.digest == out.system.digest and back.monitor == out.system.monitor
