"""Helpers for in-process ROS tests: a private context, its own domain, spin-until."""

from __future__ import annotations

import gc
import itertools
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from workers import BANDS, WORKER

from flexjoint_ros.nodes.entry import make_executor, poll_step

_ids = itertools.count()


def next_domain_id() -> int:
    """A domain id of this test's own, in 1-96: distinct per test, and per pytest process (a band of 24
    per pytest-xdist worker, apart from the commands' 100-139 of conftest.py)."""
    band = 96 // BANDS
    return 1 + band * WORKER + (os.getpid() * 7 + next(_ids)) % band


@contextmanager
def ros_context(
    args: list[str] | None = None, *, domain_id: int | None = None
) -> Iterator[tuple[Context, SingleThreadedExecutor]]:
    assert os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id() if domain_id is None else domain_id, args=args)
    # The nodes' own executor (nodes.entry.make_executor): a third of the CPU
    # per message, which three 1 kHz nodes in one test process need.
    ex = make_executor("events", ctx)
    # As the nodes' entry point does: a full collection over the whole test
    # session's heap would stall the in-process 1 kHz loop.
    gc.collect()
    gc.freeze()
    try:
        yield ctx, ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float) -> bool:
    """Spin until ``cond()`` holds or ``timeout`` seconds pass; return ``cond()``.

    Each turn is the nodes' own (``nodes.entry.poll_step``): between events, every
    node's ``poll()`` runs its deadlines (the plant's samples, the controller's
    supervision).
    """
    deadline = time.monotonic() + timeout
    nodes = list(ex.get_nodes())
    while not cond() and time.monotonic() < deadline:
        poll_step(ex, nodes, 0.01)
    return cond()


def statuses(msgs, name: str) -> list[tuple[str, str, dict]]:
    """(level, message, values) of each status named ``name`` in DiagnosticArray messages."""
    from flexjoint_ros.io.diagnostics import level_name, status_values

    return [(level_name(st.level), st.message, status_values(st)) for m in msgs for st in m.status if st.name == name]


# --------------------------------------------------------------------------- processes, from /proc


def cmdline(pid: int | str) -> bytes:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read()
    except OSError:
        return b""


def _stat_fields(pid: int | str) -> list[str]:
    """/proc/PID/stat after the command name: field 3 (state) is index 0."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()


def nice(pid: int) -> int:
    return int(_stat_fields(pid)[16])  # field 19: nice


def node_children(pid: int) -> list[int]:
    """This package's node processes whose parent is ``pid``."""
    kids = []
    for proc in os.listdir("/proc"):
        if not proc.isdigit():
            continue
        try:
            parent = int(_stat_fields(proc)[1])  # field 4: ppid
        except (OSError, ValueError, IndexError):
            continue
        if parent == pid and b"flexjoint_ros.nodes." in cmdline(proc):
            kids.append(int(proc))
    return kids
