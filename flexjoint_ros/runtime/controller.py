"""The controller's loop without ROS: measurement checks, time base, catch-up, supervision.

:class:`ControllerRuntime` takes measurements as plain values --
``on_measurement(stamp_ns, names, positions, velocities, now)`` with ``now``
the wall clock in seconds on the clock the plant stamps with -- and returns
what to publish (:class:`ControlOutput`), or ``None``. ``tick(now)`` runs the
wall-clock timer trigger and the supervision; ``on_timer(sim_ns)`` is the
timer trigger on simulated time (lockstep): the timer of the sample stamped
``sim_ns`` steps on that sample's measurement, whichever of the two comes first.

What it guarantees, each tested on the runtime with an injected clock:

* a measurement with wrong names or lengths, a non-finite value or a stamp
  that does not advance is ignored and counted under a fixed set of reasons
  (:data:`REASONS`);
* free-running, the plant's sample clock is tracked as an offset to the wall
  clock: a stamp more than ``stamp_tolerance`` samples ahead of it is
  rejected (``stamp_in_future``), one that far behind is *stale* -- a backlog
  delivered after a stall, history rather than work -- and is dropped. A new
  time base that holds for ``resync_samples`` consecutive samples (a
  restarted plant, a clock step) is re-synchronised to; one stray message is
  not, and nothing can lock the loop out for longer than that;
* no good measurement for ``measurement_timeout`` -> 0 V (``tick`` returns it)
  and, at the next good one, a re-initialisation at that (newest) state;
  in lockstep the plant's time waits for the controller, so a silence is a
  stall, not lost samples: it is counted and the state is kept (the run
  stays deterministic however loaded the machine is);
* samples that never arrived (a lossy network) are caught up over, up to
  ``measurement_timeout``; a longer gap re-initialises instead.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import ControlStep, Gains, UdeSlidingModeController
from flexjoint_ros.core.filters import PhaseEstimator
from flexjoint_ros.core.model import ReferenceModel
from flexjoint_ros.core.observer import KalmanObserver
from flexjoint_ros.core.statefeedback import StateFeedbackController
from flexjoint_ros.runtime.senders import command_tag, stamp_tag

__all__ = ["INTERNALS_LABELS", "JOINT_NAMES", "REASONS", "ControlOutput", "ControllerRuntime"]

JOINT_NAMES = ("servo", "arm")
INTERNALS_LABELS = "stamp,u,u_unclipped,sigma,e_hat,u_eq,u_n,u_m,tracking_error,z1,z2,z3,z4,zm1,zm2,zm3,zm4"

#: Why a measurement was ignored: the keys of ``ControllerRuntime.rejected``.
REASONS = (
    "joint_names",
    "lengths",
    "non_finite",
    "stamp_not_advancing",
    "stamp_in_future",
    "stale",
)


#: Free-running: the fastest delivery (now - stamp) within this of 0 s says the plant stamps on
#: this host's wall clock (a local delivery takes well under a millisecond).
SHARED_CLOCK_SKEW = 0.005

#: the samples' ages a typical one is the median of (detune_age), and the round trips measured
AGES_KEPT = 64
#: the last samples taken whose periods give the share missed (a spell of stalls detunes within it)
MISSED_WINDOW = 16
#: ...in which this many gaps are a spell of stalls (one long stall is a gap, handled as one)
SPELL_GAPS = 3
#: ...and the share missed in a spell that detunes the law one level (each further level: half the
#: rest). Composed runs with 1 kHz of another's bad joint_states beside a busy process lose a
#: quarter to a third of their samples, one or two at a time: judged from a half, all three of
#: benchmarks/bench_badmsgs.py --runs 1 ran away (337-449 % past the set-point, at 0cfb2ea); from a
#: quarter, 2 of 6 of --runs 2 in as slow an hour (docs/explanation/real-time.md).
MISSED_DETUNE = 0.25
#: the commands sent whose round trip may still be measured (each by the tag of its sample)
TRIPS_PENDING = 256


def _finite(values: Sequence[float], idx: Sequence[int]) -> np.ndarray | None:
    """``values`` at ``idx`` as an array, or None where one of them is not finite."""
    taken = [values[i] for i in idx]
    return np.array(taken, dtype=np.float64) if all(map(math.isfinite, taken)) else None


def _uncounted(key: str, text: str) -> None:
    """A rejection already counted (ControllerRuntime.accept's count=False)."""


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """The command to publish, and the internals row (``INTERNALS_LABELS``)."""

    u: float
    internals: list[float]


@dataclass
class ControllerRuntime:
    #: the filtered derivative, or the model-based observer (velocity_source "observer")
    estimator: PhaseEstimator | KalmanObserver
    controller: UdeSlidingModeController | StateFeedbackController
    command: Command
    sample_time: float
    measurement_timeout: float
    velocities_from_message: bool = False
    lockstep: bool = False
    timer_trigger: bool = False
    #: [theta, alpha] as named in joint_states: found by name, in any order, other joints ignored
    joint_names: tuple[str, ...] = JOINT_NAMES
    stamp_tolerance: int = 5
    resync_samples: int = 20
    #: After a gap, samples the velocity filter runs alone (0 V) before the
    #: controller is re-initialised at its estimate: a re-start at rest would
    #: put the reference model at zero velocity under a moving joint.
    warmup_samples: int = 10
    steps: int = 0
    missed: int = 0
    timeouts: int = 0
    resyncs: int = 0
    reinitialisations: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    #: (step index from which they apply, k, tau) for every accepted change
    gain_changes: list[tuple[int, float, float]] = field(default_factory=list)
    #: the last rejection, in words, for a throttled log line
    last_reason: str = ""
    started: bool = False
    stale: bool = False
    override: float | None = None
    _t0_ns: int = 0
    _last_stamp: int | None = None
    _last_good: float = 0.0
    _offset: float | None = None
    _latest: tuple[np.ndarray, np.ndarray | None, int] | None = None
    _suspect: list[tuple[int, float]] = field(default_factory=list)
    _next_timer: float | None = None
    #: lockstep timer: the simulated time (ns) of a timer whose sample has not arrived yet
    _due_ns: int | None = None
    #: lockstep timer: the stamp of the last sample stepped on
    _stepped_ns: int | None = None
    _warming: int = 0
    _stalled: bool = False
    #: After a gap, resume with a recovery to the model at rest (core/controller.py); False:
    #: the plain re-initialisation at the joint's state (for comparison: bench_faults.py).
    recover_after_gaps: bool = True
    #: Free-running: a measurement taken more than this many samples after its time is
    #: a backlog's (a starved loop takes its queue at once): too late for its command.
    backlog_after: int = 5
    backlogs: int = 0
    backlog_samples: int = 0
    #: Starved (a backlog came): until no backlog has come for ``starved_release`` s, the UDE's
    #: time constant times ``starved_tau_factor`` (an estimator slower than the gaps it sees) and
    #: the surface pole k times ``starved_k_factor`` (the surface holds the loop instead).
    starved_tau_factor: float = 2.0
    starved_k_factor: float = 2.0
    starved_release: float = 1.0
    starved_episodes: int = 0
    #: Free-running: samples this late (s; their typical age, the median of the last 64, or half the
    #: round trip measured where that is longer: _measure_trip) detune the law as a starved loop is, and further
    #: as they come later: the time constant times ``starved_tau_factor`` to the power n for the
    #: least n with age <= detune_age * 2**(n-1), at most three. On the shipped 1 kHz loop a round trip
    #: of 2 x 2 ms made the filtered loop run away (601 % past the set-point, 1741 samples at the
    #: limit; runtime/inject.run_jittered), tau doubled held to 2 x 3 ms, times four to 2 x 4 ms
    #: and times eight to 2 x 6 ms. A typical age below ``detune_age``, the shipped loop's own, keeps
    #: the paper's gains; detuned, until the age has been below 0.7 of it for ``starved_release`` s.
    #: Most samples never coming detunes it too (the n-th level past 1 - 2**-(n+1) of them missing,
    #: kept while more than 0.4 are: _watch_age). 0: never.
    detune_age: float = 1e-3
    detune_episodes: int = 0
    _ages: deque[float] = field(init=False)
    _slots: deque[int] = field(init=False)
    _typical_age: float = 0.0
    _missed_share: float = 0.0
    #: the power of starved_tau_factor the gains are slowed by now (0: as set)
    _level: int = 0
    _backlog: bool = False
    _nominal: Gains | None = None  # the gains as set, while starved
    _last_late: float | None = None  # when the last backlog's samples came
    _starved_until: float = 0.0
    #: the plant says it holds 0 V against the commands (on_plant_hold)
    plant_holding: bool = False
    plant_holds: int = 0
    held_samples: int = 0
    #: How far back the disturbance estimate is rewound when a hold is noticed: the
    #: plant's detection (a second sender within 50 ms) and its status's way here.
    hold_lookback: int = 60
    _estimates: deque[float] = field(init=False)
    #: A law switch fades the step in u it would make out over this many samples (bumpless).
    transfer_samples: int = 200
    law_switches: int = 0
    _next_law: UdeSlidingModeController | StateFeedbackController | None = None
    reference_changes: int = 0
    _next_reference: ReferenceModel | None = None
    _bump: float = 0.0
    _bump_left: int = 0
    _last_u: float = 0.0
    #: A resume (after a stall, a hold, a restart) starts from the 0 V the plant held, and the
    #: limit ramps from there to the amplifier's at ``release_slew`` V/s: the law may brake as
    #: hard as it needs (it asked 15-29 V after stalls mid-move) within it: the k-th sample after
    #: the resume is at most k * release_slew * Ts (2 V a sample at 1 kHz), so the gears are not
    #: slammed from 0 to 10 V in one sample. At 2000 V/s the full 10 V is there after 5 ms, well inside the
    #: recovery's 33 ms time constant (s + 30): the braking is not delayed by it. The motor's
    #: current follows any such ramp (L/R is 0.07 ms). The back-calculation sees the ramped limit
    #: as it sees the amplifier's, so neither integrator winds up while it holds the law back.
    release_slew: float = 2000.0
    soft_releases: int = 0
    #: After a gap a joint this still (rad/s, both joints) is at rest: started afresh, not recovered.
    rest_speed: float = 0.1
    rest_starts: int = 0
    _ramp: float | None = None  # the ramped limit now, V (None: no ramp on)
    _full_limit: float | None = None
    #: the wall time of the call being handled (the observer's clock: _observer_times)
    _now: float = 0.0
    #: Free-running: the voltage the plant says it applied over the sample that led to the newest
    #: one (its joint_states' effort of the first joint), None where the message says none.
    _report: float | None = None
    #: Free-running: take the first joint's effort in joint_states for the voltage the plant applied
    #: (parameter applied_from_effort: the package's plant and hardware nodes say it there).
    applied_from_effort: bool = True
    #: Free-running: the plant has reported a voltage other than 0 V since the last (re)start. Until
    #: then it has applied none of the commands (a plant holds exactly 0 V without them): a new plant
    #: whose reader the controller's writer has not matched yet, for 0.1-0.8 s after a restart by
    #: hand. Meanwhile the law starts afresh at each sample, from the joint's state, as it was last
    #: (re)started (at the start: the model from the joint; after a gap: the recovery, the ramp from
    #: 0 V), and the observer forgets the commands it was sent: else the UDE takes the missing commands
    #: for a disturbance and the first ones to come through are at the limit (176-395 samples, in 1
    #: hand-started restart in 5).
    _confirmed: bool = False
    unconfirmed_steps: int = 0
    #: how the law was last (re)started: ``reset``'s keep_estimate and recover, repeated while unconfirmed
    _restart: tuple[bool, float | None] = (False, None)
    #: Free-running: the round trip, from a sample's time to its command acting on the plant, measured
    #: on the plant's own clock. The node writes the tag of the sample each command answers into its low
    #: bits (runtime/senders.tag_command); the plant's effort is the voltage it applied, tag and all.
    #: The first sample whose effort carries a command's tag is the first taken after that command
    #: acted: it acted within the sample period before, taken as its middle. The samples' age cannot see
    #: the way back (a plant's callback taking the commands late, the way back of another host or a
    #: board): with the commands 3 ms later than the samples, the filtered loop ran 151 % past the
    #: set-point, its samples young (runtime/inject.run_jittered command_extra).
    _answered: dict[int, int] = field(default_factory=dict)  # tag -> the stamp of the sample it answers
    _trips: deque[float] = field(init=False)
    _typical_trip: float = 0.0

    def __post_init__(self) -> None:
        # the last estimates (a hold rewinds to the oldest) and |u| (a release's cap), bounded
        self._estimates = deque(maxlen=self.hold_lookback)
        self._ages = deque(maxlen=AGES_KEPT)
        self._slots = deque(maxlen=AGES_KEPT)
        self._trips = deque(maxlen=AGES_KEPT)

    # ------------------------------------------------------------------ inputs

    def set_gains_and_command(self, gains: Gains | None = None, command: Command | None = None) -> None:
        """A live parameter change, applied between two steps."""
        if gains is not None:
            self.gain_changes.append((self.steps, gains.k, gains.tau))  # as accepted, starved or not
            if self._nominal is not None:  # starved: the new gains, slowed down until it is over
                self._nominal, gains = gains, self._starved(gains)
            if isinstance(self.controller, UdeSlidingModeController):  # state feedback has no k, tau
                self.controller.set_gains(gains)
        if command is not None:
            self.command = command
            self.override = None

    def set_voltage_limit(self, volts: float) -> None:
        """A live change of the limit: at once, or, while a resume's ramp is on, where the ramp ends."""
        if self._full_limit is not None:
            self._full_limit = volts
            self.controller.voltage_limit = min(self.controller.voltage_limit or volts, volts)
        else:
            self.controller.voltage_limit = volts

    def switch_law(self, law: UdeSlidingModeController | StateFeedbackController) -> None:
        """Take ``law`` from the next step on, bumplessly: a sliding-mode law starts at the joint's
        state with a recovery (and the disturbance estimate the UDE had, if it had one); the step
        in u between the old law's last command and the new one's first is faded out over
        ``transfer_samples``."""
        self._next_law = law

    def set_reference(self, reference: ReferenceModel) -> None:
        """Follow ``reference`` from the next step on, bumplessly: the sliding-mode law carries its
        model's state over (y_m does not jump, core/controller.py ``set_reference``) and the step
        in u the new model's gains make is faded out over ``transfer_samples``, as a law switch's.
        State feedback has no reference model: a later switch builds the law with this one."""
        self._next_reference = reference

    def _take_next_law(self, z: np.ndarray, u_m: float) -> None:
        new, old = self._next_law, self.controller
        assert new is not None
        self._next_law = None
        if isinstance(new, UdeSlidingModeController):
            carried = isinstance(old, UdeSlidingModeController) and old.use_ude and self._estimates
            new.set_estimate(self._estimates[-1] if carried else 0.0)
            new.reset(z, keep_estimate=True, recover=u_m)
        self.controller = new
        self.law_switches += 1
        self._bump_left = -1  # measured on the first step of the new law

    def on_plant_hold(self, holding: bool) -> None:
        """The plant holds 0 V against the commands (its watchdog, two senders), or stopped.

        Meanwhile the law does not step: its integrators and the UDE would take the missing
        voltage for a disturbance and wind up (to -6.6 V in a probe). The estimate goes
        back to the one from ``hold_lookback`` samples before the hold was noticed, and
        the release is a gap: a warm-up, then a recovery from the joint's state.
        """
        if holding == self.plant_holding:
            return
        self.plant_holding = holding
        if holding:
            self.plant_holds += 1
            if self._estimates:
                self.controller.set_estimate(self._estimates[0])
        self.stale = self.started  # the release re-initialises (a hold before the start is no gap)

    def on_reference(self, value: float) -> bool:
        """u_m from the reference topic; False (ignored) when not finite."""
        if not math.isfinite(value):
            return False
        self.override = float(value)
        return True

    def _reject(self, key: str, text: str) -> None:
        self.rejected[key] += 1
        self.last_reason = text

    def _parse(
        self,
        names: Sequence[str],
        positions: Sequence[float],
        velocities: Sequence[float],
        reject: Callable[[str, str], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        reject = reject or self._reject
        if tuple(names) == self.joint_names:  # the plant's own order, every message of the loop: no search
            idx: Sequence[int] = range(len(names))
        else:
            names = list(names)
            missing = [n for n in self.joint_names if n not in names]
            if missing or len(set(names)) != len(names):
                why = f"no joint {missing}" if missing else "a joint named twice"
                joints = list(self.joint_names)
                reject("joint_names", f"{why} in joint names {names[:6]} (joint_names: {joints})")
                return None
            idx = [names.index(n) for n in self.joint_names]
        if len(positions) != len(names):
            reject("lengths", f"{len(positions)} positions for {len(names)} joints")
            return None
        pos = _finite(positions, idx)
        if pos is None:
            reject("non_finite", "non-finite position")
            return None
        vel = None
        if self.velocities_from_message:
            if len(velocities) != len(names):
                reject("lengths", f"{len(velocities)} velocities for {len(names)} joints (velocity_source: message)")
                return None
            vel = _finite(velocities, idx)
            if vel is None:
                reject("non_finite", "non-finite velocity")
                return None
        return pos, vel

    def _applied_report(self, names: Sequence[str], efforts: Sequence[float]) -> float | None:
        """The voltage the plant says it applied (the first joint's effort), or None: lockstep (the
        plant steps on each command: it always applied it), no efforts, or not a finite number."""
        if self.lockstep or not self.applied_from_effort or len(efforts) != len(names) or not efforts:
            return None
        first = 0 if tuple(names) == self.joint_names else list(names).index(self.joint_names[0])
        v = float(efforts[first])
        return v if math.isfinite(v) else None

    def _measure_trip(self, stamp: int, report: float) -> None:
        """The round trip of the command the plant reports it applied (``report``) over the sample
        stamped ``stamp``, if this is the first sample that reports it (``_answered``)."""
        tag = command_tag(report)
        answered = None if tag is None else self._answered.get(tag)
        if answered is None or answered >= stamp:
            return  # 0 V, another sender's, measured already, or a tag that answers no recent sample
        self._trips.append((stamp - answered) * 1e-9 - 0.5 * self.sample_time)
        pending = self._answered
        while pending:  # it, and the ones before it (they acted before it, or never will), are done
            if pending.pop(next(iter(pending))) == answered:
                break

    def _nothing_applied(self) -> bool:
        """The plant reports it has applied none of the commands since the (re)start: it holds 0 V."""
        if self._report is None or self._confirmed:
            return False
        if self._report != 0.0:
            self._confirmed = True
            return False
        return True

    def _time_base_ok(self, stamp: int, now: float) -> bool:
        """Free-running: is ``stamp`` where the sample clock should be at ``now``?"""
        if self.lockstep or self._offset is None:
            return True
        offset = now - stamp * 1e-9
        tol = self.stamp_tolerance * self.sample_time
        dev = self._offset - offset  # > 0: the stamp is ahead of the sample clock
        # Ahead: impossible on one sample clock, so a few samples. Behind: a
        # loaded machine delays delivery by milliseconds; a sample older than
        # measurement_timeout would have timed out anyway, so it is stale.
        on_clock = -max(tol, self.measurement_timeout) <= dev <= tol
        # Ahead of an offset that a late first delivery set, but not of now on a shared clock (the
        # nodes stamp with the wall clock): the earlier deliveries were the late ones. A new plant's
        # first sample can come 0.1 s late while discovery completes, and every sample after it was
        # "ahead": 20 rejected, then a re-sync and a re-initialisation mid-start.
        if on_clock or (dev > tol and offset >= -SHARED_CLOCK_SKEW):
            self._suspect.clear()
            # Track the least-delayed delivery: the offset drifts down to it.
            if offset < self._offset:
                self._offset = offset
            else:
                self._offset += 0.001 * (offset - self._offset)
            return True
        # Off the time base: a stray message, a backlog, or a new time base.
        # A new time base advances and keeps one offset; a backlog's offsets shrink
        # by a sample per message, so it never holds resync_samples in a row.
        s = self._suspect
        if s and (stamp <= s[-1][0] or abs(offset - s[0][1]) > tol):
            s.clear()
        s.append((stamp, offset))
        if len(s) >= self.resync_samples:
            s.clear()
            self._offset = offset
            self.resyncs += 1
            self._last_stamp = None  # the new clock may be behind the old one
            self.stale = True  # re-initialise on this sample
            return True
        if dev > tol:
            self._reject("stamp_in_future", f"stamp {dev * 1e3:.1f} ms ahead of the plant's sample clock")
        else:
            self._reject("stale", f"stamp {-dev * 1e3:.1f} ms behind the plant's sample clock")
        return False

    def accept(
        self, names: Sequence[str], positions: Sequence[float], velocities: Sequence[float], *, count: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The joints of a measurement, or None (rejected, and counted under its reason unless not
        ``count``): what the node checks before it judges who sent it, so that a bad message is never
        taken for a second sender. ``count=False``: the node counted this message already, from its
        census of every message (controller_node), and only asks whether to step on it."""
        return self._parse(names, positions, velocities, None if count else _uncounted)

    def on_measurement(
        self,
        stamp_ns: int,
        names: Sequence[str],
        positions: Sequence[float],
        velocities: Sequence[float],
        now: float,
        *,
        parsed: tuple[np.ndarray, np.ndarray | None] | None = None,
        efforts: Sequence[float] = (),
    ) -> ControlOutput | None:
        """A measurement; ``parsed``: what :meth:`accept` made of it already (not parsed again).

        ``efforts``: the message's; the first joint's is the voltage the plant applied over the
        sample that led to this one (the package's plant and hardware nodes say it). A message
        without them (another plant) leaves the law to take its own commands as applied."""
        self._now = now
        if parsed is None:
            parsed = self._parse(names, positions, velocities)
        if parsed is None:
            return None
        if self.started and not self.stale and now - self._last_good > self.measurement_timeout:
            self._timed_out()
        self._stalled = False
        if not self._time_base_ok(stamp_ns, now):
            return None
        if self._last_stamp is not None and stamp_ns <= self._last_stamp and not self.stale:
            self._reject(
                "stamp_not_advancing",
                f"stamp {stamp_ns * 1e-9:.6f} s does not advance past {self._last_stamp * 1e-9:.6f} s",
            )
            return None
        pos, vel = parsed
        self._report = self._applied_report(names, efforts)
        if self._report is not None and self._answered:
            self._measure_trip(stamp_ns, self._report)
        previous, last = self._last_stamp, self._latest
        self._last_stamp = stamp_ns
        self._last_good = now
        if self._offset is None and not self.lockstep:
            self._offset = now - stamp_ns * 1e-9
        self._latest = (pos, vel, stamp_ns)
        if self.plant_holding:
            self.held_samples += 1
            return self._sent(ControlOutput(0.0, []))  # one command per sample still: what the plant waits on
        if self._warming:
            return self._warm_up(pos, vel)
        if (
            self.stale
            or not self.started
            or (
                previous is not None
                and last is not None
                and not self.timer_trigger
                and not self._catch_up(last[0], pos, previous, stamp_ns)
            )
        ):
            self._initialise(pos, vel, stamp_ns)
            if self._warming:
                return self._warm_up(pos, vel)
        if not (self.lockstep or self.timer_trigger) and self._offset is not None:
            behind = now - stamp_ns * 1e-9 - self._offset
            if behind > self.backlog_after * self.sample_time:
                self._take_late(pos, vel, now)
                return None
            self._backlog = False  # on time: the next late sample starts another backlog
            slots = 1 if previous is None else max(1, self._periods(previous, stamp_ns))
            self._watch_age(now - stamp_ns * 1e-9 - self._clock_skew(), slots, now)
            if self._nominal is not None and now >= self._starved_until:
                if isinstance(self.controller, UdeSlidingModeController):  # (a law switched meanwhile: no UDE)
                    self.controller.set_gains(self._nominal)  # bumplessly back to the gains as set
                self._nominal, self._level = None, 0
        if self.timer_trigger:
            if not self.lockstep:
                return None  # the wall-clock timer steps on it (tick)
            waited_for = self._due_ns is not None and self._due_ns <= stamp_ns
            if self._stepped_ns is not None and not waited_for:
                return None  # its timer steps on it (the first sample steps at once: it starts the timer)
            self._due_ns = None
        self._stepped_ns = stamp_ns
        return self._step(pos, vel, stamp_ns)

    def on_timer(self, sim_ns: int) -> ControlOutput | None:
        """Lockstep timer trigger, on simulated time: the timer at ``sim_ns`` steps on the sample
        stamped then. The plant publishes ``/clock`` before the sample; if the sample is here
        already (the executor took it first) it steps now, else when it comes. Either order
        gives the same steps: the loop stays equal to the offline simulation."""
        if not (self.lockstep and self.timer_trigger) or self._latest is None or self._warming:
            return None
        pos, vel, stamp = self._latest
        if stamp >= sim_ns and stamp != self._stepped_ns:
            self._stepped_ns = stamp
            return self._step(pos, vel, stamp)
        if stamp < sim_ns:
            self._due_ns = sim_ns
        return None

    def _take_late(self, pos: np.ndarray, vel: np.ndarray | None, now: float) -> None:
        """A sample of a backlog (a starved loop takes its queue at once): too late for its command.

        The estimator and the law step on it, so that the state, the surface and the reference
        model stay in time, but no command goes out (the plant held the last one while this
        sample's time passed). A backlog again within ``starved_release`` s of the last one is a
        starved loop: a UDE as fast as the gaps it sees takes the voltage held through them for a
        disturbance and rings (a 7 V kick after each 45 ms stop); until no backlog has come for
        ``starved_release`` s its time constant is doubled and the surface pole k doubled,
        bumplessly, so that the surface holds the loop (one stall is a gap: ``_initialise``). With
        45 ms stops every 85 ms the tip strayed 5.0 times the quiet run's largest error from
        the reference, 5 ms at the limit; now 2.2 times and never at it (``bench_faults.py``).
        """
        # starved: a backlog again within starved_release of the last one (one stall is a gap, not that)
        again = not self._backlog and self._last_late is not None and now - self._last_late <= self.starved_release
        if not self._backlog:
            self._backlog, self.backlogs = True, self.backlogs + 1
        self.backlog_samples += 1
        self._last_late = now
        assert self._latest is not None  # this sample's, set before
        z = self._estimate(pos, vel, self._latest[2])
        law = self.controller
        if not isinstance(law, UdeSlidingModeController):
            return
        if again and self._nominal is None and isinstance(law.gains, Gains):
            self._nominal, self.starved_episodes, self._level = law.gains, self.starved_episodes + 1, 1
            law.set_gains(self._starved(law.gains))
        if self._nominal is not None:
            self._starved_until = now + self.starved_release
        law.step(z, self._u_m(self._latest[2]))

    def _starved(self, gains: Gains) -> Gains:
        """The gains while starved (k at most half of 1/Ts, well inside what Gains accepts)."""
        k = min(gains.k * self.starved_k_factor, 0.5 / self.sample_time)
        return dataclasses.replace(gains, k=k, tau=gains.tau * self.starved_tau_factor ** max(self._level, 1))

    def _watch_age(self, age: float, slots: int, now: float) -> None:
        """Detune the law while the samples come late (``detune_age``), from their typical age, or
        while most never come: ``slots``, the sample periods since the last one taken. Not with the
        observer: it predicts each sample to when its command lands (detuned as well, it went 30 %
        past the set-point at 2 x 4 ms against 21 %): it is told the round trip measured instead.

        The delay that detunes is the larger of the typical age and half the typical round trip
        (``_measure_trip``): the way back is taken to be as long as the way in unless the plant's
        reports of the commands it applied show it longer."""
        ages, gaps = self._ages, self._slots
        ages.append(age)
        gaps.append(slots)
        spell = slots > 1 and len(gaps) >= MISSED_WINDOW  # a gap: judged at once, not at the next median
        medians = len(ages) >= AGES_KEPT and not self.steps % 16  # (a median each 16 steps)
        if not (medians or spell):
            return
        if medians:
            self._typical_age = float(np.median(ages))
            trips = self._trips
            self._typical_trip = float(np.median(trips)) if len(trips) >= AGES_KEPT // 4 else 0.0
            if isinstance(self.estimator, KalmanObserver):  # (told at each median; the spell rule is the filter's)
                self.estimator.set_round_trip(self._typical_trip if self._typical_trip > 0.0 else None)
        if isinstance(self.estimator, KalmanObserver) or self.detune_age <= 0:
            return
        trip = self._typical_trip
        typical = max(self._typical_age, 0.5 * trip)
        # The share of the last samples' periods whose sample never came (a plant, or the whole composed
        # loop, standing still: it skips them and the controller catches up). On the harness, with the
        # plant's ticks 2-10 ms late, 69 % missing ran the paper's gains 417 % past the set-point, where
        # tau doubled held at 5 %; 80 % needed it four times.
        # Over the last MISSED_WINDOW samples taken, and judged at each gap: within a spell of stalls
        # (the plant's ticks 5-10 ms late at 60 % for 0.5 s mid-run, as a composed loop flooded with
        # another's messages on a loaded machine has it) the paper's gains went 633 % past the set-point
        # on the harness when the share was judged over the last 64 every 16 steps, 18.6 % now. A spell is
        # gaps again and again (SPELL_GAPS of the window): one stall is a gap, not a spell.
        recent = list(itertools.islice(gaps, len(gaps) - MISSED_WINDOW, None))
        in_spell = sum(g > 1 for g in recent) >= SPELL_GAPS
        self._missed_share = missed = 1.0 - MISSED_WINDOW / sum(recent) if in_spell else 0.0
        if (typical > 0.7 * self.detune_age or missed > 0.8 * MISSED_DETUNE) and self._nominal is not None:
            self._starved_until = max(self._starved_until, now + self.starved_release)
        want = 0
        while want < 3 and (typical > self.detune_age * 2.0**want or missed > 1.0 - (1.0 - MISSED_DETUNE) * 0.5**want):
            want += 1
        law = self.controller
        if want <= self._level or not isinstance(law, UdeSlidingModeController) or not isinstance(law.gains, Gains):
            return
        if self._nominal is None:
            self._nominal, self.detune_episodes = law.gains, self.detune_episodes + 1
        self._level = want
        self._starved_until = max(self._starved_until, now + self.starved_release)
        law.set_gains(self._starved(self._nominal))

    @property
    def _ts_ns(self) -> int:
        return round(self.sample_time * 1e9)

    def _periods(self, stamp0: int, stamp1: int) -> int:
        """Sample periods from the sample stamped ``stamp0`` to the one stamped ``stamp1`` (ns)."""
        return round((stamp1 - stamp0) / self._ts_ns)

    def _catch_up(self, pos0: np.ndarray, pos1: np.ndarray, stamp0: int, stamp1: int) -> bool:
        """Advance over samples that never arrived, so that the estimator and the
        integrators stay in step with the plant's time: the missing positions are
        interpolated, their commands are not sent. False: the gap is too long."""
        ts_ns, missing = self._ts_ns, self._periods(stamp0, stamp1) - 1
        if missing <= 0:
            return True
        if missing * self.sample_time > self.measurement_timeout:
            return False
        self.missed += missing
        for i in range(1, missing + 1):
            f = i / (missing + 1)
            between = pos0 + f * (pos1 - pos0)
            if isinstance(self.estimator, KalmanObserver):
                # Corrected on the interpolated angles too, and handed over as far ahead as a measured
                # sample is. Predicted over with the one-sample gain instead, it lost track when a tenth
                # of the samples were skipped: 148-440 % past the set-point (runtime/inject plant_fraction).
                self.estimator.correct(between, self._observer_times(stamp0 + i * ts_ns)[0])
                z = self.estimator.phase_ahead()
            else:
                z = self.estimator.step(between)
            self.controller.step(z, self._u_m(stamp0 + i * ts_ns))
        return True

    def _initialise(self, pos: np.ndarray, vel: np.ndarray | None, stamp: int) -> None:
        """At the start (the plant at rest): at once. After a gap: through a warm-up."""
        self._reset_estimate(pos, stamp)
        self._answered.clear()  # (a new plant's clock: the tags of the old one's samples answer none of it)
        self._confirmed = False  # a new plant, or one that held 0 V meanwhile, has applied nothing yet
        if self.started:
            self.reinitialisations += 1
            self._warming = self.warmup_samples if vel is None else 0
        else:
            self._t0_ns = stamp
        if not self._warming:
            self.controller.reset(self._estimate(pos, np.zeros(2) if vel is None else vel, stamp))
            self._restart = (False, None)
        self.started, self.stale = True, False

    def _warm_up(self, pos: np.ndarray, vel: np.ndarray | None) -> ControlOutput:
        assert self._latest is not None  # this sample's, set before a warm-up step
        z = self._estimate(pos, vel, self._latest[2])
        self._warming -= 1
        if not self._warming:
            # the next step starts from here: sigma at 0, the disturbance estimate the one
            # from before the gap, and a recovery from the joint's state to the model at
            # rest (core/controller.py: no swing past the set-point)
            recover = self._u_m(self._latest[2]) if self.recover_after_gaps else None
            fresh = self._at_rest(z)
            if fresh:
                # A joint at rest (a restarted plant, a hold it sat out) needs no braking: it starts
                # as at the start, the model from its state at the model's own pace, a fresh estimate.
                # The recovery's fast poles to the set-point made a restarted plant's first commands
                # -10 V for 6-8 samples (the law asked -14.6 to -17 V).
                recover = None
                self.rest_starts += 1
            self.controller.reset(z, keep_estimate=not fresh, recover=recover)
            self._restart = (not fresh, recover)
            limited = self._full_limit is not None or self.controller.voltage_limit is not None
            if self.release_slew > 0 and limited and (recover is not None or fresh):  # the limit ramps from 0 V
                if self._full_limit is None:
                    self._full_limit = self.controller.voltage_limit
                self._ramp = 0.0
                self.soft_releases += 1
        return self._sent(ControlOutput(0.0, []))

    # ------------------------------------------------------------------ estimate

    def _observer_times(self, stamp: int) -> tuple[float, float]:
        """``(t, now)`` for the observer, s from the first sample: the sample's time, and the time
        it is handled on the sample clock. Free-running, the plant stamps on the wall clock (the
        nodes: ``time.time_ns``), so ``now - t`` is the sample's age, delivery and all. Where the
        least-delayed delivery (``_offset``) says the clocks differ (another host, a board's own
        clock), the age is taken beyond that delivery instead. Lockstep has no age."""
        t = (stamp - self._t0_ns) * 1e-9
        if self.lockstep or self._offset is None:
            return t, t
        return t, self._now - self._clock_skew() - self._t0_ns * 1e-9

    def _clock_skew(self) -> float:
        """The plant's clock behind this host's, s: 0 on a shared wall clock (the nodes stamp with
        it), else the least-delayed delivery's offset (another host, a board's own clock)."""
        off = self._offset
        return off if off is not None and abs(off) > SHARED_CLOCK_SKEW else 0.0

    def _at_rest(self, z: np.ndarray) -> bool:
        """The joint still (its estimated velocities within ``rest_speed``) and the law a sliding mode."""
        if not isinstance(self.controller, UdeSlidingModeController):
            return False
        s = np.linalg.solve(self.estimator.T, z)
        return bool(abs(s[2]) <= self.rest_speed and abs(s[3]) <= self.rest_speed)

    def _reset_estimate(self, pos: np.ndarray, stamp: int) -> None:
        if isinstance(self.estimator, KalmanObserver):
            if not self.started:
                self._t0_ns = stamp  # (the observer's times count from here)
            self.estimator.reset(pos, self._observer_times(stamp)[0])
        else:
            self.estimator.reset(pos)

    def _estimate(self, pos: np.ndarray, vel: np.ndarray | None, stamp: int) -> np.ndarray:
        """z for the sample stamped ``stamp``: the filter's, or the observer's prediction to when
        this sample's command reaches the amplifier (core/observer.py)."""
        if isinstance(self.estimator, KalmanObserver):
            return self.estimator.step(pos, *self._observer_times(stamp))
        return self.estimator.step(pos, vel)

    def _sent(self, out: ControlOutput) -> ControlOutput:
        """A command goes out now: the observer is driven by what the plant will hold; its tag is kept
        until the plant reports it applied (_measure_trip)."""
        if out.u != 0.0 and not self.lockstep and self._last_stamp is not None:
            pending = self._answered
            pending[stamp_tag(self._last_stamp)] = self._last_stamp
            if len(pending) > TRIPS_PENDING:
                pending.pop(next(iter(pending)))
        if isinstance(self.estimator, KalmanObserver) and self._latest is not None:
            self.estimator.applied(out.u, self._observer_times(self._latest[2])[1])
        return out

    # ------------------------------------------------------------------ control

    def _u_m(self, stamp: int) -> float:
        """u_m for the sample stamped ``stamp`` (ns): the reference topic, else the command."""
        if self.override is not None:
            return self.override
        return self.command((stamp - self._t0_ns) * 1e-9)

    def _step(self, pos: np.ndarray, vel: np.ndarray | None, stamp: int) -> ControlOutput:
        if self.plant_holding:
            return self._sent(ControlOutput(0.0, []))  # the timer triggers: frozen as on a measurement
        unapplied = self._nothing_applied()
        if unapplied and isinstance(self.estimator, KalmanObserver):
            self.estimator.held(0.0)  # what it was sent did not act: not predicted over
        z = self._estimate(pos, vel, stamp)
        u_m = self._u_m(stamp)
        if self._next_law is not None:
            self._take_next_law(z, float(u_m))
        if self._next_reference is not None:
            if isinstance(self.controller, UdeSlidingModeController):
                self.controller.set_reference(self._next_reference)
                self.reference_changes += 1
                self._bump_left = -1
            self._next_reference = None
        if self._ramp is not None:
            full = math.inf if self._full_limit is None else self._full_limit
            self._ramp = min(self._ramp + self.release_slew * self.sample_time, full)
            self.controller.voltage_limit = self._ramp
            if self._ramp >= full:  # the ramp is over: the amplifier's limit from the next step on
                self._ramp = None
        if unapplied:
            self.unconfirmed_steps += 1
            if isinstance(self.controller, UdeSlidingModeController):
                keep, recover = self._restart  # nothing it commanded has acted: its first step, again
                self.controller.reset(z, keep_estimate=keep, recover=None if recover is None else float(u_m))
                if self._ramp is not None:
                    self._ramp = 0.0
        out: ControlStep = self.controller.step(z, u_m)
        if self._ramp is None and self._full_limit is not None:
            self.controller.voltage_limit, self._full_limit = self._full_limit, None
        self.steps += 1
        self._estimates.append(float(out.e_hat))
        zm = out.z_m
        u = float(out.u)
        if self._bump_left < 0:  # the first step of a new law: the step in u it would make
            self._bump, self._bump_left = self._last_u - u, self.transfer_samples
        if self._bump_left > 0:
            u += self._bump * self._bump_left / self.transfer_samples
            lim = self.controller.voltage_limit
            u = u if lim is None else min(max(u, -lim), lim)
            self._bump_left -= 1
        self._last_u = u
        return self._sent(
            ControlOutput(
                u,
                [
                    stamp * 1e-9,
                    u,
                    float(out.u_unclipped),
                    float(out.sigma),
                    float(out.e_hat),
                    float(out.u_eq),
                    float(out.u_n),
                    float(u_m),
                    float(z[0] - zm[0]),
                    float(z[0]),
                    float(z[1]),
                    float(z[2]),
                    float(z[3]),
                    float(zm[0]),
                    float(zm[1]),
                    float(zm[2]),
                    float(zm[3]),
                ],
            )
        )

    def _timed_out(self) -> None:
        """Count a silence once; free-running, re-initialise at the next good sample."""
        if self.lockstep:
            # the plant's time stood still with the loop: nothing was missed
            if not self._stalled:
                self._stalled = True
                self.timeouts += 1
        elif not self.stale:
            self.stale = True
            self.timeouts += 1

    def next_wakeup(self, now: float) -> float:
        """When :meth:`tick` next has work: the timer trigger, else supervision."""
        sup = now + min(self.measurement_timeout / 2, 0.01)
        if self.timer_trigger and not self.lockstep and self._next_timer is not None:
            return min(self._next_timer, sup)
        return sup

    def tick(self, now: float) -> ControlOutput | None:
        """Timer trigger and supervision. Returns a step (timer) or a 0 V command
        (at the start of a timeout, free-running; lockstep only counts)."""
        self._now = now
        if not self.started:
            return None
        if now - self._last_good > self.measurement_timeout:
            fresh = not self.stale
            self._timed_out()
            self._next_timer = None
            # Once: the plant's watchdog holds 0 V from there. Sent at every wake-up it was a
            # flood (thousands a second in one process) that the plant took for a second
            # sender. Lockstep: a 0 V would be taken as the command for the held sample.
            return self._sent(ControlOutput(0.0, [])) if fresh and not self.lockstep else None
        if self.timer_trigger and not self.lockstep and self._latest is not None and not self._warming:
            if self._next_timer is None:
                self._next_timer = now
            if now >= self._next_timer:
                # absolute deadlines: a late wake-up does not shift later steps
                while self._next_timer <= now:
                    self._next_timer += self.sample_time
                return self._step(*self._latest)
        return None

    @property
    def sample_clock_ns(self) -> int:
        """The stamp of the newest sample taken (0 before the first): the loop's simulated time in
        lockstep, which the controller's status is stamped with."""
        return self._last_stamp or 0

    def diagnostics(self) -> dict[str, object]:
        return {
            "steps": self.steps,
            "missed": self.missed,
            "rejected": {k: v for k, v in self.rejected.items() if v},
            "timeouts": self.timeouts,
            "resyncs": self.resyncs,
            "backlogs": self.backlogs,
            "backlog_samples": self.backlog_samples,
            "starved_episodes": self.starved_episodes,
            "starved": self._nominal is not None,
            "detune_episodes": self.detune_episodes,
            "detune_level": self._level,
            "typical_age_ms": round(self._typical_age * 1e3, 3),
            "round_trip_ms": round(self._typical_trip * 1e3, 3),
            "missed_share": round(self._missed_share, 3),
            "starved_tau_factor": self.starved_tau_factor,
            "starved_k_factor": self.starved_k_factor,
            "starved_release_s": self.starved_release,
            "reinitialisations": self.reinitialisations,
            "law": self.controller.law,
            "law_switches": self.law_switches,
            "reference_changes": self.reference_changes,
            "plant_holds": self.plant_holds,
            "soft_releases": self.soft_releases,
            "rest_starts": self.rest_starts,
            "held_samples": self.held_samples,
            "unconfirmed_steps": self.unconfirmed_steps,
        }
