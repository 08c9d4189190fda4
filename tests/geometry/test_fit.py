"""Radii fitted to collision meshes (dualarm.geometry.fit): exact synthetic cases, containment of
every vertex for random configurations (pybullet_data iiwa 14 and Panda), and the coal
check of dc against the true mesh distance."""

from __future__ import annotations

import functools
import math
import os
import tomllib

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
pybullet_data = pytest.importorskip("pybullet_data")

from dualarm import Arm, DualArmSystem  # noqa: E402
from dualarm.geometry.fit import (  # noqa: E402
    SEGMENTS,
    fit_radii,
    fit_system,
    point_segment_distance,
    segment_frames,
)

DATA = pybullet_data.getDataPath()
IIWA = os.path.join(DATA, "kuka_iiwa", "model.urdf")
PANDA = os.path.join(DATA, "franka_panda", "panda.urdf")


@functools.cache
def iiwa14(name: str = "left") -> Arm:
    return Arm.from_urdf(IIWA, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name=name)


#: key points at link origins on the joint axes: every segment is fixed in some frame
PANDA_KEYS = ("panda_link0", "panda_link2", "panda_link4", "panda_link5", "panda_link8")


@functools.cache
def panda(name: str = "left", keys: bool = False) -> Arm:
    return Arm.from_urdf(PANDA, "panda_link0", "panda_link8", name=name,
                         key_links=PANDA_KEYS if keys else None,
                         package_dirs=(os.path.join(DATA, "franka_panda"),))


def make(which: str, name: str) -> Arm:
    return {"iiwa14": iiwa14, "panda": panda,
            "panda-keys": functools.partial(panda, keys=True)}[which](name)


@functools.cache
def fitted_arm(which: str):
    return fit_radii(make(which, "left"))


@functools.cache
def fitted(which: str):
    return fit_system(make(which, "left"), make(which, "right"))


def random_q(arm: Arm, rng, k: int) -> np.ndarray:
    return rng.uniform(arm.lower, arm.upper, (k, arm.n_joints))


def worst_excess(arm: Arm, fit, q: np.ndarray) -> float:
    """max over configurations, links and mesh hull vertices of (distance to the covering
    segment - its radius), from the arm's own forward kinematics (not the fit's frames)."""
    kp = arm.key_points(q)  # (k, 5, 3)
    poses = arm.link_poses(q)  # (k, L, 4, 4)
    by_name = {lf.link: lf for lf in fit.links}
    worst = -math.inf
    for li, link in enumerate(arm.links):
        if link.name not in by_name:
            assert not any(len(v) for v, _f in link.meshes)
            continue
        s = by_name[link.name].segment
        # the capsule is convex: it holds the mesh iff it holds the hull's vertices (trimesh)
        v = np.concatenate([m[0] for m in link.meshes])
        if len(v) > 4:
            v = trimesh.convex.convex_hull(v).vertices
        w = np.einsum("kij,vj->kvi", poses[:, li, :3, :3], v) + poses[:, li, None, :3, 3]
        d = point_segment_distance(w, kp[:, None, s], kp[:, None, s + 1])
        worst = max(worst, float((d - fit.radii[s]).max()))
    return worst


# -- synthetic URDFs with exact answers ---------------------------------------------------

def _obj(tmp_path, name: str, vertices, faces) -> str:
    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, float), faces=np.asarray(faces),
                           process=False)
    path = tmp_path / name
    mesh.export(path, file_type="obj")
    return name


def _box(tmp_path, name, centre, extents) -> str:
    m = trimesh.creation.box(extents=extents)
    return _obj(tmp_path, name, m.vertices + np.asarray(centre), m.faces)


def _joint(name, parent, child, xyz, axis, lo=-2.0, hi=2.0, typ="revolute"):
    ax = f'<axis xyz="{axis}"/>' if typ != "fixed" else ""
    lim = (f'<limit lower="{lo}" upper="{hi}" effort="1" velocity="1"/>'
           if typ != "fixed" else "")
    return (f'<joint name="{name}" type="{typ}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="0 0 0"/>{ax}{lim}</joint>')


#: the farthest base vertex from AB (the z axis from A = 0 to B = (0, 0, 0.3)): exactly 0.1
BASE_TRIANGLE = [(0.1, 0.0, 0.05), (-0.05, 0.0, 0.02), (0.0, 0.03, 0.01)]


def synthetic(tmp_path) -> str:
    """6 revolute joints; joint 4's origin is 0.05 m off joint 3's axis (C then lies off
    it, so BC is fixed in frame 3 only and link 2 is one joint away from it)."""
    meshes = {
        "base": _obj(tmp_path, "base.obj", BASE_TRIANGLE, [(0, 1, 2)]),
        "l1": _box(tmp_path, "l1.obj", (0.05, 0.0, 0.1), (0.04, 0.04, 0.04)),
        "l2": _box(tmp_path, "l2.obj", (0.04, 0.0, 0.15), (0.03, 0.03, 0.1)),
        "l3": _box(tmp_path, "l3.obj", (0.0, 0.0, 0.15), (0.06, 0.06, 0.2)),
        "l4": _box(tmp_path, "l4.obj", (0.0, 0.0, 0.15), (0.05, 0.05, 0.2)),
        "l5": _box(tmp_path, "l5.obj", (0.0, 0.0, 0.1), (0.05, 0.05, 0.1)),
        "l6": _box(tmp_path, "l6.obj", (0.0, 0.0, 0.05), (0.04, 0.04, 0.05)),
    }
    text = '<?xml version="1.0"?><robot name="t">'
    for ln, fn in meshes.items():
        text += (f'<link name="{ln}"><collision><geometry><mesh filename="{fn}"/></geometry>'
                 "</collision></link>")
    text += '<link name="tool"/>'
    text += "".join([
        _joint("j1", "base", "l1", "0 0 0.1", "0 0 1"),
        _joint("j2", "l1", "l2", "0 0 0.2", "0 1 0", -1.0, 1.5),
        _joint("j3", "l2", "l3", "0 0 0.3", "0 0 1", -0.5, 1.0),
        _joint("j4", "l3", "l4", "0.05 0 0.3", "0 1 0"),
        _joint("j5", "l4", "l5", "-0.05 0 0.3", "0 0 1"),
        _joint("j6", "l5", "l6", "0 0 0.2", "0 1 0"),
        _joint("f", "l6", "tool", "0 0 0.1", "", typ="fixed"),
    ])
    path = tmp_path / "robot.urdf"
    path.write_text(text + "</robot>", encoding="utf-8")
    return str(path)


@pytest.fixture
def synth(tmp_path) -> Arm:
    return Arm.from_urdf(synthetic(tmp_path), "base", "tool", name="left")


def test_segment_frames_follow_the_axes(synth):
    frames = [sorted(f) for f in segment_frames(synth)]
    # A, B on joint 1's axis; B also on joints 2 and 3's; C off joint 3's axis
    assert frames[0] == [0, 1] and frames[1] == [3]
    assert frames[3] == [6, 7]


def test_vertex_exactly_at_the_fitted_radius(synth):
    fit = fit_radii(synth)
    base = next(lf for lf in fit.links if lf.link == "base")
    assert base.segment == 0 and base.how == "fixed in frame 0"
    assert base.radius == pytest.approx(0.1, abs=1e-12)
    assert fit.radii[0] == pytest.approx(0.1 + fit.epsilon, abs=1e-12)
    assert fit.margin(base) == pytest.approx(fit.epsilon, abs=1e-12)


def test_link_turning_about_its_own_segment(synth):
    """Link 1 turns about joint 1, whose axis is AB: its vertex distances are the same for
    every angle, and the fit is exactly the largest (corner (0.07, 0.02) from the axis)."""
    fit = fit_radii(synth)
    l1 = next(lf for lf in fit.links if lf.link == "l1")
    assert l1.segment == 0 and l1.how == "fixed in frame 1"
    assert l1.radius == pytest.approx(math.hypot(0.07, 0.02), abs=1e-12)
    q = np.zeros((721, 6))
    q[:, 0] = np.linspace(synth.lower[0], synth.upper[0], 721)
    kp = synth.key_points(q)
    li = [lk.name for lk in synth.links].index("l1")
    P = synth.link_poses(q)[:, li]
    v = synth.links[li].meshes[0][0]
    w = np.einsum("kij,vj->kvi", P[:, :3, :3], v) + P[:, None, :3, 3]
    d = point_segment_distance(w, kp[:, None, 0], kp[:, None, 1]).max(axis=1)
    assert np.allclose(d, l1.radius, atol=1e-12)


def test_link_one_joint_away_bound_is_tight_and_sound(synth):
    """Link 2 is one joint from both AB (joint 2) and BC (joint 3): the fit's bound is at
    least the brute-force maximum over the joint range and at most rho*h/2 above it."""
    fit = fit_radii(synth, step=math.radians(1.0))
    l2 = next(lf for lf in fit.links if lf.link == "l2")
    assert l2.how.startswith("turns about joint")
    assert set(l2.candidates) == {0, 1}
    li = [lk.name for lk in synth.links].index("l2")
    v = synth.links[li].meshes[0][0]
    for s, joint in ((0, 1), (1, 2)):  # AB moves with joint 2, BC with joint 3
        q = np.zeros((20001, 6))
        q[:, joint] = np.linspace(synth.lower[joint], synth.upper[joint], 20001)
        kp = synth.key_points(q)
        P = synth.link_poses(q)[:, li]
        w = np.einsum("kij,vj->kvi", P[:, :3, :3], v) + P[:, None, :3, 3]
        brute = point_segment_distance(w, kp[:, None, s], kp[:, None, s + 1]).max()
        # the vertices' largest distance from the moving joint's axis (link-2 frame):
        # joint 2: the y axis through the origin; joint 3: the z axis through (0, 0, 0.3)
        rho = (np.hypot(v[:, 0], v[:, 2]) if joint == 1 else np.hypot(v[:, 0], v[:, 1])).max()
        bound = l2.candidates[s]
        assert brute - 1e-9 <= bound <= brute + rho * math.radians(1.0) / 2 + 1e-9, SEGMENTS[s]
    assert l2.radius == min(l2.candidates.values())


def test_synthetic_random_configurations_are_contained(synth):
    fit = fit_radii(synth)
    q = random_q(synth, np.random.default_rng(1), 500)
    assert worst_excess(synth, fit, q) <= 0.0


def test_fit_needs_meshes():
    dh = DualArmSystem.paper().left
    with pytest.raises(ValueError, match="has no link geometry"):
        fit_radii(dh)


# -- third-party robots: pybullet_data LBR iiwa 14 and Franka Panda -----------------------

@pytest.mark.parametrize("which", ["iiwa14", "panda", "panda-keys"])
def test_fit_contains_every_vertex_on_random_configurations(which):
    fit = fitted_arm(which)
    arm = make(which, "left")
    q = random_q(arm, np.random.default_rng(2), 500)
    worst = worst_excess(arm, fit, q)
    assert worst <= 0.0
    # ... and a fixed-frame link's farthest vertex is exactly at its needed radius, so the
    # worst excess over these configurations is within a few mm of 0 (not loose)
    assert worst > -0.005


def test_iiwa14_fit_values():
    fit = fitted_arm("iiwa14")
    # the links reach 0.09 - 0.15 m from the centre line
    assert np.all((fit.radii > 0.05) & (fit.radii < 0.16))
    assert [SEGMENTS[lf.segment] for lf in fit.links] == ["AB", "AB", "BC", "BC", "CD", "CD",
                                                         "DE", "DE"]
    assert all(lf.how.startswith("fixed") for lf in fit.links)
    for s in range(4):
        assert fit.radii[s] == pytest.approx(
            max(lf.radius for lf in fit.links if lf.segment == s) + fit.epsilon, abs=1e-15)


# -- validation against coal --------------------------------------------------------------

coal = pytest.importorskip("coal")


def test_fit_system_pairs_and_base_clearance():
    fit = fitted("iiwa14")
    assert np.array_equal(fit.left.radii, fit.right.radii)
    assert np.array_equal(fit.system.radii, [fit.left.radii, fit.right.radii])
    assert fit.system.pairs == DualArmSystem.paper(pairs="all").pairs
    # on the paper mounting the bases are 0.236 m apart: the AB capsules (r = 0.150 m, the
    # base link) overlap, which fit reports
    assert fit.base_overlap and fit.base_clearance == pytest.approx(0.236 - 0.300, abs=0.002)
    # the AB-A'B' clearance is constant: check it at random configurations
    from dualarm.distance.segment import segment_distance

    rng = np.random.default_rng(6)
    kp = fit.system.key_points(random_q(iiwa14(), rng, 20), random_q(iiwa14(), rng, 20))
    d = segment_distance(kp[0][:, 0], kp[0][:, 1], kp[1][:, 0], kp[1][:, 1])[0]
    assert np.allclose(d - fit.left.radii[0] - fit.right.radii[0], fit.base_clearance,
                       atol=1e-12)


def test_panda_key_links_tighten_the_fit():
    loose, tight = fitted_arm("panda"), fitted_arm("panda-keys")
    assert loose.radii[2] == 0.0  # default key points: CD is fixed in no frame
    assert tight.radii.max() < 0.16 < loose.radii.max()
    assert any(lf.how.startswith("turns about joint") for lf in tight.links)


@pytest.mark.parametrize("which", ["iiwa14", "panda-keys"])
def test_validate_fitted_model_never_over_estimates(which):
    from dualarm.geometry.validate import validate

    fit = fitted(which)
    rep = validate(fit.system, samples=500, seed=3, fits=(fit.left, fit.right))
    assert rep.n == 500 and rep.over == 0 and rep.worst_over <= 0
    assert np.all(rep.dc <= rep.true + 1e-9)


def test_paper_radius_fails_on_iiwa14_meshes():
    from dualarm.geometry.validate import validate

    fit = fitted("iiwa14")
    paper = fit.system.replace(radius=0.07, pairs="paper")
    rep = validate(paper, samples=300, seed=4, fits=(fit.left, fit.right))
    assert rep.over > 0 and rep.worst_over > 0.01


def test_true_distance_matches_brute_force_coal():
    """The pruned minimum equals the minimum of coal.distance over every link pair."""
    from dualarm.geometry.validate import _covering, _mesh_arm, _set, _true_distance

    fit = fitted("iiwa14")
    s = fit.system
    L = _mesh_arm(s.left, _covering(s.left, fit.left))
    R = _mesh_arm(s.right, _covering(s.right, fit.right))
    rng = np.random.default_rng(5)
    ql, qr = random_q(s.left, rng, 6), random_q(s.right, rng, 6)
    Pl, Pr = L.poses(s.base_left, ql), R.poses(s.base_right, qr)
    for k in range(6):
        want = {False: math.inf, True: math.inf}
        for i in range(len(L.objs)):
            for j in range(len(R.objs)):
                _set(L.objs[i], Pl[k][i])
                _set(R.objs[j], Pr[k][j])
                d = coal.distance(L.objs[i], R.objs[j], coal.DistanceRequest(),
                                  coal.DistanceResult())
                g = bool(L.ab[i] and R.ab[j])
                want[g] = min(want[g], max(d, 0.0))
        got = _true_distance(L, R, Pl[k], Pr[k])
        assert got[0] == pytest.approx(want[False], abs=2e-6)
        assert got[1] == pytest.approx(want[True], abs=2e-6)


def test_property_dc_never_exceeds_the_mesh_distance():
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from dualarm.geometry.validate import validate

    fit = fitted("iiwa14")
    arm = fit.system.left
    unit = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)

    @settings(max_examples=40, deadline=None, derandomize=True)
    @given(unit, unit)
    def check(ul, ur):
        ql = arm.lower + np.array(ul) * (arm.upper - arm.lower)
        qr = arm.lower + np.array(ur) * (arm.upper - arm.lower)
        rep = validate(fit.system, q_left=ql[None], q_right=qr[None],
                       fits=(fit.left, fit.right))
        assert rep.dc[0] <= rep.true[0] + 1e-9

    assert hypothesis  # imported for the decorator
    check()


# -- CLI --------------------------------------------------------------------------------

def test_cli_fit_writes_a_config_that_loads(tmp_path, capsys):
    from dualarm.cli import main
    from dualarm.config import load_config

    out = tmp_path / "iiwa14.toml"
    assert main(["fit", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link",
                 "lbr_iiwa_link_7", "--model", "key-segments", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    text = cap.out
    assert "| left | lbr_iiwa_link_3 | 3 | BC |" in text and "AB-A'B' clearance" in text
    # the overlap warning names the links the AB capsules cover
    assert "the links they cover (lbr_iiwa_link_0, lbr_iiwa_link_1, on both arms)" in cap.err
    data = tomllib.loads(out.read_text())
    assert data["pairs"] == "all" and data["left"]["urdf"] == IIWA
    assert {"monitor", "service", "sim"} <= set(data)
    cfg = load_config(out)
    assert np.allclose(cfg.system.radii, fitted("iiwa14").system.radii)
    # refuses to overwrite
    assert main(["fit", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link",
                 "lbr_iiwa_link_7", "--model", "key-segments", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("argv, match", [
    (["fit", "/nope.urdf", "--base-link", "a", "--tip-link", "b", "--out", "{tmp}/x.toml"],
     "nope.urdf"),
    (["fit", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link", "no_such_link",
      "--out", "{tmp}/x.toml"], "no_such_link"),
    (["fit", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7",
      "--key-links", "a,b", "--out", "{tmp}/x.toml"], "--key-links needs 5"),
    (["fit", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7",
      "--step-deg", "0", "--out", "{tmp}/x.toml"], "--step-deg must be > 0"),
    (["validate", "--samples", "5"], "pass --urdf"),
    (["validate", "--urdf", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link",
      "lbr_iiwa_link_7", "--samples", "0"], "--samples must be >= 1"),
    (["validate", "--urdf", IIWA, "--samples", "5"], "--base-link and --tip-link"),
    (["validate", "--urdf", IIWA, "--base-link", "lbr_iiwa_link_0", "--tip-link",
      "lbr_iiwa_link_7", "--log", "/nope.csv"], "nope.csv"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, argv, match):
    from dualarm.cli import main

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err and "Traceback" not in err


def test_cli_validate_on_a_log(tmp_path, capsys):
    from dualarm.cli import main
    from dualarm.config import Config, config_to_toml
    from dualarm.logs import Q_LEFT, Q_RIGHT

    fit = fitted("iiwa14")
    cfg = tmp_path / "sys.toml"
    cfg.write_text(config_to_toml(Config(system=fit.system)), encoding="utf-8")
    rng = np.random.default_rng(7)
    q = np.hstack([random_q(iiwa14(), rng, 4), random_q(iiwa14(), rng, 4)])
    log = tmp_path / "log.csv"
    rows = [",".join(["t", *Q_LEFT, *Q_RIGHT])]
    rows += [",".join([f"{0.001 * k:.3f}"] + [f"{v:.9f}" for v in q[k]]) for k in range(4)]
    log.write_text("\n".join(rows) + "\n", encoding="utf-8")
    out = tmp_path / "val"
    assert main(["validate", "--config", str(cfg), "--log", str(log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "configurations: 4" in text and "dc > true distance: 0 (0.00 %)" in text
    assert (out / "validate.png").stat().st_size > 1000
    assert "CONSERVATIVE" in (out / "validate.md").read_text()


def test_a_validation_without_close_configurations_says_so_instead_of_nan():
    import math

    from dualarm.geometry.validate import ValidationReport, format_validation

    rep = ValidationReport(n=10, over=0, worst_over=-0.05, n_near=0,
                           conservatism_mean=math.nan, conservatism_p95=math.nan,
                           base_group_min=0.09, throughput=100.0, threshold=0.2,
                           tolerance=1e-9, dc=np.zeros(10), true=np.ones(10))
    text = format_validation(rep, title="t")
    assert "nan" not in text.lower()
    assert "- conservatism and false stiffening: no configuration with dc < df = 0.2 m" in text


def _without_collisions(tmp_path) -> str:
    """The pybullet_data iiwa 14 URDF with every <collision> element removed (its visual
    meshes stay), next to a copy of its mesh folder."""
    import re
    import shutil
    from pathlib import Path

    text = Path(IIWA).read_text(encoding="utf-8")
    text = re.sub(r"<collision>.*?</collision>", "", text, flags=re.S)
    assert "<collision" not in text
    shutil.copytree(os.path.join(DATA, "kuka_iiwa", "meshes"), tmp_path / "meshes")
    path = tmp_path / "nocollision.urdf"
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_a_urdf_without_collision_meshes_is_refused_by_fit_and_validate(tmp_path, capsys):
    # else the key-segment fit gave every radius 0 (a monitor of points) and exit 0
    from dualarm.cli import main
    from dualarm.geometry.fit import fit_system

    urdf = _without_collisions(tmp_path)
    arm = Arm.from_urdf(urdf, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name="left")
    assert arm.links and not arm.has_meshes and iiwa14().has_meshes
    with pytest.raises(ValueError, match="links have no collision meshes"):
        fit_system(arm)
    chain = ["--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7"]
    for model in ("key-segments", "per-link"):
        out = tmp_path / f"{model}.toml"
        assert main(["fit", urdf, *chain, "--model", model, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "no collision meshes" in err and err.count("\n") == 1, err
        assert not out.exists()
    assert main(["validate", "--preset", "paper", "--urdf", urdf, *chain,
                 "--samples", "3"]) == 2
    err = capsys.readouterr().err
    assert "no collision meshes" in err and err.count("\n") == 1, err


def test_a_fit_from_a_relative_urdf_path_reads_back_from_any_folder(tmp_path, monkeypatch,
                                                                   capsys):
    import shutil

    from dualarm.cli import main
    from dualarm.config import load_config

    shutil.copytree(os.path.join(DATA, "kuka_iiwa"), tmp_path / "robot",
                    ignore=shutil.ignore_patterns("*.sdf"))
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    argv = ["fit", "robot/model.urdf", "--base-link", "lbr_iiwa_link_0", "--tip-link",
            "lbr_iiwa_link_7", "--model", "key-segments", "--out", "out/iiwa14.toml"]
    assert main(argv) == 0, capsys.readouterr().err
    assert not (tmp_path / "out" / "iiwa14.toml.part").exists()
    monkeypatch.chdir(tmp_path / "out")
    system = load_config("iiwa14.toml").system
    assert system.left.kind == "urdf" and system.left.has_meshes
    # a directory as --out is refused at once, and nothing is left behind
    monkeypatch.chdir(tmp_path)
    assert main([*argv[:-1], "out"]) == 2
    assert "is a directory, expected a file" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["iiwa14.toml"]


def test_a_per_link_template_gives_the_key_segment_fit_its_mounting_not_its_links():
    # the template's links and left-out pairs name its own arms' links (lbr_link_0 ...)
    from dualarm.geometry.fit import fit_system
    from dualarm.geometry.presets import preset

    template = preset("iiwa7-links").system
    system = fit_system(iiwa14(), template=template).system
    assert system.model == "key-segments"
    assert np.array_equal(system.base_left, template.base_left)
    assert system.threshold == template.threshold


def test_validate_of_a_log_judges_with_the_system_the_log_records(tmp_path, capsys):
    from dualarm.cli import main

    small = os.path.join(os.path.dirname(__file__), "..", "data", "replay_small.csv")
    assert main(["replay", small, "--preset", "iiwa14", "--no-figures", "--out",
                 str(tmp_path / "r")]) == 0
    capsys.readouterr()
    # a log records its arms as chains, without meshes: --urdf gives them
    assert main(["validate", "--log", str(tmp_path / "r" / "replay.csv"), "--urdf", IIWA,
                 "--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7"]) == 0
    out = capsys.readouterr().out
    assert "dualarm validate: system: preset iiwa14 (sha256 24a2ab44c481), recorded in " \
           "replay.csv" in out
    assert "## preset iiwa14 (sha256 24a2ab44c481): CONSERVATIVE" in out


def test_a_fit_of_meshes_in_millimetres_is_refused_not_waived(tmp_path):
    """Meshes read in mm (the iiwa 14's scaled by 1000): the fitted radii are hundreds of
    metres; the fit refuses them as a unit mistake instead of waiving the bound."""
    from pathlib import Path

    from dualarm.geometry.fit import fit_system

    text = Path(DATA, "kuka_iiwa", "model.urdf").read_text()
    mesh_dir = Path(DATA, "kuka_iiwa", "meshes")
    (tmp_path / "mm.urdf").write_text(text.replace(
        '<mesh filename="meshes/', f'<mesh scale="1000 1000 1000" filename="{mesh_dir}/'))
    arm = Arm.from_urdf(tmp_path / "mm.urdf", "lbr_iiwa_link_0", "lbr_iiwa_link_7")
    with pytest.raises(ValueError, match=r"the fit computed values no arm has: .*above the "
                                         r"plausible 0\.5 m.*millimetres"):
        fit_system(arm, step=math.radians(5))


def test_a_urdf_or_mesh_changed_after_the_file_was_written_is_refused(tmp_path):
    """The written file records the SHA-256 of the URDF and its collision mesh files: the
    same files elsewhere load, an edited mesh is refused (radii fitted to the old one
    might not cover it), and deleting the line accepts the change."""
    import shutil
    from pathlib import Path

    from dualarm.config import config_to_toml, load_config

    src = Path(DATA, "kuka_iiwa")
    shutil.copytree(src, tmp_path / "kuka", ignore=shutil.ignore_patterns("*.obj"))
    urdf = tmp_path / "kuka" / "model.urdf"
    arms = [Arm.from_urdf(urdf, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name=n)
            for n in ("left", "right")]
    system = DualArmSystem.paper(left=arms[0], right=arms[1], radius=0.15, pairs="all")
    text = config_to_toml(system)
    assert text.count("geometry_sha256 = ") == 2
    (tmp_path / "a.toml").write_text(text)
    assert load_config(tmp_path / "a.toml").system.left.geometry_sha256() == \
        arms[0].geometry_sha256()
    stl = tmp_path / "kuka" / "meshes" / "link_3.stl"
    stl.write_bytes(stl.read_bytes()[:-50] + bytes(50))   # a vertex moved (0 bytes)
    with pytest.raises(ValueError, match=r"\[left\] the URDF .* or its meshes changed since "
                                         r"this file was written"):
        load_config(tmp_path / "a.toml")
    lines = [ln for ln in text.splitlines() if not ln.startswith("geometry_sha256")]
    (tmp_path / "b.toml").write_text("\n".join(lines) + "\n")
    assert load_config(tmp_path / "b.toml").system.left.n_joints == 7


def test_fit_notes_a_joint_whose_limit_has_no_lower_or_upper(tmp_path, capsys):
    """A `<limit>` with neither lower nor upper on joint 1 of the iiwa 14 reads 0 .. 0 (the
    URDF specification), which fit says aloud: every other angle is out of limits."""
    import re
    from pathlib import Path

    from dualarm.cli import main

    text = Path(DATA, "kuka_iiwa", "model.urdf").read_text()
    mesh_dir = Path(DATA, "kuka_iiwa", "meshes")
    text = text.replace('filename="meshes/', f'filename="{mesh_dir}/')
    j1 = text.index('name="lbr_iiwa_joint_1"')
    lim = re.compile(r"<limit [^>]*/>").search(text, j1)
    text = text[:lim.start()] + '<limit effort="300" velocity="10"/>' + text[lim.end():]
    (tmp_path / "r.urdf").write_text(text)
    code = main(["fit", str(tmp_path / "r.urdf"), "--base-link", "lbr_iiwa_link_0",
                 "--tip-link", "lbr_iiwa_link_7", "--model", "key-segments", "--step-deg",
                 "10", "--out", str(tmp_path / "f.toml")])
    out = capsys.readouterr().out
    assert code == 0 and "joint lbr_iiwa_joint_1 has equal lower and upper limits" in out
