"""TOML system description: round trip, partial overrides, errors that name the file."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dualarm import Arm, DualArmSystem
from dualarm.config import Config, config_to_toml, load_config, parse_config
from dualarm.model.paper import paper_base_transforms
from dualarm.model.transforms import trans
from tests.support import ROOT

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


def test_none_is_the_default_preset_of_every_command():
    from dualarm.geometry.presets import DEFAULT_PRESET, preset

    cfg = load_config(None)
    assert isinstance(cfg, Config) and cfg.sections == {}
    assert cfg.preset == DEFAULT_PRESET
    assert_same_system(cfg.system, preset(DEFAULT_PRESET).system, atol=0)
    assert_same_system(load_config(None, default_preset="paper").system, PAPER, atol=0)


def test_a_file_without_a_preset_starts_from_the_default_preset(tmp_path):
    # the library and the commands read the same file as the same system
    from dualarm.geometry.presets import DEFAULT_PRESET, preset

    path = tmp_path / "t.toml"
    path.write_text("threshold = 0.25\n", encoding="utf-8")
    s = load_config(path).system
    base = preset(DEFAULT_PRESET).system
    assert s.threshold == 0.25
    assert_same_system(s.replace(threshold=base.threshold), base, atol=0)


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
    cfg = Config(system=system, sections={"monitor": {"k_safe": 200.0, "policy": "smooth"},
                                          "service": {"listen": 'a "quoted" \\ host:1'}})
    back = round_trip(cfg)
    assert_same_system(back.system, system, atol=1e-9)
    # every section is written, defaults included; the given keys win
    assert back.monitor.k_safe == 200.0 and back.monitor.policy == "smooth"
    assert back.monitor.k_stiff == 3000.0
    assert back.service.listen == 'a "quoted" \\ host:1'
    assert set(back.sections) == {"monitor", "service", "sim"}
    # and a second trip is a fixed point of the text
    assert config_to_toml(back) == config_to_toml(cfg)


def test_round_trip_unlimited_arm():
    from dualarm import Arm
    arm = Arm.from_dh(d=PAPER.left.d, a=PAPER.left.a, alpha=PAPER.left.alpha, name="right")
    system = PAPER.replace(right=arm)
    assert_same_system(round_trip(system).system, system)


def test_single_key_override_keeps_the_preset():
    s = parse_config(default_preset="paper", data={"radius": 0.05}).system
    assert s.radius == 0.05
    assert_same_system(s.replace(radius=PAPER.radius), PAPER, atol=0)
    s = parse_config(default_preset="paper", data={"threshold": 0.3}).system
    assert s.threshold == 0.3 and s.radius == PAPER.radius
    s = parse_config(default_preset="paper", data={"pairs": "all"}).system
    assert len(s.pairs) == 15
    s = parse_config(default_preset="paper", data={"pairs": [[1, 2], [2, 1]]}).system
    assert s.pairs == ((1, 2), (2, 1))
    s = parse_config(default_preset="paper", data={"left": {"tool_length": 0.1}}).system
    assert np.allclose(s.left.tool, trans(0, 0, 0.1))
    assert np.array_equal(s.left.d, PAPER.left.d) and np.array_equal(s.right.tool,
                                                                      PAPER.right.tool)
    s = parse_config(default_preset="paper", data={"right": {"upper_deg": [10] * 7}}).system
    assert np.allclose(s.right.upper, math.radians(10))
    assert np.array_equal(s.right.lower, PAPER.right.lower)


def test_mounting_table():
    s = parse_config({"mounting": {"L": 0.5}}).system
    T_l, T_r = paper_base_transforms(L=0.5)
    assert np.allclose(s.base_left, T_l) and np.allclose(s.base_right, T_r)
    s = parse_config({"mounting": {"theta_deg": 30.0, "tilt_deg": 0.0}}).system
    T_l, T_r = paper_base_transforms(theta=math.radians(30), tilt=0.0)
    assert np.allclose(s.base_left, T_l) and np.allclose(s.base_right, T_r)
    # the mounting given twice is refused: one of the two would be ignored (what
    # `config --show` writes has base_left/base_right; a [mounting] added to it did nothing)
    with pytest.raises(ValueError, match=r"the mounting is given twice, by \[mounting\] "
                                         "and by base_left: keep one"):
        parse_config({"mounting": {"L": 0.5}, "base_left": np.eye(4).tolist()})
    shown = tomllib.loads(config_to_toml(PAPER))
    with pytest.raises(ValueError, match="base_left and base_right"):
        parse_config({**shown, "mounting": {"L": 0.5}})


def test_load_config_file(tmp_path):
    path = tmp_path / "sys.toml"
    path.write_text('radius = 0.05\n\n[left]\ntool_length = 0.1\n\n[monitor]\nk_safe = 1\n',
                    encoding="utf-8")
    cfg = load_config(path)
    assert cfg.system.radius == 0.05
    assert cfg.sections == {"monitor": {"k_safe": 1}}
    assert cfg.monitor.k_safe == 1.0 and cfg.monitor.policy == "paper"
    assert np.allclose(cfg.system.left.tool, trans(0, 0, 0.1))
    path.write_text(config_to_toml(PAPER), encoding="utf-8")
    assert_same_system(load_config(str(path)).system, PAPER)


@pytest.mark.parametrize("data, match", [
    ({"radious": 0.05}, r"unknown key\(s\) \['radious'\] in the top level"),
    ({"left": {"dd": [0] * 7}}, r"unknown key\(s\) \['dd'\] in \[left\]"),
    ({"mounting": {"LL": 1}}, r"unknown key\(s\) \['LL'\] in \[mounting\]"),
    ({"radius": "big"}, r"radius must be a number \(in m\), got 'big' \(str\)"),
    ({"radius": -0.1}, r"radius must be >= 0 m, got -0\.1"),
    ({"radius": [[0.1, 0.1], [0.1, 0.1]]}, r"Expected `radius` to be a number or have shape"),
    ({"threshold": "x"}, r"threshold must be a number"),
    ({"pairs": "most"}, r"Expected `pairs` to be one of"),
    ({"pairs": [[1, 9]]}, r"index pairs in 0\.\.3"),
    ({"base_left": [[1, 0], [0, 1]]}, r"Expected `base_left` to have shape \(4, 4\)"),
    ({"base_right": (2 * np.eye(4)).tolist()}, r"`base_right`"),
    ({"left": 5}, r"\[left\] must be a table"),
    ({"left": {"d": "abc"}}, r"\[left\] d must be a number \(in m\), got 'abc'"),
    ({"left": {"d": [0.3] * 6}}, r"\[left\]: Expected `d` to have shape \(7,\)"),
    ({"right": {"tool": [[1, 0], [0, 1]]}}, r"\[right\]: Expected `tool` to have shape"),
    ({"right": {"tool": np.eye(4).tolist(), "tool_length": 0.1}},
     r"gives both `tool` and `tool_length`"),
    ({"right": {"lower_deg": [10] * 7, "upper_deg": [0] * 7}},
     r"\[right\] lower_deg and upper_deg: joint 1 has lower 10 deg above upper 0 deg"),
    ({"mounting": 3}, r"\[mounting\] must be a table"),
    ({"mounting": {"L": "far"}}, r"\[mounting\] L must be a number \(in m\)"),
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


# -- unit mistakes a new user makes --------------------------------------------------------

MM_DH = "[left]\nd = [340, 0, 400, 0, 400, 0, 0]\n"


@pytest.mark.parametrize("text, match", [
    (MM_DH, r"the left arm is 1140\.2 m long .* above the plausible 5 m \(lengths are in "
            r"m: millimetres given\?\); add \"left\" to allow_out_of_range"),
    ("radius = true\n", r"radius must be a number \(in m\), got True \(boolean\)"),
    ('radius = "0.06"\n', r"radius must be a number \(in m\), got '0\.06' \(str\)"),
    ("[service]\ntimeout = [1]\n", r"\[service\] timeout must be a number \(in s\), got \[1\]"),
    ("[service]\ntimeout = 5\n", r"\[service\] timeout = 5 s is above the plausible 1 s"),
    ("[service]\ntimeout = 0\n", r"\[service\] timeout must be > 0 s"),
    ("[service]\nallow_remote = 1\n", r"\[service\] allow_remote must be true or false"),
    ("[service]\nlog_queue = 1.5\n", r"\[service\] log_queue must be an integer"),
    ("radius = 0.6\n", r"radius = 0\.6 m is above the plausible 0\.5 m .*allow_out_of_range"),
    ("radius = [[0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 70]]\n", r"radius = 70 m is above"),
    ("threshold = 200\n", r"threshold = 200 m is above the plausible 1 m"),
    ("[mounting]\nL = 334.1\n", r"\[mounting\] L = 334\.1 m is above the plausible 5 m"),
    ("[mounting]\ntilt_deg = 900\n", r"\[mounting\] tilt_deg = 900 deg is beyond a full turn"),
    ("[monitor]\npolicy = \"fast\"\n", r"\[monitor\] policy must be one of \['paper', "
                                      r"'hysteresis', 'smooth', 'speed-aware', 'repulsion', "
                                      r"'stop', 'combined'\]"),
    ("[monitor]\nrep_force = true\n", r"\[monitor\] rep_force must be a number \(in N\), "
                                     r"got True \(boolean\)"),
    ("[monitor]\nhold_time = \"1\"\n", r"\[monitor\] hold_time must be a number \(in s\)"),
    ("[monitor]\nreaction_time = 100\n", r"\[monitor\] reaction_time = 100 s is above the "
                                        r"plausible 2 s .*\"monitor.reaction_time\""),
    ("[monitor]\nstop_speed = 5\n", r"\[monitor\] stop_speed = 5 m/s is above the plausible"),
    ("[monitor]\nrep_distance = 300\n", r"\[monitor\] rep_distance = 300 m is above"),
    ("[monitor]\nbrake_decel = 0\n", r"\[monitor\] brake_decel must be > 0 m/s\^2"),
    ("[monitor]\nmargin = -0.1\n", r"\[monitor\] margin must be >= 0 m"),
    ("[monitor]\nrep_distance = 0.05\nrep_full = 0.1\n",
     r"\[monitor\] Expected `rep_distance` > `rep_full`"),
    ("[monitor]\npolicy = \"smooth\"\nwidth = 0\n", r"\[monitor\] the smooth policy needs "
                                                  r"`width` > 0"),
    ("[monitor]\nk_safe = \"100\"\n", r"\[monitor\] k_safe must be a number \(in N/m\)"),
    ("[monitor]\nk_safe = 5000\n", r"k_stiff \(3000 N/m\) must be >= k_safe \(5000 N/m\)"),
    ("[monitor]\nk_safe = 1\nkk = 2\n", r"unknown key\(s\) \['kk'\] in \[monitor\]"),
    ("[sim]\nzeta = false\n", r"\[sim\] zeta must be a number, got False \(boolean\)"),
    ("[sim]\nsetpoint = \"moving\"\n", r"\[sim\] setpoint must be one of"),
    ("[system]\npreset = \"iiwa99\"\n", r"\[system\] preset must be one of"),
    ("allow_out_of_range = \"radius\"\n", r"allow_out_of_range must be a list"),
])
def test_unit_mistakes_are_one_line_errors(tmp_path, text, match):
    path = tmp_path / "user.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=match) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(str(path) + ": ") and "\n" not in msg


def test_override_key_accepts_implausible_values():
    s = parse_config({"radius": 0.6, "allow_out_of_range": ["radius"]}).system
    assert s.radius == 0.6
    cfg = parse_config({"service": {"timeout": 5}, "allow_out_of_range": ["service.timeout"]})
    assert cfg.service.timeout == 5.0
    cfg = parse_config({"left": {"d": [340, 0, 400, 0, 400, 0, 0]},
                        "allow_out_of_range": ["left"]})
    assert cfg.system.left.d[0] == 340.0
    # waiving one key waives only that key
    with pytest.raises(ValueError, match=r"threshold = 3 m"):
        parse_config({"radius": 0.6, "threshold": 3.0, "allow_out_of_range": ["radius"]})


RAD_DH = "[left]\nalpha_deg = [-1.5708, 1.5708, 1.5708, -1.5708, -1.5708, 1.5708, 0]\n"


@pytest.mark.parametrize("text, match", [
    ("radius = 0.007\n", r"radius = 0\.007 m is below the plausible 0\.02 m \(it under-covers "
                         r"any arm link: values are in m, 0\.07 is 7 cm\); add \"radius\" to "
                         r"allow_out_of_range"),
    ("radius = 0\n", r"radius = 0 m is below the plausible 0\.02 m"),
    ("radius = [[0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.007, 0.1]]\n",
     r"radius = 0\.007 m is below"),
    ("threshold = 0\n", r"threshold = 0 m is below the plausible 0\.02 m \(the monitor would "
                        r"stiffen the arms only at contact\); add \"threshold\""),
    ("threshold = 0.005\n", r"threshold = 0\.005 m is below the plausible 0\.02 m"),
    (RAD_DH, r"\[left\] alpha_deg: every value is within ±6\.283 \(largest 1\.5708\): radians "
             r"in a degree key\? .*add \"left\" to allow_out_of_range"),
    ("[right]\nlower_deg = [-2.96, -2.09, -2.96, -2.09, -2.96, -2.09, -3.05]\n",
     r"\[right\] lower_deg: every value is within ±6\.283"),
    ("[right]\nupper_deg = [2.96, 2.09, 2.96, 2.09, 2.96, 2.09, 3.05]\n",
     r"\[right\] upper_deg: every value is within"),
    ("[mounting]\ntheta_deg = 0.785\n", r"\[mounting\] theta_deg: every value is within ±6\.283 "
                                        r"\(largest 0\.785\).*add \"mounting\""),
    ("[mounting]\ntilt_deg = 1.5708\n", r"\[mounting\] tilt_deg: every value is within"),
])
def test_too_small_values_are_one_line_errors(tmp_path, text, match):
    """A cm/m slip in a radius (0.007 m under-covers), a threshold of 0 and radians in a
    *_deg key are refused like the too-large values, unless allow_out_of_range names them."""
    path = tmp_path / "user.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=match) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(str(path) + ": ") and "\n" not in msg
    key = re.search(r'add "([^"]+)" to allow_out_of_range', msg).group(1)
    path.write_text(f"allow_out_of_range = [{key!r}]\n".replace("'", '"') + text,
                    encoding="utf-8")
    assert load_config(path).allow_out_of_range == {key}


def test_degree_keys_in_degrees_and_zeros_pass():
    s = parse_config({"left": {"alpha_deg": [-90, 90, 90, -90, -90, 90, 0],
                               "theta_offset_deg": [0, 0, 0, 0, 0, 0, 1.5]},
                      "mounting": {"theta_deg": 45.0, "tilt_deg": 0.0}}).system
    assert np.allclose(s.left.alpha, PAPER.left.alpha)
    assert s.left.theta_offset[6] == pytest.approx(math.radians(1.5))  # not a degree key
    s = parse_config({"radius": 0.02, "threshold": 0.02}).system  # the floors are allowed
    assert s.radius == 0.02 and s.threshold == 0.02


def test_a_system_beyond_the_bounds_is_written_so_that_it_loads_back():
    """config_to_toml of a system built in Python (r = 0, df = 0, radian-looking DH angles)
    names those keys in allow_out_of_range, so what `dualarm config` prints loads back."""
    # twist angles of a few degrees each: their alpha_deg values are all within ±2π
    arm = Arm.from_dh(d=PAPER.left.d, a=PAPER.left.a, alpha=np.radians(PAPER.left.alpha),
                      name="left")
    system = PAPER.replace(radius=0.0, threshold=0.0, left=arm)
    text = config_to_toml(system)
    assert 'allow_out_of_range = ["left", "radius", "threshold"]' in text
    back = round_trip(system)
    assert_same_system(back.system, system, atol=1e-9)
    assert back.allow_out_of_range == {"left", "radius", "threshold"}
    assert "allow_out_of_range" not in config_to_toml(PAPER)


COMBINED = """\
[monitor]
policy = "combined"
reaction_time = 0.15
brake_decel = 3.5
margin = 0.01
rep_distance = 0.25
rep_full = 0.04
rep_force = 80
stop_distance = 0.08
hold_time = 0.5
stop_speed = 0.01
"""


def test_monitor_table_takes_every_policy_key(tmp_path, capsys):
    from dataclasses import fields

    from dualarm.cli import main
    from dualarm.monitor import StiffnessPolicy

    path = tmp_path / "combined.toml"
    path.write_text(COMBINED, encoding="utf-8")
    cfg = load_config(path)
    want = {"kind": "combined", "reaction_time": 0.15, "brake_decel": 3.5, "margin": 0.01,
            "rep_distance": 0.25, "rep_full": 0.04, "rep_force": 80.0,
            "stop_distance": 0.08, "hold_time": 0.5, "stop_speed": 0.01}
    pol = StiffnessPolicy.from_dict(cfg.sections["monitor"])  # what the commands build
    assert pol == StiffnessPolicy(**want)
    assert cfg.monitor.policy == "combined" and cfg.monitor.rep_force == 80.0
    # keys not given keep StiffnessPolicy's defaults
    assert cfg.monitor.rep_damping == StiffnessPolicy().rep_damping == 200.0
    assert main(["config", "--show", "--config", str(path)]) == 0
    shown = tomllib.loads(capsys.readouterr().out)["monitor"]
    assert shown["policy"] == "combined"
    assert {k: shown[k] for k in want if k != "kind"} == {k: v for k, v in want.items()
                                                          if k != "kind"}
    # every key of the policy is a key of [monitor], with the same default
    names = {f.name for f in fields(StiffnessPolicy)} - {"kind"}
    assert names == set(shown) - {"policy"}
    for name in names:
        assert getattr(load_config(None).monitor, name) == getattr(StiffnessPolicy(), name)
    # what --show prints loads back to the same policy
    path.write_text(config_to_toml(cfg), encoding="utf-8")
    assert StiffnessPolicy.from_dict(load_config(path).sections["monitor"]) == pol
    # an implausible value is accepted when the file says so
    path.write_text(COMBINED.replace("hold_time = 0.5", "hold_time = 7200")
                    + '\n', encoding="utf-8")
    with pytest.raises(ValueError, match="hold_time = 7200 s is above"):
        load_config(path)
    path.write_text('allow_out_of_range = ["monitor.hold_time"]\n'
                    + COMBINED.replace("hold_time = 0.5", "hold_time = 7200"),
                    encoding="utf-8")
    assert load_config(path).monitor.hold_time == 7200.0


def test_settings_are_frozen_dataclasses_with_defaults():
    from dataclasses import FrozenInstanceError

    from dualarm.monitor import POLICIES, StiffnessPolicy
    from dualarm.service.server import DEFAULT_TIMEOUT
    from dualarm.sim.controller import ImpedanceGains
    from dualarm.sim.model import ModelSpec
    from dualarm.sim.tester import HandParams

    cfg = load_config(None)
    with pytest.raises(FrozenInstanceError):
        cfg.monitor.k_safe = 1.0  # type: ignore[misc]
    # the defaults are the owning modules' defaults
    pol = StiffnessPolicy()
    assert (cfg.monitor.policy, cfg.monitor.k_safe, cfg.monitor.k_stiff, cfg.monitor.band,
            cfg.monitor.width, cfg.monitor.rate) == (pol.kind, pol.k_safe, pol.k_stiff,
                                                    pol.band, pol.width, pol.rate)
    assert cfg.service.timeout == DEFAULT_TIMEOUT
    h, g, m = HandParams(), ImpedanceGains(), ModelSpec()
    assert (cfg.sim.hand_stiffness, cfg.sim.hand_damping, cfg.sim.hand_f_max) == (
        h.stiffness, h.damping, h.f_max)
    assert (cfg.sim.zeta, cfg.sim.null_damping, cfg.sim.null_stiffness, cfg.sim.tau_home,
            cfg.sim.setpoint) == (g.zeta, g.null_damping, g.null_stiffness, g.tau_home,
                                  g.setpoint)
    assert (cfg.sim.joint_damping, cfg.sim.armature) == (m.joint_damping, m.armature)
    from dualarm.config import MonitorSettings
    from dualarm.sim.options import SIM_KEYS
    assert set(SIM_KEYS) == {f for f in cfg.sim.__dataclass_fields__}
    assert MonitorSettings.__dataclass_fields__["policy"].metadata["key"].choices == POLICIES
    from dualarm.config import SimSettings
    from dualarm.sim.controller import SETPOINT_MODES
    assert SimSettings.__dataclass_fields__["setpoint"].metadata["key"].choices == \
        SETPOINT_MODES


def test_config_show_prints_every_section_with_defaults(tmp_path, capsys):
    from dualarm.cli import main

    path = tmp_path / "c.toml"
    path.write_text("[monitor]\npolicy = \"smooth\"\n", encoding="utf-8")
    assert main(["config", "--show", "--config", str(path)]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data["monitor"]["policy"] == "smooth" and data["monitor"]["k_stiff"] == 3000.0
    assert data["service"]["timeout"] == 0.005 and data["service"]["allow_remote"] is False
    assert data["sim"]["hand_f_max"] == 60.0
    # what it prints loads back to the same thing
    path.write_text(config_to_toml(load_config(path)), encoding="utf-8")
    assert load_config(path).monitor.policy == "smooth"


@pytest.mark.parametrize("text, command", [
    ("[service]\ntimeout = [1]\n", ["monitor", "--duration", "0.1", "--quiet"]),
    ("radius = true\n", ["distance", "--left", "0,0,0,0,0,0,0", "--right", "0,0,0,0,0,0,0"]),
    ('radius = "0.06"\n', ["config"]),
    (MM_DH, ["config"]),
])
def test_cli_unit_mistakes_exit_2_one_line(tmp_path, capsys, text, command):
    from dualarm.cli import main

    path = tmp_path / "user.toml"
    path.write_text(text, encoding="utf-8")
    assert main([*command, "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and str(path) in err


def test_preset_option_and_key():
    from dualarm.geometry.presets import IIWA7_COVERED_RADII

    cfg = load_config(None, preset="iiwa7-covered")
    assert np.allclose(cfg.system.radii, [IIWA7_COVERED_RADII] * 2)
    assert len(cfg.system.pairs) == 15 and cfg.preset == "iiwa7-covered"
    cfg2 = parse_config({"system": {"preset": "iiwa7-covered"}, "threshold": 0.25})
    assert np.allclose(cfg2.system.radii, cfg.system.radii) and cfg2.system.threshold == 0.25
    assert load_config(None, default_preset="paper").system.radius == PAPER.radius


# -- URDF arms and the iiwa14 preset -----------------------------------------------------

def test_urdf_arm_in_a_config_file(tmp_path):
    pytest.importorskip("pybullet_data")
    import shutil

    from dualarm.geometry.presets import iiwa14_urdf

    src = Path(iiwa14_urdf()).parent
    shutil.copytree(src, tmp_path / "kuka_iiwa")
    path = tmp_path / "sys.toml"
    path.write_text('radius = 0.12\npairs = "all"\n\n[left]\nurdf = "kuka_iiwa/model.urdf"\n'
                    'base_link = "lbr_iiwa_link_0"\ntip_link = "lbr_iiwa_link_7"\n',
                    encoding="utf-8")
    cfg = load_config(path)  # relative to the file's folder
    assert cfg.system.left.kind == "urdf" and cfg.system.right.kind == "dh"
    assert cfg.system.left.source["urdf"] == str(tmp_path / "kuka_iiwa" / "model.urdf")
    back = round_trip(cfg)
    assert back.system.left.kind == "urdf"
    q = np.random.default_rng(3).uniform(-1, 1, (5, 7))
    assert np.allclose(back.system.min_distance(q, q).clearance,
                       cfg.system.min_distance(q, q).clearance, atol=1e-12)
    path.write_text('[left]\nurdf = "kuka_iiwa/model.urdf"\nbase_link = "lbr_iiwa_link_0"\n'
                    'tip_link = "nope"\n', encoding="utf-8")
    with pytest.raises(ValueError, match=r"sys\.toml: \[left\]: .*nope"):
        load_config(path)
    path.write_text('[left]\nurdf = "kuka_iiwa/model.urdf"\n', encoding="utf-8")
    with pytest.raises(ValueError, match=r"\[left\] reads a URDF: `base_link` is required"):
        load_config(path)


def test_iiwa14_preset_is_the_fit_of_the_pybullet_urdf():
    pytest.importorskip("pybullet_data")
    from dualarm.geometry.fit import fit_system
    from dualarm.geometry.presets import IIWA14_BASE_LINK, IIWA14_TIP_LINK, iiwa14_urdf, preset

    s = preset("iiwa14").system
    arm = Arm.from_urdf(iiwa14_urdf(), IIWA14_BASE_LINK, IIWA14_TIP_LINK, name="left")
    fit = fit_system(arm)
    assert np.array_equal(s.radii, fit.system.radii)
    assert s.pairs == fit.system.pairs and len(s.pairs) == 15
    assert np.array_equal(s.base_left, PAPER.base_left)
    assert s.threshold == PAPER.threshold
    cfg = load_config(None, preset="iiwa14")
    assert np.array_equal(cfg.system.radii, s.radii) and cfg.preset == "iiwa14"


def test_base_origins_are_not_midway_as_docs_model_says():
    # eqs. 1-2: T_base^L = Rot(Z, -theta) Tran(-L/2, 0, 0), mirrored for the right arm
    L, th = 0.3341, math.radians(45.0)
    T_l, T_r = paper_base_transforms()
    want = np.array([L / 2 * math.cos(th), L / 2 * math.sin(th), 0.0])
    np.testing.assert_allclose(T_l[:3, 3], want * [-1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(T_r[:3, 3], want, atol=1e-12)
    assert round(float(want[0]), 3) == 0.118
    text = (ROOT / "docs" / "concepts" / "model.md").read_text("utf-8")
    assert "(∓0.118, 0.118, 0) m in O_base" in text
    assert "origin midway between the two robot bases" not in text




@pytest.mark.parametrize("name", ["paper", "iiwa7-covered", "iiwa7-links", "iiwa14",
                                  "iiwa14-links"])
def test_what_config_show_prints_reads_back_as_the_same_system_bit_for_bit(tmp_path, name):
    # `dualarm config --show > system.toml` then `--config system.toml`: the same preset
    from dualarm.geometry.presets import preset
    from dualarm.logs.system import log_system

    system = preset(name).system
    path = tmp_path / "system.toml"
    path.write_text(config_to_toml(system), encoding="utf-8")
    back = log_system(load_config(path).system)
    assert back.digest == log_system(system).digest
    assert back.name == name


def test_degrees_read_back_within_one_ulp_of_the_radians_and_the_rest_exactly():
    # a degree value is a double too: about 9 % of arbitrary radians have no degree value
    # whose radians are the same bits; the nearest is written (presets' angles are exact)
    from dualarm import Arm

    rng = np.random.default_rng(7)
    arm = Arm.from_dh(d=PAPER.left.d, a=PAPER.left.a, alpha=rng.uniform(-3, 3, 7),
                      theta_offset=rng.uniform(-1, 1, 7), lower=rng.uniform(-3, -1, 7),
                      upper=rng.uniform(1, 3, 7), name="left")
    system = PAPER.replace(left=arm, base_left=PAPER.base_left * (1 + 1e-16))
    back = round_trip(system).system
    for key in ("alpha", "theta_offset", "lower", "upper"):
        want = getattr(arm, key)
        assert np.all(np.abs(getattr(back.left, key) - want) <= np.spacing(np.abs(want))), key
    assert np.array_equal(back.left.d, arm.d) and np.array_equal(back.left.a, arm.a)
    assert np.array_equal(back.base_left, system.base_left)


def test_a_saved_preset_is_named_in_a_process_that_has_not_built_it(tmp_path):
    # naming builds only the presets made of the same model and arms (presets_like)
    import subprocess
    import sys

    from dualarm.geometry.presets import PRESETS, preset, presets_like

    for name in PRESETS:
        system = preset(name).system
        joints = None if system.left.kind != "urdf" else system.left.joint_names
        assert name in presets_like(system.model, joints), name
        (tmp_path / f"{name}.toml").write_text(config_to_toml(system), encoding="utf-8")
    code = ("import sys\nfrom dualarm.config import load_config\n"
            "from dualarm.logs.system import log_system\n"
            "for p in sys.argv[1:]:\n    print(log_system(load_config(p).system).name)\n")
    files = [str(tmp_path / f"{n}.toml") for n in PRESETS]
    r = subprocess.run([sys.executable, "-c", code, *files], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == list(PRESETS)


def test_a_config_that_is_not_utf8_names_the_file_and_line(tmp_path):
    path = tmp_path / "b.toml"
    path.write_bytes(b"[system]\nthreshold = 0.2 # \xff\n")
    with pytest.raises(ValueError, match=r"b\.toml:2: not UTF-8 text \(byte 0xff\)"):
        load_config(path)


def test_config_refuses_a_misspelt_waiver_a_bad_listen_and_limits_beyond_a_turn(tmp_path):
    cases = (('allow_out_of_range = ["radiuss"]\n', r"allow_out_of_range names no key: "
                                                    r"\['radiuss'\]"),
             ('[service]\nlisten = "nohost"\n', r"\[service\] listen expects HOST:PORT"),
             ('[service]\nlisten = "127.0.0.1:99999"\n', r"port in 0\.\.65535"),
             ("[left]\nlower_deg = [-700, -120, -170, -120, -170, -120, -175]\n",
              r"\[left\] lower_deg: 700 deg is beyond the plausible ±360 deg"))
    for k, (text, match) in enumerate(cases):
        path = tmp_path / f"c{k}.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_config(path)
    ok = tmp_path / "ok.toml"
    ok.write_text('allow_out_of_range = ["left", "service.timeout"]\n'
                  "[left]\nlower_deg = [-700, -120, -170, -120, -170, -120, -175]\n"
                  '[service]\nlisten = "[::1]:0"\n')
    assert load_config(ok).system.left.lower[0] == pytest.approx(math.radians(-700))


def test_link_capsules_with_unit_mistakes_are_refused(tmp_path):
    """A per-link file's [[links.*]] radius of 0.007 (for 0.07) or 99 (mm), a segment end in
    mm, and per-link keys on a key-segment system: one line each; the waiver "links"
    accepts the link values, and a file that needs it is written with it."""
    from dualarm.geometry.presets import preset

    system = preset("iiwa7-links").system
    text = config_to_toml(Config(system=system, preset="iiwa7-links"))
    at = text.index('link = "handle"')
    r = text.index("radius = ", at)
    end = text.index("\n", r)

    def write(name, body):
        path = tmp_path / name
        path.write_text(body, encoding="utf-8")
        return path

    small = write("small.toml", text[:r] + "radius = 0.007" + text[end:])
    with pytest.raises(ValueError, match=r"\[\[links\.left\]\] #\d+ \(handle\) radius = "
                                         r"0\.007 m is below the plausible 0\.02 m"):
        load_config(small)
    big = write("big.toml", text[:r] + "radius = 99.0" + text[end:])
    with pytest.raises(ValueError, match=r"the left link 'handle': radius 99 m is above the "
                                         r"plausible 0\.5 m .*add \"links\" to "
                                         r"allow_out_of_range"):
        load_config(big)
    s = text.index("start = [", at)
    far = write("far.toml", text[:s] + "start = [0.0, 0.0, -73.5]" +
                text[text.index("\n", s):])
    with pytest.raises(ValueError, match=r"the left link 'handle': segment end 73\.5 m from "
                                         r"its frame is beyond"):
        load_config(far)
    waived = write("waived.toml", 'allow_out_of_range = ["links"]\n' +
                   text[:r] + "radius = 0.007" + text[end:])
    cfg = load_config(waived)
    assert min(c.radius for c in cfg.system.links[0]) == 0.007
    again = write("again.toml", config_to_toml(cfg))
    assert load_config(again).system.links[0][-1].radius == cfg.system.links[0][-1].radius
    for key in ("refine_band = 0.2", "skip_pairs = []"):
        with pytest.raises(ValueError, match=rf"{key.split()[0]} belongs to the per-link "
                                             "model; this system has key segments"):
            load_config(write("ks.toml", key + "\n"))


def test_a_shown_urdf_system_names_the_same_file_from_anywhere(tmp_path, monkeypatch):
    """A relative `urdf` is read from the file's folder; what config --show writes of it
    is absolute, so the written file loads the same robot from any folder (a path relative
    to the working directory would be read relative to the written file's folder: a missing
    file, or another URDF)."""
    import shutil

    pybullet_data = pytest.importorskip("pybullet_data")
    from dualarm.logs import log_system

    shutil.copytree(Path(pybullet_data.getDataPath()) / "kuka_iiwa", tmp_path / "kuka")
    (tmp_path / "sub" / "sub").mkdir(parents=True)
    (tmp_path / "sub" / "rel.toml").write_text(
        '[left]\nurdf = "../kuka/model.urdf"\nbase_link = "lbr_iiwa_link_0"\n'
        'tip_link = "lbr_iiwa_link_7"\n', encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    cfg = load_config("sub/rel.toml")
    shown = tmp_path / "sub" / "shown.toml"
    shown.write_text(config_to_toml(cfg), encoding="utf-8")
    assert f'urdf = "{tmp_path / "kuka" / "model.urdf"}"' in shown.read_text()
    monkeypatch.chdir(tmp_path / "sub" / "sub")
    back = load_config(shown)
    assert log_system(back.system).digest == log_system(cfg.system).digest


def test_one_mounting_angle_can_be_waived_alone(tmp_path):
    """A real tilt of 5 deg reads like radians in a degree key: "mounting.tilt_deg" accepts
    it and still checks L (millimetres)."""
    path = tmp_path / "m.toml"
    path.write_text("[mounting]\ntilt_deg = 5\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r'radians in a degree key\? .*"mounting\.tilt_deg", '
                                         r"this angle alone, if 5 deg is meant"):
        load_config(path)
    path.write_text('allow_out_of_range = ["mounting.tilt_deg"]\n[mounting]\ntilt_deg = 5\n',
                    encoding="utf-8")
    tilted = load_config(path).system
    assert tilted.base_left[2, 2] == pytest.approx(math.cos(math.radians(5)))
    path.write_text('allow_out_of_range = ["mounting.tilt_deg"]\n[mounting]\ntilt_deg = 5\n'
                    "L = 334\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"\[mounting\] L = 334 m is above the plausible 5 m"):
        load_config(path)


def test_the_fault_hold_has_one_bound_that_no_waiver_lifts(tmp_path):
    """A monitor never runs with a fault hold its own log could not be replayed with: 10 s
    in the file (waived or not), the flag, the monitor and the record."""
    from dualarm.monitor import MAX_FAULT_HOLD, CollisionMonitor, settings_record

    path = tmp_path / "h.toml"
    path.write_text('allow_out_of_range = ["service.fault_hold"]\n[service]\nfault_hold = 60\n',
                    encoding="utf-8")
    with pytest.raises(ValueError, match=r"\[service\] fault_hold = 60 s is above the largest "
                                         r"fault hold, 10 s"):
        load_config(path)
    assert MAX_FAULT_HOLD == 10.0
    system = DualArmSystem.paper()
    with pytest.raises(ValueError, match=r"`fault_hold` to be a number in \[0, 10\] s"):
        CollisionMonitor(system, fault_hold=60.0)
    with pytest.raises(ValueError, match=r"in \[0, 10\] s"):
        settings_record("paper", 250.0)
    assert CollisionMonitor(system, fault_hold=10.0).fault_hold == 10.0


def test_limits_the_wrong_way_round_and_a_byte_order_mark_are_named(tmp_path):
    path = tmp_path / "l.toml"
    path.write_text("[left]\nlower_deg = [10, -120, -170, -120, -170, -120, -175]\n"
                    "upper_deg = [-10, 120, 170, 120, 170, 120, 175]\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"\[left\] lower_deg and upper_deg: joint 1 has "
                                         r"lower 10 deg above upper -10 deg"):
        load_config(path)
    path.write_bytes(b"\xef\xbb\xbfradius = 0.1\n")
    with pytest.raises(ValueError, match=r"starts with a UTF-8 byte-order mark .* save it as "
                                         r"UTF-8 without one"):
        load_config(path)
