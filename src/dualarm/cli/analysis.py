"""``dualarm replay``, ``dualarm plot`` and ``dualarm analyze``: logs and bags judged offline."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dualarm.analysis.bags import DEFAULT_MAX_SKEW, read_bag
from dualarm.analysis.replay import CHUNK_ROWS, PROGRESS_ROWS, RADIANS_SUSPECT_MAX, run_replay
from dualarm.cli._common import (
    CLIError,
    add_preset_arg,
    check_out_dir,
    load_system_arg,
    positive_int_arg,
    preset_arg,
)
from dualarm.cli._system import judging_system, read_log_arg, say_warnings
from dualarm.geometry.presets import DEFAULT_PRESET
from dualarm.names import POLICIES

if TYPE_CHECKING:
    from dualarm.distance.system import DualArmSystem
    from dualarm.logs import Log
    from dualarm.monitor import StiffnessPolicy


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
    from dualarm.logs import LogFormatError, open_log

    try:
        return open_log(path, chunk_rows=chunk_rows)
    except LogFormatError as exc:
        raise CLIError(str(exc)) from exc
    except ImportError as exc:
        raise CLIError(str(exc)) from exc


def _cmd_replay(args: argparse.Namespace) -> int:
    from dualarm.logs import LogFormatError

    cfg = load_system_arg(args.config, preset=preset_arg(args))
    policy = policy_arg(args, cfg)
    out_dir = check_out_dir(args.out)
    try:
        size = Path(args.log).stat().st_size
    except OSError as exc:
        raise CLIError(f"cannot read log {args.log}: {exc.strerror}") from exc
    if args.left_topic is not None or args.right_topic is not None:  # a ROS 2 bag
        judge = judging_system(args, cfg, None, source=args.log)
        source = bag_source_args(args, judge.system)
    else:
        source = _log_source(args.log, chunk_rows=args.chunk_rows)
        judge = judging_system(args, cfg, source.system, source=args.log)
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
        s = run_replay(source, out, judge.record, policy, degrees=args.degrees,
                       figures=figures, progress=ph.row_progress())
    except LogFormatError as exc:
        raise CLIError(str(exc)) from exc
    except ImportError as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot write {out}: {exc.strerror or exc}") from exc
    say_warnings("replay", getattr(source, "warnings", ()))
    if s["rows"] == 0:
        out.unlink(missing_ok=True)
        raise CLIError(f"{args.log}: no rows after the header")
    ph.done("replay", f"{s['rows']} rows read, computed and written to {out}")
    written = [out]
    if figures is not None:
        try:
            written += figures.write(out_dir, system=judge.system, title=Path(args.log).stem)
        except ImportError as exc:
            raise CLIError(str(exc)) from exc
        except OSError as exc:
            raise CLIError(f"cannot write the figures into {out_dir}: {exc.strerror}") from exc
        ph.done("figures", ", ".join(p.name for p in written[1:]))
    print(judge.line)
    _print_summary(s, judge.system, policy, args.log, degrees=args.degrees)
    print("wrote " + ", ".join(str(p) for p in written))
    if s["fault_rows"] == s["rows"]:
        print(f"dualarm replay: {args.log}: every row is a fault: nothing was judged (exit "
              "status 1)", file=sys.stderr, flush=True)
        return 1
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
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    try:
        log = read_log_arg(args.log, required=("t", "dc"), who="plot")
    except CLIError as exc:
        msg = str(exc)
        if "missing required column" in msg and "'dc'" in msg:
            msg += "; run `dualarm replay` on a joint log first"
        raise CLIError(msg) from exc
    if len(log) == 0:
        raise CLIError(f"{args.log}: no rows after the header")
    judge = judging_system(args, cfg, log.system, source=args.log)
    print(judge.line)
    from dualarm.plots import write_figures

    try:
        paths = write_figures(log, args.out, system=judge.system,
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
    add_preset_arg(r, default=DEFAULT_PRESET)
    r.add_argument("--policy", choices=POLICIES, default=None,
                   help="stiffness policy (default: [monitor] of --config, else paper)")
    r.add_argument("--no-plots", action="store_true", help="write only the replayed log")
    r.add_argument("--format", choices=("csv", "parquet"), default=None,
                   help="format of DIR/replay.<format> (default: the input's)")
    r.add_argument("--chunk-rows", type=positive_int_arg, default=CHUNK_ROWS, metavar="N",
                   help="rows per chunk (memory is about 1 KB per row of a chunk)")
    add_bag_arguments(r)
    r.set_defaults(func=_cmd_replay)

    p = subparsers.add_parser(
        "plot", help="figures of a full log (model in 3D, distance, force)",
        description="Write model3d.png, distance.png and force.png of a full log (with at "
                    "least t and dc, e.g. from `dualarm replay` or `dualarm simulate`).")
    p.add_argument("log", metavar="LOG", help="CSV or Parquet log with t and dc")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--config", metavar="FILE", help="TOML system description (df, bases)")
    add_preset_arg(p, default=DEFAULT_PRESET)
    p.add_argument("--prefix", default="", help="file name prefix, e.g. motion_I_")
    p.add_argument("--title", default=None, help="figure title (default: the log's name)")
    p.set_defaults(func=_cmd_plot)
    _register_analyze(subparsers)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from dualarm.analysis.fleet import analyze
    from dualarm.logs import log_system

    cfg = load_system_arg(args.config, preset=preset_arg(args))
    policy = policy_arg(args, cfg)
    out = check_out_dir(args.out)
    given = None   # each session's recorded system, else the default preset
    if args.config is not None or args.preset is not None:
        given = log_system(cfg.system, name=cfg.preset if args.config is None else None)
    try:
        rows = analyze(args.paths, out, system=given, policy=policy,
                       degrees=args.degrees, scheduler=args.scheduler, workers=args.workers,
                       figures=not args.no_figures, progress=True)
    except (ValueError, ConnectionError, ImportError) as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot write into {out}: {exc.strerror}") from exc
    failed = [r for r in rows if r["error"]]
    n = sum(r["rows"] for r in rows)
    print(f"analyzed {len(rows) - len(failed)} of {len(rows)} sessions, {n:,} rows")
    for line in _system_lines(rows, given):
        print(line)
    for r in failed:
        print(f"  could not read {r['session']}: {r['error']}")  # the error names the file
    print(f"wrote {out / 'sessions.parquet'}, {out / 'sessions.md'}, {out / 'fleet.md'}"
          + ("" if args.no_figures else
             f", {out / 'dc_histograms.png'}, {out / 'near_misses.png'}"))
    if failed:
        print(f"dualarm analyze: {len(failed)} of {len(rows)} sessions could not be read "
              "(exit status 1)", file=sys.stderr, flush=True)
        return 1
    return 0


def _system_lines(rows: list[dict], given) -> list[str]:
    """One line per system the sessions were judged with (and the sessions whose recorded
    system differs from --config/--preset)."""
    from collections import Counter

    ok = [r for r in rows if not r["error"]]
    used = Counter(r["system"] for r in ok)
    lines = [f"system: {label}: {k} session(s)" for label, k in used.items()]
    differ = [r["session"] for r in ok if r.get("system_differs")]
    if differ:
        lines.append(f"note: {len(differ)} session(s) record another system than "
                     f"{given.label if given is not None else 'the one used'}: "
                     f"{', '.join(differ[:5])}{' ...' if len(differ) > 5 else ''} "
                     "(sessions.md says what differs)")
    return lines


def _register_analyze(subparsers) -> None:
    """Add the ``analyze`` command to the ``dualarm`` command line."""
    a = subparsers.add_parser(
        "analyze", help="summarise many session logs on Dask (fleet reports)",
        description="Summarise session logs (CSV or Parquet; files, directories, globs) on "
                    "a Dask cluster: joint-only logs are replayed, full logs taken as "
                    "recorded. Writes DIR/sessions.parquet, sessions.md, fleet.md and "
                    "figures (docs/fleet.md).")
    a.add_argument("paths", nargs="+", metavar="PATHS", help="session logs, directories, "
                   "glob patterns")
    a.add_argument("--out", required=True, metavar="DIR", help="output directory")
    a.add_argument("--scheduler", metavar="ADDRESS", help="a running dask.distributed "
                   "scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    a.add_argument("--workers", type=positive_int_arg, metavar="N",
                   help="worker processes of the local cluster (default: 2 or the CPUs)")
    a.add_argument("--degrees", action="store_true", help="joint angles are in degrees")
    a.add_argument("--config", metavar="FILE", help="TOML system description (default: "
                   "--preset); its [monitor] table sets the policy")
    add_preset_arg(a, default=DEFAULT_PRESET)
    a.add_argument("--policy", choices=POLICIES, default=None,
                   help="stiffness policy (default: [monitor] of --config, else paper)")
    a.add_argument("--no-figures", action="store_true", help="write only the tables")
    a.set_defaults(func=_cmd_analyze)


def add_bag_arguments(parser) -> None:
    """The ``dualarm replay`` options of a ROS 2 bag."""
    g = parser.add_argument_group("ROS 2 bags (LOG is a bag directory; docs/ros2.md)")
    g.add_argument("--left-topic", metavar="TOPIC", help="sensor_msgs/JointState topic of "
                   "the left arm; with --right-topic, LOG is read as a ROS 2 bag")
    g.add_argument("--right-topic", metavar="TOPIC", help="JointState topic of the right arm")
    g.add_argument("--left-joints", metavar="N1,..,N7", default=None,
                   help="message joint names of the left arm's joints 1..7")
    g.add_argument("--right-joints", metavar="N1,..,N7", default=None,
                   help="message joint names of the right arm's joints 1..7")
    g.add_argument("--max-skew", type=float, default=DEFAULT_MAX_SKEW, metavar="S",
                   help=f"largest age of an arm's latest message at a row, s (default "
                        f"{DEFAULT_MAX_SKEW}); older: a stale fault row")
    g.add_argument("--stamp", choices=("bag", "header"), default="bag",
                   help="row times from the bag's receive time (default) or header.stamp")


def bag_source_args(args, system: DualArmSystem) -> list[Log]:
    """The input source (one Log chunk, for :func:`dualarm.analysis.replay.run_replay`) of
    ``dualarm replay BAG --left-topic .. --right-topic ..``; raises dualarm.cli.CLIError
    with a one-line message on a bad bag or option."""

    if args.left_topic is None or args.right_topic is None:
        raise CLIError("a ROS 2 bag needs both --left-topic and --right-topic")
    if args.degrees:
        raise CLIError("--degrees does not apply to a ROS 2 bag (JointState is in rad)")
    names = {}
    for side in ("left", "right"):
        text = getattr(args, f"{side}_joints")
        if text is not None:
            names[side] = [s.strip() for s in text.split(",") if s.strip()]
    try:
        bag = read_bag(args.log, left_topic=args.left_topic, right_topic=args.right_topic,
                       system=system, max_skew=args.max_skew, joint_names=names,
                       stamp=args.stamp)
    except (ImportError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    print(f"read {bag.n_left} + {bag.n_right} JointState messages ({args.left_topic}, "
          f"{args.right_topic}) -> {len(bag)} rows, {int(np.count_nonzero(bag.fault != ''))} "
          f"alignment faults (max skew {bag.max_skew:g} s, {bag.stamp} time)")
    return [bag.to_log()]
