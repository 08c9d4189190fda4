"""TOML system description: round trip, partial overrides, errors that name the file."""

from __future__ import annotations

import math
import re
import tomllib

import numpy as np
import pytest

from dualarm import DualArmSystem
from dualarm.config import Config, config_to_toml, load_config, parse_config
from dualarm.presets import paper_base_transforms, trans

PAPER = DualArmSystem.paper()


def assert_same_system(a: DualArmSystem, b: DualArmSystem, atol=1e-12):
    assert np.allclose(a.base_left, b.base_left, atol=atol)
    assert np.allclose(a.base_right, b.base_right, atol=atol)
    assert np.allclose(a.radii, b.radii, atol=atol)
    assert np.ndim(a.radius) == np.ndim(b.radius)
    assert a.threshold == pytest.approx(b.threshold, abs=atol)
    assert a.pairs == b.pairs
    for x, y in ((a.left, b.left), (a.right, b.right)):
        for name in ("d", "a", "alpha", "theta_offset", "tool"):
            assert np.allclose(getattr(x, name), getattr(y, name), atol=atol), name
        for name in ("lower", "upper"):
            assert np.array_equal(np.isinf(getattr(x, name)), np.isinf(getattr(y, name)))
            assert np.allclose(getattr(x, name), getattr(y, name), atol=atol), name
        assert x.name == y.name
    q = np.random.default_rng(40).uniform(-1, 1, (20, 7))
    assert np.allclose(a.min_distance(q, q[::-1]).clearance,
                       b.min_distance(q, q[::-1]).clearance, atol=1e-10)


def round_trip(cfg):
    return parse_config(tomllib.loads(config_to_toml(cfg)), source="round trip")


def test_none_is_the_paper_preset():
    cfg = load_config(None)
    assert isinstance(cfg, Config) and cfg.sections == {}
    assert_same_system(cfg.system, PAPER, atol=0)


def test_round_trip_paper():
    assert_same_system(round_trip(PAPER).system, PAPER)
    assert_same_system(round_trip(Config(system=PAPER)).system, PAPER)


def test_round_trip_modified_system_and_sections():
    rng = np.random.default_rng(41)
    G = np.eye(4)
    G[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(G[:3, :3]) < 0:
        G[:3, 0] *= -1
    G[:3, 3] = rng.normal(size=3)
    radii = rng.uniform(0, 0.1, (2, 4))
    from dualarm import Arm
    left = Arm.from_dh(d=rng.uniform(0, 0.4, 7), a=rng.uniform(0, 0.1, 7),
                       alpha=rng.uniform(-3, 3, 7), theta_offset=rng.uniform(-1, 1, 7),
                       lower=np.full(7, -2.0), upper=np.full(7, 2.5),
                       tool=G, name="left")
    system = PAPER.replace(left=left, base_right=G @ PAPER.base_right, radius=radii,
                           threshold=0.123, pairs=[(0, 1), (3, 3)])
    cfg = Config(system=system, sections={"monitor": {"k_low": 100.0, "k_high": 3000.0},
                                          "sim": {"dt": 0.002, "name": 'a "quoted" \\ str'}})
    back = round_trip(cfg)
    assert_same_system(back.system, system, atol=1e-9)
    assert back.sections == cfg.sections
    # and a second trip is a fixed point of the text
    assert config_to_toml(back) == config_to_toml(cfg)


def test_round_trip_unlimited_arm():
    from dualarm import Arm
    arm = Arm.from_dh(d=PAPER.left.d, a=PAPER.left.a, alpha=PAPER.left.alpha, name="right")
    system = PAPER.replace(right=arm)
    assert_same_system(round_trip(system).system, system)


def test_single_key_override_keeps_the_preset():
    s = parse_config({"radius": 0.05}).system
    assert s.radius == 0.05
    assert_same_system(s.replace(radius=PAPER.radius), PAPER, atol=0)
    s = parse_config({"threshold": 0.3}).system
    assert s.threshold == 0.3 and s.radius == PAPER.radius
    s = parse_config({"pairs": "all"}).system
    assert len(s.pairs) == 15
    s = parse_config({"pairs": [[1, 2], [2, 1]]}).system
    assert s.pairs == ((1, 2), (2, 1))
    s = parse_config({"left": {"tool_length": 0.1}}).system
    assert np.allclose(s.left.tool, trans(0, 0, 0.1))
    assert np.array_equal(s.left.d, PAPER.left.d) and np.array_equal(s.right.tool,
                                                                      PAPER.right.tool)
    s = parse_config({"right": {"upper_deg": [10] * 7}}).system
    assert np.allclose(s.right.upper, math.radians(10))
    assert np.array_equal(s.right.lower, PAPER.right.lower)


def test_mounting_table():
    s = parse_config({"mounting": {"L": 0.5}}).system
    T_l, T_r = paper_base_transforms(L=0.5)
    assert np.allclose(s.base_left, T_l) and np.allclose(s.base_right, T_r)
    s = parse_config({"mounting": {"theta_deg": 30.0, "tilt_deg": 0.0}}).system
    T_l, T_r = paper_base_transforms(theta=math.radians(30), tilt=0.0)
    assert np.allclose(s.base_left, T_l) and np.allclose(s.base_right, T_r)
    # explicit transforms win over [mounting]
    s = parse_config({"mounting": {"L": 0.5}, "base_left": np.eye(4).tolist()}).system
    assert np.array_equal(s.base_left, np.eye(4))
    assert np.allclose(s.base_right, paper_base_transforms(L=0.5)[1])


def test_load_config_file(tmp_path):
    path = tmp_path / "sys.toml"
    path.write_text('radius = 0.05\n\n[left]\ntool_length = 0.1\n\n[monitor]\nk = 1\n',
                    encoding="utf-8")
    cfg = load_config(path)
    assert cfg.system.radius == 0.05
    assert cfg.sections == {"monitor": {"k": 1}}
    assert np.allclose(cfg.system.left.tool, trans(0, 0, 0.1))
    path.write_text(config_to_toml(PAPER), encoding="utf-8")
    assert_same_system(load_config(str(path)).system, PAPER)


@pytest.mark.parametrize("data, match", [
    ({"radious": 0.05}, r"unknown key\(s\) \['radious'\] in the top level"),
    ({"left": {"dd": [0] * 7}}, r"unknown key\(s\) \['dd'\] in \[left\]"),
    ({"mounting": {"LL": 1}}, r"unknown key\(s\) \['LL'\] in \[mounting\]"),
    ({"radius": "big"}, r"Expected `radius` to be a number"),
    ({"radius": -0.1}, r"Expected `radius` to be finite and >= 0"),
    ({"radius": [[0.1, 0.1], [0.1, 0.1]]}, r"Expected `radius` to be a number or have shape"),
    ({"threshold": "x"}, r"Expected `threshold` to be a number"),
    ({"pairs": "most"}, r"Expected `pairs` to be one of"),
    ({"pairs": [[1, 9]]}, r"index pairs in 0\.\.3"),
    ({"base_left": [[1, 0], [0, 1]]}, r"Expected `base_left` to have shape \(4, 4\)"),
    ({"base_right": (2 * np.eye(4)).tolist()}, r"`base_right`"),
    ({"left": 5}, r"\[left\] must be a table"),
    ({"left": {"d": "abc"}}, r"\[left\]\.d must be numbers"),
    ({"left": {"d": [0.3] * 6}}, r"\[left\]: Expected `d` to have shape \(7,\)"),
    ({"right": {"tool": [[1, 0], [0, 1]]}}, r"\[right\]: Expected `tool` to have shape"),
    ({"right": {"tool": np.eye(4).tolist(), "tool_length": 0.1}},
     r"gives both `tool` and `tool_length`"),
    ({"right": {"lower_deg": [10] * 7, "upper_deg": [0] * 7}}, r"`lower` <= `upper`"),
    ({"mounting": 3}, r"\[mounting\] must be a table"),
    ({"mounting": {"L": "far"}}, r"\[mounting\] values must be numbers"),
    ({"monitor": 5}, r"\[monitor\] must be a table"),
])
def test_bad_config(data, match):
    with pytest.raises(ValueError, match=match):
        parse_config(data, source="my.toml")
    with pytest.raises(ValueError, match=r"^my\.toml: "):
        parse_config(data, source="my.toml")


def test_bad_files(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("radius = = 0.1\n", encoding="utf-8")
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": invalid TOML: .*line 1"):
        load_config(path)
    missing = tmp_path / "nope.toml"
    with pytest.raises(ValueError, match=r"cannot read config file .*nope\.toml"):
        load_config(missing)
    path.write_text("[left]\nd = [1, 2]\n", encoding="utf-8")
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": \[left\]"):
        load_config(path)
    with pytest.raises(ValueError, match=r"expected a table at the top level"):
        parse_config([1, 2])  # type: ignore[arg-type]


def test_toml_is_documented_and_in_degrees():
    text = config_to_toml(PAPER)
    data = tomllib.loads(text)
    assert text.startswith("# dualarm system description")
    assert data["left"]["alpha_deg"] == [-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0]
    assert data["right"]["upper_deg"] == [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]
    assert data["radius"] == PAPER.radius and data["pairs"] == "paper"
