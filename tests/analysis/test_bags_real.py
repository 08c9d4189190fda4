"""Real recordings nobody here wrote (../shared/data/real, sources and licences in its
README): a rosbag2 of a KUKA LBR Med 7, standalone MCAP files of a bimanual teleoperation
(trailing bytes after the CDR payload of some topics), a JSON-encoded MCAP and Franka Panda
execution logs. Each test skips when the data is absent (a user's clone has none).

References are independent of dualarm.analysis.bags: rosbags' own deserializer (on the
payload without its trailing bytes), the bag's sqlite3 tables, and brute force.
"""

from __future__ import annotations

import bisect
import csv
import shutil
import sqlite3

import numpy as np
import pytest

from dualarm.cli import main
from tests.support import SHARED_DATA

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from dualarm.analysis.bags import read_bag
from dualarm.config import load_config

REAL = SHARED_DATA / "real"
MED7 = REAL / "kcl_med7_static_2023-02-01"
PRISMAX = REAL / "prismax_bimanual_teleop"
LABELBOX = REAL / "labelbox_fr3_json" / "trajectory_20250527_003358_00m02s.mcap"
PANDA = REAL / "platonics_panda"
#: The Med 7's constant joint angles, joints 0..6 (rad; the data's README).
MED7_Q = [-0.866, 1.008, 0.801, -1.372, -1.202, -0.225, 0.417]
#: The teleoperation arms' names: a 5-DOF arm and a gripper (7 names, not a 7-DOF arm).
SO_NAMES = "shoulder_pan,shoulder_lift,elbow_flex,wrist_flex,wrist_roll,gripper,gripper_finger"


def need(path):
    if not path.exists():
        pytest.skip(f"real recording absent: {path}")
    return path


def default_system():
    return load_config(None, preset="iiwa7-covered").system


def _replay(tmp_path, capsys, *args, rc=0):
    got = main(["replay", *map(str, args), "--no-plots"])
    out = capsys.readouterr()
    assert got == rc, out.err
    return out


def test_med7_bag_replays_with_zero_based_names(tmp_path, capsys):
    """The single-arm Med 7 bag judged against itself (the same topic for both arms):
    names lbr_joint_0..6 in the order 1,2,3,0,4,5,6 mapped by name, 0 stale rows."""
    bag = need(MED7)
    out = _replay(tmp_path, capsys, bag, "--left-topic", "/joint_states", "--right-topic",
                  "/joint_states", "--out", tmp_path / "a").out
    assert ("read 2839 JointState messages (/joint_states, the same topic for both arms) -> "
            "2839 rows, 0 alignment faults (bag time)") in out
    assert "faults: none" in out and "replayed 2839 rows" in out
    got = read_bag(bag, left_topic="/joint_states", right_topic="/joint_states",
                   system=default_system())
    np.testing.assert_allclose(got.q_left, np.tile(MED7_Q, (2839, 1)), atol=6e-4)
    np.testing.assert_array_equal(got.q_left, got.q_right)
    assert got.max_skew_derived and 0.005 <= got.max_skew < 0.0075
    # the lone .db3 (no metadata.yaml beside it) reads the same
    (tmp_path / "lone").mkdir()
    db3 = next(bag.glob("*.db3"))
    lone = tmp_path / "lone" / db3.name
    lone.symlink_to(db3)
    alone = read_bag(lone, left_topic="/joint_states", right_topic="/joint_states",
                     system=default_system())
    np.testing.assert_array_equal(alone.q_left, got.q_left)
    np.testing.assert_array_equal(alone.t, got.t)


def _dup_topic(src, dst, topic, new, shift_ns):
    """A copy of a sqlite3 bag with one topic's rows duplicated under a new name, receive
    times + shift (as ../shared/data/real/tools/dup_topic.py)."""
    shutil.copytree(src, dst)
    db = next(dst.glob("*.db3"))
    con = sqlite3.connect(db)
    tid, typ, fmt = con.execute("select id, type, serialization_format from topics where "
                                "name = ?", (topic,)).fetchone()
    cols = [r[1] for r in con.execute("pragma table_info(topics)")]
    row = {"id": con.execute("select max(id) from topics").fetchone()[0] + 1, "name": new,
           "type": typ, "serialization_format": fmt, "offered_qos_profiles": ""}
    con.execute(f"insert into topics ({','.join(cols)}) values ({','.join('?' * len(cols))})",
                [row.get(c, "") for c in cols])
    n = con.execute("insert into messages (topic_id, timestamp, data) select ?, timestamp + "
                    "?, data from messages where topic_id = ?", (row["id"], shift_ns, tid)
                    ).rowcount
    times = [t for (t,) in con.execute("select timestamp from messages where topic_id = ? "
                                       "order by timestamp", (tid,))]
    con.commit()
    con.close()
    meta = (dst / "metadata.yaml").read_text()
    entry = (f"    - topic_metadata:\n        name: {new}\n        type: {typ}\n"
             f"        serialization_format: {fmt}\n        offered_qos_profiles: \"\"\n"
             f"      message_count: {n}\n")
    meta = meta.replace("  topics_with_message_count:\n",
                        "  topics_with_message_count:\n" + entry, 1)
    (dst / "metadata.yaml").write_text(meta)
    return times


def test_med7_two_topics_half_a_period_apart(tmp_path):
    """The Med 7's topic and a copy 1.25 ms later: the stale rows are exactly those of the
    brute-force rule, all after the recorder's receive gaps longer than the skew; header
    stamps (regular 2.5 ms) give none."""
    src = need(MED7)
    bag = tmp_path / "dup"
    times = _dup_topic(src, bag, "/joint_states", "/right/joint_states", 1_250_000)
    system = default_system()
    got = read_bag(bag, left_topic="/joint_states", right_topic="/right/joint_states",
                   system=system)
    assert got.max_skew_derived and got.max_skew == pytest.approx(3 * got.period_left)
    skew_ns = round(got.max_skew * 1e9)
    left, right = times, [t + 1_250_000 for t in times]
    rows = sorted(set(left) | set(right))
    exp = []
    for t in rows:
        il, ir = bisect.bisect_right(left, t) - 1, bisect.bisect_right(right, t) - 1
        exp.append("missing_left" if il < 0 else "missing_right" if ir < 0 else
                   "stale_left" if t - left[il] > skew_ns else
                   "stale_right" if t - right[ir] > skew_ns else "")
    assert list(got.fault) == exp
    stale = np.flatnonzero(got.fault == "stale_right")
    gaps = np.diff(np.asarray(times)) > skew_ns + 1_250_000
    assert stale.size >= int(gaps.sum()) >= 1  # the receive gaps of 13-16 ms
    for k in stale:  # each follows a gap: the right arm's latest is older than the skew
        assert got.age_right[k] > got.max_skew
    hdr = read_bag(bag, left_topic="/joint_states", right_topic="/right/joint_states",
                   system=system, stamp="header")
    assert set(hdr.fault) == {""}


def _reference_positions(path, topic, trailing):
    """Every message's positions by rosbags' own deserializer, the payload cut before its
    ``trailing`` bytes."""
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as r:
        cs = [c for c in r.connections if c.topic == topic]
        return np.array([r.typestore.deserialize_cdr(raw[:len(raw) - trailing],
                                                     c.msgtype).position
                         for c, _t, raw in r.messages(connections=cs)])


@pytest.mark.parametrize("name", ["0.mcap", "100.mcap"])
def test_teleoperation_mcaps_give_every_row(name, tmp_path, capsys):
    """Standalone MCAP files (no metadata.yaml, zstd chunks): every message of the lead
    topics (8 bytes after each CDR payload) and of the follow topics is read; the rows are
    the messages (the four topics share one receive time per batch). The arms are 5-DOF
    plus a gripper, so they are judged only at the reader level, on 7 explicit names."""
    path = need(PRISMAX / name)
    system = default_system()
    names = SO_NAMES.split(",")
    for role, trailing in (("lead", 8), ("follow", 0)):
        topics = {s: f"/robot/arm_{s}_{role}/joint_states" for s in ("left", "right")}
        got = read_bag(path, left_topic=topics["left"], right_topic=topics["right"],
                       system=system, joint_names={"left": names, "right": names})
        n = got.n_left
        assert n == got.n_right == {"0.mcap": 10375, "100.mcap": 1870}[name]
        assert got.unreadable == () and len(got) == n and set(got.trigger) == {"both"}
        assert got.trailing_left == got.trailing_right == (n if trailing else 0)
        assert got.trailing_bytes == trailing
        assert set(got.fault) == {""}
        for side in ("left", "right"):
            ref = _reference_positions(path, topics[side], trailing)
            np.testing.assert_array_equal(getattr(got, f"q_{side}"), ref)
    out = _replay(tmp_path, capsys, path, "--left-topic", "/robot/arm_left_lead/joint_states",
                  "--right-topic", "/robot/arm_right_lead/joint_states", "--left-joints",
                  SO_NAMES, "--right-joints", SO_NAMES, "--out", tmp_path / "o").out
    assert "carry bytes after the JointState fields (up to 8)" in out
    assert "unreadable" not in out and "--degrees" not in out
    # 7 names that are not a 7-DOF arm's joints do not map by the rules
    err = _replay(tmp_path, capsys, path, "--left-topic", "/robot/arm_left_lead/joint_states",
                  "--right-topic", "/robot/arm_right_lead/joint_states", "--out",
                  tmp_path / "p", rc=2).err
    assert "do not map onto the left arm's joints" in err and err.count("\n") == 1


def test_json_encoded_mcap_is_one_line_naming_the_encoding(tmp_path, capsys):
    path = need(LABELBOX)
    err = _replay(tmp_path, capsys, path, "--left-topic", "/joint_states", "--right-topic",
                  "/joint_states", "--out", tmp_path / "o", rc=2).err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert ("an MCAP file of profile 'labelbox_robotics', not ROS 2 (profile 'ros2', CDR): "
            "'/joint_states' is json-encoded (sensor_msgs/msg/JointState, schema jsonschema)"
            ) in err


def _panda_log(tmp_path):
    """Two Panda trials as one joint log, as ../shared/data/real/tools/platonics_to_log.py:
    t = 0.05 s x row, left = trial 1's joint_1..7, right = trial 2's (rad)."""
    with open(need(PANDA / "data_trial1.csv")) as fa, open(PANDA / "data_trial2.csv") as fb:
        ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    n = min(len(ra), len(rb))
    out = tmp_path / "panda.csv"
    with open(out, "w") as f:
        f.write(",".join(["t", *(f"q_left_{k}" for k in range(1, 8)),
                          *(f"q_right_{k}" for k in range(1, 8))]) + "\n")
        for i in range(n):
            f.write(",".join([f"{0.05 * i:.2f}", *(ra[i][f"joint_{k}"] for k in range(1, 8)),
                              *(rb[i][f"joint_{k}"] for k in range(1, 8))]) + "\n")
    return out, n


def test_panda_logs_judged_on_the_default_say_another_robot(tmp_path, capsys):
    """Panda angles in rad judged on the iiwa preset fault on its limits: the note says
    another robot, not degrees; on a Panda system fitted from pybullet_data's meshes no
    row faults."""
    log, n = _panda_log(tmp_path)
    assert n == 5572
    out = _replay(tmp_path, capsys, log, "--out", tmp_path / "a").out
    assert "probably of another robot than the one judged (preset iiwa7-covered)" in out
    assert "--degrees" not in out
    pybullet_data = pytest.importorskip("pybullet_data")
    pytest.importorskip("trimesh")
    root = pybullet_data.getDataPath()
    cfg = tmp_path / "panda.toml"
    assert main(["fit", f"{root}/franka_panda/panda.urdf", "--base-link", "panda_link0",
                 "--tip-link", "panda_link8", "--package-dir", f"{root}/franka_panda",
                 "--key-links", "panda_link0,panda_link2,panda_link4,panda_link5,panda_link8",
                 "--model", "key-segments", "--out", str(cfg)]) == 0
    capsys.readouterr()
    out = _replay(tmp_path, capsys, log, "--config", cfg, "--out", tmp_path / "b").out
    assert f"replayed {n} rows" in out and "faults: none" in out
    assert "another robot" not in out and "min dc = " in out
