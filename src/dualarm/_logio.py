"""Compiled CSV kernels for :mod:`dualarm.logs` (private).

``parse_body`` splits the bytes of a CSV body into fields and parses the numeric ones;
``format_rows`` writes rows of numbers and coded text into a byte buffer. Both are plain
loops over bytes (numba), so a 10^6-row log reads and writes in seconds.

Parsing is exact: a number of at most 19 significant digits whose value is
``mantissa * 10**e`` with ``mantissa < 2**53`` and ``|e| <= 22`` is converted with one
correctly rounded multiplication or division (Clinger's fast path); any other number is
flagged and converted by Python's ``float`` afterwards, so every field reads exactly as
``float(text)`` would.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# error codes of parse_body
ERR_NONE = 0
ERR_FIELDS = 1
ERR_NUMBER = 2

_POW10 = np.array([10.0 ** k for k in range(23)])
_IPOW10 = np.array([10 ** k for k in range(19)], dtype=np.uint64)


@njit(cache=True)
def _parse_number(buf, s, e, pow10):
    """Parse buf[s:e] -> (value, status): 0 ok, 1 fall back to Python, 2 not a number."""
    # trim blanks
    while s < e and (buf[s] == 32 or buf[s] == 9):
        s += 1
    while e > s and (buf[e - 1] == 32 or buf[e - 1] == 9 or buf[e - 1] == 13):
        e -= 1
    if s == e:
        return np.nan, 0
    i = s
    neg = False
    if buf[i] == 45 or buf[i] == 43:  # - +
        neg = buf[i] == 45
        i += 1
    if i < e and (buf[i] | 32) in (110, 105):  # n, i: nan / inf / infinity -> Python
        return 0.0, 1
    mant = np.uint64(0)
    ndig = 0   # significant digits accumulated
    exp10 = 0
    seen = False
    while i < e and 48 <= buf[i] <= 57:
        seen = True
        if ndig < 19:
            if mant != 0 or buf[i] != 48:
                mant = mant * np.uint64(10) + np.uint64(buf[i] - 48)
                ndig += 1
        else:
            exp10 += 1
        i += 1
    if i < e and buf[i] == 46:  # .
        i += 1
        while i < e and 48 <= buf[i] <= 57:
            seen = True
            if ndig < 19:
                if mant != 0 or buf[i] != 48:
                    mant = mant * np.uint64(10) + np.uint64(buf[i] - 48)
                    ndig += 1
                exp10 -= 1
            i += 1
    if not seen:
        return 0.0, 2
    if i < e and (buf[i] == 101 or buf[i] == 69):  # e E
        i += 1
        eneg = False
        if i < e and (buf[i] == 45 or buf[i] == 43):
            eneg = buf[i] == 45
            i += 1
        if i >= e:
            return 0.0, 2
        ev = 0
        while i < e and 48 <= buf[i] <= 57:
            if ev < 100000:
                ev = ev * 10 + (buf[i] - 48)
            i += 1
        exp10 += -ev if eneg else ev
    if i != e:
        return 0.0, 2
    if ndig >= 19 or mant >= np.uint64(9007199254740992):
        return 0.0, 1
    v = float(mant)
    if mant == 0:
        v = 0.0
    elif 0 <= exp10 <= 22:
        v = v * pow10[exp10]
    elif -22 <= exp10 < 0:
        v = v / pow10[-exp10]
    else:
        return 0.0, 1
    return (-v if neg else v), 0


MAX_VOCAB = 64


@njit(cache=True)
def _intern(buf, s, e, c, vocab, nvocab):
    """Code of the text buf[s:e] in column c's vocabulary (added if new); -1 if full."""
    ln = e - s
    for v in range(nvocab[c]):
        vs = vocab[c, v, 0]
        if vocab[c, v, 1] - vs != ln:
            continue
        same = True
        for k in range(ln):
            if buf[vs + k] != buf[s + k]:
                same = False
                break
        if same:
            return v
    if nvocab[c] < vocab.shape[1]:
        v = nvocab[c]
        vocab[c, v, 0] = s
        vocab[c, v, 1] = e
        nvocab[c] = v + 1
        return v
    return -1


@njit(cache=True)
def parse_body(buf, start, ncol, kind, num_index, text_index, num, text, codes, vocab,
               nvocab, fallback, rowline):
    """Parse the CSV body buf[start:].

    kind: (ncol,) int8, 1 numeric, 2 text; num_index / text_index: (ncol,) column into
    num (n, k) / text (n, m, 2). Text fields (blanks trimmed) are interned: codes (n, m)
    int64 into vocab (m, MAX_VOCAB, 2) (start, end) with nvocab (m,) entries, -1 when the
    vocabulary is full (then text[r, j] holds the field's (start, end)). fallback (n, k)
    uint8 is set where Python must convert the number; rowline (n,) receives the 1-based
    line of each row. Blank lines are skipped.
    Returns (rows, error, line, column (0-based), fields, last line ended by a newline).
    """
    n = buf.shape[0]
    pos = start
    row = 0
    line = 1
    pow10 = _POW10
    while pos < n:
        line += 1
        end = pos
        nf = 1
        while end < n and buf[end] != 10:  # find the line's end, counting commas
            if buf[end] == 44:
                nf += 1
            end += 1
        has_nl = end < n
        le = end
        if le > pos and buf[le - 1] == 13:
            le -= 1
        if le == pos:  # blank line
            pos = end + 1
            continue
        if nf != ncol or row >= num.shape[0]:
            return row, ERR_FIELDS, line, 0, nf, 1 if has_nl else 0
        col = 0
        fs = pos
        for k in range(pos, le + 1):
            if k == le or buf[k] == 44:
                kd = kind[col]
                if kd == 1:
                    v, st = _parse_number(buf, fs, k, pow10)
                    if st == 2:
                        return row, ERR_NUMBER, line, col, nf, 1 if has_nl else 0
                    c = num_index[col]
                    num[row, c] = v
                    if st == 1:
                        fallback[row, c] = 1
                elif kd == 2:
                    c = text_index[col]
                    ts = fs
                    te = k
                    while ts < te and (buf[ts] == 32 or buf[ts] == 9):
                        ts += 1
                    while te > ts and (buf[te - 1] == 32 or buf[te - 1] == 9):
                        te -= 1
                    code = _intern(buf, ts, te, c, vocab, nvocab)
                    codes[row, c] = code
                    if code < 0:
                        text[row, c, 0] = ts
                        text[row, c, 1] = te
                col += 1
                fs = k + 1
        rowline[row] = line
        row += 1
        pos = end + 1
    return row, ERR_NONE, line, 0, 0, 1


@njit(cache=True)
def _write_uint(out, p, v, width):
    """Write the non-negative integer v (uint64) with at least `width` digits; new p."""
    nd = 1
    t = v // np.uint64(10)
    while t > 0:
        nd += 1
        t = t // np.uint64(10)
    if nd < width:
        nd = width
    for j in range(nd - 1, -1, -1):
        out[p + j] = 48 + np.uint8(v % np.uint64(10))
        v = v // np.uint64(10)
    return p + nd


@njit(cache=True)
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


@njit(cache=True)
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
