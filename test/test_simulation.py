from __future__ import annotations

import numpy as np
import pytest

from flexjoint_ros.app.paper import paper_loop
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.continuous import simulate_continuous
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import PAPER_PLANT, PAPER_REFERENCE, QuanserParams, phase_model
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.errors import ParameterError

TS = 1e-3


def test_sampled_loop_at_1khz_tracks_like_the_continuous_one():
    # Paper plant, full state, no saturation, no uncertainty (so the true and
    # nominal b through which the disturbance enters are the same).
    from dataclasses import replace

    sc = SampledScenario(
        PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, 0.01, TS), true_phase=PAPER_PLANT, uncertainty=0.0, voltage_limit=None
    )
    sampled = simulate_sampled(sc)
    ref = simulate_continuous(replace(paper_loop(5.0, 0.01), plant=PAPER_PLANT), duration=10.0)
    assert float(sampled.rms_tracking_error) == pytest.approx(ref.metrics()["rms_tracking_error"], rel=0.02)


def test_tau_equal_to_the_sample_time_still_tracks():
    sc = SampledScenario(
        PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, TS, TS), true_phase=PAPER_PLANT, uncertainty=0.4, voltage_limit=None
    )
    res = simulate_sampled(sc)
    assert float(res.rms_tracking_error) < 0.01


def test_a_batch_of_n_runs_equals_n_single_runs():
    p = QuanserParams()
    gains = [Gains(1.0, 0.01, TS), Gains(5.0, 0.002, TS), Gains(5.0, 0.01, TS)]
    unc = [0.0, 0.4, 0.6]
    common = {
        "nominal": phase_model(p),
        "reference": PAPER_REFERENCE,
        "duration": 1.0,
        "true_params": p,
        "command": Command("square", 1.0, 0.5),
    }
    batch = simulate_sampled(SampledScenario(gains=gains, uncertainty=unc, **common), record=True)
    for i, (g, u) in enumerate(zip(gains, unc)):
        single = simulate_sampled(SampledScenario(gains=g, uncertainty=u, **common), record=True)
        assert batch.rms_tracking_error[i] == pytest.approx(float(single.rms_tracking_error), rel=1e-10)
        assert batch.max_abs_voltage[i] == pytest.approx(float(single.max_abs_voltage), rel=1e-10)
        np.testing.assert_allclose(batch.trajectories["u"][:, i], single.trajectories["u"], rtol=1e-9, atol=1e-12)


def test_mismatched_batch_lengths_are_refused():
    sc = SampledScenario(
        PAPER_PLANT, PAPER_REFERENCE, [Gains(1, 0.01, TS)] * 2, true_phase=PAPER_PLANT, uncertainty=[0.0, 0.1, 0.2]
    )
    with pytest.raises(ParameterError, match="differ in length"):
        simulate_sampled(sc)


def test_a_duration_shorter_than_one_sample_is_refused():
    with pytest.raises(ParameterError, match="at least one sample"):
        SampledScenario(PAPER_PLANT, PAPER_REFERENCE, Gains(1, 0.01, TS), duration=1e-4, true_phase=PAPER_PLANT)


def test_command_shapes():
    assert Command("step", 2.0)(0.0) == 2.0
    sq = Command("square", 1.5, 2.0)
    assert (sq(0.1), sq(1.1), sq(2.1)) == (1.5, -1.5, 1.5)
    assert Command("sine", 1.0, 4.0)(1.0) == pytest.approx(1.0)
    with pytest.raises(ParameterError, match=r"command shape 'ramp' is not one of \['step', 'square', 'sine'\]"):
        Command("ramp")
