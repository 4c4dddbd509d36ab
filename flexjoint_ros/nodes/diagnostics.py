"""``/diagnostics``: a node's status as ``diagnostic_msgs/DiagnosticArray``, the ROS convention.

What the status says is :mod:`flexjoint_ros.runtime.status`'s; this publishes it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from flexjoint_ros.io.cdr import encode_diagnostics
from flexjoint_ros.io.diagnostics import encode_values

__all__ = ["HARDWARE_ID", "TOPIC", "DiagnosticsPublisher"]

TOPIC = "/diagnostics"
HARDWARE_ID = "flexjoint_ros: simulated Quanser rotary flexible joint"


class DiagnosticsPublisher:
    """One status per call, named after the node (``plant``, ``controller``, ``recorder``), stamped
    by ``stamp`` (nanoseconds; default: the node's clock)."""

    def __init__(self, node: Node, stamp: Callable[[], int] | None = None) -> None:
        self.node = node
        self.stamp = stamp or (lambda: node.get_clock().now().nanoseconds)
        self.name = node.get_fully_qualified_name().lstrip("/")
        self.pub = node.create_publisher(DiagnosticArray, TOPIC, 10)

    def publish(self, level: int, message: str, values: Mapping[str, object]) -> None:
        stamp = self.stamp()
        # serialized here: rclpy's conversion of 40 KeyValues is a stall of the loop (io/cdr.py)
        self.pub.publish(encode_diagnostics(stamp, level, self.name, message, HARDWARE_ID, encode_values(values)))
