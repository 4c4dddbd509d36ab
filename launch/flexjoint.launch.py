"""The loop (plant and controller composed in one process) and, with ``record:=true``, the recorder
(composed with them: the ``bench`` process, as ``flexjoint run`` starts it).

    ros2 launch flexjoint_ros flexjoint.launch.py [record:=true] [bag:=DIR] [k:=5.0] [tau:=0.01]
        [lockstep:=true|false] [rtf:=1.0] [separate:=true] [namespace:=/bench1] [params_file:=FILE]
        [live:=true] [live_port:=8765] [law:=state_feedback] [reference:=courseware]
        [reference_poles:="[20.0, 0.6, 30.0, 40.0]"] [plant:=hardware card:=q2_usb]

``params_file`` defaults to the package's ``config/flexjoint.yaml``; ``k`` and
``tau`` override it for the controller, ``lockstep`` and ``rtf`` (the plant's
``real_time_factor``) for the loop, ``bag`` is the recorder's output
directory; ``separate:=true`` starts the plant and the controller as two
processes; ``namespace`` puts every node and topic (``/clock`` too) of this
bench under it, so that benches on one domain stay apart; ``plant:=hardware card:=q2_usb`` puts the
hardware node (a Quanser board, or ``card:=fake``, the stand-in) in the simulated plant's seat,
free-running on the board's clock; ``live:=true`` adds the live node, which
serves the loop to Foxglove (Open connection, ws://127.0.0.1:8765). The values are checked by the package's
own validators before any node starts, so a bad one fails the launch with the
rule it broke. Each node is a ``launch_ros`` Node where the package's
executables are installed the colcon way (``lib/flexjoint_ros``), else the
same node as a process of this Python (a pip install).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from flexjoint_ros.app.launch import launch_flag as _flag
from flexjoint_ros.app.launch import launch_overrides, node_command, overrides_file
from flexjoint_ros.app.run import default_params_file
from flexjoint_ros.parameters.files import namespace_prefix

ARGUMENTS = {
    "params_file": ("", "parameters file (default: the package's config/flexjoint.yaml)"),
    "k": ("", "sliding-surface pole, 1/s (overrides the file)"),
    "tau": ("", "UDE time constant, s (overrides the file)"),
    "law": ("", "control law: ude_smc, smc or state_feedback (overrides the file)"),
    "plant": ("sim", "sim: the simulated plant; hardware: the hardware node on a Quanser board (card:=)"),
    "card": (
        "",
        "plant:=hardware: the board, e.g. q2_usb, qube_servo3_usb, or fake (the stand-in); default the file's",
    ),
    "reference": ("", "reference model: unit_dc, paper, courseware or poles (overrides the file)"),
    "reference_poles": ("", "the reference model by its poles, [wn, zeta, p3, p4], e.g. [20.0, 0.6, 30.0, 40.0]"),
    "lockstep": ("", "true: simulated time (the shipped file's choice); false: free-running on the wall clock"),
    "rtf": ("", "lockstep: real-time factor (1: paced to the wall clock; 0: as fast as it can)"),
    "separate": ("false", "true: the plant and the controller as two processes (default: composed in one)"),
    "namespace": ("", "ROS namespace of this bench's nodes and topics, e.g. /bench1"),
    "record": ("false", "true: also start the recorder"),
    "bag": ("", "the recorder's bag directory (default: flexjoint_YYYYmmdd_HHMMSS here)"),
    "live": ("false", "true: also serve the loop to Foxglove (the live node: ws://127.0.0.1:8765)"),
    "live_port": ("", "the live view's port (default: the parameters file's, 8765; 0: any free one)"),
}


def _colcon_executable(name: str) -> bool:
    try:
        from ament_index_python.packages import get_package_prefix

        return (Path(get_package_prefix("flexjoint_ros")) / "lib" / "flexjoint_ros" / name).exists()
    except (ImportError, LookupError, OSError):
        return False


def _node(name: str, params_file: Path, overrides: dict[str, Any], namespace: str) -> Any:
    """``name``: a process of the package (``loop`` hosts the plant and the controller, ``bench`` the
    recorder too)."""
    remap = [("/clock", "clock")] if namespace else []  # a bench's simulated time stays its own
    if _colcon_executable(name):
        try:
            from launch_ros.actions import Node
        except ImportError:
            pass  # launch without launch_ros: the process below is the same node
        else:
            # no name= for the composed loop: it would rename both of its nodes
            return Node(
                package="flexjoint_ros",
                executable=name,
                **({} if name in ("loop", "bench") else {"name": name}),
                namespace=namespace or None,
                parameters=[str(params_file), *overrides_file(overrides)],
                remappings=remap,
                output="screen",
            )
    params = [f"{k}:={str(v).lower() if isinstance(v, bool) else v}" for k, v in overrides.items()]
    cmd = node_command(name, params_file=params_file, params=params)
    if namespace:
        cmd += ["-r", f"__ns:={namespace}", "-r", "/clock:=clock"]
    return ExecuteProcess(cmd=cmd, name=name, output="screen")


def _nodes(context: LaunchContext) -> list[Any]:
    def get(name: str) -> str:
        return LaunchConfiguration(name).perform(context).strip()

    params_file, over = launch_overrides(get, default_params_file())
    ns = get("namespace")
    ns = namespace_prefix(ns)
    record = _flag(get("record"), "record")
    if over["hardware"].get("card_type") is not None:  # plant:=hardware: its own process, on the board's clock
        procs = {"hardware": over["hardware"], "controller": over["controller"]}
    elif _flag(get("separate"), "separate"):
        procs = {"plant": over["plant"], "controller": over["controller"]}
    elif record:  # composed: one set of -p / dict parameters for all (each takes its own)
        procs = {"bench": {**over["plant"], **over["controller"], **over["recorder"]}}
        record = False
    else:
        procs = {"loop": {**over["plant"], **over["controller"]}}
    if record:
        procs["recorder"] = over["recorder"]
    if _flag(get("live"), "live"):
        procs["live"] = over["live"]  # a process of its own, never the loop's
    return [_node(n, params_file, values, ns) for n, values in procs.items()]


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(n, default_value=d, description=h) for n, (d, h) in ARGUMENTS.items()]
    return LaunchDescription([*args, OpaqueFunction(function=_nodes)])
