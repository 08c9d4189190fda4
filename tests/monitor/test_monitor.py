"""CollisionMonitor: the policies, the fail-safe, run() == a loop of step()."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm import DualArmSystem
from dualarm.monitor import (
    FAULTS,
    POLICIES,
    STATES,
    CollisionMonitor,
    StiffnessPolicy,
    TickResult,
    closing_speed,
)
from dualarm.monitor.monitor import _policy_run

SYSTEM = DualArmSystem.paper()
K_SAFE, K_STIFF = 100.0, 3000.0


def _approach_endpoints() -> tuple[np.ndarray, np.ndarray]:
    """A configuration pair with dc ~ -0.1 m, found by a seeded random search."""
    rng = np.random.default_rng(0)
    lo, hi = SYSTEM.left.lower, SYSTEM.left.upper
    ql = rng.uniform(lo, hi, (20000, 7))
    qr = rng.uniform(lo, hi, (20000, 7))
    dc = SYSTEM.min_distance(ql, qr).clearance
    i = int(np.argmin(np.abs(dc + 0.1)))
    return ql[i], qr[i]


QL_NEAR, QR_NEAR = _approach_endpoints()


def path(s) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles along a straight joint-space path from zero (s = 0, dc = 0.577 m) to the
    near pair (s = 1, dc ~ -0.1 m); shapes (..., 7), rad. dc decreases for s in [0.6, 1]."""
    s = np.asarray(s, dtype=float)[..., None]
    return s * QL_NEAR, s * QR_NEAR


def dc_of(s) -> np.ndarray:
    ql, qr = path(s)
    return np.asarray(SYSTEM.min_distance(ql, qr).clearance)


def s_at(dc_target: float) -> float:
    """The s in [0.6, 1] where dc(s) = dc_target (bisection; dc decreases there)."""
    a, b = 0.6, 1.0
    for _ in range(60):
        m = 0.5 * (a + b)
        if dc_of(m) > dc_target:
            a = m
        else:
            b = m
    return 0.5 * (a + b)


def test_path_is_monotonic_where_used():
    dc = dc_of(np.linspace(0.6, 1.0, 400))
    assert np.all(np.diff(dc) < 0)
    assert dc[0] > 0.4 and dc[-1] < -0.05


def toggles(states) -> int:
    s = np.asarray(states)
    return int(np.count_nonzero(s[1:] != s[:-1]))


# ------------------------------------------------------------------------ the paper policy
def test_paper_switches_exactly_at_df():
    ql, qr = path(0.85)
    dc0 = float(SYSTEM.min_distance(ql, qr).clearance)
    at = CollisionMonitor(SYSTEM.replace(threshold=dc0), "paper").step(0.0, ql, qr)
    assert at.state == "safe" and at.stiffness_left == at.stiffness_right == K_SAFE
    above = CollisionMonitor(SYSTEM.replace(threshold=math.nextafter(dc0, 1.0)), "paper")
    r = above.step(0.0, ql, qr)
    assert r.state == "detected" and r.stiffness_left == r.stiffness_right == K_STIFF
    assert r.clearance == dc0 and tuple(r.pair) == tuple(SYSTEM.min_distance(ql, qr).pair)


def test_paper_follows_dc_along_approach_and_retreat():
    s = np.concatenate([np.linspace(0.6, 0.95, 300), np.linspace(0.95, 0.6, 300)])
    ql, qr = path(s)
    t = np.arange(s.size) * 1e-3
    tr = CollisionMonitor(SYSTEM, "paper").run(t, ql, qr)
    dc = dc_of(s)
    np.testing.assert_array_equal(tr.state_names, np.where(dc < SYSTEM.threshold,
                                                           "detected", "safe"))
    np.testing.assert_array_equal(tr.stiffness_left, np.where(dc < SYSTEM.threshold,
                                                              K_STIFF, K_SAFE))
    assert toggles(tr.state) == 2


# ---------------------------------------------------------------------- hysteresis policy
def test_hysteresis_holds_until_df_plus_band():
    band = 0.02
    s = np.concatenate([np.linspace(0.6, 0.95, 400), np.linspace(0.95, 0.6, 400)])
    ql, qr = path(s)
    t = np.arange(s.size) * 1e-3
    tr = CollisionMonitor(SYSTEM, StiffnessPolicy("hysteresis", band=band)).run(t, ql, qr)
    dc = dc_of(s)
    df = SYSTEM.threshold
    det = tr.state_names == "detected"
    first = int(np.argmax(det))
    assert dc[first] < df and np.all(dc[:first] >= df)
    last = int(np.flatnonzero(det)[-1])
    assert np.all(dc[first:last + 1] <= df + band)  # held through df .. df + band
    assert dc[last + 1] > df + band                   # released right after
    assert np.any((dc[first:last + 1] > df) & (dc[first:last + 1] <= df + band))
    assert toggles(tr.state) == 2
    np.testing.assert_array_equal(tr.stiffness_left, np.where(det, K_STIFF, K_SAFE))


def test_hysteresis_does_not_toggle_on_noise_around_df():
    rng = np.random.default_rng(11)
    s0 = s_at(SYSTEM.threshold)
    noisy = s0 + rng.normal(0.0, 0.0008, 2000)  # dc noise of ~2 mm rms around df
    dc = dc_of(noisy)
    assert dc.min() < SYSTEM.threshold < dc.max()
    assert np.ptp(dc) < 0.02
    s = np.concatenate([np.linspace(0.6, s0 - 0.01, 200), noisy])  # approach, then noise
    ql, qr = path(s)
    t = np.arange(s.size) * 1e-3
    paper = CollisionMonitor(SYSTEM, "paper").run(t, ql, qr)
    hyst = CollisionMonitor(SYSTEM, StiffnessPolicy("hysteresis", band=0.02)).run(t, ql, qr)
    assert toggles(paper.state) > 100
    assert toggles(hyst.state) == 1  # detected once, then held
    assert toggles(hyst.stiffness_left) == 1


# -------------------------------------------------------------------------- smooth policy
def test_smooth_is_continuous_rate_limited_and_stiff_below_df():
    pol = StiffnessPolicy("smooth", width=0.05, rate=30000.0)
    # slow approach: ~0.6 m of dc over 6 s, well below rate * width / (k_stiff - k_safe)
    n = 6000
    s = np.linspace(0.6, 1.0, n)
    ql, qr = path(s)
    t = np.arange(n) * 1e-3
    tr = CollisionMonitor(SYSTEM, pol).run(t, ql, qr)
    k = tr.stiffness_left
    dc = dc_of(s)
    df = SYSTEM.threshold
    assert np.all(np.abs(np.diff(k)) <= pol.rate * 1e-3 * (1 + 1e-12))
    assert np.all(k[dc <= df] == K_STIFF)
    assert np.all(k[dc >= df + pol.width] == K_SAFE)
    ramp = (dc > df) & (dc < df + pol.width)
    assert np.all((k[ramp] > K_SAFE) & (k[ramp] < K_STIFF))
    assert np.all(np.diff(k) >= 0)  # monotonic while dc decreases
    # max jump per tick is far below the paper's 2900 N/m
    assert np.abs(np.diff(k)).max() < 100.0


def test_smooth_rate_limits_a_sudden_approach():
    pol = StiffnessPolicy("smooth", width=0.05, rate=30000.0)
    mon = CollisionMonitor(SYSTEM, pol)
    far = mon.step(0.0, *path(0.6))
    near = mon.step(1e-3, *path(0.95))
    assert far.stiffness_left == K_SAFE
    assert near.state == "detected"
    assert near.stiffness_left == pytest.approx(K_SAFE + 30.0)  # 30000 N/m/s * 1 ms


# ---------------------------------------------------------------------------- fail-safe
Q0 = np.zeros(7)
BAD_TICKS = [
    ("nan", dict(q_left=np.array([0, np.nan, 0, 0, 0, 0, 0.0])), "nonfinite_left"),
    ("inf", dict(q_right=np.array([0, 0, 0, np.inf, 0, 0, 0.0])), "nonfinite_right"),
    ("limit", dict(q_left=np.array([0, 0, 0, 3.0, 0, 0, 0.0])), "limit_left"),
    ("missing_left", dict(q_left=None), "missing_left"),
    ("missing_right", dict(q_right=None), "missing_right"),
    ("short", dict(q_left=np.zeros(6)), "shape_left"),
    ("batch", dict(q_right=np.zeros((2, 7))), "shape_right"),
    ("column", dict(q_left=np.zeros((7, 1))), "shape_left"),
    ("string", dict(q_left="0,0,0,0,0,0,0"), "shape_left"),
    ("strings", dict(q_right=["a"] * 7), "shape_right"),
    ("object", dict(q_left=object()), "shape_left"),
    ("dict", dict(q_right={"q": 1}), "shape_right"),
    ("complex", dict(q_left=np.zeros(7) + 1j), "shape_left"),
    ("ragged", dict(q_left=[0, [1, 2], 0, 0, 0, 0, 0]), "shape_left"),
    ("upstream", dict(fault="stale_left"), "stale_left"),
    ("unknown_upstream", dict(fault="cosmic_ray"), "internal"),
    ("garbage_fault", dict(fault=42), "internal"),
    ("nan_time", dict(t=math.nan), "time"),
    ("str_time", dict(t="now"), "time"),
]


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("name, kw, reason", BAD_TICKS, ids=[b[0] for b in BAD_TICKS])
def test_fail_safe(policy, name, kw, reason):
    mon = CollisionMonitor(SYSTEM, policy)
    first = mon.step(0.0, Q0, Q0)
    assert first.state == "safe"
    args = dict(t=1e-3, q_left=Q0, q_right=Q0)
    args.update(kw)
    fault = args.pop("fault", "")
    r = mon.step(args["t"], args["q_left"], args["q_right"], fault=fault)
    assert isinstance(r, TickResult)
    assert r.state == "fault" and not r.safe
    assert r.fault == reason
    assert r.stiffness_left == r.stiffness_right == K_STIFF


@pytest.mark.parametrize("policy", POLICIES)
def test_time_going_backwards_or_standing_still(policy):
    mon = CollisionMonitor(SYSTEM, policy)
    assert mon.step(1.0, Q0, Q0).state == "safe"
    for t in (0.5, 1.0):
        r = mon.step(t, Q0, Q0)
        assert (r.state, r.fault, r.stiffness_left) == ("fault", "time", K_STIFF)
    assert mon.step(1.001, Q0, Q0).state in ("safe", "detected")  # judged against t = 1.0


def test_release_after_fault():
    """After a fault, paper and hysteresis release at once when far; smooth ramps down."""
    far = path(0.6)
    for policy, expect_k in (("paper", K_SAFE), ("hysteresis", K_SAFE),
                             ("smooth", K_STIFF - 30.0)):
        mon = CollisionMonitor(SYSTEM, policy)
        mon.step(0.0, *far)
        assert mon.step(1e-3, None, far[1]).state == "fault"
        r = mon.step(2e-3, *far)
        assert r.state == "safe" and r.stiffness_left == pytest.approx(expect_k)


garbage = st.one_of(st.none(), st.text(max_size=5), st.integers(), st.floats(),
                    st.lists(st.floats(), max_size=9), st.lists(st.text(max_size=2), max_size=8),
                    st.builds(object), st.dictionaries(st.text(max_size=2), st.integers(),
                                                       max_size=2))


@settings(max_examples=150, deadline=None)
@given(t=st.one_of(st.floats(), st.text(max_size=3), st.none()), ql=garbage, qr=garbage,
       fault=st.one_of(st.just(""), st.sampled_from(FAULTS), st.text(max_size=4)))
def test_step_never_raises_and_never_says_safe_on_garbage(t, ql, qr, fault):
    for policy in POLICIES:
        mon = CollisionMonitor(SYSTEM, policy)
        r = mon.step(t, ql, qr, fault=fault)
        assert r.state in STATES and r.fault in FAULTS
        good = (isinstance(ql, list) and len(ql) == 7 and all(isinstance(v, float) for v in ql)
                and isinstance(qr, list) and len(qr) == 7)
        if not good:
            assert r.state == "fault" and r.stiffness_left == K_STIFF and r.fault != ""


# -------------------------------------------------------------- run() == a loop of step()
def recording(rng: np.random.Generator, n: int):
    s = np.clip(0.6 + 0.35 * np.sin(np.linspace(0, 3 * np.pi, n)) ** 2
                + rng.normal(0, 0.003, n), 0, 1)
    ql, qr = path(s)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    ql[10, 2] = np.nan
    qr[20, 0] = np.inf
    ql[30, 3] = 3.0     # out of limits
    t[40] = t[39]       # standing still
    t[50] = np.nan
    t[60] = t[55]       # backwards ...
    ql[60, 0] = np.nan  # ... with NaN angles too: the time fault wins, as in step
    qr[70, 1] = -2.5    # right arm out of limits
    return t, ql, qr


@pytest.mark.parametrize("policy", [*POLICIES, StiffnessPolicy("smooth", width=0.02, rate=5e3)])
def test_run_equals_loop_of_step(policy):
    rng = np.random.default_rng(7)
    t, ql, qr = recording(rng, 600)
    tr = CollisionMonitor(SYSTEM, policy).run(t, ql, qr)
    mon = CollisionMonitor(SYSTEM, policy)
    res = [mon.step(t[i], ql[i], qr[i]) for i in range(t.size)]
    np.testing.assert_array_equal(tr.state_names, [r.state for r in res])
    np.testing.assert_array_equal(tr.fault_names, [r.fault for r in res])
    np.testing.assert_array_equal(tr.stiffness_left, [r.stiffness_left for r in res])
    np.testing.assert_array_equal(tr.stiffness_right, [r.stiffness_right for r in res])
    np.testing.assert_array_equal(tr.clearance, [r.clearance for r in res])
    np.testing.assert_array_equal(tr.distance, [r.distance for r in res])
    np.testing.assert_array_equal(tr.pair, [r.pair for r in res])
    names = set(tr.fault_names)
    assert {"nonfinite_left", "nonfinite_right", "limit_left", "limit_right", "time"} <= names
    assert {"safe", "detected", "fault"} <= set(tr.state_names) <= set(STATES)
    np.testing.assert_array_equal(tr.threshold, [r.threshold for r in res])
    np.testing.assert_array_equal(tr.force_left, [r.force_left for r in res])
    np.testing.assert_array_equal(tr.force_right, [r.force_right for r in res])


def test_run_continues_its_state_and_handles_empty():
    rng = np.random.default_rng(8)
    t, ql, qr = recording(rng, 300)
    whole = CollisionMonitor(SYSTEM, "hysteresis").run(t, ql, qr)
    mon = CollisionMonitor(SYSTEM, "hysteresis")
    a = mon.run(t[:137], ql[:137], qr[:137])
    e = mon.run(t[:0], ql[:0], qr[:0])
    b = mon.run(t[137:], ql[137:], qr[137:])
    assert e.state.shape == (0,)
    np.testing.assert_array_equal(whole.state, np.concatenate([a.state, b.state]))
    np.testing.assert_array_equal(whole.fault, np.concatenate([a.fault, b.fault]))
    mon.reset()
    np.testing.assert_array_equal(mon.run(t, ql, qr).state, whole.state)


def test_run_rejects_wrong_shapes():
    mon = CollisionMonitor(SYSTEM)
    with pytest.raises(ValueError, match=r"`t` to have shape \(n,\)"):
        mon.run(np.zeros((2, 2)), np.zeros((2, 7)), np.zeros((2, 7)))
    with pytest.raises(ValueError, match=r"`q_right` to have shape \(3, 7\), got \(3, 6\)"):
        mon.run(np.zeros(3), np.zeros((3, 7)), np.zeros((3, 6)))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.floats(-0.5, 1.0), st.just(math.nan)), min_size=1, max_size=60),
       st.sampled_from(POLICIES))
def test_policy_kernel_properties(dcs, kind):
    """On any dc sequence: NaN is a fault; the stiffness stays in [k_safe, k_stiff]; the
    paper policy is detected exactly when dc < df."""
    pol = StiffnessPolicy(kind)
    df = 0.2
    dc = np.array(dcs)
    n = dc.size
    state, k, _f, _df = _policy_run(pol._vector(df), np.full(n, 1e-3), dc,
                                    np.zeros(n, dtype=np.int64))
    assert np.all((state == 2) == np.isnan(dc))
    assert np.all((k >= K_SAFE) & (k <= K_STIFF))
    assert np.all(k[state == 2] == K_STIFF)
    if kind == "paper":
        ok = ~np.isnan(dc)
        np.testing.assert_array_equal(state[ok] == 1, dc[ok] < df)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("kw, match", [
    (dict(kind="fuzzy"), r"`kind` to be one of"),
    (dict(k_safe=-1.0), r"`k_safe` to be a finite number >= 0"),
    (dict(k_stiff=math.nan), r"`k_stiff` to be a finite number"),
    (dict(band=math.inf), r"`band`"),
    (dict(rate="fast"), r"`rate`"),
    (dict(width=True), r"`width`"),
    (dict(k_safe=500.0, k_stiff=400.0), r"`k_stiff` >= `k_safe`"),
    (dict(kind="smooth", width=0.0), r"smooth policy needs `width` > 0"),
    (dict(kind="smooth", rate=0.0), r"`rate` > 0"),
])
def test_policy_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        StiffnessPolicy(**kw)


def test_policy_from_dict():
    p = StiffnessPolicy.from_dict({"policy": "hysteresis", "band": 0.03})
    assert p == StiffnessPolicy(kind="hysteresis", band=0.03)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['gain'\] in \[monitor\]"):
        StiffnessPolicy.from_dict({"gain": 2})


def test_monitor_construction_errors():
    with pytest.raises(ValueError, match="`system` to be a DualArmSystem"):
        CollisionMonitor("paper")
    with pytest.raises(ValueError, match="`policy` to be a name"):
        CollisionMonitor(SYSTEM, policy=3)
    with pytest.raises(ValueError, match="`kind` to be one of"):
        CollisionMonitor(SYSTEM, policy="nope")


# --------------------------------------------------------------------------- policies beyond
# the paper: speed-aware threshold, repulsion, protective stop, combined
def _approach(n=800, seed=3):
    """A recording along path() from far to dc < 0 and back, with exact joint velocities."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3 * 5  # 5 ms ticks, 4 s
    s = 0.6 + 0.4 * np.sin(np.linspace(0, np.pi, n)) + rng.normal(0, 1e-4, n)
    ql, qr = path(s)
    sd = np.gradient(s, t)
    return t, ql, qr, sd[:, None] * QL_NEAR, sd[:, None] * QR_NEAR


def test_closing_speed_is_the_rate_of_fall_of_d():
    """From the joint velocities == -dd/dt by finite differences of the exact distance."""
    rng = np.random.default_rng(11)
    for _ in range(5):
        s0 = rng.uniform(0.6, 0.95)
        ql, qr = path(s0)
        r = SYSTEM.min_distance(ql, qr)
        vc = closing_speed(SYSTEM, ql, qr, QL_NEAR, QR_NEAR, r.pair, r.left_point,
                           r.right_point)
        h = 1e-6
        d1 = SYSTEM.min_distance(*path(s0 + h)).distance
        d0 = SYSTEM.min_distance(*path(s0 - h)).distance
        np.testing.assert_allclose(vc, -(d1 - d0) / (2 * h), rtol=1e-4, atol=1e-6)
        batch = closing_speed(SYSTEM, ql[None], qr[None], QL_NEAR[None], QR_NEAR[None],
                              np.asarray(r.pair)[None], np.asarray(r.left_point)[None],
                              np.asarray(r.right_point)[None])
        np.testing.assert_allclose(batch[0], vc, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("qdot", [True, False])
def test_speed_aware_threshold_equals_its_formula(qdot):
    pol = StiffnessPolicy("speed-aware", reaction_time=0.15, brake_decel=1.5, margin=0.01)
    t, ql, qr, vl, vr = _approach()
    kw = dict(qdot_left=vl, qdot_right=vr) if qdot else {}
    tr = CollisionMonitor(SYSTEM, pol).run(t, ql, qr, **kw)
    if qdot:
        v = closing_speed(SYSTEM, ql, qr, vl, vr, tr.pair, tr.left_point, tr.right_point)
    else:
        v = np.r_[0.0, -np.diff(tr.clearance) / np.diff(t)]
    v = np.maximum(v, 0.0)
    expect = SYSTEM.threshold + 0.15 * v + v * v / (2 * 1.5) + 0.01
    np.testing.assert_allclose(tr.threshold, expect, rtol=1e-12, atol=1e-12)
    assert np.all([pol.threshold(SYSTEM.threshold, vi) for vi in v[:50]] == expect[:50])
    assert tr.threshold.max() > SYSTEM.threshold + 0.01  # it does rise while approaching
    # detection starts at the raised threshold: earlier than the paper's
    paper = CollisionMonitor(SYSTEM, "paper").run(t, ql, qr)
    assert np.argmax(tr.state == 1) < np.argmax(paper.state == 1)
    # other policies keep df
    np.testing.assert_array_equal(paper.threshold, SYSTEM.threshold)


@pytest.mark.parametrize("kind", POLICIES)
def test_every_policy_force_is_continuous_and_rate_bounded(kind):
    pol = StiffnessPolicy(kind)
    t, ql, qr, vl, vr = _approach()
    ql[300] = np.nan  # a fault in the middle of the approach
    tr = CollisionMonitor(SYSTEM, pol).run(t, ql, qr, qdot_left=vl, qdot_right=vr)
    f = tr.force_left
    step = np.linalg.norm(np.diff(np.vstack([np.zeros(3), f]), axis=0), axis=1)
    assert np.all(step <= pol.rep_rate * 5e-3 * (1 + 1e-12))
    assert np.all(np.linalg.norm(f, axis=1) <= pol.rep_force * (1 + 1e-12))
    np.testing.assert_array_equal(tr.force_right, -f)
    if kind in ("repulsion", "combined"):
        assert np.linalg.norm(f, axis=1).max() > 0.5 * pol.rep_force
    else:
        assert not f.any()
    if kind in ("smooth", "combined"):
        k = tr.stiffness_left
        ok = tr.state[1:] != 2
        assert np.all(np.abs(np.diff(k))[ok] <= pol.rate * 5e-3 + 1e-9)


def test_repulsion_acts_along_the_witness_direction_and_rises_from_zero():
    pol = StiffnessPolicy("repulsion", rep_rate=1e9)  # no rate limit: the target itself
    t, ql, qr, vl, vr = _approach()
    tr = CollisionMonitor(SYSTEM, pol).run(t, ql, qr, qdot_left=vl, qdot_right=vr)
    w = tr.left_point - tr.right_point
    u = w / np.linalg.norm(w, axis=1)[:, None]
    f = tr.force_left
    mag = np.linalg.norm(f, axis=1)
    on = mag > 0
    assert on.sum() > 100
    np.testing.assert_allclose(f[on], mag[on, None] * u[on], atol=1e-9)
    assert np.all(mag[tr.clearance >= pol.rep_distance] == 0.0)
    # smooth from zero: small just below the activation distance
    near = (tr.clearance < pol.rep_distance) & (tr.clearance > pol.rep_distance - 0.005)
    assert near.any() and np.all(mag[near] < 0.01 * pol.rep_force + pol.rep_damping * 0.01)
    # damping: approaching gives more force than separating at the same dc
    vc = closing_speed(SYSTEM, ql, qr, vl, vr, tr.pair, tr.left_point, tr.right_point)
    x = np.clip((pol.rep_distance - tr.clearance) / (pol.rep_distance - pol.rep_full), 0, 1)
    sm = x * x * (3 - 2 * x)
    expect = np.clip(sm * (pol.rep_force + pol.rep_damping * vc), 0, pol.rep_force)
    np.testing.assert_allclose(mag, expect, atol=1e-9)


def test_protective_stop_holds_and_releases():
    pol = StiffnessPolicy("stop", stop_distance=0.1, hold_time=0.5)
    mon = CollisionMonitor(SYSTEM, pol)
    s1 = s_at(0.15)
    s2 = s_at(0.05)
    t = 0.0
    states = []
    # approach from dc = 0.15 to 0.05 m in 0.1 s, then stand still for 1 s
    for s in np.r_[np.linspace(s1, s2, 20), np.full(200, s2)]:
        r = mon.step(t, *path(s))
        states.append(r.state)
        t += 5e-3
    st_ = np.array(states)
    first = int(np.argmax(st_ == "stop"))
    assert 0 < first < 20
    # held for at least hold_time (0.5 s = 100 ticks), then released to "detected"
    assert np.all(st_[first:first + 100] == "stop")
    assert st_[-1] == "detected"
    # torque saturation while dc falls also stops, above the stop distance
    mon = CollisionMonitor(SYSTEM, pol)
    mon.step(0.0, *path(s_at(0.3)))
    r = mon.step(0.01, *path(s_at(0.29)), saturated=True)
    assert r.state == "stop" and r.stiffness_left == K_STIFF
    # but not when dc is not falling
    mon = CollisionMonitor(SYSTEM, pol)
    mon.step(0.0, *path(s_at(0.3)))
    assert mon.step(0.01, *path(s_at(0.31)), saturated=True).state == "safe"


@pytest.mark.parametrize("kind", POLICIES)
def test_no_policy_reports_safe_on_a_fault(kind):
    mon = CollisionMonitor(SYSTEM, kind)
    far = path(0.0)
    r = mon.step(0.0, *far, qdot_left=np.zeros(7), qdot_right=np.zeros(7))
    assert r.state == "safe"
    bad = [
        mon.step(0.001, None, far[1]),
        mon.step(0.002, np.full(7, np.nan), far[1]),
        mon.step(0.003, *far, fault="stale_left"),
        mon.step(0.003, *far),  # time not increasing
        mon.step(0.004, "x", far[1], qdot_left="y", qdot_right=np.zeros(7)),
        mon.step(0.005, *far, qdot_left=np.full(7, np.nan), qdot_right=np.zeros(7),
                 fault="internal"),
    ]
    for b in bad:
        assert b.state == "fault" and not b.safe and b.stiffness_left == K_STIFF
    ok = mon.step(0.006, *far, qdot_left=np.full(7, np.nan), qdot_right=np.zeros(7))
    assert ok.state != "fault"  # unknown velocities fall back to the rate of dc


def test_new_policy_validation():
    with pytest.raises(ValueError, match="`rep_distance` > `rep_full`"):
        StiffnessPolicy("repulsion", rep_distance=0.05, rep_full=0.1)
    with pytest.raises(ValueError, match="`brake_decel` > 0"):
        StiffnessPolicy("speed-aware", brake_decel=0.0)
    with pytest.raises(ValueError, match="`hold_time`"):
        StiffnessPolicy("stop", hold_time=-1.0)
    assert StiffnessPolicy.from_dict({"policy": "combined", "rep_force": 50}).rep_force == 50


def test_velocities_of_the_wrong_shape_are_a_fault_never_ignored():
    mon = CollisionMonitor(DualArmSystem.paper(), "speed-aware")
    q = np.zeros(7)
    for k, (vl, vr, fault) in enumerate(((np.zeros(7), np.zeros(3), "shape_right"),
                                         (np.zeros(6), np.zeros(7), "shape_left"),
                                         (np.zeros(7), None, "shape_right"),
                                         ([0.0] * 7, np.zeros(7), ""))):
        r = mon.step(0.001 * (k + 1), q, q, qdot_left=vl, qdot_right=vr)
        assert r.fault == fault, (k, r)
        assert r.state == ("fault" if fault else "safe")


def test_the_speed_aware_threshold_of_an_unknown_speed_is_an_error():
    from dualarm.monitor import StiffnessPolicy

    pol = StiffnessPolicy("speed-aware")
    assert pol.threshold(0.2, -1.0) == 0.2 and pol.threshold(0.2, 0.5) > 0.2
    for v in (math.nan, math.inf):
        with pytest.raises(ValueError, match="finite `closing_speed`"):
            pol.threshold(0.2, v)
    # a df that cannot detect (NaN: dc < NaN is never true; 0 or below) is refused by every
    # policy, not returned as a threshold
    for p in (pol, StiffnessPolicy("paper")):
        for df in (math.nan, math.inf, 0.0, -1.0):
            with pytest.raises(ValueError, match="`df` a finite threshold > 0 m"):
                p.threshold(df, 0.1)


def test_a_system_that_cannot_protect_is_refused_unless_waived():
    """The constructor's defaults (r = 0, df = 0) make a distance query, not a monitor: dc
    < df could only hold at contact. A monitor refuses them, naming the waiver."""
    P = DualArmSystem.paper()
    bare = DualArmSystem(left=P.left, right=P.right, base_left=P.base_left,
                         base_right=P.base_right)
    with pytest.raises(ValueError, match=r"df = 0 m is below 0\.02 m: the monitor would "
                                         r"stiffen only at .*; a radius of 0 m is below .*"
                                         r"allow_out_of_range=\['radius', 'threshold'\]"):
        CollisionMonitor(bare)   # both named at once
    with pytest.raises(ValueError, match=r"a radius of 0\.007 m is below 0\.02 m: it does "
                                         r"not cover .*allow_out_of_range=\['radius'\]"):
        CollisionMonitor(P.replace(radius=0.007))
    waived = bare.replace(allow_out_of_range=["threshold", "radius"])
    assert CollisionMonitor(waived).step(0.0, np.zeros(7), np.zeros(7)).state == "safe"
    CollisionMonitor(P)  # the paper's r = 0.07 m, df = 0.2 m
