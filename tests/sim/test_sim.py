"""MuJoCo simulation: model geometry, controller kernel, monitor vs contact, logs, CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dualarm import DualArmSystem  # noqa: E402
from dualarm.logs import read_log  # noqa: E402
from dualarm.model.arm import Arm  # noqa: E402
from dualarm.monitor import StiffnessPolicy  # noqa: E402
from dualarm.sim.controller import (  # noqa: E402
    ImpedanceGains,
    _impedance,
    impedance_reference,
)
from dualarm.sim.model import build_mjcf, build_model, segment_bodies  # noqa: E402
from dualarm.sim.motions import MOTIONS, get_motion  # noqa: E402
from dualarm.sim.run import arm_geoms, simulate  # noqa: E402
from dualarm.sim.tester import HandParams  # noqa: E402

SYSTEM = DualArmSystem.paper()
LIM = np.radians([170, 120, 170, 120, 170, 120, 175])


@pytest.fixture(scope="module")
def model():
    return build_model(SYSTEM)


def _set(model, data, ql, qr):
    data.qpos[:7] = ql
    data.qpos[7:14] = qr
    mujoco.mj_forward(model, data)


def test_model_shape_and_physics(model):
    assert model.opt.timestep == pytest.approx(0.001)
    assert model.nq == 14 and model.nu == 14
    assert model.opt.gravity[2] == pytest.approx(-9.81)
    arm_mass = sum(model.body_mass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY,
                                                     f"left_link{i}")] for i in range(1, 8))
    assert 18.0 < arm_mass < 26.0  # LBR iiwa 7: about 22 kg
    np.testing.assert_allclose(model.jnt_range[:7], np.stack([-LIM, LIM], axis=1))
    assert segment_bodies(SYSTEM.left) == (0, 3, 5, 7)  # chain frames (links 3, 5, 7)


def test_sites_and_capsules_equal_key_points(model):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    gl, gr = arm_geoms(model)
    for _ in range(20):
        ql, qr = rng.uniform(-LIM, LIM), rng.uniform(-LIM, LIM)
        _set(model, data, ql, qr)
        kl, kr = SYSTEM.key_points(ql, qr)
        for side, kp, geoms in (("left", kl, gl), ("right", kr, gr)):
            for i, p in enumerate("ABCDE"):
                np.testing.assert_allclose(data.site(f"{side}_{p}").xpos, kp[i], atol=1e-9)
            for s, g in enumerate(geoms):
                half = model.geom_size[g, 1]
                axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
                ends = [data.geom_xpos[g] - half * axis, data.geom_xpos[g] + half * axis]
                seg = (kp[s], kp[s + 1])
                ok = (np.allclose(ends[0], seg[0], atol=1e-9)
                      and np.allclose(ends[1], seg[1], atol=1e-9)) or (
                    np.allclose(ends[0], seg[1], atol=1e-9)
                    and np.allclose(ends[1], seg[0], atol=1e-9))
                assert ok, (side, s)
                assert model.geom_size[g, 0] == SYSTEM.radii[0 if side == "left" else 1, s]


def test_contacts_only_between_the_arms(model):
    gl, gr = arm_geoms(model)

    def collides(a, b):
        return bool((model.geom_contype[a] & model.geom_conaffinity[b])
                    or (model.geom_contype[b] & model.geom_conaffinity[a]))

    for a in gl:
        for b in gr:
            assert collides(a, b)
    for grp in (gl, gr):
        for a in grp:
            for b in grp:
                if a != b:
                    assert not collides(a, b)


def test_non_rigid_segment_is_rejected():
    arm = Arm.from_dh(d=[0.34, 0, 0.4, 0, 0.4, 0, 0], a=[0, 0, 0, 0.05, 0, 0, 0],
                      alpha=np.radians([-90, 90, 90, -90, -90, 90, 0]))
    with pytest.raises(ValueError, match="segment BC of the arm arm is not rigid"):
        segment_bodies(arm)
    with pytest.raises(ValueError, match="not rigid"):
        build_mjcf(SYSTEM.replace(left=arm))


def test_controller_kernel_matches_numpy_reference():
    rng = np.random.default_rng(7)
    gains = ImpedanceGains()
    gv = np.array([gains.zeta, gains.null_damping, gains.null_stiffness, gains.lambda_min,
                   gains.lambda_max])
    for _ in range(20):
        J = rng.normal(size=(3, 7))
        B = rng.normal(size=(7, 7))
        M = B @ B.T + 0.5 * np.eye(7)
        args = (J, M, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7),
                rng.normal(size=3), rng.normal(size=3), float(rng.uniform(50, 3000)),
                rng.normal(size=7), np.full(7, 50.0), gv)
        F = np.empty(3)
        tau = np.empty(7)
        _impedance(*args, F, tau)
        F_ref, tau_ref = impedance_reference(*args)
        np.testing.assert_allclose(F, F_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tau, tau_ref, rtol=1e-9, atol=1e-9)


def test_bad_arguments():
    with pytest.raises(ValueError, match="motion"):
        get_motion("IV")
    with pytest.raises(ValueError, match="duration"):
        simulate(SYSTEM, "I", duration=-1.0, progress=False)
    with pytest.raises(ValueError, match="setpoint"):
        ImpedanceGains(setpoint="drift")


#: Start dc (m) of each motion on the paper preset (docs/guides/simulation.md, "The motions"):
#: near the paper's 0.55 m where the geometry allows it (II's crossing forearms: 0.448 m).
START_DC = {"I": (0.50, 0.53), "II": (0.44, 0.46), "III": (0.54, 0.56)}


def test_motion_poses_within_limits_and_apart():
    from dualarm.logs import pair_code

    for m in MOTIONS.values():
        res = SYSTEM.min_distance(m.q_left, m.q_right)  # raises if out of limits
        lo, hi = START_DC[m.name]
        assert lo < float(res.clearance) < hi, m.name
        assert pair_code(*(int(v) for v in res.pair)) in m.intended_pairs, m.name
        assert m.offsets(0.0)[0].tolist() == [0.0, 0.0, 0.0]
        assert np.allclose(m.offsets(m.duration)[0], 0.0)


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_monitor_keeps_arms_apart_and_without_it_they_touch(name):
    """The evidence that detection works: with the monitor the arms never touch in MuJoCo;
    with K kept at 100 N/m the same motion drives them into contact (5 s: past the first
    contact)."""
    m = get_motion(name)
    on = simulate(SYSTEM, m, monitor=True, duration=5.0, progress=False)
    off = simulate(SYSTEM, m, monitor=False, duration=5.0, progress=False)
    assert on.contact_ticks == 0 and math.isnan(on.first_contact)
    assert off.contact_ticks > 0 and off.first_contact < 5.0
    # the monitor detected before the contact, and the closest pair is the intended one
    s_on, s_off = on.summary(), off.summary()
    assert s_on["first_detection"] < off.first_contact
    assert s_on["pair_at_min"] in m.intended_pairs
    assert s_off["pair_at_min"] in m.intended_pairs
    assert off.contact_pairs <= set(m.intended_pairs)
    assert s_on["dc_min"] > 0.1  # stopped well before touching
    # stiffness: switched with the monitor, held at k_safe without it (but still logged)
    assert set(np.unique(on.log.stiffness_left)) == {100.0, 3000.0}
    assert set(np.unique(off.log.stiffness_left)) == {100.0}
    assert "detected" in set(off.log.state)
    # the tester pushes harder once the arm stiffens (up to its 60 N cap; from the farther
    # starts the force at detection is up to 34 N, motion II)
    det = np.asarray(on.log.state) == "detected"
    assert on.log.force_left[det].max() > 1.5 * on.log.force_left[~det].max() or \
        on.log.force_right[det].max() > 1.5 * on.log.force_right[~det].max()


def test_mujoco_geom_distance_agrees_with_clearance(model):
    """MuJoCo's own capsule distance (an independent engine) equals dc per pair and overall,
    along a simulated run that goes from far apart into contact."""
    res = simulate(SYSTEM, "III", monitor=False, duration=4.5, progress=False)
    data = mujoco.MjData(model)
    gl, gr = arm_geoms(model)
    log = res.log
    rows = range(0, len(log), 150)
    worst = 0.0
    for k in rows:
        _set(model, data, log.q_left[k], log.q_right[k])
        per_pair = []
        for i, j in SYSTEM.pairs:
            dm = mujoco.mj_geomDistance(model, data, int(gl[i]), int(gr[j]), 10.0, None)
            ours = SYSTEM.replace(pairs=[(i, j)]).min_distance(log.q_left[k], log.q_right[k])
            worst = max(worst, abs(dm - float(ours.clearance)))
            per_pair.append(dm)
        assert min(per_pair) == pytest.approx(log.dc[k], abs=1e-6)
    assert worst < 1e-6
    assert log.dc[0] > 0.4 and np.nanmin(log.dc) < 0.0  # the run covered both regimes


def test_log_written_reads_back(tmp_path):
    path = tmp_path / "sim.csv"
    res = simulate(SYSTEM, "II", duration=0.3, progress=False, log_path=path)
    back = read_log(path)
    log = res.log
    assert len(back) == len(log) == 301
    np.testing.assert_allclose(back.t, log.t, atol=1e-6)
    np.testing.assert_allclose(back.q_left, log.q_left, atol=1e-9)
    np.testing.assert_allclose(back.q_right, log.q_right, atol=1e-9)
    np.testing.assert_allclose(back.key_left, log.key_left, atol=1e-6)
    np.testing.assert_allclose(back.dc, log.dc, atol=1e-6)
    np.testing.assert_allclose(back.force_left, log.force_left, atol=1e-4)
    np.testing.assert_array_equal(back.pair, log.pair)
    assert list(back.state) == list(log.state)
    np.testing.assert_allclose(back.stiffness_right, log.stiffness_right)
    # key points in the log are the system's key points of the logged joint angles
    kl, kr = SYSTEM.key_points(log.q_left, log.q_right)
    np.testing.assert_allclose(log.key_left, kl[:, 1:], atol=1e-12)
    np.testing.assert_allclose(log.key_right, kr[:, 1:], atol=1e-12)


def test_deterministic():
    a = simulate(SYSTEM, "I", duration=0.5, progress=False).log
    b = simulate(SYSTEM, "I", duration=0.5, progress=False).log
    np.testing.assert_array_equal(a.q_left, b.q_left)
    np.testing.assert_array_equal(a.force_right, b.force_right)


@pytest.mark.parametrize("policy", ["hysteresis", "smooth"])
def test_other_policies_run(policy):
    res = simulate(SYSTEM, "III", policy, duration=0.2, progress=False)
    assert res.policy == policy and len(res.log) == 201


def test_cli_simulate(tmp_path, capsys):
    from dualarm.cli import main

    rc = main(["simulate", "--motion", "III", "--duration", "0.3", "--out", str(tmp_path),
               "--quiet", "--no-figures", "--preset", "paper"])
    out = capsys.readouterr().out
    assert rc == 0
    assert (tmp_path / "motion_III.csv").exists()
    assert "| III | on (paper) |" in out
    assert "contact geometry: capsules" in out and "| no | capsules | - |" in out
    assert len(read_log(tmp_path / "motion_III.csv")) == 301
    for flag, value in (("--duration", "-1"), ("--duration", "inf"),
                        ("--approach-time", "0"), ("--offset-scale", "0"),
                        ("--force-limit", "-5"), ("--force-limit", "0")):
        rc = main(["simulate", "--motion", "I", flag, value, "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1, err
        want = ("a number > 0 N (inf: unbounded" if flag == "--force-limit"
                else "a finite number > 0")
        assert f"{flag} must be {want}" in err   # before any line of the run


def test_cli_simulate_never_overwrites_a_run(tmp_path, capsys):
    """A second run into the same DIR is refused (one line naming the files and the way
    out), nothing is touched; --overwrite replaces them; other motions' files do not count."""
    from dualarm.cli import main

    argv = ["simulate", "--motion", "III", "--duration", "0.05", "--out", str(tmp_path),
            "--quiet", "--no-figures", "--preset", "paper"]
    assert main(argv) == 0
    log = tmp_path / "motion_III.csv"
    fig = tmp_path / "motion_III_distance.png"
    fig.write_bytes(b"an earlier figure")
    (tmp_path / "motion_II_distance.png").write_bytes(b"another motion's")
    before = log.read_bytes()
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(log) in err and "--out" in err and "--overwrite" in err
    assert str(fig) not in err  # --no-figures: the figures are not outputs of this run
    with_figures = [a for a in argv if a != "--no-figures"]
    assert main(with_figures) == 2  # with figures: those of this motion named too
    err = capsys.readouterr().err
    assert str(log) in err and str(fig) in err and "motion_II_" not in err
    assert log.read_bytes() == before and fig.read_bytes() == b"an earlier figure"
    assert main([*argv, "--overwrite", "--duration", "0.1"]) == 0
    assert len(read_log(log)) == 101
    assert main(["simulate", "--motion", "II", "--duration", "0.05", "--out", str(tmp_path),
                 "--quiet", "--no-figures", "--preset", "paper"]) == 0


def test_sim_config_table():
    from dualarm.sim.options import sim_options

    opts = sim_options({"hand_stiffness": 800, "setpoint": "fixed", "armature": 0.2})
    assert opts["hand"].stiffness == 800.0
    assert opts["gains"].setpoint == "fixed"
    assert opts["spec"].armature == 0.2
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['foo'\] in \[sim\]"):
        sim_options({"foo": 1})
    with pytest.raises(ValueError, match="hand_f_max must be a number"):
        sim_options({"hand_f_max": "lots"})


# --------------------------------------------------------------------------- policies and the
# reacting tester in the simulation
def test_policy_names_of_the_cli_are_the_monitors():
    from dualarm.cli import build_parser
    from dualarm.monitor import POLICIES

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("simulate", "replay", "monitor"):
        act = next(a for a in sub.choices[name]._actions if a.dest == "policy")
        assert tuple(act.choices) == POLICIES, name


def test_person_backs_off_when_the_arm_stiffens():
    """A 150 N person pushing motion III: the paper's switch stiffens the arms, the hands
    feel it and back off well below their limit (the paper's tester at t = 6 s)."""
    mo = get_motion("III").variant(scale=3.0)
    hand = HandParams.person(150.0)
    res = simulate(SYSTEM, mo, "paper", duration=7.5, progress=False, hand=hand)
    s = res.summary()
    assert s["reactions"] >= 2  # both hands
    assert s["force_left_max"] < 150.0 and not res.contact
    # the same push without the reaction goes to the cap
    res2 = simulate(SYSTEM, mo, "paper", duration=7.5, progress=False,
                    hand=hand.with_(react=False))
    assert res2.summary()["force_left_max"] == pytest.approx(150.0)
    assert res2.reactions == 0


def test_fast_approach_variant():
    mo = get_motion("II").variant(approach_time=0.6, scale=2.0, cycles=2)
    assert mo.waypoints[2][0] == pytest.approx(1.1)
    assert mo.duration == pytest.approx(2 * (0.5 + 0.6 + 1.5 + 5.0 + 1.0))
    np.testing.assert_allclose(mo.waypoints[2][1], 2 * np.asarray(MOTIONS["II"].waypoints[2][1]))
    with pytest.raises(ValueError, match="`approach_time` > 0"):
        get_motion("I").variant(approach_time=0.0)


def test_repulsion_is_applied_and_keeps_the_arms_farther_apart():
    hand = HandParams(f_max=60.0)
    paper = simulate(SYSTEM, "III", "paper", duration=6.0, progress=False, hand=hand)
    rep = simulate(SYSTEM, "III", "repulsion", duration=6.0, progress=False, hand=hand)
    assert np.linalg.norm(rep.repulsion_left, axis=1).max() > 10.0
    assert not paper.repulsion_left.any()
    np.testing.assert_array_equal(rep.repulsion_right, -rep.repulsion_left)
    assert rep.summary()["dc_min"] > paper.summary()["dc_min"] + 0.01
    # the commanded force is in the log's command columns (dualarm.logs schema 2)
    np.testing.assert_allclose(rep.log.repulsion_left, rep.repulsion_left, atol=1e-3)
    np.testing.assert_allclose(rep.log.repulsion_right, rep.repulsion_right, atol=1e-3)
    np.testing.assert_allclose(paper.log.threshold, SYSTEM.threshold)


def test_protective_stop_holds_the_arms():
    from dualarm.sim.motions import MOTIONS_FIRST

    # the first motion III pose (start dc 0.419 m): one stop episode at 0.3 m
    pol = StiffnessPolicy("stop", stop_distance=0.3, hold_time=0.8)
    res = simulate(SYSTEM, MOTIONS_FIRST["III"], pol, duration=4.0, progress=False,
                   hand=HandParams.person(32.0))
    st_ = np.asarray(res.log.state)
    stop = np.flatnonzero(st_ == "stop")
    assert stop.size >= 800  # at least hold_time
    first = stop[0]
    # braking is over within 0.2 s; from then on the held arms do not approach (the 32 N
    # push bends the joint-space hold by < 5 mm) and the joints all but stand still
    seg = slice(first + 200, stop[-1])
    assert res.log.dc[seg].min() > res.log.dc[first + 200] - 5e-3
    dq = np.abs(np.diff(res.log.q_left[seg], axis=0)).max()
    assert dq < 1e-4  # rad per 1 ms tick (0.1 rad/s)
    # without the stop (paper policy) the same push goes on closing below that
    paper = simulate(SYSTEM, MOTIONS_FIRST["III"], "paper", duration=4.0, progress=False,
                     hand=HandParams.person(32.0))
    assert paper.log.dc.min() < res.log.dc[seg].min() - 0.02
    assert not res.contact


# --------------------------------------------------------------------------- mesh contacts
def _iiwa14_pair():
    """The iiwa14 preset: two LBR iiwa 14 arms from pybullet_data's URDF on the paper
    mounting, radii fitted to their collision meshes (built once per process)."""
    pytest.importorskip("pybullet_data")
    pytest.importorskip("yourdfpy")
    from dualarm.geometry.presets import preset

    return preset("iiwa14").system


def test_mesh_model_follows_the_urdf_arm():
    sysm = _iiwa14_pair()
    arm = sysm.left
    model = mujoco.MjModel.from_xml_string(build_mjcf(sysm, geometry="meshes"))
    data = mujoco.MjData(model)
    from dualarm.sim.run import contact_geoms

    cg = contact_geoms(model)
    assert len(cg) == 2 * len(arm.links)  # one mesh per link, all colliding; capsules not
    assert {lab for _, lab in cg.values()} == {f"link{i}" for i in range(1, 8)} | {"base"}
    rng = np.random.default_rng(5)
    for _ in range(5):
        ql, qr = rng.uniform(arm.lower, arm.upper), rng.uniform(arm.lower, arm.upper)
        data.qpos[:7], data.qpos[7:] = ql, qr
        mujoco.mj_forward(model, data)
        for side, q, base in (("left", ql, sysm.base_left), ("right", qr, sysm.base_right)):
            kp = arm.key_points(q) @ base[:3, :3].T + base[:3, 3]
            for i, p in enumerate("ABCDE"):
                np.testing.assert_allclose(data.site(f"{side}_{p}").xpos, kp[i], atol=1e-9)
            poses = base @ arm.link_poses(q)
            for li, link in enumerate(arm.links):
                g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_mesh{li}_0")
                mid = model.geom_dataid[g]
                a, n = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
                vw = model.mesh_vert[a:a + n] @ data.geom_xmat[g].reshape(3, 3).T \
                    + data.geom_xpos[g]
                v = link.meshes[0][0] @ poses[li][:3, :3].T + poses[li][:3, 3]
                np.testing.assert_allclose(vw.min(axis=0), v.min(axis=0), atol=1e-6)
                np.testing.assert_allclose(vw.max(axis=0), v.max(axis=0), atol=1e-6)
    with pytest.raises(ValueError, match="no collision meshes"):
        build_mjcf(SYSTEM, geometry="meshes")


def test_iiwa14_model_has_the_iiwa14_torque_limits_and_the_urdf_inertials():
    """The iiwa14 preset's MuJoCo model: the LBR iiwa 14 R820's torque limits (KUKA data
    sheet) in the actuators' ctrlrange, and each link's mass, centre of mass and inertia
    from the URDF's <inertial> (read here with ElementTree, not yourdfpy); the paper
    preset keeps the LBR iiwa 7's."""
    import xml.etree.ElementTree as ET

    from dualarm.geometry.presets import iiwa14_urdf
    from dualarm.sim.model import LINK_MASSES, TORQUE_LIMITS, ModelSpec

    sysm = _iiwa14_pair()
    model = build_model(sysm, geometry="meshes")
    want = np.array([320, 320, 176, 176, 110, 40, 40], dtype=float)
    np.testing.assert_array_equal(model.actuator_ctrlrange, np.stack(
        [-np.r_[want, want], np.r_[want, want]], axis=1))
    root = ET.parse(iiwa14_urdf()).getroot()
    for i in range(1, 8):
        ine = root.find(f"link[@name='lbr_iiwa_link_{i}']/inertial")
        mass = float(ine.find("mass").get("value"))
        xyz = [float(v) for v in ine.find("origin").get("xyz").split()]
        ia = ine.find("inertia")
        diag = sorted(float(ia.get(k)) for k in ("ixx", "iyy", "izz"))
        for side in ("left", "right"):
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_link{i}")
            assert model.body_mass[b] == pytest.approx(mass, abs=1e-12)
            np.testing.assert_allclose(model.body_ipos[b], xyz, atol=1e-12)
            np.testing.assert_allclose(sorted(model.body_inertia[b]), diag, atol=1e-12)
    paper = build_model(SYSTEM)
    np.testing.assert_array_equal(paper.actuator_ctrlrange[:7, 1], TORQUE_LIMITS)
    masses = [paper.body_mass[mujoco.mj_name2id(paper, mujoco.mjtObj.mjOBJ_BODY,
                                                f"left_link{i}")] for i in range(1, 8)]
    np.testing.assert_allclose(masses, LINK_MASSES)
    # given explicitly, ModelSpec's masses and limits hold for every arm
    spec = ModelSpec(link_masses=LINK_MASSES, torque_limits=TORQUE_LIMITS)
    m7 = build_model(sysm, spec, geometry="meshes")
    np.testing.assert_array_equal(m7.actuator_ctrlrange[:7, 1], TORQUE_LIMITS)
    assert m7.body_mass[mujoco.mj_name2id(m7, mujoco.mjtObj.mjOBJ_BODY, "left_link7")] == \
        pytest.approx(LINK_MASSES[6])


def test_mesh_hull_distance_is_conservative():
    """MuJoCo's distance between two mesh geoms (their convex hulls) never exceeds the
    exact mesh-to-mesh distance (coal, non-convex BVH): a hull contact is conservative."""
    coal = pytest.importorskip("coal")
    sysm = _iiwa14_pair()
    arm = sysm.left
    model = mujoco.MjModel.from_xml_string(build_mjcf(sysm, geometry="meshes"))
    data = mujoco.MjData(model)
    objs = []
    for link in arm.links:
        v, f = link.meshes[0]
        m = coal.BVHModelOBBRSS()
        m.beginModel(len(f), len(v))
        m.addVertices(np.ascontiguousarray(v, dtype=np.float64))
        m.addTriangles(np.ascontiguousarray(f, dtype=np.int64))
        m.endModel()
        objs.append(m)
    rng = np.random.default_rng(9)
    ft = np.zeros(6)
    checked = 0
    for _ in range(3):
        ql, qr = rng.uniform(arm.lower, arm.upper), rng.uniform(arm.lower, arm.upper)
        data.qpos[:7], data.qpos[7:] = ql, qr
        mujoco.mj_forward(model, data)
        pl = sysm.base_left @ arm.link_poses(ql)
        pr = sysm.base_right @ arm.link_poses(qr)
        for i in range(len(arm.links)):
            gi = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"left_mesh{i}_0")
            for j in range(len(arm.links)):
                gj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"right_mesh{j}_0")
                d_hull = mujoco.mj_geomDistance(model, data, gi, gj, 10.0, ft)
                d_mesh = coal.distance(
                    objs[i], coal.Transform3s(pl[i][:3, :3].copy(), pl[i][:3, 3].copy()),
                    objs[j], coal.Transform3s(pr[j][:3, :3].copy(), pr[j][:3, 3].copy()),
                    coal.DistanceRequest(), coal.DistanceResult())
                assert d_hull <= d_mesh + 1e-5, (i, j, d_hull, d_mesh)
                checked += 1
    assert checked == 3 * 64


def test_cli_simulate_new_options(tmp_path, capsys):
    from dualarm.cli import main

    rc = main(["simulate", "--motion", "III", "--duration", "0.3", "--out", str(tmp_path),
               "--quiet", "--no-figures", "--policy", "combined", "--tester", "person",
               "--force-limit", "150", "--approach-time", "0.6", "--offset-scale", "3"])
    assert rc == 0
    assert "| III | on (combined) |" in capsys.readouterr().out
    rc = main(["simulate", "--motion", "III", "--duration", "0.3", "--out", str(tmp_path / "b"),
               "--quiet", "--no-figures", "--preset", "paper", "--geometry", "meshes"])
    assert rc == 2
    assert "no collision meshes" in capsys.readouterr().err
    rc = main(["simulate", "--motion", "III", "--out", str(tmp_path / "b"), "--approach-time",
               "0"])
    assert rc == 2
    assert "--approach-time must be a finite number > 0" in capsys.readouterr().err  # the flag


def test_sessions_start_apart_with_the_intended_pair_closest():
    from dualarm.logs import pair_code

    starts = set()
    for m in ("I", "II", "III"):
        for k in range(1, 5):
            mo = get_motion(f"{m}{k}")
            res = SYSTEM.min_distance(mo.q_left, mo.q_right)  # raises if out of limits
            assert 0.4 < float(res.clearance) < 0.6, mo.name
            assert pair_code(*(int(v) for v in res.pair)) in mo.intended_pairs, mo.name
            assert mo.duration == pytest.approx(40.5)
            starts.add(round(float(res.clearance), 4))
    assert len(starts) == 12  # four different poses per motion
    with pytest.raises(ValueError, match="session like 'I2'"):
        get_motion("I5")


# --------------------------------------------------------------------------- the default:
# the covered LBR iiwa 7 on capsules; --preset iiwa14 on its meshes
def test_simulate_defaults_to_the_default_preset_and_iiwa14_to_its_meshes(tmp_path, capsys):
    """`dualarm simulate` without --preset/--config runs the one default system
    (DEFAULT_PRESET, DH arms: capsule contacts); --preset iiwa14 runs the LBR iiwa 14 on
    its collision meshes; --preset paper the paper's capsules."""
    from dualarm.cli import build_parser, main
    from dualarm.cli._common import load_system_arg, preset_arg
    from dualarm.geometry.presets import DEFAULT_PRESET
    from dualarm.sim.model import default_geometry

    parser = build_parser()
    args = parser.parse_args(["simulate"])
    assert preset_arg(args) == DEFAULT_PRESET and args.geometry is None
    system = load_system_arg(args.config, preset=preset_arg(args)).system
    assert default_geometry(system) == "capsules"
    assert default_geometry(SYSTEM) == "capsules"
    assert preset_arg(parser.parse_args(["simulate", "--preset", "paper"])) == "paper"
    iiwa14 = load_system_arg(None, preset="iiwa14").system
    assert default_geometry(iiwa14) == "meshes"
    rc = main(["simulate", "--motion", "II", "--duration", "0.2", "--out", str(tmp_path),
               "--quiet", "--no-figures"])
    out = capsys.readouterr().out
    assert rc == 0
    assert f"system: preset {DEFAULT_PRESET}; MuJoCo contact geometry: capsules" in out
    rc = main(["simulate", "--motion", "II", "--duration", "0.2", "--out",
               str(tmp_path / "m"), "--quiet", "--no-figures", "--preset", "iiwa14"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "system: preset iiwa14; MuJoCo contact geometry: meshes" in out
    assert "| no | meshes | 0." in out


def test_motion_tables_per_arm():
    from dualarm.sim.motions import MOTIONS_IIWA14, motion_table

    sysm = _iiwa14_pair()
    assert motion_table(SYSTEM) == motion_table(None) == "iiwa7"
    assert motion_table(sysm) == "iiwa14"
    from dualarm.sim.motions import MOTIONS_FIRST

    assert get_motion("II", system=sysm) is MOTIONS_IIWA14["II"] is MOTIONS_FIRST["II"]
    assert get_motion("II", system=SYSTEM) is MOTIONS["II"]
    m = get_motion("I", system=sysm)
    assert m is MOTIONS_IIWA14["I"]
    np.testing.assert_allclose(m.waypoints[2][1],
                               1.3 * np.asarray(MOTIONS_FIRST["I"].waypoints[2][1]))
    s3 = get_motion("III2", system=sysm)  # a session from the iiwa 14 table
    np.testing.assert_allclose(s3.waypoints[2][2], MOTIONS_IIWA14["III"].waypoints[2][2])
    for mo in MOTIONS_IIWA14.values():
        res = sysm.min_distance(mo.q_left, mo.q_right)  # raises if out of limits
        assert float(res.clearance) > sysm.threshold  # start outside df


def test_base_pair_is_excluded_from_contacts():
    sysm = _iiwa14_pair()
    model = build_model(sysm, geometry="meshes")
    assert model.nexclude == 1
    b = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{s}_base")
         for s in ("left", "right")]
    assert set(model.exclude_signature) == {(b[0] << 16) + b[1]}
    assert model.body_weldid[b[0]] == model.body_weldid[b[1]] == 0  # both fixed
    from dualarm.sim.model import shoulder_bodies

    # link 1 only turns about AB (joint 1's axis is the line AB), link 2 does not
    assert shoulder_bodies(sysm.left) == shoulder_bodies(SYSTEM.left) == (0, 1)


def test_mesh_run_touches_without_the_monitor_not_with_it():
    """Motion II on the LBR iiwa 14 meshes (5 s: past the first contact): with K kept at
    100 N/m the forearm hulls touch (link 5 on link 6'), with the paper's switch (default
    60 N tester) they do not. A hull contact implies the fitted capsules intersect
    (a capsule is convex and contains its links' meshes, hence their hulls): dc <= 0 then."""
    sysm = _iiwa14_pair()
    off = simulate(sysm, "II", monitor=False, duration=5.0, progress=False)
    on = simulate(sysm, "II", monitor=True, duration=5.0, progress=False)
    assert off.geometry == on.geometry == "meshes"  # the default for URDF arms
    assert off.contact and off.first_contact < 5.0
    assert off.contact_pairs == {"link5-link6'"}
    k = round(off.first_contact / 0.001)
    assert off.log.dc[k] <= 0.0
    assert off.min_geom_distance <= 1e-3
    assert not on.contact and math.isnan(on.first_contact)
    s = on.summary()
    assert s["geometry"] == "meshes" and s["pair_at_min"] in MOTIONS["II"].intended_pairs
    # the smallest hull gap of the run is a pair that can move (never base-base')
    assert on.min_geom_distance > 0.1 and on.min_geom_pair != "base-base'"


def test_iiwa14_start_dc_is_bounded_by_the_fixed_shoulder():
    """docs/guides/simulation.md: on the paper mounting no iiwa 14 pose starts above 0.2705 m,
    because AB (left) and B' (the right shoulder point) are fixed: dc <= dc(AB, B'C') <=
    dist(AB, B') - r_AB - r_B'C'. The bound, and that random in-limit poses never exceed it
    while the best come close."""
    from dualarm.distance.segment import segment_distance

    sysm = _iiwa14_pair()
    rng = np.random.default_rng(27)
    n = 2000
    ql = rng.uniform(sysm.left.lower, sysm.left.upper, (n, 7))
    qr = rng.uniform(sysm.right.lower, sysm.right.upper, (n, 7))
    kl, kr = sysm.key_points(ql, qr)               # (n, 5, 3): A..E in O_base
    np.testing.assert_allclose(kl[:, :2], np.broadcast_to(kl[0, :2], (n, 2, 3)), atol=1e-12)
    np.testing.assert_allclose(kr[:, 1], np.broadcast_to(kr[0, 1], (n, 3)), atol=1e-12)
    A, B, Bp = kl[0, 0], kl[0, 1], kr[0, 1]
    d_ab_bp = float(segment_distance(A, B, Bp, Bp)[0])
    bound = d_ab_bp - sysm.radii[0, 0] - sysm.radii[1, 1]
    assert bound == pytest.approx(0.2705, abs=5e-4)
    dc = np.asarray(sysm.min_distance(ql, qr).clearance)
    assert dc.max() <= bound + 1e-12
    assert dc.max() > bound - 0.05  # the bound is reached closely by random poses


def test_simulate_refuses_a_log_that_exists_before_it_runs(tmp_path):
    from dualarm.sim import simulate

    path = tmp_path / "m.csv"
    path.write_text("keep\n")
    with pytest.raises(FileExistsError, match="never overwritten"):
        simulate(DualArmSystem.paper(), "I", log_path=path, duration=0.01, progress=False)
    assert path.read_text() == "keep\n"


def test_the_force_limit_of_a_config_holds_for_either_tester(tmp_path, capsys):
    from dualarm.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("[system]\npreset = \"paper\"\n[sim]\nhand_f_max = 45.0\n")
    for tester in ("scripted", "person"):
        assert main(["simulate", "--motion", "I", "--duration", "0.02", "--config", str(cfg),
                     "--tester", tester, "--quiet", "--no-figures", "--overwrite",
                     "--out", str(tmp_path / tester)]) == 0
        assert "force limit 45 N" in capsys.readouterr().out
    cfg.write_text("[sim]\nhand_f_max = 0\n")
    assert main(["simulate", "--motion", "I", "--config", str(cfg), "--out",
                 str(tmp_path / "z")]) == 2
    assert "hand_f_max must be > 0" in capsys.readouterr().err
