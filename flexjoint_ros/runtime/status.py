"""Each node's status, as ``diagnostic_msgs/DiagnosticStatus`` carries it: a level, a line, key-values.

The levels follow the ROS convention (what rqt_robot_monitor, Foxglove's
diagnostics panel and diagnostic_aggregator read on ``/diagnostics``):

* ``OK``;
* ``WARN``: the loop runs but not as it should -- real time not held, the
  watchdog holding 0 V, measurements ignored, a topic not yet recorded;
* ``ERROR``: stopped by a fault -- two sources of commands or of
  measurements (both held at 0 V), a recording the disk refused.

The counters go out as key-values (:mod:`flexjoint_ros.io.diagnostics`).
Nothing here imports ROS; the nodes publish what these functions return.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from flexjoint_ros.runtime.senders import OWN_HOLD_S

__all__ = [
    "ERROR",
    "OK",
    "WARN",
    "controller_banner",
    "controller_status",
    "live_status",
    "plant_banner",
    "plant_status",
    "plant_waiting_line",
    "recorder_status",
]

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
#: Below this fraction of samples on time the plant says real time is not held.
ON_TIME_REQUIRED = 0.99
#: A recorder waits this long for the publishers of its topics before it warns, s.
MISSING_GRACE_S = 20.0


def plant_banner(cfg: Any) -> str:
    """The plant's first line: what it simulates, and how (a PlantConfig)."""
    pace = f"lockstep at {cfg.real_time_factor:g}x real time" if cfg.real_time_factor else "lockstep, unpaced"
    return (
        f"plant ready: {cfg.rate_hz:g} Hz, {pace if cfg.lockstep else 'free-running'}, joints {cfg.joint_names}, "
        f"limit +/-{cfg.voltage_limit:g} V, {cfg.counts_per_rev} counts/rev, disturbance "
        f"{cfg.disturbance_amplitude:g} V at {cfg.disturbance_frequency_hz:.4g} Hz, "
        f"uncertainty {cfg.uncertainty:+.0%}, executor {cfg.executor}; "
        "holding 0 V until the first command on motor_voltage"
    )


def hardware_banner(cfg: Any) -> str:
    """The hardware node's first line: the board, its channels and signs, the limits (a HardwareConfig)."""
    return (
        f"hardware: {cfg.card_type} {cfg.card_id} at {cfg.rate_hz:g} Hz on the board's clock, encoders "
        f"{cfg.encoder_channels} (signs {cfg.theta_sign:+d}, {cfg.alpha_sign:+d}), amplifier on analog "
        f"{cfg.analog_channel} (sign {cfg.voltage_sign:+d}, +/-{cfg.voltage_limit:g} V), limits "
        f"{math.degrees(cfg.theta_limit):.0f} / {math.degrees(cfg.alpha_limit):.0f} deg, watchdog "
        f"{cfg.watchdog_timeout:g} s"
    )


def hardware_status(rt: Any) -> tuple[int, str]:
    """The hardware node's level and line (a HardwareRuntime): a failure or a latched fault is an ERROR."""
    if rt.failed:
        return ERROR, f"stopped: {rt.failed}"
    if rt.fault:
        return ERROR, rt.fault
    if rt.timed_out and rt.counters.commands:
        return WARN, f"no command for {rt.settings.command_timeout:g} s: 0 V"
    if not rt.started:
        return OK, "board open, at rest, 0 V: waiting for plant/start"
    counts = list(rt.last.counts) if rt.last is not None else []
    return OK, f"{rt.counters.samples} samples on the board's clock; counts {counts}"


def controller_banner(cfg: Any) -> str:
    """The controller's first line: its gains, limit, trigger and sources (a ControllerConfig)."""
    return (
        f"controller ready: k={cfg.k:g} 1/s, tau={cfg.tau:g} s, Ts={cfg.sample_time:g} s, limit "
        f"+/-{cfg.voltage_limit:g} V (anti-windup {cfg.anti_windup}), trigger="
        f"{'measurement (lockstep)' if cfg.lockstep else cfg.trigger}, reference={cfg.reference_model}, "
        f"joints {cfg.joint_names}, velocities from {cfg.velocity_source}, executor {cfg.executor}"
    )


def plant_waiting_line(d: Mapping[str, Any]) -> str:
    """A lockstep plant that has waited for a command too long: who is missing, and what it means."""
    return (
        f"no command on motor_voltage for {float(d.get('waiting_s') or 0.0):.1f} s (lockstep): the controller is "
        f"missing or stalled; simulated time stands still at t = {float(d.get('t') or 0.0):.3f} s (0 V held) "
        "until it is back"
    )


#: What the plant says when its commands outnumber its samples (runtime/senders.py): a second
#: sender is the likely cause, but one sender flooding the topic looks the same.
MORE_COMMANDS = "more commands than samples on motor_voltage: a second sender, or one flooding"


#: What a plant says when a command came that its controller did not send: not among what the
#: controller in its process sent (runtime/senders.OwnSenderWatch), or, from any process, answering
#: none of its samples once a tagging controller shows (runtime/senders.TagWatch). That is another
#: sender's, whatever its rate.
NOT_OWN = "a command on motor_voltage that the loop's controller did not send: a second sender"


def plant_status(d: Mapping[str, Any], *, command_timeout: float) -> tuple[int, str]:
    """The plant's level and line from its diagnostics (:meth:`PlantRuntime.diagnostics`).

    In lockstep the pace (samples on time against the wall clock) is
    information, never a warning: a late sample changes no result there."""
    if d.get("exclusive_hold") and d.get("command_not_own_hold"):
        return ERROR, (f"{NOT_OWN} ({d.get('command_publishers')} publishers in the graph): "
                       f"holding 0 V until {OWN_HOLD_S:g} s after its last")  # fmt: skip
    if d.get("exclusive_hold"):
        return ERROR, (f"{MORE_COMMANDS} ({d.get('command_publishers')} publishers in the graph): "
                       "holding 0 V until one command per sample remains")  # fmt: skip
    if d.get("peer_missing"):
        return WARN, plant_waiting_line(d)
    if d.get("watchdog_active"):
        return WARN, f"no command for {command_timeout:g} s: watchdog holding 0 V"
    frac = d.get("on_time_fraction")
    if isinstance(frac, float) and frac < ON_TIME_REQUIRED and d.get("real_time_factor") is None:
        return WARN, f"real time not held: {100 * frac:.1f} % of samples on time"
    if d.get("refused_nonfinite"):
        return WARN, f"refused {d['refused_nonfinite']} non-finite commands (0 V instead)"
    if d.get("done"):
        return OK, f"duration reached at t = {d.get('t', 0.0):.3f} s"
    if not d.get("samples_published"):
        return OK, "waiting for the start and the controller"
    return OK, f"running, t = {d.get('t', 0.0):.1f} s"


def controller_status(d: Mapping[str, Any], *, stale: bool, new_rejections: int, last_reason: str) -> tuple[int, str]:
    """The controller's level and line from its diagnostics (:meth:`ControllerRuntime.diagnostics`)."""
    if d.get("exclusive_hold"):
        return ERROR, (f"two senders on joint_states ({d.get('measurement_publishers')} publishers in the graph): "
                       "commanding 0 V until one remains")  # fmt: skip
    if stale and d.get("steps"):
        return WARN, "no good measurement: holding (see measurement_timeout)"
    if new_rejections:
        return WARN, f"ignored {new_rejections} measurements in the last second: {last_reason}"
    if not d.get("steps"):
        return OK, "waiting for joint_states"
    if d.get("starved"):
        return WARN, (f"starved: measurements came late in a burst ({d.get('backlogs')} backlogs, "
                      f"{d.get('backlog_samples')} samples too late for a command); "
                      f"{d.get('starved_tau_factor')} x tau and {d.get('starved_k_factor')} x k until none has "
                      f"come for {d.get('starved_release_s')} s")  # fmt: skip
    return OK, f"controlling, {d['steps']} steps"


def recorder_status(d: Mapping[str, Any]) -> tuple[int, str]:
    """The recorder's level and line from its status (:meth:`RecorderNode.status`)."""
    if d.get("failed"):
        return ERROR, f"recording stopped: {d['failed']}"
    missing = d.get("missing_topics") or []
    if missing and float(d.get("up_s") or 0.0) < MISSING_GRACE_S:
        return OK, f"waiting for the publishers of {missing}"  # a recorder started first: not a fault
    if missing:
        return WARN, f"no publisher yet for {missing}"
    return OK, f"recording {len(d.get('received') or {})} topics to {d.get('bag')}"


def live_status(d: Mapping[str, Any]) -> tuple[int, str]:
    """The live view's level and line (:meth:`LiveNode.status`): serving is OK, with or without a client."""
    clients = int(d.get("clients") or 0)
    return OK, f"serving {d.get('url')}: {clients} client{'s' if clients != 1 else ''}"
