"""What ``flexjoint run`` will start, worked out before anything starts: pure, tested without processes.

:func:`plan_run` reads the parameters file, applies the command-line options
over it, checks every node's values with the nodes' own validators, and says
which processes host which nodes (the plant, the controller and the recorder
composed in one ``bench`` process, in either mode; ``--recorder-apart``: the
recorder apart from a ``loop`` process; ``--separate``: one process each), the mode (lockstep on
simulated time by default, ``--free-running`` on the wall clock), the pace
(``--rtf``), the namespace, what the recorder records and what a healthy run
must show before the plant may start.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters import CONFIGS, RECORDER_PARAMS, ControllerConfig, PlantConfig, load_params_file
from flexjoint_ros.parameters.files import join_name

__all__ = ["LOOP_TOPICS", "RunPlan", "default_params_file", "plan_run", "shipped_file"]

NODES = ("recorder", "plant", "controller", "live", "hardware")
RECORDER_DEFAULT_TOPICS = next(s.default for s in RECORDER_PARAMS if s.name == "topics")
#: The loop's own 1 kHz topics, which the default recording holds in their standard types.
LOOP_TOPICS = ("joint_states", "motor_voltage")


def shipped_file(name: str, *, hint: str) -> Path:
    """The package's ``config/<name>``: installed share/ first, else the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("flexjoint_ros")) / "config" / name
        if p.exists():
            return p
    except (ImportError, LookupError, OSError):  # no package, not in the index, no AMENT_PREFIX_PATH
        pass  # no ament index here (a pip venv): the installed share/ or the source tree
    for base in (Path(sys.prefix) / "share" / "flexjoint_ros", Path(__file__).resolve().parents[2]):
        p = base / "config" / name
        if p.exists():
            return p
    msg = f"cannot find the package's config/{name}; pass {hint}"
    raise ConfigError(msg)


def default_params_file() -> Path:
    """The package's ``config/flexjoint.yaml``."""
    return shipped_file("flexjoint.yaml", hint="--params-file")


@dataclass
class RunPlan:
    params_file: Path
    #: every node's values, as written to the run's params.yaml
    params: dict[str, dict[str, Any]]
    plant: PlantConfig
    controller: ControllerConfig
    #: process name -> the nodes it hosts: {"bench": ("plant", "controller", "recorder")},
    #: {"loop": ("plant", "controller"), "recorder": ("recorder",)} or one node each
    processes: dict[str, tuple[str, ...]]
    namespace: str
    duration: float
    #: topics (resolved in the namespace) the recorder must have matched before the plant starts
    needed_topics: list[str] = field(default_factory=list)
    #: the node in the plant's seat: the simulated ``plant``, or ``hardware`` (--hardware)
    seat: str = "plant"

    @property
    def lockstep(self) -> bool:
        return self.plant.lockstep

    @property
    def composed(self) -> bool:
        """The plant and the controller in one process."""
        return self.host("plant") == self.host("controller")

    @property
    def expected_steps(self) -> int:
        return round(self.duration * self.plant.rate_hz)

    @property
    def mode(self) -> str:
        if not self.lockstep:
            return "free-running"
        rtf = self.plant.real_time_factor
        return f"lockstep, paced at {rtf:g}x real time" if rtf > 0 else "lockstep, as fast as it can"

    def host(self, node: str) -> str:
        """The process that hosts ``node`` (``plant``: whichever node is in the plant's seat)."""
        node = self.seat if node == "plant" else node
        return next(p for p, nodes in self.processes.items() if node in nodes)

    @property
    def live(self) -> bool:
        return "live" in self.processes

    def fqn(self, node: str) -> str:
        return join_name(self.namespace, node)

    def budget_s(self) -> float:
        """Wall seconds the run may take before it is called stuck."""
        if self.lockstep and self.plant.real_time_factor > 0:
            return self.duration / self.plant.real_time_factor * 3.0 + 10.0
        return self.duration * (20.0 if self.lockstep else 2.0) + 10.0


def _namespace(text: str | None) -> str:
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace

    ns = "/" + (text or "").strip("/")
    try:
        validate_namespace(ns)
    except InvalidNamespaceException as exc:
        msg = f"--namespace {text!r}: {str(exc).splitlines()[0]}"
        raise ParameterError(msg) from None
    return ns


def plan_run(args: argparse.Namespace) -> RunPlan:
    """The run ``args`` ask for (``flexjoint run``'s options), every value checked; nothing started."""
    params_file = Path(args.params_file) if args.params_file else default_params_file()
    namespace = _namespace(getattr(args, "namespace", None))
    params: dict[str, dict[str, Any]] = {n: {} for n in NODES}
    params.update(load_params_file(params_file, namespace=namespace))  # ConfigError names the file, node and key
    ctrl, plant, rec = params["controller"], params["plant"], params["recorder"]
    for key in ("k", "tau"):
        if getattr(args, key) is not None:
            ctrl[key] = float(getattr(args, key))
    for opt, key in (("reference", "reference_model"), ("command_shape", "command_shape"), ("law", "law")):
        if getattr(args, opt, None) is not None:
            ctrl[key] = getattr(args, opt, None)
    if getattr(args, "reference_poles", None) is not None:
        if getattr(args, "reference", None) not in (None, "poles"):
            msg = f"--reference-poles builds the reference model: it excludes --reference {args.reference}"
            raise ParameterError(msg)
        ctrl["reference_model"], ctrl["reference_poles"] = "poles", [float(v) for v in args.reference_poles]
    for opt, key in (("amplitude", "command_amplitude"), ("period", "command_period")):
        if getattr(args, opt) is not None:
            ctrl[key] = float(getattr(args, opt))
    if args.lockstep and args.free_running:
        msg = "--lockstep and --free-running exclude each other"
        raise ParameterError(msg)
    card = getattr(args, "hardware", None)
    if card is not None:
        if args.lockstep or args.separate or getattr(args, "recorder_apart", False):
            msg = "--hardware runs on the board's clock, its node a process of its own: it excludes --lockstep, "
            msg += "--separate and --recorder-apart"
            raise ParameterError(msg)
        args.free_running = True
        hw = params["hardware"]
        hw["card_type"], hw["duration"], hw["wait_for_start"] = str(card), float(args.duration), True
        if hw.get("rate_hz", 1000.0) != ctrl.get("rate_hz", 1000.0):
            msg = f"{params_file}: hardware rate_hz and controller rate_hz differ; the loop needs one rate"
            raise ConfigError(msg)
    if args.lockstep or args.free_running:
        plant["lockstep"] = ctrl["lockstep"] = bool(args.lockstep)
    if args.rtf is not None:
        plant["real_time_factor"] = float(args.rtf)
    if plant.get("lockstep", False) != ctrl.get("lockstep", False):
        msg = f"{params_file}: lockstep must be the same for the plant and the controller"
        raise ConfigError(msg)
    lockstep = bool(plant.get("lockstep", False))
    topics = list(rec.get("topics", RECORDER_DEFAULT_TOPICS))
    if args.record_loop and lockstep and "/clock" not in topics:
        topics.append("/clock")
    rec["topics"] = topics
    plant["duration"] = float(args.duration)
    plant["wait_for_controller"] = True
    records_loop = any(t.lstrip("/") in LOOP_TOPICS for t in topics)
    # the controller, and the recorder where it records the 1 kHz topics: a bag from the first sample
    plant["wait_for_subscribers"] = 2 if records_loop else 1
    plant["wait_for_start"] = True  # sent once the recorder has matched every topic
    if plant.get("rate_hz", 1000.0) != ctrl.get("rate_hz", 1000.0):
        msg = f"{params_file}: plant rate_hz and controller rate_hz differ; the loop needs one rate"
        raise ConfigError(msg)
    rec["output"] = "bag"  # the run directory's, once it exists
    if getattr(args, "live_port", None) is not None:
        params["live"]["port"] = int(args.live_port)  # checked below, as the node will
    configs = {}
    for node, values in params.items():
        try:
            configs[node] = CONFIGS[node].from_params(values)
        except ParameterError as exc:
            msg = f"{node}: {exc}"
            raise ConfigError(msg) from None
    assert isinstance(configs["plant"], PlantConfig) and isinstance(configs["controller"], ControllerConfig)
    processes: dict[str, tuple[str, ...]] = {"recorder": ("recorder",)}
    if card is not None:  # the board's loop alone in its process: nothing else on its thread
        processes |= {"hardware": ("hardware",), "controller": ("controller",)}
    elif args.separate:
        processes |= {"plant": ("plant",), "controller": ("controller",)}
    elif not getattr(args, "recorder_apart", False):
        # One process for the bench: every 1 kHz message reaches the recorder within the
        # process, with no wake-up of another (measured here: 0.53-0.59 cores in all
        # against 0.78-0.80 with the recorder apart, lockstep). Free-running too, since a
        # chunk closes in 0.3-0.8 ms (io/bag.py): 0.41-0.46 cores against 0.72, on time as
        # the sleeping loop beside it or better, latency p99 0.63-0.67 ms against 0.79-0.83.
        processes = {"bench": ("plant", "controller", "recorder")}
    else:
        processes["loop"] = ("plant", "controller")
    if getattr(
        args, "live", False
    ):  # its own process, never the loop's: a browser's cost is the view's, not the loop's
        processes["live"] = ("live",)
    plan = RunPlan(
        params_file, params, configs["plant"], configs["controller"], processes, namespace, float(args.duration)
    )
    plan.seat = "plant" if card is None else "hardware"
    want = ["plant/state", "controller/internals", *(t for t in topics if t.lstrip("/") in LOOP_TOPICS)]
    if args.record_loop and lockstep:
        want.append("/clock")
    plan.needed_topics = [t if t.startswith("/") else join_name(namespace, t) for t in want]
    return plan
