"""Client: one arm controller's end of the link (Python controllers, feeds, load tests)."""

from __future__ import annotations

import math
import secrets
import select
import socket
import time

from dualarm.service import protocol as P

__all__ = ["ECHO_WINDOW", "Client"]

#: s: how long a client remembers the send time of a joint state for the answers that
#: echo it (and the largest link watchdog it takes: an answer to an older joint state is
#: stale for any watchdog).
ECHO_WINDOW = 1.0


class Client:
    """Send one arm's joint states to the monitor server and receive its commands.

    Parameters
    ----------
    arm : "left" or "right"
    server : (host, port)
        The MonitorServer's address.
    epoch : int or None
        Session id (uint32) put in every datagram; None: with a key, the Unix time in s
        (above any earlier epoch of this process for this arm: version-2 epochs must
        increase); without, a random non-zero one. A new Client, or :meth:`restart`,
        starts a new epoch, so the server accepts the sequence numbers again from 1.
    key : bytes, ArmKeys or None
        This arm's key: protocol 2 (authenticated both ways: answers without a valid tag
        are dropped as "tag"). None: protocol 1 (loopback only, unauthenticated).
    timeout : float, s
        Link watchdog (default 0.1 s, at most 1 s): :meth:`link_fault` reports a fault when
        the newest valid answer judged a joint state this client sent more than this long
        ago, or none came for this long since the first joint state.
    want_elements : bool
        Ask for the closest pair in the system's own elements (flag bit 2 of every joint
        state): a per-link system's server then puts its closest links into the answers
        (``StateCommand.elements``). A server without the flag drops these joint
        states (as "flags"): ask only of one that knows it.

    Notes
    -----
    The client numbers its datagrams 1, 2, 3, ... within an epoch. Use as a context
    manager or call :meth:`close`. It keeps the send time of each joint state it sent in
    the last :data:`ECHO_WINDOW` s by its ``t``: an answer's ``t_echo`` must be one of them
    (else it is dropped as "echo": a replayed answer, or one to another session), and the
    age of the joint state it judged is what the link watchdog measures. Give every joint
    state its own ``t`` (the default, ``time.monotonic()``, does).
    """

    def __init__(self, arm: str, server: tuple[str, int], *, epoch: int | None = None,
                 key=None, timeout: float = 0.1, want_elements: bool = False) -> None:
        if arm not in P.ARMS:
            raise ValueError(f"Expected `arm` to be 'left' or 'right', got {arm!r}")
        try:
            host, port = str(server[0]), int(server[1])
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"Expected `server` to be (host, port), got {server!r}") from None
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or \
                not math.isfinite(timeout) or not 0 < timeout <= ECHO_WINDOW:
            raise ValueError(f"Expected `timeout` to be a number in (0, {ECHO_WINDOW:g}] s "
                             f"(seconds: milliseconds given?), got {timeout!r}")
        if isinstance(key, P.ArmKeys):
            self._keys = key.only(arm)
        elif isinstance(key, bytes):
            self._keys = P.ArmKeys(left=key) if arm == "left" else P.ArmKeys(right=key)
        elif key is None:
            self._keys = None
        else:
            raise ValueError(f"Expected `key` to be bytes, ArmKeys or None, got "
                             f"{type(key).__name__}")
        self._key = None if self._keys is None else self._keys.get(arm)
        self.version = 1 if self._key is None else 2
        self.timeout = float(timeout)
        self.want_elements = bool(want_elements)
        self.arm = arm
        self.server = (host, port)
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind((host if host in ("127.0.0.1", "::1", "localhost") else "", 0))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self.epoch = 0
        self.seq = 0
        self.restart(epoch)
        self.sent = 0
        self.received = 0
        self.drops: dict[str, int] = {}
        self.refused = 0
        self._server_epoch: int | None = None
        self._server_seq = 0
        self._first_send: float | None = None
        self.last_answer: float | None = None
        #: send time (time.monotonic()) of the joint state the newest valid answer judged
        self.last_judged: float | None = None
        self._sent_at: dict[float, float] = {}   # t of a joint state -> its send time
        self._last_stamp: float | None = None      # t of the last joint state

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) this client sends from."""
        return self._sock.getsockname()[:2]

    def fileno(self) -> int:
        """The socket's file descriptor (for select)."""
        return self._sock.fileno()

    def restart(self, epoch: int | None = None) -> int:
        """Start a new session: a new epoch (random if None) and sequence numbers from 1.

        Protocol 2: the epoch is ``max(Unix time, last + 1)``, so more than one restart a
        second runs it ahead of the clock, and a new process started soon after (whose
        epoch is the Unix time) is dropped as ``old_epoch`` until the clock catches up:
        restart at most once a second, or give the new process the last epoch + 1."""
        if epoch is None and self._key is not None:
            epoch = P.new_epoch("client-" + self.arm)
        elif epoch is None:
            epoch = secrets.randbits(32)
            while epoch in (0, self.epoch):
                epoch = secrets.randbits(32)
        elif not isinstance(epoch, int) or not 0 <= epoch <= 0xFFFFFFFF:
            raise ValueError(f"Expected `epoch` to be an integer in [0, 2**32), got {epoch!r}")
        self.epoch = epoch
        self.seq = 0
        return epoch

    def send_joint_state(self, q, qdot=None, t: float | None = None) -> int:
        """Send one joint state; returns its sequence number.

        Parameters
        ----------
        q : array_like, shape (7,), rad
        qdot : array_like, shape (7,), rad/s, or None
        t : float, s, or None
            Sender timestamp; None uses ``time.monotonic()``. It must increase from one
            joint state to the next (ValueError otherwise): the answers echo it.
        """
        self.send_raw(self.next_joint_state(q, qdot, t))
        return self.seq

    def next_joint_state(self, q, qdot=None, t: float | None = None) -> bytes:
        """The datagram of the next joint state (the next ``seq``; ``q``, ``qdot``, ``t``
        as :meth:`send_joint_state`), counted as sent now: its ``t`` is remembered for the
        answers that echo it. For a caller that sends it itself with :meth:`send_raw`
        (fault injection: the load test alters some before sending)."""
        now = time.monotonic()
        stamp = now if t is None else float(t)
        last = self._last_stamp
        finite = math.isfinite(stamp)   # a NaN/inf t: sent for the server to drop, no echo
        if finite and last is not None and not stamp > last:
            raise ValueError(f"Expected `t` to increase from one joint state to the next (s, "
                             f"a monotonic clock), got {stamp!r} after {last!r}: the answers "
                             "echo t, and a repeated t would let an old answer pass for a "
                             "new one")
        self.seq += 1
        data = P.encode_joint_state(arm=self.arm, seq=self.seq, epoch=self.epoch, t=stamp,
                                    q=q, qdot=qdot, key=self._key,
                                    want_elements=self.want_elements)
        if self._first_send is None:
            self._first_send = now
        if finite:
            self._last_stamp = stamp
            sent = self._sent_at   # in send order: forget those older than ECHO_WINDOW
            sent[stamp] = now
            while True:
                first = next(iter(sent))
                if now - sent[first] <= ECHO_WINDOW:
                    break
                del sent[first]
        return data

    def link_fault(self, now: float | None = None) -> str:
        """"" while the link is alive, else why not: "no_answer" (no valid answer for more
        than ``timeout`` s since the first joint state or the last answer) or
        "stale_answer" (answers come, but the newest judged a joint state sent more than
        ``timeout`` s ago: the answers are late, or this arm's joint states no longer reach
        the server). A controller must then go to its own fail-safe
        (docs/reference/protocol.md).

        ``now`` is ``time.monotonic()`` by default. Before the first send: "".
        """
        if self._first_send is None:
            return ""
        now = time.monotonic() if now is None else now
        if self.last_answer is None:
            return "no_answer" if now - self._first_send > self.timeout else ""
        if now - self.last_answer > self.timeout:
            return "no_answer"
        return "stale_answer" if now - self.last_judged > self.timeout else ""

    def no_answer_reason(self, now: float | None = None) -> str:
        """Why no valid answer came, in one line (for a link fault): answers that failed
        authentication (a wrong key), a "connection refused" the system reported (where
        it reports one for a datagram socket), answers dropped for another reason, answers
        that judged only old joint states (late, at ``now`` as :meth:`link_fault`), or none
        at all."""
        h, p = self.server
        where = f"[{h}]:{p}" if ":" in h else f"{h}:{p}"
        tag = self.drops.get("tag", 0)
        if tag:
            return (f"no valid answer: {tag} answers failed authentication (wrong key?): "
                    f"the answers from {where} are not tagged with this arm's key")
        if self.refused and not self.received:
            return (f"no answer: nothing listens at {where} (ICMP port unreachable "
                    f"{self.refused} time(s))")
        other = {k: v for k, v in self.drops.items() if v}
        if other:
            return f"no valid answer: {sum(other.values())} answers dropped ({other})"
        if self.received and self.link_fault(now) == "stale_answer":
            return (f"the answers from {where} judge joint states older than the watchdog: "
                    "late answers, or this arm's joint states do not reach the monitor")
        if self.received:
            return f"the server at {where} stopped answering"
        return (f"the server at {where} did not answer: not running, unreachable, it "
                f"does not know this arm's key, or this arm's angles are outside the joint "
                f"limits (e.g. degrees); a monitor drops such joint states as `tag` or "
                f"`limit` and prints a line naming their sender")

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (fault injection, tests)."""
        try:
            self._sock.sendto(data, self.server)
        except BlockingIOError:
            return
        except ConnectionRefusedError:  # ICMP from an earlier send: nobody listens there
            self.refused += 1
            return
        self.sent += 1

    def receive(self, timeout: float = 0.0, *, budget: int = 1024) -> P.StateCommand | None:
        """The next valid StateCommand for this arm, waiting at most ``timeout`` s and
        reading at most ``budget`` datagrams (a flood of invalid ones cannot hold the
        caller past its cycle: after ``budget`` drops it returns None, as on a timeout).

        Each datagram is checked in the order of docs/reference/protocol.md (*What a controller
        checks*): :func:`dualarm.service.wire.decode` (short, magic, version, type, short,
        long; v2: arm, tag; v1: crc, arm; flags, nonfinite), then addressed to this arm
        ("arm"), then the session rules: the first valid answer is accepted whatever its
        server epoch and seq; after it, one with the same server epoch needs a higher seq
        ("old"), and (with a key) one with a lower server epoch is dropped ("old_epoch"); a
        higher epoch (a server restart) is accepted. Last, its ``t_echo`` must be the ``t``
        of a joint state this client sent in the last ECHO_WINDOW s ("echo").
        Dropped datagrams are counted in :attr:`drops` and skipped. The sender's address is
        not checked.
        Returns None on timeout. A control loop that wants this cycle's answer calls
        :meth:`latest` instead.
        """
        return self._next(timeout, max(1, int(budget)))[0]

    def _next(self, timeout: float, reads: int) -> tuple[P.StateCommand | None, int]:
        """(the next valid answer within ``timeout`` s and ``reads`` datagrams, or None;
        the reads left)."""
        deadline = time.monotonic() + max(0.0, float(timeout))
        while True:
            if reads <= 0:
                return None, 0
            try:
                data, _addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                left = deadline - time.monotonic()
                if left <= 0:
                    return None, reads
                select.select((self._sock,), (), (), left)
                continue
            except ConnectionRefusedError:  # ICMP: no server (yet) at that port
                self.refused += 1
                reads -= 1
                continue
            reads -= 1
            msg = P.decode(data, accept=(P.MSG_STATE_COMMAND,), keys=self._keys)
            reason = None
            if isinstance(msg, P.Drop):
                reason = msg.reason
            elif msg.arm != self.arm:
                reason = "arm"
            elif msg.epoch == self._server_epoch and msg.seq <= self._server_seq:
                reason = "old"
            elif (self._key is not None and self._server_epoch is not None
                  and msg.epoch < self._server_epoch):
                reason = "old_epoch"
            elif (sent := self._sent_at.get(msg.t_echo)) is None or \
                    time.monotonic() - sent > ECHO_WINDOW:
                reason = "echo"
            if reason is not None:
                self.drops[reason] = self.drops.get(reason, 0) + 1
                continue
            self._server_epoch = msg.epoch
            self._server_seq = msg.seq
            self.received += 1
            self.last_answer = time.monotonic()
            self.last_judged = sent
            return msg, reads

    def latest(self, timeout: float = 0.0, *, budget: int = 256) -> P.StateCommand | None:
        """The newest valid StateCommand for this arm: the call of a control loop, once a
        cycle.

        Waits at most ``timeout`` s for a valid answer when none is queued, then reads
        the answers already queued and returns the last valid one, reading at most
        ``budget`` datagrams in all (a flood of invalid ones cannot hold the loop); the
        older ones are checked and counted as :meth:`receive` does, then left unused.
        The monitor answers each arm on every tick and ticks on each arm's joint state,
        so about two answers arrive per cycle: :meth:`receive`, which returns them one by
        one, oldest first, read once a cycle would fall one answer further behind every
        cycle. Returns None when no valid answer came in time.
        """
        cmd, reads = self._next(timeout, max(1, int(budget)))
        while cmd is not None:
            nxt, reads = self._next(0.0, reads)
            if nxt is None:
                break
            cmd = nxt
        return cmd

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
