"""The loop's messages as CDR bytes: built and read without a message object.

rclpy converts every Python message to its C struct before publishing and back
after taking; on the 2-core machine this package is built for that is about
half of a publish of a JointState. The plant's ``joint_states`` and the
controller's ``motor_voltage`` always have the same shape, so each is built
by writing the stamp and the values into a serialized template, and read by
checking the fixed bytes against the template and unpacking the values.
Anything else -- another publisher's JointState with other names, a frame id,
velocities -- does not match the template and is read through rosbags' CDR
deserializer, so every message is still understood.

The recorder uses the same JointState template to write each row of a batched
Float64MultiArray as a stamped message of its own (:class:`RowsToJointStates`).

Nothing here imports ROS: the templates are checked against rosbags' reader when
built, and the tests check them against rclpy's own serializer.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence
from operator import itemgetter
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from flexjoint_ros.errors import MessageError

__all__ = [
    "JointStateCodec",
    "RowsToJointStates",
    "decode_float64",
    "decode_rows",
    "encode_clock",
    "encode_diagnostics",
    "encode_float64",
    "encode_rows",
    "header_stamps",
    "typestore",
]

_F64 = struct.Struct("<d")
_STAMP = struct.Struct("<iI")
# The CDR little-endian encapsulation header (representation id 0x0001, options 0).
_F64_HEAD = b"\x00\x01\x00\x00"
JOINT_STATE = "sensor_msgs/msg/JointState"
MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"


@functools.cache
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy type store, one for the package: it builds each type's reader once."""
    return get_typestore(Stores.ROS2_JAZZY)


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """A serialized message of ``msgtype`` (``pkg/msg/Name``) decoded by rosbags.

    rosbags' ``deserialize_cdr`` refuses more than 3 bytes after the message, and
    rclpy's serializer appends up to 8 (alignment of its buffer): the message
    definition's own decoder reads the message and leaves what follows.
    """
    raw = bytes(data)
    try:
        if raw[:2] not in (b"\x00\x00", b"\x00\x01"):
            msg = f"cannot decode a {msgtype}: not CDR (encapsulation {raw[:4].hex() or 'missing'})"
            raise MessageError(msg)
        store = typestore()
        msgdef = store.get_msgdef(msgtype)
        decode = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
        message, _end = decode(raw[4:], 0, msgdef.cls, store)
    except MessageError:
        raise
    except Exception as exc:  # rosbags raises struct, index and value errors alike on bad bytes
        msg = f"cannot decode a {msgtype}: {exc}"
        raise MessageError(msg) from None
    return message


def encode_float64(value: float) -> bytes:
    """A std_msgs/Float64, serialized."""
    return _F64_HEAD + _F64.pack(value)


def decode_float64(data: bytes) -> float:
    """The value of a serialized std_msgs/Float64."""
    if len(data) == 12 and data[:4] == _F64_HEAD:
        return _F64.unpack_from(data, 4)[0]
    return float(deserialize(data, "std_msgs/msg/Float64").data)


def encode_clock(stamp_ns: int) -> bytes:
    """A rosgraph_msgs/Clock, serialized: the encapsulation header, then {sec, nanosec}."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return _F64_HEAD + _STAMP.pack(sec, nsec)


def _cdr_u32(buf: bytearray, n: int) -> None:
    """A uint32 (a length, a count) at the next 4-aligned offset of the body."""
    buf += bytes(-len(buf) % 4)
    buf += struct.pack("<I", n)


def _cdr_string(buf: bytearray, text: str) -> None:
    """A CDR string: its length with the NUL (4-aligned), the bytes, the NUL."""
    b = text.encode()
    _cdr_u32(buf, len(b) + 1)
    buf += b
    buf += b"\0"


def encode_diagnostics(
    stamp_ns: int, level: int, name: str, message: str, hardware_id: str, values: Sequence[tuple[str, str]]
) -> bytes:
    """A diagnostic_msgs/DiagnosticArray of one status, serialized.

    rclpy builds a message of 40 KeyValues and converts each to its C struct:
    0.3-0.7 ms on the loop's own thread, three times a second when the nodes are
    composed. Every field after the stamp is a string, a byte or a sequence of
    strings, so the bytes follow from the alignment rule alone (the tests check
    them against rosbags' serializer, and rclpy reads them back).
    """
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    buf = bytearray(_STAMP.pack(sec, nsec))
    _cdr_string(buf, "")  # frame_id
    _cdr_u32(buf, 1)  # one status
    buf.append(level)
    for text in (name, message, hardware_id):
        _cdr_string(buf, text)
    _cdr_u32(buf, len(values))
    for key, value in values:
        _cdr_string(buf, key)
        _cdr_string(buf, value)
    return _F64_HEAD + bytes(buf)


def encode_rows(rows: Sequence[float], width: int, row_label: str, labels: str) -> bytes:
    """A std_msgs/Float64MultiArray of ``len(rows) // width`` rows of ``width`` columns, serialized:
    the layout of ``BatchedRows`` (dim ``[row_label: n rows, labels: width columns]``, offset 0).

    rclpy's conversion of a message's float64 list checks every element in Python: for twenty rows
    of seventeen columns it cost more than the sample it was sent from.
    """
    n = len(rows) // width
    buf = bytearray()
    _cdr_u32(buf, 2)  # layout.dim: two dimensions
    for label, size, stride in ((row_label, n, n * width), (labels, width, width)):
        _cdr_string(buf, label)
        _cdr_u32(buf, size)
        _cdr_u32(buf, stride)
    _cdr_u32(buf, 0)  # layout.data_offset
    _cdr_u32(buf, len(rows))
    buf += bytes(-len(buf) % 8)  # float64 aligned to 8 from the start of the body
    buf += struct.pack(f"<{len(rows)}d", *rows)
    return _F64_HEAD + bytes(buf)


def _align(buf: bytearray, n: int, pads: list[int]) -> None:
    """Pad ``buf`` to a multiple of ``n``, noting where the padding is (a serializer may leave it unset)."""
    k = -len(buf) % n
    pads.extend(range(4 + len(buf), 4 + len(buf) + k))  # offsets in the message, after the 4-byte header
    buf += bytes(k)


class JointStateCodec:
    """sensor_msgs/JointState with ``names`` and one position per name, no velocity; with
    ``effort``, one effort per name too (the plant's: the voltage it applied), else none."""

    def __init__(self, names: Sequence[str], *, effort: bool = False) -> None:
        self.names = tuple(names)
        self.effort = effort
        n = len(self.names)
        # The template in CDR (little endian; alignment from the start of the body,
        # padding zeroed): header {stamp {sec, nanosec}, frame_id ""}, name[],
        # position[], velocity[] (empty), effort[] (empty, or one per name).
        pads: list[int] = []
        body = bytearray(_STAMP.pack(0, 0))
        body += struct.pack("<I", 1) + b"\0"
        _align(body, 4, pads)
        body += struct.pack("<I", n)
        for name in self.names:
            b = name.encode() + b"\0"
            body += struct.pack("<I", len(b)) + b
            _align(body, 4, pads)
        body += struct.pack("<I", n)
        _align(body, 8, pads)
        self._pos_at = 4 + len(body)
        self._pos = struct.Struct(f"<{n}d")
        body += bytes(self._pos.size)
        self._end = 4 + len(body)
        body += struct.pack("<II", 0, n if effort else 0)
        if effort:
            _align(body, 8, pads)
        self._eff_at = 4 + len(body)
        body += bytes(self._pos.size if effort else 0)
        self._eff_end = 4 + len(body)
        self._stamp_at = 4
        self._template = bytearray(_F64_HEAD + body)  # the same CDR_LE encapsulation header
        self.size = len(self._template)
        # The bytes a message of this shape must share with the template: all but the
        # stamp, the positions, the efforts and the padding (rclpy's serializer leaves
        # padding as it finds it in memory), as (start, bytes) runs.
        free = set(range(4, 12)) | set(range(self._pos_at, self._end)) | set(range(self._eff_at, self._eff_end))
        fixed = [i for i in range(self.size) if i not in free and i not in pads]
        self._fixed: list[tuple[int, bytes]] = []
        for i in fixed:
            if self._fixed and self._fixed[-1][0] + len(self._fixed[-1][1]) == i:
                start, run = self._fixed[-1]
                self._fixed[-1] = (start, run + self._template[i : i + 1])
            else:
                self._fixed.append((i, bytes(self._template[i : i + 1])))
        values = [float(i) + 0.5 for i in range(n)]
        check = deserialize(self.encode(1_000_000_123, values, [-v for v in values] if effort else None), JOINT_STATE)
        if (
            tuple(check.name) != self.names
            or list(check.position) != values
            or list(check.effort) != ([-v for v in values] if effort else [])
            or (check.header.stamp.sec, check.header.stamp.nanosec) != (1, 123)
        ):
            msg = "the JointState template does not deserialize to itself"
            raise MessageError(msg)

    def encode(self, stamp_ns: int, positions: Sequence[float], efforts: Sequence[float] | None = None) -> bytes:
        """The message; ``efforts`` one per name, for a codec with ``effort`` (and only then)."""
        if (efforts is not None) != self.effort:
            msg = "efforts are for a codec made with effort=True, and required by it"
            raise MessageError(msg)
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        buf = self._template
        _STAMP.pack_into(buf, self._stamp_at, sec, nsec)
        self._pos.pack_into(buf, self._pos_at, *positions)
        if efforts is not None:
            self._pos.pack_into(buf, self._eff_at, *efforts)
        return bytes(buf)

    def _shaped(self, data: bytes) -> bool:
        # The shape fixes every length, so the message ends at ``size``; rclpy's
        # serializer may append alignment bytes after it.
        return len(data) >= self.size and all(data[i : i + len(run)] == run for i, run in self._fixed)

    def finite(self, data: bytes) -> bool:
        """Whether ``data`` is a JointState of this shape with every position finite (its names,
        lengths and angles all a controller's of these joints takes), read without decoding it."""
        return self._shaped(data) and all(map(math.isfinite, self._pos.unpack_from(data, self._pos_at)))

    def decode(self, data: bytes) -> tuple[int, Sequence[str], Sequence[float], Sequence[float], Sequence[float]]:
        """(stamp ns, names, positions, velocities, efforts) of a serialized JointState."""
        if self._shaped(data):
            sec, nsec = _STAMP.unpack_from(data, self._stamp_at)
            eff = self._pos.unpack_from(data, self._eff_at) if self.effort else ()
            return sec * 1_000_000_000 + nsec, self.names, self._pos.unpack_from(data, self._pos_at), (), eff
        msg = deserialize(data, JOINT_STATE)
        st = msg.header.stamp
        stamp = st.sec * 1_000_000_000 + st.nanosec
        return stamp, list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort)

    def decode_many(self, raws: Sequence[bytes | memoryview]) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps in s, positions as an ``(n, len(names))`` array) of many serialized
        JointStates of this shape, decoded as one array; None if any is not of it. A stamp is
        ``sec + nanosec * 1e-9``, the same double a message object's fields give."""
        rows = _leading_bytes(raws, self.size)
        if rows is None:
            return None
        for start, run in self._fixed:
            if not (rows[:, start : start + len(run)] == np.frombuffer(run, dtype=np.uint8)).all():
                return None
        positions = rows[:, self._pos_at : self._end].copy().view("<f8")
        return _stamps_of(rows), positions


#: The end of a std_msgs/Header's stamp in a serialized message: its sec and nanosec are the
#: body's first 8 bytes, after the 4-byte encapsulation header.
_STAMP_END = 12


def _leading_bytes(raws: Sequence[bytes | memoryview], size: int) -> np.ndarray | None:
    """The first ``size`` bytes of each serialized message, as an ``(n, size)`` uint8 array; None
    if any is shorter."""
    if raws and min(map(len, raws)) < size:
        return None
    # map and itemgetter slice in C: a generator's Python step per message was most of the time
    joined = b"".join(map(itemgetter(slice(0, size)), raws))
    return np.frombuffer(joined, dtype=np.uint8).reshape(len(raws), size)


def _stamps_of(rows: np.ndarray) -> np.ndarray:
    """The header stamps (s) of :func:`_leading_bytes` rows of messages that begin with a header."""
    sec = rows[:, 4:8].copy().view("<i4")[:, 0].astype(np.float64)
    nsec = rows[:, 8:_STAMP_END].copy().view("<u4")[:, 0].astype(np.float64)
    return sec + nsec * 1e-9


def header_stamps(raws: Sequence[bytes | memoryview]) -> np.ndarray:
    """The header stamps (s) of serialized messages whose first field is a std_msgs/Header
    (JointState, DiagnosticArray): its sec and nanosec are the body's first 8 bytes."""
    rows = _leading_bytes(raws, _STAMP_END)
    if rows is None:
        msg = "a message shorter than a header"
        raise MessageError(msg)
    return _stamps_of(rows)


def decode_rows(data: bytes | memoryview) -> tuple[str, Any]:
    """(column labels, rows as an ``(n, width)`` array) of a batched Float64MultiArray
    (``BatchedRows``); MessageError names what is wrong with anything else."""
    msg = deserialize(data, MULTI_ARRAY)
    dims = msg.layout.dim
    labels = dims[-1].label if dims else ""
    if len(dims) != 2 or not labels.startswith("stamp,"):
        err = "not a batch of rows (a 2-D layout whose column labels start with 'stamp,')"
        raise MessageError(err)
    width = len(labels.split(","))
    values = msg.data
    if values.size % width or not values.size:
        err = f"{values.size} values are not rows of {width} ({labels})"
        raise MessageError(err)
    rows = values.reshape(-1, width)
    stamps = rows[:, 0]
    if not (stamps >= 0).all() or not (stamps < 2**31).all():  # also refuses NaN
        err = f"row stamps {stamps.tolist()} are not times in seconds"
        raise MessageError(err)
    return labels, rows


class RowsToJointStates:
    """Each row of a batched Float64MultiArray as a stamped sensor_msgs/JointState of its own.

    The package batches its 1 kHz internals and true state (``BatchedRows``: the
    layout's second dimension labels the columns, the first being ``stamp`` in
    seconds) because a message less per sample is CPU saved. Plotting tools
    (Foxglove, PlotJuggler) want one sample per message with a header stamp, and
    JointState is the standard stamped record of named values they plot by name
    (PlotJuggler: ``/controller/internals/sigma/position``). The stamp goes back
    to integer nanoseconds from a double: exact on simulated time, within 0.2 us
    on wall-clock time.
    """

    def __init__(self) -> None:
        self._codecs: dict[str, JointStateCodec] = {}
        # rosbags builds a type's reader at its first use (12 ms for these two here):
        # build them now, before the loop runs, not at the first batch it sends.
        for msgtype in (MULTI_ARRAY, JOINT_STATE):
            typestore().get_msgdef(msgtype)

    def convert(self, data: bytes | memoryview, received_ns: int, *, after_ns: int = -1) -> list[tuple[int, bytes]]:
        """(log time ns, serialized JointState) per row; MessageError if ``data`` is not such a batch.

        The rows are logged at their own spacing, the last one at ``received_ns``,
        so that a bag's log times stay on the recorder's clock -- but all after
        ``after_ns`` (the previous batch's last), evenly spread where their own
        spacing would reach back before it (simulated time faster than the
        wall clock, a late batch): a reader in log-time order keeps the rows' order.
        """
        labels, rows = decode_rows(data)
        codec = self._codecs.get(labels)
        if codec is None:
            codec = self._codecs[labels] = JointStateCodec(labels.split(",")[1:])
        stamps = rows[:, 0]
        ns = [round(t * 1e9) for t in stamps.tolist()]
        logged = [received_ns - (ns[-1] - t) for t in ns]
        if logged[0] <= after_ns:
            n = len(ns)
            span = max(received_ns - after_ns, n)  # at least 1 ns apart, even on a clock gone back
            logged = [after_ns + span * (j + 1) // n for j in range(n)]
        return [(t, codec.encode(s, row[1:])) for t, s, row in zip(logged, ns, rows.tolist(), strict=True)]
