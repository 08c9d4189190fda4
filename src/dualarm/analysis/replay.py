"""Replay recorded joint logs: key points, distances, states, stiffness, figures.

``replay(log, system)`` computes, for every row of a log that has at least ``t`` and the
14 joint angles, what the monitor would have said: key points B..E of both arms (O_base),
d, dc, the closest pair, the state and the commanded stiffness under a policy
(:meth:`dualarm.monitor.CollisionMonitor.run`, the same compiled loop as the live monitor).
Rows that cannot be judged (NaN, out-of-limit angles, time not increasing) become faults;
they never raise. Forces and extra columns of the input are kept.

Command line (registered into ``dualarm`` by :func:`register`)::

    dualarm replay LOG --out DIR [--degrees] [--config FILE] [--policy P] [--no-figures]
    dualarm plot LOG --out DIR [--config FILE] [--prefix P] [--title T]
"""

from __future__ import annotations

import math
import queue
import threading
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm.names import FAULTS, STATES

if TYPE_CHECKING:  # the command line imports this module: keep numba out until a command runs
    from dualarm.distance.system import DualArmSystem
    from dualarm.logs import Log
    from dualarm.monitor import CollisionMonitor, StiffnessPolicy

__all__ = ["DC_BIN_EDGES", "Summary", "replay", "replay_reason", "replay_stream",
           "summarize"]

#: Rows per chunk of ``dualarm replay`` (memory about 1 KB per row of a chunk).
CHUNK_ROWS = 16_384
#: Inputs at least this long print phase timings to stderr.
PROGRESS_ROWS = 100_000
#: The monitor's state and fault codes as names (object arrays to index with the codes).
_STATE_WORDS = np.asarray(STATES, dtype=object)
_FAULT_WORDS = np.asarray(FAULTS, dtype=object)
_FAULT_INDEX = {f: k for k, f in enumerate(FAULTS)}


def _replay_chunk(log: Log, mon: CollisionMonitor, system: DualArmSystem, degrees: bool,
                  key_points: bool = True) -> Log:
    """One chunk through the monitor (continuing its state): the full log of those rows
    (``key_points=False``: key points NaN, read-only views that take no memory)."""
    from dualarm.logs import LINK_PAIR, LOG_COLUMNS, Log, link_pair_names

    log.validate()
    n = len(log)
    t = np.ascontiguousarray(log.t, dtype=np.float64)
    ql = np.ascontiguousarray(log.q_left, dtype=np.float64)
    qr = np.ascontiguousarray(log.q_right, dtype=np.float64)
    if degrees:
        ql = np.radians(ql)
        qr = np.radians(qr)
    upstream = _upstream_faults(log, n)
    # the key points come from the kinematics of the distance (A..E of both arms)
    kp = np.empty((n, 2, 5, 3)) if key_points else None
    tr = mon.run(t, ql, qr, fault=upstream, key_points=kp)
    fcode = tr.fault  # int codes into FAULTS (names are made from codes, so they agree)
    if "fault" in log.present and n:
        # a live row whose arm was missing or stale was logged with empty angles (and a
        # bag's row of an unreadable message, shape_*): it keeps that reason (the
        # upstream fault) instead of nonfinite_*
        rec = np.asarray(log.fault, dtype=object)
        nonfinite = (fcode == _FAULT_INDEX["nonfinite_left"]) | (
            fcode == _FAULT_INDEX["nonfinite_right"])
        for side, q in (("left", ql), ("right", qr)):
            for reason in (f"missing_{side}", f"stale_{side}", f"shape_{side}"):
                m = nonfinite & (rec == reason)
                if m.any():
                    m &= np.isnan(q).all(axis=1)
                    if fcode is tr.fault:
                        fcode = fcode.copy()
                    fcode[m] = _FAULT_INDEX[reason]
    state_names = _STATE_WORDS[tr.state]
    fault = _FAULT_WORDS[fcode]
    if key_points:
        key_left, key_right = kp[:, 0, 1:], kp[:, 1, 1:]  # B..E
    else:
        key_left = key_right = np.broadcast_to(np.nan, (n, 4, 3))
    out = Log(t=t.copy(), q_left=ql if degrees else ql.copy(),
              q_right=qr if degrees else qr.copy(), key_left=key_left, key_right=key_right,
              force_left=np.asarray(log.force_left, dtype=np.float64).copy(),
              force_right=np.asarray(log.force_right, dtype=np.float64).copy(),
              d=tr.distance, dc=tr.clearance,
              pair=np.ascontiguousarray(tr.pair, dtype=np.int64), state=state_names,
              stiffness_left=tr.stiffness_left, stiffness_right=tr.stiffness_right,
              fault=fault, threshold=np.asarray(tr.threshold, dtype=np.float64),
              repulsion_left=np.asarray(tr.force_left, dtype=np.float64),
              repulsion_right=np.asarray(tr.force_right, dtype=np.float64),
              link_pair=np.full(n, "", dtype=object), present=())
    out.coded = {"state": (tr.state, STATES), "fault": (fcode, FAULTS)}
    out.extra = {c: np.asarray(v, dtype=object) for c, v in log.extra.items()}
    if "held" in out.extra:  # a live log's rows of the fault hold: recomputed
        out.extra["held"] = np.where(tr.held, "1", "0").astype(object)
    links = ()
    if system.model == "per-link":
        out.link_pair = link_pair_names(system, tr.elements)
        links = (LINK_PAIR,)
    out.present = LOG_COLUMNS + links + tuple(out.extra)
    return out


def _upstream_faults(log: Log, n: int):
    """The recorded watchdog faults of a log (``missing_*``/``stale_*``, not the rows of a
    fault hold, per its ``held`` column), as :meth:`CollisionMonitor.run`'s ``fault``
    (n,), or None: a live log replays with the faults its watchdog found."""
    from dualarm.monitor import UPSTREAM_FAULTS

    if "fault" not in log.present or not n:
        return None
    rec = np.asarray(log.fault, dtype=object)
    up = np.isin(rec, UPSTREAM_FAULTS)
    if "held" in log.extra:
        up &= np.asarray(log.extra["held"]).astype(str) != "1"
    if not up.any():
        return None
    return np.where(up, rec, "")


def _as_chunk(chunk) -> Log:
    """A source's chunk: a Log, or a tuple (t, q_left, q_right[, fault]) of arrays
    (n,) s, (n, 7), (n, 7), (n,) str."""
    from dualarm.logs import REPLAY_COLUMNS, Log

    if isinstance(chunk, Log):
        return chunk
    if not isinstance(chunk, tuple) or len(chunk) not in (3, 4):
        raise ValueError(f"Expected a chunk to be a Log or (t, q_left, q_right[, fault]), "
                         f"got {type(chunk).__name__}")
    t = np.asarray(chunk[0], dtype=np.float64)
    log = Log.empty(t.shape[0])
    log.t = t
    log.q_left = np.asarray(chunk[1], dtype=np.float64)
    log.q_right = np.asarray(chunk[2], dtype=np.float64)
    log.present = REPLAY_COLUMNS
    if len(chunk) == 4 and chunk[3] is not None:
        log.fault = np.asarray(chunk[3], dtype=object)
        log.present = (*REPLAY_COLUMNS, "fault")
    return log


def replay_stream(chunks: Iterable, system: DualArmSystem,
                  policy: str | StiffnessPolicy = "paper", *, degrees: bool = False,
                  fault_hold: float = 0.0, key_points: bool = True) -> Iterator[Log]:
    """:func:`replay` chunk by chunk: yields one computed Log per input chunk.

    ``chunks`` is any input source: an iterable of :class:`Log` chunks (e.g.
    :func:`dualarm.logs.open_log`) or of tuples ``(t, q_left, q_right[, fault])``
    ((n,) s, (n, 7) rad or degrees, (n, 7), (n,) str). One monitor runs across the
    chunks, so the rows are exactly those of ``replay`` of the whole log, and memory is
    that of one chunk whatever the length. ``system``: a DualArmSystem, or the
    dualarm.logs.LogSystem naming it; each chunk's ``system`` records it with the
    monitor's settings (:attr:`dualarm.logs.LogSystem.monitor`). ``fault_hold`` (s) is the monitor's
    (:class:`dualarm.monitor.CollisionMonitor`). ``key_points=False`` is the fast path of a
    summary (:class:`Summary`, ``dualarm analyze``): the key points are not computed and
    ``key_left``/``key_right`` are read-only NaN views; every other column is the same.
    """
    import dataclasses

    from dualarm.distance.system import DualArmSystem
    from dualarm.logs import LogSystem, as_log_system
    from dualarm.monitor import CollisionMonitor, StiffnessPolicy, settings_record

    given = system
    if isinstance(system, LogSystem):
        system = system.system
    if not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem or LogSystem, got "
                         f"{type(system).__name__}")
    n = (system.left.n_joints, system.right.n_joints)
    if n != (7, 7):
        raise ValueError(f"Expected a system of two 7-joint arms (a log carries 7 angles per "
                         f"arm), got arms of {n[0]} and {n[1]} joints")
    if isinstance(policy, str):
        policy = StiffnessPolicy(kind=policy)
    mon = CollisionMonitor(system, policy, fault_hold=fault_hold)
    # each chunk records the system and the monitor settings that judged it
    record = dataclasses.replace(as_log_system(given),
                                 monitor=settings_record(mon.policy, mon.fault_hold))
    for chunk in chunks:
        out = _replay_chunk(_as_chunk(chunk), mon, system, degrees, key_points)
        out.system = record
        yield out


def replay(log: Log, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
           degrees: bool = False, fault_hold: float = 0.0) -> Log:
    """What the monitor computes for a recorded log, row by row.

    Parameters
    ----------
    log : Log
        n rows with ``t`` (n,) s and ``q_left``, ``q_right`` (n, 7) (rad, or degrees with
        ``degrees=True``). Other fields are ignored except forces and extra columns, which
        are kept, a recorded ``missing_*`` or ``stale_*`` fault (a watchdog's verdict,
        e.g. of ``dualarm monitor --log``; not on the rows its ``held`` column marks),
        which stays that fault, and a recorded ``shape_*`` fault of a row whose angles are
        all empty (a bag's unreadable message), which stays that fault (instead of
        ``nonfinite_left/right``).
    system : DualArmSystem
    policy : a name in dualarm.monitor.POLICIES or a StiffnessPolicy
    degrees : bool
        The joint angles of ``log`` are in degrees (converted once, here).
    fault_hold : float, s
        The monitor's fault hold (default 0). ``policy`` and ``fault_hold`` are taken as
        given, not from ``log.system.monitor``; ``dualarm replay`` chooses them by its
        rule (the recorded ones unless an option says otherwise: docs/reference/logs.md).
        A ``held`` column of the input (a live log's) is recomputed: "1" on the rows of the
        hold.

    Returns
    -------
    Log
        A new log, its ``system`` the one it was judged with and the monitor's settings
        (written with it by :func:`dualarm.logs.write_log`), with every schema column:
        t (s), q (rad), key points B..E (n, 4, 3) m
        (also for out-of-limit rows; NaN where the angles are not finite), d, dc (m), pair,
        state, stiffness_left/right (N/m), threshold (m, df in effect), repulsion_left/right
        (n, 3) N and fault from :meth:`CollisionMonitor.run` (out-of-limit and
        non-increasing-time rows are faults), force_left/right (N) and extra columns as in
        the input.

    Raises
    ------
    ValueError
        ``system`` or ``policy`` of the wrong kind, or a log field of the wrong shape.
    """
    from dualarm.logs import Log

    if not isinstance(log, Log):
        raise ValueError(f"Expected `log` to be a Log, got {type(log).__name__}")
    (out,) = replay_stream([log], system, policy, degrees=degrees, fault_hold=fault_hold)
    return out


#: Edges of the dc histogram of :class:`Summary` (m): 1 cm bins from -0.5 to 2.0 m;
#: values outside fall into the first / last bin.
DC_BIN_EDGES = np.round(np.arange(-50, 201) * 0.01, 2)
#: A log whose rows fault on joint limits more often than this is probably in degrees
#: (when an angle exceeds DEGREES_SUSPECT_MIN) or of another robot (when none does).
DEGREES_SUSPECT_FRACTION = 0.5
#: A largest |joint angle| above this (rad) is no revolute joint angle in rad: 2 pi.
DEGREES_SUSPECT_MIN = 2 * math.pi
def replay_reason(recorded, judge, *, policy: bool, fault_hold: bool, degrees: bool,
                  name: str = "the log") -> str:
    """Why a full log (with dc and state) must be judged anew from its joint angles rather
    than read as recorded, "" when its rows stand: they are the verdicts of the system and
    settings it is judged with only when it records that very system (``recorded``, its
    dualarm.logs.LogSystem or None, against ``judge``, the LogSystem judged with) and no
    ``policy``, ``fault_hold`` or ``degrees`` is given. The one rule of ``analyze`` and
    ``view``; ``replay`` always judges anew."""
    if recorded is None:
        return f"{name} records no system"
    if judge.digest != recorded.digest:
        return "another system than recorded"
    if policy:
        return "a policy is given"
    if fault_hold:
        return "a fault hold is given"
    if degrees:
        return "--degrees is given"
    return ""


#: A log read with ``--degrees`` whose every angle is within this (rad, after conversion;
#: = 2 pi degrees) is probably in radians: a session moves its joints further than 6.3 deg.
RADIANS_SUSPECT_MAX = math.radians(2 * math.pi)


class Summary:
    """Counts and extremes of a computed log, accumulated chunk by chunk.

    ``add(chunk)`` for each chunk of a full log (t, dc, pair, state, fault), in order;
    ``result()`` gives the same dict whatever the chunking (integer counts, the first
    minimum, time in integer nanoseconds): rows, detections (episodes of rows in which the
    monitor acts: "detected" or "stop"), detected rows and protective-stop rows ("stop"),
    faults by reason, the smallest dc (m) over rows that are not faults
    with its time (s) and pair (and, for the log of a per-link system, its link pair,
    ``min_dc_link_pair``; "" otherwise), the time below df (s; rows with dc < df, each lasting
    until the next row's time, gaps capped at MAX_GAP_S; needs ``threshold``), near misses
    (one per detection episode: its start time, smallest dc and that row's pair), a dc
    histogram over
    ``DC_BIN_EDGES``, the largest |joint angle| (rad) and, when most rows fault on joint
    limits, whether the log is probably in degrees (an angle beyond 2 pi) or probably of
    another robot (every angle within 2 pi).
    """

    def __init__(self, *, threshold: float | None = None) -> None:
        self.threshold = math.nan if threshold is None else float(threshold)
        self.rows = self.detected_rows = self.stop_rows = self.fault_rows = self.limit_rows = 0
        self.faults: Counter = Counter()
        self.first_detection_t = math.nan
        self.min_dc = math.nan
        self.min_dc_t = math.nan
        self.min_dc_pair = ""
        self.min_dc_link_pair = ""
        self.t_start = math.inf
        self.t_end = -math.inf
        self.below_ns = 0
        self.hist = np.zeros(DC_BIN_EDGES.size - 1, dtype=np.int64)
        self.near_misses: list[tuple[float, float, str]] = []
        self.max_abs_q = 0.0  # largest finite |joint angle| of any row, rad
        self._episode: list | None = None  # [start t, min dc, pair] of an open episode
        self._pending_t: float | None = None  # time of a last row below df

    def add(self, log: Log) -> None:
        """Account the rows of one chunk (a full log's columns; after the previous one)."""
        from dualarm.logs import pair_code

        n = len(log)
        if n == 0:
            return
        self.rows += n
        for q in (log.q_left, log.q_right):
            a = np.abs(np.asarray(q, dtype=np.float64))
            top = float(a.max()) if a.size else 0.0
            if not math.isfinite(top):  # the largest finite one (NaN or inf rows)
                a = a[np.isfinite(a)]
                top = float(a.max()) if a.size else 0.0
            self.max_abs_q = max(self.max_abs_q, top)
        state = log.state
        stp = state == "stop"
        det = (state == "detected") | stp  # the monitor acts (a stop is stiff and holds)
        flt = state == "fault"
        self.stop_rows += int(np.count_nonzero(stp))
        self.detected_rows += int(np.count_nonzero(det)) - int(np.count_nonzero(stp))
        self.fault_rows += int(np.count_nonzero(flt))
        if flt.any():
            fr = log.fault[flt]
            self.faults.update(Counter(str(f) for f in fr))
            self.limit_rows += int(np.count_nonzero((fr == "limit_left")
                                                    | (fr == "limit_right")))
        if det.any() and not math.isfinite(self.first_detection_t):
            self.first_detection_t = float(log.t[np.argmax(det)])
        t = log.t
        ft = np.isfinite(t)
        if ft.any():
            self.t_start = min(self.t_start, float(np.min(t[ft])))
            self.t_end = max(self.t_end, float(np.max(t[ft])))
        dc = np.where(flt, np.nan, log.dc)
        ok = np.isfinite(dc)
        if ok.any():
            k = int(np.flatnonzero(ok)[np.argmin(dc[ok])])
            if not dc[k] >= self.min_dc:  # strictly smaller (or the first): first minimum
                self.min_dc, self.min_dc_t = float(dc[k]), float(t[k])
                self.min_dc_pair = pair_code(int(log.pair[k, 0]), int(log.pair[k, 1]))
                self.min_dc_link_pair = str(log.link_pair[k])
            idx = np.clip(np.searchsorted(DC_BIN_EDGES, dc[ok], side="right") - 1, 0,
                          self.hist.size - 1)
            self.hist += np.bincount(idx, minlength=self.hist.size)
        # time below df: row i (dc < df, not a fault) lasts until row i + 1
        if math.isfinite(self.threshold):
            below = ok & (dc < self.threshold)
            if self._pending_t is not None:
                self.below_ns += _ns(t[0] - self._pending_t)
            nxt = t[1:] - t[:-1]
            self.below_ns += _ns_sum(nxt[below[:-1]])
            self._pending_t = float(t[-1]) if below[-1] else None
        # detection episodes (near misses), continued across chunks
        edges = np.diff(np.concatenate([[0], det.astype(np.int8), [0]]))
        starts = np.flatnonzero(edges == 1)
        stops = np.flatnonzero(edges == -1) - 1  # last row of each run
        if self._episode is not None and not det[0]:
            self._close()
        for s, e in zip(starts.tolist(), stops.tolist(), strict=True):
            seg = log.dc[s:e + 1]
            j = s + int(np.nanargmin(seg)) if np.isfinite(seg).any() else s
            pj = pair_code(int(log.pair[j, 0]), int(log.pair[j, 1]))
            if s == 0 and self._episode is not None:  # the open episode goes on
                if not log.dc[j] >= self._episode[1]:
                    self._episode[1:] = [float(log.dc[j]), pj]
            else:
                self._episode = [float(t[s]), float(log.dc[j]), pj]
            if e < n - 1:
                self._close()

    def _close(self) -> None:
        if self._episode is not None:
            self.near_misses.append(tuple(self._episode))
            self._episode = None

    def result(self) -> dict:
        """The summary so far (see the class docstring)."""
        misses = [*self.near_misses, *([tuple(self._episode)] if self._episode else [])]
        limits = self.rows > 0 and self.limit_rows > DEGREES_SUSPECT_FRACTION * self.rows
        res = {"rows": self.rows, "detected_rows": self.detected_rows,
               "stop_rows": self.stop_rows,
               "detections": len(misses), "fault_rows": self.fault_rows,
               "faults": dict(sorted(self.faults.items())),
               "first_detection_t": self.first_detection_t,
               "min_dc": self.min_dc, "min_dc_t": self.min_dc_t,
               "min_dc_pair": self.min_dc_pair,
               "min_dc_link_pair": self.min_dc_link_pair,
               "time_below_df_s": self.below_ns / 1e9 if math.isfinite(self.threshold)
               else math.nan,
               "limit_fault_rows": self.limit_rows,
               "probably_degrees": limits and self.max_abs_q > DEGREES_SUSPECT_MIN,
               "probably_other_robot": limits and self.max_abs_q <= DEGREES_SUSPECT_MIN,
               "max_abs_q": self.max_abs_q,
               "near_misses": misses,
               "near_misses_by_pair": dict(sorted(Counter(p for _, _, p in misses).items())),
               "dc_hist": self.hist.copy()}
        if self.rows and self.t_start <= self.t_end:
            res["t_start"], res["t_end"] = self.t_start, self.t_end
        elif self.rows:
            res["t_start"] = res["t_end"] = math.nan
        return res


#: Longest gap between two rows that counts in full towards the time below df (s).
MAX_GAP_S = 1e5


def _ns(x: float) -> int:
    """A time step in integer ns (0 if not positive, capped at MAX_GAP_S)."""
    return round(min(x, MAX_GAP_S) * 1e9) if math.isfinite(x) and x > 0 else 0


def _ns_sum(x: np.ndarray) -> int:
    """Sum of the time steps x (s) in integer ns, as :func:`_ns` of each (exact)."""
    ok = np.isfinite(x) & (x > 0)
    ns = np.rint(np.minimum(np.where(ok, x, 0.0), MAX_GAP_S) * 1e9).astype(np.int64)
    return sum(int(ns[i:i + 65_536].sum()) for i in range(0, ns.size, 65_536))


def summarize(log: Log, *, threshold: float | None = None) -> dict:
    """Counts and extremes of a computed log (:class:`Summary` of one chunk): rows,
    detections (rows and episodes), faults by reason, the smallest dc (m) of the rows that
    are not faults with its time (s) and pair, time below df (s, with ``threshold``, m)."""
    acc = Summary(threshold=threshold)
    acc.add(log)
    return acc.result()


class _WriteBehind:
    """``write(chunk)`` for each chunk put, in order, in one thread of its own, while the
    caller computes the next chunk (the writers spend most of their time in pyarrow's
    encoder or the compiled CSV formatter, which release the GIL). At most ``depth``
    chunks wait. The first error of a write is raised by the next :meth:`put` or by
    :meth:`close`; no chunk after it is written."""

    _STOP = object()

    def __init__(self, write, *, depth: int = 2) -> None:
        self._write = write
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dualarm-replay-writer",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is self._STOP:
                return
            if self._error is None:
                try:
                    self._write(item)
                except BaseException as exc:  # raised in the caller's thread
                    self._error = exc

    def put(self, chunk) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put(chunk)

    def close(self) -> None:
        """Wait until every chunk put is written (or skipped after an error); raise the
        first error."""
        if self._thread.is_alive():
            self._queue.put(self._STOP)
            self._thread.join()
        if self._error is not None:
            raise self._error


def run_replay(source: Iterable, out_path: Path | None, system: DualArmSystem,
               policy: str | StiffnessPolicy = "paper", *, degrees: bool = False,
               figures=None, progress=None, fault_hold: float = 0.0) -> dict:
    """Replay a source chunk by chunk into ``out_path`` (CSV or Parquet by its name; None:
    no log) and return its :class:`Summary` result.

    ``system``: a DualArmSystem, or the dualarm.logs.LogSystem to judge with and record in
    the output (a DualArmSystem is recorded as :func:`dualarm.logs.log_system` names it),
    with ``policy`` and ``fault_hold`` as its monitor settings.
    ``figures``, if given, is a :class:`dualarm.plots.FigureData` that collects what the
    figures need. The log is written to a temporary file beside ``out_path`` and renamed
    when complete, so an error in the input leaves no partial output. Chunks are written
    in a thread of their own while the next is computed; memory is that of at most four
    chunks (plus ``figures``' curves).
    """
    from dualarm.logs import LogFileWriter, LogSystem

    acc = Summary(threshold=(system.system if isinstance(system, LogSystem)
                             else system).threshold)
    writer = None
    behind = None
    tmp = None
    try:
        for res in replay_stream(source, system, policy, degrees=degrees,
                                 fault_hold=fault_hold):
            if out_path is not None and writer is None:
                # the output records what each chunk records: the system and the monitor
                # settings that judged its rows (replay_stream)
                tmp = out_path.with_name(f".{out_path.stem}.partial{out_path.suffix}")
                writer = LogFileWriter(tmp, extra_columns=tuple(res.extra), system=res.system,
                                       overwrite=True)   # its own temporary file
                behind = _WriteBehind(writer.write)
            if behind is not None:
                behind.put(res)
            acc.add(res)
            if figures is not None:
                figures.add(res)
            if progress is not None:
                progress(acc.rows)
        if writer is not None:
            behind.close()
            writer.close()
            tmp.replace(out_path)
    except BaseException:
        if behind is not None:
            try:
                behind.close()
            except BaseException:  # the error being raised is the one to report
                pass
        if writer is not None:
            writer.abort()
        raise
    return acc.result()
