"""The loop's topics as the nodes make them: QoS, publishers, batched rows, one source, the start trigger."""

from __future__ import annotations

import importlib
import threading
from collections.abc import Sequence
from typing import Any

from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from std_msgs.msg import Empty, Float64MultiArray, MultiArrayDimension

from flexjoint_ros.errors import ConfigError

__all__ = [
    "CONTROL_QOS",
    "BatchedRows",
    "SingleSource",
    "control_publisher",
    "control_qos",
    "latched_trigger",
    "to_bag_qos",
]


#: Sensor, command and internals topics: reliable (lockstep needs every message,
#: and a reliable recorder can then record all), keep-last so that a slow
#: subscriber never blocks the loop.
CONTROL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def control_qos(reliability: str = "reliable") -> QoSProfile:
    """CONTROL_QOS, or its best-effort twin for a lossy network."""
    if reliability == "reliable":
        return CONTROL_QOS
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=CONTROL_QOS.depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def control_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile = CONTROL_QOS) -> Any:
    """A publisher on a 1 kHz topic, without rclpy's default event handlers.

    Every handler is a waitable that the executor adds to its wait set on every
    spin; the subscriber side still warns about incompatible QoS.
    """
    return node.create_publisher(
        msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(use_default_callbacks=False)
    )


class BatchedRows:
    """A Float64MultiArray topic carrying ``batch`` rows of ``labels`` per message.

    At 1 kHz, ten rows a message save a message send (and a subscriber a
    receive) per sample; the layout's first dimension gives the rows of each
    message, the second the column labels, so a reader reshapes it.
    """

    def __init__(self, node: Node, topic: str, row_label: str, labels: str, batch: int) -> None:
        self.pub = control_publisher(node, Float64MultiArray, topic)
        self.node, self.row_label, self.labels, self.batch = node, row_label, labels, batch
        self.width = len(labels.split(","))
        self._rows: list[float] = []

    def add(self, row: Sequence[float]) -> None:
        self._rows += row
        if len(self._rows) >= self.width * self.batch:
            self.flush()

    def flush(self, *, wait_s: float = 0.0) -> None:
        """Publish what is pending (a partial batch at the end of a run); with
        ``wait_s``, wait that long at most for every reliable reader to have it."""
        if wait_s > 0 and self.node.context.ok():
            self.flush()
            self.pub.wait_for_all_acked(Duration(seconds=wait_s))
            return
        if not self._rows or not self.node.context.ok():
            return
        n = len(self._rows) // self.width
        msg = Float64MultiArray(data=self._rows)
        msg.layout.dim = [
            MultiArrayDimension(label=self.row_label, size=n, stride=n * self.width),
            MultiArrayDimension(label=self.labels, size=self.width, stride=self.width),
        ]
        self._rows = []
        self.pub.publish(msg)


class SingleSource:
    """Watches that ``topic`` has one publisher, as an amplifier has one master.

    :meth:`check` (call it often; it looks at the graph every ``period_s``)
    returns True while more than one publisher is there and ``exclusive`` is
    set: the node then holds 0 V. It warns once at each change, naming the topic
    and the count.
    """

    def __init__(self, node: Node, topic: str, *, exclusive: bool, period_s: float = 0.1) -> None:
        self.node, self.topic, self.exclusive, self.period_s = node, topic, exclusive, period_s
        self.count = 0
        self._next = 0.0

    def check(self, now: float) -> bool:
        if now >= self._next:
            self._next = now + self.period_s
            n = self.node.count_publishers(self.topic)
            if n > 1 and self.count <= 1:
                hold = "; holding 0 V until one is left (exclusive_command)" if self.exclusive else ""
                self.node.get_logger().error(f"{n} publishers on {self.topic}: the loop has one source{hold}")
            elif n <= 1 < self.count:
                self.node.get_logger().info(f"one publisher on {self.topic} again")
            self.count = n
        return self.holding

    @property
    def holding(self) -> bool:
        """More than one publisher and ``exclusive``: the loop holds 0 V (as of the last look)."""
        return self.exclusive and self.count > 1


def latched_trigger(node: Node, topic: str) -> threading.Event:
    """An Event set by the first std_msgs/Empty on ``topic`` (reliable, transient local)."""
    event = threading.Event()
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(Empty, topic, lambda _msg: event.set(), qos)
    return event


def _qos_time(d) -> QosTime:
    ns = d.nanoseconds
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def to_bag_qos(p: QoSProfile) -> Qos:
    """An offered rclpy QoS profile as rosbags records it in metadata.yaml."""
    return Qos(
        history=QosHistory(int(p.history)),
        depth=p.depth,
        reliability=QosReliability(int(p.reliability)),
        durability=QosDurability(int(p.durability)),
        deadline=_qos_time(p.deadline),
        lifespan=_qos_time(p.lifespan),
        liveliness=QosLiveliness(int(p.liveliness)),
        liveliness_lease_duration=_qos_time(p.liveliness_lease_duration),
        avoid_ros_namespace_conventions=p.avoid_ros_namespace_conventions,
    )


def message_class(msgtype: str) -> type | str:
    """The message class of ``pkg/msg/Name``, or why it cannot be loaded."""
    try:
        pkg, kind, name = msgtype.split("/")
        cls: type = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError, ValueError) as exc:
        return f"cannot load {msgtype}: {exc}"
    return cls


def resolve_names(node: Node, names: list[str]) -> list[str]:
    """``names`` resolved in ``node``'s namespace; ConfigError names the first invalid one."""
    try:
        for t in names:
            validate_topic_name(t)
        return [node.resolve_topic_name(t) for t in names]
    except InvalidTopicNameException as exc:
        msg = f"{node.get_name()}: invalid topic in topics: {exc}"
        raise ConfigError(msg) from None
