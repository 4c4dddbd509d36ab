"""The nodes' ROS parameters, declared once: name, default (its type), meaning, range, live or not.

The nodes declare their parameters from these tuples, ``config/flexjoint.yaml``
lists them with their defaults (a test keeps the two in step), and
:mod:`.configs` validates values against them. Nothing here imports ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexjoint_ros.core.filters import DEFAULT_CUTOFFS_HZ
from flexjoint_ros.core.validate import short
from flexjoint_ros.errors import ParameterError

__all__ = [
    "CONTROLLER_PARAMS",
    "EXECUTORS",
    "HARDWARE_PARAMS",
    "LIVE_PARAMS",
    "NODE_PARAMS",
    "PLANT_PARAMS",
    "RECORDER_PARAMS",
    "UNITLESS",
    "UNITS",
    "ParamSpec",
]

Value = bool | int | float | str | list

EXECUTORS = ("events", "single_threaded")

#: Each numeric parameter's unit, by name (a name means the same on every node). A number without
#: an entry here is a count, a ratio or an index: ``test_params`` names any numeric parameter
#: missing from this table or from :data:`UNITLESS`, so that a new one gets its unit written down.
UNITS: dict[str, str] = {
    "rate_hz": "Hz",
    "stall_timeout": "s",
    "voltage_limit": "V",
    "counts_per_rev": "counts/rev",
    "command_timeout": "s",
    "disturbance_amplitude": "V",
    "disturbance_frequency_hz": "Hz",
    "initial_state": "rad, rad, rad/s, rad/s",
    "duration": "s",
    "k": "1/s",
    "tau": "s",
    "reference_poles": "rad/s, 1, rad/s, rad/s",
    "feedback_poles": "rad/s, 1, rad/s, rad/s",
    "command_amplitude": "rad (rad/s for a ramp)",
    "command_period": "s",
    "observer_disturbance_rate": "V/sqrt(s)",
    "filter_cutoffs_hz": "Hz",
    "measurement_timeout": "s",
    "detune_age": "s",
    "chunk_size": "bytes",
    "flush_period": "s",
    "fake_disturbance": "V",
    "theta_limit": "rad",
    "alpha_limit": "rad",
    "watchdog_timeout": "s",
    "state_batch": "samples/message",
    "internals_batch": "steps/message",
    "backlog": "messages",
}
#: The numeric parameters that are counts, ratios, indices or signs.
UNITLESS = frozenset(
    {
        "real_time_factor",
        "wait_for_subscribers",
        "uncertainty",
        "stiffness_scale",
        "arm_inertia_scale",
        "damping_scale",
        "link_damping",
        "realtime_priority",
        "filter_damping",
        "lqr_q",
        "lqr_r",
        "port",
        "encoder_channels",
        "analog_channel",
        "theta_sign",
        "alpha_sign",
        "voltage_sign",
    }
)


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter's), meaning."""

    name: str
    default: Value
    description: str
    read_only: bool = True
    range: tuple[float, float] | None = None

    @property
    def unit(self) -> str:
        """The value's unit, from :data:`UNITS` ("" for a count, a ratio or a name)."""
        return UNITS.get(self.name, "")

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
        if d and isinstance(d[0], int) and not isinstance(d[0], bool):
            return "integer array"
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
            "integer array": isinstance(value, list)
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value),
        }[t]
        if ok:
            return
        hint = ""
        if t == "double" and isinstance(value, int) and not isinstance(value, bool):
            hint = f" (write {value}.0: ROS 2 does not turn an integer into a double)"
        if t == "double array" and isinstance(value, list):
            hint = " (write every element with a decimal point, e.g. [100.0, 50.0])"
        msg = f"{self.name} must be a {t}, got {short(value)}{hint}"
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

_EXCLUSIVE_SPEC = _p(
    "exclusive_command",
    True,
    "with more than one publisher on the loop topic this node reads (the plant: motor_voltage, the controller: "
    "joint_states), report it and hold 0 V until one is left; false: only report it",
    live=True,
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

_JOINT_NAMES_SPEC = _p(
    "joint_names",
    ["servo", "arm"],
    "[theta, alpha] joint names in joint_states (the plant publishes them in this order; the controller finds "
    "them by name in any order, ignoring other joints), e.g. a ros2_control joint_state_broadcaster's names",
)

PLANT_PARAMS: tuple[ParamSpec, ...] = (
    _p("rate_hz", 1000.0, "simulation and encoder sample rate, Hz", range=(1.0, 20000.0)),
    _p(
        "lockstep",
        False,
        "drive simulated time: advance one sample per command, publishing /clock while something subscribes",
    ),
    _p(
        "real_time_factor",
        1.0,
        "lockstep: simulated seconds per wall-clock second (1: paced to the wall clock, for a person watching; "
        "0: as fast as the loop can go); free-running ignores it",
        range=(0.0, 1000.0),
    ),
    _p(
        "stall_timeout",
        1.0,
        "lockstep: no command for this long (wall clock) -> the controller is reported missing (simulated time "
        "stands still until it is back), s",
        live=True,
        range=(0.01, 3600.0),
    ),
    _JOINT_NAMES_SPEC,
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
        "start once this many nodes read joint_states (each reader matched) and motor_voltage has as many "
        "subscribers (2 with a recorder)",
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
        20,
        "plant/state carries this many samples per message (rows of its layout): at 1 kHz, 20 saves the plant, "
        "a recorder and a live view a message send and receive per sample",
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
    _p(
        "link_damping",
        0.0,
        "the link's own viscous damping B_arm between hub and arm, N*m*s/rad (0: none, as the paper and Quanser's "
        "config_rotflex.m; the controller's model has none); the arm's damping ratio is B_arm / (2 sqrt(Ks Jarm))",
        range=(0.0, 1.0),
    ),
    _p("initial_state", [0.0, 0.0, 0.0, 0.0], "[theta, alpha, theta_dot, alpha_dot] at start, rad and rad/s"),
    _p("duration", 0.0, "stop stepping after this much simulated time, s (0: run until stopped)", range=(0.0, 1e7)),
    _EXCLUSIVE_SPEC,
    _EXECUTOR_SPEC,
    _PRIORITY_SPEC,
)

CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    _p("rate_hz", 1000.0, "control rate, Hz; the sample time Ts = 1/rate_hz", range=(1.0, 20000.0)),
    _JOINT_NAMES_SPEC,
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
        "'timer': a timer at rate_hz -- lockstep: on simulated time (/clock), each step on the sample of its "
        "instant (the same results); free-running: on the wall clock, on the latest joint_states",
    ),
    _p(
        "reference_model",
        "unit_dc",
        "the closed loop the law makes the plant follow: 'unit_dc' (y_m settles at u_m, a tip-angle set-point, "
        "in about 2.3 s), 'paper' (eq. 39, which integrates u_m: the paper's ramp), 'courseware' (unit DC, the "
        "state feedback's default poles 20, 0.6, 30, 40) or 'poles' (unit DC, reference_poles); changed "
        "bumplessly while running (the model's state is carried over)",
        live=True,
    ),
    _p(
        "reference_poles",
        [20.0, 0.6, 30.0, 40.0],
        "reference_model 'poles': [wn rad/s, zeta, p3 rad/s, p4 rad/s], the pair -zeta wn +/- j wn sqrt(1 - zeta^2) "
        "(zeta in (0, 1]) and -p3, -p4, as feedback_poles; a unit-DC model that the sampled loop can follow",
        live=True,
    ),
    _p("command_shape", "square", "u_m(t): 'step', 'square', 'sine' or 'ramp' (amplitude per second)", live=True),
    _p("command_amplitude", 0.35, "u_m amplitude (rad with unit_dc: 0.35 = 20 deg)", live=True, range=(-100.0, 100.0)),
    _p("command_period", 5.0, "u_m period for square and sine, s", live=True, range=(1e-3, 1e6)),
    _p(
        "velocity_source",
        "filter",
        "'filter': filtered derivative of the encoder positions; "
        "'message': the velocities in joint_states (plant with publish_velocities); "
        "'observer': a Kalman observer on the nominal model with an input-disturbance state, driven by the "
        "voltage sent, predicting each sample to when its command lands (free-running: from its stamp's age)",
    ),
    _p(
        "applied_from_effort",
        True,
        "free-running: the servo's effort in joint_states is the voltage the plant applied (the package's "
        "plant and hardware nodes say it): until it reports one other than 0 V after a start or a "
        "re-initialisation, none of the commands has reached the motor, and the law starts afresh at each "
        "sample; false for a plant whose effort means something else",
    ),
    _p(
        "detune_age",
        0.001,
        "free-running, velocity_source 'filter': samples whose typical age (the median of the last 64) is past "
        "this detune the law, tau doubled per doubling of the age (at most 8 times) and k doubled, until it has "
        "been below 0.7 of it for 1 s: a round trip of 2 x 2 ms ran the paper's gains away; so does more than "
        "half of the samples never coming (a plant standing still); 0: never",
        range=(0.0, 1.0),
    ),
    _p(
        "observer_disturbance_rate",
        10.0,
        "velocity_source 'observer': the input disturbance's random-walk intensity, V/sqrt(s) (larger: a faster, "
        "noisier estimate)",
        range=(0.1, 1e4),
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
        "law",
        "ude_smc",
        "the control law: 'ude_smc' (the paper's sliding mode with the UDE), 'smc' (the same without the UDE) "
        "or 'state_feedback' (the Quanser courseware's full-state feedback, its poles); switched bumplessly "
        "while running",
        live=True,
    ),
    _p(
        "feedback_design",
        "poles",
        "law state_feedback: its gain by 'poles' (feedback_poles) or 'lqr' (lqr_q, lqr_r), on the nominal model",
        live=True,
    ),
    _p(
        "feedback_poles",
        [20.0, 0.6, 30.0, 40.0],
        "law state_feedback, design poles: [wn rad/s, zeta, p3 rad/s, p4 rad/s]: the pair -zeta wn +/- j wn "
        "sqrt(1 - zeta^2) and the poles -p3, -p4 (the Quanser courseware's: 20, 0.6, 30, 40)",
        live=True,
    ),
    _p(
        "lqr_q",
        [200.0, 300.0, 0.0, 0.0],
        "law state_feedback, design lqr: the diagonal of Q on [theta, alpha, theta_dot, alpha_dot] (an example "
        "weighting, not the courseware's)",
        live=True,
    ),
    _p("lqr_r", 1.0, "law state_feedback, design lqr: R, the weight of u^2", live=True, range=(1e-9, 1e9)),
    _p(
        "anti_windup",
        "back_calculation",
        "while the command is clipped: 'back_calculation' (zeta corrected by the clipped excess: no wind-up), "
        "'integral' (only the integral of sigma frozen), 'conditional' (zeta and the integral frozen) or 'none'",
    ),
    _p(
        "internals_batch",
        20,
        "controller/internals carries this many control steps per message (rows of the layout): at 1 kHz, 20 "
        "saves the controller, the recorder and a live view a message send and receive per step",
        range=(1, 1000),
    ),
    _EXCLUSIVE_SPEC,
    _EXECUTOR_SPEC,
    _PRIORITY_SPEC,
)

RECORDER_PARAMS: tuple[ParamSpec, ...] = (
    _p("output", "", "bag directory to create (empty: flexjoint_YYYYmmdd_HHMMSS in the working directory)"),
    _p(
        "topics",
        [
            "joint_states",
            "motor_voltage",
            "controller/internals",
            "plant/state",
            "/diagnostics",
            "reference",
            "/parameter_events",
        ],
        "topics to record: the loop's own joint_states (sensor_msgs/JointState) and motor_voltage "
        "(std_msgs/Float64), every message, for Foxglove, PlotJuggler and ros2 bag; the batched "
        "controller/internals and plant/state (every sample of the controller and the true plant); /diagnostics",
    ),
    _p(
        "optional_topics",
        ["reference", "/parameter_events"],
        "of topics, those that are recorded when somebody publishes them, and whose absence is not a warning",
    ),
    _p(
        "chunk_size",
        1 << 20,
        "MCAP chunk size, bytes (at most 1 MiB, rosbags' own): a chunk is flushed to disk, and survives a kill, "
        "once full or flush_period old",
        range=(1024, 1 << 20),
    ),
    # 0.25 s: composed with the loop, a chunk of its 4000 messages a second closes in 0.3-0.8 ms, within a
    # sample's slack (1 s chunks took 1.1-1.9 ms on the loop's thread and made the next samples late)
    _p("flush_period", 0.25, "close and flush the open chunk at least this often, s", range=(0.01, 3600.0)),
    _p("compression", "none", "MCAP chunk compression: 'none' or 'zstd'"),
)

LIVE_PARAMS: tuple[ParamSpec, ...] = (
    _p("host", "127.0.0.1", "address the Foxglove WebSocket server listens on (127.0.0.1: this machine only)"),
    _p("port", 8765, "its port (0: any free port, said in the log and on /diagnostics)", range=(0, 65535)),
    _p(
        "rate_hz",
        50.0,
        "samples per second streamed of the 1 kHz loop (a browser plots this)",
        range=(1.0, 1000.0),
    ),
    _p(
        "backlog",
        1024,
        "messages queued per client; a slow or vanished client loses the oldest, never slows the node",
        range=(16, 1_000_000),
    ),
)

HARDWARE_PARAMS: tuple[ParamSpec, ...] = (
    _p(
        "card_type",
        "q2_usb",
        "the data-acquisition board: a Quanser card type for quanser.hardware (q2_usb, q8_usb, qpid_e, "
        "qube_servo2_usb, qube_servo3_usb) or 'fake' (the package's stand-in board, with the exact plant behind it)",
    ),
    _p("card_id", "0", "the board's identifier, as Quanser's HIL.open takes it ('0' for the first board)"),
    _p(
        "fake_disturbance",
        2.0,
        "card_type 'fake': the amplitude of the stand-in rig's input disturbance, V (the shipped plant's 2 sin t; "
        "0: a quiet rig); it acts from the sample clock's start",
        range=(0.0, 10.0),
    ),
    _JOINT_NAMES_SPEC,
    _p("encoder_channels", [0, 1], "encoder channels [servo theta, link alpha] (Quanser's q_srv02_rotflex: 0, 1)"),
    _p("analog_channel", 0, "analog output channel to the amplifier (q_srv02_rotflex: 0)", range=(0, 63)),
    _p(
        "counts_per_rev",
        [4096, 4096],
        "encoder counts per revolution [theta, alpha] in quadrature (4096; 8192 for the high-resolution option)",
    ),
    _p(
        "theta_sign",
        1,
        "+1 or -1: the servo angle is theta_sign x its encoder's counts (confirm on the bench: flexjoint rig-check)",
    ),
    _p(
        "alpha_sign",
        -1,
        "+1 or -1: the link angle is alpha_sign x its encoder's counts (q_srv02_rotflex: -1, 'Rotflex Dir Adj')",
    ),
    _p(
        "voltage_sign",
        -1,
        "+1 or -1: the DAC gets voltage_sign x the command (q_srv02_rotflex: -1, 'Direction Convention'; a positive "
        "DAC voltage turns the servo's encoder negative)",
    ),
    _p(
        "voltage_limit", 10.0, "amplifier command limit, V: beyond it clipped and counted", live=True, range=(0.1, 10.0)
    ),
    _p(
        "theta_limit",
        math.pi / 2,
        "|theta| past this, rad (the courseware's 90 deg): 0 V latched until ~/clear_fault or a restart",
        range=(0.01, 2 * math.pi),
    ),
    _p(
        "alpha_limit",
        math.pi / 2,
        "|alpha| past this, rad (the courseware's 90 deg): 0 V latched until ~/clear_fault or a restart",
        range=(0.01, math.pi),
    ),
    _p(
        "command_timeout",
        0.05,
        "no command for this long -> 0 V (checked at every sample), s",
        live=True,
        range=(0.001, 10.0),
    ),
    _p(
        "watchdog_timeout",
        0.1,
        "the board's own watchdog, s: not reloaded for this long (the loop stopped), the board sets 0 V by itself "
        "and refuses I/O; the node then stops",
        range=(0.002, 10.0),
    ),
    _p("rate_hz", 1000.0, "the board's sample clock (HARDWARE_CLOCK_0), Hz", range=(1.0, 20000.0)),
    _p("duration", 0.0, "stop after this long, s (0: run until stopped)", range=(0.0, 1e7)),
    _p(
        "wait_for_start",
        False,
        "start the board's sample clock (and its watchdog) only at a message on plant/start (flexjoint run sends "
        "it once the recorder reads every topic); meanwhile 0 V",
    ),
    _p("publish_true_state", True, "publish plant/state: the encoders' angles, their differences, the voltage"),
    _p("state_batch", 20, "plant/state samples per message", range=(1, 1000)),
    _QOS_SPEC,
    _EXCLUSIVE_SPEC,
    _EXECUTOR_SPEC,
    _PRIORITY_SPEC,
)

NODE_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "plant": PLANT_PARAMS,
    "controller": CONTROLLER_PARAMS,
    "recorder": RECORDER_PARAMS,
    "live": LIVE_PARAMS,
    "hardware": HARDWARE_PARAMS,
}
