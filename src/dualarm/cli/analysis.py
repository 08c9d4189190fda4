"""``dualarm replay``, ``dualarm plot`` and ``dualarm analyze``: logs and bags judged offline."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from dualarm.analysis.bags import (
    MAX_SKEW_CEILING,
    MAX_SKEW_FLOOR,
    MAX_SKEW_PERIODS,
    BagJoints,
    read_bag,
)
from dualarm.analysis.replay import CHUNK_ROWS, PROGRESS_ROWS, RADIANS_SUSPECT_MAX, run_replay
from dualarm.cli._common import (
    CLIError,
    add_figures_arg,
    add_joint_names_args,
    add_overwrite_arg,
    add_system_args,
    check_out_dir,
    joint_names_arg,
    keep_chunks_on_heap,
    load_system_arg,
    positive_int_arg,
    preset_arg,
    refuse_existing,
    require_seven_joints,
    user_error,
)
from dualarm.cli._system import (
    judging_system,
    limit_notes,
    read_log_arg,
    say_warnings,
    system_flag,
)
from dualarm.geometry.presets import DEFAULT_PRESET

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


def policy_given(args, cfg) -> bool:
    """Whether ``--policy`` or a ``[monitor]`` table of ``--config`` names the policy."""
    return bool(args.policy) or bool(cfg.sections.get("monitor"))


def recorded_settings(recorded, source) -> tuple[StiffnessPolicy, float] | None:
    """(policy, fault hold s) a log records (``recorded``: its dualarm.logs.LogSystem or
    None), None when it records none; CLIError naming ``source`` for a damaged record."""
    from dualarm.monitor import settings_from_record

    if recorded is None or recorded.monitor is None:
        return None
    try:
        return settings_from_record(recorded.monitor)
    except ValueError as exc:
        raise CLIError(f"{source}: the recorded monitor settings: {exc}") from None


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


class Settings(NamedTuple):
    """The monitor settings a command replays a log with, and where each came from (the
    words of its summary line; "" where there is nothing to say)."""

    policy: StiffnessPolicy
    policy_why: str
    fault_hold: float
    fault_hold_why: str


def _differences(mine: StiffnessPolicy, recorded: StiffnessPolicy) -> str:
    """What differs, e.g. ``hysteresis, band 0.05`` (the recorded values)."""
    from dataclasses import fields

    diff = [f"{f.name} {getattr(recorded, f.name):g}" for f in fields(recorded)
            if f.name != "kind" and getattr(recorded, f.name) != getattr(mine, f.name)]
    return ", ".join([recorded.kind, *diff])


def replay_settings(args: argparse.Namespace, cfg, recorded, source, *,
                    live_log: bool = False) -> Settings:
    """The policy and fault hold of a command that replays the log ``source`` whose file
    records ``recorded`` (its dualarm.logs.LogSystem or None). The policy: ``--policy`` /
    the ``[monitor]`` table of ``--config``, else the one the log records, else paper. The
    fault hold: ``--fault-hold``, else ``[service] fault_hold`` of ``--config``, else the
    one the log records, else the monitor's default for a live log of the monitor
    (``live_log``: it has the ``held`` column), else 0 (every row judged on its own). An
    option that overrides what the log records is said to be NOT the recorded one."""
    from dualarm.monitor import DEFAULT_FAULT_HOLD

    name = Path(source).name
    arg_hold = getattr(args, "fault_hold", None)
    hold_given = arg_hold is not None or "fault_hold" in cfg.sections.get("service", {})
    damaged = ""
    try:
        rec = recorded_settings(recorded, source)
    except CLIError as exc:   # replayable only with both settings given by options
        if not (policy_given(args, cfg) and hold_given):
            raise CLIError(f"{exc}; give --policy (or a [monitor] table) and --fault-hold "
                           "to replay it with settings of your own") from None
        rec, damaged = None, f"the settings recorded in {name} are damaged, not used"
    policy = policy_arg(args, cfg)
    why = damaged
    if rec is not None:
        if not policy_given(args, cfg):
            policy, why = rec[0], f"recorded in {name}"
        else:
            flag = "--policy" if args.policy else "[monitor] of --config"
            if args.policy and not cfg.sections.get("monitor"):
                # a name alone changes the kind, the recorded parameters stay (as --policy
                # over a [monitor] table)
                policy = rec[0].with_kind(args.policy)
                why = (f"from --policy, as recorded in {name}" if policy == rec[0] else
                       f"from --policy with the parameters recorded in {name}, NOT the "
                       f"recorded {rec[0].kind}")
            else:
                why = (f"from {flag}, as recorded in {name}" if policy == rec[0] else
                       f"from {flag}, NOT the one recorded in {name} "
                       f"({_differences(policy, rec[0])})")
    if rec is None and not why:   # nothing recorded: say where the policy came from
        why = ("from --policy" if args.policy else
               "from [monitor] of --config" if cfg.sections.get("monitor") else
               f"the default: {name} records no monitor settings")
    if hold_given:
        hold, hold_why = ((float(arg_hold), "--fault-hold") if arg_hold is not None else
                          (float(cfg.service.fault_hold), "[service] fault_hold of --config"))
        if rec is not None:
            hold_why += (", as recorded" if hold == rec[1] else
                         f", NOT the {rec[1]:g} s recorded in {name}")
    elif rec is not None:
        hold, hold_why = rec[1], f"recorded in {name}"
    elif live_log:
        hold, hold_why = DEFAULT_FAULT_HOLD, "a monitor's live log: the monitor's default"
    else:
        hold, hold_why = 0.0, ""
    return Settings(policy, why, hold, hold_why)


def _count(n: int, word: str) -> str:
    """``"1 row"``, ``"2 rows"``: a count and its noun."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _drop_part(part: Path, final: Path) -> None:
    """Remove the unfinished log ``part`` written beside ``final`` (never ``final``)."""
    if part != final:
        part.unlink(missing_ok=True)


def _cmd_replay(args: argparse.Namespace) -> int:
    from dualarm.logs import LogFormatError

    keep_chunks_on_heap()
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    policy_arg(args, cfg)   # a bad [monitor] table: refused before the log is read
    out_dir = check_out_dir(args.out)
    try:
        size = Path(args.log).stat().st_size
    except OSError as exc:
        raise CLIError(f"cannot read log {args.log}: {exc.strerror}") from exc
    from dualarm.logs import log_format
    from dualarm.plots import FIGURE_NAMES

    bag = args.left_topic is not None or args.right_topic is not None
    # the outputs are refused before the input is read (a bag can take long to read)
    fmt = args.format or ("csv" if bag else log_format(args.log))   # a bag's: CSV
    out = out_dir / f"replay.{fmt}"
    outputs = [out] + ([] if args.no_figures else [out_dir / n for n in FIGURE_NAMES])
    refuse_existing(outputs, overwrite=args.overwrite,
                    noun="a log" if out.exists() else "a figure")
    if bag:
        judge = judging_system(args, cfg, None, source=args.log)
        source = bag_source_args(args, judge.system)
    else:
        source = _log_source(args.log, chunk_rows=args.chunk_rows)
        judge = judging_system(args, cfg, source.system, source=args.log)
    st = replay_settings(args, cfg, getattr(source, "system", None), args.log,
                         live_log="held" in getattr(source, "columns", ()))
    policy, policy_why, hold, hold_why = st
    final = out
    if out.exists():   # --overwrite: the new log beside it, put in its place when complete
        try:
            same = os.path.samefile(args.log, out)
        except OSError:
            same = False
        if same:
            raise CLIError(f"{args.log} is --out's {out.name}: replaying a log onto itself "
                           "would replace it; choose another --out")
        out = out_dir / f".{out.name}.{os.getpid()}.part"
        out.unlink(missing_ok=True)   # a leftover of a process with this id
    ph = _Phases(enabled=size > 20_000_000
                 or (getattr(source, "num_rows", None) or 0) >= PROGRESS_ROWS)
    figures = None
    if not args.no_figures:
        from dualarm.plots import FigureData

        figures = FigureData()
    try:
        s = run_replay(source, out, judge.record, policy, degrees=args.degrees,
                       figures=figures, progress=ph.row_progress(),
                       fault_hold=hold)
    except LogFormatError as exc:
        _drop_part(out, final)
        raise CLIError(str(exc)) from exc
    except ImportError as exc:
        _drop_part(out, final)
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        _drop_part(out, final)
        raise CLIError(f"cannot write {final}: {exc.strerror or exc}") from exc
    say_warnings("replay", getattr(source, "warnings", ()))
    if s["rows"] == 0:
        out.unlink(missing_ok=True)
        raise CLIError(f"{args.log}: no rows after the header")
    if out != final:
        os.replace(out, final)   # the complete log in place of the one --overwrite replaces
        out = final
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
    _print_summary(s, judge.system, policy, args.log, degrees=args.degrees,
                   bag=args.left_topic is not None,
                   judged_by=(f"preset {judge.record.name}" if judge.record.name
                              else args.config or judge.record.label),
                   fault_hold=hold, fault_hold_why=hold_why, policy_why=policy_why)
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
                   degrees: bool = False, bag: bool = False,
                   judged_by: str = "the given system",
                   fault_hold: float | None = None, fault_hold_why: str = "",
                   policy_why: str = "") -> None:
    span = (f" (t = {fmt_time(s['t_start'])} .. {fmt_time(s['t_end'])} s)" if "t_start" in s
            and math.isfinite(s["t_start"]) else "")
    print(f"replayed {_count(s['rows'], 'row')}{span} from {src}")
    hold = "" if fault_hold is None else f", fault hold {fault_hold:g} s" + (
        f" ({fault_hold_why})" if fault_hold_why else "")
    why = f" ({policy_why})" if policy_why else ""
    print(f"policy {policy.kind}{why}, df = {system.threshold:.3f} m, K = {policy.k_safe:g} / "
          f"{policy.k_stiff:g} N/m{hold}")
    if s["detections"]:
        rows = (_count(s['detected_rows'], 'row') if not s["stop_rows"] else
                f"{_count(s['detected_rows'], 'row')} detected, "
                f"{_count(s['stop_rows'], 'row')} protective stop")
        print(f"detections: {s['detections']} ({rows}), first at "
              f"t = {fmt_time(s['first_detection_t'])} s; "
              f"{s['time_below_df_s']:.3f} s below df")
    else:
        print("detections: none")
    if s["fault_rows"]:
        by = ", ".join(f"{k or 'unknown'}: {v}" for k, v in s["faults"].items())
        print(f"faults: {_count(s['fault_rows'], 'row')}, the fault hold's included ({by})")
    else:
        print("faults: none")
    for line in limit_notes(s, judged_by, degrees=degrees, bag=bag):
        print(line)
    if degrees and s["rows"] and s["max_abs_q"] < RADIANS_SUSPECT_MAX:
        print(f"note: every joint angle is within ±{math.degrees(RADIANS_SUSPECT_MAX):.1f}° "
              "after --degrees: the log is probably in radians; replay it without --degrees")
    if math.isfinite(s["min_dc"]):
        pair = s["min_dc_pair"] or "?"
        if s.get("min_dc_link_pair"):  # a per-link system: its links, then key segments
            pair = f"{s['min_dc_link_pair']}, key segments {pair}"
        print(f"min dc = {s['min_dc']:.4f} m at t = {fmt_time(s['min_dc_t'])} s "
              f"(pair {pair}; rows that are not faults)")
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
    if log.system is not None and judge.record.digest != log.system.digest:
        # the figures draw the recorded rows: their dc and states are the recorded
        # system's, which the given one's capsules and name would misattribute
        raise CLIError(f"{judge.line}; plot draws {Path(args.log).name}'s rows as recorded "
                       "(dc and states of the recorded system): to see them judged with "
                       f"the given system, replay it (`dualarm replay {args.log} "
                       f"{system_flag(args)} --out DIR` writes these figures)")
    print(judge.line + ("; drawn as recorded (dc is not recomputed)"
                        if log.system is None else ""))
    from dualarm.plots import FIGURE_NAMES, write_figures

    check_out_dir(args.out)
    refuse_existing([Path(args.out) / f"{args.prefix}{n}" for n in FIGURE_NAMES],
                    overwrite=args.overwrite, noun="a figure",
                    hint="choose another --out or --prefix")
    try:
        paths = write_figures(log, args.out, system=judge.system,
                              title=args.title if args.title is not None else Path(args.log).stem,
                              prefix=args.prefix)
    except (ImportError, ValueError) as exc:
        raise user_error(exc, {"prefix": "--prefix", "title": "--title"}) from exc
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
                    "(docs/reference/logs.md) and the figures.")
    r.add_argument("log", metavar="LOG", help="CSV or Parquet log (docs/reference/logs.md), or "
                   "a ROS 2 bag (folder, .mcap or .db3) with --left-topic/--right-topic")
    r.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created if missing)")
    r.add_argument("--degrees", action="store_true", help="joint angles are in degrees")
    add_system_args(r, default_preset=DEFAULT_PRESET, policy=True, fault_hold=True,
                    policy_help="stiffness policy (default: [monitor] of --config, else the "
                                "one the log records, else paper)",
                    fault_hold_help="after a fault clears, keep the fault state and the "
                                    "stiff command S s (default: [service] fault_hold of "
                                    "--config, else the one the log records, else 0.25 for "
                                    "a live log of the monitor (it has the held column), "
                                    "else 0: every row on its own)",
                    config_help="TOML system description (default: --preset); its "
                                "[monitor] table sets the policy")
    add_figures_arg(r, help="write only the replayed log")
    add_overwrite_arg(r, help="replace DIR/replay.<format> and the figures if they exist "
                              "(without it they are never overwritten)")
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
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created if missing)")
    add_system_args(p, default_preset=DEFAULT_PRESET,
                    config_help="TOML system description (df, bases; default: --preset)")
    p.add_argument("--prefix", default="", help="file name prefix, e.g. motion_I_")
    p.add_argument("--title", default=None, help="figure title (default: the log's name)")
    add_overwrite_arg(p, help="replace the figures if they exist (without it they are never "
                              "overwritten)")
    p.set_defaults(func=_cmd_plot)
    _register_analyze(subparsers)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from dualarm.analysis.fleet import REPORT_NAMES, analyze
    from dualarm.logs import log_system

    if args.scheduler is not None and args.workers:
        raise CLIError("--workers is the size of the local cluster; a running scheduler "
                       "(--scheduler) has its own workers: give one of the two")
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    require_seven_joints(cfg.system)
    # each session's recorded policy unless --policy / [monitor] names one; --policy alone
    # is a kind over each session's recorded parameters
    policy = (args.policy if args.policy and not cfg.sections.get("monitor") else
              policy_arg(args, cfg) if policy_given(args, cfg) else None)
    out = check_out_dir(args.out)
    refuse_existing([out / n for n in REPORT_NAMES[: None if not args.no_figures else 3]],
                    overwrite=args.overwrite, noun="a report")
    given = None   # each session's recorded system, else the default preset
    if args.config is not None or args.preset is not None:
        given = log_system(cfg.system, name=cfg.preset if args.config is None else None)
    try:
        rows = analyze(args.paths, out, system=given, policy=policy,
                       degrees=args.degrees, scheduler=args.scheduler, workers=args.workers,
                       figures=not args.no_figures, progress=True,
                       overwrite=True,   # refused above unless --overwrite
                       fault_hold=(cfg.service.fault_hold if "fault_hold"
                                   in cfg.sections.get("service", {}) else None))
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
    for r in rows:   # what the readers left out (e.g. a cut last line), one line each
        say_warnings("analyze", r["warnings"])
    # a session with no verdict, or one in doubt (degrees, another robot, radians given
    # as degrees), is named: its counts are not "no near miss"
    from dualarm.analysis.fleet import expand_paths, repeated_paths, session_doubts

    doubtful = [(r, why) for r in rows if (why := session_doubts(r))]
    for r, why in doubtful:
        print(f"  note: {r['session']}: {'; '.join(why)}")
    repeated = repeated_paths(args.paths)
    if repeated:
        print(f"  note: {len(repeated)} of the paths name a session already given (each "
              f"counted once): {', '.join(map(str, repeated[:5]))}"
              f"{' ...' if len(repeated) > 5 else ''}")
    print(f"wrote {out / 'sessions.parquet'}, {out / 'sessions.md'}, {out / 'fleet.md'}"
          + ("" if args.no_figures else
             f", {out / 'dc_histograms.png'}, {out / 'near_misses.png'}"))
    if args.no_figures:   # figures of another analysis beside these reports: say so
        stale = [n for n in REPORT_NAMES[3:] if (out / n).exists()]
        if stale:
            print(f"  note: {', '.join(stale)} in {out} are not of these sessions (not "
                  "written: --no-figures)")
    empty = [p for p in args.paths if not expand_paths([p])]   # a folder or pattern: no log
    for p in empty:
        print(f"  note: {p} matches no session log (*.csv, *.parquet, *.pq)")
    why = []
    if empty:
        why.append(f"{len(empty)} of {len(args.paths)} PATHS match no session log")
    if failed:
        why.append(f"{len(failed)} of {len(rows)} sessions could not be read")
    if doubtful:
        why.append(f"{len(doubtful)} of {len(rows)} sessions have no verdict or one in doubt "
                   "(the notes above)")
    if why:
        print(f"dualarm analyze: {'; '.join(why)} (exit status 1)", file=sys.stderr,
              flush=True)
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
                    "figures (docs/guides/fleet.md).")
    a.add_argument("paths", nargs="+", metavar="PATHS", help="session logs, directories, "
                   "glob patterns")
    a.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created if missing)")
    a.add_argument("--scheduler", metavar="ADDRESS", help="a running dask.distributed "
                   "scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    a.add_argument("--workers", type=positive_int_arg, metavar="N",
                   help="worker processes of the local cluster (default: 2 or the CPUs)")
    a.add_argument("--degrees", action="store_true", help="joint angles are in degrees")
    add_system_args(a, default_preset=DEFAULT_PRESET, policy=True,
                    policy_help="stiffness policy of the sessions replayed (default: [monitor] "
                                "of --config, else the one each log records, else paper)",
                    config_help="TOML system description (default: --preset); its "
                                "[monitor] table sets the policy")
    add_figures_arg(a, help="write only the tables")
    add_overwrite_arg(a, help="replace the reports and figures in DIR if they exist "
                              "(without it they are never overwritten)")
    a.set_defaults(func=_cmd_analyze)


def add_bag_arguments(parser) -> None:
    """The ``dualarm replay`` options of a ROS 2 bag."""
    g = parser.add_argument_group("ROS 2 bags (LOG is a bag directory or a .mcap / .db3 "
                                  "file; docs/guides/ros2.md)")
    g.add_argument("--left-topic", metavar="TOPIC", help="sensor_msgs/JointState topic of "
                   "the left arm; with --right-topic, LOG is read as a ROS 2 bag")
    g.add_argument("--right-topic", metavar="TOPIC", help="JointState topic of the right arm "
                   "(may be the left's: a single-arm bag judged against itself)")
    add_joint_names_args(g)
    g.add_argument("--max-skew", type=float, default=None, metavar="S",
                   help=f"largest age of an arm's latest message at a row, s; older: a stale "
                        f"fault row (default: {MAX_SKEW_PERIODS} median message periods of the "
                        f"slower topic, within {MAX_SKEW_FLOOR:g}..{MAX_SKEW_CEILING:g} s)")
    g.add_argument("--stamp", choices=("bag", "header"), default="bag",
                   help="row times from the bag's receive time (default) or header.stamp")


#: The parameter names of dualarm.analysis.bags.read_bag and the flags that set them.
_BAG_FLAGS = {"max_skew": "--max-skew", "joint_names['left']": "--left-joints",
              "joint_names['right']": "--right-joints", "stamp": "--stamp",
              "left_topic": "--left-topic", "right_topic": "--right-topic"}


def bag_source_args(args, system: DualArmSystem) -> list[Log]:
    """The input source (one Log chunk, for :func:`dualarm.analysis.replay.run_replay`) of
    ``dualarm replay BAG --left-topic .. --right-topic ..``; prints what was read; raises
    dualarm.cli.CLIError with a one-line message on a bad bag or option."""

    if args.left_topic is None or args.right_topic is None:
        raise CLIError("a ROS 2 bag needs both --left-topic and --right-topic")
    if args.degrees:
        raise CLIError("--degrees does not apply to a ROS 2 bag (JointState is in rad)")
    if args.max_skew is not None and not (math.isfinite(args.max_skew) and args.max_skew >= 0):
        raise CLIError(f"--max-skew: expected a finite number of seconds >= 0, got "
                       f"{args.max_skew:g}")
    names = joint_names_arg(args)
    try:
        bag = read_bag(args.log, left_topic=args.left_topic, right_topic=args.right_topic,
                       system=system, max_skew=args.max_skew, joint_names=names,
                       stamp=args.stamp)
    except (ImportError, ValueError) as exc:
        raise user_error(exc, _BAG_FLAGS) from exc
    for line in bag_report(bag):
        print(line)
    return [bag.to_log()]


def _skew_lines(bag: BagJoints) -> list[str]:
    """The maximum skew, its rule, and whether it is below the slower topic's period."""
    known = {s: p for s, p in (("left", bag.period_left), ("right", bag.period_right))
             if math.isfinite(p)}
    if bag.same_topic and known:
        median = f"{1e3 * known['left']:.3f} ms"
    else:
        median = ", ".join(f"{s} {1e3 * p:.3f} ms" for s, p in known.items()) or "unknown"
    if bag.max_skew_derived:
        lines = [f"max skew {bag.max_skew:.3g} s: {MAX_SKEW_PERIODS} median message periods of "
                 f"the slower topic (median period {median}), within "
                 f"{MAX_SKEW_FLOOR:g}..{MAX_SKEW_CEILING:g} s; --max-skew overrides"]
    else:
        lines = [f"max skew {bag.max_skew:g} s (--max-skew; median message period {median})"]
    slow = max(known.items(), key=lambda kv: kv[1], default=None)
    if slow is not None and not bag.same_topic and bag.max_skew < slow[1]:
        lines.append(f"note: the max skew {bag.max_skew:g} s is below the {slow[0]} arm's "
                     f"median message period {slow[1]:g} s: rows between the two arms' "
                     "messages are stale faults")
    return lines


def bag_report(bag: BagJoints) -> list[str]:
    """The lines ``dualarm replay`` prints about a read bag: messages and rows, the maximum
    skew and its rule, trailing bytes, unreadable messages."""
    counts = (f"{bag.n_left} JointState messages ({bag.left_topic}, the same topic for both "
              "arms)" if bag.same_topic else
              f"{bag.n_left} + {bag.n_right} JointState messages ({bag.left_topic}, "
              f"{bag.right_topic})")
    nf = int(np.count_nonzero(bag.fault != ""))
    lines = [f"read {counts} -> {_count(len(bag), 'row')}, "
             f"{_count(nf, 'alignment fault')} ({bag.stamp} time)",
             *_skew_lines(bag)]
    if bag.same_topic:
        lines.append("note: both arms are this one recording, each on its own mounting: dc is "
                     "the distance between the arm and a copy of itself, not between two "
                     "robots (a check of the recording, not of a session)")
    for side, n in (("left", bag.trailing_left), ("right", bag.trailing_right)):
        if n and not (side == "right" and bag.same_topic):
            lines.append(f"note: {n} messages of {getattr(bag, f'{side}_topic')} carry bytes "
                         f"after the JointState fields (up to {bag.trailing_bytes}); read as "
                         "ROS 2 reads them (the declared fields, the rest ignored)")
    bad = [b for b in bag.unreadable if not (bag.same_topic and b.side == "right")]
    if bad:
        shown = "; ".join(f"{b.topic} message {b.index}: {b.reason}" for b in bad[:3])
        more = f"; and {len(bad) - 3} more" if len(bad) > 3 else ""
        lines.append(f"unreadable: {len(bad)} messages, each a fault row of its arm "
                     f"(shape_left/right): {shown}{more}")
    return lines
