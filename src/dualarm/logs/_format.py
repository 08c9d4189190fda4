"""The compiled CSV formatter of :mod:`dualarm.logs` (private).

``format_rows`` writes rows of numbers and coded text into a byte buffer (a plain loop
over bytes, numba): the one number formatter of the CSV logs, used by
:func:`dualarm.logs.write_log` for whole logs and by :class:`dualarm.logs.LogWriter` one
row at a time. Reading goes through a library (pyarrow's CSV reader, see logs.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_POW10 = np.array([10.0 ** k for k in range(23)])
_IPOW10 = np.array([10 ** k for k in range(19)], dtype=np.uint64)


@njit(cache=True, inline="always")
def _write_uint(out, p, v, width):
    """Write the non-negative integer v (uint64) with at least `width` digits; new p."""
    nd = 1
    while nd < 19 and v >= _IPOW10[nd]:  # comparisons, not a chain of divisions
        nd += 1
    if nd == 19 and v >= np.uint64(10000000000000000000):
        nd = 20
    if nd < width:
        nd = width
    for j in range(nd - 1, -1, -1):
        out[p + j] = 48 + np.uint8(v % np.uint64(10))
        v = v // np.uint64(10)
    return p + nd


#: "00" .. "99": the digits are written two per division by 100
_PAIRS = np.frombuffer(b"".join(b"%02d" % k for k in range(100)), dtype=np.uint8).copy()


@njit(cache=True)
def _write_exponent(out, p, x):
    """x (finite, nonzero) in exponent form with 15 significant digits,
    ``-d.dddddddddddddde+XX``; returns the new p."""
    ax = abs(x)
    e10 = int(np.floor(np.log10(ax)))
    m = ax / 10.0 ** e10
    if m >= 10.0:
        m /= 10.0
        e10 += 1
    mi = np.uint64(np.rint(m * 1e14))
    if mi >= np.uint64(1000000000000000):
        mi = mi // np.uint64(10)
        e10 += 1
    if x < 0:
        out[p] = 45
        p += 1
    ip = mi // np.uint64(100000000000000)
    fp = mi - ip * np.uint64(100000000000000)
    p = _write_uint(out, p, ip, 1)
    out[p] = 46
    p += 1
    p = _write_uint(out, p, fp, 14)
    out[p] = 101
    p += 1
    if e10 < 0:
        out[p] = 45
        e10 = -e10
    else:
        out[p] = 43
    p += 1
    p = _write_uint(out, p, np.uint64(e10), 2)
    return p


@njit(cache=True, nogil=True)
def format_rows(num, plan_kind, plan_index, dec, trim, codes, vocab_bytes, vocab_span,
                vocab_off, out):
    """Format rows into out (uint8); returns the number of bytes written.

    num: (n, k) float64; codes: (n, m) int64, codes[r, j] indexes the vocabulary of text
    column j, whose entry vocab_span[vocab_off[j] + code] = (start, end) in vocab_bytes.
    Column c of the output is numeric column plan_index[c] of num with dec[c] decimals
    (plan_kind[c] == 0) or text column plan_index[c] of codes (plan_kind[c] == 1).

    A number is written in fixed point with dec[c] decimals (trailing zeros dropped where
    trim[c]; zero as "0" or "0.000..."), in exponent form with 15 significant digits when
    |x| * 10**dec[c] >= 2**53, and as nothing when it is NaN or infinite. The fixed-point
    path is written out here rather than in a helper: a helper taking the arrays counts
    their references at every call (a quarter of the time).
    """
    pow10 = _POW10
    ipow10 = _IPOW10
    pairs = _PAIRS
    p = 0
    ncol = plan_kind.shape[0]
    for r in range(num.shape[0]):
        for c in range(ncol):
            if c > 0:
                out[p] = 44
                p += 1
            j = plan_index[c]
            if plan_kind[c] != 0:
                k = vocab_off[j] + codes[r, j]
                for b in range(vocab_span[k, 0], vocab_span[k, 1]):
                    out[p] = vocab_bytes[b]
                    p += 1
                continue
            x = num[r, j]
            if not np.isfinite(x):
                continue
            d = dec[c]
            scaled = abs(x) * pow10[d]
            if scaled >= 9007199254740992.0:
                p = _write_exponent(out, p, x)
                continue
            v = np.uint64(np.rint(scaled))
            if v == 0:
                out[p] = 48
                p += 1
                if d > 0 and trim[c] == 0:
                    out[p] = 46
                    p += 1
                    for _ in range(d):
                        out[p] = 48
                        p += 1
                continue
            if x < 0:
                out[p] = 45
                p += 1
            if trim[c] != 0:
                while d > 0 and v % np.uint64(10) == 0:
                    v = v // np.uint64(10)
                    d -= 1
            # digits: `top` in all (at least one before the point; v < 2**53 < 10**16),
            # written from the last one back, the d decimals first, then the point
            top = d + 1
            while top < 16 and v >= ipow10[top]:
                top += 1
            end = p + top + (1 if d > 0 else 0)
            q = end
            for part in range(2):
                k = d if part == 0 else top - d
                while k >= 4:  # four digits a step: the two pairs' divisions overlap
                    h = v // np.uint64(10000)
                    r4 = v - h * np.uint64(10000)
                    a = r4 // np.uint64(100)
                    two_a = 2 * a
                    two_b = 2 * (r4 - a * np.uint64(100))
                    q -= 4
                    out[q] = pairs[two_a]
                    out[q + 1] = pairs[two_a + np.uint64(1)]
                    out[q + 2] = pairs[two_b]
                    out[q + 3] = pairs[two_b + np.uint64(1)]
                    v = h
                    k -= 4
                while k >= 2:
                    h = v // np.uint64(100)
                    two = 2 * (v - h * np.uint64(100))
                    q -= 2
                    out[q] = pairs[two]
                    out[q + 1] = pairs[two + np.uint64(1)]
                    v = h
                    k -= 2
                if k == 1:
                    h = v // np.uint64(10)
                    q -= 1
                    out[q] = 48 + np.uint8(v - h * np.uint64(10))
                    v = h
                if part == 0 and d > 0:
                    q -= 1
                    out[q] = 46
            p = end
        out[p] = 10
        p += 1
    return p
