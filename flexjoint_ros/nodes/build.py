"""The nodes' loop runtimes from their validated configurations (ROS-free objects, built here
so that the node shells only move messages, time and parameters)."""

from __future__ import annotations

import os

from flexjoint_ros.core.controller import UdeSlidingModeController
from flexjoint_ros.core.filters import PhaseEstimator
from flexjoint_ros.core.model import QuanserParams, phase_model
from flexjoint_ros.core.observer import KalmanObserver
from flexjoint_ros.core.statefeedback import StateFeedbackController
from flexjoint_ros.parameters import ControllerConfig, HardwareConfig, PlantConfig
from flexjoint_ros.runtime.controller import ControllerRuntime
from flexjoint_ros.runtime.hardware import HardwareRuntime, HardwareSettings, open_board
from flexjoint_ros.runtime.plant import SUBSTEPS, PlantRuntime

__all__ = [
    "controller_law",
    "controller_runtime",
    "hardware_runtime",
    "plant_runtime",
    "retune_controller",
]


def plant_runtime(cfg: PlantConfig) -> PlantRuntime:
    """Lockstep steps whole samples (a command per sample); free-running, a command acts from
    the sub-step it arrived in."""
    return PlantRuntime(
        cfg.simulator(substeps=1 if cfg.lockstep else SUBSTEPS),
        cfg.sample_time,
        cfg.voltage_limit,
        cfg.command_timeout,
        lockstep=cfg.lockstep,
        max_steps=round(cfg.duration * cfg.rate_hz) or None,
        real_time_factor=cfg.real_time_factor,
        stall_timeout=cfg.stall_timeout,
    )


def controller_law(cfg: ControllerConfig) -> UdeSlidingModeController | StateFeedbackController:
    """The ``law`` the configuration names, on the nominal Quanser model."""
    nominal = QuanserParams()
    if cfg.law == "state_feedback":
        return StateFeedbackController(
            nominal, sample_time=cfg.sample_time, gain=cfg.feedback_gain, voltage_limit=cfg.voltage_limit
        )
    return UdeSlidingModeController(
        phase_model(nominal),
        cfg.reference,
        cfg.gains,
        use_ude=cfg.law == "ude_smc",
        voltage_limit=cfg.voltage_limit,
        anti_windup=cfg.anti_windup,
    )


def controller_runtime(cfg: ControllerConfig) -> ControllerRuntime:
    """The law on the nominal Quanser model, with the velocity source the configuration names."""
    estimator: PhaseEstimator | KalmanObserver
    if cfg.velocity_source == "observer":
        estimator = KalmanObserver(
            QuanserParams(), sample_time=cfg.sample_time, disturbance_rate=cfg.observer_disturbance_rate
        )
    else:
        estimator = PhaseEstimator(
            QuanserParams(), sample_time=cfg.sample_time, cutoffs_hz=cfg.filter_cutoffs_hz, damping=cfg.filter_damping
        )
    return ControllerRuntime(
        estimator,
        controller_law(cfg),
        cfg.command,
        cfg.sample_time,
        cfg.measurement_timeout,
        lockstep=cfg.lockstep,
        velocities_from_message=cfg.velocity_source == "message",
        applied_from_effort=cfg.applied_from_effort,
        detune_age=cfg.detune_age,
        timer_trigger=cfg.trigger == "timer",
        joint_names=tuple(cfg.joint_names),
    )


def retune_controller(rt: ControllerRuntime, old: ControllerConfig, new: ControllerConfig) -> None:
    """A validated set of the controller's live parameters, applied to its runtime: only what changed,
    and the law, the gains and the reference bumplessly (ControllerRuntime's setters)."""
    rt.set_voltage_limit(new.voltage_limit)
    rt.measurement_timeout = new.measurement_timeout
    command = (new.command_shape, new.command_amplitude, new.command_period)
    changed = command != (old.command_shape, old.command_amplitude, old.command_period)
    gains = new.gains if (old.k, old.tau) != (new.k, new.tau) else None
    rt.set_gains_and_command(gains, new.command if changed else None)
    if new.law != old.law or (new.law == "state_feedback" and new.feedback_gain != old.feedback_gain):
        rt.switch_law(controller_law(new))
    if new.reference != old.reference:
        rt.set_reference(new.reference)


def hardware_runtime(cfg: HardwareConfig) -> HardwareRuntime:
    """The board the configuration names (runtime/hardware.py ``open_board``): ``fake`` with the shipped
    plant's exact model behind it (40 % uncertainty, ``fake_disturbance``), or Quanser's board."""
    # the stand-in's two hooks, for tests and a look at what a run sent: FLEXJOINT_FAKE_RECORD (a JSON
    # file of every voltage written, at close) and FLEXJOINT_FAKE_FAIL_AFTER (s: a fault in the loop)
    fail = os.environ.get("FLEXJOINT_FAKE_FAIL_AFTER")
    return open_board(
        HardwareSettings.from_config(cfg),
        fake_plant=cfg.fake_plant() if cfg.card_type == "fake" else None,
        record_path=os.environ.get("FLEXJOINT_FAKE_RECORD"),
        fail_after=float(fail) if fail else None,
    )
