"""The monitor's log writer, a child process fed through a pipe of fixed-size records.

The server's loop must never wait for the disk nor share its GIL with CSV formatting, so
the rows travel as binary records (``RECORD``, ``RECORD.size`` bytes, far below PIPE_BUF,
so every non-blocking write is all-or-nothing) to this process, which formats them with
:class:`dualarm.logs.LogWriter` in batches (key points computed batched).

Started as ``python -m dualarm.service._logproc``; stdin: an 8-byte length, a pickled
``(system, path, extra_columns)``, then records until EOF. On EOF it closes (flush + fsync)
the log and prints ``{"written": n, "failed": m, "error": "..."}`` on stdout. It ignores
SIGINT/SIGTERM: a Ctrl-C to the process group must not kill it before the parent has sent
every row; it ends when its stdin closes.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import signal
import struct
import sys

import numpy as np

#: tick, t, q_left[7], q_right[7], present bits, d, dc, pair[2], state, fault, trigger,
#: k_left, k_right, seq_left, seq_right, epoch_left, epoch_right, t_sent_left,
#: t_sent_right, latency_ns
RECORD = struct.Struct("<Qd7d7dBddbbBBBddQQIIddq")
_LEN = struct.Struct("<Q")


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.6f}"


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from dualarm.logs import LogWriter
    from dualarm.monitor import FAULTS, STATES
    from dualarm.service.protocol import TRIGGERS

    fd = sys.stdin.buffer.fileno()

    def read_exact(n: int) -> bytes:
        out = bytearray()
        while len(out) < n:
            b = os.read(fd, n - len(out))
            if not b:
                raise EOFError
            out += b
        return bytes(out)

    (n,) = _LEN.unpack(read_exact(_LEN.size))
    system, path, extra = pickle.loads(read_exact(n))
    written = failed = 0
    error = ""
    try:
        writer = LogWriter(path, extra_columns=extra)
    except OSError as exc:
        writer = None
        error = f"{type(exc).__name__}: {exc}"
    size = RECORD.size
    buf = b""
    while True:
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            break
        buf += chunk
        k = len(buf) // size * size
        if k == 0:
            continue
        recs = list(RECORD.iter_unpack(buf[:k]))
        buf = buf[k:]
        if writer is None:
            failed += len(recs)
            continue
        done = 0
        try:
            m = len(recs)
            ql = np.empty((m, 7))
            qr = np.empty((m, 7))
            for i, r in enumerate(recs):
                ql[i] = r[2:9]
                qr[i] = r[9:16]
            kl, kr = system.key_points(np.nan_to_num(ql), np.nan_to_num(qr),
                                       check_limits=False)
            for i, r in enumerate(recs):
                bits = r[16]
                hl, hr = bits & 1, bits & 2
                (d, dc, pl, pr, st, fa, tr, k_l, k_r, sl, sr, el, er, tsl, tsr,
                 lat) = r[17:]
                writer.append(t=r[1], q_left=ql[i] if hl else None,
                              q_right=qr[i] if hr else None,
                              key_left=kl[i, 1:] if hl else None,
                              key_right=kr[i, 1:] if hr else None, d=d, dc=dc, pair=(pl, pr),
                              state=STATES[st], stiffness_left=k_l, stiffness_right=k_r,
                              fault=FAULTS[fa], tick=r[0], trigger=TRIGGERS[tr],
                              seq_left=sl, seq_right=sr, epoch_left=el if hl else "",
                              epoch_right=er if hr else "", t_sent_left=_fmt(tsl),
                              t_sent_right=_fmt(tsr),
                              latency_us="" if lat < 0 else f"{lat / 1e3:.1f}")
                written += 1
                done += 1
            writer.flush()
        except Exception as exc:  # disk full etc.: counted and reported, never silent
            failed += len(recs) - done
            if not error:
                error = f"{type(exc).__name__}: {exc}"
                print(f"dualarm monitor log writer: WRITE FAILED: {error}", file=sys.stderr,
                      flush=True)
    if buf:
        failed += 1
        error = error or f"{len(buf)} trailing bytes (a partial record)"
    if writer is not None:
        try:
            writer.close()
        except OSError as exc:
            error = error or f"{type(exc).__name__}: {exc}"
    print(json.dumps({"written": written, "failed": failed, "error": error}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
