"""What runs a node: the executor, the spin loop with its poll, SCHED_FIFO, CPU accounting, the entry point."""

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
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from flexjoint_ros.errors import FlexjointError
from flexjoint_ros.parameters import EXECUTORS, load_params_file

__all__ = ["EXECUTORS", "cpu_usage", "final_log", "make_executor", "poll_step", "run_node", "set_realtime", "spin_loop"]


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


def poll_step(executor: Any, nodes: Sequence[Any], idle_s: float = 0.1) -> None:
    """One turn of the loop: spin until the next event or the nearest deadline of
    ``nodes`` (their ``poll_timeout()``, at most ``idle_s``), then run each ``poll()``.

    A node with ``poll_timeout()`` (seconds until its next deadline) and ``poll()``
    runs its own schedule this way instead of on rclpy timers: the plant's sample
    deadlines and the controller's supervision.
    """
    timeout = min([idle_s, *(n.poll_timeout() for n in nodes if hasattr(n, "poll_timeout"))])
    if timeout > 0.0:
        executor.spin_once(timeout_sec=timeout)
    for n in nodes:
        if hasattr(n, "poll"):
            n.poll()


def spin_loop(executor: Any, node: Node, stop: threading.Event, *, idle_s: float = 0.1) -> None:
    """Run :func:`poll_step` until shutdown, ``stop`` or the node's ``stop_requested``."""
    ctx = node.context
    while ctx.ok() and not stop.is_set() and not getattr(node, "stop_requested", False):
        poll_step(executor, [node], idle_s)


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


def log_change(node: Node, on: bool, warning: str, back: str) -> None:
    """A condition that came (a warning) or went (info). Two call sites: rclpy refuses a
    change of severity at one."""
    if on:
        node.get_logger().warn(warning)
    else:
        node.get_logger().info(back)
