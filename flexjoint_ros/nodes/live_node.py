"""``live``: the running loop served to Foxglove (WebSocket, ``foxglove-sdk``), downsampled.

Subscribes the batched ``controller/internals`` and ``plant/state`` while a client
watches them (best effort: a slow view never holds a reliable writer back) and
``/diagnostics``; streams
rows at ``rate_hz`` and every status (``io/live.py``), on ``host:port``
(127.0.0.1:8765 by default). A process of its own, never the loop's: what it
costs is its own core time. Nothing is decoded for a channel nobody watches.

    ros2 run flexjoint_ros live            # then Foxglove: Open connection, ws://127.0.0.1:8765
"""

from __future__ import annotations

import functools
import json
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray

from flexjoint_ros.errors import MessageError
from flexjoint_ros.io.cdr import decode_rows
from flexjoint_ros.io.diagnostics import status_values
from flexjoint_ros.io.live import Downsampler, JointStateJson, LiveServer, diagnostics_json
from flexjoint_ros.nodes import binding, entry
from flexjoint_ros.nodes.diagnostics import TOPIC as DIAGNOSTICS
from flexjoint_ros.nodes.diagnostics import DiagnosticsPublisher
from flexjoint_ros.parameters import LIVE_PARAMS, LiveConfig
from flexjoint_ros.runtime.status import live_status

#: the loop's batched topics (relative: in the node's namespace) and the channel each feeds
ROWS = {"controller/internals": "/controller/internals", "plant/state": "/plant/state"}


class LiveNode(Node):
    NAME = "live"

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("start_parameter_services", False)  # its parameters are read at start only
        super().__init__(self.NAME, **kwargs)
        cfg: LiveConfig = binding.ParameterBinding(self, LIVE_PARAMS, LiveConfig).config
        self.server = LiveServer(host=cfg.host, port=cfg.port, backlog=cfg.backlog)
        self.sent: dict[str, int] = {}
        self._cpu0 = (time.process_time(), time.monotonic())
        self._samplers = {channel: Downsampler(1.0 / cfg.rate_hz) for channel in ROWS.values()}
        self._encoders: dict[tuple[str, str], JointStateJson] = {}
        self._subs: dict[str, Subscription] = {}  # the 1 kHz topics: subscribed only while a client watches
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 50)
        self.create_timer(0.2, self._watch)
        self.diag = DiagnosticsPublisher(self)
        self.create_timer(0.5, self._send_status)
        self._send_status()
        self.get_logger().info(f"live view: {self.server.url} (Foxglove: Open connection, Foxglove WebSocket)")

    def _watch(self) -> None:
        """Subscribe a batched topic while a client watches its channel, and only then: with
        nobody watching, the view takes nothing of the loop (measured: 1.8 % of a core less)."""
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic, channel in ROWS.items():
            wanted, sub = self.server.wants(channel), self._subs.get(channel)
            if wanted and sub is None:
                on_rows = functools.partial(self._on_rows, channel)
                self._subs[channel] = self.create_subscription(Float64MultiArray, topic, on_rows, qos, raw=True)
            elif not wanted and sub is not None:
                self.destroy_subscription(self._subs.pop(channel))

    def _on_rows(self, channel: str, data: bytes) -> None:
        if not self.server.wants(channel):
            return  # the client left since: nothing decoded
        try:
            labels, rows = decode_rows(data)
        except MessageError as exc:
            self.get_logger().warn(f"not streamed on {channel}: {exc}", throttle_duration_sec=5.0)
            return
        enc = self._encoders.get((channel, labels))
        if enc is None:
            enc = self._encoders[(channel, labels)] = JointStateJson(labels.split(",")[1:])
        for row in self._samplers[channel].take(rows).tolist():
            stamp_ns = round(row[0] * 1e9)
            self._log(channel, enc.encode(stamp_ns, row[1:]), stamp_ns)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Every node's status, its own too, and the controller's gains: built only when watched."""
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.server.wants("/live/gains"):
            for status in msg.status:
                if status.name.rsplit("/", 1)[-1] == "controller":
                    v = status_values(status)
                    if "k" in v and "tau" in v:
                        gains = {"k": float(v["k"]), "tau": float(v["tau"]), "law": str(v.get("law", ""))}
                        self._log("/live/gains", gains, stamp_ns)
        if self.server.wants("/diagnostics"):
            self._log("/diagnostics", diagnostics_json(msg), stamp_ns)

    def _log(self, channel: str, message: dict | str, stamp_ns: int) -> None:
        self.server.log(channel, message, stamp_ns)
        self.sent[channel] = self.sent.get(channel, 0) + 1

    def status(self) -> dict[str, object]:
        return {
            "url": self.server.url,
            "port": self.server.port,
            "clients": self.server.clients,
            "subscriptions": self.server.subscriptions,
            "sent": dict(self.sent),
            **entry.cpu_usage(self._cpu0),
        }

    def _send_status(self) -> None:
        d = self.status()
        self.diag.publish(*live_status(d), d)

    def close(self) -> int:
        entry.final_log(self, "live stopped: " + json.dumps(self.status()))
        self.server.close()
        return 0


def main(args: list[str] | None = None) -> int:
    return entry.run_node(LiveNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
