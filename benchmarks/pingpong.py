"""The bare rclpy floor: JointState out at 1 kHz on absolute deadlines, Float64 back.

    python benchmarks/pingpong.py echo EXECUTOR            # one process
    python benchmarks/pingpong.py ping EXECUTOR SECONDS    # another: prints JSON
    python benchmarks/pingpong.py pair EXECUTOR SECONDS    # both ends in one process (composed)

The same QoS, the same spin loop (``nodes.entry.spin_loop``) and the same
executors as the nodes, with nothing else: what any 1 kHz rclpy loop costs
here. Also ``python benchmarks/pingpong.py sleep SECONDS``: a plain Python
loop sleeping to the same deadlines, no ROS, for the machine's own wake-up
floor.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time

import numpy as np

from flexjoint_ros.runtime.floor import lateness_report, sleep_floor

TS = 1e-3


def _lateness_report(late: list[float]) -> dict[str, float | int]:
    return lateness_report(late, TS)


def sleep_loop(seconds: float) -> None:
    print(json.dumps(sleep_floor(seconds, TS)))


def _echo_node(rclpy, on_reply=lambda: None):
    """The echo end: each JointState on pp_out answered by a Float64 of its first position on pp_back."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexjoint_ros.nodes.topics import CONTROL_QOS, control_publisher

    node = rclpy.create_node("pingpong_echo")
    pub = control_publisher(node, Float64, "pp_back")

    def reply(m: JointState) -> None:
        on_reply()
        pub.publish(Float64(data=m.position[0]))

    node.create_subscription(JointState, "pp_out", reply, CONTROL_QOS)
    return node


def echo(kind: str) -> None:
    import rclpy

    from flexjoint_ros.nodes.entry import make_executor, spin_loop

    rclpy.init()
    n = [0]
    cpu0: list[float] = []

    def counted() -> None:
        if not cpu0:
            cpu0.append(time.process_time())
        n[0] += 1

    node = _echo_node(rclpy, counted)
    ex = make_executor(kind)
    ex.add_node(node)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with contextlib.suppress(KeyboardInterrupt):
        spin_loop(ex, node, stop)
    cpu = time.process_time() - cpu0[0] if cpu0 else 0.0
    print(json.dumps({"replies": n[0], "cpu_us_per_cycle": 1e6 * cpu / max(n[0], 1)}), flush=True)
    rclpy.try_shutdown()


def ping(kind: str, duration: float, *, composed: bool = False) -> None:
    """Composed: the echo's node in this process, on the same executor; its CPU is in the figure."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexjoint_ros.nodes.entry import make_executor
    from flexjoint_ros.nodes.topics import CONTROL_QOS, control_publisher

    rclpy.init()
    node = rclpy.create_node("pingpong_ping")
    peer = _echo_node(rclpy) if composed else None
    pub = control_publisher(node, JointState, "pp_out")
    sent: dict[float, float] = {}
    rtt: list[float] = []
    node.create_subscription(
        Float64, "pp_back", lambda m: rtt.append(time.monotonic() - sent.pop(m.data, np.nan)), CONTROL_QOS
    )
    ex = make_executor(kind)
    ex.add_node(node)
    if peer is not None:
        ex.add_node(peer)
    while node.count_subscribers("pp_out") == 0 or node.count_publishers("pp_back") == 0:
        ex.spin_once(timeout_sec=0.05)
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    msg = JointState()
    msg.name = ["servo", "arm"]
    late: list[float] = []
    k = 0
    n = int(duration / TS)
    cpu0 = time.process_time()
    t0 = time.monotonic()
    while k < n:
        now = time.monotonic()
        deadline = t0 + k * TS
        if now >= deadline:
            late.append(now - deadline)
            k += 1
            msg.position = [float(k), 0.0]
            sent[float(k)] = now
            pub.publish(msg)
        else:
            ex.spin_once(timeout_sec=deadline - now)
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    cpu = time.process_time() - cpu0
    r = np.array([x for x in rtt if np.isfinite(x)])
    print(
        json.dumps(
            {
                "sent": k,
                "replies": int(r.size),
                "rtt_p50_s": float(np.percentile(r, 50)),
                "rtt_p99_s": float(np.percentile(r, 99)),
                "cpu_us_per_cycle": 1e6 * cpu / k,
                **_lateness_report(late),
            }
        )
    )
    rclpy.try_shutdown()


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "sleep":
        sleep_loop(float(sys.argv[2]))
    elif what == "echo":
        echo(sys.argv[2])
    else:
        ping(sys.argv[2], float(sys.argv[3]), composed=what == "pair")
