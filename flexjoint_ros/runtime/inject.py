"""Faults injected into the two loop runtimes on one injected wall clock: no DDS, no sleeps.

What the runtimes do under a stall, a plant stopped or a hold of the amplifier is
deterministic here, sample for sample; the tests assert on it and
``benchmarks/bench_faults.py`` prints its figures. The nodes are not needed for
it: they only move these runtimes' messages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.errors import ParameterError
from flexjoint_ros.runtime.controller import INTERNALS_LABELS, ControllerRuntime
from flexjoint_ros.runtime.plant import PlantRuntime, PlantSample, joint_efforts
from flexjoint_ros.runtime.senders import tag_command

__all__ = ["FAULTS", "FaultRun", "Jitter", "run_jittered", "run_with_fault"]

FAULTS = ("none", "controller", "plant", "hold", "starve")
_E_HAT = INTERNALS_LABELS.split(",").index("e_hat")
_ZM1 = INTERNALS_LABELS.split(",").index("zm1")


@dataclass(frozen=True)
class FaultRun:
    """Per wall-clock sample: the true tip angle, the disturbance estimate and the command
    (NaN where the controller sent none or its step had no internals); every internals row
    with the sample it was sent at; and the plant at the end (a new one after a restart)."""

    tip: NDArray[np.float64]
    e_hat: NDArray[np.float64]
    u: NDArray[np.float64]
    rows: list[list[float]]
    row_samples: list[int]
    plant: PlantRuntime

    @property
    def model_tip(self) -> NDArray[np.float64]:
        """The reference model's tip angle per sample (``zm1`` of the row sent at it), NaN where none."""
        out = np.full(self.tip.shape, math.nan)
        if self.rows:
            out[np.asarray(self.row_samples) - 1] = np.asarray(self.rows)[:, _ZM1]
        return out

    def longest_at_limit(self, volts: float, first: int = 0) -> int:
        """The longest run of samples, from sample ``first`` on, whose command was at least ``volts`` in size."""
        longest = run = 0
        for at in np.abs(self.u[first:]) >= volts:
            run = run + 1 if at else 0
            longest = max(longest, run)
        return longest


def run_with_fault(
    plant: PlantRuntime,
    controller: ControllerRuntime,
    steps: int,
    *,
    fault: str = "none",
    first: int = 0,
    samples: int = 0,
    told: bool = False,
    latency: int = 5,
    period: int = 0,
    restart_at: int | None = None,
    restarted: Callable[[], PlantRuntime] | None = None,
    deaf: int = 0,
    delay: float = 3e-4,
    t0: float = 1000.0,
) -> FaultRun:
    """Both runtimes free-running for ``steps`` samples, with ``fault`` over samples
    ``[first, first + samples)``:

    * ``controller``: stopped (SIGSTOP: its samples queue, the plant's watchdog holds 0 V);
      on resume it gets the queue at once;
    * ``plant``: stopped (no ticks; on resume the physics catches up under the held voltage);
    * ``hold``: the plant holds 0 V (a second sender) while the controller goes on;
    * ``starve``: from ``first`` on, the controller stopped ``samples`` of every ``period``
      (a machine too busy for it), each time taking the queue at once when it runs again.

    With ``told`` the plant's hold (its watchdog, a second sender) and its end reach the
    controller ``latency`` samples after each edge, as the plant's status does through
    ``/diagnostics``, or when it runs again if it is stopped then.

    At sample ``restart_at`` the plant is replaced by ``restarted()``, started on its own
    sample clock on the same wall clock (a plant restarted), whatever the fault; the commands
    do not reach the new plant for its first ``deaf`` samples (discovery has matched its reader
    to the controller's writer, not yet the writer to it). The controller answers each sample
    ``delay`` seconds after its tick, and is told the voltage each one applied (its effort, as
    the plant node says it).
    """
    if fault not in FAULTS:
        msg = f"fault={fault!r} is not one of {list(FAULTS)}"
        raise ParameterError(msg)
    ts = plant.sample_time
    names = controller.joint_names
    plant.start(t0, round(t0 * 1e9))
    queue: list[PlantSample] = []
    status: list[tuple[int, bool]] = []  # told: (sample it reaches the controller at, holding)
    said = False
    deaf_until = 0
    rows: list[list[float]] = []
    row_samples: list[int] = []
    tip, e_hat, u = np.full(steps - 1, math.nan), np.full(steps - 1, math.nan), np.full(steps - 1, math.nan)
    for i in range(1, steps):
        now = t0 + i * ts + 1e-5
        if fault == "starve":
            stopped = i >= first and (i - first) % period < samples
        else:
            stopped = first <= i < first + samples
        if fault == "hold":
            plant.exclusive_hold = stopped
        if restart_at is not None and i == restart_at:
            assert restarted is not None
            plant = restarted()
            plant.start(now - 5e-6, round((now - 5e-6) * 1e9))
            deaf_until = i + deaf
            s = None
        else:
            s = None if fault == "plant" and stopped else plant.tick(now)
        if s is not None:
            queue.append(s)
        if not (fault in ("controller", "starve") and stopped):
            for s in queue:
                applied = joint_efforts(s.applied)
                out = controller.on_measurement(s.stamp_ns, names, list(s.positions), [], now + delay, efforts=applied)
                if out is not None:
                    if i >= deaf_until:
                        plant.on_command(out.u, now + delay)
                    u[i - 1] = out.u
                    if out.internals:  # (a warm-up after a gap commands 0 V and has none)
                        e_hat[i - 1] = out.internals[_E_HAT]
                        rows.append(out.internals)
                        row_samples.append(i)
            queue.clear()
            if (stop := controller.tick(now + delay)) is not None and i >= deaf_until:
                plant.on_command(stop.u, now + delay)
        if told:
            if plant.holding != said:
                said = plant.holding
                status.append((i + latency, said))
            if not (fault in ("controller", "starve") and stopped):
                while status and status[0][0] <= i:
                    controller.on_plant_hold(status.pop(0)[1])
        tip[i - 1] = plant.sim.x[..., 0] + plant.sim.x[..., 1]
    return FaultRun(tip, e_hat, u, rows, row_samples, plant)


@dataclass(frozen=True)
class Jitter:
    """Seeded late and bunched delivery, as a loaded machine makes it: each message (a sample to
    the controller, a command to the plant) is delivered ``base`` s after it was sent, and with
    probability ``fraction`` late by a whole number of milliseconds drawn from ``gaps_ms``; the
    channel keeps its order, so the messages sent behind a late one come bunched with it."""

    seed: int
    fraction: float
    gaps_ms: tuple[int, int] = (2, 10)
    base: float = 3e-4
    #: which channels are late: "samples", "commands" or "both"
    channels: str = "both"
    #: the plant's own ticks late by ``gaps_ms`` at this fraction of its samples (it then publishes the
    #: newest sample due and skips the ones between: the controller catches up over them)
    plant_fraction: float = 0.0
    #: commands delivered this much later than the samples' ``base`` (the way back longer than the way in)
    command_extra: float = 0.0
    #: the plant's ticks late (plant_fraction) only in the first this many seconds: a loop's start
    plant_until: float = math.inf
    #: ...and only from this many seconds on (a spell of stalls mid-run: plant_from to plant_until)
    plant_from: float = 0.0


def run_jittered(plant: PlantRuntime, controller: ControllerRuntime, steps: int, jitter: Jitter) -> FaultRun:
    """Both runtimes free-running for ``steps`` samples on one injected clock in steps of 0.1 ms,
    the messages between them delivered as ``jitter`` says (deterministic for its seed)."""
    if jitter.channels not in ("samples", "commands", "both"):
        msg = f"channels={jitter.channels!r} is not one of ['samples', 'commands', 'both']"
        raise ParameterError(msg)
    if not (math.isfinite(jitter.command_extra) and jitter.command_extra >= 0.0):
        msg = f"command_extra={jitter.command_extra!r} s: a delay, finite and not negative"
        raise ParameterError(msg)
    rng = np.random.default_rng(jitter.seed)
    lo, hi = jitter.gaps_ms

    def latency(channel: str) -> float:
        late = jitter.channels in (channel, "both") and rng.random() < jitter.fraction
        extra = jitter.command_extra if channel == "commands" else 0.0
        return jitter.base + extra + (int(rng.integers(lo, hi + 1)) * 1e-3 if late else 0.0)

    ts, t0, res = plant.sample_time, 1000.0, 1e-4
    names = controller.joint_names
    plant.start(t0, round(t0 * 1e9))
    to_ctrl: list[tuple[float, PlantSample]] = []
    to_plant: list[tuple[float, float]] = []
    rows: list[list[float]] = []
    row_samples: list[int] = []
    tip, e_hat, u = np.full(steps - 1, math.nan), np.full(steps - 1, math.nan), np.full(steps - 1, math.nan)
    per_sample = round(ts / res)
    blocked_until = 0.0
    for j in range(1, (steps - 1) * per_sample + 1):
        now = t0 + j * res + 1e-6
        i = plant.sim.steps
        late = (
            jitter.plant_fraction
            and j % per_sample == 0
            and now >= blocked_until
            and jitter.plant_from <= now - t0 < jitter.plant_until
        )
        if late and rng.random() < jitter.plant_fraction:
            blocked_until = now + int(rng.integers(lo, hi + 1)) * 1e-3
        s = plant.tick(now) if now >= blocked_until else None
        if s is not None:
            at = max(now + latency("samples"), to_ctrl[-1][0] if to_ctrl else 0.0)  # in order
            to_ctrl.append((at, s))
        while to_ctrl and to_ctrl[0][0] <= now:
            _, s = to_ctrl.pop(0)
            applied = joint_efforts(s.applied)
            out = controller.on_measurement(s.stamp_ns, names, list(s.positions), [], now, efforts=applied)
            if out is not None:
                sent = tag_command(out.u, controller.sample_clock_ns)  # as the node sends it: the sample's tag
                to_plant.append((max(now + latency("commands"), to_plant[-1][0] if to_plant else 0.0), sent))
                u[s.index - 1] = out.u
                if out.internals:
                    e_hat[s.index - 1] = out.internals[_E_HAT]
                    rows.append(out.internals)
                    row_samples.append(s.index)
        if (stop := controller.tick(now)) is not None:
            to_plant.append((now + jitter.base, stop.u))
        while to_plant and to_plant[0][0] <= now:
            plant.on_command(to_plant.pop(0)[1], now)
        if plant.sim.steps != i:
            tip[plant.sim.steps - 1] = plant.sim.x[..., 0] + plant.sim.x[..., 1]
        if plant.sim.steps >= steps - 1:
            break
    return FaultRun(tip, e_hat, u, rows, row_samples, plant)
