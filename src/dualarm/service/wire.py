"""The bytes of the monitor protocol: layouts, encoding, decoding, tags.

Every datagram is little-endian with a fixed layout per message type
(docs/reference/protocol.md is the complete reference, written so that a controller in
another language can be built from it alone)::

    version 2:  header (32 bytes) | payload (fixed per type) | HMAC-SHA256 tag (16 bytes)
    version 1:  header (32 bytes) | payload (fixed per type) | CRC32 (4 bytes)

Version 2 (the default) authenticates every datagram: the tag is HMAC-SHA256, truncated to
its first 16 bytes, over every byte before it, with the key of the arm named in the header.
It replaces the CRC (the tag detects corruption as well). Version 1 is unauthenticated and
meant for loopback only.

Header: magic ``b"DARM"``, version, message type, arm id (0 left, 1 right), flags, seq
(uint64, +1 per datagram within an epoch), epoch (the sender's session id, uint32),
reserved, sender timestamp (float64, s, the sender's monotonic clock).

Messages:

``JointState`` (type 1, arm -> server, 160 bytes in v2, 148 in v1)
    q (7,) rad and qdot (7,) rad/s (valid only with flag bit 0 set).
``StateCommand`` (type 2, server -> arm, 176 bytes in v2, 116 in v1)
    d, dc, df (m), commanded stiffness of both arms (N/m), the echoed sender timestamp of
    the receiving arm's last accepted joint state, the two sequence numbers the tick was
    computed from, the tick number, the closest pair, the state, the fault code, what
    triggered the tick, and (v2) the commanded force of each arm (3 floats, N).

Flag bit 2 (``FLAG_ELEMENTS``, both types): in a JointState the controller asks for the
closest pair in the system's own elements; the server then sets it in that arm's answers
when its system is per-link, with the closest (left, right) link in bytes 109 and 110 (i8
each, indices into the system's links, -1 unknown). A controller that never asks gets
exactly the bytes it always got.

:func:`decode` checks the structure of one datagram (and its tag) and returns a message or
a :class:`Drop`; it never raises on bad input. This module needs only the standard library
(``struct``, ``hmac``/``hashlib``, ``zlib``) and :mod:`dualarm.names`: no numpy, no files,
no clock. Keys are read by :mod:`dualarm.service.keys`, epochs made by
:mod:`dualarm.service.epochs`, joint states judged with state by
:mod:`dualarm.service.receiver`; :mod:`dualarm.service.protocol` re-exports all of it.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

from dualarm.names import FAULTS, STATES
from dualarm.service.keys import ArmKeys

__all__ = [
    "ARMS",
    "COMMAND_SIZE",
    "COMMAND_SIZE_V2",
    "DROPS",
    "DROP_REASONS",
    "FLAG_ELEMENTS",
    "FLAG_VELOCITY",
    "HEADER_SIZE",
    "JOINT_STATE_Q_OFFSET",
    "JOINT_STATE_SIZE",
    "JOINT_STATE_SIZE_V2",
    "MAGIC",
    "MSG_JOINT_STATE",
    "MSG_STATE_COMMAND",
    "TAG_SIZE",
    "TRIGGERS",
    "VERSION",
    "VERSIONS",
    "WIRE_STATES",
    "Drop",
    "JointState",
    "StateCommand",
    "TickVerdict",
    "decode",
    "decode_joint_state",
    "encode_joint_state",
    "encode_state_command",
    "pack_state_command",
    "pack_state_commands",
    "tag",
]

MAGIC = b"DARM"
#: The current (authenticated) protocol version; 1 is the unauthenticated one (loopback).
VERSION = 2
VERSIONS = (1, 2)
#: Bytes of the truncated HMAC-SHA256 tag that ends every version-2 datagram.
TAG_SIZE = 16
#: State codes on the wire (index = code); "stop" is sent by policies that stop the arms.
WIRE_STATES: tuple[str, ...] = STATES
MSG_JOINT_STATE = 1
MSG_STATE_COMMAND = 2
#: Arm ids on the wire (index = id).
ARMS: tuple[str, ...] = ("left", "right")
#: What triggered a tick (index = code in StateCommand.trigger).
TRIGGERS: tuple[str, ...] = ("left", "right", "watchdog")
#: Flag bit 0 of a JointState: the qdot field holds velocities.
FLAG_VELOCITY = 0x01
#: Flag bit 2: in a JointState "send me the elements" (the closest pair in the system's own
#: elements); in a StateCommand "bytes 109, 110 hold them" (a per-link system's links).
FLAG_ELEMENTS = 0x04
_KNOWN_FLAGS = {MSG_JOINT_STATE: FLAG_VELOCITY | FLAG_ELEMENTS,
                MSG_STATE_COMMAND: FLAG_ELEMENTS}

#: Why a datagram was dropped, in the order the checks run (docs/reference/protocol.md).
DROP_REASONS: tuple[str, ...] = (
    "short",      # fewer bytes than the header + CRC, or than its message type needs
    "magic",      # first 4 bytes are not b"DARM"
    "version",    # version byte is not the receiver's protocol version
    "type",       # unknown message type, or a type this receiver does not accept
    "long",       # more bytes than its message type
    "crc",        # CRC32 mismatch (version 1)
    "tag",        # HMAC tag mismatch: forged, corrupted or wrong key (version 2)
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
# d dc df kL kR t_echo seqL seqR tick, pair (2 i8), state fault trigger (u8), elements
# (2 i8: 0 unless FLAG_ELEMENTS), reserved u8
_SC_PAYLOAD = struct.Struct("<6d3Q2bBBBbbB")
_SC_FORCES = struct.Struct("<6d")           # version 2 only: force_left[3], force_right[3]
#: Sizes of version 1 (CRC32) and version 2 (forces in the StateCommand, 16-byte tag).
JOINT_STATE_SIZE = HEADER_SIZE + _JS_PAYLOAD.size + _CRC.size      # 148
COMMAND_SIZE = HEADER_SIZE + _SC_PAYLOAD.size + _CRC.size         # 116
JOINT_STATE_SIZE_V2 = HEADER_SIZE + _JS_PAYLOAD.size + TAG_SIZE   # 160
COMMAND_SIZE_V2 = HEADER_SIZE + _SC_PAYLOAD.size + _SC_FORCES.size + TAG_SIZE  # 176
_SIZES = {1: {MSG_JOINT_STATE: JOINT_STATE_SIZE, MSG_STATE_COMMAND: COMMAND_SIZE},
          2: {MSG_JOINT_STATE: JOINT_STATE_SIZE_V2, MSG_STATE_COMMAND: COMMAND_SIZE_V2}}
_U32 = 0xFFFFFFFF
_NAN3 = (math.nan, math.nan, math.nan)
_ZERO3 = (0.0, 0.0, 0.0)


# -- the tag --------------------------------------------------------------------------------
_MACS: dict[bytes, tuple] = {}


def _pads(key: bytes) -> tuple:
    """SHA-256 states after HMAC's inner and outer key pads (RFC 2104), cached per key:
    a tag then costs two hash copies instead of re-keying (about 2 us instead of 5)."""
    m = _MACS.get(key)
    if m is None:
        k = hashlib.sha256(key).digest() if len(key) > 64 else key
        k = k.ljust(64, b"\0")
        m = (hashlib.sha256(bytes(x ^ 0x36 for x in k)),
             hashlib.sha256(bytes(x ^ 0x5C for x in k)))
        if len(_MACS) > 64:
            _MACS.clear()
        _MACS[key] = m
    return m


def tag(key: bytes, body) -> bytes:
    """HMAC-SHA256(key, body) truncated to TAG_SIZE (16) bytes: the tag of protocol 2
    (and of the signed status stream, docs/guides/view.md). ``body``: bytes-like."""
    pads = _MACS.get(key) or _pads(key)
    h = pads[0].copy()
    h.update(body)
    o = pads[1].copy()
    o.update(h.digest())
    return o.digest()[:TAG_SIZE]


_tag = tag


# -- records --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Drop:
    """A datagram that was not accepted: ``reason`` is one of DROP_REASONS."""

    reason: str
    detail: str = ""


class JointState(NamedTuple):
    """One arm's joint state, as sent by its controller (an immutable named tuple).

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
    want_elements : bool
        The controller asks for the closest pair in the system's own elements in its
        answers (flag bit 2, FLAG_ELEMENTS).
    """

    arm: str
    seq: int
    epoch: int
    t: float
    q: tuple[float, ...]
    qdot: tuple[float, ...] | None = None
    want_elements: bool = False


@dataclass(frozen=True, slots=True)
class StateCommand:
    """The server's answer to an arm: the monitor's verdict and the stiffness to command.

    Attributes
    ----------
    arm : "left" or "right"
        The arm this command is addressed to.
    seq : int
        The server's sequence number towards this arm (uint64, +1 per answer to this arm
        for the life of the server run, across the arm's restarts).
    epoch : int
        The server's session id (uint32), higher after every restart of the server.
    t : float, s
        The tick's time on the server's monotonic clock (Linux CLOCK_MONOTONIC, s since an
        arbitrary origin): the arrival of the joint state that triggered the tick, or the
        watchdog timer's time. Both answers of a tick carry the same t; it is not
        comparable with a controller's clock.
    distance, clearance, threshold : float, m
        d, dc = d - r_i - r_j and df (NaN when d could not be computed).
    stiffness_left, stiffness_right : float, N/m
        Commanded Cartesian stiffness per axis for each arm.
    t_echo : float, s
        Sender timestamp of the last joint state accepted from the addressed arm (always
        set: an arm is answered only once heard): lets the controller measure its round
        trip.
    seq_left, seq_right : int
        Sequence numbers of the joint states the tick was computed from (0: none).
    tick : int
        Server tick number (1, 2, ...).
    pair : tuple[int, int]
        Closest (left, right) segment, 0 = AB .. 3 = DE, (-1, -1) unknown.
    state : "safe", "detected", "fault" or "stop"
    fault : str
        Fault reason, one of dualarm.names.FAULTS ("" = none).
    trigger : "left", "right" or "watchdog"
        What made the server compute this tick.
    force_left, force_right : tuple of 3 float, N
        Repulsion force to command to each arm, in O_base (version 2; zeros, sent as
        +0.0, when the policy commands none; NaN in a version-1 command, which does not
        carry them).
    version : int
        Protocol version of the datagram (1 or 2).
    elements : tuple[int, int] or None
        The closest (left, right) element of a per-link system (indices into its links,
        ``system.element_names``; -1 unknown), sent with flag bit 2 (FLAG_ELEMENTS) to a
        controller that asked for it; None when the datagram carries none.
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
    force_left: tuple[float, float, float] = _NAN3
    force_right: tuple[float, float, float] = _NAN3
    version: int = VERSION
    elements: tuple[int, int] | None = None

    @property
    def force(self) -> tuple[float, float, float]:
        """The force commanded to the addressed arm, N, in O_base."""
        return self.force_left if self.arm == "left" else self.force_right

    @property
    def stiffness(self) -> float:
        """The stiffness commanded to the addressed arm, N/m."""
        return self.stiffness_left if self.arm == "left" else self.stiffness_right

    @property
    def safe(self) -> bool:
        """True only for the "safe" state."""
        return self.state == "safe"


class TickVerdict(NamedTuple):
    """What one tick tells both arms: every StateCommand field but the addressee's own
    (its arm id, its seq, its t_echo).

    The engine builds one per tick and :func:`pack_state_command` packs it once per arm.
    Fields, units and codes as in :class:`StateCommand`: ``epoch`` (u32, the server's),
    ``t`` (s, server monotonic clock), ``distance``/``clearance``/``threshold`` (m),
    ``stiffness_left``/``stiffness_right`` (N/m), ``seq_left``/``seq_right``/``tick``
    (u64), ``pair`` ((left, right) segment, (-1, -1) unknown), ``state``/``fault``/
    ``trigger`` (names), ``force_left``/``force_right`` ((3,) N, O_base).
    """

    epoch: int
    t: float
    distance: float
    clearance: float
    threshold: float
    stiffness_left: float
    stiffness_right: float
    seq_left: int
    seq_right: int
    tick: int
    pair: tuple[int, int]
    state: str
    fault: str
    trigger: str
    force_left: tuple[float, float, float] = _ZERO3
    force_right: tuple[float, float, float] = _ZERO3


# -- encoding -------------------------------------------------------------------------------
def _arm_id(arm: str) -> int:
    try:
        return ARMS.index(arm)
    except ValueError:
        raise ValueError(f"Expected `arm` to be 'left' or 'right', got {arm!r}") from None


def _check_uint(v, bits: int, name: str) -> int:
    try:
        i = int(v) if not isinstance(v, bool | float) and int(v) == v else None
    except (TypeError, ValueError, OverflowError):
        i = None
    if i is None or not 0 <= i < (1 << bits):
        raise ValueError(f"Expected `{name}` to be an integer in [0, 2**{bits}), got {v!r}")
    return i


def _floats(v, n: int, name: str) -> list[float]:
    """``v`` (a sequence or an array of n numbers, any shape with n elements) as floats."""
    if hasattr(v, "reshape") and hasattr(v, "tolist"):   # a numpy array: flatten it
        v = v.reshape(-1).tolist()
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        out = None
    if out is None or len(out) != n:
        shape = getattr(v, "shape", None) or (len(v) if hasattr(v, "__len__") else "?",)
        raise ValueError(f"Expected `{name}` to have shape ({n},), got {tuple(shape)}")
    return out


def _seal(body: bytes, key: bytes | None) -> bytes:
    if key is None:
        return body + _CRC.pack(zlib.crc32(body) & _U32)
    return body + _tag(key, body)


def _key_bytes(key, arm: str) -> bytes | None:
    if key is None or isinstance(key, bytes):
        return key
    if isinstance(key, ArmKeys):
        k = key.get(arm)
        if k is None:
            raise ValueError(f"Expected a key for the {arm} arm")
        return k
    raise ValueError(f"Expected `key` to be bytes, ArmKeys or None, got {type(key).__name__}")


def encode_joint_state(*, arm: str, seq: int, epoch: int, t: float, q,
                       qdot=None, key=None, want_elements: bool = False) -> bytes:
    """Pack a JointState datagram: version 2 (160 bytes) with ``key``, else version 1 (148).

    Parameters
    ----------
    arm : "left" or "right"
    seq : int, uint64
    epoch : int, uint32
    t : float, s, sender timestamp
    q : array_like, shape (7,), rad
    qdot : array_like, shape (7,), rad/s, or None (no velocities: sent as zeros, flag 0)
    key : bytes, ArmKeys or None
        The arm's HMAC key (version 2: the datagram ends with a 16-byte HMAC-SHA256 tag);
        None packs version 1 (CRC32, no authentication).
    want_elements : bool
        Ask for the closest pair in the system's own elements in the answers (flag bit 2,
        FLAG_ELEMENTS; a server without it drops the datagram as "flags").

    The values are not range-checked here (a test may send NaN on purpose); the server
    does that.
    """
    a = _arm_id(arm)
    k = _key_bytes(key, arm)
    seq = _check_uint(seq, 64, "seq")
    epoch = _check_uint(epoch, 32, "epoch")
    qa = _floats(q, 7, "q")
    flags = 0
    if qdot is None:
        va = [0.0] * 7
    else:
        va = _floats(qdot, 7, "qdot")
        flags = FLAG_VELOCITY
    if want_elements:
        flags |= FLAG_ELEMENTS
    body = _HEADER.pack(MAGIC, 1 if k is None else 2, MSG_JOINT_STATE, a, flags, seq, epoch,
                        0, float(t))
    return _seal(body + _JS_PAYLOAD.pack(*qa, *va), k)


def _vec3(v, name: str) -> tuple[float, float, float]:
    x, y, z = _floats(v, 3, name)
    return (x + 0.0, y + 0.0, z + 0.0)   # + 0.0: a zero goes on the wire as +0.0


def encode_state_command(*, arm: str, seq: int, epoch: int, t: float, distance: float,
                         clearance: float, threshold: float, stiffness_left: float,
                         stiffness_right: float, t_echo: float, seq_left: int,
                         seq_right: int, tick: int, pair=(-1, -1), state: str,
                         fault: str = "", trigger: str, force_left=_ZERO3,
                         force_right=_ZERO3, key=None, elements=None) -> bytes:
    """Pack a StateCommand: version 2 (176 bytes, with forces) with ``key``, else 1 (116).

    Arguments as in :class:`StateCommand`; ``key`` is the addressed arm's key. Version 1
    does not carry the forces; a force component of zero is sent as +0.0. ``elements``
    ((left, right) in -1..127, or None: none) sets flag bit 2 and fills bytes 109, 110.
    """
    a = _arm_id(arm)
    k = _key_bytes(key, arm)
    try:
        s = WIRE_STATES.index(state)
    except ValueError:
        raise ValueError(f"Expected `state` to be one of {WIRE_STATES}, got {state!r}"
                         ) from None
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
    flags, el, er = 0, 0, 0
    if elements is not None:
        el, er = (int(elements[0]), int(elements[1]))
        if not (-1 <= el <= 127 and -1 <= er <= 127):
            raise ValueError(f"Expected `elements` in -1..127, got {tuple(elements)!r}")
        flags = FLAG_ELEMENTS
    body = _HEADER.pack(MAGIC, 1 if k is None else 2, MSG_STATE_COMMAND, a, flags,
                        _check_uint(seq, 64, "seq"), _check_uint(epoch, 32, "epoch"), 0,
                        float(t))
    payload = _SC_PAYLOAD.pack(float(distance), float(clearance), float(threshold),
                               float(stiffness_left), float(stiffness_right), float(t_echo),
                               _check_uint(seq_left, 64, "seq_left"),
                               _check_uint(seq_right, 64, "seq_right"),
                               _check_uint(tick, 64, "tick"), pl, pr, s, f, tr, el, er, 0)
    if k is not None:
        payload += _SC_FORCES.pack(*_vec3(force_left, "force_left"),
                                   *_vec3(force_right, "force_right"))
    return _seal(body + payload, k)


_CMD = struct.Struct("<" + _HEADER.format[1:] + _SC_PAYLOAD.format[1:])
_CMD2 = struct.Struct("<" + _HEADER.format[1:] + _SC_PAYLOAD.format[1:] + _SC_FORCES.format[1:])
_STATE_IDX = {v: i for i, v in enumerate(WIRE_STATES)}
_FAULT_IDX = {v: i for i, v in enumerate(FAULTS)}
_TRIGGER_IDX = {v: i for i, v in enumerate(TRIGGERS)}


def pack_state_command(verdict: TickVerdict, arm_id: int, seq: int, t_echo: float,
                       key: bytes | None, elements: tuple[int, int] | None = None) -> bytes:
    """The fast path of :func:`encode_state_command`: one tick's verdict for one arm.

    Parameters
    ----------
    verdict : TickVerdict
        The fields both answers of the tick share.
    arm_id : int
        The addressee, 0 (left) or 1 (right).
    seq : int
        The server's seq towards this arm (u64).
    t_echo : float, s
        The addressee's ``t`` of the last joint state accepted from it.
    key : bytes or None
        The addressee's key (version 2, with forces); None: version 1.
    elements : (int, int) or None
        The closest pair in a per-link system's links, for an addressee that asked for it
        (flag bit 2, bytes 109 and 110; -1..127); None: the bytes of an answer without it.

    No argument checks: for values the caller computed itself (the engine's own tick),
    where validating again would cost more than packing. A bad value raises KeyError or
    struct.error instead of a ValueError naming it. Force components are sent + 0.0 (so
    a zero is +0.0 on the wire, never -0.0).
    """
    (epoch, t, d, dc, df, kl, kr, seq_l, seq_r, tick, pair, state, fault, trigger, fl,
     fr) = verdict
    flags, el, er = (0, 0, 0) if elements is None else (FLAG_ELEMENTS, *elements)
    if key is None:
        body = _CMD.pack(MAGIC, 1, MSG_STATE_COMMAND, arm_id, flags, seq, epoch, 0, t, d, dc,
                         df, kl, kr, t_echo, seq_l, seq_r, tick, pair[0], pair[1],
                         _STATE_IDX[state], _FAULT_IDX[fault], _TRIGGER_IDX[trigger], el, er,
                         0)
        return body + _CRC.pack(zlib.crc32(body))
    body = _CMD2.pack(MAGIC, 2, MSG_STATE_COMMAND, arm_id, flags, seq, epoch, 0, t, d, dc,
                      df, kl, kr, t_echo, seq_l, seq_r, tick, pair[0], pair[1],
                      _STATE_IDX[state], _FAULT_IDX[fault], _TRIGGER_IDX[trigger], el, er, 0,
                      fl[0] + 0.0, fl[1] + 0.0, fl[2] + 0.0, fr[0] + 0.0, fr[1] + 0.0,
                      fr[2] + 0.0)
    return body + _tag(key, body)


def pack_state_commands(verdict: TickVerdict, seq_left: int, t_echo_left: float,
                        key_left: bytes | None, elements_left: tuple[int, int] | None,
                        seq_right: int, t_echo_right: float, key_right: bytes | None,
                        elements_right: tuple[int, int] | None) -> tuple[bytes, bytes]:
    """Both arms' answers of one tick: ``(pack_state_command(verdict, 0, seq_left,
    t_echo_left, key_left, elements_left), pack_state_command(verdict, 1, seq_right,
    t_echo_right, key_right, elements_right))``, the same bytes, with the verdict's
    fields read and its names coded once. No argument checks (as
    :func:`pack_state_command`)."""
    (epoch, t, d, dc, df, kl, kr, seq_l, seq_r, tick, pair, state, fault, trigger, fl,
     fr) = verdict
    s, f, tr = _STATE_IDX[state], _FAULT_IDX[fault], _TRIGGER_IDX[trigger]
    pl, pr = pair
    if elements_left is None:
        flags, el, er = 0, 0, 0
    else:
        flags, (el, er) = FLAG_ELEMENTS, elements_left
    if key_left is None:
        body = _CMD.pack(MAGIC, 1, MSG_STATE_COMMAND, 0, flags, seq_left, epoch, 0, t, d, dc,
                         df, kl, kr, t_echo_left, seq_l, seq_r, tick, pl, pr, s, f, tr, el,
                         er, 0)
        left = body + _CRC.pack(zlib.crc32(body))
    else:
        fl0, fl1, fl2, fr0, fr1, fr2 = (fl[0] + 0.0, fl[1] + 0.0, fl[2] + 0.0, fr[0] + 0.0,
                                        fr[1] + 0.0, fr[2] + 0.0)
        body = _CMD2.pack(MAGIC, 2, MSG_STATE_COMMAND, 0, flags, seq_left, epoch, 0, t, d,
                          dc, df, kl, kr, t_echo_left, seq_l, seq_r, tick, pl, pr, s, f, tr,
                          el, er, 0, fl0, fl1, fl2, fr0, fr1, fr2)
        left = body + _tag(key_left, body)
    if elements_right is None:
        flags, el, er = 0, 0, 0
    else:
        flags, (el, er) = FLAG_ELEMENTS, elements_right
    if key_right is None:
        body = _CMD.pack(MAGIC, 1, MSG_STATE_COMMAND, 1, flags, seq_right, epoch, 0, t, d,
                         dc, df, kl, kr, t_echo_right, seq_l, seq_r, tick, pl, pr, s, f, tr,
                         el, er, 0)
        return left, body + _CRC.pack(zlib.crc32(body))
    if key_left is None:
        fl0, fl1, fl2, fr0, fr1, fr2 = (fl[0] + 0.0, fl[1] + 0.0, fl[2] + 0.0, fr[0] + 0.0,
                                        fr[1] + 0.0, fr[2] + 0.0)
    body = _CMD2.pack(MAGIC, 2, MSG_STATE_COMMAND, 1, flags, seq_right, epoch, 0, t, d, dc,
                      df, kl, kr, t_echo_right, seq_l, seq_r, tick, pl, pr, s, f, tr, el, er,
                      0, fl0, fl1, fl2, fr0, fr1, fr2)
    return left, body + _tag(key_right, body)


# -- decoding -------------------------------------------------------------------------------
_MIN = HEADER_SIZE + _CRC.size
#: The Drop of each reason (one shared instance per reason; ``decode`` returns these).
DROPS: dict[str, Drop] = {r: Drop(r) for r in DROP_REASONS}
_DROP_CACHE = DROPS
_isfinite = math.isfinite
_new_tuple = tuple.__new__   # a named tuple from its fields, without the keyword parsing
_cmpd = hmac.compare_digest


def decode(data: bytes, *, accept: tuple[int, ...] = (MSG_JOINT_STATE, MSG_STATE_COMMAND),
           keys: ArmKeys | None = None) -> JointState | StateCommand | Drop:
    """Check one datagram's structure (and its tag) and unpack it.

    Parameters
    ----------
    data : bytes
        The datagram as received.
    accept : tuple of int
        Message types this receiver accepts (others: ``Drop("type")``).
    keys : ArmKeys or None
        Version 2 with these keys (the arm byte selects the key; an arm without a key is
        dropped as "arm"); None: version 1 only. A receiver accepts exactly one version.

    Returns
    -------
    JointState, StateCommand or Drop
        Version 1 checks: short, magic, version, type, short, long, crc, arm, flags,
        nonfinite; version 2: short, magic, version, type, short, long, arm, tag, flags,
        nonfinite. The first failing one is the reason. Never raises on ``bytes`` input.
    """
    n = len(data)
    ver = 1 if keys is None else 2
    if n < _MIN:
        return _DROP_CACHE["short"]
    if data[:4] != MAGIC:
        return _DROP_CACHE["magic"]
    if data[4] != ver:
        return _DROP_CACHE["version"]
    mtype = data[5]
    sizes = _SIZES[ver]
    if mtype not in sizes or mtype not in accept:
        return _DROP_CACHE["type"]
    size = sizes[mtype]
    if n < size:
        return _DROP_CACHE["short"]
    if n > size:
        return _DROP_CACHE["long"]
    arm = data[6]
    if ver == 1:
        (crc,) = _CRC.unpack_from(data, n - 4)
        if zlib.crc32(memoryview(data)[:n - 4]) & _U32 != crc:
            return _DROP_CACHE["crc"]
        if arm > 1:
            return _DROP_CACHE["arm"]
    else:
        key = keys.left if arm == 0 else keys.right if arm == 1 else None
        if key is None:
            return _DROP_CACHE["arm"]
        mv = memoryview(data)
        if not _cmpd(_tag(key, mv[:n - TAG_SIZE]), mv[n - TAG_SIZE:]):
            return _DROP_CACHE["tag"]
    _m, _v, _t, arm, flags, seq, epoch, reserved, t = _HEADER.unpack_from(data, 0)
    if flags & ~_KNOWN_FLAGS[mtype] or reserved:
        return _DROP_CACHE["flags"]
    if not _isfinite(t):
        return _DROP_CACHE["nonfinite"]
    if mtype == MSG_JOINT_STATE:
        v = _JS_PAYLOAD.unpack_from(data, HEADER_SIZE)
        q = v[:7]
        has_v = bool(flags & FLAG_VELOCITY)
        if not all(map(_isfinite, v if has_v else q)):
            return _DROP_CACHE["nonfinite"]
        return _new_tuple(JointState, (ARMS[arm], seq, epoch, t, q, v[7:] if has_v else None,
                                       bool(flags & FLAG_ELEMENTS)))
    (d, dc, df, kl, kr, techo, sl, sr, tick, pl, pr, s, f, tr, el, er, r3
     ) = _SC_PAYLOAD.unpack_from(data, HEADER_SIZE)
    if s >= len(WIRE_STATES) or f >= len(FAULTS) or tr >= len(TRIGGERS) or r3:
        return _DROP_CACHE["flags"]
    if flags & FLAG_ELEMENTS:
        if el < -1 or er < -1:
            return _DROP_CACHE["flags"]
        elements = (el, er)
    elif el or er:
        return _DROP_CACHE["flags"]
    else:
        elements = None
    if not (-1 <= pl <= 3 and -1 <= pr <= 3):
        return _DROP_CACHE["flags"]
    for x in (df, kl, kr):
        if not _isfinite(x):
            return _DROP_CACHE["nonfinite"]
    fl = fr = _NAN3
    if ver == 2:
        fv = _SC_FORCES.unpack_from(data, HEADER_SIZE + _SC_PAYLOAD.size)
        for x in fv:
            if not _isfinite(x):
                return _DROP_CACHE["nonfinite"]
        fl, fr = fv[:3], fv[3:]
    return StateCommand(ARMS[arm], seq, epoch, t, d, dc, df, kl, kr, techo, sl, sr, tick,
                        (pl, pr), WIRE_STATES[s], FAULTS[f], TRIGGERS[tr], fl, fr, ver,
                        elements)


_JS_V2_PREFIX = MAGIC + bytes((2, MSG_JOINT_STATE))     # magic, version 2, type 1
_JS_ALL = struct.Struct("<" + _HEADER.format[1:] + _JS_PAYLOAD.format[1:])
_JS_BODY = JOINT_STATE_SIZE_V2 - TAG_SIZE
_JS_FLAGS = _KNOWN_FLAGS[MSG_JOINT_STATE]
#: Byte offset of q (7 float64, little-endian) in a JointState datagram (both versions).
JOINT_STATE_Q_OFFSET = HEADER_SIZE


def decode_joint_state(data: bytes, *, keys: ArmKeys | None) -> JointState | Drop:
    """``decode(data, accept=(MSG_JOINT_STATE,), keys=keys)`` for a receiver of joint
    states: the same result (the same JointState, or the same Drop) for every input.

    A version-2 datagram of the joint state's exact size and header prefix (magic,
    version 2, type 1) is checked in one pass (arm, tag, flags, non-finite values, in
    :func:`decode`'s order) with one unpack of header and payload; anything else, and
    version 1 (``keys`` None), goes through :func:`decode`. Never raises on ``bytes``.
    """
    if keys is None or len(data) != JOINT_STATE_SIZE_V2 or data[:6] != _JS_V2_PREFIX:
        return decode(data, accept=(MSG_JOINT_STATE,), keys=keys)
    arm = data[6]
    key = keys.left if arm == 0 else keys.right if arm == 1 else None
    if key is None:
        return _DROP_CACHE["arm"]
    if not _cmpd(_tag(key, data[:_JS_BODY]), data[_JS_BODY:]):   # slices: 160 bytes
        return _DROP_CACHE["tag"]
    v = _JS_ALL.unpack_from(data, 0)
    flags = v[4]
    if flags & ~_JS_FLAGS or v[7]:
        return _DROP_CACHE["flags"]
    t = v[8]
    if not _isfinite(t):
        return _DROP_CACHE["nonfinite"]
    q = v[9:16]
    if flags & FLAG_VELOCITY:
        qdot = v[16:23]
        if not all(map(_isfinite, v[9:23])):
            return _DROP_CACHE["nonfinite"]
    else:
        qdot = None
        if not all(map(_isfinite, q)):
            return _DROP_CACHE["nonfinite"]
    return _new_tuple(JointState, (ARMS[arm], v[5], v[6], t, q, qdot,
                                   bool(flags & FLAG_ELEMENTS)))
