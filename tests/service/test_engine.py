"""The socket-free tick engine: watchdog and fault logic with explicit times, memory.

Every time here is an explicit integer (ns); nothing reads a clock or opens a socket.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dualarm.distance.system import DualArmSystem
from dualarm.service import protocol as P
from dualarm.service.engine import Engine, LatencyHistogram
from tests.support import DATA, ROOT

SYSTEM = DualArmSystem.paper()
KEYS = P.generate_keys()
MS = 1_000_000
TIMEOUT = 0.005
K_STIFF = 3000.0
QL = (0.3, 0.5, -0.2, -1.0, 0.1, 0.4, 0.0)
QR = (-0.4, 0.2, 0.3, -0.8, -0.2, 0.6, 0.5)


def engine(**kw) -> Engine:
    return Engine(SYSTEM, timeout=kw.pop("timeout", TIMEOUT), idle=kw.pop("idle", 1.0),
                  epoch=9, keys=kw.pop("keys", KEYS), **kw)


def js(arm: str, seq: int, epoch: int = 1, q=None) -> P.JointState:
    return P.JointState(arm, seq, epoch, seq * 1e-3, QL if q is None and arm == "left"
                        else QR if q is None else q)


def answers(out, keys=KEYS) -> dict[str, P.StateCommand]:
    got = {}
    for addr, data in out.answers:
        m = P.decode(data, accept=(P.MSG_STATE_COMMAND,), keys=keys)
        assert isinstance(m, P.StateCommand), m
        got[m.arm] = m
        assert addr == ("addr", m.arm)
    return got


def test_missing_then_safe_with_the_exact_distance():
    e = engine()
    out = e.on_joint_state(js("left", 1), 10 * MS, ("addr", "left"))
    assert out.trigger == "left" and out.tick == 1
    a = answers(out)
    assert set(a) == {"left"}  # the right arm was never heard: nobody to answer
    assert a["left"].state == "fault" and a["left"].fault == "missing_right"
    assert a["left"].stiffness_left == a["left"].stiffness_right == K_STIFF
    out = e.on_joint_state(js("right", 1), 11 * MS, ("addr", "right"))
    a = answers(out)
    ref = SYSTEM.min_distance(np.array(QL), np.array(QR))
    for c in a.values():
        assert math.isclose(c.clearance, float(ref.clearance), rel_tol=0, abs_tol=1e-12)
        assert c.seq_left == 1 and c.seq_right == 1 and c.tick == 2 and c.epoch == 9
        assert c.threshold == SYSTEM.threshold and c.t == pytest.approx(0.011)
        assert c.force_left == (0.0, 0.0, 0.0) or all(map(math.isfinite, c.force_left))
    want = "safe" if float(ref.clearance) >= SYSTEM.threshold else "detected"
    assert a["left"].state == want and a["left"].t_echo == 1e-3
    assert e.counts()["states"][want] == 1 and e.counts()["faults"] == {"missing_right": 1}


def test_stale_is_judged_on_arrival_times_and_recovers_on_the_next_accepted():
    e = engine()
    e.on_joint_state(js("left", 1), 0, ("addr", "left"))
    e.on_joint_state(js("right", 1), 1 * MS, ("addr", "right"))
    # left again 5 ms after its last arrival (exactly the timeout): still fresh
    out = e.on_joint_state(js("left", 2), 5 * MS, ("addr", "left"))
    assert out.result.fault == ""
    # the right arm's last arrival is 1 ms; at 6.000001 ms it is more than 5 ms old
    out = e.on_joint_state(js("left", 3), 6 * MS + 1, ("addr", "left"))
    assert out.result.fault == "stale_right" and out.result.state == "fault"
    assert all(c.stiffness == K_STIFF for c in answers(out).values())
    # the next accepted right datagram clears it at once
    out = e.on_joint_state(js("right", 2), 7 * MS, ("addr", "right"))
    assert out.result.fault == "" and out.result.state != "fault"
    c = e.counts()
    assert c["to_fault"] == 1 and c["from_fault"] == 2  # missing_right, then stale_right


def test_both_stale_names_left_first_and_the_timer_ticks_every_timeout():
    e = engine()
    e.on_joint_state(js("left", 1), 0, ("addr", "left"))
    e.on_joint_state(js("right", 1), 1 * MS, ("addr", "right"))
    assert e.next_timer_ns(2 * MS) == 6 * MS
    assert e.on_timer(6 * MS - 1) is None
    out = e.on_timer(6 * MS)
    assert out.trigger == "watchdog" and out.result.fault == "stale_left"
    a = answers(out)
    assert set(a) == {"left", "right"} and all(c.trigger == "watchdog" for c in a.values())
    assert e.next_timer_ns(6 * MS) == 11 * MS
    assert e.on_timer(11 * MS).tick == 4
    assert e.counts()["watchdog_faults"] == {"stale_left": 2}


def test_watchdog_stops_after_idle_and_resumes_with_the_next_accepted_datagram():
    e = engine(idle=0.1)
    e.on_joint_state(js("left", 1), 0, ("addr", "left"))
    n = 0
    t = 0
    while (due := e.next_timer_ns(t)) is not None:
        t = due
        if e.on_timer(t) is not None:
            n += 1
    assert t == 100 * MS and n == 19  # 5, 10, ... 95 ms; at 100 ms nobody heard for idle
    assert e.on_timer(500 * MS) is None and e.next_timer_ns(500 * MS) is None
    # a dropped datagram does not resume it; an accepted one does
    assert e.on_datagram(b"junk", 600 * MS, ("addr", "left")) is None
    assert e.next_timer_ns(600 * MS) is None
    out = e.on_datagram(P.encode_joint_state(arm="left", seq=2, epoch=1, t=0.0, q=QL,
                                             key=KEYS), 601 * MS, ("addr", "left"))
    assert out is not None and e.next_timer_ns(601 * MS) == 606 * MS


def test_a_backlog_processed_late_is_not_stale():
    """Arrival times are the kernel's: a server stall does not make on-time arms stale."""
    e = engine()
    e.on_joint_state(js("left", 1), 0, ("addr", "left"))
    for k in range(1, 40):  # 1 kHz per arm, half a period apart, all "processed" late
        out = e.on_joint_state(js("right" if k % 2 else "left", k + 1), k * MS // 2,
                               ("addr", "x"))
        if k > 1:
            assert out.result.fault == ""


def test_the_answer_carries_what_the_policy_commands():
    """threshold / force_left / force_right / "stop": read from the TickResult if present."""
    e = engine()
    e.on_joint_state(js("left", 1), 0, ("addr", "left"))
    out = e.on_joint_state(js("right", 1), MS, ("addr", "right"))
    res = out.result
    a = answers(out)["left"]
    assert a.threshold == getattr(res, "threshold", SYSTEM.threshold)
    fl = getattr(res, "force_left", None)
    assert a.force_left == (tuple(float(x) for x in fl) if fl is not None else (0.0,) * 3)
    # the wire carries state "stop" (code 3) and forces exactly
    v = P.TickVerdict(9, 0.5, 0.3, 0.1, 0.15, 3000.0, 3000.0, 1, 1, 1, (2, 3), "stop", "",
                      "left", (1.5, -2.0, 0.25), (0.0, 0.0, -4.0))
    d = P.pack_state_command(v, arm_id=0, seq=1, t_echo=0.4, key=KEYS.left)
    m = P.decode(d, keys=KEYS)
    assert m.state == "stop" and m.force_left == (1.5, -2.0, 0.25)
    assert m.force == (1.5, -2.0, 0.25) and m.force_right == (0.0, 0.0, -4.0)
    assert m.threshold == 0.15


def test_protocol_1_engine_answers_in_protocol_1():
    e = engine(keys=None)
    out = e.on_datagram(P.encode_joint_state(arm="left", seq=1, epoch=3, t=0.0, q=QL), 0,
                        ("addr", "left"))
    ((addr, data),) = out.answers
    assert addr == ("addr", "left")
    assert len(data) == P.COMMAND_SIZE and P.decode(data).state == "fault"
    assert e.on_datagram(P.encode_joint_state(arm="left", seq=2, epoch=3, t=0.0, q=QL,
                                              key=KEYS), MS) is None
    assert e.receiver.drops["version"] == 1


def test_latency_histogram_percentiles_match_numpy_within_a_bin():
    rng = np.random.default_rng(5)
    x = rng.lognormal(11.5, 0.6, 20000).astype(np.int64)  # ns, ~100 us
    h = LatencyHistogram()
    for v in x.tolist():
        h.add(v)
    p = h.percentiles()
    for q in (50, 99):
        exact = float(np.percentile(x, q, method="inverted_cdf")) / 1e3
        assert exact <= p[f"p{q}"] <= exact + 1.0  # upper edge of its 1 us bin
    assert p["max"] == x.max() / 1e3 and p["count"] == x.size
    assert p["mean"] == pytest.approx(x.mean() / 1e3)
    h.add(10**12)  # beyond the last bin: counted, exact max
    assert h.percentiles()["max"] == 1e9 and h.count == x.size + 1
    assert math.isnan(LatencyHistogram().percentiles()["p99"])
    # milliseconds to a second (a loaded machine): 10 us bins
    y = rng.uniform(5e6, 9e8, 5000).astype(np.int64)
    h.clear()
    for v in y.tolist():
        h.add(v)
    p = h.percentiles()
    for q in (50, 99):
        exact = float(np.percentile(y, q, method="inverted_cdf")) / 1e3
        assert exact <= p[f"p{q}"] <= exact + 10.0
    # most samples of a second or more: the percentile is the exact max, an upper bound
    h.clear()
    for v in (5 * 10**9, 2 * 10**9, 3 * 10**9):
        h.add(v)
    assert h.percentiles()["p50"] == h.percentiles()["max"] == 5e6


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def rss_growth(ticks: int) -> tuple[int, int]:
    """(RSS growth in B, ticks) of one engine over ``ticks`` ticks after a warm-up of
    50 000 (``benchmarks/bench_engine_memory.py`` runs it over 10^6 and more)."""
    e = engine()
    qs = {"left": QL, "right": QR}
    now = 0
    arms = ("left", "right")

    def run(a: int, b: int) -> None:
        nonlocal now
        for i in range(a, b):
            now += MS // 2
            arm = arms[i & 1]
            out = e.on_joint_state(P.JointState(arm, i, 1, 0.0, qs[arm]), now,
                                   ("127.0.0.1", 1000 + (i & 1)))
            e.record_latency(50_000 + (i % 997) * 100)
            if i % 5000 == 0:  # a watchdog tick now and then, and a fault episode
                e.on_timer(now + 10 * MS)
                now += 11 * MS
            del out

    run(1, 50_001)  # warm-up: caches, first allocations
    before = _rss()
    run(50_001, 50_001 + ticks)
    return _rss() - before, e.ticks


def test_rss_is_flat_over_ticks():
    """An engine keeps no per-tick memory: 10^5 ticks within 1 MB of RSS (a leak of 16 B
    per tick would grow it by 1.6 MB).

    Measured in a fresh interpreter: in the test process the allocator's state after
    hundreds of other tests (numba, MuJoCo, pyarrow) moves RSS by more than the engine does.
    """
    import subprocess
    import sys

    code = ("import sys; sys.path.insert(0, sys.argv[1]); import tests.service.test_engine as t; "
            "print(*t.rss_growth(100_000))")
    out = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True,
                         text=True, timeout=600, check=True).stdout.split()
    grown, ticks = int(out[0]), int(out[1])
    assert ticks >= 100_000
    assert grown < 1 << 20, f"RSS grew by {grown} B over {ticks} ticks"


def test_tick_times_are_whole_microseconds_and_strictly_increasing():
    """Ticks closer than the log's 1 us resolution still log distinct, increasing t (a
    repeated t at 6 decimals replays as a time fault)."""
    e = engine(t0_ns=0)
    now = 1_000_000_000
    ts = []
    for k in range(40):
        now += 300 if k % 3 else 1   # many ticks well under 1 us apart
        out = e.on_joint_state(js(("left", "right")[k % 2], k // 2 + 1), now)
        assert out is not None
        ts.append(out.row.t)
    ts = np.array(ts)
    assert np.all(np.diff(ts) > 0)
    assert np.all(np.abs(ts * 1e6 - np.round(ts * 1e6)) < 1e-6)   # whole microseconds
    assert len({f"{t:.6f}" for t in ts}) == len(ts)   # distinct as the log writes them


def test_the_log_row_carries_the_commands_sent():
    """The row's threshold / force_left / force_right are the TickResult's, the same values
    as the answers and as the monitor's alone on the same ticks, for a policy that raises
    df and pushes (the rows of a recorded approach)."""

    from dualarm.logs import read_log
    from dualarm.monitor import CollisionMonitor

    rec = read_log(DATA / "replay_small.csv")
    e = engine(policy="combined")
    live = CollisionMonitor(SYSTEM, "combined")
    pushed = raised = 0
    qr = None
    for k in range(len(rec)):
        ql = tuple(rec.q_left[k])
        for arm, now in (("left", 2 * k * MS), ("right", (2 * k + 1) * MS)):
            if arm == "right":
                qr = tuple(rec.q_right[k])
            out = e.on_joint_state(js(arm, k + 1, q=ql if arm == "left" else qr), now,
                                   ("addr", arm))
            res = out.result
            df, fl, fr = out.row.threshold, out.row.force_left, out.row.force_right
            assert df == res.threshold and fl == res.force_left and fr == res.force_right
            a = answers(out)
            assert a[arm].threshold == df and a[arm].force_left == fl
            assert a[arm].force_right == fr
            ref = live.step(now / 1e9, ql, qr)  # the same ticks, the monitor alone
            assert ref.fault == res.fault
            assert (ref.threshold, ref.force_left, ref.force_right) == (df, fl, fr)
            pushed += any(abs(x) > 1.0 for x in fl)
            raised += df > SYSTEM.threshold + 1e-3
    assert pushed > 5 and raised > 5


# --------------------------------------------------------------------------- a backlog, the
# fault hold, time (the socket-free versions of tests/service/test_server.py's)
class _Queue:
    """A socket-like source for Engine.drain: datagrams with their arrival times, and a
    clock that reads `now` (the server woke up late: everything queued arrived before)."""

    def __init__(self, items, now):
        self.items = list(items)
        self.now = now
        self.reads = 0

    def recv(self):
        self.reads += 1
        return self.items.pop(0) if self.items else None

    def clock(self):
        return self.now


def _stream(t0_ns: int, n: int, period_ns: int = MS, start_seq: int = 1):
    """Both arms at 1 kHz from t0 (right half a period after left), encoded, in arrival
    order: [(data, arrival_ns, addr)]."""
    out = []
    for k in range(n):
        for arm, off in (("left", 0), ("right", period_ns // 2)):
            seq = start_seq + k
            data = P.encode_joint_state(arm=arm, seq=seq, epoch=1, t=seq * 1e-3,
                                        q=QL if arm == "left" else QR, key=KEYS)
            out.append((data, t0_ns + k * period_ns + off, ("addr", arm)))
    return out


def test_a_backlog_after_a_stall_is_read_before_the_watchdog_judges():
    """300 ms of both arms queued while the server was stopped: read in budgets of 256,
    no stale tick and no watchdog tick, answers' t non-decreasing."""
    e = engine()
    outs = []

    def emit(out, arrival):
        outs.append(out)

    q = _Queue(_stream(0, 10), 10 * MS)
    while q.items:
        e.drain(q.recv, q.clock, emit)
    q = _Queue(_stream(10 * MS, 300, start_seq=11), 310 * MS)  # the stall: all queued
    passes = 0
    while True:
        passes += 1
        if e.drain(q.recv, q.clock, emit) == 0:
            break
    assert passes >= 3  # the 600 datagrams took more than one budget
    judged = outs[2:]   # after the first tick (missing_right)
    assert len(outs) == 620 and e.ticks_by_trigger["watchdog"] == 0
    assert all(o.result.fault == "" for o in judged)
    assert e.counts()["faults"] == {"missing_right": 1} and e.late_arrivals == 0
    ts = [answers(o)[a].t for o in outs for a in answers(o)]
    assert all(b >= a for a, b in itertools.pairwise(ts))
    rows = [o.row.t for o in outs]
    assert all(b > a for a, b in itertools.pairwise(rows))
    # the log's t is the arrival time of the datagram that made the tick
    assert rows[-1] == pytest.approx((310 * MS - MS // 2) / 1e9, abs=1e-6)


def test_the_watchdog_at_the_read_time_before_the_backlog_would_be_stale():
    """Why drain() judges at the instant up to which the socket is read: a timer at the
    wake-up time with the backlog still queued says stale_left for on-time data."""
    e = engine()
    for data, arr, addr in _stream(0, 5):
        e.on_datagram(data, arr, addr)
    early = e.on_timer(300 * MS)            # the queued 300 ms not read yet
    assert early.result.fault == "stale_left"
    e2 = engine()
    q = _Queue(_stream(0, 300), 300 * MS)
    got = []
    e2.drain(q.recv, q.clock, lambda out, a: got.append(out), budget=256)
    # the budget ran out with data still queued: the watchdog judged at the last arrival
    # read (127.5 ms), not at the wake-up time (300 ms): no watchdog tick, nothing stale
    assert len(got) == 256 and len(q.items) == 344
    assert e2.ticks_by_trigger["watchdog"] == 0 and not e2.counts()["faults"].get("stale_left")


def test_a_late_stamp_is_judged_at_the_previous_instant_and_counted():
    e = engine()
    a = e.on_joint_state(js("left", 1), 10 * MS, ("addr", "left"))
    b = e.on_joint_state(js("right", 1), 9 * MS, ("addr", "right"))  # stamped earlier
    assert e.late_arrivals == 1 and e.counts()["late_arrivals"] == 1
    assert answers(b)["right"].t >= answers(a)["left"].t
    assert b.row.t > a.row.t


def test_one_stale_tick_holds_the_stiff_answers_for_the_hold():
    hold = 0.25
    e = engine(fault_hold=hold)
    outs = []
    k = 0
    for i in range(1000):
        if 400 <= i < 407:  # the right arm misses 7 cycles: stale after 5 ms
            outs.append(e.on_joint_state(js("left", i + 1), i * MS, ("addr", "left")))
            continue
        outs.append(e.on_joint_state(js("left", i + 1), i * MS, ("addr", "left")))
        k += 1
        outs.append(e.on_joint_state(js("right", k), i * MS + MS // 2, ("addr", "right")))
    res = [o.result for o in outs]
    start_hold = [i for i, r in enumerate(res) if r.held and r.fault == "missing_right"]
    assert start_hold and res[start_hold[-1] + 1].state == "safe"  # the start-up fault too
    stale = [i for i, r in enumerate(res) if r.fault == "stale_right" and not r.held]
    assert len(stale) >= 1
    clear = stale[-1] + 1
    held = [i for i, r in enumerate(res) if r.held and i > stale[0]]
    assert held[0] == clear and held == list(range(clear, held[-1] + 1))
    t = [o.row.t for o in outs]
    release = held[-1] + 1
    assert t[release] - t[clear] >= hold - 1e-9 and t[release - 1] - t[clear] < hold
    # every answer from the stale tick to the release is the stiff fault state
    for o in outs[stale[0]:release]:
        for c in answers(o).values():
            assert c.state == "fault" and c.stiffness == K_STIFF and c.fault == "stale_right"
    assert res[release].state == "safe"
    c = e.counts()
    assert c["held_ticks"] == len(held) + len(start_hold)
    assert c["faults"]["stale_right"] == len(stale)
    assert c["fault_hold_s"] == hold
    assert c["fault_episodes"] == {"missing_right": 1, "stale_right": 1}


def test_the_engine_log_replays_to_the_same_states_with_the_hold(tmp_path):
    """A live run with stale ticks and the fault hold, logged as the server does, replays
    to the same state, fault, hold and stiffness on every row."""
    from dualarm.analysis.replay import replay
    from dualarm.logs import LogWriter, read_log
    from dualarm.service.server import EXTRA_COLUMNS

    hold = 0.05
    e = engine(fault_hold=hold)
    rng = np.random.default_rng(2)
    outs = []
    kl = kr = 0
    now = 0
    for i in range(3000):
        now += MS // 2
        arm = ("left", "right")[i % 2]
        if (arm == "right" and 1000 <= i < 1040) or rng.random() < 0.01:
            continue  # gaps: stale ticks
        if arm == "left":
            kl += 1
        else:
            kr += 1
        q = np.array(QL if arm == "left" else QR) * (1 + 0.3 * math.sin(i / 300))
        outs.append(e.on_joint_state(js(arm, kl if arm == "left" else kr, q=tuple(q)), now,
                                     ("addr", arm)))
    path = tmp_path / "live.csv"
    with LogWriter(path, extra_columns=EXTRA_COLUMNS) as w:
        for o in outs:
            r = o.row
            w.append(t=r.t, q_left=r.q_left, q_right=r.q_right, d=r.d, dc=r.dc, pair=r.pair,
                     state=r.state, stiffness_left=r.stiffness_left,
                     stiffness_right=r.stiffness_right, fault=r.fault, tick=r.tick,
                     held=1 if r.held else 0)
    live = read_log(path)
    out = replay(live, SYSTEM, fault_hold=hold)
    assert sum(o.result.held for o in outs) > 20 and "stale_right" in set(live.fault)
    np.testing.assert_array_equal(out.state, live.state)
    np.testing.assert_array_equal(out.fault, live.fault)
    np.testing.assert_array_equal(out.stiffness_left, live.stiffness_left)
    np.testing.assert_array_equal(out.extra["held"].astype(str),
                                  live.extra["held"].astype(str))


def test_cli_replay_of_a_live_log_takes_the_monitors_fault_hold(tmp_path, capsys):
    """`dualarm replay` of a monitor's live log (it has the held column) judges with the
    monitor's default fault hold and reproduces the live states; another log gets none."""
    from dualarm.cli import main
    from dualarm.logs import LogWriter, read_log
    from dualarm.monitor import DEFAULT_FAULT_HOLD
    from dualarm.service.server import EXTRA_COLUMNS

    e = engine(fault_hold=DEFAULT_FAULT_HOLD)
    outs, now = [], 0
    for i in range(2400):
        now += MS // 2
        arm = ("left", "right")[i % 2]
        if arm == "right" and 1200 <= i < 1230:
            continue  # a 15 ms gap of the right arm: stale ticks, then the hold
        outs.append(e.on_joint_state(js(arm, i // 2 + 1), now, ("addr", arm)))
    live = tmp_path / "live.csv"
    with LogWriter(live, extra_columns=EXTRA_COLUMNS) as w:
        for o in outs:
            r = o.row
            w.append(t=r.t, q_left=r.q_left, q_right=r.q_right, d=r.d, dc=r.dc, pair=r.pair,
                     state=r.state, stiffness_left=r.stiffness_left,
                     stiffness_right=r.stiffness_right, fault=r.fault, tick=r.tick,
                     held=1 if r.held else 0)
    assert main(["replay", str(live), "--preset", "paper", "--out", str(tmp_path / "a"),
                 "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "fault hold 0.25 s (a monitor's live log" in out
    a, b = read_log(live), read_log(tmp_path / "a" / "replay.csv")
    assert sum(o.row.held for o in outs) > 100
    np.testing.assert_array_equal(b.state, a.state)
    np.testing.assert_array_equal(b.fault, a.fault)
    np.testing.assert_array_equal(b.stiffness_left, a.stiffness_left)
    # --fault-hold 0: every row on its own (the stale rows stay faults, the hold is gone)
    assert main(["replay", str(live), "--preset", "paper", "--out", str(tmp_path / "b"),
                 "--no-figures", "--fault-hold", "0"]) == 0
    assert "fault hold 0 s" in capsys.readouterr().out
    c = read_log(tmp_path / "b" / "replay.csv")
    held = np.asarray(a.extra["held"]).astype(str) == "1"
    assert np.all(c.state[held] != "fault") and np.all(c.fault[~held] == a.fault[~held])
    # a log that is not a monitor's live log: no hold by default
    assert main(["replay", str(DATA / "replay_small.csv"), "--preset", "paper", "--out",
                 str(tmp_path / "c"), "--no-figures"]) == 0
    assert "fault hold 0 s" in capsys.readouterr().out


def test_a_tick_judges_with_the_watchdogs_verdict():
    """The tick's watchdog check (inline, for speed) gives watchdog_fault's verdict at the
    tick's instant: missing, stale on either side, or none, over random arrivals."""
    rng = np.random.default_rng(21)
    for trial in range(20):
        e = engine(timeout=0.004, fault_hold=0.0)
        now, seq = 10 * MS, {"left": 0, "right": 0}
        for _ in range(60):
            arm = "left" if rng.random() < 0.5 else "right"
            now += int(rng.choice([0.2, 1.0, 3.0, 4.5, 9.0]) * MS)
            seq[arm] += 1
            out = e.on_joint_state(js(arm, seq[arm]), now, ("addr", arm))
            want = e.watchdog_fault(now)
            got = out.result.fault
            assert got == want, (trial, arm, got, want)


def test_joint_states_with_a_nan_give_a_line_naming_the_sender():
    eng = engine()
    bad = P.encode_joint_state(arm="left", seq=1, epoch=1, t=0.001, q=[math.nan, *QL[1:]],
                               key=KEYS)
    for k in range(2):
        assert eng.on_datagram(bad, (k + 1) * MS, ("10.0.0.7", 4000)) is None
    assert eng.receiver.drops["nonfinite"] == 2
    assert eng.nonfinite_drops.lines(2 * MS) == [
        "NOT FINITE: 2 joint state(s) from 10.0.0.7:4000 claiming the left arm (2 in all) "
        "had a NaN or an infinity in t, q or qdot: they are dropped, so the arm is stale (a "
        "fault) until its values are finite"]
    assert eng.nonfinite_drops in eng.sender_reports


def test_a_second_controller_for_one_arm_gives_a_line_naming_both_senders():
    eng = engine()
    first = P.encode_joint_state(arm="left", seq=5, epoch=1, t=0.001, q=QL, key=KEYS)
    assert eng.on_datagram(first, MS, ("10.0.0.7", 4000)) is not None
    again = P.encode_joint_state(arm="left", seq=3, epoch=1, t=0.002, q=QL, key=KEYS)
    assert eng.on_datagram(again, 2 * MS, ("10.0.0.8", 4000)) is None    # another sender
    assert eng.on_datagram(again, 3 * MS, ("10.0.0.7", 4000)) is None    # its own: no line
    assert eng.arm_conflicts.lines(3 * MS) == [
        "ARM CONFLICT: 1 joint state(s) from 10.0.0.8:4000 claiming the left arm (1 in all) "
        "were out of sequence for that arm while the arm is accepted from 10.0.0.7:4000: "
        "two controllers for one arm, late datagrams of a restarted controller, or a "
        "recording played at the monitor? They are dropped"]


def test_joint_states_outside_the_limits_give_a_line_naming_sender_and_joint():
    eng = engine()
    q = list(QL)
    q[0] = 3.1                     # beyond 170 deg = 2.967 rad
    bad = P.encode_joint_state(arm="left", seq=1, epoch=1, t=0.001, q=q, key=KEYS)
    for k in range(3):
        assert eng.on_datagram(bad, (k + 1) * MS, ("10.0.0.7", 4000)) is None
    assert eng.receiver.drops["limit"] == 3
    lines = eng.limit_drops.lines(3 * MS)
    assert lines == ["OUT OF LIMITS: 3 joint state(s) from 10.0.0.7:4000 claiming the left "
                     "arm (3 in all) had a joint outside the system's limits (the last: "
                     "joint 1 = 3.100 rad, limits -2.967..2.967, beyond by 0.133 rad): they "
                     "are dropped, so the "
                     "arm is stale (a fault) until its angles are within the limits"]
    assert eng.limit_drops.lines(4 * MS) == []          # at most one line a second
    eng.on_datagram(bad, 4 * MS, ("10.0.0.7", 4000))
    assert eng.limit_drops.lines(5 * MS) == []
    final = eng.limit_drops.lines(5 * MS, final=True)   # what the end of a run prints
    assert len(final) == 1 and final[0].startswith("OUT OF LIMITS: 1 joint state(s) from "
                                                   "10.0.0.7:4000 claiming the left arm "
                                                   "(4 in all)")
    # an accepted joint state of the same arm: no new line; the watchdog faults meanwhile
    ok = P.encode_joint_state(arm="left", seq=2, epoch=1, t=0.002, q=QL, key=KEYS)
    out = eng.on_datagram(ok, 6 * MS, ("10.0.0.7", 4000))
    assert out is not None and out.result.state == "fault"   # the right arm is missing
    assert not eng.limit_drops.pending
    assert eng.auth_failures.total == 0
    # a huge angle is written in a few characters, not its 300 digits
    q[0] = 1e308
    huge = P.encode_joint_state(arm="left", seq=3, epoch=1, t=0.003, q=q, key=KEYS)
    assert eng.receiver.limit_detail(huge).startswith("joint 1 = 1.000e+308 rad, limits ")


QL_FAR = (-0.3, 0.1, 0.2, -0.5, 0.0, 0.2, 0.0)   # a second controller's pose of the left arm
A, B = ("10.0.0.7", 4000), ("10.0.0.8", 4000)


def _feed(eng, sends):
    """Drive the engine one datagram of the left arm per 1 ms step (``sends``: (addr,
    seq, epoch, q) each), the right arm's every second step. Returns (the ticks as
    (step, state, fault, q_left), the step at which the left arm's conflict began)."""
    ticks, began, rseq = [], None, 0
    for k, (addr, seq, epoch, q) in enumerate(sends):
        now = (k + 1) * MS
        outs = [eng.on_datagram(P.encode_joint_state(arm="left", seq=seq, epoch=epoch,
                                                     t=now * 1e-9, q=q, key=KEYS), now, addr)]
        if began is None and eng.counts()["sender_conflicts"]["left"]:
            began = k
        if k % 2 == 0:
            rseq += 1
            outs.append(eng.on_datagram(P.encode_joint_state(
                arm="right", seq=rseq, epoch=1, t=now * 1e-9, q=QR, key=KEYS), now + 1,
                ("10.0.0.9", 5000)))
        ticks += [(k, o.result.state, o.result.fault, tuple(o.row.q_left)) for o in outs
                  if o is not None]
    return ticks, began


@pytest.mark.parametrize("how", ["lockstep", "interleaved", "lower_epoch", "higher_epoch"])
def test_two_senders_for_one_arm_are_never_judged_alternately(how):
    """Two controllers for the left arm (its key, a second program started by mistake),
    sending alternately: in step with the same epoch and seq, interleaved seqs, a lower
    epoch, a higher epoch (started later: taken for a restart until the first keeps
    sending). Once the second sender is known (3 of its joint states) neither is judged:
    the arm is stale (a fault) while both send; before that the same-epoch second pose is
    never judged."""
    from dualarm.service.engine import CONFLICT_COUNT

    eng = engine()
    sends = []
    for k in range(300):
        if how == "higher_epoch" and k < 50:
            sends.append((A, k + 1, 1, QL))
            continue
        a_seq, b_seq, b_epoch = {"lockstep": (k + 1, k + 1, 1),
                                 "interleaved": (2 * k + 1, 2 * k + 2, 1),
                                 "lower_epoch": (k + 1, k + 1, 0),
                                 "higher_epoch": (k + 1, k + 1, 2)}[how]
        sends += [(A, a_seq, 1, QL), (B, b_seq, b_epoch, QL_FAR)]
    ticks, began = _feed(eng, sends)
    assert began is not None
    judged = [t for t in ticks if t[2] == ""]
    assert judged and judged[0][3] == QL
    after = [t for t in judged if t[0] > began + 5]     # 5 ms: the watchdog timeout
    assert after == [], "the arm was judged during the conflict"
    if how != "higher_epoch":   # the second pose of the same epoch or a lower one: never
        assert all(t[3] == QL for t in judged)
        assert began <= 2 * CONFLICT_COUNT
    else:   # judged as a restart until the first sender, past the grace of a replaced
        # sender's strays, was heard 3 times more
        from dualarm.service.engine import STRAY_GRACE_NS

        assert began <= 100 + STRAY_GRACE_NS // MS + 2 * CONFLICT_COUNT + 1
    stale = [t for t in ticks if t[0] > began + 5]
    assert stale and all(t[1] == "fault" and t[2] == "stale_left" for t in stale)
    c = eng.counts()
    assert c["sender_conflicts"] == {"left": 1, "right": 0} and c["unjudged"]["left"] > 100
    # the accepted joint states not judged are named on the console, with the other sender
    lines = eng.sender_conflicts.lines(10**12, final=True)
    assert lines and all(ln.startswith("TWO SENDERS: ") and "claiming the left arm" in ln
                         and " not judged: the arm has another sender beside 10.0.0." in ln
                         for ln in lines)


@pytest.mark.parametrize("epoch", [0, 1, 2])
def test_a_second_sender_that_changes_its_port_at_every_datagram_is_a_conflict(epoch):
    """A rogue sender for the left arm from a new port each time (lower, the same, or a
    higher epoch each): its joint states are counted together, a conflict after 3, and its
    pose is judged at most until then (a higher epoch reads as a restart)."""
    eng = engine()
    sends = [(A, k + 1, 1, QL) for k in range(10)]
    for k in range(100):
        sends += [(A, 11 + k, 1, QL),
                  (("10.0.0.8", 5000 + k), 11 + k, epoch + (k if epoch == 2 else 0), QL_FAR)]
    ticks, began = _feed(eng, sends)
    # a higher epoch each time reads as restarts, and 3 restarts within 1 s are a conflict
    assert began is not None and began <= 10 + 2 * 3
    judged = [t for t in ticks if t[2] == ""]
    assert all(t[0] <= began + 5 for t in judged)
    far = [t for t in judged if t[3] == QL_FAR]
    if epoch < 2:
        assert far == []
    else:   # 2 of its joint states judged as restarts, their pose until the watchdog
        assert far and max(t[0] for t in far) <= began + 5


def test_a_joint_state_not_judged_moves_no_sequence_state():
    """One datagram from another port in the arm's epoch with a far seq (or a far epoch):
    not judged, and it leaves the arm's sequence as it was, so the arm's own joint states
    go on being judged, never made "old" by it."""
    for epoch, seq in ((1, 10_000), (1, 11)):
        eng = engine()
        sends = [(A, k + 1, 1, QL) for k in range(10)]
        sends += [(B, seq, epoch, QL_FAR)] + [(A, 11 + k, 1, QL) for k in range(20)]
        ticks, began = _feed(eng, sends)
        assert began is None
        assert eng.receiver.drops["old"] == 0 and eng.counts()["unjudged"]["left"] == 1
        assert ticks[-1][2] == "" and ticks[-1][3] == QL
        assert eng.receiver.marks()["left"] == (1, 30)


def test_a_controller_restarted_twice_within_the_window_is_judged():
    """Two restarts on new sockets within 1 s, each old process with 2 stray datagrams on
    the way: no conflict, the newest controller judged."""
    eng = engine()
    C, D = ("10.0.0.7", 4001), ("10.0.0.7", 4002)
    sends = [(A, k + 1, 1, QL) for k in range(10)]
    sends += [(C, 1, 2, QL), (A, 11, 1, QL), (A, 12, 1, QL)]
    sends += [(C, 2 + k, 2, QL) for k in range(50)]
    sends += [(D, 1, 3, QL_FAR), (C, 52, 2, QL), (C, 53, 2, QL)]
    sends += [(D, 2 + k, 3, QL_FAR) for k in range(20)]
    ticks, began = _feed(eng, sends)
    assert began is None and ticks[-1][2] == "" and ticks[-1][3] == QL_FAR


def test_a_restart_with_stray_datagrams_is_no_conflict_and_a_new_sender_is_judged_after():
    """A controller restarted on a new socket (new epoch) while 2 datagrams of its old
    process arrive late: judged at once, no conflict. After a conflict, the arm is judged
    again only when its senders were silent for the window, from the next sender."""
    from dualarm.service.engine import CONFLICT_WINDOW_NS

    eng = engine()
    C = ("10.0.0.7", 4001)
    sends = [(A, k + 1, 1, QL) for k in range(20)]
    sends += [(C, 1, 2, QL_FAR), (A, 21, 1, QL), (C, 2, 2, QL_FAR), (A, 22, 1, QL)]
    sends += [(C, k + 3, 2, QL_FAR) for k in range(20)]
    ticks, began = _feed(eng, sends)
    assert began is None and eng.counts()["unjudged"]["left"] == 0
    assert ticks[-1][2] == "" and ticks[-1][3] == QL_FAR
    # a conflict, then both silent for the window: the next sender is judged
    eng = engine()
    sends = [(A, k + 1, 1, QL) for k in range(10)]
    sends += [s for k in range(10) for s in ((A, 11 + k, 1, QL), (B, 11 + k, 1, QL_FAR))]
    ticks, began = _feed(eng, sends)
    assert began is not None
    t = (len(sends) + 1) * MS + CONFLICT_WINDOW_NS
    out = eng.on_datagram(P.encode_joint_state(arm="left", seq=1, epoch=5, t=1.0, q=QL,
                                               key=KEYS), t, C)
    assert out is not None and tuple(out.row.q_left) == QL
    # a suspect that keeps sending keeps the arm unjudged, whoever else is left
    eng2 = engine()
    _feed(eng2, sends)
    t = (len(sends) + 1) * MS
    for k in range(2000):   # the second controller alone, 2 s after the first went silent
        t += MS
        out = eng2.on_datagram(P.encode_joint_state(arm="left", seq=100 + k, epoch=1,
                                                    t=t * 1e-9, q=QL_FAR, key=KEYS), t, B)
        assert out is None
