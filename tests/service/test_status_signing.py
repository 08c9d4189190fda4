"""The signed status stream (version 2): a viewer with the status key shows nothing forged.

docs/guides/view.md, *The status stream*: HMAC-SHA256 tag with the key file's ``status`` key, the
viewer's session nonce echoed in every STATUS, (epoch, seq) increasing.
"""

from __future__ import annotations

import contextlib
import hmac
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.service import Client
from dualarm.service import protocol as P
from dualarm.service import status_stream as S
from tests.support import server_in_thread

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
SK = KEYS.status


def _status(**kw) -> S.Status:
    base = dict(seq=7, t=1.25, tick=1234, system_id=S.system_id(SYSTEM),
                q_left=tuple(0.1 * i for i in range(7)), q_right=None, d=0.3, dc=0.16,
                df=0.2, stiffness_left=100.0, stiffness_right=100.0, pair=(1, 2),
                state="safe", fault="", received=10, dropped=1, drops={"tag": 1},
                faults={}, nonce=0x1122334455667788, epoch=1765700100)
    base.update(kw)
    return S.Status(**base)


def test_keygen_writes_a_status_key_and_a_viewer_needs_only_that_line(tmp_path, capsys):
    path = tmp_path / "keys"
    assert main(["keygen", "--out", str(path)]) == 0
    assert "left, right and status keys" in capsys.readouterr().out
    keys = P.load_keys(path, arms=("left", "right", "status"))
    assert len({keys.left, keys.right, keys.status}) == 3 and len(keys.status) == 32
    viewer = tmp_path / "viewer"
    P.write_keys(viewer, keys.only("status"))
    v = P.load_keys(viewer, arms=("status",))
    assert (v.left, v.right, v.status) == (None, None, keys.status)
    assert repr(v) == "ArmKeys(status: hidden)"
    with pytest.raises(ValueError, match="no key for the left arm"):
        P.load_keys(viewer, arms=("left",))
    with pytest.raises(ValueError, match="no key for the status stream"):
        P.load_keys(P.write_keys(tmp_path / "arms", keys.only("left")), arms=("status",))


def test_a_signed_status_round_trips_and_its_tag_covers_every_byte():
    st = _status()
    data = S.encode_status(st, key=SK)
    assert data[:4] == b"DAST" and data[4] == S.SIGNED_VERSION == 2 and data[5] == S.MSG_STATUS
    seq, nonce, epoch, res = struct.unpack_from("<QQII", data, 8)
    assert (seq, nonce, epoch, res) == (7, st.nonce, st.epoch, 0)
    assert len(data) == len(S.encode_status(st)) - 16 - 4 + 32 + 16     # header 32, tag 16
    assert data[-16:] == hmac.digest(SK, data[:-16], "sha256")[:16]
    back = S.decode_status(data, key=SK)
    assert back.signed and (back.nonce, back.epoch, back.seq) == (st.nonce, st.epoch, 7)
    for f in ("t", "tick", "system_id", "q_left", "q_right", "d", "dc", "df", "pair", "state",
              "fault", "received", "dropped"):
        assert getattr(back, f) == getattr(st, f), f
    assert not S.decode_status(S.encode_status(st)).signed          # version 1: unsigned
    rng = np.random.default_rng(5)
    for _ in range(300):                       # any changed byte breaks the signature
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        with pytest.raises(S.StatusFormatError):
            S.decode_status(bytes(b), key=SK)


@pytest.mark.parametrize(("make", "key", "reason"), [
    (lambda: S.encode_status(_status(), key=P.generate_keys().status), SK, "signature"),
    (lambda: S.encode_status(_status()), SK, "unsigned"),
    (lambda: S.encode_status(_status(), key=SK), None, "signed"),
    (lambda: S.encode_status(_status(), key=SK)[:-1], SK, "signature"),
], ids=["another-key", "unsigned", "no-key", "cut-tag"])
def test_forged_unsigned_and_unverifiable_statuses_are_refused_by_reason(make, key, reason):
    with pytest.raises(S.StatusFormatError) as ei:
        S.decode_status(make(), key=key)
    assert ei.value.reason == reason and "\n" not in str(ei.value)


def test_control_datagrams_of_both_versions():
    c = S.read_control(S.encode_control(S.MSG_SUBSCRIBE, 3, key=SK, nonce=99), key=SK)
    assert c == S.Control(S.MSG_SUBSCRIBE, 3, 99, True)
    assert len(S.encode_control(S.MSG_BYE, 1, key=SK, nonce=1)) == 48
    with pytest.raises(S.StatusFormatError, match="signature"):
        S.read_control(S.encode_control(S.MSG_SUBSCRIBE, 3, key=P.generate_keys().status),
                       key=SK)
    # a publisher without a key cannot verify; it reads either version
    assert S.read_control(S.encode_control(S.MSG_SUBSCRIBE, 3, key=SK, nonce=5),
                          verify=False) == S.Control(S.MSG_SUBSCRIBE, 3, 5, False)
    assert S.decode_control(S.encode_control(S.MSG_BYE, 5)) == (S.MSG_BYE, 5)


@contextlib.contextmanager
def _impostor():
    """A socket at the address the viewer was given, sending what it likes."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield s
    finally:
        s.close()


def _poll_until(sub, cond, timeout: float = 20.0):
    end = time.monotonic() + timeout
    got = None
    while time.monotonic() < end:
        st = sub.poll(0.02)
        got = st or got
        if cond(st):
            return got
    raise AssertionError(f"condition not met; drops {sub.drops}, error {sub.error!r}")


def test_a_viewer_with_the_key_refuses_forged_replayed_and_unsigned_statuses():
    with _impostor() as imp:
        sub = S.StatusSubscriber(imp.getsockname(), key=SK, renew=0.05)
        try:
            sub.poll(0.0)
            data, viewer = imp.recvfrom(256)
            c = S.read_control(data, key=SK)            # the viewer's signed SUBSCRIBE
            assert c.signed and c.nonce == sub.nonce and c.kind == S.MSG_SUBSCRIBE
            mine = dict(nonce=sub.nonce, epoch=100)
            genuine = S.encode_status(_status(seq=10, **mine), key=SK)
            forged = [
                S.encode_status(_status(seq=11, **mine), key=P.generate_keys().status),
                S.encode_status(_status(seq=12, state="safe")),                  # unsigned
                S.encode_status(_status(seq=13, nonce=sub.nonce ^ 1, epoch=100), key=SK),
            ]
            imp.sendto(genuine, viewer)
            first = _poll_until(sub, lambda st: st is not None)
            assert first.signed and first.seq == 10
            for f in forged:
                imp.sendto(f, viewer)
            imp.sendto(genuine, viewer)                                           # replayed
            imp.sendto(S.encode_status(_status(seq=99, nonce=sub.nonce, epoch=99), key=SK),
                       viewer)                                   # an older monitor run
            _poll_until(sub, lambda st: sum(sub.drops.values()) >= 5)
            assert sub.drops == {"signature": 1, "unsigned": 1, "nonce": 1, "old": 2}
            assert sub.last.seq == 10                                   # nothing shown
            assert sub.error.startswith("refused a STATUS datagram")
            imp.sendto(S.encode_status(_status(seq=1, nonce=sub.nonce, epoch=101), key=SK),
                       viewer)                                   # a restarted monitor
            assert _poll_until(sub, lambda st: st is not None).epoch == 101
        finally:
            sub.close()


def test_a_recorded_status_replayed_to_a_new_viewer_session_is_refused():
    with _impostor() as imp:
        old = S.StatusSubscriber(imp.getsockname(), key=SK)
        old.poll(0.0)
        recorded = S.encode_status(_status(nonce=old.nonce, epoch=5, state="safe"), key=SK)
        old.close()
        sub = S.StatusSubscriber(imp.getsockname(), key=SK)
        try:
            sub.poll(0.0)
            while True:
                data, viewer = imp.recvfrom(256)
                if S.read_control(data, key=SK).nonce == sub.nonce:
                    break
            imp.sendto(recorded, viewer)
            _poll_until(sub, lambda st: sub.drops.get("nonce") == 1)
            assert sub.last is None and sub.received == 0
        finally:
            sub.close()


def test_a_viewer_without_the_key_reads_only_unsigned_statuses():
    with _impostor() as imp:
        sub = S.StatusSubscriber(imp.getsockname())
        try:
            sub.poll(0.0)
            data, viewer = imp.recvfrom(256)
            assert S.decode_control(data)[0] == S.MSG_SUBSCRIBE      # version 1, 20 bytes
            imp.sendto(S.encode_status(_status(), key=SK), viewer)
            imp.sendto(S.encode_status(_status(seq=8)), viewer)
            st = _poll_until(sub, lambda st: st is not None)
            assert not st.signed and st.seq == 8 and sub.drops == {"signed": 1}
            assert not sub.verifies
        finally:
            sub.close()


@contextlib.contextmanager
def _serving(pub):
    try:
        with server_in_thread(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0),
                              status_interval=None, timeout=0.5, publisher=pub) as srv:
            yield srv
    finally:
        pub.close()


def _feed(srv, stop: threading.Event) -> None:
    ql, qr = np.full(7, 0.3), np.full(7, -0.2)
    with Client("left", srv.address, key=KEYS) as cl, \
            Client("right", srv.address, key=KEYS) as cr:
        while not stop.is_set():
            cl.send_joint_state(ql)
            cr.send_joint_state(qr)
            cl.receive(0.0)
            cr.receive(0.0)
            time.sleep(0.002)


def test_a_signing_monitor_serves_only_viewers_with_the_key():
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=100.0, system=SYSTEM, key=SK)
    assert pub.signed
    stop = threading.Event()
    with _serving(pub) as srv:
        th = threading.Thread(target=_feed, args=(srv, stop), daemon=True)
        th.start()
        a = S.StatusSubscriber(pub.address, key=SK, renew=0.05)
        b = S.StatusSubscriber(pub.address, key=SK, renew=0.05)
        keyless = S.StatusSubscriber(pub.address, renew=0.05)
        wrong = S.StatusSubscriber(pub.address, key=P.generate_keys().status, renew=0.05)
        try:
            sa = _poll_until(a, lambda st: st is not None)
            sb = _poll_until(b, lambda st: st is not None)
            assert sa.signed and sa.nonce == a.nonce and sa.epoch == srv.epoch
            assert sb.nonce == b.nonce != a.nonce
            ref = SYSTEM.min_distance(np.full(7, 0.3), np.full(7, -0.2))
            last = _poll_until(a, lambda st: st is not None and st.q_right is not None)
            assert math.isclose(last.dc, float(ref.clearance), abs_tol=1e-12)
            end = time.monotonic() + 30
            while pub.bad < 2 and time.monotonic() < end:   # both SUBSCRIBEs read ...
                keyless.poll(0.02)
                wrong.poll(0.02)
            assert pub.bad >= 2 and len(pub.subscribers) == 2   # ... and refused
            assert keyless.received == 0 and wrong.received == 0
        finally:
            stop.set()
            th.join(30)
            for s in (a, b, keyless, wrong):
                s.close()


def test_the_monitor_cli_needs_a_status_key_to_publish(tmp_path, capsys):
    path = P.write_keys(tmp_path / "old", P.ArmKeys(KEYS.left, KEYS.right))   # two lines
    assert main(["monitor", "--key-file", str(path), "--listen", "127.0.0.1:0",
                 "--publish", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert "no `status` key" in err and err.count("\n") == 1


def test_keygen_copies_one_key_into_a_new_file(tmp_path, capsys):
    full = tmp_path / "keys"
    assert main(["keygen", "--out", str(full)]) == 0
    viewer = tmp_path / "viewer"
    assert main(["keygen", "--only", "status", "--from", str(full), "--out", str(viewer)]) == 0
    keys, v = P.load_keys(full), P.load_keys(viewer)
    assert (v.left, v.right, v.status) == (None, None, keys.status)
    assert oct(viewer.stat().st_mode & 0o777) == "0o600"
    left = tmp_path / "left"
    assert main(["keygen", "--only", "left", "--from", str(full), "--out", str(left)]) == 0
    assert P.load_keys(left).left == keys.left and P.load_keys(left).status is None
    capsys.readouterr()
    assert main(["keygen", "--only", "left", "--out", str(tmp_path / "x")]) == 2
    assert "--only NAME and --from FILE go together" in capsys.readouterr().err
    assert main(["keygen", "--only", "status", "--from", str(left), "--out",
                 str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "no key for the status stream" in err and keys.left.hex() not in err
    assert not (tmp_path / "y").exists()


def test_view_takes_a_key_file_only_for_a_monitor_and_needs_its_status_line(tmp_path,
                                                                            capsys):
    log = tmp_path / "none.csv"
    assert main(["view", str(log), "--key-file", str(tmp_path / "k")]) == 2
    assert "--key-file verifies the status stream of --monitor" in capsys.readouterr().err
    arms = P.write_keys(tmp_path / "arms", P.ArmKeys(KEYS.left, KEYS.right))
    assert main(["view", "--monitor", "127.0.0.1:1", "--key-file", str(arms)]) == 2
    err = capsys.readouterr().err
    assert "no key for the status stream" in err and err.count("\n") == 1


def test_a_stalled_monitor_does_not_publish_its_backlog_as_current(tmp_path):
    """Joint states queued while the monitor did not read (stopped, stalled) are judged
    on their arrival, later: those ticks are not published (a viewer shows a STATUS as
    current), the fresh ones are."""
    from dualarm.logs import read_log
    from dualarm.service import MonitorServer
    from dualarm.service.server import STATUS_MAX_AGE_NS

    log = tmp_path / "run.csv"
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=1000.0, system=SYSTEM, key=SK)
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None,
                        timeout=0.5, publisher=pub, log=log)
    ql, qr = np.full(7, 0.3), np.full(7, -0.2)
    th = threading.Thread(target=srv.serve, daemon=True)
    sub = None
    got = []
    try:
        with Client("left", srv.address, key=KEYS) as cl, \
                Client("right", srv.address, key=KEYS) as cr:
            for _ in range(20):     # queued: the server is not reading yet
                cl.send_joint_state(ql)
                cr.send_joint_state(qr)
            time.sleep(0.3)         # older than STATUS_MAX_AGE_NS when they are read
            sub = S.StatusSubscriber(pub.address, key=SK, renew=0.05)
            th.start()
            end = time.monotonic() + 30
            while len(got) < 3 and time.monotonic() < end:
                cl.send_joint_state(ql)
                cr.send_joint_state(qr)
                st = sub.poll(0.01)
                if st is not None:
                    got.append(st)
    finally:
        srv.stop()
        if th.is_alive():
            th.join(30)
        srv.close()
        pub.close()
        if sub is not None:
            sub.close()
    # the log has every tick with its latency (arrival -> answers sent): the backlog's
    # ticks are the late ones, none of them published; the fresh ones are
    rows = read_log(log)
    late = {int(k) for k, lat in zip(rows.extra["tick"], rows.extra["latency_us"],
                                     strict=True)
            if lat and float(lat) * 1e3 > STATUS_MAX_AGE_NS}
    summ = srv.summary()
    why = {k: summ[k] for k in ("ticks", "stamp_fallbacks", "status_withheld")}
    assert len(late) >= 20 and srv.status_withheld == len(late), (len(late), why)
    assert got and not {st.tick for st in got} & late, ([st.tick for st in got], why)
