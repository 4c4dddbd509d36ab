"""The plant's loop without ROS: sample deadlines, commands, watchdog, accounting.

:class:`PlantRuntime` is driven with plain values -- wall-clock seconds
(``time.monotonic()`` in the node, any clock in a test) and volts -- and
returns the samples to publish. The node only moves them to and from topics.

Free-running, sample ``k`` is due at ``start + k Ts`` (absolute deadlines, as a
HIL board's sample clock: a late wake-up does not shift later samples). A call
to :meth:`PlantRuntime.tick` at or after a deadline advances the joint to the
newest sample that is due and returns it; a sample published more than
``Ts/2`` after its deadline counts as *late*, one that was due but overtaken
by a newer one before it could be published counts as *skipped* (the joint
still moves through it, holding the voltage: the physical world does not
wait). Each sample is advanced in ``substeps`` exact sub-steps, each holding
the latest command that had arrived by its start, as a DAC updates when a
command arrives.

Lockstep, the joint advances one sample per command, so a run is
deterministic (simulated time). Paced (``real_time_factor`` > 0, 1 by
default in the shipped configuration), sample ``k`` is not published before
the wall clock reaches ``start + k Ts / real_time_factor``: simulated time
never runs ahead of the wall clock, and a late machine slows the simulation
down without changing a single sample. How closely the pace was held (samples
published within half a wall-clock sample of their time, the longest lag) is
counted as information. Unpaced (0), each command's sample goes out at once:
as fast as the loop can go. A lockstep plant waiting longer than
``stall_timeout`` (wall clock) for a command says so (:attr:`peer_missing`):
its time stands still, nothing is lost, and it goes on when a command comes.

Safety, like the Quanser HIL watchdog: no command for ``command_timeout`` ->
0 V (one trip counted); a NaN or infinite command -> refused, counted, 0 V;
beyond ``voltage_limit`` -> saturated, counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flexjoint_ros.core.plant import PlantSimulator
from flexjoint_ros.runtime.stats import Percentiles

__all__ = ["STATE_LABELS", "SUBSTEPS", "PlantRuntime", "PlantSample", "joint_efforts"]

#: Sub-steps per sample free-running: a command acts from the tenth of a sample it arrived in.
SUBSTEPS = 10
#: The columns of plant/state: the true state and the voltage applied over the sample.
STATE_LABELS = "stamp,t,theta,alpha,theta_dot,alpha_dot,voltage"


def joint_efforts(applied: float) -> tuple[float, float]:
    """A sample's joint_states efforts: the servo's is the voltage applied over the sample before
    (V; exactly 0 while the plant has no command), the arm's 0 (no actuator). The controller reads
    the first back to know its commands act (``ControllerRuntime.applied_from_effort``)."""
    return (applied, 0.0)


@dataclass(frozen=True, slots=True)
class PlantSample:
    """One sample to publish: its index, stamp (ns on the sample clock) and readings."""

    index: int
    stamp_ns: int
    t: float
    positions: tuple[float, float]
    state: tuple[float, float, float, float]
    applied: float
    """The voltage applied over the sample that led here, V."""


@dataclass
class PlantCounters:
    commands: int = 0
    refused_nonfinite: int = 0
    saturated_commands: int = 0
    watchdog_trips: int = 0
    published: int = 0
    on_time: int = 0
    late: int = 0
    skipped: int = 0
    #: the longest run of consecutive samples that were skipped
    longest_skip: int = 0
    #: lockstep: times the controller was missing for stall_timeout, and the longest wait, s
    command_stalls: int = 0
    longest_wait: float = 0.0


@dataclass
class PlantRuntime:
    """The plant loop. ``sim`` is advanced in place; ``max_steps`` ends the run."""

    sim: PlantSimulator
    sample_time: float
    voltage_limit: float
    command_timeout: float
    lockstep: bool = False
    max_steps: int | None = None
    #: lockstep: simulated seconds per wall-clock second (0: as fast as possible)
    real_time_factor: float = 0.0
    #: lockstep: wall-clock seconds without a command before the controller is called missing
    stall_timeout: float = 1.0
    #: lockstep: waiting longer than stall_timeout for a command (the controller is gone or stalled)
    peer_missing: bool = False
    counters: PlantCounters = field(default_factory=PlantCounters)
    latency: Percentiles = field(default_factory=Percentiles)
    lateness: Percentiles = field(default_factory=Percentiles)
    done: bool = False
    watchdog_active: bool = False
    #: more than one source of commands: hold 0 V (set by the node from the graph)
    exclusive_hold: bool = False
    started: bool = False
    _t0_wall: float = 0.0
    _t0_ns: int = 0
    _arrivals: list[tuple[float, float]] = field(default_factory=list)
    _held: float = 0.0
    _applied: float = 0.0
    _last_command: float | None = None
    _last_publish: float | None = None
    _answered: bool = True
    _waiting: bool = False
    _first_tick: float | None = None
    _last_tick: float | None = None
    #: lockstep, paced: the wall time of sample 0 on the pace clock, and a sample stepped but not yet due
    _pace_t0: float = 0.0
    _due: bool = False
    _now: float = 0.0  # the latest wall time given to tick or on_command

    # ------------------------------------------------------------------ start

    def start(self, now: float, stamp0_ns: int) -> PlantSample | None:
        """Start the sample clock at wall time ``now``; sample 0 is stamped ``stamp0_ns``."""
        self.started = True
        self._t0_wall = self._pace_t0 = now
        self._t0_ns = stamp0_ns
        return self._publish(now)

    @property
    def paced(self) -> bool:
        return self.lockstep and self.real_time_factor > 0.0

    def _pace_time(self) -> float:
        """Paced lockstep: the wall time at which the current sample is due."""
        return self._pace_t0 + self.sim.steps * self.sample_time / self.real_time_factor

    def next_deadline(self) -> float | None:
        """Wall time of the next sample to publish (free-running, or paced lockstep), else None."""
        if not self.started or self.done:
            return None
        if self.lockstep:
            return self._pace_time() if self._due else None
        return self._t0_wall + (self.sim.steps + 1) * self.sample_time

    def pending_due(self) -> float | None:
        """Paced lockstep: the wall time of the stepped sample waiting for its time, else None."""
        return self._pace_time() if self._due and not self.done else None

    def _paced_publish(self, now: float) -> PlantSample | None:
        """Paced lockstep: publish the stepped sample if its wall time has come, counting its lag."""
        due = self._pace_time()
        if now < due:
            self._due = True
            return None
        self._due = False
        wall_ts = self.sample_time / self.real_time_factor
        lag = now - due
        self.lateness.add(lag)
        if lag > wall_ts / 2:
            self.counters.late += 1
        else:
            self.counters.on_time += 1
        if lag > max(0.1, 100 * wall_ts):
            # far behind (a stall): re-base the pace clock rather than run flat out to catch up
            self._pace_t0 = now - self.sim.steps * wall_ts
        if self._first_tick is None:
            self._first_tick = now
        self._last_tick = now
        return self._publish(now)

    # ------------------------------------------------------------------ commands

    def on_command(self, volts: float, now: float) -> PlantSample | None:
        """A command arrived at ``now``; in lockstep, the next sample it produced."""
        c = self.counters
        c.commands += 1
        self._now = now
        if self._last_publish is not None and not self._answered:
            self.latency.add(now - self._last_publish)
            self._answered = True
        v = float(volts)
        if not math.isfinite(v):
            c.refused_nonfinite += 1
            v = 0.0
        elif abs(v) > self.voltage_limit:
            c.saturated_commands += 1
        self._arrivals.append((now, v))
        self._last_command = now
        self.watchdog_active = False
        if self.lockstep and self._waiting and not self.done:
            self._waiting = False
            self.peer_missing = False
            if self._last_publish is not None:
                self.counters.longest_wait = max(self.counters.longest_wait, now - self._last_publish)
            self._arrivals.clear()
            self._applied = float(self.sim.step(v))
            return self._paced_publish(now) if self.paced else self._publish(now)
        return None

    @property
    def holding(self) -> bool:
        """0 V is held against the controller's commands (its watchdog, or two senders)."""
        return self.watchdog_active or self.exclusive_hold

    def hold_zero(self, now: float) -> bool:
        """True when 0 V must be held: no command yet, or the watchdog has tripped."""
        if self._last_command is None or self.exclusive_hold:
            return True  # the watchdog is armed by the first command; two masters: neither
        if now - self._last_command > self.command_timeout:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.counters.watchdog_trips += 1
            return True
        return False

    # ------------------------------------------------------------------ stepping

    def tick(self, now: float) -> PlantSample | None:
        """Free-running: advance to the newest sample due at ``now`` and return it.
        Lockstep: publish a paced sample whose time has come; watch for a missing controller."""
        self._now = now
        if self.lockstep:
            if self._due and not self.done:
                return self._paced_publish(now)
            waited = now - self._last_publish if self._waiting and self._last_publish is not None else 0.0
            if waited > self.stall_timeout and not self.peer_missing:
                self.peer_missing = True
                self.counters.command_stalls += 1
            return None
        deadline = self.next_deadline()
        if deadline is None or now < deadline:
            return None
        Ts = self.sample_time
        due = int((now - self._t0_wall) / Ts + 1e-9)
        if self.max_steps is not None:
            due = min(due, self.max_steps)
        n = max(due - self.sim.steps, 1)
        for i in range(n):
            self._advance_one(self._t0_wall + self.sim.steps * Ts, now)
            if i < n - 1:
                self.counters.skipped += 1
        self.counters.longest_skip = max(self.counters.longest_skip, n - 1)
        if self._first_tick is None:
            self._first_tick = now
        self._last_tick = now
        late = now - (self._t0_wall + self.sim.steps * Ts)
        self.lateness.add(late)
        if late > Ts / 2:
            self.counters.late += 1
        else:
            self.counters.on_time += 1
        return self._publish(now)

    def _advance_one(self, start: float, now: float) -> None:
        """Advance one sample that began at wall time ``start``."""
        held = self._held
        arrivals, self._arrivals = self._arrivals, []
        m = self.sim.substeps
        dt = self.sample_time / m
        if self.hold_zero(min(now, start + self.sample_time)):
            volts = np.zeros(m)
            arrivals, held = [], 0.0
        else:
            volts = np.empty(m)
            j = 0
            for i in range(m):
                # the latest command that had arrived by the start of this sub-step
                while j < len(arrivals) and arrivals[j][0] <= start + i * dt:
                    held = arrivals[j][1]
                    j += 1
                volts[i] = held
            # commands that arrived after the last sub-step began act from the next one
            for _, v in arrivals[j:]:
                held = v
        self._held = held
        self._applied = float(self.sim.step(volts)[-1])

    def _publish(self, now: float) -> PlantSample | None:
        if self.max_steps is not None and self.sim.steps >= self.max_steps:
            self.done = True  # the last sample's command has been applied: nothing more to publish
            return None
        sim = self.sim
        pos = sim.measure()
        self._last_publish = now
        self._answered = False
        self._waiting = self.lockstep
        self.counters.published += 1
        x = sim.x
        return PlantSample(
            index=sim.steps,
            stamp_ns=self._t0_ns + round(sim.t * 1e9),
            t=sim.t,
            positions=(float(pos[0]), float(pos[1])),
            state=(float(x[0]), float(x[1]), float(x[2]), float(x[3])),
            applied=self._applied,
        )

    # ------------------------------------------------------------------ reporting

    def waiting_for(self) -> float:
        """Lockstep: how long the published sample had waited for its command at the last call, s."""
        if not (self.lockstep and self._waiting and self._last_publish is not None) or self.done:
            return 0.0
        return max(0.0, self._now - self._last_publish)

    def diagnostics(self) -> dict[str, object]:
        c = self.counters
        accounted = c.on_time + c.late + c.skipped
        span = (self._last_tick - self._first_tick) if self._first_tick is not None and self._last_tick else 0.0
        ticks = c.on_time + c.late
        p50, p99, pmax = self.latency.percentiles(50, 99, 100)
        l99, lmax = self.lateness.percentiles(99, 100)
        return {
            "t": self.sim.t,
            "steps": self.sim.steps,
            "commands": c.commands,
            "refused_nonfinite": c.refused_nonfinite,
            "saturated_commands": c.saturated_commands,
            "watchdog_trips": c.watchdog_trips,
            "watchdog_active": self.watchdog_active,
            "exclusive_hold": self.exclusive_hold,
            "holding": self.holding,
            "samples_published": c.published,
            "samples_on_time": c.on_time,
            "samples_late": c.late,
            "samples_skipped": c.skipped,
            "longest_skip_s": c.longest_skip * self.sample_time,
            "on_time_fraction": (c.on_time / accounted) if accounted else None,
            "lateness_p99_s": l99,
            "lateness_max_s": lmax,
            "latency_p50_s": p50,
            "latency_p99_s": p99,
            "latency_max_s": pmax,
            "achieved_rate_hz": (ticks - 1) / span if span > 0 and ticks > 1 else None,
            "real_time_factor": self.real_time_factor if self.lockstep else None,
            "command_stalls": c.command_stalls,
            "longest_wait_s": c.longest_wait,
            "peer_missing": self.peer_missing,
            "waiting_s": self.waiting_for(),
            "done": self.done,
            "voltage_limit": self.voltage_limit,
            "sample_time": self.sample_time,
        }
