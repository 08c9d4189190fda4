"""The ROS 2 bridge on loopback: a publisher in the test plays two arms, the bridge answers.

DDS runs on the loopback interface only (CYCLONEDDS_URI = LOOPBACK_URI, no multicast, the
only peer 127.0.0.1) in a domain derived from the process id, so nothing leaves the machine
and parallel runs do not meet. The wire layout of every type is checked against rosbags'
CDR serializer (an independent implementation of ROS 2's types). No assertion depends on
timing: the test waits (up to a generous limit) for the answer that echoes its stamps.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from dualarm import DualArmSystem
from dualarm.logs import pair_code
from dualarm.service import ros2

DOMAIN = 10 + os.getpid() % 70  # DOMAIN + at most 150: all in 0..232 (each test its own)
WAIT = 30.0  # s, the longest the test waits for one answer (never reached when it works)


@pytest.fixture(scope="module", autouse=True)
def loopback_dds():
    old = os.environ.get("CYCLONEDDS_URI")
    os.environ["CYCLONEDDS_URI"] = ros2.LOOPBACK_URI
    yield
    if old is None:
        os.environ.pop("CYCLONEDDS_URI", None)
    else:
        os.environ["CYCLONEDDS_URI"] = old


class Player:
    """The test's side: two JointState writers and readers of the bridge's five topics."""

    def __init__(self, domain: int, ns: str = "/dualarm") -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        R = ros2.ros_types()
        self.R = R
        q = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
                Policy.DataRepresentation(use_cdrv0_representation=True))
        self.dp = DomainParticipant(domain)
        self.w = {s: DataWriter(self.dp, Topic(self.dp, f"rt/{s}/joint_states", R.JointState),
                                qos=q) for s in ("left", "right")}
        types = {"status": R.DiagnosticArray, "state": R.String,
                 "clearance": R.Float64MultiArray, "left/stiffness": R.Float64,
                 "right/stiffness": R.Float64}
        self.r = {k: DataReader(self.dp, Topic(self.dp, f"rt{ns}/{k}", t), qos=q)
                  for k, t in types.items()}
        self.types = types
        self.got: dict[str, list] = {k: [] for k in types}

    def wait_matched(self) -> None:
        end = time.monotonic() + WAIT
        while time.monotonic() < end:
            if all(w.get_matched_subscriptions() for w in self.w.values()) and \
                    all(r.get_matched_publications() for r in self.r.values()):
                return
            time.sleep(0.01)
        raise AssertionError("the bridge was not discovered on loopback")

    def send(self, side: str, names, q, stamp_ns: int, source_ns: int | None = None) -> None:
        """One JointState with header stamp ``stamp_ns``; ``source_ns``: its DDS source
        timestamp (default: the writer's clock now)."""
        R = self.R
        sec, nsec = divmod(stamp_ns, 10**9)
        self.w[side].write(R.JointState(
            header=R.Header(stamp=R.Time(sec=sec, nanosec=nsec), frame_id=""),
            name=list(names), position=[float(v) for v in q], velocity=[], effort=[]),
            timestamp=source_ns)

    def poll(self) -> None:
        for k, r in self.r.items():
            self.got[k] += [s for s in r.take(N=1000) if isinstance(s, self.types[k])]

    def wait_status(self, pred):
        end = time.monotonic() + WAIT
        while time.monotonic() < end:
            self.poll()
            for s in self.got["status"]:
                v = values(s)
                if pred(v):
                    return s, v
            time.sleep(0.002)
        raise AssertionError("no answer from the bridge")


def values(status_array) -> dict:
    st = status_array.status[0]
    return {kv.key: kv.value for kv in st.values} | {"_level": st.level,
                                                     "_message": st.message}


def _run_bridge(bridge):
    th = threading.Thread(target=bridge.run, daemon=True)
    th.start()
    return th


DH = [f"joint_{k}" for k in range(1, 8)]


def _poses(system, rng, n_det=3, n_safe=3):
    """Pose pairs inside the limits: n_det with dc < df and n_safe with dc >= df."""
    lo = np.maximum(system.left.lower, -2.0)
    hi = np.minimum(system.left.upper, 2.0)
    det, safe = [], []
    while len(det) < n_det or len(safe) < n_safe:
        ql = rng.uniform(lo, hi)
        qr = rng.uniform(lo, hi)
        res = system.min_distance(ql, qr)
        (det if float(res.clearance) < system.threshold else safe).append((ql, qr))
    return det[:n_det] + safe[:n_safe]


def test_bridge_answers_equal_min_distance():
    system = DualArmSystem.paper()
    rng = np.random.default_rng(11)
    poses = _poses(system, rng)
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=DOMAIN, timeout=5.0, idle=30.0)
    player = Player(DOMAIN)
    th = _run_bridge(bridge)
    try:
        player.wait_matched()
        perm = rng.permutation(7)
        stamp = 1_700_000_000_000_000_000
        # the left arm first: the answer is missing_right (never "safe" without both arms)
        player.send("left", [f"lbr_A{k + 1}" for k in perm], poses[0][0][perm], stamp)
        _, v = player.wait_status(lambda v: v["stamp_left"] == str(stamp))
        assert v["state"] == "fault" and v["fault"] == "missing_right" and v["_level"] == 2
        assert float(v["stiffness_left"]) == 3000.0
        for k, (ql, qr) in enumerate(poses):
            sl, sr = stamp + 10 * k + 1, stamp + 10 * k + 2
            player.send("left", [f"lbr_A{j + 1}" for j in perm], ql[perm], sl)
            player.send("right", [f"right/joint_{j + 1}" for j in perm[::-1]],
                        qr[perm[::-1]], sr)
            s, v = player.wait_status(lambda v, sl=sl, sr=sr: v["stamp_left"] == str(sl)
                                      and v["stamp_right"] == str(sr))
            ref = system.min_distance(ql, qr)
            assert v["trigger"] == "right" and v["fault"] == ""
            assert float(v["d"]) == pytest.approx(float(ref.distance), abs=1e-12)
            assert float(v["dc"]) == pytest.approx(float(ref.clearance), abs=1e-12)
            assert v["pair"] == pair_code(*(int(i) for i in ref.pair))
            want = "detected" if float(ref.clearance) < system.threshold else "safe"
            assert v["state"] == want and v["_level"] == (1 if want == "detected" else 0)
            k_want = 3000.0 if want == "detected" else 100.0
            assert float(v["stiffness_left"]) == float(v["stiffness_right"]) == k_want
            assert ros2._stamp_ns(s.header) == sr  # the answer is stamped with its data
        # the other four topics carry the same ticks in the same order
        end = time.monotonic() + WAIT
        while time.monotonic() < end:
            player.poll()
            if min(len(x) for x in player.got.values()) >= len(player.got["status"]):
                break
            time.sleep(0.005)
        n = len(player.got["status"])
        assert n >= 1 + len(poses)
        for i, s in enumerate(player.got["status"]):
            v = values(s)
            assert player.got["state"][i].data == v["state"]
            c = player.got["clearance"][i]
            assert c.layout.dim[0].label == ros2.CLEARANCE_LABEL and len(c.data) == 13
            assert list(c.data[7:]) == [0.0] * 6  # the paper policy has no repulsion
            for key in ("repulsion_left", "repulsion_right"):
                assert [float(x) for x in v[key].split(",")] == [0.0] * 3
            for x, key in zip(c.data[:3], ("d", "dc", "df"), strict=True):
                assert (math.isnan(x) and v[key] == "nan") or x == float(v[key])
            assert pair_code(int(c.data[3]), int(c.data[4])) == v["pair"]
            assert c.data[5] == player.got["left/stiffness"][i].data == float(
                v["stiffness_left"])
            assert c.data[6] == player.got["right/stiffness"][i].data == float(
                v["stiffness_right"])
        # a message with names that do not map is rejected, not judged
        player.send("left", list("abcdefg"), np.zeros(7), stamp + 999)
        end = time.monotonic() + WAIT
        while bridge.summary()["rejected"]["left"] < 1 and time.monotonic() < end:
            time.sleep(0.005)
        assert bridge.summary()["rejected"] == {"left": 1, "right": 0}
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert s["accepted"] == {"left": 1 + len(poses), "right": len(poses)}
    assert s["write_errors"] == 0


def test_one_topic_for_both_arms_is_read_for_each_by_its_joint_names():
    """One JointState with both arms' joints and a gripper (one controller manager for
    both arms): each message is read for both arms by their explicit names and makes one
    tick that judges both; without names for both arms the topic is refused."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    system = DualArmSystem.paper()
    rng = np.random.default_rng(12)
    poses = _poses(system, rng, n_det=2, n_safe=2)
    names = {"left": [f"left_joint_{k}" for k in range(1, 8)],
             "right": [f"right_joint_{k}" for k in range(1, 8)]}
    with pytest.raises(ValueError, match="need `joint_names` for both arms"):
        ros2.Ros2Bridge(system, "paper", domain_id=DOMAIN + 130, left_topic="/joint_states",
                        right_topic="/joint_states", joint_names={"left": names["left"]})
    with pytest.raises(ValueError, match="naming different joints"):
        ros2.Ros2Bridge(system, "paper", domain_id=DOMAIN + 130, left_topic="/joint_states",
                        right_topic="/joint_states",
                        joint_names={"left": names["left"], "right": names["left"]})
    dom = DOMAIN + 130  # a domain no other test uses
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, timeout=5.0, idle=30.0,
                             left_topic="/joint_states", right_topic="/joint_states",
                             joint_names=names, namespace="/one")
    player = Player(dom, ns="/one")
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
              Policy.DataRepresentation(use_cdrv0_representation=True))
    player.w["left"] = DataWriter(player.dp, Topic(player.dp, "rt/joint_states",
                                                   player.R.JointState), qos=qos)
    end = time.monotonic() + WAIT
    th = _run_bridge(bridge)
    try:
        while not (player.w["left"].get_matched_subscriptions()
                   and all(r.get_matched_publications() for r in player.r.values())):
            assert time.monotonic() < end
            time.sleep(0.01)
        order = [*names["right"][::-1], "gripper_joint", *names["left"]]
        for k, (ql, qr) in enumerate(poses):
            stamp = 1_700_000_000_000_000_000 + k
            player.send("left", order, [*qr[::-1], 0.02, *ql], stamp)
            _, v = player.wait_status(lambda v, st=stamp: v["stamp_left"] == str(st))
            ref = system.min_distance(ql, qr)
            assert v["stamp_right"] == str(stamp) and v["fault"] == ""
            assert float(v["dc"]) == pytest.approx(float(ref.clearance), abs=1e-12)
            want = "detected" if float(ref.clearance) < system.threshold else "safe"
            assert v["state"] == want
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert s["accepted"] == {"left": len(poses), "right": len(poses)}
    assert s["ticks"] == len(poses)   # one tick per message, judging both arms


def test_refused_joint_states_give_faults_not_silence():
    """Both arms publish names that map onto neither arm: nothing is judged, and the bridge
    answers with faults (missing_left, stiff) for as long as they come, never silence."""
    system = DualArmSystem.paper()
    dom = DOMAIN + 145  # a domain no other test uses
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, idle=0.3, namespace="/ref")
    player = Player(dom, ns="/ref")
    th = _run_bridge(bridge)
    names = [f"gripper_{c}" for c in "abcdefg"]
    try:
        player.wait_matched()
        end = time.monotonic() + WAIT
        n = 0
        while len(player.got["status"]) < 5 and time.monotonic() < end:
            for side in ("left", "right"):
                player.send(side, names, np.zeros(7), 1 + n)
            n += 1
            time.sleep(0.01)
            player.poll()
        got = [values(x) for x in player.got["status"]]
        assert len(got) >= 5
        assert all(v["state"] == "fault" and v["fault"] == "missing_left" for v in got)
        assert all(float(v["stiffness_left"]) == 3000.0 for v in got)
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert s["accepted"] == {"left": 0, "right": 0} and s["rejected"]["left"] >= 1
    assert s["states"]["safe"] == 0 and s["ticks"] >= 5


def test_silent_arm_is_stale_and_watchdog_answers():
    system = DualArmSystem.paper()
    dom = DOMAIN + 70
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, timeout=0.05, idle=30.0,
                             namespace="/mon")
    player = Player(dom, ns="/mon")
    th = _run_bridge(bridge)
    try:
        player.wait_matched()
        q = np.zeros(7)
        player.send("left", DH, q, 1)
        player.send("right", DH, q, 2)
        player.wait_status(lambda v: v["stamp_right"] == "2")
        time.sleep(0.3)  # the right arm is silent for 0.3 s > timeout 0.05 s
        player.send("left", DH, q, 3)
        _, v = player.wait_status(lambda v: v["stamp_left"] == "3" and v["trigger"] == "left")
        assert v["state"] == "fault" and v["fault"] == "stale_right"
        assert float(v["stiffness_right"]) == 3000.0 and v["_message"] == "fault: stale_right"
        _, v = player.wait_status(lambda v: v["trigger"] == "watchdog")
        assert v["state"] == "fault" and v["fault"].startswith("stale_")
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()


def test_two_writers_on_one_arm_topic_are_not_judged_until_one_leaves():
    """A second publisher on the left arm's topic (a bag being played, a GUI publisher):
    the bridge cannot tell which is the arm, so neither is judged and the arm goes stale;
    the first writer stays unjudged after the second has left (either could have been the
    arm), and a new writer (the arm's driver restarted) is judged."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    system = DualArmSystem.paper()
    dom = DOMAIN + 150  # a domain no other test uses
    told = []
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, timeout=0.05, idle=30.0,
                             namespace="/two", notify=told.append)
    player = Player(dom, ns="/two")
    th = _run_bridge(bridge)
    q = np.zeros(7)
    try:
        player.wait_matched()
        player.send("left", DH, q, 1)
        player.send("right", DH, q, 2)
        _, v = player.wait_status(lambda v: v["stamp_right"] == "2")
        assert v["fault"] == "" and v["stamp_left"] == "1"
        qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
                  Policy.DataRepresentation(use_cdrv0_representation=True))
        other = DataWriter(player.dp, Topic(player.dp, "rt/left/joint_states",
                                            player.R.JointState), qos=qos)
        end = time.monotonic() + WAIT
        while len(bridge._readers["left"].get_matched_publications()) < 2:
            assert time.monotonic() < end
            time.sleep(0.01)
        sec_w = player.w["left"]
        player.w["left"] = other
        player.send("left", DH, q, 3)     # the second writer: not judged
        player.w["left"] = sec_w
        player.send("left", DH, q, 4)     # the first writer: not judged either now
        time.sleep(0.1)                   # > timeout: the left arm is stale
        player.send("right", DH, q, 5)
        _, v = player.wait_status(lambda v: v["stamp_right"] == "5")
        assert v["state"] == "fault" and v["fault"] == "stale_left"
        assert v["stamp_left"] == "1" and float(v["stiffness_left"]) == 3000.0
        assert any(m.startswith("left: joint states from 2 writers on /left/joint_states")
                   for m in told)
        other.__del__()                   # the second writer leaves the graph
        while len(bridge._readers["left"].get_matched_publications()) > 1:
            assert time.monotonic() < end
            time.sleep(0.01)
        # the first writer took part in the conflict: had the arm been the other one, it
        # would pass for the arm now; it stays unjudged while it is in the graph
        player.send("left", DH, q, 6)
        time.sleep(0.1)
        player.send("right", DH, q, 7)
        _, v = player.wait_status(lambda v: v["stamp_right"] == "7")
        assert v["fault"] == "stale_left" and v["stamp_left"] == "1"
        assert any(m.startswith("left: the writer on /left/joint_states took part in a "
                                "conflict") for m in told)
        # the arm's driver restarted: its new writer, alone, is judged
        sec_w.__del__()
        fresh = DataWriter(player.dp, Topic(player.dp, "rt/left/joint_states",
                                            player.R.JointState), qos=qos)
        while bridge._readers["left"].get_matched_publications() == [] or \
                len(bridge._readers["left"].get_matched_publications()) > 1:
            assert time.monotonic() < end
            time.sleep(0.01)
        player.w["left"] = fresh
        player.send("left", DH, q, 8)
        player.send("right", DH, q, 9)
        _, v = player.wait_status(lambda v: v["stamp_left"] == "8" and
                                  v["stamp_right"] == "9")
        assert v["fault"] == ""
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert s["writer_conflicts"] == {"left": 3, "right": 0}
    assert s["most_writers"] == {"left": 2, "right": 1}
    assert s["accepted"]["left"] == 2


def test_bridge_logs_every_tick_and_publishes_the_policy_commands(tmp_path):
    """With ``log=``, every tick is a log row (the monitor's writer and columns); the
    published df and repulsion forces are the policy's and equal the log's; a replay of the
    bridge's log gives the states the bridge published; a protective stop is level ERROR."""
    from dualarm.analysis.replay import replay
    from dualarm.logs import read_log

    system = DualArmSystem.paper()
    rng = np.random.default_rng(5)
    det = [p for p in _poses(system, rng, n_det=12, n_safe=0)
           if float(system.min_distance(*p).clearance) < 0.05][:3]
    assert det, "no close pose pair drawn"
    path = tmp_path / "ros.csv"
    dom = DOMAIN + 35
    bridge = ros2.Ros2Bridge(system, "combined", domain_id=dom, timeout=5.0, idle=30.0,
                             log=path)
    player = Player(dom)
    th = _run_bridge(bridge)
    try:
        player.wait_matched()
        stamp = 1_800_000_000_000_000_000
        for k, (ql, qr) in enumerate(det):
            player.send("left", DH, ql, stamp + 10 * k + 1)
            player.send("right", DH, qr, stamp + 10 * k + 2)
            player.wait_status(lambda v, s=stamp + 10 * k + 2: v["stamp_right"] == str(s))
        end = time.monotonic() + WAIT
        while time.monotonic() < end and len(player.got["clearance"]) < \
                len(player.got["status"]):
            player.poll()
            time.sleep(0.005)
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert s["log"]["written"] == s["log"]["queued"] == s["ticks"] and s["log"]["not_logged"] == 0
    log = read_log(path)
    assert len(log) == s["ticks"]
    assert [int(x) for x in log.extra["tick"]] == list(range(1, s["ticks"] + 1))
    assert np.all(np.diff(log.t) > 0)
    by_tick = {int(values(st)["tick"]): (values(st), c)
               for st, c in zip(player.got["status"], player.got["clearance"], strict=True)}
    seen_stop = False
    for i in range(len(log)):
        v, c = by_tick[int(log.extra["tick"][i])]
        assert v["state"] == log.state[i] and v["fault"] == log.fault[i]
        assert c.data[2] == pytest.approx(log.threshold[i], abs=1e-6)
        assert np.allclose(c.data[7:10], log.repulsion_left[i], atol=5e-5)  # 4 decimals
        assert np.allclose(c.data[10:13], log.repulsion_right[i], atol=5e-5)
        if log.state[i] == "stop":
            seen_stop = True
            assert v["_level"] == 2
    judged = log.fault == ""
    assert judged.sum() >= len(det) and log.dc[judged].min() < 0.05
    # the combined policy pushes the arms apart here: a repulsion force was published
    assert np.abs(log.repulsion_left[judged]).max() > 0.0 and seen_stop
    again = replay(log, system, policy="combined")
    assert list(again.state) == list(log.state)
    with pytest.raises(ValueError, match="never overwritten"):
        ros2.Ros2Bridge(system, "paper", domain_id=dom, log=path)


def test_bridge_of_a_per_link_system_names_the_closest_links(tmp_path):
    """A per-link system's status ends with ``link_pair`` (its closest links, as the log's
    column), its clearance with their indices (15 values); the key-segment status and
    clearance above are unchanged."""
    from dualarm.geometry.presets import preset
    from dualarm.logs import LINK_PAIR, link_pair_code, read_log

    system = preset("iiwa7-links").system
    rng = np.random.default_rng(12)
    poses = _poses(system, rng, n_det=1, n_safe=1)
    path = tmp_path / "links.csv"
    dom = DOMAIN + 120
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, timeout=5.0, idle=30.0,
                             log=path)
    player = Player(dom)
    th = _run_bridge(bridge)
    got = []
    try:
        player.wait_matched()
        stamp = 1_900_000_000_000_000_000
        for k, (ql, qr) in enumerate(poses):
            player.send("left", DH, ql, stamp + 10 * k + 1)
            player.send("right", DH, qr, stamp + 10 * k + 2)
            _, v = player.wait_status(lambda v, s=stamp + 10 * k + 2:
                                      v["stamp_right"] == str(s))
            got.append((v, system.min_distance(ql, qr)))
        end = time.monotonic() + WAIT
        while time.monotonic() < end and len(player.got["clearance"]) < \
                len(player.got["status"]):
            player.poll()
            time.sleep(0.005)
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    for v, ref in got:
        i, j = (int(x) for x in ref.elements)
        assert v["link_pair"] == link_pair_code(system.element_names, i, j) != ""
        assert v["pair"] == pair_code(*(int(x) for x in ref.pair))
        assert float(v["dc"]) == pytest.approx(float(ref.clearance), abs=1e-12)
    keys = [kv.key for kv in player.got["status"][-1].status[0].values]
    assert keys[-1] == "link_pair" and keys[:-1][-2:] == ["period_left", "period_right"]
    by_tick = {values(st)["tick"]: c for st, c in zip(player.got["status"],
                                                      player.got["clearance"], strict=True)}
    for v, ref in got:
        c = by_tick[v["tick"]]
        assert c.layout.dim[0].label == ros2.CLEARANCE_LINKS_LABEL and len(c.data) == 15
        assert c.layout.dim[0].label.startswith(ros2.CLEARANCE_LABEL + ",")
        assert list(c.data[13:]) == [float(x) for x in ref.elements]
    log = read_log(path)
    assert LINK_PAIR in log.present
    row = {x: k for k, x in enumerate(log.extra["tick"])}
    for v, _ in got:
        assert log.link_pair[row[v["tick"]]] == v["link_pair"]


def test_wire_layout_equals_ros2_cdr():
    """Each IDL struct serializes (XCDR1) to the bytes rosbags writes for the ROS 2 type."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    R = ros2.ros_types()
    hdr = R.Header(stamp=R.Time(sec=1_700_000_000, nanosec=123_456_789), frame_id="base")
    rhdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=1_700_000_000, nanosec=123_456_789), frame_id="base")
    q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7]
    cases = [
        (R.JointState(header=hdr, name=[f"joint_{k}" for k in range(1, 8)], position=q,
                      velocity=[1.0], effort=[]),
         T["sensor_msgs/msg/JointState"](header=rhdr, name=[f"joint_{k}" for k in
                                                            range(1, 8)],
                                         position=np.array(q), velocity=np.array([1.0]),
                                         effort=np.zeros(0)), "sensor_msgs/msg/JointState"),
        (R.String(data="detected"), T["std_msgs/msg/String"](data="detected"),
         "std_msgs/msg/String"),
        (R.Float64(data=3000.0), T["std_msgs/msg/Float64"](data=3000.0),
         "std_msgs/msg/Float64"),
        (R.Float64MultiArray(layout=R.MultiArrayLayout(dim=[R.MultiArrayDimension(
            label="d,dc", size=2, stride=2)], data_offset=0), data=[0.5, -0.25]),
         T["std_msgs/msg/Float64MultiArray"](layout=T["std_msgs/msg/MultiArrayLayout"](
             dim=[T["std_msgs/msg/MultiArrayDimension"](label="d,dc", size=2, stride=2)],
             data_offset=0), data=np.array([0.5, -0.25])), "std_msgs/msg/Float64MultiArray"),
        (R.DiagnosticArray(header=hdr, status=[R.DiagnosticStatus(
            level=2, name="dualarm/monitor", message="fault: stale_left", hardware_id="",
            values=[R.KeyValue(key="dc", value="0.1")])]),
         T["diagnostic_msgs/msg/DiagnosticArray"](header=rhdr, status=[
             T["diagnostic_msgs/msg/DiagnosticStatus"](
                 level=2, name="dualarm/monitor", message="fault: stale_left",
                 hardware_id="", values=[T["diagnostic_msgs/msg/KeyValue"](key="dc",
                                                                          value="0.1")])]),
         "diagnostic_msgs/msg/DiagnosticArray"),
    ]
    for ours, theirs, name in cases:
        a = ours.serialize(use_version_2=False)
        b = bytes(ts.serialize_cdr(theirs, name))
        assert a == b, name
    # the fast DiagnosticArray encoder against rosbags and cyclonedds' generic serializer,
    # for odd string lengths (padding), several statuses and an empty one
    rng = np.random.default_rng(5)
    for _ in range(20):
        def word():
            return "".join(rng.choice(list("abcdé_/.9"), size=int(rng.integers(0, 9))))
        st = [(int(rng.integers(0, 4)), word(), word(), word(),
               [(word(), word()) for _ in range(int(rng.integers(0, 4)))])
              for _ in range(int(rng.integers(0, 3)))]
        ours = R.DiagnosticArray(header=R.Header(stamp=R.Time(sec=-5, nanosec=7),
                                                 frame_id=word()),
                                 status=[R.DiagnosticStatus(level=lv, name=n, message=m,
                                                            hardware_id=h, values=[
                                                                R.KeyValue(key=k, value=v)
                                                                for k, v in kvs])
                                         for lv, n, m, h, kvs in st])
        theirs = T["diagnostic_msgs/msg/DiagnosticArray"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=-5, nanosec=7), frame_id=ours.header.frame_id),
            status=[T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=lv, name=n, message=m, hardware_id=h,
                values=[T["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in kvs])
                for lv, n, m, h, kvs in st])
        fast = ours.serialize(use_version_2=False)
        assert fast == bytes(ts.serialize_cdr(theirs, "diagnostic_msgs/msg/DiagnosticArray"))
        generic = R.DiagnosticArray.__mro__[1].serialize(ours, use_version_2=False)
        assert fast == generic
        assert R.DiagnosticArray.deserialize(fast) == ours


def test_topic_names():
    assert ros2.dds_topic("/left/joint_states") == "rt/left/joint_states"
    assert ros2.dds_topic("joint_states") == "rt/joint_states"
    for bad in ("", "/", "/a//b", "/a/", "/a b", "/ä"):
        with pytest.raises(ValueError, match="ROS 2 topic name"):
            ros2.dds_topic(bad)


def test_cli_ros2_runs_and_refuses_bad_options(capsys, tmp_path):
    import json

    from dualarm.cli import main

    log = tmp_path / "bridge.csv"
    rc = main(["ros2", "--loopback", "--domain", str(DOMAIN + 140), "--duration", "0.3",
               "--namespace", "/cli", "--log", str(log)])
    out = capsys.readouterr()
    assert rc == 1 and "no joint state was received" in out.err  # nothing was judged
    assert "dualarm ros2: system preset iiwa7-covered (sha256 " in out.err  # what it judges with
    s = json.loads(out.out.strip().splitlines()[-1])
    head = log.read_text().splitlines()
    assert s["log"]["written"] == 0 and head[1].startswith("t,") and len(head) == 2
    assert head[0].startswith("# dualarm.system {")  # the system it would have judged with
    rc = main(["ros2", "--loopback", "--duration", "0.1", "--log", str(log)])
    err = capsys.readouterr().err
    assert rc == 2 and "never overwritten" in err and "Traceback" not in err
    assert s["ticks"] == 0 and s["states"] == {"detected": 0, "fault": 0, "safe": 0,
                                               "stop": 0}
    assert s["topics"]["status"] == "rt/cli/status"
    for bad, msg in ((["--domain", "300"], "0..232"), (["--left-topic", "/a b"], "topic name"),
                     (["--left-topic", "/x", "--right-topic", "/x"],
                      "--left-joints, --right-joints"),
                     (["--left-topic", "/x", "--right-topic", "/dualarm/status"],
                      "the published topics must differ"),
                     (["--left-joints", "a,b"], "--left-joints needs 7 names")):
        rc = main(["ros2", "--loopback", "--duration", "0.1", *bad])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err
    # the discovery and the watchdog are printed at start; --timeout fixes the watchdog
    rc = main(["ros2", "--localhost", "--domain", str(DOMAIN + 140), "--duration", "0.1",
               "--timeout", "0.02", "--node-name", "bridge_b", "--distro", "jazzy"])
    out = capsys.readouterr()
    s = json.loads(out.out.strip().splitlines()[-1])
    # exit status 1: no joint state was received, nothing was judged
    assert rc == 1 and "discovery localhost" in out.err and "fixed 20 ms" in out.err
    assert "node /bridge_b on ros_discovery_info (16-octet GIDs)" in out.err
    assert s["watchdog"]["mode"] == "fixed" and s["watchdog"]["timeout_s"] == {
        "left": 0.02, "right": 0.02}
    assert s["discovery"] == {"range": "localhost", "static_peers": [],
                              "source": "--localhost"}
    assert s["node"] == {"name": "bridge_b", "namespace": "/", "gid_octets": 16}
    for bad, msg in ((["--distro", "noetic"], "ROS 2 distribution"),
                     (["--node-name", "9x"], "node name")):
        rc = main(["ros2", "--localhost", "--duration", "0.1", *bad])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err


def test_cli_ros2_takes_discovery_from_the_ros_environment(capsys, monkeypatch):
    import json

    from dualarm.cli import main

    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    rc = main(["ros2", "--domain", str(DOMAIN + 5), "--duration", "0.1"])
    out = capsys.readouterr()
    s = json.loads(out.out.strip().splitlines()[-1])
    assert rc == 1 and s["discovery"]["source"] == "ROS_LOCALHOST_ONLY=1"
    assert "watchdog: 4 x the median of the last 64 intervals" in out.err
    assert s["watchdog"]["mode"] == "period"
    monkeypatch.delenv("ROS_LOCALHOST_ONLY")
    for var, val, msg in (("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF", "discover no other"),
                          ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN", "must be SUBNET"),
                          ("ROS_STATIC_PEERS", "a b;c", "not a host name"),
                          ("ROS_DISTRO", "noetic", "ROS 2 distribution")):
        monkeypatch.setenv(var, val)
        rc = main(["ros2", "--duration", "0.1"])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err
        monkeypatch.delenv(var)


# ---------------------------------------------------------------- discovery, socket-free
def test_discovery_follows_rcl_reading_of_the_environment():
    D = ros2.Discovery.from_env
    assert D({}) == ros2.Discovery("subnet", (), "default")
    assert D({}, localhost=True) == ros2.Discovery("localhost", (), "--localhost")
    assert D({"ROS_LOCALHOST_ONLY": "1"}).range == "localhost"
    assert D({"ROS_LOCALHOST_ONLY": "0"}).range == "subnet"
    # ROS_LOCALHOST_ONLY=1 prevails and drops the static peers (rcl, Jazzy)
    d = D({"ROS_LOCALHOST_ONLY": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
           "ROS_STATIC_PEERS": "10.0.0.2"})
    assert (d.range, d.static_peers) == ("localhost", ())
    d = D({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_STATIC_PEERS": "10.0.0.2; robot-b.local;"})
    assert d == ros2.Discovery("localhost", ("10.0.0.2", "robot-b.local"),
                               "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST")
    assert D({"ROS_STATIC_PEERS": "10.0.0.2"}) == ros2.Discovery("subnet", ("10.0.0.2",),
                                                               "ROS_STATIC_PEERS")
    d = D({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "ROS_STATIC_PEERS": "10.0.0.2"})
    assert (d.range, d.static_peers, d.config()) == ("system_default", (), "")
    assert D({"ROS_AUTOMATIC_DISCOVERY_RANGE": "subnet"}).range == "subnet"
    with pytest.raises(ValueError, match="OFF: the bridge would discover no other"):
        D({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"})
    with pytest.raises(ValueError, match="must be SUBNET, LOCALHOST or SYSTEM_DEFAULT"):
        D({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LAN"})
    with pytest.raises(ValueError, match="ROS_STATIC_PEERS: '<x>' is not a host name"):
        D({"ROS_STATIC_PEERS": "<x>"})
    with pytest.raises(ValueError, match="discovery range"):
        ros2.Discovery("off")


def test_discovery_configuration_is_the_documented_cyclone_xml():
    import xml.etree.ElementTree as ET

    assert ros2.Discovery("subnet").config() == ""
    x = ET.fromstring(ros2.Discovery("localhost").config())
    assert [n.attrib for n in x.findall("Domain/General/Interfaces/NetworkInterface")] == [
        {"address": "127.0.0.1", "multicast": "true"}]
    x = ET.fromstring(ros2.Discovery("localhost", ("10.0.0.2",)).config())
    dom = x.find("Domain")
    assert [n.attrib for n in dom.findall("General/Interfaces/NetworkInterface")] == [
        {"address": "127.0.0.1", "multicast": "true"},
        {"autodetermine": "true", "multicast": "false"}]  # to reach the peer, no multicast
    assert dom.findtext("General/AllowMulticast") == "spdp"
    assert dom.findtext("Discovery/ParticipantIndex") == "auto"
    assert dom.findtext("Discovery/MaxAutoParticipantIndex") == "32"
    assert dom.findtext("Discovery/SPDPInterval") == "100ms"
    assert [p.get("address") for p in dom.findall("Discovery/Peers/Peer")] == [
        "127.0.0.1", "10.0.0.2"]
    x = ET.fromstring(ros2.Discovery("subnet", ("10.0.0.2",)).config())
    assert x.find("Domain/General") is None
    assert [p.get("address") for p in x.findall("Domain/Discovery/Peers/Peer")] == [
        "10.0.0.2"]
    assert ros2.LOOPBACK_URI == ros2.LOCALHOST_URI == ros2.Discovery("localhost").config()


def test_gid_size_by_distribution():
    assert ros2.gid_size(None) == ros2.gid_size("") == ros2.gid_size("humble") == 24
    assert ros2.gid_size("Jazzy") == ros2.gid_size("iron") == 16
    with pytest.raises(ValueError, match="ROS 2 distribution"):
        ros2.gid_size("noetic")


@pytest.mark.parametrize(("store", "octets"), [("ROS2_HUMBLE", 24), ("ROS2_JAZZY", 16)])
def test_ros_discovery_info_layout_equals_ros2_cdr(store, octets):
    """ParticipantEntitiesInfo serializes to the bytes rosbags writes for that distribution's
    rmw_dds_common definitions (Gid char[24] in Humble, char[16] from Iron)."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(getattr(Stores, store))
    T = ts.types
    Gid, Node, Info = ros2.ros_types().PARTICIPANT_ENTITIES_INFO[octets]
    rng = np.random.default_rng(octets)
    g = [bytes(rng.integers(0, 256, 16, dtype=np.uint8)).ljust(octets, b"\0")
         for _ in range(4)]
    ours = Info(gid=Gid(data=list(g[0])), node_entities_info_seq=[Node(
        node_namespace="/", node_name="dualarm_monitor", reader_gid_seq=[Gid(data=list(g[1]))],
        writer_gid_seq=[Gid(data=list(g[2])), Gid(data=list(g[3]))])])
    TG = T["rmw_dds_common/msg/Gid"]
    theirs = T["rmw_dds_common/msg/ParticipantEntitiesInfo"](
        gid=TG(data=np.frombuffer(g[0], dtype=np.uint8)), node_entities_info_seq=[
            T["rmw_dds_common/msg/NodeEntitiesInfo"](
                node_namespace="/", node_name="dualarm_monitor",
                reader_gid_seq=[TG(data=np.frombuffer(g[1], dtype=np.uint8))],
                writer_gid_seq=[TG(data=np.frombuffer(x, dtype=np.uint8)) for x in g[2:]])])
    assert ours.serialize(use_version_2=False) == bytes(
        ts.serialize_cdr(theirs, "rmw_dds_common/msg/ParticipantEntitiesInfo"))


# ---------------------------------------------------------------- watchdog and graph, DDS
def test_bridge_timeout_follows_the_senders_period():
    """The player stamps its messages 10 ms apart (DDS source timestamps, written at once):
    the bridge's timeout for that arm becomes 4 x 10 ms, published in the status; until
    the eighth interval it is the 5 ms floor."""
    system = DualArmSystem.paper()
    dom = DOMAIN + 15
    told = []
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, idle=30.0, notify=told.append)
    player = Player(dom)
    th = _run_bridge(bridge)
    try:
        player.wait_matched()
        t0 = 1_700_000_000_000_000_000
        q = np.zeros(7)
        for side, k0 in (("left", 1), ("right", 1000)):
            player.send(side, DH, q, k0, source_ns=t0)
        _, v = player.wait_status(lambda v: v["stamp_right"] == "1000")
        assert float(v["timeout_left"]) == 0.005 and v["period_left"] == ""
        for k in range(1, 30):
            player.send("left", DH, q, 1 + k, source_ns=t0 + k * 10_000_000)
            player.send("right", DH, q, 1000 + k, source_ns=t0 + k * 2_000_000)
        _, v = player.wait_status(lambda v: v["stamp_left"] == "30" and
                                  v["stamp_right"] == "1029")
        assert float(v["timeout_left"]) == pytest.approx(0.040)
        assert float(v["period_left"]) == pytest.approx(0.010)
        assert float(v["timeout_right"]) == pytest.approx(0.008)  # 4 x 2 ms
        assert float(v["period_right"]) == pytest.approx(0.002)
        # the right stream slows to 20 Hz: its timeout stops at the 0.1 s ceiling, said
        t1 = t0 + 29 * 2_000_000
        for k in range(1, 41):
            player.send("right", DH, q, 2000 + k, source_ns=t1 + k * 50_000_000)
        _, v = player.wait_status(lambda v: v["stamp_right"] == "2040")
        assert float(v["period_right"]) == pytest.approx(0.050)
        assert float(v["timeout_right"]) == pytest.approx(0.1)
    finally:
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    wd = bridge.summary()["watchdog"]
    assert wd["mode"] == "period" and wd["timeout_s"]["left"] == pytest.approx(0.040)
    assert any(m.startswith("left: period 10 ms") and "stale after 40 ms" in m for m in told)
    assert any(m.startswith("right: period 50 ms") and "stale after 100 ms (the ceiling" in m
               for m in told)


def test_bridge_announces_its_node_on_ros_discovery_info():
    """A reader of ros_discovery_info (as the ROS 2 graph cache reads it: reliable, transient
    local) gets one sample: the bridge participant's GID, node /dualarm_monitor, and as its
    readers and writers the GIDs of the endpoints DDS discovery reports for the bridge."""
    from cyclonedds.builtin import (
        BuiltinDataReader,
        BuiltinTopicDcpsPublication,
        BuiltinTopicDcpsSubscription,
    )
    from cyclonedds.core import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    system = DualArmSystem.paper()
    dom = DOMAIN + 25
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, distro="humble")
    player = Player(dom)
    try:
        _, _, Info = ros2.ros_types().PARTICIPANT_ENTITIES_INFO[24]
        rd = DataReader(player.dp, Topic(player.dp, "ros_discovery_info", Info), qos=Qos(
            Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10),
            Policy.Durability.TransientLocal,
            Policy.DataRepresentation(use_cdrv0_representation=True)))
        pubs = BuiltinDataReader(player.dp, BuiltinTopicDcpsPublication)
        subs = BuiltinDataReader(player.dp, BuiltinTopicDcpsSubscription)
        got, ends = [], {}

        def named():
            n = got[0].node_entities_info_seq[0]
            return [bytes(g.data)[:16] for g in (*n.reader_gid_seq, *n.writer_gid_seq)]

        end = time.monotonic() + WAIT
        while time.monotonic() < end and not (got and all(k in ends for k in named())):
            got += [s for s in rd.take(N=10) if isinstance(s, Info)]
            for r in (pubs, subs):
                for s in r.take(N=100):
                    ends[bytes(s.key.bytes)] = (s.topic_name, s.participant_key)
            time.sleep(0.01)
    finally:
        bridge.close()
    assert len(got) == 1
    info = got[0]
    ppant = bridge.participant_guid
    assert len(ppant) == 16 and bytes(info.gid.data) == ppant + b"\0" * 8
    (node,) = info.node_entities_info_seq
    assert (node.node_namespace, node.node_name) == ("/", "dualarm_monitor")
    assert len(node.reader_gid_seq) == 2 and len(node.writer_gid_seq) == 5
    topics = {}
    for g in [*node.reader_gid_seq, *node.writer_gid_seq]:
        raw = bytes(g.data)
        assert raw[16:] == b"\0" * 8
        topic, pp = ends[raw[:16]]  # an endpoint DDS discovery reports ...
        assert bytes(pp.bytes) == ppant  # ... of the bridge's participant
        topics[topic] = raw
    assert sorted(topics) == sorted(bridge.topics.values())


# ---------------------------------------------------------------- against Fast DDS
FASTDDS_SRC = Path(__file__).resolve().parent / "fastdds" / "ros2_arms.cpp"
FASTDDS_HEADER = Path("/usr/include/fastdds/dds/domain/DomainParticipant.hpp")


@pytest.fixture(scope="module")
def fastdds_node(tmp_path_factory):
    """The ROS 2-like Fast DDS node (tests/service/fastdds/ros2_arms.cpp), compiled."""
    if not FASTDDS_HEADER.exists() or shutil.which("g++") is None:
        pytest.skip("Fast DDS headers absent: apt-get install libfastrtps-dev libfastcdr-dev "
                    "g++ (.ci/run installs them)")
    exe = tmp_path_factory.mktemp("fastdds") / "ros2_arms"
    subprocess.run(["g++", "-std=c++17", "-O2", str(FASTDDS_SRC), "-o", str(exe),
                    "-lfastrtps", "-lfastcdr", "-lpthread"], check=True, timeout=900)
    return exe


def _node_events(text: str) -> list[dict]:
    return [json.loads(x) for x in text.splitlines() if x.startswith("{")]


@pytest.mark.parametrize(("setup", "order"), [("humble", "bridge first"),
                                              ("humble", "node first"),
                                              ("jazzy", "bridge first"),
                                              ("jazzy", "node first")])
def test_fastdds_localhost_node_and_bridge_find_each_other(fastdds_node, setup, order):
    """A Fast DDS node set up as ROS_LOCALHOST_ONLY=1 on Humble (multicast discovery on
    127.0.0.1, no initial peer) or ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on Jazzy
    (unicast to 127.0.0.1 only) and the bridge in localhost mode, started in either order:
    the bridge judges both arms' data, the node reads the bridge's status and its
    ros_discovery_info, whose GIDs are the bridge's participant and the readers the node's
    writers matched. Counts only; the waits are generous."""
    system = DualArmSystem.paper()
    dom = DOMAIN + {"humble": 45, "jazzy": 55}[setup] + (order == "node first") * 50
    cmd = [str(fastdds_node), "--domain", str(dom), "--localhost", setup, "--rate", "100",
           "--seconds", "120", "--qos", "system", "--listen", "/dualarm", "--info",
           "--linger", "0", "--left-prefix", "lbr", "--right-prefix", "right"]
    node = bridge = th = None
    try:
        if order == "node first":
            node = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
            time.sleep(1.0)  # the node is up and publishing before the bridge exists
        bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, idle=30.0,
                                 discovery=ros2.Discovery("localhost"))
        th = _run_bridge(bridge)
        if node is None:
            node = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        end = time.monotonic() + 3 * WAIT
        while time.monotonic() < end:
            acc = bridge.summary()["accepted"]
            if min(acc.values()) >= 50:
                break
            time.sleep(0.05)
        time.sleep(0.5)  # answers on their way to the node
    finally:
        if node is not None:
            node.send_signal(signal.SIGTERM)
            out, _ = node.communicate(timeout=WAIT)
        if bridge is not None:
            bridge.stop()
            th.join(WAIT)
            bridge.close()
    s = bridge.summary()
    assert min(s["accepted"].values()) >= 50 and s["rejected"] == {"left": 0, "right": 0}
    ev = _node_events(out)
    summ = [e for e in ev if e["event"] == "summary"][-1]
    assert summ["status"]["count"] > 0 and summ["status"]["states"].get("safe", 0) > 0
    info = [e for e in ev if e["event"] == "discovery_info"]
    assert info, "the node read no ros_discovery_info"
    gid = bridge.participant_guid.hex() + "00" * 8
    (mine,) = [e for e in info if e["gid"] == gid]
    (node_info,) = mine["nodes"]
    assert (node_info["namespace"], node_info["name"]) == ("/", "dualarm_monitor")
    matched = {e["remote"] + "00" * 8 for e in ev
               if e["event"] == "matched" and e["kind"] == "writer" and e["count"] > 0}
    assert len(matched) == 2 and matched <= set(node_info["readers"])
    status_writer = {e["remote"] + "00" * 8 for e in ev
                     if e["event"] == "matched" and e["kind"] == "reader" and
                     e["topic"] == "rt/dualarm/status" and e["count"] > 0}
    assert len(status_writer) == 1 and status_writer <= set(node_info["writers"])


def test_fastdds_100_hz_system_defaults_stream_gets_its_own_timeout(fastdds_node):
    """lbr_fri_ros2_stack's default: joint_state_broadcaster at 100 Hz with
    SystemDefaultsQoS (reliable, transient local, keep last 1) and names <robot>_A1..A7.
    With default options the bridge measures a period near 10 ms for each arm and watches
    it with a timeout near 40 ms (generous bounds: the sender's timer jitters under load)."""
    system = DualArmSystem.paper()
    dom = DOMAIN + 65
    bridge = ros2.Ros2Bridge(system, "paper", domain_id=dom, idle=30.0,
                             discovery=ros2.Discovery("localhost"))
    th = _run_bridge(bridge)
    node = subprocess.Popen([str(fastdds_node), "--domain", str(dom), "--localhost", "humble",
                             "--rate", "100", "--seconds", "120", "--qos", "system",
                             "--linger", "0", "--left-prefix", "lbr", "--right-prefix",
                             "lbr_b"], stdout=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 3 * WAIT
        while time.monotonic() < end and min(bridge.summary()["accepted"].values()) < 200:
            time.sleep(0.05)
    finally:
        node.send_signal(signal.SIGTERM)
        node.communicate(timeout=WAIT)
        bridge.stop()
        th.join(WAIT)
        bridge.close()
    s = bridge.summary()
    assert min(s["accepted"].values()) >= 200
    for side in ("left", "right"):
        assert 0.005 <= s["watchdog"]["period_s"][side] <= 0.020
        assert s["watchdog"]["timeout_s"][side] == pytest.approx(
            4 * s["watchdog"]["period_s"][side])


def test_a_run_that_judged_nothing_exits_1_naming_why():
    from dualarm.cli.ros2 import nothing_judged

    def summary(left, right, fault, ticks):
        return {"accepted": {"left": left, "right": right}, "ticks": ticks,
                "states": {"safe": ticks - fault, "detected": 0, "fault": fault, "stop": 0}}

    assert "no joint state was received on /l or /r" in nothing_judged(
        summary(0, 0, 0, 0), "/l", "/r")
    why = nothing_judged(summary(600, 0, 605, 605), "/l", "/r")
    assert why.startswith("no joint state was received on /r (the right arm): every tick")
    assert nothing_judged(summary(600, 600, 1200, 1200), "/l", "/r") == (
        "every tick was a fault: nothing was judged")
    assert nothing_judged(summary(600, 600, 3, 1200), "/l", "/r") == ""
    # joint states that came but were rejected, or came from two writers, are named so
    s = {**summary(0, 0, 0, 0), "rejected": {"left": 500, "right": 500}}
    why = nothing_judged(s, "/l", "/r")
    assert why.startswith("500 joint states on /l were rejected") and "--left-joints" in why
    assert "500 joint states on /r were rejected" in why and "--right-joints" in why
    s = {**summary(0, 600, 605, 605), "writer_conflicts": {"left": 40, "right": 0}}
    assert nothing_judged(s, "/l", "/r").startswith(
        "40 joint states on /l came from more than one writer")


def test_the_watchdog_comes_from_the_flags_then_the_config_then_the_streams(tmp_path):
    from dualarm.cli import build_parser
    from dualarm.cli._common import load_system_arg
    from dualarm.cli.ros2 import watchdog_of

    cfg_file = tmp_path / "lab.toml"
    cfg_file.write_text("[service]\ntimeout = 0.03\nidle = 5\n", encoding="utf-8")
    parser = build_parser()

    def watchdog(*argv):
        args = parser.parse_args(["ros2", *argv])
        return watchdog_of(args, load_system_arg(args.config, preset=None))

    assert watchdog() == (None, 1.0)  # each arm's timeout follows its stream
    assert watchdog("--config", str(cfg_file)) == (0.03, 5.0)
    assert watchdog("--config", str(cfg_file), "--timeout", "0.01", "--idle", "2") == (
        0.01, 2.0)
    only_hold = tmp_path / "hold.toml"
    only_hold.write_text("[service]\nfault_hold = 0.5\n", encoding="utf-8")
    assert watchdog("--config", str(only_hold)) == (None, 1.0)
