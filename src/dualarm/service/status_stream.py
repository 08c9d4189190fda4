"""The monitor's status stream: a decimated, read-only copy of its verdicts for viewers.

The 1 kHz loop of :class:`dualarm.service.server.MonitorServer` calls
:meth:`StatusPublisher.offer` once per tick. ``offer`` returns at once (one integer
comparison) except at most ``rate`` times a second (default 50 Hz), when it reads the
subscription requests waiting on its own UDP socket and sends one STATUS datagram to every
subscriber, without blocking (a datagram that does not fit the socket buffer is counted and
lost, never waited for). The stream uses its own socket and port: the control socket of the
arms is never touched, and nothing a subscriber sends can change the monitor (the only
datagrams the publisher reads are SUBSCRIBE and BYE).

Datagrams (little-endian; full tables in docs/guides/view.md). Version 1 is unsigned (a
CRC-32/ISO-HDLC of everything before the last 4 bytes, as in docs/reference/protocol.md); version 2
is signed (an HMAC-SHA256 tag truncated to 16 bytes, with the key file's ``status`` key,
over everything before it) and is what a monitor with keys publishes::

    header v1 (16 bytes): magic b"DAST", u8 version = 1, u8 type, u8 flags, u8 reserved,
                          u64 seq (the sender's, +1 per datagram)
    header v2 (32 bytes): the same with version = 2, then u64 nonce (the viewer's session
                          nonce: chosen by the viewer in SUBSCRIBE, echoed in each STATUS
                          to it), u32 epoch (STATUS: the monitor's epoch), u32 reserved
    SUBSCRIBE (type 1, viewer -> monitor): header + CRC/tag; renews a lease of LEASE
                          seconds (a viewer sends one every second); flags bit 0
                          (FLAG_WANT_SYSTEM): send me the SYSTEM
    BYE       (type 3, viewer -> monitor): header + CRC/tag; ends the lease now
    STATUS    (type 2, monitor -> viewer): header + the fields of :class:`Status` + CRC/tag;
                          header flags bit 0 (FLAG_ELEMENTS, a per-link system's monitor):
                          two i8 after the counts, the closest pair in the system's links
    SYSTEM    (type 4, monitor -> viewer): header + u64 system_id + u32 n + n bytes of
                          zlib-compressed UTF-8 JSON (the system document a log records,
                          dualarm.logs.system) + CRC/tag; sent to a new subscriber, to one
                          that asks (FLAG_WANT_SYSTEM) and to every subscriber each
                          SYSTEM_PERIOD; signed and addressed (nonce) like a STATUS

A viewer with the status key accepts only version-2 STATUS datagrams whose tag verifies,
whose nonce is its own and whose (epoch, seq) is above the last one it accepted: a forged
or replayed "safe" is refused. A viewer without the key accepts version 1 and says that
the stream is unsigned.

Pure functions :func:`encode_status` / :func:`decode_status` / :func:`encode_control` /
:func:`decode_control` / :func:`encode_system` / :func:`decode_system` define the format;
:class:`StatusPublisher` (monitor side) and :class:`StatusSubscriber` (viewer side) move
datagrams.
"""

from __future__ import annotations

import hmac
import math
import operator
import secrets
import socket
import struct
import time
import zlib
from dataclasses import dataclass
from typing import NamedTuple

from dualarm.names import FAULTS, STATES
from dualarm.service.wire import DROP_REASONS, TAG_SIZE
from dualarm.service.wire import tag as _tag

__all__ = ["DEFAULT_RATE", "FLAG_ELEMENTS", "FLAG_WANT_SYSTEM", "LEASE", "MAGIC",
           "MAX_SUBSCRIBERS", "MSG_BYE", "MSG_STATUS", "MSG_SUBSCRIBE", "MSG_SYSTEM",
           "SIGNED_VERSION", "SYSTEM_PERIOD", "VERSION", "Control", "Status", "StatusFormatError",
           "StatusPublisher", "StatusSubscriber", "SystemMessage", "decode_control",
           "decode_status", "decode_system", "encode_control", "encode_status",
           "encode_system", "read_control", "system_id"]

MAGIC = b"DAST"
#: The unsigned version (CRC-32); a monitor without keys publishes it.
VERSION = 1
#: The signed version (HMAC-SHA256 tag with the key file's ``status`` key, nonce, epoch).
SIGNED_VERSION = 2
MSG_SUBSCRIBE = 1
MSG_STATUS = 2
MSG_BYE = 3
MSG_SYSTEM = 4
#: SUBSCRIBE flag: the viewer asks for the SYSTEM (it has none of the STATUS system_id).
FLAG_WANT_SYSTEM = 1
#: STATUS flag: the monitor's system is per-link; the counts are followed by two i8, the
#: closest (left, right) link (indices into the SYSTEM's links, -1 unknown).
FLAG_ELEMENTS = 1
#: The publisher re-sends the SYSTEM to every subscriber this often, s.
SYSTEM_PERIOD = 5.0
#: Default publishing rate, Hz.
DEFAULT_RATE = 50.0
#: A subscription lasts this long after the subscriber's last SUBSCRIBE, s.
LEASE = 5.0
#: At most this many subscribers at a time; further SUBSCRIBEs are counted and ignored.
MAX_SUBSCRIBERS = 8

_HEADER = struct.Struct("<4sBBBBQ")     # 16 bytes
_HEADER2 = struct.Struct("<4sBBBBQQII")  # 32 bytes: ... seq, nonce, epoch, reserved
_CRC = struct.Struct("<I")
# t, tick, system_id, q_left[7], q_right[7], d, dc, df, k_left, k_right,
# pair_left, pair_right, state, fault, valid, n_drops, n_faults, reserved,
# received, dropped, send_errors, recv_errors, stream_lost
_BODY = struct.Struct("<dQQ7d7d5dbbBBBBBBQQIII")
_CONTROL_SIZE = _HEADER.size + _CRC.size
_CONTROL_SIZE2 = _HEADER2.size + TAG_SIZE
_NONCE = struct.Struct("<Q")
_ELEMENTS = struct.Struct("<bb")   # after the counts, with FLAG_ELEMENTS


class StatusFormatError(ValueError):
    """A datagram that is not a valid status-stream message (the message says why).

    ``reason``: "format" (malformed), "unsigned" (version 1 where a signature is
    required), "signed" (version 2 but no key to verify it), "signature" (the tag does
    not verify: a wrong key or a forgery).
    """

    def __init__(self, message: str, reason: str = "format") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Status:
    """One STATUS datagram: what the monitor said at one tick, and its counters.

    Attributes
    ----------
    seq : int            the publisher's datagram number, 1, 2, 3, ...
    t : float, s         monitor time of the tick (seconds since the server started)
    tick : int           the server's tick number
    system_id : int      :func:`system_id` of the monitor's DualArmSystem (0: unknown)
    q_left, q_right : tuple of 7 float, rad, or None (no joint state of that arm yet)
    d, dc, df : float, m distance, clearance (NaN when unknown) and threshold
    stiffness_left, stiffness_right : float, N/m   commanded stiffness
    pair : (int, int)    closest (left, right) segment, 0 AB .. 3 DE, -1 unknown
    state : str          one of dualarm.monitor.STATES
    fault : str          one of dualarm.monitor.FAULTS ("" none)
    received, dropped : int        datagrams received / dropped by the server so far
    drops : dict[str, int]         drop counts by reason (protocol.DROP_REASONS)
    faults : dict[str, int]        ticks in each fault so far (only reasons with a count)
    send_errors, recv_errors : int socket errors of the server
    stream_lost : int              STATUS datagrams the publisher could not send
    signed : bool        the datagram was signed (version 2) and its tag verified
    epoch : int          version 2: the monitor's epoch (0 in version 1)
    nonce : int          version 2: the nonce of the viewer it was sent to (0 in version 1)
    elements : (int, int) or None   a per-link system's monitor: the closest (left, right)
                         link, indices into the system's ``element_names`` (-1 unknown);
                         None for a key-segment system (its elements are ``pair``)
    """

    seq: int
    t: float
    tick: int
    system_id: int
    q_left: tuple[float, ...] | None
    q_right: tuple[float, ...] | None
    d: float
    dc: float
    df: float
    stiffness_left: float
    stiffness_right: float
    pair: tuple[int, int]
    state: str
    fault: str
    received: int = 0
    dropped: int = 0
    drops: dict | None = None
    faults: dict | None = None
    send_errors: int = 0
    recv_errors: int = 0
    stream_lost: int = 0
    signed: bool = False
    epoch: int = 0
    nonce: int = 0
    elements: tuple[int, int] | None = None


class Control(NamedTuple):
    """A SUBSCRIBE or BYE: ``kind`` (MSG_SUBSCRIBE/MSG_BYE), the sender's ``seq``, its
    session ``nonce`` (0 in version 1), whether it was ``signed`` (version 2, tag
    verified) and its header ``flags`` (FLAG_WANT_SYSTEM)."""

    kind: int
    seq: int
    nonce: int
    signed: bool
    flags: int = 0


def system_id(system) -> int:
    """A 64-bit fingerprint of a DualArmSystem (its ``to_dict()``), 1..2**64-1.

    The publisher sends it with every STATUS so that a viewer drawing the arms from its
    own configuration can tell when that configuration is not the monitor's.
    """
    import hashlib
    import json

    text = json.dumps(system.to_dict(), sort_keys=True, default=str)
    v = int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little")
    return v or 1


def _seal(body: bytes, key: bytes | None = None) -> bytes:
    if key is not None:
        return body + _tag(key, body)
    return body + _CRC.pack(zlib.crc32(body))


class _Head(NamedTuple):
    version: int
    mtype: int
    seq: int
    nonce: int
    epoch: int
    size: int       # header bytes
    trailer: int    # CRC or tag bytes


def _open(data: bytes, key: bytes | None = None, *, verify: bool = True) -> _Head:
    """Check magic, version, CRC (v1) or tag (v2, when ``verify``; needs ``key``)."""
    n = len(data)
    if n < _CONTROL_SIZE:
        raise StatusFormatError(f"short datagram ({n} bytes, at least {_CONTROL_SIZE})")
    magic, version, mtype, _flags, _res, seq = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise StatusFormatError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version == VERSION:
        (crc,) = _CRC.unpack_from(data, n - 4)
        if zlib.crc32(memoryview(data)[:n - 4]) != crc:
            raise StatusFormatError("CRC mismatch")
        return _Head(VERSION, mtype, seq, 0, 0, _HEADER.size, _CRC.size)
    if version != SIGNED_VERSION:
        raise StatusFormatError(f"status stream version {version}, this viewer reads "
                                f"versions {VERSION} and {SIGNED_VERSION}")
    if n < _CONTROL_SIZE2:
        raise StatusFormatError(f"short signed datagram ({n} bytes, at least "
                                f"{_CONTROL_SIZE2})")
    _m, _v, _t, _f, _r, _s, nonce, epoch, _r2 = _HEADER2.unpack_from(data, 0)
    if verify:
        if key is None:
            raise StatusFormatError("signed status datagram (version 2): the viewer needs "
                                    "the key file's status key to verify it (--key-file)",
                                    "signed")
        mv = memoryview(data)
        if not hmac.compare_digest(_tag(key, mv[:n - TAG_SIZE]), mv[n - TAG_SIZE:]):
            raise StatusFormatError("the signature does not verify (a different status key, "
                                    "or a forged datagram)", "signature")
    return _Head(SIGNED_VERSION, mtype, seq, nonce, epoch, _HEADER2.size, TAG_SIZE)


def encode_control(kind: int, seq: int, *, key: bytes | None = None, nonce: int = 0,
                   flags: int = 0) -> bytes:
    """A SUBSCRIBE (``kind`` = MSG_SUBSCRIBE) or BYE (MSG_BYE) datagram: version 1 (20
    bytes, CRC) without ``key``, version 2 (48 bytes, signed, carrying the viewer's session
    ``nonce``, u64) with it; ``flags``: FLAG_WANT_SYSTEM in a SUBSCRIBE asks for the
    SYSTEM."""
    if kind not in (MSG_SUBSCRIBE, MSG_BYE):
        raise ValueError(f"Expected `kind` MSG_SUBSCRIBE or MSG_BYE, got {kind!r}")
    seq = int(seq) & (2**64 - 1)
    flags = int(flags) & 0xFF
    if key is None:
        return _seal(_HEADER.pack(MAGIC, VERSION, kind, flags, 0, seq))
    return _seal(_HEADER2.pack(MAGIC, SIGNED_VERSION, kind, flags, 0, seq,
                               int(nonce) & (2**64 - 1), 0, 0), key)


def read_control(data: bytes, *, key: bytes | None = None, verify: bool = True) -> Control:
    """The :class:`Control` of a SUBSCRIBE or BYE of either version; StatusFormatError
    otherwise. A version-2 datagram is verified with ``key`` unless ``verify`` is False (a
    publisher without a key, which cannot verify and publishes unsigned)."""
    h = _open(data, key, verify=verify)
    if h.mtype not in (MSG_SUBSCRIBE, MSG_BYE):
        raise StatusFormatError(f"message type {h.mtype} is not SUBSCRIBE (1) or BYE (3)")
    want = _CONTROL_SIZE if h.version == VERSION else _CONTROL_SIZE2
    if len(data) != want:
        raise StatusFormatError(f"control datagram of {len(data)} bytes, expected {want}")
    return Control(h.mtype, h.seq, h.nonce, h.version == SIGNED_VERSION and verify, data[6])


def decode_control(data: bytes) -> tuple[int, int]:
    """(kind, seq) of an unsigned (version 1) SUBSCRIBE or BYE; StatusFormatError
    otherwise (:func:`read_control` reads both versions)."""
    c = read_control(data, verify=False)
    if len(data) != _CONTROL_SIZE:
        raise StatusFormatError(f"control datagram of {len(data)} bytes, expected "
                                f"{_CONTROL_SIZE}")
    return c.kind, c.seq


# -- SYSTEM: the monitor's system description ------------------------------------------
_SYSTEM_HEAD = struct.Struct("<QI")     # system_id, length of the compressed document
#: Largest compressed document sent (a UDP datagram holds at most 65 507 bytes).
MAX_SYSTEM_BYTES = 60_000
#: What a subscriber reads of one datagram: the largest UDP payload, so a SYSTEM datagram
#: (its document up to MAX_SYSTEM_BYTES) arrives whole (a short read truncated a per-link
#: system's and its tag failed).
_RECV_BYTES = 65_535


@dataclass(frozen=True)
class SystemMessage:
    """One SYSTEM datagram: seq, system_id (as in every STATUS), text (the JSON document of
    dualarm.logs.LogSystem.text(); :meth:`log_system` builds it), signed (version 2, its
    tag verified), nonce (the viewer session it is addressed to; 0 unsigned)."""

    seq: int
    system_id: int
    text: str
    signed: bool = False
    nonce: int = 0

    def log_system(self):
        """The dualarm.logs.LogSystem of the document (dualarm.logs.LogFormatError if it
        is not a valid one)."""
        from dualarm.logs import parse_log_system

        return parse_log_system(self.text, where="the monitor's SYSTEM datagram")


def _system_blob(text: str) -> bytes:
    blob = zlib.compress(text.encode("utf-8"), 9)
    if len(blob) > MAX_SYSTEM_BYTES:
        raise ValueError(f"the system description is {len(blob)} bytes compressed, more "
                         f"than {MAX_SYSTEM_BYTES} for one datagram")
    return blob


def _seal_system(seq: int, sid: int, blob: bytes, *, key: bytes | None = None,
                 nonce: int = 0, epoch: int = 0) -> bytes:
    seq = int(seq) & (2**64 - 1)
    tail = _SYSTEM_HEAD.pack(int(sid), len(blob)) + blob
    if key is None:
        return _seal(_HEADER.pack(MAGIC, VERSION, MSG_SYSTEM, 0, 0, seq) + tail)
    head = _HEADER2.pack(MAGIC, SIGNED_VERSION, MSG_SYSTEM, 0, 0, seq,
                         int(nonce) & (2**64 - 1), int(epoch) & _U32, 0)
    return _seal(head + tail, key)


def encode_system(seq: int, sid: int, text: str, *, key: bytes | None = None,
                  nonce: int = 0) -> bytes:
    """The SYSTEM datagram of a system document (``text``) whose STATUS id is ``sid``:
    version 1 (CRC) without ``key``, version 2 signed and addressed to ``nonce`` with it."""
    return _seal_system(seq, sid, _system_blob(text), key=key, nonce=nonce)


def decode_system(data: bytes, *, key: bytes | None = None) -> SystemMessage:
    """Inverse of :func:`encode_system`; StatusFormatError on any malformed datagram (with
    ``key`` only a signed one whose tag verifies, as :func:`decode_status`)."""
    h = _open(data, key)
    if key is not None and h.version == VERSION:
        raise StatusFormatError("unsigned SYSTEM datagram (version 1) refused: this viewer "
                                "verifies the stream with the status key", "unsigned")
    if h.mtype != MSG_SYSTEM:
        raise StatusFormatError(f"message type {h.mtype} is not SYSTEM ({MSG_SYSTEM})")
    start = h.size + _SYSTEM_HEAD.size
    if len(data) < start + h.trailer:
        raise StatusFormatError(f"SYSTEM of {len(data)} bytes, at least {start + h.trailer}")
    sid, n = _SYSTEM_HEAD.unpack_from(data, h.size)
    if len(data) != start + n + h.trailer:
        raise StatusFormatError(f"SYSTEM of {len(data)} bytes, expected "
                                f"{start + n + h.trailer} for a {n}-byte document")
    try:
        text = zlib.decompress(data[start:start + n]).decode("utf-8")
    except (zlib.error, UnicodeDecodeError) as exc:
        raise StatusFormatError(f"SYSTEM document cannot be read: {exc}") from None
    return SystemMessage(seq=h.seq, system_id=sid, text=text,
                         signed=h.version == SIGNED_VERSION, nonce=h.nonce)


def message_type(data: bytes) -> int:
    """The type byte of a datagram's header (0 if too short; not checked)."""
    return data[5] if len(data) > 5 else 0


_NAN7 = (math.nan,) * 7
_STATE_CODE = {s: i for i, s in enumerate(STATES)}
_FAULT_CODE = {f: i for i, f in enumerate(FAULTS)}


_ND = len(DROP_REASONS)
_NF = len(FAULTS) - 1
# the whole STATUS but its CRC/tag, packed in one call (the publisher's path): version 1
# (16-byte header) and version 2 (32-byte header with nonce and epoch)
_FULL = struct.Struct("<4sBBBBQ" + _BODY.format[1:] + f"{_ND + _NF}I")
_FULL2 = struct.Struct("<4sBBBBQQII" + _BODY.format[1:] + f"{_ND + _NF}I")
_U32 = 0xFFFFFFFF
_GET_DROPS = operator.itemgetter(*DROP_REASONS)
_GET_FAULTS = operator.itemgetter(*FAULTS[1:])


def _counts(drops: dict, faults: dict) -> tuple:
    """The 25 u32 counts: C-speed lookups when every key is there (the server's dicts),
    saturated at 2**32 - 1."""
    try:
        c = _GET_DROPS(drops) + _GET_FAULTS(faults)
    except KeyError:
        c = tuple(drops.get(r, 0) for r in DROP_REASONS) + \
            tuple(faults.get(f, 0) for f in FAULTS[1:])
    if max(c) > _U32 or min(c) < 0:
        c = tuple(min(max(int(v), 0), _U32) for v in c)
    return c


def _encode(seq, t, tick, sid, ql, qr, d, dc, df, kl, kr, pair, state, fault, received,
            dropped, send_errors, recv_errors, lost, drops, faults, *, signed: bool = False,
            epoch: int = 0, elements=None) -> bytes:
    """The STATUS without its CRC (version 1) or tag (``signed``: version 2, nonce 0 at
    bytes 16..23 for the caller to fill in per subscriber); ``elements`` (a per-link
    system's closest links) sets FLAG_ELEMENTS and follows the counts."""
    valid = (1 if ql is not None else 0) | (2 if qr is not None else 0)
    fields = (t, tick, sid, *(_NAN7 if ql is None else ql), *(_NAN7 if qr is None else qr),
              d, dc, df, kl, kr, pair[0], pair[1], _STATE_CODE[state], _FAULT_CODE[fault],
              valid, _ND, _NF, 0, received, dropped, send_errors & _U32, recv_errors & _U32,
              lost & _U32, *_counts(drops, faults))
    flags, tail = 0, b""
    if elements is not None:
        flags, tail = FLAG_ELEMENTS, _ELEMENTS.pack(*_elements(elements))
    if signed:
        return _FULL2.pack(MAGIC, SIGNED_VERSION, MSG_STATUS, flags, 0,
                           seq & 0xFFFFFFFFFFFFFFFF, 0, epoch & _U32, 0, *fields) + tail
    return _FULL.pack(MAGIC, VERSION, MSG_STATUS, flags, 0, seq & 0xFFFFFFFFFFFFFFFF,
                      *fields) + tail


def _elements(elements) -> tuple[int, int]:
    """(left, right) element indices as i8 values: -1 (unknown) for anything out of range."""
    out = []
    for v in elements:
        i = int(v)
        out.append(i if -1 <= i <= 127 else -1)
    return out[0], out[1]


def _sign_for(body: bytes, nonce: int, key: bytes) -> bytes:
    """A version-2 STATUS body addressed to the viewer of ``nonce``, with its tag."""
    b = bytearray(body)
    _NONCE.pack_into(b, 16, nonce)
    return bytes(b) + _tag(key, b)


def encode_status(s: Status, *, key: bytes | None = None) -> bytes:
    """The STATUS datagram of ``s`` (drops in DROP_REASONS order, fault counts in FAULTS
    order without the empty reason): version 1 (CRC) without ``key``; version 2 signed
    with ``key`` (the status key), carrying ``s.nonce`` and ``s.epoch``."""
    body = _encode(int(s.seq), float(s.t), int(s.tick), int(s.system_id),
                   None if s.q_left is None else [float(v) for v in s.q_left],
                   None if s.q_right is None else [float(v) for v in s.q_right],
                   float(s.d), float(s.dc), float(s.df), float(s.stiffness_left),
                   float(s.stiffness_right), (int(s.pair[0]), int(s.pair[1])), s.state,
                   s.fault, int(s.received), int(s.dropped), int(s.send_errors),
                   int(s.recv_errors), int(s.stream_lost), s.drops or {}, s.faults or {},
                   signed=key is not None, epoch=int(s.epoch), elements=s.elements)
    if key is None:
        return _seal(body)
    return _sign_for(body, int(s.nonce) & 0xFFFFFFFFFFFFFFFF, key)


def decode_status(data: bytes, *, key: bytes | None = None) -> Status:
    """Inverse of :func:`encode_status`; StatusFormatError on any malformed datagram.

    Without ``key`` only version 1 (unsigned) is read (version 2: reason "signed"); with
    ``key`` only version 2 whose tag verifies (version 1: reason "unsigned"; a bad tag:
    "signature"). The nonce and the (epoch, seq) order are the subscriber's to check.
    """
    h = _open(data, key)
    if key is not None and h.version == VERSION:
        raise StatusFormatError("unsigned status datagram (version 1) refused: this viewer "
                                "verifies the stream with the status key", "unsigned")
    if h.mtype != MSG_STATUS:
        raise StatusFormatError(f"message type {h.mtype} is not STATUS (2)")
    flags = data[6]
    tail = _ELEMENTS.size if flags & FLAG_ELEMENTS else 0
    need = h.size + _BODY.size + h.trailer + tail
    if len(data) < need:
        raise StatusFormatError(f"STATUS of {len(data)} bytes, at least {need}")
    v = _BODY.unpack_from(data, h.size)
    t, tick, sid = v[0], v[1], v[2]
    ql, qr = v[3:10], v[10:17]
    d, dc, df, kl, kr = v[17:22]
    pl, pr, state, fault, valid, nd, nf, _res, received, dropped, se, re_, lost = v[22:]
    if len(data) != need + 4 * (nd + nf):
        raise StatusFormatError(f"STATUS of {len(data)} bytes, expected "
                                f"{need + 4 * (nd + nf)} for {nd} drop and {nf} fault counts"
                                + (" and the closest links" if tail else ""))
    if state >= len(STATES):
        raise StatusFormatError(f"unknown state code {state}")
    if fault >= len(FAULTS):
        raise StatusFormatError(f"unknown fault code {fault}")
    counts = struct.unpack_from(f"<{nd + nf}I", data, h.size + _BODY.size)
    drops = {r: c for r, c in zip(DROP_REASONS, counts[:nd], strict=False)}
    faults = {f: c for f, c in zip(FAULTS[1:], counts[nd:], strict=False) if c}
    elements = None
    if tail:
        elements = _ELEMENTS.unpack_from(data, h.size + _BODY.size + 4 * (nd + nf))
        if min(elements) < -1:
            raise StatusFormatError(f"element index {min(elements)} below -1")
    return Status(seq=h.seq, t=t, tick=tick, system_id=sid,
                  q_left=tuple(ql) if valid & 1 else None,
                  q_right=tuple(qr) if valid & 2 else None, d=d, dc=dc, df=df,
                  stiffness_left=kl, stiffness_right=kr, pair=(pl, pr),
                  state=STATES[state], fault=FAULTS[fault], received=received,
                  dropped=dropped, drops=drops, faults=faults, send_errors=se,
                  recv_errors=re_, stream_lost=lost, signed=h.version == SIGNED_VERSION,
                  epoch=h.epoch, nonce=h.nonce, elements=elements)


def _floats(q):
    return q.tolist() if hasattr(q, "tolist") else list(q)


class StatusPublisher:
    """Monitor side of the stream: its own non-blocking UDP socket, at most ``rate`` Hz.

    Parameters
    ----------
    address : (host, port)
        Where viewers send SUBSCRIBE; port 0 picks a free one (see :attr:`address`).
    rate : float, Hz
        At most this many STATUS datagrams per second per subscriber (1..1000, default 50).
    allow_remote : bool
        A non-loopback ``address`` raises ValueError unless this is True.
    system : DualArmSystem, dualarm.logs.LogSystem or None
        Its :func:`system_id` goes into every STATUS (None: 0, unknown) and its
        description into the SYSTEM datagrams.
    key : bytes or None
        The status key (the key file's ``status`` line): the stream is signed (version 2),
        and only signed SUBSCRIBE/BYE datagrams are obeyed (others count in ``bad``).
        None: unsigned (version 1); SUBSCRIBEs of either version are obeyed.

    :meth:`offer` is the only call the server's loop makes, once per tick.
    """

    def __init__(self, address: tuple[str, int] = ("127.0.0.1", 0), *,
                 rate: float = DEFAULT_RATE, allow_remote: bool = False, system=None,
                 key: bytes | None = None) -> None:
        if key is not None and (not isinstance(key, bytes) or len(key) < 16):
            raise ValueError("Expected the status `key` to be bytes of length >= 16")
        self._key = key
        if not isinstance(rate, (int, float)) or not math.isfinite(rate) or \
                not 1 <= rate <= 1000:
            raise ValueError(f"Expected the status `rate` in 1..1000 Hz, got {rate!r}")
        try:
            host, port = address[0], int(address[1])
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"Expected the status address as (host, port), got "
                             f"{address!r}") from None
        if not 0 <= port < 65536:
            raise ValueError(f"Expected the status port in 0..65535, got {port}")
        from dualarm.service.server import is_loopback  # the monitor's own rule

        if not is_loopback(host) and not allow_remote:
            raise ValueError(f"status stream host {host!r} is not a loopback address: pass "
                             "allow_remote=True (CLI: --allow-remote) to publish elsewhere")
        self.period_ns = int(1e9 / rate)
        self._init_system(system)
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        self._next_ns = 0
        self._next_control_ns = 0
        self._lease_ns = int(LEASE * 1e9)
        self.subscribers: dict = {}   # address -> ns of the last SUBSCRIBE
        self._nonces: dict = {}       # address -> its session nonce (version 2)
        self.seq = 0
        self.sent = 0
        self.lost = 0
        self.refused = 0
        self.bad = 0

    def _init_system(self, system) -> None:
        """system_id of the STATUS datagrams and the compressed SYSTEM document."""
        from dualarm.logs import as_log_system

        rec = as_log_system(system)
        self.system_id = system_id(rec.system) if rec is not None else 0
        #: The STATUS carries the closest links (FLAG_ELEMENTS): a per-link system.
        self.elements = rec is not None and rec.system.model == "per-link"
        self._system_blob = _system_blob(rec.text()) if rec is not None else b""
        self._want_system: set = set()   # subscribers that get the SYSTEM next
        self._next_system_ns = 0
        self.systems_sent = 0
        self.system_seq = 0

    def _send_systems(self, now_ns: int, epoch: int) -> None:
        """The SYSTEM to the subscribers that are new or asked, and to all of them every
        SYSTEM_PERIOD (signed and addressed like the STATUS)."""
        if not self._system_blob:
            return
        if now_ns >= self._next_system_ns:
            self._next_system_ns = now_ns + int(SYSTEM_PERIOD * 1e9)
            self._want_system.update(self.subscribers)
        if not self._want_system:
            return
        self.system_seq += 1   # SYSTEM datagrams are numbered apart from the STATUS
        data = None
        for addr in self._want_system:
            if addr not in self.subscribers:
                continue
            if data is None or self._key is not None:
                data = _seal_system(self.system_seq, self.system_id, self._system_blob,
                                    key=self._key, nonce=self._nonces.get(addr, 0),
                                    epoch=epoch)
            try:
                self._sock.sendto(data, addr)
                self.systems_sent += 1
            except OSError:
                self.lost += 1
        self._want_system.clear()

    def offer(self, now_ns: int, server, result, q_left, q_right) -> None:
        """Called once per tick by the server: publish if a period has passed.

        Parameters
        ----------
        now_ns : int, ns (time.perf_counter_ns of the tick)
        server : the MonitorServer (read only: ``ticks``, ``receiver``, ``faults``,
            ``send_errors``, ``recv_errors``, ``system.threshold`` (the df sent when
            ``result.threshold`` is missing), if present)
        result : dualarm.monitor.TickResult of the tick
        q_left, q_right : (7,) rad or None
        """
        if now_ns < self._next_ns:
            return
        self._next_ns = now_ns + self.period_ns
        self._publish(now_ns, server, result, q_left, q_right)

    def _read_control(self, now_ns: int) -> None:
        subs = self.subscribers
        for _ in range(32):   # bounded: a flood cannot hold the loop
            try:
                data, addr = self._sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            try:
                c = read_control(data, key=self._key, verify=self._key is not None)
            except StatusFormatError:
                self.bad += 1
                continue
            if self._key is not None and not c.signed:
                self.bad += 1       # an unsigned SUBSCRIBE/BYE to a signed stream
                continue
            if c.kind == MSG_BYE:
                if self._key is None or self._nonces.get(addr) == c.nonce:
                    subs.pop(addr, None)
                    self._nonces.pop(addr, None)
            elif addr in subs or len(subs) < MAX_SUBSCRIBERS:
                if addr not in subs or c.flags & FLAG_WANT_SYSTEM:
                    self._want_system.add(addr)
                subs[addr] = now_ns
                self._nonces[addr] = c.nonce
            else:
                self.refused += 1
        for a in [a for a, t in subs.items() if now_ns - t > self._lease_ns]:
            del subs[a]
            self._nonces.pop(a, None)

    @property
    def signed(self) -> bool:
        """True when the stream is signed (a status key was given)."""
        return self._key is not None

    def _publish(self, now_ns: int, server, result, q_left, q_right) -> None:
        if now_ns >= self._next_control_ns:   # SUBSCRIBE/BYE: read at most 10 times a second
            self._next_control_ns = now_ns + 100_000_000
            self._read_control(now_ns)
        if not self.subscribers:
            return
        rc = getattr(server, "receiver", None)
        sys_ = getattr(server, "system", None)
        self.seq += 1
        key = self._key
        body = _encode(
            self.seq, float(result.t), int(getattr(server, "ticks", 0)), self.system_id,
            None if q_left is None else _floats(q_left),
            None if q_right is None else _floats(q_right),
            result.distance, result.clearance,
            _threshold(result, sys_), result.stiffness_left,
            result.stiffness_right, result.pair, result.state, result.fault,
            int(getattr(rc, "received", 0)), int(getattr(rc, "dropped", 0)),
            int(getattr(server, "send_errors", 0)), int(getattr(server, "recv_errors", 0)),
            self.lost, getattr(rc, "drops", None) or {}, getattr(server, "faults", None) or {},
            signed=key is not None, epoch=int(getattr(server, "epoch", 0) or 0),
            elements=getattr(result, "elements", (-1, -1)) if self.elements else None)
        data = _seal(body) if key is None else None
        for addr in self.subscribers:
            if key is not None:
                data = _sign_for(body, self._nonces.get(addr, 0), key)
            try:
                self._sock.sendto(data, addr)
                self.sent += 1
            except OSError:   # full buffer, gone viewer (ICMP), ...: lost, never waited for
                self.lost += 1
        self._send_systems(now_ns, int(getattr(server, "epoch", 0) or 0))

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()


def _threshold(result, system) -> float:
    """The tick's df (m): the policy's (speed-aware: varies), else the system's, else NaN."""
    df = getattr(result, "threshold", None)
    if df is not None and math.isfinite(float(df)):
        return float(df)
    return float(system.threshold) if system is not None else math.nan


class StatusSubscriber:
    """Viewer side: subscribes to a monitor's status stream and returns the latest STATUS.

    Parameters
    ----------
    address : (host, port)   the monitor's status address (``dualarm monitor --publish``)
    renew : float, s         a SUBSCRIBE goes out this often (default 1 s; lease LEASE s)
    key : bytes or None      the status key: only signed STATUS datagrams addressed to this
                             subscriber's session (its nonce), with an (epoch, seq) above
                             the last accepted, are returned; None: unsigned ones only

    Refused datagrams are counted by reason in :attr:`drops` ("format", "unsigned",
    "signed", "signature", "nonce", "old"). :meth:`poll` never raises on network trouble:
    it returns None and sets :attr:`error` to a one-line description (e.g. nothing
    listening at the address, or why the datagrams that came were refused). The monitor's
    SYSTEM datagrams (checked like a STATUS) are kept in :attr:`system_message` (the
    newest); while the newest STATUS names a system_id that no SYSTEM has described, the
    SUBSCRIBE renewals ask for it (FLAG_WANT_SYSTEM).
    """

    def __init__(self, address: tuple[str, int], *, renew: float = 1.0,
                 key: bytes | None = None) -> None:
        if key is not None and (not isinstance(key, bytes) or len(key) < 16):
            raise ValueError("Expected the status `key` to be bytes of length >= 16")
        host, port = address[0], int(address[1])
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"cannot resolve the monitor host {host!r}: {exc.strerror}"
                             ) from None
        fam, _, _, _, sa = infos[0]
        self.address = (host, port)
        self._key = key
        #: This viewer session's nonce (u64, non-zero), sent in every signed SUBSCRIBE.
        self.nonce = secrets.randbits(64) | 1
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        self._sock.connect(sa)   # connected: ICMP "port unreachable" reaches us
        self._renew_ns = int(renew * 1e9)
        self._next_ns = 0
        self._seq = 0
        self._last: tuple[int, int] | None = None   # (epoch, seq) of the last accepted
        self.error = ""
        self.bad = 0
        self.last_refusal = ""
        self.drops: dict[str, int] = {}
        self.received = 0
        self.last: Status | None = None
        self.last_ns = 0
        self.system_message: SystemMessage | None = None

    @property
    def verifies(self) -> bool:
        """True when this subscriber checks signatures (it has the status key)."""
        return self._key is not None

    def _subscribe(self, now_ns: int) -> None:
        if now_ns < self._next_ns:
            return
        self._next_ns = now_ns + self._renew_ns
        self._seq += 1
        sm, st = self.system_message, self.last
        want = st is not None and st.system_id != 0 and (sm is None
                                                          or sm.system_id != st.system_id)
        try:
            self._sock.send(encode_control(MSG_SUBSCRIBE, self._seq, key=self._key,
                                           nonce=self.nonce,
                                           flags=FLAG_WANT_SYSTEM if want else 0))
        except OSError as exc:
            self.error = self._why(exc)

    def _why(self, exc: OSError) -> str:
        h, p = self.address
        if isinstance(exc, ConnectionRefusedError):
            return (f"nothing is publishing at {h}:{p} (connection refused): start "
                    f"`dualarm monitor --publish {h}:{p}`")
        return f"cannot reach the monitor's status stream at {h}:{p}: {exc.strerror or exc}"

    def _refuse(self, reason: str, why: str) -> None:
        self.bad += 1
        self.drops[reason] = self.drops.get(reason, 0) + 1
        self.error = f"refused a STATUS datagram from {self.address[0]}:" \
                     f"{self.address[1]}: {why}"
        self.last_refusal = why

    def _judge(self, data: bytes) -> Status | None:
        try:
            st = decode_status(data, key=self._key)
        except StatusFormatError as exc:
            self._refuse(exc.reason, str(exc))
            return None
        if st.signed:
            if st.nonce != self.nonce:
                self._refuse("nonce", "it is not addressed to this viewer session (another "
                                      "nonce): a replay of an earlier session")
                return None
            if self._last is not None and (st.epoch, st.seq) <= self._last:
                if st.epoch < self._last[0]:
                    why = (f"its monitor epoch {st.epoch} is below the current "
                           f"{self._last[0]} (a replay, or a monitor restarted with a lower "
                           "epoch: restart the viewer)")
                else:
                    why = "its seq is not above the last one (a replay or reordering)"
                self._refuse("old", why)
                return None
            self._last = (st.epoch, st.seq)
        return st

    def poll(self, timeout: float = 0.0) -> Status | None:
        """Renew the subscription when due; wait up to ``timeout`` s for datagrams and return
        the newest STATUS accepted (None if none arrived)."""
        import select

        now = time.perf_counter_ns()
        self._subscribe(now)
        newest = None
        deadline = now + int(timeout * 1e9)
        while True:
            wait = max(0.0, (deadline - time.perf_counter_ns()) / 1e9) if newest is None \
                else 0.0
            r, _, _ = select.select((self._sock,), (), (), wait)
            if not r:
                break
            try:
                data = self._sock.recv(_RECV_BYTES)   # a SYSTEM datagram: up to 60 kB
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                self.error = self._why(exc)
                break
            if message_type(data) == MSG_SYSTEM:
                self._take_system(data)
                continue
            st = self._judge(data)
            if st is None:
                continue
            newest = st   # the last to arrive is the newest (loopback does not reorder)
            self.received += 1
            self.error = ""
        if newest is not None:
            self.last = newest
            self.last_ns = time.perf_counter_ns()
        return newest

    def _take_system(self, data: bytes) -> None:
        """Keep a SYSTEM datagram that passes the checks of a STATUS (signature, nonce)."""
        try:
            msg = decode_system(data, key=self._key)
        except StatusFormatError as exc:
            self._refuse(exc.reason, f"(a SYSTEM datagram) {exc}")
            return
        if msg.signed and msg.nonce != self.nonce:
            self._refuse("nonce", "a SYSTEM datagram not addressed to this viewer session")
            return
        self.system_message = msg

    def close(self) -> None:
        """Send BYE (best effort) and close the socket."""
        try:
            self._sock.send(encode_control(MSG_BYE, self._seq + 1, key=self._key,
                                           nonce=self.nonce))
        except OSError:
            pass
        self._sock.close()
