"""The per-link model's shapes as MuJoCo's contact geometry ("links"): what the model holds,
that each shape covers its link and stays within the region the per-link dc bounds, and that
the arms touch in the simulation only when dc <= 0 (within the shapes' overhang)."""

from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("scipy")

from dualarm.geometry.fit import point_segment_distance  # noqa: E402
from dualarm.geometry.presets import preset  # noqa: E402
from dualarm.sim.model import (  # noqa: E402
    CLIP_TOLERANCE,
    build_mjcf,
    build_model,
    default_geometry,
    link_contact_shape,
    link_shapes,
)
from dualarm.sim.motions import get_motion  # noqa: E402
from dualarm.sim.run import contact_geoms, simulate  # noqa: E402


def _links():
    return preset("iiwa7-links").system


def test_default_geometry_by_system():
    assert default_geometry(_links()) == "links"
    assert default_geometry(preset("iiwa7-covered").system) == "capsules"
    assert default_geometry(preset("paper").system) == "capsules"


def test_links_model_holds_one_convex_shape_per_link_and_visual_capsules():
    s = _links()
    model = build_model(s, geometry="links")
    geoms = contact_geoms(model)
    labels = sorted(lab for _, lab in geoms.values())
    names = [c.link for c in s.links[0]]
    assert labels == sorted(names * 2)
    assert "handle" in names
    for g, (_, lab) in geoms.items():  # the handle (no polytope) is its capsule
        assert model.geom_type[g] == (mujoco.mjtGeom.mjGEOM_CAPSULE if lab == "handle"
                                      else mujoco.mjtGeom.mjGEOM_MESH)
        if lab == "handle":
            assert model.geom_size[g][0] == pytest.approx(0.099, abs=1e-12)
            assert 2 * model.geom_size[g][1] == pytest.approx(0.0735, abs=1e-12)
    # the key-segment capsules are still drawn, without contact
    for side in ("left", "right"):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_DE")
        assert g >= 0 and model.geom_contype[g] == model.geom_conaffinity[g] == 0
    # each shape is in the body of its link's chain frame (link k in body k; the handle,
    # in frame 8 = E, in link 7's body)
    for g, (side, lab) in geoms.items():
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        k = 7 if lab == "handle" else int(lab.rsplit("_", 1)[1])
        assert body == (f"{'left' if side == 'L' else 'right'}_" +
                        ("base" if k == 0 else f"link{k}"))
    # the other presets' models do not change with the new geometry
    assert "poly_" not in build_mjcf(preset("iiwa7-covered").system)


def test_a_shape_covers_its_link_and_stays_in_the_polytope_and_near_the_capsule():
    from scipy.spatial import ConvexHull

    for c in _links().links[0]:
        if c.hull is None:  # the handle: a capsule geom, nothing to cut
            continue
        V, over = link_contact_shape(c)
        assert 0.0 <= over <= CLIP_TOLERANCE
        # within the capsule up to the overhang
        d = point_segment_distance(V, np.asarray(c.start), np.asarray(c.end)) - c.radius
        assert d.max() <= over + 1e-12
        # within the polytope (its facets' half-spaces)
        eq = ConvexHull(np.asarray(c.hull)).equations
        assert (V @ eq[:, :3].T + eq[:, 3]).max() <= 1e-9
        # the polytope's points that the capsule holds are in the shape (so is the link's
        # hull, which both contain): sample them
        rng = np.random.default_rng(0)
        H = np.asarray(c.hull)
        w = rng.dirichlet(np.ones(len(H)), 4000)
        X = w @ H
        inside = point_segment_distance(X, np.asarray(c.start), np.asarray(c.end)) <= c.radius
        eqs = ConvexHull(V).equations
        assert inside.any()
        assert (X[inside] @ eqs[:, :3].T + eqs[:, 3]).max() <= 1e-9


def test_a_key_segment_system_takes_the_shapes_of_its_arms_per_link_preset():
    assert link_shapes(preset("iiwa7-covered").system) is _links().links
    assert link_shapes(preset("paper").system) is _links().links
    with pytest.raises(ValueError, match="needs a per-link model of these arms"):
        link_shapes(preset("paper").system.replace(
            left=preset("paper").system.left.__class__.from_dh(
                d=[0.36, 0, 0.42, 0, 0.4, 0, 0], a=[0] * 7,
                alpha=np.radians([-90, 90, 90, -90, -90, 90, 0]), name="left")))
    model = build_model(preset("iiwa7-covered").system, geometry="links")
    assert len(contact_geoms(model)) == 18  # 8 links and the handle per arm


def test_the_arms_touch_only_when_dc_is_zero():
    """Motion I, fast and three times as far, without the monitor (K = 100 N/m): the
    per-link shapes touch, and in every tick MuJoCo reports a left-right contact the
    per-link dc is <= 0 up to the two shapes' overhangs (<= 2 x 0.5 mm)."""
    s = _links()
    mo = get_motion("I", system=s).variant(approach_time=0.6, scale=3.0)
    res = simulate(s, mo, "paper", monitor=False, duration=1.6, progress=False)
    assert res.geometry == "links"
    assert res.contact and res.touching.shape == (len(res.log),)
    dc = np.asarray(res.log.dc)
    assert res.touching.sum() == res.contact_ticks
    assert dc[res.touching].max() <= 2 * CLIP_TOLERANCE
    k = round(res.first_contact / 0.001)
    assert res.touching[k] and not res.touching[:k].any()
    assert dc[:k].min() > -1e-5  # dc falls to ~0 (the polytopes' slacks) as they meet
    assert res.min_geom_distance <= 0.0 and res.min_geom_pair.endswith("'")
    assert all(set(p.replace("'", "").split("-")) <= {*(c.link for c in s.links[0])}
               for p in res.contact_pairs)


def test_the_handles_touch_head_on_only_when_dc_is_zero():
    """Motion III, fast and three times as far, without the monitor: the handles (capsules,
    no overhang) meet head-on, MuJoCo names them, and the per-link dc is <= 0 (to 1 mm)
    in every tick it reports the contact, on the handle pair."""
    s = _links()
    mo = get_motion("III", system=s).variant(approach_time=0.6, scale=3.0)
    res = simulate(s, mo, "paper", monitor=False, duration=1.6, progress=False)
    assert res.contact and res.contact_pairs == {"handle-handle'"}
    dc = np.asarray(res.log.dc)
    assert dc[res.touching].max() <= 1e-3
    k = round(res.first_contact / 0.001)
    assert dc[:k].min() > -1e-3 and res.min_geom_pair == "handle-handle'"
    el = np.asarray(res.log.link_pair)[res.touching]
    assert set(el) == {"handle-handle'"}


def test_with_the_monitor_the_shapes_keep_apart_and_the_gap_follows_dc():
    s = _links()
    res = simulate(s, "I", "paper", duration=5.0, progress=False)
    assert not res.contact and math.isnan(res.first_contact)
    dc = np.asarray(res.log.dc)
    # the smallest gap between the shapes (every 10th tick) is never below the dc of the
    # model over those ticks by more than the overhangs, nor far above its minimum
    assert res.min_geom_distance >= dc[::10].min() - 2 * CLIP_TOLERANCE
    assert res.min_geom_distance <= dc.min() + 0.01


def test_cli_simulate_and_campaign_on_links(tmp_path, capsys):
    from dualarm.cli import main

    assert main(["simulate", "--preset", "iiwa7-links", "--motion", "II", "--duration", "0.2",
                 "--out", str(tmp_path / "s"), "--quiet", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "system: preset iiwa7-links; MuJoCo contact geometry: links" in out
    assert main(["campaign", "--quick", "--preset", "iiwa7-covered", "--geometry", "links",
                 "--threshold", "0.25", "--motions", "III", "--out", str(tmp_path / "c"),
                 "--jobs", "1", "--no-figures", "--quiet"]) == 0
    md = (tmp_path / "c" / "campaign.md").read_text()
    assert "system: preset iiwa7-covered; contact geometry: links; tester: person; " \
           "df = 0.25 m" in md
    import csv

    with open(tmp_path / "c" / "campaign.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["df_m"] for r in rows} == {"0.25"} and {r["geometry"] for r in rows} == {"links"}
    for r in rows:
        assert (r["contact"] == "true") == (float(r["min_clearance_m"]) < 0.0)
    assert main(["campaign", "--quick", "--threshold", "5", "--out", str(tmp_path / "d")]) == 2
    assert "--threshold must be within" in capsys.readouterr().err
    # a df the preset's left-out shoulder pairs do not allow: named as the option given
    assert main(["campaign", "--quick", "--preset", "iiwa7-links", "--threshold", "0.3",
                 "--out", str(tmp_path / "e")]) == 2
    assert "--threshold 0.3 m is above what the preset iiwa7-links allows" in \
        capsys.readouterr().err
