"""Compiled kernel of DualArmSystem: kinematics of both arms + all pair distances.

One call evaluates a batch of configurations with no allocation in the loop. The constant
description of the system is packed into one float vector
(:func:`dualarm.distance._layout.pack_params`, whose docstring gives the layout of
``params``, ``ints``, the outputs and the status codes) so the numba dispatcher checks few
arguments (a single configuration costs a few
microseconds in all).

Kinematics is the chain of :mod:`dualarm.model.arm` (DH and URDF arms alike), with every
joint axis turned onto z at pack time: with ``R_j`` a rotation taking z to ``axes[j]``,
kernel frame ``j + 1`` is chain frame ``j + 1`` rotated by ``R_j`` (same origin), so each
joint is ``P_j`` (fixed, ``R_(j-1)^T origins[j] R_j``) followed by ``Rz(q_j + offset_j)`` or
``Tz(q_j + offset_j)``. The base transform is folded into ``P_0``; a key point is a point
fixed in one kernel frame (key points of frame 0 are constants in O_base, the tip and tool
are folded into key points of frame n).

The single-configuration functions (:func:`evaluate_one`, :func:`key_points_serial`) are
also compiled ahead of time at install (:mod:`dualarm.distance._aot`); importing this module imports
numba, so code that does not need a JIT kernel reaches them through ``dualarm.distance._aot``.

Code outside this module, _aot.py and system.py uses :class:`dualarm.distance.system.SystemKernel`
(``DualArmSystem.kernel``), never these functions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dualarm.distance._layout import (
    H_RADII,
    STATUS_LEFT_LIMIT,
    STATUS_LEFT_NONFINITE,
    STATUS_OK,
    STATUS_RIGHT_LIMIT,
    STATUS_RIGHT_NONFINITE,
)
from dualarm.distance.segment import _EPS_LEN, _EPS_PAR, _seg_seg_exact, _seg_seg_sampled

# The segment kernels of dualarm.distance.segment and the constants of
# dualarm.distance._layout are compiled into these (cache=True): numba does not notice when
# a callee or a constant of another module changes, so after such a change delete
# src/dualarm/distance/__pycache__/*.nbi and *.nbc.
# (The ahead-of-time module is keyed on a hash of all these files: dualarm.distance._aot.)

# -- sin and cos, vectorised ----------------------------------------------------------------
# fdlibm's argument reduction (x - k pi/2 with pi/2 split in three 33-bit parts, so k * part
# is exact for |k| < 2^20) and its minimax polynomials on [-pi/4, pi/4] (__kernel_sin,
# __kernel_cos), written without branches so that LLVM vectorises the loop across
# configurations. Error bound (tested in tests/distance/test_system.py): absolute error <= 4.5e-16
# against np.sin / np.cos for |x| <= SINCOS_MAX (measured maximum 2.2e-16, one ulp of 1, on
# 5 * 10^5 points); beyond SINCOS_MAX (1e5 rad, never a joint angle) it falls back to
# math.sin / math.cos, and inf gives NaN. The kernel's FK amplifies an angle error by the
# lever arm (< 2 m), so key points move by < 1e-15 m per joint against np.sin / np.cos.
SINCOS_MAX = 1.0e5
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


@njit(cache=True, error_model="numpy")
def sincos(x, s, c, m):
    """s[i], c[i] = sin(x[i]), cos(x[i]) for i < m (x, s, c 1-d float64)."""
    for i in range(m):
        xi = x[i]
        k = math.floor(xi * _TWO_OVER_PI + 0.5)
        r = ((xi - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
        z = r * r
        sp = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        cp = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (
            _C5 + z * _C6)))))
        qd = k - 4.0 * math.floor(k * 0.25)  # quadrant 0..3
        odd = (qd == 1.0) | (qd == 3.0)
        ss = cp if odd else sp
        cc = sp if odd else cp
        s[i] = -ss if qd >= 2.0 else ss
        c[i] = -cc if ((qd == 1.0) | (qd == 2.0)) else cc
    for i in range(m):
        ax = abs(x[i])
        if ax > SINCOS_MAX:
            if ax == math.inf:
                s[i] = np.nan
                c[i] = np.nan
            else:
                s[i] = math.sin(x[i])
                c[i] = math.cos(x[i])


@njit(cache=True, error_model="numpy")
def sincos1(x):
    """(sin x, cos x) for one x: the same operations as :func:`sincos`, so the same bits."""
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    sp = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    cp = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (
        _C5 + z * _C6)))))
    qd = k - 4.0 * math.floor(k * 0.25)
    odd = (qd == 1.0) | (qd == 3.0)
    ss = cp if odd else sp
    cc = sp if odd else cp
    sv = -ss if qd >= 2.0 else ss
    cv = -cc if ((qd == 1.0) | (qd == 2.0)) else cc
    ax = abs(x)
    if ax > SINCOS_MAX:
        if ax == math.inf:
            sv = np.nan
            cv = np.nan
        else:
            sv = math.sin(x)
            cv = math.cos(x)
    return sv, cv


@njit(cache=True, error_model="numpy")
def _fk_one(q, params, side, kp, check, tol):
    """Gather, check and key points of one configuration, scalar: the same operations in
    the same order as _gather + _fk_block, so the same bits. kp (5, 3, B), lane 0.

    Returns -1 (non-finite q), the 1-based first joint outside its limits, or 0."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    code = 0
    for j in range(n):
        x = q[j]
        if not math.isfinite(x):
            return -1
        b = o + 16 * j
        if check and code == 0 and (x < params[b + 14] - tol or x > params[b + 15] + tol):
            code = j + 1
    ko = o + 16 * n
    for k in range(5):
        if params[ko + 4 * k] == 0.0:
            kp[k, 0, 0] = params[ko + 4 * k + 1]
            kp[k, 1, 0] = params[ko + 4 * k + 2]
            kp[k, 2, 0] = params[ko + 4 * k + 3]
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
        bb = o + 16 * j
        flags = int(params[bb + 12])
        if j > 0:
            tx = params[bb + 3]
            ty = params[bb + 7]
            tz = params[bb + 11]
            px += r00 * tx + r01 * ty + r02 * tz
            py += r10 * tx + r11 * ty + r12 * tz
            pz += r20 * tx + r21 * ty + r22 * tz
            if flags & 2:
                ca = params[bb + 5]
                sa = params[bb + 9]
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
                a00 = params[bb]
                a01 = params[bb + 1]
                a02 = params[bb + 2]
                a10 = params[bb + 4]
                a11 = params[bb + 5]
                a12 = params[bb + 6]
                a20 = params[bb + 8]
                a21 = params[bb + 9]
                a22 = params[bb + 10]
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
        x = q[j] + params[bb + 13]
        if flags & 1:
            px += r02 * x
            py += r12 * x
            pz += r22 * x
        else:
            st, ct = sincos1(x)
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
                    kp[k, 0, 0] = px + r00 * ox + r01 * oy + r02 * oz
                    kp[k, 1, 0] = py + r10 * ox + r11 * oy + r12 * oz
                    kp[k, 2, 0] = pz + r20 * ox + r21 * oy + r22 * oz
    return code


# -- one block of configurations ---------------------------------------------------------
#: Configurations per block (the vector loops run across them).
BLOCK = 64


@njit(cache=True, error_model="numpy")
def _gather(q, params, side, A, lane, check, tol):
    """q (n,) of one configuration + offsets -> column ``lane`` of A (n, B).

    Returns -1 if q has a non-finite value, else the 1-based first joint outside its limits
    (with ``check``), else 0."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    code = 0
    for j in range(n):
        x = q[j]
        if not math.isfinite(x):
            return -1
        b = o + 16 * j
        if check and code == 0 and (x < params[b + 14] - tol or x > params[b + 15] + tol):
            code = j + 1
        A[j, lane] = x + params[b + 13]
    return code


@njit(cache=True, error_model="numpy")
def _fk_block(A, params, side, m, S, sn, cs, kp):
    """Key points of one arm for m configurations: A (n, B) joint values + offsets,
    kp (5, 3, B) out, in O_base. S (12, B), sn, cs (B,) scratch."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    ko = o + 16 * n
    for k in range(5):
        if params[ko + 4 * k] == 0.0:
            for c in range(3):
                v = params[ko + 4 * k + 1 + c]
                for b in range(m):
                    kp[k, c, b] = v
    for j in range(n):
        bb = o + 16 * j
        flags = int(params[bb + 12])
        if j == 0:
            for r in range(3):
                for c in range(3):
                    v = params[bb + 4 * r + c]
                    for b in range(m):
                        S[3 * r + c, b] = v
                v = params[bb + 4 * r + 3]
                for b in range(m):
                    S[9 + r, b] = v
        else:
            tx = params[bb + 3]
            ty = params[bb + 7]
            tz = params[bb + 11]
            if flags & 2:
                # rotation about x (a DH row): columns 1, 2 turn by (ca, sa)
                ca = params[bb + 5]
                sa = params[bb + 9]
                for b in range(m):
                    r00 = S[0, b]
                    r01 = S[1, b]
                    r02 = S[2, b]
                    r10 = S[3, b]
                    r11 = S[4, b]
                    r12 = S[5, b]
                    r20 = S[6, b]
                    r21 = S[7, b]
                    r22 = S[8, b]
                    S[9, b] += r00 * tx + r01 * ty + r02 * tz
                    S[10, b] += r10 * tx + r11 * ty + r12 * tz
                    S[11, b] += r20 * tx + r21 * ty + r22 * tz
                    S[1, b] = r01 * ca + r02 * sa
                    S[2, b] = r02 * ca - r01 * sa
                    S[4, b] = r11 * ca + r12 * sa
                    S[5, b] = r12 * ca - r11 * sa
                    S[7, b] = r21 * ca + r22 * sa
                    S[8, b] = r22 * ca - r21 * sa
            else:
                a00 = params[bb]
                a01 = params[bb + 1]
                a02 = params[bb + 2]
                a10 = params[bb + 4]
                a11 = params[bb + 5]
                a12 = params[bb + 6]
                a20 = params[bb + 8]
                a21 = params[bb + 9]
                a22 = params[bb + 10]
                for b in range(m):
                    r00 = S[0, b]
                    r01 = S[1, b]
                    r02 = S[2, b]
                    r10 = S[3, b]
                    r11 = S[4, b]
                    r12 = S[5, b]
                    r20 = S[6, b]
                    r21 = S[7, b]
                    r22 = S[8, b]
                    S[9, b] += r00 * tx + r01 * ty + r02 * tz
                    S[10, b] += r10 * tx + r11 * ty + r12 * tz
                    S[11, b] += r20 * tx + r21 * ty + r22 * tz
                    S[0, b] = r00 * a00 + r01 * a10 + r02 * a20
                    S[1, b] = r00 * a01 + r01 * a11 + r02 * a21
                    S[2, b] = r00 * a02 + r01 * a12 + r02 * a22
                    S[3, b] = r10 * a00 + r11 * a10 + r12 * a20
                    S[4, b] = r10 * a01 + r11 * a11 + r12 * a21
                    S[5, b] = r10 * a02 + r11 * a12 + r12 * a22
                    S[6, b] = r20 * a00 + r21 * a10 + r22 * a20
                    S[7, b] = r20 * a01 + r21 * a11 + r22 * a21
                    S[8, b] = r20 * a02 + r21 * a12 + r22 * a22
        if flags & 1:
            for b in range(m):
                x = A[j, b]
                S[9, b] += S[2, b] * x
                S[10, b] += S[5, b] * x
                S[11, b] += S[8, b] * x
        else:
            sincos(A[j], sn, cs, m)
            # R <- R @ Rz(x)
            for b in range(m):
                ct = cs[b]
                st = sn[b]
                r00 = S[0, b]
                r01 = S[1, b]
                r10 = S[3, b]
                r11 = S[4, b]
                r20 = S[6, b]
                r21 = S[7, b]
                S[0, b] = r00 * ct + r01 * st
                S[1, b] = r01 * ct - r00 * st
                S[3, b] = r10 * ct + r11 * st
                S[4, b] = r11 * ct - r10 * st
                S[6, b] = r20 * ct + r21 * st
                S[7, b] = r21 * ct - r20 * st
        mask = flags >> 2
        for k in range(5):
            if (mask >> k) & 1:
                ox = params[ko + 4 * k + 1]
                oy = params[ko + 4 * k + 2]
                oz = params[ko + 4 * k + 3]
                for b in range(m):
                    kp[k, 0, b] = S[9, b] + S[0, b] * ox + S[1, b] * oy + S[2, b] * oz
                    kp[k, 1, b] = S[10, b] + S[3, b] * ox + S[4, b] * oy + S[5, b] * oz
                    kp[k, 2, b] = S[11, b] + S[6, b] * ox + S[7, b] * oy + S[8, b] * oz


@njit(cache=True, error_model="numpy")
def _pairs_lane(kpl, kpr, b, params, pairs, method, m, n, outf, outi, k, sph):
    """Closest pair of configuration (lane) b: writes outf[k] (d, dc, witnesses) and
    outi[k, 0:2] (segments). kpl, kpr (5, 3, B); sph (8, 4) scratch."""
    rad = H_RADII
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
        i = g % 4
        if g < 4:
            hx = 0.5 * (kpl[i + 1, 0, b] - kpl[i, 0, b])
            hy = 0.5 * (kpl[i + 1, 1, b] - kpl[i, 1, b])
            hz = 0.5 * (kpl[i + 1, 2, b] - kpl[i, 2, b])
            sph[g, 0] = kpl[i, 0, b] + hx
            sph[g, 1] = kpl[i, 1, b] + hy
            sph[g, 2] = kpl[i, 2, b] + hz
        else:
            hx = 0.5 * (kpr[i + 1, 0, b] - kpr[i, 0, b])
            hy = 0.5 * (kpr[i + 1, 1, b] - kpr[i, 1, b])
            hz = 0.5 * (kpr[i + 1, 2, b] - kpr[i, 2, b])
            sph[g, 0] = kpr[i, 0, b] + hx
            sph[g, 1] = kpr[i, 1, b] + hy
            sph[g, 2] = kpr[i, 2, b] + hz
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
                kpl[i, 0, b], kpl[i, 1, b], kpl[i, 2, b],
                kpl[i + 1, 0, b], kpl[i + 1, 1, b], kpl[i + 1, 2, b],
                kpr[j, 0, b], kpr[j, 1, b], kpr[j, 2, b],
                kpr[j + 1, 0, b], kpr[j + 1, 1, b], kpr[j + 1, 2, b])
        else:
            dd, s, t = _seg_seg_sampled(
                kpl[i, 0, b], kpl[i, 1, b], kpl[i, 2, b],
                kpl[i + 1, 0, b], kpl[i + 1, 1, b], kpl[i + 1, 2, b],
                kpr[j, 0, b], kpr[j, 1, b], kpr[j, 2, b],
                kpr[j + 1, 0, b], kpr[j + 1, 1, b], kpr[j + 1, 2, b], m, n)
        cc = dd - params[rad + i] - params[rad + 4 + j]
        if cc < best_c:
            best_c = cc
            best_d = dd
            bi = i
            bj = j
            bs = s
            bt = t
    outf[k, 0] = best_d
    outf[k, 1] = best_c
    for c in range(3):
        outf[k, 2 + c] = kpl[bi, c, b] + bs * (kpl[bi + 1, c, b] - kpl[bi, c, b])
        outf[k, 5 + c] = kpr[bj, c, b] + bt * (kpr[bj + 1, c, b] - kpr[bj, c, b])
    outi[k, 0] = bi
    outi[k, 1] = bj


@njit(cache=True, error_model="numpy")
def _exact_block(kpl, kpr, m, pairs, D, Sv, Tv, deg):
    """Exact distances of every pair for m configurations at once (the vector loop runs
    across configurations): D, Sv, Tv (P, B) receive d, s, t of pair p.

    The general case of dualarm.distance.segment._seg_seg_exact, written with selects instead of
    branches and the same operations in the same order, so the same bits. Where that
    function would take another branch (a point-like segment, parallel segments) deg[p, b]
    is set and the caller calls _seg_seg_exact itself."""
    for p in range(pairs.shape[0]):
        i = int(pairs[p, 0])
        j = int(pairs[p, 1])
        for b in range(m):
            p0x = kpl[i, 0, b]
            p0y = kpl[i, 1, b]
            p0z = kpl[i, 2, b]
            q0x = kpr[j, 0, b]
            q0y = kpr[j, 1, b]
            q0z = kpr[j, 2, b]
            d1x = kpl[i + 1, 0, b] - p0x
            d1y = kpl[i + 1, 1, b] - p0y
            d1z = kpl[i + 1, 2, b] - p0z
            d2x = kpr[j + 1, 0, b] - q0x
            d2y = kpr[j + 1, 1, b] - q0y
            d2z = kpr[j + 1, 2, b] - q0z
            rx = p0x - q0x
            ry = p0y - q0y
            rz = p0z - q0z
            a = d1x * d1x + d1y * d1y + d1z * d1z
            e = d2x * d2x + d2y * d2y + d2z * d2z
            f = d2x * rx + d2y * ry + d2z * rz
            c = d1x * rx + d1y * ry + d1z * rz
            bb = d1x * d2x + d1y * d2y + d1z * d2z
            cx = d1y * d2z - d1z * d2y
            cy = d1z * d2x - d1x * d2z
            cz = d1x * d2y - d1y * d2x
            denom = cx * cx + cy * cy + cz * cz
            deg[p, b] = (a <= _EPS_LEN) | (e <= _EPS_LEN) | (denom <= _EPS_PAR * a * e)
            s0 = (bb * f - c * e) / denom
            s0 = 0.0 if s0 < 0.0 else (1.0 if s0 > 1.0 else s0)
            t0 = (bb * s0 + f) / e
            sl = -c / a
            sl = 0.0 if sl < 0.0 else (1.0 if sl > 1.0 else sl)
            sh = (bb - c) / a
            sh = 0.0 if sh < 0.0 else (1.0 if sh > 1.0 else sh)
            lo = t0 < 0.0
            hi = t0 > 1.0
            s1 = sl if lo else (sh if hi else s0)
            t1 = 0.0 if lo else (1.0 if hi else t0)
            dx = rx + s1 * d1x - t1 * d2x
            dy = ry + s1 * d1y - t1 * d2y
            dz = rz + s1 * d1z - t1 * d2z
            D[p, b] = math.sqrt(dx * dx + dy * dy + dz * dz)
            Sv[p, b] = s1
            Tv[p, b] = t1


@njit(cache=True, error_model="numpy")
def _select_block(kpl, kpr, m, params, pairs, D, Sv, Tv, deg, best):
    """The closest pair of each of m configurations from _exact_block's results, in pair
    order with the first of equal dc winning (as in _pairs_lane): best (2, B) receives dc
    and the pair index p. Pairs flagged in deg are first recomputed by _seg_seg_exact."""
    rad = H_RADII
    for p in range(pairs.shape[0]):
        i = int(pairs[p, 0])
        j = int(pairs[p, 1])
        for b in range(m):
            if deg[p, b]:
                dd, s, t = _seg_seg_exact(
                    kpl[i, 0, b], kpl[i, 1, b], kpl[i, 2, b],
                    kpl[i + 1, 0, b], kpl[i + 1, 1, b], kpl[i + 1, 2, b],
                    kpr[j, 0, b], kpr[j, 1, b], kpr[j, 2, b],
                    kpr[j + 1, 0, b], kpr[j + 1, 1, b], kpr[j + 1, 2, b])
                D[p, b] = dd
                Sv[p, b] = s
                Tv[p, b] = t
    for b in range(m):
        best[0, b] = np.inf
        best[1, b] = -1.0
    for p in range(pairs.shape[0]):
        ri = params[rad + int(pairs[p, 0])]
        rj = params[rad + 4 + int(pairs[p, 1])]
        fp = float(p)
        for b in range(m):
            cc = D[p, b] - ri - rj
            better = cc < best[0, b]
            best[0, b] = cc if better else best[0, b]
            best[1, b] = fp if better else best[1, b]


@njit(cache=True, error_model="numpy")
def _write_lane(kpl, kpr, b, pairs, D, Sv, Tv, best, outf, outi, k):
    """outf[k], outi[k, 0:2] of configuration b from _select_block's choice."""
    p = int(best[1, b])
    bi = int(pairs[p, 0])
    bj = int(pairs[p, 1])
    bs = Sv[p, b]
    bt = Tv[p, b]
    outf[k, 0] = D[p, b]
    outf[k, 1] = best[0, b]
    for c in range(3):
        outf[k, 2 + c] = kpl[bi, c, b] + bs * (kpl[bi + 1, c, b] - kpl[bi, c, b])
        outf[k, 5 + c] = kpr[bj, c, b] + bt * (kpr[bj + 1, c, b] - kpr[bj, c, b])
    outi[k, 0] = bi
    outi[k, 1] = bj


@njit(cache=True, error_model="numpy")
def _finish_block(AL, AR, code, m, params, pairs, ints, outf, outi, k0, S, sn, cs, kpl, kpr,
                  sph, D, Sv, Tv, deg):
    """Key points and distances of configurations k0 .. k0 + m - 1 whose joint values are
    gathered in AL, AR; code (2, B): the _gather results (left, right). D, Sv, Tv, deg
    (P, B) scratch of _exact_block; sph: (8, 4) for the sampled method, (2, B) or larger
    for the exact one."""
    method = int(ints[0])
    mm = int(ints[1])
    nn = int(ints[2])
    _fk_block(AL, params, 0, m, S, sn, cs, kpl)
    _fk_block(AR, params, 1, m, S, sn, cs, kpr)
    if method == 0:
        _exact_block(kpl, kpr, m, pairs, D, Sv, Tv, deg)
        _select_block(kpl, kpr, m, params, pairs, D, Sv, Tv, deg, sph)
    for b in range(m):
        k = k0 + b
        cl = code[0, b]
        cr = code[1, b]
        outi[k, 3] = 0
        if cl < 0 or cr < 0:
            outi[k, 2] = STATUS_LEFT_NONFINITE if cl < 0 else STATUS_RIGHT_NONFINITE
            for c in range(8):
                outf[k, c] = np.nan
            outi[k, 0] = -1
            outi[k, 1] = -1
            continue
        if cl > 0:
            outi[k, 2] = STATUS_LEFT_LIMIT
            outi[k, 3] = cl
        elif cr > 0:
            outi[k, 2] = STATUS_RIGHT_LIMIT
            outi[k, 3] = cr
        else:
            outi[k, 2] = STATUS_OK
        if method == 0:
            _write_lane(kpl, kpr, b, pairs, D, Sv, Tv, sph, outf, outi, k)
        else:
            _pairs_lane(kpl, kpr, b, params, pairs, method, mm, nn, outf, outi, k, sph)


@njit(cache=True, error_model="numpy")
def _range(qL, qR, k_start, k_stop, params, pairs, ints, outf, outi):
    """Configurations k_start .. k_stop - 1, block by block (allocates its scratch once)."""
    nl = int(params[0])
    nr = int(params[2])
    check = int(ints[3]) != 0
    tol = params[4]
    AL = np.empty((nl, BLOCK))
    AR = np.empty((nr, BLOCK))
    code = np.empty((2, BLOCK), dtype=np.int64)
    S = np.empty((12, BLOCK))
    sn = np.empty(BLOCK)
    cs = np.empty(BLOCK)
    kpl = np.empty((5, 3, BLOCK))
    kpr = np.empty((5, 3, BLOCK))
    sph = np.empty((8, max(4, BLOCK)))
    npairs = pairs.shape[0]
    D = np.empty((npairs, BLOCK))
    Sv = np.empty((npairs, BLOCK))
    Tv = np.empty((npairs, BLOCK))
    deg = np.empty((npairs, BLOCK), dtype=np.bool_)
    for k0 in range(k_start, k_stop, BLOCK):
        m = min(BLOCK, k_stop - k0)
        for b in range(m):
            code[0, b] = _gather(qL[k0 + b], params, 0, AL, b, check, tol)
            code[1, b] = _gather(qR[k0 + b], params, 1, AR, b, check, tol)
        _finish_block(AL, AR, code, m, params, pairs, ints, outf, outi, k0, S, sn, cs, kpl,
                      kpr, sph, D, Sv, Tv, deg)
@njit(cache=True, error_model="numpy")
def evaluate_serial(qL, qR, params, pairs, ints, outf, outi):
    """Evaluate all N configurations on one thread. qL (N, n_left), qR (N, n_right)."""
    _range(qL, qR, 0, qL.shape[0], params, pairs, ints, outf, outi)


@njit(cache=True, error_model="numpy", parallel=True)
def evaluate_parallel(qL, qR, params, pairs, ints, outf, outi):
    """As evaluate_serial, split over numba's threads in chunks of 4 blocks."""
    N = qL.shape[0]
    chunk = 4 * BLOCK
    nchunks = (N + chunk - 1) // chunk
    for c in prange(nchunks):
        _range(qL, qR, c * chunk, min(N, (c + 1) * chunk), params, pairs, ints, outf, outi)


@njit(cache=True, error_model="numpy")
def key_points_serial(q, params, side, out):
    """Key points of one arm (side 0 left, 1 right) for N configurations into out (N, 5, 3),
    in O_base; returns the number of rows with non-finite q (their key points are NaN)."""
    n = int(params[2 * side])
    A = np.empty((n, BLOCK))
    S = np.empty((12, BLOCK))
    sn = np.empty(BLOCK)
    cs = np.empty(BLOCK)
    kp = np.empty((5, 3, BLOCK))
    ok = np.empty(BLOCK, dtype=np.bool_)
    bad = 0
    N = q.shape[0]
    for k0 in range(0, N, BLOCK):
        m = min(BLOCK, N - k0)
        for b in range(m):
            ok[b] = _gather(q[k0 + b], params, side, A, b, False, 0.0) == 0
        _fk_block(A, params, side, m, S, sn, cs, kp)
        for b in range(m):
            if ok[b]:
                for i in range(5):
                    for c in range(3):
                        out[k0 + b, i, c] = kp[i, c, b]
            else:
                bad += 1
                for i in range(5):
                    for c in range(3):
                        out[k0 + b, i, c] = np.nan
    return bad


@njit(cache=True, error_model="numpy")
def evaluate_one(ql, qr, cfg, buf):
    """One configuration, the low-latency path: no allocation at all. The same operations
    as the batch (scalar instead of across configurations), so the same bits.

    ql (n_left,), qr (n_right,) any strides; cfg from pack_single; buf float64 of at least
    ``one_buffer_size(n_left, n_right)``: buf[0:8] receives d, dc, the left and the right
    witness point, the rest is scratch. Returns (d, dc, left segment, right segment, status,
    joint).
    """
    if buf.shape[0] < 74 or ql.shape[0] != int(cfg[0]) or qr.shape[0] != int(cfg[2]):
        raise ValueError("evaluate_one: buffer or joint vector of the wrong size")
    npar = int(cfg[5])
    params = cfg[:npar]
    check = cfg[npar + 3] != 0.0
    tol = params[4]
    kpl = buf[12:27].reshape(5, 3, 1)
    kpr = buf[27:42].reshape(5, 3, 1)
    cl = _fk_one(ql, params, 0, kpl, check, tol)
    cr = _fk_one(qr, params, 1, kpr, check, tol) if cl >= 0 else 0
    if cl < 0 or cr < 0:
        for c in range(8):
            buf[c] = np.nan
        return (np.nan, np.nan, -1, -1,
                STATUS_LEFT_NONFINITE if cl < 0 else STATUS_RIGHT_NONFINITE, 0)
    status = STATUS_OK
    joint = 0
    if cl > 0:
        status = STATUS_LEFT_LIMIT
        joint = cl
    elif cr > 0:
        status = STATUS_RIGHT_LIMIT
        joint = cr
    ints = cfg[npar:npar + 4]
    pairs = cfg[npar + 4:].reshape(-1, 2)
    outf = buf[0:8].reshape(1, 8)
    outi = buf[8:12].reshape(1, 4)
    _pairs_lane(kpl, kpr, 0, params, pairs, int(ints[0]), int(ints[1]), int(ints[2]), outf,
                outi, 0, buf[42:74].reshape(8, 4))
    return outf[0, 0], outf[0, 1], int(outi[0, 0]), int(outi[0, 1]), status, joint
