"""The per-link model fitted to collision meshes (dualarm.geometry.links): every hull vertex
inside its link's capsule for random configurations and inside its polytope (up to the
slack), never an over-estimate against coal on the LBR iiwa 14 and Panda of pybullet_data
and on the LBR iiwa 7 meshes of ../shared/data, the fit/validate commands, and the stored
per-link presets equal to a fit of their meshes (in one file, so the fits are made once)."""

from __future__ import annotations

import functools
import math
import os
import tomllib

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
pybullet_data = pytest.importorskip("pybullet_data")
pytest.importorskip("coal")

from dualarm import Arm  # noqa: E402
from dualarm.geometry.fit import link_hull_points, point_segment_distance  # noqa: E402
from dualarm.geometry.links import (  # noqa: E402
    fit_capsule,
    fit_links,
    fit_links_system,
    outer_polytope,
    polytope_distance,
)
from tests.support import SHARED_DATA  # noqa: E402

DATA = pybullet_data.getDataPath()
IIWA14 = os.path.join(DATA, "kuka_iiwa", "model.urdf")
PANDA = os.path.join(DATA, "franka_panda", "panda.urdf")
IIWA7 = SHARED_DATA / "lbr_iiwa7" / "iiwa7.urdf"


def _arm(which: str, name: str) -> Arm:
    if which == "iiwa14":
        return Arm.from_urdf(IIWA14, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name=name)
    if which == "panda":
        return Arm.from_urdf(PANDA, "panda_link0", "panda_link8", name=name,
                             package_dirs=(os.path.join(DATA, "franka_panda"),))
    if not IIWA7.is_file():
        pytest.skip(f"the LBR iiwa 7 meshes are absent: {IIWA7}")
    return Arm.from_urdf(str(IIWA7), "lbr_link_0", "lbr_link_ee", name=name)


@functools.cache
def arms(which: str) -> tuple[Arm, Arm]:
    return _arm(which, "left"), _arm(which, "right")


@functools.cache
def fitted(which: str):
    left, right = arms(which)
    return fit_links_system(left, right, key_segments=False)


ROBOTS = ("iiwa14", "panda", "iiwa7")


def test_capsule_radius_is_the_exact_largest_distance():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(300, 3)) * (0.05, 0.05, 0.2)
    a, b, r = fit_capsule(X, epsilon=0.0)
    assert r == pytest.approx(float(point_segment_distance(X, a, b).max()), abs=0)
    # an elongated cloud gets a long segment, not a sphere
    assert np.linalg.norm(b - a) > 0.3
    # one point: a sphere of radius epsilon around it
    a, b, r = fit_capsule(X[:1], epsilon=1e-6)
    assert np.array_equal(a, b) and r == 1e-6
    with pytest.raises(ValueError, match=r"shape \(V, 3\)"):
        fit_capsule(np.zeros((0, 3)))


def _line_capsule_every_point(X, c, u, grid=48):
    """The capsule search's grid evaluated at every point and radius (no shortcut)."""
    w = X - c
    t = w @ u
    rho2 = np.maximum(np.einsum("ij,ij->i", w, w) - t * t, 0.0)
    rmin = math.sqrt(float(rho2.max()))
    span = max(float(t.max() - t.min()), 1e-9)
    rs = rmin + (np.linspace(0.0, 1.0, grid) ** 2) * 0.75 * span
    s = np.sqrt(np.maximum(rs[:, None] ** 2 - rho2[None], 0.0))
    t0 = (t[None] + s).min(axis=1)
    t1 = (t[None] - s).max(axis=1)
    vol = math.pi * rs ** 2 * (np.maximum(t1 - t0, 0.0) + 4.0 * rs / 3.0)
    k = int(np.argmin(vol))
    return float(vol[k]), float(rs[k]), float(t0[k]), float(t1[k])


def test_the_capsule_search_shortcuts_are_exact():
    """The compiled radius grid skips points and radii that cannot matter: the same
    volume, radius and ends, bit for bit, as evaluating all of them (also with ties in t
    and a single point)."""
    from dualarm.geometry.links import _line_capsule

    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(1, 400))
        X = rng.normal(size=(n, 3)) * rng.uniform(0.01, 0.3, 3)
        if trial % 3 == 0:
            X = np.round(X, 2)  # many equal projections
        c = X.mean(axis=0) + rng.normal(size=3) * 0.02
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        for grid in (48, 400):
            assert _line_capsule(X, c, u, grid) == _line_capsule_every_point(X, c, u, grid)


def test_outer_polytope_contains_the_points_and_keeps_its_size():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(2000, 3)) * (0.05, 0.08, 0.15)
    for k in (8, 16, 64):
        W, slack = outer_polytope(X, max_vertices=k)
        assert len(W) <= k and slack < 1e-12
        # every point inside (a point's distance to the polytope, GJK's upper bound)
        worst = max(polytope_distance(x[None], W)[1] for x in X[::7])
        assert worst <= slack + 1e-12
    small = X[:6]
    W, slack = outer_polytope(small, max_vertices=64)  # few vertices: the hull itself
    assert slack == 0.0 and len(W) <= 6
    with pytest.raises(ValueError, match="max_vertices"):
        outer_polytope(X, max_vertices=4)
    flat = np.column_stack([rng.normal(size=(100, 2)), np.zeros(100)])  # a planar mesh
    W, slack = outer_polytope(flat, max_vertices=16)
    assert slack == 0.0 and len(W) == 100


@pytest.mark.parametrize("which", ROBOTS)
def test_every_hull_vertex_is_inside_its_capsule_and_polytope(which):
    left, _ = arms(which)
    caps = {c.link: c for c in fitted(which).left}
    rng = np.random.default_rng(3)
    # the capsule is fixed in its link's frame, so any configuration tests the same
    # containment; 50 random ones catch a wrong frame or transform
    q = rng.uniform(left.lower, left.upper, (50, left.n_joints))
    poses = left.link_poses(q)  # (k, L, 4, 4): from the arm's own kinematics
    frames = left.frames(q)
    n_checked = 0
    for li, link in enumerate(left.links):
        X = link_hull_points(link)  # in the link's chain frame
        if link.name not in caps:
            assert len(X) == 0
            continue
        c = caps[link.name]
        v = np.concatenate([m[0] for m in link.meshes])  # the raw mesh, link frame
        w = np.einsum("kij,vj->kvi", poses[:, li, :3, :3], v) + poses[:, li, None, :3, 3]
        F = frames[:, c.frame]
        a = np.einsum("kij,j->ki", F[:, :3, :3], c.start) + F[:, :3, 3]
        b = np.einsum("kij,j->ki", F[:, :3, :3], c.end) + F[:, :3, 3]
        d = point_segment_distance(w, a[:, None], b[:, None])
        assert float(d.max()) <= c.radius, (link.name, float(d.max()) - c.radius)
        # the polytope holds the hull (static: both are in the link's chain frame)
        worst = max(polytope_distance(x[None], c.hull)[1] for x in X[::3])
        assert worst <= c.hull_slack, (link.name, worst)
        n_checked += 1
    assert n_checked >= 7


@pytest.mark.parametrize("which", ROBOTS)
def test_per_link_dc_never_over_estimates_the_mesh_distance(which):
    from dualarm.geometry.validate import validate

    fit = fitted(which)
    for system in (fit.system, fit.system.replace(refine_band=0.0)):
        rep = validate(system, samples=150, seed=11)
        assert rep.model == "per-link"
        assert rep.over == 0, (which, rep.worst_over)
        assert rep.worst_over <= 0.0
        assert 0 <= rep.false_stiffening_far <= rep.false_stiffening <= 1
    # the constant distance of the links fixed to the two bases is their mesh distance's
    # lower bound
    assert fit.base_clearance <= rep.base_group_min + 1e-9


def test_fixed_hulls_only_give_frame_zero_polytopes():
    left, _ = arms("iiwa14")
    caps = fit_links(left, hulls="fixed")
    assert [c.hull is not None for c in caps] == [c.frame == 0 for c in caps]
    assert all(c.hull is None for c in fit_links(left, hulls="none"))
    with pytest.raises(ValueError, match="hulls"):
        fit_links(left, hulls="some")


def test_fit_links_needs_meshes():
    from dualarm.model.paper import iiwa7

    with pytest.raises(ValueError, match="no link geometry"):
        fit_links(iiwa7())


def test_cli_fit_per_link_by_default_then_distance_and_validate(tmp_path, capsys):
    from dualarm.cli import main

    out = tmp_path / "links.toml"
    assert main(["fit", IIWA14, "--base-link", "lbr_iiwa_link_0", "--tip-link",
                 "lbr_iiwa_link_7", "--hull-vertices", "32",
                 "--refine-band", "0.05", "--handle", "0.06,0.05", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| left | lbr_iiwa_link_4 | 4 | CD |" in text
    assert "handle: link 'handle' in frame 8 (the tip link lbr_iiwa_link_7), z 0 .. 0.06 m, " \
           "radius 0.05 m" in text
    data = tomllib.loads(out.read_text())
    assert data["model"] == "per-link" and data["refine_band"] == 0.05
    head = out.read_text().splitlines()[0]  # the command that writes the same file
    assert head.startswith(f"# fitted by `dualarm fit {IIWA14} --base-link lbr_iiwa_link_0 "
                           "--tip-link lbr_iiwa_link_7 --model per-link --hulls all "
                           "--hull-vertices 32 --refine-band 0.05 --skip-pairs none "
                           "--handle 0.06,0.05 --out FILE`")
    assert len(data["links"]["left"]) == 9 and len(data["links"]["left"][0]["hull"]) <= 32
    assert data["links"]["right"][-1] == {"link": "handle", "frame": 8, "start": [0, 0, 0],
                                          "end": [0, 0, 0.06], "radius": 0.05, "segment": 3}
    # never replaced without --overwrite
    assert main(["fit", IIWA14, "--base-link", "lbr_iiwa_link_0", "--tip-link",
                 "lbr_iiwa_link_7", "--model", "per-link", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["distance", "--config", str(out), "--left", "0,0.5,0,-1,0,1,0",
                 "--right", "0,0.5,0,-1,0,1,0", "--json"]) == 0
    import json

    got = json.loads(capsys.readouterr().out)
    assert got["model"] == "per-link" and got["link_pair"].endswith("'")
    vdir = tmp_path / "val"
    assert main(["validate", "--config", str(out), "--samples", "40", "--out",
                 str(vdir)]) == 0
    md = (vdir / "validate.md").read_text()
    assert "false stiffening" in md
    # how it was made: the command, when, where
    assert md.splitlines()[-1].startswith(f"`dualarm validate --config {out} --samples 40 "
                                          "--seed 0 --out DIR` — ")
    assert " UTC, " in md.splitlines()[-1] and "CPUs, load " in md.splitlines()[-1]
    assert (vdir / "validate.png").stat().st_size > 1000
    assert main(["validate", "--config", str(out), "--samples", "5", "--out",
                 str(vdir)]) == 2
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize(("extra", "match"), [
    (["--refine-band", "-1"], "--refine-band must be >= 0"),
    (["--refine-band", "wide"], "--refine-band must be a number"),
    (["--hull-vertices", "3"], "--hull-vertices must be >= 8"),
    (["--handle", "0.07"], "--handle: expected LENGTH,RADIUS"),
    (["--handle", "0.07,wide"], "--handle: expected LENGTH,RADIUS"),
    (["--handle", "0,0.1"], "--handle: LENGTH and RADIUS must be finite numbers > 0"),
    (["--handle", "0.07,inf"], "--handle: LENGTH and RADIUS must be finite numbers > 0"),
    (["--model", "key-segments", "--handle", "0.07,0.1"], "--handle needs --model per-link"),
])
def test_cli_fit_bad_options(tmp_path, capsys, extra, match):
    from dualarm.cli import main

    argv = ["fit", IIWA14, "--base-link", "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7",
            "--model", "per-link", "--out", str(tmp_path / "x.toml"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_cli_validate_carries_a_preset_model_onto_the_urdf_chain(tmp_path, capsys):
    from dualarm.cli import main

    # Table 1's arms are not the iiwa 14's: a one-line error, exit 2
    assert main(["validate", "--preset", "iiwa7-links", "--urdf", IIWA14, "--base-link",
                 "lbr_iiwa_link_0", "--tip-link", "lbr_iiwa_link_7", "--samples", "5"]) == 2
    err = capsys.readouterr().err
    assert "--urdf: the two arms' kinematics differ" in err and err.count("\n") == 1
    if not IIWA7.is_file():
        pytest.skip(f"the LBR iiwa 7 meshes are absent: {IIWA7}")
    assert main(["validate", "--preset", "iiwa7-links", "--urdf", str(IIWA7), "--base-link",
                 "lbr_link_0", "--tip-link", "lbr_link_ee", "--samples", "60"]) == 0
    assert "CONSERVATIVE" in capsys.readouterr().out


def test_the_default_preset_never_over_estimates_the_lbr_iiwa7_meshes(capsys, lbr_iiwa7_urdf):
    """The default system (iiwa7-covered: Table 1's key segments with covering radii) on
    the LBR iiwa 7 R800's own collision meshes: dc never above coal's exact distance."""
    from dualarm.cli import main
    from dualarm.geometry.presets import DEFAULT_PRESET

    code = main(["validate", "--preset", DEFAULT_PRESET, "--urdf", str(lbr_iiwa7_urdf),
                 "--base-link",
                 "lbr_link_0", "--tip-link", "lbr_link_ee", "--samples", "200", "--seed", "7"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "CONSERVATIVE" in out and "configurations: 200" in out, out
    assert "dc > true distance: 0 (0.00 %)" in out, out
    assert "on the system's own arms (its chain, tool and key points" in out, out


def test_validate_judges_with_the_monitors_dc(lbr_iiwa7_urdf):
    """validate --urdf on the same robot keeps the system's arms (Table 1, its tool to E)
    and only carries the URDF's meshes onto their chain frames: the meshes sit where the
    URDF puts them, and dc is the monitor's dc, bit for bit."""
    from dualarm.geometry.links import carry_meshes
    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.geometry.validate import validate

    system = preset(DEFAULT_PRESET).system
    urdf_left, urdf_right = arms("iiwa7")
    left = carry_meshes(urdf_left, system.left)
    right = carry_meshes(urdf_right, system.right)
    assert np.array_equal(left.tool, system.left.tool) and left.links
    rng = np.random.default_rng(4)
    q = rng.uniform(system.left.lower, system.left.upper, (40, 7))
    np.testing.assert_allclose(left.link_poses(q), urdf_left.link_poses(q), rtol=0, atol=1e-12)
    judged = system.replace(left=left, right=right)
    qr = rng.uniform(system.right.lower, system.right.upper, (40, 7))
    rep = validate(judged, q_left=q, q_right=qr)
    assert np.array_equal(rep.dc, system.min_distance(q, qr).clearance)
    assert rep.over == 0
    # E is 0.2 m beyond frame 7 on Table 1's arms, at the flange on the URDF's chain
    assert not np.allclose(urdf_left.tool, system.left.tool) or \
        not np.allclose(urdf_left.frames(q)[:, 8], system.left.frames(q)[:, 8])
    with pytest.raises(ValueError, match="kinematics differ"):
        carry_meshes(arms("iiwa14")[0], system.left)


# -- per-link presets: stored fits -----------------------------------------------------------

def _same_links(a, b, atol=1e-12):
    assert [c.link for c in a] == [c.link for c in b]
    for x, y in zip(a, b, strict=True):
        assert (x.frame, x.segment) == (y.frame, y.segment)
        np.testing.assert_allclose([*x.start, *x.end, x.radius], [*y.start, *y.end, y.radius],
                                   rtol=0, atol=atol)
        np.testing.assert_allclose(x.hull, y.hull, rtol=0, atol=atol)
        assert x.hull_slack == pytest.approx(y.hull_slack, abs=atol)


def test_iiwa14_links_preset_is_its_stored_fit():
    pytest.importorskip("pybullet_data")
    pytest.importorskip("yourdfpy")
    from dualarm.geometry.presets import fit_preset_links, preset, preset_links

    s = preset("iiwa14-links").system
    assert s.model == "per-link" and s.refine_band == 0.1 and len(s.element_pairs) == 63
    assert s.links[0] is s.links[1]
    _same_links(s.links[0], preset_links("iiwa14-links"), atol=0)
    _same_links(fit_preset_links("iiwa14-links"), s.links[0])


def test_iiwa7_links_preset_is_the_fit_of_the_lbr_iiwa7_meshes(lbr_iiwa7_urdf):
    urdf = lbr_iiwa7_urdf
    pytest.importorskip("yourdfpy")
    from dualarm import DualArmSystem
    from dualarm.geometry.links import fit_links, handle_link, transfer_links
    from dualarm.geometry.presets import (
        IIWA7_HANDLE_RADIUS,
        PRESET_FIT,
        PRESET_LINKS,
        preset,
        preset_links,
    )
    from dualarm.model.paper import iiwa7

    s = preset("iiwa7-links").system
    assert s.left.kind == "dh" and np.array_equal(s.base_left,
                                                  DualArmSystem.paper().base_left)
    spec = PRESET_LINKS["iiwa7-links"]
    left = Arm.from_urdf(str(urdf), spec["base_link"], spec["tip_link"], name="left")
    right = Arm.from_urdf(str(urdf), spec["base_link"], spec["tip_link"], name="right")
    # one fit of the meshes (what fit_preset_links does, its tail spelled out): carried
    # onto Table 1's chain frames it is the stored data; the preset is that fit and, on
    # top of it, the handle (no mesh)
    caps = fit_links(left, **PRESET_FIT)
    _same_links(transfer_links(caps, left, iiwa7(name="left")), preset_links("iiwa7-links"))
    *fitted_links, handle = s.links[0]
    _same_links(preset_links("iiwa7-links"), fitted_links, atol=0)
    assert handle.link == "handle" and handle.hull is None
    # the same model on the URDF's own chain (its kinematics are Table 1's): the same dc;
    # its tip link lbr_link_ee is 0.126 m beyond frame 7 (the mesh's flange face 0.1265 m),
    # so the handle is z 0.0005 .. 0.074 m there: within what `dualarm fit --handle
    # 0.074,0.099` adds
    (h,) = transfer_links((handle,), iiwa7(name="left"), left)
    np.testing.assert_allclose([*h.start, *h.end], [0, 0, 0.0005, 0, 0, 0.074], atol=1e-12)
    wider = handle_link(left, length=0.074, radius=IIWA7_HANDLE_RADIUS)
    assert wider.frame == h.frame and wider.start[2] <= h.start[2]
    assert wider.end[2] == pytest.approx(h.end[2], abs=1e-12)
    caps = (*caps, h)
    on_urdf = s.replace(left=left, right=right, links=(caps, caps))
    rng = np.random.default_rng(8)
    ql = rng.uniform(s.left.lower, s.left.upper, (300, 7))
    qr = rng.uniform(s.right.lower, s.right.upper, (300, 7))
    np.testing.assert_allclose(on_urdf.min_distance(ql, qr).clearance,
                               s.min_distance(ql, qr).clearance, rtol=0, atol=2e-6)
