"""A GJK run that stopped at its ``stop`` and goes on (dualarm.distance._gjk.gjk_resumable)
gives the bits of a run from the start, and the per-link kernel, which goes on with the
runs it stopped early, gives the value of every pair refined in full from the start."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from dualarm.distance import _kernels as K
from dualarm.distance import _layout as KP
from dualarm.distance._gjk import GJK_STATE, gjk, gjk_resumable
from dualarm.distance.segment import _seg_seg_exact
from dualarm.geometry.presets import preset


def _pose(rng, spread: float) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return np.ascontiguousarray(np.hstack([q, rng.normal(size=(3, 1)) * spread]).ravel())


def _shapes(rng):
    shapes = []
    for _ in range(2):
        n = int(rng.choice([2, 4, 8, 30, 64]))
        shapes.append(np.ascontiguousarray(
            (rng.normal(size=(n, 3)) * rng.uniform(0.01, 0.2, 3)).ravel()))
    return shapes


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_resumed_run_gives_the_bits_of_a_run_from_the_start(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        A, B = _shapes(rng)
        TA, TB = _pose(rng, 0.3), _pose(rng, 0.3)
        d = tuple(rng.normal(size=3))
        maxit = int(rng.choice([2, 5, 64]))
        tol = float(rng.choice([1e-6, 1e-9]))
        ref = np.empty(8)
        gjk(A, 0, len(A) // 3, TA, 0, B, 0, len(B) // 3, TB, 0, *d, tol, maxit, np.inf,
            np.empty((4, 10)), ref)
        # stops below, at and above the converged bound, then on to a later stop
        stops = np.sort(ref[0] * rng.uniform(0.0, 1.2, 3))
        S, rec, out = np.empty((4, 10)), np.empty(GJK_STATE), np.empty(8)
        its = gjk_resumable(A, 0, len(A) // 3, TA, 0, B, 0, len(B) // 3, TB, 0, *d, tol,
                            maxit, stops[0], S, rec, out, False)
        for stop in (stops[0], *stops[1:], math.inf):
            if rec[0] != 1.0:
                break
            its = gjk_resumable(A, 0, len(A) // 3, TA, 0, B, 0, len(B) // 3, TB, 0, 0.0, 0.0,
                                0.0, tol, maxit, stop, S, rec, out, True)
            fresh = np.empty(8)
            it_fresh = gjk(A, 0, len(A) // 3, TA, 0, B, 0, len(B) // 3, TB, 0, *d, tol, maxit,
                           stop, np.empty((4, 10)), fresh)
            assert out.tobytes() == fresh.tobytes()
            assert its == it_fresh


@njit(cache=False)
def _unpruned(ql, qr, cfg, buf):
    """(dc, pair index) with every pair's value from the start: c, and for a pair with a
    polytope below the limit max(c, min(g, K)) with g from a full GJK run."""
    npar = int(cfg[5])
    params = cfg[:npar]
    nl = int(params[0])
    nr = int(params[2])
    kpl = np.empty((K._n_points(params, 0), 3, 1))
    kpr = np.empty((K._n_points(params, 1), 3, 1))
    Pl = np.empty((nl + 1, 12, 1))
    Pr = np.empty((nr + 1, 12, 1))
    sc = np.empty(3 * max(nl, nr))
    K._fk_one(ql, params, 0, kpl, Pl, False, 0.0, sc)
    K._fk_one(qr, params, 1, kpr, Pr, False, 0.0, sc)
    pt = cfg[npar + 4:].reshape(-1, KP.PAIR_COLS)
    limit = params[KP.H_LIMIT]
    W = np.empty(K.REFINE_SCRATCH)
    G = np.empty(40 + GJK_STATE)
    best = np.inf
    bp = -1
    for p in range(pt.shape[0]):
        la = int(pt[p, KP.P_LA])
        lb = int(pt[p, KP.P_LB])
        ra = int(pt[p, KP.P_RA])
        rb = int(pt[p, KP.P_RB])
        dd, s, t = _seg_seg_exact(
            kpl[la, 0, 0], kpl[la, 1, 0], kpl[la, 2, 0], kpl[lb, 0, 0], kpl[lb, 1, 0],
            kpl[lb, 2, 0], kpr[ra, 0, 0], kpr[ra, 1, 0], kpr[ra, 2, 0], kpr[rb, 0, 0],
            kpr[rb, 1, 0], kpr[rb, 2, 0])
        cc = dd - pt[p, KP.P_RI] - pt[p, KP.P_RJ]
        v = cc
        if pt[p, KP.P_HULL] != 0.0 and cc < limit:
            w = np.empty(3)
            for c in range(3):
                w[c] = (kpl[la, c, 0] + s * (kpl[lb, c, 0] - kpl[la, c, 0])
                        - kpr[ra, c, 0] - t * (kpr[rb, c, 0] - kpr[ra, c, 0]))
            ei = K._elem(params, 0, int(pt[p, KP.P_I]))
            ej = K._elem(params, 1, int(pt[p, KP.P_J]))
            K._refine(kpl, kpr, 0, Pl, Pr, params, ei, ej, w[0], w[1], w[2], limit, W, G,
                      False)
            g = W[0] if W[0] < limit else limit
            if g > cc:
                v = g
        if v < best:
            best = v
            bp = p
    return best, bp


@pytest.mark.parametrize("name", ["iiwa7-links", "iiwa14-links"])
@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), band=st.sampled_from([0.0, 0.05, 0.1, math.inf]))
def test_kernel_gives_the_value_of_every_pair_refined_from_the_start(name, seed, band):
    s = preset(name).system.replace(refine_band=band)
    k = s.kernel
    cfg, buf = k.single_config(check_limits=False), k.new_buffer()
    pt = k._pairs
    rng = np.random.default_rng(seed)
    for _ in range(40):
        ql = rng.uniform(s.left.lower, s.left.upper)
        qr = rng.uniform(s.right.lower, s.right.upper)
        _, dc, i, j, _, _ = K.evaluate_one(ql, qr, cfg, buf)
        ref, p = _unpruned(ql, qr, cfg, buf)
        assert np.float64(dc).tobytes() == np.float64(ref).tobytes()
        assert (i, j) == (int(pt[p, KP.P_I]), int(pt[p, KP.P_J]))
