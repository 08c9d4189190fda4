"""ROS 2 bags (sqlite3 and MCAP storage) of two ``sensor_msgs/msg/JointState`` topics.

Read with the ``rosbags`` library (no ROS installation; extra ``ros``). docs/guides/ros2.md states
the rules; in short:

**Joint names** (per arm, by name, never by position). The arm's joints are
``arm.joint_names`` (DH arms: ``"joint_1" .. "joint_7"``). A message's names map onto them
by the first rule that finds every arm joint exactly once:

1. *explicit*: ``joint_names={"left": (7 names), "right": (7 names)}`` (CLI
   ``--left-joints N1,..,N7``): the message names of arm joints 1..7, in that order;
2. *exact*: the message names include every arm joint name;
3. *suffix*: for every arm joint name exactly one message name ends with
   ``<separator><arm joint name>`` (separators ``_ / . :``), e.g. ``left_joint_1``;
4. *number*: for k = 1..7 exactly one message name ends in the number k after a non-digit,
   and all these names share the text before the number, e.g. ``lbr_A1 .. lbr_A7``; used
   only when the arm's joint names are numbered 1..7 in order (DH arms).

Other names in a message (a gripper, a linear axis) are ignored. A message whose names do
not map is an error (:class:`BagError` naming the topic, the message and the names); so is
a message with fewer positions than names.

**Alignment** (as the UDP server, dualarm.service.server). One row per message of either
topic, in time order; two messages of the two topics at the same time make one row. Each
row holds the latest message of each arm at or before the row time. Faults, checked in this
order: ``missing_left`` / ``missing_right`` (no message of that arm yet), ``stale_left`` /
``stale_right`` (that arm's latest message is more than ``max_skew`` older than the row).
A fault row has NaN angles for the faulted arm and is replayed as a fault with that reason
(the stiff stiffness); nothing is interpolated or held silently.

Times are the bag's receive timestamps (``stamp="bag"``, one clock for both topics) or the
messages' ``header.stamp`` (``stamp="header"``), in integer nanoseconds, as seconds from
the first message of either topic.
"""

from __future__ import annotations

import array
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm._optional import require

if TYPE_CHECKING:
    from dualarm.distance.system import DualArmSystem
    from dualarm.logs import Log
    from dualarm.monitor import StiffnessPolicy

__all__ = ["DEFAULT_MAX_SKEW", "EXTRA_COLUMNS", "JOINT_STATE", "BagError", "BagJoints",
           "arm_joint_names", "map_joint_names", "read_bag", "replay_bag"]

#: Largest age (s) of an arm's latest message at a row before the row is a stale fault:
#: the UDP server's watchdog timeout (five cycles of a 1 kHz controller).
DEFAULT_MAX_SKEW = 0.005
JOINT_STATE = "sensor_msgs/msg/JointState"
#: Extra log columns written by :meth:`BagJoints.to_log`.
EXTRA_COLUMNS: tuple[str, ...] = ("trigger", "age_left", "age_right", "bag_fault")
_SEPARATORS = "_/.:"
_TRAILING_NUMBER = re.compile(r"^(.*\D)(\d+)$")


class BagError(ValueError):
    """A bag that cannot be replayed: the message is one line naming the bag and the cause."""


def _ros_import():
    highlevel = require("rosbags.highlevel", extra="ros", what="ROS 2 bags", plural=True)
    typesys = require("rosbags.typesys", extra="ros", what="ROS 2 bags", plural=True)
    return (highlevel.AnyReader, highlevel.AnyReaderError, typesys.Stores,
            typesys.get_typestore)


# ------------------------------------------------------------------------ joint names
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
    n = len(arm)

    def unique(cands):
        return cands[0] if len(cands) == 1 else None

    if explicit is not None:
        idx = [unique([i for i, m in enumerate(msg) if m == e]) for e in explicit]
        return None if None in idx else np.array(idx, dtype=np.int64)
    # 2. exact
    idx = [unique([i for i, m in enumerate(msg) if m == a]) for a in arm]
    if None not in idx:
        return np.array(idx, dtype=np.int64)
    # 3. suffix after a separator
    idx = [unique([i for i, m in enumerate(msg)
                   if len(m) > len(a) and m.endswith(a) and m[-len(a) - 1] in _SEPARATORS])
           for a in arm]
    if None not in idx and len(set(idx)) == n:
        return np.array(idx, dtype=np.int64)
    # 4. trailing number 1..n with one common stem, for arms numbered 1..n
    numbered = all((mm := _TRAILING_NUMBER.match(a)) is not None and int(mm.group(2)) == k + 1
                   for k, a in enumerate(arm))
    if not numbered:
        return None
    by_k: dict[int, list[tuple[int, str]]] = {}
    for i, m in enumerate(msg):
        mm = _TRAILING_NUMBER.match(m)
        if mm is not None:
            by_k.setdefault(int(mm.group(2)), []).append((i, mm.group(1)))
    if any(len(by_k.get(k, ())) != 1 for k in range(1, n + 1)):
        return None
    if len({by_k[k][0][1] for k in range(1, n + 1)}) != 1:
        return None
    return np.array([by_k[k][0][0] for k in range(1, n + 1)], dtype=np.int64)


def arm_joint_names(arm) -> tuple[str, ...]:
    """``arm.joint_names``, or ``"joint_1" .. "joint_n"`` for an arm without them (DH)."""
    names = getattr(arm, "joint_names", None)
    if names is None:  # a DH arm of a tree without joint_names: the documented default
        names = tuple(f"joint_{k}" for k in range(1, arm.n_joints + 1))
    return tuple(names)


# ------------------------------------------------------------------------ reading
@dataclass(frozen=True)
class BagJoints:
    """Two JointState topics of a bag, aligned into rows (rule: module docstring).

    Attributes
    ----------
    t : ndarray, shape (n,), s
        Row time from ``t0_ns``.
    q_left, q_right : ndarray, shape (n, 7), rad
        Latest message of each arm at the row, in the arm's joint order; NaN for the arm
        of a fault row (``fault``) and where the message had NaN.
    fault : ndarray, shape (n,), str
        "" or one of missing_left, missing_right, stale_left, stale_right.
    trigger : ndarray, shape (n,), str
        Which topic's message made the row: "left", "right" or "both".
    age_left, age_right : ndarray, shape (n,), s
        Age of each arm's latest message at the row (NaN: none yet).
    t0_ns : int
        Time of the first message of either topic (ns, bag or header clock).
    n_left, n_right : int
        Messages read per topic.
    path, left_topic, right_topic, stamp, max_skew : as passed to :func:`read_bag`.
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

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def to_log(self) -> Log:
        """A joint log for :func:`dualarm.analysis.replay.replay`: t, q_left, q_right, and the
        extra columns trigger, age_left, age_right (s, 9 decimals), bag_fault."""
        from dualarm.logs import REPLAY_COLUMNS, Log

        log = Log.empty(len(self))
        log.t = self.t.copy()
        log.q_left = self.q_left.copy()
        log.q_right = self.q_right.copy()

        def age(a):
            return np.array(["" if not math.isfinite(v) else f"{v:.9f}" for v in a],
                            dtype=object)
        log.fault = self.fault.astype(object)  # missing_*/stale_*: kept by replay
        log.extra = {"trigger": self.trigger.astype(object), "age_left": age(self.age_left),
                     "age_right": age(self.age_right), "bag_fault": self.fault.astype(object)}
        log.present = (*REPLAY_COLUMNS, "fault", *EXTRA_COLUMNS)
        return log


class _Stream:
    """One topic's messages, packed (72 bytes per message: two int64 times, 7 float64)."""

    def __init__(self) -> None:
        self.bag = array.array("q")
        self.header = array.array("q")
        self.q = array.array("d")

    def __len__(self) -> int:
        return len(self.bag)

    def append(self, t_bag: int, t_header: int, q: np.ndarray) -> None:
        self.bag.append(t_bag)
        self.header.append(t_header)
        self.q.frombytes(np.ascontiguousarray(q, dtype=np.float64).tobytes())

    def arrays(self, stamp: str, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
        t = np.frombuffer(self.bag if stamp == "bag" else self.header, dtype=np.int64)
        return t.copy(), np.frombuffer(self.q, dtype=np.float64).reshape(-1, n_joints).copy()


def read_bag(path, *, left_topic: str, right_topic: str, system: DualArmSystem,
             max_skew: float = DEFAULT_MAX_SKEW, joint_names: dict | None = None,
             stamp: str = "bag") -> BagJoints:
    """Read and align the two arms' JointState topics of a ROS 2 bag.

    Parameters
    ----------
    path : str or PathLike
        The bag directory (with metadata.yaml), or its .db3 / .mcap file.
    left_topic, right_topic : str
        Topic names, e.g. ``"/left/joint_states"``.
    system : DualArmSystem
        Its arms' ``joint_names`` give the joint order.
    max_skew : float, s
        Largest age of an arm's latest message at a row before the row is a stale fault.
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
        Missing bag or topic, a topic of another type, joint names that do not map, a
        message with fewer positions than names, a truncated or corrupt file, no message.
    ImportError
        rosbags is not installed.
    """
    from dualarm.distance.system import DualArmSystem

    if not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem, got {type(system).__name__}")
    if (isinstance(max_skew, bool) or not isinstance(max_skew, (int, float))
            or not math.isfinite(max_skew) or max_skew < 0):
        raise ValueError(f"Expected `max_skew` to be a finite number >= 0 (s), got {max_skew!r}")
    if stamp not in ("bag", "header"):
        raise ValueError(f"Expected `stamp` to be 'bag' or 'header', got {stamp!r}")
    if left_topic == right_topic:
        raise ValueError(f"the left and right topics must differ, got {left_topic!r} twice")
    joint_names = dict(joint_names or {})
    extra = sorted(set(joint_names) - {"left", "right"})
    if extra:
        raise ValueError(f"Expected `joint_names` keys 'left'/'right', got {extra}")
    for side, names in joint_names.items():
        arm = system.left if side == "left" else system.right
        if len(names) != arm.n_joints:
            raise ValueError(f"`joint_names[{side!r}]` needs {arm.n_joints} names, got "
                             f"{len(names)}")
    AnyReader, AnyReaderError, Stores, get_typestore = _ros_import()

    p = Path(path)
    if p.is_file() and p.suffix in (".db3", ".mcap"):
        p = p.parent
    if not p.exists():
        raise BagError(f"{path}: no such bag")
    if not p.is_dir() or not (p / "metadata.yaml").is_file():
        raise BagError(f"{path}: not a ROS 2 bag (a directory with metadata.yaml)")
    topics = {"left": left_topic, "right": right_topic}
    arms = {"left": system.left, "right": system.right}
    got = {"left": _Stream(), "right": _Stream()}
    try:
        with AnyReader([p], default_typestore=get_typestore(Stores.LATEST)) as reader:
            conns = {}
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
                conns[side] = cs
            side_of = {c.id: side for side, cs in conns.items() for c in cs}
            maps: dict[tuple[str, tuple], np.ndarray] = {}
            for conn, ts, raw in reader.messages(connections=[c for cs in conns.values()
                                                              for c in cs]):
                side = side_of[conn.id]
                m = reader.deserialize(raw, conn.msgtype)
                names = tuple(m.name)
                key = (side, names)
                idx = maps.get(key)
                k = len(got[side])
                if idx is None:
                    arm_names = arm_joint_names(arms[side])
                    idx = map_joint_names(names, arm_names, explicit=joint_names.get(side))
                    if idx is None:
                        how = (f"the --{side}-joints names {list(joint_names[side])}"
                               if side in joint_names else f"the {side} arm's joints "
                               f"{list(arm_names)}")
                        raise BagError(f"{path}: {topics[side]!r} message {k}: joint names "
                                       f"{list(names)} do not map onto {how} (docs/guides/ros2.md)")
                    maps[key] = idx
                pos = np.asarray(m.position, dtype=np.float64)
                if pos.shape != (len(names),):
                    raise BagError(f"{path}: {topics[side]!r} message {k}: {pos.size} "
                                   f"positions for {len(names)} names")
                hs = m.header.stamp
                got[side].append(int(ts), int(hs.sec) * 1_000_000_000 + int(hs.nanosec),
                                 pos[idx])
    except (BagError, MemoryError):
        raise
    except AnyReaderError as exc:
        raise BagError(f"{path}: cannot read the bag: {_one_line(exc)}") from None
    except FileNotFoundError as exc:
        raise BagError(f"{path}: cannot read the bag: {_one_line(exc)}") from None
    except Exception as exc:  # sqlite3/mcap/CDR errors of a truncated or corrupt file
        raise BagError(f"{path}: cannot read the bag (truncated or corrupt?): "
                       f"{type(exc).__name__}: {_one_line(exc)}") from None
    for side in ("left", "right"):
        if not got[side]:
            raise BagError(f"{path}: topic {topics[side]!r} ({side} arm) has no messages")
    tl, ql = got["left"].arrays(stamp, system.left.n_joints)
    tr, qr = got["right"].arrays(stamp, system.right.n_joints)
    return _align(tl, ql, tr, qr, max_skew=float(max_skew), stamp=stamp, path=str(path),
                  left_topic=left_topic, right_topic=right_topic)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _align(tl, ql, tr, qr, *, max_skew: float, stamp: str, path: str, left_topic: str,
           right_topic: str) -> BagJoints:
    """Rows at the union of message times (rule: module docstring), in integer ns.

    tl, tr: (n_l,), (n_r,) int64 ns; ql, qr: (n_l, 7), (n_r, 7) rad, in message order."""
    ol = np.argsort(tl, kind="stable")
    orr = np.argsort(tr, kind="stable")
    tl, ql, tr, qr = tl[ol], ql[ol], tr[orr], qr[orr]
    # one row per message; a left and a right message at the same time make one row
    t_all = np.concatenate([tl, tr])
    src = np.concatenate([np.zeros(tl.size, np.int8), np.ones(tr.size, np.int8)])
    order = np.lexsort((src, t_all))
    t_all, src = t_all[order], src[order]
    keep = np.ones(t_all.size, dtype=bool)
    both = np.zeros(t_all.size, dtype=bool)
    # a right message right after a left one at the same time joins the left's row
    dup = (src[1:] == 1) & (src[:-1] == 0) & (t_all[1:] == t_all[:-1])
    keep[1:][dup] = False
    both[:-1][dup] = True
    t_row, src, both = t_all[keep], src[keep], both[keep]
    n = t_row.size
    # latest message of each arm at or before the row time
    il = np.searchsorted(tl, t_row, side="right") - 1
    ir = np.searchsorted(tr, t_row, side="right") - 1
    skew_ns = round(max_skew * 1e9)
    age_l = np.where(il >= 0, t_row - tl[np.maximum(il, 0)], -1)
    age_r = np.where(ir >= 0, t_row - tr[np.maximum(ir, 0)], -1)
    fault = np.full(n, "", dtype=object)
    fault[(age_r > skew_ns) & (ir >= 0)] = "stale_right"
    fault[(age_l > skew_ns) & (il >= 0)] = "stale_left"
    fault[ir < 0] = "missing_right"
    fault[il < 0] = "missing_left"
    q_left = np.where((il >= 0)[:, None], ql[np.maximum(il, 0)], np.nan)
    q_right = np.where((ir >= 0)[:, None], qr[np.maximum(ir, 0)], np.nan)
    q_left[(fault == "stale_left") | (fault == "missing_left")] = np.nan
    q_right[(fault == "stale_right") | (fault == "missing_right")] = np.nan
    t0 = int(t_row[0])
    trigger = np.where(both, "both", np.where(src == 0, "left", "right")).astype(object)
    return BagJoints(
        t=(t_row - t0) / 1e9, q_left=q_left, q_right=q_right, fault=fault, trigger=trigger,
        age_left=np.where(il >= 0, age_l / 1e9, np.nan),
        age_right=np.where(ir >= 0, age_r / 1e9, np.nan), t0_ns=t0, n_left=int(tl.size),
        n_right=int(tr.size), path=path, left_topic=left_topic, right_topic=right_topic,
        stamp=stamp, max_skew=max_skew)


# ------------------------------------------------------------------------ replay
def replay_bag(bag: BagJoints, system: DualArmSystem,
               policy: str | StiffnessPolicy = "paper") -> Log:
    """:func:`dualarm.analysis.replay.replay` of an aligned bag, with the alignment's faults.

    A fault row of the bag has NaN angles for the faulted arm, so the monitor already
    judges it a fault (stiff, and the same policy memory as any fault); its reason is then
    set to the bag's (missing_*/stale_*), which takes precedence as an upstream fault does
    in :meth:`dualarm.monitor.CollisionMonitor.step`.

    Returns
    -------
    Log
        As :func:`dualarm.analysis.replay.replay`, with the extra columns of
        :meth:`BagJoints.to_log`.
    """
    from dualarm.analysis.replay import replay

    if not isinstance(bag, BagJoints):
        raise ValueError(f"Expected `bag` to be a BagJoints, got {type(bag).__name__}")
    out = replay(bag.to_log(), system, policy)  # keeps the rows' missing_*/stale_*
    up = bag.fault != ""
    if np.any(out.fault[up] != bag.fault[up]):  # cannot happen: NaN angles are a fault
        raise RuntimeError("a bag fault row was not judged the bag's fault")
    return out




