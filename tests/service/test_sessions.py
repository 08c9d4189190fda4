"""Sessions across restarts, the epoch file, wrong-key diagnostics, the module layout.

docs/reference/protocol.md: *Sequence numbers and epochs*, *The monitor's epoch file*, *What a
controller checks*, *Diagnosing a wrong key*.
"""

from __future__ import annotations

import io
import os
import socket
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.service import Client
from dualarm.service import epochs as E
from dualarm.service import protocol as P
from tests.support import ROOT, server_in_thread

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
QL = np.array([1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0])
QR = np.array([-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28])


# -- the module layout ----------------------------------------------------------------------
@pytest.mark.parametrize("stmt", ["import dualarm.service.protocol",
                                  "from dualarm.service import Client",
                                  "import dualarm.service.wire, dualarm.service.keys, "
                                  "dualarm.service.epochs, dualarm.service.receiver"])
def test_the_robot_side_imports_load_neither_numba_nor_the_monitor(stmt):
    code = (f"import sys\n{stmt}\n"
            "print(sorted(m for m in ('numba', 'dualarm.monitor', 'dualarm.monitor.monitor')"
            " if m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_protocol_re_exports_the_four_modules():
    from dualarm.service import keys, receiver, wire

    assert P.decode is wire.decode and P.TickVerdict is wire.TickVerdict
    assert P.load_keys is keys.load_keys and P.ArmKeys is keys.ArmKeys
    assert P.JointStateReceiver is receiver.JointStateReceiver
    assert P.new_epoch is E.new_epoch and P.EpochFile is E.EpochFile
    assert all(hasattr(P, n) for n in P.__all__)


def test_zero_forces_go_on_the_wire_as_plus_zero():
    """The paper policy commands no force; the monitor negates the left force for the right
    arm (-0.0): every answer must still carry +0.0, as in the worked example."""
    from dualarm.service.engine import Engine

    e = Engine(SYSTEM, "paper", timeout=0.5, epoch=7, keys=KEYS)
    e.on_datagram(P.encode_joint_state(arm="left", seq=1, epoch=3, t=0.0, q=QL, key=KEYS), 0,
                  ("a", 1))
    out = e.on_datagram(P.encode_joint_state(arm="right", seq=1, epoch=3, t=0.0, q=QR,
                                             key=KEYS), 1000, ("a", 2))
    assert len(out.answers) == 2
    for _addr, data in out.answers:
        assert data[112:160] == bytes(48)              # six +0.0 doubles, no sign bit
    v = P.TickVerdict(1, 0.0, 0.3, 0.1, 0.2, 100.0, 100.0, 1, 1, 1, (1, 1), "safe", "",
                      "left", (-0.0, 0.0, -0.0), (-0.0, -0.0, -0.0))
    assert P.pack_state_command(v, arm_id=0, seq=1, t_echo=0.0, key=KEYS.left)[112:160] == \
        bytes(48)
    c = P.encode_state_command(arm="left", seq=1, epoch=1, t=0.0, distance=0.3, clearance=0.1,
                               threshold=0.2, stiffness_left=1.0, stiffness_right=1.0,
                               t_echo=0.0, seq_left=1, seq_right=1, tick=1, state="safe",
                               trigger="left", force_right=(-0.0, -0.0, -0.0), key=KEYS)
    assert c[112:160] == bytes(48)


# -- the epoch rule and the epoch file -------------------------------------------------------
def test_new_epoch_is_the_unix_time_or_last_plus_one():
    now = int(time.time())
    a = E.new_epoch("test-role-a")
    b = E.new_epoch("test-role-a")
    assert now <= a <= now + 2 and b == max(int(time.time()), a + 1)
    ahead = now + 100_000                               # a clock stepped back by a day
    assert E.new_epoch("test-role-b", after=ahead) == ahead + 1
    with pytest.raises(ValueError, match="largest value"):
        E.new_epoch("test-role-c", after=0xFFFFFFFF)


def test_the_epoch_file_never_reuses_or_lowers_the_server_epoch(tmp_path):
    path = tmp_path / "keys.epochs"
    f1 = E.EpochFile(path)
    assert (f1.server, f1.marks) == (0, {"left": None, "right": None})
    e1 = f1.next_server_epoch()
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert E.EpochFile(path).server == e1
    # two more runs, each in its own process (no memory but the file), within a second
    code = ("import sys; from dualarm.service.epochs import EpochFile; "
            "print(EpochFile(sys.argv[1]).next_server_epoch())")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    runs = [int(subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                               text=True, timeout=120, env=env, check=True).stdout)
            for _ in range(2)]
    assert e1 < runs[0] < runs[1]
    # a run after the wall clock was stepped back (the last epoch is a day ahead of it)
    future = int(time.time()) + 86_400
    path.write_text(f"server {future}\nleft 5 9\n")
    os.chmod(path, 0o600)
    f3 = E.EpochFile(path)
    assert f3.marks == {"left": (5, 9), "right": None}
    assert f3.next_server_epoch() == future + 1
    assert E.EpochFile(path).marks["left"] == (5, 9)      # kept when rewritten


@pytest.mark.parametrize(("text", "match"), [
    ("server x\n", "line 1: expected `server EPOCH`"),
    ("server 1\nserver 2\n", "line 2"),
    ("left 1\n", "line 1"),
    ("right 1 2 3\n", "line 1"),
    ("left -1 2\n", "line 1"),
    (f"server {2**32}\n", "line 1"),
    ("# c\n\nmiddle 1 2\n", "line 3"),
])
def test_a_malformed_epoch_file_is_a_one_line_error(tmp_path, text, match):
    path = tmp_path / "e"
    path.write_text(text)
    os.chmod(path, 0o600)
    with pytest.raises(ValueError, match=match) as ei:
        E.EpochFile(path)
    assert "\n" not in str(ei.value) and str(path) in str(ei.value)


def test_a_group_writable_epoch_file_is_refused_and_the_cli_says_so(tmp_path, capsys):
    keyfile = P.write_keys(tmp_path / "keys", KEYS)
    ep = tmp_path / "keys.epochs"
    ep.write_text("server 1\n")
    os.chmod(ep, 0o664)
    with pytest.raises(ValueError, match="writable by group or others"):
        E.EpochFile(ep)
    assert main(["monitor", "--key-file", str(keyfile), "--listen", "127.0.0.1:0",
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "epoch file" in err and "chmod 600" in err and err.count("\n") == 1
    assert main(["monitor", "--protocol", "1", "--epoch-file", str(ep), "--listen",
                 "127.0.0.1:0"]) == 2
    assert "--epoch-file belongs to protocol 2" in capsys.readouterr().err


def test_carried_over_marks_judge_replays_as_before_the_restart():
    rc = P.JointStateReceiver.for_system(SYSTEM, keys=KEYS,
                                         marks={"left": (100, 5), "right": None})

    def js(seq, epoch=100, arm="left"):
        return P.encode_joint_state(arm=arm, seq=seq, epoch=epoch, t=0.0, q=QL, key=KEYS)

    assert rc.accept(js(4)).reason == "old"
    assert rc.accept(js(5)).reason == "duplicate"
    assert rc.accept(js(3, epoch=99)).reason == "old_epoch"
    assert isinstance(rc.accept(js(6)), P.JointState)        # the arm goes on, same epoch
    assert rc.tracks["left"].restarts == 0 and rc.tracks["left"].accepted == 1
    assert isinstance(rc.accept(js(1, epoch=101)), P.JointState)   # or restarts
    assert rc.tracks["left"].restarts == 1
    assert isinstance(rc.accept(js(1, arm="right")), P.JointState)  # no mark: first
    assert rc.marks() == {"left": (101, 1), "right": (100, 1)}


def test_the_epoch_file_follows_the_receiver_and_keeps_the_final_marks(tmp_path):
    path = tmp_path / "ep"
    ef = E.EpochFile(path)
    ef.next_server_epoch()
    marks = {"left": None, "right": None}
    ef.follow(lambda: dict(marks), period=3600.0, poll=0.01)
    marks["left"] = (7, 1)                    # a new epoch: written without waiting
    end = time.monotonic() + 30
    while E.EpochFile(path).marks["left"] != (7, 1) and time.monotonic() < end:
        time.sleep(0.01)
    assert E.EpochFile(path).marks["left"] == (7, 1)
    marks["left"] = (7, 900)                  # only the seq: at most every `period` ...
    marks["right"] = (3, 4)
    ef.close()                                # ... and at close
    assert E.EpochFile(path).marks == {"left": (7, 900), "right": (3, 4)}


# -- a real server restarted with its epoch file -------------------------------------------
def serving(epoch_file, **kw):
    return server_in_thread(SYSTEM, listen=("127.0.0.1", 0), timeout=0.5, keys=KEYS,
                            status_interval=None, epoch_file=epoch_file, **kw)


def _wait(cond, what: str, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def _record_a_run(srv, n: int) -> list[bytes]:
    """Two genuine arms exchange ``n`` joint states each with ``srv``; returns every
    datagram they sent, as an eavesdropper on the link would have recorded them."""
    sent = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        for seq in range(1, n + 1):
            for arm, q, epoch in (("left", QL, 1_000_001), ("right", QR, 1_000_002)):
                d = P.encode_joint_state(arm=arm, seq=seq, epoch=epoch, t=seq * 1e-3, q=q,
                                         key=KEYS)
                s.sendto(d, srv.address)
                sent.append(d)
        _wait(lambda: srv.receiver.received == 2 * n, "the recorded run")
    return sent


def _replay(srv, recorded: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        for d in recorded:
            s.sendto(d, srv.address)
        _wait(lambda: srv.receiver.received >= len(recorded), "the replay")


def test_datagrams_recorded_in_one_run_are_dropped_after_a_restart(tmp_path):
    path = tmp_path / "keys.epochs"
    with serving(path) as srv:
        e1 = srv.epoch
        recorded = _record_a_run(srv, 20)
        assert srv.receiver.tracks["left"].accepted == 20
    assert E.EpochFile(path).marks == {"left": (1_000_001, 20), "right": (1_000_002, 20)}
    with serving(path) as srv:
        assert srv.epoch > e1                       # never reused, even within a second
        _replay(srv, recorded)
        assert srv.ticks == 0 and srv.receiver.dropped == len(recorded)
        assert srv.receiver.drops["old"] == 38 and srv.receiver.drops["duplicate"] == 2
        assert srv.receiver.tracks["left"].accepted == 0
        # the genuine arm goes on with its session (same epoch, next seq): accepted at once
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            s.sendto(P.encode_joint_state(arm="left", seq=21, epoch=1_000_001, t=1.0, q=QL,
                                          key=KEYS), srv.address)
            _wait(lambda: srv.ticks == 1, "the genuine datagram")
        assert srv.receiver.tracks["left"].restarts == 0


def test_without_an_epoch_file_a_replay_after_a_restart_is_accepted(tmp_path):
    """The limit the epoch file removes (so the test above can fail)."""
    with serving(None) as srv:
        recorded = _record_a_run(srv, 5)
    with serving(None) as srv:
        _replay(srv, recorded)
        assert srv.receiver.tracks["left"].accepted == 5 and srv.ticks == 10


def test_a_client_accepts_the_answers_of_a_restarted_server(tmp_path):
    path = tmp_path / "keys.epochs"
    with Client("left", ("127.0.0.1", 1), key=KEYS) as c:
        for _ in range(2):                          # two runs within about a second
            with serving(path) as srv:
                c.server = srv.address
                for _ in range(3):
                    seq = c.send_joint_state(QL)
                    _wait(lambda seq=seq: (m := c.receive(0.01)) is not None and
                          m.seq_left == seq, "an answer")
        assert c.drops == {} and c.received == 6


# -- wrong keys are said, on both ends ------------------------------------------------------
def test_auth_failures_are_rate_limited_per_sender():
    af = P.AuthFailures(interval=1.0, max_senders=2)
    a, b = ("10.0.0.1", 5000), ("10.0.0.2", 6000)
    for k in range(5):
        af.note(a, 0, k)
    (line,) = af.lines(10)
    assert "5 datagram(s) from 10.0.0.1:5000 claiming the left arm" in line
    assert "(5 in all)" in line and "wrong key" in line
    af.note(a, 0, 20)
    assert af.lines(500_000_000) == []              # within the second: held back
    (line,) = af.lines(1_000_000_010)
    assert "1 datagram(s) from 10.0.0.1:5000" in line and "(6 in all)" in line
    af.note(b, 1, 0)
    af.note(("10.0.0.3", 1), 1, 0)                  # beyond max_senders: grouped
    af.note(("::1", 7), 9, 0)
    lines = af.lines(3_000_000_000)
    assert any("10.0.0.2:6000 claiming the right arm" in x for x in lines)
    assert any("other senders" in x and "2 datagram(s)" in x for x in lines)
    assert af.lines(3_000_000_001) == [] and af.total == 9


def test_the_monitor_names_a_sender_with_a_wrong_key_even_when_quiet(tmp_path):
    out = io.StringIO()
    wrong = P.generate_keys()
    with serving(None, status_stream=out) as srv, \
            Client("left", srv.address, key=wrong) as stranger:
        for _ in range(30):
            stranger.send_joint_state(QL)
        _wait(lambda: srv.receiver.drops["tag"] == 30, "the drops")
        _wait(lambda: "AUTHENTICATION FAILED" in out.getvalue(), "the line")
        host, port = stranger.address
    text = out.getvalue()
    assert f"from {host}:{port} claiming the left arm" in text
    assert "[monitor" not in text                    # status lines are off (quiet)


def test_the_client_says_when_answers_fail_authentication():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fake, \
            Client("left", ("127.0.0.1", 1), key=KEYS) as c:
        fake.bind(("127.0.0.1", 0))
        c.server = fake.getsockname()
        c.send_joint_state(QL)
        _, addr = fake.recvfrom(2048)
        v = P.TickVerdict(5, 1.0, 0.3, 0.1, 0.2, 100.0, 100.0, 1, 0, 1, (1, 1), "safe", "",
                          "left")
        for seq in (1, 2, 3):
            fake.sendto(P.pack_state_command(v, arm_id=0, seq=seq, t_echo=0.0,
                                             key=P.generate_keys().left), addr)
        _wait(lambda: (c.receive(0.01), c.drops.get("tag", 0))[1] == 3, "the drops")
        assert c.no_answer_reason().startswith(
            "no valid answer: 3 answers failed authentication (wrong key?)")
    with Client("left", ("127.0.0.1", 1), key=KEYS) as c:
        assert "did not answer" in c.no_answer_reason()
        assert "does not know this arm's key" in c.no_answer_reason()


def test_feed_with_a_wrong_key_says_so_and_the_monitor_names_it(tmp_path, capsys):
    from dualarm.logs import LogWriter

    src = tmp_path / "src.csv"
    with LogWriter(src) as w:
        for k in range(30):
            w.append(t=k * 0.005, q_left=QL, q_right=QR, d=0.3, dc=0.16, state="safe",
                     stiffness_left=100.0, stiffness_right=100.0)
    wrong = P.write_keys(tmp_path / "wrong", P.generate_keys())
    out = io.StringIO()
    with serving(None, status_stream=out) as srv:
        h, p = srv.address
        assert main(["feed", "--arm", "left", "--from", str(src), "--key-file", str(wrong),
                     "--server", f"{h}:{p}", "--timeout", "0.05"]) == 1
        _wait(lambda: "AUTHENTICATION FAILED" in out.getvalue(), "the monitor's line")
    err = capsys.readouterr().err
    assert "FAULT" in err and "never answered" in err
    assert "does not know this arm's key" in err
    assert "claiming the left arm" in out.getvalue()


def test_the_servers_packer_reproduces_the_worked_answer_byte_for_byte():
    """The engine's fast path (pack_state_command with a TickVerdict) and the checked
    encoder both give the answer of docs/reference/protocol.md's worked example, +0.0 forces and
    all."""
    from tests.service.test_protocol import _doc_blocks

    keys = P.ArmKeys(bytes(range(32)), bytes(range(32, 64)))
    _left, _right, cmd = _doc_blocks("## Worked example (version 2, asymmetric)")
    d, dc = 0.23836281036902893, 0.23836281036902893 - 0.14
    v = P.TickVerdict(1765700100, 100.125, d, dc, 0.2, 3000.0, 1500.0, 42, 17, 1234, (3, 1),
                      "detected", "", "right", (-0.0, -0.0, -0.0), (1.5, -2.0, 0.25))
    assert P.pack_state_command(v, arm_id=1, seq=9, t_echo=8.5, key=keys.right) == cmd
    assert P.encode_state_command(
        arm="right", seq=9, epoch=1765700100, t=100.125, distance=d, clearance=dc,
        threshold=0.2, stiffness_left=3000.0, stiffness_right=1500.0, t_echo=8.5,
        seq_left=42, seq_right=17, tick=1234, pair=(3, 1), state="detected",
        trigger="right", force_left=(-0.0, 0.0, -0.0), force_right=(1.5, -2.0, 0.25),
        key=keys) == cmd


def test_a_failing_epoch_file_write_is_reported_and_retried(tmp_path):
    path = tmp_path / "ep"
    ef = E.EpochFile(path)
    ef.next_server_epoch()
    said = []
    marks = {"left": None, "right": None}
    ef.follow(lambda: dict(marks), period=3600.0, poll=0.01, on_error=said.append)
    path.unlink()
    path.mkdir()                               # a directory where the file goes: no write
    marks["left"] = (9, 1)
    _wait(lambda: said, "the error")
    assert "cannot write the epoch file" in said[0] and "\n" not in said[0]
    path.rmdir()                               # writable again: the new epoch is written
    _wait(lambda: path.is_file() and E.EpochFile(path).marks["left"] == (9, 1),
          "the retried write")
    ef.close()
    assert E.EpochFile(path).marks["left"] == (9, 1)
