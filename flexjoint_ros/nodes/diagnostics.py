"""``/diagnostics``: a node's status as ``diagnostic_msgs/DiagnosticArray``, the ROS convention.

What the status says is :mod:`flexjoint_ros.runtime.status`'s; this publishes it.
"""

from __future__ import annotations

from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from flexjoint_ros.io.diagnostics import encode_values

__all__ = ["HARDWARE_ID", "TOPIC", "DiagnosticsPublisher"]

TOPIC = "/diagnostics"
HARDWARE_ID = "flexjoint_ros: simulated Quanser rotary flexible joint"


class DiagnosticsPublisher:
    """One status per call, named after the node (``plant``, ``controller``, ``recorder``)."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.name = node.get_fully_qualified_name().lstrip("/")
        self.pub = node.create_publisher(DiagnosticArray, TOPIC, 10)

    def publish(self, level: int, message: str, values: Mapping[str, object]) -> None:
        status = DiagnosticStatus(
            level=bytes([level]),
            name=self.name,
            message=message,
            hardware_id=HARDWARE_ID,
            values=[KeyValue(key=k, value=v) for k, v in encode_values(values)],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
