"""Fleet analysis: many session logs at once, on Dask (docs/guides/fleet.md).

``analyze(paths, out_dir)`` summarises every session log (CSV or Parquet, files,
directories or glob patterns) with the same streaming code as ``dualarm replay``
(:func:`dualarm.analysis.replay.replay_stream` and
:class:`dualarm.analysis.replay.Summary`): a joint-only log is replayed first; a full log
(with ``dc`` and ``state``, e.g. from ``dualarm replay``, ``simulate`` or the service) is
summarised as recorded when it records the system and settings it is judged with, else
replayed. Each session is judged with the system its log records (the default preset
when it records none); ``system=`` judges every session with one system instead. One Dask task
per session, on a local cluster of worker processes by default or on a running ``dask.distributed``
scheduler; each task reads its log chunk by chunk, so a worker's memory does not grow with
the length of a session. A session that cannot be read is reported by name (its error in
the ``error`` column) and the others go on.

Writes into ``out_dir``:

``sessions.parquet``, ``sessions.md``
    One row per session: session, path, rows, min_dc_m, min_dc_t_s, min_dc_pair,
    min_dc_link_pair (a per-link system's closest links, else ""), time_below_df_s,
    detections, detected_rows, stop_rows, faults (fault rows), faults_by_reason (JSON),
    probably_degrees, replayed, system (the system judged with, e.g. "preset iiwa7-covered
    (sha256 ...)"), error.
``fleet.md``
    Totals: time below df, detections, near misses per closest pair, minimum dc (and the
    distribution of the sessions' minima), faults by reason, failed sessions.
``dc_histograms.png``, ``near_misses.png``
    The dc histogram of each session (one row of a heat map per session) and the near
    misses over the sessions (count per session, and each one's time and smallest dc).

Command line (registered into ``dualarm`` by :func:`register`)::

    dualarm analyze PATHS... --out DIR [--scheduler ADDRESS] [--workers N] [--degrees]
                             [--config FILE] [--policy P] [--no-figures]
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm._files import write_text
from dualarm._optional import require

if TYPE_CHECKING:
    from dualarm.monitor import StiffnessPolicy

__all__ = ["LOG_SUFFIXES", "REPORT_NAMES", "SESSION_COLUMNS", "analyze", "analyze_session",
           "code_identity", "expand_paths", "repeated_paths", "session_doubts", "unjudged",
           "worker_environ"]


def unjudged(row: dict) -> bool:
    """A session row (of :func:`analyze`) that was read but has no judged row: every row a
    fault, so it has no verdict (its counts are null)."""
    return not row["error"] and bool(row["rows"]) and row["faults"] == row["rows"]


def session_doubts(row: dict) -> list[str]:
    """Why a session row (of :func:`analyze`) that was read has no verdict or one in doubt,
    one phrase each ([] for a session judged as it should be; a session not read has its
    ``error``): every row a fault; most rows faulting on joint limits (angles in degrees,
    or of another robot than the one judged); every angle tiny after ``degrees`` (a log in
    radians). ``dualarm analyze`` names each such session and exits with status 1."""
    if row["error"]:
        return []
    out = []
    if unjudged(row):
        out.append("every row is a fault: nothing was judged")
    if row["probably_degrees"]:
        out.append("most rows fault on joint limits, angles beyond ±2π rad: probably in "
                   "degrees (analyze it with --degrees)")
    if row["probably_other_robot"]:
        out.append("most rows fault on joint limits, every angle within ±2π rad: probably "
                   "of another robot than the one judged (analyze it with that robot's "
                   "--config or --preset)")
    if row["probably_radians"]:
        out.append("every joint angle is within ±6.3° after --degrees: probably in radians "
                   "(analyze it without --degrees)")
    return out


def worker_environ(workers: int, *, cpus: int | None = None) -> dict[str, int]:
    """The environment of the local cluster's worker processes (one thread each), on top
    of Dask's own (``distributed.nanny.pre-spawn-environ``).

    Dask sets ``MALLOC_TRIM_THRESHOLD_``, which also fixes glibc's mmap threshold at 128
    KiB: every chunk's arrays are then mapped and page-faulted afresh, and a session of
    10^6 rows took 1.8 s instead of 0.75 s in a worker. ``MALLOC_MMAP_THRESHOLD_`` = 64 MiB
    keeps them on the heap, reused. ``NUMBA_NUM_THREADS`` shares the CPUs (``cpus``,
    default this process's) among the ``workers``, so the workers' batch kernels do not
    run more threads than there are CPUs. Workers of a cluster started elsewhere
    (``scheduler=``) should be started with the same variables.
    """
    if cpus is None:
        try:
            cpus = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cpus = os.cpu_count() or 1
    return {"MALLOC_MMAP_THRESHOLD_": 64 << 20,
            "NUMBA_NUM_THREADS": max(1, int(cpus) // max(1, int(workers)))}

#: File name endings taken from a directory.
LOG_SUFFIXES = (".csv", ".parquet", ".pq")
#: Columns of sessions.parquet / sessions.md. A session with no verdict (not read, or every
#: row a fault) has null counts (detections, detected_rows, stop_rows, time_below_df_s;
#: faults too when not read), never 0.
SESSION_COLUMNS = ("session", "path", "rows", "min_dc_m", "min_dc_t_s", "min_dc_pair",
                   "min_dc_link_pair", "time_below_df_s", "detections", "detected_rows",
                   "stop_rows", "faults", "faults_by_reason", "probably_degrees",
                   "probably_other_robot", "probably_radians", "replayed", "policy",
                   "fault_hold_s", "system", "error")


def _need_dask():
    require("dask", extra="fleet", what="dualarm analyze", package="Dask")
    return require("distributed", extra="fleet", what="dualarm analyze", package="Dask")


def _expand(paths: list[str]) -> tuple[list[Path], list[Path]]:
    """(the session logs, the paths left out as naming a file already taken)."""
    out: list[Path] = []
    repeated: list[Path] = []
    seen: set[str] = set()
    for p in paths:
        path = Path(p)
        if path.is_dir():
            found = sorted(q for q in path.iterdir()
                           if q.is_file() and q.suffix.lower() in LOG_SUFFIXES)
        elif any(ch in str(p) for ch in "*?["):
            found = sorted(Path(q) for q in glob.glob(str(p), recursive=True)
                           if Path(q).is_file() and Path(q).suffix.lower() in LOG_SUFFIXES)
        else:
            found = [path]
        for q in found:
            key = os.path.realpath(q)   # the file, however it is named (./a, a link to it)
            if key in seen:
                repeated.append(q)
            else:
                seen.add(key)
                out.append(q)
    return out, repeated


def expand_paths(paths: list[str]) -> list[Path]:
    """Session logs from files, directories (their *.csv, *.parquet, *.pq, sorted) and glob
    patterns (the files they match with those endings), in the order given, each file
    once however it is named (a relative and an absolute path, a symbolic link to it). A
    file name that matches nothing is kept (its session then reports that it cannot be
    read)."""
    return _expand(paths)[0]


def repeated_paths(paths: list[str]) -> list[Path]:
    """The paths :func:`expand_paths` leaves out because they name a file already taken."""
    return _expand(paths)[1]


def _session_names(paths: list[Path]) -> list[str]:
    """A unique name per session: the file stem, where two are equal the file name, then
    the parent folders one by one (``s1``; ``empty.csv`` / ``empty.parquet``;
    ``jan/p1/s1`` / ``feb/p1/s1``)."""
    def levels(p: Path) -> list[str]:
        parts = Path(os.path.abspath(p)).parts
        out = []
        for depth in range(len(parts)):
            head = "/".join(parts[len(parts) - 1 - depth:-1])
            for last in (Path(parts[-1]).stem, parts[-1]):
                out.append(f"{head}/{last}" if head else last)
        return out

    cands = [levels(p) for p in paths]
    level = [0] * len(paths)
    while True:
        names = [c[min(k, len(c) - 1)] for c, k in zip(cands, level, strict=True)]
        counts = Counter(names)
        clash = [i for i, n in enumerate(names)
                 if counts[n] > 1 and level[i] < len(cands[i]) - 1]
        if not clash:
            return names
        for i in clash:
            level[i] += 1


def _session_system(given, recorded):
    """(the LogSystem a session is judged with, a note where it is not the recorded one)."""
    from dualarm.logs import log_system

    if given is None:
        if recorded is not None:
            return recorded, ""
        from dualarm.geometry.presets import DEFAULT_PRESET, preset

        return (log_system(preset(DEFAULT_PRESET).system, name=DEFAULT_PRESET),
                "records no system: judged with the default preset")
    if recorded is None:
        return given, "records no system"
    diffs = recorded.differences(given)
    if not diffs:
        return given, ""
    return given, (f"records {recorded.label}; judged with the given system: they differ "
                   f"in {', '.join(diffs)}")


def analyze_session(path: str | os.PathLike, system=None,
                    policy: str | StiffnessPolicy | None = None, *, degrees: bool = False,
                    fault_hold: float | None = None, chunk_rows: int = 65_536) -> dict:
    """The :class:`dualarm.analysis.replay.Summary` of one session log, streamed.

    ``system``: None (the system the log records, else
    dualarm.geometry.presets.DEFAULT_PRESET), or a DualArmSystem / dualarm.logs.LogSystem
    for every log. A log with ``dc`` and ``state`` columns is summarised as recorded when
    it records the system it is judged with and no ``policy``, ``fault_hold`` or
    ``degrees`` is given; otherwise (it records no system, or another one, or one of them)
    it is replayed from its joint angles, as a joint-only log is, with the system and
    ``policy`` (angles in degrees with ``degrees``); ``policy`` None: the policy the log records
    (:attr:`dualarm.logs.LogSystem.monitor`), else "paper"; a name (str): that kind with
    the parameters the log records (:meth:`StiffnessPolicy.with_kind`), else the defaults;
    ``fault_hold`` (s) None: the
    one the log records, else 0 (the rules of ``dualarm replay``). Never
    raises for a bad log: the result then holds ``error`` (one line naming the file) and
    zero rows. The result also holds ``system`` (the label of the
    system judged with), ``threshold`` (its df, m), ``system_note`` (where it is not the
    recorded one, or the log records none), ``system_differs`` (the log records another
    system), ``policy`` (the policy a replayed log was judged with; "" for a log
    summarised as recorded) and ``warnings`` (what the reader left out, e.g. a cut last
    line).
    """
    from dualarm.analysis.replay import (
        RADIANS_SUSPECT_MAX,
        Summary,
        replay_reason,
        replay_stream,
    )
    from dualarm.logs import LogFormatError, as_log_system, open_log
    from dualarm.monitor import settings_from_record

    given = as_log_system(system)
    res: dict = {"path": str(path), "error": "", "replayed": False,
                 "system": given.label if given is not None else "", "system_note": "",
                 "system_differs": False, "policy": "", "warnings": []}
    threshold = given.system.threshold if given is not None else math.nan
    try:
        reader = open_log(path, required=("t",), chunk_rows=chunk_rows)
        judge, note = _session_system(given, reader.system)
        threshold = judge.system.threshold
        res.update(system=judge.label, system_note=note, threshold=threshold,
                   system_differs=reader.system is not None and judge is not reader.system
                   and judge.digest != reader.system.digest)
        full = "dc" in reader.columns and "state" in reader.columns
        if full and replay_reason(reader.system, judge, policy=policy is not None,
                                  fault_hold=fault_hold is not None, degrees=degrees):
            # its rows are not the verdicts of the system and settings it is judged with:
            # its recorded dc and states would be credited to them; replay it
            full = False
        if full:
            # a schema log whose rows were never judged (empty state, e.g. write_log of a
            # joint log) is replayed like a joint-only log, not summarised as "no
            # detections"; a log judged only in part is an error for that session
            first = next(iter(open_log(path, required=("t",), chunk_rows=chunk_rows)), None)
            if first is not None and len(first) and np.all(first.state == ""):
                full = False
        if not full:
            reader = open_log(path, chunk_rows=chunk_rows)  # needs the joint angles
        rec = reader.system   # the settings the log records, else paper without a hold
        try:
            recorded = (settings_from_record(rec.monitor) if rec is not None
                        and rec.monitor is not None and not full else ("paper", 0.0))
        except ValueError as exc:   # the words of dualarm replay
            raise ValueError(f"{path}: the recorded monitor settings: {exc}") from None
        pol = recorded[0] if policy is None else policy
        if isinstance(policy, str):   # a kind over the recorded parameters
            from dualarm.monitor import StiffnessPolicy

            base = recorded[0]
            pol = (base.with_kind(policy) if isinstance(base, StiffnessPolicy)
                   else StiffnessPolicy(kind=policy))
        hold = recorded[1] if fault_hold is None else float(fault_hold)
        if not full:
            res["policy"] = pol if isinstance(pol, str) else pol.kind
            res["fault_hold"] = hold
        chunks = iter(reader) if full else replay_stream(reader, judge, pol,
                                                         degrees=degrees, fault_hold=hold,
                                                         key_points=False)
        acc = Summary(threshold=threshold)
        for chunk in chunks:
            if full and np.any(chunk.state == ""):
                raise ValueError(f"{path}: {int(np.count_nonzero(chunk.state == ''))} rows "
                                 "have no state although others were judged: replay the "
                                 "log (dualarm replay) or give it as joint angles only")
            if full:   # a verdict other than fault needs the dc it was made on
                dc = np.asarray(chunk.dc)
                odd = (chunk.state != "fault") & ~np.isfinite(dc)
                if np.any(odd):
                    raise ValueError(f"{path}: {int(np.count_nonzero(odd))} rows have a state "
                                     "other than fault and no finite dc (a damaged log): "
                                     "replay it from its joint angles (dualarm replay)")
                # every policy detects while dc < the df in effect: "safe" there is no
                # verdict the monitor gave (an edited or damaged log)
                df = np.asarray(chunk.threshold)
                df = np.where(np.isfinite(df), df, threshold)
                bad = (chunk.state == "safe") & (dc < df)
                if np.any(bad):
                    raise ValueError(f"{path}: {int(np.count_nonzero(bad))} rows say safe with "
                                     "dc below the df in effect (no policy does that: an "
                                     "edited or damaged log): replay it from its joint "
                                     "angles (dualarm replay)")
            acc.add(chunk)
        if acc.rows == 0:   # as dualarm replay refuses it: nothing to judge
            raise ValueError(f"{path}: no rows after the header")
        res.update(acc.result(), replayed=not full, warnings=list(reader.warnings))
        # angles converted from degrees that are all tiny: a log in radians
        res["probably_radians"] = bool(degrees and not full and res["rows"]
                                       and res["max_abs_q"] < RADIANS_SUSPECT_MAX)
    except (LogFormatError, ImportError, ValueError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if str(path) not in msg:
            msg = f"{path}: {msg}"
        res.update(Summary(threshold=threshold).result(), error=msg, threshold=threshold)
    return res


def _row(name: str, r: dict) -> dict:
    verdict = not r["error"] and int(r["rows"]) > int(r["fault_rows"])

    def count(v, kind=int):   # no verdict: null, never a 0 that reads as "none"
        return kind(v) if verdict else None

    return {"session": name, "path": r["path"], "rows": int(r["rows"]),
            "min_dc_m": float(r["min_dc"]), "min_dc_t_s": float(r["min_dc_t"]),
            "min_dc_pair": r["min_dc_pair"],
            "min_dc_link_pair": r.get("min_dc_link_pair", ""),
            "time_below_df_s": count(r["time_below_df_s"], float),
            "detections": count(r["detections"]), "detected_rows": count(r["detected_rows"]),
            "stop_rows": count(r["stop_rows"]),
            "faults": None if r["error"] else int(r["fault_rows"]),
            "faults_by_reason": json.dumps(r["faults"]),
            "probably_degrees": bool(r["probably_degrees"]),
            "probably_other_robot": bool(r.get("probably_other_robot", False)),
            "probably_radians": bool(r.get("probably_radians", False)),
            "replayed": bool(r["replayed"]),
            "policy": r.get("policy", ""),
            "fault_hold_s": r.get("fault_hold") if r.get("policy") else None,
            "system": r.get("system", ""), "system_note": r.get("system_note", ""),
            "system_differs": bool(r.get("system_differs", False)),
            "warnings": list(r.get("warnings", ())), "error": r["error"]}


class _Progress:
    """Sessions done / total on stderr (one updating line on a terminal, else a line per
    10 % of the sessions). The sessions that could not be read are the caller's to list."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.rows = total, 0, 0
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self._next = 0.0

    def step(self, rows: int, name: str, error: str) -> None:
        self.done += 1
        self.rows += rows
        if not self.enabled:
            return
        frac = self.done / self.total
        dt = time.perf_counter() - self.t0
        line = (f"  analyze {self.done}/{self.total} sessions, {self.rows:,} rows, "
                f"{dt:.1f} s, {self.rows / max(dt, 1e-9):,.0f} rows/s")
        if self.tty:
            bar = "#" * int(30 * frac)
            print(f"\r  [{bar:<30}]{line}", end="\n" if self.done == self.total else "",
                  file=sys.stderr, flush=True)
        elif frac >= self._next or self.done == self.total:
            print(line, file=sys.stderr, flush=True)
            self._next = frac + 0.1


def _client(scheduler: str | None, workers: int | None, processes: bool):
    """(client, cluster or None). An unreachable scheduler: ConnectionError, one line."""
    distributed = _need_dask()
    if scheduler is not None:
        return _remote_client(distributed, scheduler), None
    import dask

    cpus = os.cpu_count() or 1
    n = int(workers) if workers else min(2, cpus)
    if n > cpus:   # more processes than CPUs: slower, not faster, and memory for each
        print(f"dualarm analyze: note: {n} workers on {cpus} CPUs; each worker is a process "
              "of one thread, so more than the CPUs only share them", file=sys.stderr,
              flush=True)
    environ = {f"distributed.nanny.pre-spawn-environ.{k}": v
               for k, v in worker_environ(n).items()}
    with dask.config.set({"distributed.worker.daemon": False,
                          "logging.distributed": "error", **environ}):
        # the cluster's HTTP server on a free port: two analyses on one machine do not
        # both want 8787
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1,
                                           processes=processes, dashboard_address=":0",
                                           silence_logs=50)
    return distributed.Client(cluster), cluster


#: What :func:`analyze` writes into its folder: the tables, then the figures.
REPORT_NAMES = ("sessions.parquet", "sessions.md", "fleet.md", "dc_histograms.png",
                "near_misses.png")

#: How long a scheduler may take to accept the client, and to have a worker, s.
CONNECT_TIMEOUT = 15.0
WORKER_TIMEOUT = 10.0


def _remote_client(distributed, scheduler: str):
    """A client of the running scheduler at ``scheduler`` with at least one worker; else
    ConnectionError, one line, within CONNECT_TIMEOUT + WORKER_TIMEOUT s (a port that
    accepts but is no scheduler, e.g. a web server, would hold the handshake forever:
    the client is made in a thread that is given up on)."""
    import threading

    if not str(scheduler).strip():
        raise ConnectionError("--scheduler is empty: give the scheduler's address "
                              "(tcp://HOST:8786), or leave it out for a local cluster")
    hostport = str(scheduler).strip().partition("://")[2] or str(scheduler).strip()
    if ":" in hostport:   # a port out of range is named, not waited for
        from dualarm._checks import split_hostport

        try:
            split_hostport(hostport, "the scheduler's address")
        except ValueError as exc:
            raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler}: "
                                  f"{exc}") from None
    box: dict = {}

    def connect() -> None:
        try:
            box["client"] = distributed.Client(scheduler, timeout="5s")
        except BaseException as exc:  # reported below, in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=connect, name="dualarm-connect", daemon=True)
    t.start()
    t.join(CONNECT_TIMEOUT)
    if t.is_alive():
        raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler}: nothing "
                              f"there answered as a scheduler within {CONNECT_TIMEOUT:g} s")
    exc = box.get("error")
    if exc is not None:
        if isinstance(exc, (MemoryError, ValueError, TypeError, UnicodeDecodeError)):
            # the handshake read bytes that are no Dask message (an HTTP server's reply
            # read as a frame length of exabytes): name that, not the decoder's words
            msg = (f"something answered there, but not as a Dask scheduler (its reply "
                   f"could not be read: {type(exc).__name__}): is it a web server or "
                   "another service?")
        else:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler}: "
                              f"{msg}") from None
    client = box["client"]
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
    except (TimeoutError, OSError) as exc:
        client.close()
        raise ConnectionError(f"the Dask scheduler at {scheduler} has no worker (waited "
                              f"{WORKER_TIMEOUT:g} s): start one with `dask worker "
                              f"{scheduler}`") from exc
    try:   # a worker with other dualarm code would judge by other rules
        theirs = client.run(code_identity)
    except Exception as exc:  # a worker without dualarm: its reason, one line
        client.close()
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConnectionError(f"the workers of {scheduler} cannot run dualarm: {why}"
                              ) from None
    other = sorted(w for w, ident in theirs.items() if ident != code_identity())
    if other:
        client.close()
        raise ConnectionError(f"{len(other)} of {len(theirs)} workers of {scheduler} run "
                              f"other dualarm code than this machine ({', '.join(other[:3])}"
                              f"{' ...' if len(other) > 3 else ''}): install the same "
                              "version on every machine and restart the workers")
    return client


def _scheduler_lost(exc: BaseException) -> bool:
    """A task's error that is the connection to the scheduler, not the task."""
    return (type(exc).__name__ in ("FutureCancelledError", "CancelledError",
                                   "CommClosedError")
            or "scheduler-connection-lost" in str(exc))


def code_identity() -> str:
    """SHA-256 (hex, 16 digits) of the dualarm package's Python files here: two machines
    with the same identity judge by the same code."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def analyze(paths: list[str], out_dir: str | os.PathLike, *, system=None,
            policy: str | StiffnessPolicy | None = None, degrees: bool = False,
            scheduler: str | None = None, workers: int | None = None,
            processes: bool = True, figures: bool = True, progress: bool = False,
            chunk_rows: int = 65_536, overwrite: bool = False,
            fault_hold: float | None = None) -> list[dict]:
    """Summarise many sessions on Dask and write the fleet reports into ``out_dir``.

    Parameters
    ----------
    paths : files, directories or glob patterns of CSV / Parquet session logs
    out_dir : directory, created if needed
    system : None (each session's recorded system, else the default preset), or a
        DualArmSystem / dualarm.logs.LogSystem for every session (see analyze_session)
    policy, degrees : as for ``dualarm replay``, for the sessions that are replayed (a
        joint-only log, a log judged with another system than recorded); policy None:
        each session's recorded policy, else "paper" (see analyze_session)
    fault_hold : s, for the sessions replayed; None: each session's recorded one, else 0
    scheduler : address of a running ``dask.distributed`` scheduler (e.g.
        "tcp://10.0.0.5:8786"); None: a local cluster of ``workers`` processes
        (``processes=False``: threads, for tests)
    figures : write dc_histograms.png and near_misses.png (needs matplotlib)
    progress : sessions done on stderr
    chunk_rows : rows a task reads at a time (memory per worker)
    overwrite : replace reports that exist in ``out_dir`` (else FileExistsError, before
        any work)

    Returns
    -------
    list of dict, one per session in the order of the paths (keys SESSION_COLUMNS).

    Raises
    ------
    ValueError
        No session log in ``paths``.
    ConnectionError
        The scheduler cannot be reached.
    ImportError
        Dask (``dualarm[fleet]``) or pyarrow is not installed.
    """
    out = Path(out_dir)
    # the report's own sessions.parquet in a folder read as sessions is no session
    own = {os.path.realpath(out / n) for n in REPORT_NAMES}
    files = [f for f in expand_paths(list(paths)) if os.path.realpath(f) not in own]
    if not files:
        raise ValueError(f"no session log in {' '.join(map(str, paths))} (a folder is read "
                         "one level deep: 'DIR/**/*.parquet' reads its subfolders)")
    there = [out / n for n in REPORT_NAMES[: None if figures else 3] if (out / n).exists()]
    if there and not overwrite:
        raise FileExistsError(f"{', '.join(map(str, there))} exist; reports are never "
                              "overwritten unless `overwrite=True`")
    _need_dask()
    require("pyarrow", extra="fleet", what="dualarm analyze")
    from dualarm.logs import as_log_system

    system = as_log_system(system)
    names = _session_names(files)
    out.mkdir(parents=True, exist_ok=True)
    client, cluster = _client(scheduler, workers, processes)
    bar = _Progress(len(files), progress)
    results: list[dict | None] = [None] * len(files)
    try:
        from distributed import as_completed

        # absolute paths: a worker runs in a folder of its own, maybe on another machine
        futures = client.map(analyze_session, [os.path.abspath(f) for f in files],
                             system=system, policy=policy, degrees=degrees,
                             fault_hold=fault_hold, chunk_rows=chunk_rows, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                r = fut.result()
            except Exception as exc:  # a worker lost or a task that failed: that session
                from dualarm.analysis.replay import Summary

                if _scheduler_lost(exc):   # not the session's fault: the whole run's
                    done = sum(r is not None for r in results)
                    raise ConnectionError(
                        f"lost the Dask scheduler{f' at {scheduler}' if scheduler else ''} "
                        f"during the run ({done} of {len(files)} sessions done): no "
                        "report written") from None

                why = f"task failed: {type(exc).__name__}: {exc}".splitlines()[0]
                r = {"path": str(files[i]), "replayed": False, "error": f"{files[i]}: {why}",
                     **Summary().result()}
            r["path"] = str(files[i])   # the path as given
            results[i] = r
            bar.step(r["rows"], names[i], r["error"])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    full = [r for r in results if r is not None]
    rows = [_row(n, r) for n, r in zip(names, full, strict=True)]
    df = _fleet_threshold(full, system)
    _write_sessions(out, rows)
    _write_fleet(out, rows, full, df, policy)
    if figures:
        _write_figures(out, names, full, rows, df)
    return rows


def _fleet_threshold(results: list[dict], system) -> float:
    """The df of the reports (m): the given system's, else the sessions' when they share
    one, else the default preset's."""
    if system is not None:
        return float(system.system.threshold)
    seen = {r["threshold"] for r in results if not r["error"] and "threshold" in r}
    if len(seen) == 1:
        return float(seen.pop())
    from dualarm.geometry.presets import DEFAULT_PRESET, preset

    return float(preset(DEFAULT_PRESET).system.threshold)


# ------------------------------------------------------------------------------ reports
def _write_sessions(out: Path, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"session": pa.string(), "path": pa.string(), "rows": pa.int64(),
             "min_dc_m": pa.float64(), "min_dc_t_s": pa.float64(),
             "min_dc_pair": pa.string(), "min_dc_link_pair": pa.string(),
             "time_below_df_s": pa.float64(),
             "detections": pa.int64(), "detected_rows": pa.int64(),
             "stop_rows": pa.int64(), "faults": pa.int64(),
             "faults_by_reason": pa.string(), "probably_degrees": pa.bool_(),
             "probably_other_robot": pa.bool_(), "probably_radians": pa.bool_(),
             "replayed": pa.bool_(), "policy": pa.string(), "fault_hold_s": pa.float64(),
             "system": pa.string(), "error": pa.string()}
    units = {"min_dc_m": "m", "min_dc_t_s": "s", "time_below_df_s": "s", "fault_hold_s": "s"}
    schema = pa.schema([pa.field(c, types[c], metadata={"unit": units[c]} if c in units
                                 else None) for c in SESSION_COLUMNS])
    table = pa.table({c: [r[c] for r in rows] for c in SESSION_COLUMNS}, schema=schema)
    pq.write_table(table, out / "sessions.parquet")
    lines = ["# Sessions", "",
             "| session | rows | min dc (m) | at t (s) | pair | time below df (s) | "
             "detections | fault rows | faults | judged with | note |",
             "|---|---:|---:|---:|---|---:|---:|---:|---|---|---|"]
    for r in rows:
        replayed = (f"replayed: policy {r['policy']}, fault hold {r['fault_hold_s']:g} s"
                    if r["policy"] and not r["error"] else "")
        note = r["error"] or "; ".join(
            x for x in (r.get("system_note", ""), replayed, *r.get("warnings", ()),
                        *session_doubts(r)) if x)
        faults = ", ".join(f"{k}: {v}" for k, v in json.loads(r["faults_by_reason"]).items())
        # a session not read, or with no judged row, has no verdict: no "0 detections"
        dets = "—" if r["detections"] is None else r["detections"]
        below = "—" if r["time_below_df_s"] is None else _f(r["time_below_df_s"], 3)
        judged = "—" if r["error"] else (r["system"] or "—")   # a session not read: none
        # a per-link system's pair in its links first, as `dualarm replay` names it
        pair = (f"{r['min_dc_link_pair']} (key segments {r['min_dc_pair']})"
                if r.get("min_dc_link_pair") else r["min_dc_pair"])
        lines.append(f"| {r['session']} | {r['rows']} | {_f(r['min_dc_m'], 4)} | "
                     f"{_f(r['min_dc_t_s'], 3)} | {pair} | "
                     f"{below} | {dets} | "
                     f"{'—' if r['faults'] is None else r['faults']} | "
                     f"{faults} | {judged.replace('|', '/')} | "
                     f"{note.replace('|', '/')} |")
    write_text(out / "sessions.md", "\n".join(lines) + "\n")


def _f(x: float, dec: int) -> str:
    if not math.isfinite(x):
        return "—"
    return f"{x:.{dec}f}" if abs(x) < 1e9 else f"{x:.6g}"


def _write_fleet(out: Path, rows: list[dict], full: list[dict], threshold: float,
                 policy) -> None:
    from dualarm.analysis.replay import DC_BIN_EDGES

    ok = [(r, f) for r, f in zip(rows, full, strict=True) if not r["error"]]
    failed = [r for r in rows if r["error"]]
    n_rows = sum(r["rows"] for r, _ in ok)
    below = sum(r["time_below_df_s"] or 0.0 for r, _ in ok)   # None: no verdict
    dets = sum(r["detections"] or 0 for r, _ in ok)
    doubtful = [(r, why) for r, _ in ok if (why := session_doubts(r))]
    by_pair: Counter = Counter()
    faults: Counter = Counter()
    hist = np.zeros(DC_BIN_EDGES.size - 1, dtype=np.int64)
    for _, f in ok:
        by_pair.update(f["near_misses_by_pair"])
        faults.update(f["faults"])
        hist += f["dc_hist"]
    minima = np.array([r["min_dc_m"] for r, _ in ok if math.isfinite(r["min_dc_m"])])
    kind = ("each session's recorded one, else paper" if policy is None else
            policy if isinstance(policy, str) else policy.kind)
    lines = ["# Fleet", "",
             f"{len(rows)} sessions ({len(failed)} could not be read, {len(doubtful)} "
             f"without a verdict or in doubt), {n_rows:,} rows; df = {threshold:.3f} m, "
             f"policy {kind} (for the logs replayed).", "",
             *(f"- system: {label}: {k} session(s)" for label, k in
               Counter(r["system"] for r in rows if not r["error"]).items()), "",
             f"- time below df: {below:.3f} s",
             f"- detections (near misses): {dets}"]
    if minima.size:
        best = min((r for r, _ in ok if math.isfinite(r["min_dc_m"])),
                   key=lambda r: r["min_dc_m"])
        q = np.percentile(minima, [0, 5, 50, 95, 100])
        lines += [f"- minimum dc: {best['min_dc_m']:.4f} m in {best['session']} at "
                  f"t = {_f(best['min_dc_t_s'], 3)} s (pair {best['min_dc_pair'] or '?'})",
                  f"- per-session minimum dc (m), {minima.size} sessions: min "
                  f"{q[0]:.4f}, p5 {q[1]:.4f}, median {q[2]:.4f}, p95 {q[3]:.4f}, "
                  f"max {q[4]:.4f}"]
    else:
        lines.append("- minimum dc: no row could be judged")
    lines += ["", "## Near misses per closest pair", "", "| pair | near misses |",
              "|---|---:|"]
    lines += [f"| {p or '?'} | {c} |" for p, c in sorted(by_pair.items(),
                                                          key=lambda kv: (-kv[1], kv[0]))]
    lines += ["", "## Faults by reason (rows)", "", "| reason | rows |", "|---|---:|"]
    lines += [f"| {k or 'unknown'} | {v} |" for k, v in sorted(faults.items())] or []
    if not faults:
        lines.append("| none | 0 |")
    lines += ["", "## dc over all judged rows", "", "| dc (m) | rows |", "|---|---:|"]
    nz = np.flatnonzero(hist)
    if nz.size:
        # 10 cm groups of the 1 cm histogram (first / last bins: everything beyond)
        groups: Counter = Counter()
        for k in nz:
            groups[math.floor(DC_BIN_EDGES[k] * 10 + 1e-9) / 10] += int(hist[k])
        lines += [f"| {g:.1f} .. {g + 0.1:.1f} | {c:,} |" for g, c in sorted(groups.items())]
    if doubtful:   # counted above only for what they judged: each is named
        lines += ["", "## Sessions without a verdict or in doubt", ""]
        lines += [f"- {r['session']}: {'; '.join(why)}" for r, why in doubtful]
    if failed:
        lines += ["", "## Sessions that could not be read", ""]
        lines += [f"- {r['session']}: {r['error']}" for r in failed]
    write_text(out / "fleet.md", "\n".join(lines) + "\n")


def _write_figures(out: Path, names: list[str], full: list[dict], rows: list[dict],
                   threshold: float) -> list[Path]:
    from dualarm._figures import new_figure, save_png, ticks
    from dualarm.analysis.replay import DC_BIN_EDGES

    # the sessions with a verdict; one in doubt is marked "(?)"; the others are counted
    ok = [(n + (" (?)" if session_doubts(r) else ""), f)
          for n, f, r in zip(names, full, rows, strict=True)
          if not r["error"] and not unjudged(r)]
    left_out = len(names) - len(ok)
    missing = (f"; {left_out} session(s) not read or without a verdict not shown (fleet.md)"
               if left_out else "")
    paths = []
    h = np.array([f["dc_hist"] for _, f in ok]) if ok else np.zeros((0, DC_BIN_EDGES.size - 1))
    fig = new_figure(figsize=(10, min(2 + 0.18 * max(len(ok), 8), 10)), dpi=110,
                 layout="constrained")
    ax = fig.add_subplot()
    if len(ok):
        used = np.flatnonzero(h.sum(axis=0))
        lo, hi = (used[0], used[-1] + 1) if used.size else (0, h.shape[1])
        img = ax.imshow(np.log10(1 + h[:, lo:hi]), aspect="auto", cmap="viridis",
                        extent=(DC_BIN_EDGES[lo], DC_BIN_EDGES[hi], len(ok) - 0.5, -0.5),
                        interpolation="nearest")
        fig.colorbar(img, ax=ax, label="log10(1 + rows)")
        ax.axvline(threshold, color="#c0392b", ls="--", lw=1.2, label=f"df = {threshold:.3f} m")
        ax.legend(loc="lower left", fontsize=8)
        if len(ok) <= 40:
            ax.set_yticks(range(len(ok)), [n for n, _ in ok], fontsize=7)
    ax.set_xlabel("dc (m), 1 cm bins; rows that are not faults")
    ax.set_ylabel("session")
    ax.set_title("dc histogram per session" + missing, fontsize=10 if missing else None)
    p = out / "dc_histograms.png"
    save_png(fig, p)
    paths.append(p)

    fig = new_figure(figsize=(10, 6.5), dpi=110, layout="constrained")
    a1, a2 = fig.subplots(2, 1)
    counts = [f["detections"] for _, f in ok]
    a1.bar(range(len(ok)), counts, color="#d9730d", label="near misses per session")
    a1b = a1.twinx()
    a1b.plot(range(len(ok)), np.cumsum(counts), color="k", lw=1.2, label="cumulative")
    a1.set_xlabel("session (in the order given)")
    a1.set_ylabel("near misses")
    a1b.set_ylabel("cumulative")
    a1b.set_ylim(bottom=0)
    for ax in (a1, a1b):   # counts: whole numbers on the axes
        ax.yaxis.set_major_locator(ticks(integer=True))
    if 0 < len(ok) <= 40:  # few sessions: each by name, under its bar and its column
        for ax in (a1, a2):
            ax.set_xticks(range(len(ok)), [n for n, _ in ok], fontsize=7, rotation=30,
                          ha="right")
    else:
        for ax in (a1, a2):
            ax.xaxis.set_major_locator(ticks(integer=True))
    a1.set_title("near misses (detection episodes: dc below the df in effect) over the "
                 "sessions" + missing,
                 fontsize=10 if missing else None)
    for k, (_, f) in enumerate(ok):
        m = f["near_misses"]
        if m:   # the session's time across its own column, centred on its label
            a2.scatter([k - 0.4 + 0.8 * (x[0] - f.get("t_start", 0.0)) / max(
                f.get("t_end", 1.0) - f.get("t_start", 0.0), 1e-9) for x in m],
                [x[1] for x in m], s=8, color="#1f6fb4")
    if len(ok) <= 40:   # the columns' borders, where each session is named
        for k in range(len(ok) - 1):
            a2.axvline(k + 0.5, color="0.85", lw=0.6, zorder=0)
    a2.axhline(threshold, color="#c0392b", ls="--", lw=1.2,
               label=f"df = {threshold:.3f} m (the system's)")
    a2.legend(loc="best", fontsize=8)   # never over a point if it can help it
    a2.set_xlabel("session (its column: its duration, start to end)")
    a2.set_ylabel("smallest dc of the near miss (m)")
    a2.grid(axis="y", alpha=0.3)
    p = out / "near_misses.png"
    save_png(fig, p)
    paths.append(p)
    return paths




