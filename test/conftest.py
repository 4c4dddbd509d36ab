"""Shared test set-up: a ROS domain of the suite's own, discovery on this host only."""

from __future__ import annotations

import os
import subprocess

import pytest

# Before rclpy is imported anywhere: keep the tests' DDS traffic on this host
# and away from other runs (each ROS test also uses a domain id of its own).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs to fill; skips with the reason where this process may not mount one."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {res.stderr.strip() or res.returncode}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
