"""Shared test set-up: a ROS domain of the suite's own, discovery on this host only."""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
import tempfile
from pathlib import Path

import pytest
from workers import BANDS, WORKER

# Before rclpy is imported anywhere: keep the tests' DDS traffic on this host
# and away from other runs. The commands a test starts take this process's
# domain (100-139, one band of ten per pytest-xdist worker); each in-process
# ROS test takes one of its own below 100 (rosutil.next_domain_id).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + 10 * WORKER + os.getpid() % 10))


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


# --------------------------------------------------------------------------- the machine, shared fairly
#
# Under pytest-xdist the workers share the machine's cores. A test marked ``wallclock`` asserts what a
# free-running loop does against the wall clock (tracking, a detection within 50 ms, a count in a
# second), which another worker's load would change: it runs with the machine to itself. Every other
# test holds the machine shared. A turnstile lock in front keeps a waiting wallclock test from being
# starved by the other workers' next tests (each takes and drops it before its shared hold).

_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")


@contextlib.contextmanager
def _machine(exclusive: bool):
    if _RUN is None:  # one process: nothing to share
        yield
        return
    base = Path(tempfile.gettempdir()) / f"flexjoint-tests-{_RUN}"
    with open(f"{base}.turnstile", "a") as gate, open(f"{base}.machine", "a") as machine:
        fcntl.flock(gate, fcntl.LOCK_EX)
        if exclusive:
            fcntl.flock(machine, fcntl.LOCK_EX)
            fcntl.flock(gate, fcntl.LOCK_UN)
        else:
            fcntl.flock(gate, fcntl.LOCK_UN)  # let the next one through, then share
            fcntl.flock(machine, fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(machine, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    with _machine(item.get_closest_marker("wallclock") is not None):
        yield


def pytest_configure(config):
    workers = getattr(config.option, "numprocesses", None)
    maxp = getattr(config.option, "maxprocesses", None)
    if isinstance(workers, int) and min(workers, maxp or workers) > BANDS:
        msg = f"-n {workers}: the ROS tests have domain bands for {BANDS} xdist workers; "
        msg += f"use -n {BANDS} or --maxprocesses {BANDS}"
        raise pytest.UsageError(msg)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist: the long tests first (``slow``, then ``ros``), the quick ones after, so that
    the workers finish together instead of one running a long test while the other idles. Alone, the
    order is the files' own."""
    if _RUN is None and not config.getoption("numprocesses", default=None):
        return

    def rank(item) -> int:
        return 0 if item.get_closest_marker("slow") else 1 if item.get_closest_marker("ros") else 2

    items.sort(key=rank)  # stable: within a rank, the files' order
