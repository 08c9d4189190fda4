"""Segment-segment distance: compiled kernel vs NumPy reference vs exact rationals vs sampling.

References used here:
- ``exact_sq``: the exact minimum of the squared distance over the unit square, in rational
  arithmetic (fractions.Fraction) on the float inputs: the interior critical point (when it
  exists and lies in the square) and the four clamped edge minimisers. No tolerance at all.
- ``dense``: brute force, one segment sampled densely and the other handled by clamped
  projection; overestimates by at most |d1| h / 2 for a sample spacing h.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dualarm import sampled_segment_distance, segment_distance
from dualarm.distance.segment import segment_distance_reference

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# -- references ------------------------------------------------------------------------------
def exact_sq(p0, p1, q0, q1) -> Fraction:
    """Exact squared minimum distance between two segments (rational arithmetic)."""
    P0, P1, Q0, Q1 = ([Fraction(float(v)) for v in x] for x in (p0, p1, q0, q1))
    d1 = [b - a for a, b in zip(P0, P1, strict=True)]
    d2 = [b - a for a, b in zip(Q0, Q1, strict=True)]
    r = [a - b for a, b in zip(P0, Q0, strict=True)]

    def dot(u, v):
        return sum(x * y for x, y in zip(u, v, strict=True))

    a, e, b, c, f = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r)

    def sq(s, t):
        v = [r[i] + s * d1[i] - t * d2[i] for i in range(3)]
        return dot(v, v)

    def clamp(x):
        return min(max(x, Fraction(0)), Fraction(1))

    cands = []
    den = a * e - b * b
    if den != 0:
        s, t = (b * f - c * e) / den, (a * f - b * c) / den
        if 0 <= s <= 1 and 0 <= t <= 1:
            cands.append(sq(s, t))
    for s in (Fraction(0), Fraction(1)):
        cands.append(sq(s, clamp((b * s + f) / e) if e else Fraction(0)))
    for t in (Fraction(0), Fraction(1)):
        cands.append(sq(clamp((b * t - c) / a) if a else Fraction(0), t))
    return min(cands)


def exact(p0, p1, q0, q1) -> float:
    return math.sqrt(exact_sq(p0, p1, q0, q1))


def point_segment(x, q0, q1):
    """Distance from points x (k, 3) to segment q0q1 by clamped projection."""
    d = q1 - q0
    ee = float(d @ d)
    t = np.zeros(len(x)) if ee == 0 else np.clip((x - q0) @ d / ee, 0.0, 1.0)
    return np.linalg.norm(x - (q0 + t[:, None] * d), axis=1)


def dense(p0, p1, q0, q1, k=20001):
    """Brute force: min over k samples of each segment against the other segment."""
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))
    u = np.linspace(0.0, 1.0, k)[:, None]
    a = point_segment(p0 + u * (p1 - p0), q0, q1).min()
    b = point_segment(q0 + u * (q1 - q0), p0, p1).min()
    return min(a, b)


def witness_dist(p0, p1, q0, q1, s, t):
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))
    return np.linalg.norm(p0 + s * (p1 - p0) - (q0 + t * (q1 - q0)))


def random_rigid(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q, rng.uniform(-2, 2, size=3)


# -- strategies ------------------------------------------------------------------------------
coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False, width=64)
point = st.tuples(coord, coord, coord).map(np.array)


@st.composite
def segment_pairs(draw):
    """Random pairs, with a good share of degenerate geometry."""
    kind = draw(st.sampled_from(["random", "random", "parallel", "collinear", "point",
                                 "touching", "crossing", "short"]))
    p0, p1, q0, q1 = draw(point), draw(point), draw(point), draw(point)
    if kind == "parallel":
        k = draw(st.floats(-2.0, 2.0))
        q1 = q0 + k * (p1 - p0)
    elif kind == "collinear":
        a, b = draw(st.floats(-1.5, 2.5)), draw(st.floats(-1.5, 2.5))
        q0, q1 = p0 + a * (p1 - p0), p0 + b * (p1 - p0)
    elif kind == "point":
        which = draw(st.sampled_from(["p", "q", "both"]))
        if which in ("p", "both"):
            p1 = p0.copy()
        if which in ("q", "both"):
            q1 = q0.copy()
    elif kind == "touching":
        q0 = p1.copy() if draw(st.booleans()) else p0.copy()
    elif kind == "crossing":
        u, v = draw(st.floats(0, 1)), draw(st.floats(0, 1))
        x = p0 + u * (p1 - p0)
        dq = q1 - q0
        q0 = x - v * dq  # x lies on q0q1 at parameter v
        q1 = q0 + dq
    elif kind == "short":
        p1 = p0 + draw(point) * 1e-9
    return p0, p1, q0, q1


#: Nearly parallel segments that touch: the distance is 0 and the kernel gives 0 in one
#: order and 7.9e-10 m in the other; both are within its accuracy against exact arithmetic.
NEAR_PARALLEL_TOUCHING = (np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 1.192092896e-07]),
                          np.array([-1.21875, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))


# -- kernel vs references --------------------------------------------------------------------
@SETTINGS
@given(segment_pairs())
@example(NEAR_PARALLEL_TOUCHING)
def test_kernel_matches_exact_rational_and_reference(seg):
    p0, p1, q0, q1 = seg
    d, s, t = segment_distance(p0, p1, q0, q1)
    dr, _, _ = segment_distance_reference(p0, p1, q0, q1)
    ex = exact(p0, p1, q0, q1)
    scale = 1.0 + max(np.abs(np.concatenate(seg)).max(), 1.0)
    assert np.isfinite(d) and 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0
    assert abs(float(d) - ex) <= 1e-8 * scale
    assert abs(float(d) - float(dr)) <= 1e-12 * scale
    # the witness points realise the distance
    assert abs(witness_dist(p0, p1, q0, q1, s, t) - float(d)) <= 1e-12 * scale


@SETTINGS
@given(segment_pairs())
@example(NEAR_PARALLEL_TOUCHING)
def test_swap_symmetry(seg):
    """Swapping the segments swaps the witnesses; the distance agrees within the kernel's
    accuracy: each order is within 1e-8 (1 + max |x|) of the exact rational minimum
    (test_kernel_matches_exact_rational_and_reference), so the two within twice that. An
    exact symmetry would need a canonical order of the segments, which changes the bits
    of half of today's results."""
    p0, p1, q0, q1 = seg
    d, s, t = segment_distance(p0, p1, q0, q1)
    d2, s2, t2 = segment_distance(q0, q1, p0, p1)
    scale = 1.0 + max(np.abs(np.concatenate(seg)).max(), 1.0)
    ex = exact(p0, p1, q0, q1)
    assert abs(float(d2) - ex) <= 1e-8 * scale
    assert abs(float(d) - float(d2)) <= 2e-8 * scale
    d1v, d2v = p1 - p0, q1 - q0
    n1, n2 = np.linalg.norm(d1v), np.linalg.norm(d2v)
    if n1 > 1e-3 and n2 > 1e-3:
        sin = np.linalg.norm(np.cross(d1v, d2v)) / (n1 * n2)
        if sin > 1e-2:  # unique closest points, well conditioned
            assert np.allclose([s2, t2], [t, s], atol=1e-7)


@pytest.mark.parametrize("flip", [False, True])
def test_swap_symmetry_parallel_overlap_midpoint(flip):
    rng = np.random.default_rng(1)
    R, x = random_rigid(rng)
    for _ in range(50):
        a, b = np.sort(rng.uniform(-1, 1, 2))
        c, e = np.sort(rng.uniform(-1, 1, 2))
        if min(b, e) <= max(a, c):
            continue  # need an overlap
        off = np.array([0.0, rng.uniform(0, 0.5), rng.uniform(0, 0.5)])
        p0, p1 = np.array([a, 0, 0]), np.array([b, 0, 0])
        q0, q1 = np.array([c, 0, 0]) + off, np.array([e, 0, 0]) + off
        if flip:
            q0, q1 = q1, q0
        p0, p1, q0, q1 = (R @ v + x for v in (p0, p1, q0, q1))
        d, s, t = segment_distance(p0, p1, q0, q1)
        d2, s2, t2 = segment_distance(q0, q1, p0, p1)
        assert d == pytest.approx(np.linalg.norm(off), abs=1e-12)
        assert d2 == pytest.approx(float(d), abs=1e-12)
        assert float(s2) == pytest.approx(float(t), abs=1e-9)
        assert float(t2) == pytest.approx(float(s), abs=1e-9)
        # the witness on P is the midpoint of the overlap
        mid = 0.5 * (max(a, c) + min(b, e))
        assert a + float(s) * (b - a) == pytest.approx(mid, abs=1e-9)


@SETTINGS
@given(segment_pairs(), st.integers(0, 2**32 - 1))
def test_rigid_motion_invariance(seg, seed):
    R, x = random_rigid(np.random.default_rng(seed))
    p0, p1, q0, q1 = seg
    d, _, _ = segment_distance(p0, p1, q0, q1)
    dm, _, _ = segment_distance(*(R @ v + x for v in seg))
    assert abs(float(d) - float(dm)) <= 1e-9 * (1 + np.abs(np.concatenate(seg)).max())


@SETTINGS
@given(segment_pairs())
@example((np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 2.087572321298175e-09]),
          np.array([0.0, 1.0, 0.0])))  # 2e-9 rad apart, touching at one end
def test_never_above_endpoint_distances_or_sampled(seg):
    """Not above the end points' distances nor the sampled method, within the kernel's
    accuracy against exact arithmetic (1e-8 m per metre of scale: below the parallel
    threshold the overlap's midpoint is taken, up to angle * length / 2 above the minimum)."""
    p0, p1, q0, q1 = seg
    scale = 1.0 + max(np.abs(np.concatenate(seg)).max(), 1.0)
    d, _, _ = segment_distance(p0, p1, q0, q1)
    ends = min(np.linalg.norm(u - v) for u in (p0, p1) for v in (q0, q1))
    assert float(d) <= ends + 1e-8 * scale
    ds, ss, _ = sampled_segment_distance(p0, p1, q0, q1, m=7, n=5)
    assert float(d) <= float(ds) + 1e-8 * scale
    assert float(ds) <= ends + 1e-12  # the sampled method includes the end points
    assert abs(float(ss) * 7 - round(float(ss) * 7)) < 1e-12


def test_matches_dense_brute_force():
    rng = np.random.default_rng(2)
    for _ in range(40):
        p0, p1, q0, q1 = rng.uniform(-1, 1, size=(4, 3))
        d, _, _ = segment_distance(p0, p1, q0, q1)
        b = dense(p0, p1, q0, q1)
        h = 1.0 / 20000
        bound = 0.5 * h * max(np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)) + 1e-12
        assert float(d) <= b + 1e-12
        assert b - float(d) <= bound


def test_batch_equals_loop_and_shapes():
    rng = np.random.default_rng(3)
    P0, P1, Q0, Q1 = rng.normal(size=(4, 6, 5, 3))
    P1[0, 0] = P0[0, 0]                      # a point
    Q1[1, 1] = Q0[1, 1] + 2 * (P1[1, 1] - P0[1, 1])  # parallel
    for fn in (segment_distance, segment_distance_reference,
               lambda *a: sampled_segment_distance(*a, m=9, n=11)):
        d, s, t = fn(P0, P1, Q0, Q1)
        assert d.shape == s.shape == t.shape == (6, 5)
        for i in range(6):
            for j in range(5):
                di, si, ti = fn(P0[i, j], P1[i, j], Q0[i, j], Q1[i, j])
                assert di.shape == () and si.shape == () and ti.shape == ()
                assert (d[i, j], s[i, j], t[i, j]) == (di, si, ti)


def test_broadcasting():
    rng = np.random.default_rng(4)
    p0 = rng.normal(size=(4, 1, 3))
    p1 = rng.normal(size=(3,))
    q0 = rng.normal(size=(2, 3))
    q1 = rng.normal(size=(1, 3))
    d, _, _ = segment_distance(p0, p1, q0, q1)
    assert d.shape == (4, 2)
    assert d[3, 1] == segment_distance(p0[3, 0], p1, q0[1], q1[0])[0]


def test_example_from_docstring_and_0d():
    d, s, t = segment_distance([0, 0, 0], [1, 0, 0], [0.5, -1, 1], [0.5, 1, 1])
    assert isinstance(d, np.ndarray) and d.shape == ()
    assert (float(d), float(s), float(t)) == (1.0, 0.5, 0.5)


# -- degenerate cases, explicitly ------------------------------------------------------------
X = np.array([1.0, 0.0, 0.0])
ORG = np.zeros(3)

DEGENERATE = {
    # name: (p0, p1, q0, q1, distance, s or None, t or None)
    "parallel disjoint": (ORG, X, [2, 1, 0], [3, 1, 0], math.sqrt(2), 1.0, 0.0),
    "parallel disjoint reversed": (ORG, X, [3, 1, 0], [2, 1, 0], math.sqrt(2), 1.0, 1.0),
    "parallel overlapping": (ORG, X, [0.5, 1, 0], [1.5, 1, 0], 1.0, 0.75, 0.25),
    "parallel contained": (ORG, X, [0.2, 0, 3], [0.4, 0, 3], 3.0, 0.3, 0.5),
    "collinear overlapping": (ORG, X, [0.5, 0, 0], [2.5, 0, 0], 0.0, 0.75, 0.125),
    "collinear disjoint": (ORG, X, [-3, 0, 0], [-1, 0, 0], 1.0, 0.0, 1.0),
    "collinear identical": (ORG, X, ORG, X, 0.0, 0.5, 0.5),
    "collinear opposite": (ORG, X, X, ORG, 0.0, 0.5, 0.5),
    "zero-length P": ([0.5, 2, 0], [0.5, 2, 0], ORG, X, 2.0, 0.0, 0.5),
    "zero-length Q": (ORG, X, [2, 0, 1], [2, 0, 1], math.sqrt(2), 1.0, 0.0),
    "zero-length both": ([1, 2, 3], [1, 2, 3], [1, 2, 5], [1, 2, 5], 2.0, 0.0, 0.0),
    "zero-length both coincident": (X, X, X, X, 0.0, 0.0, 0.0),
    "touching at end points": (ORG, X, X, [1, 1, 1], 0.0, 1.0, 0.0),
    "touching end to interior": (ORG, X, [0.5, 0, 0], [0.5, 1, 0], 0.0, 0.5, 0.0),
    "crossing": (ORG, X, [0.25, -1, 0], [0.25, 1, 0], 0.0, 0.25, 0.5),
    "skew": (ORG, X, [0.5, -1, 1], [0.5, 1, 1], 1.0, 0.5, 0.5),
    # the FCL-port pitfall: 1 nm segments must stay segments, not points
    "short P crossing": (ORG, [1e-9, 0, 0], [0.75e-9, -1, 1e-10], [0.75e-9, 1, 1e-10],
                         1e-10, 0.75, 0.5),
    "short both skew": (ORG, [1e-9, 0, 0], [0.25e-9, -0.5e-9, 1e-9],
                        [0.25e-9, 0.5e-9, 1e-9], 1e-9, 0.25, 0.5),
    "short parallel": (ORG, [1e-9, 0, 0], [0.5e-9, 1e-9, 0], [1.5e-9, 1e-9, 0], 1e-9,
                       0.75, 0.25),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
@pytest.mark.parametrize("fn", [segment_distance, segment_distance_reference],
                         ids=["numba", "numpy"])
def test_degenerate(name, fn):
    p0, p1, q0, q1, dist, s_exp, t_exp = DEGENERATE[name]
    d, s, t = fn(p0, p1, q0, q1)
    scale = max(1e-9, dist)
    assert float(d) == pytest.approx(dist, rel=1e-9, abs=1e-12 * scale)
    assert float(s) == pytest.approx(s_exp, abs=1e-9)
    assert float(t) == pytest.approx(t_exp, abs=1e-9)
    assert float(d) == pytest.approx(exact(p0, p1, q0, q1), rel=1e-9, abs=1e-22)
    # swapped order: same distance, parameters swapped
    d2, s2, t2 = fn(q0, q1, p0, p1)
    assert float(d2) == pytest.approx(float(d), rel=1e-12, abs=1e-22)
    assert (float(s2), float(t2)) == pytest.approx((float(t), float(s)), abs=1e-9)


@pytest.mark.parametrize("angle", [1e-8, 3e-8, 1e-7, 3e-7, 1e-6, 1e-5, 1e-4])
def test_near_parallel_against_exact(angle):
    """Both sides of the parallel threshold (TOL.parallel_sin_sq): error <= 1e-8 m per metre."""
    rng = np.random.default_rng(int(angle * 1e9))
    worst = 0.0
    for k in range(60):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        w = rng.normal(size=3)
        w -= (w @ u) * u
        w /= np.linalg.norm(w)
        L = rng.uniform(0.1, 1.0)
        p0 = rng.normal(size=3) * 0.5
        p1 = p0 + L * u
        dq = math.cos(angle) * u + math.sin(angle) * w
        off = rng.normal(size=3) * (1e-3 if k % 2 else 0.0)  # every other one crosses
        q0 = p0 + rng.uniform(-0.5, 0.5) * L * u + off - 0.5 * L * rng.uniform() * dq
        q1 = q0 + rng.uniform(0.1, 1.0) * dq
        for fn in (segment_distance, segment_distance_reference):
            d, s, t = fn(p0, p1, q0, q1)
            assert np.isfinite(d)
            worst = max(worst, abs(float(d) - exact(p0, p1, q0, q1)))
            assert abs(witness_dist(p0, p1, q0, q1, s, t) - float(d)) < 1e-12
    assert worst <= 1e-8


def test_no_nan_for_extreme_finite_input():
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(2000, 4, 3)) * rng.choice([1e-150, 1e-9, 1.0, 1e6, 1e28],
                                                     size=(2000, 1, 1))
    pts[::7, 1] = pts[::7, 0]                  # zero length
    pts[1::7, 3] = pts[1::7, 2] + 3 * (pts[1::7, 1] - pts[1::7, 0])  # parallel
    pts[2::7, 2:] = pts[2::7, :2]              # identical
    for fn in (segment_distance, segment_distance_reference, sampled_segment_distance):
        d, s, t = fn(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3])
        assert np.all(np.isfinite(d)) and np.all(np.isfinite(s)) and np.all(np.isfinite(t))
        assert np.all((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))


# -- the sampled method ----------------------------------------------------------------------
def test_sampled_overestimates_and_converges():
    rng = np.random.default_rng(6)
    P0, P1, Q0, Q1 = rng.uniform(-0.5, 0.5, size=(4, 300, 3))
    d, _, _ = segment_distance(P0, P1, Q0, Q1)
    L = np.maximum(np.linalg.norm(P1 - P0, axis=-1), np.linalg.norm(Q1 - Q0, axis=-1))
    prev = np.inf
    for m in (2, 10, 100, 1000):
        ds, s, t = sampled_segment_distance(P0, P1, Q0, Q1, m=m, n=m)
        err = ds - d
        assert np.all(err >= -1e-12)
        assert np.all(err <= L / m + 1e-12)  # half a step on each segment
        assert err.max() < prev
        prev = err.max()
        assert np.allclose(np.round(s * m), s * m) and np.allclose(np.round(t * m), t * m)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3", None])
def test_sampled_bad_parts(bad):
    with pytest.raises(ValueError, match="Expected `m` to be an integer >= 1"):
        sampled_segment_distance(ORG, X, ORG, X, m=bad)
    with pytest.raises(ValueError, match="Expected `n` to be an integer >= 1"):
        sampled_segment_distance(ORG, X, ORG, X, n=bad)


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("fn", [segment_distance, segment_distance_reference,
                                sampled_segment_distance])
def test_bad_input(fn):
    with pytest.raises(ValueError, match=r"`p0` contains NaN or inf"):
        fn([np.nan, 0, 0], X, ORG, X)
    with pytest.raises(ValueError, match=r"`q1` contains NaN or inf"):
        fn(ORG, X, ORG, [0, np.inf, 0])
    with pytest.raises(ValueError, match=r"Expected `p1` to have shape \(\.\.\., 3\), got \(2,\)"):
        fn(ORG, [1, 0], ORG, X)
    with pytest.raises(ValueError, match=r"Expected `q0` to be numeric"):
        fn(ORG, X, "abc", X)
    with pytest.raises(ValueError, match=r"Expected `q0` to have coordinates below 1e\+30 m"):
        fn(ORG, X, [1e77, 0, 0], X)
    with pytest.raises(ValueError, match="to broadcast together"):
        fn(np.zeros((2, 3)), X, np.zeros((3, 3)), X)
