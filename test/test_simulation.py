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


@pytest.mark.slow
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
    assert (Command("ramp", 0.5)(0.0), Command("ramp", 0.5)(3.0)) == (0.0, 1.5)  # a rate: 0.5 per second
    with pytest.raises(
        ParameterError, match=r"command shape 'pulse' is not one of \['step', 'square', 'sine', 'ramp'\]"
    ):
        Command("pulse")


# --------------------------------------------------------------------------- the single-run path

_SCENARIOS = {
    "paper case": {},
    "saturating, back-calculation": {"gains": Gains(50.0, 0.002, TS)},
    "saturating, conditional": {"gains": Gains(50.0, 0.002, TS), "anti_windup": "conditional"},
    "saturating, integral": {"gains": Gains(50.0, 0.002, TS), "anti_windup": "integral"},
    "saturating, none": {"gains": Gains(50.0, 0.002, TS), "anti_windup": "none"},
    "two samples of delay": {"delay_steps": 2},
    "gain change": {"gain_changes": ((0.7, Gains(20.0, 0.005, TS)),)},
    "without the UDE": {"use_ude": False},
    "unlimited controller": {"limited_controller": False, "gains": Gains(50.0, 0.002, TS)},
    "square set-point, unit-DC model": {"command": Command("square", 0.5, 0.8), "reference": "unit_dc"},
    "ramp set-point, unit-DC model": {"command": Command("ramp", 0.3), "reference": "unit_dc"},
    "phase-variable plant": {"true_params": None, "true_phase": PAPER_PLANT, "nominal": PAPER_PLANT},
    "no quantisation": {"counts_per_rev": None},
    "from a deflected arm": {"x0": (0.1, 0.05, 0.0, 0.0)},
}


@pytest.mark.slow
@pytest.mark.parametrize("changes", list(_SCENARIOS.values()), ids=list(_SCENARIOS))
def test_the_single_run_path_gives_the_batch_paths_trajectory_to_1e_12(changes):
    from flexjoint_ros.core.model import reference_preset

    p = QuanserParams()
    kw = {"nominal": phase_model(p), "reference": PAPER_REFERENCE, "duration": 1.5, "true_params": p, **changes}
    if isinstance(kw["reference"], str):
        kw["reference"] = reference_preset(kw["reference"])
    g = kw.pop("gains", Gains(5.0, 0.01, TS))
    single = simulate_sampled(SampledScenario(gains=g, uncertainty=0.4, **kw), record=True)
    batch = simulate_sampled(SampledScenario(gains=[g], uncertainty=[0.4], **kw), record=True)
    for key, ref in batch.trajectories.items():
        got = single.trajectories[key]
        ref = ref[:, 0] if ref.ndim > 1 and ref.shape[1] == 1 else ref.reshape(got.shape)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(np.max(np.abs(ref)), 1.0), err_msg=key)
    # The metrics to 1e-12 of the scale of what they come from (e = y - y_m loses digits).
    for name, key in (("rms_tracking_error", "y"), ("max_abs_tracking_error", "y"), ("max_abs_sigma", "sigma"),
                      ("max_abs_voltage", "u")):  # fmt: skip
        scale = 1e-12 * np.max(np.abs(batch.trajectories[key]))
        assert float(getattr(single, name)) == pytest.approx(float(getattr(batch, name)[0]), rel=0, abs=scale), name
    assert float(single.time_at_limit) == float(batch.time_at_limit[0])


def test_the_reference_trajectory_in_blocks_equals_the_step_by_step_recursion():
    from flexjoint_ros.core.controller import discretize_zoh
    from flexjoint_ros.core.scalar import reference_response

    Ad, Bd = discretize_zoh(PAPER_REFERENCE.A, PAPER_REFERENCE.B, TS)
    u = Command("sine", 1.0, 0.37).samples(1000, TS)  # 1000 = 15 blocks and a partial one
    x = np.array([0.1, -0.2, 0.3, -0.4])
    expect = []
    for ui in u:
        expect.append(x)
        x = Ad @ x + Bd * ui
    np.testing.assert_allclose(reference_response(Ad, Bd, np.array([0.1, -0.2, 0.3, -0.4]), u), expect, atol=1e-13)


def test_command_samples_equal_the_command_at_each_sample():
    for c in (Command("step", 2.0), Command("square", 1.5, 0.3), Command("sine", 0.7, 0.25), Command("ramp", 0.4)):
        np.testing.assert_allclose(c.samples(1000, TS), [c(i * TS) for i in range(1000)], rtol=0, atol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize(("k", "tau"), [(1.0, 0.01), (5.0, 0.01), (1.0, 0.001), (5.0, 0.001)])
def test_the_sampled_loop_converges_to_the_exact_continuous_solution_at_first_order(k, tau):
    # The paper's four cases (40 % uncertainty, 2 sin t, unit step, 10 s). The sampled plant
    # takes the disturbance through its own (perturbed) b, the paper's through the nominal b:
    # 2 / 1.4 through 1.4 b4 is the same input. Forward Euler and the ZOH are first order.
    from flexjoint_ros.core.continuous import simulate_exact
    from flexjoint_ros.core.plant import Disturbance

    exact_loop = paper_loop(k, tau)
    sample_times = np.array([tau / 4, tau / 8, tau / 16])
    traj_err, u_err, rms_err, max_u_err = [], [], [], []
    for ts in sample_times:
        sc = SampledScenario(
            PAPER_PLANT,
            PAPER_REFERENCE,
            Gains(k, tau, ts),
            true_phase=PAPER_PLANT,
            uncertainty=0.4,
            voltage_limit=None,
            disturbance=Disturbance(2.0 / 1.4, 1.0 / (2.0 * np.pi)),
        )
        run = simulate_sampled(sc, record=True)
        exact = simulate_exact(exact_loop, duration=sc.duration - ts, dt_out=ts)  # the same sample instants
        tr, e_exact = run.trajectories, exact.tracking_error
        assert len(tr["y"]) == len(e_exact)
        traj_err.append(np.max(np.abs(tr["y"] - tr["y_m"] - e_exact)) / np.max(np.abs(e_exact)))
        u_err.append(np.max(np.abs(tr["u"] - exact.u)))
        rms = exact.metrics()
        rms_err.append(abs(float(run.rms_tracking_error) / rms["rms_tracking_error"] - 1.0))
        max_u_err.append(abs(float(run.max_abs_voltage) / rms["max_abs_voltage"] - 1.0))
    for name, err in (("tracking error", traj_err), ("voltage", u_err)):
        slope = np.polyfit(np.log(sample_times), np.log(err), 1)[0]
        assert np.all(np.diff(err) < 0), (name, err)
        assert 0.9 < slope < 1.8, (name, slope, err)  # first order, approached from above
    # the paper's figures of merit: within 0.1 % of the exact ones at Ts = tau / 16
    assert rms_err[-1] < 1e-3 and max_u_err[-1] < 1e-3, (rms_err, max_u_err)
