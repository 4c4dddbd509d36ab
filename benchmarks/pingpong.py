"""The bare rclpy floor: JointState out at 1 kHz, Float64 back from an echo process.

python benchmarks/pingpong.py echo      # in one process
python benchmarks/pingpong.py ping 10   # in another: prints JSON with RTT percentiles
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexjoint_ros.nodes.common import CONTROL_QOS, control_publisher


def echo() -> None:
    rclpy.init()
    node = rclpy.create_node("pingpong_echo")
    pub = control_publisher(node, Float64, "pp_back")
    node.create_subscription(JointState, "pp_out", lambda m: pub.publish(Float64(data=m.position[0])), CONTROL_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()


def ping(duration: float) -> None:
    rclpy.init()
    node = rclpy.create_node("pingpong_ping")
    pub = control_publisher(node, JointState, "pp_out")
    sent: dict[float, float] = {}
    rtt: list[float] = []
    node.create_subscription(
        Float64, "pp_back", lambda m: rtt.append(time.monotonic() - sent.pop(m.data, np.nan)), CONTROL_QOS
    )
    while node.count_subscribers("pp_out") == 0 or node.count_publishers("pp_back") == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    msg = JointState()
    msg.name = ["servo", "arm"]
    count = [0]

    def tick() -> None:
        count[0] += 1
        msg.position = [float(count[0]), 0.0]
        sent[float(count[0])] = time.monotonic()
        pub.publish(msg)

    node.create_timer(1e-3, tick)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
    r = np.array([x for x in rtt if np.isfinite(x)])
    print(
        json.dumps(
            {
                "sent": count[0],
                "replies": int(r.size),
                "rtt_p50_s": float(np.percentile(r, 50)),
                "rtt_p99_s": float(np.percentile(r, 99)),
            }
        )
    )
    rclpy.try_shutdown()


if __name__ == "__main__":
    if sys.argv[1] == "echo":
        echo()
    else:
        ping(float(sys.argv[2]) if len(sys.argv) > 2 else 10.0)
