"""Feed, CLI commands and a short load/fault run of the service (behaviour, not timing)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.logs import LogWriter
from dualarm.service import Client, MonitorServer
from dualarm.service import loadtest as LT
from dualarm.service import protocol as P
from dualarm.service.feed import feed, load_feed

SYSTEM = DualArmSystem.paper()


def _write_log(path, n: int = 40, dt: float = 0.002) -> np.ndarray:
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.5, 0.5, (n, 7))
    with LogWriter(path) as w:
        for i in range(n):
            w.append(t=i * dt, q_left=q[i], q_right=-q[i])
    return q


def test_load_feed_reads_one_arm(tmp_path):
    q = _write_log(tmp_path / "run.csv")
    t, ql = load_feed(tmp_path / "run.csv", "left")
    assert t.shape == (40,) and np.allclose(ql, q, atol=1e-8)
    _, qr = load_feed(tmp_path / "run.csv", "right")
    assert np.allclose(qr, -q, atol=1e-8)
    with pytest.raises(ValueError, match="`arm`"):
        load_feed(tmp_path / "run.csv", "both")


def test_two_feeds_against_a_server(tmp_path):
    _write_log(tmp_path / "run.csv")
    keys = P.generate_keys()
    srv = MonitorServer(SYSTEM, listen=("127.0.0.1", 0), timeout=0.5,
                        status_interval=None, keys=keys)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    try:
        out = {}

        def play(arm):
            t, q = load_feed(tmp_path / "run.csv", arm)
            with Client(arm, srv.address, key=keys) as c:
                out[arm] = feed(c, t, q, rate=400.0, status_interval=None)

        ths = [threading.Thread(target=play, args=(a,)) for a in ("left", "right")]
        for x in ths:
            x.start()
        for x in ths:
            x.join(60)
    finally:
        srv.stop()
        th.join(30)
        srv.close()
    assert out["left"]["sent"] == out["right"]["sent"] == 40
    assert srv.summary()["accepted"] == {"left": 40, "right": 40}
    assert out["left"]["received"] > 0 and out["left"]["last_state"] in ("safe", "detected",
                                                                         "fault")


@pytest.mark.parametrize("argv, msg", [
    (["monitor", "--listen", "nonsense"], "HOST:PORT"),
    (["monitor", "--listen", "0.0.0.0:0", "--protocol", "1"], "allow-remote"),
    (["monitor", "--listen", "0.0.0.0:0", "--protocol", "1", "--allow-remote"],
     "--allow-remote needs --key-file"),
    (["monitor"], "needs --key-file"),
    (["feed", "--arm", "left", "--from", "x.csv", "--key-file", "/nonexistent/k"],
     "cannot read the key file"),
    (["feed", "--arm", "left", "--from", "/nonexistent/x.csv", "--protocol", "1"],
     "cannot read log"),
])
def test_cli_errors_are_one_line_exit_2(argv, msg, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1


def test_short_load_run_loses_nothing(tmp_path):
    r = LT.run_load(duration=1.0, rate=500.0, workdir=tmp_path, status=False)
    g, s = r["generator"], r["server"]
    assert s["accepted"] == {"left": g["left"]["sent"], "right": g["right"]["sent"]}
    assert s["dropped"] == 0 and s["send_errors"] == 0
    assert r["log_rows"] == s["ticks"] == s["log"]["written"]
    assert g["left"]["answers"] == s["answers"]["left"]
    table = LT.format_load_table(r)
    assert "server latency" in table and "| quantity | value |" in table


def test_fault_scenarios_count_what_was_injected():
    res = LT.run_faults(rate=500.0, only=("malformed", "restart"))
    m = res["malformed"]["server"]["drops"]
    assert m["nonfinite"] == 20 and m["limit"] == 10 and m["type"] == 20 and m["arm"] == 10
    assert m["version"] == 10 and m["short"] == 10 and m["long"] == 10 and m["flags"] == 10
    assert m["tag"] == 10  # protocol 2: the datagram with a wrong key's tag
    rs = res["restart"]["server"]
    assert rs["restarts"]["left"] == 1 and rs["drops"]["old_epoch"] == 5
    assert rs["drops"]["old"] == 1
    for r in res.values():
        assert r["log_rows"] == r["server"]["ticks"]
    assert "| malformed |" in LT.format_fault_table(res)
    assert not math.isnan(res["restart"]["server"]["latency_us"]["p50"])


def test_monitor_rejects_unknown_service_keys(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[service]\ntimeout = 0.01\nlisten_port = 5\n")
    assert main(["monitor", "--config", str(cfg)]) == 2
    assert "listen_port" in capsys.readouterr().err


def test_feed_of_a_degrees_log_without_degrees_says_so(tmp_path, capsys):
    """Angles in degrees sent as rad are all dropped by the monitor as out of limits; feed
    says why up front instead of only 'no answer'."""
    with LogWriter(tmp_path / "deg.csv") as w:
        for i in range(20):
            w.append(t=i * 0.002, q_left=np.full(7, 30.0 + i), q_right=np.full(7, -30.0))
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # a port nobody serves
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rc = main(["feed", "--arm", "left", "--from", str(tmp_path / "deg.csv"), "--protocol", "1",
               "--server", f"127.0.0.1:{port}", "--timeout", "0.05", "--rate", "1000"])
    err = capsys.readouterr().err
    assert rc == 1  # nobody answered
    assert "20 of 20 rows have an angle beyond ±π rad" in err and "--degrees" in err
    rc = main(["feed", "--arm", "left", "--from", str(tmp_path / "deg.csv"), "--protocol", "1",
               "--server", f"127.0.0.1:{port}", "--timeout", "0.05", "--rate", "1000",
               "--degrees"])
    err = capsys.readouterr().err
    assert "beyond ±π rad" not in err and "probably in radians" not in err
    # the other way round: a log in radians fed with --degrees
    with LogWriter(tmp_path / "rad.csv") as w:
        for i in range(20):
            w.append(t=i * 0.002, q_left=np.full(7, 0.3 + 0.01 * i), q_right=np.full(7, -0.3))
    main(["feed", "--arm", "left", "--from", str(tmp_path / "rad.csv"), "--protocol", "1",
          "--server", f"127.0.0.1:{port}", "--timeout", "0.05", "--rate", "1000", "--degrees"])
    assert "the log is probably in radians; feed it without --degrees" in \
        capsys.readouterr().err


def test_a_config_value_refused_by_the_server_is_named_by_its_key(tmp_path, capsys):
    from dualarm.cli import main

    cfg = tmp_path / "remote.toml"
    cfg.write_text('[service]\nlisten = "0.0.0.0:0"\nallow_remote = true\n', encoding="utf-8")
    assert main(["monitor", "--config", str(cfg), "--protocol", "1", "--quiet"]) == 2
    assert ("[service] allow_remote of --config needs --key-file"
            in capsys.readouterr().err)
