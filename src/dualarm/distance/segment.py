"""Segment-segment distance: the exact closed form and the paper's sampled method.

Shape rule: every function broadcasts over leading dimensions like NumPy. Points are
``(..., 3)`` arrays in metres; results are ``(...)`` arrays (0-d for single segments).

The exact method is the clamped closed form of Ericson, *Real-Time Collision Detection*
(2005), section 5.1.9 ("Closest points of two line segments"), with the book's variable
names (``d1, d2, r, a, b, c, e, f``), plus an exact branch for parallel segments: when the
closest points are not unique, the midpoint of the overlap is returned, which makes the
witness points independent of the order of the two segments.

The sampled method is the paper's eqs. (8)-(10): segment 1 is split into ``m`` equal
parts and segment 2 into ``n``, and the minimum of the ``(m + 1)(n + 1)`` point distances is
taken. It can only overestimate the exact distance.

Each kernel is compiled with numba; :func:`segment_distance_reference` is a plain NumPy
version of the exact method used by the tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualarm._checks import check_finite_array
from dualarm._tolerances import TOL

__all__ = ["sampled_segment_distance", "segment_distance", "segment_distance_reference"]

# Baked into the compiled kernels. numba keys its on-disk cache on the content of the file
# that defines a kernel, not on the modules it imports: after changing a value in
# _tolerances.py, delete src/dualarm/distance/__pycache__/*.nbi and *.nbc (or edit this file).
_EPS_LEN = TOL.zero_length_sq
_EPS_PAR = TOL.parallel_sin_sq


@njit(cache=True, error_model="numpy", inline="always")
def _clamp01(x: float) -> float:
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(cache=True, error_model="numpy")
def _seg_seg_exact(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z):
    """Exact squared-free distance between segments P0P1 and Q0Q1 -> (dist, s, t)."""
    d1x = p1x - p0x
    d1y = p1y - p0y
    d1z = p1z - p0z
    d2x = q1x - q0x
    d2y = q1y - q0y
    d2z = q1z - q0z
    rx = p0x - q0x
    ry = p0y - q0y
    rz = p0z - q0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    s = 0.0
    t = 0.0
    if a <= _EPS_LEN and e <= _EPS_LEN:
        s = 0.0
        t = 0.0
    elif a <= _EPS_LEN:
        s = 0.0
        t = _clamp01(f / e)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= _EPS_LEN:
            t = 0.0
            s = _clamp01(-c / a)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            # |d1 x d2|^2 computed directly: no cancellation in a*e - b*b
            cx = d1y * d2z - d1z * d2y
            cy = d1z * d2x - d1x * d2z
            cz = d1x * d2y - d1y * d2x
            denom = cx * cx + cy * cy + cz * cz
            if denom > _EPS_PAR * a * e:
                s = _clamp01((b * f - c * e) / denom)
                t = (b * s + f) / e
                if t < 0.0:
                    t = 0.0
                    s = _clamp01(-c / a)
                elif t > 1.0:
                    t = 1.0
                    s = _clamp01((b - c) / a)
            else:
                # Parallel: project Q0 and Q1 on P's line, in units of P's parameter s.
                sa = -c / a
                sb = (b - c) / a
                lo = min(sa, sb)
                hi = max(sa, sb)
                if hi < 0.0:
                    s = 0.0
                    t = 0.0 if sa > sb else 1.0
                elif lo > 1.0:
                    s = 1.0
                    t = 0.0 if sa < sb else 1.0
                else:
                    s = 0.5 * (max(lo, 0.0) + min(hi, 1.0))
                    # t of the point of Q's line nearest to P(s)
                    t = _clamp01((b * s + f) / e)
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    dz = rz + s * d1z - t * d2z
    return math.sqrt(dx * dx + dy * dy + dz * dz), s, t


@njit(cache=True, error_model="numpy")
def _seg_seg_sampled(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z, m, n):
    """The paper's eqs. (8)-(10): min over (m+1)(n+1) sample-point distances -> (d, s, t)."""
    best = np.inf
    bi = 0
    bj = 0
    for i in range(m + 1):
        u = i / m
        px = p0x + u * (p1x - p0x)
        py = p0y + u * (p1y - p0y)
        pz = p0z + u * (p1z - p0z)
        for j in range(n + 1):
            v = j / n
            dx = px - (q0x + v * (q1x - q0x))
            dy = py - (q0y + v * (q1y - q0y))
            dz = pz - (q0z + v * (q1z - q0z))
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
                bi = i
                bj = j
    return math.sqrt(best), bi / m, bj / n


@njit(cache=True, error_model="numpy")
def _batch_exact(P0, P1, Q0, Q1, dist, s, t):
    for k in range(P0.shape[0]):
        dist[k], s[k], t[k] = _seg_seg_exact(
            P0[k, 0], P0[k, 1], P0[k, 2], P1[k, 0], P1[k, 1], P1[k, 2],
            Q0[k, 0], Q0[k, 1], Q0[k, 2], Q1[k, 0], Q1[k, 1], Q1[k, 2])


@njit(cache=True, error_model="numpy")
def _batch_sampled(P0, P1, Q0, Q1, m, n, dist, s, t):
    for k in range(P0.shape[0]):
        dist[k], s[k], t[k] = _seg_seg_sampled(
            P0[k, 0], P0[k, 1], P0[k, 2], P1[k, 0], P1[k, 1], P1[k, 2],
            Q0[k, 0], Q0[k, 1], Q0[k, 2], Q1[k, 0], Q1[k, 1], Q1[k, 2], m, n)


def _prepare(p0, p1, q0, q1):
    arrs = [check_finite_array(x, name, last=(3,))
            for x, name in ((p0, "p0"), (p1, "p1"), (q0, "q0"), (q1, "q1"))]
    for x, name in zip(arrs, ("p0", "p1", "q0", "q1"), strict=True):
        big = float(np.abs(x).max()) if x.size else 0.0
        if big > TOL.max_coordinate:
            raise ValueError(f"Expected `{name}` to have coordinates below "
                             f"{TOL.max_coordinate:g} m in magnitude, got {big:.3g}")
    try:
        shape = np.broadcast_shapes(*(x.shape for x in arrs))
    except ValueError as exc:
        raise ValueError(
            "Expected `p0`, `p1`, `q0`, `q1` to broadcast together, got shapes "
            + ", ".join(str(x.shape) for x in arrs)) from exc
    flat = [np.ascontiguousarray(np.broadcast_to(x, shape).reshape(-1, 3)) for x in arrs]
    return shape[:-1], flat


def segment_distance(p0, p1, q0, q1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact minimum distance between segments P0P1 and Q0Q1.

    Parameters
    ----------
    p0, p1 : array_like, shape (..., 3), m
        End points of the first segment (broadcast against each other and q0, q1).
    q0, q1 : array_like, shape (..., 3), m
        End points of the second segment.

    Returns
    -------
    dist : ndarray, shape (...), m
        Minimum distance ``|P(s) - Q(t)|``.
    s, t : ndarray, shape (...)
        Parameters in [0, 1] of the witness points ``P(s) = p0 + s (p1 - p0)`` and
        ``Q(t) = q0 + t (q1 - q0)``. For parallel overlapping segments, where the closest
        points are not unique, ``P(s)`` is the midpoint of the overlap; swapping the two
        segments swaps ``s`` and ``t``.

    Examples
    --------
    >>> d, s, t = segment_distance([0, 0, 0], [1, 0, 0], [0.5, -1, 1], [0.5, 1, 1])
    >>> float(d), float(s), float(t)
    (1.0, 0.5, 0.5)
    """
    shape, (P0, P1, Q0, Q1) = _prepare(p0, p1, q0, q1)
    k = P0.shape[0]
    dist, s, t = np.empty(k), np.empty(k), np.empty(k)
    _batch_exact(P0, P1, Q0, Q1, dist, s, t)
    return dist.reshape(shape), s.reshape(shape), t.reshape(shape)


def _check_parts(m: int, name: str) -> int:
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
        raise ValueError(f"Expected `{name}` to be an integer >= 1, got {m!r}")
    return int(m)


def sampled_segment_distance(p0, p1, q0, q1, *, m: int = 100, n: int = 100
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's sampled distance (eqs. 8-10): min over (m+1)(n+1) point pairs.

    Parameters and results as :func:`segment_distance`; ``m`` and ``n`` are the numbers of
    equal parts the first and the second segment are divided into. ``dist`` is never below
    the exact distance; ``s`` and ``t`` are multiples of ``1/m`` and ``1/n``.
    """
    m = _check_parts(m, "m")
    n = _check_parts(n, "n")
    shape, (P0, P1, Q0, Q1) = _prepare(p0, p1, q0, q1)
    k = P0.shape[0]
    dist, s, t = np.empty(k), np.empty(k), np.empty(k)
    _batch_sampled(P0, P1, Q0, Q1, m, n, dist, s, t)
    return dist.reshape(shape), s.reshape(shape), t.reshape(shape)


def segment_distance_reference(p0, p1, q0, q1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain NumPy version of :func:`segment_distance` (same algorithm, region masks).

    Used by the tests to check the compiled kernel; slower, same results to round-off.
    """
    shape, (P0, P1, Q0, Q1) = _prepare(p0, p1, q0, q1)
    d1 = P1 - P0
    d2 = Q1 - Q0
    r = P0 - Q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    cr = np.cross(d1, d2)
    denom = np.einsum("ij,ij->i", cr, cr)
    pa = a <= _EPS_LEN
    pe = e <= _EPS_LEN
    safe_a = np.where(pa, 1.0, a)
    safe_e = np.where(pe, 1.0, e)
    s = np.zeros_like(a)
    t = np.zeros_like(a)
    # P is a point, Q a segment
    m1 = pa & ~pe
    t[m1] = np.clip(f[m1] / safe_e[m1], 0.0, 1.0)
    # Q is a point, P a segment
    m2 = ~pa & pe
    s[m2] = np.clip(-c[m2] / safe_a[m2], 0.0, 1.0)
    both = ~pa & ~pe
    general = both & (denom > _EPS_PAR * a * e)
    g = general
    sg = np.clip((b[g] * f[g] - c[g] * e[g]) / denom[g], 0.0, 1.0)
    tg = (b[g] * sg + f[g]) / e[g]
    low = tg < 0.0
    high = tg > 1.0
    sg = np.where(low, np.clip(-c[g] / a[g], 0.0, 1.0), sg)
    sg = np.where(high, np.clip((b[g] - c[g]) / a[g], 0.0, 1.0), sg)
    tg = np.clip(tg, 0.0, 1.0)
    s[g], t[g] = sg, tg
    par = both & ~general
    sa = -c[par] / a[par]
    sb = (b[par] - c[par]) / a[par]
    lo, hi = np.minimum(sa, sb), np.maximum(sa, sb)
    before, after = hi < 0.0, lo > 1.0
    sp = 0.5 * (np.maximum(lo, 0.0) + np.minimum(hi, 1.0))
    tp = np.clip((b[par] * sp + f[par]) / e[par], 0.0, 1.0)
    sp = np.where(before, 0.0, np.where(after, 1.0, sp))
    tp = np.where(before, np.where(sa > sb, 0.0, 1.0),
                  np.where(after, np.where(sa < sb, 0.0, 1.0), tp))
    s[par], t[par] = sp, tp
    diff = r + s[:, None] * d1 - t[:, None] * d2
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    return dist.reshape(shape), s.reshape(shape), t.reshape(shape)
