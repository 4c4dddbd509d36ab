"""The wall-clock loop through late and bunched messages: the runtimes on one injected clock,
the messages between them delayed as a loaded machine delays them (runtime/inject.py
``run_jittered``, seeded: deterministic). ``benchmarks/bench_jitter.py`` prints the same figures
and those of real runs beside a busy process."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flexjoint_ros.nodes.build import controller_runtime, plant_runtime
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, load_params_file
from flexjoint_ros.runtime.inject import Jitter, run_jittered

CONFIG = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"
STEPS = 6000
AMP = 0.35  # the shipped set-point, rad: a 0.7 rad step at 5 s (the period stretched to 10 s)


def shipped(velocity_source: str):
    loaded = load_params_file(CONFIG)
    plant = replace(PlantConfig.from_params(loaded["plant"]), lockstep=False)
    ctrl = replace(
        ControllerConfig.from_params(loaded["controller"]),
        lockstep=False, command_period=10.0, velocity_source=velocity_source,
    )  # fmt: skip
    return plant_runtime(plant), controller_runtime(ctrl)


def past_set_point(tip: np.ndarray) -> float:
    """The tip's largest excursion past the set-point after the first 0.5 s, % of the 0.7 rad step
    (the set-point written out: +0.35 rad for 5 s, then -0.35)."""
    t = np.arange(1, STEPS) * 1e-3
    sp = np.where(t < 5.0, AMP, -AMP)
    past = np.where(sp > 0, tip - sp, sp - tip)
    return float(np.nanmax(past[500:]) / (2 * AMP) * 100)


def at_limit(u: np.ndarray) -> int:
    return int(np.nansum(np.abs(u) >= 10.0 - 1e-9))


@pytest.mark.slow
def test_the_observer_holds_a_4_ms_round_trip_that_makes_the_filtered_loop_run_away():
    jitter = Jitter(seed=0, fraction=0.0, base=2e-3)  # every message 2 ms late, both ways
    plant, c = shipped("filter")
    c.detune_age = 0.0  # the paper's gains whatever the delay
    filt = run_jittered(plant, c, STEPS, jitter)
    assert past_set_point(filt.tip) > 100 and at_limit(filt.u) > 500  # the runaway the observer removes
    plant, c = shipped("observer")
    obs = run_jittered(plant, c, STEPS, jitter)
    assert past_set_point(obs.tip) <= 20
    assert at_limit(obs.u) == 0


@pytest.mark.slow
@pytest.mark.parametrize("base", [2e-3, 4e-3])
def test_the_filtered_loop_detuned_by_its_samples_age_holds_a_round_trip_that_ran_it_away(base):
    """Every message ``base`` late each way: with the paper's gains the filtered loop ran away
    (601 and 818 % past the set-point); its samples' typical age slows the UDE and the surface
    down, as a starved loop's, and it stays within 20 % of the step, never at the limit."""
    plant, c = shipped("filter")
    run = run_jittered(plant, c, STEPS, Jitter(seed=0, fraction=0.0, base=base))
    assert c.detune_episodes == 1 and c.diagnostics()["detune_level"] == (2 if base < 3e-3 else 3)
    assert past_set_point(run.tip) <= 20
    assert at_limit(run.u) == 0
    # and a quiet loop keeps the paper's gains
    plant, c = shipped("filter")
    run_jittered(plant, c, STEPS, Jitter(seed=0, fraction=0.0))
    assert c.detune_episodes == 0 and c.controller.gains == c.controller.gains.__class__(5.0, 0.01, 1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("source", ["filter", "observer"])
@pytest.mark.parametrize(("fraction", "seed"), [(0.1, 0), (0.01, 1)])
def test_late_and_bunched_messages_leave_the_loop_on_its_set_point_with_either_source(fraction, seed, source):
    """The filter (the default) as the observer: 1 % and 10 % of the messages late by 2-10 ms."""
    plant, c = shipped(source)
    clean = run_jittered(plant, c, STEPS, Jitter(seed=seed, fraction=0.0))
    plant, c = shipped(source)
    run = run_jittered(plant, c, STEPS, Jitter(seed=seed, fraction=fraction, gaps_ms=(2, 10)))
    assert c.backlogs > 0  # some came more than 5 samples late (a bunch)
    assert past_set_point(run.tip) <= 20
    assert at_limit(run.u) <= at_limit(clean.u)
    # the chatter band: the command's sample-to-sample change, within 1.5 x the clean run's
    rows, quiet = np.asarray(run.rows), np.asarray(clean.rows)
    assert np.std(np.diff(rows[:, 1])) <= 1.5 * np.std(np.diff(quiet[:, 1]))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1])
def test_a_plant_that_skips_a_tenth_of_its_samples_leaves_the_observer_loop_on_its_set_point(seed):
    """The plant's own ticks late by 2-10 ms at 10 % of its samples: it publishes the newest sample due
    and the controller catches up over the ones between (predicted over by the observer alone, these
    ran 148-440 % past the set-point)."""
    plant, c = shipped("observer")
    run = run_jittered(plant, c, STEPS, Jitter(seed=seed, fraction=0.0, plant_fraction=0.1))
    assert c.missed > 1000  # samples the controller never got, caught up over
    assert past_set_point(run.tip) <= 20
    assert at_limit(run.u) == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_plant_that_skips_most_of_its_samples_leaves_the_filtered_loop_detuned_on_its_set_point(seed):
    """The plant's ticks late by 2-10 ms at 30 % of them: about 70 % of the samples never come. With
    the paper's gains the filtered loop ran 367-417 % past the set-point; the share missing detunes it
    (as a late loop is) and it stays within 20 % of the step, never at the limit."""
    jitter = Jitter(seed=seed, fraction=0.0, plant_fraction=0.3)
    plant, c = shipped("filter")
    run = run_jittered(plant, c, STEPS, jitter)
    assert c.missed > 3500 and c.detune_episodes >= 1
    assert past_set_point(run.tip) <= 20
    assert at_limit(run.u) == 0
    plant, c = shipped("filter")
    c.detune_age = 0.0
    assert past_set_point(run_jittered(plant, c, STEPS, jitter).tip) > 100


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "within"), [(0, 20), (1, 100)])
def test_a_spell_of_stalls_mid_run_detunes_the_filtered_loop_within_its_first_samples(seed, within):
    """Half a second mid-run in which 60 % of the plant's ticks are 5-10 ms late (a composed loop
    flooded with another's messages on a loaded machine): the samples taken come 5-10 ms apart. With
    the share missing judged over the last 64 samples every 16 steps, the detune came after the
    damage: 633 % (seed 0) and 235 % (seed 1) past the set-point. Judged over the last 16 at each gap
    it comes within the spell: 18.6 % and 76.3 % (benchmarks/bench_jitter.py; seed 1 is still above
    the 20 % that seed 0 holds)."""
    jitter = Jitter(seed=seed, fraction=0.0, gaps_ms=(5, 10), plant_fraction=0.6, plant_from=2.0, plant_until=2.5)
    plant, c = shipped("filter")
    run = run_jittered(plant, c, STEPS, jitter)
    assert c.missed > 300 and c.detune_episodes >= 1
    assert past_set_point(run.tip) <= within


def test_a_jitter_on_an_unknown_channel_is_refused_by_name():
    from flexjoint_ros.errors import ParameterError

    plant, c = shipped("observer")
    with pytest.raises(ParameterError, match="channels='both ways'"):
        run_jittered(plant, c, 10, Jitter(seed=0, fraction=0.1, channels="both ways"))


def test_a_negative_extra_delay_of_the_commands_is_refused_by_name():
    from flexjoint_ros.errors import ParameterError

    plant, c = shipped("filter")
    with pytest.raises(ParameterError, match=r"command_extra=-0\.001 s"):
        run_jittered(plant, c, 10, Jitter(seed=0, fraction=0.0, command_extra=-1e-3))


def test_the_round_trip_is_measured_from_the_tags_of_the_commands_the_plant_reports_applied():
    """Samples 0.3 ms on their way, commands 3.3 ms: the command answering the sample stamped t acts
    from t + 3.6 ms (to the harness's 0.1 ms). It is first reported by the sample stamped t + 4 ms,
    and taken to have acted in the middle of the period before: 3.5 ms, within half a sample of
    the true 3.6. The samples' age sees only the way in."""
    plant, c = shipped("filter")
    run_jittered(plant, c, 1000, Jitter(seed=0, fraction=0.0, command_extra=3e-3))
    d = c.diagnostics()
    assert abs(d["round_trip_ms"] - 3.6) <= 0.5 + 0.1
    assert d["typical_age_ms"] < 0.5
    # a plant that does not report what it applied: nothing is measured
    plant, c = shipped("filter")
    c.applied_from_effort = False
    run_jittered(plant, c, 1000, Jitter(seed=0, fraction=0.0, command_extra=3e-3))
    assert c.diagnostics()["round_trip_ms"] == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("source", ["filter", "observer"])
@pytest.mark.parametrize("extra", [3e-3, 5e-3])
def test_commands_late_on_their_way_back_leave_the_loop_on_its_set_point_by_its_measured_round_trip(source, extra):
    """The commands ``extra`` later than the samples (a plant's callback that takes them late, the way
    back of another host): the samples are young, so their age alone saw nothing. Told the round trip
    the plant's reports show, the filtered loop is detuned by it and the observer predicts over it;
    both stay within 20 % of the step, never at the limit. Without the reports the filtered loop ran
    151 and 772 % past the set-point, the observer 759 % at 5 ms."""
    jitter = Jitter(seed=0, fraction=0.0, command_extra=extra)
    plant, c = shipped(source)
    run = run_jittered(plant, c, STEPS, jitter)
    assert past_set_point(run.tip) <= 20
    assert at_limit(run.u) == 0
    if source == "filter" or extra > 4e-3:
        plant, c = shipped(source)
        c.applied_from_effort = False  # no reports: the way back unseen
        blind = run_jittered(plant, c, STEPS, jitter)
        assert past_set_point(blind.tip) > 100 and at_limit(blind.u) > 100
