"""Which pytest-xdist worker this process is, and how many bands of ROS domains there are for the
workers (conftest.py, rosutil.py). Imports nothing of ROS: conftest.py reads it before rclpy."""

from __future__ import annotations

import os

#: bands of ROS domains, one per worker: ``pytest -n 4`` at most (dev.py caps ``-n auto`` at four)
BANDS = 4
#: this process's pytest-xdist worker (``gw0``, ``gw1``, ...); 0 outside xdist
WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
