"""The server's latency in two parts, and its log rows in blocks, on loopback.

No timing assertions: only relations between counts and between the parts of the same
samples, and polls with long deadlines.
"""

from __future__ import annotations

import math
import os

import pytest

from dualarm.service import Client
from dualarm.service.logrow import RECORD
from dualarm.service.server import _LOG_BATCH, _PIPE_BUF
from tests.service.test_server import KEYS, exchange, running, wait_for


def _parts(summary: dict) -> tuple[dict, dict, dict]:
    return summary["latency_us"], summary["socket_wait_us"], summary["processing_us"]


def test_the_summary_splits_the_latency_into_socket_wait_and_processing(tmp_path):
    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 20)
    total, wait, proc = _parts(srv.summary())
    assert total["count"] == proc["count"] == 40
    if srv.kernel_timestamps:
        assert wait["count"] == 40
        # each sample: wait + processing = total, both >= 0, so the quantiles are ordered
        for k in ("p50", "p99", "max"):
            assert proc[k] <= total[k] and wait[k] <= total[k]
        assert math.isclose(wait["mean"] + proc["mean"], total["mean"], rel_tol=1e-9)
    else:
        assert wait["count"] == 0 and wait["p50"] is None


def test_the_summary_has_no_socket_wait_without_kernel_timestamps(tmp_path):
    with running(tmp_path, kernel_timestamps=False) as srv, \
            Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 5)
    total, wait, proc = _parts(srv.summary())
    assert proc["count"] == total["count"] == 10
    assert wait["count"] == 0 and wait["p99"] is None and wait["max"] is None


def test_log_rows_reach_the_file_in_blocks_while_the_server_runs(tmp_path):
    assert 1 < _LOG_BATCH and _LOG_BATCH * RECORD.size <= _PIPE_BUF
    log = tmp_path / "service.csv"

    def rows() -> int:
        if not log.exists():
            return 0
        with open(log, "rb") as f:
            return sum(1 for line in f if line and not line.startswith(b"#")) - 1

    with running(tmp_path) as srv, Client("left", srv.address, key=KEYS) as L, \
            Client("right", srv.address, key=KEYS) as R:
        exchange(L, R, 3)  # 6 ticks: fewer than a block, written after the block's delay
        assert wait_for(lambda: rows() >= 6)
        exchange(L, R, 2 * _LOG_BATCH)
        assert wait_for(lambda: rows() >= 6 + 4 * _LOG_BATCH)
    s = srv.summary()
    assert s["log"]["written"] == s["ticks"] and s["log"]["overflow"] == 0


def test_the_load_test_reports_the_socket_wait_and_the_processing(tmp_path):
    from dualarm.service import loadtest as LT

    r = LT.run_load(duration=0.5, rate=200.0, workdir=tmp_path, status=False)
    parts = r["server_latency_us"]
    assert set(parts) == {"arrival_to_sent", "socket_wait", "processing", "engine"}
    assert parts["engine"]["count"] == parts["processing"]["count"]
    assert parts["engine"]["max"] <= parts["processing"]["max"]
    n = r["server"]["ticks_by_trigger"]["left"] + r["server"]["ticks_by_trigger"]["right"]
    assert parts["processing"]["count"] == parts["arrival_to_sent"]["count"] == n
    assert parts["processing"]["p99"] <= parts["arrival_to_sent"]["p99"]
    table = LT.format_load_table(r)
    assert "its wait in the socket: kernel arrival -> read" in table
    assert "its processing: read -> answers sent" in table
    assert "normal priority" in table
    # a priority asked for but not granted is said so, never reported as in effect
    denied = {**r, "realtime": 50, "generator": {**r["generator"], "priority":
              "could not switch to SCHED_FIFO 50 (denied); normal priority"}}
    assert "SCHED_FIFO 50 requested, not granted (normal priority)" in \
        LT.format_load_table(denied)


_TWO_CPUS = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2


@pytest.mark.skipif(not _TWO_CPUS, reason="needs two CPUs this process may use (Linux)")
def test_separate_cpus_gives_the_servers_main_thread_a_cpu_and_moves_the_rest():
    import subprocess
    import sys
    import time

    from dualarm.service.loadtest import separate_cpus

    # a stand-in server: a main thread, a second thread and a child process
    code = ("import subprocess, sys, threading, time\n"
            "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
            "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])\n"
            "print(c.pid, flush=True)\n"
            "time.sleep(30)\n")
    mine = os.sched_getaffinity(0)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        child = int(proc.stdout.readline())
        deadline = time.monotonic() + 10
        while len(os.listdir(f"/proc/{proc.pid}/task")) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        cpus = separate_cpus(proc.pid)
        first, rest = {min(mine)}, mine - {min(mine)}
        assert cpus == {"server_loop": sorted(first), "others": sorted(rest)}
        assert os.sched_getaffinity(proc.pid) == first
        others = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task") if int(t) != proc.pid]
        assert others and all(os.sched_getaffinity(t) == rest for t in others)
        assert os.sched_getaffinity(child) == rest
        assert os.sched_getaffinity(0) == rest
    finally:
        os.sched_setaffinity(0, mine)
        proc.kill()
        proc.wait()
        proc.stdout.close()
        try:
            os.kill(child, 9)
        except (OSError, UnboundLocalError):
            pass


def test_the_load_test_restores_its_own_cpus_and_names_the_placement(tmp_path):
    from dualarm.service import loadtest as LT

    mine = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    r = LT.run_load(duration=0.3, rate=200.0, workdir=tmp_path / "a", status=False)
    if mine is not None:
        assert os.sched_getaffinity(0) == mine
    if _TWO_CPUS:
        assert r["cpus"]["server_loop"] == [min(mine)]
        assert "CPUs: the server's loop" in LT.format_load_table(r)
    shared = LT.run_load(duration=0.3, rate=200.0, workdir=tmp_path / "b", status=False,
                         separate=False)
    assert shared["cpus"] is None
    assert "shared (as the scheduler places them)" in LT.format_load_table(shared)
