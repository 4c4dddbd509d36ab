"""``flexjoint compare``: every law on every scenario, each row an independent run of its scenario."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flexjoint_ros.app.cli import main
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import UNIT_DC_REFERENCE, QuanserParams, phase_model
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled

# The set-points written out here, not imported from the module under test: the courseware's
# +/-20 degrees with a 4 s period, and the paper's tip rate 160/560 rad/s.
AMP, PER, RAMP = math.radians(20.0), 4.0, 160.0 / 560.0
LAWS5 = ("ude_smc", "smc", "smc_bl", "state_feedback", "state_feedback_i")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """One comparison for the module's tests (it is the slow part), through the command line."""
    out = tmp_path_factory.mktemp("compare")
    assert main(["compare", "--out", str(out / "a"), "--no-plots"]) == 0
    return json.loads((out / "a" / "compare.json").read_text())


def _runs(report, family, set_point="square", delay=0):
    return {
        (r["law"], r["uncertainty"], r["disturbance"]): r
        for r in report["runs"]
        if (r["family"], r["set_point"], r["delay_samples"]) == (family, set_point, delay)
    }


@pytest.mark.slow
def test_compare_runs_every_law_on_every_case_of_both_families(report):
    keys = [
        (r["family"], r["set_point"], r["law"], r["uncertainty"], r["disturbance"], r["delay_samples"])
        for r in report["runs"]
    ]
    want = [
        (f, sp, law, u, d, n)
        for f in ("matched", "shipped")
        for law in LAWS5
        for sp, delays in (("square", (0, 1) if f == "matched" else (0,)), ("ramp", (0,)))
        for u in (0.0, 0.2, 0.4)
        for d in (True, False)
        for n in delays
    ]
    assert sorted(keys) == sorted(want)
    # state feedback has no reference model: its rows are the same run in both families
    for law in ("state_feedback", "state_feedback_i"):
        m, s = _runs(report, "matched"), _runs(report, "shipped")
        assert all(
            m[(law, u, d)] == {**s[(law, u, d)], "family": "matched"} for u in (0.0, 0.2, 0.4) for d in (True, False)
        )


@pytest.mark.slow
def test_each_row_is_its_scenario_run_on_its_own_with_its_figures_recomputed(report):
    from flexjoint_ros.core.model import unit_dc_reference

    p = QuanserParams()
    matched = unit_dc_reference([20.0, 0.6, 30.0, 40.0])
    rows = [r for r in report["runs"] if r["law"] in ("ude_smc", "smc_bl")][::9]
    assert rows
    for r in rows:
        square = r["set_point"] == "square"
        command = Command("square", AMP, PER) if square else Command("ramp", RAMP)
        sc = SampledScenario(
            phase_model(p), matched if r["family"] == "matched" else UNIT_DC_REFERENCE, Gains(5.0, 0.01, 1e-3),
            duration=8.0, true_params=p, uncertainty=r["uncertainty"],
            disturbance=Disturbance(2.0 if r["disturbance"] else 0.0, 1 / (2 * math.pi)),
            delay_steps=r["delay_samples"], command=command, law=r["law"],
        )  # fmt: skip
        tr = simulate_sampled(sc, record=True).trajectories
        t = np.arange(len(tr["y"])) * 1e-3
        set_point = np.where((t % PER) < PER / 2, AMP, -AMP) if square else RAMP * t
        e = tr["y"] - set_point
        assert r["rms_error_rad"] == pytest.approx(float(np.sqrt(np.mean(e**2))), rel=1e-12)
        assert r["target_rms_error_rad"] == pytest.approx(
            float(np.sqrt(np.mean((tr["y"] - tr["y_m"]) ** 2))), rel=1e-12
        )
        assert r["max_abs_voltage_v"] == pytest.approx(float(np.max(np.abs(tr["u"]))), rel=1e-12)
        if square:
            first = t < PER / 2
            peak = np.max(tr["y"][first])
            assert r["overshoot_pct"] == pytest.approx(100 * max(0.0, peak - AMP) / AMP, abs=1e-9)
            # settling: the last sample outside +/- 2 % of the step, by hand
            out = [i for i in range(int(first.sum())) if abs(e[i]) > 0.02 * AMP]
            want = None if out and out[-1] + 1 >= first.sum() else (0.0 if not out else (out[-1] + 1) * 1e-3)
            assert r["settling_time_s"] == (pytest.approx(want, abs=1e-12) if want is not None else None)
        else:
            assert r["overshoot_pct"] is None and r["settling_time_s"] is None
    # the disturbance's cost: the row's RMS minus its twin's without the disturbance
    for r in report["runs"][::5]:
        twin = next(
            q for q in report["runs"]
            if (q["family"], q["set_point"], q["law"], q["uncertainty"], q["delay_samples"], q["disturbance"])
            == (r["family"], r["set_point"], r["law"], r["uncertainty"], r["delay_samples"], False)
        )  # fmt: skip
        if r["disturbance"]:
            assert r["disturbance_cost_rad"] == pytest.approx(r["rms_error_rad"] - twin["rms_error_rad"], abs=1e-15)
        else:
            assert r["disturbance_cost_rad"] is None


@pytest.mark.slow
def test_aimed_at_the_same_closed_loop_every_law_follows_the_same_nominal_response(report):
    # the README: matched, no disturbance -> 0.140-0.143 rad, 5.6-6.4 %, 0.34-0.35 s, within 0.006 of the target
    for delay in (0, 1):
        m = _runs(report, "matched", delay=delay)
        for law in ("ude_smc", "smc", "smc_bl", "state_feedback"):
            for u in (0.0, 0.2, 0.4):
                r = m[(law, u, False)]
                assert 0.140 <= r["rms_error_rad"] <= 0.143, (law, u, delay, r["rms_error_rad"])
                assert 5.5 <= r["overshoot_pct"] <= 6.5 and 0.33 <= r["settling_time_s"] <= 0.36
                assert r["target_rms_error_rad"] < 0.006
    # and the targets are one response: the matched model's y_m is the state feedback's nominal closed loop
    from flexjoint_ros.app.compare import _Design

    d = _Design(QuanserParams(), (20.0, 0.6, 30.0, 40.0))
    r = Command("square", AMP, PER).samples(8000, 1e-3)
    sc = d.scenario("ude_smc", "matched", 0.0, False, 0, "square")
    y_m = simulate_sampled(sc, record=True).trajectories["y_m"]
    np.testing.assert_allclose(d.nominal_response("state_feedback", r), y_m, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_the_disturbance_costs_the_ude_nothing_and_state_feedback_its_set_point(report):
    for delay in (0, 1):
        m = _runs(report, "matched", delay=delay)
        for u in (0.0, 0.2, 0.4):
            ude, sf = m[("ude_smc", u, True)], m[("state_feedback", u, True)]
            assert ude["disturbance_cost_rad"] < 0.001 and 5.7 <= ude["overshoot_pct"] <= 6.2
            assert ude["settling_time_s"] <= 0.35
            assert sf["disturbance_cost_rad"] > 0.015 and sf["overshoot_pct"] > 20.0 and sf["settling_time_s"] is None
            # the standard fixes reject it too: the boundary layer, and integral action (which stays off the limit)
            assert m[("smc_bl", u, True)]["disturbance_cost_rad"] <= 0.0011
            sfi = m[("state_feedback_i", u, True)]
            assert sfi["disturbance_cost_rad"] < 0.001 and sfi["max_abs_voltage_v"] < 6.2
            assert sfi["time_at_limit_s"] == 0.0 and 0.17 <= sfi["rms_error_rad"] <= 0.172
            smc = m[("smc", u, True)]
            assert 7.5 <= smc["overshoot_pct"] <= 9.0 and 1.3 <= smc["settling_time_s"] <= 1.4


@pytest.mark.slow
def test_the_shipped_reference_model_costs_the_set_point_not_the_voltage(report):
    s = _runs(report, "shipped")
    for u in (0.0, 0.2, 0.4):
        ude, sf = s[("ude_smc", u, True)], s[("state_feedback", u, True)]
        assert 0.38 <= ude["rms_error_rad"] <= 0.40 and 0.14 <= sf["rms_error_rad"] <= 0.16
        assert s[("ude_smc", u, False)]["rms_error_rad"] <= 0.40
        assert ude["max_abs_voltage_v"] < 3.8 and ude["time_at_limit_s"] == 0.0
        # against its own target the error doubles with the disturbance
        assert (
            0.035 <= ude["target_rms_error_rad"] <= 0.038
            and 0.014 <= s[("ude_smc", u, False)]["target_rms_error_rad"] <= 0.018
        )
        assert s[("smc_bl", u, True)]["overshoot_pct"] > 35.0
        assert s[("smc", u, True)]["rms_error_rad"] > 3.5  # carried away


@pytest.mark.slow
def test_uncertainty_spreads_the_square_wave_by_at_most_two_millirad_where_no_law_runs_away(report):
    for family in ("matched", "shipped"):
        runs = _runs(report, family)
        for law in LAWS5:
            for d in (True, False):
                rms = [runs[(law, u, d)]["rms_error_rad"] for u in (0.0, 0.2, 0.4)]
                if max(rms) < 1.0:
                    assert max(rms) - min(rms) <= 0.002, (family, law, d, rms)


@pytest.mark.slow
def test_the_ramp_is_followed_by_the_matched_sliding_mode_laws_as_closely_as_by_state_feedback(report):
    ramp = _runs(report, "matched", "ramp")
    for u in (0.0, 0.2, 0.4):
        for law in ("ude_smc", "smc_bl"):
            assert ramp[(law, u, True)]["rms_error_rad"] < 0.034
        assert ramp[("state_feedback", u, False)]["rms_error_rad"] < 0.034
        assert ramp[("state_feedback", u, True)]["rms_error_rad"] > 0.055


@pytest.mark.slow
def test_compare_prints_the_matched_table_first_then_the_shipped_and_draws_its_figures(tmp_path, capsys):
    assert main(["compare", "--out", str(tmp_path), "--laws", "ude_smc,state_feedback"]) == 0
    out = capsys.readouterr().out
    assert out.index("matched: ") < out.index("shipped: ")
    from PIL import Image

    for name in ("compare_trajectories.png", "compare_rms.png"):
        with Image.open(tmp_path / name) as im:
            assert im.size[0] >= 900 and im.size[1] >= 300


@pytest.mark.slow
def test_the_courseware_rig_runs_on_its_own_numbers(tmp_path):
    from flexjoint_ros.app.compare import run_compare
    from flexjoint_ros.core.model import COURSEWARE_RIG

    rep = run_compare(tmp_path, plots=False, laws=["state_feedback"], rig="courseware")
    assert rep["settings"]["rig"] == "courseware"
    # its own K: placed on the courseware's numbers, not the paper's
    from flexjoint_ros.core.model import physical_state_space
    from flexjoint_ros.core.statefeedback import COURSEWARE_POLES, place_gain

    np.testing.assert_allclose(
        rep["settings"]["state_feedback_gain"],
        place_gain(*physical_state_space(COURSEWARE_RIG), COURSEWARE_POLES),
        rtol=1e-9,
    )
    assert COURSEWARE_RIG.Jarm == pytest.approx(0.064 * (11.75 * 0.0254) ** 2 / 3)  # the 64 g, 11.75 in arm


@pytest.mark.ros
@pytest.mark.slow
def test_through_the_nodes_state_feedback_equals_its_offline_run(tmp_path, capsys):
    assert main(["compare", "--out", str(tmp_path), "--laws", "state_feedback", "--ros", "--no-plots"]) == 0
    assert "through the nodes" in capsys.readouterr().out
    report = json.loads((tmp_path / "compare.json").read_text())
    (ros,) = report["ros"]
    assert ros["law"] == "state_feedback" and ros["samples"] == 8000
    assert ros["max_abs_tip_difference_to_offline_rad"] < 1e-9  # lockstep: the offline loop, sample for sample
    offline = next(
        r
        for r in report["runs"]
        if (r["set_point"], r["uncertainty"], r["disturbance"], r["delay_samples"]) == ("square", 0.4, True, 0)
    )
    assert ros["rms_error_rad"] == pytest.approx(offline["rms_error_rad"], rel=1e-8)
    assert (tmp_path / "ros_state_feedback" / "bag" / "metadata.yaml").exists()


def test_an_unknown_law_is_refused_before_anything_runs(tmp_path, capsys):
    assert main(["compare", "--out", str(tmp_path / "c"), "--laws", "ude_smc,pid"]) == 2
    assert "'pid' is not one of" in capsys.readouterr().err
    assert not (tmp_path / "c" / "compare.json").exists()
