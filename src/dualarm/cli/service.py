"""``dualarm monitor``, ``feed``, ``loadtest`` and ``keygen`` (heavy imports in handlers)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

__all__ = ["parse_hostport", "register"]

_SERVICE_KEYS = {"listen", "timeout", "idle", "log_queue", "allow_remote", "status_interval",
                 "fault_hold"}


def realtime_priority(text: str) -> int:
    """``--realtime PRIO``: a SCHED_FIFO priority, 1..99 (Linux)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a SCHED_FIFO priority 1..99, got "
                                         f"{text!r}") from None
    if not 1 <= v <= 99:
        raise argparse.ArgumentTypeError(f"expected a SCHED_FIFO priority 1..99, got {v}")
    return v


def parse_hostport(text: str, name: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (IPv6 as ``[::1]:PORT``) -> (host, port); CLIError on a bad value."""
    from dualarm._checks import split_hostport
    from dualarm.cli._common import CLIError

    try:
        return split_hostport(text, name)
    except ValueError as exc:
        raise CLIError(str(exc)) from None


def jsonable(x):
    """``x`` with every non-finite float replaced by None (valid JSON, no bare NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    return x


def write_json(path: str, obj, *, overwrite: bool) -> bool:
    """Write ``obj`` as strict JSON (NaN/inf as null) to ``path`` whole or not at all;
    without ``overwrite`` a file that appeared there since the start is kept. When
    ``path`` is not written (that file, a folder gone, a full disk) the JSON goes to
    stderr instead, nothing lost. Returns whether ``path`` was written."""
    from dualarm._files import write_new, write_text

    text = json.dumps(jsonable(obj), indent=1, allow_nan=False) + "\n"
    try:
        if overwrite:
            write_text(path, text)
        else:
            write_new(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    except FileExistsError:
        why = "appeared during the run and is not replaced (no --overwrite)"
    except OSError as exc:
        why = f"cannot be written ({exc.strerror or exc})"
    else:
        return True
    print(f"dualarm: {path} {why}: the JSON follows on stderr", file=sys.stderr)
    sys.stderr.write(text)
    return False


def check_json_file(path: str, *, overwrite: bool, others: dict) -> None:
    """The checks of a ``--json-file`` before a run (a CLIError now; at the end the counts
    would have nowhere to go): an existing file unless ``overwrite`` (the one overwrite
    rule); a folder that does not exist or cannot be written; the same file as one of
    ``others`` (option -> path or None: the run's log, key file, epoch file, config),
    with or without ``overwrite``: the JSON at exit would replace it."""
    from dualarm._files import same_file
    from dualarm.cli._common import CLIError, refuse_existing

    refuse_existing([path], overwrite=overwrite, noun="a JSON file",
                    hint="choose another --json-file")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CLIError(f"--json-file {path}: " + (f"{folder} is not a folder"
                                                   if os.path.exists(folder) else
                                                   f"the folder {folder} does not exist"))
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CLIError(f"--json-file {path}: the folder {folder} cannot be written")
    for opt, p in others.items():
        if p is not None and same_file(path, p):
            raise CLIError(f"--json-file {path} is the same file as {opt} {p}: the "
                           "JSON at exit would replace it; choose another --json-file")


def _keys_arg(path: str | None, arms: tuple[str, ...]):
    from dualarm.cli._common import CLIError
    from dualarm.service.protocol import load_keys

    if path is None:
        return None
    try:
        return load_keys(path, arms=arms)
    except ValueError as exc:
        raise CLIError(str(exc)) from None




#: Parameters of the server and the status stream and the flags of ``dualarm monitor``.
_MONITOR_FLAGS = {"log": "--log", "rate": "--publish-rate", "timeout": "--timeout",
                  "allow_remote": "--allow-remote", "keys": "--key-file",
                  "protocol": "--protocol", "listen": "--listen"}


def _service_table(cfg) -> dict:
    """The config's ``[service]`` table (as given), unknown keys refused."""
    from dualarm.cli._common import CLIError

    svc = dict(cfg.sections.get("service", {}))
    unknown = sorted(set(svc) - _SERVICE_KEYS)
    if unknown:
        raise CLIError(f"unknown key(s) {unknown} in [service]; expected some of "
                       f"{sorted(_SERVICE_KEYS)}")
    return svc


def _monitor_keys(args: argparse.Namespace):
    """The keys of ``--key-file`` (None for ``--protocol 1``); CLIError on a bad pairing."""
    from dualarm.cli._common import CLIError

    keys = _keys_arg(args.key_file, ("left", "right"))
    if keys is None and args.protocol != 1:
        raise CLIError("dualarm monitor needs --key-file FILE (make one with `dualarm keygen "
                       "--out FILE`), or --protocol 1 for the unauthenticated protocol on "
                       "loopback")
    if keys is not None and args.protocol == 1:
        raise CLIError("--protocol 1 is unauthenticated: it takes no --key-file")
    return keys


def _allow_remote(args: argparse.Namespace, svc: dict) -> bool:
    return bool(args.allow_remote or svc.get("allow_remote", False))


def _status_publisher(args: argparse.Namespace, cfg, svc: dict, keys):
    """The status stream of ``--publish HOST:PORT`` (None without it), signed with the
    key file's status key (unsigned for protocol 1)."""
    from dualarm.cli._common import CLIError, user_error

    if not args.publish:
        return None
    from dualarm.service.status_stream import StatusPublisher

    if keys is not None and keys.status is None:
        raise CLIError(f"the key file {args.key_file} has no `status` key to sign the "
                       "status stream (--publish): make a new key file with `dualarm "
                       "keygen`, or add a line `status HEX` (64 hex digits)")
    ph, pp = parse_hostport(args.publish, "--publish")
    try:
        return StatusPublisher((ph, pp), rate=args.publish_rate, system=cfg.system,
                               allow_remote=_allow_remote(args, svc),
                               key=None if keys is None else keys.status)
    except ValueError as exc:
        raise user_error(exc, _MONITOR_FLAGS) from exc
    except OSError as exc:
        raise CLIError(f"cannot publish on {args.publish}: {exc.strerror or exc}") from exc


def _monitor_policy(args: argparse.Namespace, cfg):
    from dualarm.monitor import StiffnessPolicy

    mon = dict(cfg.sections.get("monitor", {}))
    if args.policy:
        mon["policy"] = args.policy
    return StiffnessPolicy.from_dict(mon)


def _listen_address(args: argparse.Namespace, svc: dict) -> tuple[str, int]:
    """``--listen``, else ``[service] listen``, else 127.0.0.1:DEFAULT_PORT."""
    from dualarm.service.server import DEFAULT_PORT

    return parse_hostport(args.listen or svc.get("listen") or f"127.0.0.1:{DEFAULT_PORT}",
                          "--listen" if args.listen or "listen" not in svc
                          else "[service] listen of --config")


def _monitor_server(args: argparse.Namespace, cfg, svc: dict, address: tuple[str, int],
                    keys, pub):
    """(MonitorServer, policy) of the options and the config; closes ``pub`` on an error."""
    from dualarm.cli._common import CLIError, fault_hold_of, user_error
    from dualarm.service.server import DEFAULT_TIMEOUT, MonitorServer

    host, port = address
    timeout = args.timeout if args.timeout is not None else svc.get("timeout", DEFAULT_TIMEOUT)
    if args.epoch_file is not None and keys is None:
        if pub is not None:
            pub.close()
        raise CLIError("--epoch-file belongs to protocol 2 (--key-file)")
    epoch_file = None if keys is None else (args.epoch_file or f"{args.key_file}.epochs")
    try:
        policy = _monitor_policy(args, cfg)
        srv = MonitorServer(
            cfg.system, policy, listen=(host, port), keys=keys,
            protocol=args.protocol or 2, allow_remote=_allow_remote(args, svc),
            timeout=float(timeout), idle=float(svc.get("idle", 1.0)),
            fault_hold=fault_hold_of(args, cfg), log=args.log or None,
            log_queue=int(svc.get("log_queue", 120_000)),
            status_interval=None if args.quiet else float(svc.get("status_interval", 1.0)),
            kernel_timestamps=not args.no_kernel_timestamps, publisher=pub,
            epoch_file=epoch_file)
    except (ValueError, OSError) as exc:
        if pub is not None:
            pub.close()
        if isinstance(exc, ValueError):
            hint = ("; put it elsewhere with --epoch-file PATH"
                    if str(exc).startswith("cannot write the epoch file") else "")
            raise CLIError(f"{user_error(exc, _server_words(args, svc))}{hint}") from exc
        raise CLIError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
    return srv, policy


def _server_words(args: argparse.Namespace, svc: dict) -> dict[str, str]:
    """The monitor's parameter names in the words of where each value came from: the flag,
    or the ``[service]`` key of ``--config`` (a message about a value the file set names
    the file's key)."""
    words = dict(_MONITOR_FLAGS)
    for key, flag in (("listen", "listen"), ("allow_remote", "allow_remote"),
                      ("timeout", "timeout")):
        if not getattr(args, flag, None) and key in svc:
            words[key] = f"[service] {key} of --config"
    return words


def _print_monitor_start(args: argparse.Namespace, cfg, srv, policy, keys, pub,
                         prio: str) -> None:
    h, p = srv.address
    shown = f"[{h}]:{p}" if ":" in h else f"{h}:{p}"
    print(f"dualarm monitor: listening on {shown} (protocol {srv.protocol}"
          f"{', authenticated' if keys is not None else ', NOT authenticated'}, "
          f"timeout {srv.timeout * 1e3:g} ms, fault hold {srv.engine.fault_hold:g} s, "
          f"policy {policy.kind}, log {args.log or 'none'}, {prio}); Ctrl-C to stop",
          flush=True)
    from dualarm.cli._system import system_summary

    head, what, _ = system_summary(args, cfg)
    print(f"dualarm monitor: system {head}: {what}", flush=True)
    if pub is not None:
        print(f"dualarm monitor: status stream on {pub.address[0]}:{pub.address[1]} "
              f"({'signed with the status key' if pub.signed else 'UNSIGNED'}, at most "
              f"{args.publish_rate:g} Hz; `dualarm view --monitor`)", flush=True)


def _report_monitor_summary(summary: dict) -> int:
    """Print the final line (and a warning if ticks are missing from the log); the exit
    status: 1 if some tick is not in the log."""
    lat = {k: (math.nan if v is None else v) for k, v in summary["latency_us"].items()}
    lat_txt = ("latency -" if not all(math.isfinite(lat[k]) for k in ("p50", "p99", "max"))
               else f"latency p50 {lat['p50']:.1f} p99 {lat['p99']:.1f} max "
                    f"{lat['max']:.1f} us")
    drops = {k: v for k, v in summary["drops"].items() if v}
    log = summary.get("log")
    print(f"dualarm monitor: stopped after {summary['duration_s']:.1f} s: received "
          f"{summary['received']}, ticks {summary['ticks']}, drops {drops or 0}, fault ticks "
          f"{summary['faults'] or 0} (the fault hold's not counted), {lat_txt}"
          + (f", log rows {log['written']}/{log['queued']} (not logged: {log['not_logged']})"
             if log else ""), flush=True)
    if log and (log["not_logged"] or log["written"] != log["queued"]):
        print(f"dualarm monitor: WARNING: {log['queued'] - log['written']} ticks are NOT in "
              f"the log {log['path']}", file=sys.stderr)
        return 1
    if log and log.get("error"):   # every tick written, but is the header there?
        try:
            empty = os.path.getsize(log["path"]) == 0
        except OSError:
            empty = True
        if empty:
            print(f"dualarm monitor: WARNING: the log {log['path']} is empty: its header "
                  f"could not be written ({log['error']}), so it is not a readable log",
                  file=sys.stderr)
            return 1
    return 0


def _cmd_monitor(args: argparse.Namespace) -> int:
    import gc

    from dualarm.cli._common import (
        load_system_arg,
        preset_arg,
        require_seven_joints,
    )
    from dualarm.service.realtime import set_realtime

    if args.json_file:  # refused now, not after the run (the counts would be lost)
        check_json_file(args.json_file, overwrite=args.overwrite, others={
            "--log": args.log, "--key-file": args.key_file, "--config": args.config,
            "--epoch-file": args.epoch_file or (f"{args.key_file}.epochs"
                                                if args.key_file else None)})
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    require_seven_joints(cfg.system)
    svc = _service_table(cfg)
    address = _listen_address(args, svc)
    keys = _monitor_keys(args)
    pub = _status_publisher(args, cfg, svc, keys)
    srv, policy = _monitor_server(args, cfg, svc, address, keys, pub)
    with srv:
        prio = set_realtime(args.realtime, "dualarm monitor")
        # the set-up's objects (numba, the system, ...) out of the cyclic collector's reach:
        # a full collection over them would stall the loop for tens of ms. Before the start
        # line: a controller starts sending when it reads it
        gc.collect()
        gc.freeze()
        _print_monitor_start(args, cfg, srv, policy, keys, pub, prio)
        try:
            srv.serve(install_signals=True, duration=args.duration)
        finally:
            if pub is not None:
                pub.close()
    summary = srv.summary()  # after close: the log counts are final
    written = write_json(args.json_file, summary, overwrite=args.overwrite) \
        if args.json_file else True
    rc = _report_monitor_summary(summary)
    return rc if written else max(rc, 1)


def _cmd_feed(args: argparse.Namespace) -> int:
    import numpy as np

    from dualarm.cli._common import CLIError
    from dualarm.cli._system import say_warnings
    from dualarm.logs import LogFormatError
    from dualarm.service.client import Client
    from dualarm.service.feed import feed, feed_source
    from dualarm.service.server import DEFAULT_PORT

    server = parse_hostport(args.server or f"127.0.0.1:{DEFAULT_PORT}", "--server")
    keys = _keys_arg(args.key_file, (args.arm,))
    if keys is None and args.protocol != 1:
        raise CLIError("dualarm feed needs --key-file FILE (the monitor's key file), or "
                       "--protocol 1 for a monitor started with --protocol 1")
    try:
        src = feed_source(args.source, args.arm, degrees=args.degrees)
    except (LogFormatError, ValueError, ImportError) as exc:
        raise CLIError(str(exc)) from exc
    t, q = src.t, src.q
    say_warnings("feed", src.warnings)
    judged = ""
    if src.system is not None and src.system.monitor is not None:
        m = src.system.monitor   # what judged the recorded rows (the monitor has its own)
        judged = f", judged with policy {m.get('policy')}, fault hold {m.get('fault_hold')} s"
    print(f"dualarm feed: {args.source} records "
          + (f"the system {src.system.label}{judged}" if src.system is not None
             else "no system")
          + "; the monitor judges with its own (its start-up line names it)", flush=True)
    from dualarm.analysis.replay import RADIANS_SUSPECT_MAX

    if args.degrees and len(q) and float(np.max(np.abs(q))) < RADIANS_SUSPECT_MAX:
        print(f"dualarm feed: note: every joint angle is within "
              f"±{math.degrees(RADIANS_SUSPECT_MAX):.1f}° after --degrees: the log is "
              "probably in radians; feed it without --degrees", file=sys.stderr, flush=True)
    beyond = int(np.count_nonzero(np.any(np.abs(q) > math.pi, axis=1)))
    if beyond > len(q) // 2:  # no revolute joint of an LBR iiwa turns beyond pi
        print(f"dualarm feed: note: {beyond} of {len(q)} rows have an angle beyond ±π rad; "
              f"the monitor drops them as out of limits"
              + ("" if args.degrees else ": is the log in degrees? (--degrees)"),
              file=sys.stderr, flush=True)
    with Client(args.arm, server, key=keys, timeout=args.timeout) as c:
        print(f"dualarm feed: {args.arm} arm, {len(t)} rows from {args.source} -> "
              f"{server[0]}:{server[1]} (protocol {c.version}, epoch {c.epoch})", flush=True)
        try:
            r = feed(c, t, q, rate=args.rate, loop=args.loop, duration=args.duration)
        except ValueError as exc:
            raise CLIError(str(exc)) from exc
    print(f"dualarm feed: sent {r['sent']}, answered {r['received']}, last state "
          f"{r['last_state']} {r['last_fault'] or ''}".rstrip()
          + f", link faults {r['link_faults']}", flush=True)
    if r["link_faults"] or r["link_fault"] or not r["received"]:
        ms = f"{args.timeout * 1e3:g} ms"
        kinds = r["link_fault_kinds"]
        what = "; ".join(x for x in (
            f"{kinds['no_answer']} without a valid answer for more than {ms}"
            if kinds.get("no_answer") else "",
            f"{kinds['stale_answer']} whose newest answer judged a joint state sent more "
            f"than {ms} before" if kinds.get("stale_answer") else "") if x)
        print(f"dualarm feed: FAULT: {r['link_faults']} link fault episode(s)"
              + (f" ({what})" if what else "")
              + (", never answered" if not r["received"] else "")
              + (f": {r['why']}" if r["why"] else ""), file=sys.stderr, flush=True)
        return 1
    return 0


#: Where ``dualarm keygen`` suggests the key file: outside any working tree.
SUGGESTED_KEY_FILE = "~/.config/dualarm/keys"


def _cmd_keygen(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dualarm.cli._common import CLIError, git_worktree_of
    from dualarm.service.protocol import generate_keys, load_keys, write_keys

    if (args.only is None) != (args.source is None):
        raise CLIError("--only NAME and --from FILE go together (copy one key of FILE)")
    keys = generate_keys() if args.only is None else \
        _keys_arg(str(Path(args.source).expanduser()), (args.only,)).only(args.only)
    out = Path(args.out).expanduser()
    tree = git_worktree_of(out)
    if tree is not None:
        print(f"dualarm keygen: warning: {out} is inside the git working tree {tree}; keep "
              f"the secret out of it (e.g. {SUGGESTED_KEY_FILE} or /etc/dualarm/keys)",
              file=sys.stderr, flush=True)
    try:
        if not out.parent.exists():
            out.parent.mkdir(parents=True, mode=0o700)
        write_keys(out, keys)
    except FileExistsError:
        raise CLIError(f"{out} exists; a key file is never overwritten (remove it first to "
                       "replace the keys)") from None
    except OSError as exc:
        raise CLIError(f"cannot write {out}: {exc.strerror or exc}") from None
    if args.only is not None:
        load_keys(out, arms=(args.only,))   # what was written reads back
        print(f"dualarm keygen: wrote the {args.only} key of {args.source} to {out} "
              "(mode 0600)", flush=True)
        return 0
    print(f"dualarm keygen: wrote the left, right and status keys to {out} (mode 0600); "
          "the monitor needs left and right (and status to --publish), each controller "
          "only its own line, a viewer only the status line (docs/reference/protocol.md)",
          flush=True)
    return 0


#: ``dualarm loadtest --json`` without FILE: print the results on stdout.
_STDOUT = "-"


def _cmd_loadtest(args: argparse.Namespace) -> int:
    from dualarm.service import loadtest as LT

    to_stdout = args.json == _STDOUT
    json_file = args.json_file or (None if args.json in (None, _STDOUT) else args.json)
    if json_file:
        check_json_file(json_file, overwrite=args.overwrite, others={"--output": args.output})
    out, results = [], {}
    server_args: tuple[str, ...] = ()
    if args.no_kernel_timestamps:
        server_args += ("--no-kernel-timestamps",)
    if args.fault_hold is not None:
        server_args += ("--fault-hold", repr(args.fault_hold))
    if not args.faults_only:
        print(f"dualarm loadtest: 2 arms x {args.rate:g} Hz for {args.duration:g} s ...",
              file=sys.stderr, flush=True)
        results["load"] = r = LT.run_load(
            duration=args.duration, rate=args.rate, timeout=args.timeout,
            realtime=args.realtime, protocol=args.protocol or 2,
            server_args=server_args, separate=not args.shared_cpus)
        out.append(LT.format_load_table(r))
    if args.faults or args.faults_only:
        print("dualarm loadtest: fault scenarios (4 s each, fresh server each) ...",
              file=sys.stderr, flush=True)
        results["faults"] = res = LT.run_faults(rate=args.rate, timeout=args.timeout,
                                                realtime=args.realtime,
                                                protocol=args.protocol or 2,
                                                server_args=server_args,
                                                separate=not args.shared_cpus)
        out.append(f"Faults: 2 arms x {args.rate:g} Hz, 4 s per scenario, fault window 1-3 s\n\n"
                   + LT.format_fault_table(res))
    text = "\n".join(out)
    if to_stdout:  # stdout is the JSON alone; the tables go to stderr
        print(json.dumps(jsonable(results), allow_nan=False), flush=True)
        print(text, file=sys.stderr)
    else:
        print(text)
    if args.output:
        with open(args.output, "a", encoding="utf-8") as f:
            f.write(text + "\n")
    if json_file and not write_json(json_file, results, overwrite=args.overwrite):
        return 1
    return 0


def register(subparsers) -> None:
    """Add the service commands to the ``dualarm`` parser."""
    from dualarm.cli._common import (
        HIDDEN,
        add_json_file_arg,
        add_overwrite_arg,
        add_system_args,
        fault_hold_type,
        positive_arg,
        watchdog_timeout_arg,
    )
    from dualarm.geometry.presets import DEFAULT_PRESET

    m = subparsers.add_parser(
        "monitor", help="run the real-time monitor service (UDP, both arm controllers)",
        description="Receive both arms' joint states over UDP, compute the minimum distance "
                    "on every new state, answer each controller with the state and "
                    "stiffness; watchdog and fail-safe. Protocol: docs/reference/protocol.md.")
    m.add_argument("--listen", metavar="HOST:PORT",
                   help="address to bind (default 127.0.0.1:47474; port 0 = any free port)")
    m.add_argument("--allow-remote", action="store_true",
                   help="allow binding to a non-loopback address (needs --key-file)")
    m.add_argument("--key-file", metavar="FILE",
                   help="both arms' keys (dualarm keygen; mode 0600): protocol 2")
    m.add_argument("--protocol", type=int, choices=(1, 2),
                   help="2 (default, needs --key-file) or 1 (unauthenticated, loopback only)")
    add_system_args(m, default_preset=DEFAULT_PRESET, policy=True, fault_hold=True,
                    config_help="TOML system description ([service], [monitor] tables are "
                                "read too)",
                    policy_help="stiffness policy (default: [monitor] of the config, else "
                                "paper)")
    m.add_argument("--epoch-file", metavar="FILE",
                   help="protocol 2: where the server keeps its last epoch and the arms' "
                        "high-water marks across restarts (default: the key file + "
                        "'.epochs'; docs/reference/protocol.md)")
    m.add_argument("--log", metavar="FILE",
                   help="CSV log of every tick; a live log is never replaced: an existing "
                        "FILE is refused, even with --overwrite")
    m.add_argument("--timeout", type=watchdog_timeout_arg, metavar="S",
                   help="watchdog timeout in s (default 0.005)")
    m.add_argument("--duration", type=positive_arg, metavar="S", help="stop after S seconds")
    add_json_file_arg(m, help="write the final counts as JSON to FILE at exit",
                      aliases=("--stats-json",))
    add_overwrite_arg(m, help="replace an existing --json-file (never the --log, key, "
                              "epoch or config file)")
    m.add_argument("--quiet", action="store_true", help="no status line (datagrams that fail "
                   "authentication are still reported)")
    m.add_argument("--no-kernel-timestamps", action="store_true",
                   help="arrival time = when the server reads the socket (for comparison; "
                        "default: the kernel's receive time, SO_TIMESTAMPNS)")
    m.add_argument("--realtime", type=realtime_priority, nargs="?", const=50, metavar="PRIO",
                   help="run the loop under SCHED_FIFO (default priority 50; needs "
                        "CAP_SYS_NICE); the log writer process keeps normal priority")
    m.add_argument("--publish", metavar="HOST:PORT",
                   help="publish a decimated status stream for `dualarm view --monitor` on "
                        "this UDP address (its own socket; docs/guides/view.md)")
    m.add_argument("--view-port", dest="publish", metavar="HOST:PORT", help=HIDDEN)
    m.add_argument("--publish-rate", type=positive_arg, default=50.0, metavar="HZ",
                   help="status stream rate (default 50 Hz, 1..1000)")
    m.set_defaults(func=_cmd_monitor)

    f = subparsers.add_parser("feed", help="play one recorded arm to the monitor service",
                              description="Send one arm's joint angles from a log (CSV or "
                                          "Parquet) to the monitor at the log's own pace "
                                          "(or --rate).")
    f.add_argument("--arm", required=True, choices=("left", "right"),
                   help="the arm this feed plays (its key and its q_<arm>_1..7 columns)")
    f.add_argument("--from", dest="source", required=True, metavar="LOG",
                   help="CSV or Parquet log (dualarm.logs schema; t and q_<arm>_1..7 are "
                        "used)")
    f.add_argument("--degrees", action="store_true", help="the log's angles are in degrees")
    f.add_argument("--server", metavar="HOST:PORT", help="monitor address "
                   "(default 127.0.0.1:47474)")
    f.add_argument("--key-file", metavar="FILE", help="key file with this arm's key")
    f.add_argument("--protocol", type=int, choices=(1, 2),
                   help="2 (default, needs --key-file) or 1 (unauthenticated, loopback)")
    f.add_argument("--timeout", type=watchdog_timeout_arg, default=0.1, metavar="S",
                   help="link fault when no answer to a joint state sent in the last S s "
                        "comes (default 0.1, at most 1); reported, and the exit status is 1")
    f.add_argument("--rate", type=positive_arg, metavar="HZ", help="fixed rate instead of t")
    f.add_argument("--loop", action="store_true", help="start again after the last row")
    f.add_argument("--duration", type=positive_arg, metavar="S",
                   help="stop after S seconds (default: end of log; 600 with --loop)")
    f.set_defaults(func=_cmd_feed)

    lt = subparsers.add_parser("loadtest", help="load and fault test of the monitor service",
                               description="Start a monitor server process and drive two "
                                           "arms at --rate Hz each on loopback. The summary "
                                           "gives the server's latency (kernel arrival -> "
                                           "answers sent) and its two parts: the wait in the "
                                           "socket (arrival -> read) and the processing (read "
                                           "-> answers sent).")
    lt.add_argument("--duration", type=positive_arg, default=60.0, metavar="S",
                    help="load test length (default 60 s)")
    lt.add_argument("--rate", type=positive_arg, default=1000.0, metavar="HZ",
                    help="joint states per second per arm (default 1000)")
    lt.add_argument("--timeout", type=watchdog_timeout_arg, default=0.005, metavar="S",
                    help="server watchdog timeout (default 0.005 s)")
    lt.add_argument("--faults", action="store_true", help="also run the fault scenarios")
    lt.add_argument("--realtime", type=realtime_priority, nargs="?", const=50,
                    metavar="PRIO", help="run the server loop and the generator under "
                                         "SCHED_FIFO (default priority 50, 1..99)")
    lt.add_argument("--faults-only", action="store_true", help="only the fault scenarios")
    lt.add_argument("--shared-cpus", action="store_true",
                    help="let the server's loop share its CPU with the generator and the log "
                         "writer (default: a CPU of its own when there are two or more, as "
                         "arm controllers on other machines)")
    lt.add_argument("--protocol", type=int, choices=(1, 2),
                    help="2 (default: a temporary key file is generated) or 1")
    lt.add_argument("--no-kernel-timestamps", action="store_true",
                    help="server without kernel receive timestamps (for comparison)")
    lt.add_argument("--fault-hold", type=fault_hold_type, default=None, metavar="S",
                    help="the server's --fault-hold (default: the server's, 0.25 s)")
    lt.add_argument("--markdown-file", dest="output", metavar="FILE",
                    help="append the markdown tables to FILE (appended, never replaced)")
    lt.add_argument("--output", dest="output", metavar="FILE", help=HIDDEN)  # alias
    lt.add_argument("--json", nargs="?", const=_STDOUT, default=None, metavar="FILE",
                    help="print the raw results as one JSON object on stdout (the tables go "
                         "to stderr); with FILE, the alias of --json-file FILE")
    add_json_file_arg(lt, help="write the raw results as one JSON object to FILE")
    add_overwrite_arg(lt, help="replace an existing --json-file")
    lt.set_defaults(func=_cmd_loadtest)

    k = subparsers.add_parser(
        "keygen", help="write a key file for the monitor protocol 2",
        description="Write three random 32-byte HMAC-SHA256 keys (left, right, status) to a "
                    "new file with mode 0600 (missing folders are created with mode 0700). "
                    f"The keys are never printed. Keep the file outside any source tree, e.g. "
                    f"{SUGGESTED_KEY_FILE} or /etc/dualarm/keys: a key file inside a git "
                    "working tree is written with a warning.")
    k.add_argument("--out", required=True, metavar="FILE",
                   help=f"new key file, e.g. {SUGGESTED_KEY_FILE} (never overwritten: remove "
                        "it first to replace the keys)")
    k.add_argument("--only", choices=("left", "right", "status"),
                   help="with --from: copy only this key (a controller's own line, or the "
                        "status line for a viewer) into the new file")
    k.add_argument("--from", dest="source", metavar="FILE",
                   help="with --only: the key file to copy the key from")
    k.set_defaults(func=_cmd_keygen)
