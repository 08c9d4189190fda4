"""Compiled kernel of DualArmSystem: kinematics of both arms + the distance of every pair.

One call evaluates a batch of configurations with no allocation in the loop. The constant
description of the system is packed into one float vector (:func:`_layout.pack_params`,
whose docstring gives the layout of ``params``, ``ints``, the outputs and the status codes)
so the numba dispatcher checks few arguments (a single configuration costs a few
microseconds in all).

Kinematics is the chain of :mod:`dualarm.model.arm` (DH and URDF arms alike), with every
joint axis turned onto z at pack time: with ``R_j`` a rotation taking z to ``axes[j]``,
kernel frame ``j + 1`` is chain frame ``j + 1`` rotated by ``R_j`` (same origin), so each
joint is ``P_j`` (fixed, ``R_(j-1)^T origins[j] R_j``) followed by ``Rz(q_j + offset_j)`` or
``Tz(q_j + offset_j)``. The base transform is folded into ``P_0``; a point is fixed in one
kernel frame (points of frame 0 are constants in O_base, the tip and tool are folded into
points of frame n).

Distance: each pair (left element, right element) has the capsule clearance c = d - r_i -
r_j (d the distance between the elements' segments). A pair in which an element carries a
polytope and whose c is below the refinement limit K is *refined*: its value is
v = max(c, min(g, K)), g the certified GJK lower bound of the distance between the two
elements' cores (polytope, or segment with its radius subtracted) minus the polytopes'
inflation (:mod:`dualarm.distance._gjk`); every other pair's value is c. The result is the
pair of smallest value, the first in pair order among equal values. The single
configuration path finds it best first from bounding-sphere lower bounds, the batch
path from the capsule clearances of every pair; both visit every pair that could be the
answer, so they give the same pair and the same bits.

The single-configuration functions (:func:`evaluate_one`, :func:`key_points_serial`) and
the batch's unit of work (:func:`evaluate_range`) are also compiled ahead of time at
install (:mod:`dualarm._aot`); importing this module imports numba, so code that
does not need a JIT kernel reaches them through ``_aot``.

Code outside the distance package uses :class:`dualarm.distance.system.SystemKernel`
(``DualArmSystem.kernel``), never these functions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from dualarm.distance._gjk import GJK_STATE, gjk, gjk_resumable
from dualarm.distance._layout import (
    A_ELEM,
    A_KEY,
    A_PT0,
    A_PT1,
    BUF_FIXED,
    CAND,
    CAND_GJK,
    E_A,
    E_B,
    E_ETA,
    E_FRAME,
    E_NV,
    E_R,
    E_V0,
    ELEMENT,
    H_BUFFER,
    H_DENSE,
    H_E_LEFT,
    H_E_RIGHT,
    H_GJK_ITERS,
    H_GJK_TOL,
    H_LIMIT,
    H_POSES,
    H_VERTS,
    HEADER,
    J_LOWER,
    J_OFFSET,
    J_PT0,
    J_PT1,
    J_TYPE,
    J_UPPER,
    JOINT_BLOCK,
    P_HULL,
    P_I,
    P_J,
    P_LA,
    P_LB,
    P_RA,
    P_RB,
    P_RI,
    P_RJ,
    PAIR_COLS,
    STATUS_LEFT_LIMIT,
    STATUS_LEFT_NONFINITE,
    STATUS_OK,
    STATUS_RIGHT_LIMIT,
    STATUS_RIGHT_NONFINITE,
)
from dualarm.distance.segment import _EPS_LEN, _EPS_PAR, _seg_seg_exact, _seg_seg_sampled

# The segment kernels, the GJK routine and the layout constants are compiled into these
# (cache=True): numba does not notice when a callee or a constant of another module
# changes, so after such a change delete the package's __pycache__/*.nbi and *.nbc.
# (The ahead-of-time module is keyed on a hash of all these files: _aot.)

# -- views of the single configuration's buffer ---------------------------------------------
@intrinsic
def _view(typingctx, arr, start, shape):
    """``arr.ravel()[start:start + prod(shape)].reshape(shape)`` of a C-contiguous array,
    without numba's run-time reshape helper and without a reference count: the caller
    keeps ``arr`` alive while the view is used and has checked that the elements exist
    (nothing is checked here). ``start`` a flat element index, ``shape`` a tuple of ints."""
    if not (isinstance(arr, types.Array) and arr.layout == "C"
            and isinstance(shape, types.UniTuple) and isinstance(shape.dtype, types.Integer)):
        return None
    rettype = types.Array(arr.dtype, shape.count, "C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        out = make_array(sig.return_type)(context, builder)
        intp = context.get_value_type(types.intp)
        dims = [builder.sext(d, intp) if d.type.width < intp.width else d
                for d in cgutils.unpack_tuple(builder, args[2], shape.count)]
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(
            context.get_data_type(arr.dtype)))
        strides = [itemsize]
        for d in reversed(dims[1:]):
            strides.insert(0, builder.mul(strides[0], d))
        first = builder.sext(args[1], intp) if args[1].type.width < intp.width else args[1]
        populate_array(out, data=builder.gep(src.data, [first]),
                       shape=cgutils.pack_array(builder, dims),
                       strides=cgutils.pack_array(builder, strides),
                       itemsize=itemsize, meminfo=None)
        return out._getvalue()

    return rettype(arr, start, shape), codegen


# -- sin and cos, vectorised ----------------------------------------------------------------
# fdlibm's argument reduction (x - k pi/2 with pi/2 split in three 33-bit parts, so k * part
# is exact for |k| < 2^20) and its minimax polynomials on [-pi/4, pi/4] (__kernel_sin,
# __kernel_cos), written without branches so that LLVM vectorises the loop across
# configurations. Error bound (tested in tests/test_system.py): absolute error <= 4.5e-16
# against np.sin / np.cos for |x| <= SINCOS_MAX (measured maximum 2.2e-16, one ulp of 1, on
# 5 * 10^5 points); beyond SINCOS_MAX (1e5 rad, never a joint angle) it falls back to
# math.sin / math.cos, and inf gives NaN. The kernel's FK amplifies an angle error by the
# lever arm (< 2 m), so key points move by < 1e-15 m per joint against np.sin / np.cos.
# k and the quadrant are floats (np.floor, a vector instruction), not the integers of
# math.floor (a scalar conversion per lane): the same values wherever the result is used
# (|k| < 2^20 below SINCOS_MAX; beyond it the fallback overwrites the lane).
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
        k = np.floor(xi * _TWO_OVER_PI + 0.5)
        r = ((xi - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
        z = r * r
        sp = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        cp = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (
            _C5 + z * _C6)))))
        qd = k - 4.0 * np.floor(k * 0.25)  # quadrant 0..3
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


@njit(cache=True, error_model="numpy", inline="always")
def _fk_one(q, params, side, kp, P, check, tol, W):
    """Gather, check, points and frame poses of one configuration, scalar: the same
    operations in the same order as _gather + _fk_block, so the same bits. kp (K, 3, B)
    and P (n + 1, 12, B) (poses, written when params[H_POSES]), lane 0. W (>= 3 n,)
    scratch: the joint angles, then their sines and cosines, computed in one vector loop
    (:func:`sincos`) before the chain of frames needs them.

    Returns -1 (non-finite q), the 1-based first joint outside its limits, or 0."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    code = 0
    for j in range(n):
        x = q[j]
        if not math.isfinite(x):
            return -1
        b = o + JOINT_BLOCK * j
        if check and code == 0 and (x < params[b + J_LOWER] - tol
                                    or x > params[b + J_UPPER] + tol):
            code = j + 1
        W[j] = x + params[b + J_OFFSET]
    sincos(_view(W, 0, (n,)), _view(W, n, (n,)), _view(W, 2 * n, (n,)), n)
    ah = o + JOINT_BLOCK * n
    pt = ah + 9
    for k in range(int(params[ah + A_PT0]), int(params[ah + A_PT1])):
        kp[k, 0, 0] = params[pt + 3 * k]
        kp[k, 1, 0] = params[pt + 3 * k + 1]
        kp[k, 2, 0] = params[pt + 3 * k + 2]
    poses = params[H_POSES] != 0.0
    if poses:
        for c in range(12):
            P[0, c, 0] = 0.0
        P[0, 0, 0] = 1.0
        P[0, 5, 0] = 1.0
        P[0, 10, 0] = 1.0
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
        bb = o + JOINT_BLOCK * j
        flags = int(params[bb + J_TYPE])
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
        if flags & 1:
            x = W[j]
            px += r02 * x
            py += r12 * x
            pz += r22 * x
        else:
            st = W[n + j]
            ct = W[2 * n + j]
            n00 = r00 * ct + r01 * st
            n01 = r01 * ct - r00 * st
            n10 = r10 * ct + r11 * st
            n11 = r11 * ct - r10 * st
            n20 = r20 * ct + r21 * st
            n21 = r21 * ct - r20 * st
            r00, r01 = n00, n01
            r10, r11 = n10, n11
            r20, r21 = n20, n21
        for k in range(int(params[bb + J_PT0]), int(params[bb + J_PT1])):
            ox = params[pt + 3 * k]
            oy = params[pt + 3 * k + 1]
            oz = params[pt + 3 * k + 2]
            kp[k, 0, 0] = px + r00 * ox + r01 * oy + r02 * oz
            kp[k, 1, 0] = py + r10 * ox + r11 * oy + r12 * oz
            kp[k, 2, 0] = pz + r20 * ox + r21 * oy + r22 * oz
        if poses:
            f = j + 1
            P[f, 0, 0] = r00
            P[f, 1, 0] = r01
            P[f, 2, 0] = r02
            P[f, 3, 0] = px
            P[f, 4, 0] = r10
            P[f, 5, 0] = r11
            P[f, 6, 0] = r12
            P[f, 7, 0] = py
            P[f, 8, 0] = r20
            P[f, 9, 0] = r21
            P[f, 10, 0] = r22
            P[f, 11, 0] = pz
    return code


# -- one block of configurations ---------------------------------------------------------
#: Configurations per block (the vector loops run across them). 192 measured fastest of
#: 32 .. 512 on the 2-core host (one thread, 10^5 configurations of the paper's system,
#: iiwa7-covered and the per-link presets): 64 took 1.12x as long, 512 1.3x.
BLOCK = 192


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
        b = o + JOINT_BLOCK * j
        if check and code == 0 and (x < params[b + J_LOWER] - tol
                                    or x > params[b + J_UPPER] + tol):
            code = j + 1
        A[j, lane] = x + params[b + J_OFFSET]
    return code


@njit(cache=True, error_model="numpy")
def _gather_block(Q, k0, m, params, side, A, code, check, tol, X):
    """Rows k0 .. k0 + m - 1 of Q (N, n) + offsets -> A (n, B), joint by joint; code[side,
    b] receives what _gather returns for row k0 + b: -1 if it has a non-finite value, else
    the 1-based first joint outside its limits (with ``check``), else 0. (A row with a
    non-finite value gets A too; its outputs are NaN whatever A holds.) X (B,) scratch:
    one joint's column, copied out of the rows first so that the checks run as a vector
    loop (``x - x == 0`` is isfinite without a call)."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    for b in range(m):
        code[side, b] = 0
    for j in range(n):
        bj = o + JOINT_BLOCK * j
        lo = params[bj + J_LOWER] - tol
        up = params[bj + J_UPPER] + tol
        off = params[bj + J_OFFSET]
        for b in range(m):
            X[b] = Q[k0 + b, j]
        for b in range(m):  # selects, not branches: a vector loop
            x = X[b]
            A[j, b] = x + off
            c = code[side, b]
            out = check & (c == 0) & ((x < lo) | (x > up))
            c = j + 1 if out else c
            code[side, b] = c if x - x == 0.0 else -1


@njit(cache=True, error_model="numpy")
def _fk_block(A, params, side, m, S, sn, cs, kp, P):
    """Points of one arm for m configurations: A (n, B) joint values + offsets, kp (K, 3,
    B) out, in O_base; P (n + 1, 12, B) frame poses out when params[H_POSES]. S (12, B),
    sn, cs (B,) scratch."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    ah = o + JOINT_BLOCK * n
    pt = ah + 9
    for k in range(int(params[ah + A_PT0]), int(params[ah + A_PT1])):
        for c in range(3):
            v = params[pt + 3 * k + c]
            for b in range(m):
                kp[k, c, b] = v
    poses = params[H_POSES] != 0.0
    if poses:
        for c in range(12):
            v = 1.0 if (c == 0 or c == 5 or c == 10) else 0.0
            for b in range(m):
                P[0, c, b] = v
    for j in range(n):
        bb = o + JOINT_BLOCK * j
        flags = int(params[bb + J_TYPE])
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
        for k in range(int(params[bb + J_PT0]), int(params[bb + J_PT1])):
            ox = params[pt + 3 * k]
            oy = params[pt + 3 * k + 1]
            oz = params[pt + 3 * k + 2]
            for b in range(m):
                kp[k, 0, b] = S[9, b] + S[0, b] * ox + S[1, b] * oy + S[2, b] * oz
                kp[k, 1, b] = S[10, b] + S[3, b] * ox + S[4, b] * oy + S[5, b] * oz
                kp[k, 2, b] = S[11, b] + S[6, b] * ox + S[7, b] * oy + S[8, b] * oz
        if poses:
            f = j + 1
            for b in range(m):
                P[f, 0, b] = S[0, b]
                P[f, 1, b] = S[1, b]
                P[f, 2, b] = S[2, b]
                P[f, 3, b] = S[9, b]
                P[f, 4, b] = S[3, b]
                P[f, 5, b] = S[4, b]
                P[f, 6, b] = S[5, b]
                P[f, 7, b] = S[10, b]
                P[f, 8, b] = S[6, b]
                P[f, 9, b] = S[7, b]
                P[f, 10, b] = S[8, b]
                P[f, 11, b] = S[11, b]


# -- pairs -----------------------------------------------------------------------------------

@njit(cache=True, error_model="numpy", inline="always")
def _elem(params, side, e):
    """Offset in params of element e of arm ``side``."""
    o = int(params[2 * side + 1])
    return int(params[o + JOINT_BLOCK * int(params[2 * side]) + A_ELEM]) + ELEMENT * e


#: Scratch values of _refine: result 8, 40 spare, GJK output 8, two segments 12, two
#: poses 24.
REFINE_SCRATCH = 92


@njit(cache=True, error_model="numpy", inline="always")
def _core(kp, b, P, params, e, V, Vs, T):
    """The GJK core of element at params[e] in lane b: (vertex table, first vertex, count,
    inflation); T (12,) receives its pose. Vs (6,): scratch for a segment."""
    if params[e + E_V0] >= 0.0:
        f = int(params[e + E_FRAME])
        if f == 0:
            for c in range(12):
                T[c] = 0.0
            T[0] = 1.0
            T[5] = 1.0
            T[10] = 1.0
        else:
            for c in range(12):
                T[c] = P[f, c, b]
        return V, int(params[e + E_V0]), int(params[e + E_NV]), params[e + E_ETA]
    ia = int(params[e + E_A])
    ib = int(params[e + E_B])
    for c in range(3):
        Vs[c] = kp[ia, c, b]
        Vs[3 + c] = kp[ib, c, b]
    for c in range(12):
        T[c] = 0.0
    T[0] = 1.0
    T[5] = 1.0
    T[10] = 1.0
    return Vs, 0, 2, params[e + E_R]


@njit(cache=True, error_model="numpy")
def _refine(kpl, kpr, b, Pl, Pr, params, ei, ej, dx, dy, dz, stop, W, G, resume) -> bool:
    """The GJK value of the pair (left element at params[ei], right element at params[ej])
    in lane b: W[0] = g, the certified lower bound of the distance between the two cores
    minus their inflations (a segment core's inflation is its radius), m; W[1] = the
    distance between the cores' witness points (m); W[2:8] = the witnesses (left, right,
    O_base). (dx, dy, dz): GJK's first direction (the capsules' witness direction). GJK
    stops once g reaches ``stop`` (W[0] is then a lower bound of the value, not the value);
    returns whether W[0] is the converged value. W (REFINE_SCRATCH,): the rest is
    scratch. G (40 + GJK_STATE,): GJK's simplex and record (_gjk.gjk_resumable); with
    ``resume`` the run that left G, stopped early, goes on (dx, dy, dz unused), with the
    same bits as a run from the start."""
    v0 = int(params[H_VERTS])
    V = _view(params, v0, (params.shape[0] - v0,))
    Ta = _view(W, 68, (12,))
    Tb = _view(W, 80, (12,))
    Va, va, na, ia = _core(kpl, b, Pl, params, ei, V, _view(W, 56, (6,)), Ta)
    Vb, vb, nb, ib = _core(kpr, b, Pr, params, ej, V, _view(W, 62, (6,)), Tb)
    out = _view(W, 48, (8,))
    tol = params[H_GJK_TOL]
    gjk_resumable(Va, va, na, Ta, 0, Vb, vb, nb, Tb, 0, dx, dy, dz, tol,
                  int(params[H_GJK_ITERS]), stop + ia + ib, _view(G, 0, (4, 10)),
                  _view(G, 40, (GJK_STATE,)), out, resume)
    W[0] = out[0] - ia - ib
    W[1] = out[1]
    for c in range(6):
        W[2 + c] = out[2 + c]
    # whether the value is GJK's converged one (else it stopped at ``stop``)
    return out[0] - ia - ib < stop or out[1] - out[0] <= tol


@njit(cache=True, error_model="numpy", inline="always")
def _spheres(kpl, kpr, b, params, sph):
    """Bounding sphere (midpoint, half length + radius) of every element's capsule in lane
    b: sph (E_left + E_right, 4), left elements first."""
    el = int(params[H_E_LEFT])
    er = int(params[H_E_RIGHT])
    for g in range(el + er):
        side = 0 if g < el else 1
        e = _elem(params, side, g if side == 0 else g - el)
        ia = int(params[e + E_A])
        ib = int(params[e + E_B])
        kp = kpl if side == 0 else kpr
        hx = 0.5 * (kp[ib, 0, b] - kp[ia, 0, b])
        hy = 0.5 * (kp[ib, 1, b] - kp[ia, 1, b])
        hz = 0.5 * (kp[ib, 2, b] - kp[ia, 2, b])
        sph[g, 0] = kp[ia, 0, b] + hx
        sph[g, 1] = kp[ia, 1, b] + hy
        sph[g, 2] = kp[ia, 2, b] + hz
        sph[g, 3] = math.sqrt(hx * hx + hy * hy + hz * hz) + params[e + E_R]


@njit(cache=True, error_model="numpy")
def _best_first(kpl, kpr, b, Pl, Pr, params, pt, cand, nc, W):
    """Among the nc candidates cand[:nc] (pair index, key, d, s, t, state, witnesses, the
    capsule clearance, the capsule d), refine best first until the smallest key is final;
    returns its row. The key is always
    a lower bound of the pair's value. State 0: final (the capsule value), 1: to refine,
    2: refined (witnesses in cand[r, 6:12]), 3: partly refined (GJK stopped once its bound
    passed the next smallest key, or K: the key is that bound; K is then the value).

    The first of equal smallest keys is taken: a pair of lower index and the same value
    has a key no larger, so it is taken (and made final) first."""
    limit = params[H_LIMIT]
    while True:
        best = np.inf
        second = np.inf
        r = 0
        for c in range(nc):
            k = cand[c, 1]
            if k < best:
                second = best
                best = k
                r = c
            elif k < second:
                second = k
        state = cand[r, 5]
        if state == 0.0 or state == 2.0:
            return r
        p = int(cand[r, 0])
        ei = _elem(params, 0, int(pt[p, P_I]))
        ej = _elem(params, 1, int(pt[p, P_J]))
        la = int(pt[p, P_LA])
        lb = int(pt[p, P_LB])
        ra = int(pt[p, P_RA])
        rb = int(pt[p, P_RB])
        s = cand[r, 3]
        t = cand[r, 4]
        dx = (kpl[la, 0, b] + s * (kpl[lb, 0, b] - kpl[la, 0, b])
              - kpr[ra, 0, b] - t * (kpr[rb, 0, b] - kpr[ra, 0, b]))
        dy = (kpl[la, 1, b] + s * (kpl[lb, 1, b] - kpl[la, 1, b])
              - kpr[ra, 1, b] - t * (kpr[rb, 1, b] - kpr[ra, 1, b]))
        dz = (kpl[la, 2, b] + s * (kpl[lb, 2, b] - kpl[la, 2, b])
              - kpr[ra, 2, b] - t * (kpr[rb, 2, b] - kpr[ra, 2, b]))
        # a first pass may stop at the next key (it only has to show that this pair is not
        # the smallest); a pair that comes back (state 3) is refined in full, going on from
        # where the first pass stopped
        stop = limit if state == 3.0 or second > limit else second
        G = _view(cand, r * CAND + CAND_GJK, (CAND - CAND_GJK,))
        resume = state == 3.0 and G[40] == 1.0
        full = _refine(kpl, kpr, b, Pl, Pr, params, ei, ej, dx, dy, dz, stop, W, G, resume)
        g = W[0]
        if g >= limit:  # the value is max(c, K) = K: final
            g = limit
            full = True
        if g > cand[r, 12]:  # above the capsule value: the polytopes' bound
            cand[r, 1] = g
            cand[r, 2] = W[1]
            for c in range(6):
                cand[r, 6 + c] = W[2 + c]
            cand[r, 5] = 2.0 if full else 3.0
        else:  # the capsule value stands, with its witnesses (if final)
            cand[r, 1] = cand[r, 12]
            cand[r, 2] = cand[r, 13]
            cand[r, 5] = 0.0 if full else 3.0


@njit(cache=True, error_model="numpy", inline="always")
def _write(kpl, kpr, b, pt, p, d, dc, s, t, outf, outi, k):
    """outf[k], outi[k, 0:2] of pair p with its capsule witnesses at s, t."""
    la = int(pt[p, P_LA])
    lb = int(pt[p, P_LB])
    ra = int(pt[p, P_RA])
    rb = int(pt[p, P_RB])
    outf[k, 0] = d
    outf[k, 1] = dc
    for c in range(3):
        outf[k, 2 + c] = kpl[la, c, b] + s * (kpl[lb, c, b] - kpl[la, c, b])
        outf[k, 5 + c] = kpr[ra, c, b] + t * (kpr[rb, c, b] - kpr[ra, c, b])
    outi[k, 0] = int(pt[p, P_I])
    outi[k, 1] = int(pt[p, P_J])


@njit(cache=True, error_model="numpy", inline="always")
def _write_cand(kpl, kpr, b, pt, cand, r, outf, outi, k):
    """outf[k], outi[k, 0:2] from candidate row r."""
    p = int(cand[r, 0])
    if cand[r, 5] == 2.0:
        outf[k, 0] = cand[r, 2]
        outf[k, 1] = cand[r, 1]
        for c in range(6):
            outf[k, 2 + c] = cand[r, 6 + c]
        outi[k, 0] = int(pt[p, P_I])
        outi[k, 1] = int(pt[p, P_J])
    else:
        _write(kpl, kpr, b, pt, p, cand[r, 2], cand[r, 1], cand[r, 3], cand[r, 4], outf,
               outi, k)


@njit(cache=True, error_model="numpy", inline="always")
def _bounds(params, pt, sph, lbs):
    """Pass 1 of a lane: lbs[p] = the bounding-sphere lower bound of pair p's capsule
    clearance; returns U, an upper bound of the answer: the smallest over pairs of
    |m_i - m_j| - r_i - r_j (>= the capsule clearance: the midpoints are on the segments),
    or max(that, K) for a pair that would be refined."""
    el = int(params[H_E_LEFT])
    limit = params[H_LIMIT]
    U = np.inf
    for p in range(pt.shape[0]):
        i = int(pt[p, P_I])
        g = el + int(pt[p, P_J])
        mx = sph[i, 0] - sph[g, 0]
        my = sph[i, 1] - sph[g, 1]
        mz = sph[i, 2] - sph[g, 2]
        dm = math.sqrt(mx * mx + my * my + mz * mz)
        lbs[p] = dm - sph[i, 3] - sph[g, 3]
        ub = (dm - pt[p, P_RI]) - pt[p, P_RJ]
        if pt[p, P_HULL] != 0.0 and ub < limit:
            ub = limit
        if ub < U:
            U = ub
    return U


@njit(cache=True, error_model="numpy", inline="always")
def _pair_segments(kpl, kpr, b, pt, p, method, m, n):
    """(distance, s, t) of the two segments of pair p in lane b: exact (method 0) or the
    paper's sampled method with m and n parts."""
    la = int(pt[p, P_LA])
    lb = int(pt[p, P_LB])
    ra = int(pt[p, P_RA])
    rb = int(pt[p, P_RB])
    if method == 0:
        return _seg_seg_exact(
            kpl[la, 0, b], kpl[la, 1, b], kpl[la, 2, b],
            kpl[lb, 0, b], kpl[lb, 1, b], kpl[lb, 2, b],
            kpr[ra, 0, b], kpr[ra, 1, b], kpr[ra, 2, b],
            kpr[rb, 0, b], kpr[rb, 1, b], kpr[rb, 2, b])
    return _seg_seg_sampled(
        kpl[la, 0, b], kpl[la, 1, b], kpl[la, 2, b],
        kpl[lb, 0, b], kpl[lb, 1, b], kpl[lb, 2, b],
        kpr[ra, 0, b], kpr[ra, 1, b], kpr[ra, 2, b],
        kpr[rb, 0, b], kpr[rb, 1, b], kpr[rb, 2, b], m, n)


@njit(cache=True, error_model="numpy", inline="always")
def _candidates(kpl, kpr, b, params, pt, method, m, n, lbs, U, cand):
    """Pass 2 of a lane: the capsule clearance of every pair whose lower bound lbs[p] is
    not above U (which tightens as exact values come in) into cand; returns their count.
    A pair skipped has a value > U >= the answer: it cannot be the answer, nor tie it."""
    limit = params[H_LIMIT]
    nc = 0
    for p in range(pt.shape[0]):
        if lbs[p] > U:
            continue
        dd, s, t = _pair_segments(kpl, kpr, b, pt, p, method, m, n)
        cc = dd - pt[p, P_RI] - pt[p, P_RJ]
        refine = pt[p, P_HULL] != 0.0 and cc < limit
        ub = (cc if cc > limit else limit) if refine else cc
        if ub < U:
            U = ub
        cand[nc, 0] = p
        cand[nc, 1] = cc
        cand[nc, 2] = dd
        cand[nc, 3] = s
        cand[nc, 4] = t
        cand[nc, 5] = 1.0 if refine else 0.0
        cand[nc, 12] = cc
        cand[nc, 13] = dd
        nc += 1
    return nc


@njit(cache=True, error_model="numpy")
def _plain_lane(kpl, kpr, b, params, pt, method, m, n, outf, outi, k, sph):
    """Closest pair of lane b of a system without polytopes, in pair order: a pair whose
    bounding-sphere bound is no smaller than the best capsule clearance so far is skipped
    (it cannot be smaller, and the first of equal values wins)."""
    _spheres(kpl, kpr, b, params, sph)
    el = int(params[H_E_LEFT])
    best_c = np.inf
    best_d = np.inf
    bp = 0
    bs = 0.0
    bt = 0.0
    for p in range(pt.shape[0]):
        i = int(pt[p, P_I])
        g = el + int(pt[p, P_J])
        if best_c < np.inf:
            x = best_c + sph[i, 3] + sph[g, 3]
            if x <= 0.0:
                continue
            mx = sph[i, 0] - sph[g, 0]
            my = sph[i, 1] - sph[g, 1]
            mz = sph[i, 2] - sph[g, 2]
            if mx * mx + my * my + mz * mz >= x * x:
                continue
        dd, s, t = _pair_segments(kpl, kpr, b, pt, p, method, m, n)
        cc = dd - pt[p, P_RI] - pt[p, P_RJ]
        if cc < best_c:
            best_c = cc
            best_d = dd
            bp = p
            bs = s
            bt = t
    _write(kpl, kpr, b, pt, bp, best_d, best_c, bs, bt, outf, outi, k)


@njit(cache=True, error_model="numpy")
def _pairs_lane(kpl, kpr, b, Pl, Pr, params, pt, method, m, n, outf, outi, k, sph, lbs,
                cand, W):
    """Closest pair of configuration (lane) b: writes outf[k] (d, dc, witnesses) and
    outi[k, 0:2] (elements). sph (E_left + E_right, 4), lbs (P,), cand (P, CAND), W
    (REFINE_SCRATCH,) scratch. Bounds (_bounds), the pairs that could be the answer
    (_candidates), then best first (_best_first); systems without polytopes and with few
    pairs (params[H_DENSE]) in one pass (_plain_lane)."""
    if params[H_DENSE] != 0.0:
        _plain_lane(kpl, kpr, b, params, pt, method, m, n, outf, outi, k, sph)
        return
    _spheres(kpl, kpr, b, params, sph)
    U = _bounds(params, pt, sph, lbs)
    nc = _candidates(kpl, kpr, b, params, pt, method, m, n, lbs, U, cand)
    r = _best_first(kpl, kpr, b, Pl, Pr, params, pt, cand, nc, W)
    _write_cand(kpl, kpr, b, pt, cand, r, outf, outi, k)


@njit(cache=True, error_model="numpy")
def _exact_block(kpl, kpr, m, pt, D, Sv, Tv, deg):
    """Exact distances of every pair for m configurations at once (the vector loop runs
    across configurations): D, Sv, Tv (P, B) receive d, s, t of pair p.

    The general case of dualarm.distance.segment._seg_seg_exact, written with selects
    instead of branches and the same operations in the same order, so the same bits.
    Where that function would take another branch (a point-like segment, parallel
    segments) deg[p, b] is set and the caller calls _seg_seg_exact itself."""
    for p in range(pt.shape[0]):
        la = int(pt[p, P_LA])
        lb = int(pt[p, P_LB])
        ra = int(pt[p, P_RA])
        rb = int(pt[p, P_RB])
        for b in range(m):
            p0x = kpl[la, 0, b]
            p0y = kpl[la, 1, b]
            p0z = kpl[la, 2, b]
            q0x = kpr[ra, 0, b]
            q0y = kpr[ra, 1, b]
            q0z = kpr[ra, 2, b]
            d1x = kpl[lb, 0, b] - p0x
            d1y = kpl[lb, 1, b] - p0y
            d1z = kpl[lb, 2, b] - p0z
            d2x = kpr[rb, 0, b] - q0x
            d2y = kpr[rb, 1, b] - q0y
            d2z = kpr[rb, 2, b] - q0z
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
def _select_block(kpl, kpr, m, pt, D, Sv, Tv, deg, best):
    """The pair of smallest capsule clearance of each of m configurations from
    _exact_block's results, the first of equal values winning: best (2, B) receives the
    clearance and the pair index p. Pairs flagged in deg are first recomputed by
    _seg_seg_exact."""
    for p in range(pt.shape[0]):
        la = int(pt[p, P_LA])
        lb = int(pt[p, P_LB])
        ra = int(pt[p, P_RA])
        rb = int(pt[p, P_RB])
        for b in range(m):
            if deg[p, b]:
                dd, s, t = _seg_seg_exact(
                    kpl[la, 0, b], kpl[la, 1, b], kpl[la, 2, b],
                    kpl[lb, 0, b], kpl[lb, 1, b], kpl[lb, 2, b],
                    kpr[ra, 0, b], kpr[ra, 1, b], kpr[ra, 2, b],
                    kpr[rb, 0, b], kpr[rb, 1, b], kpr[rb, 2, b])
                D[p, b] = dd
                Sv[p, b] = s
                Tv[p, b] = t
    for b in range(m):
        best[0, b] = np.inf
        best[1, b] = -1.0
    for p in range(pt.shape[0]):
        ri = pt[p, P_RI]
        rj = pt[p, P_RJ]
        fp = float(p)
        for b in range(m):
            cc = D[p, b] - ri - rj
            better = cc < best[0, b]
            best[0, b] = cc if better else best[0, b]
            best[1, b] = fp if better else best[1, b]


@njit(cache=True, error_model="numpy")
def _bounds_block(kpl, kpr, m, params, pt, sph, LB, UB):
    """Pass 1 (_bounds) for m configurations at once: LB (B, P) the bounding-sphere lower
    bounds (configuration-major, for pass 2), UB (B,) the upper bound of the answer. sph
    (E_left + E_right, 4, B) scratch."""
    el = int(params[H_E_LEFT])
    er = int(params[H_E_RIGHT])
    limit = params[H_LIMIT]
    for g in range(el + er):
        side = 0 if g < el else 1
        e = _elem(params, side, g if side == 0 else g - el)
        ia = int(params[e + E_A])
        ib = int(params[e + E_B])
        r = params[e + E_R]
        kp = kpl if side == 0 else kpr
        for b in range(m):
            hx = 0.5 * (kp[ib, 0, b] - kp[ia, 0, b])
            hy = 0.5 * (kp[ib, 1, b] - kp[ia, 1, b])
            hz = 0.5 * (kp[ib, 2, b] - kp[ia, 2, b])
            sph[g, 0, b] = kp[ia, 0, b] + hx
            sph[g, 1, b] = kp[ia, 1, b] + hy
            sph[g, 2, b] = kp[ia, 2, b] + hz
            sph[g, 3, b] = math.sqrt(hx * hx + hy * hy + hz * hz) + r
    for b in range(m):
        UB[b] = np.inf
    for p in range(pt.shape[0]):
        i = int(pt[p, P_I])
        g = el + int(pt[p, P_J])
        ri = pt[p, P_RI]
        rj = pt[p, P_RJ]
        hull = pt[p, P_HULL] != 0.0
        for b in range(m):
            mx = sph[i, 0, b] - sph[g, 0, b]
            my = sph[i, 1, b] - sph[g, 1, b]
            mz = sph[i, 2, b] - sph[g, 2, b]
            dm = math.sqrt(mx * mx + my * my + mz * mz)
            LB[b, p] = dm - sph[i, 3, b] - sph[g, 3, b]
            ub = (dm - ri) - rj
            ub = limit if (hull and ub < limit) else ub
            UB[b] = ub if ub < UB[b] else UB[b]


@njit(cache=True, error_model="numpy")
def _finish_block(AL, AR, code, m, params, pt, ints, outf, outi, outk, k0, S, sn, cs, kpl,
                  kpr, Pl, Pr, sph, sphb, lbs, LBT, D, Sv, Tv, deg, best, cand, W):
    """Points and distances of configurations k0 .. k0 + m - 1 whose joint values are
    gathered in AL, AR; code (2, B): the _gather results (left, right). outk (N, 2, 5, 3)
    receives both arms' key points A..E (as key_points_serial: NaN for an arm whose angles
    are not finite), or has no rows (not wanted). D, Sv, Tv, deg (P, B) scratch of
    _exact_block, best (2, B), sph (E_left + E_right, 4), sphb (E_left + E_right, 4, B),
    lbs (P,), LBT (B, P) (the lower bounds of _bounds_block), cand (P, CAND), W
    (REFINE_SCRATCH,)."""
    method = int(ints[0])
    mm = int(ints[1])
    nn = int(ints[2])
    dense = params[H_DENSE] != 0.0
    _fk_block(AL, params, 0, m, S, sn, cs, kpl, Pl)
    _fk_block(AR, params, 1, m, S, sn, cs, kpr, Pr)
    if outk.shape[0] > 0:
        for side in range(2):
            ah = int(params[2 * side + 1]) + JOINT_BLOCK * int(params[2 * side])
            kp = kpl if side == 0 else kpr
            for b in range(m):
                nan = code[side, b] < 0
                for i in range(5):
                    r = int(params[ah + A_KEY + i])
                    for c in range(3):
                        outk[k0 + b, side, i, c] = np.nan if nan else kp[r, c, b]
    if method == 0:
        if dense:
            _exact_block(kpl, kpr, m, pt, D, Sv, Tv, deg)
            _select_block(kpl, kpr, m, pt, D, Sv, Tv, deg, best)
        else:
            _bounds_block(kpl, kpr, m, params, pt, sphb, LBT, best[0])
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
        if method == 0 and dense:  # no polytopes: the capsule minimum is the answer
            p0 = int(best[1, b])
            _write(kpl, kpr, b, pt, p0, D[p0, b], best[0, b], Sv[p0, b], Tv[p0, b], outf,
                   outi, k)
        elif method == 0:
            nc = _candidates(kpl, kpr, b, params, pt, 0, 1, 1,
                             _view(LBT, b * LBT.shape[1], (LBT.shape[1],)), best[0, b], cand)
            r = _best_first(kpl, kpr, b, Pl, Pr, params, pt, cand, nc, W)
            _write_cand(kpl, kpr, b, pt, cand, r, outf, outi, k)
        else:
            _pairs_lane(kpl, kpr, b, Pl, Pr, params, pt, method, mm, nn, outf, outi, k,
                        sph, lbs, cand, W)


@njit(cache=True, error_model="numpy")
def _n_points(params, side):
    o = int(params[2 * side + 1])
    return int(params[o + JOINT_BLOCK * int(params[2 * side])])


@njit(cache=True, error_model="numpy")
def _range(qL, qR, k_start, k_stop, params, pt, ints, outf, outi, outk):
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
    kpl = np.empty((_n_points(params, 0), 3, BLOCK))
    kpr = np.empty((_n_points(params, 1), 3, BLOCK))
    npose = BLOCK if params[H_POSES] != 0.0 else 1
    Pl = np.empty((nl + 1, 12, npose))
    Pr = np.empty((nr + 1, 12, npose))
    ne = int(params[H_E_LEFT]) + int(params[H_E_RIGHT])
    sph = np.empty((ne, 4))
    sphb = np.empty((ne, 4, BLOCK))
    npairs = pt.shape[0]
    D = np.empty((npairs, BLOCK))
    Sv = np.empty((npairs, BLOCK))
    Tv = np.empty((npairs, BLOCK))
    deg = np.empty((npairs, BLOCK), dtype=np.bool_)
    best = np.empty((2, BLOCK))
    cand = np.empty((npairs, CAND))
    lbs = np.empty(npairs)
    LBT = np.empty((BLOCK, npairs))
    W = np.empty(REFINE_SCRATCH)
    for k0 in range(k_start, k_stop, BLOCK):
        m = min(BLOCK, k_stop - k0)
        _gather_block(qL, k0, m, params, 0, AL, code, check, tol, sn)
        _gather_block(qR, k0, m, params, 1, AR, code, check, tol, sn)
        _finish_block(AL, AR, code, m, params, pt, ints, outf, outi, outk, k0, S, sn, cs,
                      kpl, kpr, Pl, Pr, sph, sphb, lbs, LBT, D, Sv, Tv, deg, best, cand, W)


@njit(cache=True, error_model="numpy")
def evaluate_serial(qL, qR, params, pt, ints, outf, outi, outk):
    """Evaluate all N configurations on one thread. qL (N, n_left), qR (N, n_right); pt
    the pair table (P, PAIR_COLS); outf (N, 8), outi (N, 4); outk (N, 2, 5, 3) the key
    points A..E of both arms (m, O_base), or (0, 2, 5, 3): not wanted."""
    _range(qL, qR, 0, qL.shape[0], params, pt, ints, outf, outi, outk)


@njit(cache=True, error_model="numpy", nogil=True)
def evaluate_range(qL, qR, k_start, k_stop, params, pt, ints, outf, outi, outk):
    """As evaluate_serial for rows k_start .. k_stop - 1 only, without the GIL: the unit of
    work of one thread when the ahead-of-time build runs a batch (dualarm._aot).
    Rows are independent, so any split gives the same bits."""
    _range(qL, qR, k_start, k_stop, params, pt, ints, outf, outi, outk)


@njit(cache=True, error_model="numpy", parallel=True)
def evaluate_parallel(qL, qR, params, pt, ints, outf, outi, outk):
    """As evaluate_serial, split over numba's threads in chunks of 4 blocks."""
    N = qL.shape[0]
    chunk = 4 * BLOCK
    nchunks = (N + chunk - 1) // chunk
    for c in prange(nchunks):
        _range(qL, qR, c * chunk, min(N, (c + 1) * chunk), params, pt, ints, outf, outi,
               outk)


@njit(cache=True, error_model="numpy", nogil=True)
def key_points_serial(q, params, side, out):
    """Key points A..E of one arm (side 0 left, 1 right) for N configurations into out (N,
    5, 3), in O_base; returns the number of rows with non-finite q (their key points are
    NaN)."""
    n = int(params[2 * side])
    o = int(params[2 * side + 1])
    ah = o + JOINT_BLOCK * n
    A = np.empty((n, BLOCK))
    S = np.empty((12, BLOCK))
    sn = np.empty(BLOCK)
    cs = np.empty(BLOCK)
    kp = np.empty((_n_points(params, side), 3, BLOCK))
    P = np.empty((n + 1, 12, BLOCK if params[H_POSES] != 0.0 else 1))
    ok = np.empty(BLOCK, dtype=np.bool_)
    bad = 0
    N = q.shape[0]
    for k0 in range(0, N, BLOCK):
        m = min(BLOCK, N - k0)
        for b in range(m):
            ok[b] = _gather(q[k0 + b], params, side, A, b, False, 0.0) == 0
        _fk_block(A, params, side, m, S, sn, cs, kp, P)
        for b in range(m):
            if ok[b]:
                for i in range(5):
                    r = int(params[ah + A_KEY + i])
                    for c in range(3):
                        out[k0 + b, i, c] = kp[r, c, b]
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
    ``params[H_BUFFER]`` values (``one_buffer_size``): buf[0:8] receives d, dc, the left
    and the right witness point, the rest is scratch. Returns (d, dc, left element, right
    element, status, joint).
    """
    npar = int(cfg[5])
    if not HEADER <= npar <= cfg.shape[0] - 4:
        raise ValueError("evaluate_one: config of the wrong size")
    params = _view(cfg, 0, (npar,))
    if (buf.shape[0] < int(params[H_BUFFER]) or ql.shape[0] != int(params[0])
            or qr.shape[0] != int(params[2])):
        raise ValueError("evaluate_one: buffer or joint vector of the wrong size")
    check = cfg[npar + 3] != 0.0
    tol = params[4]
    nl = int(params[0])
    nr = int(params[2])
    kl = _n_points(params, 0)
    kr = _n_points(params, 1)
    el = int(params[H_E_LEFT])
    er = int(params[H_E_RIGHT])
    npairs = (cfg.shape[0] - npar - 4) // PAIR_COLS
    o = BUF_FIXED
    kpl = _view(buf, o, (kl, 3, 1))
    o += 3 * kl
    kpr = _view(buf, o, (kr, 3, 1))
    o += 3 * kr
    sph = _view(buf, o, (el + er, 4))
    o += 4 * (el + er)
    dense = params[H_DENSE] != 0.0
    if dense:  # no polytopes: no frame poses (the point arrays stand in, never written)
        Pl = kpl
        Pr = kpr
    else:
        Pl = _view(buf, o, (nl + 1, 12, 1))
        o += 12 * (nl + 1)
        Pr = _view(buf, o, (nr + 1, 12, 1))
        o += 12 * (nr + 1)
    end = int(params[H_BUFFER])
    W = _view(buf, end - 3 * max(nl, nr), (3 * max(nl, nr),))
    cl = _fk_one(ql, params, 0, kpl, Pl, check, tol, W)
    cr = _fk_one(qr, params, 1, kpr, Pr, check, tol, W) if cl >= 0 else 0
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
    ints = _view(cfg, npar, (4,))
    pt = _view(cfg, npar + 4, (npairs, PAIR_COLS))
    outf = _view(buf, 0, (1, 8))
    outi = _view(buf, 8, (1, 4))
    if dense:
        _plain_lane(kpl, kpr, 0, params, pt, int(ints[0]), int(ints[1]), int(ints[2]), outf,
                    outi, 0, sph)
    else:
        cand = _view(buf, o, (npairs, CAND))
        o += CAND * npairs
        lbs = _view(buf, o, (npairs,))
        _pairs_lane(kpl, kpr, 0, Pl, Pr, params, pt, int(ints[0]), int(ints[1]),
                    int(ints[2]), outf, outi, 0, sph, lbs, cand, _view(buf, 12, (REFINE_SCRATCH,)))
    return outf[0, 0], outf[0, 1], int(outi[0, 0]), int(outi[0, 1]), status, joint


@njit(cache=True, error_model="numpy")
def segment_pair(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z):
    """(distance m, s, t) of the segments P0P1 and Q0Q1, exact: the one segment distance of
    dualarm.distance.segment for one pair, exported ahead of time so that code which must
    not import numba (the replay's figures) reaches it through ``dualarm._aot.kernels()``."""
    return _seg_seg_exact(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z)


@njit(cache=True, error_model="numpy")
def hull_distance_grid(VA, TA, VB, TB, out):
    """out[i, j] = the certified GJK lower bound of the distance (m) between the convex hull
    of the points VA (3 n_a,) posed by TA[12 i:12 i + 12] and that of VB (3 n_b,) posed by
    TB[12 j:12 j + 12] (a pose: the first three rows of a (4, 4) transform, row-major); out
    (k_a, k_b). The proof of the shoulder pairs (dualarm.distance.shoulders) in one call."""
    na = VA.shape[0] // 3
    nb = VB.shape[0] // 3
    S = np.empty((4, 10))
    w = np.empty(8)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            gjk(VA, 0, na, TA, 12 * i, VB, 0, nb, TB, 12 * j, 1.0, 0.0, 0.0, 1e-12, 200,
                np.inf, S, w)
            out[i, j] = w[0]
