"""The period-derived watchdog timeout (dualarm.service.adaptive) and the engine's per-arm
timeouts, on synthetic arrival times: no clock, no DDS, no timing assertion."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.config import MAX_TIMEOUT
from dualarm.service import protocol as P
from dualarm.service.adaptive import StreamTimeout, TimeoutRule
from dualarm.service.engine import Engine

MS = 1_000_000  # ns


def _feed(st: StreamTimeout, intervals_ns, t0: int = 10**12, kind: str = "source") -> int:
    t = t0
    st.observe(t, kind=kind)
    for dt in intervals_ns:
        t += int(dt)
        st.observe(t, kind=kind)
    return t


def test_the_default_rule_is_documented_one():
    r = TimeoutRule()
    assert (r.factor, r.floor, r.ceiling, r.window, r.min_intervals) == (4.0, 0.005, 0.1,
                                                                         64, 8)
    assert r.ceiling < MAX_TIMEOUT
    assert r.timeout_for(None) == 0.005 and r.timeout_for(0.010) == pytest.approx(0.040)
    assert r.timeout_for(0.001) == 0.005 and r.timeout_for(2.0) == 0.1
    assert "4 x the median of the last 64 intervals" in r.describe()


def test_a_100_hz_stream_gets_four_periods_and_only_after_eight_intervals():
    rng = np.random.default_rng(7)
    st = StreamTimeout()
    assert st.period is None and st.timeout == 0.005 and st.timeout_ns == 5 * MS
    jitter = rng.normal(0.0, 0.3 * MS, 200)
    _feed(st, 10 * MS + jitter[:7])  # 7 intervals: still unknown -> the floor
    assert st.intervals == 7 and st.period is None and st.timeout == 0.005
    st.observe(10**12 + 80 * MS, kind="source")  # the 8th
    assert st.period == pytest.approx(0.010, abs=0.001)
    assert st.timeout == pytest.approx(0.040, abs=0.004)
    # a burst of outliers (a 60 ms gap, then messages 1 ms apart) does not move the median
    st2 = StreamTimeout()
    ivals = [*(10 * MS + jitter[:60]), 60 * MS, 1 * MS, 1 * MS, 1 * MS]
    _feed(st2, ivals)
    assert st2.period == pytest.approx(0.010, abs=0.001)
    assert st2.timeout_ns == round(st2.timeout * 1e9)


def test_a_1_khz_stream_keeps_the_5_ms_floor_and_a_slow_one_the_ceiling():
    st = StreamTimeout()
    _feed(st, [1 * MS] * 100)
    assert st.period == pytest.approx(0.001) and st.timeout == 0.005
    slow = StreamTimeout()
    _feed(slow, [2000 * MS] * 20)  # 0.5 Hz
    assert slow.period == pytest.approx(2.0) and slow.timeout == 0.1
    # a 100 Hz stream that slows to 2.5 Hz: the data judged is never older than 0.1 s
    slowed = StreamTimeout()
    _feed(slowed, [10 * MS] * 64 + [400 * MS] * 64)
    assert slowed.period == pytest.approx(0.4) and slowed.timeout == 0.1


def test_the_timeout_follows_a_change_of_rate_after_half_a_window():
    st = StreamTimeout()
    t = _feed(st, [1 * MS] * 64)
    assert st.timeout == 0.005
    timeouts = []
    for _ in range(40):  # 1 kHz -> 100 Hz
        t += 10 * MS
        st.observe(t, kind="source")
        timeouts.append(st.timeout)
    # 32 of 64 new: the median is halfway (5.5 ms, 22 ms); 33 new: 10 ms, 40 ms
    assert timeouts[30] == 0.005 and timeouts[31] == pytest.approx(0.022)
    assert timeouts[32] == pytest.approx(0.040) and timeouts[-1] == pytest.approx(0.040)


def test_batches_clock_changes_and_time_going_back():
    st = StreamTimeout()
    st.observe(0, kind="arrival")
    st.observe(50 * MS, count=5, kind="arrival")  # 5 messages taken at once after 50 ms
    assert st.intervals == 5
    st.observe(51 * MS, kind="source")  # another clock: the interval restarts, none added
    assert st.intervals == 5
    st.observe(51 * MS, kind="source")  # the same time again: nothing
    st.observe(40 * MS, kind="source")  # backwards: nothing
    assert st.intervals == 5
    st.observe(50 * MS, kind="source")
    st.observe(60 * MS, kind="source")
    st.observe(70 * MS, kind="source")
    assert st.intervals == 8 and st.period == pytest.approx(0.010)
    assert st.observe(80 * MS, count=0) is False
    st.reset()
    assert st.period is None and st.timeout == 0.005 and st.intervals == 0


@pytest.mark.parametrize(("kw", "match"), [
    ({"factor": 1.0}, "factor"), ({"floor": 0.0}, "floor"), ({"ceiling": float("nan")},
                                                            "ceiling"),
    ({"floor": 0.1, "ceiling": 0.05}, "ceiling"), ({"window": 0}, "window"),
    ({"min_intervals": 65}, "min_intervals"), ({"factor": True}, "factor")])
def test_a_bad_rule_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        TimeoutRule(**kw)


def _js(arm: str, seq: int) -> P.JointState:
    return P.JointState(arm=arm, seq=seq, epoch=0, t=seq * 1e-3, q=(0.0,) * 7)


def test_engine_per_arm_timeouts():
    eng = Engine(DualArmSystem.paper(), "paper", timeout=0.005, answers=False)
    assert eng.arm_timeouts() == {"left": 0.005, "right": 0.005}
    eng.set_arm_timeout("left", 0.040)
    t = 10**9
    eng.on_joint_state(_js("left", 1), t)
    out = eng.on_joint_state(_js("right", 1), t + 1 * MS)
    assert out.result.fault == ""
    # left 30 ms old: within its 40 ms; right 6 ms old: beyond its 5 ms
    out = eng.on_joint_state(_js("left", 2), t + 7 * MS)
    assert out.result.fault == "stale_right"
    eng.on_joint_state(_js("right", 2), t + 8 * MS)
    out = eng.on_joint_state(_js("right", 3), t + 38 * MS)  # left 31 ms old, right fresh
    assert out.result.fault == ""  # 31 ms is within the left arm's 40 ms
    assert eng.watchdog_fault(t + 48 * MS) == "stale_left"  # left 41 ms old
    # the watchdog tick is due after the shorter timeout without a tick
    assert eng.next_timer_ns(t + 39 * MS) == t + 38 * MS + 5 * MS
    with pytest.raises(ValueError, match="'left' or 'right'"):
        eng.set_arm_timeout("both", 0.01)
    with pytest.raises(ValueError, match="timeout > 0"):
        eng.set_arm_timeout("left", 0.0)


def test_engine_hold_makes_one_tick_judge_both_arms():
    eng = Engine(DualArmSystem.paper(), "paper", timeout=0.005, answers=False)
    t = 10**9
    eng.on_joint_state(_js("left", 1), t)
    eng.on_joint_state(_js("right", 1), t + 1 * MS)
    # the shell slept 50 ms; both arms' messages are taken in one wake-up
    eng.hold(_js("left", 2), t + 51 * MS)
    out = eng.on_joint_state(_js("right", 2), t + 51 * MS)
    assert out.result.fault == "" and out.trigger == "right"
    assert out.row[11:13] == (2, 2)  # seq_left, seq_right: both newest, one tick
    assert eng.ticks == 3 and eng.ticks_by_trigger["left"] == 1
