"""The loop runtimes with an injected clock: deterministic, no DDS, no sleeps.

Each fault-matrix behaviour of the plant and the controller loops is shown
here on :mod:`flexjoint_ros.runtime`; the DDS tests keep only what needs DDS.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
from flexjoint_ros.core.filters import PhaseEstimator
from flexjoint_ros.core.model import QuanserParams, phase_model, physical_matrices, reference_preset
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.runtime import ControllerRuntime, PlantRuntime
from flexjoint_ros.runtime.inject import run_with_fault
from flexjoint_ros.runtime.stats import Percentiles

TS = 1e-3
NOMINAL = QuanserParams()
NAMES = ("servo", "arm")
T0 = 1000.0  # wall clock of the tests, s (the plant stamps on the same clock)


def make_plant(
    *, lockstep: bool = False, substeps: int = 10, timeout: float = 0.05, max_steps=None, limit: float = 10.0
) -> PlantRuntime:
    A, B = physical_matrices(NOMINAL, 0.4)
    sim = PlantSimulator(
        A, B, sample_time=TS, substeps=1 if lockstep else substeps, voltage_limit=limit,
        disturbance=Disturbance(2.0, 1 / (2 * math.pi)), counts_per_rev=4096,
    )  # fmt: skip
    return PlantRuntime(sim, TS, limit, timeout, lockstep=lockstep, max_steps=max_steps)


def make_controller(
    *, k: float = 5.0, tau: float = 0.01, reference: str = "paper", lockstep: bool = False, timer: bool = False,
    command: Command | None = None, limit: float | None = 10.0, anti_windup: str = "back_calculation",
) -> ControllerRuntime:  # fmt: skip
    est = PhaseEstimator(NOMINAL, sample_time=TS)
    ctrl = UdeSlidingModeController(
        phase_model(NOMINAL), reference_preset(reference), Gains(k, tau, TS), voltage_limit=limit,
        anti_windup=anti_windup,
    )  # fmt: skip
    return ControllerRuntime(
        est, ctrl, command or Command("step", 1.0), TS, 0.05, lockstep=lockstep, timer_trigger=timer
    )


def ns(t: float) -> int:
    return round(t * 1e9)


# --------------------------------------------------------------------------- plant


def test_the_plant_publishes_on_absolute_deadlines_and_counts_late_and_skipped_samples():
    p = make_plant()
    first = p.start(T0, ns(T0))
    assert first is not None and first.index == 0 and first.stamp_ns == ns(T0)
    assert p.tick(T0 + 0.0009) is None  # before the first deadline: nothing
    on_time = p.tick(T0 + 0.0011)  # 0.1 ms after it: on time
    assert on_time is not None and on_time.index == 1
    late = p.tick(T0 + 0.0027)  # 0.7 ms after deadline 2: late, not skipped
    assert late is not None and late.index == 2
    jump = p.tick(T0 + 0.0071)  # deadlines 3..7 passed: 3..6 skipped, 7 published on time
    assert jump is not None and jump.index == 7 and jump.stamp_ns == ns(T0) + 7_000_000
    c = p.counters
    assert (c.on_time, c.late, c.skipped, c.longest_skip) == (2, 1, 4, 4)
    d = p.diagnostics()
    assert d["on_time_fraction"] == pytest.approx(2 / 7)
    assert d["longest_skip_s"] == pytest.approx(0.004)
    # Simulated time never falls behind the wall clock by more than a sample.
    assert jump.t == pytest.approx(0.007)


def test_a_skipped_sample_still_moves_the_joint_under_the_held_voltage():
    """The physics does not wait for a late tick: 3 samples skipped == 3 samples stepped."""
    a, b = make_plant(), make_plant()
    for p in (a, b):
        p.start(T0, ns(T0))
        p.on_command(5.0, T0 + 0.0002)
    for i in range(1, 5):
        a.tick(T0 + i * TS + 1e-5)
    b.tick(T0 + 4 * TS + 1e-5)
    np.testing.assert_allclose(a.sim.x, b.sim.x, rtol=0, atol=1e-15)
    assert b.counters.skipped == 3


def test_a_command_acts_from_the_sub_step_it_arrived_in():
    A, B = physical_matrices(NOMINAL, 0.4)
    p = make_plant()
    p.start(T0, ns(T0))
    p.on_command(4.0, T0 + 0.00061)  # 0.61 ms into sample 0: sub-steps 7, 8, 9 of 10
    p.tick(T0 + TS + 1e-6)
    ref = PlantSimulator(
        A, B, sample_time=TS, substeps=10, voltage_limit=10.0, disturbance=Disturbance(2.0, 1 / (2 * math.pi)),
    )  # fmt: skip
    ref.step(np.array([0.0] * 7 + [4.0] * 3))
    np.testing.assert_allclose(p.sim.x, ref.x, rtol=0, atol=1e-15)


def test_the_plant_watchdog_holds_zero_volts_after_the_command_timeout_and_releases_on_the_next_command():
    p = make_plant(timeout=0.05)
    p.start(T0, ns(T0))
    assert p.hold_zero(T0)  # nothing commanded yet: 0 V
    p.on_command(3.0, T0 + 0.0001)
    t = T0
    for i in range(1, 60):  # one command at 0.1 ms, then silence
        t = T0 + i * TS + 1e-5
        s = p.tick(t)
        assert s is not None
        if i <= 50:
            assert s.applied == 3.0, i
    assert p.watchdog_active and p.counters.watchdog_trips == 1
    assert s.applied == 0.0
    p.on_command(2.0, t + 1e-4)
    assert not p.watchdog_active
    assert p.tick(t + TS).applied == 2.0  # type: ignore[union-attr]
    assert p.counters.watchdog_trips == 1
    for i in range(2, 60):  # silent again: a second trip, counted as one more
        p.tick(t + i * TS)
    assert p.watchdog_active and p.counters.watchdog_trips == 2


def test_non_finite_commands_are_refused_counted_and_give_zero_volts_and_big_ones_saturate():
    p = make_plant(lockstep=True)
    p.start(0.0, 0)
    applied = []
    for v in (2.0, float("nan"), float("inf"), -float("inf"), 25.0, -30.0):
        s = p.on_command(v, 0.0)
        assert s is not None
        applied.append(s.applied)
    assert applied == [2.0, 0.0, 0.0, 0.0, 10.0, -10.0]
    assert p.counters.refused_nonfinite == 3 and p.counters.saturated_commands == 2


def test_latency_is_measured_from_the_sample_to_the_first_command_after_it():
    p = make_plant()
    p.start(T0, ns(T0))
    p.on_command(1.0, T0 + 0.0003)
    p.on_command(1.0, T0 + 0.0005)  # a second command for the same sample is not a new latency
    p.tick(T0 + TS)
    p.on_command(1.0, T0 + TS + 0.0004)
    (pmax,) = p.latency.percentiles(100)
    assert len(p.latency) == 2
    assert pmax == pytest.approx(0.0004)


def test_percentiles_agree_with_numpy_nearest_rank_within_the_resolution_and_keep_the_extremes_exact():
    rng = np.random.default_rng(7)
    values = np.concatenate([rng.lognormal(-8.0, 1.5, 50_000), [0.0, 3e-8, 2.5]])  # below the floor, a stall
    p = Percentiles(resolution=0.005)
    for v in values.tolist():
        p.add(v)
    q = (1.0, 50.0, 90.0, 99.0, 99.9)
    ours = p.percentiles(0.0, *q, 100.0)
    exact = np.percentile(values, q, method="inverted_cdf")  # nearest rank, numpy's own
    assert ours[0] == 0.0 and ours[-1] == 2.5
    assert ours[1:-1] == pytest.approx(exact, rel=0.0051)
    assert len(p) == values.size


def test_percentiles_of_nothing_are_none_and_an_impossible_percentile_is_refused():
    p = Percentiles()
    assert p.percentiles(50, 100) == [None, None]
    p.add(1e-3)
    assert p.percentiles(50) == [1e-3]  # one value: every percentile is that value (clipped to it)
    with pytest.raises(ValueError, match="percentile 101 is outside 0-100"):
        p.percentiles(101)


def test_lockstep_advances_one_sample_per_command_and_ends_at_max_steps():
    p = make_plant(lockstep=True, max_steps=3)
    assert p.start(0.0, 0).index == 0  # type: ignore[union-attr]
    assert p.tick(10.0) is None  # lockstep has no deadlines
    assert p.on_command(1.0, 0.0).index == 1  # type: ignore[union-attr]
    assert p.on_command(1.0, 0.0).index == 2  # type: ignore[union-attr]
    assert p.on_command(1.0, 0.0) is None and p.done
    assert p.sim.steps == 3


# --------------------------------------------------------------------------- controller


def feed(c: ControllerRuntime, stamp_s: float, now: float, pos=(0.0, 0.0), names=NAMES):
    return c.on_measurement(ns(stamp_s), names, list(pos), [], now)


def test_bad_measurements_are_ignored_under_fixed_reasons_and_the_last_good_state_is_kept():
    c = make_controller()
    assert feed(c, T0, T0) is not None
    assert feed(c, T0 + 0.001, T0 + 0.001, names=("shoulder", "arm")) is None
    assert c.on_measurement(ns(T0 + 0.002), NAMES, [0.0], [], T0 + 0.002) is None
    assert feed(c, T0 + 0.003, T0 + 0.003, pos=(math.nan, 0.0)) is None
    assert feed(c, T0 - 0.001, T0 + 0.004) is None  # going backwards
    assert feed(c, T0, T0 + 0.004) is None  # not advancing
    assert c.steps == 1
    assert {k: v for k, v in c.rejected.items() if v} == {
        "joint_names": 1, "lengths": 1, "non_finite": 1, "stamp_not_advancing": 2,
    }  # fmt: skip
    # A thousand distinct bad stamps still make one key each reason: bounded, never one per message.
    for i in range(1000):
        feed(c, T0 + 100 + i, T0 + 0.005)
    assert set(c.rejected) == {
        "joint_names", "lengths", "non_finite", "stamp_not_advancing", "stamp_in_future", "stale",
    }  # fmt: skip


def test_silence_gives_zero_volts_once_and_the_next_good_measurement_reinitialises():
    c = make_controller()
    for i in range(10):
        assert feed(c, T0 + i * TS, T0 + i * TS + 2e-4) is not None
    last = T0 + 9 * TS + 2e-4  # the last good measurement's arrival
    assert c.tick(last + 0.05 - 1e-6) is None  # within measurement_timeout: nothing
    out = c.tick(last + 0.05 + 1e-6)  # just past it: 0 V at once, not a supervision period later
    assert out is not None and out.u == 0.0 and c.timeouts == 1
    assert c.tick(T0 + 0.07) is None and c.timeouts == 1  # said once: the plant's watchdog holds from there
    # Good data again: the velocity filter warms up on it for warmup_samples (0 V) ...
    for i in range(c.warmup_samples):
        warm = feed(c, T0 + 0.2 + i * TS, T0 + 0.2002 + i * TS, pos=(0.3, 0.01))
        assert warm is not None and warm.u == 0.0 and warm.internals == []
    assert c.reinitialisations == 1 and not c.stale
    # ... then the controller restarts at that state: the model there (zero tracking error), sigma at 0.
    back = feed(c, T0 + 0.21, T0 + 0.2102, pos=(0.3, 0.01))
    assert back is not None and back.internals
    assert back.internals[8] == pytest.approx(0.0, abs=1e-6)
    assert back.internals[3] == pytest.approx(0.0, abs=1e-6)


def test_a_stamp_ten_seconds_ahead_or_behind_is_rejected_and_does_not_lock_the_loop_out():
    c = make_controller()
    for i in range(20):
        feed(c, T0 + i * TS, T0 + i * TS + 3e-4)
    steps = c.steps
    assert feed(c, T0 + 10.0, T0 + 0.0203) is None  # ten seconds in the future
    assert feed(c, T0 - 10.0, T0 + 0.0204) is None  # ten seconds in the past
    assert c.rejected["stamp_in_future"] == 1 and c.rejected["stale"] == 1
    # The next good sample steps at once: no lock-out at all.
    assert feed(c, T0 + 0.020, T0 + 0.0205) is not None
    assert c.steps == steps + 1 and c.reinitialisations == 0


def test_a_sustained_new_time_base_is_resynchronised_to_within_resync_samples():
    c = make_controller()
    for i in range(20):
        feed(c, T0 + i * TS, T0 + i * TS + 3e-4)
    # The plant restarts with a sample clock 3.4 s behind the wall clock.
    base = T0 - 3.4
    outs = [feed(c, base + i * TS, T0 + 0.021 + i * TS) for i in range(40)]
    first = next(i for i, o in enumerate(outs) if o is not None)
    assert first == c.resync_samples - 1
    assert c.resyncs == 1 and c.reinitialisations == 1
    assert all(o is not None for o in outs[first:])
    # Locked out for resync_samples samples: far below measurement_timeout (50 ms).
    assert first * TS < c.measurement_timeout


def test_after_a_stall_the_backlog_is_dropped_and_the_loop_resumes_on_the_newest_sample():
    c = make_controller()
    for i in range(100):
        feed(c, T0 + i * TS, T0 + i * TS + 3e-4)
    # The controller is stopped 0.2 s; on resume the queued samples arrive at once.
    resume = T0 + 0.300
    outs = [feed(c, T0 + i * TS, resume + (i - 100) * 1e-6) for i in range(100, 300)]
    stepped = [i for i, o in zip(range(100, 300), outs) if o is not None]
    # Only samples within measurement_timeout of the sample clock are work.
    assert stepped and min(stepped) >= 300 - 50 - c.stamp_tolerance
    assert c.rejected["stale"] >= 150 - c.stamp_tolerance
    assert c.reinitialisations == 1  # on the first fresh sample, at its state
    assert c.resyncs == 0  # a backlog is not a new time base


def test_the_controller_never_commands_beyond_its_limit():
    c = make_controller(k=1000.0, tau=TS)
    rng = np.random.default_rng(1)
    us = []
    for i in range(500):
        o = feed(c, T0 + i * TS, T0 + i * TS + 3e-4, pos=tuple(rng.normal(scale=0.3, size=2)))
        assert o is not None
        us.append(o.u)
        assert abs(o.internals[1]) <= 10.0
    assert max(map(abs, us)) == 10.0  # the law asked for more, and got the limit


def test_the_timer_trigger_steps_on_absolute_deadlines_from_the_latest_measurement():
    c = make_controller(timer=True)
    assert feed(c, T0, T0) is None  # measurements only update the latest
    assert c.tick(T0 + 1e-4).internals[0] == pytest.approx(T0)  # type: ignore[union-attr]
    assert c.tick(T0 + 5e-4) is None  # next deadline at +1.1e-3
    feed(c, T0 + TS, T0 + TS + 2e-4)
    out = c.tick(T0 + 1.15e-3)
    assert out is not None and out.internals[0] == pytest.approx(T0 + TS)
    assert c.steps == 2
    assert c.tick(T0 + 3.5e-3) is not None  # late: one step, then back on the grid
    assert c.tick(T0 + 3.6e-3) is None
    assert c.steps == 3


# --------------------------------------------------------------------------- the two together


def closed_loop(c: ControllerRuntime, p: PlantRuntime, steps: int, *, events=(), wall=lambda i: i * TS):
    """Lockstep plant and controller runtimes wired directly; ``events``: (step, callable);
    ``wall(i)``: the wall time at which sample i reaches the controller."""
    s = p.start(0.0, 0)
    rows = []
    todo = dict(events)
    for i in range(steps):
        if i in todo:
            todo[i](c, p)
        assert s is not None
        now = wall(i)
        assert c.tick(now) is None  # lockstep: supervision never commands
        out = c.on_measurement(s.stamp_ns, NAMES, list(s.positions), [], now)
        assert out is not None
        rows.append(out.internals)
        s = p.on_command(out.u, i * TS)
    return np.array(rows)


def test_runtimes_in_lockstep_equal_the_offline_limited_simulation_to_1e_12():
    c, p = make_controller(), make_plant(lockstep=True)
    rows = closed_loop(c, p, 2000)
    ref = simulate_sampled(
        SampledScenario(
            nominal=phase_model(NOMINAL), reference=reference_preset("paper"), gains=Gains(5.0, 0.01, TS),
            duration=2.0, true_params=NOMINAL, uncertainty=0.4, disturbance=Disturbance(2.0, 1 / (2 * math.pi)),
        ),
        record=True,
    )  # fmt: skip
    np.testing.assert_allclose(rows[:, 1], ref.trajectories["u"], rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("order", ["clock first", "sample first", "alternating"])
def test_the_lockstep_timer_on_simulated_time_steps_every_sample_as_the_measurement_trigger_does(order):
    """The plant publishes /clock, then the sample; the executor may hand them over in either order."""
    reference = closed_loop(make_controller(lockstep=True), make_plant(lockstep=True), 1000)
    c, p = make_controller(lockstep=True, timer=True), make_plant(lockstep=True)
    s = p.start(0.0, 0)
    rows = []
    for i in range(1000):
        assert s is not None
        clock_first = order == "clock first" or (order == "alternating" and i % 2 == 0)
        outs = []
        if clock_first:
            outs.append(c.on_timer(s.stamp_ns))
        outs.append(c.on_measurement(s.stamp_ns, NAMES, list(s.positions), [], i * TS))
        if not clock_first:
            outs.append(c.on_timer(s.stamp_ns))
        assert c.on_timer(s.stamp_ns) is None  # a second call for the same instant steps nothing
        (out,) = [o for o in outs if o is not None]  # one step per sample, on whichever came second
        rows.append(out.internals)
        s = p.on_command(out.u, i * TS)
    np.testing.assert_array_equal(np.array(rows), reference)
    assert c.steps == 1000


@pytest.mark.slow
@pytest.mark.parametrize("anti_windup", ["back_calculation", "integral", "conditional", "none"])
def test_runtimes_in_lockstep_equal_offline_where_the_amplifier_saturates(anti_windup):
    """A 2 V amplifier: the law is at its limit for 0.1-0.9 s of the 3 s, in every anti-wind-up mode."""
    c = make_controller(limit=2.0, anti_windup=anti_windup)
    rows = closed_loop(c, make_plant(lockstep=True, limit=2.0), 3000)
    ref = simulate_sampled(
        SampledScenario(
            nominal=phase_model(NOMINAL), reference=reference_preset("paper"), gains=Gains(5.0, 0.01, TS),
            duration=3.0, true_params=NOMINAL, uncertainty=0.4, disturbance=Disturbance(2.0, 1 / (2 * math.pi)),
            voltage_limit=2.0, anti_windup=anti_windup,
        ),
        record=True,
    )  # fmt: skip
    at_limit = np.count_nonzero(np.abs(rows[:, 1]) >= 2.0 - 1e-12) * TS
    assert at_limit > 0.1 and np.max(np.abs(rows[:, 2])) > 2.0  # really saturating: the law asked for more
    np.testing.assert_allclose(rows[:, 1], ref.trajectories["u"], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_a_lockstep_run_is_the_same_however_long_the_machine_stalls():
    # A loaded machine (CI) can hold a process for longer than measurement_timeout;
    # in lockstep the plant's time stands still meanwhile, so nothing is re-initialised.
    steady = closed_loop(make_controller(lockstep=True), make_plant(lockstep=True), 1500)
    c = make_controller(lockstep=True)
    stalled = closed_loop(c, make_plant(lockstep=True), 1500, wall=lambda i: i * TS + 0.2 * (i // 300))
    np.testing.assert_array_equal(stalled, steady)
    assert c.timeouts == 4 and c.reinitialisations == 0


@pytest.mark.parametrize(
    ("first", "second"),
    [((100.0, 0.01), (5.0, 0.01)), ((5.0, 0.005), (5.0, 0.01)), ((100.0, 0.005), (5.0, 0.01))],
    ids=["k 5-100-5", "tau 0.01-0.005-0.01", "both to the safe edge and back"],
)
@pytest.mark.slow
def test_gain_changes_to_the_extremes_and_back_stay_within_the_limit_and_recover(first, second):
    def to(g):
        return lambda c, p: c.set_gains_and_command(Gains(*g, TS))

    c, p = make_controller(), make_plant(lockstep=True)
    rows = closed_loop(c, p, 4000, events=[(1000, to(first)), (2000, to(second))])
    steady = np.max(np.abs(rows[500:1000, 8]))
    assert np.max(np.abs(rows[:, 1])) <= 10.0
    # Back within twice the steady tracking error 0.5 s after putting the gains back.
    assert np.max(np.abs(rows[2500:4000, 8])) <= 2 * steady + math.pi / 4096, (steady, np.max(np.abs(rows[2500:, 8])))


def free_running(c: ControllerRuntime, p: PlantRuntime, steps: int, *, stall=(0, 0), restart_at=None, delay=3e-4):
    """Both runtimes on one injected wall clock, free-running (runtime/inject.py): the plant
    ticks at its deadlines, the controller answers each sample ``delay`` later, except during
    ``stall`` = (first step, steps), when its samples queue up; on resume it gets the queue at
    once. ``restart_at``: the plant is replaced by a new one, from a deflected state."""

    def restarted() -> PlantRuntime:
        q = make_plant()
        q.sim.reset([0.2, 0.0, 0.0, 0.0])
        return q

    first, n = stall
    run = run_with_fault(
        p, c, steps, fault="controller", first=first, samples=n, restart_at=restart_at, restarted=restarted, delay=delay
    )
    return np.array(run.rows), np.array(run.row_samples), run.plant


@pytest.mark.slow
@pytest.mark.parametrize("stall_s", [0.2, 1.0])
def test_a_stalled_controller_resumes_on_the_newest_sample_within_the_limit(stall_s):
    c, p = make_controller(), make_plant()
    n = int(stall_s / TS)
    rows, steps, p = free_running(c, p, 2500 + n, stall=(1000, n))
    resume = 1000 + n
    after = rows[steps >= resume]
    # The backlog was history: stale samples dropped, one re-initialisation on the newest.
    assert c.rejected["stale"] > 0 and c.reinitialisations == 1
    assert steps[steps >= resume][0] == resume
    # The first 0.5 s after resume: within the limit, and the tracking error (measured
    # tip angle minus the model, which restarts at the plant) within twice its steady value.
    steady = np.max(np.abs(rows[(steps > 500) & (steps < 1000), 8]))
    window = after[:500]
    assert np.max(np.abs(window[:, 1])) <= 10.0
    assert np.max(np.abs(window[:, 8])) <= 2 * steady + math.pi / 4096, (steady, np.max(np.abs(window[:, 8])))
    assert p.counters.watchdog_trips == 1  # the plant held 0 V meanwhile


def shipped_loop(fault: str, first: int, n: int, *, told: bool = False, steps: int = 10_000):
    """The shipped set-point (unit-DC model, a 0.35 rad square wave, here with its edge at
    5 s), free-running, with ``fault`` over samples [first, first + n) (runtime/inject.py).
    Returns the true tip, the disturbance estimate and the command per sample, and the controller."""
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    run = run_with_fault(make_plant(), c, steps, fault=fault, first=first, samples=n, told=told)
    return run.tip, run.e_hat, run.u, c


@functools.cache
def quiet_loop(steps: int = 10_000):
    """:func:`shipped_loop` without a fault: the reference each fault case is held to, run once per
    length for the whole module (the runs are deterministic)."""
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    return run_with_fault(make_plant(), c, steps)


def _starved_loop(stop: int, period: int, *, factors: float = 2.0, steps: int = 10_000):
    """The shipped set-point free-running, its controller stopped ``stop`` of every ``period``
    samples from 1 s on (runtime/inject.py ``starve``): the run and the controller."""
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    c.starved_k_factor = c.starved_tau_factor = factors
    return run_with_fault(make_plant(), c, steps, fault="starve", first=1000, samples=stop, period=period), c


@pytest.mark.slow
@pytest.mark.parametrize(("stop", "period"), [(45, 85), (30, 60), (10, 20)])
def test_a_starved_controller_stays_within_three_times_its_quiet_error_and_off_the_limit(stop, period):
    quiet = quiet_loop()
    y_m = quiet.model_tip  # the reference model's tip angle, the same in every run
    quiet_e = np.nanmax(np.abs(quiet.tip - y_m)[1000:])
    run, c = _starved_loop(stop, period)
    assert c.starved_episodes >= 1 and c.backlogs > 10
    assert np.nanmax(np.abs(run.tip - y_m)[1000:]) <= 3 * quiet_e
    assert run.longest_at_limit(10.0 - 1e-9, 1000) <= 5  # samples (ms) at the limit in a row
    if stop == 45:  # without the slowed UDE and the stiffer surface: 5 times, and 5 ms at the limit
        run, _ = _starved_loop(stop, period, factors=1.0)
        assert np.nanmax(np.abs(run.tip - y_m)[1000:]) > 4 * quiet_e


@pytest.mark.slow
def test_the_starved_gains_go_back_to_the_gains_as_set_and_keep_a_change_made_meanwhile():
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    run_with_fault(make_plant(), c, 1500, fault="starve", first=200, samples=30, period=60)
    assert c.diagnostics()["starved"] and c.controller.gains == Gains(10.0, 0.02, TS)
    c.set_gains_and_command(Gains(4.0, 0.015, TS))  # a live change while starved: slowed too, and kept
    assert c.controller.gains == Gains(8.0, 0.03, TS) and c.gain_changes[-1][1:] == (4.0, 0.015)  # as accepted
    run_with_fault(make_plant(), c, 1500, t0=1002.0)  # on time again, from 0.5 s after the last backlog
    assert not c.diagnostics()["starved"] and c.controller.gains == Gains(4.0, 0.015, TS)


@pytest.mark.slow
def test_one_stall_is_a_gap_and_does_not_change_the_gains():
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    run_with_fault(make_plant(), c, 3000, fault="controller", first=1000, samples=40)
    assert c.backlogs == 1 and c.starved_episodes == 0 and c.controller.gains == Gains(5.0, 0.01, TS)


@pytest.mark.slow
@pytest.mark.parametrize(("stall", "n"), [("controller", 200), ("plant", 300)])
@pytest.mark.parametrize("first", [5020, 5100, 5500])
def test_after_a_stall_mid_move_the_tip_neither_swings_past_the_set_point_nor_lingers(stall, n, first):
    # Mid-move: the set-point stepped from +0.35 to -0.35 at 5 s. Before the recovery the
    # model restarted at the joint's full state and its slow poles carried the tip 1.3 to
    # 2.4 steps past the set-point (126-340 % after a 0.2 s controller stall, 55-143 % after
    # a 0.3 s plant stall, measured on this test's scenarios).
    set_point, step = -0.35, 0.7
    tip, _, _, c = shipped_loop(stall, first, n)
    assert c.reinitialisations == 1
    resume, edge = first + n, 9990  # the next edge is at 10 s
    overshoot = max(0.0, set_point - np.min(tip[resume:edge])) / step
    assert overshoot <= 0.20, overshoot
    assert abs(tip[resume + 2500] - set_point) <= 0.05 * step, tip[resume + 2500]
    # from there on, within the loop's own envelope (the same run without a stall)
    quiet = quiet_loop().tip
    envelope = np.max(np.abs(quiet[resume + 2500 : edge] - set_point))
    assert np.max(np.abs(tip[resume + 2500 : edge] - set_point)) <= envelope + 0.01 * step


@pytest.mark.slow
@pytest.mark.parametrize(("stall", "n"), [("controller", 200), ("controller", 1000), ("plant", 300)])
@pytest.mark.parametrize("first", [5020, 5500])
def test_a_resume_told_of_the_plant_hold_brakes_as_hard_as_it_needs_within_a_ramp(stall, n, first):
    """As in a real run: the plant's watchdog holds 0 V during the stall and its status (hold, then
    release) reaches the controller. The resume is not capped at the largest |u| of the second before
    (it brakes a joint that coasted, to the limit if it must); |u| ramps up from the 0 V held."""
    set_point, step = -0.35, 0.7
    tip, _, u, c = shipped_loop(stall, first, n, told=True)
    resume = first + n
    # how far the joint got while nothing controlled it (0 V held) is the stall's; the resume must
    # not swing it further past the set-point than 20 % of the step, nor more past than it was
    past_at = max(0.0, set_point - tip[resume]) / step
    assert max(0.0, set_point - np.min(tip[resume:9990])) / step <= past_at + 0.20
    # back within 5 % of the step 1 s after the resume, and held there for the next 0.5 s
    assert np.max(np.abs(tip[resume + 1000 : resume + 1500] - set_point)) <= 0.05 * step
    # |u| within the ramp from the first step after the warm-up's 0 V: k * release_slew * Ts
    sent = np.nan_to_num(u[resume : resume + 100])
    k = np.nonzero(sent)[0][0]
    ramp = np.minimum(c.release_slew * TS * np.arange(1, len(sent) - k + 1), 10.0)
    assert np.all(np.abs(sent[k:]) <= ramp + 1e-9)
    assert c.soft_releases >= 1
    if stall == "controller" and n == 1000 and first < 5500:  # a joint coasting far: it brakes hard
        before = np.nanmax(np.abs(u[first - 1000 : first]))  # the cap this replaced (3.2-4 V here)
        assert np.nanmax(np.abs(u[resume : resume + 1000])) > before + 3.0


@pytest.mark.slow
def test_a_law_without_a_limit_resumes_without_a_ramp_and_keeps_no_limit():
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0), limit=None)
    run_with_fault(make_plant(), c, 3000, fault="controller", first=1000, samples=200, told=True)
    assert c.reinitialisations >= 1 and c.soft_releases == 0
    assert c.controller.voltage_limit is None


@pytest.mark.slow
@pytest.mark.parametrize(("first", "n"), [(3000, 500), (7000, 300)])
def test_a_plant_hold_freezes_the_disturbance_estimate_instead_of_winding_it_up(first, n):
    quiet = quiet_loop(9000).e_hat
    steady = np.nanmax(np.abs(quiet[1000:]))  # the 2 V disturbance, estimated: about 2.8 V
    blind = shipped_loop("hold", first, n, steps=9000)[1]
    tip, told, u, c = shipped_loop("hold", first, n, told=True, steps=9000)
    after = slice(first + n, first + n + 2000)
    # not told, the UDE takes the missing voltage for a disturbance: 9-10 V (measured)
    assert np.nanmax(np.abs(blind[after])) > 2.5 * steady
    # told: frozen over the hold, rewound to before it, one re-initialisation after it
    assert c.plant_holds == 1 and c.held_samples >= n - 10 and c.reinitialisations == 1
    # (braking the joint back at up to 10 V, the estimate sees the plant's 40 % gain uncertainty on
    # it: up to 4.3 V; not wound up, which is the blind run's 9-10 V)
    assert np.nanmax(np.abs(told[after])) < 0.5 * np.nanmax(np.abs(blind[after]))
    assert np.all(u[first + 6 : first + n] == 0.0)  # 0 V while held: the law did not step
    # the release: |u| ramps from the 0 V held to the limit at release_slew (2 V a sample at 1 kHz),
    # the law may brake as it needs within it, and never jumps to the limit
    assert c.soft_releases == 1
    sent = np.nan_to_num(u[first + n : first + n + 50])
    k = np.nonzero(sent)[0][0]  # the first step after the warm-up's 0 V
    envelope = c.release_slew * TS * np.arange(1, 50 - k + 1)
    assert np.all(np.abs(sent[k:]) <= np.minimum(envelope, 10.0) + 1e-9)
    assert np.nanmax(np.abs(u[after])) <= 10.0
    # and no swing past the set-point, beyond where the hold left the tip (until the next edge)
    r, edge = first + n, (4999 if first + n < 5000 else 8998)
    set_point = 0.35 if r < 5000 else -0.35
    beyond = (tip[r:edge] - set_point) * np.sign(set_point - tip[r])
    assert np.max(beyond) <= 0.05 * 0.7, np.max(beyond)


@pytest.mark.slow
@pytest.mark.parametrize(("dead", "restart"), [(1000, 3000), (500, 7000)])
def test_a_plant_restarted_at_rest_is_started_afresh_as_at_the_start_not_slammed(dead, restart):
    """The plant process dead for ``dead`` samples and a new one started at rest (as by hand, on the
    same clock): the controller starts it as it starts a run, the model from the joint's state at its
    own pace, with the ramp; before, the recovery's fast poles to the set-point put it at -10 V for
    6-8 samples. No sample at the limit in the first second, and no more than the start's |u|."""
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    start = run_with_fault(make_plant(), c, 2000)
    at_start = np.nanmax(np.abs(start.u[:1000]))  # the start: the joint at rest, the set-point 0.35 rad away
    c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
    run = run_with_fault(
        make_plant(), c, restart + 3500, fault="plant", first=restart - dead, samples=dead,
        restart_at=restart, restarted=make_plant, told=True,
    )  # fmt: skip
    first_second = run.u[restart : restart + 1000]
    assert c.rest_starts == 1 and c.reinitialisations == 1
    assert np.nansum(np.abs(first_second) >= 10.0 - 1e-9) == 0
    assert np.nanmax(np.abs(first_second)) <= 1.1 * at_start, (np.nanmax(np.abs(first_second)), at_start)
    # and from the first second on it follows its reference as closely as the run from its start does
    quiet = np.nanmax(np.abs(start.tip - start.model_tip)[500:1999])
    assert np.nanmax(np.abs(run.tip - run.model_tip)[restart + 1000 : restart + 3000]) <= 2 * quiet


@pytest.mark.slow
@pytest.mark.parametrize("deaf", [300, 800])
def test_a_restarted_plant_that_gets_no_command_for_a_while_is_not_slammed_when_they_come(deaf):
    """A new plant started by hand whose reader discovery has matched, but not the controller's writer
    to it: for ``deaf`` samples the commands do not reach it, while the controller answers every sample.
    The plant says what it applied (0 V) in each sample: the law starts afresh until it has applied
    one, so no sample is at the limit in the second after they come through and the disturbance estimate
    stays what it is at rest. Told nothing (applied_from_effort false), the UDE takes the missing
    commands for a disturbance and the first ones through are at the limit for hundreds of samples."""
    runs = {}
    for told_applied in (True, False):
        c = make_controller(reference="unit_dc", command=Command("square", 0.35, 10.0))
        c.applied_from_effort = told_applied
        run = run_with_fault(
            make_plant(), c, 3000 + deaf + 1500, fault="plant", first=2000, samples=1000,
            restart_at=3000, restarted=make_plant, told=True, deaf=deaf,
        )  # fmt: skip
        runs[told_applied] = (run, c)
    run, c = runs[True]
    window = slice(3000, 3000 + deaf + 1000)  # the deaf spell and the second after it
    assert c.rest_starts == 1 and deaf - 20 <= c.unconfirmed_steps <= deaf + 5
    assert np.nansum(np.abs(run.u[window]) >= 10.0 - 1e-9) == 0
    start_estimate = np.nanmax(np.abs(run.e_hat[500:2000]))  # the disturbance, estimated at rest before
    assert np.nanmax(np.abs(run.e_hat[window])) <= 1.5 * start_estimate
    blind = runs[False][0]
    assert np.nanmax(np.abs(blind.e_hat[window])) > 2 * start_estimate
    assert deaf < 500 or np.nansum(np.abs(blind.u[window]) >= 10.0 - 1e-9) > 100


@pytest.mark.slow
def test_a_restarted_plant_is_taken_up_with_one_reinitialisation_and_no_catch_up():
    c, p = make_controller(), make_plant()
    rows, steps, _ = free_running(c, p, 3000, stall=(1000, 500), restart_at=1200)
    # The new plant's samples start 0.2 s later on the same wall clock, from another state.
    assert c.reinitialisations == 1 and c.resyncs == 0
    assert c.missed < 10  # the gap was not "caught up" over as if samples were lost
    after = rows[steps >= 1500][:500]
    assert np.max(np.abs(after[:, 1])) <= 10.0
    steady = np.max(np.abs(rows[(steps > 500) & (steps < 1000), 8]))
    assert np.max(np.abs(after[:, 8])) <= 2 * steady + math.pi / 4096


# --------------------------------------------------------------------------- paced lockstep


def paced_loop(c: ControllerRuntime, p: PlantRuntime, steps: int, *, reply=lambda i: 2e-4, clock=None):
    """A paced lockstep loop on an injected wall clock: the controller answers each sample
    ``reply(i)`` seconds after it is published; the plant is polled as poll_step does (a
    sleep to ``pending_due``). Returns the internals rows and each sample's publish time."""
    now = 0.0
    s = p.start(now, 0)
    rows, published = [], [now]
    for i in range(steps):
        assert s is not None
        now += reply(i)
        out = c.on_measurement(s.stamp_ns, NAMES, list(s.positions), [], now)
        assert out is not None
        rows.append(out.internals)
        s = p.on_command(out.u, now)
        if s is None and not p.done:
            due = p.pending_due()
            assert due is not None and due > now  # held back: simulated time must not run ahead
            now = due  # the sleep to it
            s = p.tick(now)
        if s is not None:
            published.append(now)
    return np.array(rows), np.array(published)


@pytest.mark.slow
@pytest.mark.parametrize("rtf", [1.0, 2.0, 0.5])
def test_paced_lockstep_publishes_no_sample_before_its_wall_time_and_changes_no_result(rtf):
    unpaced = closed_loop(make_controller(lockstep=True), make_plant(lockstep=True), 1000)
    p = make_plant(lockstep=True)
    p.real_time_factor = rtf
    rows, published = paced_loop(make_controller(lockstep=True), p, 1000)
    np.testing.assert_array_equal(rows, unpaced)  # pacing changes when, never what
    due = np.arange(published.size) * TS / rtf
    assert np.all(published >= due - 1e-12)
    np.testing.assert_allclose(published, due, atol=1e-12)  # a quick controller: each exactly on time
    d = p.diagnostics()
    assert d["on_time_fraction"] == 1.0 and d["real_time_factor"] == rtf


def test_a_slow_controller_slows_paced_lockstep_down_without_changing_a_sample_and_is_counted():
    unpaced = closed_loop(make_controller(lockstep=True), make_plant(lockstep=True), 1000)
    p = make_plant(lockstep=True)
    p.real_time_factor = 1.0
    # every 100th answer takes 3 ms: that sample and those it takes to catch up are late
    slow = lambda i: 3e-3 if i % 100 == 99 else 2e-4  # noqa: E731
    rows, published = paced_loop(make_controller(lockstep=True), p, 1000, reply=slow)
    np.testing.assert_array_equal(rows, unpaced)
    lag = (published - np.arange(published.size) * TS)[1:]  # from the publish times; sample 0 starts the clock
    assert lag.min() >= -1e-12
    d = p.diagnostics()
    assert d["samples_late"] == np.sum(lag > TS / 2) >= 10
    assert d["samples_on_time"] == np.sum(lag <= TS / 2)
    assert d["lateness_max_s"] == pytest.approx(lag.max(), abs=1e-12) == pytest.approx(2e-3, abs=1e-9)


def test_a_lockstep_plant_without_commands_reports_the_controller_missing_and_goes_on_when_it_is_back():
    p = make_plant(lockstep=True)
    p.stall_timeout = 1.0
    s = p.start(0.0, 0)
    assert s is not None and p.tick(0.5) is None and not p.peer_missing
    assert p.tick(1.2) is None and p.peer_missing and p.diagnostics()["waiting_s"] == pytest.approx(1.2)
    assert p.sim.steps == 0  # simulated time stood still
    s = p.on_command(1.0, 1.5)
    assert s is not None and s.index == 1 and not p.peer_missing
    d = p.diagnostics()
    assert d["command_stalls"] == 1 and d["longest_wait_s"] == pytest.approx(1.5)


def test_the_controller_reads_its_joints_by_name_in_any_order_and_ignores_others():
    ref = make_controller()
    a = feed(ref, 0.0, T0, pos=(0.1, -0.02))
    c = make_controller()
    b = c.on_measurement(ns(0.0), ["wrist", "arm", "servo"], [9.0, -0.02, 0.1], [], T0)
    assert a is not None and b is not None and b.internals == a.internals  # theta 0.1, alpha -0.02 by name
    assert c.on_measurement(ns(1e-3), ["wrist", "servo"], [9.0, 0.1], [], T0 + 1e-3) is None
    assert c.rejected["joint_names"] == 1 and "no joint ['arm']" in c.last_reason


def test_configured_joint_names_are_the_ones_read():
    c = make_controller()
    c.joint_names = ("joint1", "joint2")
    assert c.on_measurement(ns(0.0), list(NAMES), [0.1, 0.0], [], T0) is None
    assert c.on_measurement(ns(0.0), ["joint2", "joint1"], [0.0, 0.1], [], T0) is not None


def test_velocities_from_the_message_reach_the_law_joint_by_joint_whatever_their_order():
    c = make_controller()
    c.velocities_from_message = True
    # the joints in another order than (theta, alpha), with a third one: the rates go by name too
    out = c.on_measurement(ns(0.0), ["wrist", "arm", "servo"], [9.0, -0.02, 0.1], [7.0, -0.05, 0.3], T0)
    assert out is not None
    z = out.internals[9:13]
    # z2 = theta_dot + alpha_dot, z4 = -(Ks/Jarm) alpha_dot: the Quanser numbers, by hand
    assert z[1] == pytest.approx(0.3 - 0.05, abs=1e-12)
    assert z[3] == pytest.approx(-(NOMINAL.Ks / NOMINAL.Jarm) * -0.05, rel=1e-12)
    assert c.on_measurement(ns(1e-3), list(NAMES), [0.1, -0.02], [0.3], T0 + 1e-3) is None
    assert c.rejected["lengths"] == 1 and "1 velocities for 2 joints" in c.last_reason


# --------------------------------------------------------------------------- senders


def _feed(w, times, stamps=None):
    for i, t in enumerate(times):
        w.arrived(t, None if stamps is None else stamps[i])
    return w


def test_one_sender_with_jitter_and_a_delivery_burst_is_one_sender():
    from flexjoint_ros.runtime.senders import SenderWatch

    rng = np.random.default_rng(1)
    times = np.sort(np.arange(2000) * TS + rng.uniform(-3e-4, 3e-4, 2000))
    times[1000:1010] = times[1009]  # ten held back by a stall, delivered at once
    w = _feed(SenderWatch(TS), times, [ns(i * TS) for i in range(2000)])
    assert w.episodes == 0 and not w.several


def _answers(w, events):
    """events: (time, 'sample' | 'command'); the plant's count of samples goes with each command."""
    samples = 0
    for t, what in sorted(events):
        if what == "sample":
            samples += 1
            w.update(t, samples=samples)
        else:
            w.arrived(t, samples=samples)
    return w


def test_a_second_voltage_sender_at_half_the_rate_is_seen_within_10_ms_and_let_go_once_it_stops():
    from flexjoint_ros.runtime.senders import SenderWatch

    samples = [(k * TS, "sample") for k in range(3000)]
    ours = [(k * TS + 4e-4, "command") for k in range(3000)]  # each sample answered 0.4 ms later
    theirs = [(1.0 + k * 2e-3 + 1e-4, "command") for k in range(500)]  # t = 1 s to 2 s, 500 messages/s
    w = _answers(SenderWatch(TS, answers=True), samples + ours + theirs)
    assert w.episodes == 1 and 1.0 < w.since <= 1.01  # type: ignore[operator]
    assert not w.several  # a second after it stopped: one sender again


def test_late_commands_delivered_at_once_are_one_sender_making_up_what_it_owed():
    from flexjoint_ros.runtime.senders import SenderWatch

    samples = [(k * TS, "sample") for k in range(2000)]
    ours = [(k * TS + 4e-4, "command") for k in range(2000)]
    held = [(1.0305, "command") for k in range(1000, 1030)]  # 30 answers held back by the network, then at once
    ours = [c for k, c in enumerate(ours) if not 1000 <= k < 1030] + held
    assert _answers(SenderWatch(TS, answers=True), samples + ours).episodes == 0


def test_sample_stamps_tell_a_restarted_plant_from_a_second_one():
    from flexjoint_ros.runtime.senders import SenderWatch

    t = list(np.arange(400) * TS)
    restarted = [ns(5.0 + i * TS) for i in range(200)] + [ns(0.0003 + i * TS) for i in range(200)]
    assert _feed(SenderWatch(TS), t, restarted).episodes == 0  # one step to a new clock
    a, b = [ns(5.0 + i * TS) for i in range(200)], [ns(7.0005 + i * TS) for i in range(200)]
    interleaved = [x for pair in zip(a, b) for x in pair]
    w = SenderWatch(TS)  # at the rate of one: what a depth-1 reader may see of two
    assert _feed(w, list(np.arange(400) * TS), interleaved).episodes == 1
    lockstep_twins = [ns(i // 2 * TS) for i in range(400)]  # two lockstep plants: the same stamps twice
    assert _feed(SenderWatch(TS), list(np.arange(400) * TS / 2), lockstep_twins).several


def test_a_second_sender_is_let_go_a_full_calm_window_after_its_last_sign_and_each_visit_is_counted():
    from flexjoint_ros.runtime.senders import SenderWatch

    ours = [(k * TS, ns(k * TS)) for k in range(3000)]
    # a second plant on a clock of its own, twice: 0.5-0.6 s and 1.5-1.6 s, at 200 Hz
    theirs = [(a + k * 5e-3 + 1e-4, ns(40.0003 + a + k * 5e-3)) for a in (0.5, 1.5) for k in range(20)]
    w = SenderWatch(TS)
    changes = []
    for t, stamp in sorted(ours + theirs):
        before = w.several
        w.arrived(t, stamp)
        if w.several != before:
            changes.append((t, w.several))
    assert [s for _, s in changes] == [True, False, True, False] and w.episodes == 2
    last_sign = [math.ceil(theirs[i][0] / TS) * TS for i in (19, 39)]  # our next sample after their last
    for (t_off, _), sign in zip(changes[1::2], last_sign):
        # out-of-sequence stamps count for stamp_memory; then a whole window with none
        assert t_off >= sign + w.stamp_memory + w.window - 1e-9, (t_off, sign)
        assert t_off <= sign + w.stamp_memory + w.window + 2 * TS


def test_commands_beyond_the_samples_are_a_second_sender_from_the_first_past_the_limit_even_in_a_burst():
    from flexjoint_ros.runtime.senders import SenderWatch

    def burst(extra: int):
        samples = [(k * TS, "sample") for k in range(2000)]
        ours = [(k * TS + 4e-4, "command") for k in range(2000)]
        # all between our answer to the sample at 1.5 s and the next sample
        theirs = [(1.5005 + j * 1e-6, "command") for j in range(extra)]
        w = SenderWatch(TS, answers=True)
        n = 0
        for t, what in sorted(samples + ours + theirs):
            if what == "sample":
                n += 1
                w.update(t, samples=n)
            else:
                w.arrived(t, samples=n)
                if w.several:
                    return w, t
        return w, None

    w, at = burst(w_limit := SenderWatch(TS).surplus_limit)
    assert at is None and w.episodes == 0  # as many as the limit: one sender making up what it owed
    w, at = burst(w_limit + 1)
    assert at == pytest.approx(1.5005 + w_limit * 1e-6)  # at the command past it, not at the next sample


@pytest.mark.parametrize("rate_hz", [10.0, 50.0, 100.0, 333.0, 1000.0])
@pytest.mark.parametrize(("phase", "by"), [(3e-4, 2), (0.0, 3)])
def test_a_second_plant_at_10_hz_or_more_is_seen_by_its_second_or_third_message(rate_hz, phase, by):
    from flexjoint_ros.runtime.senders import SenderWatch

    # ours at 1 kHz from t = 0; theirs from t = 0.5 s at rate_hz, its stamps from 30 s (+ phase)
    ours = [(k * TS, ns(k * TS)) for k in range(2000)]
    period = 1.0 / rate_hz
    theirs = [(0.5 + k * period + 1e-4, ns(30.0 + phase + k * period)) for k in range(5)]
    w = SenderWatch(TS)
    for t, stamp in sorted(ours + theirs):
        w.arrived(t, stamp)
        if w.several:
            break
    assert w.several and w.since is not None
    assert w.since <= theirs[by - 1][0] + TS, (w.since, theirs[:by])  # or the first's next sample


# --------------------------------------------------------------------------- a lossy link


def lossy(c: ControllerRuntime, p: PlantRuntime, steps: int, loss: float, seed: int, delay=3e-4):
    """The free-running pair on an injected clock with a link that loses a seeded fraction of the
    samples and of the commands, independently (what the netem test does to DDS over UDP, but here
    everywhere and the same every time). Returns the internals rows."""
    rng = np.random.default_rng(seed)
    p.start(T0, ns(T0))
    rows = []
    for i in range(1, steps):
        now = T0 + i * TS + 1e-5
        s = p.tick(now)
        if s is not None and rng.random() >= loss:
            out = c.on_measurement(s.stamp_ns, NAMES, list(s.positions), [], now + delay)
            if out is not None:
                if out.internals:
                    rows.append(out.internals)
                if rng.random() >= loss:
                    p.on_command(out.u, now + delay)
        stop = c.tick(now + delay)
        if stop is not None:
            p.on_command(stop.u, now + delay)
    return np.array(rows)


def test_samples_that_never_arrived_are_caught_up_on_positions_interpolated_between_their_neighbours():
    class Recording(PhaseEstimator):
        def step(self, position, velocity=None):
            seen.append(tuple(float(v) for v in position))
            return super().step(position, velocity)

    seen: list[tuple[float, float]] = []
    c = make_controller(command=Command("ramp", 2.0))  # u_m = 2 t: each caught-up step has its own
    c.estimator = Recording(NOMINAL, sample_time=TS)
    law_step, asked = c.controller.step, []

    def step(z, u_m):
        asked.append(float(u_m))
        return law_step(z, u_m)

    c.controller.step = step
    assert feed(c, T0, T0, pos=(0.0, 0.0)) is not None
    assert feed(c, T0 + 1e-3, T0 + 1e-3, pos=(0.1, 0.0)) is not None
    seen.clear()
    # the samples at 2, 3 and 4 ms are lost; the one at 5 ms comes
    assert feed(c, T0 + 5e-3, T0 + 5e-3, pos=(0.5, -0.04)) is not None
    assert c.missed == 3
    want = [(0.2, -0.01), (0.3, -0.02), (0.4, -0.03), (0.5, -0.04)]  # by hand: a straight line
    np.testing.assert_allclose(seen, want, rtol=0, atol=1e-12)
    # and the set-point of each is its own sample's: u_m = 2 t at 2, 3, 4 and 5 ms after the start
    np.testing.assert_allclose(asked[-4:], [0.004, 0.006, 0.008, 0.010], rtol=0, atol=1e-12)


def test_a_gap_longer_than_the_measurement_timeout_is_not_caught_up_over_but_started_afresh():
    c = make_controller()
    assert feed(c, T0, T0) is not None and feed(c, T0 + 1e-3, T0 + 1e-3) is not None
    # a gap within the 50 ms timeout (29 samples lost) is caught up over, without a re-initialisation
    assert feed(c, T0 + 0.031, T0 + 0.031, pos=(0.1, 0.0)) is not None
    assert c.missed == 29 and c.reinitialisations == 0
    # 200 samples that never came (0.2 s, four times the timeout), nothing ticking meanwhile: afresh
    assert feed(c, T0 + 0.231, T0 + 0.231, pos=(0.3, 0.0)) is not None
    assert c.missed == 29 and c.reinitialisations == 1


@pytest.mark.slow
@pytest.mark.parametrize("loss", [0.05, 0.2])
def test_a_lossy_link_costs_the_loop_little_and_never_trips_the_watchdog(loss):
    def run(loss: float, seed: int):
        c, p = make_controller(reference="unit_dc", command=Command("square", 0.35, 5.0)), make_plant()
        rows = lossy(c, p, 6000, loss, seed)
        return rows, c, p

    clean, _, _ = run(0.0, 0)
    quiet = np.max(np.abs(clean[500:, 8]))
    for seed in range(3):
        rows, c, p = run(loss, seed)
        # the controller catches up over every lost sample (none is a gap past the timeout here)
        assert c.missed > 0.8 * loss * 6000 and c.reinitialisations == 0
        assert p.counters.watchdog_trips == 0  # a lost command is held, never 50 ms of silence
        assert np.max(np.abs(rows[500:, 8])) <= 1.5 * quiet, (seed, np.max(np.abs(rows[500:, 8])), quiet)
        assert np.max(np.abs(rows[:, 2])) < 10.0  # no demand beyond the amplifier


# --------------------------------------------------------------------------- the law, switched


def shipped_controller(**overrides) -> ControllerRuntime:
    """The controller runtime as the node builds it from the shipped schema's defaults, in lockstep."""
    from flexjoint_ros.nodes.build import controller_runtime
    from flexjoint_ros.parameters import ControllerConfig

    return controller_runtime(ControllerConfig.from_params({"lockstep": True, **overrides}))


def test_state_feedback_in_lockstep_equals_its_offline_simulation():
    from flexjoint_ros.parameters import ControllerConfig, PlantConfig, offline_scenario

    rows = closed_loop(shipped_controller(law="state_feedback"), make_plant(lockstep=True), 2000)
    cfg = ControllerConfig.from_params({"lockstep": True, "law": "state_feedback"})
    ref = simulate_sampled(offline_scenario(PlantConfig.from_params({}), cfg, duration=2.0), record=True)
    np.testing.assert_allclose(rows[:, 1], ref.trajectories["u"], rtol=0, atol=1e-9)
    assert np.all(rows[:, 3] == 0.0)  # no surface: sigma is 0 throughout


@pytest.mark.slow
def test_switching_the_law_while_running_is_bumpless_both_ways():
    from flexjoint_ros.nodes.build import controller_law
    from flexjoint_ros.parameters import ControllerConfig

    def to(law: str):
        return lambda c, _p: c.switch_law(controller_law(ControllerConfig.from_params({"lockstep": True, "law": law})))

    c = shipped_controller()
    rows = closed_loop(c, make_plant(lockstep=True), 9000, events=[(3000, to("state_feedback")), (6000, to("ude_smc"))])
    u = rows[:, 1]
    assert c.law_switches == 2 and c.controller.law == "ude_smc"
    chatter = np.max(np.abs(np.diff(u[1000:3000])))  # sample to sample, the sliding-mode law alone
    for at in (3000, 6000):
        assert abs(u[at] - u[at - 1]) <= chatter, (at, u[at - 1 : at + 2], chatter)
        assert np.max(np.abs(u[at : at + 500])) <= 10.0
    # and the law switched: state feedback has no surface, the sliding-mode law has one again
    assert np.all(rows[3000:6000, 3] == 0.0) and np.any(rows[6000:, 3] != 0.0)


@pytest.mark.slow
def test_changing_the_reference_model_while_running_is_bumpless_and_the_new_model_takes_over():
    from scipy.linalg import expm

    from flexjoint_ros.core.model import COURSEWARE_REFERENCE, UNIT_DC_REFERENCE

    def to(ref):
        return lambda c, _p: c.set_reference(ref)

    c = shipped_controller()
    rows = closed_loop(
        c, make_plant(lockstep=True), 9000, events=[(3000, to(COURSEWARE_REFERENCE)), (6000, to(UNIT_DC_REFERENCE))]
    )
    u, y_m, u_m = rows[:, 1], rows[:, 13], rows[:, 7]
    assert c.reference_changes == 2 and c.controller.reference is UNIT_DC_REFERENCE
    chatter = np.max(np.abs(np.diff(u[1000:3000])))
    glide = np.max(np.abs(np.diff(y_m[1000:3000])))  # y_m's largest move per sample under the first model
    for at in (3000, 6000):
        assert abs(u[at] - u[at - 1]) <= chatter, (at, u[at - 1 : at + 2], chatter)
        # the model's state carried over: y_m goes on smoothly (its second difference is ydd_m Ts^2)
        assert abs(y_m[at] - 2 * y_m[at - 1] + y_m[at - 2]) <= 0.05 * glide, (at, y_m[at - 2 : at + 1], glide)
        assert np.max(np.abs(u[at : at + 500])) <= 10.0
    # from the change on, z_m is the new model's own ZOH response from where the old one left it
    # (propagated here with scipy's expm, not the package's discretisation)
    ref = COURSEWARE_REFERENCE
    n = 5
    M = np.zeros((n, n))
    M[:4, :4], M[:4, 4] = ref.A, ref.B
    E = expm(M * TS)
    zm = rows[3000, 13:17].copy()  # what the old model's last step left (each row: z_m before its step)
    for i in range(3001, 3400):
        zm = E[:4, :4] @ zm + E[:4, 4] * u_m[i - 1]
        np.testing.assert_allclose(rows[i, 13:17], zm, rtol=1e-9, atol=1e-9)
    # and the loop follows it: within 2 % of the 0.7 rad edge at 5 s within 0.4 s (the model's 2 % time:
    # 0.35 s), where the unit-DC model would still be far off
    tip = rows[:, 9]
    edge = 5000
    assert np.all(np.abs(tip[edge + 400 : 6000] - u_m[edge + 400 : 6000]) < 0.02 * 0.7)


def _own_and_foreign(rate_hz: float, seconds: float, *, lost_every: int = 0, in_flight: int = 1):
    """A 1 kHz own sender (its messages distinct values, every ``lost_every``-th lost, up to
    ``in_flight`` sent ahead of the one arriving) and a second sender at ``rate_hz`` from 0.2 s to
    0.2 s + ``seconds``: the arrivals as (time, data, is_foreign), and the own sender's queue."""
    from collections import deque

    sent: deque[bytes] = deque()
    own = [(k * 1e-3, f"own {k}".encode()) for k in range(int((0.6 + seconds) * 1000))]
    sent.extend(data for _, data in own[:in_flight])  # sent before the first arrives
    foreign = [(0.2 + j / rate_hz + 1e-4, b"second") for j in range(int(seconds * rate_hz))]
    arrivals = sorted([(t, d, False) for k, (t, d) in enumerate(own) if not (lost_every and k % lost_every == 0)]
                      + [(t, d, True) for t, d in foreign])  # fmt: skip
    return own, arrivals, sent


@pytest.mark.parametrize("rate_hz", [5, 50, 200, 1000])
@pytest.mark.parametrize(("lost_every", "in_flight"), [(0, 1), (7, 1), (0, 5)])
def test_a_message_not_among_the_own_senders_is_a_second_sender_from_its_first_at_any_rate(
    rate_hz, lost_every, in_flight
):
    from flexjoint_ros.runtime.senders import OwnSenderWatch

    own, arrivals, sent = _own_and_foreign(rate_hz, 0.6, lost_every=lost_every, in_flight=in_flight)
    w = OwnSenderWatch(0.25)
    k, first, last = in_flight, None, None
    for t, data, is_foreign in arrivals:
        while k < len(own) and own[k][0] <= t + (in_flight - 1) * 1e-3:  # in_flight sent ahead
            sent.append(own[k][1])
            k += 1
        several = w.arrived(t, data, sent)
        if is_foreign:
            first, last = first or t, t
            assert several  # each of its messages is caught as it arrives
        elif last is None:
            assert not several, t  # the own sender's messages, lost ones and all, are not a second sender
        else:
            assert several == (t - last < 0.25), (t, last)  # held until 0.25 s after its last
    assert w.foreign == sum(f for *_, f in arrivals) and w.episodes == 1 and w.since == first


def test_a_second_senders_message_equal_to_one_in_flight_is_seen_when_the_own_one_arrives():
    from collections import deque

    from flexjoint_ros.runtime.senders import OwnSenderWatch

    w = OwnSenderWatch(0.25)
    sent = deque([b"10 V"])
    assert not w.arrived(0.0, b"10 V", sent)  # the second sender's copy passes for the own one
    assert w.arrived(0.001, b"10 V", sent) and w.foreign == 1  # the own one then is not found


# --------------------------------------------------------------- tagged commands, any process

TAG_TS_NS = 1_000_000


def _tagged_loop(
    seconds: float, *, answer_delay: int = 1, lost_every: int = 0, stall: tuple[float, float] | None = None
):
    """(time, stamp) of a 1 kHz plant's samples and (time, volts) of a tagging controller's commands,
    each answering the sample ``answer_delay`` samples before it arrives, every ``lost_every``-th
    lost; ``stall`` = (start, length): the plant publishes nothing then, and the commands in flight
    arrive after it."""
    from flexjoint_ros.runtime.senders import tag_command

    rng = np.random.default_rng(3)
    samples, commands = [], []
    t0 = 1_797_000_000_000_000_000  # a wall-clock stamp, as a free-running plant's
    for k in range(int(seconds * 1000)):
        t = k * 1e-3
        if stall and stall[0] <= t < stall[0] + stall[1]:
            continue
        samples.append((t, t0 + k * TAG_TS_NS))
    for j, (t, stamp) in enumerate(samples):
        if lost_every and j % lost_every == 0:
            continue
        arrives = t + answer_delay * 1e-3 - 1e-5
        if stall and stall[0] <= arrives < stall[0] + stall[1]:
            arrives = stall[0] + stall[1] + 1e-5 * (j % 50)  # read after the stall, in order
        commands.append((arrives, tag_command(float(rng.uniform(-10, 10)), stamp)))
    return samples, commands


def _judge(samples, commands, foreign, hold_for=0.25):
    """Feed a TagWatch the samples and the commands (own, and foreign = [(time, volts)]) in time
    order; returns [(time, is_foreign, several)] per command."""
    from flexjoint_ros.runtime.senders import TagWatch

    w = TagWatch(hold_for)
    events = sorted(
        [(t, 0, s) for t, s in samples] + [(t, 1, v) for t, v in commands] + [(t, 2, v) for t, v in foreign]
    )
    out = []
    for t, kind, x in events:
        if kind == 0:
            w.published(x)
        else:
            out.append((t, kind == 2, w.arrived(t, x)))
    return w, out


INTRUDERS = {
    "7.77 V": lambda j: 7.77,  # ros2 topic pub -r N motor_voltage std_msgs/Float64 "data: 7.77"
    "round": lambda j: float(1 + j % 3),  # 1.0, 2.0, 3.0: no low bits at all
    "a sweep": lambda j: 10.0 * math.sin(0.37 * j + 0.5),  # another controller's, untagged
}


@pytest.mark.parametrize("rate_hz", [5, 50, 200, 1000])
@pytest.mark.parametrize("intruder", sorted(INTRUDERS))
@pytest.mark.parametrize(("answer_delay", "lost_every"), [(1, 0), (3, 7), (30, 0)])
def test_a_command_that_answers_no_sample_is_a_second_sender_from_its_first_at_any_rate(
    rate_hz, intruder, answer_delay, lost_every
):
    samples, commands = _tagged_loop(2.0, answer_delay=answer_delay, lost_every=lost_every)
    values = INTRUDERS[intruder]
    foreign = [(0.5 + j / rate_hz + 3e-4, values(j)) for j in range(int(0.6 * rate_hz))]
    w, out = _judge(samples, commands, foreign)
    last = None
    for t, is_foreign, several in out:
        if is_foreign:
            last = t
            assert several, t  # each of its messages is caught as it arrives
        elif last is None:
            assert not several, t  # the controller's own, late, lost and all, are not a second sender
        else:
            assert several == (t - last < 0.25), (t, last)  # held until 0.25 s after its last
    assert w.foreign == len(foreign) and w.episodes == 1 and w.since == foreign[0][0]


def test_commands_read_after_a_plant_stall_answer_the_samples_before_it():
    samples, commands = _tagged_loop(2.0, answer_delay=2, stall=(0.8, 0.3))
    w, out = _judge(samples, commands, [])
    assert len(out) > 1500 and not any(several for *_, several in out) and w.foreign == 0


def test_a_sender_alone_that_does_not_tag_is_never_held_nor_is_zero_volts_from_anyone():
    samples, _ = _tagged_loop(10.0)
    rng = np.random.default_rng(5)
    untagged = [(t + 5e-4, float(rng.uniform(-10, 10))) for t, _ in samples]  # a user's own controller
    w, out = _judge(samples, [], untagged)
    assert not any(several for *_, several in out) and w.foreign == 0 and not w.tagged
    tagged_samples, commands = _tagged_loop(1.0)
    zeros = [(0.3 + j * 1e-3 + 2e-4, 0.0) for j in range(300)]  # another's 0 V: the hold's own voltage
    w, out = _judge(tagged_samples, commands, zeros)
    assert w.tagged and w.foreign == 0 and not any(several for *_, several in out)


def test_an_untagged_sender_left_alone_is_the_sender_within_half_a_second():
    samples, commands = _tagged_loop(3.0)
    commands = [(t, v) for t, v in commands if t < 1.0]  # the tagging controller stops at 1 s
    other = [(0.9 + j * 1e-3 + 4e-4, 1.5 + 0.001 * j) for j in range(2000)]  # another takes over at 0.9 s
    _, out = _judge(samples, commands, other)
    held = [t for t, is_foreign, several in out if is_foreign and several]
    assert held and held[0] == pytest.approx(0.9004) and max(held) < 1.0 + 0.25 + 0.25
    assert not any(several for t, _, several in out if t > 1.5)  # then it alone commands the amplifier


def test_a_controller_frozen_at_0_volts_through_a_long_hold_stays_the_sender_and_the_intruder_foreign():
    samples, commands = _tagged_loop(4.0)
    # the plant holds from 0.5 s: the controller, told, answers each sample with 0 V until it is released
    commands = [(t, 0.0 if 0.5 <= t < 3.0 else v) for t, v in commands]
    foreign = [(0.5 + j / 20 + 3e-4, 7.77) for j in range(40)]  # 20 Hz for 2 s
    w, out = _judge(samples, commands, foreign)
    assert all(several for t, is_foreign, several in out if is_foreign)  # every one of its 40 held
    assert w.foreign == 40 and w.episodes == 1 and w.tagged
    assert not any(several for t, _, several in out if t > 2.5 + 0.3)  # released after its last


def test_a_first_sample_delivered_late_does_not_make_the_next_ones_ahead_of_the_clock():
    """A new plant's first sample can come 0.1 s late while discovery completes; the ones after it
    come at once. On one wall clock they cannot be ahead of now, so the first delivery was the late
    one: none is rejected, nothing re-synchronised or re-initialised. A stamp ahead of now still is."""
    c = make_controller()
    assert feed(c, T0, T0 + 0.135) is not None  # 135 ms late
    outs = [feed(c, T0 + i * TS, T0 + i * TS + 3e-4) for i in range(1, 200)]  # then on time
    assert all(o is not None for o in outs) and not any(c.rejected.values()), dict(c.rejected)
    assert c.resyncs == 0 and c.reinitialisations == 0
    assert feed(c, T0 + 0.5, T0 + 0.2) is None and c.rejected["stamp_in_future"] == 1  # 0.3 s ahead of now
