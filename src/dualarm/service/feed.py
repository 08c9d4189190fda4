"""Play one recorded (or simulated) arm to the monitor server at its real rate."""

from __future__ import annotations

import math
import os
import select
import sys
import time
import warnings
from typing import NamedTuple

import numpy as np

from dualarm.service.client import Client

__all__ = ["FeedSource", "feed", "feed_source", "load_feed"]


class FeedSource(NamedTuple):
    """One arm of a log, ready to feed.

    t : (n,) s; q : (n, 7) rad (rows with a non-finite time or angle left out);
    system : dualarm.logs.LogSystem or None, the system the log records;
    warnings : tuple of str, what the reader left out (one line each)
    """

    t: np.ndarray
    q: np.ndarray
    system: object
    warnings: tuple


def feed_source(path: str | os.PathLike, arm: str, *, degrees: bool = False) -> FeedSource:
    """One arm's times and joint angles of a CSV or Parquet log (dualarm.logs schema),
    with the system the log records; ``degrees``: the log's angles are in degrees
    (converted here). Raises as :func:`load_feed`; the reader's warnings are returned,
    not issued."""
    from dualarm.logs import LogWarning, read_log

    if arm not in ("left", "right"):
        raise ValueError(f"Expected `arm` to be 'left' or 'right', got {arm!r}")
    cols = ("t", *(f"q_{arm}_{i}" for i in range(1, 8)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        log = read_log(path, required=cols)
    q = log.q_left if arm == "left" else log.q_right
    ok = np.isfinite(log.t) & np.all(np.isfinite(q), axis=1)
    if not ok.any():
        raise ValueError(f"log {path} has no row with finite t and q_{arm}_1..7")
    return FeedSource(log.t[ok], np.radians(q[ok]) if degrees else q[ok], log.system,
                      log.warnings)


def load_feed(path: str | os.PathLike, arm: str, *, degrees: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
    """Times and joint angles of one arm from a CSV or Parquet log (dualarm.logs schema);
    ``degrees``: the log's angles are in degrees (converted here).

    Returns
    -------
    t : ndarray, shape (n,), s
    q : ndarray, shape (n, 7), rad
        Rows with a non-finite time or angle are left out.

    Raises
    ------
    dualarm.logs.LogFormatError
        The file cannot be read (damaged, or it lacks ``t`` or the arm's joint columns).
    ValueError
        ``arm`` is not "left"/"right", or no usable row is left.
    """
    src = feed_source(path, arm, degrees=degrees)
    return src.t, src.q


def feed(client: Client, t: np.ndarray, q: np.ndarray, *, rate: float | None = None,
         loop: bool = False, duration: float | None = None, status_interval: float | None = 1.0,
         status_stream=None) -> dict:
    """Send ``q`` row by row through ``client``, paced by ``t`` (or at a fixed ``rate``).

    Parameters
    ----------
    client : Client
    t : array_like, shape (n,), s
        Row times; the gaps between them set the pace (ignored with ``rate``).
    q : array_like, shape (n, 7), rad
    rate : float, Hz, or None
        Send at this fixed rate instead of the recorded times.
    loop : bool
        Start again at the first row after the last (same epoch, sequence continues).
    duration : float, s, or None
        Stop after this long (default: the end of the log; with ``loop``, 600 s).
    status_interval : float, s, or None
        A status line (sent, answered, state, stiffness, round trip) this often.

    Returns
    -------
    dict with ``sent``, ``received``, ``last_state``, ``last_fault``, round trip p50/p99
    (us, over the last 100000 answers), ``link_faults`` (episodes of
    :meth:`Client.link_fault`: no answer, or none to a joint state sent, within
    ``client.timeout``; each one is reported on the status stream when it starts, as a
    controller would go to its fail-safe), ``link_fault_kinds`` (those episodes by kind:
    {"no_answer": n, "stale_answer": n}) and ``link_fault``
    (the link's state at the end: "", "no_answer" or "stale_answer", as
    :meth:`Client.link_fault`), ``why`` (after a link fault:
    :meth:`Client.no_answer_reason`, e.g. answers that failed authentication).
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if t.ndim != 1 or q.shape != (t.shape[0], 7) or t.shape[0] == 0:
        raise ValueError(f"Expected `t` (n,) and `q` (n, 7) with n >= 1, got {t.shape} and "
                         f"{q.shape}")
    if rate is not None and (not math.isfinite(rate) or rate <= 0):
        raise ValueError(f"Expected `rate` to be a finite number > 0 (Hz), got {rate!r}")
    if rate is not None:
        rel = np.arange(t.shape[0]) / rate
        period = t.shape[0] / rate
    else:
        rel = t - t[0]
        if np.any(np.diff(rel) < 0):
            raise ValueError("Expected the log's `t` to be non-decreasing")
        step = float(np.median(np.diff(rel))) if rel.shape[0] > 1 else 1e-3
        period = float(rel[-1]) + step
    if duration is None:
        duration = 600.0 if loop else float(rel[-1]) + 0.05
    out = status_stream or sys.stderr
    from collections import deque

    rtts: deque = deque(maxlen=100_000)
    link_faults = 0
    kinds = {"no_answer": 0, "stale_answer": 0}   # episodes by kind
    in_fault = False
    sent = 0
    last = None
    start = time.monotonic()
    next_status = start + (status_interval or math.inf)
    i = 0
    lap = 0
    t_last_send = start
    rows = [row.tolist() for row in q]

    def check_link() -> None:
        nonlocal link_faults, in_fault
        why = client.link_fault()
        if why and not in_fault:
            link_faults += 1
            kinds[why] = kinds.get(why, 0) + 1
            ms = f"{client.timeout * 1e3:g} ms"
            if why == "stale_answer":
                what = (f"the newest answer to {client.arm} judged a joint state sent more "
                        f"than {ms} ago (late answers, or this arm's joint states do not "
                        "reach the server)")
            else:
                what = (f"no valid answer to {client.arm} for more than {ms}"
                        f"{'' if client.last_answer is not None else ' (never answered)'}")
            print(f"dualarm feed: FAULT ({why}): {what}; a controller goes to its "
                  f"fail-safe now ({client.no_answer_reason()})", file=out, flush=True)
        elif not why and in_fault:
            print(f"dualarm feed: link to the server back ({client.arm})", file=out,
                  flush=True)
        in_fault = bool(why)

    def drain(wait: float, link: bool = True) -> None:
        nonlocal last
        end = time.monotonic() + max(0.0, wait)
        while True:
            left = end - time.monotonic()
            if left > 0:
                select.select((client,), (), (), left)
            cmd = client.receive(0.0)
            while cmd is not None:
                last = cmd
                if cmd.trigger == client.arm and math.isfinite(cmd.t_echo):
                    rtts.append(time.monotonic() - cmd.t_echo)
                cmd = client.receive(0.0)
            if link:
                check_link()
            if time.monotonic() >= end:
                return

    while True:
        due = start + lap * period + float(rel[i])
        if due - start > duration:
            break
        drain(due - time.monotonic())
        client.send_joint_state(rows[i])
        t_last_send = time.monotonic()
        sent += 1
        now = time.monotonic()
        if status_interval is not None and now >= next_status:
            recent = list(rtts)[-2000:]
            r = np.percentile(np.array(recent) * 1e6, [50, 99]) if recent else (math.nan,) * 2
            st = "-" if last is None else f"{last.state}{'/' + last.fault if last.fault else ''}"
            k = math.nan if last is None else last.stiffness
            d = math.nan if last is None else last.clearance
            print(f"[feed {client.arm} {now - start:6.1f}s] sent {sent} answered "
                  f"{client.received} | state {st} dc {d:.4f} m K {k:g} N/m | rtt p50 "
                  f"{r[0]:.0f} p99 {r[1]:.0f} us", file=out, flush=True)
            next_status = now + status_interval
        i += 1
        if i == len(rows):
            if not loop:
                break
            i = 0
            lap += 1
    drain(max(0.05, 2 * client.timeout), link=False)
    la, judged = client.last_answer, client.last_judged
    end_fault = ("no_answer" if la is None or la < t_last_send - client.timeout else
                 "stale_answer" if judged < t_last_send - client.timeout else "")
    r = np.percentile(np.array(rtts) * 1e6, [50, 99]) if rtts else (math.nan, math.nan)
    return {"sent": sent, "received": client.received,
            "last_state": None if last is None else last.state,
            "last_fault": None if last is None else last.fault,
            "rtt_p50_us": float(r[0]), "rtt_p99_us": float(r[1]),
            "link_faults": link_faults, "link_fault_kinds": kinds, "link_fault": end_fault,
            "why": client.no_answer_reason() if end_fault or link_faults else ""}
