"""Compiled kernel of DualArmSystem: kinematics of both arms + all pair distances.

One call evaluates a batch of configurations with no allocation in the loop. The constant
description of the system is packed into one float vector (``pack_params``) so the numba
dispatcher checks few arguments (a single configuration costs a few microseconds in all).

Kinematics is the chain of :mod:`dualarm.kinematics` (DH and URDF arms alike), with every
joint axis turned onto z at pack time: with ``R_j`` a rotation taking z to ``axes[j]``,
kernel frame ``j + 1`` is chain frame ``j + 1`` rotated by ``R_j`` (same origin), so each
joint is ``P_j`` (fixed, ``R_(j-1)^T origins[j] R_j``) followed by ``Rz(q_j + offset_j)`` or
``Tz(q_j + offset_j)``. The base transform is folded into ``P_0``; a key point is a point
fixed in one kernel frame (key points of frame 0 are constants in O_base, the tip and tool
are folded into key points of frame n).

Layout of ``params`` (float64), header first:
    [0] n_left, [1] start of the left block, [2] n_right, [3] start of the right block,
    [4] joint limit tolerance (rad or m), [5] len(params), [6:14) radii of the left segments
    AB, BC, CD, DE then the right ones A'B'..D'E' (m).
Arm block (``arm_block_size(n) = 16 n + 20`` values), for each joint j = 0..n-1 sixteen
values: P_j rows 0..2 (12, row-major), type (0 revolute, 1 prismatic), offset, lower,
upper limit; then 5 key points A..E as (kernel frame, x, y, z), frame 0 meaning (x, y, z) is
the point in O_base. The type value also carries two flags: + 2 when P_j's rotation is a
rotation about x (DH rows: then only its cos, sin are used, 12 multiplications instead of
27), + 4 * mask where bit k of mask says key point k is fixed in frame j + 1.

``ints`` (int64): method (0 exact, 1 sampled), m, n, check_limits (0/1).
Output ``outf`` (N, 8): d, dc, left witness xyz, right witness xyz.
Output ``outi`` (N, 4): left segment, right segment, status, joint (1-based, 0 if none).
Status: 0 ok, 1 left non-finite, 2 right non-finite, 3 left out of limits, 4 right out of
limits.

Code outside this module and system.py uses :class:`dualarm.system.SystemKernel`
(``DualArmSystem.kernel``), never these offsets.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dualarm.distance import _seg_seg_exact, _seg_seg_sampled

# The segment kernels of dualarm.distance are compiled into these (cache=True): numba does
# not notice when a callee or a tolerance changes, so after such a change delete
# src/dualarm/__pycache__/*.nbi and *.nbc.
HEADER = 14
H_RADII = 6
JOINT_BLOCK = 16

STATUS_OK = 0
STATUS_LEFT_NONFINITE = 1
STATUS_RIGHT_NONFINITE = 2
STATUS_LEFT_LIMIT = 3
STATUS_RIGHT_LIMIT = 4


def arm_block_size(n: int) -> int:
    """Number of float64 values of one arm's block for n joints."""
    return JOINT_BLOCK * n + 20


def z_to(u: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) taking z to the unit vector u (the identity, exactly, for u = z)."""
    u = np.asarray(u, dtype=np.float64)
    u = u / np.linalg.norm(u)
    if u[0] == 0.0 and u[1] == 0.0:
        return np.eye(3) if u[2] > 0 else np.diag([1.0, -1.0, -1.0])
    v = np.array([-u[1], u[0], 0.0])  # z x u
    c = u[2]
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + (K @ K) * (1.0 / (1.0 + c))


def _pack_arm(arm, base) -> np.ndarray:
    n = arm.n_joints
    out = np.empty(arm_block_size(n))
    Rs = [z_to(u) for u in arm.axes]
    prev = np.eye(3)
    for j in range(n):
        Rj = np.eye(4)
        Rj[:3, :3] = Rs[j]
        Pinv = np.eye(4)
        Pinv[:3, :3] = prev.T
        P = Pinv @ np.asarray(arm.origins[j]) @ Rj
        if j == 0:
            P = np.asarray(base) @ P
        b = JOINT_BLOCK * j
        out[b:b + 12] = P[:3].ravel()
        R = P[:3, :3]
        rx = (j > 0 and R[0, 0] == 1.0 and R[0, 1] == 0.0 and R[0, 2] == 0.0
              and R[1, 0] == 0.0 and R[2, 0] == 0.0)
        mask = sum(1 << k for k, fr in enumerate(arm.key_frames)
                   if fr == j + 1 or (j == n - 1 and fr == n + 1))
        out[b + 12] = ((1.0 if arm.joint_types[j] == "prismatic" else 0.0) + 2.0 * rx
                       + 4.0 * mask)
        out[b + 13] = arm.offsets[j]
        out[b + 14] = arm.lower[j]
        out[b + 15] = arm.upper[j]
        prev = Rs[j]
    last = np.eye(4)
    last[:3, :3] = prev.T
    tip = last @ np.asarray(arm.origins[n]) @ np.asarray(arm.tool)  # kernel frame n -> E frame
    k0 = JOINT_BLOCK * n
    for k, (fr, off) in enumerate(zip(arm.key_frames, arm.key_offsets, strict=True)):
        off = np.asarray(off, dtype=np.float64)
        if fr == 0:
            fr_k, o = 0, np.asarray(base)[:3, :3] @ off + np.asarray(base)[:3, 3]
        elif fr == n + 1:
            fr_k, o = n, tip[:3, :3] @ off + tip[:3, 3]
        else:
            fr_k, o = fr, Rs[fr - 1].T @ off
        out[k0 + 4 * k] = fr_k
        out[k0 + 4 * k + 1:k0 + 4 * k + 4] = o
    return out


def pack_params(left, right, base_left, base_right, radii, joint_tol) -> np.ndarray:
    """Pack the constant system description into the kernel's parameter vector."""
    bl = _pack_arm(left, base_left)
    br = _pack_arm(right, base_right)
    out = np.empty(HEADER + bl.size + br.size)
    out[0] = left.n_joints
    out[1] = HEADER
    out[2] = right.n_joints
    out[3] = HEADER + bl.size
    out[4] = joint_tol
    out[5] = out.size
    out[H_RADII:H_RADII + 8] = np.asarray(radii, dtype=np.float64).ravel()
    out[HEADER:HEADER + bl.size] = bl
    out[HEADER + bl.size:] = br
    return out


@njit(cache=True, error_model="numpy")
def _key_points(q, params, side, kp):
    """Key points A..E of one arm (side 0 left, 1 right) into kp (5, 3), in O_base.

    Returns status (0 ok, 1 non-finite q)."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    for j in range(n):
        if not math.isfinite(q[j]):
            return 1
    ko = o + 16 * n
    for k in range(5):
        if params[ko + 4 * k] == 0.0:
            kp[k, 0] = params[ko + 4 * k + 1]
            kp[k, 1] = params[ko + 4 * k + 2]
            kp[k, 2] = params[ko + 4 * k + 3]
    r00 = params[o]
    r01 = params[o + 1]
    r02 = params[o + 2]
    px = params[o + 3]
    r10 = params[o + 4]
    r11 = params[o + 5]
    r12 = params[o + 6]
    py = params[o + 7]
    r20 = params[o + 8]
    r21 = params[o + 9]
    r22 = params[o + 10]
    pz = params[o + 11]
    for j in range(n):
        b = o + 16 * j
        flags = int(params[b + 12])
        if j > 0:
            # (R, p) <- (R, p) @ P_j
            tx = params[b + 3]
            ty = params[b + 7]
            tz = params[b + 11]
            px += r00 * tx + r01 * ty + r02 * tz
            py += r10 * tx + r11 * ty + r12 * tz
            pz += r20 * tx + r21 * ty + r22 * tz
            if flags & 2:
                # rotation about x (a DH row): columns 1, 2 turn by (ca, sa)
                ca = params[b + 5]
                sa = params[b + 9]
                n01 = r01 * ca + r02 * sa
                n02 = r02 * ca - r01 * sa
                n11 = r11 * ca + r12 * sa
                n12 = r12 * ca - r11 * sa
                n21 = r21 * ca + r22 * sa
                n22 = r22 * ca - r21 * sa
                r01, r02 = n01, n02
                r11, r12 = n11, n12
                r21, r22 = n21, n22
            else:
                a00 = params[b]
                a01 = params[b + 1]
                a02 = params[b + 2]
                a10 = params[b + 4]
                a11 = params[b + 5]
                a12 = params[b + 6]
                a20 = params[b + 8]
                a21 = params[b + 9]
                a22 = params[b + 10]
                n00 = r00 * a00 + r01 * a10 + r02 * a20
                n01 = r00 * a01 + r01 * a11 + r02 * a21
                n02 = r00 * a02 + r01 * a12 + r02 * a22
                n10 = r10 * a00 + r11 * a10 + r12 * a20
                n11 = r10 * a01 + r11 * a11 + r12 * a21
                n12 = r10 * a02 + r11 * a12 + r12 * a22
                n20 = r20 * a00 + r21 * a10 + r22 * a20
                n21 = r20 * a01 + r21 * a11 + r22 * a21
                n22 = r20 * a02 + r21 * a12 + r22 * a22
                r00, r01, r02 = n00, n01, n02
                r10, r11, r12 = n10, n11, n12
                r20, r21, r22 = n20, n21, n22
        x = q[j] + params[b + 13]
        if flags & 1:
            px += r02 * x
            py += r12 * x
            pz += r22 * x
        else:
            ct = math.cos(x)
            st = math.sin(x)
            # R <- R @ Rz(x)
            n00 = r00 * ct + r01 * st
            n01 = r01 * ct - r00 * st
            n10 = r10 * ct + r11 * st
            n11 = r11 * ct - r10 * st
            n20 = r20 * ct + r21 * st
            n21 = r21 * ct - r20 * st
            r00, r01 = n00, n01
            r10, r11 = n10, n11
            r20, r21 = n20, n21
        mask = flags >> 2
        if mask:
            for k in range(5):
                if (mask >> k) & 1:
                    ox = params[ko + 4 * k + 1]
                    oy = params[ko + 4 * k + 2]
                    oz = params[ko + 4 * k + 3]
                    kp[k, 0] = px + r00 * ox + r01 * oy + r02 * oz
                    kp[k, 1] = py + r10 * ox + r11 * oy + r12 * oz
                    kp[k, 2] = pz + r20 * ox + r21 * oy + r22 * oz
    return 0


@njit(cache=True, error_model="numpy")
def _limit_joint(q, params, side, tol):
    """1-based index of the first joint outside its limits, 0 if none."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    for j in range(n):
        b = o + 16 * j
        if q[j] < params[b + 14] - tol or q[j] > params[b + 15] + tol:
            return j + 1
    return 0


@njit(cache=True, error_model="numpy")
def _one(ql, qr, params, pairs, ints, outf, outi, kpl, kpr, sph):
    """One configuration: ql (n_left,), qr (n_right,); writes outf (8,) and outi (4,).

    kpl, kpr (5, 3) and sph (8, 4) are scratch space, allocated once by the caller (no
    allocation per configuration)."""
    method = int(ints[0])
    m = int(ints[1])
    n = int(ints[2])
    check = int(ints[3])
    tol = params[4]
    rad = H_RADII
    outi[3] = 0
    if _key_points(ql, params, 0, kpl) != 0:
        outi[2] = 1
    elif _key_points(qr, params, 1, kpr) != 0:
        outi[2] = 2
    else:
        outi[2] = 0
        if check != 0:
            jl = _limit_joint(ql, params, 0, tol)
            if jl != 0:
                outi[2] = 3
                outi[3] = jl
            else:
                jr = _limit_joint(qr, params, 1, tol)
                if jr != 0:
                    outi[2] = 4
                    outi[3] = jr
    if outi[2] == 1 or outi[2] == 2:
        for c in range(8):
            outf[c] = np.nan
        outi[0] = -1
        outi[1] = -1
        return
    best_c = np.inf
    best_d = np.inf
    bi = -1
    bj = -1
    bs = 0.0
    bt = 0.0
    # Bounding spheres (midpoint, half length + radius) give a lower bound on each pair's
    # clearance, |m_i - m_j| - rho_i - rho_j, so a pair that cannot beat the best so far is
    # skipped without changing the result (the bound is conservative).
    for g in range(8):
        kp = kpl if g < 4 else kpr
        i = g % 4
        hx = 0.5 * (kp[i + 1, 0] - kp[i, 0])
        hy = 0.5 * (kp[i + 1, 1] - kp[i, 1])
        hz = 0.5 * (kp[i + 1, 2] - kp[i, 2])
        sph[g, 0] = kp[i, 0] + hx
        sph[g, 1] = kp[i, 1] + hy
        sph[g, 2] = kp[i, 2] + hz
        sph[g, 3] = math.sqrt(hx * hx + hy * hy + hz * hz) + params[rad + g]
    for p in range(pairs.shape[0]):
        i = int(pairs[p, 0])
        j = int(pairs[p, 1])
        if best_c < np.inf:
            x = best_c + sph[i, 3] + sph[4 + j, 3]
            if x <= 0.0:
                continue
            mx = sph[i, 0] - sph[4 + j, 0]
            my = sph[i, 1] - sph[4 + j, 1]
            mz = sph[i, 2] - sph[4 + j, 2]
            if mx * mx + my * my + mz * mz >= x * x:
                continue
        if method == 0:
            dd, s, t = _seg_seg_exact(
                kpl[i, 0], kpl[i, 1], kpl[i, 2], kpl[i + 1, 0], kpl[i + 1, 1], kpl[i + 1, 2],
                kpr[j, 0], kpr[j, 1], kpr[j, 2], kpr[j + 1, 0], kpr[j + 1, 1], kpr[j + 1, 2])
        else:
            dd, s, t = _seg_seg_sampled(
                kpl[i, 0], kpl[i, 1], kpl[i, 2], kpl[i + 1, 0], kpl[i + 1, 1], kpl[i + 1, 2],
                kpr[j, 0], kpr[j, 1], kpr[j, 2], kpr[j + 1, 0], kpr[j + 1, 1], kpr[j + 1, 2],
                m, n)
        cc = dd - params[rad + i] - params[rad + 4 + j]
        if cc < best_c:
            best_c = cc
            best_d = dd
            bi = i
            bj = j
            bs = s
            bt = t
    outf[0] = best_d
    outf[1] = best_c
    for c in range(3):
        outf[2 + c] = kpl[bi, c] + bs * (kpl[bi + 1, c] - kpl[bi, c])
        outf[5 + c] = kpr[bj, c] + bt * (kpr[bj + 1, c] - kpr[bj, c])
    outi[0] = bi
    outi[1] = bj


@njit(cache=True, error_model="numpy")
def evaluate_serial(qL, qR, params, pairs, ints, outf, outi):
    """Evaluate all N configurations on one thread. qL (N, n_left), qR (N, n_right),
    C-contiguous."""
    kpl = np.empty((5, 3))
    kpr = np.empty((5, 3))
    sph = np.empty((8, 4))
    for k in range(qL.shape[0]):
        _one(qL[k], qR[k], params, pairs, ints, outf[k], outi[k], kpl, kpr, sph)


@njit(cache=True, error_model="numpy", parallel=True)
def evaluate_parallel(qL, qR, params, pairs, ints, outf, outi):
    """As evaluate_serial, split over numba's threads in chunks."""
    N = qL.shape[0]
    chunk = 256
    nchunks = (N + chunk - 1) // chunk
    for c in prange(nchunks):
        kpl = np.empty((5, 3))
        kpr = np.empty((5, 3))
        sph = np.empty((8, 4))
        for k in range(c * chunk, min(N, (c + 1) * chunk)):
            _one(qL[k], qR[k], params, pairs, ints, outf[k], outi[k], kpl, kpr, sph)


@njit(cache=True, error_model="numpy")
def key_points_serial(q, params, side, out):
    """Key points of one arm (side 0 left, 1 right) for N configurations into out (N, 5, 3),
    in O_base; returns the number of rows with non-finite q (their key points are NaN)."""
    bad = 0
    for k in range(q.shape[0]):
        if _key_points(q[k], params, side, out[k]) != 0:
            bad += 1
            for i in range(5):
                for c in range(3):
                    out[k, i, c] = np.nan
    return bad



def pack_single(params: np.ndarray, pairs: np.ndarray, ints: np.ndarray) -> np.ndarray:
    """All constants of the single-configuration path in one float vector (few arguments
    means a cheaper numba dispatch): params, then the 4 ints, then the pairs, flattened."""
    return np.concatenate([params, ints.astype(np.float64), pairs.astype(np.float64).ravel()])


#: Size of the buffer of evaluate_one: outf (8), outi (4), kpl (15), kpr (15), sph (32).
ONE_BUFFER = 74


@njit(cache=True, error_model="numpy")
def evaluate_one(ql, qr, cfg, buf):
    """One configuration, the low-latency path: no allocation at all.

    ql (n_left,), qr (n_right,); cfg from pack_single; buf (ONE_BUFFER,) float64: buf[0:8]
    receives d, dc, the left and the right witness point, the rest is scratch.
    Returns (d, dc, left segment, right segment, status, joint).
    """
    if buf.shape[0] < ONE_BUFFER or ql.shape[0] != int(cfg[0]) or qr.shape[0] != int(cfg[2]):
        raise ValueError("evaluate_one: buffer or joint vector of the wrong size")
    npar = int(cfg[5])
    params = cfg[:npar]
    ints = cfg[npar:npar + 4]
    pairs = cfg[npar + 4:].reshape(-1, 2)
    outf = buf[0:8]
    outi = buf[8:12]
    _one(ql, qr, params, pairs, ints, outf, outi, buf[12:27].reshape(5, 3),
         buf[27:42].reshape(5, 3), buf[42:74].reshape(8, 4))
    return outf[0], outf[1], int(outi[0]), int(outi[1]), int(outi[2]), int(outi[3])
