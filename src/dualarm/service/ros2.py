"""A live ROS 2 bridge without a ROS installation: DDS through the ``cyclonedds`` package.

``dualarm ros2`` subscribes to the two arms' ``sensor_msgs/msg/JointState`` topics and
publishes the monitor's answer on ROS 2 topics, speaking ROS 2's own wire format: DDS topic
``rt/<ros topic>``, type names ``<pkg>::msg::dds_::<Type>_``, CDR (XCDR1, as
rmw_cyclonedds), the ROS 2 ``std_msgs/Header`` and ``builtin_interfaces/Time`` layout. The
byte layout of every type is checked against rosbags' CDR serializer (tests/service/test_ros2.py).

Published (``NS`` = ``--namespace``, default ``/dualarm``), one sample on each per tick:

``NS/status``  diagnostic_msgs/msg/DiagnosticArray
    header.stamp = the header stamp of the JointState that made the tick (the bridge's
    clock for a watchdog tick); one DiagnosticStatus ``name = "dualarm/monitor"``, level
    OK (safe), WARN (detected) or ERROR (fault or stop), message = the state
    (``"fault: <reason>"``), values: t, d, dc, df, pair, state, fault, stiffness_left,
    stiffness_right, trigger, tick, stamp_left, stamp_right (integer ns of the JointStates
    used, "" if none), repulsion_left, repulsion_right ("x,y,z", N, O_base).
``NS/state``  std_msgs/msg/String: ``safe`` | ``detected`` | ``fault`` | ``stop``.
``NS/clearance``  std_msgs/msg/Float64MultiArray, 13 values in this order (the layout's
    one dimension is labelled with these names, :data:`CLEARANCE_LABEL`): d, dc, df (m; df
    is the policy's threshold of this tick, e.g. the speed-aware one), pair_left,
    pair_right (segment index 0..3: AB, BC, CD, DE; -1 unknown), stiffness_left,
    stiffness_right (N/m), repulsion_left_x/y/z, repulsion_right_x/y/z (N, O_base; zero
    for policies without repulsion). NaN where unknown.
``NS/left/stiffness``, ``NS/right/stiffness``  std_msgs/msg/Float64: the commanded
    Cartesian stiffness per axis of that arm, N/m.

The decisions are those of the UDP monitor: one :class:`dualarm.service.engine.Engine`
(watchdog, monitor step, whole-microsecond tick times, counts), fed by this shell instead
of a socket; with ``log=`` every tick is logged through the monitor's log writer
(:class:`dualarm.service.server.LogSink`: same columns, never overwrites, never blocks,
lost rows counted). In the log, ``seq_*`` is the bridge's count of accepted messages of that
arm, ``epoch_*`` is 0 and ``t_sent_*`` the JointState's header stamp (s).

Ticks and faults follow the UDP server (dualarm.service.server): each wake-up of the bridge
that takes accepted JointStates of an arm makes one tick with the latest accepted state of
both arms (samples of that arm taken in the same wake-up are older: counted as
``superseded``, not judged; one per wake-up unless the bridge fell behind); an arm never heard gives
``missing_<arm>``, an arm whose last accepted message was taken more than ``timeout`` ago
gives ``stale_<arm>`` (bridge clock, never the senders' stamps); with no tick for
``timeout`` while an arm was heard in the last ``idle`` seconds, a watchdog tick is
published. A JointState whose names do not map onto the arm's joints (the rules of
dualarm.analysis.bags) or whose positions are fewer than its names is not accepted (counted as
rejected), so that arm goes stale: never judged safe.

QoS: subscriptions best effort, keep last 100 (they match reliable and best-effort
publishers, e.g. the ROS 2 default and the sensor-data profile); publications reliable,
keep last 10, volatile (the ROS 2 default profile, readable by either kind of subscriber).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from dualarm._optional import require
from dualarm.analysis.bags import arm_joint_names, map_joint_names

__all__ = ["LOOPBACK_URI", "Ros2Bridge", "dds_topic", "ros_types"]

#: CYCLONEDDS_URI for loopback only (``--loopback``, the tests): no traffic leaves the host.
LOOPBACK_URI = (
    "<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='lo'/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>50"
    "</MaxAutoParticipantIndex><Peers><Peer address='127.0.0.1'/></Peers></Discovery>"
    "</Domain></CycloneDDS>")
#: DiagnosticStatus level of each state: OK, WARN, ERROR (a fault, or a protective stop: the
#: arms are held and the session needs the therapist).
STATUS_LEVEL = {"safe": 0, "detected": 1, "fault": 2, "stop": 2}
CLEARANCE_LABEL = ("d,dc,df,pair_left,pair_right,stiffness_left,stiffness_right,"
                   "repulsion_left_x,repulsion_left_y,repulsion_left_z,"
                   "repulsion_right_x,repulsion_right_y,repulsion_right_z")


def dds_topic(ros_name: str) -> str:
    """ROS 2 topic name -> DDS topic name: ``"/left/joint_states"`` -> ``"rt/left/joint_states"``.

    Relative names are taken from the root namespace (``"a/b"`` = ``"/a/b"``). Raises
    ValueError for an empty name, a trailing or double slash or a character outside
    ``[A-Za-z0-9_/]``.
    """
    name = str(ros_name)
    full = name if name.startswith("/") else "/" + name
    if (full == "/" or full.endswith("/") or "//" in full
            or any(not (c.isascii() and (c.isalnum() or c in "_/")) for c in full)):
        raise ValueError(f"Expected a ROS 2 topic name like '/left/joint_states', got "
                         f"{ros_name!r}")
    return "rt" + full


def ros_types():
    """The ROS 2 message types as cyclonedds IDL structs (:mod:`dualarm.service._ros2_types`,
    imported on first use): Time, Header, JointState, String, Float64, MultiArrayDimension,
    MultiArrayLayout, Float64MultiArray, KeyValue, DiagnosticStatus, DiagnosticArray."""
    require("cyclonedds.idl", extra="ros", what="the ROS 2 bridge", package="cyclonedds")
    from dualarm.service import _ros2_types

    return _ros2_types


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _time(ns: int):
    R = ros_types()
    sec, nsec = divmod(int(ns), 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        sec, nsec = 0, 0
    return R.Time(sec=sec, nanosec=nsec)


def _fmt(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "nan"


@dataclass
class _ArmState:
    stamp_ns: int = -1
    heard: bool = False
    accepted: int = 0
    rejected: int = 0
    superseded: int = 0
    maps: dict = field(default_factory=dict)


class Ros2Bridge:
    """The monitor on ROS 2 topics (see the module docstring for topics, types and QoS).

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
    domain_id : int
        ROS 2 domain (``ROS_DOMAIN_ID``), 0..232.
    left_topic, right_topic : str
        The arms' JointState topics (ROS 2 names).
    namespace : str
        Prefix of the published topics.
    timeout : float, s
        An arm whose last accepted JointState is older than this is stale.
    idle : float, s
        Watchdog ticks stop when no arm was heard for this long.
    joint_names : dict, optional
        ``{"left": [7 message names], "right": [...]}`` (see dualarm.analysis.bags).

    The DDS configuration comes from ``CYCLONEDDS_URI`` (see :data:`LOOPBACK_URI`); it must
    be set before the first bridge of the process is built.
    """

    def __init__(self, system, policy="paper", *, domain_id: int = 0,
                 left_topic: str = "/left/joint_states",
                 right_topic: str = "/right/joint_states", namespace: str = "/dualarm",
                 timeout: float = 0.005, idle: float = 1.0, joint_names: dict | None = None,
                 log=None, log_queue: int = 120_000) -> None:
        from dualarm.service.engine import Engine
        from dualarm.service.server import LogSink

        if isinstance(domain_id, bool) or not isinstance(domain_id, int) \
                or not 0 <= domain_id <= 232:
            raise ValueError(f"Expected `domain_id` in 0..232, got {domain_id!r}")
        for v, nm in ((timeout, "timeout"), (idle, "idle")):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"Expected `{nm}` to be a finite number > 0 (s), got {v!r}")
        self._t0 = time.perf_counter_ns()
        self.engine = Engine(system, policy, timeout=float(timeout), idle=float(idle),
                             t0_ns=self._t0, answers=False)
        self.monitor = self.engine.monitor
        self.system = system
        self.timeout = float(timeout)
        self.idle = float(idle)
        self.joint_names = dict(joint_names or {})
        topics = {"left": dds_topic(left_topic), "right": dds_topic(right_topic)}
        ns = namespace.rstrip("/") or ""
        out = {k: dds_topic(f"{ns}/{k}") for k in ("status", "state", "clearance",
                                                   "left/stiffness", "right/stiffness")}
        if len(set(topics.values()) | set(out.values())) != 7:
            raise ValueError("the left, right and published topics must all differ")
        self.topics = {**topics, **out}
        R = ros_types()
        from cyclonedds.core import (
            InstanceState,
            Policy,
            Qos,
            ReadCondition,
            SampleState,
            ViewState,
            WaitSet,
        )
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        rq = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100),
                 Policy.Durability.Volatile, xcdr1)
        wq = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                 Policy.History.KeepLast(10), Policy.Durability.Volatile, xcdr1)
        self._dp = DomainParticipant(domain_id)
        self.domain_id = domain_id
        self._readers = {}
        self._ws = WaitSet(self._dp)
        self._conds = {}
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        self._topics = []
        for side in ("left", "right"):
            tp = Topic(self._dp, topics[side], R.JointState)
            self._topics.append(tp)
            rd = DataReader(self._dp, tp, qos=rq)
            self._readers[side] = rd
            cond = ReadCondition(rd, mask)
            self._conds[side] = cond
            self._ws.attach(cond)
        types = {"status": R.DiagnosticArray, "state": R.String,
                 "clearance": R.Float64MultiArray, "left/stiffness": R.Float64,
                 "right/stiffness": R.Float64}
        self._writers = {}
        for k in out:
            tp = Topic(self._dp, out[k], types[k])
            self._topics.append(tp)
            self._writers[k] = DataWriter(self._dp, tp, qos=wq)
        self._R = R
        self._arms = {"left": _ArmState(), "right": _ArmState()}
        self._stop = threading.Event()
        self.write_errors = 0
        n = len(CLEARANCE_LABEL.split(","))
        self._dims = [R.MultiArrayDimension(label=CLEARANCE_LABEL, size=n, stride=n)]
        # last: a log that cannot be created must not leave DDS entities behind
        self._sink = None
        self._sink_closed = False
        if log is not None:
            try:
                self._sink = LogSink(log, system, int(log_queue), who="dualarm ros2")
            except Exception:
                self.close()
                raise

    # ------------------------------------------------------------------ input
    def _accept(self, side: str, msg):
        """The JointState of ``side`` as the engine's message, or None (rejected, counted)."""
        from dualarm.service.protocol import JointState

        a = self._arms[side]
        try:
            names = tuple(msg.name)
            idx = a.maps.get(names)
            if idx is None:
                arm = self.system.left if side == "left" else self.system.right
                idx = map_joint_names(names, arm_joint_names(arm),
                                      explicit=self.joint_names.get(side))
                if idx is None:
                    raise ValueError("joint names do not map")
                if len(a.maps) < 64:
                    a.maps[names] = idx
            pos = np.asarray(msg.position, dtype=np.float64)
            if pos.shape != (len(names),):
                raise ValueError("positions do not match names")
            stamp = _stamp_ns(msg.header)
            q = tuple(float(x) for x in pos[idx])
        except Exception:  # a bad message is rejected and counted, never judged
            a.rejected += 1
            return None
        a.stamp_ns = stamp
        a.heard = True
        a.accepted += 1
        # seq: the bridge's count of accepted messages of that arm; t: the header stamp, s
        return JointState(arm=side, seq=a.accepted, epoch=0, t=stamp / 1e9, q=q)

    # ------------------------------------------------------------------ one tick
    def _emit(self, out, now_ns: int) -> None:
        """Publish one tick of the engine, log it, count its latency."""
        trigger = out.trigger
        stamp = time.time_ns() if trigger == "watchdog" else self._arms[trigger].stamp_ns
        self._publish(out, stamp)
        lat = -1
        if trigger != "watchdog":
            lat = time.perf_counter_ns() - now_ns
            self.engine.record_latency(lat)
        if self._sink is not None:
            self._sink.put(out.row, lat)

    def _publish(self, out, stamp_ns: int) -> None:
        from dualarm.logs import pair_code

        R = self._R
        res, trigger = out.result, out.trigger
        df, fl, fr = out.threshold, out.force_left, out.force_right
        pl, pr = res.pair
        message = res.state if not res.fault else f"fault: {res.fault}"
        L, Rt = self._arms["left"], self._arms["right"]
        vals = [("t", _fmt(res.t)), ("d", _fmt(res.distance)), ("dc", _fmt(res.clearance)),
                ("df", _fmt(df)), ("pair", pair_code(pl, pr)), ("state", res.state),
                ("fault", res.fault), ("stiffness_left", _fmt(res.stiffness_left)),
                ("stiffness_right", _fmt(res.stiffness_right)), ("trigger", trigger),
                ("tick", str(out.tick)),
                ("stamp_left", str(L.stamp_ns) if L.heard else ""),
                ("stamp_right", str(Rt.stamp_ns) if Rt.heard else ""),
                ("repulsion_left", ",".join(_fmt(x) for x in fl)),
                ("repulsion_right", ",".join(_fmt(x) for x in fr))]
        status = R.DiagnosticStatus(level=STATUS_LEVEL[res.state], name="dualarm/monitor",
                                    message=message, hardware_id="",
                                    values=[R.KeyValue(key=k, value=v) for k, v in vals])
        samples = (
            ("status", R.DiagnosticArray(header=R.Header(stamp=_time(stamp_ns), frame_id=""),
                                         status=[status])),
            ("state", R.String(data=res.state)),
            ("clearance", R.Float64MultiArray(
                layout=R.MultiArrayLayout(dim=self._dims, data_offset=0),
                data=[res.distance, res.clearance, df, float(pl), float(pr),
                      res.stiffness_left, res.stiffness_right, *fl, *fr])),
            ("left/stiffness", R.Float64(data=res.stiffness_left)),
            ("right/stiffness", R.Float64(data=res.stiffness_right)),
        )
        for k, smp in samples:
            try:
                self._writers[k].write(smp)
            except Exception:  # a DDS error must not stop the monitor; counted
                self.write_errors += 1

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    def run(self, *, duration: float | None = None) -> dict:
        """Serve until :meth:`stop` (or ``duration`` s); returns :meth:`summary`."""
        end = None if duration is None else time.perf_counter_ns() + int(duration * 1e9)
        eng = self.engine
        arms = self._arms
        while not self._stop.is_set():
            now = time.perf_counter_ns()
            if end is not None and now >= end:
                break
            wait_ns = 50_000_000
            due = eng.next_timer_ns(now)
            if due is not None:
                wait_ns = max(0, min(wait_ns, due - now))
            if end is not None:
                wait_ns = max(0, min(wait_ns, end - now))
            self._ws.wait(wait_ns)
            for side in ("left", "right"):
                try:
                    samples = self._readers[side].take(N=100)
                except Exception:  # undecodable data: that arm goes stale, never judged
                    arms[side].rejected += 1
                    continue
                now = time.perf_counter_ns()
                newest, fresh = None, 0
                for smp in samples:  # in order: the newest accepted one stays
                    if isinstance(smp, self._R.JointState):
                        msg = self._accept(side, smp)
                        if msg is not None:
                            newest, fresh = msg, fresh + 1
                    # (dispose / no-writers notifications carry no data: skipped)
                if newest is not None:  # one tick per arm and wake-up: older are superseded
                    arms[side].superseded += fresh - 1
                    self._emit(eng.on_joint_state(newest, now), now)
            now = time.perf_counter_ns()
            out = eng.on_timer(now)
            if out is not None:
                self._emit(out, now)
            if self._sink is not None:
                self._sink.pump()
        return self.summary()

    def summary(self) -> dict:
        """Counts (ticks by trigger, states, faults, accepted/rejected/superseded per arm,
        write errors), the bridge's own latency, take -> last write, in us (p50, p99, max,
        mean, count; None without samples) and, with a log, its counts (as the monitor's)."""
        e = self.engine
        lat = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in e.latency.percentiles().items()}
        out = {"ticks": e.ticks, "ticks_by_trigger": dict(e.ticks_by_trigger),
               "states": dict(e.states),
               "faults": dict(sorted((k, v) for k, v in e.faults.items() if v)),
               "accepted": {k: a.accepted for k, a in self._arms.items()},
               "rejected": {k: a.rejected for k, a in self._arms.items()},
               "superseded": {k: a.superseded for k, a in self._arms.items()},
               "write_errors": self.write_errors, "latency_us": lat,
               "domain_id": self.domain_id, "topics": dict(self.topics)}
        if self._sink is not None:
            out["log"] = self._sink.counts()
        return out

    def close(self) -> None:
        """Close the log (every queued row written, flush + fsync; its counts stay in
        :meth:`summary`) and delete the DDS entities (writers, readers, waitset, topics,
        participant). Idempotent."""
        sink = getattr(self, "_sink", None)
        if sink is not None and not self._sink_closed:
            self._sink_closed = True
            sink.close()
        if self._dp is None:
            return
        ents = [*self._writers.values(), *self._conds.values(), *self._readers.values(),
                self._ws, *self._topics, self._dp]
        self._writers, self._conds, self._readers, self._topics = {}, {}, {}, []
        self._ws = self._dp = None
        for e in ents:  # children first; an entity deletes once (cyclonedds tracks it)
            e.__del__()

    def __enter__(self) -> Ros2Bridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()




