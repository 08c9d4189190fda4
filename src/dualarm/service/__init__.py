"""The real-time monitor service: UDP link between the two arm controllers.

``protocol`` (wire format, docs/protocol.md), ``server`` (MonitorServer: watchdog,
fail-safe, log), ``client`` (Client for Python controllers), ``feed`` (play a recorded arm),
``loadtest`` (load and fault injection). Heavy parts are imported on first use.
"""

from dualarm.service.client import Client
from dualarm.service.protocol import (
    DROP_REASONS,
    Drop,
    JointState,
    JointStateReceiver,
    StateCommand,
    decode,
    encode_joint_state,
    encode_state_command,
)
from dualarm.service.server import DEFAULT_PORT, DEFAULT_TIMEOUT, MonitorServer

__all__ = [
    "DEFAULT_PORT",
    "DEFAULT_TIMEOUT",
    "DROP_REASONS",
    "Client",
    "Drop",
    "JointState",
    "JointStateReceiver",
    "MonitorServer",
    "StateCommand",
    "decode",
    "encode_joint_state",
    "encode_state_command",
]
