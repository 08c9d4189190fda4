"""The handle link of the per-link model (``iiwa7-links``: the fit of the meshes ends at the
flange face; the handle, a capsule with no mesh, reaches E): it holds what the default
system's DE capsule holds beyond the flange, it is in every pair with the other arm and in
none of the skipped shoulder pairs, and where the handles meet head-on (motion III of the
campaign) the per-link dc is below df on the handle pair."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm.geometry.fit import point_segment_distance
from dualarm.geometry.links import HANDLE_LINK, handle_link, shoulder_pairs
from dualarm.geometry.presets import (
    IIWA7_COVERED_RADII,
    IIWA7_FLANGE_FACE,
    IIWA7_HANDLE_RADIUS,
    IIWA7_LINKS_SKIP_PAIRS,
    iiwa7_handle,
    preset,
    preset_links,
)
from dualarm.model.paper import PAPER_TOOL_LENGTH, iiwa7

LINKS = preset("iiwa7-links").system
COVERED = preset("iiwa7-covered").system
FITTED = preset_links("iiwa7-links")
#: Motion III, paper policy, 60 N, fast approach (benchmarks/handle_gap.py's run, on the
#: per-link model without the handle): the tick where the tool axes came nearest (0.013 m;
#: t = 1.061 s), rounded to 1e-4 rad. The two arms are mirror images.
Q_HEAD_ON = np.array([math.pi / 2, 0.6192, 0.0, -0.7504, 0.0, 1.1403, 0.0])


def _without_handle():
    return LINKS.replace(links=(FITTED, FITTED))


def test_the_preset_is_the_fit_and_the_handle_on_top():
    for caps in LINKS.links:
        assert [c.to_dict() for c in caps[:-1]] == [c.to_dict() for c in FITTED]
        assert caps[-1].link == HANDLE_LINK == "handle"
    h = LINKS.links[0][-1]
    assert h.frame == 8 == iiwa7().n_joints + 1 and h.hull is None and h.segment == 3
    assert h.radius == IIWA7_HANDLE_RADIUS == IIWA7_COVERED_RADII[3] == COVERED.radii[0, 3]
    np.testing.assert_array_equal(h.start, [0, 0, IIWA7_FLANGE_FACE - PAPER_TOOL_LENGTH])
    np.testing.assert_array_equal(h.end, [0, 0, 0])
    # link 7's mesh fit ends at the flange face: its polytope's farthest point on the axis
    assert float(np.max(FITTED[-1].hull[:, 2])) == pytest.approx(IIWA7_FLANGE_FACE, abs=1e-6)
    assert iiwa7_handle().to_dict() == h.to_dict()


def test_the_handle_takes_part_in_every_pair_with_the_other_arm_and_no_skipped_pair():
    names_l, names_r = LINKS.element_names
    pairs = {(names_l[i], names_r[j]) for i, j in LINKS.element_pairs}
    for other in names_r:
        assert ("handle", other) in pairs and (other, "handle") in pairs
    # 9 x 9 links, less the two bases and the three skipped shoulder pairs
    assert len(LINKS.element_pairs) == 81 - 1 - 3
    assert LINKS.skip_pairs == IIWA7_LINKS_SKIP_PAIRS
    assert set(shoulder_pairs(LINKS)) == set(IIWA7_LINKS_SKIP_PAIRS)
    assert all("handle" not in (p.left, p.right) for p in LINKS.skipped)


def test_the_handle_holds_the_covered_de_capsule_beyond_the_flange_face():
    """Every point of iiwa7-covered's DE capsule (D to E, radius 0.099 m) beyond the flange
    face is in the handle's capsule (frame 8: D at z = -0.2, E at 0)."""
    h = LINKS.links[0][-1]
    r = IIWA7_COVERED_RADII[3]
    d, e = np.array([0.0, 0.0, -PAPER_TOOL_LENGTH]), np.zeros(3)
    rng = np.random.default_rng(0)
    X = rng.uniform([-r, -r, -PAPER_TOOL_LENGTH - r], [r, r, r], (200_000, 3))
    X = X[point_segment_distance(X, d, e) <= r]
    beyond = X[:, 2] >= h.start[2]
    assert beyond.sum() > 10_000 and (~beyond).sum() > 10_000
    dist = point_segment_distance(X[beyond], np.asarray(h.start), np.asarray(h.end))
    assert dist.max() <= h.radius + 1e-12
    # and the whole of it on the surface: the capsule's boundary beyond the flange face
    u = rng.normal(size=(20_000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    z = rng.uniform(h.start[2], 0.0, 20_000)
    rim = np.c_[r * u[:, :2] / np.linalg.norm(u[:, :2], axis=1)[:, None], z]
    cap = r * u[u[:, 2] > 0]
    for S in (rim, cap):
        assert point_segment_distance(S, np.asarray(h.start), np.asarray(h.end)).max() <= \
            h.radius + 1e-12


def test_per_link_dc_never_exceeds_the_covered_distance_of_the_handle_regions():
    """On random configurations the per-link dc is at most the clearance of the two DE
    capsules' parts beyond the flange faces (the covered model's handle regions)."""
    rng = np.random.default_rng(4)
    ql = rng.uniform(LINKS.left.lower, LINKS.left.upper, (2000, 7))
    qr = rng.uniform(LINKS.right.lower, LINKS.right.upper, (2000, 7))
    dc = np.asarray(LINKS.min_distance(ql, qr).clearance)
    h = LINKS.links[0][-1]
    ends = []
    for arm, base, q in ((LINKS.left, LINKS.base_left, ql), (LINKS.right, LINKS.base_right,
                                                             qr)):
        F = base @ arm.frames(q)[:, 8]
        ends.append([(F @ np.r_[p, 1.0])[:, :3] for p in (h.start, h.end)])
    from dualarm.distance.segment import segment_distance

    gap = np.array([segment_distance(ends[0][0][k], ends[0][1][k], ends[1][0][k],
                                     ends[1][1][k])[0] for k in range(len(ql))])
    clearance = gap - 2 * IIWA7_COVERED_RADII[3]
    assert np.all(dc <= clearance + 1e-12)
    assert (dc < clearance - 1e-3).any()  # other links are nearer in some of them


def test_handles_meeting_head_on_are_below_df_on_the_handle_pair():
    ql, qr = Q_HEAD_ON, -Q_HEAD_ON
    r = LINKS.min_distance(ql, qr)
    assert r.clearance < -0.15 < 0.2 == LINKS.threshold
    el = tuple(int(v) for v in r.elements)
    assert (LINKS.element_names[0][el[0]], LINKS.element_names[1][el[1]]) == ("handle",
                                                                              "handle")
    assert tuple(int(v) for v in r.pair) == (3, 3)
    from dualarm.logs import link_pair_code

    assert link_pair_code(LINKS.element_names, *el) == "handle-handle'"
    # the fit of the meshes alone sees link 7 - link 7' there, 0.149 m apart
    r0 = _without_handle().min_distance(ql, qr)
    assert 0.14 < r0.clearance < 0.16
    assert link_pair_code(LINKS.element_names, *map(int, r0.elements)) == \
        "lbr_link_7-lbr_link_7'"
    # the covered model's DE - D'E' sees the handles as well
    rc = COVERED.min_distance(ql, qr)
    assert rc.clearance < 0 and tuple(int(v) for v in rc.pair) == (3, 3)
    # the batch and the single-configuration path agree, bit for bit
    b = LINKS.min_distance(ql[None], qr[None])
    assert float(b.clearance[0]) == float(r.clearance)


def test_a_system_without_the_handle_gives_the_same_bits_as_before():
    """The handle changes dc only where it is the closest pair: elsewhere the preset with
    the handle gives the same bits as the fit alone."""
    rng = np.random.default_rng(5)
    ql = rng.uniform(LINKS.left.lower, LINKS.left.upper, (3000, 7))
    qr = rng.uniform(LINKS.right.lower, LINKS.right.upper, (3000, 7))
    a = LINKS.min_distance(ql, qr)
    b = _without_handle().min_distance(ql, qr)
    on_handle = (np.asarray(a.elements) == 8).any(axis=1)
    assert on_handle.any() and (~on_handle).any()
    np.testing.assert_array_equal(np.asarray(a.clearance)[~on_handle],
                                  np.asarray(b.clearance)[~on_handle])
    assert np.all(np.asarray(a.clearance) <= np.asarray(b.clearance))


def test_handle_link_bad_values():
    arm = iiwa7()
    for kw, match in (({"length": 0.0, "radius": 0.1}, "length must be a finite number > 0"),
                      ({"length": 0.07, "radius": math.inf}, "radius must be a finite"),
                      ({"length": 0.07, "radius": 0.1, "offset": math.nan},
                       "offset must be a finite number")):
        with pytest.raises(ValueError, match=match):
            handle_link(arm, **kw)
