"""MonitorServer: the socket shell around the tick engine (dualarm.service.engine).

One thread runs a loop over one UDP socket (``select`` + ``recvmsg_into``):

* each received datagram goes to :meth:`Engine.on_datagram` with its **arrival time**,
  the kernel's receive timestamp (``SO_TIMESTAMPNS``, CLOCK_REALTIME) converted to the
  server's monotonic clock with an offset measured every 0.5 s, so a stall of the server
  itself does not make on-time arms look stale; an accepted JointState makes one tick,
  whose answers are sent here;
* up to 256 queued datagrams are read before the watchdog timer is looked at (a backlog
  after a stall is data, not silence); :meth:`Engine.on_timer` makes the watchdog ticks;
* every tick is logged (dualarm.logs CSV plus the columns ``EXTRA_COLUMNS``) by a writer
  process fed through a bounded queue; a row that cannot be kept is counted exactly and
  reported on stderr, in the status line and in the summary; the loop never waits for the
  disk. An existing log file is never overwritten: the server refuses to start.

The latency of a tick is from the datagram's kernel arrival to the send of its answers
(so it includes the time the datagram waited in the socket); the summary gives its two
parts as well: the **socket wait** (kernel arrival -> the read that returned it; with
kernel timestamps only) and the **processing** (that read -> the answers sent; of it, the
engine's part up to the answers built, the rest is their ``sendto``). All times are
``time.perf_counter_ns`` (CLOCK_MONOTONIC on Linux); the senders' timestamps are echoed
and logged, never trusted for staleness.
"""

from __future__ import annotations

import ipaddress
import math
import os
import secrets
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.monitor import StiffnessPolicy
from dualarm.service import protocol as P
from dualarm.service.engine import Engine, LatencyHistogram
from dualarm.service.logrow import RECORD, LogRow, pack_row, pack_row_into

__all__ = ["DEFAULT_PORT", "DEFAULT_TIMEOUT", "EXTRA_COLUMNS", "LogSink", "MonitorServer",
           "percentiles"]

DEFAULT_PORT = 47474
#: Watchdog timeout, s: five cycles of a 1 kHz controller.
DEFAULT_TIMEOUT = 0.005
#: A tick whose answers were sent more than this after its joint state arrived (ns) is not
#: published on the status stream (a monitor stalled, then working through its backlog):
#: a viewer shows what it receives as current.
STATUS_MAX_AGE_NS = 100_000_000
#: Log columns after the dualarm.logs schema.
EXTRA_COLUMNS: tuple[str, ...] = ("tick", "trigger", "seq_left", "seq_right", "epoch_left",
                                  "epoch_right", "t_sent_left", "t_sent_right", "latency_us",
                                  "held")
_RCVBUF = 4 << 20
#: Bytes of a pipe write that is all or nothing (POSIX PIPE_BUF on Linux).
_PIPE_BUF = 4096
#: Rows of the UDP server's log block (one pipe write, at most PIPE_BUF bytes).
_LOG_BATCH = _PIPE_BUF // RECORD.size


#: Linux SO_TIMESTAMPNS / SCM_TIMESTAMPNS (not exported by the socket module).
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")
_DRAIN = 256
#: How far before the server's last empty read of the socket a kernel receive stamp may lie
#: and still be taken (the kernel stamps a datagram before it queues it), ns; a stamp
#: outside [last empty read - this, read time] means the wall clock was stepped.
_STAMP_SLACK = 100_000_000


def _clock_offset() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC (``time.time_ns() - time.perf_counter_ns()``), ns.

    The kernel stamps datagrams on the real-time clock; the server works on the monotonic
    one. The tightest of 5 bracketed readings is used, so a preemption between the two
    clock reads does not shift arrival times.
    """
    pc, wall = time.perf_counter_ns, time.time_ns
    best = None
    for _ in range(5):
        a = pc()
        w = wall()
        b = pc()
        if best is None or b - a < best[0]:
            best = (b - a, w - (a + b) // 2)
    return best[1]


def percentiles(values_ns, qs=(50.0, 99.0)) -> dict[str, float]:
    """p50/p99/max/mean of a sequence of durations in ns, returned in microseconds."""
    a = np.asarray(values_ns, dtype=np.int64)
    if a.size == 0:
        return {**{f"p{q:g}": math.nan for q in qs}, "max": math.nan, "mean": math.nan,
                "count": 0}
    p = np.percentile(a, qs) / 1e3
    out = {f"p{q:g}": float(v) for q, v in zip(qs, p, strict=True)}
    out["max"] = float(a.max()) / 1e3
    out["mean"] = float(a.mean()) / 1e3
    out["count"] = int(a.size)
    return out


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class LogSink:
    """A bounded, never-blocking queue of log rows in front of a writer process.

    Rows are packed into fixed-size binary records (dualarm.service.logrow) and written to a
    non-blocking pipe (enlarged to 1 MiB) read by ``python -m dualarm.service._logproc``,
    which formats them with dualarm.logs.LogWriter. With ``batch`` > 1 the records are
    packed into a preallocated block of that many rows and the block goes into the pipe in
    one write when it is full, or when :meth:`pump` is called after its first row has waited
    ``delay`` s (:attr:`flush_at`; the server's loop does both), so the writer wakes once a
    block, not once a row; ``batch`` = 1 writes every row at once. When the pipe is full,
    records wait in a local deque, retried by :meth:`pump` from the server loop; rows
    waiting in this process (:attr:`backlog`: the block's and the deque's) are at most
    ``maxlen``, beyond that a row is counted in ``overflow`` and reported on stderr (never
    silent).

    A row is :attr:`dualarm.service.engine.TickOutput.row` (a
    :class:`dualarm.service.logrow.LogRow`), given with the tick's latency (ns, -1 for a
    watchdog tick); the log has the columns of dualarm.logs plus :data:`EXTRA_COLUMNS` and
    records ``system`` (a DualArmSystem, or a dualarm.logs.LogSystem naming its preset)
    and the settings of ``monitor`` (the dualarm.monitor.CollisionMonitor judging the rows).
    ``who`` starts its messages on stderr.
    """

    def __init__(self, path, system, maxlen: int, *, monitor=None,
                 who: str = "dualarm monitor", batch: int = 1, delay: float = 0.02) -> None:
        import dataclasses
        import pickle
        import subprocess

        from dualarm.logs import LogSystem, log_system
        from dualarm.service._logproc import HEAD_LENGTH
        from dualarm.service.logrow import RECORD

        self.path = Path(path)
        self.who = who
        self.maxlen = int(maxlen)
        self._rec = RECORD
        self._size = RECORD.size
        # a block no larger than PIPE_BUF: each write of it is all or nothing
        self._batch = max(1, min(int(batch), _PIPE_BUF // RECORD.size))
        self._block = bytearray(self._batch * RECORD.size)
        self._staged = 0            # rows in the block
        self._delay_ns = int(delay * 1e9)
        #: When the block's rows are due in the pipe (perf_counter ns; None: no row).
        self.flush_at: int | None = None
        self._pending: deque = deque()
        self.queued = 0
        self.overflow = 0
        self.written = 0
        self.failed = 0
        self.error = ""
        self._broken = False
        from dualarm.logs import log_format

        if log_format(self.path) != "csv":   # the live log is written row by row: CSV
            raise ValueError(f"the `log` file {self.path} is named as Parquet; the live log "
                             "is CSV (name it .csv; `dualarm replay LOG --format parquet` "
                             "converts it afterwards)")
        if os.path.lexists(self.path):
            raise ValueError(f"the `log` file {self.path} exists; a log is never "
                             "overwritten: choose a new path or move the old file")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot write the `log` file {self.path}: "
                             f"{exc.strerror or exc}") from None
        self._proc = subprocess.Popen([sys.executable, "-m", "dualarm.service._logproc"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        rec = system if isinstance(system, LogSystem) else log_system(system)
        if monitor is not None:   # the settings of the monitor whose rows these are
            from dualarm.monitor import settings_record

            rec = dataclasses.replace(rec, monitor=settings_record(monitor.policy,
                                                                   monitor.fault_hold))
        head = pickle.dumps((rec, str(self.path), EXTRA_COLUMNS))
        try:
            self._proc.stdin.write(HEAD_LENGTH.pack(len(head)) + head)
            self._proc.stdin.flush()
            ready = self._proc.stdout.readline()  # the writer created the file, or not
        except OSError:
            ready = b""
        if not ready.startswith(b"ready"):
            self._proc.stdin.close()
            self._proc.wait(timeout=60)
            self._proc.stdout.close()
            why = ready.decode(errors="replace").strip() or "the log writer did not start"
            raise ValueError(f"cannot write the `log` file {self.path}: {why}")
        self._fd = self._proc.stdin.fileno()
        try:
            import fcntl

            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):  # pragma: no cover - not Linux
            pass
        os.set_blocking(self._fd, False)

    def counts(self) -> dict:
        """``path, queued, written, overflow, failed, not_logged, error`` (JSON-ready);
        final after :meth:`close`."""
        return {"path": str(self.path), "queued": self.queued, "written": self.written,
                "overflow": self.overflow, "failed": self.failed,
                "not_logged": self.overflow + self.failed, "error": self.error}

    @property
    def backlog(self) -> int:
        """Rows waiting in this process (in the block, or because the pipe was full)."""
        return self._staged + len(self._pending)

    @property
    def pipe_full(self) -> bool:
        """Rows wait because the pipe was full (:meth:`pump` retries)."""
        return bool(self._pending)

    def _lost(self, n: int, why: str) -> None:
        self.overflow += n
        k = self.overflow
        if k & (k - 1) == 0 or n > 1:  # 1, 2, 4, 8, ...: loud but not a flood
            print(f"{self.who}: LOG ROWS LOST: {k} row(s) NOT logged so far ({why}); "
                  f"log {self.path}", file=sys.stderr, flush=True)

    def put(self, row: LogRow, latency_ns: int = -1) -> bool:
        """Queue one row with its tick's latency (ns, -1: none); never blocks. False
        (counted, reported) if it cannot be kept."""
        self.queued += 1
        if self._broken:
            self._lost(1, "the log writer process is gone")
            return False
        if self._staged + len(self._pending) >= self.maxlen:
            self._lost(1, f"queue of {self.maxlen} rows full: the disk cannot keep up")
            return False
        if self._batch > 1:
            pack_row_into(self._block, self._staged * self._size, row, latency_ns)
            if not self._staged:
                self.flush_at = time.perf_counter_ns() + self._delay_ns
            self._staged += 1
            if self._staged == self._batch:
                self._write_block()
            return True
        rec = pack_row(row, latency_ns)
        if self._pending:
            self._pending.append(rec)
            self.pump()
            return True
        try:
            os.write(self._fd, rec)
        except BlockingIOError:
            self._pending.append(rec)
        except OSError:
            self._broken = True
            self._lost(1, "the log writer process is gone")
            return False
        return True

    def _block_to_pending(self) -> None:
        size = self._size
        blk = self._block
        self._pending.extend(bytes(blk[i:i + size]) for i in range(0, self._staged * size, size))
        self._staged = 0
        self.flush_at = None

    def _write_block(self) -> None:
        """The block into the pipe in one write (all or nothing), else behind the waiting
        rows."""
        if self._pending:
            self._block_to_pending()
            return
        n = self._staged
        try:
            os.write(self._fd, memoryview(self._block)[:n * self._size])
        except BlockingIOError:
            self._block_to_pending()
            return
        except OSError:
            self._broken = True
            self._staged = 0
            self.flush_at = None
            self._lost(n, "the log writer process is gone")
            return
        self._staged = 0
        self.flush_at = None

    def pump(self) -> None:
        """Move waiting rows (the block's too) into the pipe as far as it takes them (never
        blocks)."""
        if self._staged and not self._broken:
            self._write_block()
        p = self._pending
        while p and not self._broken:
            batch = b"".join(p[i] for i in range(min(len(p), _PIPE_BUF // self._size)))
            try:
                os.write(self._fd, batch)
            except BlockingIOError:
                return
            except OSError:
                self._broken = True
                self._lost(len(p), "the log writer process is gone")
                p.clear()
                return
            for _ in range(len(batch) // self._size):
                p.popleft()

    def close(self) -> None:
        """Send every waiting row, close the pipe, wait for the writer (flush + fsync)."""
        import json

        if self._staged:
            self._block_to_pending()
        os.set_blocking(self._fd, True)
        try:
            while self._pending and not self._broken:
                os.write(self._fd, self._pending.popleft())
        except OSError:
            self._broken = True
            self._lost(len(self._pending) + 1, "the log writer process is gone")
            self._pending.clear()
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        out = self._proc.stdout.read()  # the writer's report, at its EOF
        self._proc.stdout.close()
        self._proc.wait(timeout=120)
        try:
            info = json.loads(out.decode().strip().splitlines()[-1])
            self.written = int(info["written"])
            self.failed = int(info["failed"])
            self.error = str(info["error"])
        except (ValueError, KeyError, IndexError):
            self.error = self.error or f"log writer exited with code {self._proc.returncode}"
            self.failed = self.queued - self.overflow
        if self.failed or self.error:
            print(f"{self.who}: LOG WRITER REPORTED: {self.failed} row(s) failed "
                  f"({self.error})", file=sys.stderr, flush=True)


class MonitorServer:
    """The real-time monitor service on one UDP socket (a shell around :class:`Engine`).

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
        Policy of the CollisionMonitor (a name in dualarm.monitor.POLICIES).
    listen : (host, port)
        Address to bind; port 0 picks a free one (see :attr:`address`). Default
        ("127.0.0.1", DEFAULT_PORT).
    keys : dualarm.service.protocol.ArmKeys or None
        Both arms' keys: protocol 2, every datagram authenticated (the default protocol).
    protocol : 1, 2 or None
        None: 2 (needs ``keys``). 1 (unauthenticated) only when asked for, only on a
        loopback address and without keys.
    allow_remote : bool
        Binding to a non-loopback address raises ValueError unless this is True, and
        even then without ``keys``.
    timeout : float, s
        Watchdog timeout (default 0.005 s): data older than this is stale.
    idle : float, s
        Watchdog ticks stop when neither arm was heard for this long (default 1 s).
    fault_hold : float, s
        After a fault clears, keep the fault state and the stiff command this long (default
        0; ``dualarm monitor`` uses :data:`dualarm.monitor.DEFAULT_FAULT_HOLD`).
    log : path or None
        CSV log of every tick (dualarm.logs schema + EXTRA_COLUMNS). Must not exist: an
        existing file is never overwritten (ValueError).
    log_queue : int
        Capacity of the log queue in rows (default 120000, one minute at 2 kHz).
    status_interval : float, s, or None
        A status line on ``status_stream`` about this often (None: never).
    status_stream : file
        Where status lines go (default sys.stderr).
    kernel_timestamps : bool
        Arrival time from the kernel's receive timestamp (default True where available).
    publisher : dualarm.service.status_stream.StatusPublisher or None
        Offered every tick (after the answers are sent); it decimates to its own rate and
        sends on its own socket (docs/guides/view.md). The caller owns and closes it.
    epoch_file : path or None
        Protocol 2: the file that keeps the server's last epoch and the arms' high-water
        marks across restarts (:class:`dualarm.service.epochs.EpochFile`; the CLI's
        default is the key file's path + ``.epochs``). The server's epoch is then
        ``max(Unix time, last + 1)``, never reused or lowered, and a datagram recorded in
        an earlier run stays dropped. None: the epoch is the Unix time (above the last one
        of this process) and nothing is remembered across restarts.

    Notes
    -----
    Datagrams that fail authentication are reported on ``status_stream`` (at most one
    line a second per sender, naming its address and the arm it claims), with or without
    status lines.

    Use :meth:`serve` (blocking; :meth:`stop` from another thread or a signal ends it),
    then :meth:`summary`. The socket is opened in the constructor; :meth:`close` (or the
    end of a ``with`` block) releases it and flushes the log.
    """

    def __init__(self, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
                 listen: tuple[str, int] = ("127.0.0.1", DEFAULT_PORT),
                 keys: P.ArmKeys | None = None, protocol: int | None = None,
                 allow_remote: bool = False, timeout: float = DEFAULT_TIMEOUT,
                 idle: float = 1.0, fault_hold: float = 0.0,
                 log: str | os.PathLike | None = None, log_queue: int = 120_000,
                 status_interval: float | None = 1.0, status_stream=None,
                 kernel_timestamps: bool = True, publisher=None,
                 epoch_file: str | os.PathLike | None = None) -> None:
        if not isinstance(system, DualArmSystem):
            raise ValueError(f"Expected `system` to be a DualArmSystem, got "
                             f"{type(system).__name__}")
        for v, nm in ((timeout, "timeout"), (idle, "idle")):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"Expected `{nm}` to be a finite number > 0 (s), got {v!r}")
        if not isinstance(log_queue, int) or log_queue < 1:
            raise ValueError(f"Expected `log_queue` to be an integer >= 1, got {log_queue!r}")
        try:
            host, port = listen[0], int(listen[1])
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"Expected `listen` to be (host, port), got {listen!r}") from None
        if not 0 <= port < 65536:
            raise ValueError(f"Expected the `listen` port in 0..65535, got {port}")
        if protocol not in (None, 1, 2):
            raise ValueError(f"Expected `protocol` to be 1 or 2, got {protocol!r}")
        if keys is not None and not isinstance(keys, P.ArmKeys):
            raise ValueError(f"Expected `keys` to be ArmKeys, got {type(keys).__name__}")
        if keys is not None and (keys.left is None or keys.right is None):
            raise ValueError("the server needs the keys of both arms")
        if protocol is None:
            protocol = 2
        if protocol == 2 and keys is None:
            raise ValueError("protocol 2 needs the arms' keys (key file: `dualarm keygen "
                             "--out FILE`, then --key-file FILE); the unauthenticated "
                             "protocol 1 only on loopback with protocol=1 (--protocol 1)")
        if protocol == 1 and keys is not None:
            raise ValueError("protocol 1 is unauthenticated: do not pass keys with it")
        if not is_loopback(host):
            if not allow_remote:
                raise ValueError(f"`listen` host {host!r} is not a loopback address; binding "
                                 "elsewhere exposes the robots' safety link: pass "
                                 "`allow_remote` to do it anyway")
            if keys is None:
                raise ValueError("`allow_remote` needs `keys`: an unauthenticated remote link "
                                 "lets any host pose as an arm")
        self.system = system
        self.protocol = protocol
        self.status_interval = status_interval
        self.status_stream = status_stream
        self._t0 = time.perf_counter_ns()
        self.epoch_file = None
        marks = None
        if protocol == 2 and epoch_file is not None:
            self.epoch_file = P.EpochFile(epoch_file)   # ValueError: one line
            epoch = self.epoch_file.next_server_epoch()
            marks = dict(self.epoch_file.marks)
        else:
            epoch = P.new_epoch("server") if protocol == 2 else (secrets.randbits(32) or 1)
        self.engine = Engine(system, policy, timeout=timeout, idle=idle, epoch=epoch,
                             keys=keys, t0_ns=self._t0, fault_hold=fault_hold,
                             marks=marks)
        self.monitor = self.engine.monitor
        self.receiver = self.engine.receiver
        self.timeout = self.engine.timeout
        self.idle = self.engine.idle
        self.epoch = epoch
        self.publisher = publisher
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.kernel_timestamps = False
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _RCVBUF)
            # stamps from the first datagram on: one that arrives before serve() (while the
            # log writer starts) is judged on its arrival time, not on the time it is read
            if kernel_timestamps and sys.platform.startswith("linux"):
                try:
                    self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self.kernel_timestamps = True
                except OSError:  # pragma: no cover - old kernel
                    pass
            #: perf_counter ns just before the bind: every datagram arrived after it
            self._bound_ns = time.perf_counter_ns()
            self._sock.bind((host, port))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        try:
            self._sink = (LogSink(log, system, log_queue, batch=_LOG_BATCH,
                                  monitor=self.monitor)
                          if log is not None else None)
        except BaseException:
            self._sock.close()
            raise
        self._stop = threading.Event()
        self.send_errors = 0
        #: ticks not published on the status stream: judged too long after their joint
        #: state arrived (STATUS_MAX_AGE_NS)
        self.status_withheld = 0
        self.recv_errors = 0
        self.stamp_fallbacks = 0
        self.started_ns = 0
        self.stopped_ns = 0
        self.last: bytes | None = None
        self._window_t = self._t0
        self._closed = False
        self._following = False
        #: From a joint state's read to its answers sent, and (with kernel timestamps) from
        #: its kernel arrival to its read: the two parts of the latency.
        self.processing = LatencyHistogram()
        self.socket_wait = LatencyHistogram()
        #: The engine's part of the processing: the read -> the tick's answers built.
        self.engine_time = LatencyHistogram()
        self._clock = {"read": 0, "wait": -1}

    # -- engine counters, as attributes (read-only views) ------------------------------------
    @property
    def ticks(self) -> int:
        """Ticks made so far."""
        return self.engine.ticks

    @property
    def ticks_by_trigger(self) -> dict[str, int]:
        """Ticks by trigger ("left", "right", "watchdog")."""
        return self.engine.ticks_by_trigger

    @property
    def faults(self) -> dict[str, int]:
        """Fault ticks by reason."""
        return self.engine.faults

    @property
    def state(self) -> str:
        """State of the last tick ("" before the first)."""
        return self.engine.state

    # -- control -------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`serve` to return (thread- and signal-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Close the socket and flush/close the log (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._sock.close()
        if self._sink is not None:
            self._sink.close()
        if self.epoch_file is not None:
            self.epoch_file.close()   # the final marks, fsynced

    def __enter__(self) -> MonitorServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the loop ------------------------------------------------------------------------
    def _send(self, out, lat: int) -> None:
        ready = time.perf_counter_ns()
        sock = self._sock
        for addr, data in out.answers:
            if addr is None:
                continue
            try:
                sock.sendto(data, addr)
            except OSError:
                self.send_errors += 1
            self.last = data
        if lat >= 0:
            sent = time.perf_counter_ns()
            clock = self._clock
            self.processing.add(sent - clock["read"])
            self.engine_time.add(ready - clock["read"])
            if clock["wait"] >= 0:
                self.socket_wait.add(clock["wait"])
            lat = sent - lat
            self.engine.record_latency(lat)
        if self._sink is not None:
            self._sink.put(out.row, lat)
        if self.publisher is not None:  # decimated status for viewers (docs/guides/view.md)
            # a tick judged long after its joint state arrived (a stalled monitor working
            # through its backlog) is not published: a viewer would show it as current
            if lat <= STATUS_MAX_AGE_NS:
                self.publisher.offer(time.perf_counter_ns(), self, out.result,
                                     out.row.q_left, out.row.q_right)
            else:
                self.status_withheld += 1

    def serve(self, *, duration: float | None = None, install_signals: bool = False) -> dict:
        """Run until :meth:`stop`, SIGINT/SIGTERM (with ``install_signals``) or ``duration``
        (s; None: no limit).

        Returns :meth:`summary`. The log is flushed by :meth:`close`.
        """
        old = {}
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        pc = time.perf_counter_ns
        self.started_ns = pc()
        end_ns = None if duration is None else self.started_ns + int(duration * 1e9)
        sock = self._sock
        bufs = [bytearray(2048)]
        view = memoryview(bufs[0])
        anc = socket.CMSG_SPACE(_TIMESPEC.size) if self.kernel_timestamps else 0
        status_ns = None if self.status_interval is None else int(self.status_interval * 1e9)
        next_status = self.started_ns + (status_ns or 0)
        eng = self.engine
        sink = self._sink
        send = self._send
        unpack_ts = _TIMESPEC.unpack_from
        recvmsg_into = sock.recvmsg_into
        # CLOCK_REALTIME - CLOCK_MONOTONIC, measured again every 0.5 s; `floor`: the time
        # just before the last read that found the socket empty (every datagram read later
        # arrived after it, give or take the kernel's stamp-to-queue time)
        # the first floor: the bind (a datagram queued before serve() arrived after it)
        clock = {"offset": _clock_offset(), "next": self.started_ns + 500_000_000,
                 "floor": self._bound_ns, "read": 0, "wait": -1}
        self._clock = clock   # "read", "wait": the last datagram's read time and socket wait

        def recv():
            try:
                n, ancdata, _fl, addr = recvmsg_into(bufs, anc)
            except (BlockingIOError, InterruptedError):
                clock["floor"] = pc()
                return None
            except OSError:  # e.g. ICMP port unreachable from a gone controller
                self.recv_errors += 1
                return ()
            arrival = read = pc()
            clock["read"] = read
            clock["wait"] = -1
            if ancdata:
                if arrival >= clock["next"]:
                    clock["offset"] = _clock_offset()
                    clock["next"] = arrival + 500_000_000
                sec, nsec = unpack_ts(ancdata[0][2])
                stamp = sec * 1_000_000_000 + nsec
                k = stamp - clock["offset"]
                if not clock["floor"] - _STAMP_SLACK <= k <= arrival:
                    # the wall clock was stepped since the offset was measured: again
                    clock["offset"] = _clock_offset()
                    clock["next"] = arrival + 500_000_000
                    k = stamp - clock["offset"]
                if clock["floor"] - _STAMP_SLACK <= k <= arrival:
                    arrival = k
                    clock["wait"] = read - k
                else:  # pragma: no cover - a clock step within the read
                    self.stamp_fallbacks += 1
            return bytes(view[:n]), arrival, addr

        reports = eng.sender_reports
        if self.epoch_file is not None and not self._following:
            self._following = True
            self.epoch_file.follow(self.receiver.marks, on_error=self._epoch_error)
        try:
            while not self._stop.is_set():
                now = pc()
                if end_ns is not None and now >= end_ns:
                    break
                wait = 0.05
                due = eng.next_timer_ns(now)
                if due is not None:
                    wait = min(wait, max(0.0, (due - now) / 1e9))
                if status_ns is not None:
                    wait = min(wait, max(0.0, (next_status - now) / 1e9))
                if sink is not None and sink.backlog:
                    if sink.pipe_full or now >= sink.flush_at:
                        sink.pump()
                    if sink.pipe_full:
                        wait = min(wait, 0.001)
                    elif sink.backlog:
                        wait = min(wait, max(0.0, (sink.flush_at - now) / 1e9))
                select.select((sock,), (), (), wait)
                # every queued datagram is judged on its arrival time before the watchdog
                # looks at the clock; the watchdog then judges at the instant up to which
                # the socket is read (a flood of bad datagrams cannot starve it for more
                # than _DRAIN reads)
                eng.drain(recv, pc, send, budget=_DRAIN)
                now = pc()
                if any(r.pending for r in reports):
                    self._drop_lines(now)
                if status_ns is not None and now >= next_status:
                    self._status(now)
                    next_status = now + status_ns
        finally:
            self.stopped_ns = pc()
            if any(r.pending for r in reports):   # what the rate limit held back
                self._drop_lines(self.stopped_ns, final=True)
            for sig, h in old.items():
                signal.signal(sig, h)
        return self.summary()

    # -- reporting -----------------------------------------------------------------------
    def _drop_lines(self, now_ns: int, *, final: bool = False) -> None:
        out = self.status_stream or sys.stderr
        eng = self.engine
        for report in eng.sender_reports:
            for line in report.lines(now_ns, final=final):
                print(f"dualarm monitor: {line}", file=out, flush=True)

    def _epoch_error(self, message: str) -> None:
        print(f"dualarm monitor: WARNING: {message}; the arms' marks are not kept",
              file=self.status_stream or sys.stderr, flush=True)

    def _status(self, now_ns: int) -> None:
        eng = self.engine
        dt = (now_ns - self._window_t) / 1e9
        rate = eng.window_ticks / dt if dt > 0 else 0.0
        lat = eng.window_latency.percentiles()
        eng.window_latency.clear()
        eng.window_ticks = 0
        self._window_t = now_ns
        drops = {k: v for k, v in self.receiver.drops.items() if v}
        faults = {k: v for k, v in eng.faults.items() if v}
        log = ""
        if self._sink is not None:
            s = self._sink
            log = f" | log rows {s.queued} backlog {s.backlog}"
            if s.overflow:
                log += f" LOST {s.overflow} ROWS"
        up = (now_ns - self.started_ns) / 1e9
        lat_txt = "latency -" if not lat["count"] else (
            f"latency p50 {lat['p50']:6.1f} p99 {lat['p99']:6.1f} max {lat['max']:6.1f} us")
        line = (f"[monitor {up:7.1f}s] {rate:7.1f} ticks/s | {lat_txt} | state "
                f"{eng.state or '-'} | faults {faults or 0} | drops {drops or 0}{log}")
        print(line, file=self.status_stream or sys.stderr, flush=True)

    def summary(self) -> dict:
        """Counts and latency of the run so far, JSON-ready (latencies in microseconds).

        Keys are documented in docs/reference/protocol.md (*Server log and statistics*); a quantity
        that is not known (a latency without samples) is None, never NaN.
        """
        out = {
            "address": list(self.address),
            "duration_s": ((self.stopped_ns or time.perf_counter_ns()) - self.started_ns) / 1e9
            if self.started_ns else 0.0,
            "kernel_timestamps": self.kernel_timestamps,
            "epoch": self.epoch,
            **self.engine.counts(),
            "answers": self.engine.answers_sent(),
            "send_errors": self.send_errors,
            "status_withheld": self.status_withheld,
            "recv_errors": self.recv_errors,
            "stamp_fallbacks": self.stamp_fallbacks,
        }
        out["processing_us"] = self.processing.percentiles()
        out["socket_wait_us"] = self.socket_wait.percentiles()
        out["engine_us"] = self.engine_time.percentiles()
        for key in ("latency_us", "processing_us", "socket_wait_us", "engine_us"):
            out[key] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in out[key].items()}
        if self._sink is not None:
            out["log"] = self._sink.counts()
        return out
