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
    used, "" if none), repulsion_left, repulsion_right ("x,y,z", N, O_base), timeout_left,
    timeout_right (s, the watchdog timeout of each arm at this tick), period_left,
    period_right (s, the measured period of each arm's stream, "" while unknown); for a
    per-link system one more, last: link_pair (the closest pair in its links, e.g.
    ``lbr_link_5-lbr_link_6'``, "" unknown; ``pair`` stays in key segments).
``NS/state``  std_msgs/msg/String: ``safe`` | ``detected`` | ``fault`` | ``stop``.
``NS/clearance``  std_msgs/msg/Float64MultiArray, 13 values in this order (the layout's
    one dimension is labelled with these names, :data:`CLEARANCE_LABEL`): d, dc, df (m; df
    is the policy's threshold of this tick, e.g. the speed-aware one), pair_left,
    pair_right (segment index 0..3: AB, BC, CD, DE; -1 unknown), stiffness_left,
    stiffness_right (N/m), repulsion_left_x/y/z, repulsion_right_x/y/z (N, O_base; zero
    for policies without repulsion). NaN where unknown. A per-link system appends two,
    link_left, link_right (the closest links: indices into ``system.element_names``, -1
    unknown; 15 values, labelled :data:`CLEARANCE_LINKS_LABEL`).
``NS/left/stiffness``, ``NS/right/stiffness``  std_msgs/msg/Float64: the commanded
    Cartesian stiffness per axis of that arm, N/m.

The decisions are those of the UDP monitor: one :class:`dualarm.service.engine.Engine`
(watchdog, monitor step, whole-microsecond tick times, counts), fed by this shell instead
of a socket; with ``log=`` every tick is logged through the monitor's log writer
(:class:`dualarm.service.server.LogSink`: same columns, never overwrites, never blocks,
lost rows counted). In the log, ``seq_*`` is the bridge's count of accepted messages of that
arm, ``epoch_*`` is 0 and ``t_sent_*`` the JointState's header stamp (s).

Both arms may share one topic (one controller manager publishing all joints in one
JointState) when ``joint_names`` names each arm's joints, different ones: each message is
read for both arms and makes one tick.

Ticks and faults follow the UDP server (dualarm.service.server): each wake-up of the bridge
that takes accepted JointStates of an arm makes one tick with the latest accepted state of
both arms (samples of that arm taken in the same wake-up are older: counted as
``superseded``, not judged; one per wake-up unless the bridge fell behind); an arm never heard gives
``missing_<arm>``, an arm whose last accepted message was taken more than its timeout ago
gives ``stale_<arm>`` (bridge clock, never the senders' stamps); with no tick for the
shorter of the two timeouts while an arm was heard in the last ``idle`` seconds, a watchdog
tick is published. Each arm's timeout is ``timeout`` when given, else derived from the
measured period of that arm's stream (:mod:`dualarm.service.adaptive`: 4 x the median of
its last 64 intervals, within 5 ms .. 100 ms, 5 ms until 8 intervals are measured), so a
100 Hz ``joint_state_broadcaster`` and a 1 kHz controller are both watched at a few of
their own periods. A JointState whose names do not map onto the arm's joints (the rules of
dualarm.analysis.bags) or whose positions are fewer than its names is not accepted (counted as
rejected), so that arm goes stale: never judged safe; while refused messages come the
watchdog goes on publishing faults (:meth:`Engine.note_unusable`), never silence. Nor are
joint states while more than
one writer on an arm's topic has published ones that map and is still in the DDS graph (a
bag being played beside the arm, a joint_state_publisher): the bridge cannot tell which is
the arm, so the arm goes stale (counted as ``writer_conflicts``, told once a second); and
since it never learns which one was the arm, no writer of that conflict is judged again
while it is in the graph (a node that runs on without publishing stays in it; a hung or
crashed one until its lease ends, Cyclone's default 10 s). A writer is active while it
published in the last :data:`WRITER_WINDOW` (1 s); a new writer (the arm's driver
restarted) is judged when no other writer is active and no writer of the conflict
publishes.

QoS: subscriptions best effort, keep last 100 (they match reliable and best-effort
publishers, e.g. the ROS 2 default and the sensor-data profile); publications reliable,
keep last 10, volatile (the ROS 2 default profile, readable by either kind of subscriber).

Discovery (:class:`Discovery`): the ROS 2 environment (``ROS_LOCALHOST_ONLY``,
``ROS_AUTOMATIC_DISCOVERY_RANGE``, ``ROS_STATIC_PEERS``) as rcl reads it, turned into a
Cyclone DDS configuration put before ``CYCLONEDDS_URI`` as rmw_cyclonedds does. The ROS 2
graph: the bridge publishes rmw_dds_common/ParticipantEntitiesInfo on ``ros_discovery_info``
(reliable, transient local, keep last 1: the participant's GID and one node,
``/dualarm_monitor``, owning the two readers and five writers), which is what
``ros2 node list`` reads.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from dualarm._optional import require
from dualarm.analysis.bags import arm_joint_names, map_joint_names
from dualarm.service.adaptive import StreamTimeout, TimeoutRule

__all__ = ["DISCOVERY_RANGES", "GID_SIZES", "LOCALHOST_URI", "LOOPBACK_URI", "NODE_NAME",
           "WRITER_WINDOW", "Discovery", "Ros2Bridge", "dds_topic", "gid_size", "ros_types"]

#: ROS 2's automatic discovery ranges (``ROS_AUTOMATIC_DISCOVERY_RANGE``, lower case).
DISCOVERY_RANGES = ("subnet", "localhost", "system_default", "off")
#: Octets of rmw_dds_common/Gid by ROS 2 distribution (24 up to Humble, 16 from Iron on).
GID_SIZES = {"foxy": 24, "galactic": 24, "humble": 24, "iron": 16, "jazzy": 16,
             "kilted": 16, "rolling": 16}
#: The ROS 2 node name the bridge announces on ``ros_discovery_info`` (``ros2 node list``).
NODE_NAME = "dualarm_monitor"
_U64 = (1 << 64) - 1  # a DDS instance handle
#: A writer that published an arm's joint states in this many seconds is active: two active
#: writers on one arm's topic are a conflict (see Ros2Bridge).
WRITER_WINDOW = 1.0
_WRITER_WINDOW_NS = int(WRITER_WINDOW * 1e9)
_MAX_AUTO_INDEX = 32  # participants probed per host by unicast (as rmw_cyclonedds)
# SPDP period on localhost (Cyclone's default 30 s, directed answers every 1 s): a node
# that misses the bridge's first announcement, e.g. one that starts just after it, hears
# the next one within 100 ms instead of 1 s; 34 datagrams per period on the loopback
# while the unanswered peer ports are probed (30 s), then one multicast.
_SPDP_INTERVAL = "100ms"
#: DiagnosticStatus level of each state: OK, WARN, ERROR (a fault, or a protective stop: the
#: arms are held and the session needs the therapist).
STATUS_LEVEL = {"safe": 0, "detected": 1, "fault": 2, "stop": 2}
CLEARANCE_LABEL = ("d,dc,df,pair_left,pair_right,stiffness_left,stiffness_right,"
                   "repulsion_left_x,repulsion_left_y,repulsion_left_z,"
                   "repulsion_right_x,repulsion_right_y,repulsion_right_z")
#: The label of ``NS/clearance`` for a per-link system: two more values, the closest links.
CLEARANCE_LINKS_LABEL = CLEARANCE_LABEL + ",link_left,link_right"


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


def gid_size(distro: str | None) -> int:
    """Octets of a ROS 2 GID for a distribution name (``ROS_DISTRO``): 24 up to Humble,
    16 from Iron on; None or "" -> Humble's 24. Raises ValueError for an unknown name."""
    if not distro:
        return 24
    try:
        return GID_SIZES[str(distro).strip().lower()]
    except KeyError:
        raise ValueError(f"Expected a ROS 2 distribution ({', '.join(GID_SIZES)}), got "
                         f"{distro!r}") from None


def _xml_attr(text: str, what: str) -> str:
    if not text or any(c in text for c in "<>&\"'") or any(c.isspace() for c in text):
        raise ValueError(f"{what}: {text!r} is not a host name or address")
    return text


@dataclass(frozen=True)
class Discovery:
    """Which DDS participants the bridge discovers, as ROS 2 puts it.

    Attributes
    ----------
    range : str
        ``"subnet"`` (Cyclone DDS's default: multicast on the selected interface, the ROS 2
        default), ``"localhost"`` (this host only, see :meth:`config`) or
        ``"system_default"`` (nothing added to ``CYCLONEDDS_URI``).
    static_peers : tuple of str
        Extra unicast discovery peers (``ROS_STATIC_PEERS``), host names or addresses.
    source : str
        Where the choice came from, for messages (``"--localhost"``,
        ``"ROS_LOCALHOST_ONLY=1"``, ...).
    """

    range: str = "subnet"
    static_peers: tuple[str, ...] = ()
    source: str = "default"

    def __post_init__(self) -> None:
        if self.range not in DISCOVERY_RANGES or self.range == "off":
            raise ValueError(f"Expected a discovery range in subnet, localhost, "
                             f"system_default, got {self.range!r}")
        for p in self.static_peers:
            _xml_attr(p, "static peer")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, *,
                 localhost: bool = False) -> Discovery:
        """The discovery ROS 2 (rcl, Humble and Jazzy) derives from the environment.

        ``localhost=True`` (``--localhost``) forces the localhost range. Otherwise, as rcl:
        ``ROS_LOCALHOST_ONLY=1`` gives localhost and ignores the other two variables; else
        ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (``SUBNET``, ``LOCALHOST``, ``SYSTEM_DEFAULT``;
        unset or empty: subnet); ``ROS_STATIC_PEERS`` (``;``-separated) adds peers to the
        subnet and localhost ranges. ``OFF`` (no discovery beyond the process) and unknown
        values raise ValueError naming the variable: a bridge that discovers nothing
        would only ever report missing data.
        """
        env = os.environ if env is None else env
        peers = tuple(p.strip() for p in env.get("ROS_STATIC_PEERS", "").split(";")
                      if p.strip())
        for p in peers:
            _xml_attr(p, "ROS_STATIC_PEERS")
        if localhost:
            return cls("localhost", peers, "--localhost")
        if env.get("ROS_LOCALHOST_ONLY", "") == "1":
            return cls("localhost", (), "ROS_LOCALHOST_ONLY=1")
        rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip()
        if not rng:
            return cls("subnet", peers, "ROS_STATIC_PEERS" if peers else "default")
        key = rng.lower()
        if key == "off":
            raise ValueError("ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: the bridge would discover "
                             "no other process; use LOCALHOST or SUBNET")
        if key not in DISCOVERY_RANGES:
            raise ValueError(f"ROS_AUTOMATIC_DISCOVERY_RANGE must be SUBNET, LOCALHOST or "
                             f"SYSTEM_DEFAULT, got {rng!r}")
        return cls(key, peers if key != "system_default" else (),
                   f"ROS_AUTOMATIC_DISCOVERY_RANGE={rng}")

    def config(self) -> str:
        """The Cyclone DDS configuration put before ``CYCLONEDDS_URI`` ("" for none).

        localhost: the loopback interface, with SPDP multicast forced on it (the
        discovery of Humble's ``ROS_LOCALHOST_ONLY=1`` nodes: Fast DDS multicasts on
        127.0.0.1 and has no initial peer) and unicast SPDP to 127.0.0.1 for participant
        indices 0..32 (Jazzy's ``LOCALHOST`` nodes: no multicast, initial peer
        127.0.0.1), user data by unicast, SPDP every 100 ms; the participant index is
        chosen automatically so that unicast-only nodes find the bridge. With static
        peers, also the network interface Cyclone DDS selects, without multicast, to reach
        them. subnet: Cyclone's default, plus the static peers if any. system_default:
        nothing.
        """
        peers = "".join(f'<Peer address="{p}"/>' for p in self.static_peers)
        if self.range == "localhost":
            # static peers on other hosts need a network interface too: the one Cyclone
            # DDS selects, without multicast (nothing is multicast beyond this host)
            other = ('<NetworkInterface autodetermine="true" multicast="false"/>'
                     if self.static_peers else "")
            return ('<CycloneDDS><Domain Id="any"><General><Interfaces>'
                    f'<NetworkInterface address="127.0.0.1" multicast="true"/>{other}'
                    '</Interfaces>'
                    '<AllowMulticast>spdp</AllowMulticast></General><Discovery>'
                    f'<SPDPInterval>{_SPDP_INTERVAL}</SPDPInterval>'
                    '<ParticipantIndex>auto</ParticipantIndex>'
                    f'<MaxAutoParticipantIndex>{_MAX_AUTO_INDEX}</MaxAutoParticipantIndex>'
                    f'<Peers><Peer address="127.0.0.1"/>{peers}</Peers></Discovery>'
                    '</Domain></CycloneDDS>')
        if self.range == "subnet" and self.static_peers:
            return ('<CycloneDDS><Domain Id="any"><Discovery>'
                    '<ParticipantIndex>auto</ParticipantIndex>'
                    f'<MaxAutoParticipantIndex>{_MAX_AUTO_INDEX}</MaxAutoParticipantIndex>'
                    f'<Peers>{peers}</Peers></Discovery></Domain></CycloneDDS>')
        return ""

    def describe(self) -> str:
        """One line for a user."""
        what = {"subnet": "subnet (Cyclone DDS's interface and multicast)",
                "localhost": "localhost (127.0.0.1: SPDP multicast on the loopback and "
                             f"unicast to participant indices 0..{_MAX_AUTO_INDEX})",
                "system_default": "system default (CYCLONEDDS_URI only)"}[self.range]
        peers = f", static peers {', '.join(self.static_peers)}" if self.static_peers else ""
        return f"{what}{peers} [{self.source}]"


#: The localhost configuration as a CYCLONEDDS_URI (what ``--localhost`` adds): nothing
#: leaves the host; ROS 2 nodes set up with ROS_LOCALHOST_ONLY=1 (Humble) or
#: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (Jazzy) find it and are found in either order.
LOCALHOST_URI = Discovery("localhost").config()
#: The same (the tests' name for it).
LOOPBACK_URI = LOCALHOST_URI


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
    conflicts: int = 0       # joint states not judged: more than one writer on the topic
    most_writers: int = 0    # the most writers of joint states at once
    maps: dict = field(default_factory=dict)
    writers: dict = field(default_factory=dict)   # active writers: DDS handle -> last ns
    suspects: set = field(default_factory=set)    # writers of a conflict, still in the graph
    told_ns: int = -(10**18)                    # the last conflict line, bridge clock
    told_many: bool = False                     # ... and whether it named many writers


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
    timeout : float, s, or None
        An arm whose last accepted JointState is older than this is stale. None (the
        default): each arm's timeout follows the measured period of its stream by
        ``rule`` (:mod:`dualarm.service.adaptive`: 4 x the median interval, within
        5 ms .. 100 ms, 5 ms until the period is known).
    rule : TimeoutRule, optional
        The rule of the period-derived timeout (ignored with a fixed ``timeout``).
    idle : float, s
        Watchdog ticks stop when no arm was heard for this long.
    joint_names : dict, optional
        ``{"left": [7 message names], "right": [...]}`` (see dualarm.analysis.bags).
    discovery : Discovery, optional
        Which participants to discover; default :meth:`Discovery.from_env` (ROS 2's
        environment variables). Its configuration goes before ``CYCLONEDDS_URI``, as
        rmw_cyclonedds does.
    node_name : str
        The node name announced on ``ros_discovery_info`` (namespace ``/``).
    distro : str, optional
        ROS 2 distribution of the peers, for the GID layout of ``ros_discovery_info``
        (24 octets up to Humble, 16 from Iron); default ``$ROS_DISTRO``, else Humble.
    notify : callable, optional
        Called with one line of text when an arm's period-derived timeout becomes known or
        changes by 25 % or more (at most once a second per arm).
    fault_hold : float, s
        The monitor's fault hold (default 0; ``dualarm ros2`` uses
        :data:`dualarm.monitor.DEFAULT_FAULT_HOLD`).

    Without a ``discovery`` configuration of its own (the subnet range without static
    peers), the DDS configuration comes from ``CYCLONEDDS_URI`` alone (see
    :data:`LOCALHOST_URI`); it must then be set before the first bridge of the process is
    built.
    """

    def __init__(self, system, policy="paper", *, domain_id: int = 0,
                 left_topic: str = "/left/joint_states",
                 right_topic: str = "/right/joint_states", namespace: str = "/dualarm",
                 timeout: float | None = None, rule: TimeoutRule | None = None,
                 idle: float = 1.0, joint_names: dict | None = None, log=None,
                 log_queue: int = 120_000, discovery: Discovery | None = None,
                 node_name: str = NODE_NAME, distro: str | None = None,
                 notify: Callable[[str], None] | None = None,
                 fault_hold: float = 0.0) -> None:
        from dualarm.service.engine import Engine
        from dualarm.service.server import LogSink

        if isinstance(domain_id, bool) or not isinstance(domain_id, int) \
                or not 0 <= domain_id <= 232:
            raise ValueError(f"Expected `domain_id` in 0..232, got {domain_id!r}")
        for v, nm in ((timeout, "timeout"), (idle, "idle")):
            if v is None and nm == "timeout":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"Expected `{nm}` to be a finite number > 0 (s), got {v!r}")
        if not (isinstance(node_name, str) and node_name and node_name[0].isalpha()
                and all(c.isascii() and (c.isalnum() or c == "_") for c in node_name)):
            raise ValueError(f"Expected a ROS 2 node name like 'dualarm_monitor', got "
                             f"{node_name!r}")
        for side, names in dict(joint_names or {}).items():   # as a bag's: one per joint
            arm = system.left if side == "left" else system.right
            if side not in ("left", "right") or len(names) != arm.n_joints:
                raise ValueError(f"`joint_names[{side!r}]` needs {arm.n_joints} names (one "
                                 f"per joint of the {side} arm), got {len(names)}")
        gsize = gid_size(os.environ.get("ROS_DISTRO") if distro is None else distro)
        discovery = Discovery.from_env() if discovery is None else discovery
        self.discovery = discovery
        self.rule = rule if rule is not None else TimeoutRule()
        self._t0 = time.perf_counter_ns()
        self.engine = Engine(system, policy,
                             timeout=float(timeout) if timeout is not None else self.rule.floor,
                             idle=float(idle), t0_ns=self._t0, fault_hold=fault_hold,
                             answers=False)
        self.monitor = self.engine.monitor
        self.system = system
        self.timeout = None if timeout is None else float(timeout)
        self.idle = float(idle)
        self.joint_names = dict(joint_names or {})
        self.node_name = node_name
        self._notify = notify
        self._periods = {k: StreamTimeout(self.rule) for k in ("left", "right")}
        # (timeout, when, at the ceiling) last told, per arm
        self._told = {k: (None, -math.inf, False) for k in ("left", "right")}
        self._applied = {k: self.rule.floor for k in ("left", "right")}  # given the engine
        topics = {"left": dds_topic(left_topic), "right": dds_topic(right_topic)}
        #: The arms' JointState topics, ROS 2 names.
        self.ros_topics = {"left": left_topic, "right": right_topic}
        ns = namespace.rstrip("/") or ""
        out = {k: dds_topic(f"{ns}/{k}") for k in ("status", "state", "clearance",
                                                   "left/stiffness", "right/stiffness")}
        shared = topics["left"] == topics["right"]
        if len(set(topics.values()) | set(out.values())) != 7 - shared:
            raise ValueError("the published topics must differ from each other and from "
                             "the arms' topics")
        if shared:
            named = [tuple(self.joint_names.get(k, ())) for k in ("left", "right")]
            if not all(named) or set(named[0]) & set(named[1]):
                raise ValueError(
                    f"both arms on one topic ({left_topic}) need `joint_names` for both "
                    "arms (--left-joints, --right-joints), naming different joints: "
                    "else both arms could map onto the same joints")
        self.topics = {**topics, **out}
        R = ros_types()
        from cyclonedds.core import Policy, Qos
        from cyclonedds.util import duration

        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        rq = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100),
                 Policy.Durability.Volatile, xcdr1)
        wq = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                 Policy.History.KeepLast(10), Policy.Durability.Volatile, xcdr1)
        self._domain = None
        self._dp = None
        self._writers, self._conds, self._readers, self._topics = {}, {}, {}, []
        self._ws = None
        self._info_writer = None
        try:
            self._open(domain_id, discovery, gsize, node_name, topics, out, rq, wq, xcdr1)
        except BaseException:
            self.close()
            raise
        self._R = R
        #: the readers to take from, each with the arms its messages are read for
        self._reads = ((("left", "right"),) if shared else (("left",), ("right",)))
        self._arms = {"left": _ArmState(), "right": _ArmState()}
        self._stop = threading.Event()
        self.write_errors = 0
        self._links = system.element_names if system.model == "per-link" else None
        label = CLEARANCE_LABEL if self._links is None else CLEARANCE_LINKS_LABEL
        n = len(label.split(","))
        self._dims = [R.MultiArrayDimension(label=label, size=n, stride=n)]
        # last: a log that cannot be created must not leave DDS entities behind
        self._sink = None
        self._sink_closed = False
        if log is not None:
            try:
                self._sink = LogSink(log, system, int(log_queue), monitor=self.monitor,
                                     who="dualarm ros2")
            except Exception:
                self.close()
                raise

    def _open(self, domain_id, discovery, gsize, node_name, topics, out, rq, wq, xcdr1):
        """Create the DDS entities (domain with the discovery configuration, participant,
        readers, writers, the ros_discovery_info writer and its one sample)."""
        from cyclonedds.core import (
            InstanceState,
            Policy,
            Qos,
            ReadCondition,
            SampleState,
            ViewState,
            WaitSet,
        )
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        R = ros_types()
        frag = discovery.config()
        if frag:
            env_uri = os.environ.get("CYCLONEDDS_URI", "").strip()
            cfg = frag if env_uri in ("", frag) else frag + "," + env_uri
            try:
                self._domain = Domain(domain_id, cfg)
            except Exception as exc:
                why = ("CYCLONEDDS_URI selects a network interface too, or the domain "
                       "already exists in this process" if cfg != frag else
                       "the domain may already exist in this process")
                raise ValueError(
                    f"cannot configure DDS domain {domain_id} for {discovery.range} "
                    f"discovery ({why}): {' '.join(str(exc).split())}") from None
        self._dp = DomainParticipant(domain_id, qos=Qos(Policy.Userdata(data=b"enclave=/;")))
        self.domain_id = domain_id
        self._ws = WaitSet(self._dp)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for side in ("left", "right"):
            if side == "right" and topics["right"] == topics["left"]:
                # one topic for both arms: one reader, each message read for both
                self._readers["right"] = self._readers["left"]
                self._conds["right"] = self._conds["left"]
                continue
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
        for k in out:
            tp = Topic(self._dp, out[k], types[k])
            self._topics.append(tp)
            self._writers[k] = DataWriter(self._dp, tp, qos=wq)
        # the ROS 2 graph: one node owning the two readers and five writers
        Gid, NodeInfo, Info = R.PARTICIPANT_ENTITIES_INFO[gsize]

        def gid(entity):
            return Gid(data=list(entity.guid.bytes.ljust(gsize, b"\0")))

        self.gid_size = gsize
        #: The DDS GUID of the bridge's participant (16 octets: prefix and entity id).
        self.participant_guid = bytes(self._dp.guid.bytes)
        self.discovery_info = Info(gid=gid(self._dp), node_entities_info_seq=[NodeInfo(
            node_namespace="/", node_name=node_name,
            reader_gid_seq=[gid(r) for r in dict.fromkeys(self._readers.values())],
            writer_gid_seq=[gid(w) for w in self._writers.values()])])
        tp = Topic(self._dp, "ros_discovery_info", Info)
        self._topics.append(tp)
        self._info_writer = DataWriter(self._dp, tp, qos=Qos(
            Policy.Reliability.Reliable(duration(milliseconds=100)),
            Policy.History.KeepLast(1), Policy.Durability.TransientLocal, xcdr1))
        self._info_writer.write(self.discovery_info)

    # ------------------------------------------------------------------ input
    def _accept(self, side: str, msg, writer: int = 0, now_ns: int = 0):
        """The JointState of ``side`` as the engine's message, or None (rejected or not
        judged for a writer conflict, counted). ``writer``: the DDS publication handle of
        the sample (0 unknown); ``now_ns``: the bridge clock."""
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
        seen = a.writers
        if len(seen) == 1 and writer in seen and not a.suspects:
            seen[writer] = now_ns            # the one writer: no DDS call
        elif self._conflict(side, writer, now_ns):
            a.conflicts += 1
            return None
        a.stamp_ns = stamp
        a.heard = True
        a.accepted += 1
        # seq: the bridge's count of accepted messages of that arm; t: the header stamp, s
        return JointState(arm=side, seq=a.accepted, epoch=0, t=stamp / 1e9, q=q)

    def _conflict(self, side: str, writer: int, now_ns: int) -> bool:
        """True while the arm's joint states cannot be told from another writer's: more
        than one writer on the arm's topic has published joint states that map onto the
        arm in the last :data:`WRITER_WINDOW` s and is still matched (in the DDS graph), or
        the writer took part in such a conflict and is still in the graph (the bridge never
        learnt which of them was the arm: when the arm's node leaves, the other would pass
        for it). A writer that appears when no other one is active and no writer of a
        conflict publishes is judged."""
        a = self._arms[side]
        seen = a.writers
        seen[writer] = now_ns
        if len(seen) > 1 or a.suspects:
            try:
                # instance handles are uint64; cyclonedds returns these as int64
                matched = {h & _U64 for h in self._readers[side].get_matched_publications()}
            except Exception:  # cannot ask DDS: keep every writer seen (fail-safe)
                matched = set(seen) | a.suspects
            matched.add(writer)
            cut = now_ns - _WRITER_WINDOW_NS
            for k in [k for k, t in seen.items() if k not in matched or t < cut]:
                del seen[k]
            a.suspects &= matched
        n = len(seen)
        a.most_writers = max(a.most_writers, n)
        if n > 1:
            a.suspects.update(seen)
        elif writer not in a.suspects:
            return False
        if self._notify is not None and (now_ns - a.told_ns >= 1_000_000_000
                                         or a.told_many != (n > 1)):
            a.told_ns, a.told_many = now_ns, n > 1   # once a second, and when it changes
            topic = self.ros_topics[side]
            self._notify(
                f"{side}: joint states from {n} writers on {topic}: none is judged (the arm "
                "is stale, stiff); stop the other publishers (a bag being played, a "
                "joint_state_publisher, a simulator), then restart the arm's driver: no "
                "writer of the conflict is judged again" if n > 1 else
                f"{side}: the writer on {topic} took part in a conflict of writers and is not "
                "judged (the arm is stale, stiff): which one was the arm cannot be known; "
                "restart the arm's driver (or the bridge) once the others are gone")
        return True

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
        from dualarm.logs import link_pair_code, pair_code

        R = self._R
        res, trigger = out.result, out.trigger
        df, fl, fr = out.threshold, out.force_left, out.force_right
        pl, pr = res.pair
        message = res.state if not res.fault else f"fault: {res.fault}"
        L, Rt = self._arms["left"], self._arms["right"]
        tmo = self.engine.arm_timeouts()
        pl_, pr_ = self._periods["left"].period, self._periods["right"].period
        vals = [("t", _fmt(res.t)), ("d", _fmt(res.distance)), ("dc", _fmt(res.clearance)),
                ("df", _fmt(df)), ("pair", pair_code(pl, pr)), ("state", res.state),
                ("fault", res.fault), ("stiffness_left", _fmt(res.stiffness_left)),
                ("stiffness_right", _fmt(res.stiffness_right)), ("trigger", trigger),
                ("tick", str(out.tick)),
                ("stamp_left", str(L.stamp_ns) if L.heard else ""),
                ("stamp_right", str(Rt.stamp_ns) if Rt.heard else ""),
                ("repulsion_left", ",".join(_fmt(x) for x in fl)),
                ("repulsion_right", ",".join(_fmt(x) for x in fr)),
                ("timeout_left", _fmt(tmo["left"])), ("timeout_right", _fmt(tmo["right"])),
                ("period_left", "" if pl_ is None else _fmt(pl_)),
                ("period_right", "" if pr_ is None else _fmt(pr_))]
        values = [res.distance, res.clearance, df, float(pl), float(pr),
                  res.stiffness_left, res.stiffness_right, *fl, *fr]
        if self._links is not None:
            el, er = res.elements
            vals.append(("link_pair", link_pair_code(self._links, el, er)))
            values += [float(el), float(er)]
        status = R.DiagnosticStatus(level=STATUS_LEVEL[res.state], name="dualarm/monitor",
                                    message=message, hardware_id="",
                                    values=[R.KeyValue(key=k, value=v) for k, v in vals])
        samples = (
            ("status", R.DiagnosticArray(header=R.Header(stamp=_time(stamp_ns), frame_id=""),
                                         status=[status])),
            ("state", R.String(data=res.state)),
            ("clearance", R.Float64MultiArray(
                layout=R.MultiArrayLayout(dim=self._dims, data_offset=0), data=values)),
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
            taken = {}
            now = time.perf_counter_ns()
            unusable = []
            for sides in self._reads:
                try:
                    samples = self._readers[sides[0]].take(N=100)
                except Exception:  # undecodable data: that arm goes stale, never judged
                    for side in sides:
                        arms[side].rejected += 1
                    unusable += sides
                    continue
                for side in sides:
                    before = arms[side].rejected + arms[side].conflicts
                    got = self._take(side, samples, now)
                    if got is not None:
                        taken[side] = got
                    elif arms[side].rejected + arms[side].conflicts > before:
                        unusable.append(side)
            for side in unusable:   # faults go on for refused data, never silence
                out = eng.note_unusable(side, now)
                if out is not None:
                    self._emit(out, now)
            if taken:
                now = time.perf_counter_ns()
                for side, (_, fresh, _, unstamped) in taken.items():
                    if unstamped:
                        self._periods[side].observe(now, count=unstamped, kind="arrival")
                    if self.timeout is None:
                        self._follow_period(side, now)
                    arms[side].superseded += fresh - 1
                # both arms taken in one wake-up: one tick judges both, triggered by the
                # arm whose newest message was written last (right on a tie)
                order = list(taken)
                if len(order) == 2 and taken["left"][2] > taken["right"][2] > 0:
                    order.reverse()
                for side in order[:-1]:
                    eng.hold(taken[side][0], now)
                self._emit(eng.on_joint_state(taken[order[-1]][0], now), now)
            now = time.perf_counter_ns()
            out = eng.on_timer(now)
            if out is not None:
                self._emit(out, now)
            if self._sink is not None:
                self._sink.pump()
        return self.summary()

    def _take(self, side: str, samples, now_ns: int = 0) -> tuple | None:
        """The accepted JointStates among ``samples`` (in order) of ``side``: ``(newest
        message, count, its DDS source timestamp or 0, count without a source timestamp)``
        or None; the period estimate sees every sender-stamped one. ``now_ns``: the
        bridge clock when they were taken."""
        newest, fresh, unstamped, last_src = None, 0, 0, 0
        per = self._periods[side]
        for smp in samples:  # in order: the newest accepted one stays
            if not isinstance(smp, self._R.JointState):
                continue  # dispose / no-writers notifications carry no data
            info = getattr(smp, "sample_info", None)
            writer = getattr(info, "publication_handle", 0)
            writer = writer & _U64 if isinstance(writer, int) else 0
            msg = self._accept(side, smp, writer, now_ns)
            if msg is None:
                continue
            newest, fresh = msg, fresh + 1
            src = getattr(info, "source_timestamp", 0)
            if isinstance(src, int) and src > 0:
                per.observe(src, kind="source")
                last_src = src
            else:
                unstamped += 1
                last_src = 0
        return None if newest is None else (newest, fresh, last_src, unstamped)

    def _follow_period(self, side: str, now_ns: int) -> None:
        """Give the engine the arm's period-derived timeout; tell when it changed a lot (by
        25 %, at most once a second) or reached or left the rule's ceiling."""
        per = self._periods[side]
        if per.timeout != self._applied[side]:
            self.engine.set_arm_timeout(side, per.timeout)
            self._applied[side] = per.timeout
        told, when, was_capped = self._told[side]
        if self._notify is None or per.period is None:
            return
        capped = self.rule.factor * per.period > self.rule.ceiling
        if told is not None and capped == was_capped and (
                0.8 < per.timeout / told < 1.25 or now_ns - when < 1e9):
            return
        self._told[side] = (per.timeout, now_ns, capped)
        self._notify(f"{side}: period {per.period * 1e3:.3g} ms (median of {per.intervals}), "
                     f"stale after {per.timeout * 1e3:.3g} ms" + (
                         f" (the ceiling: {self.rule.factor:g} periods would be "
                         f"{self.rule.factor * per.period * 1e3:.3g} ms; a stream this slow "
                         "needs a fixed timeout, `--timeout S`, or gives stale faults)"
                         if capped else ""))

    def watchdog(self) -> dict:
        """The watchdog now: ``{"mode": "period" | "fixed", "rule": str, "timeout_s":
        {"left": s, "right": s}, "period_s": {"left": s or None, "right": ...}}``."""
        return {"mode": "fixed" if self.timeout is not None else "period",
                "rule": (f"fixed {self.timeout * 1e3:g} ms" if self.timeout is not None
                         else self.rule.describe()),
                "timeout_s": self.engine.arm_timeouts(),
                "period_s": {k: p.period for k, p in self._periods.items()}}

    def summary(self) -> dict:
        """Counts (ticks by trigger, states, faults, accepted/rejected/superseded per arm,
        writer_conflicts per arm and most_writers, the most writers of mapped joint states
        at once; write errors), the bridge's own latency, take -> last write, in us (p50, p99, max,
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
               "writer_conflicts": {k: a.conflicts for k, a in self._arms.items()},
               "most_writers": {k: a.most_writers for k, a in self._arms.items()},
               "write_errors": self.write_errors, "latency_us": lat,
               "domain_id": self.domain_id, "topics": dict(self.topics),
               "watchdog": self.watchdog(),
               "discovery": {"range": self.discovery.range,
                             "static_peers": list(self.discovery.static_peers),
                             "source": self.discovery.source},
               "node": {"name": self.node_name, "namespace": "/",
                        "gid_octets": self.gid_size}}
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
        if getattr(self, "_dp", None) is None and getattr(self, "_domain", None) is None:
            return
        ents = [*self._writers.values(), self._info_writer,
                *dict.fromkeys(self._conds.values()), *dict.fromkeys(self._readers.values()),
                self._ws, *self._topics, self._dp, self._domain]
        self._writers, self._conds, self._readers, self._topics = {}, {}, {}, []
        self._ws = self._dp = self._domain = self._info_writer = None
        for e in ents:  # children first; an entity deletes once (cyclonedds tracks it)
            if e is not None:
                e.__del__()

    def __enter__(self) -> Ros2Bridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()




