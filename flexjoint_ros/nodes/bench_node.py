"""``bench``: the plant, the controller and the recorder composed in one process, on one executor.

What ``flexjoint run`` starts, in lockstep and free-running alike: as ``loop``
(the plant and the controller), with the recorder beside them, so that every
1 kHz message reaches it within the process, without waking another (measured
here: 0.53-0.59 cores for the whole default run against 0.78-0.80 with the
recorder apart; free-running 0.41-0.46 against 0.72). Each
node keeps its names, topics, parameters and ``/diagnostics`` status; the
recorder takes what is queued for it before the bag closes, as alone.

    ros2 run flexjoint_ros bench --ros-args --params-file config/flexjoint.yaml
"""

from __future__ import annotations

from flexjoint_ros.nodes import entry
from flexjoint_ros.nodes.loop_node import COMPOSED as LOOP
from flexjoint_ros.nodes.recorder_node import RecorderNode

__all__ = ["COMPOSED", "main"]

#: The nodes this process hosts, in the order they are made (the plant first:
#: its executor choice is the process's).
COMPOSED = (*LOOP, RecorderNode)


def main(args: list[str] | None = None) -> int:
    return entry.run_nodes(COMPOSED, args, drain=True)


if __name__ == "__main__":
    raise SystemExit(main())
