"""rosbag2 bags with MCAP storage, written and read through ``rosbags``.

* :class:`BagWriter` writes serialized (CDR) messages as they arrive: a
  rosbag2 directory with ``metadata.yaml`` and ``<name>.mcap``; a batch of
  rows (the package's internals and true state) as one JointState per row, which
  Foxglove and PlotJuggler plot by name. Chunks close when
  they reach ``chunk_size`` bytes or ``flush_period`` seconds, and each closed
  chunk is flushed to the file, so after a SIGKILL all closed chunks survive.
* :func:`read_bag` decodes a bag's messages with rosbags; :func:`scan_bag` reads them in bulk
  for the report, which decodes the 1 kHz topics as arrays.
* :func:`recover` rebuilds a complete bag from the intact chunks of one whose
  writer was killed (no summary, no ``metadata.yaml``).

Nothing here imports ROS.
"""

from __future__ import annotations

import contextlib
import itertools
import shutil
import struct
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

from flexjoint_ros.errors import BagError, MessageError
from flexjoint_ros.io.cdr import JOINT_STATE, MULTI_ARRAY, RowsToJointStates, typestore

__all__ = [
    "BagWriter",
    "TopicData",
    "TopicScan",
    "bag_directory",
    "messages_on_disk",
    "read_bag",
    "recover",
    "scan_bag",
]

MAX_CHUNK = 1 << 20  # rosbags closes a chunk at 1 MiB itself


def _string(data: bytes) -> bytes:
    return struct.pack("<I", len(data)) + data


def _record(bio: Any, opcode: int, *parts: bytes) -> None:
    """An MCAP record: opcode, length, body (the parts, written as they are)."""
    bio.write(struct.pack("<BQ", opcode, sum(len(p) for p in parts)))
    for part in parts:
        bio.write(part)


class _FlushingMcapWriter(McapWriter):
    """rosbags' MCAP storage, with a configurable chunk size and a flush per chunk."""

    chunk_size = MAX_CHUNK
    flush_period = 1.0

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self._last_close = time.monotonic()

    def close_chunk(self) -> None:
        """rosbags' ``close_chunk``, byte for byte, with each message index packed at once.

        rosbags writes a message index entry by entry (two ``write_uint64`` per
        message: 2.2-4 ms for the loop's 4000 messages a second, on the loop's
        own thread when the recorder is composed with it, enough to make the
        next samples late); ``struct.pack`` of the whole index takes a tenth of it.
        ``test_cdr.py`` checks the file against rosbags' own ``close_chunk``.
        """
        chunk, bio = self.chunk, self.bio
        size = chunk.bio.tell()
        # no copy of the chunk when uncompressed (the identity); zstd takes any buffer too
        compressed = self.compressor(chunk.bio.getbuffer())  # type: ignore[arg-type]
        codec = self.compression.encode()
        times = struct.pack("<QQ", chunk.message_start_time, chunk.message_end_time)
        body = b"".join((times, struct.pack("<QI", size, 0), _string(codec), struct.pack("<Q", len(compressed))))
        chunk_start = bio.tell()
        _record(bio, 0x06, body, compressed)
        chunk_end = bio.tell()
        offsets: list[tuple[int, int]] = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, bio.tell()))
            flat = struct.pack(f"<{2 * len(msgs)}Q", *itertools.chain.from_iterable(msgs))
            _record(bio, 0x07, struct.pack("<HI", cid, len(msgs) * 16), flat)
        index = b"".join(struct.pack("<HQ", cid, offset) for cid, offset in offsets)
        rec = BytesIO()
        rec.write(times + struct.pack("<QQI", chunk_start, chunk_end - chunk_start, len(offsets) * 10) + index)
        rec.write(struct.pack("<Q", bio.tell() - chunk_end) + _string(codec))
        rec.write(struct.pack("<QQ", len(compressed), size))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        bio.flush()  # a closed chunk is on disk even if the process is killed
        self._last_close = time.monotonic()

    def close_chunk_if_due(self) -> None:
        """Close the open chunk once it is full or ``flush_period`` old."""
        size = self.chunk.bio.tell()
        if size and (size >= self.chunk_size or time.monotonic() - self._last_close >= self.flush_period):
            self.close_chunk()

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """rosbags' message write, byte for byte, its record header packed at once (rosbags writes
        it field by field through a buffer of its own: a tenth of a sample's time, twice a sample).
        ``test_cdr.py`` checks the file against rosbags' own ``write``."""
        chunk = self.chunk
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        chunk.message_start_time = min(timestamp, chunk.message_start_time)
        chunk.message_end_time = max(timestamp, chunk.message_end_time)
        chunk.msgs[connection.id].append((timestamp, chunk.bio.tell()))
        size = _MESSAGE_FIELDS + len(data)  # channel id, sequence 0, log time, publish time, the data
        chunk.bio.write(_MESSAGE_RECORD.pack(OP_MESSAGE, size, connection.id, 0, timestamp, timestamp))
        chunk.bio.write(data)
        if chunk.bio.tell() > 2**20:  # rosbags' own limit, as its write has it
            self.close_chunk()
        self.close_chunk_if_due()


class _Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _FlushingMcapWriter}  # noqa: RUF012


class BagWriter:
    """A rosbag2/MCAP bag being written; use as a context manager.

    ``compression`` is ``none`` or ``zstd`` (MCAP chunk compression); rosbags
    writes no other. ``chunk_size`` is in bytes, at most 1 MiB.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = MAX_CHUNK,
        compression: str = "none",
        flush_period: float = 1.0,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            msg = f"{self.path} exists already; a bag is never overwritten (choose another output)"
            raise BagError(msg)
        if not 1024 <= chunk_size <= MAX_CHUNK:
            msg = f"chunk_size={chunk_size} must be between 1024 and {MAX_CHUNK} bytes (rosbags' own limit)"
            raise BagError(msg)
        if compression not in ("none", "zstd"):
            msg = f"compression={compression!r} is not one of ['none', 'zstd'] (rosbags writes MCAP with zstd only)"
            raise BagError(msg)
        if not self.path.parent.is_dir():
            msg = f"cannot create {self.path}: {self.path.parent} is not a directory"
            raise BagError(msg)
        self._writer = _Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._chunk_size = chunk_size
        self._flush_period = flush_period
        self._store = typestore()
        self._connections: dict[str, Any] = {}
        self._rows: set[str] = set()  # topics written one JointState per row
        self._last_row: dict[str, int] = {}  # the log time of each such topic's last row
        self._unbatch = RowsToJointStates()
        self.counts: dict[str, int] = {}
        self._open = False

    def open(self) -> BagWriter:
        self._writer.open()
        storage = self._writer.storage
        assert isinstance(storage, _FlushingMcapWriter)
        storage.chunk_size = self._chunk_size
        storage.flush_period = self._flush_period
        self._open = True
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_topic(
        self, topic: str, msgtype: str, *, offered_qos: Sequence[Qos] = (), first: bytes | memoryview | None = None
    ) -> None:
        """A connection for ``topic``; with ``first`` (its first message) a batch of rows
        (:class:`~flexjoint_ros.io.cdr.RowsToJointStates`) makes it a JointState topic, a row per message."""
        if msgtype == MULTI_ARRAY and first is not None:
            with contextlib.suppress(MessageError):  # another publisher's array: recorded as it comes
                self._unbatch.convert(first, 0)
                msgtype = JOINT_STATE
                self._rows.add(topic)
        if msgtype not in self._store.fielddefs:
            msg = f"cannot record {topic}: message type {msgtype} is not in the ROS 2 Jazzy type store"
            raise BagError(msg)
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._store, offered_qos_profiles=list(offered_qos)
        )
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one message (a batch of rows: a message per row, the last at ``timestamp_ns``).

        A failed write (a full disk) raises BagError and ends the bag; a batch
        that cannot be read raises MessageError and is not written.
        """
        rows: Sequence[tuple[int, bytes | memoryview]] = [(timestamp_ns, data)]
        if topic in self._rows:
            rows = self._unbatch.convert(data, timestamp_ns, after_ns=self._last_row.get(topic, -1))
            self._last_row[topic] = rows[-1][0]
        conn = self._connections[topic]
        for ns, msg in rows:
            try:
                self._writer.write(conn, ns, msg)
            except OSError as exc:
                raise self._failed(exc) from None
            self.counts[topic] += 1

    def flush(self) -> None:
        """Close the open chunk, if it is older than ``flush_period``, and flush it to disk."""
        storage = self._writer.storage
        if self._open and isinstance(storage, _FlushingMcapWriter):
            try:
                storage.close_chunk_if_due()
            except OSError as exc:
                raise self._failed(exc) from None

    def _failed(self, exc: OSError) -> BagError:
        # Nothing more can be written: the closed chunks already on disk are what
        # is kept, and `flexjoint recover` rebuilds a bag from them.
        self._open = False
        n = sum(self.counts.values())
        msg = (
            f"{self.path}: cannot write: {exc.strerror or exc}; recording stopped after {n} messages "
            f"(those in closed chunks are on disk: rebuild the bag with `flexjoint recover {self.path}`)"
        )
        return BagError(msg)

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``; idempotent.

        After a failed write there is nothing more to write: the bag stays as the
        disk has it, for ``flexjoint recover``.
        """
        if self._open:
            self._open = False
            try:
                self._writer.close()
            except OSError as exc:
                raise self._failed(exc) from None


@dataclass
class TopicData:
    """One topic's messages: receive times (s) and decoded messages."""

    msgtype: str
    t: list[float] = field(default_factory=list)
    msgs: list[Any] = field(default_factory=list)


def bag_directory(path: str | Path) -> Path:
    """The bag directory ``path`` names: itself, or the directory of its .mcap file."""
    path = Path(path)
    return path.parent if path.is_file() and path.suffix == ".mcap" else path


def _not_a_closed_bag(path: Path) -> str:
    """Why a directory without metadata.yaml cannot be read, and what to run instead."""
    if any(path.glob("*.mcap")):
        return (
            f"{path}: no metadata.yaml: the recorder did not close the bag (killed?); "
            f"rebuild it with: flexjoint recover {path}"
        )
    inner = [p.parent for p in sorted(path.glob("*/metadata.yaml"))]
    hint = f"; the bag in it is {inner[0]}" if len(inner) == 1 else ""
    return f"{path}: not a bag (no metadata.yaml and no .mcap file){hint}"


def _messages(path: str | Path, topics: Sequence[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, message type, log time ns, serialized message) of a closed bag, in log-time order;
    each topic's type first as (topic, type, -1, b"") so that a topic without messages is seen too."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    path = Path(path)
    if not path.exists():
        msg = f"{path}: no such bag"
        raise BagError(msg)
    if path.is_file() and path.suffix == ".mcap" and (path.parent / "metadata.yaml").exists():
        path = path.parent  # the bag's own file: read the bag it belongs to
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise BagError(_not_a_closed_bag(path))
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for c in conns:
                yield c.topic, c.msgtype, -1, b""
            for conn, ts, raw in reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, ts, raw
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        msg = f"{path}: cannot read the bag: {exc}"
        raise BagError(msg) from None


def read_bag(path: str | Path, *, topics: Sequence[str] | None = None) -> dict[str, TopicData]:
    """Decode a bag's messages (all topics, or ``topics``) with rosbags' Reader and deserializer."""
    store = typestore()
    out: dict[str, TopicData] = {}
    for topic, msgtype, ts, raw in _messages(path, topics):
        td = out.setdefault(topic, TopicData(msgtype))
        if ts < 0:
            continue
        td.t.append(ts * 1e-9)
        try:
            td.msgs.append(store.deserialize_cdr(raw, msgtype))
        except (ValueError, KeyError, IndexError) as exc:
            msg = f"{path}: cannot read the bag: a {msgtype} message on {topic}: {exc}"
            raise BagError(msg) from None
    return out


#: A serialized message: bytes, or a view into the file it was read from.
Raw = bytes | memoryview


@dataclass
class TopicScan:
    """One topic of a bag read in bulk: receive times, the serialized messages, and decoded ones
    where asked for (:func:`scan_bag`)."""

    msgtype: str
    t: np.ndarray  # receive times, s
    raw: list[Raw]
    msgs: list[Any]

    @property
    def count(self) -> int:
        return len(self.raw)


_MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")
#: A message record whole: the opcode and the record's length (_RECORD), then channel id, sequence,
#: log time and publish time; the data follows. Written and read alike.
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = _MESSAGE_RECORD.size - _RECORD.size
_CHUNK = struct.Struct("<QQQI")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x03, 0x04, 0x05, 0x06, 0x0F


def _read_string(buf: bytes | memoryview, at: int) -> tuple[str, int]:
    """An MCAP string at ``at``: (its text, the offset after it)."""
    n = _U32.unpack_from(buf, at)[0]
    return bytes(buf[at + 4 : at + 4 + n]).decode(), at + 4 + n


class _Unreadable(Exception):
    """A file the scanner leaves to rosbags' reader (another compression, an unexpected record)."""


def _scan_mcap(path: Path, out: dict[str, tuple[str, list[int], list[Raw]]]) -> None:
    """The messages of one closed MCAP file by topic, in write order: its records walked with
    ``struct``, at a tenth of what a reader building a message object per record takes (rosbags'
    and the mcap library's readers spend 7-10 us a message on the records alone)."""
    data = memoryview(path.read_bytes())  # messages are views of it, not copies
    if data[:8] != _MCAP_MAGIC or data[-8:] != _MCAP_MAGIC:
        raise _Unreadable(f"{path.name}: not a closed MCAP file")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, list[int], list[Raw]]] = {}

    def messages(buf: bytes | memoryview, at: int, end: int) -> int:
        """The message records from ``at`` on, each read in one unpack (a chunk holds nothing else);
        where the first other record starts, or ``end``."""
        unpack = _MESSAGE_RECORD.unpack_from
        while at + _MESSAGE_RECORD.size <= end:
            op, n, cid, _seq, log_time, _pub = unpack(buf, at)
            if op != OP_MESSAGE:
                return at
            _, times, raws = channels[cid]
            times.append(log_time)
            raws.append(buf[at + _MESSAGE_RECORD.size : at + _RECORD.size + n])
            at += _RECORD.size + n
        return at

    def walk(buf: bytes | memoryview, at: int, end: int) -> None:
        while (at := messages(buf, at, end)) < end:
            op, n = _RECORD.unpack_from(buf, at)
            body = at + 9
            at = body + n
            if op == OP_CHUNK:
                _start, _end, size, _crc = _CHUNK.unpack_from(buf, body)
                compression, k = _read_string(buf, body + 28)
                length = _U64.unpack_from(buf, k)[0]
                records = buf[k + 8 : k + 8 + length]
                if compression == "zstd":
                    import zstandard

                    plain = zstandard.ZstdDecompressor().decompress(bytes(records), max_output_size=size)
                    records = memoryview(plain)
                elif compression:
                    raise _Unreadable(f"{path.name}: {compression} chunks")
                walk(records, 0, len(records))
            elif op == OP_SCHEMA:
                sid = _U16.unpack_from(buf, body)[0]
                schemas[sid] = _read_string(buf, body + 2)[0]
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic = _read_string(buf, body + 4)[0]
                msgtype = schemas.get(sid)
                if msgtype is None:
                    raise _Unreadable(f"{path.name}: channel {topic} before its schema")
                entry = out.setdefault(topic, (msgtype, [], []))
                channels[cid] = entry
            elif op == OP_DATA_END:
                return  # the summary section follows: nothing more to read

    try:
        walk(data, 8, len(data) - 8)
    except (struct.error, KeyError, UnicodeDecodeError) as exc:
        raise _Unreadable(f"{path.name}: {exc!r}") from None


def _scan_rosbags(path: str | Path) -> dict[str, tuple[str, list[int], list[Raw]]]:
    out: dict[str, tuple[str, list[int], list[Raw]]] = {}
    for topic, msgtype, ts, raw in _messages(path, None):
        entry = out.setdefault(topic, (msgtype, [], []))
        if ts >= 0:
            entry[1].append(ts)
            entry[2].append(raw)
    return out


def scan_bag(path: str | Path, *, decode: Sequence[str] = ()) -> dict[str, TopicScan]:
    """Every topic's messages as serialized bytes with their receive times (each topic in log-time
    order); the topics in ``decode`` also deserialized. For a long run's 1 kHz topics, read in bulk
    and decoded as arrays (:meth:`.cdr.JointStateCodec.decode_many`) by the report.

    A bag of MCAP files, uncompressed or zstd, is walked record by record (:func:`_scan_mcap`);
    anything else, and any file that walk does not understand, is read by rosbags' reader, which
    also gives every error its message."""
    bag = bag_directory(path)
    found: dict[str, tuple[str, list[int], list[Raw]]] = {}
    walked = (bag / "metadata.yaml").exists() and bool(files := _mcap_files(bag))
    if walked:
        try:
            for f in files:
                _scan_mcap(f, found)
        except (_Unreadable, OSError):
            walked = False
    if not walked:
        found = _scan_rosbags(path)
    types = {topic: msgtype for topic, (msgtype, _, _) in found.items()}
    times = {topic: ts for topic, (_, ts, _) in found.items()}
    raws = {topic: rs for topic, (_, _, rs) in found.items()}
    store = typestore()
    out = {}
    for topic, msgtype in types.items():
        try:
            msgs = [store.deserialize_cdr(r, msgtype) for r in raws[topic]] if topic in decode else []
        except (ValueError, KeyError, IndexError) as exc:
            msg = f"{path}: cannot read the bag: a {msgtype} message on {topic}: {exc}"
            raise BagError(msg) from None
        stamp = np.asarray(times[topic], dtype=np.int64)
        order = np.argsort(stamp, kind="stable")  # the writer's order; rosbags' reader sorts by log time
        if (order != np.arange(order.size)).any():
            stamp, raws[topic] = stamp[order], [raws[topic][i] for i in order]
            msgs = [msgs[i] for i in order] if msgs else msgs
        out[topic] = TopicScan(msgtype, stamp * 1e-9, raws[topic], msgs)
    return out


def _intact_records(mcap_path: Path) -> Iterator[Any]:
    """The records of an MCAP file from its start up to the first damage."""
    import struct

    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with mcap_path.open("rb") as f:
        try:
            yield from StreamReader(f, skip_magic=False, emit_chunks=False).records
        except (McapError, struct.error, EOFError):
            return  # a killed writer leaves a truncated tail: stop there


def messages_on_disk(path: str | Path) -> int:
    """How many messages a (possibly unclosed) bag's .mcap files hold intact."""
    from mcap.records import Message

    return sum(sum(isinstance(r, Message) for r in _intact_records(f)) for f in _mcap_files(Path(path)) if f.exists())


def _mcap_files(path: Path) -> list[Path]:
    """The .mcap files of a bag directory, or the one file ``path`` names."""
    return sorted(path.glob("*.mcap")) if path.is_dir() else [path]


def recover(path: str | Path, out: str | Path | None = None, *, force: bool = False) -> tuple[Path, dict[str, int]]:
    """Rebuild a complete bag from a killed recording's intact chunks.

    Reads ``<path>/*.mcap`` with the ``mcap`` library's stream reader, which
    needs no summary, and writes a new bag at ``out`` (default ``<path>_recovered``)
    with rosbags. Returns the new path and the message count per topic.
    """
    from mcap.records import Channel, Message, Schema
    from rosbags.rosbag2 import Writer as PlainWriter

    path = Path(path)
    files = _mcap_files(path)
    if not files or not files[0].exists():
        msg = f"{path}: no .mcap file to recover"
        raise BagError(msg)
    out = Path(out) if out is not None else path.with_name(path.name + "_recovered")
    if out.exists():
        if not force:
            msg = f"{out} exists already; a bag is never overwritten: choose another --out, or pass --force"
            raise BagError(msg)
        others = sorted(p.name for p in out.iterdir() if p.name != "metadata.yaml" and p.suffix != ".mcap")
        if others:
            msg = f"{out} holds more than a bag ({others[:5]}); not replacing it"
            raise BagError(msg)
        shutil.rmtree(out)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    store = typestore()
    counts: dict[str, int] = {}
    writer = PlainWriter(out, version=9, storage_plugin=StoragePlugin.MCAP)
    conns: dict[int, Any] = {}
    with writer:
        for rec in _intact_records(files[0]):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                if rec.channel_id not in conns:
                    msgtype = schemas[ch.schema_id].name
                    conns[rec.channel_id] = writer.add_connection(ch.topic, msgtype, typestore=store)
                    counts[ch.topic] = 0
                writer.write(conns[rec.channel_id], rec.log_time, rec.data)
                counts[ch.topic] += 1
    return out, counts
