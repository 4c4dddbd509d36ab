"""Fault row: a run that trusts only its own nodes, attacked from a second network namespace.

Namespace b holds a forger on the run's domain with SUBNET discovery (the
default of a ROS 2 environment), publishing a plant status "done" on
/diagnostics. A positive control first shows that the link carries DDS between
the namespaces (a SUBNET listener in namespace a hears the forger); then
``flexjoint run`` in namespace a, with the user's environment leaving the
discovery range unset, must not be seen by the forger and must run to its full
duration. Skips with the reason where the machine does not allow namespaces.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from netns import Link, built
from rosutil import next_domain_id

pytestmark = [pytest.mark.ros, pytest.mark.root, pytest.mark.slow]

FORGER = textwrap.dedent(
    """
    import signal, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    rclpy.init()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))  # after rclpy's own: the test is over, say what was seen
    node = rclpy.create_node("plant")  # even its name is the plant's
    pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
    done = [KeyValue(key="done", value="true"), KeyValue(key="t", value="3.0")]
    msg = DiagnosticArray(status=[DiagnosticStatus(name="plant", values=done)])
    most, end = 0, time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and not stop:
        pub.publish(msg)
        most = max(most, pub.get_subscription_count())
        rclpy.spin_once(node, timeout_sec=0.05)
    print("most readers", most, flush=True)
    """
)

LISTENER = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    rclpy.init()
    node = rclpy.create_node("listener")
    heard = []
    node.create_subscription(DiagnosticArray, "/diagnostics", heard.append, 10)
    end = time.monotonic() + 30
    while not heard and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    sys.exit(0 if heard else 1)
    """
)


@pytest.fixture
def link():
    with built(Link(str(10000 + os.getpid() % 10000))) as link:
        yield link


def _env(domain: int, *, subnet: bool) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY")}
    env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    if subnet:
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    return env


def _in(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd]


def test_a_forger_in_another_namespace_can_neither_see_nor_end_the_run(link, tmp_path):
    a, b = link.ns
    domain = next_domain_id()
    # Positive control: the link carries DDS between the namespaces on this domain.
    forger = subprocess.Popen(_in(b, sys.executable, "-c", FORGER, "40"), env=_env(domain, subnet=True))
    try:
        heard = subprocess.run(_in(a, sys.executable, "-c", LISTENER), env=_env(domain, subnet=True), timeout=60)
        assert heard.returncode == 0, "the control failed: no DDS across the link, so the test would prove nothing"
    finally:
        forger.kill()
        forger.wait()
    # The attack: the forger says "done" all along; the run must go to its full 3 s.
    forger = subprocess.Popen(
        _in(b, sys.executable, "-c", FORGER, "25"), env=_env(domain, subnet=True), stdout=subprocess.PIPE, text=True
    )
    out = tmp_path / "run"
    run = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", "3", "--no-plots"]
    proc = subprocess.run(_in(a, *run), env=_env(domain, subnet=False), capture_output=True, text=True, timeout=240)
    assert forger.poll() is None, "the forger ended before the run did: it did not forge all along"
    forger.terminate()  # it forged for the whole run; now its count of readers
    most = forger.communicate(timeout=60)[0]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "discovery on this host only" in proc.stdout  # the run isolated itself
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"]["steps"] == 3000  # every sample, not the forger's word
    assert "most readers 0" in most, most  # nothing of the run ever subscribed to the forger
