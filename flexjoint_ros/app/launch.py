"""The one command line that starts a node of this package as a process.

``flexjoint run``, the tests and the benchmarks all start nodes with
:func:`node_command`, so that there is one place that knows the module of
each node and how its parameters are passed (``--ros-args``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters import CONFIGS, load_params_file

__all__ = ["NODES", "launch_flag", "launch_overrides", "node_command", "overrides_file"]

NODES = ("plant", "controller", "recorder", "loop", "bench", "live", "hardware")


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


def launch_flag(text: str, name: str) -> bool:
    if text.lower() not in ("true", "false", "1", "0"):
        msg = f"{name}:={text!r} must be true or false"
        raise ParameterError(msg)
    return text.lower() in ("true", "1")


def _number(text: str, name: str, kind: type[float] | type[int]) -> float:
    try:
        return kind(text)
    except ValueError:
        msg = f"{name}:={text!r} is not {'a number' if kind is float else 'a whole number'}"
        raise ParameterError(msg) from None


def _poles(text: str) -> list[float]:
    """``reference_poles:=[20.0, 0.6, 30.0, 40.0]`` (or ``20,0.6,30,40``): four numbers."""
    try:
        vals = [float(v) for v in text.strip("[] ").replace(" ", "").split(",") if v]
    except ValueError:
        vals = []
    if len(vals) != 4:
        msg = f"reference_poles:={text!r} must be four numbers [wn, zeta, p3, p4]"
        raise ParameterError(msg)
    return vals


def launch_overrides(get: Callable[[str], str], default_file: Path) -> tuple[Path, dict[str, dict[str, Any]]]:
    """The launch file's arguments (``get(name)``: the argument's text, '' when not given) as the
    parameters file and each node's overrides, validated as the nodes will validate them."""
    params_file = Path(get("params_file")) if get("params_file") else default_file
    over: dict[str, dict[str, Any]] = {"plant": {}, "controller": {}, "recorder": {}, "live": {}, "hardware": {}}
    for node, key, arg, kind in (
        ("controller", "k", "k", float),
        ("controller", "tau", "tau", float),
        ("plant", "real_time_factor", "rtf", float),
        ("live", "port", "live_port", int),
    ):
        if get(arg):
            over[node][key] = _number(get(arg), arg, kind)
    if get("law"):
        over["controller"]["law"] = get("law")  # checked below, as the node checks it
    if get("reference"):
        over["controller"]["reference_model"] = get("reference")
    if get("reference_poles"):
        over["controller"]["reference_model"] = get("reference") or "poles"
        over["controller"]["reference_poles"] = _poles(get("reference_poles"))
    plant = get("plant") or "sim"
    if plant not in ("sim", "hardware"):
        msg = f"plant:={plant!r} must be sim (the simulated plant) or hardware (a Quanser board: card:=)"
        raise ParameterError(msg)
    if get("card") and plant != "hardware":
        msg = f"card:={get('card')!r} is the hardware node's board: give plant:=hardware with it"
        raise ParameterError(msg)
    if plant == "hardware":
        if get("lockstep") and launch_flag(get("lockstep"), "lockstep"):
            msg = "plant:=hardware runs on the board's clock: it excludes lockstep:=true"
            raise ParameterError(msg)
        over["controller"]["lockstep"] = False
        loaded_card = load_params_file(params_file, namespace=get("namespace") or "/").get("hardware", {})
        over["hardware"]["card_type"] = get("card") or loaded_card.get("card_type", "q2_usb")
    elif get("lockstep"):
        over["plant"]["lockstep"] = over["controller"]["lockstep"] = launch_flag(get("lockstep"), "lockstep")
    if get("bag"):
        over["recorder"]["output"] = get("bag")
    loaded = load_params_file(params_file, namespace=get("namespace") or "/")
    for node, values in over.items():
        try:  # each node's validator, as the node will run it: a bad value stops the launch here
            CONFIGS[node].from_params({**loaded.get(node, {}), **values})
        except ParameterError as exc:
            msg = f"{params_file}: {node}: {exc}"
            raise ConfigError(msg) from None
    return params_file, over


def overrides_file(overrides: dict[str, Any]) -> list[str]:
    """The overrides as a params file of their own (``/**``: each node of a process takes its own), for a
    launch_ros Node: given as a dict, launch_ros writes its lists as Python tuples (``!!python/tuple``),
    which no safe YAML loader, the nodes' included, reads."""
    if not overrides:
        return []
    import tempfile

    import yaml

    with tempfile.NamedTemporaryFile("w", prefix="flexjoint_launch_", suffix=".yaml", delete=False) as f:
        yaml.safe_dump({"/**": {"ros__parameters": overrides}}, f)
    return [f.name]
