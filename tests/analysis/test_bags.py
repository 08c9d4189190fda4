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
    assert "--max-skew: expected a finite number of seconds >= 0, got -1" in _bad(
        tmp_path, [str(bag), "--left-topic", "/l", "--right-topic", "/r", "--max-skew", "-1"],
        capsys)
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
    # a stem numbers an arm only whole: a gripper's numbered joints beside it are ignored
    panda = [f"panda_joint{k}" for k in range(1, 8)] + ["panda_finger_joint1",
                                                         "panda_finger_joint2"]
    np.testing.assert_array_equal(map_joint_names(panda[::-1], arm), np.arange(8, 1, -1))
    np.testing.assert_array_equal(
        map_joint_names([f"lbr_A{k}" for k in range(1, 8)] + ["iiwa_A1"], arm), np.arange(7))
    # two stems that each number an arm (both arms in one message) are ambiguous; so is a
    # stem numbered 0..7 and a name twice
    both = [f"lbr_A{k}" for k in range(1, 8)] + [f"iiwa_A{k}" for k in range(1, 8)]
    assert map_joint_names(both, arm) is None
    assert map_joint_names([f"j{k}" for k in range(8)], arm) is None
    assert map_joint_names([*arm, "joint_1"], arm) is None
    # the number rule needs the same stem for all 7 joints
    mixed = [f"lbr_A{k}" for k in range(1, 7)] + ["x_7"]
    assert map_joint_names(mixed, arm) is None
    # non-numbered arm names: only exact / suffix / explicit
    assert map_joint_names(["A1", "B2"], ["shoulder", "elbow"]) is None
    np.testing.assert_array_equal(map_joint_names(["r/elbow", "r/shoulder"],
                                                  ["shoulder", "elbow"]), [1, 0])


def _write_raw(path, streams, *, storage=StoragePlugin.SQLITE3):
    """streams: {topic: [(t_ns, CDR bytes), ...]} written as they are."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {tp: w.add_connection(tp, "sensor_msgs/msg/JointState", typestore=TS)
                 for tp in streams}
        for t, tp, raw in sorted((t, tp, raw) for tp, msgs in streams.items()
                                 for t, raw in msgs):
            w.write(conns[tp], t, raw)
    return path


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_a_lone_storage_file_is_a_bag(tmp_path, storage, capsys):
    """A .mcap / .db3 file without metadata.yaml reads as its bag directory does; a
    storage file inside a bag directory stands for the bag."""
    import shutil

    system = DualArmSystem.paper()
    rng = np.random.default_rng(5)
    left = _motion(rng, 30, 2_000_000, 0, DH_NAMES, np.arange(7), system, "left")
    right = _motion(rng, 30, 2_000_000, 700_000, DH_NAMES, np.arange(7), system, "right")
    bag = _write_bag(tmp_path / "bag", {"/a": [m[:3] for m in left],
                                        "/b": [m[:3] for m in right]}, storage=storage)
    data = next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    (tmp_path / "lone").mkdir()
    lone = tmp_path / "lone" / data.name
    shutil.copy(data, lone)
    ref = read_bag(bag, left_topic="/a", right_topic="/b", system=system)
    for p in (lone, data):
        got = read_bag(p, left_topic="/a", right_topic="/b", system=system)
        assert len(got) == len(ref) == 60
        np.testing.assert_array_equal(got.t, ref.t)
        np.testing.assert_array_equal(got.q_left, ref.q_left)
        np.testing.assert_array_equal(got.q_right, ref.q_right)
        assert list(got.fault) == list(ref.fault)
    assert main(["replay", str(lone), "--left-topic", "/a", "--right-topic", "/b", "--out",
                 str(tmp_path / "o"), "--no-plots"]) == 0
    assert "60 rows" in capsys.readouterr().out
    other = tmp_path / "lone" / "x.txt"
    other.write_text("x")
    with pytest.raises(BagError, match=r"not a ROS 2 bag \(a directory with metadata.yaml, "
                                       r"or a .mcap / .db3 file\)"):
        read_bag(other, left_topic="/a", right_topic="/b", system=system)


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_trailing_bytes_are_read_and_an_unreadable_message_is_a_fault_row(
        tmp_path, storage, capsys):
    """Bytes after the declared fields are ignored (as rmw_fastrtps' deserializer does);
    a message that cannot be read is a fault row of its arm naming topic and index, and
    the rest of the bag goes on."""
    system = DualArmSystem.paper()
    rng = np.random.default_rng(11)
    left = _motion(rng, 12, 1_000_000, 0, DH_NAMES, np.arange(7), system, "left")
    right = _motion(rng, 12, 1_000_000, 400_000, DH_NAMES, np.arange(7), system, "right")
    raw_l = [(t, _msg(t, nm, p)) for t, nm, p, _q in left]
    raw_r = [(t, _msg(t, nm, p) + b"\xe4\x7f\0\0\xa0\0\0\x74") for t, nm, p, _q in right]
    good = raw_l[3][1]
    raw_l[3] = (raw_l[3][0], good[: len(good) // 2])  # cut: a field runs past the end
    raw_l[6] = (raw_l[6][0], b"\x07\x07\0\0" + good[4:])  # not a CDR encapsulation
    fewer = _msg(left[8][0], DH_NAMES, left[8][2][:5])  # 5 positions for 7 names
    raw_l[8] = (raw_l[8][0], fewer)
    bag = _write_raw(tmp_path / "b", {"/l": raw_l, "/r": raw_r}, storage=storage)
    got = read_bag(bag, left_topic="/l", right_topic="/r", system=system, max_skew=0.005)
    assert got.n_left == got.n_right == 12 and len(got) == 24
    assert got.trailing_right == 12 and got.trailing_left == 0 and got.trailing_bytes == 8
    assert [(b.side, b.topic, b.index) for b in got.unreadable] == [
        ("left", "/l", 3), ("left", "/l", 6), ("left", "/l", 8)]
    assert "positions for 7 names" in got.unreadable[2].reason
    assert "encapsulation 07070000" in got.unreadable[1].reason
    # the reference: rows at every message time; a row of an unreadable message is its
    # arm's fault; the others use the latest readable message of each arm
    bad_t = {left[k][0] for k in (3, 6, 8)}
    ok_left = [m for m in left if m[0] not in bad_t]
    exp = _expected(ok_left, right, 5_000_000)
    times = sorted({m[0] for m in left} | {m[0] for m in right})
    assert len(times) == len(got)
    by_t = {r[0]: r for r in exp}
    res = replay_bag(got, system)
    log = got.to_log()
    for k, t in enumerate(times):
        assert got.t[k] == pytest.approx((t - T0) / 1e9, abs=1e-12)
        if t in bad_t:
            assert got.fault[k] == res.fault[k] == "shape_left"
            assert log.extra["bag_fault"][k] == "unreadable_left"
            assert np.isnan(got.q_left[k]).all() and res.state[k] == "fault"
            continue
        ref = by_t.get(t)
        if ref is None:  # a right row while the left's latest readable one is older
            assert got.trigger[k] == "right"
            continue
        assert got.fault[k] == ref[3]
        if not ref[3]:
            np.testing.assert_array_equal(got.q_left[k], ref[1])
            np.testing.assert_array_equal(got.q_right[k], ref[2])  # trailing bytes ignored
    assert main(["replay", str(bag), "--left-topic", "/l", "--right-topic", "/r", "--out",
                 str(tmp_path / "o"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert ("note: 12 messages of /r carry bytes after the JointState fields (up to 8); "
            "read as ROS 2 reads them") in out
    line = next(x for x in out.splitlines() if x.startswith("unreadable:"))
    assert line.startswith("unreadable: 3 messages, each a fault row of its arm")
    assert "/l message 3:" in line and "/l message 6:" in line and "/l message 8:" in line
    assert "shape_left: 3" in out
    # header stamps: an unreadable message has none, so it makes no row (still listed)
    hdr = read_bag(bag, left_topic="/l", right_topic="/r", system=system, stamp="header")
    assert len(hdr) == 21 and len(hdr.unreadable) == 3 and "shape_left" not in set(hdr.fault)
    # a topic none of whose messages can be read: an error naming the first
    cut = _write_raw(tmp_path / "cut", {"/l": [(t, r[:20]) for t, r in raw_l], "/r": raw_r},
                     storage=storage)
    with pytest.raises(BagError, match=r"'/l' \(left arm\): none of its 12 messages can be "
                                       r"read \(message 0: "):
        read_bag(cut, left_topic="/l", right_topic="/r", system=system)


def test_the_same_topic_for_both_arms(tmp_path, capsys):
    """A single-arm bag judged against itself: both arms get every message of the topic."""
    system = DualArmSystem.paper()
    rng = np.random.default_rng(2)
    msgs = _motion(rng, 25, 2_500_000, 0, [f"lbr_joint_{k}" for k in range(7)],
                   np.array([1, 2, 3, 0, 4, 5, 6]), system, "left")
    # zero-based names lbr_joint_0..6 in the order 1,2,3,0,4,5,6 (the lbr_fri_ros2_stack's)
    bag = _write_bag(tmp_path / "one", {"/joint_states": [m[:3] for m in msgs]})
    got = read_bag(bag, left_topic="/joint_states", right_topic="/joint_states",
                   system=system)
    assert got.same_topic and got.n_left == got.n_right == 25 and len(got) == 25
    assert list(got.trigger) == ["both"] * 25 and list(got.fault) == [""] * 25
    for k, m in enumerate(msgs):  # lbr_joint_i is arm joint i + 1: q in arm order
        np.testing.assert_array_equal(got.q_left[k], m[3])
    np.testing.assert_array_equal(got.q_left, got.q_right)
    assert main(["replay", str(bag), "--left-topic", "/joint_states", "--right-topic",
                 "/joint_states", "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert ("read 25 JointState messages (/joint_states, the same topic for both arms) -> "
            "25 rows, 0 alignment faults") in out
    assert "dc is the distance between the arm and a copy of itself" in out


def test_the_skew_default_follows_the_recorded_rates(tmp_path, capsys):
    """Two 100 Hz arms 5 ms apart: the derived default (3 median periods) gives no stale
    row; --max-skew 0.005 gives one on about every other row and says it is below the
    message period."""
    from dualarm.analysis.bags import (
        MAX_SKEW_CEILING,
        MAX_SKEW_FLOOR,
        derived_max_skew,
    )

    assert derived_max_skew(0.001, 0.001) == MAX_SKEW_FLOOR
    assert derived_max_skew(0.010, 0.0025) == pytest.approx(0.030)
    assert derived_max_skew(0.5, float("nan")) == MAX_SKEW_CEILING
    assert derived_max_skew(float("nan"), float("nan")) == MAX_SKEW_FLOOR
    system = DualArmSystem.paper()
    rng = np.random.default_rng(4)
    left = _motion(rng, 200, 10_000_000, 0, DH_NAMES, np.arange(7), system, "left")
    right = _motion(rng, 200, 10_000_000, 5_500_000, DH_NAMES, np.arange(7), system, "right")
    bag = _write_bag(tmp_path / "b100", {"/l": [m[:3] for m in left],
                                         "/r": [m[:3] for m in right]})
    got = read_bag(bag, left_topic="/l", right_topic="/r", system=system)
    assert got.max_skew_derived and got.max_skew == pytest.approx(0.030)
    assert got.period_left == got.period_right == pytest.approx(0.010)
    assert list(got.fault) == _faults(left, right, 30_000_000) == ["missing_right"] + [""] * 399
    tight = read_bag(bag, left_topic="/l", right_topic="/r", system=system, max_skew=0.005)
    assert not tight.max_skew_derived
    assert list(tight.fault) == _faults(left, right, 5_000_000)
    # every right row (5.5 ms after the left message) is stale_left: every other row
    assert list(tight.fault).count("stale_left") == 200
    assert list(tight.fault).count("") == 199
    assert main(["replay", str(bag), "--left-topic", "/l", "--right-topic", "/r", "--out",
                 str(tmp_path / "a"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert ("max skew 0.03 s: 3 median message periods of the slower topic (median period "
            "left 10.000 ms, right 10.000 ms), within 0.005..0.1 s; --max-skew overrides") in out
    assert "faults: 1 row, the fault hold's included (missing_right: 1)" in out
    assert "below the" not in out
    assert main(["replay", str(bag), "--left-topic", "/l", "--right-topic", "/r", "--out",
                 str(tmp_path / "b"), "--no-plots", "--max-skew", "0.005"]) == 0
    out = capsys.readouterr().out
    assert "max skew 0.005 s (--max-skew; median message period" in out
    assert ("note: the max skew 0.005 s is below the left arm's median message period "
            "0.01 s: rows between the two arms' messages are stale faults") in out


def _faults(left, right, max_skew_ns):
    return [r[3] for r in _expected(left, right, max_skew_ns)]


def test_zero_based_and_ambiguous_numbered_names():
    arm = DH_NAMES
    zero = [f"lbr_joint_{k}" for k in (1, 2, 3, 0, 4, 5, 6)]
    np.testing.assert_array_equal(map_joint_names(zero, arm), [3, 0, 1, 2, 4, 5, 6])
    np.testing.assert_array_equal(map_joint_names([f"A{k}" for k in range(7)], arm),
                                  np.arange(7))
    # 0..7 fits both numberings (and the suffix rule would take 1..7): refused
    assert map_joint_names([f"lbr_joint_{k}" for k in range(8)], arm) is None
    # a joint 0 of another stem does not make 1-based names ambiguous
    np.testing.assert_array_equal(
        map_joint_names([*(f"left_joint_{k}" for k in range(1, 8)), "gripper_0"], arm),
        np.arange(7))


def _limit_bag(tmp_path, scale):
    """A bag whose left arm sits beyond the iiwa's joint 4 limit (2.5 rad), x scale."""
    q = np.zeros(7)
    q[3] = 2.5 * scale
    msgs = [(T0 + k * 10**6, DH_NAMES, q) for k in range(10)]
    return _write_bag(tmp_path / f"limit{scale}", {"/l": msgs, "/r": [
        (T0 + k * 10**6, DH_NAMES, np.zeros(7)) for k in range(10)]})


def test_limit_notes_tell_degrees_from_another_robot(tmp_path, capsys):
    """Most rows faulting on joint limits: within 2 pi rad it is probably another robot;
    beyond, degrees for a log, never --degrees for a bag."""
    args = ["--left-topic", "/l", "--right-topic", "/r", "--no-plots"]
    # every row a fault: nothing was judged, exit status 1
    assert main(["replay", str(_limit_bag(tmp_path, 1)), *args, "--out",
                 str(tmp_path / "a")]) == 1
    out = capsys.readouterr().out
    assert ("note: 10 of 10 rows fault on joint limits (largest |angle| 2.500 rad); every "
            "angle is within ±2π rad, so the data is probably of another robot than the one "
            "judged (preset iiwa7-covered)") in out
    assert "--degrees" not in out
    assert main(["replay", str(_limit_bag(tmp_path, 30)), *args, "--out",
                 str(tmp_path / "b")]) == 1
    out = capsys.readouterr().out
    assert "beyond ±2π: not revolute joint angles in rad" in out and "--degrees" not in out
    # a radian CSV log of another robot: the same note, no --degrees either
    log = tmp_path / "rad.csv"
    cols = ["t", *(f"q_left_{k}" for k in range(1, 8)), *(f"q_right_{k}" for k in range(1, 8))]
    rows = [[0.01 * i, 0, 0, 0, -2.5, 0, 2.3, 0, 0, 0, 0, -2.5, 0, 2.3, 0] for i in range(20)]
    log.write_text(",".join(cols) + "\n" + "\n".join(",".join(map(str, r)) for r in rows)
                   + "\n")
    assert main(["replay", str(log), "--out", str(tmp_path / "c"), "--no-plots"]) == 1
    out = capsys.readouterr().out
    assert "probably of another robot" in out and "--degrees" not in out


def test_two_messages_of_an_arm_at_one_time_are_each_judged_with_their_own_angles(tmp_path):
    """A right message recorded twice at one bag time, first a pose close to the left arm,
    then a far one: the first row judges the close pose (never the later message's angles
    under its time), the second is a time fault; duplicates do not shrink the rates."""
    system = DualArmSystem.paper()
    rng = np.random.default_rng(8)
    ql = rng.uniform(system.left.lower, system.left.upper, (4000, 7)) * 0.8
    qr = rng.uniform(system.right.lower, system.right.upper, (4000, 7)) * 0.8
    dc = np.asarray(system.min_distance(ql, qr).clearance)
    close, far = int(np.argmin(dc)), int(np.argmax(dc))
    assert dc[close] < system.threshold < dc[far]
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        cl = w.add_connection("/l", "sensor_msgs/msg/JointState", typestore=TS)
        cr = w.add_connection("/r", "sensor_msgs/msg/JointState", typestore=TS)
        for k in range(20):
            t = T0 + k * 10**7
            w.write(cl, t, _msg(t, DH_NAMES, ql[close]))
            w.write(cr, t, _msg(t, DH_NAMES, qr[close]))      # close to the left arm
            w.write(cr, t, _msg(t, DH_NAMES, qr[far]))        # the same time, far
    got = read_bag(tmp_path / "b", left_topic="/l", right_topic="/r", system=system)
    assert len(got) == 40
    np.testing.assert_array_equal(got.q_right[0::2], np.tile(qr[close], (20, 1)))
    np.testing.assert_array_equal(got.q_right[1::2], np.tile(qr[far], (20, 1)))
    assert got.period_right == pytest.approx(0.01)           # not 0: duplicates are one step
    out = replay_bag(got, system, "paper")
    assert set(out.state[0::2]) == {"detected"}               # the close pose is judged
    assert set(out.fault[1::2]) == {"time"} and set(out.state[1::2]) == {"fault"}
    assert float(np.nanmin(out.dc)) == pytest.approx(dc[close], abs=1e-12)


def test_a_bag_given_as_a_log_says_how_to_read_it(tmp_path, capsys):
    from dualarm.logs import LogFormatError, open_log

    bag = _write_bag(tmp_path / "b", {"/l": [(T0, DH_NAMES, np.zeros(7))],
                                      "/r": [(T0, DH_NAMES, np.zeros(7))]})
    storage = next(bag.glob("*.db3"))
    for path in (bag, storage):
        with pytest.raises(LogFormatError, match=r"is a ROS 2 bag, not a log: `dualarm "
                                                 r"replay .* --left-topic T --right-topic T"):
            open_log(path)
        assert main(["replay", str(path), "--out", str(tmp_path / "o"), "--no-figures"]) == 2
        assert "is a ROS 2 bag, not a log" in capsys.readouterr().err
    with pytest.raises(LogFormatError, match="it is a folder, not a CSV or Parquet file"):
        open_log(tmp_path)


def test_an_output_that_exists_is_refused_before_the_bag_is_read(tmp_path, capsys):
    bag = _write_bag(tmp_path / "b", {"/l": [(T0, DH_NAMES, np.zeros(7))],
                                      "/r": [(T0, DH_NAMES, np.zeros(7))]})
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "replay.csv").write_text("keep\n")
    rc = main(["replay", str(bag), "--left-topic", "/l", "--right-topic", "/r", "--out",
               str(tmp_path / "o"), "--no-figures"])
    cap = capsys.readouterr()
    assert rc == 2 and "replay.csv" in cap.err and cap.out == ""   # nothing read or said
    assert (tmp_path / "o" / "replay.csv").read_text() == "keep\n"
