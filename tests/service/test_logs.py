"""Nothing lost, nothing hidden: no overwritten log, exact loss counts on a full disk (no
partial row), a dead server is a fault for the feed, no traceback after kill -9."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import dualarm.logs.csv as L
from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.logs import LogWriter, read_log
from dualarm.service import Client, MonitorServer
from dualarm.service import protocol as P
from dualarm.service.feed import feed
from tests.support import DATA, free_udp_port

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
Q0 = np.zeros(7)


def _rows(w: LogWriter, n: int, start: int = 0) -> None:
    rng = np.random.default_rng(start)
    for i in range(start, start + n):
        w.append(t=i * 1e-3, q_left=rng.uniform(-1, 1, 7), q_right=rng.uniform(-1, 1, 7),
                 d=0.3, dc=0.16, state="safe", stiffness_left=100.0, stiffness_right=100.0,
                 seq=i)


@contextlib.contextmanager
def small_tmpfs(path, size: str = "64k"):
    """A real full disk: a tmpfs of ``size`` (needs root; skipped otherwise)."""
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_an_existing_log_is_never_overwritten(tmp_path, capsys):
    p = tmp_path / "run.csv"
    p.write_text("t\n0.5\n")
    with pytest.raises(FileExistsError, match="never overwritten"):
        LogWriter(p)
    with pytest.raises(ValueError, match="exists; a log is never overwritten"):
        MonitorServer(SYSTEM, listen=("127.0.0.1", 0), keys=KEYS, log=p)
    keyfile = tmp_path / "keys"
    P.write_keys(keyfile, KEYS)
    assert main(["monitor", "--listen", "127.0.0.1:0", "--key-file", str(keyfile),
                 "--log", str(p)]) == 2
    err = capsys.readouterr().err
    assert "never overwritten" in err and err.count("\n") == 1
    assert p.read_text() == "t\n0.5\n"


def test_full_disk_on_a_real_tmpfs_leaves_whole_rows_and_exact_counts(tmp_path):
    with small_tmpfs(tmp_path / "disk") as disk:
        w = LogWriter(disk / "full.csv", extra_columns=("seq",))
        failures = 0
        for k in range(40):
            _rows(w, 25, start=25 * k)
            try:
                w.flush()
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
                failures += 1
        with contextlib.suppress(OSError):
            w.close()
        assert failures > 0 and w.lost > 0 and w.written > 0
        assert w.written + w.lost + w.pending == w.rows == 1000
        raw = (disk / "full.csv").read_bytes()
        assert raw.endswith(b"\n")
        log = read_log(disk / "full.csv")
        assert len(log) == w.written
        seq = [int(x) for x in log.extra["seq"]]
        assert seq == list(range(w.written))  # the rows kept are the first ones, whole


def test_a_write_error_mid_row_is_cut_back_exactly(tmp_path, monkeypatch):
    """Without root: os.write that takes part of the data, then fails with ENOSPC."""
    w = LogWriter(tmp_path / "x.csv", extra_columns=("seq",))
    _rows(w, 10)
    w.flush()
    real = os.write
    calls = {"n": 0}

    def partial(fd, data):
        calls["n"] += 1
        if calls["n"] == 1:
            return real(fd, bytes(data)[:77])   # a partial row reaches the file
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(L.os, "write", partial)
    _rows(w, 5, start=10)
    with pytest.raises(OSError):
        w.flush()
    monkeypatch.setattr(L.os, "write", real)
    _rows(w, 3, start=15)
    w.close()
    assert (w.written, w.lost, w.rows) == (13, 5, 18)
    log = read_log(tmp_path / "x.csv")
    assert [int(x) for x in log.extra["seq"]] == [*range(10), 15, 16, 17]


def test_a_log_started_on_a_full_disk_keeps_its_header_for_the_next_rows(
        tmp_path, monkeypatch):
    """The first write (system line, header, rows) fails: the rows are lost and counted,
    the header is written with the next rows, so the log stays readable."""
    w = LogWriter(tmp_path / "x.csv", extra_columns=("seq",))
    real = os.write

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(L.os, "write", full)
    _rows(w, 4)
    with pytest.raises(OSError):
        w.flush()
    with pytest.raises(OSError):    # still full: the header waits again
        _rows(w, 2, start=4)
        w.flush()
    monkeypatch.setattr(L.os, "write", real)
    _rows(w, 3, start=6)
    w.close()
    assert (w.written, w.lost, w.rows) == (3, 6, 9)
    log = read_log(tmp_path / "x.csv")
    assert [int(x) for x in log.extra["seq"]] == [6, 7, 8]


def _cli_server(tmp_path, log, *extra):
    keyfile = tmp_path / "keys"
    if not keyfile.exists():
        P.write_keys(keyfile, KEYS)
    proc = subprocess.Popen(
        [sys.executable, "-m", "dualarm", "monitor", "--listen", "127.0.0.1:0", "--log",
         str(log), "--timeout", "0.5", "--quiet", "--key-file", str(keyfile), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    r, _, _ = select.select((proc.stdout,), (), (), 60)
    assert r, "server did not start"
    line = proc.stdout.readline()
    host, port = line.split("listening on ")[1].split()[0].rsplit(":", 1)
    return proc, (host, int(port))


def _exchange(addr, n: int) -> None:
    with Client("left", addr, key=KEYS) as cl, Client("right", addr, key=KEYS) as cr:
        for _ in range(n):
            for c in (cl, cr):
                s = c.send_joint_state(Q0)
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    m = c.receive(0.05)
                    if m is not None and getattr(m, f"seq_{c.arm}") == s:
                        break


def test_monitor_on_a_full_disk_counts_every_lost_row_and_exits_1(tmp_path):
    stats = tmp_path / "stats.json"
    with small_tmpfs(tmp_path / "disk") as disk:
        proc, addr = _cli_server(tmp_path, disk / "run.csv", "--stats-json", str(stats))
        try:
            _exchange(addr, 400)
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
            out, err = proc.stdout.read(), proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            proc.stderr.close()
        assert proc.returncode == 1, err
        summ = json.loads(stats.read_text())  # strict JSON (no NaN)
        log = summ["log"]
        kept = read_log(disk / "run.csv")
        assert len(kept) == log["written"] > 0
        assert log["not_logged"] == summ["ticks"] - log["written"] > 0
        assert log["failed"] == log["not_logged"] and log["overflow"] == 0
        assert "WRITE FAILED" in err and "NOT logged" in err and "Traceback" not in err
        assert f"{log['not_logged']} ticks are NOT in the log" in err
        # whole rows in tick order; a later write that fits the space left is still made,
        # so the file may have a gap, which its tick column shows
        ticks = [int(x) for x in kept.extra["tick"]]
        assert ticks == sorted(set(ticks)) and ticks[0] == 1 and ticks[-1] <= summ["ticks"]
        assert summ["ticks"] - len(ticks) == log["not_logged"]
        assert "stopped after" in out


def test_kill_9_of_the_server_leaves_no_traceback_and_a_readable_log(tmp_path):
    proc, addr = _cli_server(tmp_path, tmp_path / "k.csv")
    try:
        _exchange(addr, 100)
        proc.kill()
        proc.wait(60)
        err = proc.stderr.read()  # EOF once the log writer process has ended too
    finally:
        proc.stdout.close()
        proc.stderr.close()
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    log = read_log(tmp_path / "k.csv")
    assert 0 < len(log) <= 200
    assert [int(x) for x in log.extra["tick"]] == list(range(1, len(log) + 1))



def test_feed_against_a_port_where_nothing_listens_is_a_fault_exit_1(tmp_path, capsys):
    src = tmp_path / "src.csv"
    with LogWriter(src, extra_columns=("seq",)) as w:
        _rows(w, 40)
    assert main(["feed", "--arm", "left", "--from", str(src), "--protocol", "1",
                 "--server", f"127.0.0.1:{free_udp_port()}", "--timeout", "0.02",
                 "--rate", "400"]) == 1
    cap = capsys.readouterr()
    assert "FAULT" in cap.err and "never answered" in cap.err
    assert "link fault episode(s) (1 without a valid answer for more than 20 ms)" in cap.err
    assert "last state None" in cap.out


def test_feed_notices_a_server_that_stops_answering(tmp_path):
    srv = MonitorServer(SYSTEM, listen=("127.0.0.1", 0), timeout=0.5, keys=KEYS,
                        status_interval=None)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    lines = []

    class Out:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass

    try:
        with Client("left", srv.address, key=KEYS, timeout=0.05) as c:
            def kill_later():
                while c.received < 20:
                    time.sleep(0.005)
                srv.stop()  # the server stops answering (as after kill -9)

            k = threading.Thread(target=kill_later, daemon=True)
            k.start()
            t = np.arange(400) * 5e-3
            r = feed(c, t, np.zeros((400, 7)), status_interval=None, status_stream=Out())
            k.join(30)
    finally:
        srv.stop()
        th.join(30)
        srv.close()
    # the newest answer's joint state grows old first (stale_answer), then no answer
    # comes either: one episode, reported once
    assert r["received"] >= 20 and r["link_faults"] == 1
    assert r["link_fault"] in ("no_answer", "stale_answer")
    # the episodes by kind add up, the kind of the one reported counted
    assert sum(r["link_fault_kinds"].values()) == 1
    text = "".join(lines)
    (kind,) = [k for k, n in r["link_fault_kinds"].items() if n]
    assert f"FAULT ({kind})" in text
    assert text.count("FAULT (") == 1 and "more than 50 ms" in text


def test_the_service_log_has_the_commands_it_sent(tmp_path):
    """threshold and repulsion_* of the service's log are the commands of the answers
    (matched by tick), for a policy that raises df and pushes; "stop" is a logged state."""
    import threading

    rec = read_log(DATA / "replay_small.csv")
    path = tmp_path / "combined.csv"
    srv = MonitorServer(SYSTEM, "combined", listen=("127.0.0.1", 0), timeout=0.5, keys=KEYS,
                        log=path, status_interval=None)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    got = {}
    try:
        with Client("left", srv.address, key=KEYS) as left, \
                Client("right", srv.address, key=KEYS) as right:
            for k in range(0, len(rec), 2):
                for c, q in ((left, rec.q_left[k]), (right, rec.q_right[k])):
                    c.send_joint_state(q)
                    end = time.monotonic() + 10
                    while time.monotonic() < end:  # this datagram's answer to this arm
                        m = c.receive(0.05)
                        if m is not None:
                            got[m.tick] = m
                            if (m.seq_left if c is left else m.seq_right) == c.seq:
                                break
    finally:
        srv.stop()
        th.join(30)
        srv.close()
    log = read_log(path)
    # the log records the system that judged it, and a replay of it with that system
    # gives the monitor's dc
    from dualarm.analysis.replay import replay
    from dualarm.logs import log_system

    assert log.system is not None and log.system.digest == log_system(SYSTEM).digest
    assert log.system.name == "paper"
    # ... and the monitor settings it judged with: the server's policy and fault hold
    from dualarm.monitor import settings_from_record

    assert settings_from_record(log.system.monitor) == (srv.monitor.policy,
                                                        srv.monitor.fault_hold)
    assert srv.monitor.policy.kind == "combined"
    ok = log.fault == ""
    again = replay(log, log.system.system, "combined")
    np.testing.assert_allclose(again.dc[ok], log.dc[ok], atol=5e-7)
    assert len(log) == srv.ticks and set(got) <= {int(x) for x in log.extra["tick"]}
    row = {int(x): i for i, x in enumerate(log.extra["tick"])}
    idx = np.array([row[t] for t in sorted(got)])
    cmds = [got[t] for t in sorted(got)]
    np.testing.assert_allclose(log.threshold[idx], [m.threshold for m in cmds], atol=5e-7)
    np.testing.assert_allclose(log.repulsion_left[idx], [m.force_left for m in cmds],
                               atol=5e-5)
    np.testing.assert_allclose(log.repulsion_right[idx], [m.force_right for m in cmds],
                               atol=5e-5)
    assert list(log.state[idx]) == [m.state for m in cmds]
    assert np.abs(log.repulsion_left).max() > 1.0 and log.threshold.max() > 0.2 + 1e-3
    assert np.isfinite(log.threshold).all() and "stop" in set(log.state[idx])
