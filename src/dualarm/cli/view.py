"""``dualarm view LOG`` and ``dualarm view --monitor HOST:PORT`` (heavy imports in handlers).

Both serve one page at ``--listen`` (default 127.0.0.1:8080, loopback unless
``--allow-remote``). Errors the page can show (a log that fails to read, a monitor that
does not answer) are printed as one line on stderr AND shown on the page, which keeps being
served until Ctrl-C (exit code 2 after an unread log); errors that leave no page to show
(viser missing, the port taken) exit 2 at once.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import threading
import time
from collections import deque

__all__ = ["DEFAULT_LISTEN", "STALE_AFTER", "register"]

DEFAULT_LISTEN = "127.0.0.1:8080"
#: Live mode: no STATUS for this long (s) and the page shows everything as unknown.
STALE_AFTER = 0.5
_FPS = 30.0
#: Live mode: a refused (forged, replayed, unsigned) status is reported for this long, s.
_REFUSED_SHOWN = 5.0


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _say(msg: str) -> None:
    print(f"dualarm view: {msg}", flush=True)


def _err(msg: str) -> None:
    print(f"dualarm view: error: {msg}", file=sys.stderr, flush=True)


def _stopper(duration: float | None) -> threading.Event:
    """An event set by SIGINT/SIGTERM (and after ``duration`` s)."""
    import signal

    ev = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: ev.set())
    if duration is not None:
        timer = threading.Timer(duration, ev.set)
        timer.daemon = True
        timer.start()
    return ev


def _open_page(args, system, title: str, replay=None):
    from dualarm.cli._common import CLIError
    from dualarm.cli.service import parse_hostport
    from dualarm.service.server import is_loopback
    from dualarm.view.page import ViewPage

    host, port = parse_hostport(args.listen, "--listen")
    if not is_loopback(host) and not args.allow_remote:
        raise CLIError(f"--listen host {host!r} is not a loopback address; the page would be "
                       "visible to the network: pass --allow-remote to do it anyway")
    if port != 0 and _port_taken(host, port):   # before viser, which prints a banner
        raise CLIError(f"cannot serve on {host}:{port}: the port is in use")
    try:
        page = ViewPage(system, host=host, port=port, title=title, replay=replay)
    except ImportError as exc:
        raise CLIError(str(exc)) from exc
    except OSError as exc:
        raise CLIError(f"cannot serve on {args.listen}: {exc.strerror or exc}") from exc
    if port != 0 and page.port != port:   # viser moves to the next free port silently
        page.close()
        raise CLIError(f"cannot serve on {host}:{port}: the port is in use")
    shown = f"[{host}]" if ":" in host else host
    _say(f"serving http://{shown}:{page.port}/ (read-only; Ctrl-C to stop)")
    return page


def _port_taken(host: str, port: int) -> bool:
    """Whether a TCP listener holds ``host:port`` (a bind that fails with EADDRINUSE)."""
    import errno
    import socket

    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def _window(t, t_now: float, window: float) -> slice:
    import numpy as np

    lo = int(np.searchsorted(t, t_now - window, side="left"))
    hi = int(np.searchsorted(t, t_now, side="right"))
    return slice(lo, hi)


def _cmd_view(args: argparse.Namespace) -> int:
    from dualarm.cli._common import CLIError, load_system_arg, preset_arg

    if (args.log is None) == (args.monitor is None):
        raise CLIError("give either a LOG or --monitor HOST:PORT (one of them)")
    if args.key_file is not None and args.monitor is None:
        raise CLIError("--key-file verifies the status stream of --monitor; a LOG needs none")
    cfg = load_system_arg(args.config, preset=preset_arg(args))
    if args.log is not None:
        return _replay(args, cfg)
    return _live(args, cfg)


def _read(path):
    """The log (or LogFormatError), its warnings printed as one line each."""
    import warnings

    from dualarm.cli._system import say_warnings
    from dualarm.logs import LogWarning, read_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        rec = read_log(path, required=("t",))
    say_warnings("view", rec.warnings)
    return rec


def _replay(args, cfg) -> int:
    from pathlib import Path

    from dualarm.cli._common import CLIError
    from dualarm.cli._system import judging_system
    from dualarm.cli.analysis import policy_arg, policy_given, replay_settings
    from dualarm.logs import LogFormatError
    from dualarm.view.frames import LogFrames
    from dualarm.view.page import WINDOW

    policy_arg(args, cfg)   # a bad [monitor] table: refused before the log is read
    error = ""
    frames = None
    system = cfg.system
    try:
        rec = _read(args.log)
        judge = judging_system(args, cfg, rec.system, source=args.log)
        system = judge.system
        _say(judge.line)
        if len(rec) == 0:
            raise LogFormatError(f"{args.log}: no rows after the header")
        live = "held" in rec.present   # a live log of the monitor (its fault hold)
        if "dc" in rec.present:
            # a full log is shown as recorded only when its rows are the verdicts of the
            # system and policy it is shown with; else it is replayed from its angles
            from dualarm.analysis.replay import replay_reason

            name = Path(args.log).name
            why = replay_reason(rec.system, judge.record, policy=policy_given(args, cfg),
                                fault_hold="fault_hold" in cfg.sections.get("service", {}),
                                degrees=args.degrees, name=name)
            if why:
                from dualarm.logs import REPLAY_COLUMNS

                _say(f"{name} is a full log; replayed from its joint angles ({why}), not "
                     "shown as recorded")
                rec.present = tuple(c for c in rec.present if c in REPLAY_COLUMNS)
        if "dc" not in rec.present:
            missing = [c for c in ("t", *(f"q_{s}_{i}" for s in ("left", "right")
                                          for i in range(1, 8))) if c not in rec.present]
            if missing:
                raise LogFormatError(f"{args.log}:1: neither dc nor the joint angles "
                                     f"{missing} to compute it")
            if args.degrees:
                import numpy as np

                rec.q_left = np.radians(rec.q_left)
                rec.q_right = np.radians(rec.q_right)
        if "dc" not in rec.present:   # replayed: with the settings the log records, if any
            st = replay_settings(args, cfg, rec.system, args.log,
                                 live_log=live)
            _say(f"policy {st.policy.kind}" + (f" ({st.policy_why})" if st.policy_why else "")
                 + f", fault hold {st.fault_hold:g} s"
                 + (f" ({st.fault_hold_why})" if st.fault_hold_why else ""))
            frames = LogFrames(rec, system, st.policy, fault_hold=st.fault_hold)
        else:
            frames = LogFrames(rec, system)
        if len(frames) == 0:
            raise LogFormatError(f"{args.log}: no row with a finite t")
        if len(frames) < len(rec):   # rows it cannot place in time are not drawn: say so
            _say(f"{len(rec) - len(frames)} of {len(rec)} rows have no finite t and are "
                 "not shown")
    except (LogFormatError, ValueError, ImportError, CLIError) as exc:
        error = str(exc)
    if frames is None:
        page = _open_page(args, system, f"dualarm view: {Path(args.log).name}")
        page.show_error(f"cannot show the log: {error}")
        page.show_unknown("no data: the log could not be read")
        page.details.content = ""
        _err(f"{error} (the page says so too; Ctrl-C to stop)")
        stop = _stopper(args.duration)
        stop.wait()
        page.close()
        return 2
    t = frames.t
    dt = float(max(min(float(abs(t[-1] - t[0])) / 2000.0, 0.1), 1e-6)) if len(t) > 1 else 0.001
    title = f"dualarm view: {Path(args.log).name} ({len(frames)} rows" + \
        (f"; {frames.computed})" if frames.computed else ")")
    page = _open_page(args, system, title,
                      replay=(float(t[0]), float(t[-1]), dt))
    page.show_system(judge.line.removeprefix("system: "))
    notes = _log_notes(frames)
    for w in rec.warnings:   # what the reader left out (a cut last line): on the page too
        notes += f"  \nwarning: {w}"
    if frames.computed:   # a joint log: say, as replay does, when its angles look wrong
        from dualarm.analysis.replay import Summary
        from dualarm.cli._system import limit_notes

        summary = Summary(threshold=system.threshold)
        summary.add(frames.log)
        for line in limit_notes(summary.result(), judge.record.label,
                                 degrees=args.degrees, bag=False, command="view"):
            _say(line)
            notes += f"  \n{line}"
    series = {"dc": frames.series("dc"), "df": frames.series("threshold"),
              "k_left": frames.series("stiffness_left"),
              "k_right": frames.series("stiffness_right")}
    t_cur = float(t[0]) if args.at is None else min(max(args.at, float(t[0])), float(t[-1]))
    if args.at is not None and t_cur != args.at:
        line = (f"--at {args.at:g} s is outside the log ({float(t[0]):g} .. "
                f"{float(t[-1]):g} s): showing t = {t_cur:g} s")
        _say(line)
        notes += f"  \n{line}"
    page.slider.value = t_cur
    set_value = page.slider.value
    stop = _stopper(args.duration)
    last_k = -1
    last_wall = time.monotonic()
    try:
        while not stop.is_set():
            now = time.monotonic()
            if page.slider.value != set_value:    # moved by the user
                t_cur = float(page.slider.value)
            elif page.playing:
                t_cur += page.speed * (now - last_wall)
                if t_cur >= float(t[-1]):
                    t_cur = float(t[-1])
                    page.play_button.label = "Play"
                    page.playing = False
                page.slider.value = t_cur
            set_value = page.slider.value
            last_wall = now
            k = frames.index_at(t_cur)
            if not page.clients():
                last_k = -1     # nobody looks: draw nothing, redraw for the next browser
            elif k != last_k:
                fr = frames.frame(k)
                w = _window(t, fr.t, WINDOW)
                page.draw(fr, history={"t": t[w], **{n: v[w] for n, v in series.items()}},
                          notes=notes)
                last_k = k
            stop.wait(1.0 / _FPS)
    finally:
        page.close()
    return 0


def _log_notes(frames) -> str:
    """Markdown: the whole log's detections and faults by reason (counts of rows)."""
    from collections import Counter

    st = frames.log.state[frames.rows]
    fa = Counter(str(f) for f in frames.log.fault[frames.rows] if f)
    det = int((st == "detected").sum())
    faults = ", ".join(f"{k} {v}" for k, v in sorted(fa.items())) or "none"
    out = (f"**whole log**: {len(frames)} rows, {det} detected, "
           f"{int((st == 'fault').sum())} fault (by reason: {faults})")
    import numpy as np

    t = np.asarray(frames.log.t, dtype=np.float64)
    t = t[np.isfinite(t)]
    back = int(np.count_nonzero(np.diff(t) < 0))
    if back:   # shown in time order: say that the file's order is not
        out += (f"  \nwarning: t goes back {back} time(s) in the file (rows repeated or "
                "out of order?): shown in time order")
    return out


def _live(args, cfg) -> int:
    import numpy as np

    from dualarm.cli._common import CLIError
    from dualarm.cli.service import parse_hostport
    from dualarm.service.status_stream import StatusSubscriber, system_id
    from dualarm.view.frames import frame_from_status
    from dualarm.view.page import WINDOW

    host, port = parse_hostport(args.monitor, "--monitor")
    key = None
    if args.key_file is not None:
        from dualarm.service.keys import load_keys

        try:
            key = load_keys(args.key_file, arms=("status",)).status
        except ValueError as exc:
            raise CLIError(str(exc)) from None
    try:
        sub = StatusSubscriber((host, port), key=key)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    page = _open_page(args, cfg.system, f"dualarm view: live from {host}:{port}")
    from dualarm.logs import log_system

    own = log_system(cfg.system, name=cfg.preset if args.config is None else None).label
    page.show_system(f"{own}, this viewer's own until the monitor's is known")
    drawn = _Drawn(cfg.system, system_id(cfg.system))
    hist: deque = deque(maxlen=int(WINDOW * 1000))   # 1000 Hz at most
    stop = _stopper(args.duration)
    started = time.monotonic()
    last_seen = None
    last_t = -math.inf
    shown_error = ""
    ever = False
    refused_seen = 0
    refused_until = -math.inf
    refused_msg = ""
    page.show_unknown(f"waiting for the monitor at {host}:{port}")
    try:
        while not stop.is_set():
            st = sub.poll(1.0 / _FPS)
            now = time.monotonic()
            problem = ""
            if sub.bad > refused_seen:     # forged, replayed, unsigned: said for 5 s
                refused_seen = sub.bad
                refused_until = now + _REFUSED_SHOWN
                refused_msg = (f"{sub.bad} status datagram(s) REFUSED so far (not shown): "
                               f"{sub.last_refusal}")
            if st is not None:
                ever = True
                last_seen = now
                page.show_trust("verified" if st.signed else "unsigned")
                if now < refused_until:
                    problem = refused_msg
                if st.t < last_t:       # the monitor restarted
                    hist.clear()
                last_t = st.t
                hist.append((st.t, st.dc, st.stiffness_left, st.stiffness_right, st.df))
                drawn_problem = drawn.follow(sub, st, page)
                problem = problem or drawn_problem
                if page.clients():   # nobody looks: keep the history, draw nothing
                    fr = frame_from_status(st, drawn.system,
                                           same_system=st.system_id == drawn.sid)
                    h = np.array(hist)
                    h = h[h[:, 0] >= st.t - WINDOW]
                    page.draw(fr, history={"t": h[:, 0], "dc": h[:, 1], "k_left": h[:, 2],
                                           "k_right": h[:, 3], "df": h[:, 4]})
            else:
                since = now - (last_seen if last_seen is not None else started)
                if since > STALE_AFTER:
                    page.show_trust("")   # nothing current is verified: no green line
                    if now < refused_until:
                        problem = refused_msg
                    elif sub.error:
                        problem = sub.error
                    else:
                        problem = (f"no status from {host}:{port} for {since:.1f} s: the "
                                   "monitor is stopped or stuck, it is not running with "
                                   "--publish there, it has no ticks (no arm connected) or "
                                   "none judged on time (a backlog after a stall), or it "
                                   "signs its stream and "
                                   + ("this viewer's status key is not its own"
                                      if key is not None else
                                      "this viewer has no --key-file (its status key)"))
                    page.show_unknown(f"no status for {since:.1f} s: unknown")
            if problem != shown_error:
                page.show_error(problem)
                if problem and _gist(problem) != _gist(shown_error):   # said once
                    _err(problem)
                shown_error = problem
    finally:
        sub.close()
        page.close()
    return 0 if ever else 2


def _gist(problem: str) -> str:
    """A problem line without its numbers (its running time, its counts): the console
    says it again only when something else is wrong, the banner keeps it current."""
    return re.sub(r"\d+(\.\d+)?", "#", problem)


class _Drawn:
    """The system the live page draws: the viewer's own until the monitor's SYSTEM datagram
    describes the one its STATUS names, then the monitor's."""

    def __init__(self, system, sid: int) -> None:
        self.system = system
        self.sid = sid
        self._failed = -1

    def follow(self, sub, st, page) -> str:
        """Switch to the monitor's system when known; the banner text ("" when fine)."""
        msg = sub.system_message
        if st.system_id in (0, self.sid):
            return ""
        if msg is not None and msg.system_id == st.system_id and msg.seq != self._failed:
            from dualarm.logs import LogFormatError

            try:
                rec = msg.log_system()
            except LogFormatError as exc:
                self._failed = msg.seq
                return f"cannot draw the monitor's system: {exc}"
            page.set_system(rec.system)
            self.system, self.sid = rec.system, st.system_id
            _say(f"drawing the monitor's system: {rec.label}")
            page.show_system(f"{rec.label}, the monitor's")
            return ""
        return ("the monitor's system is not known yet (no SYSTEM datagram from it): the arms "
                "are drawn from this viewer's --config / --preset; dc and the state are the "
                "monitor's")


def register(subparsers) -> None:
    """Add ``dualarm view`` to the ``dualarm`` command line."""
    from dualarm.cli._common import add_system_args, positive_arg
    from dualarm.geometry.presets import DEFAULT_PRESET

    v = subparsers.add_parser(
        "view", help="browser view of both arms, the closest pair and dc (log or live)",
        description="Serve a read-only page (viser) with both arms in 3D, the closest pair "
                    "coloured by state, dc, its strip chart with df, the commanded "
                    "stiffness, faults and the service's drop counters; from a log (time "
                    "slider, play/pause, speed) or live from `dualarm monitor --publish`. "
                    "docs/guides/view.md.")
    v.add_argument("log", metavar="LOG", nargs="?", help="CSV or Parquet log (a full log, or a "
                   "joint log: then replayed with the policy)")
    v.add_argument("--monitor", metavar="HOST:PORT", help="the status stream of a running "
                   "`dualarm monitor --publish HOST:PORT`")
    v.add_argument("--key-file", metavar="FILE", help="--monitor: a key file with the "
                   "status key (its `status` line): only signed, verified statuses are "
                   "shown; without it the stream must be unsigned and the page says so")
    v.add_argument("--listen", metavar="HOST:PORT", default=DEFAULT_LISTEN,
                   help=f"where to serve the page (default {DEFAULT_LISTEN}; port 0: any)")
    v.add_argument("--allow-remote", action="store_true",
                   help="allow serving on a non-loopback address")
    add_system_args(v, default_preset=DEFAULT_PRESET, policy=True,
                    config_help="TOML system description (default: --preset); the same as "
                                "the monitor's",
                    policy_help="policy for replaying a joint log (default: [monitor] of "
                                "--config)")
    v.add_argument("--degrees", action="store_true", help="the log's angles are in degrees")
    v.add_argument("--at", type=_finite, metavar="T", help="replay: start at time T (s)")
    v.add_argument("--duration", type=positive_arg, metavar="S", help="stop after S seconds")
    v.set_defaults(func=_cmd_view)
