"""The hand-built CDR messages against rclpy's own serializer, and a batch of rows in a bag
read back by the mcap library: no DDS, no nodes."""

from __future__ import annotations

import io

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, Header, MultiArrayDimension

from flexjoint_ros.errors import MessageError
from flexjoint_ros.io import cdr
from flexjoint_ros.io.bag import BagWriter, read_bag
from flexjoint_ros.io.cdr import (
    JointStateCodec,
    RowsToJointStates,
    decode_float64,
    encode_clock,
    encode_float64,
)


def test_a_built_joint_state_is_what_rclpy_reads():
    codec = JointStateCodec(["servo", "arm"])
    msg = deserialize_message(codec.encode(12_345_678_901, [0.25, -1.5]), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (12, 345_678_901, "")
    assert list(msg.name) == ["servo", "arm"] and list(msg.position) == [0.25, -1.5]
    assert list(msg.velocity) == [] and list(msg.effort) == []


@pytest.mark.parametrize("names", [["servo", "arm"], ["a"], ["theta", "alpha", "x"], ["joint_with_a_long_name", "b"]])
def test_a_joint_state_rclpy_wrote_is_read_on_the_fast_path_and_equal(names, monkeypatch):
    codec = JointStateCodec(names)
    positions = [float(i) * 0.1 - 0.3 for i in range(len(names))]
    sent = JointState(header=Header(stamp=Time(sec=3, nanosec=7)), name=names, position=positions)
    data = bytes(serialize_message(sent))

    def full_decoder(*_args):
        raise AssertionError("the template did not match")

    monkeypatch.setattr(cdr, "deserialize", full_decoder)
    assert codec.decode(data) == (3_000_000_007, tuple(names), tuple(positions), (), ())


@pytest.mark.parametrize("names", [["servo", "arm"], ["a"], ["theta", "alpha", "x"], ["joint_with_a_long_name", "b"]])
def test_a_joint_state_with_efforts_is_what_rclpy_reads_and_rclpys_is_read_on_the_fast_path(names, monkeypatch):
    codec = JointStateCodec(names, effort=True)
    positions = [float(i) * 0.1 - 0.3 for i in range(len(names))]
    efforts = [2.5 - float(i) for i in range(len(names))]
    sent = JointState(header=Header(stamp=Time(sec=3, nanosec=7)), name=names, position=positions, effort=efforts)
    data = bytes(serialize_message(sent))
    msg = deserialize_message(codec.encode(3_000_000_007, positions, efforts), JointState)
    assert list(msg.position) == positions and list(msg.effort) == efforts and list(msg.velocity) == []

    def full_decoder(*_args):
        raise AssertionError("the template did not match")

    monkeypatch.setattr(cdr, "deserialize", full_decoder)
    assert codec.decode(data) == (3_000_000_007, tuple(names), tuple(positions), (), tuple(efforts))


def test_efforts_go_with_a_codec_made_for_them_only():
    with pytest.raises(MessageError, match=r"efforts are for a codec made with effort=True"):
        JointStateCodec(["servo", "arm"]).encode(1, [0.0, 0.0], [1.0, 0.0])
    with pytest.raises(MessageError, match=r"efforts are for a codec made with effort=True, and required"):
        JointStateCodec(["servo", "arm"], effort=True).encode(1, [0.0, 0.0])


def test_the_padding_a_serializer_leaves_unset_does_not_leave_the_fast_path(monkeypatch):
    codec = JointStateCodec(["servo", "arm"])
    data = bytearray(codec.encode(5, [1.0, 2.0]))
    # after the empty frame_id (length at 12, its NUL at 16) come three bytes of padding
    data[17:20] = b"\xab\xcd\xef"
    monkeypatch.setattr(cdr, "deserialize", None)
    assert codec.decode(bytes(data)) == (5, ("servo", "arm"), (1.0, 2.0), (), ())
    data[16] = 1  # a frame_id of one character: not the template's message
    monkeypatch.undo()
    with pytest.raises(MessageError):
        codec.decode(bytes(data))


def test_a_joint_state_off_the_template_is_still_read_in_full():
    codec = JointStateCodec(["servo", "arm"])
    sent = JointState(
        header=Header(stamp=Time(sec=1, nanosec=2), frame_id="base"),
        name=["arm", "servo", "extra"],
        position=[1.0, 2.0, 3.0],
        velocity=[4.0, 5.0, 6.0],
    )
    stamp, names, pos, vel, eff = codec.decode(bytes(serialize_message(sent)))
    assert (stamp, list(names)) == (1_000_000_002, ["arm", "servo", "extra"])
    assert (list(pos), list(vel), list(eff)) == ([1, 2, 3], [4, 5, 6], [])


def test_garbage_is_refused_with_the_type_named():
    with pytest.raises(MessageError, match=r"cannot decode a sensor_msgs/msg/JointState"):
        JointStateCodec(["servo", "arm"]).decode(b"\x00\x01\x00\x00\xff")


def test_float64_and_clock_are_what_rclpy_writes_and_reads():
    assert encode_float64(-3.25) == bytes(serialize_message(Float64(data=-3.25)))
    assert decode_float64(bytes(serialize_message(Float64(data=7.5)))) == 7.5
    clock = deserialize_message(encode_clock(5_000_000_123), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (5, 123)


def _batch(rows: np.ndarray, labels: str) -> bytes:
    """A batch as the nodes' BatchedRows publishes it, serialized by rclpy."""
    n, w = rows.shape
    msg = Float64MultiArray(data=rows.ravel().tolist())
    msg.layout.dim = [
        MultiArrayDimension(label="step", size=n, stride=n * w),
        MultiArrayDimension(label=labels, size=w, stride=w),
    ]
    return bytes(serialize_message(msg))


def test_each_row_of_a_batch_becomes_a_joint_state_named_by_its_columns_at_its_own_spacing():
    rows = np.column_stack([np.arange(10) * 1e-3 + 2.0, np.arange(10) * 0.5, -np.arange(10.0)])
    out = RowsToJointStates().convert(_batch(rows, "stamp,u,sigma"), 9_000_000_000)
    assert len(out) == 10
    # the last row is logged on receipt, the others their stamps' distance before it
    assert [t for t, _ in out] == [9_000_000_000 - (9 - i) * 1_000_000 for i in range(10)]
    for (_, data), row in zip(out, rows, strict=True):
        msg = deserialize_message(data, JointState)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == round(row[0] * 1e9)
        assert list(msg.name) == ["u", "sigma"] and list(msg.position) == list(row[1:])


def test_rows_stay_in_order_when_batches_come_closer_than_their_own_span():
    conv = RowsToJointStates()
    first = conv.convert(_batch(np.column_stack([np.arange(10) * 1e-3, np.zeros(10)]), "stamp,u"), 100_000_000)
    # simulated time three times faster than the wall clock: the next batch 3.3 ms later
    rows = np.column_stack([np.arange(10, 20) * 1e-3, np.zeros(10)])
    second = conv.convert(_batch(rows, "stamp,u"), 103_300_000, after_ns=first[-1][0])
    logged = [t for t, _ in first + second]
    assert logged == sorted(set(logged)) and second[-1][0] == 103_300_000
    # a clock that went back still gives rows in order after the previous batch
    third = conv.convert(_batch(rows + np.array([1e-2, 0.0]), "stamp,u"), 50, after_ns=second[-1][0])
    assert [t for t, _ in third] == [103_300_000 + j + 1 for j in range(10)]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (bytes(serialize_message(Float64MultiArray(data=[1.0, 2.0]))), "not a batch of rows"),
        (_batch(np.ones((2, 3)), "time,u,sigma"), "not a batch of rows"),
        (_batch(np.ones((1, 3)), "stamp,u"), r"3 values are not rows of 2 \(stamp,u\)"),
        (_batch(np.array([[np.nan, 1.0]]), "stamp,u"), "row stamps .* are not times in seconds"),
        (_batch(np.array([[-1.0, 1.0]]), "stamp,u"), "row stamps .* are not times in seconds"),
    ],
    ids=["float64multiarray", "no-stamp-column", "ragged", "nan-stamp", "negative-stamp"],  # the same in every worker
)
def test_what_is_not_a_batch_of_rows_is_refused_with_the_reason(data, match):
    with pytest.raises(MessageError, match=match):
        RowsToJointStates().convert(data, 0)


def test_a_bag_holds_a_batch_as_one_message_per_row_for_an_independent_reader(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = np.column_stack([np.arange(30) * 1e-3, np.sin(np.arange(30.0))])
    other = bytes(serialize_message(Float64MultiArray(data=[1.0, 2.0, 3.0])))  # not this package's layout
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/controller/internals", "std_msgs/msg/Float64MultiArray", first=_batch(rows[:10], "stamp,u"))
        bag.add_topic("/other", "std_msgs/msg/Float64MultiArray", first=other)
        for i in range(3):
            bag.write("/controller/internals", (i + 1) * 10_000_000, _batch(rows[10 * i : 10 * i + 10], "stamp,u"))
        bag.write("/other", 40_000_000, other)
    with (tmp_path / "bag" / "bag.mcap").open("rb") as f:
        got = [
            (channel.topic, schema.name, message.log_time, decoded)
            for schema, channel, message, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages(log_time_order=True)
        ]
    internals = [g for g in got if g[0] == "/controller/internals"]
    assert {g[1] for g in internals} == {"sensor_msgs/msg/JointState"}
    assert [round(g[3].position[0], 12) for g in internals] == [round(v, 12) for v in rows[:, 1]]
    assert [g[3].header.stamp.nanosec for g in internals] == [i * 1_000_000 for i in range(30)]
    assert [g[2] for g in internals] == sorted(g[2] for g in internals)
    (o,) = [g for g in got if g[0] == "/other"]
    assert o[1] == "std_msgs/msg/Float64MultiArray" and list(o[3].data) == [1.0, 2.0, 3.0]
    assert read_bag(tmp_path / "bag")["/controller/internals"].msgtype == "sensor_msgs/msg/JointState"


def _random_state(rng, names=None):
    n = int(rng.integers(0, 5)) if names is None else len(names)
    names = names or [("j" * int(rng.integers(1, 12)))[: int(rng.integers(1, 12))] + str(i) for i in range(n)]
    values = rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, size=n)
    if n and rng.random() < 0.3:
        values[int(rng.integers(0, n))] = rng.choice([np.nan, np.inf, -np.inf])
    return names, [float(v) for v in values]


def test_random_joint_states_built_here_are_read_alike_by_rclpy_and_by_rosbags():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(7)
    for _ in range(200):
        names, values = _random_state(rng)
        stamp = int(rng.integers(0, 2**31)) * 10**9 + int(rng.integers(0, 10**9))
        data = JointStateCodec(names).encode(stamp, values)
        a = deserialize_message(data, JointState)
        b = store.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        for msg in (a, b):
            assert list(msg.name) == names
            np.testing.assert_array_equal(np.asarray(msg.position, dtype=float), values)
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
            assert len(msg.velocity) == len(msg.effort) == 0


def test_random_joint_states_rclpy_wrote_are_read_exactly_on_either_path():
    rng = np.random.default_rng(11)
    codec = JointStateCodec(["servo", "arm"])
    for i in range(200):
        same_shape = i % 2 == 0
        names, values = _random_state(rng, ["servo", "arm"] if same_shape else None)
        velocity = [] if same_shape else [float(v) for v in rng.normal(size=int(rng.integers(0, 3)))]
        sent = JointState(
            header=Header(stamp=Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9)))),
            name=names, position=values, velocity=velocity,
        )  # fmt: skip
        stamp, got_names, pos, vel, _ = codec.decode(bytes(serialize_message(sent)))
        assert stamp == sent.header.stamp.sec * 10**9 + sent.header.stamp.nanosec
        assert list(got_names) == names and list(vel) == velocity
        np.testing.assert_array_equal(np.asarray(pos, dtype=float), values)


def test_a_zstd_bag_reads_back_alike_with_the_mcap_library_and_rosbags(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = np.column_stack([np.arange(50) * 1e-3, np.cos(np.arange(50.0))])
    with BagWriter(tmp_path / "bag", compression="zstd", chunk_size=4096) as bag:
        bag.add_topic("/plant/state", "std_msgs/msg/Float64MultiArray", first=_batch(rows[:10], "stamp,theta"))
        for i in range(5):
            bag.write("/plant/state", (i + 1) * 10_000_000, _batch(rows[10 * i : 10 * i + 10], "stamp,theta"))
    with (tmp_path / "bag" / "bag.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        compressions = {c.compression for c in reader.get_summary().chunk_indexes}
        got = [d.position[0] for _s, _c, _m, d in reader.iter_decoded_messages(log_time_order=True)]
    assert compressions == {"zstd"}
    np.testing.assert_array_equal(got, rows[:, 1])
    np.testing.assert_array_equal([m.position[0] for m in read_bag(tmp_path / "bag")["/plant/state"].msgs], rows[:, 1])


def _three_topic_bag(path, compression: str) -> bytes:
    """A bag of three interleaved topics over many small chunks; the .mcap file's bytes."""
    with BagWriter(path, compression=compression, chunk_size=2048, flush_period=1e9) as bag:
        for topic in ("/joint_states", "/motor_voltage", "/diagnostics"):
            bag.add_topic(topic, "std_msgs/msg/Float64")
        for i in range(900):
            bag.write(("/joint_states", "/motor_voltage", "/diagnostics")[i % 3], 1_000_000 * i, encode_float64(i / 7))
    return (path / f"{path.name}.mcap").read_bytes()


@pytest.mark.parametrize("compression", ["none", "zstd"])
@pytest.mark.parametrize("theirs", ["close_chunk", "close_chunk and write"])
def test_the_fast_chunk_close_and_write_write_the_same_bytes_as_rosbags_own(tmp_path, monkeypatch, compression, theirs):
    from rosbags.rosbag2.storage_mcap import McapWriter

    from flexjoint_ros.io import bag as bagmodule

    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    ours = _three_topic_bag(tmp_path / "a" / "bag", compression)  # one name: the metadata holds it

    def rosbags_close(self):
        McapWriter.close_chunk(self)
        self.bio.flush()

    monkeypatch.setattr(bagmodule._FlushingMcapWriter, "close_chunk", rosbags_close)
    if "write" in theirs:

        def rosbags_write(self, connection, timestamp, data):
            McapWriter.write(self, connection, timestamp, data)
            self.close_chunk_if_due()

        monkeypatch.setattr(bagmodule._FlushingMcapWriter, "write", rosbags_write)
    theirs = _three_topic_bag(tmp_path / "b" / "bag", compression)
    assert ours == theirs and len(ours) > 20_000  # many chunks, each with its three message indexes


def test_each_chunks_message_index_points_at_its_messages_for_the_mcap_library(tmp_path):
    from mcap.data_stream import ReadDataStream
    from mcap.reader import SeekingReader
    from mcap.records import Message

    _three_topic_bag(tmp_path / "bag", "none")
    with (tmp_path / "bag" / "bag.mcap").open("rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        seen = []
        for index in summary.chunk_indexes:  # the indexes, read by the mcap library and followed by hand
            f.seek(index.chunk_start_offset)
            chunk = f.read(index.chunk_length)
            records = chunk[9 + 8 * 3 + 4 + 4 + len(index.compression) + 8 :]
            for channel, offset in index.message_index_offsets.items():
                f.seek(offset)
                op, length = f.read(1)[0], int.from_bytes(f.read(8), "little")
                body = f.read(length)
                assert op == 0x07 and int.from_bytes(body[:2], "little") == channel
                pairs = np.frombuffer(body[6:], dtype="<u8").reshape(-1, 2)
                for log_time, at in pairs:
                    assert records[at] == 0x05
                    length = int.from_bytes(records[at + 1 : at + 9], "little")
                    message = Message.read(ReadDataStream(io.BytesIO(records[at + 9 :])), length)
                    assert message.channel_id == channel and message.log_time == log_time
                    seen.append(int(log_time))
    assert sorted(seen) == [1_000_000 * i for i in range(900)]


@pytest.mark.parametrize(
    "values",
    [[], [("steps", "1000"), ("law", "ude_smc"), ("", ""), ("ü", "naïve ±10 V"), ("abc", "x" * 7)]],
)
def test_a_built_diagnostic_array_is_what_rclpy_serializes_and_reads(values):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(level=bytes([2]), name="bench/plant", message="holding 0 V", hardware_id="hw")
    status.values = [KeyValue(key=k, value=v) for k, v in values]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = Time(sec=12, nanosec=345)
    ours = cdr.encode_diagnostics(12_000_000_345, 2, "bench/plant", "holding 0 V", "hw", values)
    store = cdr.typestore()  # rosbags zeroes the padding; rclpy leaves it as it finds it in memory
    R = store.types
    rs = R["diagnostic_msgs/msg/DiagnosticStatus"](
        level=2,
        name="bench/plant",
        message="holding 0 V",
        hardware_id="hw",
        values=[R["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in values],
    )
    header = R["std_msgs/msg/Header"](stamp=R["builtin_interfaces/msg/Time"](sec=12, nanosec=345), frame_id="")
    rosbags = store.serialize_cdr(
        R["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[rs]), "diagnostic_msgs/msg/DiagnosticArray"
    )
    assert ours == bytes(rosbags)
    assert len(serialize_message(msg)) in range(len(ours), len(ours) + 8)  # rclpy's buffer is padded to 8
    back = deserialize_message(ours, DiagnosticArray)
    assert [(kv.key, kv.value) for kv in back.status[0].values] == values
    assert (back.status[0].level, back.status[0].message) == (bytes([2]), "holding 0 V")


def test_many_joint_states_rclpy_wrote_decode_as_one_array_equal_to_rclpys_reading():
    """The bulk decode against rclpy's deserializer, message by message: stamps as the double
    ``sec + nanosec * 1e-9`` the message fields give, positions to the bit."""
    rng = np.random.default_rng(7)
    names = ["t", "theta", "alpha"]
    sent = [
        JointState(
            header=Header(stamp=Time(sec=int(rng.integers(0, 2**31 - 1)), nanosec=int(rng.integers(0, 10**9)))),
            name=names,
            position=rng.normal(size=3).tolist(),
        )
        for _ in range(200)
    ]
    raws = [serialize_message(m) for m in sent]
    stamps, positions = JointStateCodec(names).decode_many(raws)
    back = [deserialize_message(r, JointState) for r in raws]
    np.testing.assert_array_equal(stamps, [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in back])
    np.testing.assert_array_equal(positions, [list(m.position) for m in back])
    np.testing.assert_array_equal(cdr.header_stamps(raws), stamps)


@pytest.mark.parametrize(
    "odd",
    [
        JointState(name=["t", "theta", "beta"], position=[1.0, 2.0, 3.0]),  # another name, same length
        JointState(name=["t", "theta", "alpha"], position=[1.0, 2.0, 3.0], velocity=[0.0, 0.0, 0.0]),
        JointState(header=Header(frame_id="x"), name=["t", "theta", "alpha"], position=[1.0, 2.0, 3.0]),
        JointState(name=["t", "theta"], position=[1.0, 2.0]),
    ],
    ids=["other-name", "with-velocities", "frame-id", "shorter"],
)
def test_one_joint_state_of_another_shape_sends_the_whole_batch_to_the_message_by_message_reader(odd):
    names = ["t", "theta", "alpha"]
    good = serialize_message(JointState(name=names, position=[0.5, 0.25, 0.125]))
    assert JointStateCodec(names).decode_many([good, good]) is not None
    assert JointStateCodec(names).decode_many([good, serialize_message(odd), good]) is None


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_the_bulk_scan_of_a_bag_gives_each_topic_what_rosbags_reader_gives(tmp_path, compression, monkeypatch):
    """scan_bag walks the MCAP records itself; rosbags' Reader is the independent reader. The
    topics are written out of log-time order across topics, as the recorder's batches are."""
    from rosbags.rosbag2 import Reader

    from flexjoint_ros.io import bag as bag_module
    from flexjoint_ros.io.bag import scan_bag

    def no_fallback(path):
        raise AssertionError(f"scan_bag left {path} to rosbags' reader")

    monkeypatch.setattr(bag_module, "_scan_rosbags", no_fallback)

    rows = np.column_stack([np.arange(300) * 1e-3, np.sin(np.arange(300.0))])
    with BagWriter(tmp_path / "bag", compression=compression, chunk_size=2048, flush_period=1e9) as bag:
        bag.add_topic("/motor_voltage", "std_msgs/msg/Float64")
        bag.add_topic("/plant/state", "std_msgs/msg/Float64MultiArray", first=_batch(rows[:10], "stamp,theta"))
        for i in range(30):
            for j in range(10):
                bag.write("/motor_voltage", 10_000_000 * i + 1_000_000 * j + 500_000, encode_float64(i + j / 10))
            bag.write("/plant/state", 10_000_000 * (i + 1), _batch(rows[10 * i : 10 * i + 10], "stamp,theta"))
    scanned = scan_bag(tmp_path / "bag", decode=["/motor_voltage"])
    with Reader(tmp_path / "bag") as reader:  # rosbags' own, in log-time order
        theirs: dict[str, list] = {}
        for conn, ts, raw in reader.messages():
            theirs.setdefault(conn.topic, []).append((conn.msgtype, ts, bytes(raw)))
    assert sorted(scanned) == sorted(theirs)
    for topic, msgs in theirs.items():
        got = scanned[topic]
        assert {m[0] for m in msgs} == {got.msgtype}
        np.testing.assert_array_equal(got.t, [m[1] * 1e-9 for m in msgs])
        assert [bytes(r) for r in got.raw] == [m[2] for m in msgs]
    read = read_bag(tmp_path / "bag")
    assert [m.data for m in scanned["/motor_voltage"].msgs] == [m.data for m in read["/motor_voltage"].msgs]
    np.testing.assert_array_equal([m.position[0] for m in read["/plant/state"].msgs], rows[:, 1])


def test_a_killed_recording_is_refused_by_the_bulk_scan_as_by_the_reader(tmp_path):
    from flexjoint_ros.errors import BagError
    from flexjoint_ros.io.bag import scan_bag

    _three_topic_bag(tmp_path / "bag", "none")
    (tmp_path / "bag" / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"no metadata\.yaml: the recorder did not close the bag"):
        scan_bag(tmp_path / "bag")


def test_random_batches_of_rows_built_here_are_what_rclpy_and_rosbags_read():
    """The batched rows' encoder (BatchedRows) against rclpy's reader and its serializer's length,
    and rosbags' reader (through cdr.deserialize, which lets it read the padding an empty batch
    ends with, as rclpy writes it too), for any width, any number of rows and any labels."""
    rng = np.random.default_rng(13)
    for _ in range(200):
        width, n = int(rng.integers(1, 20)), int(rng.integers(0, 25))
        labels = ",".join("c" * int(rng.integers(1, 9)) + str(i) for i in range(width))
        row_label = "r" * int(rng.integers(1, 9))
        rows = [float(v) for v in rng.normal(size=n * width) * 10.0 ** rng.integers(-6, 6, size=n * width)]
        want = Float64MultiArray(data=rows)
        want.layout.dim = [
            MultiArrayDimension(label=row_label, size=n, stride=n * width),
            MultiArrayDimension(label=labels, size=width, stride=width),
        ]
        data = cdr.encode_rows(rows, width, row_label, labels)
        assert deserialize_message(data, Float64MultiArray) == want
        assert len(data) == len(serialize_message(want))
        b = cdr.deserialize(data, "std_msgs/msg/Float64MultiArray")
        assert [(d.label, d.size, d.stride) for d in b.layout.dim] == [
            (d.label, d.size, d.stride) for d in want.layout.dim
        ]
        np.testing.assert_array_equal(b.data, rows)


@pytest.mark.parametrize(
    ("fields", "finite"),
    [
        ({"name": ["servo", "arm"], "position": [0.1, -0.2], "effort": [1.5, 0.0]}, True),
        ({"name": ["servo", "arm"], "position": [float("nan"), 0.0], "effort": [1.5, 0.0]}, False),
        ({"name": ["servo", "arm"], "position": [0.0, float("inf")], "effort": [1.5, 0.0]}, False),
        ({"name": ["servo", "arm"], "position": [0.1, -0.2], "effort": [float("nan"), 0.0]}, True),  # (not an angle)
        ({"name": ["motor", "link"], "position": [0.1, -0.2], "effort": [1.5, 0.0]}, False),
        ({"name": ["servo"], "position": [0.1], "effort": [1.5]}, False),
        ({"name": ["servo", "arm"], "position": [0.1, -0.2], "velocity": [0.0, 0.0], "effort": [1.5, 0.0]}, False),
    ],
    ids=["plants", "nan", "inf", "nan-effort", "other-names", "one-joint", "with-velocities"],
)
def test_a_message_of_the_codecs_shape_with_finite_angles_is_told_without_decoding_it(fields, finite):
    """The controller's census passes over the plant's own messages on this (``finite``) and judges the
    rest in full: the answer must be rclpy's message read in full, and judged as the runtime would."""
    codec = JointStateCodec(["servo", "arm"], effort=True)
    data = serialize_message(JointState(**fields))
    assert codec.finite(data) is finite
    _, names, positions, velocities, _ = codec.decode(data)
    in_full = list(names) == ["servo", "arm"] and not velocities and all(np.isfinite(positions))
    assert in_full is finite
