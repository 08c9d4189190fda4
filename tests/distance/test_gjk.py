"""GJK (dualarm.distance._gjk): its lower bound never exceeds the exact distance between two
convex polytopes (coal), its upper bound is the distance of its own witness points, and
intersections give 0."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm.distance._gjk import gjk
from tests.support import coal_convex

coal = pytest.importorskip("coal")


def _pose(rng, spread: float) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return np.hstack([q, rng.normal(size=(3, 1)) * spread])


def _coal_distance(A, TA, B, TB) -> float:
    oa = coal.CollisionObject(coal_convex(A), coal.Transform3s(TA[:, :3], TA[:, 3]))
    ob = coal.CollisionObject(coal_convex(B), coal.Transform3s(TB[:, :3], TB[:, 3]))
    return coal.distance(oa, ob, coal.DistanceRequest(), coal.DistanceResult())


def _run(A, TA, B, TB, tol=1e-9, d=(1.0, 0.0, 0.0)):
    out = np.empty(8)
    it = gjk(np.ascontiguousarray(A.ravel()), 0, len(A), np.ascontiguousarray(TA.ravel()), 0,
             np.ascontiguousarray(B.ravel()), 0, len(B), np.ascontiguousarray(TB.ravel()), 0,
             *d, tol, 100, np.inf, np.empty((4, 10)), out)
    return out, it


def test_lower_bound_never_above_coal_and_witnesses_realise_the_upper_bound():
    rng = np.random.default_rng(5)
    gaps = []
    for _ in range(300):
        A = rng.normal(size=(int(rng.integers(4, 60)), 3)) * rng.uniform(0.02, 0.2, 3)
        B = rng.normal(size=(int(rng.integers(4, 60)), 3)) * rng.uniform(0.02, 0.2, 3)
        TA, TB = _pose(rng, 0.3), _pose(rng, 0.3)
        out, _ = _run(A, TA, B, TB, d=tuple(rng.normal(size=3)))
        exact = _coal_distance(A, TA, B, TB)
        lb, ub = out[0], out[1]
        assert lb <= max(exact, 0.0) + 1e-12, (lb, exact)
        assert ub >= lb - 1e-12
        if exact > 1e-9:
            gaps.append(exact - lb)
            assert ub == pytest.approx(np.linalg.norm(out[2:5] - out[5:8]), abs=1e-12)
        else:
            assert lb == 0.0
    assert len(gaps) > 100 and max(gaps) < 1e-8  # converged to the tolerance


def test_segment_against_a_box_is_exact():
    box = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.1, 0.1) for z in (-0.1, 0.1)])
    seg = np.array([[0.3, -1.0, 0.0], [0.3, 1.0, 0.0]])
    eye = np.hstack([np.eye(3), np.zeros((3, 1))])
    out, _ = _run(box, eye, seg, eye)
    assert out[0] == pytest.approx(0.2, abs=1e-12)
    assert out[2] == pytest.approx(0.1) and out[5] == pytest.approx(0.3)
    # through the box: distance 0
    out, _ = _run(box, eye, np.array([[0.0, -1.0, 0.05], [0.0, 1.0, 0.05]]), eye)
    assert out[0] == 0.0 and out[1] == 0.0


def test_any_first_direction_gives_a_sound_bound():
    rng = np.random.default_rng(9)
    A = rng.normal(size=(30, 3)) * 0.1
    B = rng.normal(size=(30, 3)) * 0.1
    TA, TB = _pose(rng, 0.0), _pose(rng, 0.0)
    TB[:, 3] = (0.5, 0.0, 0.0)
    exact = _coal_distance(A, TA, B, TB)
    for d in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1e-300, 0.0)):
        out, _ = _run(A, TA, B, TB, d=d)
        assert out[0] <= exact + 1e-12
        assert out[0] == pytest.approx(exact, abs=1e-8)
