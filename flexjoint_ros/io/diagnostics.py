"""The key-values of a ``diagnostic_msgs/DiagnosticStatus``: counters in, counters out.

Strings go as they are, anything else as JSON, so that :func:`decode_values`
gives back what :func:`encode_values` took. Works on rclpy's messages and on
rosbags' (a bag's ``/diagnostics``) alike: both have ``key`` and ``value``.
Nothing here imports ROS.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["LEVELS", "decode_values", "encode_values", "level_name", "status_values"]

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def level_name(level: int | bytes) -> str:
    """``OK``/``WARN``/``ERROR``/``STALE`` for a level as rclpy (bytes) or rosbags (int) gives it."""
    value = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
    return LEVELS.get(value, str(value))


def encode_values(values: Mapping[str, object]) -> list[tuple[str, str]]:
    return [(k, v if isinstance(v, str) else json.dumps(v)) for k, v in values.items()]


def decode_values(pairs: Iterable[tuple[str, str]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, text in pairs:
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text  # a string value
    return out


def status_values(status: Any) -> dict[str, Any]:
    """The decoded key-values of one DiagnosticStatus message."""
    return decode_values((kv.key, kv.value) for kv in status.values)
