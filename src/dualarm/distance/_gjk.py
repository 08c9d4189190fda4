"""Distance between two convex polytopes (GJK) with a certified lower bound, compiled.

A polytope is a range of vertices of a flat float64 table ``V`` (x, y, z of vertex i at
``V[3 i : 3 i + 3]``, i from ``v0`` to ``v0 + nv - 1``) posed by a rigid transform given as
12 values ``T[t0 : t0 + 12]`` (rows of [R | p]); the polytope is the convex hull of
``R v + p`` over its vertices. A segment is a polytope of two vertices.

:func:`gjk` runs the Gilbert-Johnson-Keerthi iteration on the Minkowski difference A - B.
Every iteration k has a direction v_k (the point of the current simplex nearest the
origin) and the support point w_k = s_A(-v_k) - s_B(v_k), which minimises v_k . x over
A - B; so for every x in A - B, |x| >= v_k . x / |v_k| >= v_k . w_k / |v_k|. The largest of
these numbers over the iterations is returned as the lower bound: it holds whatever the
simplex sub-algorithm did (it needs only that the supports are exact maxima over the
vertices, which the full scan in :func:`_support` computes). The iteration stops when the
upper bound |v_k| is within ``tol`` of it, at an intersection (lower bound 0), or after
``maxit`` iterations.

Every function allocates nothing; the simplex lives in a (4, 10) scratch array (rows: the
support point w, its points on A and on B, its barycentric weight).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def _support(V, v0, nv, T, t0, dx, dy, dz):
    """The vertex of the posed polytope that maximises d . x, in world coordinates."""
    lx = T[t0] * dx + T[t0 + 4] * dy + T[t0 + 8] * dz
    ly = T[t0 + 1] * dx + T[t0 + 5] * dy + T[t0 + 9] * dz
    lz = T[t0 + 2] * dx + T[t0 + 6] * dy + T[t0 + 10] * dz
    best = -np.inf
    k = v0
    for i in range(v0, v0 + nv):
        s = V[3 * i] * lx + V[3 * i + 1] * ly + V[3 * i + 2] * lz
        if s > best:
            best = s
            k = i
    x = V[3 * k]
    y = V[3 * k + 1]
    z = V[3 * k + 2]
    return (T[t0] * x + T[t0 + 1] * y + T[t0 + 2] * z + T[t0 + 3],
            T[t0 + 4] * x + T[t0 + 5] * y + T[t0 + 6] * z + T[t0 + 7],
            T[t0 + 8] * x + T[t0 + 9] * y + T[t0 + 10] * z + T[t0 + 11])


@njit(cache=True, error_model="numpy")
def _triangle(S, i, j, k):
    """Point of triangle S[i], S[j], S[k] (w in columns 0..2) nearest the origin (Ericson,
    Real-Time Collision Detection, 5.1.5). Returns (m, r0, r1, r2, l0, l1, l2, x, y, z):
    the m rows of the feature it lies on (in increasing order), their weights, the point."""
    ax = S[i, 0]
    ay = S[i, 1]
    az = S[i, 2]
    bx = S[j, 0]
    by = S[j, 1]
    bz = S[j, 2]
    cx = S[k, 0]
    cy = S[k, 1]
    cz = S[k, 2]
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1, i, i, i, 1.0, 0.0, 0.0, ax, ay, az
    d3 = -(abx * bx + aby * by + abz * bz)
    d4 = -(acx * bx + acy * by + acz * bz)
    if d3 >= 0.0 and d4 <= d3:
        return 1, j, j, j, 1.0, 0.0, 0.0, bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 2, i, j, j, 1.0 - v, v, 0.0, ax + v * abx, ay + v * aby, az + v * abz
    d5 = -(abx * cx + aby * cy + abz * cz)
    d6 = -(acx * cx + acy * cy + acz * cz)
    if d6 >= 0.0 and d5 <= d6:
        return 1, k, k, k, 1.0, 0.0, 0.0, cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 2, i, k, k, 1.0 - w, w, 0.0, ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (2, j, k, k, 1.0 - w, w, 0.0, bx + w * (cx - bx), by + w * (cy - by),
                bz + w * (cz - bz))
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return (3, i, j, k, 1.0 - v - w, v, w, ax + abx * v + acx * w, ay + aby * v + acy * w,
            az + abz * v + acz * w)


@njit(cache=True, error_model="numpy")
def _separates(S, i, j, k, o):
    """Whether the plane of S[i], S[j], S[k] strictly separates the origin from S[o]."""
    ux = S[j, 0] - S[i, 0]
    uy = S[j, 1] - S[i, 1]
    uz = S[j, 2] - S[i, 2]
    vx = S[k, 0] - S[i, 0]
    vy = S[k, 1] - S[i, 1]
    vz = S[k, 2] - S[i, 2]
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    so = -(nx * S[i, 0] + ny * S[i, 1] + nz * S[i, 2])
    sd = nx * (S[o, 0] - S[i, 0]) + ny * (S[o, 1] - S[i, 1]) + nz * (S[o, 2] - S[i, 2])
    return so * sd < 0.0


@njit(cache=True, error_model="numpy")
def _reduce(S, n):
    """The point of conv(S[:n]) nearest the origin. S[:m] is left holding the rows of the
    smallest feature that contains it, with their weights in column 9. Returns (m, x, y,
    z); m = 4: the origin is inside the tetrahedron (or it is degenerate)."""
    if n == 1:
        S[0, 9] = 1.0
        return 1, S[0, 0], S[0, 1], S[0, 2]
    if n == 2:
        ex = S[1, 0] - S[0, 0]
        ey = S[1, 1] - S[0, 1]
        ez = S[1, 2] - S[0, 2]
        ee = ex * ex + ey * ey + ez * ez
        t = -(S[0, 0] * ex + S[0, 1] * ey + S[0, 2] * ez) / ee if ee > 0.0 else 0.0
        if t <= 0.0:
            S[0, 9] = 1.0
            return 1, S[0, 0], S[0, 1], S[0, 2]
        if t >= 1.0:
            for c in range(9):
                S[0, c] = S[1, c]
            S[0, 9] = 1.0
            return 1, S[0, 0], S[0, 1], S[0, 2]
        S[0, 9] = 1.0 - t
        S[1, 9] = t
        return 2, S[0, 0] + t * ex, S[0, 1] + t * ey, S[0, 2] + t * ez
    if n == 3:
        m, r0, r1, r2, l0, l1, l2, x, y, z = _triangle(S, 0, 1, 2)
    else:
        best = np.inf
        m = 4
        r0 = 0
        r1 = 0
        r2 = 0
        l0 = 1.0
        l1 = 0.0
        l2 = 0.0
        x = 0.0
        y = 0.0
        z = 0.0
        for f in range(4):  # the faces through the newest point (row 3) first
            if f == 0:
                i, j, k, o = 0, 1, 3, 2
            elif f == 1:
                i, j, k, o = 0, 2, 3, 1
            elif f == 2:
                i, j, k, o = 1, 2, 3, 0
            else:
                i, j, k, o = 0, 1, 2, 3
            if _separates(S, i, j, k, o):
                mm, a0, a1, a2, b0, b1, b2, px, py, pz = _triangle(S, i, j, k)
                dd = px * px + py * py + pz * pz
                if dd < best:
                    best = dd
                    m = mm
                    r0 = a0
                    r1 = a1
                    r2 = a2
                    l0 = b0
                    l1 = b1
                    l2 = b2
                    x = px
                    y = py
                    z = pz
        if m == 4:
            return 4, 0.0, 0.0, 0.0
    for c in range(9):  # r0 < r1 < r2: copying in this order overwrites nothing needed
        S[0, c] = S[r0, c]
    if m > 1:
        for c in range(9):
            S[1, c] = S[r1, c]
    if m > 2:
        for c in range(9):
            S[2, c] = S[r2, c]
    S[0, 9] = l0
    S[1, 9] = l1
    S[2, 9] = l2
    return m, x, y, z


#: Values of the record of :func:`gjk_resumable` (``st``): 1.0 when the run stopped at
#: ``stop`` only (it can be resumed), the simplex size n, the iterations done, the lower
#: bound, the direction v (3).
GJK_STATE = 7


@njit(cache=True, error_model="numpy")
def gjk(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, dx, dy, dz, tol, maxit, stop, S, out):
    """Distance between polytope A (vertices VA[3 a0 ...], na of them, posed by TA[ta:ta +
    12]) and polytope B. (dx, dy, dz): a guess of the direction from B to A (e.g. from
    bounding shapes; any non-zero vector, zero: x), which only changes how fast it
    converges. It stops when the bounds are within ``tol``, after ``maxit`` iterations, or
    as soon as the lower bound reaches ``stop`` (m; inf: never). S: (4, 10) scratch. out (8,)
    receives the certified lower bound (m), the upper bound |v| (m), and the witness points
    on A and on B of the upper bound (world coordinates). Returns the number of
    iterations."""
    lb, vx, vy, vz = _gjk_start(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, dx, dy, dz, S)
    return _gjk_loop(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, tol, maxit, stop, S, out, out,
                     False, True, 1, 0, lb, vx, vy, vz, False)


@njit(cache=True, error_model="numpy")
def gjk_resumable(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, dx, dy, dz, tol, maxit, stop, S,
                  st, out, resume):
    """:func:`gjk` that can go on where a run stopped at its ``stop``. st (GJK_STATE,)
    receives the run's record: st[0] = 1.0 when it stopped at ``stop`` only (not
    converged), S then holding its simplex and, in the next row, the pending support
    point. With ``resume`` (S and st as such a run left them; dx, dy, dz unused) it takes
    the steps that a run from the start with the new ``stop`` takes after that point (the
    iterations do not depend on ``stop``), so it returns the same bits as that run, and the
    iterations of both runs together."""
    if resume:
        n = int(st[1])
        it = int(st[2])
        lb = st[3]
        if lb >= stop:  # the new stop ends the run at the same step: the same result
            return _gjk_loop(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, tol, maxit, stop, S,
                             st, out, True, False, n, it, lb, st[4], st[5], st[6], False)
        # the step the stopped run left out: the pending support point into the simplex
        n, vx, vy, vz = _reduce(S, n + 1)
        inside = n == 4
        if inside:
            n = 3
        return _gjk_loop(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, tol, maxit, stop, S, st,
                         out, True, True, n, it, lb, vx, vy, vz, inside)
    lb, vx, vy, vz = _gjk_start(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, dx, dy, dz, S)
    return _gjk_loop(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, tol, maxit, stop, S, st, out,
                     True, True, 1, 0, lb, vx, vy, vz, False)


@njit(cache=True, error_model="numpy")
def _gjk_start(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, dx, dy, dz, S):
    """GJK's first support (the simplex S[0]): (lower bound, v)."""
    if dx == 0.0 and dy == 0.0 and dz == 0.0:
        dx = 1.0
    # the first support, in the guessed direction d: it is the first simplex and its
    # bound d . w / |d| the first certified lower bound
    ax, ay, az = _support(VA, a0, na, TA, ta, -dx, -dy, -dz)
    bx, by, bz = _support(VB, b0, nb, TB, tb, dx, dy, dz)
    vx = ax - bx
    vy = ay - by
    vz = az - bz
    S[0, 0] = vx
    S[0, 1] = vy
    S[0, 2] = vz
    S[0, 3] = ax
    S[0, 4] = ay
    S[0, 5] = az
    S[0, 6] = bx
    S[0, 7] = by
    S[0, 8] = bz
    S[0, 9] = 1.0
    lb = (dx * vx + dy * vy + dz * vz) / math.sqrt(dx * dx + dy * dy + dz * dz)
    if not lb > 0.0:  # also NaN-safe
        lb = 0.0
    return lb, vx, vy, vz


@njit(cache=True, error_model="numpy")
def _gjk_loop(VA, a0, na, TA, ta, VB, b0, nb, TB, tb, tol, maxit, stop, S, st, out, record,
              go, n, it, lb, vx, vy, vz, inside):
    """GJK's iterations from the simplex S[:n] (n rows), v, the lower bound lb and ``it``
    iterations done (none unless ``go``), and its result; with ``record`` the record st
    (gjk_resumable)."""
    if record and go:
        st[0] = 0.0
    while go and not inside and it < maxit:
        vv = vx * vx + vy * vy + vz * vz
        if vv <= 1e-30:
            inside = True
            break
        ax, ay, az = _support(VA, a0, na, TA, ta, -vx, -vy, -vz)
        bx, by, bz = _support(VB, b0, nb, TB, tb, vx, vy, vz)
        wx = ax - bx
        wy = ay - by
        wz = az - bz
        vn = math.sqrt(vv)
        low = (vx * wx + vy * wy + vz * wz) / vn
        if low > lb:
            lb = low
        it += 1
        if vn - lb <= tol or lb >= stop:
            if record and not vn - lb <= tol:  # stopped at ``stop`` only: resumable
                S[n, 0] = wx
                S[n, 1] = wy
                S[n, 2] = wz
                S[n, 3] = ax
                S[n, 4] = ay
                S[n, 5] = az
                S[n, 6] = bx
                S[n, 7] = by
                S[n, 8] = bz
                st[0] = 1.0
                st[1] = n
                st[2] = it
                st[3] = lb
                st[4] = vx
                st[5] = vy
                st[6] = vz
            break
        S[n, 0] = wx
        S[n, 1] = wy
        S[n, 2] = wz
        S[n, 3] = ax
        S[n, 4] = ay
        S[n, 5] = az
        S[n, 6] = bx
        S[n, 7] = by
        S[n, 8] = bz
        n += 1
        n, vx, vy, vz = _reduce(S, n)
        if n == 4:
            inside = True
            n = 3  # witnesses from the first three rows' weights (unused: distance 0)
            break
    # inside: the origin is in the Minkowski difference (or the simplex degenerated): the
    # lower bound found so far (0 at an intersection) still holds
    m = max(n, 1)
    px = 0.0
    py = 0.0
    pz = 0.0
    qx = 0.0
    qy = 0.0
    qz = 0.0
    for r in range(m):
        w = S[r, 9]
        px += w * S[r, 3]
        py += w * S[r, 4]
        pz += w * S[r, 5]
        qx += w * S[r, 6]
        qy += w * S[r, 7]
        qz += w * S[r, 8]
    out[0] = lb
    out[1] = lb if inside else math.sqrt(vx * vx + vy * vy + vz * vz)
    out[2] = px
    out[3] = py
    out[4] = pz
    out[5] = qx
    out[6] = qy
    out[7] = qz
    return it
