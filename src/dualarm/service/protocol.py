"""The UDP wire protocol between the two arm controllers and the monitor server.

Every datagram is little-endian with a fixed layout per message type (docs/protocol.md is
the complete reference, written so that a controller in another language can be built from
it alone)::

    header (32 bytes) | payload (fixed per type) | CRC32 (4 bytes)

Header: magic ``b"DARM"``, version 1, message type, arm id (0 left, 1 right), flags, epoch
(the sender's session id, uint32), sequence number (uint64, +1 per datagram within an
epoch), sender timestamp (float64, s, the sender's monotonic clock). The CRC is
``zlib.crc32`` (CRC-32/ISO-HDLC) over every byte before it.

Messages:

``JointState`` (type 1, arm -> server, 148 bytes)
    q (7,) rad and qdot (7,) rad/s (valid only with flag bit 0 set).
``StateCommand`` (type 2, server -> arm, 112 bytes)
    d, dc, df (m), commanded stiffness of both arms (N/m), the echoed sender timestamp of
    the receiving arm's last accepted joint state, the two sequence numbers the tick was
    computed from, the tick number, the closest pair, the state, the fault code and what
    triggered the tick.

:func:`decode` checks the structure of one datagram and returns a message or a
:class:`Drop`; :class:`JointStateReceiver` adds the checks that need state (joint limits,
sequence numbers and epochs) and counts every drop by reason. Neither ever raises on
bad input.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from dualarm.monitor import FAULTS, STATES

__all__ = [
    "ARMS",
    "COMMAND_SIZE",
    "DROP_REASONS",
    "FLAG_VELOCITY",
    "HEADER_SIZE",
    "JOINT_STATE_SIZE",
    "MAGIC",
    "MSG_JOINT_STATE",
    "MSG_STATE_COMMAND",
    "TRIGGERS",
    "VERSION",
    "Drop",
    "JointState",
    "JointStateReceiver",
    "StateCommand",
    "decode",
    "encode_joint_state",
    "encode_state_command",
]

MAGIC = b"DARM"
VERSION = 1
MSG_JOINT_STATE = 1
MSG_STATE_COMMAND = 2
#: Arm ids on the wire (index = id).
ARMS: tuple[str, ...] = ("left", "right")
#: What triggered a tick (index = code in StateCommand.trigger).
TRIGGERS: tuple[str, ...] = ("left", "right", "watchdog")
#: Flag bit 0 of a JointState: the qdot field holds velocities.
FLAG_VELOCITY = 0x01
_KNOWN_FLAGS = {MSG_JOINT_STATE: FLAG_VELOCITY, MSG_STATE_COMMAND: 0}

#: Why a datagram was dropped, in the order the checks run (docs/protocol.md).
DROP_REASONS: tuple[str, ...] = (
    "short",      # fewer bytes than the header + CRC, or than its message type needs
    "magic",      # first 4 bytes are not b"DARM"
    "version",    # version byte is not 1
    "type",       # unknown message type, or a type this receiver does not accept
    "long",       # more bytes than its message type
    "crc",        # CRC32 mismatch
    "arm",        # arm id not 0 (left) or 1 (right)
    "flags",      # unknown flag bits or non-zero reserved field
    "nonfinite",  # NaN or inf in a float field
    "limit",      # a joint angle outside its limit (JointStateReceiver only)
    "old_epoch",  # an epoch this arm has already left behind (JointStateReceiver only)
    "duplicate",  # sequence number equal to the last accepted one (JointStateReceiver only)
    "old",        # sequence number below the last accepted one (JointStateReceiver only)
)

# -- layouts --------------------------------------------------------------------------------
_HEADER = struct.Struct("<4sBBBBQIId")      # magic ver type arm flags seq epoch reserved t
HEADER_SIZE = _HEADER.size                  # 32
_CRC = struct.Struct("<I")
_JS_PAYLOAD = struct.Struct("<14d")         # q[7], qdot[7]
_SC_PAYLOAD = struct.Struct("<6d3Q2bBBBBH")  # d dc df kL kR t_echo seqL seqR tick pair...
JOINT_STATE_SIZE = HEADER_SIZE + _JS_PAYLOAD.size + _CRC.size      # 148
COMMAND_SIZE = HEADER_SIZE + _SC_PAYLOAD.size + _CRC.size         # 116
_SIZES = {MSG_JOINT_STATE: JOINT_STATE_SIZE, MSG_STATE_COMMAND: COMMAND_SIZE}
_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF


@dataclass(frozen=True, slots=True)
class Drop:
    """A datagram that was not accepted: ``reason`` is one of DROP_REASONS."""

    reason: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class JointState:
    """One arm's joint state, as sent by its controller.

    Attributes
    ----------
    arm : "left" or "right"
    seq : int
        Sequence number, uint64, increasing by one per datagram within an epoch.
    epoch : int
        The sender's session id, uint32; a new one after every restart of the controller.
    t : float, s
        Sender timestamp (the sender's monotonic clock).
    q : tuple of 7 float, rad
    qdot : tuple of 7 float, rad/s, or None
    """

    arm: str
    seq: int
    epoch: int
    t: float
    q: tuple[float, ...]
    qdot: tuple[float, ...] | None = None


@dataclass(frozen=True, slots=True)
class StateCommand:
    """The server's answer to an arm: the monitor's verdict and the stiffness to command.

    Attributes
    ----------
    arm : "left" or "right"
        The arm this command is addressed to.
    seq : int
        The server's sequence number towards this arm (uint64, +1 per datagram).
    epoch : int
        The server's session id (uint32).
    t : float, s
        Server timestamp (the server's monotonic clock) when the command was built.
    distance, clearance, threshold : float, m
        d, dc = d - r_i - r_j and df (NaN when d could not be computed).
    stiffness_left, stiffness_right : float, N/m
        Commanded Cartesian stiffness per axis for each arm.
    t_echo : float, s
        Sender timestamp of the last joint state accepted from the addressed arm (NaN if
        none): lets the controller measure its round trip.
    seq_left, seq_right : int
        Sequence numbers of the joint states the tick was computed from (0: none).
    tick : int
        Server tick number (1, 2, ...).
    pair : tuple[int, int]
        Closest (left, right) segment, 0 = AB .. 3 = DE, (-1, -1) unknown.
    state : "safe", "detected" or "fault"
    fault : str
        Fault reason, one of dualarm.monitor.FAULTS ("" = none).
    trigger : "left", "right" or "watchdog"
        What made the server compute this tick.
    """

    arm: str
    seq: int
    epoch: int
    t: float
    distance: float
    clearance: float
    threshold: float
    stiffness_left: float
    stiffness_right: float
    t_echo: float
    seq_left: int
    seq_right: int
    tick: int
    pair: tuple[int, int]
    state: str
    fault: str
    trigger: str

    @property
    def stiffness(self) -> float:
        """The stiffness commanded to the addressed arm, N/m."""
        return self.stiffness_left if self.arm == "left" else self.stiffness_right

    @property
    def safe(self) -> bool:
        """True only for the "safe" state."""
        return self.state == "safe"


# -- encoding -------------------------------------------------------------------------------
def _arm_id(arm: str) -> int:
    try:
        return ARMS.index(arm)
    except ValueError:
        raise ValueError(f"Expected `arm` to be 'left' or 'right', got {arm!r}") from None


def _check_uint(v: int, bits: int, name: str) -> int:
    if not isinstance(v, (int, np.integer)) or not 0 <= int(v) < (1 << bits):
        raise ValueError(f"Expected `{name}` to be an integer in [0, 2**{bits}), got {v!r}")
    return int(v)


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body) & _U32)


def encode_joint_state(*, arm: str, seq: int, epoch: int, t: float, q,
                       qdot=None) -> bytes:
    """Pack a JointState datagram (148 bytes).

    Parameters
    ----------
    arm : "left" or "right"
    seq : int, uint64
    epoch : int, uint32
    t : float, s, sender timestamp
    q : array_like, shape (7,), rad
    qdot : array_like, shape (7,), rad/s, or None (no velocities: sent as zeros, flag 0)

    The values are not range-checked here (a test may send NaN on purpose); the server
    does that.
    """
    a = _arm_id(arm)
    seq = _check_uint(seq, 64, "seq")
    epoch = _check_uint(epoch, 32, "epoch")
    qa = np.asarray(q, dtype=np.float64).reshape(-1)
    if qa.shape != (7,):
        raise ValueError(f"Expected `q` to have shape (7,), got {np.shape(q)}")
    flags = 0
    if qdot is None:
        va = np.zeros(7)
    else:
        va = np.asarray(qdot, dtype=np.float64).reshape(-1)
        if va.shape != (7,):
            raise ValueError(f"Expected `qdot` to have shape (7,), got {np.shape(qdot)}")
        flags = FLAG_VELOCITY
    body = _HEADER.pack(MAGIC, VERSION, MSG_JOINT_STATE, a, flags, seq, epoch, 0, float(t))
    return _seal(body + _JS_PAYLOAD.pack(*qa.tolist(), *va.tolist()))


def encode_state_command(*, arm: str, seq: int, epoch: int, t: float, distance: float,
                         clearance: float, threshold: float, stiffness_left: float,
                         stiffness_right: float, t_echo: float, seq_left: int,
                         seq_right: int, tick: int, pair=(-1, -1), state: str,
                         fault: str = "", trigger: str) -> bytes:
    """Pack a StateCommand datagram (116 bytes); arguments as in :class:`StateCommand`."""
    a = _arm_id(arm)
    try:
        s = STATES.index(state)
    except ValueError:
        raise ValueError(f"Expected `state` to be one of {STATES}, got {state!r}") from None
    try:
        f = FAULTS.index(fault)
    except ValueError:
        raise ValueError(f"Expected `fault` to be one of {FAULTS}, got {fault!r}") from None
    try:
        tr = TRIGGERS.index(trigger)
    except ValueError:
        raise ValueError(f"Expected `trigger` to be one of {TRIGGERS}, got {trigger!r}"
                         ) from None
    pl, pr = (int(pair[0]), int(pair[1]))
    body = _HEADER.pack(MAGIC, VERSION, MSG_STATE_COMMAND, a, 0, _check_uint(seq, 64, "seq"),
                        _check_uint(epoch, 32, "epoch"), 0, float(t))
    payload = _SC_PAYLOAD.pack(float(distance), float(clearance), float(threshold),
                               float(stiffness_left), float(stiffness_right), float(t_echo),
                               _check_uint(seq_left, 64, "seq_left"),
                               _check_uint(seq_right, 64, "seq_right"),
                               _check_uint(tick, 64, "tick"), pl, pr, s, f, tr, 0, 0)
    return _seal(body + payload)


_CMD = struct.Struct("<" + _HEADER.format[1:] + _SC_PAYLOAD.format[1:])
_STATE_IDX = {v: i for i, v in enumerate(STATES)}
_FAULT_IDX = {v: i for i, v in enumerate(FAULTS)}
_TRIGGER_IDX = {v: i for i, v in enumerate(TRIGGERS)}


def _command_fast(arm_id: int, seq: int, epoch: int, t: float, d: float, dc: float,
                  df: float, kl: float, kr: float, t_echo: float, seq_left: int,
                  seq_right: int, tick: int, pair, state: str, fault: str,
                  trigger: str) -> bytes:
    """encode_state_command without argument checks, for the server's own values."""
    body = _CMD.pack(MAGIC, VERSION, MSG_STATE_COMMAND, arm_id, 0, seq, epoch, 0, t, d, dc,
                     df, kl, kr, t_echo, seq_left, seq_right, tick, pair[0], pair[1],
                     _STATE_IDX[state], _FAULT_IDX[fault], _TRIGGER_IDX[trigger], 0, 0)
    return body + _CRC.pack(zlib.crc32(body))


# -- decoding -------------------------------------------------------------------------------
_MIN = HEADER_SIZE + _CRC.size
_DROP_CACHE = {r: Drop(r) for r in DROP_REASONS}
_isfinite = math.isfinite


def decode(data: bytes, *, accept: tuple[int, ...] = (MSG_JOINT_STATE, MSG_STATE_COMMAND)
           ) -> JointState | StateCommand | Drop:
    """Check one datagram's structure and unpack it.

    Parameters
    ----------
    data : bytes
        The datagram as received.
    accept : tuple of int
        Message types this receiver accepts (others: ``Drop("type")``).

    Returns
    -------
    JointState, StateCommand or Drop
        Checks run in the order of DROP_REASONS up to "nonfinite"; the first failing one
        is the reason. Never raises on any ``bytes`` input.
    """
    n = len(data)
    if n < _MIN:
        return _DROP_CACHE["short"]
    if data[:4] != MAGIC:
        return _DROP_CACHE["magic"]
    if data[4] != VERSION:
        return _DROP_CACHE["version"]
    mtype = data[5]
    if mtype not in _SIZES or mtype not in accept:
        return _DROP_CACHE["type"]
    size = _SIZES[mtype]
    if n < size:
        return _DROP_CACHE["short"]
    if n > size:
        return _DROP_CACHE["long"]
    (crc,) = _CRC.unpack_from(data, n - 4)
    if zlib.crc32(memoryview(data)[:n - 4]) & _U32 != crc:
        return _DROP_CACHE["crc"]
    _m, _v, _t, arm, flags, seq, epoch, reserved, t = _HEADER.unpack_from(data, 0)
    if arm > 1:
        return _DROP_CACHE["arm"]
    if flags & ~_KNOWN_FLAGS[mtype] or reserved:
        return _DROP_CACHE["flags"]
    if not _isfinite(t):
        return _DROP_CACHE["nonfinite"]
    if mtype == MSG_JOINT_STATE:
        v = _JS_PAYLOAD.unpack_from(data, HEADER_SIZE)
        q = v[:7]
        has_v = bool(flags & FLAG_VELOCITY)
        for x in (v if has_v else q):
            if not _isfinite(x):
                return _DROP_CACHE["nonfinite"]
        return JointState(ARMS[arm], seq, epoch, t, q, v[7:] if has_v else None)
    (d, dc, df, kl, kr, techo, sl, sr, tick, pl, pr, s, f, tr, r1, r2
     ) = _SC_PAYLOAD.unpack_from(data, HEADER_SIZE)
    if s >= len(STATES) or f >= len(FAULTS) or tr >= len(TRIGGERS) or r1 or r2:
        return _DROP_CACHE["flags"]
    if not (-1 <= pl <= 3 and -1 <= pr <= 3):
        return _DROP_CACHE["flags"]
    for x in (df, kl, kr):
        if not _isfinite(x):
            return _DROP_CACHE["nonfinite"]
    return StateCommand(ARMS[arm], seq, epoch, t, d, dc, df, kl, kr, techo, sl, sr, tick,
                        (pl, pr), STATES[s], FAULTS[f], TRIGGERS[tr])


# -- stateful acceptance of joint states ----------------------------------------------------
@dataclass
class _ArmTrack:
    epoch: int | None = None
    seq: int = 0
    retired: list = field(default_factory=list)
    accepted: int = 0
    restarts: int = 0
    gaps: int = 0          # datagrams missing between accepted ones (loss or reordering)


class JointStateReceiver:
    """Accept or drop joint-state datagrams, per arm, and count every drop by reason.

    Parameters
    ----------
    lower, upper : array_like, shape (2, 7), rad
        Joint limits of the left (row 0) and right (row 1) arm; an angle outside
        ``[lower - tol, upper + tol]`` is dropped with reason "limit".
    tol : float, rad
        Limit tolerance (default dualarm's TOL.joint_limit).
    retired_epochs : int
        How many previous epochs per arm are remembered (and rejected as "old_epoch").

    Sequence and epoch rules (per arm): the first datagram is accepted whatever its seq.
    Within the current epoch a datagram is accepted only if ``seq > last accepted seq``
    (equal: "duplicate", lower: "old"). A datagram with a different epoch that is not one
    of the retired epochs starts a new session (a controller restart): it is accepted, the
    previous epoch is retired, and ``restarts`` is counted. A datagram of a retired epoch
    is dropped as "old_epoch" (a late datagram from before the restart).

    A dropped datagram never changes any state except the drop counter.
    """

    def __init__(self, lower, upper, *, tol: float | None = None,
                 retired_epochs: int = 16) -> None:
        from dualarm._tolerances import TOL

        lo = np.asarray(lower, dtype=np.float64)
        up = np.asarray(upper, dtype=np.float64)
        for arr, nm in ((lo, "lower"), (up, "upper")):
            if arr.shape != (2, 7):
                raise ValueError(f"Expected `{nm}` to have shape (2, 7), got {arr.shape}")
        t = TOL.joint_limit if tol is None else float(tol)
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"Expected `tol` to be finite and >= 0, got {tol!r}")
        self._lo = [tuple((lo[k] - t).tolist()) for k in range(2)]
        self._up = [tuple((up[k] + t).tolist()) for k in range(2)]
        self._keep = int(retired_epochs)
        self.tracks = {"left": _ArmTrack(), "right": _ArmTrack()}
        self.drops: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self.received = 0

    @classmethod
    def for_system(cls, system, **kw) -> JointStateReceiver:
        """Limits taken from a DualArmSystem's two arms."""
        return cls(np.stack([system.left.lower, system.right.lower]),
                   np.stack([system.left.upper, system.right.upper]), **kw)

    def accept(self, data: bytes) -> JointState | Drop:
        """Judge one datagram; on success the arm's sequence state is updated."""
        self.received += 1
        try:
            msg = decode(data, accept=(MSG_JOINT_STATE,))
        except Exception:  # pragma: no cover - decode is total; belt and braces
            msg = Drop("short", "decoder error")
        if isinstance(msg, Drop):
            self.drops[msg.reason] += 1
            return msg
        k = 0 if msg.arm == "left" else 1
        lo = self._lo[k]
        up = self._up[k]
        q = msg.q
        for j in range(7):
            if not lo[j] <= q[j] <= up[j]:
                self.drops["limit"] += 1
                return _DROP_CACHE["limit"]
        tr = self.tracks[msg.arm]
        if tr.epoch is None:
            pass
        elif msg.epoch == tr.epoch:
            if msg.seq == tr.seq:
                self.drops["duplicate"] += 1
                return _DROP_CACHE["duplicate"]
            if msg.seq < tr.seq:
                self.drops["old"] += 1
                return _DROP_CACHE["old"]
            tr.gaps += msg.seq - tr.seq - 1
        elif msg.epoch in tr.retired:
            self.drops["old_epoch"] += 1
            return _DROP_CACHE["old_epoch"]
        else:
            tr.retired.append(tr.epoch)
            del tr.retired[:-self._keep]
            tr.restarts += 1
        tr.epoch = msg.epoch
        tr.seq = msg.seq
        tr.accepted += 1
        return msg

    @property
    def dropped(self) -> int:
        """Total datagrams dropped."""
        return sum(self.drops.values())
