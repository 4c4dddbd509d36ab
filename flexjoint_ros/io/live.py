"""The running loop over the Foxglove WebSocket protocol (``foxglove-sdk``), downsampled.

Channels carry what the bag carries, under the same names and shapes, so one
Foxglove layout reads both: ``/controller/internals`` and ``/plant/state`` one
``sensor_msgs/msg/JointState``-shaped JSON message per kept row (``name`` the
columns, ``position`` the values), ``/diagnostics`` as
``diagnostic_msgs/msg/DiagnosticArray``; and ``/live/gains`` (k, tau, the law),
which a bag holds only as parameter events. Nothing is encoded for a channel no
client subscribes to; the SDK's server queues at most ``backlog`` messages per
client and drops the oldest, so a slow or vanished browser costs nothing here.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import foxglove
import numpy as np
from foxglove.websocket import ServerListener

from flexjoint_ros.errors import ConfigError

__all__ = [
    "DIAGNOSTICS_SCHEMA",
    "GAINS_SCHEMA",
    "JOINT_STATE_SCHEMA",
    "Downsampler",
    "JointStateJson",
    "LiveServer",
    "diagnostics_json",
]

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_HEADER = {"type": "object", "properties": {"stamp": _TIME, "frame_id": {"type": "string"}}}
_NUMBERS = {"type": "array", "items": {"type": "number"}}
JOINT_STATE_SCHEMA = {
    "title": "sensor_msgs/msg/JointState",
    "type": "object",
    "properties": {
        "header": _HEADER,
        "name": {"type": "array", "items": {"type": "string"}},
        "position": _NUMBERS,
        "velocity": _NUMBERS,
        "effort": _NUMBERS,
    },
}
DIAGNOSTICS_SCHEMA = {
    "title": "diagnostic_msgs/msg/DiagnosticArray",
    "type": "object",
    "properties": {
        "header": _HEADER,
        "status": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "level": {"type": "integer"},
                    "name": {"type": "string"},
                    "message": {"type": "string"},
                    "hardware_id": {"type": "string"},
                    "values": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
                        },
                    },
                },
            },
        },
    },
}
GAINS_SCHEMA = {
    "title": "flexjoint_ros/Gains",
    "type": "object",
    "properties": {
        "k": {"type": "number", "description": "1/s"},
        "tau": {"type": "number", "description": "s"},
        "law": {"type": "string"},
    },
}
SCHEMAS = {
    "/controller/internals": JOINT_STATE_SCHEMA,
    "/plant/state": JOINT_STATE_SCHEMA,
    "/diagnostics": DIAGNOSTICS_SCHEMA,
    "/live/gains": GAINS_SCHEMA,
}


class JointStateJson:
    """One row as the recorder writes it in the bag (io/cdr.RowsToJointStates), as JSON text of a
    ``sensor_msgs/msg/JointState`` (``name`` the columns, ``position`` the values), for one set
    of ``names``: the names encoded once, the numbers by json's C encoder (a tenth of the cost of
    ``json.dumps`` of the whole dict: 2 against 21 us)."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self._head = '{"header":{"stamp":{"sec":'
        self._tail = "," + json.dumps({"velocity": [], "effort": []})[1:]
        self._name = json.dumps(self.names)

    def encode(self, stamp_ns: int, values: Sequence[float]) -> str:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        numbers = json.dumps(list(values))
        return f'{self._head}{sec},"nsec":{nsec}}},"frame_id":""}},"name":{self._name},"position":{numbers}{self._tail}'


def diagnostics_json(msg: Any) -> dict[str, Any]:
    """A ``diagnostic_msgs/DiagnosticArray`` (rclpy's) as its JSON twin."""
    st = msg.header.stamp
    return {
        "header": {"stamp": {"sec": int(st.sec), "nsec": int(st.nanosec)}, "frame_id": msg.header.frame_id},
        "status": [
            {
                "level": s.level[0] if isinstance(s.level, bytes) else int(s.level),
                "name": s.name,
                "message": s.message,
                "hardware_id": s.hardware_id,
                "values": [{"key": kv.key, "value": kv.value} for kv in s.values],
            }
            for s in msg.status
        ],
    }


class Downsampler:
    """Keeps a row when at least ``period`` seconds of its own stamps have passed since the last kept."""

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self._next = -np.inf

    def take(self, rows: np.ndarray) -> np.ndarray:
        """The rows of ``rows`` (stamp in column 0, seconds) to stream, in order."""
        keep = []
        for i, t in enumerate(rows[:, 0].tolist()):
            # a row one period on is kept (1e-9: float stamps); so is one where time went
            # back (a restarted plant), from which it starts again
            if t >= self._next - 1e-9 or t < self._next - 2 * self.period:
                keep.append(i)
                self._next = t + self.period
        return rows[keep]


class _Watchers(ServerListener):
    """Who watches which channel (for the status), called on the SDK's threads; an
    unsubscribe also comes when a client disconnects."""

    def __init__(self, watchers: dict[str, set[int]], lock: threading.Lock) -> None:
        self.watchers, self.lock = watchers, lock

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.watchers.setdefault(channel.topic, set()).add(client.id)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.watchers.setdefault(channel.topic, set()).discard(client.id)


class LiveServer:
    """A Foxglove WebSocket server with the loop's channels; a context manager."""

    def __init__(self, *, host: str, port: int, backlog: int, name: str = "flexjoint_ros") -> None:
        self._lock = threading.Lock()
        self._watchers: dict[str, set[int]] = {topic: set() for topic in SCHEMAS}  # client ids per channel
        self.context = foxglove.Context()  # its own, not the SDK's global one
        self.channels = {
            topic: foxglove.Channel(topic, schema=schema, context=self.context) for topic, schema in SCHEMAS.items()
        }
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                message_backlog_size=backlog,  # per client; the oldest message goes when it is full
                server_listener=_Watchers(self._watchers, self._lock),
                context=self.context,
            )
        except Exception as exc:  # the SDK's own error types (an address in use, say)
            msg = f"live view: cannot serve on {host}:{port}: {exc}"
            raise ConfigError(msg) from None
        self.host = host

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def wants(self, topic: str) -> bool:
        """Whether a client is subscribed to ``topic`` (the SDK's own count): if not, build nothing."""
        return bool(self.channels[topic].has_sinks())

    @property
    def subscriptions(self) -> dict[str, int]:
        with self._lock:
            return {t: len(ids) for t, ids in self._watchers.items() if ids}

    @property
    def clients(self) -> int:
        with self._lock:
            return len(set().union(*self._watchers.values()))

    def log(self, topic: str, message: Mapping[str, Any] | str, log_time_ns: int) -> None:
        """A message (a dict, or its JSON text) on ``topic``, logged at ``log_time_ns``."""
        self.channels[topic].log(message if isinstance(message, str) else dict(message), log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
