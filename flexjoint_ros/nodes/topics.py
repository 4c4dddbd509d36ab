"""The loop's topics as the nodes make them: QoS, publishers, batched rows, one source, the start trigger."""

from __future__ import annotations

import importlib
import threading
import weakref
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from std_msgs.msg import Empty, Float64MultiArray

from flexjoint_ros.errors import ConfigError
from flexjoint_ros.io.cdr import encode_rows
from flexjoint_ros.io.diagnostics import status_values
from flexjoint_ros.parameters.files import join_name
from flexjoint_ros.runtime.senders import OWN_HOLD_S, OwnSenderWatch, SenderWatch, TagWatch

__all__ = [
    "CENSUS_DEPTH",
    "CONTROL_QOS",
    "MEASUREMENT_DEPTH",
    "NOT_OWN_SAID",
    "SENT",
    "BatchedRows",
    "OwnPublisher",
    "SingleSource",
    "control_publisher",
    "control_qos",
    "latched_trigger",
    "reader_nodes",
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


#: The controller's queue of joint_states. With one, as it was, each message of a second publisher
#: (a NaN, wrongly named or one-joint JointState at 1 kHz) took the place of one of the plant's
#: samples, which the controller then never saw: it caught up over half the samples, sent half the
#: commands, and the loop went 114-366 % past the set-point (benchmarks/bench_badmsgs.py). Ten hold
#: the plant's samples of a few late turns beside another's; after a stall they are at most ten
#: samples of history, which the runtime steps without a command (a backlog) or drops as stale.
#: A hundred deep, after each stall longer than measurement_timeout the controller took up to 100
#: stale samples, which a loop catching up over the ones the queue dropped had never had to take:
#: under a storm of parameter sets it accounted for fewer of the plant's samples than that test
#: allows. What this queue drops is counted by the census (CENSUS_DEPTH) instead.
MEASUREMENT_DEPTH = 10
#: The controller's census of joint_states: a second reader that only judges each message, so that
#: a bad one the short queue dropped while the controller was busy is still counted as rejected
#: (DDS reports no sample that a keep-last reader's queue drops; message info, which would show
#: the gaps in a publisher's sequence numbers, fails in EventsExecutor callbacks in rclpy 7.1.6).
#: At 1 kHz of the plant's and 1 kHz of another's, it holds half a second of stall.
CENSUS_DEPTH = 1000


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


def reader_nodes(node: Node, pub: Any) -> int:
    """How many nodes read ``pub``'s topic with every reader of theirs matched to it, at least.

    Nodes, not readers: the controller reads joint_states twice (its census, CENSUS_DEPTH). The
    graph lists a reader before discovery matches it to this writer, and matching says no names:
    each listed reader not yet matched is taken to be a different node's."""
    infos = node.get_subscriptions_info_by_topic(pub.topic_name)
    unmatched = max(0, len(infos) - pub.get_subscription_count())
    return max(0, len({(i.node_namespace, i.node_name) for i in infos}) - unmatched)


#: What :class:`SingleSource` logs after the topic's name for a message the loop's own sender did
#: not send: not among what its sender in this process sent, or answering none of the samples
#: (benchmarks/bench_senders.py counts the holds by it).
NOT_OWN_SAID = "that the loop's own sender did not send: a second sender"

#: What this process's own senders published and no subscriber here has taken yet (serialized),
#: by rclpy context, then by fully qualified topic (:class:`OwnPublisher`): the nodes of one
#: context are one composition, a test's its own. Longer than the topics' queues, so that nothing
#: still in flight falls off.
SENT: weakref.WeakKeyDictionary[Any, dict[str, deque[bytes]]] = weakref.WeakKeyDictionary()
SENT_KEPT = 4 * CONTROL_QOS.depth


class OwnPublisher:
    """A control publisher of serialized messages that keeps what it sends in :data:`SENT`, so that
    a subscriber composed in the same process (the plant, under its controller) tells another
    sender's messages from its own sender's at the first one, however slowly it sends
    (:class:`~flexjoint_ros.runtime.senders.OwnSenderWatch`). The message is kept before it goes
    out; the process's one executor thread takes it only after."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile = CONTROL_QOS) -> None:
        self.pub = control_publisher(node, msg_type, topic, qos)
        self._sent = SENT.setdefault(node.context, {}).setdefault(self.pub.topic_name, deque(maxlen=SENT_KEPT))

    def publish(self, data: bytes) -> None:
        self._sent.append(data)
        self.pub.publish(data)


class BatchedRows:
    """A Float64MultiArray topic carrying ``batch`` rows of ``labels`` per message.

    At 1 kHz, twenty rows a message (the default) save a message send (and a subscriber a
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
        rows, self._rows = self._rows, []
        self.pub.publish(encode_rows(rows, self.width, self.row_label, self.labels))  # serialized (io/cdr.py)


class SingleSource:
    """Watches that ``topic`` has one sender, as an amplifier has one master.

    Judged by what arrives (:class:`~flexjoint_ros.runtime.senders.SenderWatch`):
    :meth:`arrived` at each message returns True while two senders are sending
    and ``exclusive`` is set -- the node then holds 0 V. Where the topic's sender is composed
    in this process (:class:`OwnPublisher`), each message is also looked up among what it
    sent (:class:`~flexjoint_ros.runtime.senders.OwnSenderWatch`): one that is not there is
    another's. Commands (``answers``) are also looked up by the sample they answer, which a tagging
    controller in any process writes into them (:class:`~flexjoint_ros.runtime.senders.TagWatch`;
    :meth:`published` at each sample). A publisher that sends nothing, or a killed one the graph still lists, changes
    nothing; the graph's
    count is information (:meth:`publishers`). :meth:`check` between messages
    ends a hold once the second sender has gone quiet. It logs once at each
    change, naming the topic.
    """

    def __init__(self, node: Node, topic: str, sample_time: float, *, exclusive: bool, answers: bool = False) -> None:
        self.node, self.topic, self.exclusive = node, topic, exclusive
        self.watch = SenderWatch(sample_time, answers=answers)
        # A sender in this process (OwnPublisher): what arrives is looked for among what it sent.
        self.own = OwnSenderWatch(OWN_HOLD_S)
        self.tags = TagWatch(OWN_HOLD_S) if answers else None
        self.fqn, self._sent = node.resolve_topic_name(topic), SENT.setdefault(node.context, {})
        #: messages the own sender did not send, by either look-up (each counted once)
        self.foreign = 0

    def published(self, stamp_ns: int) -> None:
        """The sample stamped ``stamp_ns`` went out: a command may answer it."""
        if self.tags is not None:
            self.tags.published(stamp_ns)

    def arrived(
        self,
        now: float,
        stamp_ns: int | None = None,
        *,
        samples: int = 0,
        data: bytes | None = None,
        value: float | None = None,
    ) -> bool:
        """A message at ``now`` (its sample stamp; answers: the samples published so far; ``data``:
        the message, serialized, judged against an own sender's where this process has one;
        ``value``: a command, judged by the sample it answers)."""
        before = self.several
        self.watch.arrived(now, stamp_ns, samples=samples)
        foreign = False
        if data is not None and (sent := self._sent.get(self.fqn)) is not None:
            before_own = self.own.foreign
            self.own.arrived(now, data, sent)
            foreign = self.own.foreign != before_own
        if value is not None and self.tags is not None:
            foreign = self.tags.is_foreign(now, value) or foreign
        self.foreign += foreign
        if self.several != before:
            self._said()
        return self.holding

    def check(self, now: float, *, samples: int | None = None) -> bool:
        before = self.several
        self.watch.update(now, samples=samples)
        self.own.update(now)
        if self.tags is not None:
            self.tags.update(now)
        if self.several != before:
            self._said()
        return self.holding

    @property
    def several(self) -> bool:
        """Two senders, by any count."""
        return self.watch.several or self.own.several or (self.tags is not None and self.tags.several)

    @property
    def not_own(self) -> bool:
        """The hold is for messages the own sender did not send (either look-up)."""
        return self.own.several or (self.tags is not None and self.tags.several)

    def _said(self) -> None:
        if self.several:
            hold = "; holding 0 V until one is left (exclusive_command)" if self.exclusive else ""
            w = self.watch
            if self.not_own:
                what = f"a message on {self.topic} {NOT_OWN_SAID}"
            elif w.answers:  # one sender flooding the topic looks the same as two
                what = f"more commands than samples on {self.topic}: a second sender, or one flooding"
            else:
                what = f"two senders on {self.topic}: {w.odd} sample stamps out of sequence in {1e3 * w.window:.0f} ms"
            self.node.get_logger().error(what + hold)
        else:
            self.node.get_logger().info(f"one sender on {self.topic} again")

    def publishers(self) -> int:
        """Publishers of the topic in the DDS graph, the silent and the lately dead included: information."""
        return self.node.count_publishers(self.topic)

    def diagnostics(self, what: str) -> dict[str, object]:
        """``<what>_sources`` (senders), ``<what>_publishers`` (the graph's count), ``exclusive_hold``,
        and, where the topic's sender is in this process or the messages answer samples,
        ``<what>_not_own`` (the messages the own sender did not send), ``<what>_not_own_hold`` (the
        hold is for them) and, for answers, ``<what>_tagged`` (a tagging sender shows)."""
        d: dict[str, object] = {
            f"{what}_sources": self.senders,
            f"{what}_publishers": self.publishers(),
            "exclusive_hold": self.holding,
        }
        if self.fqn in self._sent or self.tags is not None:  # judged against its own sender too
            d |= {f"{what}_not_own": self.foreign, f"{what}_not_own_hold": self.not_own}
        if self.tags is not None:
            d[f"{what}_tagged"] = self.tags.tagged
        return d

    @property
    def senders(self) -> int:
        """2 while two are sending, else 1 (as of the last message or check)."""
        return 2 if self.several else 1

    @property
    def holding(self) -> bool:
        """Two senders and ``exclusive``: the loop holds 0 V."""
        return self.exclusive and self.several


def watch_plant_hold(node: Node, on_change: Callable[[bool], None], *, plant: str = "plant") -> None:
    """Call ``on_change(holding)`` when the plant of the node's namespace says on ``/diagnostics``
    that it holds 0 V against the commands, or no longer does (it says so at once)."""
    name = join_name(node.get_namespace(), plant).lstrip("/")
    held = [False]

    def on_status(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == name:
                holding = status_values(status).get("holding") is True
                if holding != held[0]:
                    held[0] = holding
                    on_change(holding)

    # No QoS event handlers (rclpy's defaults warn on incompatible QoS): with them, a SIGINT while
    # /diagnostics was busy now and then left the process waiting in an event's __exit__ at shutdown
    quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_status, 50, event_callbacks=quiet)


def latched_trigger(node: Node, topic: str, *, already: bool = False) -> threading.Event:
    """An Event set by the first std_msgs/Empty on ``topic`` (reliable, transient local), or ``already``."""
    event = threading.Event()
    if already:
        event.set()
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
