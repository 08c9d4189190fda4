"""MonitorServer: joint states of both arms in, the monitor's verdict out, every cycle.

One thread runs a deterministic loop over one UDP socket (``select`` + ``recvfrom``):

* every accepted JointState (see :class:`dualarm.service.protocol.JointStateReceiver`)
  makes one *tick*: the monitor judges the latest accepted state of both arms, and a
  StateCommand goes to each arm that has ever been accepted, at the address it last sent
  an accepted datagram from;
* watchdog: an arm never heard gives the fault ``missing_<arm>``; an arm whose last
  accepted datagram arrived more than ``timeout`` ago gives ``stale_<arm>`` (checked in
  that order: missing_left, missing_right, stale_left, stale_right). Both force the
  fail-safe state (``"fault"``, stiff) for both arms, until fresh data of both arms is in;
* when no tick was made for ``timeout`` seconds, the timer makes a watchdog tick, so an
  arm whose partner is silent, or both arms after a common stall, still hear the fault
  state. Watchdog ticks stop when neither arm was heard for ``idle`` seconds;
* every tick is logged (dualarm.logs CSV plus the columns ``EXTRA_COLUMNS``) by a writer
  thread fed through a bounded queue; a full queue is counted and reported on stderr and
  in the status line, never silently; the loop never waits for the disk.

All times are taken with ``time.perf_counter_ns`` (CLOCK_MONOTONIC on Linux); the senders'
timestamps are echoed and logged, never trusted for staleness.
"""

from __future__ import annotations

import array
import ipaddress
import math
import os
import secrets
import select
import signal
import socket
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from dualarm.monitor import FAULTS, STATES, CollisionMonitor, StiffnessPolicy
from dualarm.service import protocol as P
from dualarm.system import DualArmSystem

__all__ = ["DEFAULT_PORT", "DEFAULT_TIMEOUT", "EXTRA_COLUMNS", "MonitorServer", "percentiles"]

DEFAULT_PORT = 47474
#: Watchdog timeout, s: five cycles of a 1 kHz controller.
DEFAULT_TIMEOUT = 0.005
#: Log columns after the dualarm.logs schema.
EXTRA_COLUMNS: tuple[str, ...] = ("tick", "trigger", "seq_left", "seq_right", "epoch_left",
                                  "epoch_right", "t_sent_left", "t_sent_right", "latency_us")
_RCVBUF = 4 << 20


def percentiles(values_ns, qs=(50.0, 99.0)) -> dict[str, float]:
    """p50/p99/max/mean of a sequence of durations in ns, returned in microseconds."""
    a = np.frombuffer(values_ns, dtype=np.int64) if isinstance(values_ns, array.array) \
        else np.asarray(values_ns, dtype=np.int64)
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


class _Arm:
    __slots__ = ("addr", "arrival_ns", "epoch", "heard", "msg", "sent", "seq")

    def __init__(self) -> None:
        self.msg: P.JointState | None = None
        self.arrival_ns = 0
        self.addr = None
        self.seq = 0          # server -> arm sequence
        self.sent = 0
        self.heard = False
        self.epoch = 0


class _LogSink:
    """A bounded, never-blocking queue of log rows in front of a writer process.

    Rows are packed into fixed-size binary records (``_logproc.RECORD``) and written to a
    non-blocking pipe (enlarged to 1 MiB) read by ``python -m dualarm.service._logproc``,
    which formats them with dualarm.logs.LogWriter. When the pipe is full, records wait in
    a local deque of at most ``maxlen`` rows, retried by :meth:`pump` from the server loop;
    beyond that a row is counted in ``overflow`` and reported on stderr (never silent).
    """

    def __init__(self, path, system: DualArmSystem, maxlen: int) -> None:
        import pickle
        import subprocess

        from dualarm.service._logproc import _LEN, RECORD

        self.path = Path(path)
        self.maxlen = int(maxlen)
        self._rec = RECORD
        self._pending: deque = deque()
        self.queued = 0
        self.overflow = 0
        self.written = 0
        self.failed = 0
        self.error = ""
        self._broken = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", encoding="utf-8"):
                pass
        except OSError as exc:
            raise ValueError(f"cannot write the `log` file {self.path}: "
                             f"{exc.strerror or exc}") from None
        self._proc = subprocess.Popen([sys.executable, "-m", "dualarm.service._logproc"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        head = pickle.dumps((system, str(self.path), EXTRA_COLUMNS))
        self._proc.stdin.write(_LEN.pack(len(head)) + head)
        self._proc.stdin.flush()
        self._fd = self._proc.stdin.fileno()
        try:
            import fcntl

            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):  # pragma: no cover - not Linux
            pass
        os.set_blocking(self._fd, False)

    @property
    def backlog(self) -> int:
        """Rows waiting in this process (the pipe was full)."""
        return len(self._pending)

    def _lost(self, n: int, why: str) -> None:
        self.overflow += n
        k = self.overflow
        if k & (k - 1) == 0 or n > 1:  # 1, 2, 4, 8, ...: loud but not a flood
            print(f"dualarm monitor: LOG ROWS LOST: {k} row(s) NOT logged so far ({why}); "
                  f"log {self.path}", file=sys.stderr, flush=True)

    def put(self, row: tuple) -> bool:
        """Queue one row; never blocks. False (counted, reported) if it cannot be kept."""
        (tick, t, ql, qr, d, dc, pair, state, k_l, k_r, fault, sl, sr, el, er, tsl, tsr,
         trig, lat) = row
        bits = (1 if ql is not None else 0) | (2 if qr is not None else 0)
        rec = self._rec.pack(tick, t, *(ql if ql is not None else _NAN7),
                             *(qr if qr is not None else _NAN7), bits, d, dc, pair[0],
                             pair[1], _STATE_CODE[state], _FAULT_CODE[fault],
                             _TRIGGER_CODE[trig], k_l, k_r, sl, sr, el or 0, er or 0, tsl,
                             tsr, lat)
        self.queued += 1
        if self._broken:
            self._lost(1, "the log writer process is gone")
            return False
        if self._pending:
            if len(self._pending) >= self.maxlen:
                self._lost(1, f"queue of {self.maxlen} rows full: the disk cannot keep up")
                return False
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

    def pump(self) -> None:
        """Move waiting rows into the pipe as far as it takes them (never blocks)."""
        p = self._pending
        while p and not self._broken:
            batch = b"".join(p[i] for i in range(min(len(p), 4096 // self._rec.size)))
            try:
                os.write(self._fd, batch)
            except BlockingIOError:
                return
            except OSError:
                self._broken = True
                self._lost(len(p), "the log writer process is gone")
                p.clear()
                return
            for _ in range(len(batch) // self._rec.size):
                p.popleft()

    def close(self) -> None:
        """Send every waiting row, close the pipe, wait for the writer (flush + fsync)."""
        import json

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
            print(f"dualarm monitor: LOG WRITER REPORTED: {self.failed} row(s) failed "
                  f"({self.error})", file=sys.stderr, flush=True)


_NAN7 = (math.nan,) * 7
_STATE_CODE = {s: i for i, s in enumerate(STATES)}
_FAULT_CODE = {f: i for i, f in enumerate(FAULTS)}
_TRIGGER_CODE = {s: i for i, s in enumerate(P.TRIGGERS)}


class MonitorServer:
    """The real-time monitor service on one UDP socket.

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
        Stiffness policy of the CollisionMonitor ("paper", "hysteresis", "smooth").
    listen : (host, port)
        Address to bind; port 0 picks a free one (see :attr:`address`). Default
        ("127.0.0.1", DEFAULT_PORT).
    allow_remote : bool
        Binding to a non-loopback address raises ValueError unless this is True.
    timeout : float, s
        Watchdog timeout (default 0.005 s): data older than this is stale.
    idle : float, s
        Watchdog ticks stop when neither arm was heard for this long (default 1 s).
    log : path or None
        CSV log of every tick (dualarm.logs schema + EXTRA_COLUMNS).
    log_queue : int
        Capacity of the log queue in rows (default 120000, one minute at 2 kHz).
    status_interval : float, s, or None
        A status line on ``status_stream`` about this often (None: never).
    status_stream : file
        Where status lines go (default sys.stderr).
    publisher : dualarm.service.status_stream.StatusPublisher or None
        Offered every tick (after the answers are sent); it decimates to its own rate and
        sends on its own socket (docs/view.md). The caller owns and closes it.

    Use :meth:`serve` (blocking; :meth:`stop` from another thread or a signal ends it),
    then :meth:`summary`. The socket is opened in the constructor; :meth:`close` (or the
    end of a ``with`` block) releases it and flushes the log.
    """

    def __init__(self, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
                 listen: tuple[str, int] = ("127.0.0.1", DEFAULT_PORT),
                 allow_remote: bool = False, timeout: float = DEFAULT_TIMEOUT,
                 idle: float = 1.0, log: str | os.PathLike | None = None,
                 log_queue: int = 120_000, status_interval: float | None = 1.0,
                 status_stream=None, publisher=None) -> None:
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
        if not is_loopback(host) and not allow_remote:
            raise ValueError(f"`listen` host {host!r} is not a loopback address; binding "
                             "elsewhere exposes the robots' safety link: pass "
                             "allow_remote=True (CLI: --allow-remote) to do it anyway")
        self.system = system
        self.monitor = CollisionMonitor(system, policy)
        self.monitor.step(0.0, np.zeros(7), np.zeros(7))  # compile / load kernels now
        self.monitor.reset()
        self.timeout = float(timeout)
        self.idle = float(idle)
        self.status_interval = status_interval
        self.status_stream = status_stream
        self.publisher = publisher
        self.receiver = P.JointStateReceiver.for_system(system)
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _RCVBUF)
            self._sock.bind((host, port))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        self.epoch = secrets.randbits(32) or 1
        try:
            self._sink = _LogSink(log, system, log_queue) if log is not None else None
        except BaseException:
            self._sock.close()
            raise
        self._arms = {"left": _Arm(), "right": _Arm()}
        self._stop = threading.Event()
        self._t0 = time.perf_counter_ns()
        self._t_prev = -1.0
        self._last_tick_ns = 0
        self.ticks = 0
        self.ticks_by_trigger = dict.fromkeys(P.TRIGGERS, 0)
        self.states = dict.fromkeys(STATES, 0)
        self.faults = {f: 0 for f in FAULTS if f}
        self.watchdog_faults = {f: 0 for f in FAULTS if f}
        self.to_fault = 0
        self.from_fault = 0
        self.transitions: list[tuple[float, str, str, str]] = []  # (t, from, to, fault)
        self.send_errors = 0
        self.recv_errors = 0
        self._state = ""
        self._fault = ""
        self.latency_ns = array.array("q")
        self._lat_window: list[int] = []
        self._window_ticks = 0
        self._window_t = self._t0
        self.started_ns = 0
        self.stopped_ns = 0
        self.last: P.StateCommand | None = None
        self._closed = False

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

    def __enter__(self) -> MonitorServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the loop ------------------------------------------------------------------------
    def serve(self, *, duration: float | None = None, install_signals: bool = False) -> dict:
        """Run until :meth:`stop`, SIGINT/SIGTERM (with ``install_signals``) or ``duration``.

        Returns :meth:`summary`. The log is flushed by :meth:`close`.
        """
        old = {}
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda *_: self._stop.set())
        self.started_ns = time.perf_counter_ns()
        end_ns = None if duration is None else self.started_ns + int(duration * 1e9)
        sock = self._sock
        buf = bytearray(2048)
        view = memoryview(buf)
        timeout_ns = int(self.timeout * 1e9)
        idle_ns = int(self.idle * 1e9)
        status_ns = None if self.status_interval is None else int(self.status_interval * 1e9)
        next_status = self.started_ns + (status_ns or 0)
        arms = self._arms
        accept = self.receiver.accept
        sink = self._sink
        try:
            while not self._stop.is_set():
                now = time.perf_counter_ns()
                if end_ns is not None and now >= end_ns:
                    break
                last_heard = max(arms["left"].arrival_ns, arms["right"].arrival_ns)
                active = (arms["left"].heard or arms["right"].heard) and \
                    now - last_heard < idle_ns
                wait = 0.05
                if active:
                    wait = min(wait, max(0.0, (self._last_tick_ns + timeout_ns - now) / 1e9))
                if status_ns is not None:
                    wait = min(wait, max(0.0, (next_status - now) / 1e9))
                if sink is not None and sink.backlog:
                    sink.pump()
                    wait = min(wait, 0.001)
                r, _, _ = select.select((sock,), (), (), wait)
                if r:
                    try:
                        n, addr = sock.recvfrom_into(buf)
                    except (BlockingIOError, InterruptedError):
                        n = -1
                    except OSError:  # e.g. ICMP port unreachable from a gone controller
                        self.recv_errors += 1
                        n = -1
                    if n >= 0:
                        arrival = time.perf_counter_ns()
                        msg = accept(bytes(view[:n]))
                        if type(msg) is P.JointState:
                            a = arms[msg.arm]
                            a.msg = msg
                            a.arrival_ns = arrival
                            a.addr = addr
                            a.heard = True
                            self._tick(msg.arm, arrival)
                # the timers are checked after every datagram too: a flood of bad datagrams
                # must not starve the watchdog
                now = time.perf_counter_ns()
                if active and now - self._last_tick_ns >= timeout_ns:
                    self._tick("watchdog", now)
                if status_ns is not None and now >= next_status:
                    self._status(now)
                    next_status = now + status_ns
        finally:
            self.stopped_ns = time.perf_counter_ns()
            for sig, h in old.items():
                signal.signal(sig, h)
        return self.summary()

    def _tick(self, trigger: str, now_ns: int) -> None:
        arms = self._arms
        L = arms["left"]
        R = arms["right"]
        fault = ""
        if L.msg is None:
            fault = "missing_left"
        elif R.msg is None:
            fault = "missing_right"
        else:
            tn = self.timeout * 1e9
            if now_ns - L.arrival_ns > tn:
                fault = "stale_left"
            elif now_ns - R.arrival_ns > tn:
                fault = "stale_right"
        t = (now_ns - self._t0) / 1e9
        if t <= self._t_prev:
            t = self._t_prev + 1e-9
        self._t_prev = t
        ql = L.msg.q if L.msg is not None else None
        qr = R.msg.q if R.msg is not None else None
        res = self.monitor.step(t, ql, qr, fault=fault)
        self.ticks += 1
        tick = self.ticks
        self._last_tick_ns = now_ns
        seq_l = L.msg.seq if L.msg is not None else 0
        seq_r = R.msg.seq if R.msg is not None else 0
        t_srv = time.monotonic()
        cmd = None
        df = self.system.threshold
        for arm_id, a in ((0, L), (1, R)):
            if a.addr is None:
                continue
            a.seq += 1
            data = P._command_fast(arm_id, a.seq, self.epoch, t_srv, res.distance,
                                   res.clearance, df, res.stiffness_left, res.stiffness_right,
                                   a.msg.t, seq_l, seq_r, tick, res.pair, res.state, res.fault,
                                   trigger)
            try:
                self._sock.sendto(data, a.addr)
                a.sent += 1
            except OSError:
                self.send_errors += 1
            cmd = data
        done = time.perf_counter_ns()
        lat = -1
        if trigger != "watchdog":
            lat = done - now_ns
            self.latency_ns.append(lat)
            self._lat_window.append(lat)
        self._window_ticks += 1
        self.ticks_by_trigger[trigger] += 1
        st = res.state
        self.states[st] += 1
        if res.fault:
            self.faults[res.fault] += 1
            if trigger == "watchdog":
                self.watchdog_faults[res.fault] += 1
        if st != self._state or res.fault != self._fault:
            if st == "fault" and self._state not in ("", "fault"):
                self.to_fault += 1
            elif self._state == "fault" and st != "fault":
                self.from_fault += 1
            if len(self.transitions) < 10_000:
                self.transitions.append((t, self._state, st, res.fault))
            self._state = st
            self._fault = res.fault
        if cmd is not None:
            self.last = cmd
        if self._sink is not None:
            self._sink.put((tick, t, ql, qr, res.distance, res.clearance, res.pair, st,
                            res.stiffness_left, res.stiffness_right, res.fault, seq_l, seq_r,
                            L.msg.epoch if L.msg is not None else "",
                            R.msg.epoch if R.msg is not None else "",
                            L.msg.t if L.msg is not None else math.nan,
                            R.msg.t if R.msg is not None else math.nan, trigger, lat))
        if self.publisher is not None:
            self.publisher.offer(now_ns, self, res, ql, qr)

    # -- reporting -----------------------------------------------------------------------
    @property
    def state(self) -> str:
        """State of the last tick ("" before the first)."""
        return self._state

    def _status(self, now_ns: int) -> None:
        dt = (now_ns - self._window_t) / 1e9
        rate = self._window_ticks / dt if dt > 0 else 0.0
        lat = percentiles(self._lat_window)
        self._lat_window = []
        self._window_ticks = 0
        self._window_t = now_ns
        drops = {k: v for k, v in self.receiver.drops.items() if v}
        faults = {k: v for k, v in self.faults.items() if v}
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
                f"{self._state or '-'} | faults {faults or 0} | drops {drops or 0}{log}")
        print(line, file=self.status_stream or sys.stderr, flush=True)

    def summary(self) -> dict:
        """Counts and latency of the run so far, JSON-ready (latencies in microseconds)."""
        rc = self.receiver
        out = {
            "address": list(self.address),
            "timeout_s": self.timeout,
            "duration_s": ((self.stopped_ns or time.perf_counter_ns()) - self.started_ns) / 1e9
            if self.started_ns else 0.0,
            "received": rc.received,
            "accepted": {k: tr.accepted for k, tr in rc.tracks.items()},
            "dropped": rc.dropped,
            "drops": dict(rc.drops),
            "restarts": {k: tr.restarts for k, tr in rc.tracks.items()},
            "seq_gaps": {k: tr.gaps for k, tr in rc.tracks.items()},
            "ticks": self.ticks,
            "ticks_by_trigger": dict(self.ticks_by_trigger),
            "answers": {k: a.sent for k, a in self._arms.items()},
            "send_errors": self.send_errors,
            "recv_errors": self.recv_errors,
            "states": dict(self.states),
            "faults": {k: v for k, v in self.faults.items() if v},
            "watchdog_faults": {k: v for k, v in self.watchdog_faults.items() if v},
            "to_fault": self.to_fault,
            "from_fault": self.from_fault,
            "transitions": [list(x) for x in self.transitions[:200]],
            "latency_us": percentiles(self.latency_ns),
        }
        if self._sink is not None:
            s = self._sink
            out["log"] = {"path": str(s.path), "queued": s.queued, "written": s.written,
                          "overflow": s.overflow, "failed": s.failed, "error": s.error}
        return out
