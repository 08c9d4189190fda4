"""The closest links of a per-link system in the service's outputs: the StateCommand's flag
bit 2 (asked for per arm), the monitor's log (``link_pair``), the status stream; and every
output of a key-segment system, or of a controller that does not ask, byte for byte as
without them."""

from __future__ import annotations

import hmac
import math
import struct
import time

import numpy as np
import pytest

from dualarm.distance.system import DualArmSystem
from dualarm.geometry.presets import preset
from dualarm.logs import LINK_PAIR, LOG_COLUMNS, LogWriter, read_log
from dualarm.monitor import TickResult
from dualarm.service import Client
from dualarm.service import protocol as P
from dualarm.service import status_stream as S
from dualarm.service._logproc import _append
from dualarm.service.engine import Engine
from dualarm.service.logrow import RECORD, LogRow, pack_row, unpack_records
from tests.support import ROOT, server_in_thread

LINKS = preset("iiwa7-links").system
PAPER = DualArmSystem.paper()
DOC = ROOT / "docs" / "reference" / "protocol.md"
QL = [1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0]
VL = [0.1, -0.05, 0.02, 0.0, 0.3, -0.2, 0.01]
QR = [-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28]
DOC_KEYS = P.ArmKeys(bytes(range(32)), bytes(range(32, 64)))


def _doc_blocks(section: str) -> list[bytes]:
    """The hex dumps (offset, bytes, 3 spaces, comment) of one section of protocol.md."""
    text = DOC.read_text().split(section)[1].split("\n## ")[0]
    blocks = text.split("```")[1::2]
    return [bytes.fromhex("".join("".join(line.split("   ")[0].split()[1:])
                                  for line in b.strip().splitlines())) for b in blocks]


# -- the wire ------------------------------------------------------------------------------
def test_worked_example_of_the_closest_links():
    js, cmd = _doc_blocks("## The closest links (flag bit 2, per-link systems)")
    assert js == P.encode_joint_state(arm="right", seq=17, epoch=1765700003, t=8.5, q=QR,
                                      key=DOC_KEYS, want_elements=True)
    assert js[7] == P.FLAG_ELEMENTS == 0x04
    assert js[-16:] == hmac.digest(DOC_KEYS.right, js[:-16], "sha256")[:16]
    (plain,) = _doc_blocks("## Worked example (version 2, asymmetric)")[1:2]
    assert js[:7] + js[8:144] == plain[:7] + plain[8:144]  # only the flag (and the tag)
    msg = P.JointStateReceiver.for_system(LINKS, keys=DOC_KEYS).accept(js)
    assert isinstance(msg, P.JointState) and msg.want_elements and msg.qdot is None
    ref = LINKS.min_distance(np.array(QL), np.array(QR))
    c = P.decode(cmd, keys=DOC_KEYS.only("right"))
    assert isinstance(c, P.StateCommand) and c.elements == (8, 3)
    assert c.elements == tuple(int(v) for v in ref.elements)
    assert LINKS.element_names[0][8] == "handle" and LINKS.element_names[1][3] == \
        "lbr_link_3"
    assert c.pair == tuple(int(v) for v in ref.pair) == (3, 1)
    assert math.isclose(c.distance, float(ref.distance), abs_tol=1e-12)
    assert math.isclose(c.clearance, float(ref.clearance), abs_tol=1e-12)
    assert c.clearance < c.threshold == 0.2 and c.state == "detected"
    assert (c.stiffness_left, c.stiffness_right) == (3000.0, 3000.0)
    assert c.force == (0.0, 0.0, 0.0) and (c.tick, c.seq, c.t) == (1234, 9, 100.125)
    again = P.encode_state_command(
        arm="right", seq=9, epoch=1765700100, t=100.125, distance=c.distance,
        clearance=c.clearance, threshold=0.2, stiffness_left=3000.0, stiffness_right=3000.0,
        t_echo=8.5, seq_left=42, seq_right=17, tick=1234, pair=(3, 1), state="detected",
        trigger="right", key=DOC_KEYS, elements=(8, 3))
    assert again == cmd
    verdict = P.TickVerdict(1765700100, 100.125, c.distance, c.clearance, 0.2, 3000.0, 3000.0,
                            42, 17, 1234, (3, 1), "detected", "", "right")
    assert P.pack_state_command(verdict, 1, 9, 8.5, DOC_KEYS.right, (8, 3)) == cmd
    # without the links: bytes 109..111 zero, flags 0
    bare = P.pack_state_command(verdict, 1, 9, 8.5, DOC_KEYS.right)
    assert bare[7] == 0 and bare[109:112] == b"\0\0\0" and bare[:7] == cmd[:7]
    assert P.decode(bare, keys=DOC_KEYS.only("right")).elements is None


def test_version_1_carries_the_links_too_and_drops_what_it_must():
    kw = dict(arm="left", seq=1, epoch=1, t=0.0, distance=0.3, clearance=0.1,
              threshold=0.2, stiffness_left=1.0, stiffness_right=1.0, t_echo=0.0,
              seq_left=0, seq_right=0, tick=1, pair=(2, 2), state="safe", trigger="left")
    one = P.encode_state_command(**kw, elements=(-1, 12))
    assert len(one) == P.COMMAND_SIZE and one[7] == P.FLAG_ELEMENTS
    assert P.decode(one).elements == (-1, 12)
    assert P.encode_state_command(**kw) == P.encode_state_command(**kw, elements=None)
    with pytest.raises(ValueError, match="`elements`"):
        P.encode_state_command(**kw, elements=(0, 128))

    def resealed(b: bytearray) -> bytes:
        b = bytes(b[:-4])
        return b + struct.pack("<I", __import__("zlib").crc32(b))

    base = bytearray(one)
    for pos, val, why in ((109, 0xFE, "element -2"), (111, 1, "byte 111"),
                          (7, P.FLAG_ELEMENTS | 0x02, "an unknown flag bit")):
        bad = bytearray(base)
        bad[pos] = val
        assert P.decode(resealed(bad)).reason == "flags", why
    bad = bytearray(base)
    bad[7] = 0   # links without the flag
    assert P.decode(resealed(bad)).reason == "flags"
    # a JointState with flag bit 2 is accepted; bit 1 stays unknown
    js = P.encode_joint_state(arm="left", seq=1, epoch=1, t=0.0, q=[0.0] * 7,
                              want_elements=True)
    assert js[7] == P.FLAG_ELEMENTS and P.decode(js).want_elements
    bad = bytearray(js)
    bad[7] = 0x02
    assert P.decode(resealed(bad)).reason == "flags"


def _engine_answers(system, want: dict, keys):
    """Both arms' answers of an engine fed fixed joint states at fixed times."""
    eng = Engine(system, timeout=1.0, idle=5.0, keys=keys)
    out = []
    rng = np.random.default_rng(5)
    t = 1_000_000_000
    for k in range(1, 9):
        for side in ("left", "right"):
            q = rng.uniform(-1.0, 1.0, 7)
            data = P.encode_joint_state(arm=side, seq=k, epoch=3, t=k * 0.01, q=q,
                                        key=keys, want_elements=want[side])
            t += 1_000_000
            o = eng.on_datagram(data, t, addr=(side, 1))
            out.append((o.result, dict(o.answers)))
    return out


@pytest.mark.parametrize("keys", [P.generate_keys(), None], ids=["v2", "v1"])
def test_engine_sends_the_links_only_to_the_arm_that_asked(keys):
    asked = _engine_answers(LINKS, {"left": True, "right": False}, keys)
    never = _engine_answers(LINKS, {"left": False, "right": False}, keys)
    dec = {"keys": keys} if keys is not None else {}
    seen = set()
    for (res, a), (_, b) in zip(asked, never, strict=True):
        assert a.keys() == b.keys()
        assert a.get(("right", 1)) == b.get(("right", 1))  # it did not ask: same bytes
        m = P.decode(a[("left", 1)], **dec)
        assert m.elements == res.elements and m.pair == res.pair
        seen.add(m.elements)
        bare = P.decode(b[("left", 1)], **dec)
        assert bare.elements is None and b[("left", 1)][109:112] == b"\0\0\0"
        n = len(b[("left", 1)]) - (16 if keys is not None else 4)
        x, y = a[("left", 1)], b[("left", 1)]
        assert x[:7] + x[8:109] + x[111:n] == y[:7] + y[8:109] + y[111:n]  # the rest equal
    assert (-1, -1) in seen and len(seen) > 2   # a fault (missing_right) first, then links


def test_a_key_segment_system_answers_a_request_with_the_same_bytes():
    keys = P.generate_keys()
    asked = _engine_answers(PAPER, {"left": True, "right": True}, keys)
    never = _engine_answers(PAPER, {"left": False, "right": False}, keys)
    assert [a for _, a in asked] == [b for _, b in never]


def test_client_asks_and_gets_the_links_from_a_live_per_link_monitor(tmp_path):
    keys = P.generate_keys()
    path = tmp_path / "monitor.csv"
    got = []
    with server_in_thread(LINKS, listen=("127.0.0.1", 0), timeout=0.5, keys=keys,
                          log=path, status_interval=None) as srv, \
            Client("left", srv.address, key=keys, want_elements=True) as left, \
            Client("right", srv.address, key=keys) as right:
        rng = np.random.default_rng(2)
        for _ in range(6):
            for c in (left, right):
                c.send_joint_state(rng.uniform(-1.0, 1.0, 7))
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    m = c.receive(0.05)
                    if m is not None and (m.seq_left if c is left else m.seq_right) == c.seq:
                        got.append((c.arm, m))
                        break
    mine = [m for arm, m in got if arm == "left"]
    theirs = [m for arm, m in got if arm == "right"]
    assert len(mine) == 6 and len(theirs) == 6
    assert all(m.elements is not None for m in mine)
    assert all(m.elements is None for m in theirs)
    # the monitor's log names the same links
    log = read_log(path)
    assert log.present[len(LOG_COLUMNS)] == LINK_PAIR
    row = {int(x): i for i, x in enumerate(log.extra["tick"])}
    names = LINKS.element_names
    for m in mine:
        i = row[m.tick]
        want = "" if min(m.elements) < 0 else \
            f"{names[0][m.elements[0]]}-{names[1][m.elements[1]]}'"
        assert log.link_pair[i] == want
    assert any(log.link_pair != "")


# -- the monitor's log ---------------------------------------------------------------------
def _records(elements):
    rows = []
    for k, el in enumerate(elements, start=1):
        rows.append(pack_row(LogRow(
            tick=k, t=k * 1e-3, q_left=(0.1,) * 7, q_right=(-0.1,) * 7, d=0.3, dc=0.15,
            pair=(2, 3), state="detected", stiffness_left=3000.0, stiffness_right=3000.0,
            fault="", seq_left=k, seq_right=k, epoch_left=1, epoch_right=2,
            t_sent_left=0.5, t_sent_right=0.25, trigger="left", threshold=0.2,
            force_left=(0.0, 0.0, 0.0), force_right=(0.0, 0.0, 0.0), elements=el),
            1500))
    return unpack_records(b"".join(rows))


EXTRA = ("tick", "trigger", "seq_left", "seq_right", "epoch_left", "epoch_right",
         "t_sent_left", "t_sent_right", "latency_us", "held")


def test_the_record_carries_the_links():
    recs = _records([(5, 6), (-1, -1)])
    assert [r.elements for r in recs] == [(5, 6), (-1, -1)]
    # a row built without elements is unknown: -1
    row = LogRow(tick=1, t=0.0, q_left=None, q_right=None, d=math.nan, dc=math.nan,
                 pair=(-1, -1), state="fault", stiffness_left=3000.0,
                 stiffness_right=3000.0, fault="missing_left", seq_left=0, seq_right=0,
                 epoch_left="", epoch_right="", t_sent_left=math.nan,
                 t_sent_right=math.nan, trigger="right", threshold=0.2,
                 force_left=(0.0, 0.0, 0.0), force_right=(0.0, 0.0, 0.0))
    data = pack_row(row, -1)
    assert len(data) == RECORD.size and unpack_records(data)[0].elements == (-1, -1)


@pytest.mark.parametrize("which", ["links", "paper"])
def test_log_writer_process_names_the_links_of_a_per_link_system(tmp_path, which):
    system = LINKS if which == "links" else PAPER
    path = tmp_path / "m.csv"
    recs = _records([(5, 6), (-1, -1), (0, 7)])
    with LogWriter(path, extra_columns=EXTRA, system=system) as w:
        failed, err = _append(w, system, recs, lambda exc: None)
    assert failed == 0 and err == ""
    header = path.read_text().splitlines()[1].split(",")
    log = read_log(path)
    if which == "links":
        assert header == [*LOG_COLUMNS, LINK_PAIR, *EXTRA]
        assert list(log.link_pair) == ["lbr_link_5-lbr_link_6'", "",
                                       "lbr_link_0-lbr_link_7'"]
    else:
        assert header == [*LOG_COLUMNS, *EXTRA]  # the schema alone, as always
        assert set(log.link_pair) == {""}
    assert list(log.pair[:, 0]) == [2, 2, 2]


# -- the status stream ---------------------------------------------------------------------
def _status(**kw):
    base = dict(seq=4, t=1.25, tick=99, system_id=7, q_left=(0.1,) * 7, q_right=None,
                d=0.3, dc=0.16, df=0.2, stiffness_left=3000.0, stiffness_right=3000.0,
                pair=(2, 3), state="detected", fault="", received=10, dropped=1,
                drops={"tag": 1}, faults={"time": 2})
    base.update(kw)
    return S.Status(**base)


@pytest.mark.parametrize("key", [None, bytes(range(32))], ids=["v1", "v2"])
def test_status_carries_the_links_after_the_counts(key):
    plain = S.encode_status(_status(), key=key)
    linked = S.encode_status(_status(elements=(5, -1)), key=key)
    assert len(plain) == (336 if key is None else 364)  # as documented (docs/guides/view.md)
    assert len(linked) == len(plain) + 2 and plain[6] == 0 and linked[6] == S.FLAG_ELEMENTS
    body_end = len(plain) - (4 if key is None else 16)
    assert linked[:6] == plain[:6] and linked[7:body_end] == plain[7:body_end]
    assert linked[body_end:body_end + 2] == struct.pack("<bb", 5, -1)
    assert S.decode_status(plain, key=key).elements is None
    assert S.decode_status(linked, key=key).elements == (5, -1)
    # a reader that ignores the flag (the layout without it) refuses the datagram by its
    # length: it never reads the links as something else
    with pytest.raises(S.StatusFormatError, match="bytes, expected"):
        S.decode_status(_reseal(linked, key, flags=0), key=key)
    with pytest.raises(S.StatusFormatError, match="and the closest links"):
        S.decode_status(_reseal(plain, key, flags=S.FLAG_ELEMENTS), key=key)


def _reseal(data: bytes, key: bytes | None, *, flags: int) -> bytes:
    """``data`` with header flags ``flags`` and its CRC/tag recomputed."""
    import zlib

    n = 4 if key is None else 16
    b = bytearray(data[:len(data) - n])
    b[6] = flags
    b = bytes(b)
    return b + (struct.pack("<I", zlib.crc32(b)) if key is None else P.tag(key, b))


class _Server:
    ticks = 3
    epoch = 0


def test_publisher_of_a_per_link_system_sends_the_links():
    for system, want in ((LINKS, (4, 6)), (PAPER, None)):
        pub = S.StatusPublisher(("127.0.0.1", 0), system=system)
        sub = S.StatusSubscriber(pub.address)
        try:
            res = TickResult(t=0.5, distance=0.3, clearance=0.1, pair=(2, 3),
                             state="detected", stiffness_left=3000.0,
                             stiffness_right=3000.0, threshold=0.2, elements=(4, 6))
            sub.poll(0.0)          # SUBSCRIBE
            end = time.monotonic() + 10
            st = None
            now = 0
            while st is None and time.monotonic() < end:
                now += 10**9
                pub.offer(now, _Server(), res, [0.0] * 7, [0.0] * 7)
                st = sub.poll(0.05)
            assert st is not None and st.elements == want and st.pair == (2, 3)
        finally:
            sub.close()
            pub.close()


def test_frame_of_a_status_names_the_links_of_the_same_system():
    from dualarm.view.frames import frame_from_status
    from dualarm.view.page import ViewPage

    st = _status(q_left=tuple(QL), q_right=tuple(QR), elements=(7, 3))
    fr = frame_from_status(st, LINKS)
    assert fr.link_pair == "lbr_link_7-lbr_link_3'" and fr.pair_name == "CD-D'E'"
    assert "closest pair: lbr_link_7-lbr_link_3' (key segments CD-D'E')" in \
        ViewPage._details_md(fr)
    assert frame_from_status(st, LINKS, same_system=False).link_pair == "#7-#3'"
    handle = frame_from_status(_status(q_left=tuple(QL), q_right=tuple(QR), elements=(8, 3)),
                               LINKS)
    assert handle.link_pair == "handle-lbr_link_3'"
    assert frame_from_status(st, PAPER).link_pair == "#7-#3'"
    assert frame_from_status(_status(elements=(-1, -1)), LINKS).link_pair == ""
    bare = frame_from_status(_status(), PAPER)
    assert bare.link_pair == "" and "closest pair: CD-D'E'  \n" in ViewPage._details_md(bare)

