"""The packed form of a DualArmSystem that the compiled kernel reads (pure NumPy).

:mod:`dualarm.distance._kernels` (numba) and the ahead-of-time module built from it read these
vectors; this module needs no numba, so a system can be built and packed without
importing it.

Layout of ``params`` (float64), header first:
    [0] n_left, [1] start of the left block, [2] n_right, [3] start of the right block,
    [4] joint limit tolerance (rad or m), [5] len(params), [6:14) radii of the left segments
    AB, BC, CD, DE then the right ones A'B'..D'E' (m).
Arm block (``arm_block_size(n) = 16 n + 20`` values), for each joint j = 0..n-1 sixteen
values: P_j rows 0..2 (12, row-major), type (0 revolute, 1 prismatic), offset, lower,
upper limit; then 5 key points A..E as (kernel frame, x, y, z), frame 0 meaning (x, y, z) is
the point in O_base. The type value also carries two flags: + 2 when P_j's rotation is a
rotation about x (DH rows: then only its cos, sin are used, 12 multiplications instead of
27), + 4 * mask where bit k of mask says key point k is fixed in frame j + 1. (Kernel
frames: the module docstring of dualarm.distance._kernels.)

``ints`` (int64): method (0 exact, 1 sampled), m, n, check_limits (0/1).
Output ``outf`` (N, 8): d, dc, left witness xyz, right witness xyz.
Output ``outi`` (N, 4): left segment, right segment, status, joint (1-based, 0 if none).
Status: 0 ok, 1 left non-finite, 2 right non-finite, 3 left out of limits, 4 right out of
limits.

Code outside the kernel modules and system.py uses :class:`dualarm.distance.system.SystemKernel`
(``DualArmSystem.kernel``), never these offsets.
"""

from __future__ import annotations

import numpy as np

from dualarm.model.transforms import z_to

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


def pack_single(params: np.ndarray, pairs: np.ndarray, ints: np.ndarray) -> np.ndarray:
    """All constants of the single-configuration path in one float vector (few arguments
    means a cheaper numba dispatch): params, then the 4 ints, then the pairs, flattened."""
    return np.concatenate([params, ints.astype(np.float64), pairs.astype(np.float64).ravel()])


def one_buffer_size(n_left: int, n_right: int) -> int:
    """float64 values of the buffer of evaluate_one: outf (8), outi (4), key points (30),
    spheres (32)."""
    return 8 + 4 + 30 + 32
