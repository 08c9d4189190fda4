"""The wire protocol: layouts, round trips, every drop reason, sequence/epoch rules, fuzz."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualarm.distance.system import DualArmSystem
from dualarm.service import protocol as P
from tests.support import ROOT

SYSTEM = DualArmSystem.paper()
Q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7]


def js(**kw) -> bytes:
    args = {"arm": "left", "seq": 1, "epoch": 7, "t": 1.5, "q": Q}
    args.update(kw)
    return P.encode_joint_state(**args)


def reseal(b: bytes | bytearray) -> bytes:
    b = bytearray(b)
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))
    return bytes(b)


def patched(off: int, value: int, data: bytes | None = None) -> bytes:
    b = bytearray(data or js())
    b[off] = value
    return reseal(b)


def receiver() -> P.JointStateReceiver:
    return P.JointStateReceiver.for_system(SYSTEM)


# -- layout and round trips -----------------------------------------------------------------
def test_sizes_and_header_layout():
    assert P.HEADER_SIZE == 32
    assert P.JOINT_STATE_SIZE == 148
    assert P.COMMAND_SIZE == 116
    d = js(seq=0x0102030405060708, epoch=0x0A0B0C0D, t=2.0)
    assert d[:4] == b"DARM"
    assert d[4] == 1 and d[5] == 1 and d[6] == 0 and d[7] == 0
    assert d[8:16] == bytes([8, 7, 6, 5, 4, 3, 2, 1])          # little-endian uint64
    assert d[16:20] == bytes([0x0D, 0x0C, 0x0B, 0x0A])          # little-endian uint32
    assert d[20:24] == b"\0\0\0\0"
    assert struct.unpack_from("<d", d, 24)[0] == 2.0
    assert struct.unpack_from("<7d", d, 32) == tuple(Q)
    assert struct.unpack_from("<I", d, 144)[0] == zlib.crc32(d[:144])


def test_joint_state_round_trip_with_and_without_velocity():
    m = P.decode(js(arm="right", seq=42, epoch=9, t=3.25))
    assert isinstance(m, P.JointState)
    assert (m.arm, m.seq, m.epoch, m.t, m.q, m.qdot) == ("right", 42, 9, 3.25, tuple(Q), None)
    v = [0.01 * i for i in range(7)]
    m = P.decode(js(qdot=v))
    assert m.qdot == tuple(v)
    assert js(qdot=v)[7] == P.FLAG_VELOCITY


def test_state_command_round_trip():
    kw = dict(arm="right", seq=5, epoch=11, t=9.5, distance=0.3, clearance=0.16,
              threshold=0.2, stiffness_left=3000.0, stiffness_right=3000.0, t_echo=9.4,
              seq_left=17, seq_right=18, tick=35, pair=(2, 3), state="detected", fault="",
              trigger="right")
    m = P.decode(P.encode_state_command(**kw))
    assert isinstance(m, P.StateCommand)
    for k, v in kw.items():
        assert getattr(m, k) == v, k
    assert m.stiffness == 3000.0 and not m.safe
    nan = P.decode(P.encode_state_command(**{**kw, "distance": math.nan,
                                             "clearance": math.nan, "pair": (-1, -1),
                                             "state": "fault", "fault": "stale_left"}))
    assert math.isnan(nan.distance) and nan.pair == (-1, -1) and nan.fault == "stale_left"


def test_encode_rejects_bad_arguments_by_name():
    with pytest.raises(ValueError, match="`arm`"):
        js(arm="middle")
    with pytest.raises(ValueError, match="`q`"):
        js(q=[0.0] * 6)
    with pytest.raises(ValueError, match="`seq`"):
        js(seq=-1)
    with pytest.raises(ValueError, match="`epoch`"):
        js(epoch=1 << 32)
    with pytest.raises(ValueError, match="`state`"):
        P.encode_state_command(arm="left", seq=1, epoch=1, t=0.0, distance=0, clearance=0,
                               threshold=0, stiffness_left=1, stiffness_right=1, t_echo=0,
                               seq_left=0, seq_right=0, tick=1, state="fine",
                               trigger="left")


# -- every drop reason ----------------------------------------------------------------------
def _bad_datagrams() -> dict[str, bytes]:
    good = js()
    cmd = P.encode_state_command(arm="left", seq=1, epoch=1, t=0.0, distance=0, clearance=0,
                                 threshold=0.2, stiffness_left=1, stiffness_right=1,
                                 t_echo=0, seq_left=0, seq_right=0, tick=1, state="safe",
                                 trigger="left")
    flipped = bytearray(good)
    flipped[40] ^= 0x01
    return {
        "short": good[:35],
        "magic": b"XARM" + good[4:],
        "version": patched(4, 2),
        "type": patched(5, 77),
        "long": reseal(good[:-4] + b"\0" * 8),
        "crc": bytes(flipped),
        "arm": patched(6, 2),
        "flags": patched(7, 0x02),
        "nonfinite": js(q=[math.nan, *Q[1:]]),
        "limit": js(q=[3.0, *Q[1:]]),
        "cmd_to_server": cmd,
        "short_of_type": good[:100],
        "inf_time": js(t=math.inf),
        "inf_velocity": js(qdot=[math.inf] * 7),
        "reserved": reseal(good[:20] + b"\1\0\0\0" + good[24:]),
    }


EXPECTED = {"short": "short", "magic": "magic", "version": "version", "type": "type",
            "long": "long", "crc": "crc", "arm": "arm", "flags": "flags",
            "nonfinite": "nonfinite", "limit": "limit", "cmd_to_server": "type",
            "short_of_type": "short", "inf_time": "nonfinite", "inf_velocity": "nonfinite",
            "reserved": "flags"}


@pytest.mark.parametrize("case", sorted(EXPECTED))
def test_each_bad_datagram_gets_its_reason(case):
    rc = receiver()
    out = rc.accept(_bad_datagrams()[case])
    assert isinstance(out, P.Drop) and out.reason == EXPECTED[case]
    assert rc.drops[EXPECTED[case]] == 1 and rc.dropped == 1
    assert rc.tracks["left"].epoch is None and rc.tracks["left"].accepted == 0


def test_sequence_and_epoch_rules():
    rc = receiver()
    assert isinstance(rc.accept(js(seq=10, epoch=1)), P.JointState)   # first: any seq
    assert rc.accept(js(seq=10, epoch=1)).reason == "duplicate"
    assert rc.accept(js(seq=9, epoch=1)).reason == "old"
    assert isinstance(rc.accept(js(seq=13, epoch=1)), P.JointState)
    assert rc.tracks["left"].gaps == 2
    # the right arm has its own numbering
    assert isinstance(rc.accept(js(arm="right", seq=1, epoch=1)), P.JointState)
    # restart: a new epoch is accepted even with a lower seq, and retires the old one
    assert isinstance(rc.accept(js(seq=1, epoch=2)), P.JointState)
    assert rc.tracks["left"].restarts == 1
    assert rc.accept(js(seq=14, epoch=1)).reason == "old_epoch"
    assert rc.accept(js(seq=1, epoch=2)).reason == "duplicate"
    assert rc.accept(js(seq=0, epoch=2)).reason == "old"
    assert isinstance(rc.accept(js(seq=2, epoch=2)), P.JointState)
    assert rc.tracks["left"].accepted == 4 and rc.tracks["left"].seq == 2
    assert rc.drops["duplicate"] == 2 and rc.drops["old"] == 2 and rc.drops["old_epoch"] == 1
    assert rc.received == rc.dropped + 5


def test_limit_tolerance_and_limits_from_the_system():
    rc = receiver()
    up = float(SYSTEM.left.upper[0])
    assert isinstance(rc.accept(js(q=[up + 5e-7, *Q[1:]])), P.JointState)
    assert rc.accept(js(seq=2, q=[up + 1e-5, *Q[1:]])).reason == "limit"
    with pytest.raises(ValueError, match="`lower`"):
        P.JointStateReceiver(np.zeros(7), np.zeros((2, 7)))


# -- fuzz -----------------------------------------------------------------------------------
FUZZ = settings(max_examples=400, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=400))
def test_fuzz_random_bytes_never_raise_and_are_counted(data):
    rc = receiver()
    out = rc.accept(data)
    assert isinstance(out, (P.Drop, P.JointState))
    assert rc.received == 1
    assert rc.dropped == (1 if isinstance(out, P.Drop) else 0)
    if isinstance(out, P.Drop):
        assert out.reason in P.DROP_REASONS
        assert rc.tracks["left"].epoch is None and rc.tracks["right"].epoch is None
    assert isinstance(P.decode(data), (P.Drop, P.JointState, P.StateCommand))


_valid = st.builds(
    lambda arm, seq, epoch, t, q, v: js(arm=arm, seq=seq, epoch=epoch, t=t, q=q, qdot=v),
    st.sampled_from(["left", "right"]), st.integers(0, 2**64 - 1), st.integers(0, 2**32 - 1),
    st.floats(-1e9, 1e9), st.lists(st.floats(-2.0, 2.0), min_size=7, max_size=7),
    st.none() | st.lists(st.floats(-10, 10), min_size=7, max_size=7))


@FUZZ
@given(_valid, st.integers(0, 147), st.integers(1, 255))
def test_fuzz_any_single_byte_change_is_dropped(data, pos, xor):
    b = bytearray(data)
    b[pos] ^= xor
    rc = receiver()
    out = rc.accept(bytes(b))
    assert isinstance(out, P.Drop)  # CRC32 detects every single-byte error
    assert rc.drops[out.reason] == 1


@FUZZ
@given(st.lists(st.tuples(_valid, st.sampled_from(["keep", "cut", "grow", "flip", "dup"]),
                          st.integers(0, 500)), min_size=1, max_size=30))
def test_fuzz_mutated_streams_keep_counts_and_state_consistent(items):
    rc = receiver()
    accepted = 0
    for data, how, k in items:
        if how == "cut":
            data = data[:k % len(data)]
        elif how == "grow":
            data = data + bytes([k % 256]) * (1 + k % 9)
        elif how == "flip":
            b = bytearray(data)
            b[k % len(b)] ^= 0x40
            data = bytes(b)
        sends = [data, data] if how == "dup" else [data]
        for d in sends:
            before = {a: (t.epoch, t.seq, t.accepted) for a, t in rc.tracks.items()}
            out = rc.accept(d)
            after = {a: (t.epoch, t.seq, t.accepted) for a, t in rc.tracks.items()}
            if isinstance(out, P.Drop):
                assert before == after  # a drop never changes state
            else:
                accepted += 1
                assert after[out.arm] == (out.epoch, out.seq, before[out.arm][2] + 1)
    assert rc.received == rc.dropped + accepted
    assert sum(t.accepted for t in rc.tracks.values()) == accepted


DOC = ROOT / "docs" / "reference" / "protocol.md"


def _doc_blocks(section: str) -> list[bytes]:
    """The hex dumps (offset, bytes, 3 spaces, comment) of one section of protocol.md."""
    text = DOC.read_text().split(section)[1].split("\n## ")[0]
    blocks = text.split("```")[1::2]
    return [bytes.fromhex("".join("".join(line.split("   ")[0].split()[1:])
                                  for line in b.strip().splitlines())) for b in blocks]


def test_worked_example_of_docs_protocol_md():
    d = P.encode_joint_state(arm="left", seq=1, epoch=0x12345678, t=0.5,
                             q=[0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7])
    (block,) = _doc_blocks("## Version 1 example")
    assert block == d
    assert d[-4:].hex() == "99d92e52" and zlib.crc32(d[:-4]) == 0x522ED999
    assert zlib.crc32(b"123456789") == 0xCBF43926  # CRC-32/ISO-HDLC check value


def test_fast_command_packer_equals_the_checked_encoder():
    kw = dict(arm="right", seq=3, epoch=5, t=1.0, distance=0.3, clearance=0.16,
              threshold=0.2, stiffness_left=100.0, stiffness_right=3000.0, t_echo=0.9,
              seq_left=1, seq_right=2, tick=4, pair=(1, 3), state="fault",
              fault="stale_left", trigger="watchdog")
    verdict = P.TickVerdict(epoch=5, t=1.0, distance=0.3, clearance=0.16, threshold=0.2,
                            stiffness_left=100.0, stiffness_right=3000.0, seq_left=1,
                            seq_right=2, tick=4, pair=(1, 3), state="fault",
                            fault="stale_left", trigger="watchdog")
    fast = P.pack_state_command(verdict, arm_id=1, seq=3, t_echo=0.9, key=None)
    assert fast == P.encode_state_command(**kw)


def test_asymmetric_v2_worked_example_of_docs_protocol_md():
    """Different poses, velocities on one arm, per-arm stiffness and force, v2 tags; d, dc
    and the pair agree with the model (so a swapped field cannot pass)."""
    import hmac

    keys = P.ArmKeys(bytes(range(32)), bytes(range(32, 64)))
    ql = [1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0]
    vl = [0.1, -0.05, 0.02, 0.0, 0.3, -0.2, 0.01]
    qr = [-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28]
    left, right, cmd = _doc_blocks("## Worked example (version 2, asymmetric)")
    assert left == P.encode_joint_state(arm="left", seq=42, epoch=1765700000, t=12.25, q=ql,
                                        qdot=vl, key=keys)
    assert right == P.encode_joint_state(arm="right", seq=17, epoch=1765700003, t=8.5, q=qr,
                                         key=keys)
    assert left[-16:] == hmac.digest(keys.left, left[:-16], "sha256")[:16]
    assert right[-16:] == hmac.digest(keys.right, right[:-16], "sha256")[:16]
    rc = P.JointStateReceiver.for_system(SYSTEM, keys=keys)
    ml, mr = rc.accept(left), rc.accept(right)
    assert ml.qdot == tuple(vl) and mr.qdot is None and ml.q == tuple(ql)
    ref = SYSTEM.min_distance(np.array(ql), np.array(qr))
    c = P.decode(cmd, keys=keys.only("right"))
    assert isinstance(c, P.StateCommand) and c.arm == "right" and c.version == 2
    assert c.distance == float(ref.distance) and c.clearance == float(ref.clearance)
    assert math.isclose(c.clearance, c.distance - 0.14, abs_tol=1e-15)
    assert c.pair == tuple(int(x) for x in ref.pair) == (3, 1)
    assert c.threshold == SYSTEM.threshold == 0.2 and c.state == "detected"
    assert c.clearance < c.threshold
    assert (c.stiffness_left, c.stiffness_right, c.stiffness) == (3000.0, 1500.0, 1500.0)
    assert c.force_left == (0.0, 0.0, 0.0) and c.force == (1.5, -2.0, 0.25)
    assert (c.t_echo, c.seq_left, c.seq_right, c.tick, c.trigger) == (8.5, 42, 17, 1234,
                                                                       "right")
    assert (c.seq, c.epoch, c.t) == (9, 1765700100, 100.125)
    assert isinstance(P.decode(cmd, keys=keys.only("left")), P.Drop)  # not the left key
