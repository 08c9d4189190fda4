"""The UDP wire protocol between the two arm controllers and the monitor server.

docs/reference/protocol.md is the complete reference. This module is its documented Python name and
re-exports the four modules that implement it:

* :mod:`dualarm.service.wire`: the bytes (layouts, :func:`encode_joint_state`,
  :func:`encode_state_command`, :func:`pack_state_command` and, for both arms at once,
  :func:`pack_state_commands` with :class:`TickVerdict`, :func:`decode` and the joint-state
  receiver's :func:`decode_joint_state`, the HMAC tag);
* :mod:`dualarm.service.keys`: key files (:class:`ArmKeys`, :func:`load_keys`,
  :func:`write_keys`, :func:`generate_keys`);
* :mod:`dualarm.service.epochs`: epochs that never repeat (:func:`new_epoch`, the
  monitor's :class:`EpochFile`);
* :mod:`dualarm.service.receiver`: the receiver's state (:class:`JointStateReceiver`,
  :class:`AuthFailures`, :class:`LimitDrops`, :class:`NonfiniteDrops`,
  :class:`ArmConflicts`, :class:`SenderConflicts`).

None of them imports numba or the monitor: ``import dualarm.service.protocol`` and
``from dualarm.service import Client`` are what a robot-side Python program needs.
"""

from __future__ import annotations

from dualarm.service.epochs import EpochFile, new_epoch
from dualarm.service.keys import (
    KEY_NAMES,
    KEY_SIZE,
    ArmKeys,
    generate_keys,
    load_keys,
    parse_keys,
    write_keys,
)
from dualarm.service.receiver import (
    ArmConflicts,
    AuthFailures,
    JointStateReceiver,
    LimitDrops,
    NonfiniteDrops,
    SenderConflicts,
)
from dualarm.service.wire import (
    ARMS,
    COMMAND_SIZE,
    COMMAND_SIZE_V2,
    DROP_REASONS,
    DROPS,
    FLAG_ELEMENTS,
    FLAG_VELOCITY,
    HEADER_SIZE,
    JOINT_STATE_Q_OFFSET,
    JOINT_STATE_SIZE,
    JOINT_STATE_SIZE_V2,
    MAGIC,
    MSG_JOINT_STATE,
    MSG_STATE_COMMAND,
    TAG_SIZE,
    TRIGGERS,
    VERSION,
    VERSIONS,
    WIRE_STATES,
    Drop,
    JointState,
    StateCommand,
    TickVerdict,
    decode,
    decode_joint_state,
    encode_joint_state,
    encode_state_command,
    pack_state_command,
    pack_state_commands,
    tag,
)

__all__ = [
    "ARMS",
    "COMMAND_SIZE",
    "COMMAND_SIZE_V2",
    "DROPS",
    "DROP_REASONS",
    "FLAG_ELEMENTS",
    "FLAG_VELOCITY",
    "HEADER_SIZE",
    "JOINT_STATE_Q_OFFSET",
    "JOINT_STATE_SIZE",
    "JOINT_STATE_SIZE_V2",
    "KEY_NAMES",
    "KEY_SIZE",
    "MAGIC",
    "MSG_JOINT_STATE",
    "MSG_STATE_COMMAND",
    "TAG_SIZE",
    "TRIGGERS",
    "VERSION",
    "VERSIONS",
    "WIRE_STATES",
    "ArmConflicts",
    "ArmKeys",
    "AuthFailures",
    "Drop",
    "EpochFile",
    "JointState",
    "JointStateReceiver",
    "LimitDrops",
    "NonfiniteDrops",
    "SenderConflicts",
    "StateCommand",
    "TickVerdict",
    "decode",
    "decode_joint_state",
    "encode_joint_state",
    "encode_state_command",
    "generate_keys",
    "load_keys",
    "new_epoch",
    "pack_state_command",
    "pack_state_commands",
    "parse_keys",
    "tag",
    "write_keys",
]
