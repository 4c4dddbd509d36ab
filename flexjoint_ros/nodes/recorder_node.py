"""``recorder``: the run's topics into a rosbag2 bag with MCAP storage, stamped on receipt: raw, but
a batch of rows (controller/internals, plant/state) one JointState per row, for plotting tools. Reliable
where every publisher offers reliable, best effort otherwise. SIGINT and SIGTERM close the bag; after
SIGKILL or a full disk the closed chunks remain and ``flexjoint recover`` rebuilds it.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from flexjoint_ros.errors import BagError, ConfigError, MessageError
from flexjoint_ros.io.bag import BagWriter
from flexjoint_ros.nodes import binding, entry, topics
from flexjoint_ros.nodes.diagnostics import DiagnosticsPublisher
from flexjoint_ros.parameters import RECORDER_PARAMS, RecorderConfig
from flexjoint_ros.runtime.status import recorder_status

DEPTH = 10_000  # a deep queue rides out a slow disk write without dropping


class RecorderNode(Node):
    NAME = "recorder"

    def __init__(self, **kwargs) -> None:
        # No parameter services: the recorder takes its parameters at start only,
        # and six fewer services make each spin of its executor cheaper.
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(self.NAME, **kwargs)
        self.binding = binding.ParameterBinding(self, RECORDER_PARAMS, RecorderConfig)
        cfg: RecorderConfig = self.binding.config
        out = cfg.output or datetime.now().strftime("flexjoint_%Y%m%d_%H%M%S")
        self._wanted = topics.resolve_names(self, cfg.topics)  # before the bag: a bad name leaves no file
        self._optional = set(topics.resolve_names(self, cfg.optional_topics))
        try:
            self.bag = BagWriter(
                out, chunk_size=cfg.chunk_size, compression=cfg.compression, flush_period=cfg.flush_period
            ).open()
        except BagError as exc:
            raise ConfigError(f"recorder: {exc}") from None
        self.path, self.received = Path(out), dict[str, int]()
        self._subs: dict[str, Subscription | None] = {}
        self._types: dict[str, str] = {}
        self.activity = 0  # messages taken: the drain at shutdown watches it
        sim = self.get_parameter("use_sim_time").value  # fixed: no parameter services. The system clock
        self._now = (lambda: self.get_clock().now().nanoseconds) if sim else time.time_ns  # without Clock.now()
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) at the first message
        self.failed, self._warn = "", entry.Throttle(self, 5.0)  # why recording stopped; what it could not record
        self.stop_requested, self._up = False, time.monotonic()  # read by the spin loop; the start
        self.diag, self._last = DiagnosticsPublisher(self), dict[str, object]()  # the last status sent
        self.create_timer(0.2, self._discover)
        self.create_timer(1.0, self._send_status)
        # A quiet topic still reaches the disk: close the open chunk once it is old.
        self.create_timer(cfg.flush_period, functools.partial(self._guard, self.bag.flush))
        self._discover()
        self.get_logger().info(f"recording {len(self._wanted)} topics to {self.path}")

    def _discover(self) -> None:
        types = dict(self.get_topic_names_and_types())
        for topic in self._wanted:
            if topic in self._subs:
                continue
            infos = self.get_publishers_info_by_topic(topic) if topic in types else []
            if infos:
                reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
                self._subscribe(topic, types[topic][0], reliable=reliable)
        if self._matched() != self._last.get("matched_publishers"):  # at once: a run waits for it to start
            self._send_status()

    def _matched(self) -> dict[str, int]:
        return {t: s.get_publisher_count() for t, s in self._subs.items() if s is not None}

    def _send_status(self) -> None:
        self._last = self.status()
        self.diag.publish(*recorder_status(self._last), self._last)

    def _subscribe(self, topic: str, msgtype: str, *, reliable: bool) -> None:
        r = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH, reliability=r)  # volatile
        cls = topics.message_class(msgtype)
        if isinstance(cls, str):
            self.get_logger().warn(f"not recording {topic}: {cls}")
            self._subs[topic] = None
            return
        self._types[topic] = msgtype
        self.received[topic] = 0
        self._subs[topic] = self.create_subscription(
            cls, topic, functools.partial(self._on_message, topic), qos, raw=True
        )
        self.get_logger().info(f"recording {topic} [{msgtype}] ({'reliable' if reliable else 'best effort'})")

    def _on_message(self, topic: str, data: bytes) -> None:
        now = self._now()
        if self._cpu0 is None:
            self._cpu0 = (time.process_time(), time.monotonic())
        if not self.bag.has_topic(topic):  # with the first message: the offered QoS is in the graph now
            offered = [topics.to_bag_qos(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)]
            try:
                self.bag.add_topic(topic, self._types[topic], offered_qos=offered, first=data)
            except BagError as exc:
                self._warn.warn(f"not recording {topic}: {exc}")
                return
        if self.failed:
            return  # the disk said no: what is on it is kept, nothing more is taken
        self.received[topic] += 1
        self.activity += 1
        self._guard(self.bag.write, topic, now, data)

    def _guard(self, write: Callable[..., None], *args: object) -> None:
        """A write that fails (a full disk) is said in one line; the node then stops and exits 3."""
        try:
            write(*args)
        except MessageError as exc:  # one unreadable batch of rows: the others are still written
            self._warn.warn(f"not recorded on {args[0]}: {exc}")
        except BagError as exc:
            if not self.failed:
                self.failed = str(exc)
                self.get_logger().error(f"recording stopped: {exc}")
                self.stop_requested = True

    def status(self) -> dict[str, object]:
        absent = [t for t in self._wanted if t not in self._subs]
        waiting = [t for t in absent if t in self._optional]  # an optional topic is not a warning
        bag = {"bag": str(self.path), "received": dict(self.received), "written": dict(self.bag.counts)}
        graph = {"missing_topics": [t for t in absent if t not in waiting], "waiting_for_optional": waiting}
        end = {"failed": self.failed or None, "up_s": time.monotonic() - self._up}
        return {**bag, **graph, "matched_publishers": self._matched(), **entry.cpu_usage(self._cpu0), **end}

    def close(self) -> int:
        if not self.failed:
            self._guard(self.bag.close)
        what = "bag incomplete, kept for flexjoint recover" if self.failed else "bag closed"
        entry.final_log(self, "recorder stopped: " + json.dumps({**self.status(), "bag_state": what}))
        return 3 if self.failed else 0


def main(args: list[str] | None = None) -> int:
    return entry.run_node(RecorderNode, args, drain=True)


if __name__ == "__main__":
    raise SystemExit(main())
