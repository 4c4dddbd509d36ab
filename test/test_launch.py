"""``launch/flexjoint.launch.py`` through ros2/launch's LaunchService, where ros2/launch is installed.

ros2/launch is not on the package index (the index's ``launch`` is another
project), so this skips with that reason on a plain install. Installed by
hand from ros2/launch (jazzy), it starts the nodes as processes (launch_ros
needs composition_interfaces, which is not on the index either).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rosutil import next_domain_id, node_children, ros_context, spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

LAUNCH_FILE = Path(__file__).resolve().parent.parent / "launch" / "flexjoint.launch.py"


def _ros2_launch():
    try:
        import launch
    except ImportError:
        launch = None
    if launch is None or not hasattr(launch, "LaunchService"):
        pytest.skip("ros2/launch is not installed: not on the package index (its 'launch' is another project)")
    return launch


def _kill_our_nodes() -> list[int]:
    """Kill (and return) this package's node processes still running as our children."""
    left = node_children(os.getpid())
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def _description(launch, **arguments: str):
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    source = PythonLaunchDescriptionSource(str(LAUNCH_FILE))
    include = IncludeLaunchDescription(source, launch_arguments=arguments.items())
    return launch.LaunchDescription([include])


def test_the_launch_file_starts_plant_controller_and_recorder_with_the_arguments(tmp_path, monkeypatch):
    launch = _ros2_launch()
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter_client import AsyncParameterClient

    domain = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))  # the launched processes inherit it
    bag = tmp_path / "bag"
    seen: dict[str, str] = {}

    with ros_context(domain_id=domain) as (ctx, ex):  # here: rclpy.init wants the main thread
        import rclpy

        node = rclpy.create_node("probe", context=ctx)
        ex.add_node(node)
        node.create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: seen.update({s.name: s.message for s in m.status}), 10
        )

        def probe() -> tuple:
            """In a worker thread (LaunchService wants the main one): what the launched nodes say."""
            assert spin_until(ex, lambda: {"plant", "controller", "recorder"} <= set(seen), 60.0), seen
            client = AsyncParameterClient(node, "controller")
            assert client.wait_for_services(30.0)
            fut = client.get_parameters(["k", "lockstep"])
            assert spin_until(ex, fut.done, 10.0)
            # the loop runs: in lockstep the plant's samples arrive as the controller answers
            assert spin_until(ex, lambda: seen.get("controller", "").startswith("controlling"), 30.0), seen
            return tuple(fut.result().values)

        async def scenario() -> tuple:
            ls = launch.LaunchService()  # in the loop it runs in
            ls.include_launch_description(_description(launch, record="true", bag=str(bag), k="3.0", lockstep="true"))
            running = asyncio.ensure_future(ls.run_async())
            try:
                return await asyncio.get_running_loop().run_in_executor(None, probe)
            finally:
                stopping = ls.shutdown()  # from inside the loop: a coroutine to await
                if stopping is not None:
                    await stopping
                await asyncio.wait_for(running, 60.0)

        try:
            k, lockstep = asyncio.run(scenario())
        finally:
            left = _kill_our_nodes()
    assert not left, f"the launch left nodes running: {left}"
    assert (k.double_value, lockstep.bool_value) == (3.0, True)
    assert (bag / "metadata.yaml").exists()  # the recorder closed its bag on the launch's SIGINT


def test_a_bad_argument_fails_the_launch_with_the_rule_it_broke(monkeypatch):
    _ros2_launch()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain_id()))
    # A process of its own: launch configures its logging once per process.
    code = (
        "import sys, launch\n"
        "from launch.actions import IncludeLaunchDescription\n"
        "from launch.launch_description_sources import PythonLaunchDescriptionSource\n"
        f"source = PythonLaunchDescriptionSource({str(LAUNCH_FILE)!r})\n"
        "ls = launch.LaunchService()\n"
        "ls.include_launch_description(IncludeLaunchDescription(source, launch_arguments={'tau': '0.0001'}.items()))\n"
        "sys.exit(ls.run())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "tau=0.0001 s is outside its range [0.005, 100] s at 1000 Hz" in proc.stdout + proc.stderr
    assert "process started" not in proc.stdout + proc.stderr  # refused before any node started
