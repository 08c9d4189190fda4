"""Arm: DH validation, forward kinematics against a hand-written DH product, limits.

A DH arm is stored as a chain: chain frame k is DH frame k - 1 turned by joint k, so DH frame
k = ``frames[k] @ origins[k]`` and ``frames[n + 1]`` is DH frame n with the tool."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualarm import Arm
from dualarm._tolerances import TOL
from dualarm.model.paper import IIWA7_ALPHA_DEG, IIWA7_D, iiwa7
from dualarm.model.transforms import trans


def hand_dh(theta, d, a, alpha):
    """Rz(theta) Tz(d) Tx(a) Rx(alpha), written out as four separate matrices."""
    Rz = np.eye(4)
    Rz[:2, :2] = [[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]
    Tz = np.eye(4)
    Tz[2, 3] = d
    Tx = np.eye(4)
    Tx[0, 3] = a
    Rx = np.eye(4)
    Rx[1:3, 1:3] = [[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]]
    return Rz @ Tz @ Tx @ Rx


def hand_frames(arm, q):
    T = np.eye(4)
    out = [T]
    for i in range(7):
        T = T @ hand_dh(q[i] + arm.theta_offset[i], arm.d[i], arm.a[i], arm.alpha[i])
        out.append(T)
    return np.array(out)


def general_arm(rng):
    """An arm with every DH parameter non-zero, offsets and a rotated tool."""
    c, s = math.cos(0.3), math.sin(0.3)
    tool = np.eye(4)
    tool[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    tool[:3, 3] = [0.01, -0.02, 0.15]
    return Arm.from_dh(d=rng.uniform(-0.5, 0.5, 7), a=rng.uniform(-0.3, 0.3, 7),
                       alpha=rng.uniform(-math.pi, math.pi, 7),
                       theta_offset=rng.uniform(-1, 1, 7), tool=tool, name="test")


def test_frames_and_key_points_match_hand_dh_product():
    rng = np.random.default_rng(10)
    for arm in (general_arm(rng), iiwa7()):
        lim = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
        for _ in range(20):
            q = rng.uniform(-lim, lim)
            F = hand_frames(arm, q)
            chain = arm.frames(q)
            assert chain.shape == (9, 4, 4)
            assert np.allclose(chain[:8] @ arm.origins, F, atol=1e-13)
            assert np.allclose(chain[8], F[7] @ arm.tool, atol=1e-13)
            for k in range(1, 8):  # joint k turns about DH z_(k-1) through its origin
                assert np.allclose(chain[k][:3, 3], F[k - 1][:3, 3], atol=1e-13)
                assert np.allclose(chain[k][:3, 2], F[k - 1][:3, 2], atol=1e-13)
            kp = arm.key_points(q)
            want = np.array([F[0][:3, 3], F[2][:3, 3], F[4][:3, 3], F[6][:3, 3],
                             (F[7] @ arm.tool)[:3, 3]])
            assert kp.shape == (5, 3)
            assert np.allclose(kp, want, atol=1e-13)
            assert np.allclose(arm.end_effector(q), F[7] @ arm.tool, atol=1e-13)


def test_iiwa7_key_points_at_zero():
    kp = iiwa7().key_points(np.zeros(7))
    want = [[0, 0, 0], [0, 0, 0.34], [0, 0, 0.74], [0, 0, 1.14], [0, 0, 1.34]]
    assert np.allclose(kp, want, atol=1e-12)
    assert np.allclose(iiwa7(tool_length=0.0).key_points(np.zeros(7))[4], [0, 0, 1.14])


def test_iiwa7_table1():
    arm = iiwa7()
    assert np.allclose(arm.d, IIWA7_D)
    assert np.allclose(np.degrees(arm.alpha), IIWA7_ALPHA_DEG)
    assert np.allclose(arm.a, 0)
    assert np.allclose(np.degrees(arm.upper), [170, 120, 170, 120, 170, 120, 175])
    assert np.allclose(arm.lower, -arm.upper)
    assert arm.n_joints == 7


@pytest.mark.parametrize("shape", [(), (1,), (4,), (2, 3), (2, 1, 3)])
def test_batch_shapes_and_batch_equals_loop(shape):
    rng = np.random.default_rng(11)
    arm = general_arm(rng)
    q = rng.uniform(-2, 2, size=(*shape, 7))
    kp = arm.key_points(q)
    F = arm.frames(q)
    assert kp.shape == (*shape, 5, 3)
    assert F.shape == (*shape, 9, 4, 4)
    assert arm.end_effector(q).shape == (*shape, 4, 4)
    for idx in np.ndindex(*shape):
        assert np.array_equal(kp[idx], arm.key_points(q[idx]))


def test_arrays_read_only():
    arm = iiwa7()
    for x in (arm.d, arm.a, arm.alpha, arm.theta_offset, arm.lower, arm.upper, arm.tool,
              arm.origins, arm.axes, arm.offsets, arm.key_offsets):
        with pytest.raises(ValueError):
            x[0] = 1.0


def test_to_dict_round_trip():
    arm = general_arm(np.random.default_rng(12))
    d = arm.to_dict()
    arm2 = Arm.from_dh(d=d["d"], a=d["a"], alpha=d["alpha"], theta_offset=d["theta_offset"],
                       lower=d["lower"], upper=d["upper"], tool=d["tool"], name=d["name"])
    q = np.random.default_rng(13).uniform(-1, 1, 7)
    assert np.array_equal(arm.key_points(q), arm2.key_points(q))
    arm3 = Arm.from_dict(d)
    assert arm3.kind == "dh" and np.array_equal(arm.key_points(q), arm3.key_points(q))


def test_dh_arm_as_chain():
    arm = iiwa7()
    assert arm.joint_types == ("revolute",) * 7 and arm.links == ()
    assert arm.joint_names == tuple(f"joint_{i}" for i in range(1, 8))
    assert arm.key_frames == (0, 3, 5, 7, 8)
    assert np.array_equal(arm.axes, np.tile([0.0, 0.0, 1.0], (7, 1)))
    assert np.array_equal(arm.origins[0], np.eye(4))
    assert np.allclose(arm.origins[3][:3, 3], [0, 0, 0.4])
    # the same chain through from_chain gives the same key points, bit for bit
    chain = Arm.from_chain(origins=arm.origins, axes=arm.axes, offsets=arm.offsets,
                           lower=arm.lower, upper=arm.upper, tool=arm.tool,
                           key_frames=arm.key_frames, key_offsets=arm.key_offsets)
    q = np.random.default_rng(15).uniform(-1, 1, (4, 7))
    assert np.array_equal(chain.key_points(q), arm.key_points(q))
    assert chain.kind == "chain"
    with pytest.raises(AttributeError, match=r"chain arm: it has no DH `d`"):
        _ = chain.d
    # the default rule (axes meeting) gives the paper's key points for the iiwa table
    dflt = Arm.from_chain(origins=arm.origins, axes=arm.axes, tool=arm.tool)
    assert np.allclose(dflt.key_points(q), arm.key_points(q), atol=1e-12)


# -- validation ------------------------------------------------------------------------------
GOOD = dict(d=IIWA7_D, a=np.zeros(7), alpha=np.radians(IIWA7_ALPHA_DEG))


@pytest.mark.parametrize("kw, match", [
    (dict(d=np.zeros(6)), r"Expected `d` to have shape \(7,\) \(a 7-DOF arm\), got \(6,\)"),
    (dict(d=np.zeros((7, 1))), r"Expected `d` to have 1 dimension\(s\), got shape \(7, 1\)"),
    (dict(d=[0, 0, 0, np.nan, 0, 0, 0]), r"`d` contains NaN or inf"),
    (dict(d="abc"), r"Expected `d` to be numeric"),
    (dict(a=np.zeros(6)), r"Expected `a` to have shape \(7,\), got \(6,\)"),
    (dict(alpha=[0, 0, 0, 0, 0, 0, np.inf]), r"`alpha` contains NaN or inf"),
    (dict(theta_offset=np.zeros(8)), r"Expected `theta_offset` to have shape \(7,\)"),
    (dict(lower=np.full(7, np.nan)), r"`lower` contains NaN"),
    (dict(upper=np.zeros(3)), r"Expected `upper` to have shape \(7,\), got \(3,\)"),
    (dict(lower=np.ones(7), upper=np.zeros(7)), r"Expected `lower` <= `upper`, joint 1"),
    (dict(tool=np.eye(3)), r"Expected `tool` to have shape \(4, 4\), got \(3, 3\)"),
    (dict(tool=2 * np.eye(4)), r"last row"),
    (dict(tool=np.diag([1.0, 1.0, 2.0, 1.0])), r"Expected `tool` to be a rigid transform"),
    (dict(tool=np.diag([1.0, 1.0, -1.0, 1.0])), r"det R = -1"),
    (dict(tool=np.full((4, 4), np.nan)), r"`tool` contains NaN or inf"),
])
def test_from_dh_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        Arm.from_dh(**{**GOOD, **kw})


def test_unlimited_by_default():
    arm = Arm.from_dh(**GOOD)
    assert np.all(np.isinf(arm.upper)) and np.all(np.isinf(arm.lower))
    arm.key_points(np.full(7, 100.0))
    assert np.array_equal(arm.tool, np.eye(4))


def test_joint_limits():
    arm = iiwa7(name="left")
    up = arm.upper.copy()
    q = np.zeros(7)
    q[3] = up[3] + 2 * TOL.joint_limit
    with pytest.raises(ValueError, match=r"left arm joint 4 = .* rad is outside its limits"):
        arm.key_points(q)
    with pytest.raises(ValueError, match=r"check_limits=False"):
        arm.frames(q)
    q[3] = up[3] + 0.5 * TOL.joint_limit  # inside the tolerance
    arm.key_points(q)
    q = np.zeros((3, 7))
    q[2, 6] = arm.lower[6] - 1.0
    with pytest.raises(ValueError, match=r"left arm joint 7 = -4\.05"):
        arm.key_points(q)
    kp = arm.key_points(q, check_limits=False)
    assert np.allclose(kp[2], hand_key_points(arm, q[2]))


def hand_key_points(arm, q):
    F = hand_frames(arm, q)
    return np.array([F[0][:3, 3], F[2][:3, 3], F[4][:3, 3], F[6][:3, 3],
                     (F[7] @ arm.tool)[:3, 3]])


@pytest.mark.parametrize("q, match", [
    (np.zeros(6), r"Expected `q_arm` to have shape \(\.\.\., 7\), got \(6,\)"),
    (np.zeros((2, 8)), r"Expected `q_arm` to have shape \(\.\.\., 7\), got \(2, 8\)"),
    ([0, 0, 0, np.nan, 0, 0, 0], r"`q_arm` contains NaN or inf"),
    ([0, 0, 0, 0, 0, 0, -np.inf], r"`q_arm` contains NaN or inf"),
    ("zeros", r"Expected `q_arm` to be numeric"),
])
def test_bad_q(q, match):
    with pytest.raises(ValueError, match=match):
        iiwa7().key_points(q)
    with pytest.raises(ValueError, match=match):
        iiwa7().key_points(q, check_limits=False)


def test_tool_translation_only_moves_e():
    base = iiwa7(tool_length=0.0)
    arm = Arm.from_dh(d=base.d, a=base.a, alpha=base.alpha, lower=base.lower,
                      upper=base.upper, tool=trans(0.0, 0.0, 0.3))
    q = np.random.default_rng(14).uniform(-1, 1, 7)
    k0, k1 = base.key_points(q), arm.key_points(q)
    assert np.array_equal(k0[:4], k1[:4])
    assert np.linalg.norm(k1[4] - k0[4]) == pytest.approx(0.3)


def test_mounting_angles_in_degrees_are_refused():
    from dualarm.model.paper import paper_base_transforms

    for kw, match in ((dict(theta=45), r"`theta` = 45 rad is beyond a full turn .*"
                                       r"math\.radians\(45\) = 0\.785398"),
                      (dict(tilt=90.0), r"`tilt` = 90 rad is beyond a full turn"),
                      (dict(L=float("nan")), r"Expected `L` to be a finite number"),
                      (dict(theta="1"), r"Expected `theta` to be a finite number")):
        with pytest.raises(ValueError, match=match):
            paper_base_transforms(**kw)
    for T in paper_base_transforms(theta=-6.28, tilt=0.0):
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
