"""What the page draws at one instant (:class:`Frame`), from a log or from the status stream.

No viser here: these are plain numpy computations, tested without a browser.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dualarm.logs import Log, link_pair_code, pair_code

__all__ = ["STATE_COLORS", "Frame", "LogFrames", "frame_from_status", "witness_points"]

#: RGB of the witness line and the dc number by state; "unknown" when the viewer does not
#: know (no data, stale stream): never drawn as safe.
STATE_COLORS: dict[str, tuple[int, int, int]] = {
    "safe": (46, 160, 67), "detected": (230, 140, 20), "fault": (200, 40, 40),
    "stop": (140, 40, 160), "unknown": (120, 120, 120)}


@dataclass
class Frame:
    """One instant of the monitor's view.

    Attributes
    ----------
    t : float, s
    key_left, key_right : ndarray (5, 3), m, key points A..E in O_base, or None (unknown)
    d, dc, df : float, m (NaN when unknown)
    pair : (int, int)   closest (left, right) segment 0 AB .. 3 DE, -1 unknown
    witness_left, witness_right : ndarray (3,), m, or None
    state, fault : str  state ("safe", "detected", "fault", "stop", or "unknown") and reason
    stiffness_left, stiffness_right : float, N/m
    q_left, q_right : ndarray (7,), rad, or None
    extras : dict of column name -> float, other numeric log columns at this row
    counters : dict or None, the service's counters (live)
    link_pair : str     the closest pair in the links of a per-link system, e.g.
                        ``lbr_link_5-lbr_link_6'`` ("" for a key-segment system or unknown)
    """

    t: float
    key_left: np.ndarray | None
    key_right: np.ndarray | None
    d: float
    dc: float
    df: float
    pair: tuple[int, int]
    witness_left: np.ndarray | None
    witness_right: np.ndarray | None
    state: str
    fault: str
    stiffness_left: float
    stiffness_right: float
    q_left: np.ndarray | None = None
    q_right: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    counters: dict | None = None
    link_pair: str = ""

    @property
    def pair_name(self) -> str:
        """ASCII pair name, e.g. "CD-C'D'" ("" when unknown)."""
        return pair_code(*self.pair)


def witness_points(key_left, key_right, pair) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Witness points (3,) m of ``pair`` on the key segments (5, 3) m; (None, None) when the
    pair is unknown or a key point is not finite."""
    from dualarm.distance.segment import segment_distance

    i, j = (int(v) for v in pair)
    if key_left is None or key_right is None or i < 0 or j < 0:
        return None, None
    p0, p1, q0, q1 = key_left[i], key_left[i + 1], key_right[j], key_right[j + 1]
    if not np.isfinite([p0, p1, q0, q1]).all():
        return None, None
    _, s, u = segment_distance(p0, p1, q0, q1)
    return p0 + float(s) * (p1 - p0), q0 + float(u) * (q1 - q0)


def _key_points(system, side: str, q) -> np.ndarray | None:
    if q is None:
        return None
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (7,) or not np.isfinite(q).all():
        return None
    kl, kr = system.key_points(q, q, check_limits=False)
    return kl if side == "left" else kr


_TEXT = frozenset(("pair", "state", "fault"))


class LogFrames:
    """Frames of a log, row by row.

    Parameters
    ----------
    log : Log
        A full log (with ``dc``), or a joint log (t and the 14 angles): then it is replayed
        with :func:`dualarm.analysis.replay.replay` and ``computed`` says so.
    system : DualArmSystem
    policy : policy for the replay of a joint log
    fault_hold : s, the fault hold of that replay

    Attributes
    ----------
    log : the full log drawn; rows : indices of rows with a finite t, in time order;
    t : (m,) s their times; computed : str, "" or how the verdicts were computed;
    extra_columns : numeric columns beyond the schema (e.g. other policies' outputs)
    """

    def __init__(self, log: Log, system, policy="paper", *, fault_hold: float = 0.0) -> None:
        self.system = system
        self.computed = ""
        if "dc" not in log.present:
            from dualarm.analysis.replay import replay

            pol = policy if isinstance(policy, str) else getattr(policy, "kind", "policy")
            log = replay(log, system, policy, fault_hold=fault_hold)
            hold = f", fault hold {fault_hold:g} s" if fault_hold else ""
            self.computed = (f"dc, state and stiffness computed from the joint angles "
                             f"(replay, {pol} policy{hold})")
        self.log = log
        rows = np.flatnonzero(np.isfinite(log.t))
        self.rows = rows[np.argsort(log.t[rows], kind="stable")]
        self.t = log.t[self.rows]
        self.extra_columns: dict[str, np.ndarray] = {}
        for name, col in log.extra.items():
            try:
                v = np.array([float(x) if x != "" else math.nan for x in col])
            except (TypeError, ValueError):
                continue
            self.extra_columns[name] = v

    def __len__(self) -> int:
        return int(self.rows.size)

    def index_at(self, t: float) -> int:
        """Index (into :attr:`rows`) of the last row at or before time ``t`` (s)."""
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(k, 0), len(self) - 1)

    def frame(self, k: int) -> Frame:
        """The frame of the k-th row in time order."""
        log = self.log
        r = int(self.rows[k])
        sysm = self.system
        keys = []
        for side in ("left", "right"):
            q = getattr(log, f"q_{side}")[r]
            kp = None
            stored = getattr(log, f"key_{side}")[r]
            if np.isfinite(stored).all():
                base = sysm.base_left if side == "left" else sysm.base_right
                kp = np.vstack([base[:3, 3], stored])
            else:
                kp = _key_points(sysm, side, q)
            keys.append(kp)
        pair = (int(log.pair[r, 0]), int(log.pair[r, 1]))
        wl, wr = witness_points(keys[0], keys[1], pair)
        df = float(log.threshold[r])  # the policy's df of this row (speed-aware: varies)
        if not math.isfinite(df):     # a log without the column: the system's df
            df = float(sysm.threshold)
        ql, qr = log.q_left[r], log.q_right[r]
        dc = float(log.dc[r])
        state = str(log.state[r]) or "unknown"
        if state != "fault" and not math.isfinite(dc):
            state = "unknown"   # a verdict without the dc it was made on (a damaged log)
        return Frame(
            t=float(log.t[r]), key_left=keys[0], key_right=keys[1], d=float(log.d[r]),
            dc=dc, df=df, pair=pair, witness_left=wl,
            witness_right=wr, state=state, fault=str(log.fault[r]),
            stiffness_left=float(log.stiffness_left[r]),
            stiffness_right=float(log.stiffness_right[r]),
            q_left=ql if np.isfinite(ql).all() else None,
            q_right=qr if np.isfinite(qr).all() else None,
            extras={n: float(v[r]) for n, v in self.extra_columns.items()},
            link_pair=str(log.link_pair[r]))

    def series(self, name: str) -> np.ndarray:
        """(m,) values of a numeric column in time order (dc, d, stiffness_left, ...;
        ``threshold``: the log's df, the system's df where the log has none)."""
        if name in self.extra_columns:
            return self.extra_columns[name][self.rows]
        v = np.asarray(getattr(self.log, name), dtype=np.float64)[self.rows]
        if name == "threshold":
            v = np.where(np.isfinite(v), v, float(self.system.threshold))
        return v


def frame_from_status(st, system, *, same_system: bool = True) -> Frame:
    """The frame of a status-stream datagram (:class:`dualarm.service.status_stream.Status`);
    the key points are computed from its joint angles with ``system``. The closest links
    of a per-link monitor (``st.elements``) are named with ``system``'s links when
    ``same_system`` (the status's system_id is ``system``'s), else by their indices
    (e.g. ``#5-#6'``)."""
    kl = _key_points(system, "left", st.q_left)
    kr = _key_points(system, "right", st.q_right)
    wl, wr = witness_points(kl, kr, st.pair)
    drops = {k: v for k, v in (st.drops or {}).items() if v}
    link_pair = ""
    el = getattr(st, "elements", None)
    if el is not None and min(el) >= 0:
        names = system.element_names if system.model == "per-link" else None
        if same_system and names is not None and el[0] < len(names[0]) \
                and el[1] < len(names[1]):
            link_pair = link_pair_code(names, int(el[0]), int(el[1]))
        else:
            link_pair = f"#{int(el[0])}-#{int(el[1])}'"
    return Frame(
        t=st.t, key_left=kl, key_right=kr, d=st.d, dc=st.dc, df=st.df, pair=tuple(st.pair),
        witness_left=wl, witness_right=wr, state=st.state, fault=st.fault,
        stiffness_left=st.stiffness_left, stiffness_right=st.stiffness_right,
        q_left=None if st.q_left is None else np.asarray(st.q_left),
        q_right=None if st.q_right is None else np.asarray(st.q_right),
        counters={"tick": st.tick, "received": st.received, "dropped": st.dropped,
                  "drops": drops, "faults": dict(st.faults or {}),
                  "send_errors": st.send_errors, "recv_errors": st.recv_errors,
                  "stream_lost": st.stream_lost, "seq": st.seq},
        link_pair=link_pair)
