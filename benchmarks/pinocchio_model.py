"""A Pinocchio + coal model of a DualArmSystem: the peer we benchmark and cross-check against.

Each arm becomes a chain of 7 revolute-z joints (standard DH: the joint rotates about z of
frame i-1, then the fixed Tz(d) Tx(a) Rx(alpha) leads to frame i). With a = 0 in every row
(the LBR iiwa of Table 1), segment BC is rigid in the body of joint 2, CD in joint 4 and DE
in joint 6, so each key segment becomes one coal capsule of radius r on its body.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from dualarm import DualArmSystem


def _dh_fixed(arm, i: int) -> np.ndarray:
    d, a, alpha = arm.d[i], arm.a[i], arm.alpha[i]
    c, s = np.cos(alpha), np.sin(alpha)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    T[:3, 3] = [a, 0, d]
    return T


def _capsule_object(name, joint_id, p0, p1, radius):
    """A coal capsule from p0 to p1 (both in the joint frame) attached to joint_id."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    placement = pin.SE3(R, 0.5 * (p0 + p1))
    shape = coal.Capsule(radius, length)  # coal takes the full length lz
    return pin.GeometryObject(name, joint_id, joint_id, placement, shape)


def build(system: DualArmSystem):
    """Return (model, data, geom_model, geom_data) for the system's "paper" pairs.

    Joint order in q: left 1..7, then right 1..7 (no offsets: theta = q + theta_offset is
    applied by shifting the joint placement). Requires a = 0 in every DH row.
    """
    model = pin.Model()
    geom = pin.GeometryModel()
    caps = {}
    for side, arm, base in (("L", system.left, system.base_left),
                            ("R", system.right, system.base_right)):
        if np.any(arm.a != 0):
            raise ValueError("build() needs a = 0 in every DH row")
        parent = 0
        fixed = base
        ids = []
        for i in range(7):
            rz = np.eye(4)
            c, s = np.cos(arm.theta_offset[i]), np.sin(arm.theta_offset[i])
            rz[:2, :2] = [[c, -s], [s, c]]
            M = fixed @ rz
            jid = model.addJoint(parent, pin.JointModelRZ(), pin.SE3(M[:3, :3], M[:3, 3]),
                                 f"{side}{i + 1}")
            model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
            ids.append(jid)
            parent = jid
            fixed = _dh_fixed(arm, i)
        # segment endpoints in the joint frames (joint i frame = frame i-1 rotated by q_i)
        X = [_dh_fixed(arm, i) for i in range(7)]
        r = float(np.max(system.radii))
        B = X[1][:3, 3]                      # frame 2 origin in joint-2 frame
        C = (X[1] @ X[2] @ X[3])[:3, 3]      # frame 4 origin (q3 = 0; a = 0 keeps it on z2)
        caps[(side, 1)] = geom.addGeometryObject(
            _capsule_object(f"{side}_BC", ids[1], B, C, r))
        C4 = X[3][:3, 3]
        D = (X[3] @ X[4] @ X[5])[:3, 3]
        caps[(side, 2)] = geom.addGeometryObject(
            _capsule_object(f"{side}_CD", ids[3], C4, D, r))
        D6 = X[5][:3, 3]
        E = (X[5] @ X[6] @ arm.tool)[:3, 3]
        caps[(side, 3)] = geom.addGeometryObject(
            _capsule_object(f"{side}_DE", ids[5], D6, E, r))
    for i, j in system.pairs:
        if i == 0 or j == 0:
            raise ValueError("build() models the paper's pairs only (no AB segment)")
        geom.addCollisionPair(pin.CollisionPair(caps[("L", i)], caps[("R", j)]))
    data = model.createData()
    gdata = pin.GeometryData(geom)
    return model, data, geom, gdata


def min_clearance(model, data, geom, gdata, q_left, q_right) -> float:
    """Minimum capsule-capsule distance (= dc) for one configuration."""
    q = np.concatenate([q_left, q_right])
    pin.computeDistances(model, data, geom, gdata, q)
    return min(r.min_distance for r in gdata.distanceResults)
