"""The packed form of a DualArmSystem that the compiled kernel reads (pure NumPy).

:mod:`dualarm.distance._kernels` (numba) and the ahead-of-time module built from it read
these vectors; this module needs no numba, so a system can be built and packed without
importing it.

The kernel sees each arm as a chain, a table of points fixed in its frames, and a list of
*elements*: element e is the capsule of the segment between points ``a`` and ``b`` (a point
when a = b) with radius ``r``, and may also carry a convex polytope (vertices fixed in one
chain frame, inflated by ``eta``) that lies inside the link it stands for. The key-segment
model has the five key points and four elements AB, BC, CD, DE without polytopes; the
per-link model has one element per link (:mod:`dualarm.model.links`).

Layout of ``params`` (float64), header first (``H_*`` offsets):
    [0] n_left, [1] start of the left block, [2] n_right, [3] start of the right block,
    [4] joint limit tolerance (rad or m), [5] len(params), [6] elements of the left arm,
    [7] elements of the right arm, [8] refinement limit K (m; inf: every pair), [9] GJK
    tolerance (m), [10] GJK iterations, [11] start of the vertex table, [12] 1 if an
    element's polytope is in a moving frame (the kernel then keeps frame poses), [13]
    float64 values of the buffer of evaluate_one, [14] pairs, [15] 0.
Arm block (``arm_block_size``): for each joint j = 0..n-1 ``JOINT_BLOCK`` values: P_j rows
0..2 (12, row-major), type (0 revolute, 1 prismatic; + 2 when P_j's rotation is a
rotation about x, then only its cos, sin are used), offset, lower, upper limit, first and
end index of the points fixed in kernel frame j + 1. Then ``ARM_HEADER`` values: number of
points, first and end index of the points of frame 0 (constants in O_base), start of the
element table, indices of the key points A..E in the point table. Then the points (x, y,
z in their kernel frame; O_base for frame 0), sorted by frame. Then the elements,
``ELEMENT`` values each: point a, point b, radius, first vertex (-1: no polytope), number
of vertices, kernel frame of the polytope, its inflation eta (m), key segment (0..3).
Vertex table: x, y, z of every polytope vertex of both arms, in the kernel frame of its
element (O_base for frame 0).

(Kernel frames: the module docstring of dualarm.distance._kernels.)

``ints`` (int64): method (0 exact, 1 sampled), m, n, check_limits (0/1).
``pairs``: the pair table (P, ``PAIR_COLS``) float64 of :func:`pair_table`: (left element,
right element), their segments' points, radii, and whether either has a polytope.
Output ``outf`` (N, 8): d, dc, left witness xyz, right witness xyz.
Output ``outi`` (N, 4): left element, right element, status, joint (1-based, 0 if none).
Status: 0 ok, 1 left non-finite, 2 right non-finite, 3 left out of limits, 4 right out of
limits.

Code outside the distance package uses :class:`dualarm.distance.system.SystemKernel`
(``DualArmSystem.kernel``), never these offsets.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dualarm.model.transforms import z_to

HEADER = 16
H_N_LEFT = 0
H_LEFT = 1
H_N_RIGHT = 2
H_RIGHT = 3
H_TOL = 4
H_LEN = 5
H_E_LEFT = 6
H_E_RIGHT = 7
H_LIMIT = 8
H_GJK_TOL = 9
H_GJK_ITERS = 10
H_VERTS = 11
H_POSES = 12
H_BUFFER = 13
H_PAIRS = 14
H_DENSE = 15

JOINT_BLOCK = 18
J_TYPE = 12
J_OFFSET = 13
J_LOWER = 14
J_UPPER = 15
J_PT0 = 16
J_PT1 = 17

ARM_HEADER = 9
A_NPTS = 0
A_PT0 = 1
A_PT1 = 2
A_ELEM = 3
A_KEY = 4

ELEMENT = 8
E_A = 0
E_B = 1
E_R = 2
E_V0 = 3
E_NV = 4
E_FRAME = 5
E_ETA = 6
E_SEG = 7

#: Columns of the pair table (``pair_table``): the elements i, j, their segments' point
#: indices (left a, b, right a, b), their radii r_i, r_j, and 1 if either has a polytope.
PAIR_COLS = 9
P_I = 0
P_J = 1
P_LA = 2
P_LB = 3
P_RA = 4
P_RB = 5
P_RI = 6
P_RJ = 7
P_HULL = 8

STATUS_OK = 0
STATUS_LEFT_NONFINITE = 1
STATUS_RIGHT_NONFINITE = 2
STATUS_LEFT_LIMIT = 3
STATUS_RIGHT_LIMIT = 4

#: Batches of systems with at most this many pairs and no polytope compute every pair.
DENSE_MAX_PAIRS = 24
#: GJK stopping tolerance (m): the gap between its upper and its certified lower bound.
GJK_TOL = 1e-6
#: GJK iteration cap (the lower bound holds at any iteration).
GJK_ITERS = 64
#: Fixed part of the buffer of evaluate_one: outf 8, outi 4, the refinement scratch 92.
BUF_FIXED = 8 + 4 + 92
#: Values per computed pair in the candidate list (_kernels._best_first): 14, then the
#: state of a GJK run that stopped early (simplex 4 x 10 and its record of
#: _gjk.GJK_STATE = 7 values, from column CAND_GJK) so that it can go on.
CAND_GJK = 14
CAND = CAND_GJK + 40 + 7


class Element(NamedTuple):
    """One element of an arm, for packing.

    a, b : indices into ``ArmLayout.points`` (the capsule's segment; a = b: a sphere)
    radius : m
    hull : (V, 3) float64 vertices of a convex polytope in chain frame ``frame``, or None
    frame : chain frame of ``hull``
    eta : m, inflation of ``hull`` (its vertices' containment slack)
    segment : 0..3, the key segment the element belongs to (for names)
    """

    a: int
    b: int
    radius: float
    hull: np.ndarray | None = None
    frame: int = 0
    eta: float = 0.0
    segment: int = 0


class ArmLayout(NamedTuple):
    """What the kernel needs of one arm besides its chain.

    points : tuple of (chain frame, offset (3,) m), points fixed in those frames
    key : indices into ``points`` of the key points A..E
    elements : tuple of Element
    """

    points: tuple
    key: tuple
    elements: tuple


def key_segment_layout(arm, radii) -> ArmLayout:
    """The key-segment model of one arm: key points A..E, elements AB..DE with ``radii``
    (4,) m."""
    pts = tuple((int(f), np.asarray(o, dtype=np.float64))
                for f, o in zip(arm.key_frames, arm.key_offsets, strict=True))
    els = tuple(Element(a=s, b=s + 1, radius=float(radii[s]), segment=s) for s in range(4))
    return ArmLayout(points=pts, key=(0, 1, 2, 3, 4), elements=els)


def arm_block_size(n: int, n_points: int, n_elements: int) -> int:
    """Number of float64 values of one arm's block."""
    return JOINT_BLOCK * n + ARM_HEADER + 3 * n_points + ELEMENT * n_elements


def _kernel_frames(arm, base):
    """(Rs, tip, to_kernel) for one arm: ``to_kernel(frame, pts)`` maps points (k, 3) of
    a chain frame to (kernel frame, coordinates there; O_base for frame 0)."""
    n = arm.n_joints
    Rs = [z_to(u) for u in arm.axes]
    last = np.eye(4)
    last[:3, :3] = Rs[n - 1].T
    tip = last @ np.asarray(arm.origins[n]) @ np.asarray(arm.tool)  # kernel frame n -> E
    base = np.asarray(base)

    def to_kernel(fr: int, p: np.ndarray) -> tuple[int, np.ndarray]:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if fr == 0:
            return 0, p @ base[:3, :3].T + base[:3, 3]
        if fr == n + 1:
            return n, p @ tip[:3, :3].T + tip[:3, 3]
        return fr, p @ Rs[fr - 1]  # (Rs^T p^T)^T
    return Rs, to_kernel


def _pack_arm(arm, base, lay: ArmLayout, vert_start: int, block_start: int
              ) -> tuple[np.ndarray, list]:
    """(the arm block, the vertex rows (k, 3) of its polytopes)."""
    n = arm.n_joints
    Rs, to_kernel = _kernel_frames(arm, base)
    kpts = [to_kernel(f, o) for f, o in lay.points]
    order = sorted(range(len(kpts)), key=lambda k: kpts[k][0])  # stable: by kernel frame
    rank = {k: r for r, k in enumerate(order)}
    frames = [kpts[k][0] for k in order]
    E = len(lay.elements)
    out = np.zeros(arm_block_size(n, len(kpts), E))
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
        out[b + J_TYPE] = (1.0 if arm.joint_types[j] == "prismatic" else 0.0) + 2.0 * rx
        out[b + J_OFFSET] = arm.offsets[j]
        out[b + J_LOWER] = arm.lower[j]
        out[b + J_UPPER] = arm.upper[j]
        idx = [r for r, f in enumerate(frames) if f == j + 1]
        out[b + J_PT0] = idx[0] if idx else 0
        out[b + J_PT1] = idx[-1] + 1 if idx else 0
        prev = Rs[j]
    ah = JOINT_BLOCK * n
    idx0 = [r for r, f in enumerate(frames) if f == 0]
    out[ah + A_NPTS] = len(kpts)
    out[ah + A_PT0] = idx0[0] if idx0 else 0
    out[ah + A_PT1] = idx0[-1] + 1 if idx0 else 0
    pt = ah + ARM_HEADER
    el = pt + 3 * len(kpts)
    out[ah + A_ELEM] = block_start + el
    for k in range(5):
        out[ah + A_KEY + k] = rank[lay.key[k]]
    for r, k in enumerate(order):
        out[pt + 3 * r:pt + 3 * r + 3] = kpts[k][1][0]
    verts = []
    v = vert_start
    for e, elem in enumerate(lay.elements):
        b = el + ELEMENT * e
        out[b + E_A] = rank[elem.a]
        out[b + E_B] = rank[elem.b]
        out[b + E_R] = elem.radius
        out[b + E_SEG] = elem.segment
        if elem.hull is not None and len(elem.hull):
            kf, hv = to_kernel(int(elem.frame), elem.hull)
            out[b + E_V0] = v
            out[b + E_NV] = len(hv)
            out[b + E_FRAME] = kf
            out[b + E_ETA] = elem.eta
            verts.append(hv)
            v += len(hv)
        else:
            out[b + E_V0] = -1.0
    return out, verts


def pack_params(left, right, base_left, base_right, layouts: tuple[ArmLayout, ArmLayout],
                joint_tol: float, n_pairs: int, *, limit: float = math.inf) -> np.ndarray:
    """Pack the constant system description into the kernel's parameter vector.

    limit : refinement limit K (m): a pair whose capsule clearance is below K and that has
        a polytope is refined (docs/geometry.md); inf: always."""
    bl, vl = _pack_arm(left, base_left, layouts[0], 0, HEADER)
    nvl = sum(len(x) for x in vl)
    br, vr = _pack_arm(right, base_right, layouts[1], nvl, HEADER + bl.size)
    verts = np.concatenate(vl + vr).ravel() if (vl or vr) else np.zeros(0)
    out = np.zeros(HEADER + bl.size + br.size + verts.size)
    out[H_N_LEFT] = left.n_joints
    out[H_LEFT] = HEADER
    out[H_N_RIGHT] = right.n_joints
    out[H_RIGHT] = HEADER + bl.size
    out[H_TOL] = joint_tol
    out[H_LEN] = out.size
    out[H_E_LEFT] = len(layouts[0].elements)
    out[H_E_RIGHT] = len(layouts[1].elements)
    out[H_LIMIT] = limit
    out[H_GJK_TOL] = GJK_TOL
    out[H_GJK_ITERS] = GJK_ITERS
    out[H_VERTS] = HEADER + bl.size + br.size
    moving = any(e.hull is not None and len(e.hull) and e.frame != 0
                 for lay in layouts for e in lay.elements)
    out[H_POSES] = 1.0 if moving else 0.0
    out[H_PAIRS] = n_pairs
    has_hull = any(e.hull is not None and len(e.hull) for lay in layouts for e in lay.elements)
    out[H_DENSE] = 1.0 if (not has_hull and n_pairs <= DENSE_MAX_PAIRS) else 0.0
    out[HEADER:HEADER + bl.size] = bl
    out[HEADER + bl.size:HEADER + bl.size + br.size] = br
    out[HEADER + bl.size + br.size:] = verts
    out[H_BUFFER] = one_buffer_size(out)
    return out


def one_buffer_size(params: np.ndarray) -> int:
    """float64 values of the buffer of evaluate_one for ``params``."""
    n_l, n_r = int(params[H_N_LEFT]), int(params[H_N_RIGHT])
    k_l = int(params[int(params[H_LEFT]) + JOINT_BLOCK * n_l + A_NPTS])
    k_r = int(params[int(params[H_RIGHT]) + JOINT_BLOCK * n_r + A_NPTS])
    e = int(params[H_E_LEFT]) + int(params[H_E_RIGHT])
    return (BUF_FIXED + 3 * (k_l + k_r) + 4 * e + 12 * (n_l + 1 + n_r + 1)
            + (CAND + 1) * int(params[H_PAIRS]) + 3 * max(n_l, n_r))


def _element(params: np.ndarray, side: int, e: int) -> int:
    o = int(params[H_LEFT if side == 0 else H_RIGHT])
    n = int(params[H_N_LEFT if side == 0 else H_N_RIGHT])
    return int(params[o + JOINT_BLOCK * n + A_ELEM]) + ELEMENT * e


def pair_table(params: np.ndarray, pairs) -> np.ndarray:
    """The kernel's table of the checked pairs, (P, PAIR_COLS) float64 (``P_*`` columns),
    from ``pairs`` (P, 2) (left element, right element) and the packed ``params``."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    out = np.zeros((len(pairs), PAIR_COLS))
    for p, (i, j) in enumerate(pairs):
        ei, ej = _element(params, 0, int(i)), _element(params, 1, int(j))
        out[p, P_I] = i
        out[p, P_J] = j
        out[p, P_LA] = params[ei + E_A]
        out[p, P_LB] = params[ei + E_B]
        out[p, P_RA] = params[ej + E_A]
        out[p, P_RB] = params[ej + E_B]
        out[p, P_RI] = params[ei + E_R]
        out[p, P_RJ] = params[ej + E_R]
        out[p, P_HULL] = 1.0 if (params[ei + E_V0] >= 0 or params[ej + E_V0] >= 0) else 0.0
    return out


def pack_single(params: np.ndarray, table: np.ndarray, ints: np.ndarray) -> np.ndarray:
    """All constants of the single-configuration path in one float vector (few arguments
    means a cheaper numba dispatch): params, then the 4 ints, then the pair table
    (``pair_table``), flattened."""
    return np.concatenate([params, ints.astype(np.float64), np.ravel(table)])
