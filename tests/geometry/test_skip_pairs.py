"""Link pairs a per-link system leaves out (``skip_pairs``): the system, the config key, the
log record, the shoulder pairs and their proven distance, the preset, validate and fit."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from dualarm.config import config_to_toml, parse_config
from dualarm.distance.system import DualArmSystem
from dualarm.geometry.links import (
    shoulder_frames,
    shoulder_pair_distances,
    shoulder_pairs,
)
from dualarm.geometry.presets import IIWA7_LINKS_SKIP_PAIRS, preset

SHOULDERS = (("lbr_link_0", "lbr_link_1"), ("lbr_link_1", "lbr_link_0"),
             ("lbr_link_1", "lbr_link_1"))


def _links():
    return preset("iiwa7-links").system


def _only(system, left, right):
    """The system that checks only the pair (left link, right link), always refined."""
    ll = tuple(c for c in system.links[0] if c.link == left)
    rl = tuple(c for c in system.links[1] if c.link == right)
    return system.replace(links=(ll, rl), skip_pairs=(), refine_band=math.inf)


def _configs(system, n, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(system.left.lower, system.left.upper, (n, 7)),
            rng.uniform(system.right.lower, system.right.upper, (n, 7)))


def test_skipped_pairs_are_not_checked():
    s = _links()
    full = s.replace(skip_pairs=())
    assert s.skip_pairs == SHOULDERS == IIWA7_LINKS_SKIP_PAIRS
    # 9 x 9 links (8 fitted and the handle), less the bases (and the 3 shoulder pairs)
    assert len(full.element_pairs) == 80 and len(s.element_pairs) == 77
    ln, rn = s.element_names
    checked = {(ln[i], rn[j]) for i, j in s.element_pairs}
    assert not checked & set(SHOULDERS)
    assert {(ln[i], rn[j]) for i, j in full.element_pairs} - checked == set(SHOULDERS)
    ql, qr = _configs(s, 400, 3)
    a = np.asarray(s.min_distance(ql, qr).clearance)
    b = np.asarray(full.min_distance(ql, qr).clearance)
    # leaving pairs out never lowers dc; with the shoulders in, dc never exceeds their
    # distance (0.2424 m at most), without them it does
    assert np.all(a >= b)
    assert b.max() <= 0.2425 < a.max()
    near = a < s.threshold
    assert near.any() and np.array_equal(a[near], b[near])  # the shoulders are never < df
    assert "skip_pairs=3" in repr(s)


def test_skip_pairs_errors_and_replace():
    s = _links()
    with pytest.raises(ValueError, match="the right arm has no link 'link_9'"):
        s.replace(skip_pairs=[("lbr_link_1", "link_9")])
    with pytest.raises(ValueError, match="two names"):
        s.replace(skip_pairs=[("lbr_link_1",)])
    with pytest.raises(ValueError, match="list of \\[left link, right link\\]"):
        s.replace(skip_pairs="lbr_link_1")
    with pytest.raises(ValueError, match="this system has no `links`"):
        DualArmSystem.paper(skip_pairs=[("a", "b")])
    with pytest.raises(ValueError, match=r"\['lbr_link_5', 'lbr_link_5'\] is not a shoulder "
                                         "pair .* it must be checked; the shoulder pairs of "
                                         "these arms: lbr_link_0-lbr_link_1', "):
        s.replace(skip_pairs=[("lbr_link_5", "lbr_link_5")])
    # only the shoulder links: every pair is fixed to the bases or skipped
    with pytest.raises(ValueError, match="no pair of links is left to check"):
        s.replace(links=(s.links[0][:2], s.links[1][:2]))
    assert s.replace(threshold=0.22).skip_pairs == SHOULDERS  # kept
    # df at or above the proven 0.2341 m of link 0 - link 1': refused, never silently out
    for df in (0.2341, 0.25, 0.3):
        with pytest.raises(ValueError, match=r"\['lbr_link_0', 'lbr_link_1'\]: these links "
                                             r"can come within 0\.2341 m .* not more than df"):
            s.replace(threshold=df)
    assert s.replace(threshold=0.3, skip_pairs=()).threshold == 0.3
    assert [(p.left, p.right) for p in s.skipped] == list(SHOULDERS)
    assert all(p.lower_bound > s.threshold for p in s.skipped)
    assert s.replace(skip_pairs=()).skipped == ()
    assert s.replace(links=None).skip_pairs == ()  # a key-segment system has none
    assert s.replace(skip_pairs=[*SHOULDERS, SHOULDERS[0]]).skip_pairs == SHOULDERS
    d = s.to_dict()
    assert d["skip_pairs"] == [list(p) for p in SHOULDERS]
    assert "skip_pairs" not in s.replace(skip_pairs=()).to_dict()


def test_config_key_loads_writes_and_is_checked():
    s = parse_config({"system": {"preset": "iiwa7-links"}}).system
    assert s.skip_pairs == SHOULDERS
    s = parse_config({"system": {"preset": "iiwa7-links"}, "skip_pairs": []}).system
    assert s.skip_pairs == () and len(s.element_pairs) == 80
    s = parse_config({"system": {"preset": "iiwa7-links"},
                      "skip_pairs": [["lbr_link_1", "lbr_link_1"]]}).system
    assert s.skip_pairs == (("lbr_link_1", "lbr_link_1"),)
    # what config --show writes loads back to the same system
    text = config_to_toml(_links())
    data = tomllib.loads(text)
    assert data["skip_pairs"] == [list(p) for p in SHOULDERS]
    back = parse_config(data).system
    assert back.skip_pairs == SHOULDERS and back.element_pairs == _links().element_pairs
    # a file with its own links leaves out only what it names
    data.pop("skip_pairs")
    assert parse_config(data, default_preset="iiwa7-links").system.skip_pairs == ()
    for bad, match in (
            ({"skip_pairs": "shoulders"}, "skip_pairs must be a list of \\[left link, right"),
            ({"skip_pairs": [["lbr_link_1"]]}, "skip_pairs must be a list"),
            ({"skip_pairs": [["lbr_link_1", 1]]}, "skip_pairs must be a list"),
            ({"skip_pairs": [["lbr_link_1", "nope"]]}, "f.toml: `skip_pairs`.*no link 'nope'"),
            ({"model": "key-segments", "skip_pairs": [["a", "b"]]},
             'skip_pairs needs model = "per-link"')):
        with pytest.raises(ValueError, match=match):
            parse_config({"system": {"preset": "iiwa7-links"}, **bad}, source="f.toml")


def test_the_log_record_keeps_the_skipped_pairs():
    from dualarm.logs.system import log_system, parse_log_system

    rec = log_system(_links())
    back = parse_log_system(rec.text(), where="x")
    assert back.name == "iiwa7-links" and back.system.skip_pairs == SHOULDERS
    other = log_system(_links().replace(skip_pairs=()))
    assert other.differences(rec) == ["skipped pairs"]


def test_shoulder_pairs_of_the_lbr_iiwa7_and_their_proven_distance():
    s = _links()
    assert shoulder_frames(s.left) == shoulder_frames(s.right) == (0, 1)
    assert shoulder_pairs(s) == SHOULDERS
    with pytest.raises(ValueError, match="key segments"):
        shoulder_pairs(preset("iiwa7-covered").system)
    got = {(p.left, p.right): p for p in shoulder_pair_distances(s, step=math.radians(2))}
    assert set(got) == set(SHOULDERS) and not any(p.checked for p in got.values())
    for p in got.values():
        assert p.lower_bound < p.min_distance <= p.max_distance
        assert p.lower_bound > s.threshold  # can never start a detection
    # random configurations of both arms: each shoulder pair's distance, as the model's
    # dc over that pair alone, never below the proven bound and close to the grid's min
    ql, qr = _configs(s, 3000, 5)
    for pair, p in got.items():
        d = np.asarray(_only(s, *pair).min_distance(ql, qr).clearance)
        assert d.min() >= p.lower_bound
        assert d.min() <= p.min_distance + 0.01


def test_a_shoulder_pair_depends_on_the_angle_of_joint_1_only():
    s = _links()
    ql, qr = _configs(s, 50, 9)
    only = _only(s, "lbr_link_1", "lbr_link_1")
    q1l, q1r = np.zeros_like(ql), np.zeros_like(qr)
    q1l[:, 0], q1r[:, 0] = ql[:, 0], qr[:, 0]
    np.testing.assert_allclose(only.min_distance(ql, qr).clearance,
                               only.min_distance(q1l, q1r).clearance, rtol=0, atol=1e-9)


def test_validate_leaves_the_skipped_pairs_out_of_the_truth():
    pytest.importorskip("coal")
    pytest.importorskip("yourdfpy")
    from tests.support import SHARED_DATA

    urdf = SHARED_DATA / "lbr_iiwa7" / "iiwa7.urdf"
    if not urdf.is_file():
        pytest.skip(f"the LBR iiwa 7 meshes are absent: {urdf}")
    from dualarm.geometry.links import transfer_links
    from dualarm.geometry.validate import validate
    from dualarm.model.arm import Arm

    s = _links()
    arms = [Arm.from_urdf(str(urdf), "lbr_link_0", "lbr_link_ee", name=n)
            for n in ("left", "right")]
    on = s.replace(left=arms[0], right=arms[1],
                   links=(transfer_links(s.links[0], s.left, arms[0]),
                          transfer_links(s.links[1], s.right, arms[1])))
    assert on.skip_pairs == SHOULDERS
    ql, qr = _configs(s, 80, 2)
    skip = validate(on, q_left=ql, q_right=qr)
    full = validate(on.replace(skip_pairs=()), q_left=ql, q_right=qr)
    assert skip.over == full.over == 0
    # the truth leaves the same pairs out as dc: where they differ the shoulders' meshes
    # were the closest pair of the full truth, at least their polytopes' 0.234 m apart
    assert np.all(skip.true >= full.true)
    differ = skip.true > full.true
    assert differ.any() and full.true[differ].min() >= 0.234
    # the skipped pairs' own meshes: reported apart, never nearer than their proven bound
    assert skip.skipped_min >= min(p.lower_bound for p in on.skipped) > on.threshold
    assert math.isnan(full.skipped_min)
    from dualarm.geometry.validate import format_validation

    assert "link pairs of skip_pairs (not in dc; proven farther apart than df): min mesh " \
        "distance" in format_validation(skip)
    assert "skip_pairs" not in format_validation(full)


def test_cli_fit_skip_pairs(tmp_path, capsys):
    pytest.importorskip("trimesh")
    pybullet_data = pytest.importorskip("pybullet_data")
    import os

    from dualarm.cli import main

    urdf = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
    chain = [urdf, "--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7"]
    out = tmp_path / "links.toml"
    # link 1 by its capsule alone (no polytope) can come within 0.194 m of link 0': refused
    assert main(["fit", *chain, "--model", "per-link", "--hulls", "fixed",
                 "--skip-pairs", "shoulders", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "can come within 0.19" in err and "not more than df" in err
    assert not out.exists()
    assert main(["fit", *chain, "--model", "per-link", "--hulls", "all",
                 "--skip-pairs", "shoulders", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "shoulder pairs (only the rotation about AB / A'B' moves them" in text
    assert "| lbr_iiwa_link_1 | lbr_iiwa_link_1' |" in text and "no (skip_pairs)" in text
    data = tomllib.loads(out.read_text())
    assert data["skip_pairs"] == [["lbr_iiwa_link_0", "lbr_iiwa_link_1"],
                                  ["lbr_iiwa_link_1", "lbr_iiwa_link_0"],
                                  ["lbr_iiwa_link_1", "lbr_iiwa_link_1"]]
    for extra, match in ((["--skip-pairs", "lbr_iiwa_link_1"], "expected none, shoulders"),
                         (["--skip-pairs", "lbr_iiwa_link_1:x"],
                          "--skip-pairs: .*the right arm has no link 'x'")):
        assert main(["fit", *chain, "--model", "per-link", "--hulls", "none",
                     "--out", str(tmp_path / "y.toml"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        import re

        assert re.search(match, err), err
    assert main(["fit", *chain, "--model", "key-segments", "--skip-pairs", "shoulders",
                 "--out", str(tmp_path / "z.toml")]) == 2
    assert "--skip-pairs needs --model per-link" in capsys.readouterr().err


def test_what_is_left_out_is_said_with_its_bound():
    from dualarm.distance.shoulders import skipped_text

    text = skipped_text(_links())
    assert text.startswith("leaves out 3 shoulder pairs, proven over the joint limits")
    assert "lbr_link_0-lbr_link_1' 0.2341 m" in text and text.endswith("(df 0.2 m)")
    assert skipped_text(_links().replace(skip_pairs=())) == ""
    assert skipped_text(preset("iiwa7-covered").system) == ""


def test_cli_refuses_a_df_the_skipped_pairs_do_not_clear(tmp_path, capsys):
    from dualarm.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text('threshold = 0.25\n\n[system]\npreset = "iiwa7-links"\n')
    assert main(["config", "--show", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "c.toml: `skip_pairs` ['lbr_link_0', 'lbr_link_1']" in err
    cfg.write_text('threshold = 0.25\nskip_pairs = []\n\n[system]\npreset = "iiwa7-links"\n')
    assert main(["config", "--show", "--config", str(cfg)]) == 0
