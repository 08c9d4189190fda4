"""The ROS 2 bridge on loopback: a publisher in the test plays two arms, the bridge answers.

DDS runs on the loopback interface only (CYCLONEDDS_URI = LOOPBACK_URI, no multicast, the
only peer 127.0.0.1) in a domain derived from the process id, so nothing leaves the machine
and parallel runs do not meet. The wire layout of every type is checked against rosbags'
CDR serializer (an independent implementation of ROS 2's types). No assertion depends on
timing: the test waits (up to a generous limit) for the answer that echoes its stamps.
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from dualarm import DualArmSystem
from dualarm.logs import pair_code
from dualarm.service import ros2

DOMAIN = 10 + os.getpid() % 70  # DOMAIN, +70, +140: all in 0..232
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

    def send(self, side: str, names, q, stamp_ns: int) -> None:
        R = self.R
        sec, nsec = divmod(stamp_ns, 10**9)
        self.w[side].write(R.JointState(
            header=R.Header(stamp=R.Time(sec=sec, nanosec=nsec), frame_id=""),
            name=list(names), position=[float(v) for v in q], velocity=[], effort=[]))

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
                     (["--left-topic", "/x", "--right-topic", "/x"], "must all differ")):
        rc = main(["ros2", "--loopback", "--duration", "0.1", *bad])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err
