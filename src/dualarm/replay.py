"""Replay recorded joint logs: key points, distances, states, stiffness, figures.

``replay(log, system)`` computes, for every row of a log that has at least ``t`` and the
14 joint angles, what the monitor would have said: key points B..E of both arms (O_base),
d, dc, the closest pair, the state and the commanded stiffness under a policy
(:meth:`dualarm.monitor.CollisionMonitor.run`, the same compiled loop as the live monitor).
Rows that cannot be judged (NaN, out-of-limit angles, time not increasing) become faults;
they never raise. Forces and extra columns of the input are kept.

Command line (registered into ``dualarm`` by :func:`register`)::

    dualarm replay LOG --out DIR [--degrees] [--config FILE] [--policy P] [--no-plots]
    dualarm plot LOG --out DIR [--config FILE] [--prefix P] [--title T]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the command line imports this module: keep numba out until a command runs
    from dualarm.logs import Log
    from dualarm.monitor import CollisionMonitor, StiffnessPolicy
    from dualarm.system import DualArmSystem

__all__ = ["DC_BIN_EDGES", "Summary", "register", "replay", "replay_stream",
           "summarize"]

#: Rows per chunk of ``dualarm replay`` (memory about 1 KB per row of a chunk).
CHUNK_ROWS = 16_384
#: Inputs at least this long print phase timings to stderr.
PROGRESS_ROWS = 100_000


def _key_points(system: DualArmSystem, q: np.ndarray, side: str) -> np.ndarray:
    """Key points B..E, (n, 4, 3) m, NaN for rows with non-finite angles."""
    n = q.shape[0]
    out = np.full((n, 4, 3), np.nan)
    ok = np.isfinite(q).all(axis=1)
    if ok.any():
        rows = q if ok.all() else q[ok]
        kp = system.kernel.key_points(side, rows)
        if ok.all():
            out = np.ascontiguousarray(kp[:, 1:])
        else:
            out[ok] = kp[:, 1:]
    return out


def _replay_chunk(log: Log, mon: CollisionMonitor, system: DualArmSystem, degrees: bool
                  ) -> Log:
    """One chunk through the monitor (continuing its state): the full log of those rows."""
    from dualarm.logs import LOG_COLUMNS, Log

    log.validate()
    n = len(log)
    t = np.ascontiguousarray(log.t, dtype=np.float64)
    ql = np.ascontiguousarray(log.q_left, dtype=np.float64)
    qr = np.ascontiguousarray(log.q_right, dtype=np.float64)
    if degrees:
        ql = np.radians(ql)
        qr = np.radians(qr)
    tr = mon.run(t, ql, qr)
    out = Log.empty(n)
    out.t = t.copy()
    out.q_left = ql if degrees else ql.copy()
    out.q_right = qr if degrees else qr.copy()
    out.key_left = _key_points(system, ql, "left")
    out.key_right = _key_points(system, qr, "right")
    out.force_left = np.asarray(log.force_left, dtype=np.float64).copy()
    out.force_right = np.asarray(log.force_right, dtype=np.float64).copy()
    out.d = tr.distance
    out.dc = tr.clearance
    out.pair = np.ascontiguousarray(tr.pair, dtype=np.int64)
    out.state = tr.state_names
    out.stiffness_left = tr.stiffness_left
    out.stiffness_right = tr.stiffness_right
    out.threshold = np.asarray(tr.threshold, dtype=np.float64)
    out.repulsion_left = np.asarray(tr.force_left, dtype=np.float64)
    out.repulsion_right = np.asarray(tr.force_right, dtype=np.float64)
    fault = tr.fault_names
    if "fault" in log.present and n:
        # a live row whose arm was missing or stale was logged with empty angles: it keeps
        # that reason (the upstream fault) instead of nonfinite_*
        rec = np.asarray(log.fault, dtype=object)
        nonfinite = (fault == "nonfinite_left") | (fault == "nonfinite_right")
        for side, q in (("left", ql), ("right", qr)):
            for reason in (f"missing_{side}", f"stale_{side}"):
                m = nonfinite & (rec == reason)
                if m.any():
                    m &= np.isnan(q).all(axis=1)
                    fault[m] = reason
    out.fault = fault
    out.extra = {c: np.asarray(v, dtype=object) for c, v in log.extra.items()}
    out.present = LOG_COLUMNS + tuple(out.extra)
    return out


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
                  policy: str | StiffnessPolicy = "paper", *, degrees: bool = False
                  ) -> Iterator[Log]:
    """:func:`replay` chunk by chunk: yields one computed Log per input chunk.

    ``chunks`` is any input source: an iterable of :class:`Log` chunks (e.g.
    :func:`dualarm.logs.open_log`) or of tuples ``(t, q_left, q_right[, fault])``
    ((n,) s, (n, 7) rad or degrees, (n, 7), (n,) str). One monitor runs across the
    chunks, so the rows are exactly those of ``replay`` of the whole log, and memory is
    that of one chunk whatever the length.
    """
    from dualarm.monitor import CollisionMonitor
    from dualarm.system import DualArmSystem

    if not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem, got "
                         f"{type(system).__name__}")
    mon = CollisionMonitor(system, policy)
    for chunk in chunks:
        yield _replay_chunk(_as_chunk(chunk), mon, system, degrees)


def replay(log: Log, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
           degrees: bool = False) -> Log:
    """What the monitor computes for a recorded log, row by row.

    Parameters
    ----------
    log : Log
        n rows with ``t`` (n,) s and ``q_left``, ``q_right`` (n, 7) (rad, or degrees with
        ``degrees=True``). Other fields are ignored except forces and extra columns, which
        are kept, and a recorded ``missing_*`` or ``stale_*`` fault of a row whose angles
        are all empty, which stays that fault (instead of ``nonfinite_left/right``).
    system : DualArmSystem
    policy : a name in dualarm.monitor.POLICIES or a StiffnessPolicy
    degrees : bool
        The joint angles of ``log`` are in degrees (converted once, here).

    Returns
    -------
    Log
        A new log with every schema column: t (s), q (rad), key points B..E (n, 4, 3) m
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
    (out,) = replay_stream([log], system, policy, degrees=degrees)
    return out


#: Edges of the dc histogram of :class:`Summary` (m): 1 cm bins from -0.5 to 2.0 m;
#: values outside fall into the first / last bin.
DC_BIN_EDGES = np.round(np.arange(-50, 201) * 0.01, 2)
#: A log whose rows fault on joint limits more often than this is probably in degrees.
DEGREES_SUSPECT_FRACTION = 0.5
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
    with its time (s) and pair, the time below df (s; rows with dc < df, each lasting
    until the next row's time, gaps capped at MAX_GAP_S; needs ``threshold``), near misses
    (one per detection episode: its start time, smallest dc and that row's pair), a dc
    histogram over
    ``DC_BIN_EDGES`` and whether the log is probably in degrees (most rows fault on limits).
    """

    def __init__(self, *, threshold: float | None = None) -> None:
        self.threshold = math.nan if threshold is None else float(threshold)
        self.rows = self.detected_rows = self.stop_rows = self.fault_rows = self.limit_rows = 0
        self.faults: Counter = Counter()
        self.first_detection_t = math.nan
        self.min_dc = math.nan
        self.min_dc_t = math.nan
        self.min_dc_pair = ""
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
            a = a[np.isfinite(a)]
            if a.size:
                self.max_abs_q = max(self.max_abs_q, float(a.max()))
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
        res = {"rows": self.rows, "detected_rows": self.detected_rows,
               "stop_rows": self.stop_rows,
               "detections": len(misses), "fault_rows": self.fault_rows,
               "faults": dict(sorted(self.faults.items())),
               "first_detection_t": self.first_detection_t,
               "min_dc": self.min_dc, "min_dc_t": self.min_dc_t,
               "min_dc_pair": self.min_dc_pair,
               "time_below_df_s": self.below_ns / 1e9 if math.isfinite(self.threshold)
               else math.nan,
               "limit_fault_rows": self.limit_rows,
               "probably_degrees": self.rows > 0
               and self.limit_rows > DEGREES_SUSPECT_FRACTION * self.rows,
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


# ------------------------------------------------------------------------ command line
class _Phases:
    """Phase timings on stderr for long inputs (cheap: one line per phase)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.times: dict[str, float] = {}
        self._progressed = False

    def done(self, name: str, detail: str = "") -> None:
        if self._progressed:
            print(file=sys.stderr)
            self._progressed = False
        now = time.perf_counter()
        self.times[name] = now - self.t0
        if self.enabled:
            print(f"  {name:<8} {now - self.t0:6.2f} s  {detail}", file=sys.stderr, flush=True)
        self.t0 = now

    def row_progress(self):
        """A callback printing the rows done so far on a terminal's stderr (or None)."""
        if not (self.enabled and sys.stderr.isatty()):
            return None

        def cb(done: int) -> None:
            self._progressed = True
            print(f"\r  replay   {done:,} rows", end="", file=sys.stderr, flush=True)
        return cb


def policy_arg(args, cfg) -> StiffnessPolicy:
    """The policy of ``--policy`` / ``--config``'s [monitor] table (CLI helper)."""
    from dualarm.cli import CLIError
    from dualarm.monitor import StiffnessPolicy

    table = dict(cfg.sections.get("monitor", {}))
    if args.policy:
        table.pop("kind", None)
        table["policy"] = args.policy
    try:
        return StiffnessPolicy.from_dict(table) if table else StiffnessPolicy()
    except (TypeError, ValueError) as exc:
        raise CLIError(f"[monitor]: {exc}") from exc


def _log_source(path: str, *, chunk_rows: int):
    """The input source of ``dualarm replay``: a LogReader (CSV or Parquet) yielding
    Log chunks. Another source (e.g. a bag) yields Log chunks or (t, q_left, q_right,
    fault) tuples the same way."""
    from dualarm.cli import CLIError
    from dualarm.logs import LogFormatError, open_log

    try:
        return open_log(path, chunk_rows=chunk_rows)
    except LogFormatError as exc:
        raise CLIError(str(exc)) from exc
    except ImportError as exc:
        raise CLIError(str(exc)) from exc


def run_replay(source: Iterable, out_path: Path | None, system: DualArmSystem,
               policy: str | StiffnessPolicy = "paper", *, degrees: bool = False,
               figures=None, progress=None) -> dict:
    """Replay a source chunk by chunk into ``out_path`` (CSV or Parquet by its name; None:
    no log) and return its :class:`Summary` result.

    ``figures``, if given, is a :class:`dualarm.plots.FigureData` that collects what the
    figures need. The log is written to a temporary file beside ``out_path`` and renamed
    when complete, so an error in the input leaves no partial output. Memory is that of
    one chunk (plus ``figures``' curves).
    """
    from dualarm.logs import LogFileWriter

    acc = Summary(threshold=system.threshold)
    writer = None
    tmp = None
    try:
        for res in replay_stream(source, system, policy, degrees=degrees):
            if out_path is not None and writer is None:
                tmp = out_path.with_name(f".{out_path.stem}.partial{out_path.suffix}")
                writer = LogFileWriter(tmp, extra_columns=tuple(res.extra))
            if writer is not None:
                writer.write(res)
            acc.add(res)
            if figures is not None:
                figures.add(res)
            if progress is not None:
                progress(acc.rows)
        if writer is not None:
            writer.close()
            tmp.replace(out_path)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    return acc.result()


def _cmd_replay(args: argparse.Namespace) -> int:
    from dualarm.cli import CLIError, check_out_dir, load_system_arg, preset_arg
    from dualarm.logs import LogFormatError

    cfg = load_system_arg(args.config, preset=preset_arg(args))
    policy = policy_arg(args, cfg)
    out_dir = check_out_dir(args.out)
    try:
        size = Path(args.log).stat().st_size
    except OSError as exc:
        raise CLIError(f"cannot read log {args.log}: {exc.strerror}") from exc
    if args.left_topic is not None or args.right_topic is not None:  # a ROS 2 bag
        from dualarm.bags import bag_source_args

        source = bag_source_args(args, cfg.system)
    else:
        source = _log_source(args.log, chunk_rows=args.chunk_rows)
    fmt = args.format or getattr(source, "format", "csv")  # a non-log source: CSV
    out = out_dir / f"replay.{fmt}"
    if out.exists():  # a log is never overwritten (the same rule as monitor --log)
        raise CLIError(f"{out} exists; a log is never overwritten: choose another --out or "
                       "remove it")
    ph = _Phases(enabled=size > 20_000_000
                 or (getattr(source, "num_rows", None) or 0) >= PROGRESS_ROWS)
    figures = None
    if not args.no_plots:
        from dualarm.plots import FigureData

        figures = FigureData()
    try:
        s = run_replay(source, out, cfg.system, policy, degrees=args.degrees,
                       figures=figures, progress=ph.row_progress())
    except LogFormatError as exc:
        raise CLIError(str(exc)) from exc
    except ImportError as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot write {out}: {exc.strerror}") from exc
    if s["rows"] == 0:
        out.unlink(missing_ok=True)
        raise CLIError(f"{args.log}: no rows after the header")
    ph.done("replay", f"{s['rows']} rows read, computed and written to {out}")
    written = [out]
    if figures is not None:
        try:
            written += figures.write(out_dir, system=cfg.system, title=Path(args.log).stem)
        except ImportError as exc:
            raise CLIError(str(exc)) from exc
        except OSError as exc:
            raise CLIError(f"cannot write the figures into {out_dir}: {exc.strerror}") from exc
        ph.done("figures", ", ".join(p.name for p in written[1:]))
    _print_summary(s, cfg.system, policy, args.log, degrees=args.degrees)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def fmt_time(t: float) -> str:
    """A time in s for messages: 3 decimals, or 6 significant digits when huge."""
    if not math.isfinite(t):
        return str(t)
    return f"{t:.3f}" if abs(t) < 1e9 else f"{t:.6g}"


def _print_summary(s: dict, system: DualArmSystem, policy: StiffnessPolicy, src, *,
                   degrees: bool = False) -> None:
    span = (f" (t = {fmt_time(s['t_start'])} .. {fmt_time(s['t_end'])} s)" if "t_start" in s
            and math.isfinite(s["t_start"]) else "")
    print(f"replayed {s['rows']} rows{span} from {src}")
    print(f"policy {policy.kind}, df = {system.threshold:.3f} m, K = {policy.k_safe:g} / "
          f"{policy.k_stiff:g} N/m")
    if s["detections"]:
        rows = (f"{s['detected_rows']} rows" if not s["stop_rows"] else
                f"{s['detected_rows']} rows detected, {s['stop_rows']} rows protective stop")
        print(f"detections: {s['detections']} ({rows}), first at "
              f"t = {fmt_time(s['first_detection_t'])} s; "
              f"{s['time_below_df_s']:.3f} s below df")
    else:
        print("detections: none")
    if s["fault_rows"]:
        by = ", ".join(f"{k or 'unknown'}: {v}" for k, v in s["faults"].items())
        print(f"faults: {s['fault_rows']} rows ({by})")
    else:
        print("faults: none")
    if s["probably_degrees"]:
        hint = ("the angles may be in another unit or the wrong arm model" if degrees else
                "the log is probably in degrees: replay it with --degrees")
        print(f"note: {s['limit_fault_rows']} of {s['rows']} rows fault on joint limits; "
              f"{hint}")
    if degrees and s["rows"] and s["max_abs_q"] < RADIANS_SUSPECT_MAX:
        print(f"note: every joint angle is within ±{math.degrees(RADIANS_SUSPECT_MAX):.1f}° "
              "after --degrees: the log is probably in radians; replay it without --degrees")
    if math.isfinite(s["min_dc"]):
        print(f"min dc = {s['min_dc']:.4f} m at t = {fmt_time(s['min_dc_t'])} s "
              f"(pair {s['min_dc_pair'] or '?'}; rows that are not faults)")
    else:
        print("min dc: no row could be judged (every row is a fault)")


def _cmd_plot(args: argparse.Namespace) -> int:
    from dualarm.cli import CLIError, load_system_arg, preset_arg
    from dualarm.logs import LogFormatError, read_log

    cfg = load_system_arg(args.config, preset=preset_arg(args))
    try:
        log = read_log(args.log, required=("t", "dc"))
    except LogFormatError as exc:
        msg = str(exc)
        if "missing required column" in msg and "'dc'" in msg:
            msg += "; run `dualarm replay` on a joint log first"
        raise CLIError(msg) from exc
    if len(log) == 0:
        raise CLIError(f"{args.log}: no rows after the header")
    from dualarm.plots import write_figures

    try:
        paths = write_figures(log, args.out, system=cfg.system,
                              title=args.title if args.title is not None else Path(args.log).stem,
                              prefix=args.prefix)
    except (ImportError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot write the figures into {args.out}: {exc.strerror}") from exc
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def register(subparsers) -> None:
    """Add the ``replay`` and ``plot`` commands to the ``dualarm`` command line."""
    from dualarm._names import POLICIES
    from dualarm.cli import add_preset_arg, positive_int_arg
    from dualarm.presets import SAFETY_PRESET

    r = subparsers.add_parser(
        "replay", help="replay a recorded joint log: distances, states, stiffness, figures",
        description="Read a CSV or Parquet log with at least t, q_left_1..7, q_right_1..7 "
                    "(rad unless --degrees), compute key points, d, dc, the closest pair, "
                    "the state and the commanded stiffness for every row, chunk by chunk, "
                    "write DIR/replay.csv (or .parquet) in the full log format "
                    "(docs/logs.md) and the figures.")
    r.add_argument("log", metavar="LOG", help="CSV or Parquet log (see docs/logs.md)")
    r.add_argument("--out", required=True, metavar="DIR", help="output directory")
    r.add_argument("--degrees", action="store_true", help="joint angles are in degrees")
    r.add_argument("--config", metavar="FILE", help="TOML system description "
                   "(default: --preset); its [monitor] table sets the policy")
    add_preset_arg(r, default=SAFETY_PRESET)
    r.add_argument("--policy", choices=POLICIES, default=None,
                   help="stiffness policy (default: [monitor] of --config, else paper)")
    r.add_argument("--no-plots", action="store_true", help="write only the replayed log")
    r.add_argument("--format", choices=("csv", "parquet"), default=None,
                   help="format of DIR/replay.<format> (default: the input's)")
    r.add_argument("--chunk-rows", type=positive_int_arg, default=CHUNK_ROWS, metavar="N",
                   help="rows per chunk (memory is about 1 KB per row of a chunk)")
    from dualarm.bags import add_bag_arguments  # --left-topic, --right-topic, ...

    add_bag_arguments(r)
    r.set_defaults(func=_cmd_replay)

    p = subparsers.add_parser(
        "plot", help="figures of a full log (model in 3D, distance, force)",
        description="Write model3d.png, distance.png and force.png of a full log (with at "
                    "least t and dc, e.g. from `dualarm replay` or `dualarm simulate`).")
    p.add_argument("log", metavar="LOG", help="CSV or Parquet log with t and dc")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--config", metavar="FILE", help="TOML system description (df, bases)")
    add_preset_arg(p, default=SAFETY_PRESET)
    p.add_argument("--prefix", default="", help="file name prefix, e.g. motion_I_")
    p.add_argument("--title", default=None, help="figure title (default: the log's name)")
    p.set_defaults(func=_cmd_plot)

