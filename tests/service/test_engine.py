"""The socket-free tick engine: watchdog and fault logic with explicit times, memory.

Every time here is an explicit integer (ns); nothing reads a clock or opens a socket.
"""

from __future__ import annotations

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
