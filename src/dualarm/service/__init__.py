"""The real-time monitor service: UDP link between the two arm controllers.

``protocol`` (wire format and keys, docs/protocol.md), ``engine`` (Engine: ticks,
watchdog, statistics, no sockets), ``server`` (MonitorServer: the socket shell and the
log), ``client`` (Client for Python controllers), ``feed`` (play a recorded arm),
``loadtest`` (load and fault injection). Heavy parts are imported on first use.
"""

from dualarm.service.client import Client
from dualarm.service.engine import Engine
from dualarm.service.protocol import (
    DROP_REASONS,
    ArmKeys,
    Drop,
    JointState,
    JointStateReceiver,
    StateCommand,
    decode,
    encode_joint_state,
    encode_state_command,
    generate_keys,
    load_keys,
    write_keys,
)
from dualarm.service.server import DEFAULT_PORT, DEFAULT_TIMEOUT, MonitorServer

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
