"""The monitor's log writer, a child process fed through a pipe of fixed-size records.

The server's loop must never wait for the disk nor share its GIL with CSV formatting, so
the rows travel as binary records (:mod:`dualarm.service.logrow`, ``RECORD.size`` bytes,
written one by one or in blocks of whole records of at most PIPE_BUF bytes, so every
non-blocking write is all-or-nothing) to this process, which
formats them with :class:`dualarm.logs.LogWriter` in batches (key points computed batched).

Started as ``python -m dualarm.service._logproc``; stdin: an 8-byte length
(``HEAD_LENGTH``), a pickled ``(system, path, extra_columns)`` (``system``: the
dualarm.logs.LogSystem the log records), then records until EOF. It creates the log
(never over an existing file) and prints ``ready`` (or the reason it cannot) on stdout. On EOF it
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

#: The length of the pickled head, before it.
HEAD_LENGTH = struct.Struct("<Q")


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


def _append(writer, system, recs, report) -> tuple[int, str]:
    """Append the records (dualarm.service.logrow.LogRecord) to the LogWriter, key points
    computed in one batch; (rows that failed before the writer, the first error)."""
    m = len(recs)
    ql = np.array([r.q_left for r in recs], dtype=np.float64).reshape(m, 7)
    qr = np.array([r.q_right for r in recs], dtype=np.float64).reshape(m, 7)
    try:
        kl, kr = system.key_points(np.nan_to_num(ql), np.nan_to_num(qr), check_limits=False)
    except Exception as exc:  # pragma: no cover - key points of finite angles
        report(exc)
        return m, f"{type(exc).__name__}: {exc}"
    failed, error = 0, ""
    for i, r in enumerate(recs):
        try:
            writer.append(
                t=r.t, q_left=ql[i] if r.has_left else None,
                q_right=qr[i] if r.has_right else None,
                key_left=kl[i, 1:] if r.has_left else None,
                key_right=kr[i, 1:] if r.has_right else None, d=r.d, dc=r.dc, pair=r.pair,
                elements=r.elements,
                state=r.state, stiffness_left=r.stiffness_left,
                stiffness_right=r.stiffness_right, fault=r.fault, threshold=r.threshold,
                repulsion_left=r.force_left, repulsion_right=r.force_right, tick=r.tick,
                trigger=r.trigger, seq_left=r.seq_left, seq_right=r.seq_right,
                epoch_left=r.epoch_left if r.has_left else "",
                epoch_right=r.epoch_right if r.has_right else "",
                t_sent_left=_fmt(r.t_sent_left), t_sent_right=_fmt(r.t_sent_right),
                latency_us="" if r.latency_ns < 0 else f"{r.latency_ns / 1e3:.1f}",
                held=1 if r.held else 0)
        except OSError as exc:  # disk full: LogWriter counted the rows of that write
            error = error or f"{type(exc).__name__}: {exc}"
            report(exc)
        except Exception as exc:  # a row that cannot be formatted: that row only
            failed += 1
            error = error or f"{type(exc).__name__}: {exc}"
            report(exc)
    return failed, error


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from dualarm.logs import LogWriter
    from dualarm.service.logrow import RECORD, unpack_records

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
        (n,) = HEAD_LENGTH.unpack(read_exact(HEAD_LENGTH.size))
        system, path, extra = pickle.loads(read_exact(n))
    except EOFError:
        return 0
    error = ""
    other_failed = 0   # rows lost before they reached the writer (formatting errors)
    try:
        writer = LogWriter(path, extra_columns=extra, system=system)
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
        recs = unpack_records(buf[:k])
        buf = buf[k:]
        failed, why = _append(writer, system.system, recs, report)
        other_failed += failed
        error = error or why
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
