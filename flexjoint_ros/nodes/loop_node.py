"""``loop``: the plant and the controller composed in one process, on one executor.

ROS 2 composition: the two nodes keep their names, topics, parameters,
``/diagnostics`` statuses and fault behaviour, but a sample goes from the
plant to the controller and back without a second process's wake-up (Fast
DDS delivers within a process without its transport). ``flexjoint run`` and
the launch file start this by default; ``ros2 run flexjoint_ros plant`` and
``controller`` still run each alone.

    ros2 run flexjoint_ros loop --ros-args --params-file config/flexjoint.yaml
"""

from __future__ import annotations

from flexjoint_ros.nodes import entry
from flexjoint_ros.nodes.controller_node import ControllerNode
from flexjoint_ros.nodes.plant_node import PlantNode

__all__ = ["COMPOSED", "main"]

#: The nodes this process hosts, in the order they are made (the plant first:
#: its executor choice is the process's).
COMPOSED = (PlantNode, ControllerNode)


def main(args: list[str] | None = None) -> int:
    return entry.run_nodes(COMPOSED, args)


if __name__ == "__main__":
    raise SystemExit(main())
