"""The nodes' loop runtimes from their validated configurations (ROS-free objects, built here
so that the node shells only move messages, time and parameters)."""

from __future__ import annotations

import os

from flexjoint_ros.core.controller import UdeSlidingModeController
from flexjoint_ros.core.filters import PhaseEstimator
from flexjoint_ros.core.model import QuanserParams, phase_model
from flexjoint_ros.core.statefeedback import StateFeedbackController
from flexjoint_ros.errors import ConfigError
from flexjoint_ros.parameters import ControllerConfig, HardwareConfig, PlantConfig
from flexjoint_ros.runtime.controller import ControllerRuntime
from flexjoint_ros.runtime.hardware import HardwareRuntime, HardwareSettings
from flexjoint_ros.runtime.plant import SUBSTEPS, PlantRuntime

__all__ = [
    "QUANSER_INSTALL",
    "board_message",
    "controller_law",
    "controller_runtime",
    "hardware_runtime",
    "plant_runtime",
]

#: What to say where Quanser's Python HIL API is not installed (Quanser's SDK READMEs).
QUANSER_INSTALL = (
    "card_type {card!r} needs Quanser's Python HIL API (quanser.hardware), which is not installed: install "
    "Quanser's SDK and its Python packages (github quanser/quanser_sdk_examples says how; it is not on the "
    "package index). Quanser's SDK for Windows supports the Q2-USB, Q8-USB and QPIDe; its Linux SDK (Ubuntu "
    "24.04+) the QUBE-Servo 2/3, not the Q2/Q8. Or run card_type:=fake, the package's stand-in board"
)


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
    """The law on the nominal Quanser model, with the encoders' velocity filter."""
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
        timer_trigger=cfg.trigger == "timer",
        joint_names=tuple(cfg.joint_names),
    )


def hardware_runtime(cfg: HardwareConfig) -> HardwareRuntime:
    """The board the configuration names: ``fake`` (runtime/fakehil.py, the shipped plant's exact model:
    40 % uncertainty and the paper's disturbance, as the simulated plant's defaults) or Quanser's
    ``quanser.hardware``, imported only now (ConfigError in one line where it is not installed)."""
    settings = HardwareSettings(
        card_type=cfg.card_type,
        card_id=cfg.card_id,
        encoder_channels=(cfg.encoder_channels[0], cfg.encoder_channels[1]),
        analog_channel=cfg.analog_channel,
        counts_per_rev=(cfg.counts_per_rev[0], cfg.counts_per_rev[1]),
        theta_sign=cfg.theta_sign,
        alpha_sign=cfg.alpha_sign,
        voltage_sign=cfg.voltage_sign,
        voltage_limit=cfg.voltage_limit,
        theta_limit=cfg.theta_limit,
        alpha_limit=cfg.alpha_limit,
        command_timeout=cfg.command_timeout,
        watchdog_timeout=cfg.watchdog_timeout,
        rate_hz=cfg.rate_hz,
    )
    if cfg.card_type == "fake":
        from flexjoint_ros.runtime import fakehil

        given = {"rate_hz": cfg.rate_hz, "counts_per_rev": cfg.counts_per_rev[0]}
        plant = PlantConfig.from_params({**given, "disturbance_amplitude": cfg.fake_disturbance})
        sim = plant.simulator(substeps=SUBSTEPS)
        sim.counts_per_rev = None  # the stand-in's encoders count
        # the stand-in's two hooks, for tests and a look at what a run sent: FLEXJOINT_FAKE_RECORD (a JSON
        # file of every voltage written, at close) and FLEXJOINT_FAKE_FAIL_AFTER (s: a fault in the loop)
        fail = os.environ.get("FLEXJOINT_FAKE_FAIL_AFTER")
        card = fakehil.HIL(
            plant=sim,
            counts_per_rev=cfg.counts_per_rev[0],
            record_path=os.environ.get("FLEXJOINT_FAKE_RECORD"),
            fail_after=float(fail) if fail else None,
        )
        return HardwareRuntime(card, settings, task_clock=fakehil.Clock.HARDWARE_CLOCK_0)
    try:
        from quanser.hardware import HIL, Clock  # type: ignore[import-not-found]
    except ImportError:
        raise ConfigError(QUANSER_INSTALL.format(card=cfg.card_type)) from None
    return HardwareRuntime(HIL(), settings, task_clock=Clock.HARDWARE_CLOCK_0)


def board_message(exc: BaseException) -> str:
    """A board's error in words: a HILError's ``get_error_message()``, else the exception's text."""
    get = getattr(exc, "get_error_message", None)
    return str(get()) if callable(get) else str(exc)
