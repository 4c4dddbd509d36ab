"""``fake``: a stand-in for Quanser's HIL board API (``quanser.hardware``), with the package's exact
plant behind it, so that the hardware node, its safety rules and ``flexjoint rig-check`` run and
are tested where no board is.

The same names as Quanser's Python API -- :class:`HIL`, :class:`HILError` (``get_error_message``),
:class:`Clock` (``HARDWARE_CLOCK_0``), ``HIL.INFINITE`` -- and the same calls, signatures and buffer
semantics as Quanser's own examples use them (github quanser/quanser_sdk_examples,
``python/hardware/``): channels and values in caller-owned buffers (``array.array`` or numpy),
filled in place by the reads; ``task_read_encoder(task, n, buffer)`` blocks until ``n`` samples of
the board's sample clock exist and returns how many it read. It behaves as a board does:

* ``open`` of a board that is not there raises :class:`HILError` with the board's kind of message;
* the analog output saturates at +/-10 V (the DAC's range);
* the watchdog: once started, a ``watchdog_reload`` must come within its timeout; when none does,
  the outputs go to their expiration states from the moment it expired, ``watchdog_reload``
  returns False, and every further I/O call raises :class:`HILError` until ``watchdog_clear``;
* a task's buffer holds ``samples_in_buffer`` samples: a reader that falls further behind gets a
  buffer-overflow :class:`HILError`;
* :meth:`HIL.unplug` makes every later call fail as a board pulled from its USB port does.

Behind it, the Quanser rotary flexible joint as the rotflex courseware wires it to a Q2-USB
(``q_srv02_rotflex``): analog output 0 drives the amplifier with a gain of -1 (a positive DAC
voltage turns the servo's encoder negative, as in Quanser's SRV02 position example), encoder 0
reads the servo angle theta and encoder 1 the link's deflection alpha through -1, 4096 counts a
revolution each. Card ``"0"`` is wired so; ``"1"`` has its link encoder turned round (alpha reads
+1) and ``"2"`` its motor leads swapped (a positive DAC voltage turns theta positive): the two
mistakes ``flexjoint rig-check`` must name. The joint moves on the plant's exact step, each sample
in ten sub-steps, each holding the last voltage written by its start (a DAC updates when written),
on the clock it is given (``time.monotonic`` and ``time.sleep``, or a test's own). ``writes``
records every voltage the amplifier received, with its time: what a test asserts against. A plant
with the paper's input disturbance has it act from the task's start, as an experiment's: a rig at
rest before its run, whose encoders are zeroed at rest.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexjoint_ros.core.plant import PlantSimulator

__all__ = ["FAKE_CARDS", "HIL", "Clock", "FakeWiring", "HILError"]

#: The DAC's range, V.
DAC_LIMIT = 10.0
#: Error codes, negative as Quanser's are (the messages say what the SDK's say).
QERR_BOARD_NOT_FOUND = -1073
QERR_INVALID_ARGUMENT = -4
QERR_WATCHDOG_EXPIRED = -1317
QERR_BUFFER_OVERFLOW = -1142
QERR_DEVICE_REMOVED = -1360
QERR_NOT_OPEN = -1026


class HILError(Exception):
    """As ``quanser.hardware.HILError``: an error code and ``get_error_message()``."""

    def __init__(self, error_code: int, message: str = "") -> None:
        super().__init__(error_code, message)
        self.error_code = error_code
        self._message = message

    def get_error_message(self) -> str:
        return self._message or f"HIL error {self.error_code}"

    def __str__(self) -> str:
        return self.get_error_message()


class Clock:
    """As ``quanser.hardware.Clock``: the clocks a task can run on."""

    SYSTEM_CLOCK_1 = -1
    HARDWARE_CLOCK_0 = 0
    HARDWARE_CLOCK_1 = 1


@dataclass(frozen=True)
class FakeWiring:
    """How a fake rig is wired: the sign from the DAC to the model's voltage, and from the model's
    angles to each encoder's counts."""

    motor: int = -1  # Quanser's "Direction Convention": a positive DAC voltage turns theta negative
    theta: int = 1
    alpha: int = -1  # Quanser's "Rotflex Dir Adj": the link's encoder reads through -1
    description: str = "wired as Quanser's q_srv02_rotflex model has it"


#: The fake boards by card identifier.
FAKE_CARDS: dict[str, FakeWiring] = {
    "0": FakeWiring(),
    "1": FakeWiring(alpha=1, description="its link encoder turned round (alpha reads +1)"),
    "2": FakeWiring(motor=1, description="its motor leads swapped (a positive DAC voltage turns theta positive)"),
}


class _Task:
    def __init__(self, samples_in_buffer: int, channels: list[int]) -> None:
        self.samples_in_buffer = samples_in_buffer
        self.channels = channels
        self.t0: float | None = None
        self.frequency = 0.0
        self.read = 0  # samples read so far
        self.deleted = False


def _ints(buffer: Any, n: int, what: str) -> list[int]:
    vals = [int(v) for v in list(buffer)[:n]]
    if len(vals) != n:
        raise HILError(QERR_INVALID_ARGUMENT, f"{what}: the buffer holds fewer than {n} values")
    return vals


class HIL:
    """A fake Quanser HIL board (``card_type`` ``"fake"``) with the exact plant behind it.

    ``plant`` is the joint (a :class:`PlantSimulator` of the physical model with 10 sub-steps and no
    quantisation of its own: the encoders here count); without one, the paper's nominal rig. ``clock``
    and ``sleep`` are the board's time (seconds) and how a blocking read waits for it.
    """

    INFINITE = -1

    def __init__(
        self,
        card_type: str | None = None,
        card_identifier: str = "0",
        *,
        plant: PlantSimulator | None = None,
        counts_per_rev: int = 4096,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        record_path: str | None = None,
        fail_after: float | None = None,
    ) -> None:
        #: where ``close`` writes what the amplifier received (JSON), if anywhere
        self.record_path = record_path
        #: a fault for tests: ``task_read_encoder`` raises ValueError (not a HILError: a bug in
        #: the loop, say) once the task has run this long, s
        self.fail_after = fail_after
        self._plant_arg = plant
        self.counts_per_rev = counts_per_rev
        self._clock, self._sleep = clock, sleep
        self._open = False
        self._unplugged = False
        self.wiring = FAKE_CARDS["0"]
        #: (time, channel, volts at the DAC) of every voltage the amplifier received
        self.writes: list[tuple[float, int, float]] = []
        self.calls: list[str] = []
        self._offset = [0, 0]  # counts subtracted by set_encoder_counts
        self._wd_timeout: float | None = None
        self._wd_deadline = math.inf
        self._wd_expired = False
        self._wd_state = {0: 0.0}
        self._arrivals: list[tuple[float, float]] = []  # (time, model volts) not yet stepped
        self._held = 0.0
        self._t_base, self._k = 0.0, 0  # the plant's time: t_base + k samples (no drift from summing)
        if card_type is not None:
            self.open(card_type, card_identifier)

    # ------------------------------------------------------------------ the board

    def open(self, card_type: str, card_identifier: str) -> None:
        self.calls.append("open")
        if card_type != "fake" or card_identifier not in FAKE_CARDS:
            raise HILError(
                QERR_BOARD_NOT_FOUND,
                f"The specified board could not be found ({card_type!r}, identifier {card_identifier!r}). "
                "Make sure the board is connected, powered and its identifier is right.",
            )
        self.wiring = FAKE_CARDS[card_identifier]
        if self._plant_arg is None:
            from flexjoint_ros.core.model import QuanserParams, physical_state_space

            A, B = physical_state_space(QuanserParams())
            self._plant_arg = PlantSimulator(A, B, sample_time=1e-3, substeps=10, voltage_limit=None)
        self.plant = self._plant_arg
        self.plant.disturbance_on = False  # the experiment's disturbance acts from the task's start
        self._t_base, self._k = self._clock(), 0
        self._open = True

    def close(self) -> None:
        """Frees the handle: it does not fail, even for a board that is gone (as the SDK's)."""
        self.calls.append("close")
        self._open = False
        if self.record_path:
            import json

            with open(self.record_path, "w") as f:
                json.dump({"writes": self.writes, "calls": self.calls, "closed_at": self._clock()}, f)

    def is_valid(self) -> bool:
        return self._open and not self._unplugged

    def unplug(self) -> None:
        """The board is gone (a test's fault): every later call fails."""
        self._unplugged = True

    def _check(self, *, io: bool = True) -> float:
        now = self._clock()
        if self._unplugged:
            raise HILError(QERR_DEVICE_REMOVED, "The device has been removed or disconnected.")
        if not self._open:
            raise HILError(QERR_NOT_OPEN, "The board is not open.")
        self._watch(now)
        if io and self._wd_expired:
            raise HILError(QERR_WATCHDOG_EXPIRED, "The watchdog has expired: clear it before further I/O.")
        return now

    def _watch(self, now: float) -> None:
        if not self._wd_expired and now > self._wd_deadline:
            self._wd_expired = True
            self._write(self._wd_deadline, 0, self._wd_state.get(0, 0.0))

    # ------------------------------------------------------------------ the plant behind it

    def _write(self, at: float, channel: int, volts: float) -> None:
        v = min(max(float(volts), -DAC_LIMIT), DAC_LIMIT)
        self.writes.append((at, channel, v))
        if channel == 0:
            self._arrivals.append((at, self.wiring.motor * v))

    @property
    def _t_plant(self) -> float:
        return self._t_base + self._k * self.plant.Ts

    def _advance_to(self, t: float) -> None:
        """Step the joint to time ``t`` in whole samples, each in sub-steps holding the voltage last
        written by the sub-step's start."""
        sim = self.plant
        m, ts = sim.substeps, sim.Ts
        n = math.floor((t - self._t_plant) / ts + 1e-9)
        if n > 50 and not sim.disturbance_on and not self._arrivals:
            # idle before the run (no disturbance, the voltage held): the n samples at once, exactly, as
            # one power of the sample's transition [[Phi, Gamma], [0, 1]] (stepping them one by one
            # cost the fake seconds of CPU after a long wait, and its watchdog with them)
            Phi, Gamma, _ = sim.transition
            M = np.eye(5)
            M[:4, :4], M[:4, 4] = Phi, Gamma
            x = np.linalg.matrix_power(M, n) @ np.append(sim.x, float(sim.saturate(self._held)))
            sim.reset(x[:4], sim.t + n * ts)
            self._k += n
        while self._t_base + (self._k + 1) * ts <= t + 1e-9 * ts:
            start, dt = self._t_plant, ts / m
            volts = np.empty(m)
            arrivals = self._arrivals
            for i in range(m):
                while arrivals and arrivals[0][0] <= start + i * dt:
                    self._held = arrivals.pop(0)[1]
                volts[i] = self._held
            sim.step(volts if m > 1 else volts[0])
            self._k += 1

    def _counts(self) -> list[int]:
        x = self.plant.x
        k = self.counts_per_rev / (2.0 * math.pi)
        raw = [round(self.wiring.theta * float(x[0]) * k), round(self.wiring.alpha * float(x[1]) * k)]
        return [raw[0] - self._offset[0], raw[1] - self._offset[1]]

    # ------------------------------------------------------------------ immediate I/O

    def write_analog(self, channels: Sequence[int], num_channels: int, buffer: Sequence[float]) -> None:
        now = self._check()
        chans = _ints(channels, num_channels, "write_analog channels")
        vals = [float(v) for v in list(buffer)[:num_channels]]
        self._advance_to(now)
        for c, v in zip(chans, vals):
            if not math.isfinite(v):
                raise HILError(QERR_INVALID_ARGUMENT, f"write_analog: channel {c}: {v} is not a voltage")
            self._write(now, c, v)

    def write_digital(self, channels: Sequence[int], num_channels: int, buffer: Sequence[int]) -> None:
        self._check()  # (a QUBE's amplifier enable: the fake has no digital lines to model)

    def read_encoder(self, channels: Sequence[int], num_channels: int, buffer: Any) -> None:
        now = self._check()
        chans = _ints(channels, num_channels, "read_encoder channels")
        self._advance_to(now)
        counts = self._counts()
        for i, c in enumerate(chans):
            buffer[i] = counts[c] if c in (0, 1) else 0

    def set_encoder_counts(self, channels: Sequence[int], num_channels: int, buffer: Sequence[int]) -> None:
        now = self._check()
        self.calls.append("set_encoder_counts")
        self._advance_to(now)
        raw = [c + o for c, o in zip(self._counts(), self._offset)]
        for c, v in zip(_ints(channels, num_channels, "set_encoder_counts channels"), list(buffer)[:num_channels]):
            if c in (0, 1):
                self._offset[c] = raw[c] - int(v)

    # ------------------------------------------------------------------ the hardware-timed task

    def task_create_encoder_reader(self, samples_in_buffer: int, channels: Sequence[int], num_channels: int) -> _Task:
        self._check()
        self.calls.append("task_create_encoder_reader")
        return _Task(int(samples_in_buffer), _ints(channels, num_channels, "task channels"))

    def task_start(self, task: _Task, clock: int, frequency: float, num_samples: int) -> None:
        now = self._check()
        self.calls.append("task_start")
        if clock not in (Clock.HARDWARE_CLOCK_0, Clock.HARDWARE_CLOCK_1) or not frequency > 0:
            raise HILError(QERR_INVALID_ARGUMENT, f"task_start: clock {clock}, frequency {frequency}")
        self._advance_to(now)
        # the sample clock starts on the plant's sample grid: its samples are the plant's samples,
        # and the plant's disturbance (the paper's input disturbance, if it has one) starts with it
        task.t0, task.frequency, task.read = self._t_plant, float(frequency), 0
        self.plant.reset(self.plant.x.copy(), 0.0)
        self.plant.disturbance_on = True
        if abs(1.0 / frequency - self.plant.Ts) > 1e-12:
            raise HILError(
                QERR_INVALID_ARGUMENT, f"the fake's plant steps at {1 / self.plant.Ts:g} Hz, not {frequency:g}"
            )

    def task_read_encoder(self, task: _Task, num_samples: int, buffer: Any) -> int:
        """Block until ``num_samples`` more samples exist; fill ``buffer`` (sample-major) and return
        how many were read."""
        now = self._check()
        if task.t0 is None or task.deleted:
            raise HILError(QERR_INVALID_ARGUMENT, "task_read_encoder: the task is not running")
        period = 1.0 / task.frequency
        if self.fail_after is not None and now - task.t0 >= self.fail_after:
            self.calls.append(f"fail at {now!r}")
            msg = "an injected fault in the loop (fail_after)"
            raise ValueError(msg)
        produced = math.floor((now - task.t0) / period + 1e-9) + 1
        if produced - task.read > task.samples_in_buffer:
            raise HILError(QERR_BUFFER_OVERFLOW, "The task's buffer overflowed: the samples were not read in time.")
        last = task.read + num_samples - 1
        due = task.t0 + last * period
        if now < due:
            self._sleep(due - now)
            now = self._check()
        n = len(task.channels)
        for s in range(num_samples):
            self._advance_to(task.t0 + (task.read + s) * period)
            counts = self._counts()
            for i, c in enumerate(task.channels):
                buffer[s * n + i] = counts[c] if c in (0, 1) else 0
        task.read += num_samples
        return num_samples

    def task_stop(self, task: _Task) -> None:
        self.calls.append("task_stop")
        self._check(io=False)
        task.t0 = None

    def task_delete(self, task: _Task) -> None:
        self.calls.append("task_delete")
        self._check(io=False)
        task.deleted = True

    # ------------------------------------------------------------------ the watchdog

    def watchdog_set_analog_expiration_state(
        self, channels: Sequence[int], num_channels: int, buffer: Sequence[float]
    ) -> None:
        self._check()
        self.calls.append("watchdog_set_analog_expiration_state")
        for c, v in zip(_ints(channels, num_channels, "expiration channels"), list(buffer)[:num_channels]):
            self._wd_state[c] = float(v)

    def watchdog_start(self, timeout: float) -> None:
        now = self._check()
        self.calls.append("watchdog_start")
        self._wd_timeout = float(timeout)
        self._wd_deadline = now + self._wd_timeout

    def watchdog_reload(self) -> bool:
        now = self._check(io=False)
        if self._wd_expired or self._wd_timeout is None:
            return False
        self._wd_deadline = now + self._wd_timeout
        return True

    def watchdog_is_expired(self) -> bool:
        self._check(io=False)
        return self._wd_expired

    def watchdog_clear(self) -> None:
        self._check(io=False)
        self.calls.append("watchdog_clear")
        self._wd_expired = False
        self._wd_deadline = math.inf if self._wd_timeout is None else self._clock() + self._wd_timeout

    def watchdog_stop(self) -> None:
        self.calls.append("watchdog_stop")
        self._check(io=False)
        self._wd_timeout, self._wd_deadline = None, math.inf

    # ------------------------------------------------------------------ for tests

    def voltage_at(self, t: float) -> float:
        """The DAC's channel-0 voltage at time ``t``: the last write at or before it (0 before any)."""
        v = 0.0
        for at, c, volts in self.writes:
            if c == 0 and at <= t:
                v = volts
        return v
