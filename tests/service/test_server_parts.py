"""The server's latency in two parts, and its log rows in blocks, on loopback.

No timing assertions: only relations between counts and between the parts of the same
samples, and polls with long deadlines.
"""

from __future__ import annotations

import math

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
