"""The receiving end's state: which joint states are accepted, and who fails authentication.

:class:`JointStateReceiver` adds to :func:`dualarm.service.wire.decode` the checks that
need state (joint limits, sequence numbers and epochs, per arm) and counts every drop by
reason; it never raises on bad input. Its per-arm high-water marks (epoch, seq) can be
given at start and read at any time (:meth:`JointStateReceiver.marks`), which is how the
monitor remembers them across restarts (:class:`dualarm.service.epochs.EpochFile`).

:class:`AuthFailures` and :class:`LimitDrops` turn the datagrams that fail authentication
and the joint states outside the joint limits into rate-limited lines naming the sender
(at most one a second per sender), so a wrong key or a controller sending degrees is
visible on the monitor's console instead of only in a counter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dualarm.service.keys import ArmKeys
from dualarm.service.wire import (
    ARMS,
    DROP_REASONS,
    DROPS,
    Drop,
    JointState,
    decode_joint_state,
)

__all__ = ["ArmConflicts", "AuthFailures", "JointStateReceiver", "LimitDrops",
           "NonfiniteDrops", "SenderConflicts", "SenderReports", "sender_text"]


@dataclass
class _ArmTrack:
    epoch: int | None = None
    seq: int = 0
    retired: list = field(default_factory=list)
    accepted: int = 0
    restarts: int = 0
    gaps: int = 0          # datagrams missing between accepted ones (loss or reordering)
    mark: tuple[int, int] | None = None   # (epoch, seq), assigned at once (read by threads)


class JointStateReceiver:
    """Accept or drop joint-state datagrams, per arm, and count every drop by reason.

    Parameters
    ----------
    lower, upper : array_like, shape (2, 7), rad
        Joint limits of the left (row 0) and right (row 1) arm; an angle outside
        ``[lower - tol, upper + tol]`` is dropped with reason "limit".
    tol : float, rad
        Limit tolerance (default dualarm's TOL.joint_limit).
    retired_epochs : int
        How many previous epochs per arm are remembered (and rejected as "old_epoch").
    keys : ArmKeys or None
        Protocol 2 (every datagram authenticated with its arm's key) with keys; None:
        protocol 1 (CRC only, for loopback).
    marks : dict "left"/"right" -> (epoch, seq) or None, optional
        High-water marks carried over from an earlier run of the server (its epoch file):
        the arm is then treated as if its last accepted datagram had that epoch and seq,
        so a datagram recorded before the restart is dropped ("old_epoch", "duplicate",
        "old") instead of being accepted as a first datagram.

    Version 2 epoch rule (per arm): epochs must increase. A datagram with an epoch above
    the current one is a restart (accepted whatever its seq); one below it is dropped as
    "old_epoch" (so a recorded earlier session replayed later cannot displace the arm).

    Version 1 sequence and epoch rules (per arm): the first datagram is accepted whatever
    its seq. Within the current epoch a datagram is accepted only if ``seq > last accepted
    seq`` (equal: "duplicate", lower: "old"). A datagram with a different epoch that is not
    one of the retired epochs starts a new session (a controller restart): it is accepted,
    the previous epoch is retired, and ``restarts`` is counted. A datagram of a retired
    epoch is dropped as "old_epoch" (a late datagram from before the restart).

    A dropped datagram never changes any state except the drop counter.
    """

    def __init__(self, lower, upper, *, tol: float | None = None,
                 retired_epochs: int = 16, keys: ArmKeys | None = None,
                 marks: dict | None = None) -> None:
        import numpy as np

        from dualarm._tolerances import TOL

        if keys is not None and not isinstance(keys, ArmKeys):
            raise ValueError(f"Expected `keys` to be ArmKeys or None, got {type(keys).__name__}")
        self.keys = keys
        self.version = 1 if keys is None else 2
        lo = np.asarray(lower, dtype=np.float64)
        up = np.asarray(upper, dtype=np.float64)
        for arr, nm in ((lo, "lower"), (up, "upper")):
            if arr.shape != (2, 7):
                raise ValueError(f"Expected `{nm}` to have shape (2, 7), got {arr.shape}")
        t = TOL.joint_limit if tol is None else float(tol)
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"Expected `tol` to be finite and >= 0, got {tol!r}")
        self._lo = [tuple((lo[k] - t).tolist()) for k in range(2)]
        self._up = [tuple((up[k] + t).tolist()) for k in range(2)]
        self._keep = int(retired_epochs)
        self.tracks = {"left": _ArmTrack(), "right": _ArmTrack()}
        for arm, m in (marks or {}).items():
            if arm not in self.tracks:
                raise ValueError(f"Expected `marks` keys 'left'/'right', got {arm!r}")
            if m is not None:
                tr = self.tracks[arm]
                tr.epoch, tr.seq = int(m[0]), int(m[1])
                tr.mark = (tr.epoch, tr.seq)
        self.drops: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self.received = 0

    @classmethod
    def for_system(cls, system, **kw) -> JointStateReceiver:
        """Limits taken from a DualArmSystem's two arms."""
        import numpy as np

        return cls(np.stack([system.left.lower, system.right.lower]),
                   np.stack([system.left.upper, system.right.upper]), **kw)

    def accept(self, data: bytes) -> JointState | Drop:
        """Judge one datagram; on success the arm's sequence state is updated."""
        self.received += 1
        try:
            msg = decode_joint_state(data, keys=self.keys)
        except Exception:  # pragma: no cover - decode is total; belt and braces
            msg = Drop("short", "decoder error")
        if msg.__class__ is not JointState:   # a Drop (decode returns nothing else)
            self.drops[msg.reason] += 1
            return msg
        arm, seq, epoch, q = msg.arm, msg.seq, msg.epoch, msg.q
        # 7 angles (the layout's), finite (decode checked): lo <= q <= up, unrolled
        lo0, lo1, lo2, lo3, lo4, lo5, lo6 = self._lo[0 if arm == "left" else 1]
        up0, up1, up2, up3, up4, up5, up6 = self._up[0 if arm == "left" else 1]
        q0, q1, q2, q3, q4, q5, q6 = q
        if not (lo0 <= q0 <= up0 and lo1 <= q1 <= up1 and lo2 <= q2 <= up2
                and lo3 <= q3 <= up3 and lo4 <= q4 <= up4 and lo5 <= q5 <= up5
                and lo6 <= q6 <= up6):
            self.drops["limit"] += 1
            return DROPS["limit"]
        tr = self.tracks[arm]
        if tr.epoch is None:
            pass
        elif epoch == tr.epoch:
            if seq == tr.seq:
                self.drops["duplicate"] += 1
                return DROPS["duplicate"]
            if seq < tr.seq:
                self.drops["old"] += 1
                return DROPS["old"]
            tr.gaps += seq - tr.seq - 1
        elif epoch in tr.retired or (self.version == 2 and epoch < tr.epoch):
            self.drops["old_epoch"] += 1
            return DROPS["old_epoch"]
        else:
            tr.retired.append(tr.epoch)
            del tr.retired[:-self._keep]
            tr.restarts += 1
        tr.epoch = epoch
        tr.seq = seq
        tr.mark = (epoch, seq)
        tr.accepted += 1
        return msg

    def save_sequence(self, arm: str) -> tuple:
        """The sequence state of ``arm`` (epoch, seq, retired epochs, restarts, gaps,
        high-water mark), for :meth:`restore_sequence`."""
        tr = self.tracks[arm]
        return (tr.epoch, tr.seq, tuple(tr.retired), tr.restarts, tr.gaps, tr.mark)

    def restore_sequence(self, arm: str, saved: tuple) -> None:
        """Put back the sequence state of ``arm`` saved before a joint state that was
        accepted but is not to count (the engine's second sender for the arm): it moves
        no epoch, seq or mark, so it cannot make the arm's own joint states "old". It
        stays counted in ``accepted``."""
        tr = self.tracks[arm]
        tr.epoch, tr.seq, retired, tr.restarts, tr.gaps, tr.mark = saved
        tr.retired[:] = retired

    def limit_detail(self, data: bytes) -> str:
        """For a datagram dropped as "limit": its first joint outside the limits, e.g.
        ``"joint 1 = 3.100 rad, limits -2.967..2.967, beyond by 0.133 rad"`` ("" for any
        other datagram).
        Changes no state."""
        msg = decode_joint_state(data, keys=self.keys)
        if msg.__class__ is not JointState:
            return ""
        k = 0 if msg.arm == "left" else 1
        for j, (x, lo, up) in enumerate(zip(msg.q, self._lo[k], self._up[k], strict=True)):
            if not lo <= x <= up:   # the excess too: 3 decimals can round it away
                by = (lo - x) if x < lo else (x - up)
                xs = f"{x:.3f}" if abs(x) < 1e6 else f"{x:.3e}"   # 1e308: not 300 digits
                return (f"joint {j + 1} = {xs} rad, limits {lo:.3f}..{up:.3f}, beyond by "
                        f"{by:.3g} rad")
        return ""

    def marks(self) -> dict[str, tuple[int, int] | None]:
        """Each arm's high-water mark (epoch, seq) of its last accepted datagram, or None
        (safe to call from another thread: each pair is one object)."""
        return {a: tr.mark for a, tr in self.tracks.items()}

    @property
    def dropped(self) -> int:
        """Total datagrams dropped."""
        return sum(self.drops.values())


class SenderReports:
    """Dropped datagrams of one kind, by sender, as rate-limited console lines.

    Parameters
    ----------
    interval : float, s
        At most one line per sender (address and claimed arm) this often (default 1 s).
    max_senders : int
        Senders tracked one by one; beyond that they are counted together as "other
        senders" (a flood cannot grow memory or the console without bound).

    :meth:`note` is called for each datagram dropped for this kind's reason; :meth:`lines`
    returns the lines due (each names the sender's address, the arm its datagrams claim,
    how many since its last line and in all, and the last one's detail). A subclass gives
    the wording (:meth:`_line`).
    """

    def __init__(self, *, interval: float = 1.0, max_senders: int = 64) -> None:
        self._interval_ns = int(interval * 1e9)
        self._max = int(max_senders)
        # (addr, arm byte) -> [since last line, total, last line ns, last detail]
        self._senders: dict = {}
        self.total = 0
        self.pending = False

    def note(self, addr, arm_byte: int, now_ns: int, detail: str = "") -> None:
        """Count one datagram from ``addr`` (its header's arm byte ``arm_byte``);
        ``detail``: what was wrong with it, for the line."""
        self.total += 1
        key = (addr, arm_byte)
        s = self._senders.get(key)
        if s is None:
            if len(self._senders) >= self._max:
                key = ("other senders", -1)
                s = self._senders.get(key)
            if s is None:
                s = self._senders[key] = [0, 0, None, ""]
        s[0] += 1
        s[1] += 1
        s[3] = detail
        self.pending = True

    def lines(self, now_ns: int, *, final: bool = False) -> list[str]:
        """The lines due at ``now_ns`` (a sender's first at once, then at most one per
        ``interval``; ``final``: every sender with datagrams not yet in a line, as at the
        end of a run); empty when nothing is due."""
        if not self.pending:
            return []
        out = []
        waiting = False
        for (addr, arm), s in self._senders.items():
            if not s[0]:
                continue
            if not final and s[2] is not None and now_ns - s[2] < self._interval_ns:
                waiting = True
                continue
            who = sender_text(addr)
            what = (f"claiming the {ARMS[arm]} arm" if 0 <= arm < len(ARMS)
                    else f"with arm byte {arm}" if arm >= 0 else "")
            out.append(self._line(f"{who} {what}".strip(), s[0], s[1], s[3]))
            s[0] = 0
            s[2] = now_ns
        self.pending = waiting
        return out

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        raise NotImplementedError


class AuthFailures(SenderReports):
    """Datagrams that failed authentication, by sender, as rate-limited console lines
    (:class:`SenderReports`): a wrong key is visible on the monitor's console, not only in
    a counter."""

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        return (f"AUTHENTICATION FAILED: {n} datagram(s) from {sender} ({total} in all) did "
                "not carry a valid tag: a wrong key file on that controller, or a forgery; "
                "they are dropped")


class ArmConflicts(SenderReports):
    """Joint states dropped as out of sequence (``old``, ``duplicate``, ``old_epoch``) that
    came from another sender than the one the arm was last accepted from, by sender, as
    rate-limited console lines (:class:`SenderReports`): two controllers configured for
    the same arm, or a recording played at the monitor."""

    def note_conflict(self, addr, arm_byte: int, now_ns: int, accepted) -> None:
        """Count one datagram from ``addr`` out of sequence for the arm ``arm_byte`` that
        is accepted from ``accepted`` (an address), when they differ."""
        if addr is not None and accepted is not None and addr != accepted:
            self.note(addr, arm_byte, now_ns, sender_text(accepted))

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        other = f" while the arm is accepted from {detail}" if detail else ""
        return (f"ARM CONFLICT: {n} joint state(s) from {sender} ({total} in all) were out "
                f"of sequence for that arm{other}: two controllers for one arm, late "
                "datagrams of a restarted controller, or a recording played at the "
                "monitor? They are dropped")


class SenderConflicts(SenderReports):
    """Joint states not judged because their arm has two senders (:class:`Engine`'s rule,
    docs/reference/protocol.md, *Two senders for one arm*), by sender, as rate-limited
    console lines (:class:`SenderReports`)."""

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        other = f" beside {detail}" if detail else ""
        return (f"TWO SENDERS: {n} joint state(s) from {sender} ({total} in all) not "
                f"judged: the arm has another sender{other}, so neither is trusted and the "
                "arm is stale (a fault) until both have been silent for 1 s; stop the "
                "wrong one, then restart the arm's controller")


class NonfiniteDrops(SenderReports):
    """Joint states dropped for a NaN or an infinity in their angles, rates or time, by
    sender, as rate-limited console lines (:class:`SenderReports`): the arm is judged
    stale, and the console says why (a controller whose encoder read failed, an
    uninitialised vector)."""

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        return (f"NOT FINITE: {n} joint state(s) from {sender} ({total} in all) had a NaN or "
                "an infinity in t, q or qdot: they are dropped, so the arm is stale (a "
                "fault) until its values are finite")


class LimitDrops(SenderReports):
    """Joint states dropped for an angle outside the system's joint limits, by sender, as
    rate-limited console lines (:class:`SenderReports`): the arm is judged stale, and the
    console says why (a controller sending degrees, another robot's limits, a wrong
    zero offset)."""

    def _line(self, sender: str, n: int, total: int, detail: str) -> str:
        last = f" (the last: {detail})" if detail else ""
        return (f"OUT OF LIMITS: {n} joint state(s) from {sender} ({total} in all) had a "
                f"joint outside the system's limits{last}: they are dropped, so the arm is "
                "stale (a fault) until its angles are within the limits")


def sender_text(addr) -> str:
    """A sender's address as the console lines write it (``host:port``, ``[v6]:port``)."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        h, p = addr[0], addr[1]
        return f"[{h}]:{p}" if ":" in str(h) else f"{h}:{p}"
    return str(addr)
