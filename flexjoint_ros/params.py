"""The nodes' parameters: one declaration, one validator per parameter set.

Each node's parameters are declared once here (:data:`PLANT_PARAMS`,
:data:`CONTROLLER_PARAMS`, :data:`RECORDER_PARAMS`) and validated by one frozen
dataclass (:class:`PlantConfig`, :class:`ControllerConfig`). The nodes declare
their ROS parameters from these lists and call the same dataclasses in their
on-set-parameters callbacks; :func:`load_params_file` checks a YAML file against
the same lists before anything starts. Nothing here imports ROS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_ros.command import COMMAND_SHAPES, Command
from flexjoint_ros.controller import ANTI_WINDUP, Gains
from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.filters import DEFAULT_CUTOFFS_HZ, check_filter
from flexjoint_ros.model import QuanserParams, reference_preset
from flexjoint_ros.plant import Disturbance

__all__ = [
    "CONTROLLER_PARAMS",
    "NODE_PARAMS",
    "PLANT_PARAMS",
    "RECORDER_PARAMS",
    "ControllerConfig",
    "ParamSpec",
    "PlantConfig",
    "load_params_file",
]

Value = bool | int | float | str | list

EXECUTORS = ("events", "single_threaded")


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter's), meaning."""

    name: str
    default: Value
    description: str
    read_only: bool = True
    range: tuple[float, float] | None = None

    @property
    def type_name(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "integer"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        if d and isinstance(d[0], str):
            return "string array"
        return "double array"

    def check_type(self, value: object) -> None:
        """Refuse a value rclpy would refuse for this type, naming the rule."""
        t = self.type_name
        ok = {
            "bool": isinstance(value, bool),
            "integer": isinstance(value, int) and not isinstance(value, bool),
            "double": isinstance(value, float),
            "string": isinstance(value, str),
            "double array": isinstance(value, list) and all(isinstance(v, float) for v in value),
            "string array": isinstance(value, list) and all(isinstance(v, str) for v in value),
        }[t]
        if ok:
            return
        hint = ""
        if t == "double" and isinstance(value, int) and not isinstance(value, bool):
            hint = f" (write {value}.0: ROS 2 does not turn an integer into a double)"
        if t == "double array" and isinstance(value, list):
            hint = " (write every element with a decimal point, e.g. [100.0, 50.0])"
        msg = f"{self.name} must be a {t}, got {value!r}{hint}"
        raise ParameterError(msg)


def _p(name: str, default: Value, description: str, *, live: bool = False, range: tuple[float, float] | None = None):
    return ParamSpec(name, default, description, read_only=not live, range=range)


#: The same for the plant and the controller: both ends of the loop must agree.
_QOS_SPEC = _p(
    "qos_reliability",
    "reliable",
    "joint_states and motor_voltage QoS: 'reliable' (lockstep needs it; a recorder gets every message) or "
    "'best_effort' (a lost packet is dropped, not retransmitted late: for lossy networks)",
)

_EXECUTOR_SPEC = _p(
    "executor",
    "events",
    "rclpy executor: 'events' (rclpy.experimental.EventsExecutor, about a third of the CPU per message) or "
    "'single_threaded' (SingleThreadedExecutor, to compare)",
)
_PRIORITY_SPEC = _p(
    "realtime_priority",
    0,
    "SCHED_FIFO priority of the loop thread, 1-99 (0: normal scheduling); needs CAP_SYS_NICE or an rtprio limit, "
    "else one warning and normal scheduling",
    range=(0, 99),
)

PLANT_PARAMS: tuple[ParamSpec, ...] = (
    _p("rate_hz", 1000.0, "simulation and encoder sample rate, Hz", range=(1.0, 20000.0)),
    _p("lockstep", False, "drive simulated time: publish /clock, advance one sample per command"),
    _p("publish_velocities", False, "also publish encoder-free true velocities (the real encoders give none)"),
    _QOS_SPEC,
    _p(
        "wait_for_controller",
        True,
        "free-running: start stepping once a controller publishes motor_voltage (lockstep always waits)",
    ),
    _p(
        "wait_for_subscribers",
        1,
        "start once joint_states and motor_voltage each have this many subscribers (2 with a recorder)",
        range=(0, 100),
    ),
    _p(
        "wait_for_start",
        False,
        "also hold until a message on plant/start (std_msgs/Empty): flexjoint run sends it once the recorder "
        "has matched every topic, so that a bag starts with the first sample",
    ),
    _p(
        "publish_true_state",
        True,
        "publish the true state and the applied voltage on plant/state (ground truth for evaluation), "
        "state_batch samples per message",
    ),
    _p(
        "state_batch",
        10,
        "plant/state carries this many samples per message (rows of its layout): at 1 kHz, 10 saves the plant and "
        "a recorder a message send and receive per sample",
        range=(1, 1000),
    ),
    _p(
        "voltage_limit",
        10.0,
        "amplifier limit, V (commands beyond it are saturated and counted)",
        live=True,
        range=(0.1, 24.0),
    ),
    _p(
        "counts_per_rev", 4096, "encoder resolution, counts per revolution (4096, or 8192 high-res)", range=(4, 1 << 20)
    ),
    _p(
        "command_timeout",
        0.05,
        "watchdog: no command for this long -> 0 V and one warning, s",
        live=True,
        range=(0.001, 10.0),
    ),
    _p("disturbance_amplitude", 2.0, "matched input disturbance amplitude, V (the paper: 2)", range=(0.0, 24.0)),
    _p(
        "disturbance_frequency_hz",
        1.0 / (2.0 * math.pi),
        "disturbance frequency, Hz (the paper: 1 rad/s)",
        range=(0.0, 1000.0),
    ),
    _p(
        "uncertainty",
        0.4,
        "true plant's phase-variable last row and b4 scaled by 1 + this (paper: 0.4)",
        range=(-0.9, 5.0),
    ),
    _p("stiffness_scale", 1.0, "true joint stiffness Ks / nominal", range=(0.01, 100.0)),
    _p("arm_inertia_scale", 1.0, "true arm inertia Jarm / nominal", range=(0.01, 100.0)),
    _p("damping_scale", 1.0, "true viscous damping Beq / nominal", range=(0.01, 100.0)),
    _p("initial_state", [0.0, 0.0, 0.0, 0.0], "[theta, alpha, theta_dot, alpha_dot] at start, rad and rad/s"),
    _p("duration", 0.0, "stop stepping after this much simulated time, s (0: run until stopped)", range=(0.0, 1e7)),
    _EXECUTOR_SPEC,
    _PRIORITY_SPEC,
)

CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    _p("rate_hz", 1000.0, "control rate, Hz; the sample time Ts = 1/rate_hz", range=(1.0, 20000.0)),
    _p("k", 5.0, "sliding-surface pole, 1/s (> 0; safe: <= 0.1/Ts, 100 at 1 kHz)", live=True, range=(1e-6, 20000.0)),
    _p(
        "tau",
        0.01,
        "UDE filter time constant, s (safe: >= 5 Ts, 5 ms at 1 kHz; the discrete UDE diverges from Ts/2)",
        live=True,
        range=(5e-5, 100.0),
    ),
    _p(
        "trigger",
        "measurement",
        "'measurement': one control step per new joint_states (lowest latency); "
        "'timer': a timer at rate_hz on the latest joint_states",
    ),
    _p("reference_model", "paper", "reference model preset: 'paper' (eq. 39, tip-rate command) or 'unit_dc'"),
    _p("command_shape", "step", "u_m(t): 'step', 'square' or 'sine'", live=True),
    _p("command_amplitude", 1.0, "u_m amplitude", live=True, range=(-100.0, 100.0)),
    _p("command_period", 10.0, "u_m period for square and sine, s", live=True, range=(1e-3, 1e6)),
    _p(
        "velocity_source",
        "filter",
        "'filter': filtered derivative of the encoder positions; "
        "'message': the velocities in joint_states (plant with publish_velocities)",
    ),
    _p(
        "filter_cutoffs_hz",
        list(DEFAULT_CUTOFFS_HZ),
        "[servo, arm] cut-offs of the filtered derivative, Hz (Quanser's own 50/25 make this loop limit-cycle)",
    ),
    _p("filter_damping", 0.9, "damping ratio of the filtered derivative", range=(0.1, 5.0)),
    _p(
        "measurement_timeout",
        0.05,
        "no good joint_states for this long -> 0 V and a warning, s",
        live=True,
        range=(0.001, 10.0),
    ),
    _QOS_SPEC,
    _p("lockstep", False, "run on the plant's simulated time, one step per measurement"),
    _p(
        "voltage_limit",
        10.0,
        "amplifier limit, V: the command is clipped to +/- this (the plant's voltage_limit)",
        live=True,
        range=(0.1, 24.0),
    ),
    _p(
        "anti_windup",
        "back_calculation",
        "while the command is clipped: 'back_calculation' (zeta corrected by the clipped excess: no wind-up), "
        "'integral' (only the integral of sigma frozen), 'conditional' (zeta and the integral frozen) or 'none'",
    ),
    _p(
        "internals_batch",
        10,
        "controller/internals carries this many control steps per message (rows of the layout): at 1 kHz, 10 "
        "saves the controller and the recorder a message send and receive per step",
        range=(1, 1000),
    ),
    _EXECUTOR_SPEC,
    _PRIORITY_SPEC,
)

RECORDER_PARAMS: tuple[ParamSpec, ...] = (
    _p("output", "", "bag directory to create (empty: flexjoint_YYYYmmdd_HHMMSS in the working directory)"),
    _p(
        "topics",
        [
            "controller/internals",
            "plant/state",
            "plant/diagnostics",
            "reference",
            "/parameter_events",
        ],
        "topics to record; the batched controller/internals and plant/state hold every sample of the loop. Add "
        "joint_states and motor_voltage for the raw 1 kHz streams (each costs the recorder about a tenth of a core "
        "and its publisher a second reader)",
    ),
    _p(
        "chunk_size",
        1 << 20,
        "MCAP chunk size, bytes (at most 1 MiB, rosbags' own): a chunk is flushed to disk, and survives a kill, "
        "once full or flush_period old",
        range=(1024, 1 << 20),
    ),
    _p("flush_period", 1.0, "close and flush the open chunk at least this often, s", range=(0.01, 3600.0)),
    _p("compression", "none", "MCAP chunk compression: 'none' or 'zstd'"),
)

NODE_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "plant": PLANT_PARAMS,
    "controller": CONTROLLER_PARAMS,
    "recorder": RECORDER_PARAMS,
}

# Parameters rclpy itself declares on every node.
_ROS_OWN = {"use_sim_time", "start_type_description_service"}


def _values(specs: tuple[ParamSpec, ...], given: Mapping[str, Any]) -> dict[str, Any]:
    known = {s.name: s for s in specs}
    unknown = sorted(set(given) - set(known) - _ROS_OWN)
    if unknown:
        msg = f"unknown parameter(s) {unknown}; known: {sorted(known)}"
        raise ParameterError(msg)
    out = {s.name: s.default for s in specs}
    for name, value in given.items():
        if name in _ROS_OWN:
            continue
        spec = known[name]
        spec.check_type(value)
        if spec.range is not None and isinstance(value, (int, float)):
            lo, hi = spec.range
            if not (lo <= value <= hi):
                msg = f"{name}={value!r} is outside its range [{lo:g}, {hi:g}]"
                raise ParameterError(msg)
        out[name] = value
    return out


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        msg = f"{name}={value!r} is not one of {list(choices)}"
        raise ParameterError(msg)


def _check_loop(*, rate_hz: float, timeout_name: str, timeout: float, qos: str, lockstep: bool) -> None:
    """The rules the plant and the controller share: a timeout of at least one
    sample, a known QoS, and reliable topics in lockstep."""
    if timeout < 1.0 / rate_hz:
        msg = f"{timeout_name}={timeout:g} s is shorter than one sample ({1 / rate_hz:g} s)"
        raise ParameterError(msg)
    _check_choice("qos_reliability", qos, ("reliable", "best_effort"))
    if lockstep and qos != "reliable":
        msg = "lockstep needs qos_reliability 'reliable': a lost command would stop simulated time"
        raise ParameterError(msg)


@dataclass(frozen=True)
class PlantConfig:
    """Validated plant-node parameters."""

    rate_hz: float
    lockstep: bool
    publish_velocities: bool
    qos_reliability: str
    wait_for_controller: bool
    wait_for_subscribers: int
    wait_for_start: bool
    publish_true_state: bool
    state_batch: int
    voltage_limit: float
    counts_per_rev: int
    command_timeout: float
    disturbance_amplitude: float
    disturbance_frequency_hz: float
    uncertainty: float
    stiffness_scale: float
    arm_inertia_scale: float
    damping_scale: float
    initial_state: list[float]
    duration: float
    executor: str
    realtime_priority: int

    def __post_init__(self) -> None:
        _check_choice("executor", self.executor, EXECUTORS)
        if len(self.initial_state) != 4 or not all(math.isfinite(v) for v in self.initial_state):
            msg = (
                f"initial_state must be 4 finite numbers [theta, alpha, theta_dot, alpha_dot], got {self.initial_state}"
            )
            raise ParameterError(msg)
        _check_loop(
            rate_hz=self.rate_hz,
            timeout_name="command_timeout",
            timeout=self.command_timeout,
            qos=self.qos_reliability,
            lockstep=self.lockstep,
        )
        self.true_params  # noqa: B018 - validates the scaled parameters
        self.disturbance  # noqa: B018

    @classmethod
    def from_params(cls, given: Mapping[str, Any]) -> PlantConfig:
        return cls(**_values(PLANT_PARAMS, given))

    @property
    def sample_time(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def true_params(self) -> QuanserParams:
        return QuanserParams().scaled(Ks=self.stiffness_scale, Jarm=self.arm_inertia_scale, Beq=self.damping_scale)

    @property
    def disturbance(self) -> Disturbance:
        return Disturbance(self.disturbance_amplitude, self.disturbance_frequency_hz)


#: The gains the physical loop (encoders, velocity filter, +/-10 V limit, 40 %
#: uncertainty) tolerates, as multiples of the sample time, from the k x tau map
#: of `benchmarks/bench_gains.py` at Ts = 1 ms: every gain inside tracks with no
#: time at the limit; outside, (k, tau) = (50, 3 ms), (200, 5 ms), (500, 10 ms)
#: and every tau <= 2 ms ring into the limit from encoder quantisation.
SAFE_K_TS = 0.1  # k <= 0.1 / Ts
SAFE_TAU_TS = 5.0  # tau >= 5 Ts


def safe_gain_ranges(sample_time: float) -> dict[str, tuple[float, float]]:
    """The documented live ranges of k (1/s) and tau (s) at ``sample_time``."""
    return {"k": (1e-6, SAFE_K_TS / sample_time), "tau": (SAFE_TAU_TS * sample_time, 100.0)}


def _check_safe_gains(k: float, tau: float, sample_time: float) -> None:
    (_, k_max), (tau_min, _) = safe_gain_ranges(sample_time).values()
    if k > k_max * (1 + 1e-12):
        msg = (
            f"k={k:g} 1/s is above the safe {k_max:g} 1/s (0.1/Ts): stable in theory, but with the encoders' "
            "quantisation and the velocity filter the loop rings into the voltage limit (README: gains)"
        )
        raise ParameterError(msg)
    if tau < tau_min * (1 - 1e-12):
        msg = (
            f"tau={tau:g} s is below the safe {tau_min:g} s (5 Ts): with the encoders' quantisation the UDE "
            "drives the voltage into its limit (README: gains)"
        )
        raise ParameterError(msg)


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller-node parameters (``gains`` carries k, tau and Ts)."""

    rate_hz: float
    k: float
    tau: float
    trigger: str
    reference_model: str
    command_shape: str
    command_amplitude: float
    command_period: float
    velocity_source: str
    filter_cutoffs_hz: list[float]
    filter_damping: float
    measurement_timeout: float
    qos_reliability: str
    lockstep: bool
    voltage_limit: float
    anti_windup: str
    internals_batch: int
    executor: str
    realtime_priority: int

    def __post_init__(self) -> None:
        _check_choice("executor", self.executor, EXECUTORS)
        _check_choice("anti_windup", self.anti_windup, ANTI_WINDUP)
        self.gains  # noqa: B018 - the core's own validator for k and tau (stability)
        _check_safe_gains(self.k, self.tau, self.sample_time)
        self.command  # noqa: B018
        reference_preset(self.reference_model)
        _check_choice("trigger", self.trigger, ("measurement", "timer"))
        _check_choice("velocity_source", self.velocity_source, ("filter", "message"))
        if len(self.filter_cutoffs_hz) != 2:
            msg = f"filter_cutoffs_hz must be [servo, arm], got {self.filter_cutoffs_hz}"
            raise ParameterError(msg)
        check_filter(self.filter_cutoffs_hz, sample_time=self.sample_time, damping=self.filter_damping)
        _check_loop(
            rate_hz=self.rate_hz,
            timeout_name="measurement_timeout",
            timeout=self.measurement_timeout,
            qos=self.qos_reliability,
            lockstep=self.lockstep,
        )

    @classmethod
    def from_params(cls, given: Mapping[str, Any]) -> ControllerConfig:
        return cls(**_values(CONTROLLER_PARAMS, given))

    @property
    def sample_time(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def gains(self) -> Gains:
        return Gains(self.k, self.tau, self.sample_time)

    @property
    def command(self) -> Command:
        _check_choice("command_shape", self.command_shape, COMMAND_SHAPES)
        return Command(self.command_shape, self.command_amplitude, self.command_period)


@dataclass(frozen=True)
class RecorderConfig:
    output: str
    topics: list[str]
    chunk_size: int
    flush_period: float
    compression: str

    def __post_init__(self) -> None:
        _check_choice("compression", self.compression, ("none", "zstd"))
        if not self.topics:
            msg = "topics must name at least one topic"
            raise ParameterError(msg)

    @classmethod
    def from_params(cls, given: Mapping[str, Any]) -> RecorderConfig:
        return cls(**_values(RECORDER_PARAMS, given))


CONFIGS: dict[str, Any] = {"plant": PlantConfig, "controller": ControllerConfig, "recorder": RecorderConfig}


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read and check a ``ros__parameters`` YAML file for the package's nodes.

    Returns ``{node: {parameter: value}}`` for the nodes the file names. Raises
    :class:`ConfigError` naming the file, the node, the key and the rule.
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        msg = f"{path}: no such parameters file"
        raise ConfigError(msg) from None
    except OSError as exc:
        msg = f"{path}: cannot read: {exc.strerror}"
        raise ConfigError(msg) from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        msg = f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}"
        raise ConfigError(msg) from None
    if not isinstance(doc, dict):
        msg = f"{path}: expected a mapping of node names to {{ros__parameters: ...}}, got {type(doc).__name__}"
        raise ConfigError(msg)
    out: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        name = str(node).lstrip("/")
        if name not in NODE_PARAMS:
            msg = f"{path}: unknown node {node!r}; this package's nodes are {sorted(NODE_PARAMS)}"
            raise ConfigError(msg)
        if (
            not isinstance(body, dict)
            or set(body) != {"ros__parameters"}
            or not isinstance(body["ros__parameters"], dict)
        ):
            msg = f"{path}: {node}: expected exactly one key 'ros__parameters' holding a mapping"
            raise ConfigError(msg)
        values = body["ros__parameters"]
        try:
            CONFIGS[name].from_params(values)
        except ParameterError as exc:
            msg = f"{path}: {name}: {exc}"
            raise ConfigError(msg) from None
        out[name] = dict(values)
    return out
