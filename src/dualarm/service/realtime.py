"""Real-time scheduling of the calling thread (SCHED_FIFO), for the monitor and its load test."""

from __future__ import annotations

import sys


def set_realtime(priority: int | None, who: str) -> str:
    """Try SCHED_FIFO at ``priority`` for the calling thread; returns what happened."""
    import os

    if priority is None:
        return "normal priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, OSError) as exc:
        msg = f"could not switch to SCHED_FIFO {priority} ({exc}); normal priority"
        print(f"{who}: warning: {msg}", file=sys.stderr, flush=True)
        return msg
    return f"SCHED_FIFO priority {priority}"
