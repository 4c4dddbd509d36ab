"""What the three nodes share: parameters from the specs, QoS, the entry point."""

from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from std_msgs.msg import Empty, Float64MultiArray, MultiArrayDimension

from flexjoint_ros.errors import ConfigError, FlexjointError, ParameterError
from flexjoint_ros.parameters import EXECUTORS, ParamSpec, load_params_file

__all__ = [
    "CONTROL_QOS",
    "EXECUTORS",
    "BatchedRows",
    "ParameterBinding",
    "SingleSource",
    "control_publisher",
    "control_qos",
    "cpu_usage",
    "final_log",
    "latched_trigger",
    "make_executor",
    "run_node",
    "set_realtime",
    "spin_loop",
    "to_bag_qos",
]


def cpu_usage(start: tuple[float, float] | None) -> dict[str, float | None]:
    """CPU seconds of this process since ``start`` = (process_time, monotonic), and the wall time."""
    if start is None:
        return {"cpu_s": None, "wall_s": None}
    return {"cpu_s": time.process_time() - start[0], "wall_s": time.monotonic() - start[1]}


def final_log(node: Node, text: str) -> None:
    """Log at shutdown: to the console only once the context is gone (no rosout)."""
    if node.context.ok():
        node.get_logger().info(text)
    else:
        print(f"[INFO] [{node.get_name()}]: {text}", file=sys.stderr, flush=True)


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


def _descriptor(spec: ParamSpec, lo_hi: tuple[float, float] | None, constraint: str = "") -> ParameterDescriptor:
    desc = ParameterDescriptor(
        name=spec.name, description=spec.description, read_only=spec.read_only, additional_constraints=constraint
    )
    if lo_hi is not None and spec.type_name == "double":
        desc.floating_point_range = [FloatingPointRange(from_value=lo_hi[0], to_value=lo_hi[1], step=0.0)]
    elif lo_hi is not None and spec.type_name == "integer":
        desc.integer_range = [IntegerRange(from_value=int(lo_hi[0]), to_value=int(lo_hi[1]), step=1)]
    return desc


class ParameterBinding:
    """Declares a node's parameters from its specs and keeps a validated config.

    ``config_cls.from_params`` is the one validator: it checks the start-up
    values (``ConfigError`` naming the parameter), and every later set in the
    on-set callback (refused with its reason). Accepted values are applied in
    the post-set callback through ``on_change(old, new)``. ``describe(config)``
    gives ranges and constraints that depend on read-only values (k and tau
    on the rate): they replace the specs' own in the descriptors, so that
    rclpy enforces them and ``ros2 param describe`` shows them. After
    :meth:`fix_sim_time`, ``use_sim_time`` is refused with its reason.
    """

    def __init__(
        self,
        node: Node,
        specs: tuple[ParamSpec, ...],
        config_cls: Any,
        *,
        describe: Callable[[Any], dict[str, tuple[tuple[float, float], str]]] | None = None,
    ) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.config_cls = config_cls
        self.on_change: Callable[[Any, Any], None] | None = None
        self._sim_time_fixed = False
        # rclpy keeps undeclared overrides only here; the params file itself is
        # checked by name before rclpy starts (run_node), this catches `-p`.
        overrides = getattr(node, "_parameter_overrides", {})
        unknown = sorted(
            n for n in overrides if n not in self.specs and n != "use_sim_time" and not n.startswith("qos_overrides.")
        )
        if unknown:
            msg = f"{node.get_name()}: unknown parameter(s) {unknown}; known: {sorted(self.specs)}"
            raise ConfigError(msg)
        # The package's own validator first, so that a bad start-up value gets
        # the rule in the package's words rather than rclpy's range message.
        try:
            config_cls.from_params({n: p.value for n, p in overrides.items() if n in self.specs})
        except ParameterError as exc:
            raise ConfigError(f"{node.get_name()}: {exc}") from None
        for spec in specs:
            try:
                node.declare_parameter(spec.name, spec.default, _descriptor(spec, spec.range))
            except (InvalidParameterTypeException, ParameterException) as exc:
                msg = f"{node.get_name()}: parameter {spec.name}: {exc}"
                raise ConfigError(msg) from None
        try:
            self.config = config_cls.from_params(self.values())
        except ParameterError as exc:
            raise ConfigError(f"{node.get_name()}: {exc}") from None
        for name, (lo_hi, constraint) in (describe(self.config) if describe else {}).items():
            desc = _descriptor(self.specs[name], lo_hi, constraint)
            desc.type = node.get_parameter(name).type_.value  # set_descriptor, unlike declare, wants it given
            node.set_descriptor(name, desc)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def fix_sim_time(self) -> None:
        """From now on refuse use_sim_time: flipping it would stop the loop's clock."""
        self._sim_time_fixed = True

    def values(self, changed: list[Parameter] | None = None) -> dict[str, Any]:
        vals = {n: self.node.get_parameter(n).value for n in self.specs}
        for p in changed or []:
            if p.name in self.specs:
                vals[p.name] = p.value
        return vals

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        if self._sim_time_fixed and any(p.name == "use_sim_time" for p in params):
            return SetParametersResult(
                successful=False,
                reason="use_sim_time is fixed at start (lockstep sets it); restart the node to change it",
            )
        if not any(p.name in self.specs for p in params):
            return SetParametersResult(successful=True)
        try:
            for p in params:
                if p.name in self.specs:
                    self.specs[p.name].check_type(p.value)
            self.config_cls.from_params(self.values(params))
        except FlexjointError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        if not any(p.name in self.specs for p in params):
            return
        old, self.config = self.config, self.config_cls.from_params(self.values())
        changes = ", ".join(f"{p.name}={p.value!r}" for p in params if p.name in self.specs)
        self.node.get_logger().info(f"parameters set: {changes}")
        if self.on_change is not None:
            self.on_change(old, self.config)


def params_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` arguments after ``--ros-args``."""
    out, ros = [], False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            ros = True
        elif a == "--" and ros:
            ros = False
        elif ros and a == "--params-file" and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


def make_executor(kind: str, context: Any = None) -> Any:
    """rclpy's EventsExecutor (a third of the CPU per message here) or SingleThreadedExecutor.

    Only ``spin_once`` is used on either: in this rclpy (7.1.6) the
    EventsExecutor's ``spin()`` busy-waits and does not return at shutdown.
    """
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        # Its constructor calls faulthandler.enable() on sys.stderr, which has no
        # file descriptor under a test runner's capture: give it the real one.
        stderr, sys.stderr = sys.stderr, sys.__stderr__
        try:
            return EventsExecutor(context=context)
        finally:
            sys.stderr = stderr
    return SingleThreadedExecutor(context=context)


def spin_loop(executor: Any, node: Node, stop: threading.Event, *, idle_s: float = 0.1) -> None:
    """Spin until shutdown or ``stop``; between events call the node's ``poll()``.

    A node with ``poll_timeout()`` (seconds until its next deadline) and
    ``poll()`` runs its own schedule here, instead of on rclpy timers: the
    plant's sample deadlines and the controller's supervision.
    """
    timeout_of = getattr(node, "poll_timeout", None)
    poll = getattr(node, "poll", None)
    ctx = node.context
    while ctx.ok() and not stop.is_set() and not getattr(node, "stop_requested", False):
        timeout = idle_s if timeout_of is None else min(idle_s, timeout_of())
        if timeout > 0.0:
            executor.spin_once(timeout_sec=timeout)
        if poll is not None:
            poll()


def _drain(executor: Any, node: Node, *, quiet_s: float = 0.5, limit_s: float = 60.0) -> None:
    """Spin until no callback has run for ``quiet_s`` (at most ``limit_s``)."""
    deadline = time.monotonic() + limit_s
    last = time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last < quiet_s:
        before = getattr(node, "activity", 0)
        executor.spin_once(timeout_sec=0.05)
        if getattr(node, "activity", 0) != before:
            last = time.monotonic()


def set_realtime(node: Node, priority: int) -> None:
    """SCHED_FIFO at ``priority`` for the loop thread (0: leave the scheduler alone).

    As ros2_control's controller_manager does: one warning where the process
    may not (no CAP_SYS_NICE, no rtprio limit), and the loop goes on.
    """
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        node.get_logger().warn(
            f"could not set SCHED_FIFO priority {priority} ({exc}); running at normal priority "
            "(grant CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf)"
        )
    else:
        node.get_logger().info(f"loop thread at SCHED_FIFO priority {priority}")


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *, drain: bool = False) -> int:
    """The entry point of each node (ros2/examples talker.py, Jazzy).

    A configuration error is printed as one line naming the file or parameter
    and the rule, and the process exits 2 without a traceback. SIGINT and
    SIGTERM end the loop, then the node closes (``close()``) while ROS is still
    up; with ``drain`` (the recorder) it first takes what its subscriptions
    have queued, until nothing has come for 0.5 s.
    """
    node = None
    rc = 0
    argv = sys.argv if args is None else args
    stop = threading.Event()
    try:
        for path in params_files(argv):
            load_params_file(path)  # a clear message before rclpy's own parser
        # SIGINT and SIGTERM end the loop, not ROS: the node then closes with its
        # context alive, so its last batched rows still go out and are acknowledged.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        node = factory()
        # Everything built so far lives for the whole run: keep it out of the
        # garbage collector's way, so that a full collection cannot stall a
        # 1 kHz loop for tens of milliseconds.
        gc.collect()
        gc.freeze()
        faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints every thread's stack
        executor = make_executor(getattr(node, "executor_kind", "events"))
        executor.add_node(node)
        spin_loop(executor, node, stop)
        if drain:
            _drain(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError as exc:
        # rclpy's RCLError (a RuntimeError): a signal can shut the context down
        # while a callback publishes; that is the shutdown we asked for.
        if rclpy.ok():
            raise
        print(f"[INFO] shut down during a callback ({exc})", file=sys.stderr, flush=True)
    except FlexjointError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        rc = 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                rc = close() or rc
        _teardown(node, rc)
    return rc


def _teardown(node: Node | None, rc: int, *, limit_s: float = 5.0) -> None:
    """Destroy the node and shut ROS down, but never hang the process on it.

    Rarely, rclpy's teardown blocks inside the DDS layer after a run with many
    service calls; everything of ours is closed by then, so the process exits.
    """

    def work() -> None:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()

    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(limit_s)
    if t.is_alive():
        print(f"[WARN] ROS teardown did not finish within {limit_s:g} s; exiting", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(rc)
