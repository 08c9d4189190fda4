"""The fault hold: after a fault clears, the fault state and the stiff command stay for
``fault_hold`` s of the ticks' own time; step == run; the parameters as named records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.monitor import (
    DEFAULT_FAULT_HOLD,
    POLICIES,
    CollisionMonitor,
    StiffnessPolicy,
)
from dualarm.monitor.policy import CARRY_DTYPE, FEATURES, PARAMS_DTYPE, run_policy

SYSTEM = DualArmSystem.paper()
K_SAFE, K_STIFF = 100.0, 3000.0
Q0 = np.zeros(7)  # dc 0.577 m: safe
HOLD = 0.25


def _ticks(n: int, dt: float = 1e-3) -> np.ndarray:
    return np.arange(n) * dt


def test_one_stale_tick_holds_the_stiff_command_for_the_hold():
    mon = CollisionMonitor(SYSTEM, "paper", fault_hold=HOLD)
    t = _ticks(800)
    res = [mon.step(float(tt), Q0, Q0, fault="stale_left" if i == 100 else "")
           for i, tt in enumerate(t)]
    state = np.array([r.state for r in res])
    k = np.array([r.stiffness_left for r in res])
    held = np.array([r.held for r in res])
    fault = np.array([r.fault for r in res])
    assert state[100] == "fault" and fault[100] == "stale_left" and not held[100]
    # from the first tick without the fault (t = 0.101 s) the hold lasts 0.25 s
    hold = np.flatnonzero(held)
    assert hold[0] == 101 and t[hold[-1] + 1] - t[101] >= HOLD - 1e-9
    assert t[hold[-1]] - t[101] < HOLD
    assert np.all(state[hold] == "fault") and np.all(fault[hold] == "stale_left")
    assert np.all(k[100:hold[-1] + 1] == K_STIFF)
    assert state[hold[-1] + 1] == "safe" and k[hold[-1] + 1] == K_SAFE
    assert not any(r.safe for r in res[100:hold[-1] + 1])
    # d and dc are judged during the hold
    assert all(math.isfinite(res[i].clearance) for i in hold)


def test_no_flip_faster_than_the_hold_whatever_the_faults():
    """Random fault bursts: every stiff episode that ends lasts at least the hold."""
    rng = np.random.default_rng(4)
    n = 6000
    t = np.cumsum(rng.uniform(0.5e-3, 2e-3, n))
    faults = np.where(rng.random(n) < 0.01, "stale_right", "").astype(object)
    mon = CollisionMonitor(SYSTEM, "paper", fault_hold=HOLD)
    tr = mon.run(t, np.zeros((n, 7)), np.zeros((n, 7)), fault=faults)
    k = tr.stiffness_left
    change = np.flatnonzero(k[1:] != k[:-1]) + 1
    ups = [i for i in change if k[i] == K_STIFF]
    downs = [i for i in change if k[i] == K_SAFE]
    assert len(ups) > 5 and len(downs) > 5
    for u in ups:
        later = [d for d in downs if d > u]
        if later:
            assert t[later[0]] - t[u] >= HOLD - 1e-9
    # without the hold the same faults flip at once
    tr0 = CollisionMonitor(SYSTEM, "paper").run(t, np.zeros((n, 7)), np.zeros((n, 7)),
                                                fault=faults)
    assert np.count_nonzero(np.diff(tr0.stiffness_left)) > 2 * len(change)
    assert not tr0.held.any() and tr.held.any()


@pytest.mark.parametrize("kind", POLICIES)
def test_step_equals_run_with_the_hold(kind):
    rng = np.random.default_rng(9)
    n = 1200
    t = np.cumsum(rng.uniform(0.5e-3, 3e-3, n))
    s = 0.5 + 0.5 * np.sin(np.linspace(0, 4 * np.pi, n))
    lo, hi = SYSTEM.left.lower, SYSTEM.left.upper
    ql = s[:, None] * rng.uniform(lo, hi, 7)
    qr = s[:, None] * rng.uniform(lo, hi, 7)
    ql[200] = np.nan                   # a non-finite row
    qr[500, 3] = 9.0                   # out of limits: a joint-limit fault
    t[800] = t[799]                    # a time fault
    faults = np.where(rng.random(n) < 0.02, "stale_left", "").astype(object)
    tr = CollisionMonitor(SYSTEM, kind, fault_hold=0.1).run(t, ql, qr, fault=faults)
    mon = CollisionMonitor(SYSTEM, kind, fault_hold=0.1)
    res = [mon.step(t[i], ql[i], qr[i], fault=faults[i]) for i in range(n)]
    np.testing.assert_array_equal(tr.state_names, [r.state for r in res])
    np.testing.assert_array_equal(tr.fault_names, [r.fault for r in res])
    np.testing.assert_array_equal(tr.held, [r.held for r in res])
    np.testing.assert_array_equal(tr.stiffness_left, [r.stiffness_left for r in res])
    np.testing.assert_array_equal(tr.threshold, [r.threshold for r in res])
    np.testing.assert_array_equal(tr.force_left, [r.force_left for r in res])
    assert tr.held.sum() > 50
    assert not np.any(tr.state_names[tr.held] == "safe")


def test_run_in_chunks_continues_the_hold():
    n = 600
    t = _ticks(n)
    faults = np.full(n, "", dtype=object)
    faults[290] = "missing_right"
    whole = CollisionMonitor(SYSTEM, fault_hold=HOLD).run(t, np.zeros((n, 7)),
                                                          np.zeros((n, 7)), fault=faults)
    mon = CollisionMonitor(SYSTEM, fault_hold=HOLD)
    a = mon.run(t[:300], np.zeros((300, 7)), np.zeros((300, 7)), fault=faults[:300])
    b = mon.run(t[300:], np.zeros((300, 7)), np.zeros((300, 7)), fault=faults[300:])
    np.testing.assert_array_equal(whole.held, np.concatenate([a.held, b.held]))
    np.testing.assert_array_equal(whole.state, np.concatenate([a.state, b.state]))
    assert whole.held[291:541].all() and not whole.held[541:].any()  # across the boundary


def test_a_new_fault_during_the_hold_restarts_it():
    mon = CollisionMonitor(SYSTEM, fault_hold=HOLD)
    t = _ticks(700)
    f = np.full(700, "", dtype=object)
    f[100] = "stale_left"
    f[300] = "stale_right"   # within the hold of the first
    tr = mon.run(t, np.zeros((700, 7)), np.zeros((700, 7)), fault=f)
    assert tr.fault_names[299] == "stale_left" and tr.held[299]
    assert tr.fault_names[300] == "stale_right" and not tr.held[300]
    last = np.flatnonzero(tr.held)[-1]
    assert tr.fault_names[last] == "stale_right"
    assert t[last + 1] - t[301] >= HOLD - 1e-9 and tr.state_names[last + 1] == "safe"


def test_the_hold_of_zero_changes_nothing_and_the_default_of_the_commands():
    n = 200
    t = _ticks(n)
    f = np.where(np.arange(n) % 17 == 3, "stale_left", "").astype(object)
    a = CollisionMonitor(SYSTEM).run(t, np.zeros((n, 7)), np.zeros((n, 7)), fault=f)
    b = CollisionMonitor(SYSTEM, fault_hold=0.0).run(t, np.zeros((n, 7)), np.zeros((n, 7)),
                                                     fault=f)
    np.testing.assert_array_equal(a.state, b.state)
    assert not a.held.any() and np.all((a.state_names == "fault") == (f == "stale_left"))
    assert 0.2 <= DEFAULT_FAULT_HOLD <= 0.5
    from dualarm.config import load_config

    assert load_config(None).service.fault_hold == DEFAULT_FAULT_HOLD


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, "0.2", True, 250.0])
def test_fault_hold_validation(bad):
    with pytest.raises(ValueError, match=r"`fault_hold` to be a number in \[0, 10\] s"):
        CollisionMonitor(SYSTEM, fault_hold=bad)


def test_run_rejects_unknown_upstream_faults():
    with pytest.raises(ValueError, match="`fault` names in"):
        CollisionMonitor(SYSTEM).run(_ticks(2), np.zeros((2, 7)), np.zeros((2, 7)),
                                     fault=["", "cosmic_ray"])
    with pytest.raises(ValueError, match=r"`fault` to have shape \(2,\)"):
        CollisionMonitor(SYSTEM).run(_ticks(2), np.zeros((2, 7)), np.zeros((2, 7)),
                                     fault=[""])


def test_parameters_are_named_records_with_feature_flags():
    p = StiffnessPolicy("combined", band=0.03).params(0.2, fault_hold=0.3)
    assert p.dtype == PARAMS_DTYPE
    assert (p["band"], p["df"], p["fault_hold"]) == (0.03, 0.2, 0.3)
    assert all(bool(p[f]) for f in FEATURES["combined"])
    q = StiffnessPolicy("smooth").params(0.2)
    assert bool(q["smooth"]) and not (q["hysteresis"] or q["stop"] or q["repulsion"])
    assert {f for fs in FEATURES.values() for f in fs} <= set(PARAMS_DTYPE.names)
    assert set(FEATURES) == set(POLICIES)
    # the loop on a hand-made carry record: a fault, then the hold, then safe
    out = run_policy(StiffnessPolicy().params(0.2, fault_hold=0.002), np.full(5, 1e-3),
                     np.array([0.5, np.nan, 0.5, 0.5, 0.5]), np.array([0, 10, 0, 0, 0]))
    assert out.state.tolist() == [0, 2, 2, 2, 0] and out.held.tolist() == [0, 0, 1, 1, 0]
    assert out.fault.tolist() == [0, 10, 10, 10, 0]
    assert np.zeros(1, CARRY_DTYPE).dtype.names[0] == "detected"
