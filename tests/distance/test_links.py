"""The per-link model in the kernel (DualArmSystem(links=...)): one box per chain frame as
the link, its capsule and its polytope (tests.support.box_links). dc never exceeds the
exact distance between the boxes (coal), is exact to them below the refinement limit
df + refine_band, batch and single give the same bits, and the result names the links."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm.distance.segment import segment_distance_reference
from dualarm.distance.system import DualArmSystem
from tests.support import box_links, coal_convex

coal = pytest.importorskip("coal")

#: GJK's tolerance plus the polytopes' slack: how far below the exact distance dc may be
#: when the pair is refined (m).
REFINED_TOL = 4e-6


def linked(hulls: str = "all", band: float = math.inf, seed: int = 0) -> DualArmSystem:
    paper = DualArmSystem.paper()
    return paper.replace(links=(box_links(paper.left, hulls=hulls, seed=seed),
                                box_links(paper.right, hulls=hulls, seed=seed + 1)),
                         refine_band=band)


def truth(system: DualArmSystem, ql: np.ndarray, qr: np.ndarray) -> np.ndarray:
    """min over the checked link pairs of the exact distance between the posed boxes."""
    ll, rl = system.links
    full = linked("all")  # the boxes, whatever the system under test uses
    boxes = ({c.link: c.hull for c in full.links[0]}, {c.link: c.hull for c in full.links[1]})
    Fl = system.base_left @ system.left.frames(ql, check_limits=False)
    Fr = system.base_right @ system.right.frames(qr, check_limits=False)
    objs = [{c.link: coal.CollisionObject(coal_convex(boxes[0][c.link]), coal.Transform3s())
             for c in ll},
            {c.link: coal.CollisionObject(coal_convex(boxes[1][c.link]), coal.Transform3s())
             for c in rl}]
    out = np.full(len(ql), np.inf)
    for k in range(len(ql)):
        for i, j in system.element_pairs:
            a, b = ll[i], rl[j]
            oa, ob = objs[0][a.link], objs[1][b.link]
            Ta, Tb = Fl[k, a.frame], Fr[k, b.frame]
            oa.setTransform(coal.Transform3s(Ta[:3, :3].copy(), Ta[:3, 3].copy()))
            ob.setTransform(coal.Transform3s(Tb[:3, :3].copy(), Tb[:3, 3].copy()))
            d = coal.distance(oa, ob, coal.DistanceRequest(), coal.DistanceResult())
            out[k] = min(out[k], max(d, 0.0))
    return out


def _q(system, n, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(system.left.lower, system.left.upper, (n, 7)),
            rng.uniform(system.right.lower, system.right.upper, (n, 7)))


@pytest.mark.parametrize(("hulls", "band"), [("all", math.inf), ("all", 0.0),
                                             ("all", 0.05), ("fixed", math.inf),
                                             ("none", math.inf)])
def test_batch_and_single_give_the_same_bits(hulls, band):
    system = linked(hulls, band)
    ql, qr = _q(system, 400, 1)
    batch = system.min_distance(ql, qr)
    for k in range(len(ql)):
        one = system.min_distance(ql[k], qr[k])
        assert np.float64(one.clearance).tobytes() == batch.clearance[k].tobytes(), k
        assert np.float64(one.distance).tobytes() == batch.distance[k].tobytes(), k
        assert tuple(one.elements) == tuple(batch.elements[k])
        assert tuple(one.pair) == tuple(batch.pair[k])
        assert one.left_point.tobytes() == batch.left_point[k].tobytes()
    # the parallel path (large batches) too
    big_l = np.repeat(ql, 12, axis=0)
    big_r = np.repeat(qr, 12, axis=0)
    par = system.min_distance(big_l, big_r)
    assert par.clearance.tobytes() == np.repeat(batch.clearance, 12).tobytes()


@pytest.mark.parametrize(("hulls", "band"), [("all", math.inf), ("all", 0.0),
                                             ("all", 0.05), ("fixed", math.inf),
                                             ("none", math.inf)])
def test_dc_never_exceeds_the_distance_and_is_exact_below_the_limit(hulls, band):
    system = linked(hulls, band)
    ql, qr = _q(system, 250, 2)
    dc = system.min_distance(ql, qr).clearance
    true = truth(system, ql, qr)
    assert np.all(dc <= true + 1e-9), float((dc - true).max())
    if hulls == "all":  # every pair has its polytopes: exact up to df + band
        limit = system.threshold + band
        assert np.all(dc >= np.minimum(true, limit) - REFINED_TOL)
    # the capsule bound alone (hulls none) is never above the refined one
    caps = linked("none").min_distance(ql, qr).clearance
    assert np.all(caps <= dc + 1e-12)


def test_capsule_values_are_the_reference_segment_distances():
    system = linked("none")
    ql, qr = _q(system, 200, 3)
    res = system.min_distance(ql, qr)
    ll, rl = system.links
    Fl = system.base_left @ system.left.frames(ql)
    Fr = system.base_right @ system.right.frames(qr)
    best = np.full(len(ql), np.inf)
    for i, j in system.element_pairs:
        a, b = ll[i], rl[j]
        ends = [F[:, c.frame, :3, :3] @ p + F[:, c.frame, :3, 3]
                for F, c in ((Fl, a), (Fr, b)) for p in (c.start, c.end)]
        d = segment_distance_reference(*ends)[0]
        best = np.minimum(best, d - a.radius - b.radius)
    np.testing.assert_allclose(res.clearance, best, rtol=0, atol=1e-12)


def test_the_result_names_the_links_and_their_key_segments():
    system = linked("all", 0.05)
    assert system.model == "per-link"
    assert system.element_names[0] == tuple(f"box_{f}" for f in range(8))
    # every pair but the two bases (both frame 0): 8 x 8 - 1
    assert len(system.element_pairs) == 63 and (0, 0) not in system.element_pairs
    ql, qr = _q(system, 50, 4)
    res = system.min_distance(ql, qr)
    assert res.elements.shape == (50, 2) and res.pair.shape == (50, 2)
    segs = [c.segment for c in system.links[0]]
    assert all(res.pair[k, 0] == segs[res.elements[k, 0]] for k in range(50))
    one = system.min_distance(ql[0], qr[0])
    i, j = (int(v) for v in one.elements)
    assert one.element_names == f"box_{i} – box_{j}'"
    assert "–" in one.pair_names  # the key segments' name, e.g. "BC – C'D'"
    assert isinstance(res.element_names[0], str)
    # the witness points are |left - right| = d apart
    np.testing.assert_allclose(np.linalg.norm(res.left_point - res.right_point, axis=-1),
                               res.distance, atol=2e-6)


def test_key_segment_results_keep_their_meaning():
    paper = DualArmSystem.paper()
    res = paper.min_distance(np.zeros(7), np.zeros(7))
    assert paper.model == "key-segments" and paper.links is None
    assert tuple(res.elements) == tuple(res.pair)
    assert res.element_names == res.pair_names


def test_bad_links_are_one_line_errors():
    paper = DualArmSystem.paper()
    good = box_links(paper.left)
    with pytest.raises(ValueError, match="`links` is empty"):
        paper.replace(links=((), good))
    with pytest.raises(ValueError, match=r"is in frame 9; the arm has frames 0\.\.8"):
        from dataclasses import replace

        paper.replace(links=((replace(good[0], frame=9),), good))
    with pytest.raises(ValueError, match="given twice"):
        paper.replace(links=((good[1], good[1]), good))
    with pytest.raises(ValueError, match="no pair of links is left to check"):
        paper.replace(links=((good[0],), (good[0],)))
    with pytest.raises(ValueError, match="refine_band"):
        paper.replace(links=(good, good), refine_band=-0.1)
    with pytest.raises(ValueError, match="Expected `links`"):
        paper.replace(links=(good,))


def test_the_model_round_trips_through_a_config_file(tmp_path):
    from dualarm.config import Config, config_to_toml, load_config

    system = linked("fixed", 0.05)
    path = tmp_path / "links.toml"
    path.write_text(config_to_toml(Config(system=system)), encoding="utf-8")
    back = load_config(path).system
    assert back.model == "per-link" and back.refine_band == 0.05
    assert back.element_names == system.element_names
    ql, qr = _q(system, 100, 5)
    np.testing.assert_allclose(back.min_distance(ql, qr).clearance,
                               system.min_distance(ql, qr).clearance, rtol=0, atol=2e-6)
    # a key-segment file stays one
    path.write_text(config_to_toml(Config(system=DualArmSystem.paper())), encoding="utf-8")
    assert load_config(path).system.model == "key-segments"


@pytest.mark.parametrize(("text", "match"), [
    ('model = "per-link"\n', r"needs \[\[links.left\]\] and \[\[links.right\]\]"),
    ('model = "blobs"\n', "model"),
    ('[[links.left]]\nlink = "a"\n', 'need model = "per-link"'),
    ('model = "per-link"\n[[links.left]]\nlink = "a"\nframe = 0\n'
     '[[links.right]]\nlink = "a"\nframe = 0\n', r"\[\[links.left\]\] #1: missing `start`"),
    ('model = "per-link"\n[[links.left]]\nlink = "a"\nframe = 0\nstart = [0, 0]\n'
     'end = [0, 0, 1]\nradius = 0.1\n[[links.right]]\nlink = "a"\nframe = 0\n'
     'start = [0, 0, 0]\nend = [0, 0, 1]\nradius = 0.1\n', r"`start` must have shape \(3,\)"),
    ('model = "per-link"\n[[links.left]]\nlink = "a"\nframe = 1\nstart = [0, 0, 0]\n'
     'end = [0, 0, 1]\nradius = -0.1\n[[links.right]]\nlink = "a"\nframe = 1\n'
     'start = [0, 0, 0]\nend = [0, 0, 1]\nradius = 0.1\n', "`radius` must be a finite"),
    ('model = "per-link"\nrefine_band = -1\n', "refine_band"),
])
def test_bad_link_tables_name_the_file_and_key(tmp_path, text, match):
    from dualarm.config import load_config

    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=match):
        load_config(path)
