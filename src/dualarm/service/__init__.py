"""The real-time monitor service: UDP link between the two arm controllers.

``protocol`` (the documented name of the wire protocol, docs/reference/protocol.md; it re-exports
``wire`` (the bytes), ``keys`` (key files), ``epochs`` (epochs that never repeat, the
monitor's epoch file) and ``receiver`` (the receiver's state); none of them imports numba
or the monitor), ``client`` (Client for Python controllers), ``engine`` (Engine: ticks, watchdog,
statistics, no sockets), ``server`` (MonitorServer: the socket shell and the log),
``feed`` (play a recorded arm), ``loadtest`` (load and fault injection), ``ros2`` (the
bridge to ROS 2 topics), ``status_stream`` (the viewers' feed).

The names below are loaded on first use, so that ``from dualarm.service import Client``
(what a robot-side program needs) imports neither numba nor the monitor.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "DEFAULT_PORT": "dualarm.service.server",
    "DEFAULT_TIMEOUT": "dualarm.service.server",
    "MonitorServer": "dualarm.service.server",
    "Engine": "dualarm.service.engine",
    "Client": "dualarm.service.client",
    **{name: "dualarm.service.protocol" for name in (
        "DROP_REASONS", "ArmKeys", "Drop", "JointState", "JointStateReceiver", "StateCommand",
        "decode", "encode_joint_state", "encode_state_command", "generate_keys", "load_keys",
        "write_keys")},
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dualarm.service' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "DEFAULT_PORT",
    "DEFAULT_TIMEOUT",
    "DROP_REASONS",
    "ArmKeys",
    "Client",
    "Drop",
    "Engine",
    "JointState",
    "JointStateReceiver",
    "MonitorServer",
    "StateCommand",
    "decode",
    "encode_joint_state",
    "encode_state_command",
    "generate_keys",
    "load_keys",
    "write_keys",
]
