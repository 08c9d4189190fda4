"""``dualarm view`` and the monitor's status stream.

The browser tests start ``dualarm view`` as a process and drive headless Debian Chromium
(/usr/bin/chromium) through the DevTools protocol (a websocket, the ``websockets`` package
that viser depends on): they wait for the page's text, take a screenshot and look at its
pixels. No timing assertions: every wait is a poll with a long deadline.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.distance.system import DualArmSystem
from dualarm.logs import read_log
from dualarm.monitor import CollisionMonitor
from dualarm.service import Client, MonitorServer
from dualarm.service import protocol as P
from dualarm.service import status_stream as S
from tests.support import DATA, ROOT, free_udp_port

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                         if os.path.exists("/usr/bin/chromium") else None)
SRC = str(ROOT / "src")




# --------------------------------------------------------------------------- the format
def _status(**kw) -> S.Status:
    base = dict(seq=7, t=1.25, tick=1234, system_id=S.system_id(SYSTEM),
                q_left=tuple(np.linspace(-1, 1, 7)), q_right=None, d=0.5, dc=0.36, df=0.2,
                stiffness_left=100.0, stiffness_right=3000.0, pair=(2, 3), state="detected",
                fault="", received=99, dropped=3, drops={"crc": 2, "old": 1},
                faults={"stale_left": 5}, send_errors=1, recv_errors=2, stream_lost=4)
    base.update(kw)
    return S.Status(**base)


def test_status_roundtrip_is_exact():
    st = _status()
    data = S.encode_status(st)
    back = S.decode_status(data)
    assert back.q_left == st.q_left and back.q_right is None
    assert (back.seq, back.t, back.tick, back.system_id) == (7, 1.25, 1234, st.system_id)
    assert (back.d, back.dc, back.df, back.stiffness_left, back.stiffness_right) == \
        (0.5, 0.36, 0.2, 100.0, 3000.0)
    assert back.pair == (2, 3) and back.state == "detected" and back.fault == ""
    assert back.drops["crc"] == 2 and back.drops["old"] == 1 and back.drops["short"] == 0
    assert back.faults == {"stale_left": 5}
    assert (back.received, back.dropped, back.send_errors, back.recv_errors,
            back.stream_lost) == (99, 3, 1, 2, 4)
    nan = S.decode_status(S.encode_status(_status(d=math.nan, dc=math.nan, state="fault",
                                                  fault="missing_right", pair=(-1, -1))))
    assert math.isnan(nan.dc) and nan.state == "fault" and nan.fault == "missing_right"
    assert nan.pair == (-1, -1)
    big = S.decode_status(S.encode_status(_status(drops={"crc": 2**40})))
    assert big.drops["crc"] == 2**32 - 1 and big.drops["old"] == 0   # saturated, no crash


def test_status_layout_matches_docs():
    """docs/guides/view.md: header 16 bytes, fixed body, then the u32 counts, then the CRC."""
    import struct
    import zlib

    data = S.encode_status(_status())
    assert data[:4] == b"DAST" and data[4] == 1 and data[5] == S.MSG_STATUS
    assert struct.unpack_from("<Q", data, 8)[0] == 7
    assert struct.unpack_from("<d", data, 16)[0] == 1.25               # t
    assert struct.unpack_from("<7d", data, 40) == tuple(np.linspace(-1, 1, 7))  # q_left
    assert struct.unpack_from("<d", data, 160)[0] == 0.36              # dc
    nd, nf = data[197], data[198]
    assert (nd, nf) == (14, 12) == (len(S.DROP_REASONS), len(S.FAULTS) - 1)
    assert len(data) == 232 + 4 * (nd + nf)
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])


@pytest.mark.parametrize("mutate, match", [
    (lambda b: b[:10], "short"),
    (lambda b: b"XXXX" + b[4:], "magic"),
    (lambda b: b[:4] + bytes([9]) + b[5:], "version"),
    (lambda b: b[:30] + bytes([b[30] ^ 1]) + b[31:], "CRC"),
    (lambda b: S.encode_control(S.MSG_SUBSCRIBE, 1), "not STATUS"),
])
def test_bad_status_datagrams_are_rejected(mutate, match):
    with pytest.raises(S.StatusFormatError, match=match):
        S.decode_status(mutate(S.encode_status(_status())))


def test_control_roundtrip():
    assert S.decode_control(S.encode_control(S.MSG_BYE, 5)) == (S.MSG_BYE, 5)
    with pytest.raises(S.StatusFormatError, match="not SUBSCRIBE"):
        S.decode_control(S.encode_status(_status()))


# --------------------------------------------------------------------- publisher, loopback
def test_publisher_decimates_by_the_tick_clock_and_serves_subscribers():
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None)
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=50.0, system=SYSTEM)
    sub = S.StatusSubscriber(pub.address)
    try:
        mon = CollisionMonitor(SYSTEM)
        ql, qr = np.full(7, 0.1), np.full(7, 0.2)
        res = mon.step(0.0, ql, qr)
        sub.poll(0.0)                 # sends SUBSCRIBE (loopback: queued at once)
        for k in range(1000):         # 1000 ticks of 1 ms by the tick clock: 1 s
            pub.offer(1_000_000 * k, srv, res, ql, qr)
        assert pub.seq == 50 and pub.sent == 50 and pub.lost == 0
        got = []
        while (st := sub.poll(2.0)) is not None and len(got) < 50:
            got.append(st)
        ref = SYSTEM.min_distance(ql, qr)
        assert got and got[-1].seq <= 50
        assert got[-1].dc == pytest.approx(float(ref.clearance), abs=1e-12)
        assert got[-1].q_left == tuple(ql) and got[-1].state == "safe"
        assert got[-1].system_id == S.system_id(SYSTEM)
        sub.close()                   # BYE: no subscriber at the next publish
        pub.offer(2_000_000_000, srv, res, ql, qr)
        assert pub.subscribers == {} and pub.seq == 50
    finally:
        pub.close()
        srv.close()


def test_publisher_refuses_remote_and_bad_rate():
    with pytest.raises(ValueError, match="loopback"):
        S.StatusPublisher(("0.0.0.0", 0))
    with pytest.raises(ValueError, match="rate"):
        S.StatusPublisher(("127.0.0.1", 0), rate=0.0)


def test_subscriber_says_when_nothing_listens():
    sub = S.StatusSubscriber(("127.0.0.1", free_udp_port()))
    try:
        assert sub.poll(0.2) is None
        sub.poll(0.2)
        assert "nothing is publishing" in sub.error
    finally:
        sub.close()


def test_monitor_server_publishes_live_ticks():
    """A real serving MonitorServer with a publisher: the stream carries what it judged."""
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=100.0, system=SYSTEM)
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None,
                        timeout=0.2, publisher=pub)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    sub = S.StatusSubscriber(pub.address, renew=0.05)
    ql, qr = np.full(7, 0.3), np.full(7, -0.2)
    try:
        with Client("left", srv.address, key=KEYS) as cl, \
                Client("right", srv.address, key=KEYS) as cr:
            st = None
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                cl.send_joint_state(ql)
                cr.send_joint_state(qr)
                cl.receive(0.01)
                cr.receive(0.01)
                st = sub.poll(0.01) or st
                if st is not None and st.q_left is not None and st.q_right is not None:
                    break
        assert st is not None and st.q_right == tuple(qr)
        ref = SYSTEM.min_distance(ql, qr)
        assert st.dc == pytest.approx(float(ref.clearance), abs=1e-12)
        assert st.received >= 2 and st.tick >= 2
    finally:
        sub.close()
        srv.stop()
        th.join(10)
        srv.close()
        pub.close()


# ------------------------------------------------------------------------------ frames
def test_log_frames_of_a_joint_log_match_the_library():
    from dualarm.view.frames import LogFrames

    log = read_log(DATA / "replay_small.csv")
    fr = LogFrames(log, SYSTEM)
    assert "replay" in fr.computed and len(fr) == len(log)
    for k in (0, 50, 120, len(fr) - 1):
        f = fr.frame(k)
        r = int(fr.rows[k])
        ref = SYSTEM.min_distance(log.q_left[r], log.q_right[r])
        assert f.dc == pytest.approx(float(ref.clearance), abs=1e-9)
        # witness points: their distance is d, and they are the library's witness points
        assert np.linalg.norm(f.witness_left - f.witness_right) == pytest.approx(f.d, abs=1e-9)
        np.testing.assert_allclose(f.witness_left, ref.left_point, atol=1e-9)
        kl, kr = SYSTEM.key_points(log.q_left[r], log.q_right[r])
        np.testing.assert_allclose(f.key_left, kl, atol=1e-9)
        np.testing.assert_allclose(f.key_right, kr, atol=1e-9)
        assert f.state == ("detected" if f.dc < SYSTEM.threshold else "safe")
    assert fr.index_at(-1e9) == 0 and fr.index_at(1e9) == len(fr) - 1
    assert fr.frame(fr.index_at(13.0)).t == 13.0


def test_log_frames_of_a_full_log_use_its_columns(tmp_path):
    """A full log (written by replay) is drawn as recorded: its dc, state, key points."""
    from dualarm.analysis.replay import replay
    from dualarm.logs import write_log
    from dualarm.view.frames import LogFrames

    joint = read_log(DATA / "replay_small.csv")
    write_log(tmp_path / "full.csv", replay(joint, SYSTEM, "hysteresis"))
    full = read_log(tmp_path / "full.csv", required=("t",))
    fr = LogFrames(full, SYSTEM)
    assert fr.computed == ""
    for k in (0, 40, 80, 199):
        f = fr.frame(k)
        r = int(fr.rows[k])
        assert f.dc == full.dc[r] and f.state == full.state[r]
        assert f.stiffness_left == full.stiffness_left[r]
        ref = SYSTEM.min_distance(joint.q_left[r], joint.q_right[r])
        assert f.dc == pytest.approx(float(ref.clearance), abs=2e-6)   # 1 um in the file
        kl, _ = SYSTEM.key_points(joint.q_left[r], joint.q_right[r])
        np.testing.assert_allclose(f.key_left, kl, atol=2e-6)


def test_a_verdict_without_its_dc_is_drawn_unknown_never_safe(tmp_path):
    from dualarm.analysis.replay import replay
    from dualarm.logs import write_log
    from dualarm.view.frames import STATE_COLORS, LogFrames

    full = replay(read_log(DATA / "replay_small.csv"), SYSTEM, "paper")
    assert full.state[0] == "safe"
    dc = np.array(full.dc, dtype=np.float64)
    dc[:10] = np.nan               # a damaged log: "safe" rows without their dc
    full.dc = dc
    write_log(tmp_path / "damaged.csv", full)
    fr = LogFrames(read_log(tmp_path / "damaged.csv", required=("t",)), SYSTEM)
    assert fr.frame(0).state == "unknown" and "unknown" in STATE_COLORS
    assert fr.frame(15).state == "safe"


def test_a_stale_or_missing_arms_dc_is_not_shown_as_the_present_one():
    """While an arm's data is old (stale_right) the monitor's dc is of its last pose: the
    big number says "dc unknown" and names the old value as such; other faults keep dc."""
    pytest.importorskip("viser")
    from dualarm.view.frames import Frame
    from dualarm.view.page import ViewPage

    def html(fault):
        fr = Frame(t=1.0, key_left=None, key_right=None, d=0.4, dc=0.1824, df=0.2,
                   pair=(3, 1), witness_left=None, witness_right=None, state="fault",
                   fault=fault, stiffness_left=3000.0, stiffness_right=3000.0, q_left=None,
                   q_right=None)
        return ViewPage._dc_html(fr)

    stale = html("stale_right")
    assert ">dc unknown<" in stale and "dc = " not in stale
    assert "the right arm's data is old; 0.1824 m on its last pose" in stale
    assert "the left arm's data is missing" in html("missing_left")
    assert "dc = 0.1824 m" in html("limit_left")
    fr = Frame(t=1.0, key_left=None, key_right=None, d=0.4, dc=0.1824, df=0.2, pair=(3, 1),
               witness_left=None, witness_right=None, state="fault", fault="stale_right",
               stiffness_left=3000.0, stiffness_right=3000.0, q_left=None, q_right=None)
    md = ViewPage._details_md(fr)
    assert "d = 0.4000 m (of the last pose)" in md and "closest pair (of the last pose)" in md


def test_frames_and_status_carry_the_policys_threshold(tmp_path):
    """The speed-aware df varies tick by tick: the view draws the logged df (and the stream
    sends the tick's df), not the system's constant df."""
    from dualarm.analysis.replay import replay
    from dualarm.logs import write_log
    from dualarm.view.frames import LogFrames

    joint = read_log(DATA / "replay_small.csv")
    write_log(tmp_path / "sa.csv", replay(joint, SYSTEM, "speed-aware"))
    full = read_log(tmp_path / "sa.csv", required=("t",))
    fr = LogFrames(full, SYSTEM)
    df = fr.series("threshold")
    assert np.all(np.isfinite(df)) and df.max() > SYSTEM.threshold + 1e-3  # it moved
    for k in range(len(fr)):
        assert fr.frame(k).df == df[k] == full.threshold[int(fr.rows[k])]
    # a log without the column: the system's df
    write_log(tmp_path / "old.csv", joint)
    old = LogFrames(read_log(tmp_path / "old.csv"), SYSTEM)
    assert old.frame(0).df == SYSTEM.threshold
    # the stream: the tick's df
    mon = CollisionMonitor(SYSTEM, "speed-aware")
    res = None
    for i in range(len(joint)):
        r = mon.step(float(joint.t[i]), joint.q_left[i], joint.q_right[i])
        if r.threshold > SYSTEM.threshold + 1e-3:
            res = r
            break
    assert res is not None
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None)
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=50.0, system=SYSTEM)
    sub = S.StatusSubscriber(pub.address)
    try:
        sub.poll(0.0)                 # SUBSCRIBE
        pub.offer(0, srv, res, joint.q_left[i], joint.q_right[i])
        got = sub.poll(2.0)
        assert got is not None and got.df == res.threshold != SYSTEM.threshold
    finally:
        sub.close()
        pub.close()
        srv.close()


def test_capsule_mesh_is_the_capsule():
    """Every vertex is in or on a capsule (distance <= r from its segment, brute force), and
    each drawn capsule has vertices on its surface (distance = r)."""
    from dualarm.distance.segment import segment_distance
    from dualarm.view.page import capsule_mesh

    rng = np.random.default_rng(3)
    pts = rng.normal(size=(5, 3)) * 0.3
    radii = np.array([0.05, 0.0, 0.08, 0.03])
    v, f = capsule_mesh(pts, radii)
    assert f.max() < len(v) and f.min() >= 0
    d = np.array([[float(segment_distance(pts[k], pts[k + 1], p, p)[0]) for k in range(4)]
                  for p in v.astype(np.float64)])
    inside = (d <= radii + 1e-5) & (radii > 0)
    assert inside.any(axis=1).all()
    on = (np.isclose(d, radii, atol=1e-5) & (radii > 0)).sum(axis=0)
    assert on[1] == 0 and (on[[0, 2, 3]] > 0).all()   # r = 0: no capsule drawn


# ------------------------------------------------------------------------------ CLI
@pytest.mark.parametrize("argv, match", [
    (["view"], "either a LOG or --monitor"),
    (["view", "x.csv", "--monitor", "127.0.0.1:1"], "either a LOG or --monitor"),
    (["view", "x.csv", "--listen", "0.0.0.0:0"], "not a loopback"),
    (["view", "--monitor", "nonsense"], "HOST:PORT"),
])
def test_cli_errors_are_one_line(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_port_in_use_is_refused_before_the_page_starts(capsys):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(DATA / "replay_small.csv"), "--listen",
                     f"127.0.0.1:{port}", "--duration", "0.1"]) == 2
    out, err = capsys.readouterr()
    assert err == f"dualarm view: error: cannot serve on 127.0.0.1:{port}: the port is in use\n"
    assert "http" not in out   # no server banner, no page address


def test_view_says_how_many_rows_it_cannot_place_in_time(tmp_path, capsys):
    lines = (DATA / "replay_small.csv").read_text().splitlines()
    for k in range(11, 31):
        f = lines[k].split(",")
        f[1] = ""                  # t empty
        lines[k] = ",".join(f)
    log = tmp_path / "tnan.csv"
    log.write_text("\n".join(lines) + "\n")
    assert main(["view", str(log), "--listen", "127.0.0.1:0", "--duration", "0.2"]) == 0
    assert "20 of 200 rows have no finite t and are not shown" in capsys.readouterr().out


def test_view_of_a_log_in_degrees_says_so(capsys):
    """A joint log in degrees read as rad: the view says so (and on the page), as replay
    does, and suggests --degrees; with --degrees it does not."""
    log = str(DATA / "replay_small_deg.csv")
    assert main(["view", log, "--preset", "paper", "--listen", "127.0.0.1:0",
                 "--duration", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "200 of 200 rows fault on joint limits" in out
    assert "the log is probably in degrees: view it with --degrees" in out
    assert main(["view", log, "--preset", "paper", "--listen", "127.0.0.1:0",
                 "--duration", "0.2", "--degrees"]) == 0
    assert "probably in degrees" not in capsys.readouterr().out


def test_monitor_cli_refuses_a_remote_publish_address(capsys):
    # protocol 1 needs no key file, so the publish address is what is refused
    assert main(["monitor", "--protocol", "1", "--publish", "0.0.0.0:0", "--duration",
                 "0.1"]) == 2
    err = capsys.readouterr().err
    assert "status stream" in err and "not a loopback" in err and err.count("\n") == 1


# --------------------------------------------------------------------- the real browser
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                   "(Debian: apt-get install chromium; .ci/run does it)")


class _Page:
    """One Chromium tab through the DevTools protocol."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.n = 0
        self.requests: list[str] = []

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            m = json.loads(self.ws.recv(timeout=60))
            if m.get("method") == "Network.requestWillBeSent":
                self.requests.append(m["params"]["request"]["url"])
            if m.get("id") == self.n:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]

    def text(self) -> str:
        r = self.call("Runtime.evaluate", returnByValue=True,
                      expression="document.body ? document.body.innerText : ''")
        return r["result"].get("value", "")

    def wait_text(self, needle: str, deadline: float = 90.0) -> str:
        end = time.monotonic() + deadline
        txt = ""
        while time.monotonic() < end:
            txt = self.text()
            if needle in txt:
                return txt
            time.sleep(0.3)
        raise AssertionError(f"{needle!r} not on the page after {deadline} s; page text: "
                             f"{txt[:600]!r}")

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        # close viser's notifications (e.g. "Software WebGL rendering detected", which has
        # an orange bar): a fact of the headless test browser, not part of the scene
        r = self.call("Runtime.evaluate", returnByValue=True, expression=(
            "(() => { const b = document.querySelectorAll("
            "'.mantine-Notification-closeButton'); b.forEach(x => x.click()); "
            "return b.length; })()"))
        if r["result"].get("value"):
            time.sleep(1.0)   # its closing animation
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")), data


@pytest.fixture(scope="module")
def browser():
    from websockets.sync.client import connect

    if CHROMIUM is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    ud = tempfile.mkdtemp(prefix="dualarm-chromium-")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={ud}", "--remote-debugging-port=0",
             "--window-size=1280,800", "about:blank"]
    proc = subprocess.Popen([CHROMIUM, *flags], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    port_file = Path(ud) / "DevToolsActivePort"
    end = time.monotonic() + 60
    while time.monotonic() < end and not (port_file.exists()
                                          and port_file.read_text().count("\n") >= 1):
        time.sleep(0.1)
    port = port_file.read_text().split("\n")[0]
    tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
    ws = connect(next(t for t in tabs if t["type"] == "page")["webSocketDebuggerUrl"],
                 max_size=1 << 27, open_timeout=30)
    page = _Page(ws)
    page.call("Network.enable")
    page.call("Page.enable")
    try:
        yield page
    finally:
        ws.close()
        proc.terminate()
        proc.wait(30)
        shutil.rmtree(ud, ignore_errors=True)


@contextlib.contextmanager
def _view(*argv):
    """``dualarm view ARGV --listen 127.0.0.1:0``; yields (process, url)."""
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "dualarm", "view", *argv, "--preset",
                             "paper", "--listen", "127.0.0.1:0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            text=True, env=env)
    url = None
    try:
        for line in proc.stdout:
            if "serving http://" in line:
                url = line.split("serving ", 1)[1].split()[0]
                break
        assert url, f"dualarm view did not start: {proc.stderr.read()[:2000]}"
        yield proc, url
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def _stop(proc, page=None) -> tuple[int, str]:
    if page is not None:   # leave first: a connected page slows the server's shutdown
        page.call("Page.navigate", url="about:blank")
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(60)
    return rc, proc.stderr.read()


def _arm_pixels(img: np.ndarray) -> tuple[int, int]:
    """Pixels of orange (left arm) and blue (right arm) hue in the 3D area, left of the
    control panel; lit and translucent, so by hue, not by exact colour. The grid, the
    background and the axes' red/green/blue thin lines hardly count."""
    a = img[:, : int(img.shape[1] * 0.66)].astype(np.int64)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    orange = (r - b > 90) & (r > g) & (g > b)
    blue = (b - r > 70) & (b > g) & (g > r)
    return int(orange.sum()), int(blue.sum())


@needs_browser
def test_browser_shows_the_scene_and_the_dc_of_the_current_frame(browser, tmp_path):
    log = read_log(DATA / "replay_small.csv")
    r = int(np.flatnonzero(log.t == 12.75)[0])
    ref = SYSTEM.min_distance(log.q_left[r], log.q_right[r])   # independent of the view
    expect = f"dc = {float(ref.clearance):.4f} m"
    with _view(str(DATA / "replay_small.csv"), "--at", "12.75") as (proc, url):
        browser.requests.clear()
        browser.call("Page.navigate", url=url)
        txt = browser.wait_text(expect)
        assert "state detected" in txt and "t = 12.750 s" in txt and "N/m" in txt
        # the scene: wait until both arms are drawn (polled, long deadline)
        end = time.monotonic() + 90
        while True:
            img, png = browser.screenshot()
            o, b = _arm_pixels(img)
            if (o > 200 and b > 200) or time.monotonic() > end:
                break
            time.sleep(0.5)
        (tmp_path / "view.png").write_bytes(png)
        assert o > 200 and b > 200, f"arms not drawn: {o} orange, {b} blue pixels"
        assert img.std() > 20.0   # not blank
        rc, err = _stop(proc, browser)
    assert rc == 0, err
    # no download: every request of the page went to the viewer itself (or data:/blob:)
    host = url.rstrip("/")
    foreign = [u for u in browser.requests if not (u.startswith(host) or u.startswith(
        ("data:", "blob:", "about:", host.replace("http", "ws"))))]
    assert browser.requests and foreign == []


@needs_browser
def test_browser_says_when_the_log_cannot_be_read(browser, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,dc\n0.0,0.5\n0.1,abc\n")
    with _view(str(bad)) as (proc, url):
        browser.call("Page.navigate", url=url)
        txt = browser.wait_text("Error:")
        assert "cannot show the log" in txt and "bad.csv:3" in txt and "dc unknown" in txt
        time.sleep(2.0)   # give the scene time to draw anything it (wrongly) would
        o, b = _arm_pixels(browser.screenshot()[0])
        assert o < 100 and b < 100, "arms drawn without data"
        rc, err = _stop(proc, browser)
    assert rc == 2
    lines = [x for x in err.splitlines() if x.strip()]
    assert lines[0].startswith("dualarm view: error: ") and "bad.csv:3" in lines[0]
    assert "Traceback" not in err


@needs_browser
def test_browser_says_when_nothing_publishes(browser):
    port = free_udp_port()
    with _view("--monitor", f"127.0.0.1:{port}") as (proc, url):
        browser.call("Page.navigate", url=url)
        txt = browser.wait_text("nothing is publishing")
        assert "dc unknown" in txt and "safe" not in txt
        rc, err = _stop(proc, browser)
    assert rc == 2
    assert err.splitlines()[0].startswith("dualarm view: error: nothing is publishing at "
                                          f"127.0.0.1:{port}")
    assert "Traceback" not in err


def _cover_opacity(browser) -> float:
    """The computed opacity of the live page's staleness cover (-1: not on the page)."""
    r = browser.call("Runtime.evaluate", returnByValue=True, expression=(
        "(() => { const e = document.getElementById('dualarm-stale'); "
        "return e ? parseFloat(getComputedStyle(e).opacity) : -1; })()"))
    return float(r["result"].get("value", -1))


@needs_browser
def test_browser_live_from_a_monitor(browser, tmp_path):
    """dualarm monitor --publish, two arms fed from this test, dualarm view --monitor."""
    pport = free_udp_port()
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    key_file = P.write_keys(tmp_path / "keys", KEYS)
    mon = subprocess.Popen([sys.executable, "-m", "dualarm", "monitor", "--listen",
                            "127.0.0.1:0", "--timeout", "0.2", "--quiet", "--preset", "paper",
                            "--key-file", str(key_file), "--publish", f"127.0.0.1:{pport}"],
                           stdout=subprocess.PIPE, text=True, env=env)
    ql, qr = np.full(7, 0.3), np.full(7, -0.2)
    expect = f"dc = {float(SYSTEM.min_distance(ql, qr).clearance):.4f} m"
    stop = threading.Event()
    try:
        line = mon.stdout.readline()
        host, port = line.split("listening on ", 1)[1].split()[0].rsplit(":", 1)

        def feed():
            with Client("left", (host, int(port)), key=KEYS) as cl, \
                    Client("right", (host, int(port)), key=KEYS) as cr:
                while not stop.is_set():
                    cl.send_joint_state(ql)
                    cr.send_joint_state(qr)
                    cl.receive(0.0)
                    cr.receive(0.0)
                    time.sleep(0.005)

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        # the monitor signs its stream: the viewer verifies it with the status key alone
        viewer_keys = P.write_keys(tmp_path / "viewer-keys", KEYS.only("status"))
        with _view("--monitor", f"127.0.0.1:{pport}", "--key-file", str(viewer_keys)) as (
                proc, url):
            browser.call("Page.navigate", url=url)
            txt = browser.wait_text(expect)
            assert "received" in txt and "dropped 0" in txt and "state safe" in txt
            assert "status stream signed and verified" in txt and "UNSIGNED" not in txt
            end = time.monotonic() + 30   # a live viewer: no cover (after any stall)
            while _cover_opacity(browser) != 0.0 and time.monotonic() < end:
                time.sleep(0.3)
            assert _cover_opacity(browser) == 0.0
            # the viewer freezes (its page stays in the browser): the browser covers dc
            # by itself once no update came for PAGE_STALE_AFTER s
            proc.send_signal(signal.SIGSTOP)
            try:
                end = time.monotonic() + 60
                while _cover_opacity(browser) < 1.0 and time.monotonic() < end:
                    time.sleep(0.5)
                assert _cover_opacity(browser) == 1.0, "a frozen viewer's page shows its dc"
            finally:
                proc.send_signal(signal.SIGCONT)
            rc, _ = _stop(proc, browser)
        assert rc == 0
    finally:
        stop.set()
        mon.send_signal(signal.SIGINT)
        mon.wait(60)
        mon.stdout.close()


@needs_browser
def test_browser_says_when_the_status_stream_is_unsigned(browser, tmp_path):
    """A monitor without keys (protocol 1) publishes an unsigned stream: a viewer without a
    key shows it under an UNSIGNED banner; a viewer with the status key refuses it."""
    pport = free_udp_port()
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    mon = subprocess.Popen([sys.executable, "-m", "dualarm", "monitor", "--listen",
                            "127.0.0.1:0", "--timeout", "0.2", "--quiet", "--preset", "paper",
                            "--protocol", "1", "--publish", f"127.0.0.1:{pport}"],
                           stdout=subprocess.PIPE, text=True, env=env)
    ql, qr = np.full(7, 0.3), np.full(7, -0.2)
    expect = f"dc = {float(SYSTEM.min_distance(ql, qr).clearance):.4f} m"
    stop = threading.Event()
    try:
        line = mon.stdout.readline()
        host, port = line.split("listening on ", 1)[1].split()[0].rsplit(":", 1)
        assert "UNSIGNED" in mon.stdout.readline() + mon.stdout.readline()

        def feed():
            with Client("left", (host, int(port))) as cl, \
                    Client("right", (host, int(port))) as cr:
                while not stop.is_set():
                    cl.send_joint_state(ql)
                    cr.send_joint_state(qr)
                    cl.receive(0.0)
                    cr.receive(0.0)
                    time.sleep(0.005)

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        with _view("--monitor", f"127.0.0.1:{pport}") as (proc, url):
            browser.call("Page.navigate", url=url)
            browser.wait_text(expect)
            txt = browser.wait_text("UNSIGNED status stream")
            assert "not authenticated" in txt and "signed and verified" not in txt
            rc, _ = _stop(proc, browser)
        assert rc == 0
        viewer_keys = P.write_keys(tmp_path / "viewer-keys", KEYS.only("status"))
        with _view("--monitor", f"127.0.0.1:{pport}", "--key-file", str(viewer_keys)) as (
                proc, url):
            browser.call("Page.navigate", url=url)
            # the banner and its detail are drawn by separate updates: wait for each
            browser.wait_text("REFUSED")
            browser.wait_text("unsigned status datagram")
            txt = browser.wait_text("dc unknown")
            assert "REFUSED" in txt and "unsigned status datagram" in txt
            assert expect not in txt and "state safe" not in txt
            rc, err = _stop(proc, browser)
        assert rc == 2 and "REFUSED" in err and "Traceback" not in err
    finally:
        stop.set()
        mon.send_signal(signal.SIGINT)
        mon.wait(60)
        mon.stdout.close()


def test_page_in_process_draws_a_frame_and_never_shares():
    from dualarm.view.frames import STATE_COLORS, LogFrames
    from dualarm.view.page import ViewPage

    fr = LogFrames(read_log(DATA / "replay_small.csv"), SYSTEM)
    f = fr.frame(fr.index_at(12.75))
    page = ViewPage(SYSTEM, host="127.0.0.1", port=0, title="t", replay=(12.5, 13.5, 0.005))
    try:
        assert page.port > 0
        assert page.server.request_share_url() is None   # no public tunnel
        page.draw(f, history={"t": fr.t, "dc": fr.series("dc"),
                              "k_left": fr.series("stiffness_left"),
                              "k_right": fr.series("stiffness_right")})
        assert f"dc = {f.dc:.4f} m" in page.big.content and f.state == "detected"
        assert tuple(page._closest.colors[0, 0]) == STATE_COLORS["detected"]
        np.testing.assert_allclose(page._closest.points[0],
                                   np.stack([f.witness_left, f.witness_right]), atol=1e-6)
        assert page.chart_dc.data[0].size <= 1000
        page.show_unknown("stale")
        assert "dc unknown" in page.big.content and not page._closest.visible
        page.show_error("x < y")
        assert page.error.visible and "x &lt; y" in page.error.content
        page.show_error("")
        assert not page.error.visible
        # whether the live stream is authenticated, said on the page
        assert not page.trust.visible
        page.show_trust("unsigned")
        assert page.trust.visible and "UNSIGNED status stream" in page.trust.content
        page.show_trust("verified")
        assert "signed and verified" in page.trust.content
        page.show_trust("")
        assert not page.trust.visible
        with pytest.raises(ValueError, match="kind"):
            page.show_trust("maybe")
    finally:
        page.close()


# ------------------------------------------------------------------- URDF link meshes
def test_page_places_urdf_link_meshes(tmp_path):
    """Two LBR iiwa 14 from pybullet_data's URDF: one scene mesh per collision mesh of every
    link, placed at base @ link_poses (rotation checked against viser's own SO3)."""
    pytest.importorskip("yourdfpy")
    pybullet_data = pytest.importorskip("pybullet_data")
    vtf = pytest.importorskip("viser.transforms")
    from dualarm.model.arm import Arm
    from dualarm.view.frames import Frame as VFrame
    from dualarm.view.frames import witness_points
    from dualarm.view.page import ViewPage

    urdf = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
    arm = Arm.from_urdf(urdf, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name="iiwa14")
    n_meshes = sum(len(lk.meshes) for lk in arm.links)
    assert n_meshes >= 8
    try:
        system = SYSTEM.replace(left=arm, right=arm)
    except AttributeError as exc:   # the distance kernels still read DH tables
        pytest.skip(f"DualArmSystem does not take URDF arms yet in this tree ({exc})")
    ql, qr = np.array([0.4, 0.5, -0.3, -1.0, 0.2, 0.6, 0.1]), np.full(7, -0.3)
    kl, kr = system.key_points(ql, qr)
    res = system.min_distance(ql, qr)
    wl, wr = witness_points(kl, kr, res.pair)
    fr = VFrame(t=0.0, key_left=kl, key_right=kr, d=float(res.distance),
                dc=float(res.clearance), df=system.threshold,
                pair=tuple(int(v) for v in res.pair), witness_left=wl, witness_right=wr,
                state="safe", fault="", stiffness_left=100.0, stiffness_right=100.0,
                q_left=ql, q_right=qr)
    page = ViewPage(system, host="127.0.0.1", port=0, title="urdf")
    try:
        page.draw(fr)
        for side, q, base in (("left", ql, system.base_left), ("right", qr, system.base_right)):
            meshes = page._arms[side]["meshes"]
            assert len(meshes) == n_meshes
            poses = base @ arm.link_poses(q)
            for li, mh in meshes:
                assert mh.visible
                np.testing.assert_allclose(mh.position, poses[li][:3, 3], atol=1e-6)
                ref = vtf.SO3.from_matrix(poses[li][:3, :3]).wxyz
                got = np.asarray(mh.wxyz)
                assert min(np.abs(got - ref).max(), np.abs(got + ref).max()) < 1e-6
    finally:
        page.close()


# ------------------------------------------------------------ the monitor's system on the stream
def test_system_datagram_roundtrip_and_rejects():
    from dualarm.logs import log_system

    rec = log_system(SYSTEM)
    data = S.encode_system(3, S.system_id(SYSTEM), rec.text())
    msg = S.decode_system(data)
    assert (msg.seq, msg.system_id) == (3, S.system_id(SYSTEM))
    assert msg.log_system().digest == rec.digest and msg.log_system().name == "paper"
    assert len(data) < 1500  # one Ethernet frame for a DH system
    with pytest.raises(S.StatusFormatError, match="CRC"):
        S.decode_system(data[:-5] + bytes([data[-5] ^ 1]) + data[-4:])
    with pytest.raises(S.StatusFormatError, match="not SYSTEM"):
        S.decode_system(S.encode_status(_status()))
    assert S.decode_control(S.encode_control(S.MSG_SUBSCRIBE, 1,
                                             flags=S.FLAG_WANT_SYSTEM)) == (S.MSG_SUBSCRIBE, 1)


def test_a_subscriber_gets_the_monitors_system_and_asks_again_when_it_changes():
    """New subscribers get the SYSTEM; the STATUS stays as small as before; a viewer whose
    SYSTEM does not describe the STATUS system_id asks for it in its renewals."""
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None)
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=50.0, system=SYSTEM)
    sub = S.StatusSubscriber(pub.address, renew=0.0)
    try:
        mon = CollisionMonitor(SYSTEM)
        ql, qr = np.full(7, 0.1), np.full(7, 0.2)
        res = mon.step(0.0, ql, qr)
        sub.poll(0.0)
        for k in range(100):         # 0.1 s by the tick clock: 5 STATUS, 1 SYSTEM
            pub.offer(1_000_000 * k, srv, res, ql, qr)
        assert pub.seq == 5 and pub.systems_sent == 1
        while sub.poll(1.0) is not None and sub.received < 5:
            pass
        assert sub.system_message is not None
        assert sub.system_message.system_id == sub.last.system_id == S.system_id(SYSTEM)
        assert sub.system_message.log_system().digest == pub_digest(SYSTEM)
        # a viewer holding another system's document asks for the SYSTEM again
        sub.system_message = S.SystemMessage(seq=0, system_id=1, text="")
        sub.poll(0.0)                                   # SUBSCRIBE with FLAG_WANT_SYSTEM
        pub.offer(200_000_000, srv, res, ql, qr)        # reads it, answers at once
        assert pub.systems_sent == 2
        sub.poll(1.0)
        assert sub.system_message.system_id == S.system_id(SYSTEM)
    finally:
        sub.close()
        pub.close()
        srv.close()


def test_a_per_link_system_datagram_arrives_whole_and_verifies():
    """A per-link system's SYSTEM datagram is tens of kB (iiwa7-links: about 28 kB): the
    subscriber reads it whole, its tag verifies and the viewer gets the monitor's system."""
    from dualarm.geometry.presets import preset

    links = preset("iiwa7-links").system
    srv = MonitorServer(links, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None)
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=50.0, system=links, key=KEYS.status)
    sub = S.StatusSubscriber(pub.address, renew=0.0, key=KEYS.status)
    try:
        mon = CollisionMonitor(links)
        ql, qr = np.full(7, 0.1), np.full(7, 0.2)
        res = mon.step(0.0, ql, qr)
        sub.poll(0.0)
        for k in range(100):
            pub.offer(1_000_000 * k, srv, res, ql, qr)
        assert pub.systems_sent == 1
        while sub.poll(1.0) is not None and sub.received < 5:
            pass
        assert sub.bad == 0, sub.last_refusal
        assert sub.system_message is not None
        assert sub.system_message.log_system().digest == pub_digest(links)
    finally:
        sub.close()
        pub.close()
        srv.close()


def pub_digest(system) -> str:
    from dualarm.logs import log_system

    return log_system(system).digest


def test_live_view_switches_to_the_monitors_system():
    """dualarm view --monitor draws the viewer's own system until the monitor's SYSTEM
    describes the system_id of its STATUS, then the monitor's (the scene rebuilt)."""
    from dualarm.cli.view import _Drawn
    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.logs import log_system
    from dualarm.view.page import ViewPage

    own = preset(DEFAULT_PRESET).system
    page = ViewPage(own, host="127.0.0.1", port=0, title="t")

    class Sub:
        system_message = None

    try:
        drawn = _Drawn(own, S.system_id(own))
        st = _status()      # the monitor runs SYSTEM (paper)
        assert "not known yet" in drawn.follow(Sub, st, page)
        assert page.system is own
        Sub.system_message = S.decode_system(
            S.encode_system(1, S.system_id(SYSTEM), log_system(SYSTEM).text()))
        assert drawn.follow(Sub, st, page) == ""
        assert log_system(page.system).digest == log_system(SYSTEM).digest
        # the page names it, not only the console
        assert f"system: {log_system(SYSTEM).label}, the monitor's" in page.header.content
        np.testing.assert_array_equal(page._radii, SYSTEM.radii)
        assert drawn.follow(Sub, st, page) == ""   # no rebuild while it stays the same
        assert "capsules" in page._arms["left"]
    finally:
        page.close()


def test_a_signed_stream_signs_and_addresses_its_system():
    """With the status key the SYSTEM is signed and addressed to the viewer's nonce; an
    unsigned or forged SYSTEM is refused, never drawn."""
    from dualarm.logs import log_system

    key = b"s" * 32
    text = log_system(SYSTEM).text()
    data = S.encode_system(1, S.system_id(SYSTEM), text, key=key, nonce=77)
    msg = S.decode_system(data, key=key)
    assert msg.signed and msg.nonce == 77 and msg.log_system().name == "paper"
    with pytest.raises(S.StatusFormatError, match="unsigned SYSTEM"):
        S.decode_system(S.encode_system(1, 5, text), key=key)
    with pytest.raises(S.StatusFormatError, match="signature"):
        S.decode_system(data[:40] + bytes([data[40] ^ 1]) + data[41:], key=key)
    srv = MonitorServer(SYSTEM, keys=KEYS, listen=("127.0.0.1", 0), status_interval=None)
    pub = S.StatusPublisher(("127.0.0.1", 0), rate=50.0, system=SYSTEM, key=key)
    sub = S.StatusSubscriber(pub.address, key=key)
    try:
        res = CollisionMonitor(SYSTEM).step(0.0, np.full(7, 0.1), np.full(7, 0.2))
        sub.poll(0.0)
        for k in range(100):
            pub.offer(1_000_000 * k, srv, res, np.full(7, 0.1), np.full(7, 0.2))
        while sub.poll(1.0) is not None and sub.received < 5:
            pass
        assert sub.system_message is not None and sub.system_message.signed
        assert sub.system_message.nonce == sub.nonce
    finally:
        sub.close()
        pub.close()
        srv.close()


def test_a_live_page_covers_its_dc_in_the_browser_when_it_is_not_updated():
    """The live dc block carries a cover that a CSS animation shows after PAGE_STALE_AFTER
    s; every update is a new element (its animation starts again); a replay page has none;
    a grey page withdraws the details of the last status."""
    from dualarm.view.page import PAGE_STALE_AFTER, ViewPage

    live = ViewPage(SYSTEM, host="127.0.0.1", port=0, title="t")
    replay = ViewPage(SYSTEM, host="127.0.0.1", port=0, title="t", replay=(0.0, 1.0, 0.1))
    try:
        live.show_unknown("no status for 0.6 s: unknown")
        first = live.big.content
        assert f"animation:dualarm-stale 0.01s linear {PAGE_STALE_AFTER:g}s forwards" in first
        assert "@keyframes dualarm-stale" in first and 'id="dualarm-stale"' in first
        live.show_unknown("no status for 0.6 s: unknown")
        assert live.big.content != first           # a new element: the animation restarts
        assert live.details.content.startswith("d, the closest pair and the commanded "
                                               "stiffness: unknown")
        replay.show_unknown("no data")
        assert "dualarm-stale" not in replay.big.content
    finally:
        live.close()
        replay.close()


def test_a_viewer_without_a_key_is_told_so_all_along(capsys, monkeypatch):
    """No status arrives (nothing answers there): the reason, on the console and in the
    page's banner, names the missing --key-file every time it is said, never "this
    viewer's status key is not its own"."""
    import socket

    from dualarm.view.page import ViewPage

    banners = []
    show = ViewPage.show_error

    def keep(self, message):
        banners.append(message)
        show(self, message)

    monkeypatch.setattr(ViewPage, "show_error", keep)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))      # a port that takes SUBSCRIBEs and never answers
        port = s.getsockname()[1]
        assert main(["view", "--monitor", f"127.0.0.1:{port}", "--listen", "127.0.0.1:0",
                     "--duration", "1.2"]) == 2
    err = capsys.readouterr().err
    assert "this viewer has no --key-file (its status key)" in err
    said = [b for b in banners if b]
    assert len(said) > 1 and all("this viewer has no --key-file" in b for b in said), said


def test_a_refusal_that_only_counts_up_is_said_once_on_the_console():
    from dualarm.cli.view import _gist

    a = "12 status datagram(s) REFUSED so far (not shown): unsigned (version 1)"
    b = "853 status datagram(s) REFUSED so far (not shown): unsigned (version 1)"
    assert _gist(a) == _gist(b)
    assert _gist(a) != _gist("12 status datagram(s) REFUSED so far (not shown): old")
    assert _gist("no status from h:1 for 0.6 s") == _gist("no status from h:1 for 12.4 s")


def test_an_at_outside_the_log_is_said(capsys):
    assert main(["view", str(DATA / "replay_small.csv"), "--listen", "127.0.0.1:0",
                 "--duration", "0.2", "--at", "1000"]) == 0
    out = capsys.readouterr().out
    assert "--at 1000 s is outside the log (12.5 .. 13.495 s): showing t = 13.495 s" in out


def test_the_trust_line_goes_when_no_verified_status_is_current(capsys, monkeypatch):
    """A signed status, then nothing (the monitor stopped): the green "signed and
    verified" line is taken away with the status, not left beside a grey page; the banner
    names a stopped or stuck monitor among the causes."""
    import dualarm.service.status_stream as SS
    from dualarm.view.page import ViewPage

    kinds, banners = [], []
    trust, show = ViewPage.show_trust, ViewPage.show_error

    def keep_trust(self, kind):
        kinds.append(kind)
        trust(self, kind)

    def keep_banner(self, message):
        banners.append(message)
        show(self, message)

    class OneThenSilence:
        bad, last_refusal, error, system_message = 0, "", "", None

        def __init__(self, *a, **kw):
            self._left = [_status(signed=True, system_id=0)]

        def poll(self, timeout):
            if self._left:
                return self._left.pop()
            time.sleep(timeout)
            return None

        def close(self):
            pass

    monkeypatch.setattr(ViewPage, "show_trust", keep_trust)
    monkeypatch.setattr(ViewPage, "show_error", keep_banner)
    monkeypatch.setattr(SS, "StatusSubscriber", OneThenSilence)
    assert main(["view", "--monitor", "127.0.0.1:9", "--listen", "127.0.0.1:0",
                 "--duration", "1.2"]) == 0
    assert "verified" in kinds and kinds[-1] == "", kinds
    assert any("the monitor is stopped or stuck" in b for b in banners if b), banners


def test_the_page_of_a_replay_says_what_the_console_says_about_the_log(tmp_path,
                                                                        monkeypatch):
    """A cut last line, an --at outside the log and a t that goes back in the file are
    said on the page (its notes), not only on the console."""
    from dualarm.view.page import ViewPage

    notes = []
    draw = ViewPage.draw

    def keep(self, fr, **kw):
        notes.append(kw.get("notes", ""))
        draw(self, fr, **kw)

    monkeypatch.setattr(ViewPage, "draw", keep)
    monkeypatch.setattr(ViewPage, "clients", lambda self: 1)   # as if a browser looked
    text = (DATA / "replay_small.csv").read_text()
    lines = text.splitlines(keepends=True)
    (tmp_path / "cut.csv").write_text("".join(lines[:40]) + lines[40][:10])
    (tmp_path / "back.csv").write_text("".join(lines) + "".join(lines[5:15]))
    assert main(["view", str(tmp_path / "cut.csv"), "--listen", "127.0.0.1:0",
                 "--duration", "0.3", "--at", "1e6"]) == 0
    assert notes and "warning:" in notes[-1] and "is outside the log" in notes[-1]
    notes.clear()
    assert main(["view", str(tmp_path / "back.csv"), "--listen", "127.0.0.1:0",
                 "--duration", "0.3"]) == 0
    assert notes and "t goes back 1 time(s) in the file" in notes[-1], notes[-1]
