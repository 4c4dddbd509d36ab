"""One validator per parameter set: a frozen dataclass per node.

:class:`PlantConfig`, :class:`ControllerConfig` and :class:`RecorderConfig`
check a node's values -- at start, in the node's on-set-parameters callback,
and for a YAML file before anything starts -- and name the parameter and the
rule they break. Nothing here imports ROS.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flexjoint_ros.core.command import COMMAND_SHAPES, Command
from flexjoint_ros.core.controller import ANTI_WINDUP, Gains
from flexjoint_ros.core.filters import check_filter
from flexjoint_ros.core.model import (
    REFERENCE_PRESETS,
    QuanserParams,
    ReferenceModel,
    check_reference_sampling,
    phase_model,
    physical_matrices,
    physical_state_space,
    reference_preset,
    unit_dc_reference,
)
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.core.sampled import LAWS, SampledScenario, check_followable
from flexjoint_ros.core.statefeedback import design_poles, lqr_gain, place_gain
from flexjoint_ros.core.validate import closest, short
from flexjoint_ros.errors import ParameterError
from flexjoint_ros.parameters.schema import (
    CONTROLLER_PARAMS,
    EXECUTORS,
    HARDWARE_PARAMS,
    LIVE_PARAMS,
    PLANT_PARAMS,
    RECORDER_PARAMS,
    ParamSpec,
)

__all__ = [
    "CONFIGS",
    "ROS_OWN",
    "ControllerConfig",
    "HardwareConfig",
    "LiveConfig",
    "PlantConfig",
    "RecorderConfig",
    "gain_descriptors",
    "offline_scenario",
    "safe_gain_ranges",
]

#: where the controller's velocities come from (velocity_source)
VELOCITY_SOURCES = ("filter", "message", "observer")


#: Parameters rclpy itself declares on every node (``ros2 param dump`` writes them).
ROS_OWN = frozenset({"use_sim_time", "start_type_description_service"})


def is_ros_own(name: str) -> bool:
    """A parameter rclpy declares on every node (or ``qos_overrides``), not the package's."""
    return name in ROS_OWN or name.startswith("qos_overrides.")


_RATE_DEPENDENT = {"k", "tau"}


def _values(specs: tuple[ParamSpec, ...], given: Mapping[str, Any]) -> dict[str, Any]:
    known = {s.name: s for s in specs}
    unknown = sorted(n for n in given if n not in known and not is_ros_own(n))
    if unknown:
        near = closest(unknown[0], known, cutoff=0.75)
        hint = f" (did you mean {near!r}?)" if near else ""
        msg = f"unknown parameter(s) {unknown}{hint}; known: {sorted(known)}"
        raise ParameterError(msg)
    out = {s.name: s.default for s in specs}
    for name, value in given.items():
        if name not in known:
            continue  # ROS's own
        spec = known[name]
        spec.check_type(value)
        # k and tau: their range depends on the rate, checked with it (ControllerConfig)
        if spec.range is not None and isinstance(value, (int, float)) and name not in _RATE_DEPENDENT:
            lo, hi = spec.range
            if not (lo <= value <= hi):
                msg = f"{name}={short(value)} is outside its range [{lo:.12g}, {hi:.12g}]"
                raise ParameterError(msg)
        out[name] = value
    return out


def check_joint_names(names: list[str]) -> None:
    """[theta, alpha]: two different, non-empty joint names."""
    if len(names) != 2 or len(set(names)) != 2 or not all(n.strip() for n in names):
        msg = f"joint_names must be two different names [theta, alpha], got {short(names)}"
        raise ParameterError(msg)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        msg = f"{name}={short(value)} is not one of {list(choices)}"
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
    real_time_factor: float
    stall_timeout: float
    joint_names: list[str]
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
    link_damping: float
    initial_state: list[float]
    duration: float
    exclusive_command: bool
    executor: str
    realtime_priority: int

    def __post_init__(self) -> None:
        _check_choice("executor", self.executor, EXECUTORS)
        check_joint_names(self.joint_names)
        if len(self.initial_state) != 4 or not all(math.isfinite(v) for v in self.initial_state):
            got = short(self.initial_state)
            msg = f"initial_state must be 4 finite numbers [theta, alpha, theta_dot, alpha_dot], got {got}"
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
        scaled = QuanserParams().scaled(Ks=self.stiffness_scale, Jarm=self.arm_inertia_scale, Beq=self.damping_scale)
        return dataclasses.replace(scaled, Barm=self.link_damping)

    @property
    def disturbance(self) -> Disturbance:
        return Disturbance(self.disturbance_amplitude, self.disturbance_frequency_hz)

    def simulator(self, *, substeps: int = 1) -> PlantSimulator:
        """The true plant these parameters describe, at rest at ``initial_state``."""
        A, B = physical_matrices(self.true_params, self.uncertainty)
        return PlantSimulator(
            A,
            B,
            sample_time=self.sample_time,
            substeps=substeps,
            voltage_limit=self.voltage_limit,
            disturbance=self.disturbance,
            counts_per_rev=self.counts_per_rev,
            x0=self.initial_state,
        )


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


def gain_descriptors(cfg: ControllerConfig) -> dict[str, tuple[tuple[float, float], str]]:
    """k and tau ranges at a controller's (read-only) rate, with the reason: its parameter descriptors."""
    r, ts = safe_gain_ranges(cfg.sample_time), cfg.sample_time
    return {
        "k": (r["k"], f"k <= 0.1/Ts = {0.1 / ts:g} 1/s: beyond it encoder quantisation rings the loop into the limit"),
        "tau": (r["tau"], f"tau >= 5 Ts = {5 * ts:g} s: below it encoder quantisation drives the UDE into the limit"),
    }


def _check_safe_gains(k: float, tau: float, sample_time: float) -> None:
    """k and tau within their ranges at this rate, one message form for every way out."""
    ranges = safe_gain_ranges(sample_time)
    rate = f"{1.0 / sample_time:g} Hz"
    why = {
        "k": "above 0.1/Ts, the encoders' quantisation and the velocity filter ring the loop into the voltage limit",
        "tau": "below 5 Ts, the encoders' quantisation drives the UDE into the voltage limit",
    }
    for name, value, unit in (("k", k, " 1/s"), ("tau", tau, " s")):
        lo, hi = ranges[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            msg = f"{name} must be a finite number, got {short(value)}"
            raise ParameterError(msg)
        if not (lo * (1 - 1e-12) <= value <= hi * (1 + 1e-12)):
            # the safe edge (k high, tau low) has a reason; the other ends are plain bounds
            at_safe_edge = value > hi if name == "k" else 0 < value < lo
            edge = f": {why[name]}" if at_safe_edge else ""
            where = "docs/explanation/safety.md#gains-that-are-safe"  # the map behind these ranges
            msg = f"{name}={value:g}{unit} is outside its range [{lo:g}, {hi:g}]{unit} at {rate}{edge} ({where})"
            raise ParameterError(msg)


@functools.lru_cache(maxsize=32)
def _feedback_gain(
    design: str, poles: tuple[float, ...], q: tuple[float, ...], r: float
) -> tuple[float, float, float, float]:
    """K for a design, kept: every parameter set builds a config, which checks its design (a
    pole placement or a Riccati solution, about 0.4 ms), and the design rarely changes."""
    A, B = physical_state_space(QuanserParams())
    try:
        if design == "lqr":
            if len(q) != 4:
                msg = f"lqr_q needs 4 values (the diagonal of Q), got {list(q)}"
                raise ParameterError(msg)
            K = lqr_gain(A, B, q, r)
        else:
            K = place_gain(A, B, design_poles(poles))
    except ParameterError as exc:
        head = "lqr_q, lqr_r" if design == "lqr" else "feedback_poles"
        msg = str(exc) if str(exc).startswith(head) else f"{head}: {exc}"  # design_poles names it already
        raise ParameterError(msg) from None
    return (float(K[0]), float(K[1]), float(K[2]), float(K[3]))


#: The reference_model parameter's values: the presets, and 'poles' (from reference_poles).
REFERENCE_MODELS = (*REFERENCE_PRESETS, "poles")


@functools.lru_cache(maxsize=32)
def _reference(
    model: str, poles: tuple[float, ...], gains: Gains, cutoffs: tuple[float, ...], damping: float
) -> ReferenceModel:
    """The model ``model`` names. ``poles`` are checked whichever it is (a live switch to 'poles'
    must not fail on them): against the sample time, and by the loop itself
    (:func:`check_followable`, 6 ms, kept). The presets are the package's own designs."""
    assert gains.sample_time is not None
    built = unit_dc_reference(poles, "poles")
    check_reference_sampling(built, gains.sample_time)
    try:
        check_followable(built, gains, cutoffs_hz=(cutoffs[0], cutoffs[1]), filter_damping=damping)
    except ParameterError as exc:
        msg = f"reference_poles {list(poles)}: {exc}"
        raise ParameterError(msg) from None
    ref = built if model == "poles" else reference_preset(model)
    check_reference_sampling(ref, gains.sample_time)
    return ref


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller-node parameters (``gains`` carries k, tau and Ts)."""

    rate_hz: float
    joint_names: list[str]
    k: float
    tau: float
    trigger: str
    reference_model: str
    reference_poles: list[float]
    command_shape: str
    command_amplitude: float
    command_period: float
    velocity_source: str
    applied_from_effort: bool
    detune_age: float
    observer_disturbance_rate: float
    filter_cutoffs_hz: list[float]
    filter_damping: float
    measurement_timeout: float
    qos_reliability: str
    lockstep: bool
    voltage_limit: float
    law: str
    feedback_design: str
    feedback_poles: list[float]
    lqr_q: list[float]
    lqr_r: float
    anti_windup: str
    internals_batch: int
    exclusive_command: bool
    executor: str
    realtime_priority: int

    def __post_init__(self) -> None:
        _check_choice("executor", self.executor, EXECUTORS)
        _check_choice("anti_windup", self.anti_windup, ANTI_WINDUP)
        _check_choice("law", self.law, LAWS)
        _check_choice("feedback_design", self.feedback_design, ("poles", "lqr"))
        self.feedback_gain  # noqa: B018  (the design is checked whatever the law: a switch must not fail)
        check_joint_names(self.joint_names)
        _check_safe_gains(self.k, self.tau, self.sample_time)  # within them the core's Gains holds too
        self.command  # noqa: B018
        _check_choice("trigger", self.trigger, ("measurement", "timer"))
        _check_choice("velocity_source", self.velocity_source, VELOCITY_SOURCES)
        if len(self.filter_cutoffs_hz) != 2:
            msg = f"filter_cutoffs_hz must be [servo, arm], got {self.filter_cutoffs_hz}"
            raise ParameterError(msg)
        check_filter(self.filter_cutoffs_hz, sample_time=self.sample_time, damping=self.filter_damping)
        self.reference  # noqa: B018  (reference_poles are checked whatever the model: a switch must not fail)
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
    def feedback_gain(self) -> tuple[float, float, float, float]:
        """The state-feedback gain K on [theta, alpha, theta_dot, alpha_dot] these parameters design."""
        return _feedback_gain(self.feedback_design, tuple(self.feedback_poles), tuple(self.lqr_q), self.lqr_r)

    @property
    def reference(self) -> ReferenceModel:
        """The reference model these parameters name, checked against the sample time."""
        _check_choice("reference_model", self.reference_model, REFERENCE_MODELS)
        cutoffs = tuple(float(c) for c in self.filter_cutoffs_hz)
        return _reference(self.reference_model, tuple(self.reference_poles), self.gains, cutoffs, self.filter_damping)

    @property
    def command(self) -> Command:
        _check_choice("command_shape", self.command_shape, COMMAND_SHAPES)
        return Command(self.command_shape, self.command_amplitude, self.command_period)


@dataclass(frozen=True)
class RecorderConfig:
    output: str
    topics: list[str]
    optional_topics: list[str]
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


@dataclass(frozen=True)
class LiveConfig:
    host: str
    port: int
    rate_hz: float
    backlog: int

    def __post_init__(self) -> None:
        import ipaddress

        if self.host != "localhost":
            try:
                ipaddress.ip_address(self.host)
            except ValueError:
                msg = f"host must be an IP address (127.0.0.1: this machine only), got {short(self.host)}"
                raise ParameterError(msg) from None

    @classmethod
    def from_params(cls, given: Mapping[str, Any]) -> LiveConfig:
        return cls(**_values(LIVE_PARAMS, given))


@dataclass(frozen=True)
class HardwareConfig:
    """Validated hardware-node parameters."""

    card_type: str
    card_id: str
    fake_disturbance: float
    joint_names: list[str]
    encoder_channels: list[int]
    analog_channel: int
    counts_per_rev: list[int]
    theta_sign: int
    alpha_sign: int
    voltage_sign: int
    voltage_limit: float
    theta_limit: float
    alpha_limit: float
    command_timeout: float
    watchdog_timeout: float
    rate_hz: float
    duration: float
    wait_for_start: bool
    publish_true_state: bool
    state_batch: int
    qos_reliability: str
    exclusive_command: bool
    executor: str
    realtime_priority: int

    def __post_init__(self) -> None:
        _check_choice("executor", self.executor, EXECUTORS)
        check_joint_names(self.joint_names)
        if not self.card_type.strip():
            msg = "card_type must name a board: 'fake', or a Quanser card type such as q2_usb"
            raise ParameterError(msg)
        ch = self.encoder_channels
        if len(ch) != 2 or ch[0] == ch[1] or min(ch) < 0:
            msg = f"encoder_channels must be two different channels >= 0 [theta, alpha], got {short(ch)}"
            raise ParameterError(msg)
        if len(self.counts_per_rev) != 2 or min(self.counts_per_rev) < 4:
            cpr = self.counts_per_rev
            msg = f"counts_per_rev must be two counts >= 4 [theta, alpha] (4096 on the rotflex), got {cpr}"
            raise ParameterError(msg)
        for name in ("theta_sign", "alpha_sign", "voltage_sign"):
            if getattr(self, name) not in (1, -1):
                msg = f"{name} must be 1 or -1 (flexjoint rig-check finds it), got {getattr(self, name)!r}"
                raise ParameterError(msg)
        ts = self.sample_time
        if self.watchdog_timeout < 2 * ts:
            msg = f"watchdog_timeout={self.watchdog_timeout:g} s is shorter than two samples ({2 * ts:g} s)"
            raise ParameterError(msg)
        _check_loop(
            rate_hz=self.rate_hz,
            timeout_name="command_timeout",
            timeout=self.command_timeout,
            qos=self.qos_reliability,
            lockstep=False,
        )

    @classmethod
    def from_params(cls, given: Mapping[str, Any]) -> HardwareConfig:
        return cls(**_values(HARDWARE_PARAMS, given))

    def fake_plant(self, *, disturbance: float | None = None) -> PlantSimulator:
        """The joint behind the stand-in board (card_type fake): the simulated plant's defaults (40 %
        uncertainty, the paper's disturbance at ``fake_disturbance`` V, or ``disturbance``), stepped in
        sub-steps, its encoders the board's (no quantisation of its own)."""
        amp = self.fake_disturbance if disturbance is None else disturbance
        plant = PlantConfig.from_params({"rate_hz": self.rate_hz, "disturbance_amplitude": amp})
        sim = plant.simulator(substeps=10)
        sim.counts_per_rev = None
        return sim

    @property
    def sample_time(self) -> float:
        return 1.0 / self.rate_hz


CONFIGS: dict[str, Any] = {
    "plant": PlantConfig,
    "controller": ControllerConfig,
    "recorder": RecorderConfig,
    "live": LiveConfig,
    "hardware": HardwareConfig,
}


def offline_scenario(
    plant: PlantConfig,
    controller: ControllerConfig,
    *,
    duration: float,
    delay_steps: int = 0,
    gain_changes: tuple[tuple[float, Gains], ...] = (),
) -> SampledScenario:
    """The offline twin of a plant and a controller node with these parameters.

    ``delay_steps`` 0 is lockstep; a free-running loop applies each command
    about one sample later. The nodes' controller knows the nominal Quanser
    model, as :class:`ControllerNode` does.
    """
    if controller.velocity_source == "observer":
        msg = "velocity_source 'observer': the offline loop has the filtered derivative only (velocity_source 'filter')"
        raise ParameterError(msg)
    if plant.rate_hz != controller.rate_hz:
        msg = f"plant rate_hz {plant.rate_hz:g} and controller rate_hz {controller.rate_hz:g} differ"
        raise ParameterError(msg)
    if plant.voltage_limit != controller.voltage_limit:
        msg = (
            f"plant voltage_limit {plant.voltage_limit:g} V and controller voltage_limit "
            f"{controller.voltage_limit:g} V differ; the offline loop has one limit"
        )
        raise ParameterError(msg)
    x0 = plant.initial_state
    return SampledScenario(
        nominal=phase_model(QuanserParams()),
        reference=controller.reference,
        gains=controller.gains,
        duration=duration,
        true_params=plant.true_params,
        uncertainty=plant.uncertainty,
        disturbance=plant.disturbance,
        voltage_limit=plant.voltage_limit,
        counts_per_rev=plant.counts_per_rev,
        cutoffs_hz=(float(controller.filter_cutoffs_hz[0]), float(controller.filter_cutoffs_hz[1])),
        filter_damping=controller.filter_damping,
        delay_steps=delay_steps,
        gain_changes=gain_changes,
        x0=(float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3])),
        command=controller.command,
        anti_windup=controller.anti_windup,
        law=controller.law,
        feedback_gain=controller.feedback_gain if controller.law == "state_feedback" else None,
    )
