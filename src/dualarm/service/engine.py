"""The monitor service's tick engine: watchdog, monitor step and statistics, no sockets.

:class:`Engine` is driven by two calls with an explicit time (ns on the server's monotonic
clock; ``time.perf_counter_ns`` in the server, anything increasing in a test):

* :meth:`Engine.on_datagram` / :meth:`Engine.on_joint_state`: an accepted JointState makes
  one tick;
* :meth:`Engine.on_timer`: a watchdog tick when no tick was made for ``timeout`` and an arm
  was heard within ``idle``; the time given is the instant up to which every datagram has
  been passed in (:meth:`Engine.drain` reads a socket-like source that way).

Both return a :class:`TickOutput` (the monitor's result, the answers to send as
``(address, datagram)`` pairs, the log row) or None. Nothing here reads a clock, touches a
socket or a file, so the watchdog and fault logic is tested deterministically
(tests/service/test_engine.py). :class:`dualarm.service.server.MonitorServer` is the thin
socket shell around it.

Two senders for one arm (docs/reference/protocol.md, *Two senders for one arm*): a joint
state from another sender than the arm's in the arm's epoch is not judged; 3 for the arm
from other senders within :data:`CONFLICT_WINDOW_NS` start a conflict, and no joint state
of the arm is judged while a sender of it sent within that window.

Watchdog rules (docs/reference/protocol.md, *Timing, ticks and the watchdog*): an arm never heard
gives ``missing_<arm>``; an arm whose last *accepted* datagram arrived more than
``timeout`` before the tick's instant gives ``stale_<arm>`` (checked in the order
missing_left, missing_right, stale_left, stale_right). Either forces the fail-safe state,
held for ``fault_hold`` s after it clears (:class:`dualarm.monitor.CollisionMonitor`).

**The tick's instant** (ns on the server's monotonic clock): the arrival time of the
datagram that made it, or the time given to :meth:`Engine.on_timer`; never before the
instant of the previous tick (a datagram whose arrival is earlier, e.g. stamped by the
kernel before the socket was found empty but queued after, is judged at the previous
tick's instant and counted in ``late_arrivals``). The answers' ``t`` is the instant in
seconds; the log's ``t`` is the instant since ``t0_ns`` in whole microseconds.
"""

from __future__ import annotations

import array
import math
import sys
from operator import attrgetter
from typing import NamedTuple

import numpy as np

from dualarm.distance.system import DualArmSystem
from dualarm.monitor import FAULTS, CollisionMonitor, StiffnessPolicy
from dualarm.service import protocol as P
from dualarm.service.logrow import LogRow
from dualarm.service.receiver import sender_text

__all__ = ["Engine", "LatencyHistogram", "TickOutput"]

_ZERO3 = (0.0, 0.0, 0.0)
_isfinite = math.isfinite
_new_tuple = tuple.__new__   # a named tuple from its fields, without the keyword parsing
_JointState = P.JointState
_TickVerdict = P.TickVerdict
#: the fields of the monitor's TickResult that a tick sends and logs, by name
_result_fields = attrgetter("distance", "clearance", "pair", "state", "stiffness_left",
                            "stiffness_right", "fault", "threshold", "force_left",
                            "force_right", "held", "elements")
#: q of an accepted datagram, bytes [_Q0, _Q1): 7 little-endian float64, copied as they are
#: into the arm's float64 buffer on a little-endian host (the bits decode unpacked)
_Q0 = P.JOINT_STATE_Q_OFFSET
_Q1 = _Q0 + 7 * 8
_COPY_Q_BYTES = sys.byteorder == "little"
#: Drops of a joint state out of sequence for its arm (checked for a second sender).
_SEQUENCE_DROPS = frozenset(("old", "duplicate", "old_epoch"))
_ARM_NAMES = ("left", "right")   # by the header's arm byte
#: Two senders for one arm (docs/reference/protocol.md, *Two senders for one arm*): this
#: many joint states for the arm (accepted or out of sequence) from senders other than the
#: arm's within the window are a second controller, not the stray datagrams of a restarted
#: one; the senders of a conflict stay suspects while any of them sent within the window.
CONFLICT_COUNT = 3
CONFLICT_WINDOW_NS = 1_000_000_000
#: A sender replaced by a restart (a new epoch from another sender) may still have joint
#: states on the way, sent before it ended: for this long they are not counted. Restarts
#: from other senders count too: CONFLICT_COUNT of them within the window are a conflict.
STRAY_GRACE_NS = 100_000_000
_MAX_SENDERS = 8   # senders tracked per arm (a flood of addresses cannot grow memory)


class LatencyHistogram:
    """Fixed-memory latency statistics: 1 us bins to 10 ms, 10 us bins to 1 s, exact max/mean.

    Memory does not grow with the number of samples (109001 bins of 8 bytes, allocated
    once). Percentiles are the upper edge of the bin that holds them (1 us resolution
    below 10 ms, 10 us below 1 s); a percentile that falls among the samples of 1 s or
    more is reported as the exact maximum (an upper bound).
    """

    __slots__ = ("_bins", "count", "max_ns", "sum_ns")

    _FINE = 10_000            # 1 us bins: 0 .. 10 ms
    _N = _FINE + 99_000       # then 10 us bins: 10 ms .. 1 s; bin _N: 1 s and more
    _ZERO = bytes(8 * (_N + 1))

    def __init__(self) -> None:
        self._bins = array.array("q", self._ZERO)
        self.count = 0
        self.sum_ns = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        """Count one duration, ns (negative values count as 0)."""
        if ns < 0:
            ns = 0
        k = ns // 1000
        if k >= 10_000:
            k = 9_000 + ns // 10_000
            if k > 109_000:
                k = 109_000
        self._bins[k] += 1
        self.count += 1
        self.sum_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    def clear(self) -> None:
        """Forget every sample (in place: no new allocation)."""
        self._bins[:] = self._zeroed()
        self.count = self.sum_ns = self.max_ns = 0

    @classmethod
    def _zeroed(cls) -> array.array:
        z = getattr(cls, "_zero_arr", None)
        if z is None:
            z = cls._zero_arr = array.array("q", cls._ZERO)
        return z

    def percentiles(self, qs=(50.0, 99.0)) -> dict[str, float]:
        """``{"p50": us, "p99": us, "max": us, "mean": us, "count": n}``; NaN when empty."""
        if not self.count:
            return {**{f"p{q:g}": math.nan for q in qs}, "max": math.nan, "mean": math.nan,
                    "count": 0}
        import numpy as np

        c = np.cumsum(np.frombuffer(self._bins, dtype=np.int64))
        out = {}
        for q in qs:
            rank = max(1, math.ceil(q / 100.0 * self.count))
            k = int(np.searchsorted(c, rank))
            edge = float(k + 1) if k < self._FINE else float((k - 9_000 + 1) * 10)
            if k >= self._N:
                edge = self.max_ns / 1e3
            out[f"p{q:g}"] = min(edge, self.max_ns / 1e3)
        out["max"] = self.max_ns / 1e3
        out["mean"] = self.sum_ns / self.count / 1e3
        out["count"] = self.count
        return out


class TickOutput(NamedTuple):
    """What one tick produced.

    Attributes
    ----------
    result : dualarm.monitor.TickResult
    answers : tuple of (address, bytes)
        One StateCommand per arm ever heard, to the address of its last accepted datagram
        (None when the engine is fed without addresses, as in a test).
    row : dualarm.service.logrow.LogRow
        The log row (see :class:`dualarm.service.server.MonitorServer`), without latency;
        its ``threshold`` and ``force_*`` are the commands sent in the answers (m; (3,) N
        each, O_base), logged as ``threshold`` and ``repulsion_*``.
    trigger : "left", "right" or "watchdog"
    tick : int
    threshold : float, m
        The df sent in the answers and logged (the policy's, else the system's).
    force_left, force_right : tuple of 3 floats, N, O_base
        The repulsion forces sent and logged (zeros when the policy has none).
    """

    result: object
    answers: tuple
    row: LogRow
    trigger: str
    tick: int
    threshold: float
    force_left: tuple
    force_right: tuple


class _Arm:
    __slots__ = ("addr", "arrival_ns", "conflicts", "heard", "msg", "others", "q", "qbuf",
                 "qbytes", "replaced", "sent", "seq", "suspects", "unjudged", "unusable_ns")

    def __init__(self) -> None:
        self.msg: P.JointState | None = None
        self.arrival_ns = 0
        self.unusable_ns = -1  # the last message of this arm that could not be used
        self.addr = None
        self.seq = 0          # server -> arm sequence number of the last answer
        self.sent = 0         # answers built for this arm
        self.heard = False
        #: the angles given to the monitor: ``qbuf`` filled from a decoded datagram, else
        #: the message's own ``q`` (judged by the monitor as it is)
        self.q = None
        raw = bytearray(7 * 8)
        #: float64 (7,) over ``raw``; ``qbytes`` writes its bytes
        self.qbuf = np.frombuffer(raw, dtype=np.float64)
        self.qbytes = memoryview(raw)
        #: senders other than ``addr`` heard for this arm: addr -> [count, last ns]
        self.others: dict = {}
        #: the senders of a conflict: addr -> last ns (none judged while any is recent)
        self.suspects: dict = {}
        #: senders replaced by a restart: addr -> when (their strays are not counted)
        self.replaced: dict = {}
        self.conflicts = 0    # conflicts begun
        self.unjudged = 0     # accepted joint states not judged for a conflict


class Engine:
    """Watchdog, monitor step and statistics of the monitor service, without sockets.

    Parameters
    ----------
    system : DualArmSystem
    policy : str or StiffnessPolicy
    timeout : float, s
        Watchdog timeout: data whose arrival is older than this at a tick is stale.
    idle : float, s
        Watchdog ticks stop when neither arm was heard for this long.
    epoch : int
        The server's epoch (uint32) put in every answer.
    keys : dualarm.service.protocol.ArmKeys or None
        Protocol 2 (authenticated) with these keys; None: protocol 1.
    t0_ns : int
        Time origin of the log's ``t`` column, ns.
    fault_hold : float, s
        The monitor's fault hold (default 0: none; the commands use
        :data:`dualarm.monitor.DEFAULT_FAULT_HOLD`).
    answers : bool
        Build the StateCommand datagrams of each tick (the UDP server); False for a shell
        that publishes the verdict otherwise (the ROS 2 bridge): ``TickOutput.answers`` is
        then empty.
    marks : dict or None
        The arms' high-water marks (epoch, seq) from an earlier run (the epoch file), given
        to the JointStateReceiver: a datagram recorded before a restart stays dropped.
    """

    def __init__(self, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
                 timeout: float, idle: float = 1.0, epoch: int = 1, keys=None,
                 t0_ns: int = 0, fault_hold: float = 0.0, answers: bool = True,
                 marks: dict | None = None) -> None:
        self.system = system
        #: The answers can carry the closest links (flag bit 2): a per-link system.
        self._links = system.model == "per-link"
        self.monitor = CollisionMonitor(system, policy, fault_hold=fault_hold)
        self.fault_hold = self.monitor.fault_hold
        self.monitor.step(0.0, [0.0] * 7, [0.0] * 7)  # compile / load kernels now
        self.monitor.reset()
        self.timeout = float(timeout)
        self.idle = float(idle)
        self._timeout_ns = round(self.timeout * 1e9)
        self._arm_timeout_ns = {"left": self._timeout_ns, "right": self._timeout_ns}
        self._idle_ns = round(self.idle * 1e9)
        self.epoch = int(epoch)
        self.keys = keys
        self.version = 1 if keys is None else 2
        self._key = (None, None) if keys is None else (keys.left, keys.right)
        self._answers = bool(answers)
        self.receiver = P.JointStateReceiver.for_system(system, keys=keys, marks=marks)
        #: Senders whose datagrams failed authentication (lines for the console).
        self.auth_failures = P.AuthFailures()
        #: Senders whose joint states were outside the joint limits (lines for the console).
        self.limit_drops = P.LimitDrops()
        #: Senders whose joint states had a NaN or an infinity (lines for the console).
        self.nonfinite_drops = P.NonfiniteDrops()
        #: Senders whose joint states were out of sequence for an arm accepted from another
        #: sender (lines for the console: two controllers for one arm).
        self.arm_conflicts = P.ArmConflicts()
        #: Senders whose joint states were not judged: their arm has two senders.
        self.sender_conflicts = P.SenderConflicts()
        #: The console reports above, in the order their lines are printed.
        self.sender_reports = (self.auth_failures, self.limit_drops, self.nonfinite_drops,
                               self.arm_conflicts, self.sender_conflicts)
        self._arms = {"left": _Arm(), "right": _Arm()}
        self._L, self._R = self._arms["left"], self._arms["right"]
        self._accept = self.receiver.accept
        self._step_arrays = self.monitor.step_arrays
        self._pack2 = P.pack_state_commands
        self._df = float(system.threshold)
        self._t0 = int(t0_ns)
        self._t_prev_us = -1  # t of the last tick, us
        self._last_tick_ns: int | None = None  # instant of the last tick
        self.late_arrivals = 0
        self.held_ticks = 0
        self.ticks = 0
        self.ticks_by_trigger = dict.fromkeys(P.TRIGGERS, 0)
        self.states = dict.fromkeys(P.WIRE_STATES, 0)
        self.faults = {f: 0 for f in FAULTS if f}
        self.watchdog_faults = {f: 0 for f in FAULTS if f}
        self.to_fault = 0
        self.from_fault = 0
        self.fault_episodes = {f: 0 for f in FAULTS if f}
        self.transitions: list[tuple[float, str, str, str]] = []  # (t, from, to, fault)
        self._state = ""
        self._fault = ""
        self.latency = LatencyHistogram()
        self.window_latency = LatencyHistogram()
        self.window_ticks = 0
        self.last_result = None

    # -- inputs ------------------------------------------------------------------------------
    def on_datagram(self, data: bytes, now_ns: int, addr=None) -> TickOutput | None:
        """Judge one received datagram (arrival time ``now_ns``); a tick if it is accepted."""
        saved = None
        if addr is not None and len(data) > 6 and data[6] < 2:
            a = self._L if data[6] == 0 else self._R
            if a.addr is not None and (a.suspects or addr != a.addr):
                # another sender than the arm's: the arm's sequence state before it, put
                # back if its joint state is not judged (it must not make the arm's own
                # joint states "old")
                saved = self.receiver.save_sequence(_ARM_NAMES[data[6]])
        msg = self._accept(data)
        if msg.__class__ is _JointState:
            # the receiver's JointState: 7 finite floats, copied into the arm's own float64
            # buffer for the monitor (no conversion there)
            arm = msg.arm
            a = self._L if arm == "left" else self._R
            if saved is not None:
                # another sender than the arm's: a second controller (not judged), or a
                # restart (a new epoch: judged, the arm's sender from now on)
                conflict = self._second_sender(a, addr, now_ns)
                if conflict or msg.epoch == a.msg.epoch:
                    return self._unjudged(a, saved, addr, data[6], now_ns, conflict)
                # a restart: the arm's sender from now on; the one it replaces may still
                # have joint states on the way. A controller does not restart on a new
                # socket 3 times a second: that many restarts are a second sender
                rep = a.replaced
                for k in [k for k, t in rep.items() if now_ns - t >= CONFLICT_WINDOW_NS]:
                    del rep[k]
                if len(rep) + 1 >= CONFLICT_COUNT:
                    self._begin_conflict(a, (*rep, addr), now_ns)
                    return self._unjudged(a, saved, addr, data[6], now_ns, True)
                a.others.pop(addr, None)
                if len(rep) < _MAX_SENDERS:
                    rep[a.addr] = now_ns
            a.msg = msg
            a.arrival_ns = now_ns
            a.addr = addr
            a.heard = True
            if _COPY_Q_BYTES:
                a.qbytes[:] = data[_Q0:_Q1]
            else:  # pragma: no cover - a big-endian host
                a.qbuf[:] = msg.q
            a.q = a.qbuf
            return self._tick(arm, now_ns)
        if msg.reason == "tag":
            self.auth_failures.note(addr, data[6], now_ns)
        elif msg.reason == "limit":
            self.limit_drops.note(addr, data[6], now_ns, self.receiver.limit_detail(data))
        elif msg.reason == "nonfinite":
            self.nonfinite_drops.note(addr, data[6], now_ns)
        elif msg.reason in _SEQUENCE_DROPS and data[6] in (0, 1):
            a = self._L if data[6] == 0 else self._R
            self.arm_conflicts.note_conflict(addr, data[6], now_ns, a.addr)
            if addr is not None and a.addr is not None and (a.suspects or addr != a.addr):
                self._second_sender(a, addr, now_ns)
        return None

    def _unjudged(self, a: _Arm, saved: tuple, addr, arm_byte: int, now_ns: int,
                  conflict: bool) -> None:
        """An accepted joint state of arm ``a`` from another sender that is not judged: the
        arm's sequence state put back (``saved``), counted, and named on the console when
        the arm is in conflict. Returns None (no tick)."""
        self.receiver.restore_sequence(_ARM_NAMES[arm_byte], saved)
        a.unjudged += 1
        a.unusable_ns = now_ns
        if conflict:
            self.sender_conflicts.note(addr, arm_byte, now_ns, _others(a.suspects, addr))
        return None

    def _second_sender(self, a: _Arm, addr, now_ns: int) -> bool:
        """A joint state for arm ``a`` (accepted or out of sequence) from ``addr``, another
        sender than the arm's or during a conflict: whether the arm is in conflict (two
        senders: none of its joint states judged)."""
        W = CONFLICT_WINDOW_NS
        sus = a.suspects
        if sus:
            for k in [k for k, t in sus.items() if now_ns - t >= W]:
                del sus[k]
            if sus:
                if addr in sus or len(sus) < _MAX_SENDERS:
                    sus[addr] = now_ns
                return True
        if addr == a.addr:
            return False
        r = a.replaced.get(addr)
        if r is not None and now_ns - r < STRAY_GRACE_NS:
            return False   # the strays of a restarted controller
        # the joint states from senders other than the arm's within the window, from any
        # number of them (a sender that changes its port at every datagram counts too)
        others = a.others
        for k in [k for k, v in others.items() if now_ns - v[1] >= W]:
            del others[k]
        e = others.get(addr)
        if e is None:
            if len(others) >= _MAX_SENDERS:
                del others[min(others, key=lambda k: others[k][1])]
            e = others[addr] = [0, now_ns]
        e[0] += 1
        e[1] = now_ns
        if sum(v[0] for v in others.values()) < CONFLICT_COUNT:
            return False
        self._begin_conflict(a, others, now_ns)
        return True

    @staticmethod
    def _begin_conflict(a: _Arm, senders, now_ns: int) -> None:
        """Arm ``a`` has two senders: ``senders`` and its own are suspects from now on."""
        a.suspects = dict.fromkeys((*senders, a.addr), now_ns)
        while len(a.suspects) > _MAX_SENDERS:
            del a.suspects[next(iter(a.suspects))]
        a.others.clear()
        a.replaced.clear()
        a.conflicts += 1

    def on_joint_state(self, msg: P.JointState, now_ns: int, addr=None) -> TickOutput:
        """One tick for an accepted JointState that arrived at ``now_ns``, from ``addr``."""
        self.hold(msg, now_ns, addr)
        return self._tick(msg.arm, now_ns)

    def hold(self, msg: P.JointState, now_ns: int, addr=None) -> None:
        """Take an accepted JointState that arrived at ``now_ns`` as its arm's latest state
        without a tick: a shell that takes both arms' messages in one wake-up holds the
        first and ticks on the second, so one tick judges both and neither looks late by
        the time the shell took to wake up (the ROS 2 bridge)."""
        a = self._arms[msg.arm]
        a.msg = msg
        a.arrival_ns = now_ns
        a.addr = addr
        a.heard = True
        a.q = msg.q

    def on_timer(self, now_ns: int) -> TickOutput | None:
        """A watchdog tick if one is due at ``now_ns`` (see :meth:`next_timer_ns`).

        ``now_ns`` must be an instant up to which every datagram that arrived has been
        given to :meth:`on_datagram` (else a queued datagram that arrived on time would
        be judged missing): :meth:`drain` calls it so.
        """
        due = self.next_timer_ns(now_ns)
        if due is None or now_ns < due:
            return None
        return self._tick("watchdog", now_ns)

    def drain(self, recv, clock_ns, emit, *, budget: int = 256) -> int:
        """Read what is queued, then look at the watchdog: one pass of a server loop.

        ``recv()`` returns the next queued datagram as ``(data, arrival_ns, addr)``,
        ``None`` when nothing is queued, or ``()`` for a read that failed (counted by the
        caller); ``clock_ns()`` is the clock of the arrival times; ``emit(out, arrival_ns)``
        gets every tick (``arrival_ns`` -1 for a watchdog tick). Up to ``budget`` reads;
        then :meth:`on_timer` at the instant up to which the source is known to be read:
        the clock just before the read that found it empty, or, when the budget ran out
        first (a backlog, a flood), the arrival time of the last datagram read. So a
        backlog of datagrams that arrived on time is judged on their arrival times and
        never makes a watchdog tick look at a moment before them. Returns the reads made.
        """
        horizon = -1
        n = 0
        while n < budget:
            before = clock_ns()
            item = recv()
            if item is None:
                horizon = before  # every datagram that arrived before `before` was read
                break
            n += 1
            if not item:
                continue
            data, arrival, addr = item
            horizon = arrival
            out = self.on_datagram(data, arrival, addr)
            if out is not None:
                emit(out, arrival)
        if horizon >= 0:
            out = self.on_timer(horizon)
            if out is not None:
                emit(out, -1)
        return n

    def next_timer_ns(self, now_ns: int) -> int | None:
        """When the next watchdog tick is due, ns; None while idle (no arm heard lately)."""
        L, R = self._arms["left"], self._arms["right"]
        if not (L.heard or R.heard or L.unusable_ns >= 0 or R.unusable_ns >= 0) \
                or self._last_tick_ns is None:
            return None
        if now_ns - max(L.arrival_ns, R.arrival_ns, L.unusable_ns, R.unusable_ns) \
                >= self._idle_ns:
            return None
        return self._last_tick_ns + min(self._arm_timeout_ns.values())

    def note_unusable(self, arm: str, now_ns: int) -> TickOutput | None:
        """A message of ``arm`` arrived at ``now_ns`` but could not be used (the ROS 2
        bridge: names that do not map, a conflict of writers): the watchdog ticks on for
        it as for data (``missing_<arm>`` while it never gave a usable one, ``stale_<arm>``
        once its last usable one is old), so a shell whose every message is refused
        answers with faults, never with silence. Its usable data is left as it was (never
        made to look fresh). Returns the first tick when none was made yet, else None (the
        watchdog ticks follow from :meth:`on_timer`)."""
        a = self._arms[arm]
        a.unusable_ns = now_ns
        if self._last_tick_ns is None:
            return self._tick("watchdog", now_ns)
        return None

    def set_arm_timeout(self, arm: str, seconds: float) -> None:
        """From now on, ``arm`` ("left" / "right") is stale when its last accepted datagram
        is older than ``seconds`` (> 0) at a tick; the watchdog tick is due after the
        shorter of the two arms' timeouts without a tick. The UDP server keeps ``timeout``
        for both; the ROS 2 bridge sets each from its stream's period
        (:mod:`dualarm.service.adaptive`)."""
        if arm not in self._arm_timeout_ns:
            raise ValueError(f"Expected `arm` 'left' or 'right', got {arm!r}")
        v = float(seconds)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"Expected a timeout > 0 s, got {seconds!r}")
        self._arm_timeout_ns[arm] = round(v * 1e9)

    def arm_timeouts(self) -> dict[str, float]:
        """The watchdog timeout of each arm, s."""
        return {k: v / 1e9 for k, v in self._arm_timeout_ns.items()}

    def record_latency(self, ns: int) -> None:
        """Count the latency of one joint-state tick (arrival -> answers sent), ns."""
        self.latency.add(ns)
        self.window_latency.add(ns)

    # -- the tick ----------------------------------------------------------------------------
    def watchdog_fault(self, now_ns: int) -> str:
        """The watchdog's verdict at ``now_ns``: "" or missing_/stale_ left/right."""
        L, R = self._arms["left"], self._arms["right"]
        if L.msg is None:
            return "missing_left"
        if R.msg is None:
            return "missing_right"
        tn = self._arm_timeout_ns
        if now_ns - L.arrival_ns > tn["left"]:
            return "stale_left"
        if now_ns - R.arrival_ns > tn["right"]:
            return "stale_right"
        return ""

    def _tick(self, trigger: str, now_ns: int) -> TickOutput:
        L, R = self._L, self._R
        last = self._last_tick_ns
        if last is not None and now_ns < last:  # never before the previous tick's instant
            self.late_arrivals += 1
            now_ns = last
        lm, rm = L.msg, R.msg
        # the watchdog's verdict (watchdog_fault, inline)
        if lm is None:
            fault = "missing_left"
        elif rm is None:
            fault = "missing_right"
        else:
            tn = self._arm_timeout_ns
            if now_ns - L.arrival_ns > tn["left"]:
                fault = "stale_left"
            elif now_ns - R.arrival_ns > tn["right"]:
                fault = "stale_right"
            else:
                fault = ""
        # whole microseconds, the log's resolution, strictly increasing: two ticks within
        # 1 us would otherwise log the same t and replay as a time fault
        t_us = (now_ns - self._t0 + 500) // 1000
        if t_us <= self._t_prev_us:
            t_us = self._t_prev_us + 1
        self._t_prev_us = t_us
        t = t_us / 1e6
        # the fast path for the arms' float64 buffers (step itself for a message's own q)
        res = self._step_arrays(t, L.q, R.q, fault)
        self.last_result = res
        self.ticks += 1
        tick = self.ticks
        self._last_tick_ns = now_ns
        (dist, dc, pair, st, k_l, k_r, rfault, df, fl, fr, held, elements) = _result_fields(res)
        df = self._df if df is None else float(df)
        # the forces as sent and logged: finite, +0.0 for a zero (the monitor's zero force
        # is the common case)
        fl = _ZERO3 if fl.__class__ is tuple and fl == _ZERO3 else _force(fl)
        fr = _ZERO3 if fr.__class__ is tuple and fr == _ZERO3 else _force(fr)
        if lm is not None:
            seq_l, ep_l, ts_l = lm.seq, lm.epoch, lm.t
        else:
            seq_l, ep_l, ts_l = 0, "", math.nan
        if rm is not None:
            seq_r, ep_r, ts_r = rm.seq, rm.epoch, rm.t
        else:
            seq_r, ep_r, ts_r = 0, "", math.nan
        answers = ()
        if self._answers:
            verdict = _new_tuple(_TickVerdict, (self.epoch, now_ns / 1e9, dist, dc, df, k_l,
                                                k_r, seq_l, seq_r, tick, pair, st, rfault,
                                                trigger, fl, fr))
            # the closest links, to a controller that asked (flag bit 2) of a per-link
            # system; every other answer is the same bytes as without the flag
            links = self._links
            if L.heard and R.heard:
                L.seq += 1
                L.sent += 1
                R.seq += 1
                R.sent += 1
                a_l, a_r = self._pack2(verdict, L.seq, ts_l, self._key[0],
                                       elements if links and lm.want_elements else None,
                                       R.seq, ts_r, self._key[1],
                                       elements if links and rm.want_elements else None)
                answers = ((L.addr, a_l), (R.addr, a_r))
            elif L.heard:
                L.seq += 1
                L.sent += 1
                answers = ((L.addr, P.pack_state_command(
                    verdict, 0, L.seq, ts_l, self._key[0],
                    elements if links and lm.want_elements else None)),)
            elif R.heard:
                R.seq += 1
                R.sent += 1
                answers = ((R.addr, P.pack_state_command(
                    verdict, 1, R.seq, ts_r, self._key[1],
                    elements if links and rm.want_elements else None)),)
        self.window_ticks += 1
        self.ticks_by_trigger[trigger] += 1
        states = self.states
        states[st] = states.get(st, 0) + 1
        if held:
            self.held_ticks += 1
        elif rfault:
            self.faults[rfault] += 1
            if trigger == "watchdog":
                self.watchdog_faults[rfault] += 1
        if st != self._state or rfault != self._fault:
            if st == "fault" and self._state not in ("", "fault"):
                self.to_fault += 1
            elif self._state == "fault" and st != "fault":
                self.from_fault += 1
            if rfault and not held:
                self.fault_episodes[rfault] += 1
            if len(self.transitions) < 10_000:
                self.transitions.append((t, self._state, st, rfault))
            self._state = st
            self._fault = rfault
        row = _new_tuple(LogRow, (tick, t, lm.q if lm is not None else None,
                                  rm.q if rm is not None else None, dist, dc, pair, st, k_l,
                                  k_r, rfault, seq_l, seq_r, ep_l, ep_r, ts_l, ts_r, trigger,
                                  df, fl, fr, held, elements))
        return _new_tuple(TickOutput, (res, answers, row, trigger, tick, df, fl, fr))

    # -- reporting ---------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """State of the last tick ("" before the first)."""
        return self._state

    def answers_sent(self) -> dict[str, int]:
        """Answers built per arm."""
        return {k: a.sent for k, a in self._arms.items()}

    def counts(self) -> dict:
        """The engine's part of the server summary (JSON-ready; see docs/reference/protocol.md)."""
        rc = self.receiver
        return {
            "protocol": self.version,
            "timeout_s": self.timeout,
            "fault_hold_s": self.fault_hold,
            "received": rc.received,
            "accepted": {k: tr.accepted for k, tr in rc.tracks.items()},
            "dropped": rc.dropped,
            "drops": dict(rc.drops),
            "restarts": {k: tr.restarts for k, tr in rc.tracks.items()},
            "seq_gaps": {k: tr.gaps for k, tr in rc.tracks.items()},
            "ticks": self.ticks,
            "ticks_by_trigger": dict(self.ticks_by_trigger),
            "states": dict(self.states),
            "faults": {k: v for k, v in self.faults.items() if v},
            "watchdog_faults": {k: v for k, v in self.watchdog_faults.items() if v},
            "to_fault": self.to_fault,
            "from_fault": self.from_fault,
            "fault_episodes": {k: v for k, v in self.fault_episodes.items() if v},
            "held_ticks": self.held_ticks,
            "late_arrivals": self.late_arrivals,
            "sender_conflicts": {k: a.conflicts for k, a in self._arms.items()},
            "unjudged": {k: a.unjudged for k, a in self._arms.items()},
            "transitions": [list(x) for x in self.transitions[:200]],
            "latency_us": self.latency.percentiles(),
        }


def _others(suspects: dict, addr) -> str:
    """The senders of a conflict other than ``addr``, for the console line."""
    return ", ".join(sender_text(k) for k in suspects if k != addr)


def _force(v) -> tuple[float, float, float]:
    """A policy's force (3,) N, or zeros when it has none or it is not finite."""
    if v is None:
        return _ZERO3
    try:
        x, y, z = v
        x, y, z = float(x), float(y), float(z)
    except (TypeError, ValueError):
        return _ZERO3
    if not (_isfinite(x) and _isfinite(y) and _isfinite(z)):
        return _ZERO3
    return (x + 0.0, y + 0.0, z + 0.0)   # + 0.0: no -0.0 (a negated zero) in log or answer
