"""A real MonitorServer on loopback: watchdog, fail-safe, drops, restart, log without loss.

No timing assertions: the watchdog timeout is generous (0.2 s) and every wait is a poll
with a long deadline.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dualarm.distance.system import DualArmSystem
from dualarm.logs import read_log
from dualarm.service import Client, MonitorServer
from dualarm.service import protocol as P
from tests.service.test_protocol import EXPECTED, _bad_datagrams
from tests.support import server_in_thread

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
TIMEOUT = 0.2   # s, watchdog of the servers in these tests
K_STIFF = 3000.0
Q0 = np.zeros(7)


def running(tmp_path, **kw):
    if kw.get("protocol") != 1:
        kw.setdefault("keys", KEYS)
    return server_in_thread(SYSTEM, listen=("127.0.0.1", 0),
                            timeout=kw.pop("timeout", TIMEOUT), log=tmp_path / "service.csv",
                            status_interval=None, **kw)


def wait_for(pred, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def recv_until(client: Client, pred, timeout: float = 20.0) -> list[P.StateCommand]:
    """Commands received until one satisfies pred (or the timeout)."""
    out = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        c = client.receive(0.05)
        if c is not None:
            out.append(c)
            if pred(c):
                break
    return out


def drain(client: Client, quiet: float = 0.1) -> list[P.StateCommand]:
    out = []
    while (c := client.receive(quiet)) is not None:
        out.append(c)
    return out


def exchange(L: Client, R: Client, n: int) -> None:
    """n cycles of both arms; waits for each tick's answers so nothing goes stale."""
    for _ in range(n):
        for c in (L, R):
            s = c.send_joint_state(Q0)
            recv_until(c, lambda m, c=c, s=s: getattr(m, f"seq_{c.arm}") == s, 5.0)


def assert_fail_safe(cmd: P.StateCommand, fault: str) -> None:
    assert cmd.state == "fault" and cmd.fault == fault and not cmd.safe
    assert cmd.stiffness_left == K_STIFF and cmd.stiffness_right == K_STIFF


def test_normal_cycle_answers_both_arms(tmp_path):
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        s1 = L.send_joint_state(Q0)
        first = recv_until(L, lambda m: True)[-1]
        assert_fail_safe(first, "missing_right")  # the partner never connected
        assert first.seq_left == s1 and first.seq_right == 0 and first.trigger == "left"
        s2 = R.send_joint_state(Q0, qdot=np.ones(7))
        cl = recv_until(L, lambda m: m.seq_right == s2)[-1]
        cr = recv_until(R, lambda m: m.seq_right == s2)[-1]
        for c in (cl, cr):
            assert c.state == "safe" and c.fault == "" and c.trigger == "right"
            assert c.stiffness_left == 100.0 and c.stiffness_right == 100.0
            assert c.seq_left == s1 and c.seq_right == s2 and c.tick == 2
            assert math.isclose(c.clearance, float(SYSTEM.min_distance(Q0, Q0).clearance))
            assert c.threshold == SYSTEM.threshold
        assert cl.arm == "left" and cr.arm == "right"
        assert cr.t_echo > 0 and cl.t_echo > 0


def test_never_connected_arm_is_missing_and_fail_safe(tmp_path):
    with running(tmp_path) as srv, Client("right", srv.address, key=KEYS) as R:
        for _ in range(5):
            R.send_joint_state(Q0)
        got = recv_until(R, lambda m: m.seq_right == 5)
        assert len(got) >= 5
        for c in got:
            assert_fail_safe(c, "missing_left")
        assert srv.summary()["states"]["safe"] == 0


def test_watchdog_stale_arm_fault_and_recovery(tmp_path):
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 3)
        drain(L)
        drain(R)
        # right goes silent: the watchdog ticks on its own timer, both arms hear the fault
        got = recv_until(L, lambda m: m.trigger == "watchdog")
        assert_fail_safe(got[-1], "stale_left")  # both stale: the left is named first
        time.sleep(2 * TIMEOUT)
        drain(L)
        drain(R)
        # left talks, right still silent: every answer to left is the stale_right fault
        for _ in range(3):
            s = L.send_joint_state(Q0)
            c = recv_until(L, lambda m, s=s: m.seq_left == s)[-1]
            assert_fail_safe(c, "stale_right")
        # fresh data from both again: the fault clears (never "safe" before that)
        s = R.send_joint_state(Q0)
        c = recv_until(R, lambda m: m.seq_right == s)[-1]
        assert c.state == "safe" and c.fault == ""
        summ = srv.summary()
        assert summ["faults"]["stale_right"] >= 3
        assert summ["from_fault"] >= 1 and summ["to_fault"] >= 1
        assert summ["ticks_by_trigger"]["watchdog"] >= 1


def test_watchdog_stops_after_idle(tmp_path):
    with running(tmp_path, timeout=0.02, idle=0.2) as srv, \
            Client("left", srv.address, key=KEYS) as L:
        L.send_joint_state(Q0)
        assert wait_for(lambda: srv.ticks_by_trigger["watchdog"] >= 1)
        time.sleep(0.5)
        n = srv.ticks
        time.sleep(0.3)
        assert srv.ticks == n  # nobody heard for > idle: no more watchdog ticks
        assert srv.state == "fault"


def test_every_drop_reason_is_counted_and_changes_nothing(tmp_path):
    # protocol 1: the datagrams of test_service_protocol (v2: test_service_auth.py)
    bad = _bad_datagrams()
    with running(tmp_path, protocol=1) as srv, Client("left", srv.address) as L, \
            Client("right", srv.address) as R:
        exchange(L, R, 2)
        ticks = srv.ticks
        for data in bad.values():
            L.send_raw(data)
        # stale rules on the left arm (epoch and seq of L's session)
        L.send_raw(P.encode_joint_state(arm="left", seq=L.seq, epoch=L.epoch, t=0.0, q=Q0))
        L.send_raw(P.encode_joint_state(arm="left", seq=L.seq - 1, epoch=L.epoch, t=0.0,
                                        q=Q0))
        old_epoch = L.epoch
        L.restart()
        L.send_joint_state(Q0)
        L.send_raw(P.encode_joint_state(arm="left", seq=99, epoch=old_epoch, t=0.0, q=Q0))
        want = {r: 0 for r in P.DROP_REASONS}
        v2_only = {"tag"}
        for case in bad:
            want[EXPECTED[case]] += 1
        want["duplicate"] += 1
        want["old"] += 1
        want["old_epoch"] += 1
        assert wait_for(lambda: srv.receiver.dropped == sum(want.values()))
        assert srv.receiver.drops == want
        assert set(want) == set(P.DROP_REASONS)
        assert all(v for k, v in want.items() if k not in v2_only)
        assert srv.ticks == ticks + 1  # only the restart's datagram made a tick
        assert srv.receiver.tracks["left"].restarts == 1


def test_restart_of_an_arm(tmp_path):
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 5)
        e0 = L.epoch
        L.restart()
        assert L.epoch != e0 and L.seq == 0
        s = L.send_joint_state(Q0)
        assert s == 1
        c = recv_until(L, lambda m: m.seq_left == 1)[-1]
        assert c.state == "safe"  # a restart with a new epoch is fresh data, not a fault
        R.send_joint_state(Q0)
        L.send_raw(P.encode_joint_state(arm="left", seq=6, epoch=e0, t=0.0, q=Q0, key=KEYS))
        assert wait_for(lambda: srv.receiver.drops["old_epoch"] == 1)
        summ = srv.summary()
        assert summ["restarts"] == {"left": 1, "right": 0}
        assert summ["accepted"]["left"] == 6


def test_log_has_every_tick(tmp_path):
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 150)
        assert wait_for(lambda: srv.ticks_by_trigger["watchdog"] >= 2)
        srv.stop()
        assert wait_for(lambda: srv.stopped_ns > 0)
    summ = srv.summary()
    log = read_log(tmp_path / "service.csv")
    assert len(log) == srv.ticks == summ["log"]["written"] == summ["log"]["queued"]
    assert summ["log"]["overflow"] == 0 and summ["log"]["failed"] == 0
    assert [int(x) for x in log.extra["tick"]] == list(range(1, srv.ticks + 1))
    trig = list(log.extra["trigger"])
    assert trig.count("left") == 150 and trig.count("right") == 150
    assert trig.count("watchdog") == summ["ticks_by_trigger"]["watchdog"]
    assert log.state[0] == "fault" and log.fault[0] == "missing_right"
    assert np.all(np.diff(log.t) > 0)
    ok = log.fault == ""
    assert np.all(log.state[ok] == "safe") and np.all(log.stiffness_left[~ok] == K_STIFF)
    assert np.all(np.isfinite(log.key_left[ok]))
    seq_l = np.array([int(x) for x in log.extra["seq_left"]])
    assert seq_l.max() == 150 and np.all(np.diff(seq_l) >= 0)


def test_bind_elsewhere_needs_explicit_choice():
    with pytest.raises(ValueError, match="allow_remote"):
        MonitorServer(SYSTEM, listen=("0.0.0.0", 0), keys=KEYS)
    with pytest.raises(ValueError, match="`allow_remote` needs `keys`"):
        MonitorServer(SYSTEM, listen=("0.0.0.0", 0), protocol=1, allow_remote=True)
    with pytest.raises(ValueError, match="protocol 2 needs"):
        MonitorServer(SYSTEM, listen=("127.0.0.1", 0))
    with pytest.raises(ValueError, match="`timeout`"):
        MonitorServer(SYSTEM, listen=("127.0.0.1", 0), timeout=0, keys=KEYS)


def test_cli_monitor_sigint_flushes_the_log(tmp_path):
    log = tmp_path / "cli.csv"
    stats = tmp_path / "stats.json"
    keyfile = tmp_path / "keys"
    P.write_keys(keyfile, KEYS)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dualarm", "monitor", "--listen", "127.0.0.1:0",
         "--log", str(log), "--stats-json", str(stats), "--timeout", "0.2", "--quiet",
         "--key-file", str(keyfile)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        r, _, _ = select.select((proc.stdout,), (), (), 60)
        assert r, "server did not start"
        line = proc.stdout.readline()
        host, port = line.split("listening on ")[1].split()[0].rsplit(":", 1)
        with Client("left", (host, int(port)), key=KEYS) as L, \
                Client("right", (host, int(port)), key=KEYS) as R:
            exchange(L, R, 100)
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        out = proc.stdout.read()
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == 0, err
    assert "stopped after" in out
    summ = json.loads(stats.read_text())
    assert summ["accepted"] == {"left": 100, "right": 100}
    assert len(read_log(log)) == summ["ticks"] == summ["log"]["written"]


def test_full_log_queue_is_counted_and_loud_never_silent(tmp_path, monkeypatch, capsys):
    import dualarm.service.server as S

    srv = MonitorServer(SYSTEM, listen=("127.0.0.1", 0), log=tmp_path / "q.csv",
                        log_queue=3, status_interval=None, keys=KEYS)
    try:
        sink = srv._sink
        real_write = os.write

        def full(fd, data):
            if fd == sink._fd:
                raise BlockingIOError  # the pipe to the writer is full
            return real_write(fd, data)

        monkeypatch.setattr(S.os, "write", full)
        from dualarm.service.logrow import LogRow

        row = LogRow(tick=1, t=0.5, q_left=tuple(Q0), q_right=None, d=math.nan, dc=math.nan,
                     pair=(-1, -1), state="fault", stiffness_left=K_STIFF,
                     stiffness_right=K_STIFF, fault="missing_right", seq_left=1, seq_right=0,
                     epoch_left=7, epoch_right="", t_sent_left=0.1, t_sent_right=math.nan,
                     trigger="left", threshold=0.2, force_left=(0.0, 0.0, 0.0),
                     force_right=(0.0, 0.0, 0.0))
        kept = [sink.put(row._replace(tick=i + 1), 1000) for i in range(5)]
        assert kept == [True, True, True, False, False]
        assert sink.backlog == 3 and sink.overflow == 2
        assert "LOG ROWS LOST" in capsys.readouterr().err
        monkeypatch.setattr(S.os, "write", real_write)
    finally:
        srv.close()
    assert sink.written == 3 and sink.queued == 5 and sink.failed == 0
    assert len(read_log(tmp_path / "q.csv")) == 3


def test_a_flood_of_bad_datagrams_does_not_starve_the_watchdog(tmp_path):
    rng = np.random.default_rng(11)
    with running(tmp_path, timeout=0.02) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R, \
            Client("left", srv.address, key=KEYS) as junk:
        exchange(L, R, 3)
        w0 = srv.ticks_by_trigger["watchdog"]
        # both arms silent, garbage arriving faster than the watchdog timeout
        end = time.monotonic() + 0.5
        n = 0
        while time.monotonic() < end and n < 20000:
            junk.send_raw(rng.bytes(int(rng.integers(0, 200))))
            n += 1
            if n % 50 == 0:
                time.sleep(0.001)
        assert wait_for(lambda: srv.receiver.dropped > 0)  # (the kernel may drop some)
        assert srv.ticks_by_trigger["watchdog"] > w0
        got = [c for c in drain(L) if c.trigger == "watchdog"]
        assert got and all(c.state == "fault" for c in got)


def test_a_stopped_server_reads_its_backlog_on_arrival_times(tmp_path):
    """SIGSTOP of a real `dualarm monitor` for 0.3 s while both arms send at 1 kHz: the
    queued datagrams arrived on time, so no stale fault of an on-time datagram (judged from
    when the generator stamped and sent them: a generator that falls behind on a loaded
    host is not the server's fault), answers whose t never goes back, a log t that
    increases."""
    from dualarm.service import loadtest as LT

    kf, keys = LT.temporary_keys(tmp_path)
    proc, addr, stats = LT.start_server(tmp_path, timeout=0.1, key_file=kf,
                                        stderr=subprocess.DEVNULL)
    log_path = tmp_path / "server_log.csv"
    sc = LT.ServerStall(np.random.default_rng(0), at=0.5, length=0.3, server_pid=proc.pid)
    wait = {"sigint": False, "next": 0.0, "deadline": math.inf}

    def stopped() -> bool:
        """SIGINT once the server has logged a tick for every datagram (a loaded server
        may lag behind the senders; SIGINT ends its reading), then wait for its exit."""
        if not wait["sigint"]:
            now = time.monotonic()
            wait["deadline"] = min(wait["deadline"], now + 25.0)
            if now < wait["next"]:
                return False
            wait["next"] = now + 0.2
            with open(log_path, "rb") as f:
                rows = sum(1 for line in f if not line.startswith(b"#")) - 1
            if rows < 2600 and now < wait["deadline"]:
                return False
            proc.send_signal(signal.SIGINT)
            wait["sigint"] = True
        return proc.poll() is not None

    try:
        gen = LT.drive_arms(addr, 1.3, 1000.0, sc, keys=keys, stop=lambda: None,
                            stopped=stopped, gap=0.1)
    finally:
        sc.release()
        summ = LT.stop_server(proc, stats)
    assert gen["injected"] == {"sigstop": 1, "sigcont": 1}
    assert summ["accepted"] == {"left": 1300, "right": 1300} and summ["dropped"] == 0
    log_path = tmp_path / "server_log.csv"
    check = LT.stale_check(log_path, 0.1, send_done={arm: gen[arm]["send_done"]
                                                     for arm in ("left", "right")})
    assert check["false"] == 0, (check, {k: summ.get(k) for k in (
        "late_arrivals", "stamp_fallbacks")}, gen["wire_gaps"])
    assert gen["left"]["answers_t_back"] == 0 and gen["right"]["answers_t_back"] == 0
    assert gen["left"]["answers"] > 1000 and gen["right"]["answers"] > 1000
    log = read_log(log_path)
    assert len(log) == summ["ticks"] and np.all(np.diff(log.t) > 0)
    cmd = LT.command_check(log_path)
    assert cmd["t_back"] == 0


def test_stale_check_tells_a_late_server_from_a_late_sender(tmp_path):
    """The stale-episode judge of the load tests on a hand-written log: an episode whose
    next state was stamped and sent within the timeout is false, one whose next state was
    stamped in time but sent late is the sender's, one with a late stamp is real, one with
    no later state is at the end."""
    from dualarm.logs import Log, write_log
    from dualarm.service import loadtest as LT

    # left: seq 1 at t 0.00, seq 2 at 0.05 (episode at row 1), seq 3 at 0.30 (episode at
    # row 3, a real gap), seq 4 at 0.35 (episode at row 5); right: seq 1 throughout, its
    # episode at row 6 has no later state
    seq_l = [1, 1, 2, 2, 3, 3, 4]
    t_l = [0.0, 0.0, 0.05, 0.05, 0.30, 0.30, 0.35]
    fault = ["", "stale_left", "", "stale_left", "", "stale_left", "stale_right"]
    log = Log.empty(len(fault))
    log.t[:] = np.arange(len(fault)) * 0.1
    log.state[:] = ["fault" if f else "safe" for f in fault]
    log.fault[:] = fault
    log.extra.update({"seq_left": np.array([str(x) for x in seq_l], dtype=object),
                      "t_sent_left": np.array([repr(x) for x in t_l], dtype=object),
                      "seq_right": np.full(len(fault), "1", dtype=object),
                      "t_sent_right": np.full(len(fault), "0.0", dtype=object)})
    path = tmp_path / "log.csv"
    write_log(path, log)
    on_time = {"left": {1: 0.0, 2: 0.05, 3: 0.30, 4: 0.35}, "right": {1: 0.0}}
    assert LT.stale_check(path, 0.1, send_done=on_time) == \
        {"episodes": 4, "false": 2, "sender_late": 0, "at_end": 1}
    # seq 4 stamped 0.35 but its send returned at 0.50: the generator was behind
    late = {"left": {**on_time["left"], 4: 0.50}, "right": {1: 0.0}}
    assert LT.stale_check(path, 0.1, send_done=late) == \
        {"episodes": 4, "false": 1, "sender_late": 1, "at_end": 1}
    # without the send records the stamps stand in for the sends
    assert LT.stale_check(path, 0.1) == {"episodes": 4, "false": 2, "sender_late": 0,
                                         "at_end": 1}


def test_one_stale_episode_holds_the_stiff_command_for_the_fault_hold(tmp_path):
    """A real server with the fault hold: after one stale episode the answers and the log
    stay in the fault state, stiff, until fault_hold s (the log's t) after it cleared."""
    hold = 0.25
    with running(tmp_path, fault_hold=hold) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 3)
        # both silent for longer than the watchdog timeout: stale
        assert wait_for(lambda: srv.ticks_by_trigger["watchdog"] >= 1)
        got = []
        while True:  # back on time: stiff until the hold has passed, then compliant
            for c in (L, R):
                s = c.send_joint_state(Q0)
                got += recv_until(c, lambda m, c=c, s=s: getattr(m, f"seq_{c.arm}") == s, 5)
            if got and got[-1].state == "safe":
                break
            assert len(got) < 100_000
        srv.stop()
        assert wait_for(lambda: srv.stopped_ns > 0)
    assert srv.summary()["held_ticks"] > 0
    log = read_log(tmp_path / "service.csv")
    held = np.asarray(log.extra["held"]).astype(str) == "1"
    stale = np.char.startswith(np.asarray(log.fault).astype(str), "stale_") & ~held
    last_stale = int(np.flatnonzero(stale)[-1])
    release = last_stale + 1 + int(np.argmax(~held[last_stale + 1:]))
    assert held[last_stale + 1:release].all() and release > last_stale + 1
    assert log.t[release] - log.t[last_stale + 1] >= hold - 1e-6
    assert np.all(log.state[last_stale:release] == "fault")
    assert np.all(log.stiffness_left[last_stale:release] == K_STIFF)
    assert log.state[release] == "safe"
    # what the arms were told: fault (stiff) on every answer of the episode, never safe
    first_fault = next(i for i, c in enumerate(got) if c.state == "fault")
    first_safe = next(i for i, c in enumerate(got) if c.state == "safe")
    assert all(c.state == "fault" and c.stiffness_left == K_STIFF
               for c in got[first_fault:first_safe])


def test_datagrams_queued_before_the_server_serves_are_judged_on_their_arrival_times(
        tmp_path):
    """A controller that sends before the monitor serves (e.g. while its log writer
    starts): the queued datagrams are judged on their kernel arrival times, never on the
    times they are read (packed together: a false stale fault after them)."""
    import threading

    srv = MonitorServer(SYSTEM, listen=("127.0.0.1", 0), timeout=TIMEOUT, keys=KEYS,
                        log=tmp_path / "service.csv", status_interval=None)
    if not srv.kernel_timestamps:
        srv.close()
        pytest.skip("no kernel timestamps on this platform")
    th = None
    try:
        with Client("left", srv.address, key=KEYS) as L, \
                Client("right", srv.address, key=KEYS) as R:
            for _ in range(10):                      # queued: nobody reads yet
                L.send_joint_state(Q0)
                R.send_joint_state(Q0)
                time.sleep(0.01)                     # at least 10 ms apart
            th = threading.Thread(target=srv.serve, daemon=True)
            th.start()
            assert wait_for(lambda: srv.summary()["ticks"] >= 20)
            exchange(L, R, 5)
    finally:
        srv.stop()
        if th is not None:
            th.join(30)
        srv.close()
    s = srv.summary()
    assert s["stamp_fallbacks"] == 0 and s["ticks"] == 30
    log = read_log(tmp_path / "service.csv")
    left = log.t[:20][np.asarray(log.extra["trigger"][:20]) == "left"]
    assert len(left) == 10 and np.min(np.diff(left)) >= 0.009   # the sends' spacing
    assert not {"stale_left", "stale_right"} & set(log.fault)


def test_a_live_log_named_as_parquet_is_one_error_and_no_file(tmp_path):
    with pytest.raises(ValueError, match="is named as Parquet; the live log is CSV"):
        MonitorServer(SYSTEM, listen=("127.0.0.1", 0), keys=KEYS, log=tmp_path / "x.parquet")
    assert not (tmp_path / "x.parquet").exists()
