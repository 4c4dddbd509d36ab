"""Recorder benchmark: prints figures, asserts nothing.

    python benchmarks/bench_recorder.py

Feeds the recorder process JointState messages (reliable) at increasing rates
for a few seconds each, then compares what was sent with what the bag holds
(read back with rosbags) and reports the recorder's CPU share.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from sensor_msgs.msg import JointState

from flexjoint_ros.app.launch import node_command
from flexjoint_ros.io.bag import read_bag
from flexjoint_ros.nodes.topics import CONTROL_QOS

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def trial(rate: int, seconds: float, domain: int) -> tuple[int, int, float]:
    bag = Path(tempfile.mkdtemp()) / "bag"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rec = subprocess.Popen(
        node_command("recorder", params=(f"output:={bag}", 'topics:=["joint_states"]')),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_source", context=ctx)
    pub = node.create_publisher(JointState, "joint_states", CONTROL_QOS)
    while pub.get_subscription_count() == 0:
        time.sleep(0.05)
    time.sleep(0.5)
    msg = JointState()
    msg.name = ["servo", "arm"]
    msg.position = [0.0, 0.0]
    c0, t0 = cpu_seconds(rec.pid), time.monotonic()
    sent = 0
    while (now := time.monotonic() - t0) < seconds:
        due = int(now * rate)
        while sent < due:
            msg.position = [float(sent), 0.0]
            pub.publish(msg)
            sent += 1
        time.sleep(0.0005)
    pub.wait_for_all_acked(Duration(seconds=10))
    wall = time.monotonic() - t0
    time.sleep(1.0)
    cpu = (cpu_seconds(rec.pid) - c0) / (wall + 1.0)
    rec.send_signal(signal.SIGINT)
    rec.wait(120)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    got = len(read_bag(bag)["/joint_states"].msgs)
    return sent, got, cpu


def main() -> None:
    for i, rate in enumerate((1000, 3000, 5000, 8000, 12000)):
        sent, got, cpu = trial(rate, 4.0, 70 + i)
        lost = "all" if got == sent else f"LOST {sent - got}"
        print(
            f"{rate:>6} msg/s offered: sent {sent}, in the bag {got} ({lost}), "
            f"recorder CPU {cpu * 100:.0f} % of one core"
        )


if __name__ == "__main__":
    main()
