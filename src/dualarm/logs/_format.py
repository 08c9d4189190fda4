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


@njit(cache=True, inline="always")
def _write_float(out, p, x, dec, trim, pow10, ipow10):
    """Fixed-point x with `dec` decimals (trailing zeros removed if trim); exponent form with
    15 significant digits when |x| * 10**dec >= 2**53. NaN/inf write nothing."""
    if not np.isfinite(x):
        return p
    ax = abs(x)
    scaled = ax * pow10[dec]
    if scaled < 9007199254740992.0:
        v = np.uint64(np.rint(scaled))
        if v == 0:
            out[p] = 48
            p += 1
            if dec > 0 and not trim:
                out[p] = 46
                p += 1
                for _ in range(dec):
                    out[p] = 48
                    p += 1
            return p
        if x < 0:
            out[p] = 45
            p += 1
        ip = v // ipow10[dec]
        fp = v - ip * ipow10[dec]
        p = _write_uint(out, p, ip, 1)
        if dec > 0:
            nd = dec
            if trim:
                while nd > 0 and fp % np.uint64(10) == 0:
                    fp = fp // np.uint64(10)
                    nd -= 1
            if nd > 0:
                out[p] = 46
                p += 1
                p = _write_uint(out, p, fp, nd)
        return p
    # exponent form d.dddddddddddddde+XX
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
    """
    pow10 = _POW10
    ipow10 = _IPOW10
    p = 0
    ncol = plan_kind.shape[0]
    for r in range(num.shape[0]):
        for c in range(ncol):
            if c > 0:
                out[p] = 44
                p += 1
            j = plan_index[c]
            if plan_kind[c] == 0:
                p = _write_float(out, p, num[r, j], dec[c], trim[c] != 0, pow10, ipow10)
            else:
                k = vocab_off[j] + codes[r, j]
                for b in range(vocab_span[k, 0], vocab_span[k, 1]):
                    out[p] = vocab_bytes[b]
                    p += 1
        out[p] = 10
        p += 1
    return p
