"""``flexjoint rig-check``: the commissioning step before a loop is closed on a new bench.

A sign error on a flexible joint makes any controller ring up into the end stop. This check finds
the three signs the hardware node needs, and whether the encoders' counts per revolution are
plausible, from the rig's own response to two short, small voltage pulses, with the angle limits
armed (the hardware runtime's rules hold throughout):

1. the board is opened as the hardware node opens it (0 V, the encoders zeroed at rest), with all
   three signs +1, so that what is measured is the board's own raw direction;
2. a pulse of ``+volts`` at the DAC for ``pulse`` s, then 0 V while the joint settles; then the
   same with ``-volts`` (which brings the servo back);
3. **voltage_sign**: the model's positive voltage turns theta positive (``theta_ddot = F2 V`` with
   F2 > 0), so ``voltage_sign = theta_sign x sign(theta's counts under a positive DAC pulse)``
   (``theta_sign`` is a convention, the file's; +1 by default);
4. **alpha_sign**: when the servo is driven forward the link lags behind it: the model's alpha first
   goes negative (``alpha_ddot = -F2 V`` at the start), so ``alpha_sign`` is minus the sign of the
   link's first counts under a pulse the model sees as positive;
5. **counts per revolution**: the servo's measured swing against the nominal model's for the same
   pulse (exact step) gives an estimate; plausible within a factor of sqrt 2 of the file's value,
   which tells 4096 from 8192.

It prints the signs as YAML lines to paste into a params file, and names every one that differs
from the file's. Exit code 0 when the file's signs are right, 1 when one must change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexjoint_ros.core.model import QuanserParams, physical_state_space
from flexjoint_ros.core.plant import PlantSimulator
from flexjoint_ros.errors import ConfigError, RunError
from flexjoint_ros.parameters import HardwareConfig
from flexjoint_ros.runtime.hardware import HardwareRuntime, HardwareSettings, board_message, open_board

__all__ = ["RigCheck", "format_check", "rig_check"]


@dataclass(frozen=True)
class RigCheck:
    theta_sign: int
    alpha_sign: int
    voltage_sign: int
    #: the file's values, for the comparison
    configured: tuple[int, int, int]
    counts_per_rev: int
    counts_per_rev_estimate: float
    theta_counts: int  # the servo's swing under the positive pulse, counts
    alpha_counts: int  # the link's first deflection under it, counts
    volts: float
    pulse_s: float

    @property
    def plausible_counts(self) -> bool:
        ratio = self.counts_per_rev_estimate / self.counts_per_rev
        return 1 / math.sqrt(2) <= ratio <= math.sqrt(2)

    @property
    def wrong(self) -> list[str]:
        names = ("theta_sign", "alpha_sign", "voltage_sign")
        found = (self.theta_sign, self.alpha_sign, self.voltage_sign)
        return [n for n, f, c in zip(names, found, self.configured) if f != c]


def _predicted_swing(volts: float, pulse: float, settle: float, rate_hz: float) -> float:
    """The nominal model's servo angle (rad) after a ``volts`` pulse of ``pulse`` s and ``settle`` s at 0 V."""
    A, B = physical_state_space(QuanserParams())
    sim = PlantSimulator(A, B, sample_time=1.0 / rate_hz)
    for i in range(round((pulse + settle) * rate_hz)):
        sim.step(volts if i < round(pulse * rate_hz) else 0.0)
    return float(sim.x[0])


def _pulse(rt: HardwareRuntime, volts: float, pulse: float, settle: float) -> tuple[list[int], list[int]]:
    """The counts of every sample of a pulse and its settling (the commands written at each sample)."""
    theta, alpha = [], []
    n_pulse, n = round(pulse * rt.settings.rate_hz), round((pulse + settle) * rt.settings.rate_hz)
    for i in range(n):
        s = rt.read()
        if s is None:
            raise RunError(f"rig-check stopped: {rt.failed}")
        if rt.fault is not None:
            raise RunError(f"rig-check stopped, 0 V latched: {rt.fault}")
        rt.on_command(volts if i < n_pulse else 0.0, rt.clock())
        theta.append(s.counts[0])
        alpha.append(s.counts[1])
    return theta, alpha


def rig_check(
    cfg: HardwareConfig, *, volts: float = 1.0, pulse: float = 0.05, settle: float = 0.3, time_base: Any = None
) -> RigCheck:
    """Run the check on the board ``cfg`` names (``time_base``: ``(clock, sleep)`` of the stand-in board
    and the runtime, a test's virtual time)."""
    if not (0.0 < volts <= min(3.0, cfg.voltage_limit)) or not (0.0 < pulse <= 0.2):
        msg = (
            f"rig-check pulses are small and short: 0 < volts <= 3 V, 0 < pulse <= 0.2 s, got {volts:g} V, {pulse:g} s"
        )
        raise ConfigError(msg)
    raw = HardwareSettings.from_config(cfg, theta_sign=1, alpha_sign=1, voltage_sign=1, command_timeout=1.0)
    # the stand-in runs quiet: a 2 V disturbance would drown a 1 V pulse, and a bench has none
    fake = cfg.fake_plant(disturbance=0.0) if cfg.card_type == "fake" else None
    rt = (
        open_board(raw, fake_plant=fake)
        if time_base is None
        else open_board(raw, fake_plant=fake, clock=time_base[0], sleep=time_base[1])
    )
    try:
        try:
            rt.open()
        except Exception as exc:
            raise RunError(f"rig-check: {cfg.card_type} {cfg.card_id}: {board_message(exc)}") from None
        up_t, up_a = _pulse(rt, volts, pulse, settle)
        _pulse(rt, -volts, pulse, settle)  # back again
    finally:
        rt.close()
    swing = up_t[-1] - up_t[0]
    if abs(swing) < 3:
        msg = (
            f"rig-check: the servo's encoder moved {swing} counts under a {volts:g} V, {pulse * 1e3:g} ms pulse: "
            "is the amplifier on, and wired to analog channel {cfg.analog_channel}? Encoder channel "
            f"{cfg.encoder_channels[0]}?"
        )
        raise RunError(msg)
    # the link's first clear deflection: the largest within the pulse and the 20 ms after it
    window = round((pulse + 0.02) * cfg.rate_hz)
    a0 = np.asarray(up_a[:window]) - up_a[0]
    first = int(a0[int(np.argmax(np.abs(a0)))])
    if first == 0:
        msg = f"rig-check: the link's encoder (channel {cfg.encoder_channels[1]}) did not move under the pulse"
        raise RunError(msg)
    voltage_sign = cfg.theta_sign * (1 if swing > 0 else -1)
    # the pulse the model saw: DAC +volts is voltage_sign x volts in the model; its alpha goes negative first
    model_v = voltage_sign * volts
    alpha_sign = -(1 if first > 0 else -1) * (1 if model_v > 0 else -1)
    predicted = abs(_predicted_swing(volts, pulse, settle, cfg.rate_hz))
    estimate = abs(swing) * 2.0 * math.pi / predicted
    return RigCheck(
        theta_sign=cfg.theta_sign,
        alpha_sign=alpha_sign,
        voltage_sign=voltage_sign,
        configured=(cfg.theta_sign, cfg.alpha_sign, cfg.voltage_sign),
        counts_per_rev=cfg.counts_per_rev[0],
        counts_per_rev_estimate=estimate,
        theta_counts=swing,
        alpha_counts=first,
        volts=volts,
        pulse_s=pulse,
    )


def format_check(c: RigCheck, cfg: HardwareConfig) -> str:
    lines = [
        f"rig-check on {cfg.card_type} {cfg.card_id}: a {c.volts:g} V, {c.pulse_s * 1e3:g} ms pulse at the DAC, limits "
        f"armed ({math.degrees(cfg.theta_limit):.0f} / {math.degrees(cfg.alpha_limit):.0f} deg)",
        f"  servo   +{c.volts:g} V at the DAC moved its encoder {c.theta_counts:+d} counts: "
        + ("+V turns theta positive" if c.voltage_sign == c.theta_sign else "+V turns theta negative"),
        f"  link    its encoder's first deflection {c.alpha_counts:+d} counts (the link lags the servo)",
        f"  counts  {c.counts_per_rev_estimate:.0f} per revolution from the model's swing, against counts_per_rev "
        f"{c.counts_per_rev}: " + ("plausible" if c.plausible_counts else "NOT plausible: check 4096 / 8192"),
    ]
    names = ("theta_sign", "alpha_sign", "voltage_sign")
    for name, found, had in zip(names, (c.theta_sign, c.alpha_sign, c.voltage_sign), c.configured):
        if found != had:
            lines.append(f"  WRONG   {name}: the file has {had:+d}, this bench needs {found:+d}")
    lines += [
        "paste into your params file:",
        "/**/hardware:",
        "  ros__parameters:",
        f"    theta_sign: {c.theta_sign}",
        f"    alpha_sign: {c.alpha_sign}",
        f"    voltage_sign: {c.voltage_sign}",
    ]
    return "\n".join(lines)
