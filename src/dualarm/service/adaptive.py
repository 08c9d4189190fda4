"""A watchdog timeout that fits the stream: derived from the measured period of each arm.

A fixed 5 ms timeout suits a 1 kHz controller (five cycles) and turns every other tick of
a 100 Hz ``joint_state_broadcaster`` into a stale fault. :class:`StreamTimeout` measures
the period of one arm's stream and derives its timeout by :class:`TimeoutRule`:

* the period is the median of the last ``window`` (64) intervals between consecutive
  messages of that arm;
* timeout = ``factor`` (4) x period, within [``floor``, ``ceiling``] = [5 ms, 100 ms]:
  a stream that slows down (or is slower than 40 Hz from the start) never stretches the
  age of the data judged beyond 0.1 s, the link timeout of the robot-side clients
  (dualarm.service.client); below 10 Hz such a stream is stale between its messages
  (stiff: fail-safe) and needs a fixed timeout (``dualarm ros2 --timeout``, up to
  :data:`dualarm.config.MAX_TIMEOUT`);
* until ``min_intervals`` (8) intervals are measured the timeout is the floor: the
  bridge never waits longer than 5 ms on a guess, so a slow stream starts with a few
  stale faults (fail-safe) and never with a "safe" judged on old data.

Intervals come from the senders' source timestamps when every message carries one (the DDS
``source_timestamp``: the publisher's period, unaffected by how late the bridge wakes up),
else from arrival times, a batch of ``n`` messages taken at once counting as ``n`` equal
intervals. A clock that goes backwards or repeats restarts the current interval, it never
gives a negative or zero period.

Nothing here reads a clock: the caller passes times in ns, so the rule is tested with
synthetic arrival times (tests/service/test_ros2.py).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["StreamTimeout", "TimeoutRule"]


@dataclass(frozen=True)
class TimeoutRule:
    """How a timeout follows a stream's period (all times in s).

    Attributes
    ----------
    factor : float
        Timeout = factor x median interval (> 1).
    floor, ceiling : float, s
        Bounds of the timeout; ``floor`` is also the timeout until the period is known.
    window : int
        Number of recent intervals whose median is the period.
    min_intervals : int
        Intervals needed before the period counts as known (<= window).
    """

    factor: float = 4.0
    floor: float = 0.005
    ceiling: float = 0.1
    window: int = 64
    min_intervals: int = 8

    def __post_init__(self) -> None:
        for name in ("factor", "floor", "ceiling"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"Expected `{name}` to be a finite number > 0, got {v!r}")
        if self.factor <= 1:
            raise ValueError(f"Expected `factor` > 1, got {self.factor!r}")
        if self.ceiling < self.floor:
            raise ValueError(f"Expected `ceiling` >= `floor`, got {self.ceiling!r} < "
                             f"{self.floor!r}")
        for name in ("window", "min_intervals"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Expected `{name}` to be an integer >= 1, got {v!r}")
        if self.min_intervals > self.window:
            raise ValueError(f"Expected `min_intervals` <= `window`, got "
                             f"{self.min_intervals} > {self.window}")

    def timeout_for(self, period: float | None) -> float:
        """The timeout (s) for a measured period (s), or the floor when it is unknown."""
        if period is None:
            return float(self.floor)
        return float(min(self.ceiling, max(self.floor, self.factor * period)))

    def describe(self) -> str:
        """One line for a user: the rule with its numbers."""
        return (f"{self.factor:g} x the median of the last {self.window} intervals of each "
                f"arm, within [{self.floor * 1e3:g} ms, {self.ceiling * 1e3:g} ms]; "
                f"{self.floor * 1e3:g} ms until {self.min_intervals} intervals are measured")


class StreamTimeout:
    """The period and the derived timeout of one stream (see the module docstring).

    Feed it with :meth:`observe` for every accepted message; read :attr:`period` (s or
    None), :attr:`timeout` (s) and :attr:`timeout_ns`.
    """

    __slots__ = ("_intervals", "_kind", "_prev", "period", "rule", "timeout", "timeout_ns")

    def __init__(self, rule: TimeoutRule | None = None) -> None:
        self.rule = rule if rule is not None else TimeoutRule()
        self._intervals: deque[float] = deque(maxlen=self.rule.window)
        self._prev: int | None = None
        self._kind: str | None = None
        self.period: float | None = None
        self.timeout = self.rule.timeout_for(None)
        self.timeout_ns = round(self.timeout * 1e9)

    @property
    def intervals(self) -> int:
        """Number of intervals in the window."""
        return len(self._intervals)

    def observe(self, t_ns: int, *, count: int = 1, kind: str = "arrival") -> bool:
        """``count`` messages at ``t_ns`` (ns, on the clock named by ``kind``: e.g.
        ``"source"`` for sender stamps, ``"arrival"`` for the receiver's clock).

        The interval since the previous observation of the same kind is split into
        ``count`` equal intervals. A change of ``kind`` or a time that does not increase
        restarts the interval (nothing is added). Returns True when the timeout changed.
        """
        t_ns = int(t_ns)
        if count < 1:
            return False
        prev, self._prev = self._prev, t_ns
        if kind != self._kind:
            self._kind = kind
            return False
        if prev is None or t_ns <= prev:
            return False
        dt = (t_ns - prev) / count / 1e9
        for _ in range(min(count, self.rule.window)):
            self._intervals.append(dt)
        return self._update()

    def _update(self) -> bool:
        n = len(self._intervals)
        if n < self.rule.min_intervals:
            return False
        s = sorted(self._intervals)
        mid = n // 2
        period = s[mid] if n % 2 else 0.5 * (s[mid - 1] + s[mid])
        self.period = period
        tmo = self.rule.timeout_for(period)
        if tmo == self.timeout:
            return False
        self.timeout = tmo
        self.timeout_ns = round(tmo * 1e9)
        return True

    def reset(self) -> None:
        """Forget the period (e.g. the publisher restarted): back to the floor."""
        self._intervals.clear()
        self._prev = self._kind = None
        self.period = None
        self.timeout = self.rule.timeout_for(None)
        self.timeout_ns = round(self.timeout * 1e9)
