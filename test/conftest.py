"""Shared test set-up: a ROS domain of the suite's own, discovery on this host only."""

from __future__ import annotations

import os

# Before rclpy is imported anywhere: keep the tests' DDS traffic on this host
# and away from other runs (each ROS test also uses a domain id of its own).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
