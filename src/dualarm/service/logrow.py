"""The monitor's log row: one named record from the engine to the log writer process.

:class:`LogRow` is what :class:`dualarm.service.engine.Engine` produces for every tick
(``TickOutput.row``); the UDP server and the ROS 2 bridge hand it, with the tick's latency,
to :class:`dualarm.service.server.LogSink`, which packs it into one fixed-size binary
record (:func:`pack_row`, layout :data:`RECORD_FIELDS` defined once here) for the writer
process (:mod:`dualarm.service._logproc`), which unpacks it by name
(:func:`unpack_records`). No module reads a row or a record by position.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from dualarm.names import FAULTS
from dualarm.service.protocol import TRIGGERS, WIRE_STATES

__all__ = ["RECORD", "RECORD_FIELDS", "LogRecord", "LogRow", "pack_row", "pack_row_into",
           "unpack_records"]


class LogRow(NamedTuple):
    """One tick as logged (the log's columns, dualarm.logs schema + EXTRA_COLUMNS).

    Attributes
    ----------
    tick : int, the tick number (1, 2, ...)
    t : float, s since the server started (whole microseconds, increasing)
    q_left, q_right : (7,) rad or None (no joint state of that arm yet)
    d, dc : float, m (NaN when not judged)
    pair : (int, int), closest (left, right) segment, -1 unknown
    state : str, one of the wire states; fault : str, one of dualarm.names.FAULTS
    stiffness_left, stiffness_right : float, N/m commanded
    seq_left, seq_right : int, sequence numbers of the joint states used (0: none)
    epoch_left, epoch_right : int or "" (no joint state of that arm yet)
    t_sent_left, t_sent_right : float, s, the controllers' send times (NaN: none)
    trigger : "left", "right" or "watchdog"
    threshold : float, m, the df sent
    force_left, force_right : (3,) N, O_base, the repulsion forces sent
    held : bool, the tick is in the fault hold (the log's ``held`` column)
    elements : (int, int), the closest pair in the system's own elements
        (``TickResult.elements``: the links of a per-link system, the log's ``link_pair``),
        -1 unknown
    """

    tick: int
    t: float
    q_left: object
    q_right: object
    d: float
    dc: float
    pair: tuple
    state: str
    stiffness_left: float
    stiffness_right: float
    fault: str
    seq_left: int
    seq_right: int
    epoch_left: object
    epoch_right: object
    t_sent_left: float
    t_sent_right: float
    trigger: str
    threshold: float
    force_left: tuple
    force_right: tuple
    held: bool = False
    elements: tuple = (-1, -1)


#: The binary record, field by field (name, struct code); ``present``: bit 0 q_left,
#: bit 1 q_right; ``latency_ns``: -1 for a watchdog tick.
RECORD_FIELDS: tuple[tuple[str, str], ...] = (
    ("tick", "Q"), ("t", "d"), ("q_left", "7d"), ("q_right", "7d"), ("present", "B"),
    ("d", "d"), ("dc", "d"), ("pair_left", "b"), ("pair_right", "b"), ("state", "B"),
    ("fault", "B"), ("trigger", "B"), ("stiffness_left", "d"), ("stiffness_right", "d"),
    ("seq_left", "Q"), ("seq_right", "Q"), ("epoch_left", "I"), ("epoch_right", "I"),
    ("t_sent_left", "d"), ("t_sent_right", "d"), ("threshold", "d"), ("force_left", "3d"),
    ("force_right", "3d"), ("latency_ns", "q"), ("held", "?"), ("element_left", "h"),
    ("element_right", "h"))
RECORD = struct.Struct("<" + "".join(code for _, code in RECORD_FIELDS))
_pack_into = RECORD.pack_into


def _slices() -> dict[str, slice | int]:
    out, k = {}, 0
    for name, code in RECORD_FIELDS:
        n = int(code[:-1]) if len(code) > 1 else 1
        out[name] = slice(k, k + n) if n > 1 else k
        k += n
    return out


_AT = _slices()


class LogRecord(NamedTuple):
    """One unpacked record: the fields of :data:`RECORD_FIELDS` (codes decoded to text,
    the arrays as tuples)."""

    tick: int
    t: float
    q_left: tuple
    q_right: tuple
    has_left: bool
    has_right: bool
    d: float
    dc: float
    pair: tuple
    state: str
    fault: str
    trigger: str
    stiffness_left: float
    stiffness_right: float
    seq_left: int
    seq_right: int
    epoch_left: int
    epoch_right: int
    t_sent_left: float
    t_sent_right: float
    threshold: float
    force_left: tuple
    force_right: tuple
    latency_ns: int
    held: bool
    elements: tuple = (-1, -1)


_NAN7 = (math.nan,) * 7
_STATE_CODE = {s: i for i, s in enumerate(WIRE_STATES)}
_FAULT_CODE = {f: i for i, f in enumerate(FAULTS)}
_TRIGGER_CODE = {s: i for i, s in enumerate(TRIGGERS)}


def pack_row(row: LogRow, latency_ns: int) -> bytes:
    """The binary record (RECORD.size bytes) of a row and its latency (ns, -1: none)."""
    out = bytearray(RECORD.size)
    pack_row_into(out, 0, row, latency_ns)
    return bytes(out)


def pack_row_into(buffer, offset: int, row: LogRow, latency_ns: int) -> None:
    """:func:`pack_row` written into ``buffer`` (a writable bytes-like object, e.g. a
    bytearray block of records) at byte ``offset``: no bytes object per row."""
    # the row's fields in LogRow's order (this module defines both layouts)
    (tick, t, ql, qr, d, dc, pair, state, k_l, k_r, fault, seq_l, seq_r, ep_l, ep_r, ts_l,
     ts_r, trigger, df, f_l, f_r, held, elements) = row
    present = (1 if ql is not None else 0) | (2 if qr is not None else 0)
    _pack_into(
        buffer, offset, tick, t, *(ql if ql is not None else _NAN7),
        *(qr if qr is not None else _NAN7), present, d, dc, pair[0], pair[1],
        _STATE_CODE[state], _FAULT_CODE[fault], _TRIGGER_CODE[trigger], k_l, k_r, seq_l,
        seq_r, ep_l or 0, ep_r or 0, ts_l, ts_r, df, *f_l, *f_r, latency_ns, bool(held),
        elements[0], elements[1])


def unpack_records(data: bytes) -> list[LogRecord]:
    """The records of ``data`` (a whole number of RECORD.size bytes)."""
    a = _AT
    out = []
    for v in RECORD.iter_unpack(data):
        bits = v[a["present"]]
        out.append(LogRecord(
            tick=v[a["tick"]], t=v[a["t"]], q_left=v[a["q_left"]], q_right=v[a["q_right"]],
            has_left=bool(bits & 1), has_right=bool(bits & 2), d=v[a["d"]], dc=v[a["dc"]],
            pair=(v[a["pair_left"]], v[a["pair_right"]]), state=WIRE_STATES[v[a["state"]]],
            fault=FAULTS[v[a["fault"]]], trigger=TRIGGERS[v[a["trigger"]]],
            stiffness_left=v[a["stiffness_left"]], stiffness_right=v[a["stiffness_right"]],
            seq_left=v[a["seq_left"]], seq_right=v[a["seq_right"]],
            epoch_left=v[a["epoch_left"]], epoch_right=v[a["epoch_right"]],
            t_sent_left=v[a["t_sent_left"]], t_sent_right=v[a["t_sent_right"]],
            threshold=v[a["threshold"]], force_left=v[a["force_left"]],
            force_right=v[a["force_right"]], latency_ns=v[a["latency_ns"]],
            held=v[a["held"]], elements=(v[a["element_left"]], v[a["element_right"]])))
    return out
