"""The repulsion on a fault: kept from the known geometry on a joint-limit fault, ramped to
zero (at the rate limit) when the geometry is unknown; never "safe" on a fault."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.monitor import CollisionMonitor, StiffnessPolicy, closing_speed

SYSTEM = DualArmSystem.paper()
K_STIFF = 3000.0
DT = 5e-3


def _near_pair() -> tuple[np.ndarray, np.ndarray]:
    """A configuration pair with dc ~ 0 m (seeded random search within the limits)."""
    rng = np.random.default_rng(0)
    lo, hi = SYSTEM.left.lower, SYSTEM.left.upper
    ql = rng.uniform(lo, hi, (20000, 7))
    qr = rng.uniform(lo, hi, (20000, 7))
    dc = SYSTEM.min_distance(ql, qr).clearance
    i = int(np.argmin(np.abs(dc)))
    return ql[i], qr[i]


QL_NEAR, QR_NEAR = _near_pair()


def _approach(n=400):
    """From q = 0 (dc = 0.58 m) toward the near pair and back, exact joint velocities."""
    t = np.arange(n) * DT
    s = 0.6 + 0.4 * np.sin(np.linspace(0, np.pi, n))
    sd = np.gradient(s, t)
    return (t, s[:, None] * QL_NEAR, s[:, None] * QR_NEAR, sd[:, None] * QL_NEAR,
            sd[:, None] * QR_NEAR)


def _beyond_limit_7(q: np.ndarray, rows) -> np.ndarray:
    """q with joint 7 beyond its upper limit on `rows`: a limit fault that leaves every key
    point (and so d, dc, the witness points) where it was (joint 7 turns about DE)."""
    q = q.copy()
    q[rows, 6] = SYSTEM.left.upper[6] + 0.1
    return q


def test_joint_7_does_not_move_the_key_points():
    """The premise of the tests below, checked, not assumed."""
    _t, ql, qr, _vl, _vr = _approach(50)
    ql2 = _beyond_limit_7(ql, slice(None))
    np.testing.assert_array_equal(SYSTEM.key_points(ql, qr, check_limits=False)[0],
                                  SYSTEM.key_points(ql2, qr, check_limits=False)[0])


@pytest.mark.parametrize("kind", ["repulsion", "combined"])
def test_limit_fault_keeps_the_repulsion_of_the_known_geometry(kind):
    pol = StiffnessPolicy(kind)
    t, ql, qr, vl, vr = _approach()
    ref = CollisionMonitor(SYSTEM, pol).run(t, ql, qr, qdot_left=vl, qdot_right=vr)
    mag_ref = np.linalg.norm(ref.force_left, axis=1)
    # a limit fault from the tick the force reaches half its bound, for 40 ticks
    k0 = int(np.argmax(mag_ref > 0.5 * pol.rep_force))
    rows = slice(k0, k0 + 40)
    assert 0 < k0 and np.all(ref.clearance[rows] < pol.rep_distance)
    tr = CollisionMonitor(SYSTEM, pol).run(t, _beyond_limit_7(ql, rows), qr, qdot_left=vl,
                                           qdot_right=vr)
    assert np.all(tr.state_names[rows] == "fault")
    assert np.all(tr.fault_names[rows] == "limit_left")
    assert np.all(tr.stiffness_left[rows] == K_STIFF)
    assert np.all(tr.state_names[:k0] == ref.state_names[:k0])
    # the geometry is the same, so is the repulsion (the fault changes the stiffness and
    # the state only)
    np.testing.assert_allclose(tr.clearance, ref.clearance, atol=0, rtol=0)
    np.testing.assert_allclose(tr.force_left[:k0 + 40], ref.force_left[:k0 + 40],
                               atol=1e-12, rtol=0)
    assert np.linalg.norm(tr.force_left[k0 + 39]) > 0.5 * pol.rep_force
    np.testing.assert_array_equal(tr.force_right, -tr.force_left)


def test_limit_fault_force_equals_the_law_along_the_witness_direction():
    """No rate limit: on every limit-fault tick the force is the repulsion law of the
    known dc and closing speed, along the unit witness direction (left - right)."""
    pol = StiffnessPolicy("repulsion", rep_rate=1e9)
    t, ql, qr, vl, vr = _approach()
    ql_bad = _beyond_limit_7(ql, slice(None))  # a limit fault on every tick
    tr = CollisionMonitor(SYSTEM, pol).run(t, ql_bad, qr, qdot_left=vl, qdot_right=vr)
    assert np.all(tr.state_names == "fault") and not np.any(tr.state_names == "safe")
    w = tr.left_point - tr.right_point
    u = w / np.linalg.norm(w, axis=1)[:, None]
    vc = closing_speed(SYSTEM, ql, qr, vl, vr, tr.pair, tr.left_point, tr.right_point)
    x = np.clip((pol.rep_distance - tr.clearance) / (pol.rep_distance - pol.rep_full), 0, 1)
    expect = np.clip(x * x * (3 - 2 * x) * (pol.rep_force + pol.rep_damping * vc), 0,
                     pol.rep_force)
    mag = np.linalg.norm(tr.force_left, axis=1)
    np.testing.assert_allclose(mag, expect, atol=1e-9)
    on = mag > 0
    assert on.sum() > 100
    np.testing.assert_allclose(tr.force_left[on], mag[on, None] * u[on], atol=1e-9)


def _ramp_down_check(f: np.ndarray, k0: int, k1: int, rate_step: float) -> None:
    """On ticks k0..k1-1 the force shrinks by exactly rate_step per tick (or to zero),
    keeping its direction."""
    for k in range(k0, k1):
        prev, cur = f[k - 1], f[k]
        np_, nc = np.linalg.norm(prev), np.linalg.norm(cur)
        assert nc == pytest.approx(max(np_ - rate_step, 0.0), abs=1e-9)
        if nc > 0:
            np.testing.assert_allclose(cur / nc, prev / np_, atol=1e-9)


@pytest.mark.parametrize("bad", ["nan", "missing", "stale"])
def test_unknown_geometry_ramps_the_force_to_zero_at_the_rate_limit(bad):
    pol = StiffnessPolicy("repulsion")
    t, ql, qr, vl, vr = _approach()
    ref = CollisionMonitor(SYSTEM, pol).run(t, ql, qr, qdot_left=vl, qdot_right=vr)
    k0 = int(np.argmax(np.linalg.norm(ref.force_left, axis=1) > 0.8 * pol.rep_force))
    mon = CollisionMonitor(SYSTEM, pol)
    f = []
    for k in range(k0 + 30):
        q_l, fault = ql[k], ""
        if k >= k0:
            if bad == "nan":
                q_l = np.full(7, np.nan)
            elif bad == "missing":
                q_l = None
            else:
                fault = "stale_left"
        r = mon.step(t[k], q_l, qr[k], qdot_left=vl[k], qdot_right=vr[k], fault=fault)
        if k >= k0:
            assert r.state == "fault" and not r.safe and r.stiffness_left == K_STIFF
        f.append(r.force_left)
    f = np.array(f)
    _ramp_down_check(f, k0, k0 + 30, pol.rep_rate * DT)
    assert not f[-1].any()  # 80 N at 10 N per tick: zero within 10 ticks


@pytest.mark.parametrize("qdot", [False, True])
def test_step_equals_run_across_limit_and_unknown_faults(qdot):
    """Replay (run) and the live tick (step) give the same force, state and threshold
    (without joint velocities bit for bit; with them to 1e-12: the batch and the one-tick
    closing speed sum in a different order)."""
    t, ql, qr, vl, vr = _approach()
    ql = _beyond_limit_7(ql, slice(150, 190))
    qr = qr.copy()
    qr[200:205] = np.nan
    tol = dict(rtol=1e-12, atol=1e-12) if qdot else dict(rtol=0, atol=0)
    for kind in ("repulsion", "combined", "speed-aware"):
        kw = [dict(qdot_left=vl[k], qdot_right=vr[k]) if qdot else {} for k in range(t.size)]
        tr = CollisionMonitor(SYSTEM, kind).run(
            t, ql, qr, **(dict(qdot_left=vl, qdot_right=vr) if qdot else {}))
        mon = CollisionMonitor(SYSTEM, kind)
        res = [mon.step(t[k], ql[k], qr[k], **kw[k]) for k in range(t.size)]
        np.testing.assert_allclose(tr.force_left, [r.force_left for r in res], **tol)
        np.testing.assert_allclose(tr.threshold, [r.threshold for r in res], **tol)
        np.testing.assert_array_equal(tr.state_names, [r.state for r in res])
        assert set(tr.fault_names) == {"", "limit_left", "nonfinite_right"}
        assert np.linalg.norm(tr.force_left[150:190], axis=1).min() > 0 or kind == \
            "speed-aware"
