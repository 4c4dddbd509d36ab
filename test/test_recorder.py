"""The recorder as a process: bags read back by two independent readers."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosutil import next_domain_id, ros_context, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexjoint_ros.app.cli import main as cli
from flexjoint_ros.app.launch import node_command
from flexjoint_ros.errors import BagError
from flexjoint_ros.io.bag import read_bag, recover

pytestmark = pytest.mark.ros

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def _start_recorder(bag: Path, domain: int, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    cmd = node_command("recorder", params=(f"output:={bag}", 'topics:=["joint_states", "motor_voltage"]'))
    cmd += extra
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _publish(domain: int, n: int, *, pause_every: int = 0):
    """Publish n JointState and n Float64 messages once the recorder listens; return them."""
    sent_js, sent_u = [], []
    with ros_context(domain_id=domain) as (ctx, ex):
        import rclpy

        node = rclpy.create_node("source", context=ctx)
        ex.add_node(node)
        pj = node.create_publisher(JointState, "joint_states", RELIABLE)
        pu = node.create_publisher(Float64, "motor_voltage", RELIABLE)
        assert spin_until(ex, lambda: pj.get_subscription_count() > 0 and pu.get_subscription_count() > 0, 30.0)
        for i in range(n):
            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = 100 + i // 1000, (i % 1000) * 1_000_000
            js.header.frame_id = f"f{i}"
            js.name = ["servo", "arm"]
            js.position = [i * 1e-3, -i * 2e-3]
            pj.publish(js)
            pu.publish(Float64(data=0.5 * i))
            sent_js.append(js)
            sent_u.append(0.5 * i)
            if pause_every and i % pause_every == 0:
                spin_until(ex, lambda: False, 0.01)
        # Wait until the recorder has acknowledged everything.
        assert pj.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        assert pu.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    return sent_js, sent_u


def _count_on_disk(path: Path) -> int:
    from mcap.records import Message

    from flexjoint_ros.io.bag import _intact_records

    return sum(isinstance(r, Message) for r in _intact_records(path)) if path.exists() else 0


def _stop(proc: subprocess.Popen, sig: int) -> str:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_recorded_bag_reads_identically_with_mcap_and_rosbags(tmp_path, sig):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "bag"
    domain = next_domain_id()
    proc = _start_recorder(bag, domain)
    sent_js, sent_u = _publish(domain, 500)
    out = _stop(proc, sig)
    assert proc.returncode == 0, out
    assert "bag closed" in out

    # 1) the mcap library with its ROS 2 decoder, independent of rosbags
    got: dict[str, list] = {"/joint_states": [], "/motor_voltage": []}
    with (bag / "bag.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 1000
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            got[channel.topic].append(decoded)
    assert [m.data for m in got["/motor_voltage"]] == sent_u
    for a, b in zip(got["/joint_states"], sent_js, strict=True):
        assert (a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id) == (
            b.header.stamp.sec,
            b.header.stamp.nanosec,
            b.header.frame_id,
        )
        assert list(a.name) == b.name and list(a.position) == list(b.position)

    # 2) rosbags' own reader
    data = read_bag(bag)
    assert [m.data for m in data["/motor_voltage"].msgs] == sent_u
    assert [list(m.position) for m in data["/joint_states"].msgs] == [list(m.position) for m in sent_js]

    # 3) what ros2 bag info / play read from metadata.yaml
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 1000
    assert meta["duration"]["nanoseconds"] > 0
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/joint_states"]["message_count"] == 500
    assert topics["/joint_states"]["topic_metadata"]["type"] == "sensor_msgs/msg/JointState"
    assert topics["/motor_voltage"]["topic_metadata"]["serialization_format"] == "cdr"
    qos = topics["/motor_voltage"]["topic_metadata"]["offered_qos_profiles"]
    assert qos and qos[0]["reliability"] == "reliable"  # as offered


def test_after_sigkill_the_flushed_chunks_are_readable_and_recover_rebuilds_the_bag(tmp_path, capsys):
    bag = tmp_path / "bag"
    domain = next_domain_id()
    proc = _start_recorder(bag, domain, "-p", "chunk_size:=4096", "-p", "flush_period:=0.05")
    sent_js, sent_u = _publish(domain, 2000, pause_every=50)
    # The recorder flushes what it has taken within flush_period: wait (with a
    # deadline) until every message is on disk, then kill it.
    mcap_file = bag / "bag.mcap"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and _count_on_disk(mcap_file) < 4000:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagError, match="flexjoint recover"):
        read_bag(bag)
    assert cli(["plot", str(bag)]) == 2
    assert "flexjoint recover" in capsys.readouterr().err

    fixed, counts = recover(bag)
    data = read_bag(fixed)
    n = counts["/motor_voltage"]
    assert n == 2000 and counts["/joint_states"] == 2000, counts
    assert [m.data for m in data["/motor_voltage"].msgs] == sent_u[:n]
    assert [list(m.position) for m in data["/joint_states"].msgs] == [
        list(m.position) for m in sent_js[: counts["/joint_states"]]
    ]


def test_the_recorder_refuses_to_overwrite_a_bag(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    proc = _start_recorder(bag, next_domain_id())
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert f"{bag} exists already; a bag is never overwritten" in out
    assert "Traceback" not in out


def test_plot_of_a_missing_bag_says_so(tmp_path, capsys):
    assert cli(["plot", str(tmp_path / "nothing")]) == 2
    assert "no such bag" in capsys.readouterr().err


def test_plot_of_an_empty_bag_says_it_is_empty(tmp_path, capsys):
    bag = tmp_path / "bag"
    proc = _start_recorder(bag, next_domain_id())
    time.sleep(0)  # nothing is published
    deadline = time.monotonic() + 30
    while not (bag / "bag.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    _stop(proc, signal.SIGINT)
    assert cli(["plot", str(bag)]) == 2
    assert "the bag has no messages" in capsys.readouterr().err


@pytest.mark.root
def test_a_full_disk_stops_the_recording_in_one_line_and_keeps_what_is_on_disk(small_disk):
    bag = small_disk / "bag"
    domain = next_domain_id()
    proc = _start_recorder(bag, domain, "-p", "chunk_size:=4096", "-p", "flush_period:=0.05")
    with contextlib.suppress(AssertionError):  # the acks stop once the recorder has stopped
        _publish(domain, 12_000, pause_every=500)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 3, out
    assert "Traceback" not in out
    lines = [line for line in out.splitlines() if "recording stopped:" in line]
    assert len(lines) == 1, out
    assert "No space left on device" in lines[0] and "flexjoint recover" in lines[0]
    assert not (bag / "metadata.yaml").exists()
    kept = _count_on_disk(bag / "bag.mcap")
    assert kept > 1000  # the flushed chunks are there, readable
    final = json.loads(out.split("recorder stopped: ", 1)[1].splitlines()[0])
    assert final["failed"] and final["bag_state"].startswith("bag incomplete")


def test_the_bench_process_stops_the_loop_before_its_recorder_takes_the_last_rows(tmp_path):
    """Plant, controller and recorder in one process, unpaced lockstep until SIGINT: the loop stops
    stepping at the signal (it leaves the executor before the recorder drains, or it would step on),
    and the bag holds every sample the plant says it published and every controller step."""
    bag = tmp_path / "bag"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    config = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"
    cmd = node_command("bench", params_file=config, params=(f"output:={bag}", "real_time_factor:=0.0"))
    proc = subprocess.Popen(cmd, env={**env, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    lines: list[str] = []
    with contextlib.suppress(Exception):
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if "controller found: starting" in line:
                break
    time.sleep(1.0)  # let it step for a while: what is measured is the stop, not this second
    proc.send_signal(signal.SIGINT)
    out = "".join(lines) + proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, out
    final = {m: json.loads(out.split(f"{m} stopped: ", 1)[1].splitlines()[0]) for m in ("plant", "controller")}
    data = read_bag(bag)
    assert final["plant"]["steps"] > 100  # it stepped (how fast is the benchmarks' to say, not this test's)
    assert len(data["/joint_states"].msgs) == final["plant"]["samples_published"]
    assert len(data["/plant/state"].msgs) == final["plant"]["samples_published"]
    assert len(data["/controller/internals"].msgs) == final["controller"]["steps"]
    # every command sent is in the bag; the last may have come after the plant stopped taking them
    assert len(data["/motor_voltage"].msgs) == final["controller"]["steps"]
    assert final["plant"]["commands"] in (final["controller"]["steps"], final["controller"]["steps"] - 1)
