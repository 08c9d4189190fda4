"""Arm.from_urdf: FK of every link against yourdfpy's own scene graph, key points against
axis intersections solved independently, synthetic URDFs for exact cases, bad input."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

pytest.importorskip("yourdfpy")
trimesh = pytest.importorskip("trimesh")
pybullet_data = pytest.importorskip("pybullet_data")

import yourdfpy  # noqa: E402

from dualarm import Arm  # noqa: E402

DATA = pybullet_data.getDataPath()
IIWA14 = os.path.join(DATA, "kuka_iiwa", "model.urdf")
PANDA = os.path.join(DATA, "franka_panda", "panda.urdf")
PANDA_DIRS = (os.path.join(DATA, "franka_panda"),)


def iiwa14() -> Arm:
    return Arm.from_urdf(IIWA14, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name="iiwa14")


def panda() -> Arm:
    return Arm.from_urdf(PANDA, "panda_link0", "panda_hand", package_dirs=PANDA_DIRS,
                         name="panda")


def reference(path: str):
    return yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=False,
                              load_collision_meshes=False)


def random_q(arm: Arm, rng, k: int) -> np.ndarray:
    lo = np.where(np.isfinite(arm.lower), arm.lower, -math.pi)
    up = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
    return rng.uniform(lo, up, size=(k, arm.n_joints))


def check_against_yourdfpy(arm: Arm, path: str, base: str, rng, k: int = 10,
                           moving=()) -> None:
    """Every link's pose equals yourdfpy's, but the links that move off the chain (rigid in
    their parent's frame, ``moving``)."""
    ref = reference(path)
    qs = random_q(arm, rng, k)
    poses = arm.link_poses(qs)
    for q, P in zip(qs, poses, strict=True):
        ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        for lk, T in zip(arm.links, P, strict=True):
            if lk.name in moving:
                continue
            want = ref.get_transform(frame_to=lk.name, frame_from=base)
            np.testing.assert_allclose(T, want, atol=1e-12, err_msg=lk.name)


def line_meet(p1, u1, p2, u2) -> np.ndarray:
    """Midpoint of the closest points of two lines, by least squares (independent of
    dualarm's closed form)."""
    st, *_ = np.linalg.lstsq(np.stack([u1, -u2], axis=1), p2 - p1, rcond=None)
    return 0.5 * ((p1 + st[0] * u1) + (p2 + st[1] * u2))


def joint_axis(ref, joint: str, base: str):
    """Axis line of URDF joint ``joint`` in the base link frame: (point, unit direction)."""
    j = ref.joint_map[joint]
    T = ref.get_transform(frame_to=j.child, frame_from=base)
    u = T[:3, :3] @ (np.asarray(j.axis) / np.linalg.norm(j.axis))
    return T[:3, 3], u


# -- third-party robots ---------------------------------------------------------------------
def test_iiwa14_fk_every_link_matches_yourdfpy():
    arm = iiwa14()
    assert arm.n_joints == 7
    assert arm.joint_types == ("revolute",) * 7
    assert [lk.name for lk in arm.links] == [f"lbr_iiwa_link_{i}" for i in range(8)]
    np.testing.assert_allclose(arm.upper[:2], [2.96705972839, 2.09439510239])
    check_against_yourdfpy(arm, IIWA14, "lbr_iiwa_link_0", np.random.default_rng(70))


def test_panda_fk_every_link_matches_yourdfpy():
    arm = panda()
    assert arm.n_joints == 7
    names = [lk.name for lk in arm.links]
    # link8, the hand and the grasp target hang on fixed joints; the fingers move off the
    # chain: each is one link rigid in the hand's frame, swept over its joint's range
    assert {"panda_link8", "panda_hand", "panda_grasptarget"} <= set(names)
    fingers = {"panda_leftfinger", "panda_rightfinger"}
    assert fingers <= set(names)
    np.testing.assert_array_equal(arm.lower[3:5], [-3.1416, -2.9671])  # as in the file
    check_against_yourdfpy(arm, PANDA, "panda_link0", np.random.default_rng(71),
                           moving=fingers)
    # the tip frame (frames[n + 1] with the identity tool) is the hand
    ref = reference(PANDA)
    q = random_q(arm, np.random.default_rng(72), 1)[0]
    ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    np.testing.assert_allclose(arm.end_effector(q),
                               ref.get_transform("panda_hand", "panda_link0"), atol=1e-12)


def test_panda_fingers_are_inside_their_swept_link_at_every_opening():
    """The fingers' collision meshes, posed by yourdfpy at openings across their range
    (0..0.04 m) and random arm configurations, lie inside the swept link's mesh."""
    from scipy.spatial import ConvexHull

    arm = panda()
    ref = reference(PANDA)
    rng = np.random.default_rng(74)

    def finger_vertices(finger: str) -> np.ndarray:   # in the finger's frame, m
        col = ref.link_map[finger].collisions[0]
        mesh = trimesh.load(os.path.join(DATA, "franka_panda",
                                         col.geometry.mesh.filename[len("package://"):]),
                            force="mesh", process=False)
        C = np.eye(4) if col.origin is None else np.asarray(col.origin)
        return np.asarray(mesh.vertices) @ C[:3, :3].T + C[:3, 3]

    for finger, joint in (("panda_leftfinger", "panda_finger_joint1"),
                          ("panda_rightfinger", "panda_finger_joint2")):
        k = [lk.name for lk in arm.links].index(finger)
        V_swept = arm.links[k].meshes[0][0]
        Vf = finger_vertices(finger)
        for q in random_q(arm, rng, 3):
            P = arm.link_poses(q)[k]
            eq = ConvexHull(V_swept @ P[:3, :3].T + P[:3, 3]).equations
            for opening in np.linspace(0.0, 0.04, 5):
                ref.update_cfg({**dict(zip(arm.joint_names, q, strict=True)),
                                joint: opening})
                T = ref.get_transform(frame_to=finger, frame_from="panda_link0")
                pts = Vf @ T[:3, :3].T + T[:3, 3]
                assert np.max(pts @ eq[:, :3].T + eq[:, 3]) <= 1e-9, (finger, opening)
    # outside the range the finger leaves the swept link: the check can fail
    ref.update_cfg({**dict(zip(arm.joint_names, np.zeros(7), strict=True)),
                    "panda_finger_joint1": 0.08})
    T = ref.get_transform(frame_to="panda_leftfinger", frame_from="panda_link0")
    k = [lk.name for lk in arm.links].index("panda_leftfinger")
    P = arm.link_poses(np.zeros(7))[k]
    eq = ConvexHull(arm.links[k].meshes[0][0] @ P[:3, :3].T + P[:3, 3]).equations
    pts = finger_vertices("panda_leftfinger") @ T[:3, :3].T + T[:3, 3]
    assert np.max(pts @ eq[:, :3].T + eq[:, 3]) > 1e-3


@pytest.mark.parametrize("which", ["iiwa14", "panda"])
def test_default_key_points_are_axis_meets(which):
    arm, path, base, prefix = ((iiwa14(), IIWA14, "lbr_iiwa_link_0", "lbr_iiwa_joint_")
                               if which == "iiwa14" else
                               (panda(), PANDA, "panda_link0", "panda_joint"))
    ref = reference(path)
    rng = np.random.default_rng(73)
    for q in random_q(arm, rng, 5):
        ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        kp = arm.key_points(q)
        axes = [joint_axis(ref, f"{prefix}{i}", base) for i in range(1, 8)]
        p, u = axes[0]
        np.testing.assert_allclose(kp[0], p - (p @ u) * u, atol=1e-12)  # nearest base origin
        for k, (a, b) in enumerate(((0, 1), (2, 3), (4, 5))):
            np.testing.assert_allclose(kp[k + 1], line_meet(*axes[a], *axes[b]), atol=1e-9)
        tip = "lbr_iiwa_link_7" if which == "iiwa14" else "panda_hand"
        np.testing.assert_allclose(kp[4], ref.get_transform(tip, base)[:3, 3], atol=1e-12)


def test_iiwa14_key_points_on_the_centre_line():
    arm = iiwa14()
    kp0 = arm.key_points(np.zeros(7))
    # the axes meet (to the precision of the file's 1.57079632679 rad) on the centre line
    np.testing.assert_allclose(kp0[:, :2], 0.0, atol=1e-10)
    np.testing.assert_allclose(kp0[:, 2], [0.0, 0.36, 0.78, 1.18, 1.261], atol=1e-10)
    # and for any q, B, C, D lie on both of their joints' axes (distance from each line)
    ref = reference(IIWA14)
    for q in random_q(arm, np.random.default_rng(74), 5):
        ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        kp = arm.key_points(q)
        for k, pair in enumerate(((1, 2), (3, 4), (5, 6))):
            for j in pair:
                p, u = joint_axis(ref, f"lbr_iiwa_joint_{j}", "lbr_iiwa_link_0")
                w = kp[k + 1] - p
                assert np.linalg.norm(w - (w @ u) * u) < 1e-9


def test_collision_meshes_in_link_frame():
    arm = iiwa14()
    for lk in arm.links:
        assert len(lk.meshes) == 1
        V, F = lk.meshes[0]
        assert V.dtype == np.float64 and F.dtype == np.int64 and F.shape[1] == 3
        assert V.shape[0] > 100 and F.max() < V.shape[0]
    # the same vertices trimesh reads from the file (the collision origin is identity here)
    raw = trimesh.load(os.path.join(DATA, "kuka_iiwa", "meshes", "link_3.stl"), force="mesh",
                       process=False)
    np.testing.assert_array_equal(arm.links[3].meshes[0][0], raw.vertices)


def test_key_links_choose_points():
    arm = Arm.from_urdf(IIWA14, "lbr_iiwa_link_0", "lbr_iiwa_link_7",
                        key_links=["lbr_iiwa_link_0", "lbr_iiwa_link_2", "lbr_iiwa_link_4",
                                   ("lbr_iiwa_link_6", (0.0, 0.0, 0.01)), "lbr_iiwa_link_7"])
    ref = reference(IIWA14)
    q = random_q(arm, np.random.default_rng(75), 1)[0]
    ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    kp = arm.key_points(q)
    for k, ln in enumerate(("lbr_iiwa_link_0", "lbr_iiwa_link_2", "lbr_iiwa_link_4")):
        np.testing.assert_allclose(kp[k], ref.get_transform(ln, "lbr_iiwa_link_0")[:3, 3],
                                   atol=1e-12)
    T6 = ref.get_transform("lbr_iiwa_link_6", "lbr_iiwa_link_0")
    np.testing.assert_allclose(kp[3], (T6 @ [0, 0, 0.01, 1])[:3], atol=1e-12)


def test_to_dict_round_trip_urdf_and_dh():
    arm = Arm.from_urdf(PANDA, "panda_link0", "panda_hand", package_dirs=PANDA_DIRS,
                        key_links=["panda_link0", "panda_link2", "panda_link4",
                                   ("panda_link6", (0.01, 0, 0)), "panda_hand"],
                        tool=np.diag([1.0, 1.0, 1.0, 1.0]), name="left")
    d = arm.to_dict()
    assert d["urdf"] == PANDA and d["base_link"] == "panda_link0"
    arm2 = Arm.from_dict(d)
    q = random_q(arm, np.random.default_rng(76), 3)
    assert np.array_equal(arm.key_points(q), arm2.key_points(q))
    assert arm2.name == "left" and arm2.key_frames == arm.key_frames
    chain = Arm.from_chain(origins=arm.origins, axes=arm.axes, lower=arm.lower,
                           upper=arm.upper, key_frames=arm.key_frames,
                           key_offsets=arm.key_offsets)
    chain2 = Arm.from_dict(chain.to_dict())
    assert np.array_equal(chain.key_points(q), chain2.key_points(q))
    assert np.array_equal(chain.key_points(q), arm.key_points(q))


# -- synthetic URDFs ------------------------------------------------------------------------
def _joint(name, typ, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 0 1", limit=True):
    lim = '<limit lower="-2" upper="2" effort="1" velocity="1"/>' if limit else ""
    ax = f'<axis xyz="{axis}"/>' if typ != "fixed" else ""
    return (f'<joint name="{name}" type="{typ}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>{ax}{lim}</joint>')


def _write(tmp_path, body: str, links, name="robot.urdf") -> str:
    text = '<?xml version="1.0"?><robot name="t">'
    for ln, geo in links:
        text += f'<link name="{ln}">{geo}</link>'
    text += body + "</robot>"
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _mesh_file(tmp_path, fname="box.stl"):
    m = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    m.export(tmp_path / fname)
    return m


def synthetic(tmp_path):
    """6 movable joints (one prismatic), fixed joints in between and after, offset axes,
    every kind of collision geometry."""
    _mesh_file(tmp_path)
    col_mesh = ('<collision><origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/>'
                '<geometry><mesh filename="box.stl" scale="2 1 1"/></geometry></collision>')
    col_box = '<collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>'
    col_cyl = ('<collision><geometry><cylinder radius="0.05" length="0.2"/></geometry>'
               '</collision>')
    col_sph = '<collision><geometry><sphere radius="0.04"/></geometry></collision>'
    links = [("base", col_box), ("l1", col_mesh), ("l1b", ""), ("l2", col_cyl), ("l3", ""),
             ("l4", col_sph), ("l5", ""), ("l6", ""), ("tipmount", ""), ("tip", col_box),
             ("side", col_sph)]
    body = "".join([
        _joint("j1", "revolute", "base", "l1", xyz="0 0 0.3", axis="0 0 1"),
        _joint("f1", "fixed", "l1", "l1b", xyz="0.05 0 0.1", rpy="0.3 0 0"),
        _joint("j2", "continuous", "l1b", "l2", xyz="0 0.02 0", rpy="1.5707963267948966 0 0",
               axis="0 0 1", limit=False),
        _joint("j3", "prismatic", "l2", "l3", xyz="0 0 0.2", axis="0 0.6 0.8"),
        _joint("j4", "revolute", "l3", "l4", xyz="0.03 0 0.1", rpy="0 0.4 0", axis="1 0 0"),
        _joint("j5", "revolute", "l4", "l5", xyz="0 0 0.25", axis="0 0 1"),
        _joint("j6", "revolute", "l5", "l6", xyz="0 0 0.05", axis="0 1 1"),
        _joint("f2", "fixed", "l6", "tipmount", xyz="0 0 0.1"),
        _joint("f3", "fixed", "tipmount", "tip", xyz="0 0 0.05", rpy="0 0 0.2"),
        _joint("f4", "fixed", "l3", "side", xyz="0.1 0 0"),
    ])
    return _write(tmp_path, body, links)


def test_synthetic_chain_matches_yourdfpy(tmp_path):
    path = synthetic(tmp_path)
    arm = Arm.from_urdf(path, "base", "tip")
    assert arm.n_joints == 6
    assert arm.joint_types == ("revolute", "revolute", "prismatic", "revolute", "revolute",
                               "revolute")
    assert arm.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")
    assert np.isinf(arm.upper[1]) and np.isinf(arm.lower[1])  # continuous
    assert {lk.name for lk in arm.links} == {"base", "l1", "l1b", "l2", "l3", "l4", "l5",
                                             "l6", "tipmount", "tip", "side"}
    check_against_yourdfpy(arm, path, "base", np.random.default_rng(77))
    ref = reference(path)
    q = random_q(arm, np.random.default_rng(78), 1)[0]
    ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
    np.testing.assert_allclose(arm.end_effector(q), ref.get_transform("tip", "base"),
                               atol=1e-12)
    # prismatic: moving j3 by dx moves l3 by dx along its (normalised) axis
    q2 = q.copy()
    q2[2] += 0.1
    P1, P2 = arm.link_poses(q), arm.link_poses(q2)
    i3 = [lk.name for lk in arm.links].index("l3")
    ax = P1[i3][:3, :3] @ np.array([0, 0.6, 0.8])
    np.testing.assert_allclose(P2[i3][:3, 3] - P1[i3][:3, 3], 0.1 * ax, atol=1e-12)
    np.testing.assert_allclose(P2[i3][:3, :3], P1[i3][:3, :3], atol=1e-12)


def test_synthetic_meshes_exact(tmp_path):
    path = synthetic(tmp_path)
    arm = Arm.from_urdf(path, "base", "tip")
    by = {lk.name: lk for lk in arm.links}
    raw = trimesh.load(tmp_path / "box.stl", force="mesh", process=False)  # float32 STL
    V = by["l1"].meshes[0][0]
    # scale (2, 1, 1) then the collision origin: Rz(pi/2), + (0.1, 0, 0)
    want = np.asarray(raw.vertices) * [2, 1, 1]
    want = want @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float).T + [0.1, 0, 0]
    np.testing.assert_allclose(V, want, atol=1e-15)
    np.testing.assert_allclose(np.ptp(V, axis=0), [0.2, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(np.abs(by["base"].meshes[0][0]).max(axis=0), 0.05)
    Vc = by["l2"].meshes[0][0]
    assert np.linalg.norm(Vc[:, :2], axis=1).max() == pytest.approx(0.05)
    assert np.abs(Vc[:, 2]).max() == pytest.approx(0.1)
    assert np.linalg.norm(by["l4"].meshes[0][0], axis=1) == pytest.approx(0.04)
    assert by["l1b"].meshes == () and by["side"].frame == by["l3"].frame


def test_synthetic_default_key_points_offset_axes(tmp_path):
    path = synthetic(tmp_path)
    arm = Arm.from_urdf(path, "base", "tip")
    ref = reference(path)
    for q in random_q(arm, np.random.default_rng(79), 5):
        ref.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        kp = arm.key_points(q)
        axes = [joint_axis(ref, f"j{i}", "base") for i in range(1, 7)]
        p, u = axes[0]
        np.testing.assert_allclose(kp[0], p - (p @ u) * u, atol=1e-12)
        for k, (a, b) in enumerate(((0, 1), (2, 3), (4, 5))):
            np.testing.assert_allclose(kp[k + 1], line_meet(*axes[a], *axes[b]), atol=1e-9)
        np.testing.assert_allclose(kp[4], ref.get_transform("tip", "base")[:3, 3], atol=1e-12)


def test_parallel_axes_key_point(tmp_path):
    links = [(f"l{i}", "") for i in range(8)]
    joints = [_joint(f"j{i}", "revolute", f"l{i - 1}", f"l{i}", xyz="0.1 0 0.2")
              for i in range(1, 8)]
    path = _write(tmp_path, "".join(joints), links)
    arm = Arm.from_urdf(path, "l0", "l7")
    # all axes parallel (z): B = midpoint of the joint 1 and joint 2 origins
    kp = arm.key_points(np.zeros(7))
    np.testing.assert_allclose(kp[1], [0.15, 0, 0.3], atol=1e-15)
    np.testing.assert_allclose(kp[0], [0.1, 0.0, 0.0], atol=1e-15)  # on joint 1's axis


# -- bad input ------------------------------------------------------------------------------
def test_unknown_links(tmp_path):
    path = synthetic(tmp_path)
    with pytest.raises(ValueError, match=r"robot\.urdf: base_link 'nope' is not a link"):
        Arm.from_urdf(path, "nope", "tip")
    with pytest.raises(ValueError, match=r"robot\.urdf: tip_link 'tp' is not a link"):
        Arm.from_urdf(path, "base", "tp")
    with pytest.raises(ValueError, match=r"no such URDF file"):
        Arm.from_urdf(tmp_path / "missing.urdf", "base", "tip")


def test_not_a_serial_chain(tmp_path):
    path = synthetic(tmp_path)
    # "side" hangs off l3, "tip" is on another branch: side does not descend from tip
    with pytest.raises(ValueError, match=r"robot\.urdf: no serial chain from base_link 'tip' "
                                         r"to tip_link 'side'"):
        Arm.from_urdf(path, "tip", "side")
    with pytest.raises(ValueError, match=r"no serial chain"):
        Arm.from_urdf(path, "l4", "l2")


@pytest.mark.parametrize("typ", ["floating", "planar"])
def test_unsupported_joint_type(tmp_path, typ):
    links = [(f"l{i}", "") for i in range(8)]
    joints = [_joint(f"j{i}", typ if i == 4 else "revolute", f"l{i - 1}", f"l{i}",
                     xyz="0 0 0.1") for i in range(1, 8)]
    path = _write(tmp_path, "".join(joints), links)
    with pytest.raises(ValueError, match=rf"robot\.urdf: joint 'j4' has type '{typ}'"):
        Arm.from_urdf(path, "l0", "l7")


def test_missing_and_empty_mesh(tmp_path):
    links = [(f"l{i}", "") for i in range(8)]
    joints = "".join(_joint(f"j{i}", "revolute", f"l{i - 1}", f"l{i}", xyz="0 0 0.1")
                     for i in range(1, 8))
    links[3] = ("l3", '<collision><geometry><mesh filename="nothere.stl"/></geometry>'
                      '</collision>')
    path = _write(tmp_path, joints, links)
    with pytest.raises(ValueError, match=r"robot\.urdf: link 'l3' collision 0: mesh file "
                                         r"'nothere.stl' not found"):
        Arm.from_urdf(path, "l0", "l7")
    (tmp_path / "empty.obj").write_text("# no vertices\n")
    links[3] = ("l3", '<collision><geometry><mesh filename="empty.obj"/></geometry>'
                      '</collision>')
    path = _write(tmp_path, joints, links)
    with pytest.raises(ValueError, match=r"robot\.urdf: link 'l3' collision 0: mesh .*"
                                         r"empty\.obj' has no vertices"):
        Arm.from_urdf(path, "l0", "l7")
    links[3] = ("l3", '<collision><geometry><mesh filename="package://pk/m.stl"/>'
                      '</geometry></collision>')
    path = _write(tmp_path, joints, links)
    with pytest.raises(ValueError, match=r"package:// is resolved from `package_dirs`"):
        Arm.from_urdf(path, "l0", "l7")
    # and found once package_dirs points at it
    (tmp_path / "pk").mkdir()
    _mesh_file(tmp_path / "pk", "m.stl")
    arm = Arm.from_urdf(path, "l0", "l7", package_dirs=[tmp_path])
    assert np.unique(arm.links[3].meshes[0][0], axis=0).shape == (8, 3)
    arm = Arm.from_urdf(path, "l0", "l7", package_dirs=[tmp_path / "pk"])
    assert np.unique(arm.links[3].meshes[0][0], axis=0).shape == (8, 3)


def test_short_chain_needs_key_links(tmp_path):
    path = synthetic(tmp_path)
    with pytest.raises(ValueError, match=r"has 3 movable joints; the default key points "
                                         r"need 6 or more: pass `key_links`"):
        Arm.from_urdf(path, "base", "l3")
    arm = Arm.from_urdf(path, "base", "l3", key_links=["base", "l1", "l1b", "l2", "l3"])
    assert arm.key_frames == (0, 1, 1, 2, 3)
    with pytest.raises(ValueError, match=r"key_links\[2\] link 'l5' is not on the chain"):
        Arm.from_urdf(path, "base", "l3", key_links=["base", "l1", "l5", "l2", "l3"])
    with pytest.raises(ValueError, match=r"Expected `key_links` to have 5 entries"):
        Arm.from_urdf(path, "base", "l3", key_links=["base"])


def test_unparsable_urdf(tmp_path):
    p = tmp_path / "bad.urdf"
    p.write_text("this is not XML")
    with pytest.raises(ValueError, match=r"bad\.urdf: not a URDF file"):
        Arm.from_urdf(p, "a", "b")


def test_a_file_that_is_not_a_urdf_is_one_line(tmp_path, capfd):
    for name, data in (("cube.obj", b"v 0 0 0\nv 1 0 0\nf 1 2 1\n"),
                       ("note.xml", b"<?xml version='1.0'?><notes/>")):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(ValueError, match=r"not a URDF file \(an XML document with a "
                                             r"<robot> element\)"):
            Arm.from_urdf(path, "a", "b")
    assert capfd.readouterr().err == ""     # the parser printed nothing


def test_a_cut_urdf_is_refused_not_recovered(tmp_path, capfd):
    """A URDF cut before its last link's collision: yourdfpy's parser would recover and
    drop that geometry (a fit would then not cover it)."""
    from pathlib import Path

    text = Path(IIWA14).read_text()
    cut = text[: text.rindex("<collision>")]
    p = tmp_path / "cut.urdf"
    p.write_text(cut)
    with pytest.raises(ValueError, match=r"cut\.urdf: not well-formed XML .*a cut or damaged"):
        Arm.from_urdf(p, "lbr_iiwa_link_0", "lbr_iiwa_link_7")
    assert capfd.readouterr().err == ""


def test_a_revolute_joint_without_limit_is_refused_not_unlimited(tmp_path):
    """URDF requires <limit> on revolute and prismatic joints (an unlimited one is
    "continuous"): read as unlimited, the joint-limit faults of that joint were off."""
    _mesh_file(tmp_path)
    links = [("base", ""), ("l1", ""), ("l2", "")]
    body = (_joint("j1", "revolute", "base", "l1", limit=False)
            + _joint("j2", "revolute", "l1", "l2"))
    path = _write(tmp_path, body, links)
    with pytest.raises(ValueError, match=r"revolute joint 'j1' has no <limit>"):
        Arm.from_urdf(path, "base", "l2", key_links=["base", "l1", "l1", "l2", "l2"])
    # lower / upper left out default to 0, as the specification says
    body = ('<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
            '<axis xyz="0 0 1"/><limit upper="1" effort="1" velocity="1"/></joint>'
            + _joint("j2", "revolute", "l1", "l2"))
    arm = Arm.from_urdf(_write(tmp_path, body, links, name="b.urdf"), "base", "l2",
                        key_links=["base", "l1", "l1", "l2", "l2"])
    assert arm.lower[0] == 0.0 and arm.upper[0] == 1.0


def test_a_urdf_reached_through_a_symbolic_link_finds_its_meshes(tmp_path):
    link = tmp_path / "robot.urdf"
    link.symlink_to(IIWA14)
    arm = Arm.from_urdf(link, "lbr_iiwa_link_0", "lbr_iiwa_link_7")
    assert arm.has_meshes and arm.n_joints == 7


def test_links_behind_a_revolute_joint_off_the_chain_are_bounded_and_floating_refused(
        tmp_path):
    """A link behind a revolute joint off the chain (a finger that turns) is covered by a
    cube that contains it at every angle; a floating joint there is refused."""
    _mesh_file(tmp_path)
    col = '<collision><geometry><box size="0.02 0.02 0.1"/></geometry></collision>'
    links = [("base", ""), ("l1", ""), ("l2", ""), ("finger", col)]
    chain = (_joint("j1", "revolute", "base", "l1", xyz="0 0 0.3")
             + _joint("j2", "revolute", "l1", "l2", xyz="0 0 0.3", axis="1 0 0"))
    path = _write(tmp_path, chain + _joint("jf", "revolute", "l2", "finger",
                                           xyz="0 0.05 0.1", axis="1 0 0"), links)
    arm = Arm.from_urdf(path, "base", "l2", key_links=["base", "l1", "l1", "l2", "l2"])
    k = [lk.name for lk in arm.links].index("finger")
    lk = arm.links[k]
    assert lk.covers.startswith("bounded for every position of 'jf'") and lk.frame == 2
    lo, hi = lk.meshes[0][0].min(axis=0), lk.meshes[0][0].max(axis=0)
    ref = reference(path)
    box = np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01)
                    for z in (-0.05, 0.05)])
    for angle in np.linspace(-2, 2, 9):     # the finger's corners in l2's frame
        ref.update_cfg({"j1": 0.0, "j2": 0.0, "jf": angle})
        T = ref.get_transform(frame_to="finger", frame_from="l2")
        pts = box @ T[:3, :3].T + T[:3, 3]
        assert np.all(pts >= lo - 1e-12) and np.all(pts <= hi + 1e-12), angle
    text = chain + ('<joint name="jf" type="floating"><parent link="l2"/>'
                    '<child link="finger"/></joint>')
    with pytest.raises(ValueError, match="joint 'jf' below the chain is floating"):
        Arm.from_urdf(_write(tmp_path, text, links, name="f.urdf"), "base", "l2",
                      key_links=["base", "l1", "l1", "l2", "l2"])
