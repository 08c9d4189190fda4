"""ROS 2 bags: real bags written with rosbags' writer (sqlite3 and MCAP), replayed.

References are independent of dualarm.analysis.bags: the expected rows are built here by brute force
(latest message of each arm at every message time) and judged by
DualArmSystem.min_distance.
"""

from __future__ import annotations

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from dualarm import DualArmSystem  # noqa: E402
from dualarm.analysis.bags import BagError, map_joint_names, read_bag, replay_bag  # noqa: E402
from dualarm.cli import main  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
JS = TS.types["sensor_msgs/msg/JointState"]
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
String = TS.types["std_msgs/msg/String"]
STORAGES = [StoragePlugin.SQLITE3, StoragePlugin.MCAP]
T0 = 1_700_000_000_000_000_000  # ns, a realistic epoch


def _msg(t_ns: int, names, pos) -> bytes:
    m = JS(header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=""),
           name=list(names), position=np.asarray(pos, dtype=np.float64),
           velocity=np.zeros(0), effort=np.zeros(0))
    return bytes(TS.serialize_cdr(m, "sensor_msgs/msg/JointState"))


def _write_bag(path, streams, *, storage=StoragePlugin.SQLITE3, extra=None):
    """streams: {topic: [(t_ns, names, positions), ...]}; extra: {topic: msgtype} (String)."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {tp: w.add_connection(tp, "sensor_msgs/msg/JointState", typestore=TS)
                 for tp in streams}
        for tp in extra or {}:
            c = w.add_connection(tp, "std_msgs/msg/String", typestore=TS)
            w.write(c, T0, bytes(TS.serialize_cdr(String(data="x"), "std_msgs/msg/String")))
        items = sorted((t, tp, names, pos) for tp, msgs in streams.items()
                       for t, names, pos in msgs)
        for t, tp, names, pos in items:
            w.write(conns[tp], t, _msg(t, names, pos))
    return path


def _motion(rng, n, period_ns, offset_ns, names, perm, system, side):
    """n JointState messages: a smooth motion inside the limits, names in `perm` order."""
    arm = system.left if side == "left" else system.right
    lo = np.maximum(arm.lower, -2.5)
    hi = np.minimum(arm.upper, 2.5)
    a = rng.uniform(lo * 0.6, hi * 0.6)
    b = rng.uniform(lo * 0.6, hi * 0.6)
    out = []
    for k in range(n):
        s = 0.5 - 0.5 * np.cos(np.pi * k / max(n - 1, 1))
        q = a + (b - a) * s  # in arm joint order
        msg_names = [names[i] for i in perm]
        out.append((T0 + offset_ns + k * period_ns, msg_names, q[perm], q))
    return out


def _expected(left, right, max_skew_ns):
    """Brute-force reference rows: (t_ns, q_left or None, q_right or None, fault)."""
    times = sorted({m[0] for m in left} | {m[0] for m in right})
    rows = []
    for t in times:
        lm = [m for m in left if m[0] <= t]
        rm = [m for m in right if m[0] <= t]
        fault = ""
        if not lm:
            fault = "missing_left"
        elif not rm:
            fault = "missing_right"
        elif t - lm[-1][0] > max_skew_ns:
            fault = "stale_left"
        elif t - rm[-1][0] > max_skew_ns:
            fault = "stale_right"
        rows.append((t, lm[-1][3] if lm else None, rm[-1][3] if rm else None, fault))
    return rows


DH_NAMES = [f"joint_{k}" for k in range(1, 8)]


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_replay_equals_min_distance_row_by_row(tmp_path, storage):
    rng = np.random.default_rng(8)
    system = DualArmSystem.paper()
    # left: lbr_A1..lbr_A7 (number rule) shuffled, plus a gripper joint; right: prefix rule
    perm_l = rng.permutation(7)
    perm_r = rng.permutation(7)
    left = _motion(rng, 40, 1_000_000, 0, [f"lbr_A{k}" for k in range(1, 8)], perm_l,
                   system, "left")
    left = [(t, [*nm, "gripper"], np.append(p, 0.01), q) for t, nm, p, q in left]
    right = _motion(rng, 40, 1_000_000, 300_000, [f"right_joint_{k}" for k in range(1, 8)],
                    perm_r, system, "right")
    # a gap of 8 ms in the right stream: stale_right rows, never held silently
    right = [m for m in right if not (T0 + 20_000_000 < m[0] < T0 + 28_000_000)]
    bag = _write_bag(tmp_path / "run", {
        "/left/joint_states": [m[:3] for m in left],
        "/right/joint_states": [m[:3] for m in right]}, storage=storage)
    got = read_bag(bag, left_topic="/left/joint_states", right_topic="/right/joint_states",
                   system=system, max_skew=0.005)
    exp = _expected(left, right, 5_000_000)
    assert len(got) == len(exp)
    faults = [r[3] for r in exp]
    assert faults[0] == "missing_right"  # the left arm's first message comes first
    assert faults.count("stale_right") >= 3
    assert list(got.fault) == faults
    res = replay_bag(got, system, "paper")
    for k, (t, ql, qr, fault) in enumerate(exp):
        assert got.t[k] == pytest.approx((t - T0) / 1e9, abs=1e-12)
        if fault:
            assert res.state[k] == "fault" and res.fault[k] == fault
            assert res.stiffness_left[k] == 3000.0
            continue
        np.testing.assert_array_equal(res.q_left[k], ql)
        np.testing.assert_array_equal(res.q_right[k], qr)
        ref = system.min_distance(ql, qr)
        assert res.d[k] == pytest.approx(float(ref.distance), abs=1e-12)
        assert res.dc[k] == pytest.approx(float(ref.clearance), abs=1e-12)
        assert tuple(res.pair[k]) == tuple(int(v) for v in ref.pair)
        want = "detected" if float(ref.clearance) < system.threshold else "safe"
        assert res.state[k] == want and res.fault[k] == ""


def test_same_time_on_both_topics_is_one_row_and_header_stamps(tmp_path):
    system = DualArmSystem.paper()
    q = np.zeros(7)
    streams = {"/l": [(T0 + k * 10**6, DH_NAMES, q + 0.01 * k) for k in range(5)],
               "/r": [(T0 + k * 10**6, DH_NAMES, q - 0.01 * k) for k in range(5)]}
    bag = _write_bag(tmp_path / "b", streams)
    got = read_bag(bag, left_topic="/l", right_topic="/r", system=system)
    assert len(got) == 5 and list(got.trigger) == ["both"] * 5
    assert list(got.fault) == [""] * 5
    np.testing.assert_allclose(got.t, np.arange(5) * 1e-3, atol=1e-12)
    hdr = read_bag(bag, left_topic="/l", right_topic="/r", system=system, stamp="header")
    np.testing.assert_array_equal(hdr.q_left, got.q_left)


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_cli_replay_bag(tmp_path, storage, capsys):
    rng = np.random.default_rng(3)
    system = DualArmSystem.paper()
    left = _motion(rng, 20, 1_000_000, 0, DH_NAMES, np.arange(7), system, "left")
    right = _motion(rng, 20, 1_000_000, 500_000, DH_NAMES, np.arange(7), system, "right")
    bag = _write_bag(tmp_path / "bag", {"/a": [m[:3] for m in left],
                                        "/b": [m[:3] for m in right]}, storage=storage)
    out = tmp_path / "out"
    rc = main(["replay", str(bag), "--left-topic", "/a", "--right-topic", "/b", "--out",
               str(out), "--no-plots"])
    assert rc == 0
    system_line, *text = (out / "replay.csv").read_text().splitlines()
    assert len(text) == 1 + 40  # header + one row per message (offset 0.5 ms)
    header = text[0].split(",")
    assert header[-4:] == ["trigger", "age_left", "age_right", "bag_fault"]
    assert "missing_right" in text[1]
    out = capsys.readouterr().out
    assert "40 rows" in out
    # a bag records no system: the default judged it, and the output records it
    assert system_line.startswith('# dualarm.system {"format":"dualarm.system/1",'
                                  '"name":"iiwa7-covered"')
    assert "the default: bag records no system" in out


def _bad(tmp_path, args, capsys):
    rc = main(["replay", *args, "--out", str(tmp_path / "o"), "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_bad_bags_one_line_exit_2(tmp_path, capsys):
    system = DualArmSystem.paper()
    q = [(T0 + k * 10**6, DH_NAMES, np.zeros(7)) for k in range(3)]
    bag = _write_bag(tmp_path / "ok", {"/l": q, "/r": q}, extra={"/s": "String"})
    assert "no topic '/x'" in _bad(tmp_path, [str(bag), "--left-topic", "/x",
                                              "--right-topic", "/r"], capsys)
    err = _bad(tmp_path, [str(bag), "--left-topic", "/l", "--right-topic", "/s"], capsys)
    assert "std_msgs/msg/String" in err and "expected sensor_msgs/msg/JointState" in err
    assert "needs both" in _bad(tmp_path, [str(bag), "--left-topic", "/l"], capsys)
    assert "No such file" in _bad(tmp_path, [str(tmp_path / "nope"), "--left-topic", "/l",
                                             "--right-topic", "/r"], capsys)
    with pytest.raises(BagError, match="no such bag"):
        read_bag(tmp_path / "nope", left_topic="/l", right_topic="/r", system=system)
    (tmp_path / "dir").mkdir()
    assert "not a ROS 2 bag" in _bad(tmp_path, [str(tmp_path / "dir"), "--left-topic", "/l",
                                                "--right-topic", "/r"], capsys)
    # names that do not map: six joints only, and ambiguous numbering
    six = _write_bag(tmp_path / "six", {"/l": [(T0, DH_NAMES[:6], np.zeros(6))], "/r": q})
    err = _bad(tmp_path, [str(six), "--left-topic", "/l", "--right-topic", "/r"], capsys)
    assert "do not map" in err and "joint_7" in err
    with pytest.raises(BagError, match="do not map"):
        read_bag(six, left_topic="/l", right_topic="/r", system=system)
    # an explicit mapping fixes foreign names
    foreign = [f"j{c}" for c in "abcdefg"]
    fb = _write_bag(tmp_path / "foreign", {"/l": [(T0, foreign, np.arange(7) * 0.1)], "/r": q})
    _bad(tmp_path, [str(fb), "--left-topic", "/l", "--right-topic", "/r"], capsys)
    got = read_bag(fb, left_topic="/l", right_topic="/r", system=system,
                   joint_names={"left": foreign[::-1]})
    np.testing.assert_allclose(got.q_left[-1], np.arange(7)[::-1] * 0.1)


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_truncated_bag_is_a_one_line_error(tmp_path, storage, capsys):
    q = [(T0 + k * 10**6, DH_NAMES, np.zeros(7)) for k in range(200)]
    bag = _write_bag(tmp_path / "t", {"/l": q, "/r": q}, storage=storage)
    data = next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) // 2])
    err = _bad(tmp_path, [str(bag), "--left-topic", "/l", "--right-topic", "/r"], capsys)
    assert "cannot read the bag" in err
    data.write_bytes(b"\0" * len(raw))
    err = _bad(tmp_path, [str(bag), "--left-topic", "/l", "--right-topic", "/r"], capsys)
    assert "cannot read the bag" in err


def test_name_rules():
    arm = DH_NAMES
    np.testing.assert_array_equal(map_joint_names(arm[::-1], arm), np.arange(7)[::-1])
    np.testing.assert_array_equal(
        map_joint_names([f"left_joint_{k}" for k in range(1, 8)], arm), np.arange(7))
    np.testing.assert_array_equal(
        map_joint_names([f"lbr_A{k}" for k in range(1, 8)], arm), np.arange(7))
    # two stems (lbr_A*, iiwa_A*) are ambiguous; so is a name twice
    assert map_joint_names([f"lbr_A{k}" for k in range(1, 8)] + ["iiwa_A1"], arm) is None
    assert map_joint_names([*arm, "joint_1"], arm) is None
    # the number rule needs the same stem for all 7 joints
    mixed = [f"lbr_A{k}" for k in range(1, 7)] + ["x_7"]
    assert map_joint_names(mixed, arm) is None
    # non-numbered arm names: only exact / suffix / explicit
    assert map_joint_names(["A1", "B2"], ["shoulder", "elbow"]) is None
    np.testing.assert_array_equal(map_joint_names(["r/elbow", "r/shoulder"],
                                                  ["shoulder", "elbow"]), [1, 0])
