"""The hardware node's loop without ROS: a Quanser HIL board's encoders and amplifier, its sample
clock, its watchdog, and the safety rules a person at the bench relies on.

:class:`HardwareRuntime` drives a board through the calls of Quanser's Python HIL API
(``quanser.hardware.HIL``, or the package's stand-in :mod:`.fakehil`), as Quanser's own examples
make them (github quanser/quanser_sdk_examples, ``python/hardware/position_control_example.py``):

* :meth:`~HardwareRuntime.open`: ``open(card_type, card_id)``, 0 V written, the encoders zeroed
  with ``set_encoder_counts`` once the link is seen at rest, the watchdog's expiration state set
  (``watchdog_set_analog_expiration_state`` at 0 V) and a hardware-timed encoder task made
  (``task_create_encoder_reader``); at the first read, ``watchdog_start`` and ``task_start`` on
  ``Clock.HARDWARE_CLOCK_0`` at ``rate_hz``;
* :meth:`~HardwareRuntime.read`: ``task_read_encoder`` paces the loop (the board's clock, not the
  OS's sleep: it blocks until the sample exists), reading every sample that is due so that a late
  wake-up never leaves the loop behind its board; ``watchdog_reload`` every sample;
* :meth:`~HardwareRuntime.on_command`: ``write_analog`` on the amplifier's channel, at once;
* :meth:`~HardwareRuntime.close`: on every exit path 0 V, then ``watchdog_stop``, ``task_stop``,
  ``task_delete`` and ``close``, each tried whatever the one before it did.

The rules, each tested against the stand-in's record of what the amplifier received:

* a stale command gives 0 V within ``command_timeout`` (checked at every sample);
* a NaN or infinite command gives 0 V, and is counted; one beyond ``voltage_limit`` is clipped
  and counted;
* a second sender (the node's judgement) is held at 0 V while it sends;
* ``|theta|`` or ``|alpha|`` past its limit gives 0 V *latched*: a fault that only :meth:`clear_fault`
  ends (the node's ``~/clear_fault`` service, or a restart), never the next good sample, and
  only once the angles are back within their limits;
* an expired board watchdog, or a board that fails, is a failure: the loop stops and does not
  resume by itself.

Signs: Quanser's rotflex model reads the link's encoder through -1 and drives the amplifier through
-1 (``alpha_sign`` and ``voltage_sign`` -1 by default); ``flexjoint rig-check`` finds them on a
bench. Positions are published in the model's convention, volts are taken in it.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flexjoint_ros.errors import ConfigError
from flexjoint_ros.runtime.stats import Percentiles

__all__ = ["QUANSER_INSTALL", "HardwareRuntime", "HardwareSample", "HardwareSettings", "board_message", "open_board"]

#: What to say where Quanser's Python HIL API is not installed (Quanser's SDK READMEs).
QUANSER_INSTALL = (
    "card_type {card!r} needs Quanser's Python HIL API (quanser.hardware), which is not installed: install "
    "Quanser's SDK and its Python packages (github quanser/quanser_sdk_examples says how; it is not on the "
    "package index). Quanser's SDK for Windows supports the Q2-USB, Q8-USB and QPIDe; its Linux SDK (Ubuntu "
    "24.04+) the QUBE-Servo 2/3, not the Q2/Q8. Or run card_type:=fake, the package's stand-in board"
)


@dataclass(frozen=True)
class HardwareSettings:
    card_type: str = "fake"
    card_id: str = "0"
    encoder_channels: tuple[int, int] = (0, 1)
    analog_channel: int = 0
    counts_per_rev: tuple[int, int] = (4096, 4096)
    theta_sign: int = 1
    alpha_sign: int = -1
    voltage_sign: int = -1
    voltage_limit: float = 10.0
    theta_limit: float = math.pi / 2  # the courseware's +/-90 degrees
    alpha_limit: float = math.pi / 2  # the courseware's +/-90 degrees
    command_timeout: float = 0.05
    watchdog_timeout: float = 0.1
    rate_hz: float = 1000.0
    #: the link is at rest when its counts have not moved for this long (s) ...
    rest_time: float = 0.5
    #: ... and it must be so within this long of the open (s)
    rest_timeout: float = 10.0

    @property
    def sample_time(self) -> float:
        return 1.0 / self.rate_hz

    @classmethod
    def from_config(cls, cfg: Any, **changes: Any) -> HardwareSettings:
        """From the hardware node's validated parameters (parameters.HardwareConfig), ``changes`` over them."""
        values = {
            "card_type": cfg.card_type,
            "card_id": cfg.card_id,
            "encoder_channels": (cfg.encoder_channels[0], cfg.encoder_channels[1]),
            "analog_channel": cfg.analog_channel,
            "counts_per_rev": (cfg.counts_per_rev[0], cfg.counts_per_rev[1]),
            "theta_sign": cfg.theta_sign,
            "alpha_sign": cfg.alpha_sign,
            "voltage_sign": cfg.voltage_sign,
            "voltage_limit": cfg.voltage_limit,
            "theta_limit": cfg.theta_limit,
            "alpha_limit": cfg.alpha_limit,
            "command_timeout": cfg.command_timeout,
            "watchdog_timeout": cfg.watchdog_timeout,
            "rate_hz": cfg.rate_hz,
        }
        return cls(**{**values, **changes})


def open_board(
    settings: HardwareSettings,
    *,
    fake_plant: Any = None,
    record_path: str | None = None,
    fail_after: float | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> HardwareRuntime:
    """The runtime on the board ``settings`` name: ``fake`` (runtime/fakehil.py, ``fake_plant`` behind
    it, on ``clock`` and ``sleep``: a test's virtual time) or Quanser's ``quanser.hardware``, imported
    only now: ConfigError in one line, naming what to install, where it is not installed. The board
    is not opened yet (:meth:`HardwareRuntime.open`)."""
    if settings.card_type == "fake":
        from flexjoint_ros.runtime import fakehil

        card = fakehil.HIL(
            plant=fake_plant,
            counts_per_rev=settings.counts_per_rev[0],
            record_path=record_path,
            fail_after=fail_after,
            clock=clock,
            sleep=sleep,
        )
        return HardwareRuntime(card, settings, clock=clock, sleep=sleep, task_clock=fakehil.Clock.HARDWARE_CLOCK_0)
    try:
        from quanser.hardware import HIL, Clock  # type: ignore[import-not-found]
    except ImportError:
        raise ConfigError(QUANSER_INSTALL.format(card=settings.card_type)) from None
    return HardwareRuntime(HIL(), settings, task_clock=Clock.HARDWARE_CLOCK_0)


def board_message(exc: BaseException) -> str:
    """A board's error in words: a HILError's ``get_error_message()``, else the exception's text."""
    get = getattr(exc, "get_error_message", None)
    return str(get()) if callable(get) else str(exc)


@dataclass(frozen=True, slots=True)
class HardwareSample:
    """The newest sample read: its index on the board's clock, stamp (ns), angles (rad, the model's
    signs), raw counts, and the voltage the amplifier holds (V, the model's sign)."""

    index: int
    stamp_ns: int
    t: float
    positions: tuple[float, float]
    counts: tuple[int, int]
    applied: float


@dataclass
class HardwareCounters:
    samples: int = 0
    reads: int = 0
    commands: int = 0
    refused_nonfinite: int = 0
    clipped: int = 0
    timeouts: int = 0
    held: int = 0  # commands replaced by 0 V while a second sender was held or a fault latched
    faults: int = 0
    clears: int = 0
    on_time: int = 0
    late: int = 0
    skipped: int = 0
    longest_skip: int = 0


@dataclass
class HardwareRuntime:
    card: Any
    settings: HardwareSettings
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    #: the wall clock the stamps are on (ns), sampled once at the start
    wall_ns: Callable[[], int] = time.time_ns
    #: the board's clock the task runs on: ``Clock.HARDWARE_CLOCK_0`` of the card's module (0 in both)
    task_clock: Any = 0
    counters: HardwareCounters = field(default_factory=HardwareCounters)
    lateness: Percentiles = field(default_factory=Percentiles)
    #: a latched fault (an angle past its limit), in words; None when clear
    fault: str | None = None
    #: the loop has stopped for good (an expired watchdog, a board that failed), in words
    failed: str | None = None
    #: a second sender is being held (the node's judgement)
    exclusive_hold: bool = False
    opened: bool = False
    started: bool = False
    closed: bool = False
    close_errors: list[str] = field(default_factory=list)
    _task: Any = None
    _t0: float = 0.0
    _t0_ns: int = 0
    _read: int = 0
    _last_command: float | None = None
    _timed_out: bool = False
    _applied: float = 0.0
    _last: HardwareSample | None = None
    _buf: Any = None

    def __post_init__(self) -> None:
        s = self.settings
        self._channels = np.array(s.encoder_channels, dtype=np.int32)
        self._analog = np.array([s.analog_channel], dtype=np.int32)
        self._volts = np.zeros(1, dtype=np.float64)
        self._per_count = (2.0 * math.pi / s.counts_per_rev[0], 2.0 * math.pi / s.counts_per_rev[1])
        self._samples_in_buffer = max(16, math.ceil(0.1 * s.rate_hz))  # as Quanser's example: 0.1 s
        self._buf = np.zeros(2 * self._samples_in_buffer, dtype=np.int32)

    # ------------------------------------------------------------------ open, close

    def open(self) -> None:
        """Open the board, 0 V, zero the encoders once the link is at rest, arm the watchdog,
        start the sample clock. Raises the board's error (the caller closes)."""
        s, card = self.settings, self.card
        card.open(s.card_type, s.card_id)
        self.opened = True
        self._write(0.0)
        self._wait_for_rest()
        card.set_encoder_counts(self._channels, 2, np.zeros(2, dtype=np.int32))
        card.watchdog_set_analog_expiration_state(self._analog, 1, np.zeros(1, dtype=np.float64))
        self._task = card.task_create_encoder_reader(self._samples_in_buffer, self._channels, 2)
        self._last_command = None

    def start(self) -> None:
        """Arm the watchdog and start the sample clock: at the first read, so that whatever the
        caller builds after :meth:`open` (a node's publishers, a composed controller) cannot let the
        watchdog expire or the task's buffer fill before the loop runs."""
        s, card = self.settings, self.card
        self._t0, self._t0_ns = self.clock(), self.wall_ns()
        card.task_start(self._task, self.task_clock, s.rate_hz, card.INFINITE)
        card.watchdog_start(s.watchdog_timeout)  # from here on each sample reloads it
        self.started = True

    def _wait_for_rest(self) -> None:
        """Read the encoders until they have not moved for ``rest_time`` (a swinging link zeroed
        would put its offset into every later reading)."""
        s, card = self.settings, self.card
        counts = np.zeros(2, dtype=np.int32)
        card.read_encoder(self._channels, 2, counts)
        last, since, start = counts.copy(), self.clock(), self.clock()
        while True:
            self.sleep(0.01)
            card.read_encoder(self._channels, 2, counts)
            now = self.clock()
            if not np.array_equal(counts, last):
                last, since = counts.copy(), now
            elif now - since >= s.rest_time:
                return
            if now - start > s.rest_timeout:
                msg = (
                    f"the link did not come to rest within {s.rest_timeout:g} s (counts still moving: {list(counts)}); "
                    "hold it still, or let it settle, and start again"
                )
                raise RuntimeError(msg)

    def close(self) -> list[str]:
        """0 V, then watchdog_stop, task_stop, task_delete and close, each tried whatever the one
        before did; returns what failed, in words (also kept in ``close_errors``)."""
        if self.closed or not self.opened:
            self.closed = True
            return []
        self.closed = True
        card, task = self.card, self._task
        steps: list[tuple[str, Callable[[], Any]]] = [
            ("0 V", lambda: self._write(0.0)),
            ("watchdog_stop", card.watchdog_stop),
        ]
        if task is not None:
            steps += [("task_stop", lambda: card.task_stop(task)), ("task_delete", lambda: card.task_delete(task))]
        steps.append(("close", card.close))
        for what, call in steps:
            try:
                call()
            except Exception as exc:
                self.close_errors.append(f"{what}: {board_message(exc)}")
        return self.close_errors

    # ------------------------------------------------------------------ the loop

    def next_due(self) -> float:
        """When the next sample exists on the board's clock (this runtime's ``clock``); now, before
        the start."""
        if not self.started:
            return self.clock()
        return self._t0 + self._read * self.settings.sample_time

    def read(self) -> HardwareSample | None:
        """Every sample that is due (blocking on the board's clock for the next one), the watchdog
        reloaded, the rules applied; the newest sample, or None once the loop has failed."""
        if self.failed is not None:
            return None
        if not self.started:
            try:
                self.start()
            except Exception as exc:
                self._fail(self._why(exc))
                return None
        s, card = self.settings, self.card
        ts = s.sample_time
        due = math.floor((self.clock() - self._t0) / ts + 1e-9) + 1
        n = min(max(1, due - self._read), self._samples_in_buffer)
        try:
            got = card.task_read_encoder(self._task, n, self._buf)
            if not card.watchdog_reload():
                self._fail("the board's watchdog expired (the loop missed it): 0 V held by the board")
                return None
        except Exception as exc:
            self._fail(self._why(exc))
            return None
        if got <= 0:
            self._fail(f"the board's task read {got} samples")
            return None
        self._read += got
        c = self.counters
        c.reads += 1
        c.samples += got
        # on-time accounting, as the simulated plant's: the newest sample read within Ts/2 of when it
        # existed is on time; later is late; those read at once behind it were skipped by the loop
        late_s = self.clock() - (self._t0 + (self._read - 1) * ts)
        self.lateness.add(max(late_s, 0.0))
        if late_s <= ts / 2:
            c.on_time += 1
        else:
            c.late += 1
        c.skipped += got - 1
        c.longest_skip = max(c.longest_skip, got - 1)
        c0, c1 = int(self._buf[2 * (got - 1)]), int(self._buf[2 * (got - 1) + 1])
        theta = s.theta_sign * c0 * self._per_count[0]
        alpha = s.alpha_sign * c1 * self._per_count[1]
        index = self._read - 1
        now = self.clock()
        self._check_limits(theta, alpha)
        self._check_timeout(now)
        sample = HardwareSample(
            index=index,
            stamp_ns=self._t0_ns + round(index * ts * 1e9),
            t=index * ts,
            positions=(theta, alpha),
            counts=(c0, c1),
            applied=self._applied,
        )
        self._last = sample
        return sample

    def _check_limits(self, theta: float, alpha: float) -> None:
        s = self.settings
        for name, value, limit in (("theta", theta, s.theta_limit), ("alpha", alpha, s.alpha_limit)):
            if abs(value) > limit and self.fault is None:
                self.fault = (
                    f"{name} {math.degrees(value):+.1f} deg is past its limit of {math.degrees(limit):.1f} deg: "
                    "0 V latched until cleared (~/clear_fault, or a restart)"
                )
                self.counters.faults += 1
                self._safe_write(0.0)

    def _check_timeout(self, now: float) -> None:
        timeout = self.settings.command_timeout
        last = self._t0 if self._last_command is None else self._last_command
        if not self._timed_out and now - last > timeout:
            self._timed_out = True
            if self._last_command is not None:
                self.counters.timeouts += 1
            self._safe_write(0.0)

    def on_command(self, volts: float, now: float) -> None:
        """A command from the controller (V, the model's sign): to the amplifier at once, unless a
        rule says 0 V."""
        if self.failed is not None or not self.opened or self.closed:
            return
        self.counters.commands += 1
        self._last_command, self._timed_out = now, False
        v = float(volts)
        if not math.isfinite(v):
            self.counters.refused_nonfinite += 1
            v = 0.0
        lim = self.settings.voltage_limit
        if abs(v) > lim:
            self.counters.clipped += 1
            v = math.copysign(lim, v)
        if self.fault is not None or self.exclusive_hold:
            self.counters.held += 1
            v = 0.0
        self._safe_write(v)

    def clear_fault(self) -> tuple[bool, str]:
        """End a latched fault, on purpose: only once both angles are back within their limits."""
        if self.fault is None:
            return True, "no fault to clear"
        last = self._last
        s = self.settings
        if last is not None and (abs(last.positions[0]) > s.theta_limit or abs(last.positions[1]) > s.alpha_limit):
            return False, f"still past a limit: theta {math.degrees(last.positions[0]):+.1f} deg, alpha " + (
                f"{math.degrees(last.positions[1]):+.1f} deg; bring the arm back by hand first"
            )
        was, self.fault = self.fault, None
        self.counters.clears += 1
        return True, f"cleared: {was.split(':')[0]}"

    # ------------------------------------------------------------------ the amplifier

    def _write(self, volts: float) -> None:
        self._volts[0] = self.settings.voltage_sign * volts
        self.card.write_analog(self._analog, 1, self._volts)
        self._applied = volts

    def _safe_write(self, volts: float) -> None:
        try:
            self._write(volts)
        except Exception as exc:
            self._fail(self._why(exc))

    @property
    def timed_out(self) -> bool:
        """No command for ``command_timeout``: 0 V until the next."""
        return self._timed_out

    @property
    def last(self) -> HardwareSample | None:
        """The newest sample read."""
        return self._last

    def _why(self, exc: BaseException) -> str:
        """A board error in words; an expired watchdog (which makes the board refuse I/O) named as such."""
        try:
            expired = bool(self.card.watchdog_is_expired())
        except Exception:
            expired = False
        if expired:
            return "the board's watchdog expired (the loop missed it): 0 V held by the board"
        return f"the board failed: {board_message(exc)}"

    def _fail(self, why: str) -> None:
        """The loop stops for good; 0 V at once where the board still takes it (an expired watchdog
        holds 0 V by itself; a failing board may take nothing)."""
        if self.failed is None:
            self.failed = why
            with contextlib.suppress(Exception):  # the board refuses: its own state holds, and close tries again
                self._write(0.0)

    def diagnostics(self) -> dict[str, object]:
        """The counters, under the simulated plant's names where they mean the same (a run's summary
        reads either): ``steps``, ``t``, the on-time accounting."""
        c, s, last = self.counters, self.settings, self._last
        accounted = c.on_time + c.late + c.skipped
        l99, lmax = self.lateness.percentiles(99, 100)
        return {
            "card": f"{s.card_type} {s.card_id}",
            "steps": c.samples,
            "t": last.t if last is not None else 0.0,
            "samples_on_time": c.on_time,
            "samples_late": c.late,
            "samples_skipped": c.skipped,
            "longest_skip_s": c.longest_skip * s.sample_time,
            "on_time_fraction": (c.on_time / accounted) if accounted else None,
            "lateness_p99_s": l99,
            "lateness_max_s": lmax,
            "commands": c.commands,
            "refused_nonfinite": c.refused_nonfinite,
            "clipped": c.clipped,
            "timeouts": c.timeouts,
            "held_commands": c.held,
            "faults": c.faults,
            "clears": c.clears,
            "fault": self.fault or "",
            "failed": self.failed or "",
            "applied_v": self._applied,
            "counts": list(last.counts) if last is not None else [],
        }
