"""ROS 2 bags (sqlite3 and MCAP storage) of two ``sensor_msgs/msg/JointState`` topics.

Read with the ``rosbags`` library (no ROS installation; extra ``ros``). docs/guides/ros2.md
states the rules; in short:

**Input.** A bag directory (with metadata.yaml), a storage file of one (the whole bag is
read), or a lone ``.mcap`` / ``.db3`` file without metadata.yaml (read as ROS 2 reads it
since Humble). The left and right topics may be the same topic: both arms then get every
message of it (a single-arm recording judged against itself).

**Joint names** (per arm, by name, never by position). The arm's joints are
``arm.joint_names`` (DH arms: ``"joint_1" .. "joint_7"``). A message's names map onto them
by the first rule that finds every arm joint exactly once:

1. *explicit*: ``joint_names={"left": (7 names), "right": (7 names)}`` (CLI
   ``--left-joints N1,..,N7``): the message names of arm joints 1..7, in that order;
2. *exact*: the message names include every arm joint name;
3. *suffix*: for every arm joint name exactly one message name ends with
   ``<separator><arm joint name>`` (separators ``_ / . :``), e.g. ``left_joint_1``; not
   used when the message also numbers a joint 0 with the same stem (zero-based names);
4. *number*: among the names that share the text before a trailing number (a stem),
   exactly one stem has each of the numbers 1..7 (or each of 0..6, zero-based: arm joint k
   is number k - 1) exactly once, e.g. ``lbr_A1 .. lbr_A7`` or ``lbr_joint_0 ..
   lbr_joint_6``; other stems (``panda_finger_joint1``, ``panda_finger_joint2`` beside
   ``panda_joint1 .. 7``) are ignored, a stem that fits both numberings (0..7) is
   ambiguous, and two stems that fit (both arms in one message) map nothing; used only
   when the arm's joint names are numbered 1..7 in order (DH arms).

Other names in a message (a gripper, a linear axis) are ignored. A message whose names do
not map is an error (:class:`BagError` naming the topic, the message and the names).

**Messages** are read as ROS 2's own deserializer reads them (rmw_fastrtps'
``deserializeROSmessage``: the encapsulation, then the declared fields; bytes after them
are ignored): a message with trailing bytes is read and counted. A message that cannot be
read (a bad encapsulation, a field that runs past the end, fewer positions than names) is
a :class:`BadMessage`: a fault row of its arm (fault ``shape_left`` / ``shape_right``,
``bag_fault`` ``unreadable_left`` / ``unreadable_right``) at its receive time, and the
rest of the bag goes on. Under ``stamp="header"`` such a message has no time and makes no
row (it is still listed).

**Alignment** (as the UDP server, dualarm.service.server). One row per message of either
topic, in time order; two messages of the two topics at the same time make one row. Each
row holds the latest readable message of each arm in the stream up to and including the
row's own message (two messages of one arm at one time are two rows, each with its own
angles; the second is a ``time`` fault of the monitor). Faults, by
priority: ``shape_left`` / ``shape_right`` (the row's own message of that arm is
unreadable), ``missing_left`` / ``missing_right`` (no readable message of that arm yet),
``stale_left`` / ``stale_right`` (that arm's latest message is more than ``max_skew``
older than the row). A fault row has NaN angles for the faulted arm and is replayed as a
fault with that reason (the stiff stiffness); nothing is interpolated or held silently.

**Maximum skew.** Unless given, ``max_skew`` is derived from the recorded rates:
:func:`derived_max_skew` = ``MAX_SKEW_PERIODS`` (3) median message periods of the slower
stream, at least ``MAX_SKEW_FLOOR`` (5 ms, the UDP server's watchdog timeout) and at most
``MAX_SKEW_CEILING`` (0.1 s).

Times are the bag's receive timestamps (``stamp="bag"``, one clock for both topics) or the
messages' ``header.stamp`` (``stamp="header"``), in integer nanoseconds, as seconds from
the first message of either topic.
"""

from __future__ import annotations

import array
import math
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from dualarm._optional import require

if TYPE_CHECKING:
    from dualarm.distance.system import DualArmSystem
    from dualarm.logs import Log
    from dualarm.monitor import StiffnessPolicy

__all__ = ["DEFAULT_MAX_SKEW", "EXTRA_COLUMNS", "JOINT_STATE", "MAX_SKEW_CEILING",
           "MAX_SKEW_FLOOR", "MAX_SKEW_PERIODS", "BadMessage", "BagError", "BagJoints",
           "arm_joint_names", "derived_max_skew", "map_joint_names", "read_bag",
           "replay_bag"]

#: Smallest derived maximum skew (s): the UDP server's watchdog timeout (five cycles of a
#: 1 kHz controller).
MAX_SKEW_FLOOR = 0.005
#: The derived maximum skew is this many median message periods of the slower stream.
MAX_SKEW_PERIODS = 3
#: Largest derived maximum skew (s): two arms' positions further apart in time are never
#: judged together unless ``max_skew`` says so.
MAX_SKEW_CEILING = 0.1
#: The floor of the derived maximum skew (s); the name of the former fixed default.
DEFAULT_MAX_SKEW = MAX_SKEW_FLOOR
JOINT_STATE = "sensor_msgs/msg/JointState"
#: Extra log columns written by :meth:`BagJoints.to_log`.
EXTRA_COLUMNS: tuple[str, ...] = ("trigger", "age_left", "age_right", "bag_fault")
#: Bytes after a CDR payload that are alignment padding, not trailing data (as rosbags).
_CDR_PADDING = 3
_SEPARATORS = "_/.:"
_TRAILING_NUMBER = re.compile(r"^(.*\D)(\d+)$")
_SIDES = ("left", "right")


class BagError(ValueError):
    """A bag that cannot be replayed: the message is one line naming the bag and the cause."""


class BadMessage(NamedTuple):
    """A message that could not be read: a fault row of its arm (module docstring).

    side : "left" or "right"; topic : its topic; index : 0-based index of the message in
    its topic; t_ns : its receive time (ns, bag clock); reason : one line.
    """

    side: str
    topic: str
    index: int
    t_ns: int
    reason: str


def _ros_import():
    highlevel = require("rosbags.highlevel", extra="ros", what="ROS 2 bags", plural=True)
    typesys = require("rosbags.typesys", extra="ros", what="ROS 2 bags", plural=True)
    return (highlevel.AnyReader, highlevel.AnyReaderError, typesys.Stores,
            typesys.get_typestore)


# ------------------------------------------------------------------------ joint names
def _unique(cands: list[int]) -> int | None:
    return cands[0] if len(cands) == 1 else None


def _rule_names(msg: list[str], names) -> list[int] | None:
    """Rules 1 and 2: the index of each of ``names`` in ``msg`` (each exactly once)."""
    idx = [_unique([i for i, m in enumerate(msg) if m == e]) for e in names]
    return None if None in idx else idx


def _rule_suffix(msg: list[str], arm: list[str]) -> list[int] | None:
    """Rule 3: one message name per arm joint ending in ``<separator><arm name>``."""
    idx = [_unique([i for i, m in enumerate(msg)
                    if len(m) > len(a) and m.endswith(a) and m[-len(a) - 1] in _SEPARATORS])
           for a in arm]
    if None in idx or len(set(idx)) != len(arm):
        return None
    stems = {mm.group(1) for i in idx if (mm := _TRAILING_NUMBER.match(msg[i])) is not None}
    zero = {mm.group(1) for m in msg
            if (mm := _TRAILING_NUMBER.match(m)) is not None and int(mm.group(2)) == 0}
    return None if stems & zero else idx  # a joint 0 of the same stem: zero-based names


def _rule_number(msg: list[str], arm: list[str]) -> list[int] | None:
    """Rule 4: names numbered 1..n (or 0..n-1) after one common stem, for arms 1..n. Each
    stem is looked at alone (``panda_joint1..7`` beside ``panda_finger_joint1..2``): the
    rule maps when exactly one stem numbers every joint exactly once, in one numbering."""
    if not all((mm := _TRAILING_NUMBER.match(a)) is not None and int(mm.group(2)) == k + 1
               for k, a in enumerate(arm)):
        return None
    stems: dict[str, dict[int, list[int]]] = {}
    for i, m in enumerate(msg):
        mm = _TRAILING_NUMBER.match(m)
        if mm is not None:
            stems.setdefault(mm.group(1), {}).setdefault(int(mm.group(2)), []).append(i)
    n = len(arm)
    found = []
    for by_k in stems.values():
        one, zero = (all(len(by_k.get(k, ())) == 1 for k in ks)
                     for ks in (range(1, n + 1), range(n)))
        if one and zero:
            return None   # 0..n: this stem fits both numberings, ambiguous
        if one or zero:
            found.append([by_k[k][0] for k in (range(1, n + 1) if one else range(n))])
    return found[0] if len(found) == 1 else None


def map_joint_names(msg_names, arm_names, *, explicit=None) -> np.ndarray | None:
    """Indices into ``msg_names`` of the arm's joints, by the rules of the module docstring.

    Parameters
    ----------
    msg_names : sequence of str
        The ``name`` field of a JointState message.
    arm_names : sequence of str, length n
        The arm's joint names (``arm.joint_names``).
    explicit : sequence of str, length n, optional
        The message names of arm joints 1..n (rule 1).

    Returns
    -------
    ndarray, shape (n,), int, or None when no rule maps every joint exactly once.
    """
    msg = [str(s) for s in msg_names]
    arm = [str(s) for s in arm_names]
    if explicit is not None:
        rules = [_rule_names(msg, [str(e) for e in explicit])]
    else:
        rules = (r(msg, arm) for r in (_rule_names, _rule_suffix, _rule_number))
    idx = next((r for r in rules if r is not None), None)
    return None if idx is None else np.array(idx, dtype=np.int64)


def arm_joint_names(arm) -> tuple[str, ...]:
    """``arm.joint_names``, or ``"joint_1" .. "joint_n"`` for an arm without them (DH)."""
    names = getattr(arm, "joint_names", None)
    if names is None:  # a DH arm of a tree without joint_names: the documented default
        names = tuple(f"joint_{k}" for k in range(1, arm.n_joints + 1))
    return tuple(names)


# ------------------------------------------------------------------------ the result
def derived_max_skew(period_left: float, period_right: float) -> float:
    """The default maximum skew (s) for streams of these median message periods (s):
    ``MAX_SKEW_PERIODS`` periods of the slower one, clipped to [``MAX_SKEW_FLOOR``,
    ``MAX_SKEW_CEILING``]; the floor when neither period is known (NaN)."""
    known = [p for p in (period_left, period_right) if math.isfinite(p)]
    if not known:
        return MAX_SKEW_FLOOR
    return float(min(MAX_SKEW_CEILING, max(MAX_SKEW_FLOOR, MAX_SKEW_PERIODS * max(known))))


@dataclass(frozen=True)
class BagJoints:
    """Two JointState topics of a bag, aligned into rows (rule: module docstring).

    Attributes
    ----------
    t : ndarray, shape (n,), s
        Row time from ``t0_ns``.
    q_left, q_right : ndarray, shape (n, 7), rad
        Latest readable message of each arm at the row, in the arm's joint order; NaN for
        the arm of a fault row (``fault``) and where the message had NaN.
    fault : ndarray, shape (n,), str
        "" or one of shape_left, shape_right, missing_left, missing_right, stale_left,
        stale_right.
    trigger : ndarray, shape (n,), str
        Which topic's message made the row: "left", "right" or "both".
    age_left, age_right : ndarray, shape (n,), s
        Age of each arm's latest readable message at the row (NaN: none yet).
    t0_ns : int
        Time of the first row (ns, bag or header clock).
    n_left, n_right : int
        Messages read per arm (readable and unreadable).
    path, left_topic, right_topic, stamp : as passed to :func:`read_bag`.
    max_skew : float, s
        The maximum skew used (given, or :func:`derived_max_skew`).
    max_skew_derived : bool
        Whether ``max_skew`` was derived from the recorded rates.
    period_left, period_right : float, s
        Median period of each arm's readable messages on the chosen clock (NaN: fewer
        than two).
    unreadable : tuple of BadMessage
        The messages that could not be read, in bag order.
    trailing_left, trailing_right : int
        Readable messages of each arm with bytes after the declared fields (ignored).
    trailing_bytes : int
        The largest number of such bytes after one message.
    """

    t: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray
    fault: np.ndarray
    trigger: np.ndarray
    age_left: np.ndarray
    age_right: np.ndarray
    t0_ns: int
    n_left: int
    n_right: int
    path: str
    left_topic: str
    right_topic: str
    stamp: str
    max_skew: float
    max_skew_derived: bool = False
    period_left: float = math.nan
    period_right: float = math.nan
    unreadable: tuple[BadMessage, ...] = ()
    trailing_left: int = 0
    trailing_right: int = 0
    trailing_bytes: int = 0

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def same_topic(self) -> bool:
        """Whether both arms were read from one topic."""
        return self.left_topic == self.right_topic

    def to_log(self) -> Log:
        """A joint log for :func:`dualarm.analysis.replay.replay`: t, q_left, q_right, and the
        extra columns trigger, age_left, age_right (s, 9 decimals), bag_fault (the fault,
        with ``unreadable_left/right`` for ``shape_left/right``)."""
        from dualarm.logs import REPLAY_COLUMNS, Log

        log = Log.empty(len(self))
        log.t = self.t.copy()
        log.q_left = self.q_left.copy()
        log.q_right = self.q_right.copy()

        def age(a):
            return np.array(["" if not math.isfinite(v) else f"{v:.9f}" for v in a],
                            dtype=object)
        log.fault = self.fault.astype(object)  # missing_*/stale_*/shape_*: kept by replay
        bag_fault = self.fault.astype(object)
        for side in _SIDES:
            bag_fault[bag_fault == f"shape_{side}"] = f"unreadable_{side}"
        log.extra = {"trigger": self.trigger.astype(object), "age_left": age(self.age_left),
                     "age_right": age(self.age_right), "bag_fault": bag_fault}
        log.present = (*REPLAY_COLUMNS, "fault", *EXTRA_COLUMNS)
        return log


# ------------------------------------------------------------------------ reading
class _Stream:
    """One arm's messages, packed (72 bytes per readable message: two int64 times and 7
    float64 angles; 16 bytes per unreadable one)."""

    def __init__(self, n_joints: int) -> None:
        self.n_joints = n_joints
        self.bag = array.array("q")
        self.header = array.array("q")
        self.q = array.array("d")
        self.bad_bag = array.array("q")
        self.count = 0  # every message of the topic, readable or not
        self.trailing = 0

    def __len__(self) -> int:
        return len(self.bag)

    def append(self, t_bag: int, t_header: int, q: np.ndarray) -> None:
        self.bag.append(t_bag)
        self.header.append(t_header)
        self.q.frombytes(np.ascontiguousarray(q, dtype=np.float64).tobytes())

    def arrays(self, stamp: str) -> _Side:
        t = np.frombuffer(self.bag if stamp == "bag" else self.header, dtype=np.int64)
        q = np.frombuffer(self.q, dtype=np.float64).reshape(-1, self.n_joints)
        bad = (np.frombuffer(self.bad_bag, dtype=np.int64) if stamp == "bag"
               else np.zeros(0, np.int64))  # an unreadable message has no header stamp
        return _Side(t.copy(), q.copy(), bad.copy())


class _Side(NamedTuple):
    """One arm's messages for :func:`_align`: readable times (n,) int64 ns and angles
    (n, 7) rad in message order, and the times (m,) int64 ns of unreadable messages."""

    t: np.ndarray
    q: np.ndarray
    t_bad: np.ndarray


class _Unreadable(Exception):
    """A message that cannot be read (one line)."""


class _Decoder:
    """JointState CDR messages read as rmw_fastrtps reads them: the 4-byte encapsulation,
    the declared fields, and nothing after them (trailing bytes are counted, not refused)."""

    def __init__(self, typestore, msgtype: str) -> None:
        self.typestore = typestore
        self.msgdef = typestore.get_msgdef(msgtype)

    def __call__(self, raw) -> tuple[object, int]:
        """(message, trailing bytes beyond alignment padding) or raise _Unreadable."""
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            head = bytes(raw[:4]).hex() or "empty"
            raise _Unreadable(f"not a CDR message (encapsulation {head})")
        d = self.msgdef
        func = d.deserialize_cdr_le if raw[1] else d.deserialize_cdr_be
        try:
            msg, pos = func(memoryview(raw)[4:], 0, d.cls, self.typestore)
        except MemoryError:
            raise
        except Exception as exc:  # struct.error, UnicodeDecodeError, ValueError, ...
            raise _Unreadable(f"{type(exc).__name__}: {_one_line(exc)}") from None
        extra = len(raw) - 4 - pos
        if extra < 0:
            raise _Unreadable(f"the fields run {-extra} bytes past the end")
        return msg, (extra if extra > _CDR_PADDING else 0)


class _Reading:
    """The state of one read: topics, arms, streams, name maps and unreadable messages."""

    def __init__(self, path: str, topics: dict[str, str], system, joint_names: dict):
        self.path = path
        self.topics = topics
        self.arms = {"left": system.left, "right": system.right}
        self.joint_names = joint_names
        self.streams = {s: _Stream(self.arms[s].n_joints) for s in _SIDES}
        self.maps: dict[tuple[str, tuple], np.ndarray] = {}
        self.bad: list[BadMessage] = []
        self.trailing_bytes = 0

    def name_map(self, side: str, names: tuple, k: int) -> np.ndarray:
        idx = self.maps.get((side, names))
        if idx is None:
            arm_names = arm_joint_names(self.arms[side])
            idx = map_joint_names(names, arm_names, explicit=self.joint_names.get(side))
            if idx is None:
                how = (f"the --{side}-joints names {list(self.joint_names[side])}"
                       if side in self.joint_names else
                       f"the {side} arm's joints {list(arm_names)}")
                raise BagError(f"{self.path}: {self.topics[side]!r} message {k}: joint "
                               f"names {list(names)} do not map onto {how} "
                               "(docs/guides/ros2.md)")
            self.maps[(side, names)] = idx
        return idx

    def take(self, sides: tuple[str, ...], ts: int, raw, decode: _Decoder) -> None:
        """One message of a topic, for each arm that reads the topic."""
        k = self.streams[sides[0]].count
        for side in sides:
            self.streams[side].count += 1
        try:
            msg, trailing = decode(raw)
            names = tuple(msg.name)
            pos = np.asarray(msg.position, dtype=np.float64)
            if pos.shape != (len(names),):
                raise _Unreadable(f"{pos.size} positions for {len(names)} names")
        except _Unreadable as exc:
            for side in sides:
                self.streams[side].bad_bag.append(int(ts))
                self.bad.append(BadMessage(side, self.topics[side], k, int(ts), str(exc)))
            return
        hs = msg.header.stamp
        t_header = int(hs.sec) * 1_000_000_000 + int(hs.nanosec)
        self.trailing_bytes = max(self.trailing_bytes, trailing)
        for side in sides:
            self.streams[side].append(int(ts), t_header, pos[self.name_map(side, names, k)])
            self.streams[side].trailing += trailing > 0


def _check_args(system, max_skew, stamp: str, joint_names) -> dict:
    """Validate read_bag's options (ValueError); the joint_names dict."""
    from dualarm.distance.system import DualArmSystem

    if not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem, got {type(system).__name__}")
    if max_skew is not None and (
            isinstance(max_skew, bool) or not isinstance(max_skew, (int, float))
            or not math.isfinite(max_skew) or max_skew < 0):
        raise ValueError(f"Expected `max_skew` to be a finite number >= 0 (s) or None, got "
                         f"{max_skew!r}")
    if stamp not in ("bag", "header"):
        raise ValueError(f"Expected `stamp` to be 'bag' or 'header', got {stamp!r}")
    joint_names = dict(joint_names or {})
    extra = sorted(set(joint_names) - set(_SIDES))
    if extra:
        raise ValueError(f"Expected `joint_names` keys 'left'/'right', got {extra}")
    for side, names in joint_names.items():
        arm = system.left if side == "left" else system.right
        if len(names) != arm.n_joints:
            raise ValueError(f"`joint_names[{side!r}]` needs {arm.n_joints} names, got "
                             f"{len(names)}")
    return joint_names


def _bag_path(path) -> Path:
    """What rosbags opens: a bag directory, or a lone storage file (BagError otherwise).
    A storage file inside a bag directory stands for its bag."""
    from dualarm.logs import BAG_SUFFIXES

    p = Path(path)
    if not p.exists():
        raise BagError(f"{path}: no such bag")
    if p.is_file() and p.suffix in BAG_SUFFIXES:
        return p.parent if (p.parent / "metadata.yaml").is_file() else p
    if not p.is_dir() or not (p / "metadata.yaml").is_file():
        raise BagError(f"{path}: not a ROS 2 bag (a directory with metadata.yaml, or a "
                       ".mcap / .db3 file)")
    return p


def _connections(reader, path, topics: dict[str, str]) -> dict[int, tuple[str, ...]]:
    """The arms that read each connection id (both, when the topics are the same)."""
    sides_of: dict[int, tuple[str, ...]] = {}
    for side, topic in topics.items():
        cs = [c for c in reader.connections if c.topic == topic]
        if not cs:
            have = sorted({c.topic for c in reader.connections})
            raise BagError(f"{path}: no topic {topic!r} ({side} arm); the bag has "
                           f"{', '.join(have) or 'no topics'}")
        bad = sorted({c.msgtype for c in cs} - {JOINT_STATE})
        if bad:
            raise BagError(f"{path}: topic {topic!r} has type {bad[0]}, expected "
                           f"{JOINT_STATE}")
        for c in cs:
            fmt = getattr(c.ext, "serialization_format", "cdr")
            if fmt != "cdr":
                raise BagError(f"{path}: topic {topic!r} is {fmt}-encoded; dualarm reads "
                               "CDR-encoded (ROS 2) JointState messages only")
            sides_of[c.id] = (*sides_of.get(c.id, ()), side)
    return sides_of


def _read_messages(p: Path, reading: _Reading) -> None:
    """Every message of the two topics into ``reading`` (BagError on an unreadable bag)."""
    AnyReader, AnyReaderError, Stores, get_typestore = _ros_import()
    path = reading.path
    try:
        with AnyReader([p], default_typestore=get_typestore(Stores.LATEST)) as reader:
            sides_of = _connections(reader, path, reading.topics)
            decode = _Decoder(reader.typestore, JOINT_STATE)
            conns = [c for c in reader.connections if c.id in sides_of]
            for conn, ts, raw in reader.messages(connections=conns):
                reading.take(sides_of[conn.id], ts, raw, decode)
    except (BagError, MemoryError):
        raise
    except AnyReaderError as exc:
        raise BagError(f"{path}: cannot read the bag: {_not_ros2(p) or _one_line(exc)}") \
            from None
    except FileNotFoundError as exc:
        raise BagError(f"{path}: cannot read the bag: {_one_line(exc)}") from None
    except Exception as exc:  # sqlite3/mcap errors of a truncated or corrupt file
        raise BagError(f"{path}: cannot read the bag (truncated or corrupt?): "
                       f"{type(exc).__name__}: {_one_line(exc)}") from None


def read_bag(path, *, left_topic: str, right_topic: str, system: DualArmSystem,
             max_skew: float | None = None, joint_names: dict | None = None,
             stamp: str = "bag") -> BagJoints:
    """Read and align the two arms' JointState topics of a ROS 2 bag.

    Parameters
    ----------
    path : str or PathLike
        The bag directory (with metadata.yaml), a storage file of it, or a lone .mcap /
        .db3 file.
    left_topic, right_topic : str
        Topic names, e.g. ``"/left/joint_states"``; the same topic for both arms gives
        both every message of it.
    system : DualArmSystem
        Its arms' ``joint_names`` give the joint order.
    max_skew : float, s, optional
        Largest age of an arm's latest message at a row before the row is a stale fault
        (default: :func:`derived_max_skew` of the recorded rates).
    joint_names : dict, optional
        ``{"left": [7 message names], "right": [...]}`` in arm joint order (either key may
        be left out: the rules apply to that arm).
    stamp : "bag" or "header"
        Row times from the bag's receive timestamps or the messages' header stamps.

    Returns
    -------
    BagJoints

    Raises
    ------
    BagError
        Missing bag or topic, a topic of another type or encoding, joint names that do not
        map, a truncated or corrupt file, a topic without a readable message.
    ImportError
        rosbags is not installed.
    """
    joint_names = _check_args(system, max_skew, stamp, joint_names)
    _ros_import()
    p = _bag_path(path)
    topics = {"left": left_topic, "right": right_topic}
    reading = _Reading(str(path), topics, system, joint_names)
    _read_messages(p, reading)
    for side in _SIDES:
        if not reading.streams[side]:
            bad = [b for b in reading.bad if b.side == side]
            why = (f"none of its {len(bad)} messages can be read (message {bad[0].index}: "
                   f"{bad[0].reason})" if bad else "has no messages")
            raise BagError(f"{path}: topic {topics[side]!r} ({side} arm): {why}")
    left = reading.streams["left"].arrays(stamp)
    right = reading.streams["right"].arrays(stamp)
    periods = (_median_period(left.t), _median_period(right.t))
    derived = max_skew is None
    skew = derived_max_skew(*periods) if derived else float(max_skew)
    rows = _align(left, right, max_skew=skew)
    return BagJoints(
        **rows, n_left=reading.streams["left"].count,
        n_right=reading.streams["right"].count, path=str(path), left_topic=left_topic,
        right_topic=right_topic, stamp=stamp, max_skew=skew, max_skew_derived=derived,
        period_left=periods[0], period_right=periods[1], unreadable=tuple(reading.bad),
        trailing_left=reading.streams["left"].trailing,
        trailing_right=reading.streams["right"].trailing,
        trailing_bytes=reading.trailing_bytes)


def _median_period(t: np.ndarray) -> float:
    """Median step (s) between the distinct message times t (n,) int64 ns, or NaN under two
    (messages recorded twice at one time are one step, not a step of 0 that would make
    every ordinary gap look stale)."""
    d = np.diff(np.unique(t))
    if d.size == 0:
        return math.nan
    return float(np.median(d)) / 1e9


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# ------------------------------------------------------------------------ MCAP profile
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _mcap_str(buf: bytes, o: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, o)
    return buf[o + 4:o + 4 + n].decode("utf-8", "replace"), o + 4 + n


def _mcap_summary(path: Path) -> tuple[str, dict[str, tuple[str, str, str]]] | None:
    """An MCAP file's profile and {topic: (message encoding, schema name, schema
    encoding)} from its header and summary section (None: not readable so)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8 + 9 + 4096)
            footer_at = f.seek(-(8 + 29), 2)
            foot = f.read(29)
            if head[:8] != _MCAP_MAGIC or head[8] != 0x01 or foot[0] != 0x02:
                return None
            profile, _ = _mcap_str(head, 17)
            start, offsets = struct.unpack_from("<QQ", foot, 9)
            if not start:
                return profile, {}
            f.seek(start)
            summary = f.read((offsets or footer_at) - start)
    except (OSError, struct.error, IndexError, ValueError):
        return None
    schemas: dict[int, tuple[str, str]] = {}
    channels: dict[str, tuple[str, str, str]] = {}
    o = 0
    try:
        while o + 9 <= len(summary):
            op, n = struct.unpack_from("<BQ", summary, o)
            body = summary[o + 9:o + 9 + n]
            if op == 0x03:  # Schema: id, name, encoding, data
                name, k = _mcap_str(body, 2)
                schemas[struct.unpack_from("<H", body, 0)[0]] = (name, _mcap_str(body, k)[0])
            elif op == 0x04:  # Channel: id, schema id, topic, message encoding, metadata
                topic, k = _mcap_str(body, 4)
                enc, _ = _mcap_str(body, k)
                sname, senc = schemas.get(struct.unpack_from("<H", body, 2)[0], ("?", "?"))
                channels[topic] = (enc, sname, senc)
            o += 9 + n
    except (struct.error, IndexError):
        pass
    return profile, channels


def _not_ros2(p: Path) -> str | None:
    """For an MCAP file whose profile is not ros2: one line naming its encodings."""
    if not p.is_file() or p.suffix != ".mcap":
        return None
    got = _mcap_summary(p)
    if got is None or got[0] == "ros2":
        return None
    profile, channels = got
    js = [f"{t!r} is {enc}-encoded ({sname}, schema {senc})"
          for t, (enc, sname, senc) in sorted(channels.items()) if sname == JOINT_STATE]
    return (f"an MCAP file of profile {profile!r}, not ROS 2 (profile 'ros2', CDR)"
            + (f": {'; '.join(js)}" if js else "")
            + "; dualarm reads CDR-encoded JointState messages only")


# ------------------------------------------------------------------------ alignment
def _events(left: _Side, right: _Side):
    """Message times of both arms in row order: (t, src 0/1, unreadable) sorted by time,
    left before right at the same time."""
    t_all = np.concatenate([left.t, left.t_bad, right.t, right.t_bad])
    src = np.concatenate([np.zeros(left.t.size + left.t_bad.size, np.int8),
                          np.ones(right.t.size + right.t_bad.size, np.int8)])
    bad = np.concatenate([np.zeros(left.t.size, bool), np.ones(left.t_bad.size, bool),
                          np.zeros(right.t.size, bool), np.ones(right.t_bad.size, bool)])
    order = np.lexsort((src, t_all))
    return t_all[order], src[order], bad[order]


def _align(left: _Side, right: _Side, *, max_skew: float) -> dict:
    """Rows at the union of message times (rule: module docstring), in integer ns: the
    row fields of :class:`BagJoints` (t, q_left, q_right, fault, trigger, ages, t0_ns)."""
    ol = np.argsort(left.t, kind="stable")
    orr = np.argsort(right.t, kind="stable")
    tl, ql, tr, qr = left.t[ol], left.q[ol], right.t[orr], right.q[orr]
    t_all, src, bad = _events(left, right)
    # one row per message; a right message right after a left one at the same time joins
    # the left's row
    dup = (src[1:] == 1) & (src[:-1] == 0) & (t_all[1:] == t_all[:-1])
    keep = np.ones(t_all.size, dtype=bool)
    keep[1:][dup] = False
    both = np.zeros(t_all.size, dtype=bool)
    both[:-1][dup] = True
    bad_l = bad & (src == 0)
    bad_r = bad & (src == 1)
    bad_r[:-1] |= dup & bad_r[1:]  # a joined right message's flag goes to the row
    # the latest readable message of each arm in the stream so far: a row judges its own
    # message, never a later one with the same time (two messages of an arm at one time
    # are two rows, each with its own angles); a joined row takes the right message too
    cl = np.cumsum((src == 0) & ~bad) - 1
    cr = np.cumsum((src == 1) & ~bad) - 1
    cr_row = np.where(both, np.concatenate([cr[1:], cr[-1:]]), cr)
    il, ir = cl[keep], cr_row[keep]
    t_row, src, both = t_all[keep], src[keep], both[keep]
    bad_l, bad_r = bad_l[keep], bad_r[keep]
    skew_ns = round(max_skew * 1e9)
    age_l = np.where(il >= 0, t_row - tl[np.maximum(il, 0)], -1)
    age_r = np.where(ir >= 0, t_row - tr[np.maximum(ir, 0)], -1)
    fault = np.full(t_row.size, "", dtype=object)
    fault[(age_r > skew_ns) & (ir >= 0)] = "stale_right"
    fault[(age_l > skew_ns) & (il >= 0)] = "stale_left"
    fault[ir < 0] = "missing_right"
    fault[il < 0] = "missing_left"
    fault[bad_r] = "shape_right"
    fault[bad_l] = "shape_left"
    q_left = np.where((il >= 0)[:, None], ql[np.maximum(il, 0)], np.nan)
    q_right = np.where((ir >= 0)[:, None], qr[np.maximum(ir, 0)], np.nan)
    q_left[np.isin(fault, ("stale_left", "missing_left", "shape_left"))] = np.nan
    q_right[np.isin(fault, ("stale_right", "missing_right", "shape_right"))] = np.nan
    t0 = int(t_row[0])
    trigger = np.where(both, "both", np.where(src == 0, "left", "right")).astype(object)
    return {"t": (t_row - t0) / 1e9, "q_left": q_left, "q_right": q_right, "fault": fault,
            "trigger": trigger, "age_left": np.where(il >= 0, age_l / 1e9, np.nan),
            "age_right": np.where(ir >= 0, age_r / 1e9, np.nan), "t0_ns": t0}


# ------------------------------------------------------------------------ replay
def replay_bag(bag: BagJoints, system: DualArmSystem,
               policy: str | StiffnessPolicy = "paper") -> Log:
    """:func:`dualarm.analysis.replay.replay` of an aligned bag, with the alignment's faults.

    A fault row of the bag has NaN angles for the faulted arm, so the monitor already
    judges it a fault (stiff, and the same policy memory as any fault); its reason is then
    set to the bag's (missing_*/stale_*/shape_*), which takes precedence as an upstream
    fault does in :meth:`dualarm.monitor.CollisionMonitor.step`.

    Returns
    -------
    Log
        As :func:`dualarm.analysis.replay.replay`, with the extra columns of
        :meth:`BagJoints.to_log`.
    """
    from dualarm.analysis.replay import replay

    if not isinstance(bag, BagJoints):
        raise ValueError(f"Expected `bag` to be a BagJoints, got {type(bag).__name__}")
    out = replay(bag.to_log(), system, policy)  # keeps the rows' missing_*/stale_*/shape_*
    up = bag.fault != ""
    if np.any(out.fault[up] != bag.fault[up]):  # cannot happen: NaN angles are a fault
        raise RuntimeError("a bag fault row was not judged the bag's fault")
    return out
