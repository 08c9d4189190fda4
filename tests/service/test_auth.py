"""Protocol 2: authenticated datagrams, key files, replay protection, no key in any output."""

from __future__ import annotations

import hmac
import os
import stat
import threading
import time

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.service import Client
from dualarm.service import protocol as P
from tests.support import server_in_thread

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
Q0 = np.zeros(7)
# the two arms close together (dc 0.099 m < df 0.2 m: "detected"); the left at zero: far
QL_NEAR = np.array([1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0])
QR_NEAR = np.array([-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28])
Q_FAR = np.zeros(7)


def js(**kw) -> bytes:
    args = {"arm": "left", "seq": 1, "epoch": 100, "t": 0.5, "q": Q0, "key": KEYS}
    args.update(kw)
    return P.encode_joint_state(**args)


def receiver() -> P.JointStateReceiver:
    return P.JointStateReceiver.for_system(SYSTEM, keys=KEYS)


def retag(b: bytes | bytearray, key: bytes = KEYS.left) -> bytes:
    b = bytearray(b)
    b[-P.TAG_SIZE:] = hmac.digest(key, bytes(b[:-P.TAG_SIZE]), "sha256")[:P.TAG_SIZE]
    return bytes(b)


def test_layout_of_version_2():
    d = js()
    assert len(d) == P.JOINT_STATE_SIZE_V2 == 160 and d[4] == 2
    assert d[-16:] == hmac.digest(KEYS.left, d[:-16], "sha256")[:16]
    c = P.encode_state_command(arm="right", seq=1, epoch=1, t=0.0, distance=0.3,
                               clearance=0.1, threshold=0.2, stiffness_left=3000.0,
                               stiffness_right=3000.0, t_echo=0.0, seq_left=1, seq_right=1,
                               tick=1, state="stop", trigger="right", force_left=(1, 2, 3),
                               force_right=(4, 5, 6), key=KEYS)
    assert len(c) == P.COMMAND_SIZE_V2 == 176
    assert c[-16:] == hmac.digest(KEYS.right, c[:-16], "sha256")[:16]
    m = P.decode(c, keys=KEYS)
    assert m.state == "stop" and m.force_right == (4.0, 5.0, 6.0) and m.version == 2


def test_forged_replayed_truncated_and_wrong_key_datagrams_are_dropped_by_reason():
    rc = receiver()
    good = js(seq=5)
    assert isinstance(rc.accept(good), P.JointState)
    other = P.generate_keys()
    flipped = bytearray(js(seq=6))
    flipped[40] ^= 0x01   # q1 changed, tag kept: a forgery of the content
    cases = {
        "tag": [js(seq=7, key=other),                              # wrong key
                bytes(flipped),                                     # changed content
                js(seq=8)[:-16] + bytes(16),                        # zero tag
                js(seq=9, arm="right", key=KEYS.left)],             # the other arm's key
        "short": [js(seq=10)[:-8]],                                 # truncated tag
        "duplicate": [good],                                        # replayed
        "old": [js(seq=4)],                                         # replayed, older
        "version": [P.encode_joint_state(arm="left", seq=11, epoch=100, t=0.0, q=Q0)],
    }
    for data in (d for ds in cases.values() for d in ds):
        before = (rc.tracks["left"].seq, rc.tracks["left"].epoch, rc.tracks["left"].accepted)
        assert isinstance(rc.accept(data), P.Drop)
        assert (rc.tracks["left"].seq, rc.tracks["left"].epoch,
                rc.tracks["left"].accepted) == before
    assert {k: v for k, v in rc.drops.items() if v} == {k: len(v) for k, v in cases.items()}
    assert isinstance(rc.accept(js(seq=6)), P.JointState)  # the genuine one still passes


def test_epochs_must_increase_a_replayed_earlier_session_cannot_displace_the_arm():
    rc = receiver()
    recorded = [js(seq=s, epoch=100) for s in range(1, 4)]   # an earlier session
    for d in recorded:
        rc.accept(d)
    assert isinstance(rc.accept(js(seq=1, epoch=200)), P.JointState)  # genuine restart
    assert rc.tracks["left"].restarts == 1
    for d in recorded:  # the attacker replays the earlier session
        assert rc.accept(d).reason == "old_epoch"
    assert rc.tracks["left"].epoch == 200
    assert isinstance(rc.accept(js(seq=2, epoch=200)), P.JointState)
    # an unknown lower epoch (never seen, e.g. from before this server started) is old too
    assert rc.accept(js(seq=9, epoch=150)).reason == "old_epoch"


def test_arm_id_without_a_key_is_dropped_as_arm_and_v2_checks_are_total():
    rc = P.JointStateReceiver.for_system(SYSTEM, keys=KEYS.only("left"))
    assert rc.accept(js(arm="right")).reason == "arm"
    b = bytearray(js())
    b[6] = 5
    assert rc.accept(bytes(b)).reason == "arm"
    rng = np.random.default_rng(3)
    for _ in range(2000):
        d = bytearray(js(seq=int(rng.integers(1, 1 << 40))))
        d[int(rng.integers(len(d)))] ^= int(rng.integers(1, 256))
        assert isinstance(rc.accept(bytes(d)), P.Drop)


# -- key files --------------------------------------------------------------------------------
def test_keygen_writes_0600_and_loading_checks_permissions(tmp_path, capsys):
    path = tmp_path / "keys"
    assert main(["keygen", "--out", str(path)]) == 0
    out = capsys.readouterr()
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    keys = P.load_keys(path, arms=("left", "right"))
    for k in (keys.left, keys.right):
        assert len(k) == 32 and k.hex() not in out.out + out.err
    assert keys.left != keys.right
    assert "hidden" in repr(keys) and keys.left.hex() not in repr(keys) + str(keys)
    assert main(["keygen", "--out", str(path)]) == 2          # never overwritten
    assert "never overwritten" in capsys.readouterr().err
    assert P.load_keys(path).left == keys.left
    for mode in (0o640, 0o604, 0o644, 0o660):
        os.chmod(path, mode)
        with pytest.raises(ValueError, match="group or others") as ei:
            P.load_keys(path)
        assert keys.left.hex() not in str(ei.value)
    os.chmod(path, 0o600)
    bad = tmp_path / "bad"
    bad.write_text("left 00ff\n")
    os.chmod(bad, 0o600)
    with pytest.raises(ValueError, match="line 1"):
        P.load_keys(bad)
    one = tmp_path / "one"
    P.write_keys(one, keys.only("right"))
    with pytest.raises(ValueError, match="no key for the left arm"):
        P.load_keys(one, arms=("left",))
    with pytest.raises(TypeError):
        import pickle
        pickle.dumps(keys)


def test_a_key_shared_by_two_roles_or_a_repeated_byte_is_refused(tmp_path):
    """One key for two roles (an arm's controller could sign the other arm's joint states;
    a viewer with the status key an arm's), or an all-zero key: refused when the file is
    loaded, and the message never holds the key. The grammar (parse_keys, the same in
    Java) reads them."""
    k = "ab" * 16 + "cd" * 16
    other = "12" * 31 + "34"
    cases = {"same": (f"left {k}\nright {k}\n", "the right key of .* is its left key"),
             "status": (f"left {k}\nright {other}\nstatus {k}\n",
                        "the status key of .* is its left key"),
             "zero": (f"left {'00' * 32}\n", "the left key of .* is one byte repeated")}
    for name, (text, match) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        os.chmod(path, 0o600)
        assert P.parse_keys(text.encode()) is not None
        with pytest.raises(ValueError, match=match) as ei:
            P.load_keys(path)
        assert k not in str(ei.value)
    path = tmp_path / "good"
    path.write_text(f"left {k}\nright {other}\n")
    os.chmod(path, 0o600)
    assert P.load_keys(path).left != P.load_keys(path).right


def test_monitor_refuses_a_group_readable_key_file(tmp_path, capsys):
    path = tmp_path / "keys"
    P.write_keys(path, KEYS)
    os.chmod(path, 0o644)
    assert main(["monitor", "--key-file", str(path), "--listen", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert "chmod 600" in err and err.count("\n") == 1
    assert KEYS.left.hex() not in err and KEYS.right.hex() not in err


# -- a real server on loopback ------------------------------------------------------------
def running(tmp_path, **kw):
    return server_in_thread(SYSTEM, listen=("127.0.0.1", 0), timeout=0.5, keys=KEYS,
                            log=tmp_path / "auth.csv", status_interval=None, **kw)


def recv_seq(c: Client, arm: str, seq: int, timeout: float = 20.0) -> P.StateCommand:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.receive(0.05)
        if m is not None and getattr(m, f"seq_{arm}") == seq:
            return m
    raise AssertionError(f"no answer for {arm} seq {seq}")


def test_a_forged_datagram_from_a_second_socket_changes_nothing(tmp_path):
    wrong = P.generate_keys()
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R, \
            Client("left", srv.address, key=wrong) as stranger:
        s = L.send_joint_state(QL_NEAR)
        recv_seq(L, "left", s)
        s = R.send_joint_state(QR_NEAR)
        first = recv_seq(R, "right", s)
        assert first.state == "detected" and first.stiffness_right == 3000.0
        ref = SYSTEM.min_distance(QL_NEAR, QR_NEAR)
        assert abs(first.clearance - float(ref.clearance)) < 1e-12
        ticks, addr = srv.ticks, srv.engine._arms["left"].addr
        # the stranger claims to be the left arm far away, with a newer epoch
        stranger.restart(epoch=L.epoch + 1000)
        for _ in range(20):
            stranger.send_joint_state(Q_FAR)
        end = time.monotonic() + 20
        while srv.receiver.drops["tag"] < 20 and time.monotonic() < end:
            time.sleep(0.01)
        assert srv.receiver.drops["tag"] == 20 and srv.ticks == ticks
        assert srv.engine._arms["left"].addr == addr and stranger.receive(0.2) is None
        # the real arms go on: still "detected", the left arm is not locked out
        L.send_joint_state(QL_NEAR)
        s = R.send_joint_state(QR_NEAR)
        after = recv_seq(R, "right", s)
        assert after.seq_left == L.seq
        assert after.state == "detected" and after.clearance == first.clearance
        assert srv.receiver.tracks["left"].restarts == 0


def test_client_drops_answers_with_a_bad_tag_and_from_an_older_server_epoch():
    srv_sock = __import__("socket").socket(__import__("socket").AF_INET,
                                           __import__("socket").SOCK_DGRAM)
    srv_sock.bind(("127.0.0.1", 0))
    try:
        with Client("left", srv_sock.getsockname(), key=KEYS) as c:
            c.send_joint_state(Q0, t=0.5)
            _, addr = srv_sock.recvfrom(2048)

            def cmd(epoch, seq, key=KEYS.left):
                v = P.TickVerdict(epoch, 1.0, 0.3, 0.1, 0.2, 3000.0, 3000.0, 1, 1, seq, (1, 1),
                                  "detected", "", "left", (0.0,) * 3, (0.0,) * 3)
                return P.pack_state_command(v, arm_id=0, seq=seq, t_echo=0.5, key=key)

            srv_sock.sendto(cmd(50, 1), addr)
            assert c.receive(5.0).epoch == 50
            srv_sock.sendto(cmd(50, 2, key=P.generate_keys().left), addr)  # forged
            srv_sock.sendto(cmd(49, 9), addr)                              # old server run
            srv_sock.sendto(cmd(50, 2)[:-4], addr)                         # truncated
            srv_sock.sendto(cmd(50, 1), addr)                              # replayed
            srv_sock.sendto(cmd(51, 1), addr)                              # a new server run
            m = c.receive(5.0)
            assert m.epoch == 51 and m.seq == 1
            assert c.drops == {"tag": 1, "old_epoch": 1, "short": 1, "old": 1}
    finally:
        srv_sock.close()


def test_keys_never_reach_the_log_the_stats_or_the_console(tmp_path, capfd):
    keyfile = tmp_path / "keys"
    P.write_keys(keyfile, KEYS)
    from dualarm.service.server import MonitorServer as MS

    keys = P.load_keys(keyfile)
    srv = MS(SYSTEM, listen=("127.0.0.1", 0), timeout=0.5, keys=keys, log=tmp_path / "k.csv",
             status_interval=0.01)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    try:
        with Client("left", srv.address, key=keys) as L, \
                Client("right", srv.address, key=keys) as R:
            for _ in range(20):
                recv_seq(L, "left", L.send_joint_state(Q0))
                recv_seq(R, "right", R.send_joint_state(Q0))
            print(L, R, keys, srv.summary())
        time.sleep(0.05)
    finally:
        srv.stop()
        th.join(30)
        srv.close()
    from dualarm.cli.service import write_json

    write_json(str(tmp_path / "stats.json"), srv.summary(), overwrite=False)
    out = capfd.readouterr()
    blobs = [out.out, out.err, (tmp_path / "k.csv").read_text(),
             (tmp_path / "stats.json").read_text()]
    assert "[monitor" in out.err  # status lines were printed
    for k in (KEYS.left, KEYS.right):
        for form in (k.hex(), k.hex().upper(), repr(k)[2:-1], k.hex()[:16]):
            assert all(form not in b for b in blobs)


def test_a_key_file_that_cannot_be_written_leaves_no_file(tmp_path, monkeypatch):
    """keygen on a full disk: no empty key file is left (a rerun would refuse it as
    existing, and the monitor call it a file that holds no key)."""
    import errno

    from dualarm.service import keys as K

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(K.os, "write", full)
    with pytest.raises(OSError):
        P.write_keys(tmp_path / "keys", KEYS)
    assert not (tmp_path / "keys").exists()
