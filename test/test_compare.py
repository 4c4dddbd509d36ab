"""``flexjoint compare``: every law on every scenario, each row an independent run of its scenario."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flexjoint_ros.app.cli import main
from flexjoint_ros.app.compare import AMPLITUDE, PERIOD
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import UNIT_DC_REFERENCE, QuanserParams, phase_model
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled


def test_compare_writes_every_law_on_every_scenario_and_prints_the_same_table_twice(tmp_path, capsys):
    assert main(["compare", "--out", str(tmp_path / "a")]) == 0
    first = capsys.readouterr().out
    report = json.loads((tmp_path / "a" / "compare.json").read_text())
    keys = [(r["set_point"], r["law"], r["uncertainty"], r["disturbance"], r["delay_samples"]) for r in report["runs"]]
    assert sorted(keys) == sorted(
        (sp, law, u, d, n)
        for sp in ("square", "ramp")
        for law in ("ude_smc", "smc", "state_feedback")
        for u in (0.0, 0.2, 0.4)
        for d in (True, False)
        for n in ((0, 1) if sp == "square" else (0,))
    )
    for name in ("compare_trajectories.png", "compare_rms.png"):
        assert (tmp_path / "a" / name).stat().st_size > 10_000
    assert main(["compare", "--out", str(tmp_path / "b"), "--no-plots"]) == 0
    assert capsys.readouterr().out.split("wrote")[0] == first.split("wrote")[0]  # to the last printed digit
    # each row from the scenario it names, run here on its own, and its figures of merit recomputed
    p = QuanserParams()
    for r in report["runs"][::7]:
        square = r["set_point"] == "square"
        command = Command("square", AMPLITUDE, PERIOD) if square else Command("ramp", 160 / 560)
        sc = SampledScenario(
            phase_model(p), UNIT_DC_REFERENCE, Gains(5.0, 0.01, 1e-3), duration=8.0, true_params=p,
            uncertainty=r["uncertainty"], disturbance=Disturbance(2.0 if r["disturbance"] else 0.0, 1 / (2 * math.pi)),
            delay_steps=r["delay_samples"], command=command, law=r["law"],
        )  # fmt: skip
        tr = simulate_sampled(sc, record=True).trajectories
        t = np.arange(len(tr["y"])) * 1e-3
        if square:
            set_point = np.where((t % PERIOD) < PERIOD / 2, AMPLITUDE, -AMPLITUDE)
        else:
            set_point = 160 / 560 * t
        e = tr["y"] - set_point
        assert r["rms_error_rad"] == pytest.approx(float(np.sqrt(np.mean(e**2))), rel=1e-12)
        assert r["max_abs_voltage_v"] == pytest.approx(float(np.max(np.abs(tr["u"]))), rel=1e-12)
        assert r["energy_v2s"] == pytest.approx(float(np.sum(tr["u"] ** 2)) * 1e-3, rel=1e-9)
        if square:
            peak = np.max(tr["y"][t < PERIOD / 2])
            assert r["overshoot_pct"] == pytest.approx(100 * max(0.0, peak - AMPLITUDE) / AMPLITUDE, abs=1e-9)
        else:
            assert r["overshoot_pct"] is None and r["settling_time_s"] is None


def test_where_each_law_wins_is_what_the_readme_says(tmp_path):
    # the claims of the README's comparison, held to the report (they would go stale silently otherwise)
    from flexjoint_ros.app.compare import run_compare

    report = run_compare(tmp_path, plots=False)
    runs = {
        (r["law"], r["uncertainty"], r["disturbance"], r["delay_samples"]): r
        for r in report["runs"]
        if r["set_point"] == "square"
    }
    ramp = {(r["law"], r["uncertainty"], r["disturbance"]): r for r in report["runs"] if r["set_point"] == "ramp"}
    for u in (0.0, 0.2, 0.4):
        ude, smc, sf = (runs[(law, u, True, 0)] for law in ("ude_smc", "smc", "state_feedback"))
        # the disturbance: the UDE rejects it, the same law without it is carried away
        assert ude["rms_error_rad"] < 0.5 and smc["rms_error_rad"] > 5 * ude["rms_error_rad"]
        # the set-point: state feedback reaches it faster, at the limit at every edge
        assert sf["rms_error_rad"] < 0.5 * ude["rms_error_rad"] and sf["time_at_limit_s"] > 0.0
        assert ude["time_at_limit_s"] == 0.0
        # without the disturbance state feedback settles; with it, it overshoots by over 15 %
        assert runs[("state_feedback", u, False, 0)]["settling_time_s"] is not None
        assert sf["overshoot_pct"] > 15.0
        # the ramp: state feedback follows it closely, the sliding-mode law lags it by its model's lag
        assert ramp[("state_feedback", u, True)]["rms_error_rad"] < 0.3 * ramp[("ude_smc", u, True)]["rms_error_rad"]
        assert ramp[("smc", u, True)]["rms_error_rad"] > 5 * ramp[("ude_smc", u, True)]["rms_error_rad"]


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
