"""DualArmSystem: key points, minimum distance vs brute force and coal, shapes, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm import Arm, DualArmSystem, pair_name, segment_distance
from dualarm._tolerances import TOL
from dualarm.distance.segment import segment_distance_reference
from dualarm.distance.system import ALL_PAIRS, PAPER_PAIRS, DistanceResult

PAPER = DualArmSystem.paper()
ALL = DualArmSystem.paper(pairs="all")


def random_q(rng, system, size=()):
    lo, up = system.left.lower, system.left.upper
    return rng.uniform(lo, up, size=(*np.atleast_1d(size), 7) if size != () else 7)


def random_rigid(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    G = np.eye(4)
    G[:3, :3] = Q
    G[:3, 3] = rng.uniform(-1, 1, 3)
    return G


def brute_force(system, ql, qr):
    """Min over the pair set of segment_distance_reference on the key points (one config)."""
    L, R = system.key_points(ql, qr)
    best = None
    for i, j in system.pairs:
        d, s, t = segment_distance_reference(L[i], L[i + 1], R[j], R[j + 1])
        dc = float(d) - system.radii[0, i] - system.radii[1, j]
        row = (dc, float(d), (i, j), L[i] + s * (L[i + 1] - L[i]), R[j] + t * (R[j + 1] - R[j]))
        if best is None or dc < best[0]:
            best = row
    all_dc = sorted(
        float(segment_distance_reference(L[i], L[i + 1], R[j], R[j + 1])[0])
        - system.radii[0, i] - system.radii[1, j] for i, j in system.pairs)
    gap = all_dc[1] - all_dc[0] if len(all_dc) > 1 else np.inf
    return best, gap


def pair_gap(system, ql, qr):
    """(N,) gap between the smallest and second smallest pair clearance of each config."""
    L, R = system.key_points(ql, qr)
    i, j = np.array(system.pairs).T
    d, _, _ = segment_distance(L[:, i], L[:, i + 1], R[:, j], R[:, j + 1])
    dc = np.sort(d - system.radii[0, i] - system.radii[1, j], axis=-1)
    return dc[:, 1] - dc[:, 0]


def on_segment(x, a, b, tol=1e-12):
    d = b - a
    t = np.clip((x - a) @ d / (d @ d), 0, 1)
    return np.linalg.norm(a + t * d - x) <= tol


# -- key points ------------------------------------------------------------------------------
def test_key_points_are_arm_key_points_in_o_base():
    rng = np.random.default_rng(20)
    ql, qr = random_q(rng, PAPER, 50), random_q(rng, PAPER, 50)
    L, R = PAPER.key_points(ql, qr)
    assert L.shape == R.shape == (50, 5, 3)
    for arm, base, q, got in ((PAPER.left, PAPER.base_left, ql, L),
                              (PAPER.right, PAPER.base_right, qr, R)):
        kp = arm.key_points(q)
        want = kp @ base[:3, :3].T + base[:3, 3]
        assert np.allclose(got, want, atol=1e-13)
    L1, R1 = PAPER.key_points(ql[3], qr[3])
    assert L1.shape == R1.shape == (5, 3)
    assert np.allclose(L1, L[3], atol=1e-15) and np.allclose(R1, R[3], atol=1e-15)


# -- exact minimum distance vs brute force ---------------------------------------------------
@pytest.mark.parametrize("system", [PAPER, ALL], ids=["paper", "all"])
def test_min_distance_equals_brute_force(system):
    assert len(system.pairs) == (9 if system is PAPER else 15)
    rng = np.random.default_rng(22)
    ql, qr = random_q(rng, system, 300), random_q(rng, system, 300)
    res = system.min_distance(ql, qr)
    for k in range(300):
        (dc, d, pair, lp, rp), gap = brute_force(system, ql[k], qr[k])
        assert res.clearance[k] == pytest.approx(dc, abs=1e-12)
        assert res.distance[k] == pytest.approx(d, abs=1e-12)
        if gap > 1e-9:
            assert tuple(res.pair[k]) == pair
            assert np.allclose(res.left_point[k], lp, atol=1e-9)
            assert np.allclose(res.right_point[k], rp, atol=1e-9)
        single = system.min_distance(ql[k], qr[k])
        assert single.distance == res.distance[k]
        assert single.clearance == res.clearance[k]
        assert tuple(single.pair) == tuple(res.pair[k])
        assert np.array_equal(single.left_point, res.left_point[k])
        assert np.array_equal(single.right_point, res.right_point[k])


def test_ab_pair_sometimes_closest_with_all_pairs():
    rng = np.random.default_rng(23)
    res = ALL.min_distance(random_q(rng, ALL, 3000), random_q(rng, ALL, 3000))
    assert np.any((res.pair[:, 0] == 0) | (res.pair[:, 1] == 0))
    assert set(map(tuple, res.pair)) <= set(ALL_PAIRS)
    res_p = PAPER.min_distance(random_q(rng, PAPER, 500), random_q(rng, PAPER, 500))
    assert set(map(tuple, res_p.pair)) <= set(PAPER_PAIRS)


def test_per_segment_radii_pick_min_clearance():
    rng = np.random.default_rng(24)
    radii = np.array([[0.0, 0.02, 0.15, 0.01], [0.0, 0.12, 0.03, 0.09]])
    system = DualArmSystem.paper(radius=radii, pairs="all")
    assert np.array_equal(system.radii, radii)
    ql, qr = random_q(rng, system, 400), random_q(rng, system, 400)
    res = system.min_distance(ql, qr)
    res_d = DualArmSystem.paper(radius=0.0, pairs="all").min_distance(ql, qr)
    # the pair of smallest dc is not always the pair of smallest d
    assert np.any(np.any(res.pair != res_d.pair, axis=-1))
    assert np.all(res.distance >= res_d.distance - 1e-12)
    for k in range(0, 400, 4):
        (dc, d, pair, _, _), gap = brute_force(system, ql[k], qr[k])
        assert res.clearance[k] == pytest.approx(dc, abs=1e-12)
        assert res.distance[k] == pytest.approx(d, abs=1e-12)
        if gap > 1e-9:
            assert tuple(res.pair[k]) == pair
            i, j = pair
            assert res.clearance[k] == pytest.approx(res.distance[k] - radii[0, i]
                                                     - radii[1, j], abs=1e-15)


def test_scalar_radius_gives_d_minus_2r():
    rng = np.random.default_rng(25)
    res = PAPER.min_distance(random_q(rng, PAPER, 100), random_q(rng, PAPER, 100))
    assert np.allclose(res.clearance, res.distance - 2 * PAPER.radius, atol=1e-15)
    assert np.array_equal(res.below_threshold, res.clearance < PAPER.threshold)
    # a configuration whose dc is not known (NaN) counts as below df, never clear of it
    unknown = DistanceResult(np.array([np.nan, 0.5]), np.array([np.nan, 0.5]),
                             np.array([[-1, -1], [0, 0]]), np.zeros((2, 3)),
                             np.zeros((2, 3)), 0.2)
    assert unknown.below_threshold.tolist() == [True, False]


# -- shapes, broadcasting, batch paths -------------------------------------------------------
def test_single_config_gives_0d():
    res = PAPER.min_distance(np.zeros(7), np.zeros(7))
    assert np.ndim(res.distance) == 0 and np.ndim(res.clearance) == 0
    assert res.pair.shape == (2,)
    assert res.left_point.shape == res.right_point.shape == (3,)
    assert isinstance(res.pair_names, str)
    assert res.pair_names == pair_name(*res.pair)
    assert np.ndim(res.below_threshold) == 0
    sampled = PAPER.min_distance(np.zeros(7), np.zeros(7), method="sampled", m=10, n=10)
    assert np.ndim(sampled.distance) == 0 and sampled.pair.shape == (2,)


def test_broadcasting():
    rng = np.random.default_rng(26)
    ql = random_q(rng, PAPER, (5, 1))
    qr = random_q(rng, PAPER, 3)
    res = PAPER.min_distance(ql, qr)
    assert res.distance.shape == res.clearance.shape == (5, 3)
    assert res.pair.shape == (*res.left_point.shape[:-1], 2) == (5, 3, 2)
    assert res.right_point.shape == (5, 3, 3)
    assert res.pair_names.shape == (5, 3)
    for a in range(5):
        for b in range(3):
            one = PAPER.min_distance(ql[a, 0], qr[b])
            assert one.distance == res.distance[a, b]
            assert tuple(one.pair) == tuple(res.pair[a, b])
    res2 = PAPER.min_distance(ql[0, 0], qr)  # (7,) against (3, 7)
    assert res2.distance.shape == (3,)
    assert np.array_equal(res2.distance, res.distance[0])


def test_large_batch_parallel_equals_serial_and_loop():
    rng = np.random.default_rng(27)
    N = 5000  # >= the parallel threshold (4096)
    ql, qr = random_q(rng, ALL, N), random_q(rng, ALL, N)
    big = ALL.min_distance(ql, qr)
    # the serial path: chunks below the threshold
    parts = [ALL.min_distance(ql[i:i + 2500], qr[i:i + 2500]) for i in (0, 2500)]
    for name in ("distance", "clearance", "pair", "left_point", "right_point"):
        serial = np.concatenate([getattr(p, name) for p in parts])
        assert np.array_equal(getattr(big, name), serial), name
    for k in range(0, N, 7):
        one = ALL.min_distance(ql[k], qr[k])
        assert one.distance == big.distance[k]
        assert one.clearance == big.clearance[k]
        assert tuple(one.pair) == tuple(big.pair[k])
        assert np.array_equal(one.left_point, big.left_point[k])


def test_witness_points():
    rng = np.random.default_rng(28)
    ql, qr = random_q(rng, ALL, 500), random_q(rng, ALL, 500)
    res = ALL.min_distance(ql, qr)
    L, R = ALL.key_points(ql, qr)
    gap = np.linalg.norm(res.left_point - res.right_point, axis=-1)
    assert np.allclose(gap, res.distance, atol=1e-12, rtol=0)
    for k in range(500):
        i, j = res.pair[k]
        assert on_segment(res.left_point[k], L[k, i], L[k, i + 1])
        assert on_segment(res.right_point[k], R[k, j], R[k, j + 1])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rigid_motion_of_both_arms(seed):
    rng = np.random.default_rng(seed)
    G = random_rigid(rng)
    moved = PAPER.replace(base_left=G @ PAPER.base_left, base_right=G @ PAPER.base_right)
    ql, qr = random_q(rng, PAPER, 64), random_q(rng, PAPER, 64)
    a, b = PAPER.min_distance(ql, qr), moved.min_distance(ql, qr)
    assert np.allclose(a.distance, b.distance, atol=1e-12, rtol=0)
    assert np.allclose(a.clearance, b.clearance, atol=1e-12, rtol=0)
    # witness points move with G. The pair index may flip between two pairs that share a key
    # point when the minimum is at that point (an exact tie), but the points do not.
    Gl = a.left_point @ G[:3, :3].T + G[:3, 3]
    Gr = a.right_point @ G[:3, :3].T + G[:3, 3]
    assert np.allclose(Gl, b.left_point, atol=1e-6)
    assert np.allclose(Gr, b.right_point, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_swapping_the_arms(seed):
    """Swapping left and right (and each pair) gives the same distance, witnesses swapped."""
    rng = np.random.default_rng(seed)
    swapped = DualArmSystem(left=ALL.right, right=ALL.left, base_left=ALL.base_right,
                            base_right=ALL.base_left, radius=ALL.radius, pairs="all")
    ql, qr = random_q(rng, ALL, 64), random_q(rng, ALL, 64)
    a, b = ALL.min_distance(ql, qr), swapped.min_distance(qr, ql)
    assert np.allclose(a.distance, b.distance, atol=1e-12, rtol=0)
    # The shoulder points B, B' do not move (a = 0), so AB-B'C' and BC-A'B' of the
    # symmetric preset often tie exactly at different places; compare unique minima only.
    unique = pair_gap(ALL, ql, qr) > 1e-9
    assert np.array_equal(a.pair[unique], b.pair[unique][:, ::-1])
    assert np.allclose(a.left_point[unique], b.right_point[unique], atol=1e-6)
    assert np.allclose(a.right_point[unique], b.left_point[unique], atol=1e-6)


# -- the sampled method ----------------------------------------------------------------------
def test_sampled_at_least_exact_and_converges():
    rng = np.random.default_rng(29)
    ql, qr = random_q(rng, PAPER, 200), random_q(rng, PAPER, 200)
    exact = PAPER.min_distance(ql, qr)
    prev = np.inf
    for m in (2, 10, 50, 200):
        s = PAPER.min_distance(ql, qr, method="sampled", m=m, n=m)
        err = s.distance - exact.distance
        assert np.all(err >= -1e-12)
        assert np.all(s.clearance >= exact.clearance - 1e-12)
        assert err.max() < prev
        prev = err.max()
        # half a step on each segment; segments are at most 0.4 m long
        assert err.max() <= 0.4 / m + 1e-12
    assert prev < 2e-3
    lhs = PAPER.min_distance(ql[0], qr[0], method="sampled", m=3, n=7)
    L, R = PAPER.key_points(ql[0], qr[0])
    i, j = lhs.pair
    u = (lhs.left_point - L[i]) @ (L[i + 1] - L[i]) / np.sum((L[i + 1] - L[i]) ** 2)
    v = (lhs.right_point - R[j]) @ (R[j + 1] - R[j]) / np.sum((R[j + 1] - R[j]) ** 2)
    assert u * 3 == pytest.approx(round(u * 3), abs=1e-9)
    assert v * 7 == pytest.approx(round(v * 7), abs=1e-9)


# -- against coal (independent library) ------------------------------------------------------
def _capsule(coal, a, b, r):
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    # coal.Capsule(radius, lz): lz is the FULL length, centred at the origin along z
    return coal.Capsule(r, length), coal.Transform3s(R, 0.5 * (a + b))


@pytest.mark.parametrize("system", [PAPER, ALL], ids=["paper", "all"])
def test_against_coal_capsules(system):
    coal = pytest.importorskip("coal", reason="coal is the independent reference: "
                                              "pip install coal")
    rng = np.random.default_rng(30)
    ql, qr = random_q(rng, system, 300), random_q(rng, system, 300)
    res = system.min_distance(ql, qr)
    L, R = system.key_points(ql, qr)
    r = system.radius
    checked = 0
    for k in np.flatnonzero(res.clearance > 0)[:150]:
        best = np.inf
        for i, j in system.pairs:
            s1, t1 = _capsule(coal, L[k, i], L[k, i + 1], r)
            s2, t2 = _capsule(coal, R[k, j], R[k, j + 1], r)
            out = coal.DistanceResult()
            dcoal = coal.distance(s1, t1, s2, t2, coal.DistanceRequest(), out)
            d, _, _ = segment_distance(L[k, i], L[k, i + 1], R[k, j], R[k, j + 1])
            if d - 2 * r > 1e-6:
                assert dcoal == pytest.approx(float(d) - 2 * r, abs=1e-9)
            best = min(best, dcoal)
        assert best == pytest.approx(res.clearance[k], abs=1e-9)
        checked += 1
    assert checked > 50


def test_coal_nearest_points_match_witnesses():
    coal = pytest.importorskip("coal", reason="coal is the independent reference: "
                                              "pip install coal")
    rng = np.random.default_rng(31)
    ql, qr = random_q(rng, PAPER, 200), random_q(rng, PAPER, 200)
    res = PAPER.min_distance(ql, qr)
    L, R = PAPER.key_points(ql, qr)
    r = PAPER.radius
    n = 0
    for k in np.flatnonzero(res.clearance > 1e-3)[:60]:
        i, j = res.pair[k]
        s1, t1 = _capsule(coal, L[k, i], L[k, i + 1], r)
        s2, t2 = _capsule(coal, R[k, j], R[k, j + 1], r)
        out = coal.DistanceResult()
        coal.distance(s1, t1, s2, t2, coal.DistanceRequest(), out)
        u = (res.right_point[k] - res.left_point[k]) / res.distance[k]
        # coal's nearest points lie on the capsule surfaces, r along the centre-line normal
        assert np.allclose(out.getNearestPoint1(), res.left_point[k] + r * u, atol=1e-6)
        assert np.allclose(out.getNearestPoint2(), res.right_point[k] - r * u, atol=1e-6)
        n += 1
    assert n > 20


# -- bad input -------------------------------------------------------------------------------
Z = np.zeros(7)


@pytest.mark.parametrize("ql, qr, match", [
    ([0, 0, np.nan, 0, 0, 0, 0], Z, r"`q_left` contains NaN or inf"),
    (Z, [0, 0, 0, 0, 0, np.inf, 0], r"`q_right` contains NaN or inf"),
    (np.zeros(6), Z, r"Expected `q_left` to have shape \(\.\.\., 7\), got \(6,\)"),
    (Z, np.zeros((2, 8)), r"Expected `q_right` to have shape \(\.\.\., 7\), got \(2, 8\)"),
    (np.zeros((2, 7)), np.zeros((3, 7)), r"to broadcast over their leading dimensions"),
    ("zero", Z, r"Expected `q_left` to be numeric"),
    (Z, 3.0, r"Expected `q_right` to have shape"),
])
def test_bad_q(ql, qr, match):
    with pytest.raises(ValueError, match=match):
        PAPER.min_distance(ql, qr)
    with pytest.raises(ValueError, match=match):
        PAPER.min_distance(ql, qr, method="sampled", m=5, n=5)


def test_nan_in_batch_names_index():
    q = np.zeros((3, 7))
    q[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"`q_right` contains NaN or inf at index \(2,\)"):
        PAPER.min_distance(np.zeros(7), q)
    with pytest.raises(ValueError, match=r"`q_left` contains NaN or inf"):
        PAPER.key_points(q, Z)


def test_joint_limits():
    q = np.zeros(7)
    q[1] = PAPER.left.upper[1] + 2 * TOL.joint_limit
    for method in ("exact", "sampled"):
        with pytest.raises(ValueError, match=r"left arm joint 2 is outside its limits"):
            PAPER.min_distance(q, Z, method=method)
        with pytest.raises(ValueError, match=r"right arm joint 2 is outside its limits"):
            PAPER.min_distance(Z, q, method=method)
    with pytest.raises(ValueError, match=r"right arm joint 2 .*at index \(1,\)"):
        PAPER.min_distance(Z, np.stack([Z, q]))
    with pytest.raises(ValueError, match=r"left arm joint 2"):
        PAPER.key_points(q, Z)
    res = PAPER.min_distance(q, Z, check_limits=False)
    assert np.isfinite(res.distance)
    PAPER.key_points(q, Z, check_limits=False)
    q[1] = PAPER.left.upper[1] + 0.5 * TOL.joint_limit  # within the tolerance
    PAPER.min_distance(q, Z)
    PAPER.min_distance(np.stack([q, q]), Z)


def test_bad_system():
    T_l, T_r = PAPER.base_left, PAPER.base_right
    kw = dict(left=PAPER.left, right=PAPER.right, base_left=T_l, base_right=T_r)
    DualArmSystem(**kw)  # good
    shear = T_l.copy()
    shear[0, 1] += 0.1
    cases = [
        (dict(base_left=shear), r"Expected `base_left` to be a rigid transform"),
        (dict(base_right=np.eye(3)), r"Expected `base_right` to have shape \(4, 4\)"),
        (dict(base_right=np.diag([1.0, 1, -1, 1])), r"`base_right` to be a rigid"),
        (dict(base_left=np.full((4, 4), np.nan)), r"`base_left` contains NaN or inf"),
        (dict(radius=-0.01), r"Expected `radius` to be finite and >= 0, got -0.01"),
        (dict(radius=np.nan), r"Expected `radius` to be finite and >= 0"),
        (dict(radius="big"), r"Expected `radius` to be a number"),
        (dict(radius=np.zeros((2, 3))), r"Expected `radius` to be a number or have shape "
                                        r"\(2, 4\)"),
        (dict(radius=-np.ones((2, 4))), r"Expected every `radius` to be finite and >= 0"),
        (dict(threshold=-1.0), r"Expected `threshold` to be finite and >= 0"),
        (dict(pairs="some"), r"Expected `pairs` to be one of \['all', 'paper'\]"),
        (dict(pairs=[(0, 4)]), r"index pairs in 0..3"),
        (dict(pairs=[]), r"non-empty list"),
        (dict(pairs=[1, 2]), r"Expected `pairs` to be a list of \(left, right\)"),
        (dict(left="iiwa"), r"Expected `left` to be an Arm"),
    ]
    for over, match in cases:
        with pytest.raises(ValueError, match=match):
            DualArmSystem(**{**kw, **over})


def _dh_arm(**over):
    arm = PAPER.left
    kw = dict(d=arm.d, a=arm.a, alpha=arm.alpha, theta_offset=arm.theta_offset,
              lower=arm.lower, upper=arm.upper)
    return Arm.from_dh(**{**kw, **over})


def test_unit_mistakes_in_python_are_refused_unless_waived():
    """Millimetres for metres or degrees for radians in the constructor: refused, naming the
    value and the waiver; the waived system keeps its waiver through replace()."""
    T_l = PAPER.base_left.copy()
    T_l[:3, 3] *= 1000
    cases = [
        (dict(radius=70.0), "radius", r"a radius of 70 m is above the plausible 0\.5 m"),
        (dict(radius=np.full((2, 4), 0.07) * [[1], [1000]]), "radius",
         r"a radius of 70 m"),
        (dict(threshold=200.0), "threshold", r"df = 200 m is above the plausible 1 m"),
        (dict(base_left=T_l), "base_left", r"the left arm's base is [0-9.]+ m from O_base"),
        (dict(left=_dh_arm(d=PAPER.left.d * 1000)), "left",
         r"the left arm is 1140 m long \(joint offsets \+ tool\)"),
        (dict(right=_dh_arm(alpha=np.degrees(PAPER.left.alpha))), "right",
         r"the right arm's DH alpha of joint 1 is -90 rad, beyond a full turn \(angles are in "
         r"rad: degrees given\?\)"),
        (dict(left=_dh_arm(lower=np.degrees(PAPER.left.lower),
                           upper=np.degrees(PAPER.left.upper))), "left",
         r"the left arm's lower limit of joint 1 is -170 rad"),
    ]
    for over, name, match in cases:
        with pytest.raises(ValueError, match=match + f".*allow_out_of_range=\\['{name}'\\]"):
            PAPER.replace(**over)
        s = PAPER.replace(**over, allow_out_of_range=[name])
        assert s.allow_out_of_range == {name}
        assert s.replace(pairs="all").allow_out_of_range == {name}
    assert PAPER.replace(base_left=T_l, allow_out_of_range=["mounting"]).base_left[0, 3] \
        == T_l[0, 3]
    # a rounded 2π joint limit (URDF files write 6.2832) is a full turn, not degrees
    PAPER.replace(left=_dh_arm(lower=np.full(7, -6.2832), upper=np.full(7, 6.2832)))
    with pytest.raises(ValueError, match=r"unknown name\(s\) \['raduis'\]"):
        PAPER.replace(allow_out_of_range=["raduis"])
    assert PAPER.allow_out_of_range == frozenset()


@pytest.mark.parametrize("method, m, n, match", [
    ("fast", 100, 100, r"Expected `method` to be 'exact' or 'sampled', got 'fast'"),
    ("sampled", 0, 100, r"Expected `m` to be an integer >= 1, got 0"),
    ("sampled", 10, -1, r"Expected `n` to be an integer >= 1, got -1"),
    ("sampled", 2.5, 10, r"Expected `m` to be an integer >= 1, got 2.5"),
])
def test_bad_method(method, m, n, match):
    for ql in (Z, np.zeros((2, 7))):
        with pytest.raises(ValueError, match=match):
            PAPER.min_distance(ql, Z, method=method, m=m, n=n)


def test_custom_pairs_and_replace():
    s = PAPER.replace(pairs=[(2, 2), (3, 3)])
    assert s.pairs == ((2, 2), (3, 3))
    rng = np.random.default_rng(32)
    ql, qr = random_q(rng, s, 50), random_q(rng, s, 50)
    res = s.min_distance(ql, qr)
    assert set(map(tuple, res.pair)) <= {(2, 2), (3, 3)}
    assert np.all(res.distance >= ALL.replace(radius=s.radius).min_distance(ql, qr).distance
                  - 1e-12)
    assert s.replace(radius=0.01).pairs == s.pairs
    assert pair_name(2, 2) == "CD – C'D'" and pair_name(0, 3) == "AB – D'E'"
    # the pair of an unknown result has no name (not the last pair, as -1 would index)
    assert pair_name(-1, -1) == "" and pair_name(np.int64(1), np.int64(2)) == "BC – C'D'"
    for bad in ((5, 0), (0, -1), (-1, 0), ("a", 1), (True, 0), (1.0, 1)):
        with pytest.raises(ValueError, match=r"segment index 0\.\.3"):
            pair_name(*bad)


# -- one chain representation, one kernel ------------------------------------------------------
def numpy_reference(system, QL, QR):
    """(d, dc, pair) of the min-dc pair from Arm.key_points (np.sin/np.cos FK) and
    segment_distance_reference: no compiled code. QL (N, n_left), QR (N, n_right)."""
    kps = []
    for arm, base, q in ((system.left, system.base_left, QL),
                         (system.right, system.base_right, QR)):
        kp = arm.key_points(q, check_limits=False)
        kps.append(kp @ base[:3, :3].T + base[:3, 3])
    L, R = kps
    i, j = np.array(system.pairs).T
    d, _, _ = segment_distance_reference(L[:, i], L[:, i + 1], R[:, j], R[:, j + 1])
    dc = d - system.radii[0, i] - system.radii[1, j]
    k = np.argmin(dc, axis=1)
    rows = np.arange(len(k))
    return d[rows, k], dc[rows, k], np.stack([i[k], j[k]], axis=1), L, R


def random_chain_arm(rng, n, name):
    """A chain with tilted axes, one prismatic joint, offsets and a rotated tool."""
    origins = [random_rigid(rng) for _ in range(n + 1)]
    for T in origins:
        T[:3, 3] *= 0.3
    axes = rng.normal(size=(n, 3))
    types = ["revolute"] * n
    types[2] = "prismatic"
    lower = np.full(n, -np.pi)
    upper = np.full(n, np.pi)
    lower[2], upper[2] = -0.1, 0.2
    return Arm.from_chain(origins=np.array(origins), axes=axes, joint_types=types,
                          offsets=rng.uniform(-0.5, 0.5, n), lower=lower, upper=upper,
                          tool=random_rigid(rng), name=name)


def test_chain_arms_through_the_kernel_match_numpy():
    rng = np.random.default_rng(90)
    left, right = random_chain_arm(rng, 6, "left"), random_chain_arm(rng, 8, "right")
    system = DualArmSystem(left=left, right=right, base_left=random_rigid(rng),
                           base_right=random_rigid(rng), radius=0.05, pairs="all")
    N = 3000
    QL = rng.uniform(left.lower, left.upper, (N, 6))
    QR = rng.uniform(right.lower, right.upper, (N, 8))
    d, dc, _, L, R = numpy_reference(system, QL, QR)
    kl, kr = system.key_points(QL, QR)
    np.testing.assert_allclose(kl, L, atol=1e-12, rtol=0)
    np.testing.assert_allclose(kr, R, atol=1e-12, rtol=0)
    res = system.min_distance(QL, QR)
    np.testing.assert_allclose(res.distance, d, atol=1e-12, rtol=0)
    np.testing.assert_allclose(res.clearance, dc, atol=1e-12, rtol=0)
    one = system.min_distance(QL[7], QR[7])
    assert float(one.distance) == res.distance[7]
    np.testing.assert_array_equal(res.pair[7], one.pair)
    with pytest.raises(ValueError, match=r"Expected `q_right` to have shape \(\.\.\., 8\)"):
        system.min_distance(QL[0], QR[0, :7])
    q = QL[0].copy()
    q[2] = 0.5
    with pytest.raises(ValueError, match=r"left arm joint 3 is outside its limits "
                                         r"\[-0\.1, 0\.2\] m"):
        system.min_distance(q, QR[0])


def test_urdf_iiwa14_and_its_dh_table_give_the_same_distance():
    pybullet_data = pytest.importorskip("pybullet_data")
    pytest.importorskip("yourdfpy")
    import os

    from dualarm.model.paper import IIWA7_ALPHA_DEG, paper_base_transforms
    from dualarm.model.transforms import trans

    path = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
    # the URDF's tip link lbr_iiwa_link_7 sits 0.081 m past the wrist; DH d7 = 0.126 m is the
    # flange, so the URDF arm gets a 0.045 m tool to end at the same E
    urdf = [Arm.from_urdf(path, "lbr_iiwa_link_0", "lbr_iiwa_link_7", tool=trans(0, 0, 0.045),
                          name=nm) for nm in ("left", "right")]
    dh = [Arm.from_dh(d=[0.36, 0, 0.42, 0, 0.4, 0, 0.126], a=np.zeros(7),
                      alpha=np.radians(IIWA7_ALPHA_DEG), lower=urdf[0].lower,
                      upper=urdf[0].upper, name=nm) for nm in ("left", "right")]
    T_l, T_r = paper_base_transforms()
    kw = dict(base_left=T_l, base_right=T_r, radius=0.07, threshold=0.2, pairs="all")
    su = DualArmSystem(left=urdf[0], right=urdf[1], **kw)
    sd = DualArmSystem(left=dh[0], right=dh[1], **kw)
    rng = np.random.default_rng(91)
    lo, up = urdf[0].lower, urdf[0].upper
    QL, QR = rng.uniform(lo, up, (2000, 7)), rng.uniform(lo, up, (2000, 7))
    ru, rd = su.min_distance(QL, QR), sd.min_distance(QL, QR)
    # the file's 1.57079632679 rad (not pi/2) moves key points by ~1e-11 m
    np.testing.assert_allclose(ru.distance, rd.distance, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ru.clearance, rd.clearance, atol=1e-9, rtol=0)
    assert su.left.links and not sd.left.links


def test_paper_kernel_equals_numpy_sin_cos_reference():
    """10^5 random configurations: the compiled kernel (whatever sin/cos it uses) against
    the NumPy FK (np.sin/np.cos) and the NumPy segment distance: |delta d| <= 1e-12 m."""
    rng = np.random.default_rng(92)
    N = 100_000
    QL, QR = random_q(rng, PAPER, N), random_q(rng, PAPER, N)
    d, dc, _, _, _ = numpy_reference(ALL, QL, QR)
    res = ALL.min_distance(QL, QR)
    assert np.abs(res.distance - d).max() <= 1e-12
    assert np.abs(res.clearance - dc).max() <= 1e-12
    d, dc, _, _, _ = numpy_reference(PAPER, QL, QR)
    res = PAPER.min_distance(QL, QR)
    # (the pair may differ where two pairs tie, e.g. at a shared key point: dc is equal)
    assert np.abs(res.distance - d).max() <= 1e-12
    assert np.abs(res.clearance - dc).max() <= 1e-12


def test_vectorised_sincos_error_bound():
    """dualarm.distance._kernels.sincos (fdlibm reduction + polynomials, vectorised): absolute error
    <= 4.5e-16 against np.sin / np.cos for |x| <= SINCOS_MAX, libm beyond, NaN for inf/NaN;
    a short call (the 7 joints of one configuration) gives the same bits as a long one."""
    from dualarm.distance import _kernels as K

    rng = np.random.default_rng(93)
    x = np.concatenate([
        rng.uniform(-20, 20, 400_000), rng.uniform(-K.SINCOS_MAX, K.SINCOS_MAX, 100_000),
        np.arange(-400, 401) * (np.pi / 4), np.nextafter(np.arange(-40, 41) * (np.pi / 2), 0),
        [0.0, -0.0, 1e-300, -5e-324, K.SINCOS_MAX, 2e5, -1e9, 1e300]])
    s, c = np.empty_like(x), np.empty_like(x)
    K.sincos(x, s, c, x.shape[0])
    assert np.abs(s - np.sin(x)).max() <= 4.5e-16
    assert np.abs(c - np.cos(x)).max() <= 4.5e-16
    for k in range(0, x.shape[0] - 7, 997):
        s7, c7 = np.empty(7), np.empty(7)
        K.sincos(x[k:k + 7], s7, c7, 7)
        assert np.array_equal(s7, s[k:k + 7]) and np.array_equal(c7, c[k:k + 7])
    bad = np.array([np.inf, -np.inf, np.nan])
    sb, cb = np.empty(3), np.empty(3)
    K.sincos(bad, sb, cb, 3)
    assert np.isnan(sb).all() and np.isnan(cb).all()


def test_parallel_segments_in_a_batch():
    """Exactly parallel key segments (both arms upright side by side at q = 0) take the
    kernel's fallback to the scalar parallel branch: batch = single = brute force."""
    T_r = np.eye(4)
    T_r[0, 3] = 0.5
    system = PAPER.replace(base_left=np.eye(4), base_right=T_r, pairs="all")
    rng = np.random.default_rng(94)
    QL = random_q(rng, PAPER, 100)
    QR = random_q(rng, PAPER, 100)
    QL[::3] = 0.0
    QR[::3] = 0.0
    QR[1::3] = QL[1::3]  # the same pose, offset: every segment parallel to its twin
    res = system.min_distance(QL, QR)
    for k in range(100):
        one = system.min_distance(QL[k], QR[k])
        assert float(one.distance) == res.distance[k]
        np.testing.assert_array_equal(one.left_point, res.left_point[k])
        best, _ = brute_force(system, QL[k], QR[k])
        assert res.distance[k] == pytest.approx(best[1], abs=1e-12)
    assert res.distance[0] == pytest.approx(0.5, abs=1e-12)


def test_joint_values_must_be_real_numbers():
    import warnings

    system = DualArmSystem.paper()
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # no ComplexWarning: refused before NumPy casts
        for bad, got in ((np.zeros(7) + 1j, "complex128 values"), (["0"] * 7, "str"),
                         ([True] * 7, "bool values"),
                         (np.array([0.0] * 6 + [None], dtype=object), "not all numbers")):
            with pytest.raises(ValueError,
                               match=rf"`q_left` to be numeric \(real numbers.*got .*{got}"):
                system.min_distance(bad, np.zeros(7))
    one = system.min_distance(np.zeros(7), np.zeros(7)).clearance
    assert system.min_distance([0] * 7, np.zeros(7, dtype=np.float32)).clearance == one
    assert system.min_distance(np.zeros(7, dtype=object), np.zeros(7)).clearance == one


def test_a_recorded_or_fitted_system_carries_only_the_waivers_its_values_need(tmp_path):
    """A log's system is read back with exactly the waivers it needs (none for a plausible
    one: a later replace() with df = 200 m is refused as for any system); a waived one keeps
    its waiver; a per-link system's key-segment radii (for views) are not checked."""
    import dataclasses

    from dualarm.geometry.presets import preset
    from dualarm.logs import log_system, parse_log_system
    from dualarm.monitor import CollisionMonitor

    plain = parse_log_system(log_system(PAPER.replace(threshold=0.5)).text(), where="x").system
    assert plain.allow_out_of_range == frozenset()
    with pytest.raises(ValueError, match=r"df = 200 m is above the plausible 1 m"):
        plain.replace(threshold=200.0)
    small = PAPER.replace(radius=0.007, allow_out_of_range=["radius"])
    back = parse_log_system(log_system(small).text(), where="x").system
    assert back.allow_out_of_range == {"radius"}
    with pytest.raises(ValueError, match=r"df = 200 m"):
        back.replace(threshold=200.0)
    CollisionMonitor(back)   # waived, as built
    links = preset("iiwa7-links").system
    assert links.replace(radius=0.6).radius == 0.6        # views only: not a dc radius
    thin = [dataclasses.replace(c, radius=c.radius / 10) for c in links.links[0]]
    with pytest.raises(ValueError, match=r"has a radius of 0\.00\d+ m, below 0\.02 m"):
        CollisionMonitor(links.replace(links=(tuple(thin), links.links[1]),
                                       allow_out_of_range=["links"]).replace(
                                           allow_out_of_range=()))
    assert links.with_waivers_needed(("radius", "links")) is links


def test_a_fit_carries_the_waivers_of_its_proven_values():
    """fit_system on the Panda proves a CD radius of 0 (no link on CD): the fitted system
    waives "radius" and a monitor takes it."""
    pybullet_data = pytest.importorskip("pybullet_data")
    from pathlib import Path

    from dualarm.geometry.fit import fit_system
    from dualarm.monitor import CollisionMonitor

    d = Path(pybullet_data.getDataPath()) / "franka_panda"
    arm = Arm.from_urdf(d / "panda.urdf", "panda_link0", "panda_link8", package_dirs=(d,))
    fit = fit_system(arm)
    assert float(np.min(fit.system.radii)) < 0.02
    assert fit.system.allow_out_of_range == {"radius"}
    CollisionMonitor(fit.system)
    # only what the fit computes is waived: a template's df of 0 stays refused
    bare = fit_system(arm, template=DualArmSystem.paper(threshold=0.0)).system
    assert bare.allow_out_of_range == {"radius"}
    with pytest.raises(ValueError, match=r"df = 0 m is below 0\.02 m"):
        CollisionMonitor(bare)
