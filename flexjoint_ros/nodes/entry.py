"""What runs a node: the executor, the spin loop with its poll, SCHED_FIFO, CPU accounting, the entry point."""

from __future__ import annotations

import contextlib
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
from flexjoint_ros.parameters import EXECUTORS
from flexjoint_ros.parameters.files import check_ros_args

__all__ = [
    "EXECUTORS",
    "Edge",
    "LoopNode",
    "Throttle",
    "cpu_usage",
    "final_log",
    "make_executor",
    "poll_step",
    "run_node",
    "run_nodes",
    "set_realtime",
    "spin_loop",
]


class LoopNode(Node):
    """A node of the loop (the plant, the controller): ``closed`` once :func:`run_nodes` has closed
    it, and then its callbacks take no more work. A recorder composed with it spins on to take its
    last messages, and what was still queued for the loop must not step it on."""

    closed = False


def cpu_usage(start: tuple[float, float] | None) -> dict[str, float | int | None]:
    """CPU seconds of this process since ``start`` = (process_time, monotonic), the wall time, and the
    process id (composed nodes share one process: its CPU is counted once)."""
    if start is None:
        return {"cpu_s": None, "wall_s": None, "pid": os.getpid()}
    return {"cpu_s": time.process_time() - start[0], "wall_s": time.monotonic() - start[1], "pid": os.getpid()}


def final_log(node: Node, text: str) -> None:
    """Log at shutdown: to the console only once the context is gone (no rosout)."""
    if node.context.ok():
        node.get_logger().info(text)
    else:
        print(f"[INFO] [{node.get_name()}]: {text}", file=sys.stderr, flush=True)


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


#: Between their deadlines, the nodes' polls run at most this often (seconds). The turns of one
#: sample (a message to each of its readers) need the polls once, not after each turn: polling the
#: plant and the controller after every turn cost about a sixth of an unpaced sample
#: (benchmarks/bench_profile.py). What is due sooner says so in its ``poll_timeout()``.
POLL_PERIOD_S = 0.001


def poll_step(executor: Any, nodes: Sequence[Any], idle_s: float = 0.1, *, since: float | None = None) -> float:
    """One turn of the loop: spin until the next event or the nearest deadline of
    ``nodes`` (their ``poll_timeout()``, at most ``idle_s``), then run each ``poll()``.
    Returns when the polls last ran (``time.monotonic()``).

    A node with ``poll_timeout()`` (seconds until its next deadline) and ``poll()``
    runs its own schedule this way instead of on rclpy timers: the plant's sample
    deadlines and the controller's supervision. With ``since`` (when the polls last
    ran) a turn that an event ended before any deadline polls only once
    :data:`POLL_PERIOD_S` has passed since then. A node whose ``hold_until()``
    gives a wall time (``time.monotonic()``) has a sample that nothing can
    precede (paced lockstep: the loop waits for it): the turn sleeps to it and
    polls, because a plain sleep wakes within tens of microseconds and the executor's
    timed wait about a millisecond late, past Ts/2 (measured here: 0.99 ms for
    a 0.8 ms wait).
    """
    hold = [h for n in nodes if (h := getattr(n, "hold_until", _never)()) is not None]
    if hold:
        wait = min(hold) - time.monotonic()
        if 0.0 < wait < idle_s:
            time.sleep(wait)
    else:
        timeout = min([idle_s, *(n.poll_timeout() for n in nodes if hasattr(n, "poll_timeout"))])
        if timeout > 0.0:
            begun = time.monotonic()
            executor.spin_once(timeout_sec=timeout)
            now = time.monotonic()
            if since is not None and now - begun < timeout and now - since < POLL_PERIOD_S:
                return since  # an event, before any deadline and soon after the last polls
    for n in nodes:
        if hasattr(n, "poll"):
            n.poll()
    return time.monotonic()


def _never() -> None:
    return None


def spin_loop(executor: Any, nodes: Node | Sequence[Node], stop: threading.Event, *, idle_s: float = 0.1) -> None:
    """Run :func:`poll_step` until shutdown, ``stop`` or a node's ``stop_requested``, which are
    looked at when the polls run (at least every :data:`POLL_PERIOD_S` while events come)."""
    nodes = [nodes] if isinstance(nodes, Node) else list(nodes)
    ctx = nodes[0].context

    def running() -> bool:
        return ctx.ok() and not stop.is_set() and not any(getattr(n, "stop_requested", False) for n in nodes)

    if not running():
        return
    since: float | None = None
    while True:
        polled = poll_step(executor, nodes, idle_s, since=since)
        if polled != since and not running():
            return
        since = polled


#: The recorder's drain at shutdown: what its subscriptions had queued takes well under a second
#: (at most a keep-last queue of each topic); a publisher outside the run that goes on sending (a plant
#: restarted by hand on the run's domain) never lets it go quiet, and with a limit of 60 s it held a
#: run whose plant had died for 63 s.
DRAIN_LIMIT_S = 2.0


#: The recorder's quiet before it closes (seconds): alone, and composed with the loop.
DRAIN_QUIET_S, COMPOSED_QUIET_S = 0.5, 0.05


def _drain(executor: Any, node: Node, *, quiet_s: float = DRAIN_QUIET_S, limit_s: float = DRAIN_LIMIT_S) -> bool:
    """Spin until no callback has run for ``quiet_s``, at most ``limit_s``; False: cut at the limit."""
    deadline = time.monotonic() + limit_s
    last = time.monotonic()
    while time.monotonic() - last < quiet_s:
        if time.monotonic() >= deadline:
            return False
        before = getattr(node, "activity", 0)
        executor.spin_once(timeout_sec=0.05)
        if getattr(node, "activity", 0) != before:
            last = time.monotonic()
    return True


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
    """The entry point of each node (ros2/examples talker.py, Jazzy): :func:`run_nodes` with one."""
    return run_nodes([factory], args, drain=drain)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None, *, drain: bool = False) -> int:
    """Run the nodes made by ``factories`` in this process, on one executor (ROS 2 composition).

    A configuration error is printed as one line naming the file or parameter
    and the rule, and the process exits 2 without a traceback. SIGINT and
    SIGTERM end the loop, then each node closes (``close()``) while ROS is
    still up; with ``drain`` (the recorder) it first takes what its
    subscriptions have queued, until nothing has come for 0.5 s. Each factory
    has a ``NAME`` (the package's node it makes), for the check of the
    ``--ros-args`` before rclpy's own parser sees them.
    """
    nodes: list[Node] = []
    rc = 0
    executor: Any = None
    argv = sys.argv if args is None else args
    stop = threading.Event()
    initialised = False
    try:
        check_ros_args(argv, [getattr(f, "NAME") for f in factories])  # noqa: B009 (a class attribute)
        # SIGINT and SIGTERM end the loop, not ROS: the nodes then close with their
        # context alive, so their last batched rows still go out and are acknowledged.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        initialised = True
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        for factory in factories:
            nodes.append(factory())
        # Everything built so far lives for the whole run: keep it out of the
        # garbage collector's way, so that a full collection cannot stall a
        # 1 kHz loop for tens of milliseconds.
        gc.collect()
        gc.freeze()
        faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints every thread's stack
        executor = make_executor(getattr(nodes[0], "executor_kind", "events"))
        for node in nodes:
            executor.add_node(node)
        spin_loop(executor, nodes, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except FlexjointError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        rc = 2
    except RecursionError as exc:  # never "shut down": a fault, and not a clean exit
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        rc = 2
    except RuntimeError as exc:
        # rclpy's RCLError (a RuntimeError): a signal can shut the context down
        # while a callback publishes; that is the shutdown we asked for.
        if not initialised or rclpy.ok():
            raise
        print(f"[INFO] shut down during a callback ({exc})", file=sys.stderr, flush=True)
    finally:
        rc = _close(nodes, executor if drain and initialised else None, rc)
        _teardown(nodes, rc)
    return rc


def _close(nodes: Sequence[Node], executor: Any, rc: int) -> int:
    """Close every node, a recorder (a node with ``activity``) last: composed with the loop, it
    takes the loop's last batched rows (sent as the plant and the controller close) before its
    bag closes. With ``executor``, a recorder first takes what its subscriptions have queued."""
    recorders = [n for n in nodes if hasattr(n, "activity")]
    others = [n for n in nodes if n not in recorders]
    for node in others:
        if isinstance(node, LoopNode):
            node.closed = True
    for node in reversed(others):
        rc = _close_one(node, rc)
    # Composed with the loop, the recorder's last messages from it are queued already (delivered
    # within the process as they were published): a short quiet is enough. Alone, the loop's last
    # messages may still be on their way from the other processes.
    quiet_s = COMPOSED_QUIET_S if any(isinstance(n, LoopNode) for n in others) else DRAIN_QUIET_S
    if executor is not None:
        for rec in recorders:
            with contextlib.suppress(Exception):  # a context already gone: nothing left to take
                if not _drain(executor, rec, quiet_s=quiet_s):
                    rec.get_logger().warn(
                        f"messages still coming {DRAIN_LIMIT_S:g} s after the stop (a publisher outside the run on "
                        "its topics?): the bag is closed with what came until then"
                    )
    for rec in recorders:
        rc = _close_one(rec, rc)
    return rc


def _close_one(node: Node, rc: int) -> int:
    close = getattr(node, "close", None)
    return (close() or rc) if close is not None else rc


def _teardown(nodes: Sequence[Node], rc: int, *, limit_s: float = 5.0) -> None:
    """Destroy the node and shut ROS down, but never hang the process on it.

    Rarely, rclpy's teardown blocks inside the DDS layer after a run with many
    service calls; everything of ours is closed by then, so the process exits.
    """

    def work() -> None:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()

    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(limit_s)
    if t.is_alive():
        print(f"[WARN] ROS teardown did not finish within {limit_s:g} s; exiting", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(rc)


#: A status due while the loop is busy waits this long at most for its slack (nodes' ``poll``).
STATUS_GRACE_S = 0.1


def status_due(now: float, due: float, slack: bool) -> bool:
    """Send the periodic status now? Once ``due``, in the loop's slack (paced lockstep: after a
    round trip, so that its 0.3-1 ms delays no sample), or ``STATUS_GRACE_S`` later regardless."""
    return now >= due and (slack or now >= due + STATUS_GRACE_S)


def log_change(node: Node, on: bool, warning: str, back: str) -> None:
    """A condition that came (a warning) or went (info). Two call sites: rclpy refuses a
    change of severity at one."""
    if on:
        node.get_logger().warn(warning)
    else:
        node.get_logger().info(back)


class Edge:
    """A condition that comes and goes (the watchdog, a missing peer): one line at each change.
    The lines are callables, so that a poll at 1 kHz formats nothing while nothing changes."""

    def __init__(self, node: Node) -> None:
        self.node, self.on = node, False

    def update(self, on: bool, warning: Callable[[], str], back: Callable[[], str]) -> None:
        if on != self.on:
            self.on = on
            log_change(self.node, on, warning() if on else "", back() if not on else "")


class Throttle:
    """A warning at most once every ``period`` seconds, its text formatted only then.

    rclpy's own ``throttle_duration_sec`` finds its caller's frame and file (``inspect``, ``realpath``)
    before it looks at the time: about 500 us per call here, throttled or not, so a second publisher
    sending bad messages at 1 kHz cost the controller half a core in warnings it never printed, and
    the loop ran away (benchmarks/bench_badmsgs.py). Checked here first, a call costs a clock read.
    """

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self.node, self.period, self._next = node, period, float("-inf")

    def warn(self, text: str | Callable[[], str]) -> bool:
        """Warn ``text`` (or ``text()``, formatted only if it is said) if ``period`` has passed since
        the last; True if it did."""
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.period
        self.node.get_logger().warn(text if isinstance(text, str) else text())
        return True
