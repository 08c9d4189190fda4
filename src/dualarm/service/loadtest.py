"""Load and fault tests of the monitor service on loopback (``dualarm loadtest``).

The server runs as a separate process (``python -m dualarm.cli monitor``), so the load
generator does not share its GIL. One generator process drives both arms from a single
``select`` loop: left at ``k / rate``, right half a period later, each arm moving along a
path that crosses df (so the states "safe" and "detected" both occur). The server measures
the latency from a joint state's arrival to the send of the answers, and its two parts:
the wait in the socket (kernel arrival -> read) and the processing (read -> answers sent);
the generator measures the round trip from its send to the answer that tick produced.

Every loop here is bounded in time and count and ends by itself; only loopback is used.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm.service import protocol as P
from dualarm.service.client import Client

__all__ = ["SCENARIOS", "Scenario", "ServerStall", "command_check", "drive_arms",
           "format_fault_table", "format_load_table", "run_faults", "run_load",
           "separate_cpus", "stale_check", "start_server", "stop_server", "temporary_keys"]

# a path from the zero pose (dc 0.577 m) to a pose with dc 0.099 m, crossing df = 0.2 m
_QL = np.array([1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0])
_QR = np.array([-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28])
_PERIOD = 4.0  # s, one approach and retreat


def _pose(arm: str, t: float) -> list[float]:
    s = 0.5 - 0.5 * math.cos(2 * math.pi * t / _PERIOD)
    return ((_QL if arm == "left" else _QR) * s).tolist()


# -- the server process ---------------------------------------------------------------------
def temporary_keys(workdir: str | os.PathLike) -> tuple[Path, P.ArmKeys]:
    """A fresh key file ``keys`` in ``workdir`` (mode 0600) and its keys."""
    path = Path(workdir) / "keys"
    keys = P.generate_keys()
    P.write_keys(path, keys)
    return path, keys


def start_server(workdir: str | os.PathLike, *, timeout: float = 0.005, log: bool = True,
                 stderr=None, extra: tuple[str, ...] = (), realtime: int | None = None,
                 key_file: str | os.PathLike | None = None
                 ) -> tuple[subprocess.Popen, tuple[str, int], Path]:
    """Start ``dualarm monitor`` on an ephemeral loopback port in a child process.

    With ``key_file`` protocol 2, else ``--protocol 1``. Returns (process, (host, port),
    path of the stats JSON it writes on exit).
    """
    workdir = Path(workdir)
    stats = workdir / "server_stats.json"
    auth = ["--key-file", str(key_file)] if key_file is not None else ["--protocol", "1"]
    cmd = [sys.executable, "-m", "dualarm", "monitor", "--listen", "127.0.0.1:0",
           "--timeout", repr(timeout), "--json-file", str(stats), *auth, *extra]
    if log:
        cmd += ["--log", str(workdir / "server_log.csv")]
    if realtime is not None:
        cmd += ["--realtime", str(int(realtime))]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True)
    deadline = time.monotonic() + 60.0
    line = ""
    while time.monotonic() < deadline:
        r, _, _ = select.select((proc.stdout,), (), (), 1.0)
        if r:
            line = proc.stdout.readline()
            break
        if proc.poll() is not None:
            break
    if "listening on " not in line:
        proc.kill()
        proc.wait()
        proc.stdout.close()
        raise RuntimeError(f"the monitor server did not start (said {line!r})")
    host, port = line.split("listening on ", 1)[1].split()[0].rsplit(":", 1)
    return proc, (host, int(port)), stats


def separate_cpus(server_pid: int) -> dict | None:
    """Give the server's loop a CPU of its own, as a lab's arm controllers run on other
    machines: the server's main thread (its loop) on the first CPU this process may use;
    every other thread of the server, its child processes (the log writer) and this
    process (the load generator) on the others. Returns ``{"server_loop": [cpu],
    "others": [cpus]}``; None when fewer than two CPUs are allowed (nothing changed) or
    when Linux refuses a change (what was set before it stays). :func:`_cpus_for` restores
    the caller's own affinity afterwards."""
    if not hasattr(os, "sched_setaffinity"):  # pragma: no cover - not Linux
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    loop, rest = {cpus[0]}, set(cpus[1:])
    try:
        tasks = [int(t) for t in os.listdir(f"/proc/{server_pid}/task") if int(t) != server_pid]
        for pid in _children(server_pid):
            tasks += [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        for t in tasks:
            os.sched_setaffinity(t, rest)
        os.sched_setaffinity(server_pid, loop)
        os.sched_setaffinity(0, rest)
    except OSError:
        return None
    return {"server_loop": sorted(loop), "others": sorted(rest)}


@contextlib.contextmanager
def _cpus_for(server_pid: int, separate: bool):
    """Context of a run against the server: :func:`separate_cpus` if ``separate``
    (yields its result, None when shared); this process's own affinity is restored on
    exit."""
    mine = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        yield separate_cpus(server_pid) if separate else None
    finally:
        if mine is not None:
            os.sched_setaffinity(0, mine)


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:  # ended meanwhile
                continue
            if int(fields[1]) == pid:
                out.append(int(name))
    return out


def stop_server(proc: subprocess.Popen, stats: Path) -> dict:
    """SIGINT the server (unless it has ended), wait for its clean shutdown, read its stats."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if proc.stdout is not None:
        proc.stdout.read()
        proc.stdout.close()
    with open(stats, encoding="utf-8") as f:
        return json.load(f)


# -- the generator --------------------------------------------------------------------------
@dataclass
class _ArmGen:
    client: Client
    sent: int = 0          # joint-state datagrams sent (including injected copies)
    states: int = 0        # joint states produced by the motion
    answers: int = 0       # commands received
    own_answers: int = 0   # commands of ticks this arm triggered
    rtt_ns: list = field(default_factory=list)
    last: P.StateCommand | None = None
    last_in_run: P.StateCommand | None = None
    cmd_states: dict = field(default_factory=dict)
    t_back: int = 0        # answers whose header t is below the previous answer's
    done: dict = field(default_factory=dict)   # seq -> s after start when its send returned


class Scenario:
    """No fault: the base class of the fault scenarios."""

    name = "clean"
    what = "no fault"

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.injected: dict[str, int] = {}
        self.keys: P.ArmKeys | None = None   # set by the driver (protocol 2)

    def count(self, key: str, n: int = 1) -> None:
        self.injected[key] = self.injected.get(key, 0) + n

    def active(self, t: float) -> bool:
        """The fault window: 1 s to 3 s of a 4 s run."""
        return 1.0 <= t < 3.0

    def before(self, arm: str, gen: _ArmGen, t: float) -> bool:
        """Called before each joint state; False: the arm sends nothing this cycle."""
        return True

    def mutate(self, arm: str, t: float, data: bytes) -> list[bytes]:
        """The datagrams actually sent for one joint state."""
        return [data]

    def extra(self, t: float, garbage: Client) -> None:
        """Anything else on the wire at time t."""


class Loss(Scenario):
    name = "loss"
    what = "10 % of both arms' datagrams lost for 2 s"

    def mutate(self, arm, t, data):
        if self.active(t) and self.rng.random() < 0.10:
            self.count("lost")
            return []
        return [data]


class Duplicates(Scenario):
    name = "duplicates"
    what = "every right datagram sent twice for 2 s"

    def mutate(self, arm, t, data):
        if arm == "right" and self.active(t):
            self.count("duplicated")
            return [data, data]
        return [data]


class Reorder(Scenario):
    name = "reorder"
    what = "left datagrams swapped in pairs for 2 s"

    def __init__(self, rng):
        super().__init__(rng)
        self._held: bytes | None = None

    def mutate(self, arm, t, data):
        if arm != "left":
            return [data]
        if self._held is not None:
            held, self._held = self._held, None
            self.count("swapped")
            return [data, held]
        if self.active(t):
            self._held = data
            return []
        return [data]


class Corrupt(Scenario):
    name = "corrupt"
    what = "one random byte changed in 10 % of both arms' datagrams for 2 s"

    def mutate(self, arm, t, data):
        if self.active(t) and self.rng.random() < 0.10:
            b = bytearray(data)
            k = int(self.rng.integers(len(b)))
            b[k] ^= int(self.rng.integers(1, 256))
            self.count("corrupted")
            return [bytes(b)]
        return [data]


class Stall(Scenario):
    name = "stall"
    what = "right starts 0.5 s late, then stalls 0.3 s at t = 2 s"

    def before(self, arm, gen, t):
        if arm == "right" and (t < 0.5 or 2.0 <= t < 2.3):
            self.count("silent_cycles")
            return False
        return True


class ServerStall(Scenario):
    name = "server_stall"
    what = ("the server process stopped (SIGSTOP) for 0.3 s at t = 2 s while both arms keep "
            "sending, then continued (SIGCONT)")

    def __init__(self, rng, *, at: float = 2.0, length: float = 0.3,
                 server_pid: int | None = None):
        super().__init__(rng)
        self.server_pid = server_pid   # set by run_faults
        self.at = float(at)
        self.length = float(length)
        self._stopped = False
        self._done = False

    def extra(self, t, garbage):
        if self.server_pid is None or self._done:
            return
        if not self._stopped and t >= self.at:
            os.kill(self.server_pid, signal.SIGSTOP)
            self._stopped = True
            self.count("sigstop")
        elif self._stopped and t >= self.at + self.length:
            os.kill(self.server_pid, signal.SIGCONT)
            self._done = True
            self.count("sigcont")

    def release(self) -> None:
        """SIGCONT the server if it is still stopped (the run ended early)."""
        if self.server_pid is not None and self._stopped and not self._done:
            os.kill(self.server_pid, signal.SIGCONT)
            self._done = True


class Restart(Scenario):
    name = "restart"
    what = ("left restarts (new epoch, seq from 1) at t = 2 s; 5 of its old-epoch datagrams "
            "and 1 new-epoch datagram with a lower seq are replayed late")

    def __init__(self, rng):
        super().__init__(rng)
        self._old: list[bytes] = []
        self._done = False
        self._replayed = False
        self._first_new: bytes | None = None

    def before(self, arm, gen, t):
        if arm == "left" and t >= 2.0 and not self._done:
            gen.client.restart()
            self._done = True
            self.count("restarts")
        return True

    def mutate(self, arm, t, data):
        if arm != "left":
            return [data]
        if not self._done and t >= 1.9:
            self._old.append(data)
            self._old = self._old[-5:]
        if self._done and self._first_new is None:
            self._first_new = data
        if self._done and not self._replayed and t >= 2.2:
            self._replayed = True
            self.count("old_epoch_replayed", len(self._old))
            self.count("lower_seq_replayed")
            return [data, *self._old, self._first_new]
        return [data]


class Garbage(Scenario):
    name = "garbage"
    what = ("2000 random datagrams (0-400 random bytes, half starting with a valid header "
            "prefix) from a third socket within 0.2 s at t = 2 s")

    def __init__(self, rng):
        super().__init__(rng)
        self._sent = 0

    def extra(self, t, garbage):
        if 2.0 <= t and self._sent < 2000:
            n = min(20, 2000 - self._sent)
            for _ in range(n):
                size = int(self.rng.integers(0, 401))
                b = bytearray(self.rng.bytes(size))
                if self._sent % 2 and size >= 8:
                    b[:8] = P.MAGIC + bytes([1 if self.keys is None else 2,
                                             P.MSG_JOINT_STATE, 0, 0])
                garbage.send_raw(bytes(b))
                self._sent += 1
            self.count("garbage", n)


class Malformed(Scenario):
    name = "malformed"
    what = ("well-formed datagrams carrying each defect: NaN, inf, out-of-limit angle, arm "
            "id 7, the other protocol version, unknown type, StateCommand to the server, "
            "short, long, flags, and (protocol 2) a tag made with a wrong key, 10 of each, "
            "at t = 2 s")

    def __init__(self, rng):
        super().__init__(rng)
        self._done = False

    def extra(self, t, garbage):
        if self._done or t < 2.0:
            return
        self._done = True
        q = [0.0] * 7

        keys = self.keys

        def js(**kw):
            return P.encode_joint_state(**{"arm": "left", "seq": 1 << 40, "epoch": 1, "t": 0.0,
                                           "q": q, "key": keys, **kw})

        def reseal(b: bytearray) -> bytes:
            import hmac
            import zlib
            if keys is None:
                b[-4:] = (zlib.crc32(bytes(b[:-4])) & 0xFFFFFFFF).to_bytes(4, "little")
            else:
                n = P.TAG_SIZE
                b[-n:] = hmac.digest(keys.left, bytes(b[:-n]), "sha256")[:n]
            return bytes(b)

        def patch(off: int, val: int) -> bytes:
            b = bytearray(js())
            b[off] = val
            return reseal(b)

        cases = {
            "nan": js(q=[math.nan, *q[1:]]),
            "inf": js(qdot=[math.inf, *q[1:]]),
            "limit": js(q=[3.5, *q[1:]]),
            "arm": patch(6, 7),
            "version": patch(4, 2 if keys is None else 1),
            "type": patch(5, 9),
            "command_to_server": P.encode_state_command(
                arm="left", seq=1, epoch=1, t=0.0, distance=0.0, clearance=0.0,
                threshold=0.2, stiffness_left=1.0, stiffness_right=1.0, t_echo=0.0,
                seq_left=0, seq_right=0, tick=1, state="safe", trigger="left", key=keys),
            "short": js()[:100],
            "long": reseal(bytearray(js() + b"\0\0\0\0")),
            "flags": patch(7, 0x80),
        }
        if keys is not None:
            cases["forged"] = js(key=P.generate_keys())
        for name, data in cases.items():
            for _ in range(10):
                garbage.send_raw(data)
            self.count(name, 10)


SCENARIOS: dict[str, type[Scenario]] = {c.name: c for c in (
    Loss, Duplicates, Reorder, Corrupt, Stall, ServerStall, Restart, Garbage, Malformed)}


def drive_arms(addr: tuple[str, int], duration: float, rate: float, scenario: Scenario,
           *, status_interval: float | None = None, stop=None, stopped=None,
           keys: P.ArmKeys | None = None, gap: float = 0.005) -> dict:
    """Both arms at ``rate`` Hz each for ``duration`` s, then collect the last answers.

    ``stop()`` is called once no answer to a joint state has come for 0.25 s after the last
    one (so a server that is behind reads its backlog first; at most 10 s), and answers are
    collected
    until ``stopped()`` is true (at most 30 s) plus 0.1 s, so every answer the server sent,
    its watchdog ticks included, reaches an open socket.
    """
    scenario.keys = keys
    gens = {arm: _ArmGen(Client(arm, addr, key=keys)) for arm in ("left", "right")}
    garbage = Client("left", addr)
    period = 1.0 / rate
    late = 0
    worst_late = 0.0
    last_send: dict[str, float] = {}
    wire_gaps = {"left": 0, "right": 0}   # sends of one arm more than `gap` apart
    socks = [g.client for g in gens.values()]
    by_fd = {g.client.fileno(): g for g in gens.values()}
    try:
        start = time.monotonic()
        k = {"left": 0, "right": 0}
        phase = {"left": 0.0, "right": 0.5 * period}
        n_max = int(duration * rate)
        next_status = start + (status_interval or math.inf)

        running = [True]

        def collect(wait: float) -> None:
            r, _, _ = select.select(socks, (), (), max(0.0, wait))
            for c in r:
                g = by_fd[c.fileno()]
                cmd = g.client.receive(0.0)
                while cmd is not None:
                    now_ns = time.monotonic_ns()
                    g.answers += 1
                    if g.last is not None and cmd.t < g.last.t:
                        g.t_back += 1
                    g.last = cmd
                    if running[0]:
                        g.last_in_run = cmd
                    g.cmd_states[cmd.state] = g.cmd_states.get(cmd.state, 0) + 1
                    if cmd.trigger == g.client.arm:
                        g.own_answers += 1
                        g.rtt_ns.append(now_ns - round(cmd.t_echo * 1e9))
                    cmd = g.client.receive(0.0)

        while k["left"] < n_max or k["right"] < n_max:
            arm = "left" if (k["left"] <= k["right"] and k["left"] < n_max) \
                or k["right"] >= n_max else "right"
            due = start + phase[arm] + k[arm] * period
            while True:
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                collect(wait)
            lag = time.monotonic() - due
            if lag > 0.5 * period:
                late += 1
                worst_late = max(worst_late, lag)
            t = due - start
            g = gens[arm]
            k[arm] += 1
            scenario.extra(t, garbage)
            if not scenario.before(arm, g, t):
                continue
            c = g.client
            g.states += 1
            data = c.next_joint_state(_pose(arm, t))
            for d in scenario.mutate(arm, t, data):
                c.send_raw(d)
                g.sent += 1
            now = time.monotonic()
            g.done[c.seq] = now - start
            if arm in last_send and now - last_send[arm] > gap:
                wire_gaps[arm] += 1
            last_send[arm] = now
            if now >= next_status:
                print(f"[loadtest {now - start:6.1f}s] sent L {gens['left'].sent} R "
                      f"{gens['right'].sent} | answers L {gens['left'].answers} R "
                      f"{gens['right'].answers} | late {late}", file=sys.stderr, flush=True)
                next_status = now + status_interval
        elapsed = time.monotonic() - start
        running[0] = False
        # the server may still be reading a backlog (a loaded machine): collect until no
        # answer has come for 0.25 s (at least 0.1 s, at most 10 s), then stop it
        first = time.monotonic()
        quiet_since = first
        seen = sum(g.own_answers for g in gens.values())
        while True:
            now = time.monotonic()
            if now - first >= 10.0 or (now - first >= 0.1 and now - quiet_since >= 0.25):
                break
            collect(0.01)
            got = sum(g.own_answers for g in gens.values())
            if got != seen:
                seen, quiet_since = got, time.monotonic()
        if stop is not None:
            stop()
            end = time.monotonic() + 30.0
            while time.monotonic() < end and not (stopped is not None and stopped()):
                collect(0.01)
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            collect(end - time.monotonic())
    finally:
        for g in gens.values():
            g.client.close()
        garbage.close()
    out = {"elapsed_s": elapsed, "late_sends": late, "worst_late_ms": worst_late * 1e3,
           "wire_gaps": wire_gaps,
           "injected": dict(scenario.injected), "garbage_sent": garbage.sent}
    for arm, g in gens.items():
        rtt = np.asarray(g.rtt_ns, dtype=np.int64)
        out[arm] = {
            "states": g.states, "sent": g.sent, "answers": g.answers,
            "own_answers": g.own_answers, "client_drops": dict(g.client.drops),
            "answers_t_back": g.t_back,
            "send_done": g.done,
            "cmd_states": g.cmd_states,
            "last_state": None if g.last is None else g.last.state,
            "last_fault": None if g.last is None else g.last.fault,
            "state_at_end": None if g.last_in_run is None else
            (g.last_in_run.state + (f" ({g.last_in_run.fault})" if g.last_in_run.fault else "")),
            "rtt_us": {"p50": float(np.percentile(rtt, 50)) / 1e3 if rtt.size else math.nan,
                       "p99": float(np.percentile(rtt, 99)) / 1e3 if rtt.size else math.nan,
                       "max": float(rtt.max()) / 1e3 if rtt.size else math.nan}}
    return out


def stale_check(path: str | os.PathLike, timeout: float, *,
                send_done: dict[str, dict[int, float]] | None = None) -> dict:
    """Which stale fault episodes of a server log were real, from the senders' records.

    An episode of ``stale_<arm>`` starts at a row whose fault is that and the previous
    row's is not. It is **false** when that arm's next joint state reached the wire at most
    ``timeout`` after the one the row used: the arm was on time and the server judged late.
    The row's joint state left no earlier than its ``t`` (the generator stamps the time a
    state was due, its monotonic clock, same machine); the next one left no later than its
    ``send_done`` entry (``{arm: {seq: s after the generator's start}}``, the time its send
    returned, :func:`drive_arms` gives it). An episode whose next state was stamped within
    the timeout but sent later than that is **sender_late**: the generator, not the
    server, was behind (a loaded host). Without ``send_done`` the next state's own ``t``
    stands in for its send, and a late generator reads as a false episode. It is
    **at_end** when no later joint state of that arm exists (the generator had stopped).
    """
    from dualarm.logs import read_log

    log = read_log(path)
    fault = np.asarray(log.fault).astype(str)
    out = {"episodes": 0, "false": 0, "sender_late": 0, "at_end": 0}
    for arm in ("left", "right"):
        seq = np.array([int(x) if str(x) else 0 for x in log.extra[f"seq_{arm}"]])
        ts = np.array([float(x) if str(x) else math.nan for x in log.extra[f"t_sent_{arm}"]])
        done = None if send_done is None else send_done[arm]
        code = f"stale_{arm}"
        hit = fault == code
        starts = np.flatnonzero(hit & ~np.concatenate([[False], hit[:-1]]))
        # index of the first row with a higher seq of this arm, for every row
        change = np.flatnonzero(np.diff(seq) > 0) + 1
        for i in starts.tolist():
            out["episodes"] += 1
            k = np.searchsorted(change, i + 1)
            if k >= change.size:
                out["at_end"] += 1
                continue
            j = int(change[k])
            if ts[j] - ts[i] > timeout:
                continue
            left_by = ts[j] if done is None else done.get(int(seq[j]), math.inf)
            if left_by - ts[i] <= timeout:
                out["false"] += 1
            else:
                out["sender_late"] += 1
    return out


def command_check(path: str | os.PathLike) -> dict:
    """How calm the commanded stiffness of a server log was.

    ``flips``: ticks whose stiffness differs from the previous tick's (the policy
    ``paper`` commands k_safe or k_stiff only); ``flips_per_s`` over the log's span;
    ``stiff_episodes``: runs of ticks at the stiff value that end at a compliant tick (a
    run at the log's end is not counted); ``shortest_stiff_s``: the shortest of them, from
    its first stiff tick to the first compliant one (the log's ``t``), None without any;
    ``fault_ticks``: ticks that are faults themselves, ``held_ticks``: ticks of the fault
    hold (``held`` column), ``stale_ticks``: ticks with a ``stale_*`` fault (not held),
    ``t_back``: rows whose ``t`` is not above the previous row's.
    """
    from dualarm.logs import read_log

    log = read_log(path)
    n = len(log)
    t = np.asarray(log.t, dtype=np.float64)
    k = np.asarray(log.stiffness_left, dtype=np.float64)
    fault = np.asarray(log.fault).astype(str)
    held = (np.asarray(log.extra["held"]).astype(str) == "1") if "held" in log.extra \
        else np.zeros(n, dtype=bool)
    out = {"rows": n, "flips": 0, "flips_per_s": 0.0, "stiff_episodes": 0,
           "shortest_stiff_s": None, "fault_ticks": int(np.count_nonzero((fault != "") & ~held)),
           "held_ticks": int(np.count_nonzero(held)),
           "stale_ticks": int(np.count_nonzero(np.char.startswith(fault, "stale_") & ~held)),
           "t_back": int(np.count_nonzero(np.diff(t) <= 0)) if n > 1 else 0}
    if n < 2:
        return out
    change = np.flatnonzero(k[1:] != k[:-1]) + 1
    out["flips"] = int(change.size)
    span = float(t[-1] - t[0])
    out["flips_per_s"] = out["flips"] / span if span > 0 else 0.0
    stiff = k >= k.max()
    starts = [int(i) for i in change if stiff[i]]
    ends = [int(i) for i in change if not stiff[i]]
    lengths = []
    for s0 in starts:
        j = np.searchsorted(ends, s0)
        if j < len(ends):
            lengths.append(float(t[ends[j]] - t[s0]))
    if stiff[0] and ends:  # stiff from the first row (the start-up fault)
        lengths.append(float(t[ends[0]] - t[0]))
    out["stiff_episodes"] = len(lengths)
    out["shortest_stiff_s"] = min(lengths) if lengths else None
    return out


def _log_rows(path: Path) -> int:
    """Data rows of a CSV log: its lines but the comment lines (the system) and the
    header."""
    with open(path, "rb") as f:
        return sum(1 for line in f if not line.startswith(b"#")) - 1


def _generator_priority(realtime: int | None):
    """Context: the generator under SCHED_FIFO (like a robot controller), restored after."""

    @contextlib.contextmanager
    def cm():
        if realtime is None:
            yield "normal priority"
            return
        from dualarm.service.realtime import set_realtime

        old = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            yield set_realtime(realtime, "dualarm loadtest")
        finally:
            os.sched_setscheduler(0, old[0], old[1])
    return cm()


def run_load(*, duration: float = 60.0, rate: float = 1000.0, timeout: float = 0.005,
             workdir: str | os.PathLike | None = None, status: bool = True,
             realtime: int | None = None, protocol: int = 2,
             server_args: tuple[str, ...] = (), separate: bool = True) -> dict:
    """The load test: two arms at ``rate`` Hz each for ``duration`` s against a server process.

    Protocol 2 (default) with a temporary key file generated for the run. With
    ``separate`` (default) the server's loop gets a CPU of its own (:func:`separate_cpus`;
    ``cpus`` in the result, None when shared). Returns a dict
    with the generator's and the server's counts (see format_load_table);
    ``server_latency_us`` holds the server's latency {p50, p99, max, mean, count}
    (``arrival_to_sent``) and its two parts, ``socket_wait`` (kernel arrival -> read) and
    ``processing`` (read -> answers sent), and of the processing ``engine`` (read ->
    the answers built; the rest is their ``sendto``).
    """
    if not (math.isfinite(duration) and 0 < duration <= 3600):
        raise ValueError(f"Expected `duration` in (0, 3600] s, got {duration!r}")
    if not (math.isfinite(rate) and 0 < rate <= 5000):
        raise ValueError(f"Expected `rate` in (0, 5000] Hz, got {rate!r}")
    with tempfile.TemporaryDirectory(prefix="dualarm-load-") as tmp:
        wd = Path(workdir) if workdir is not None else Path(tmp)
        wd.mkdir(parents=True, exist_ok=True)
        kf, keys = temporary_keys(tmp) if protocol == 2 else (None, None)
        proc, addr, stats = start_server(wd, timeout=timeout, realtime=realtime, key_file=kf,
                                         extra=tuple(server_args))
        try:
            with _cpus_for(proc.pid, separate) as cpus, _generator_priority(realtime) as prio:
                gen = drive_arms(addr, duration, rate, Scenario(np.random.default_rng(0)),
                             status_interval=5.0 if status else None,
                             stop=lambda: proc.send_signal(signal.SIGINT),
                             stopped=lambda: proc.poll() is not None, keys=keys,
                             gap=timeout)
            gen["priority"] = prio
        finally:
            srv = stop_server(proc, stats)
        rows = _log_rows(wd / "server_log.csv")
        check = stale_check(wd / "server_log.csv", timeout,
                            send_done={arm: gen[arm].pop("send_done") for arm in ("left", "right")})
        cmd = command_check(wd / "server_log.csv")
    # the server's latency and its two parts (us; the socket wait only with kernel stamps)
    parts = {"arrival_to_sent": srv.get("latency_us"),
             "socket_wait": srv.get("socket_wait_us"), "processing": srv.get("processing_us"),
             "engine": srv.get("engine_us")}
    return {"stale_check": check, "command": cmd, "duration_s": duration, "rate_hz": rate,
            "timeout_s": timeout, "generator": gen, "server_latency_us": parts,
            "server": srv, "log_rows": rows, "realtime": realtime, "protocol": protocol,
            "server_args": list(server_args), "cpus": cpus}


def run_faults(*, rate: float = 1000.0, timeout: float = 0.005, seed: int = 0,
               only: tuple[str, ...] | None = None, realtime: int | None = None,
               protocol: int = 2, server_args: tuple[str, ...] = (),
               separate: bool = True) -> dict:
    """Each fault scenario against a fresh server process for 4 s (fault window 1-3 s),
    the server's loop on a CPU of its own with ``separate`` (as :func:`run_load`).

    Each result has the generator's and the server's counts and ``command`` (the
    :func:`command_check` of the server's log)."""
    results = {}
    names = only or tuple(SCENARIOS)
    for i, name in enumerate(names):
        if name not in SCENARIOS:
            raise ValueError(f"Expected a scenario in {sorted(SCENARIOS)}, got {name!r}")
        sc = SCENARIOS[name](np.random.default_rng(seed + i))
        with tempfile.TemporaryDirectory(prefix=f"dualarm-fault-{name}-") as tmp:
            kf, keys = temporary_keys(tmp) if protocol == 2 else (None, None)
            with open(Path(tmp) / "server.err", "w") as err:
                proc, addr, stats = start_server(tmp, timeout=timeout, stderr=err,
                                                 realtime=realtime, key_file=kf,
                                                 extra=tuple(server_args))
                if isinstance(sc, ServerStall):
                    sc.server_pid = proc.pid
                try:
                    with _cpus_for(proc.pid, separate) as cpus, _generator_priority(realtime):
                        gen = drive_arms(addr, 4.0, rate, sc,
                                     stop=lambda p=proc: p.send_signal(signal.SIGINT),
                                     stopped=lambda p=proc: p.poll() is not None, keys=keys)
                finally:
                    if isinstance(sc, ServerStall):
                        sc.release()
                    srv = stop_server(proc, stats)
            rows = _log_rows(Path(tmp) / "server_log.csv")
            cmd = command_check(Path(tmp) / "server_log.csv")
        for arm in ("left", "right"):
            gen[arm].pop("send_done")
        results[name] = {"what": sc.what, "generator": gen, "server": srv, "log_rows": rows,
                         "command": cmd, "cpus": cpus}
    return results


# -- reporting ------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{x:.0f}" if x >= 100 else f"{x:.1f}"


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.2f} %" if b else "–"


def _split(s: dict, key: str) -> str:
    """p50 / p99 / max of one part of the server's latency (a summary key), or "–"."""
    v = s.get(key)
    if not v or not v.get("count"):
        return "–"
    return " / ".join(_fmt(math.nan if v[k] is None else v[k]) for k in ("p50", "p99", "max"))


def _cpu_list(cpus: list[int]) -> str:
    return ", ".join(str(c) for c in cpus)


def format_load_table(r: dict) -> str:
    """Markdown table of a run_load result."""
    g, s = r["generator"], r["server"]
    lat = {k: (math.nan if v is None else v) for k, v in s["latency_us"].items()}
    rows = []
    sent = g["left"]["sent"] + g["right"]["sent"]
    ans_sent = s["answers"]["left"] + s["answers"]["right"]
    ans_recv = g["left"]["answers"] + g["right"]["answers"]
    drops = {k: v for k, v in s["drops"].items() if v}
    cpus = r.get("cpus")
    rows += [
        ("CPUs: the server's loop / its other threads, its log writer and the generator",
         f"{_cpu_list(cpus['server_loop'])} / {_cpu_list(cpus['others'])}" if cpus
         else "shared (as the scheduler places them)"),
        ("joint states sent (left / right)", f"{g['left']['sent']} / {g['right']['sent']}"),
        ("received by the server", f"{s['received']}"),
        ("accepted (left / right)", f"{s['accepted']['left']} / {s['accepted']['right']}"),
        ("dropped by reason", str(drops or 0)),
        ("lost on the way (sent - received)", f"{sent - s['received']}"),
        ("sequence gaps seen by the server", str(s["seq_gaps"])),
        ("ticks computed (joint state / watchdog)",
         f"{s['ticks']} ({s['ticks_by_trigger']['left'] + s['ticks_by_trigger']['right']} / "
         f"{s['ticks_by_trigger']['watchdog']})"),
        ("answers sent (left / right)", f"{s['answers']['left']} / {s['answers']['right']}"),
        ("answers received by the arms", f"{ans_recv} (lost {ans_sent - ans_recv})"),
        ("server latency arrival -> answers sent, p50 / p99 / max (us)",
         f"{_fmt(lat['p50'])} / {_fmt(lat['p99'])} / {_fmt(lat['max'])} "
         f"(n = {lat['count']})"),
        ("  its wait in the socket: kernel arrival -> read, p50 / p99 / max (us)",
         _split(s, "socket_wait_us")),
        ("  its processing: read -> answers sent, p50 / p99 / max (us)",
         _split(s, "processing_us")),
        ("    of which the engine: read -> answers built, p50 / p99 / max (us)",
         _split(s, "engine_us")),
        ("client round trip, left p50 / p99 / max (us)",
         " / ".join(_fmt(g["left"]["rtt_us"][k]) for k in ("p50", "p99", "max"))),
        ("client round trip, right p50 / p99 / max (us)",
         " / ".join(_fmt(g["right"]["rtt_us"][k]) for k in ("p50", "p99", "max"))),
        ("states of the ticks", str({k: v for k, v in s["states"].items() if v})),
        ("fault ticks by code (all)", str(s["faults"] or 0)),
        ("  of which watchdog ticks (after the arms stopped, or a common stall)",
         str(s["watchdog_faults"] or 0)),
        ("log rows written / ticks", f"{r['log_rows']} / {s['ticks']} (queue overflow "
                                     f"{s.get('log', {}).get('overflow', 0)})"),
        ("generator late sends (> half a period)",
         f"{g['late_sends']} (worst {g['worst_late_ms']:.2f} ms)"),
        ("generator gaps > timeout between two sends of one arm (left / right)",
         f"{g.get('wire_gaps', {}).get('left', '–')} / "
         f"{g.get('wire_gaps', {}).get('right', '–')}"),
        ("stale fault episodes started (stale_left / stale_right)",
         f"{s.get('fault_episodes', {}).get('stale_left', 0)} / "
         f"{s.get('fault_episodes', {}).get('stale_right', 0)}"),
    ]
    if "stale_check" in r:
        c = r["stale_check"]
        rows.append(("stale episodes: false (the arm's next state was sent within the "
                     "timeout) / the generator sent late / after it stopped / all",
                     f"{c['false']} / {c['sender_late']} / {c['at_end']} / {c['episodes']}"))
    if "command" in r:
        c = r["command"]
        rows += [
            ("fault hold (s)", f"{s.get('fault_hold_s', 0):g}"),
            ("stale ticks (not held) / ticks",
             f"{c['stale_ticks']} / {c['rows']} ({_pct(c['stale_ticks'], c['rows'])})"),
            ("ticks in the fault hold", f"{c['held_ticks']}"),
            ("stiffness changes (per s)", f"{c['flips']} ({c['flips_per_s']:.2f}/s)"),
            ("shortest stiff episode (s; of episodes that ended)",
             "–" if c["shortest_stiff_s"] is None else f"{c['shortest_stiff_s']:.3f}"),
            ("answers with a t below the previous one (left / right)",
             f"{g['left'].get('answers_t_back', '–')} / "
             f"{g['right'].get('answers_t_back', '–')}"),
            ("ticks judged at the previous tick's instant (late arrival stamps)",
             f"{s.get('late_arrivals', '–')}"),
        ]
    granted = str(r.get("generator", {}).get("priority", "")).startswith("SCHED_FIFO")
    prio = ("normal priority" if r.get("realtime") is None else
            f"SCHED_FIFO {r['realtime']}" if granted else
            f"SCHED_FIFO {r['realtime']} requested, not granted (normal priority)")
    head = (f"Load: 2 arms x {r['rate_hz']:g} Hz for {r['duration_s']:g} s on loopback, "
            f"protocol {r.get('protocol', 1)}"
            f"{' (HMAC-SHA256 keys)' if r.get('protocol', 1) == 2 else ''}, "
            f"watchdog timeout {r['timeout_s'] * 1e3:g} ms, {prio}, kernel receive "
            f"timestamps {'on' if r['server'].get('kernel_timestamps') else 'off'}\n\n"
            "| quantity | value |\n|---|---|\n")
    return head + "\n".join(f"| {a} | {b} |" for a, b in rows) + "\n"


def fault_episodes(transitions: list) -> str:
    """Fault episodes by first fault code, e.g. ``"missing_right 1, stale_right 1; all
    recovered but the last (stale_left, after the arms stopped)"``."""
    counts: dict[str, int] = {}
    open_code = None
    for _t, _frm, to, fault in transitions:
        if to == "fault":
            if open_code is None:
                open_code = fault
                counts[fault] = counts.get(fault, 0) + 1
        else:
            open_code = None
    if not counts:
        return "none"
    text = ", ".join(f"{k} {v}" for k, v in counts.items())
    if open_code is not None:
        return text + f"; all recovered but the last ({open_code}, after the arms stopped)"
    return text + "; all recovered"


def _cmd(r: dict, key: str) -> str:
    v = r.get("command", {}).get(key)
    return "–" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def format_fault_table(res: dict) -> str:
    """Markdown table of a run_faults result: one row per scenario."""
    lines = ["| scenario | injected | server drops by reason | seq gaps L/R | restarts L/R | "
             "fault ticks by code | fault episodes | generator late sends | state at end of "
             "load L/R | log rows / ticks | held ticks | stiffness changes | shortest stiff "
             "(s) | answers t back L/R |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res.items():
        s, g = r["server"], r["generator"]
        drops = ", ".join(f"{k} {v}" for k, v in s["drops"].items() if v) or "0"
        faults = ", ".join(f"{k} {v}" for k, v in s["faults"].items()) or "0"
        inj = ", ".join(f"{k} {v}" for k, v in r["generator"]["injected"].items()) or "–"
        lines.append(
            f"| {name} | {inj} | {drops} | {s['seq_gaps']['left']}/{s['seq_gaps']['right']} |"
            f" {s['restarts']['left']}/{s['restarts']['right']} | {faults} | "
            f"{fault_episodes(s['transitions'])} | {g['late_sends']} | "
            f"{g['left']['state_at_end']} / "
            f"{g['right']['state_at_end']} | {r['log_rows']} / {s['ticks']} | "
            f"{s.get('held_ticks', '–')} | {_cmd(r, 'flips')} | "
            f"{_cmd(r, 'shortest_stiff_s')} | {g['left'].get('answers_t_back', '–')}/"
            f"{g['right'].get('answers_t_back', '–')} |")
    desc = "\n".join(f"- **{n}**: {r['what']}" for n, r in res.items())
    return "\n".join(lines) + "\n\n" + desc + "\n"
