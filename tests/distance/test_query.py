"""DualArmSystem.distance_query: the preallocated single-configuration path gives the bits of
min_distance, raises on NaN/inf and out-of-limit joints whatever skip_checks says, and
writes into the same record and buffer every call."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm.distance.system import DistanceSample, DualArmSystem
from tests.support import box_links

PAPER = DualArmSystem.paper()
ALL = DualArmSystem.paper(pairs="all",
                          radius=[[0.13, 0.115, 0.115, 0.099], [0.12, 0.11, 0.1, 0.09]])
LINKED = PAPER.replace(links=(box_links(PAPER.left, hulls="all"),
                              box_links(PAPER.right, hulls="all", seed=1)), refine_band=0.05)
SYSTEMS = {"paper": PAPER, "all": ALL, "per-link": LINKED}


def _same(sample: DistanceSample, res) -> bool:
    return (np.float64(sample.distance).tobytes() == np.float64(res.distance).tobytes()
            and np.float64(sample.clearance).tobytes() == np.float64(res.clearance).tobytes()
            and sample.pair.tolist() == np.asarray(res.pair).tolist()
            and sample.elements.tolist() == np.asarray(res.elements).tolist()
            and sample.left_point.tobytes() == np.asarray(res.left_point).tobytes()
            and sample.right_point.tobytes() == np.asarray(res.right_point).tobytes())


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(sorted(SYSTEMS)), st.booleans(),
       st.booleans())
def test_same_bits_as_min_distance(seed, name, skip, check):
    system = SYSTEMS[name]
    rng = np.random.default_rng(seed)
    query = system.distance_query(check_limits=check, skip_checks=skip)
    widen = 0.0 if check else 0.5  # out-of-limit joints only where they are allowed
    for _ in range(20):
        ql = rng.uniform(system.left.lower - widen, system.left.upper + widen)
        qr = rng.uniform(system.right.lower - widen, system.right.upper + widen)
        if rng.random() < 0.3:  # a strided view, as the monitor passes
            ql = np.repeat(ql, 2)[::2]
        res = system.min_distance(ql, qr, check_limits=check)
        sample = query.run(ql, qr) if rng.random() < 0.5 else query(ql, qr)
        assert _same(sample, res), (seed, ql, qr)
        assert sample.below_threshold == bool(res.below_threshold)


@pytest.mark.parametrize("skip", [False, True], ids=["checked", "skip_checks"])
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_bad_configurations_raise_and_leave_no_stale_value(name, skip):
    system = SYSTEMS[name]
    query = system.distance_query(skip_checks=skip)
    ok = np.zeros(7)
    query(ok, ok)
    for bad in (np.nan, np.inf, -np.inf):
        q = ok.copy()
        q[3] = bad
        with pytest.raises(ValueError, match="`q_left` contains NaN or inf"):
            query(q, ok)
        assert np.isnan(query.result.clearance)  # never the last configuration's value
        with pytest.raises(ValueError, match="`q_right` contains NaN or inf"):
            query(ok, q)
    far = ok.copy()
    far[1] = system.left.upper[1] + 0.1
    with pytest.raises(ValueError, match="left arm joint 2 is outside its limits"):
        query(far, ok)
    assert np.isnan(query.result.distance)
    with pytest.raises(ValueError, match="right arm joint 2 is outside its limits"):
        query(ok, far)
    # after any rejection the whole record is unknown, the same on both paths
    for args in ((far, ok), (np.full(7, np.nan), ok)) + (() if skip else ((np.zeros(6), ok),)):
        query(ok, ok)
        with pytest.raises(ValueError):
            query(*args)
        r = query.result
        assert np.isnan(r.distance) and np.isnan(r.clearance)
        assert np.isnan(r.left_point).all() and np.isnan(r.right_point).all()
        assert list(r.pair) == [-1, -1] and list(r.elements) == [-1, -1]
        # an unknown dc is never read as clear of df
        assert r.below_threshold is True
    loose = system.distance_query(check_limits=False, skip_checks=skip)
    assert _same(loose(far, ok), system.min_distance(far, ok, check_limits=False))


def test_argument_checks():
    query = PAPER.distance_query()
    ref = PAPER.min_distance(np.zeros(7), np.zeros(7))
    assert _same(query([0.0] * 7, np.zeros(7, dtype=np.float32)), ref)  # converted
    with pytest.raises(ValueError, match=r"`q_left` to have shape \(7,\), got \(1, 7\)"):
        query(np.zeros((1, 7)), np.zeros(7))
    with pytest.raises(ValueError, match=r"`q_right` to have shape \(7,\), got \(6,\)"):
        query(np.zeros(7), np.zeros(6))
    with pytest.raises(ValueError, match="`q_left` to be numeric"):
        query("abc", np.zeros(7))
    fast = PAPER.distance_query(skip_checks=True)
    assert fast.skip_checks and not query.skip_checks
    for attr in ("result", "skip_checks"):   # made with the query, not changed after
        with pytest.raises(AttributeError):
            setattr(fast, attr, None)
    for bad in ([0.0] * 7, np.zeros(7, dtype=np.float32), np.zeros((1, 7)), 1.0):
        with pytest.raises(TypeError, match="1-d float64 NumPy arrays"):
            fast(bad, np.zeros(7))
    with pytest.raises(ValueError, match="wrong size"):  # the kernel's own length check
        fast(np.zeros(6), np.zeros(7))


def test_outputs_are_preallocated():
    query = LINKED.distance_query(skip_checks=True)
    rng = np.random.default_rng(3)
    first = query(np.zeros(7), np.zeros(7))
    left, right, buf = first.left_point, first.right_point, query._buf
    for _ in range(50):
        q = rng.uniform(LINKED.left.lower, LINKED.left.upper, (2, 7))
        r = query.run(q[0], q[1])
        assert r is first is query.result
        assert r.left_point is left and r.right_point is right and query._buf is buf
        assert np.shares_memory(r.left_point, buf) and np.shares_memory(r.right_point, buf)
    assert "DistanceSample(distance=" in repr(first)
