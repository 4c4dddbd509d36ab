"""The one command line that starts a node of this package as a process.

``flexjoint run``, the tests and the benchmarks all start nodes with
:func:`node_command`, so that there is one place that knows the module of
each node and how its parameters are passed (``--ros-args``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from flexjoint_ros.errors import ParameterError

__all__ = ["NODES", "node_command"]

NODES = ("plant", "controller", "recorder", "loop", "bench", "live")


def node_command(node: str, *, params_file: str | Path | None = None, params: Sequence[str] = ()) -> list[str]:
    """``python -m flexjoint_ros.nodes.<node>_node --ros-args [--params-file F] [-p name:=value ...]``.

    ``params`` are ``name:=value`` strings, as ``ros2 run`` takes them.
    """
    if node not in NODES:
        msg = f"unknown node {node!r}; this package's nodes are {list(NODES)}"
        raise ParameterError(msg)
    cmd = [sys.executable, "-m", f"flexjoint_ros.nodes.{node}_node", "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    for p in params:
        cmd += ["-p", p]
    return cmd
