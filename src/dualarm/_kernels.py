"""Compiled kernel of DualArmSystem: kinematics of both arms + all pair distances.

One call evaluates a batch of configurations with no allocation in the loop. The constant
description of the system is packed into one float vector (``pack_params``) so the numba
dispatcher checks few arguments (a single configuration costs a few microseconds in all).

Layout of ``params`` (float64): per arm (left, then right) a block of ``ARM_BLOCK`` values:
    [0:35)   DH, 7 rows of (d, a, cos alpha, sin alpha, theta_offset)
    [35:42)  lower limits, [42:49) upper limits (rad)
    [49:61)  base transform O_base -> arm base frame, rows 0..2 of the (4, 4), row-major
    [61:73)  tool transform, rows 0..2, row-major
then 8 radii: left segments AB, BC, CD, DE, right segments A'B'..D'E' (m), then the joint
limit tolerance (rad).

``ints`` (int64): method (0 exact, 1 sampled), m, n, check_limits (0/1).
Output ``outf`` (N, 8): d, dc, left witness xyz, right witness xyz.
Output ``outi`` (N, 4): left segment, right segment, status, joint (1-based, 0 if none).
Status: 0 ok, 1 left non-finite, 2 right non-finite, 3 left out of limits, 4 right out of
limits.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dualarm.distance import _seg_seg_exact, _seg_seg_sampled

# The segment kernels of dualarm.distance are compiled into these (cache=True): numba does
# not notice when a callee or a tolerance changes, so after such a change delete
# src/dualarm/__pycache__/*.nbi and *.nbc.
ARM_BLOCK = 73
N_PARAMS = 2 * ARM_BLOCK + 8 + 1

STATUS_OK = 0
STATUS_LEFT_NONFINITE = 1
STATUS_RIGHT_NONFINITE = 2
STATUS_LEFT_LIMIT = 3
STATUS_RIGHT_LIMIT = 4


def pack_params(left, right, base_left, base_right, radii, joint_tol) -> np.ndarray:
    """Pack the constant system description into the kernel's parameter vector."""
    out = np.empty(N_PARAMS)
    for k, (arm, base) in enumerate(((left, base_left), (right, base_right))):
        o = k * ARM_BLOCK
        dh = np.stack([arm.d, arm.a, np.cos(arm.alpha), np.sin(arm.alpha), arm.theta_offset],
                      axis=1)
        out[o:o + 35] = dh.ravel()
        out[o + 35:o + 42] = arm.lower
        out[o + 42:o + 49] = arm.upper
        out[o + 49:o + 61] = np.asarray(base)[:3].ravel()
        out[o + 61:o + 73] = np.asarray(arm.tool)[:3].ravel()
    out[2 * ARM_BLOCK:2 * ARM_BLOCK + 8] = np.asarray(radii, dtype=np.float64).ravel()
    out[-1] = joint_tol
    return out


@njit(cache=True, error_model="numpy")
def _key_points(q, params, o, kp):
    """Key points A..E of one arm into kp (5, 3), in O_base. Returns status (0 ok, 1, 2)."""
    for j in range(7):
        if not math.isfinite(q[j]):
            return 1
    # start from the base transform
    r00 = params[o + 49]
    r01 = params[o + 50]
    r02 = params[o + 51]
    px = params[o + 52]
    r10 = params[o + 53]
    r11 = params[o + 54]
    r12 = params[o + 55]
    py = params[o + 56]
    r20 = params[o + 57]
    r21 = params[o + 58]
    r22 = params[o + 59]
    pz = params[o + 60]
    kp[0, 0] = px
    kp[0, 1] = py
    kp[0, 2] = pz
    for j in range(7):
        b = o + 5 * j
        d = params[b]
        a = params[b + 1]
        ca = params[b + 2]
        sa = params[b + 3]
        th = q[j] + params[b + 4]
        ct = math.cos(th)
        st = math.sin(th)
        # A = [[ct, -st ca, st sa, a ct], [st, ct ca, -ct sa, a st], [0, sa, ca, d]]
        # p += R @ (a ct, a st, d)
        tx = a * ct
        ty = a * st
        px += r00 * tx + r01 * ty + r02 * d
        py += r10 * tx + r11 * ty + r12 * d
        pz += r20 * tx + r21 * ty + r22 * d
        # R = R @ A[:3, :3]
        n00 = r00 * ct + r01 * st
        n01 = -r00 * st * ca + r01 * ct * ca + r02 * sa
        n02 = r00 * st * sa - r01 * ct * sa + r02 * ca
        n10 = r10 * ct + r11 * st
        n11 = -r10 * st * ca + r11 * ct * ca + r12 * sa
        n12 = r10 * st * sa - r11 * ct * sa + r12 * ca
        n20 = r20 * ct + r21 * st
        n21 = -r20 * st * ca + r21 * ct * ca + r22 * sa
        n22 = r20 * st * sa - r21 * ct * sa + r22 * ca
        r00, r01, r02 = n00, n01, n02
        r10, r11, r12 = n10, n11, n12
        r20, r21, r22 = n20, n21, n22
        if j == 1 or j == 3 or j == 5:
            k = (j + 1) // 2
            kp[k, 0] = px
            kp[k, 1] = py
            kp[k, 2] = pz
    t = o + 61
    tx = params[t + 3]
    ty = params[t + 7]
    tz = params[t + 11]
    kp[4, 0] = px + r00 * tx + r01 * ty + r02 * tz
    kp[4, 1] = py + r10 * tx + r11 * ty + r12 * tz
    kp[4, 2] = pz + r20 * tx + r21 * ty + r22 * tz
    return 0


@njit(cache=True, error_model="numpy")
def _limit_joint(q, params, o, tol):
    """1-based index of the first joint outside its limits, 0 if none."""
    for j in range(7):
        if q[j] < params[o + 35 + j] - tol or q[j] > params[o + 42 + j] + tol:
            return j + 1
    return 0


@njit(cache=True, error_model="numpy")
def _one(ql, qr, params, pairs, ints, outf, outi, kpl, kpr, sph):
    """One configuration: ql, qr (7,) rad; writes outf (8,) and outi (4,).

    kpl, kpr (5, 3) and sph (8, 4) are scratch space, allocated once by the caller (no
    allocation per configuration)."""
    method = int(ints[0])
    m = int(ints[1])
    n = int(ints[2])
    check = int(ints[3])
    tol = params[params.shape[0] - 1]
    rad = 2 * ARM_BLOCK
    outi[3] = 0
    if _key_points(ql, params, 0, kpl) != 0:
        outi[2] = 1
    elif _key_points(qr, params, ARM_BLOCK, kpr) != 0:
        outi[2] = 2
    else:
        outi[2] = 0
        if check != 0:
            jl = _limit_joint(ql, params, 0, tol)
            if jl != 0:
                outi[2] = 3
                outi[3] = jl
            else:
                jr = _limit_joint(qr, params, ARM_BLOCK, tol)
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
    """Evaluate all N configurations on one thread. qL, qR: (N, 7) C-contiguous."""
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
def key_points_serial(q, params, o, out):
    """Key points of one arm for N configurations into out (N, 5, 3); returns #non-finite."""
    bad = 0
    for k in range(q.shape[0]):
        if _key_points(q[k], params, o, out[k]) != 0:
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

    ql, qr: (7,); cfg from pack_single; buf (ONE_BUFFER,) float64: buf[0:8] receives
    d, dc, the left and the right witness point, the rest is scratch.
    Returns (d, dc, left segment, right segment, status, joint).
    """
    if buf.shape[0] < ONE_BUFFER or ql.shape[0] != 7 or qr.shape[0] != 7:
        raise ValueError("evaluate_one: buffer or joint vector of the wrong size")
    params = cfg[:N_PARAMS]
    ints = cfg[N_PARAMS:N_PARAMS + 4]
    pairs = cfg[N_PARAMS + 4:].reshape(-1, 2)
    outf = buf[0:8]
    outi = buf[8:12]
    _one(ql, qr, params, pairs, ints, outf, outi, buf[12:27].reshape(5, 3),
         buf[27:42].reshape(5, 3), buf[42:74].reshape(8, 4))
    return outf[0], outf[1], int(outi[0]), int(outi[1]), int(outi[2]), int(outi[3])
