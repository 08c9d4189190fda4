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
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the command line imports this module: keep numba out until a command runs
    from dualarm.logs import Log
    from dualarm.monitor import StiffnessPolicy
    from dualarm.system import DualArmSystem

#: The monitor's policies (dualarm.monitor.POLICIES), repeated to keep imports light.
POLICY_NAMES: tuple[str, ...] = ("paper", "hysteresis", "smooth")

__all__ = ["POLICY_NAMES", "register", "replay", "summarize"]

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


def replay(log: Log, system: DualArmSystem, policy: str | StiffnessPolicy = "paper", *,
           degrees: bool = False) -> Log:
    """What the monitor computes for a recorded log, row by row.

    Parameters
    ----------
    log : Log
        n rows with ``t`` (n,) s and ``q_left``, ``q_right`` (n, 7) (rad, or degrees with
        ``degrees=True``). Other fields are ignored except forces and extra columns, which
        are kept.
    system : DualArmSystem
    policy : "paper", "hysteresis", "smooth" or StiffnessPolicy
    degrees : bool
        The joint angles of ``log`` are in degrees (converted once, here).

    Returns
    -------
    Log
        A new log with every schema column: t (s), q (rad), key points B..E (n, 4, 3) m
        (also for out-of-limit rows; NaN where the angles are not finite), d, dc (m), pair,
        state, stiffness_left/right (N/m) and fault from
        :meth:`CollisionMonitor.run` (out-of-limit and non-increasing-time rows are faults),
        force_left/right (N) and extra columns as in the input.

    Raises
    ------
    ValueError
        ``system`` or ``policy`` of the wrong kind, or a log field of the wrong shape.
    """
    from dualarm.logs import LOG_COLUMNS, Log
    from dualarm.monitor import CollisionMonitor
    from dualarm.system import DualArmSystem

    if not isinstance(log, Log):
        raise ValueError(f"Expected `log` to be a Log, got {type(log).__name__}")
    if not isinstance(system, DualArmSystem):
        raise ValueError(f"Expected `system` to be a DualArmSystem, got "
                         f"{type(system).__name__}")
    log.validate()
    mon = CollisionMonitor(system, policy)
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
    out.fault = tr.fault_names
    out.extra = {c: np.asarray(v, dtype=object) for c, v in log.extra.items()}
    out.present = LOG_COLUMNS + tuple(out.extra)
    return out


def summarize(log: Log) -> dict:
    """Counts and extremes of a computed log: rows, detections (rows and episodes), faults
    by reason, the smallest dc (m) with its time (s) and pair."""
    from dualarm.logs import pair_code

    n = len(log)
    det = log.state == "detected"
    episodes = int(np.count_nonzero(np.diff(np.concatenate([[0], det.astype(np.int8)])) == 1))
    faults = Counter(str(f) for f in log.fault[log.state == "fault"])
    ok = np.isfinite(log.dc)
    res = {"rows": n, "detected_rows": int(np.count_nonzero(det)), "detections": episodes,
           "fault_rows": int(np.count_nonzero(log.state == "fault")),
           "faults": dict(sorted(faults.items())),
           "first_detection_t": float(log.t[np.argmax(det)]) if det.any() else math.nan,
           "min_dc": math.nan, "min_dc_t": math.nan, "min_dc_pair": ""}
    if ok.any():
        k = int(np.flatnonzero(ok)[np.argmin(log.dc[ok])])
        res.update(min_dc=float(log.dc[k]), min_dc_t=float(log.t[k]),
                   min_dc_pair=pair_code(int(log.pair[k, 0]), int(log.pair[k, 1])))
    if n:
        res["t_start"], res["t_end"] = float(np.nanmin(log.t)), float(np.nanmax(log.t))
    return res


# ------------------------------------------------------------------------ command line
class _Phases:
    """Phase timings on stderr for long inputs (cheap: one line per phase)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.times: dict[str, float] = {}

    def done(self, name: str, detail: str = "") -> None:
        now = time.perf_counter()
        self.times[name] = now - self.t0
        if self.enabled:
            print(f"  {name:<8} {now - self.t0:6.2f} s  {detail}", file=sys.stderr, flush=True)
        self.t0 = now

    def writer_progress(self):
        if not (self.enabled and sys.stderr.isatty()):
            return None

        def cb(done: int, total: int) -> None:
            end = "\n" if done == total else ""
            print(f"\r  writing  {100 * done / total:5.1f} %", end=end, file=sys.stderr,
                  flush=True)
        return cb


def _policy_arg(args, cfg) -> StiffnessPolicy:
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


def _cmd_replay(args: argparse.Namespace) -> int:
    from dualarm.cli import CLIError, load_system_arg
    from dualarm.logs import LogFormatError, read_log, write_log

    cfg = load_system_arg(args.config)
    policy = _policy_arg(args, cfg)
    out_dir = Path(args.out)
    try:
        size = Path(args.log).stat().st_size
    except OSError as exc:
        raise CLIError(f"cannot read log {args.log}: {exc.strerror}") from exc
    ph = _Phases(enabled=size > 20_000_000)  # ~10^5 rows of the replay minimum
    try:
        rec = read_log(args.log)
    except LogFormatError as exc:
        raise CLIError(str(exc)) from exc
    if len(rec) == 0:
        raise CLIError(f"{args.log}: no rows after the header")
    ph.enabled = ph.enabled or len(rec) >= PROGRESS_ROWS
    ph.done("read", f"{len(rec)} rows from {args.log}")
    res = replay(rec, cfg.system, policy, degrees=args.degrees)
    ph.done("compute", f"key points, distances, {policy.kind} policy")
    csv = out_dir / "replay.csv"
    try:
        write_log(csv, res, progress=ph.writer_progress())
    except OSError as exc:
        raise CLIError(f"cannot write {csv}: {exc.strerror}") from exc
    ph.done("write", str(csv))
    written = [csv]
    if not args.no_plots:
        from dualarm.plots import write_figures

        try:
            written += write_figures(res, out_dir, system=cfg.system,
                                     title=Path(args.log).stem)
        except ImportError as exc:
            raise CLIError(str(exc)) from exc
        except OSError as exc:
            raise CLIError(f"cannot write the figures into {out_dir}: {exc.strerror}") from exc
        ph.done("figures", ", ".join(p.name for p in written[1:]))
    _print_summary(summarize(res), cfg.system, policy, args.log)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _print_summary(s: dict, system: DualArmSystem, policy: StiffnessPolicy, src) -> None:
    span = (f" (t = {s['t_start']:.3f} .. {s['t_end']:.3f} s)" if "t_start" in s
            and math.isfinite(s["t_start"]) else "")
    print(f"replayed {s['rows']} rows{span} from {src}")
    print(f"policy {policy.kind}, df = {system.threshold:.3f} m, K = {policy.k_safe:g} / "
          f"{policy.k_stiff:g} N/m")
    if s["detections"]:
        print(f"detections: {s['detections']} ({s['detected_rows']} rows), first at "
              f"t = {s['first_detection_t']:.3f} s")
    else:
        print("detections: none")
    if s["fault_rows"]:
        by = ", ".join(f"{k or 'unknown'}: {v}" for k, v in s["faults"].items())
        print(f"faults: {s['fault_rows']} rows ({by})")
    else:
        print("faults: none")
    if math.isfinite(s["min_dc"]):
        print(f"min dc = {s['min_dc']:.4f} m at t = {s['min_dc_t']:.3f} s "
              f"(pair {s['min_dc_pair'] or '?'})")
    else:
        print("min dc: no row could be judged")


def _cmd_plot(args: argparse.Namespace) -> int:
    from dualarm.cli import CLIError, load_system_arg
    from dualarm.logs import LogFormatError, read_log

    cfg = load_system_arg(args.config)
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
    r = subparsers.add_parser(
        "replay", help="replay a recorded joint log: distances, states, stiffness, figures",
        description="Read a CSV with at least t, q_left_1..7, q_right_1..7 (rad unless "
                    "--degrees), compute key points, d, dc, the closest pair, the state and "
                    "the commanded stiffness for every row, write DIR/replay.csv in the full "
                    "log format (docs/logs.md) and the figures.")
    r.add_argument("log", metavar="LOG", help="CSV log (see docs/logs.md)")
    r.add_argument("--out", required=True, metavar="DIR", help="output directory")
    r.add_argument("--degrees", action="store_true", help="joint angles are in degrees")
    r.add_argument("--config", metavar="FILE", help="TOML system description "
                   "(default: paper); its [monitor] table sets the policy")
    r.add_argument("--policy", choices=POLICY_NAMES, default=None,
                   help="stiffness policy (default: [monitor] of --config, else paper)")
    r.add_argument("--no-plots", action="store_true", help="write only replay.csv")
    r.set_defaults(func=_cmd_replay)

    p = subparsers.add_parser(
        "plot", help="figures of a full log (model in 3D, distance, force)",
        description="Write model3d.png, distance.png and force.png of a full log (with at "
                    "least t and dc, e.g. from `dualarm replay` or `dualarm simulate`).")
    p.add_argument("log", metavar="LOG", help="CSV log with t and dc")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--config", metavar="FILE", help="TOML system description (df, bases)")
    p.add_argument("--prefix", default="", help="file name prefix, e.g. motion_I_")
    p.add_argument("--title", default=None, help="figure title (default: the log's name)")
    p.set_defaults(func=_cmd_plot)

