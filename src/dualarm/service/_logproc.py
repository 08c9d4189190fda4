"""The monitor's log writer, a child process fed through a pipe of fixed-size records.

The server's loop must never wait for the disk nor share its GIL with CSV formatting, so
the rows travel as binary records (``RECORD``, ``RECORD.size`` bytes, far below PIPE_BUF,
so every non-blocking write is all-or-nothing) to this process, which formats them with
:class:`dualarm.logs.LogWriter` in batches (key points computed batched).

Started as ``python -m dualarm.service._logproc``; stdin: an 8-byte length, a pickled
``(system, path, extra_columns)``, then records until EOF. It creates the log (never over
an existing file) and prints ``ready`` (or the reason it cannot) on stdout. On EOF it
closes (flush + fsync) the log and prints ``{"written": n, "failed": m, "error": "..."}``
on stdout, where ``failed`` counts exactly the rows that are not in the file (a failed
write is cut back to the last complete row by LogWriter: no partial row). While rows are
failing it says so on stderr (the 1st, 2nd, 4th, ... failure and at most once a second).
It ignores SIGINT/SIGTERM: a Ctrl-C to the process group must not kill it before the
parent has sent every row; it ends when its stdin closes. A parent killed with SIGKILL
closes the pipes; the report then has no reader and is dropped quietly (no traceback).
"""

from __future__ import annotations

import json
import math
import os
import pickle
import signal
import struct
import sys
import time

import numpy as np

#: tick, t, q_left[7], q_right[7], bits (1: left present, 2: right present, 4: held), d, dc,
#: pair[2], state, fault, trigger, k_left, k_right, seq_left, seq_right, epoch_left,
#: epoch_right, t_sent_left, t_sent_right, threshold, force_left[3], force_right[3],
#: latency_ns
RECORD = struct.Struct("<Qd7d7dBddbbBBBddQQIIdd7dq")
_LEN = struct.Struct("<Q")


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.6f}"


def _say(stream, text: str) -> None:
    """Print, ignoring a reader that has gone away (the parent was killed)."""
    try:
        print(text, file=stream, flush=True)
    except (BrokenPipeError, OSError):
        try:  # no "Exception ignored ... BrokenPipeError" at interpreter exit either
            os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())
        except (OSError, ValueError):
            pass


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from dualarm.logs import LogWriter
    from dualarm.monitor import FAULTS
    from dualarm.service.protocol import TRIGGERS, WIRE_STATES

    fd = sys.stdin.buffer.fileno()

    def read_exact(n: int) -> bytes:
        out = bytearray()
        while len(out) < n:
            b = os.read(fd, n - len(out))
            if not b:
                raise EOFError
            out += b
        return bytes(out)

    try:
        (n,) = _LEN.unpack(read_exact(_LEN.size))
        system, path, extra = pickle.loads(read_exact(n))
    except EOFError:
        return 0
    error = ""
    other_failed = 0   # rows lost before they reached the writer (formatting errors)
    try:
        writer = LogWriter(path, extra_columns=extra)
    except OSError as exc:
        _say(sys.stdout, f"error: {exc.strerror or exc}" if isinstance(exc, OSError)
             and exc.strerror else f"error: {exc}")
        return 0
    _say(sys.stdout, "ready")
    size = RECORD.size
    buf = b""
    last_report = 0.0
    reported = 0

    def report(exc: BaseException) -> None:
        nonlocal last_report, reported
        lost = writer.lost + other_failed
        now = time.monotonic()
        reported += 1
        if reported & (reported - 1) == 0 or now - last_report >= 1.0:
            last_report = now
            _say(sys.stderr, f"dualarm monitor log writer: WRITE FAILED "
                             f"({type(exc).__name__}: {exc}); {lost} row(s) NOT logged so "
                             f"far; log {path}")

    while True:
        try:
            chunk = os.read(fd, 1 << 20)
        except OSError:
            chunk = b""
        if not chunk:
            break
        buf += chunk
        k = len(buf) // size * size
        if k == 0:
            continue
        recs = list(RECORD.iter_unpack(buf[:k]))
        buf = buf[k:]
        m = len(recs)
        ql = np.empty((m, 7))
        qr = np.empty((m, 7))
        for i, r in enumerate(recs):
            ql[i] = r[2:9]
            qr[i] = r[9:16]
        try:
            kl, kr = system.key_points(np.nan_to_num(ql), np.nan_to_num(qr),
                                       check_limits=False)
        except Exception as exc:  # pragma: no cover - key points of finite angles
            other_failed += m
            error = error or f"{type(exc).__name__}: {exc}"
            report(exc)
            continue
        for i, r in enumerate(recs):
            bits = r[16]
            hl, hr = bits & 1, bits & 2
            (d, dc, pl, pr, st, fa, tr, k_l, k_r, sl, sr, el, er, tsl, tsr) = r[17:32]
            df, lat = r[32], r[39]
            try:
                writer.append(t=r[1], q_left=ql[i] if hl else None,
                              q_right=qr[i] if hr else None,
                              key_left=kl[i, 1:] if hl else None,
                              key_right=kr[i, 1:] if hr else None, d=d, dc=dc, pair=(pl, pr),
                              state=WIRE_STATES[st], stiffness_left=k_l, stiffness_right=k_r,
                              fault=FAULTS[fa], threshold=df, repulsion_left=r[33:36],
                              repulsion_right=r[36:39], tick=r[0], trigger=TRIGGERS[tr],
                              seq_left=sl, seq_right=sr, epoch_left=el if hl else "",
                              epoch_right=er if hr else "", t_sent_left=_fmt(tsl),
                              t_sent_right=_fmt(tsr),
                              latency_us="" if lat < 0 else f"{lat / 1e3:.1f}",
                              held=1 if bits & 4 else 0)
            except OSError as exc:  # disk full: LogWriter counted the rows of that write
                error = error or f"{type(exc).__name__}: {exc}"
                report(exc)
            except Exception as exc:  # a row that cannot be formatted: that row only
                other_failed += 1
                error = error or f"{type(exc).__name__}: {exc}"
                report(exc)
        try:
            writer.flush()
        except OSError as exc:
            error = error or f"{type(exc).__name__}: {exc}"
            report(exc)
    if buf:
        other_failed += 1
        error = error or f"{len(buf)} trailing bytes (a partial record)"
    try:
        writer.close()
    except OSError as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    _say(sys.stdout, json.dumps({"written": writer.written,
                                 "failed": writer.lost + writer.pending + other_failed,
                                 "error": error}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
