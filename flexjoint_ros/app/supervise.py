"""The processes of a run and the run's own small ROS node that watches them.

:class:`Processes` starts each of a run's processes (one command line per
process, :func:`flexjoint_ros.app.launch.node_command`), logs it to
``logs/<process>.log`` and stops it (SIGINT, SIGTERM, SIGKILL);
:class:`Monitor` follows discovery and ``/diagnostics`` in the run's own
domain and namespace, and sends the plant its start.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flexjoint_ros.app.launch import node_command
from flexjoint_ros.errors import RunError
from flexjoint_ros.io.diagnostics import status_values
from flexjoint_ros.parameters.files import namespace_prefix

__all__ = ["DIAGNOSTICS", "GRACE_S", "Monitor", "Processes"]

GRACE_S = 5.0
#: how often a stopping process is looked at (seconds)
POLL_S = 0.02
DIAGNOSTICS = "/diagnostics"
#: the names of the nodes that publish on /diagnostics, in any namespace
OWN_NAMES = ("plant", "controller", "recorder", "live", "hardware")


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join("    " + line for line in lines[-n:]) or "    (empty log)"


def _wait(
    procs: list[subprocess.Popen], deadline: float, done: Callable[[], bool] = lambda: False
) -> list[subprocess.Popen]:
    """Until every one of ``procs`` has exited, ``done()`` holds, or ``deadline``; those still running."""
    while time.monotonic() < deadline and any(p.poll() is None for p in procs) and not done():
        time.sleep(POLL_S)
    return [p for p in procs if p.poll() is None]


class Processes:
    def __init__(self, logs: Path, env: dict[str, str], params: Path, ros_args: Sequence[str] = ()) -> None:
        self.logs, self.env, self.params, self.ros_args = logs, env, params, list(ros_args)
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list[Any] = []
        #: processes sent SIGINT that may still be exiting, with the end of their grace
        self._signalled: dict[subprocess.Popen, float] = {}

    def start(self, node: str) -> None:
        log = (self.logs / f"{node}.log").open("w")
        self._files.append(log)
        cmd = node_command(node, params_file=self.params) + self.ros_args
        # No nice and no process group tricks: the loop must keep time however its
        # processes are started (separate terminals, a service manager, a launch file).
        self.procs[node] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env)

    def dead(self) -> str | None:
        for node, p in self.procs.items():
            if p.poll() is not None:
                return node
        return None

    def failure(self, node: str, what: str, hosts: Sequence[str] = ()) -> RunError:
        """``node`` (a process) ended; ``hosts``: the nodes composed in it, named too."""
        rc = self.procs[node].poll()
        status = f" (exit code {rc})" if rc is not None else ""
        name = f"{node} ({', '.join(hosts)})" if hosts and tuple(hosts) != (node,) else node
        return RunError(
            f"{name} {what}{status}; its last log lines ({self.logs / (node + '.log')}):\n"
            + _tail(self.logs / f"{node}.log")
        )

    def stop(self, nodes: tuple[str, ...], *, grace: float = GRACE_S, until: Callable[[], bool] | None = None) -> None:
        """SIGINT, then SIGTERM after a grace period, then SIGKILL. ``until``: done as soon as it
        holds, within the grace; what is still exiting then is waited for, and escalated, by
        :meth:`close`, never signalled twice."""
        live = [self.procs[n] for n in nodes if n in self.procs and self.procs[n].poll() is None]
        for p in live:
            p.send_signal(signal.SIGINT)
        self._signalled.update((p, time.monotonic() + grace) for p in live)
        if until is not None:
            _wait(live, time.monotonic() + grace, until)
            if until():
                return
        self._finish(live)

    def _finish(self, live: list[subprocess.Popen]) -> None:
        """Wait out each one's grace after its SIGINT, then SIGTERM, then SIGKILL."""
        deadline = max((self._signalled.pop(p, 0.0) for p in live), default=0.0)
        for sig, wait in ((signal.SIGTERM, GRACE_S), (signal.SIGKILL, 2.0)):
            if not (live := _wait(live, deadline)):
                return
            for p in live:
                p.send_signal(sig)
            deadline = time.monotonic() + wait
        _wait(live, deadline)

    def close(self) -> None:
        """Every process stopped, those signalled already given the rest of their grace."""
        self._finish(list(self._signalled))
        self.stop(tuple(self.procs))
        for f in self._files:
            f.close()


class Monitor:
    """A small rclpy node of the orchestrator's: discovery, progress, status."""

    def __init__(self, env: dict[str, str], own_nodes: set[str], namespace: str = "/") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        # The monitor lives in the run's isolated scope too (discovery range, domain):
        # a peer on the LAN must not see it, nor receive its latched plant/start.
        keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DOMAIN_ID",
                "FASTRTPS_DEFAULT_PROFILES_FILE")  # fmt: skip
        self._saved_env = {k: os.environ.get(k) for k in keys}  # put back at close: a caller's process
        for key in keys:
            if key in env:
                os.environ[key] = env[key]
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.own = own_nodes
        self.namespace = namespace_prefix(namespace)
        self.node = rclpy.create_node(
            "flexjoint_run", namespace=namespace, context=self.ctx, start_parameter_services=False
        )
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diag: dict[str, Any] = {}  # the plant's status, while it can be trusted
        self.ready: dict[str, dict[str, Any]] = {}  # each node's last status, for the start
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 10)
        self.foreign: set[str] = set()  # publishers of /diagnostics other than the run's three nodes
        self.benches: set[str] = set()  # namespaces of other benches seen on /diagnostics
        self.levels: dict[str, tuple[int, str]] = {}  # each node's last level and line

    def start_plant(self) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Empty

        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self._start_pub = self.node.create_publisher(Empty, "plant/start", latched)
        self._start_pub.publish(Empty())

    def _on_diagnostics(self, msg: Any) -> None:
        """The recorder's status always; the plant's (progress, "done") only while the run's own
        three nodes are the only publishers of /diagnostics: a forged "done" must not end a run."""
        infos = self.node.get_publishers_info_by_topic(DIAGNOSTICS)
        names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
        # a second "/plant" is as foreign as any other name; another bench's nodes are not
        strangers = {n for n in names if (n not in self.own or names.count(n) > 1) and not self._other_bench(n)}
        trusted = not strangers
        self.foreign |= strangers
        self.benches |= {n.rsplit("/", 1)[0] for n in names if self._other_bench(n)}
        for status in msg.status:
            # Readiness (who reads what) from anyone: a forgery could only start the loop early.
            node = "/" + status.name
            if node in self.own:
                short = node.rsplit("/", 1)[-1]
                short = "plant" if short == "hardware" else short  # the hardware node in the plant's seat
                self.ready[short] = status_values(status)
                self.levels[short] = (status.level[0] if isinstance(status.level, bytes) else int(status.level),
                                      status.message)  # fmt: skip
                if short == "plant" and trusted:
                    self.diag = self.ready["plant"]

    def _other_bench(self, fqn: str) -> bool:
        """A node of this package's (or a run monitor) in another namespace: a second bench on the
        domain (``--namespace``), information, not a reason to distrust the run's own statuses."""
        ns, _, name = fqn.rpartition("/")
        return ns != self.namespace and name in OWN_NAMES

    def spin_until(self, cond: Callable[[], bool], timeout: float, check: Callable[[], None]) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            check()
            self.ex.spin_once(timeout_sec=0.05)
        return cond()

    def publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def has_publisher(self, topic: str) -> bool:
        return self.publishers(topic) >= 1

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
