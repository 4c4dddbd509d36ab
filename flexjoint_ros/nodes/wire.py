"""The loop's two 1 kHz messages as CDR bytes: built and read without rclpy's conversion.

rclpy converts every Python message to its C struct before publishing and back
after taking; on the 2-core machine this package is built for that is about
half of a publish of a JointState. The plant's ``joint_states`` and the
controller's ``motor_voltage`` always have the same shape, so each is built
by writing the stamp and the values into a serialized template, and read by
checking the fixed bytes against the template and unpacking the values.
Anything else -- another publisher's JointState with other names, a frame id,
velocities -- does not match the template and is read through rclpy's own
``deserialize_message``, so every message is still understood.

The templates come from rclpy's serializer itself, and the tests check every
built message against ``deserialize_message`` and every read against
``serialize_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexjoint_ros.errors import MessageError

__all__ = ["JointStateCodec", "decode_float64", "encode_clock", "encode_float64"]

_F64 = struct.Struct("<d")
_STAMP = struct.Struct("<iI")
# CDR little endian encapsulation, then the 8-byte double at (body) offset 0.
_F64_HEAD = bytes(serialize_message(Float64(data=0.0)))[:4]


def encode_float64(value: float) -> bytes:
    """A std_msgs/Float64, serialized."""
    return _F64_HEAD + _F64.pack(value)


def decode_float64(data: bytes) -> float:
    """The value of a serialized std_msgs/Float64."""
    if len(data) == 12 and data[:4] == _F64_HEAD:
        return _F64.unpack_from(data, 4)[0]
    return float(deserialize_message(data, Float64).data)


def encode_clock(stamp_ns: int) -> bytes:
    """A rosgraph_msgs/Clock, serialized: the encapsulation header, then {sec, nanosec}."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return _F64_HEAD + _STAMP.pack(sec, nsec)


def _align(buf: bytearray, n: int) -> None:
    buf += bytes(-len(buf) % n)


class JointStateCodec:
    """sensor_msgs/JointState with ``names`` and one position per name, no velocity or effort."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        n = len(self.names)
        # The template in CDR (little endian; alignment from the start of the body,
        # padding zeroed): header {stamp {sec, nanosec}, frame_id ""}, name[],
        # position[], velocity[] (empty), effort[] (empty).
        body = bytearray(_STAMP.pack(0, 0))
        body += struct.pack("<I", 1) + b"\0"
        _align(body, 4)
        body += struct.pack("<I", n)
        for name in self.names:
            b = name.encode() + b"\0"
            body += struct.pack("<I", len(b)) + b
            _align(body, 4)
        body += struct.pack("<I", n)
        _align(body, 8)
        self._pos_at = 4 + len(body)
        self._pos = struct.Struct(f"<{n}d")
        body += bytes(self._pos.size)
        self._end = 4 + len(body)
        body += struct.pack("<II", 0, 0)
        self._stamp_at = 4
        self._template = bytearray(_F64_HEAD + body)  # the same CDR_LE encapsulation header
        self._head = bytes(self._template[:4])
        self._mid = bytes(self._template[12 : self._pos_at])
        self._tail = bytes(self._template[self._end :])
        self.size = len(self._template)
        check = deserialize_message(self.encode(1_000_000_123, [float(i) + 0.5 for i in range(n)]), JointState)
        if (
            tuple(check.name) != self.names
            or list(check.position) != [float(i) + 0.5 for i in range(n)]
            or (check.header.stamp.sec, check.header.stamp.nanosec) != (1, 123)
        ):
            msg = "the JointState template does not deserialize to itself"
            raise MessageError(msg)

    def encode(self, stamp_ns: int, positions: Sequence[float]) -> bytes:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        buf = self._template
        _STAMP.pack_into(buf, self._stamp_at, sec, nsec)
        self._pos.pack_into(buf, self._pos_at, *positions)
        return bytes(buf)

    def decode(self, data: bytes) -> tuple[int, Sequence[str], Sequence[float], Sequence[float]]:
        """(stamp ns, names, positions, velocities) of a serialized JointState."""
        s, p = self._stamp_at, self._pos_at
        # rclpy's own serializer may append alignment bytes after the message
        if (
            len(data) >= self.size
            and data[:s] == self._head
            and data[s + 8 : p] == self._mid
            and data[self._end : self.size] == self._tail
            and not any(data[self.size :])
        ):
            sec, nsec = _STAMP.unpack_from(data, s)
            return sec * 1_000_000_000 + nsec, self.names, self._pos.unpack_from(data, p), ()
        msg: Any = deserialize_message(data, JointState)
        st = msg.header.stamp
        return st.sec * 1_000_000_000 + st.nanosec, list(msg.name), list(msg.position), list(msg.velocity)
