"""ROS 2 message types as cyclonedds IDL structs, in ROS 2's DDS naming and layout.

Module level and without ``from __future__ import annotations``: cyclonedds resolves the
field types of a struct from its module. Imported by :func:`dualarm.service.ros2.ros_types`
(it needs the ``cyclonedds`` package, extra ``ros``). Field order and types follow the ROS 2
message definitions (builtin_interfaces, std_msgs, sensor_msgs, diagnostic_msgs); the test
checks the bytes against rosbags' CDR serializer.
"""

import struct
import sys
from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as T

__all__ = [
    "PARTICIPANT_ENTITIES_INFO",
    "DiagnosticArray",
    "DiagnosticStatus",
    "Float64",
    "Float64MultiArray",
    "Header",
    "JointState",
    "KeyValue",
    "MultiArrayDimension",
    "MultiArrayLayout",
    "String",
    "Time",
]


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: T.int32 = 0
    nanosec: T.uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: T.sequence[str] = field(default_factory=list)
    position: T.sequence[T.float64] = field(default_factory=list)
    velocity: T.sequence[T.float64] = field(default_factory=list)
    effort: T.sequence[T.float64] = field(default_factory=list)


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: T.float64 = 0.0


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: T.uint32 = 0
    stride: T.uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: T.sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: T.uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: T.sequence[T.float64] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: T.byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: T.sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: T.sequence[DiagnosticStatus] = field(default_factory=list)

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        """XCDR1 little endian (what the bridge's writers use) by :func:`_encode_array`, 10x
        faster than cyclonedds' generic serializer for 13 key-value strings; any other
        request goes to the generic one. The test compares both with rosbags' bytes."""
        if buffer is None and endianness is None and use_version_2 is False \
                and sys.byteorder == "little":
            return _encode_array(self)
        return super().serialize(buffer=buffer, endianness=endianness,
                                 use_version_2=use_version_2)


_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")


def _string(out: bytearray, text: str) -> None:
    """A CDR string at a 4-byte boundary: length with the NUL (uint32), bytes, NUL."""
    b = text.encode()
    out += b"\0" * (-len(out) % 4)
    out += _U32.pack(len(b) + 1)
    out += b
    out += b"\0"


def _encode_array(msg: DiagnosticArray) -> bytes:
    """CDR (XCDR1, little endian) of a DiagnosticArray, with the encapsulation header; the
    header is 4 bytes long, so alignment in ``out`` equals alignment in the payload."""
    out = bytearray(b"\x00\x01\x00\x00")
    out += _TIME.pack(msg.header.stamp.sec, msg.header.stamp.nanosec)
    _string(out, msg.header.frame_id)
    out += b"\0" * (-len(out) % 4)
    out += _U32.pack(len(msg.status))
    for st in msg.status:
        out.append(st.level)
        _string(out, st.name)
        _string(out, st.message)
        _string(out, st.hardware_id)
        out += b"\0" * (-len(out) % 4)
        out += _U32.pack(len(st.values))
        for kv in st.values:
            _string(out, kv.key)
            _string(out, kv.value)
    return bytes(out)


# rmw_dds_common/msg: what the ROS 2 tools read from the DDS topic ``ros_discovery_info`` to
# name the nodes of a participant (``ros2 node list``). Gid is ``uint8[24] data`` up to
# Humble and ``uint8[16] data`` from Iron on (an RTPS GUID, 16 octets, zero-padded to 24 in
# Humble); the two layouts share the DDS type names, so a participant uses one of them.
# Field order: Gid gid, NodeEntitiesInfo[] node_entities_info_seq; NodeEntitiesInfo:
# string<=256 node_namespace, string<=256 node_name, Gid[] reader_gid_seq, Gid[] writer_gid_seq.

@dataclass
class Gid24(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: T.array[T.uint8, 24] = field(default_factory=lambda: [0] * 24)


@dataclass
class NodeEntitiesInfo24(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: T.bounded_str[256] = ""
    node_name: T.bounded_str[256] = ""
    reader_gid_seq: T.sequence[Gid24] = field(default_factory=list)
    writer_gid_seq: T.sequence[Gid24] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo24(
        IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid24 = field(default_factory=Gid24)
    node_entities_info_seq: T.sequence[NodeEntitiesInfo24] = field(default_factory=list)


@dataclass
class Gid16(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: T.array[T.uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo16(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: T.bounded_str[256] = ""
    node_name: T.bounded_str[256] = ""
    reader_gid_seq: T.sequence[Gid16] = field(default_factory=list)
    writer_gid_seq: T.sequence[Gid16] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo16(
        IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid16 = field(default_factory=Gid16)
    node_entities_info_seq: T.sequence[NodeEntitiesInfo16] = field(default_factory=list)


#: Gid size (octets) -> (Gid, NodeEntitiesInfo, ParticipantEntitiesInfo).
PARTICIPANT_ENTITIES_INFO = {24: (Gid24, NodeEntitiesInfo24, ParticipantEntitiesInfo24),
                             16: (Gid16, NodeEntitiesInfo16, ParticipantEntitiesInfo16)}
