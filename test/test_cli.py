from __future__ import annotations

import json

import pytest

from flexjoint_ros.app.cli import main


@pytest.mark.slow
def test_sweep_writes_json_and_heatmap_for_a_small_grid(tmp_path, capsys):
    rc = main(
        [
            "sweep",
            "--out",
            str(tmp_path),
            "--k",
            "1,5",
            "--tau",
            "0.002,0.01",
            "--uncertainty",
            "0,0.4",
            "--duration",
            "1",
            "--quiet",
        ]
    )
    assert rc == 0
    report = json.loads((tmp_path / "sweep.json").read_text())
    assert len(report["runs"]) == 8
    assert {(r["k"], r["tau"], r["uncertainty"]) for r in report["runs"]} == {
        (k, t, u) for k in (1.0, 5.0) for t in (0.002, 0.01) for u in (0.0, 0.4)
    }
    # each cell is the single run of its scenario, as the single-run path (core/scalar.py) computes it
    # apart from the batch: the settings the report states, one cell at a time
    import math

    from flexjoint_ros.core.command import Command
    from flexjoint_ros.core.controller import Gains
    from flexjoint_ros.core.model import PAPER_REFERENCE, QuanserParams, phase_model
    from flexjoint_ros.core.plant import Disturbance
    from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled

    assert report["settings"]["reference"] == "paper" and report["settings"]["counts_per_rev"] == 4096
    p = QuanserParams()
    for r in report["runs"]:
        one = SampledScenario(
            phase_model(p), PAPER_REFERENCE, Gains(r["k"], r["tau"], 1e-3), duration=1.0, true_params=p,
            uncertainty=r["uncertainty"], disturbance=Disturbance(2.0, 1 / (2 * math.pi)), command=Command(),
        )  # fmt: skip
        res = simulate_sampled(one)
        assert r["rms_tracking_error"] == pytest.approx(float(res.rms_tracking_error), rel=1e-9), r
        assert r["max_abs_voltage"] == pytest.approx(float(res.max_abs_voltage), rel=1e-9), r
        assert r["time_at_limit_s"] == pytest.approx(float(res.time_at_limit), abs=1e-12), r
    assert (tmp_path / "sweep.png").stat().st_size > 1000
    assert "8 runs" in capsys.readouterr().out


def test_sweep_refuses_tau_below_the_sample_time_without_a_traceback(tmp_path, capsys):
    rc = main(["sweep", "--out", str(tmp_path), "--tau", "0.0005", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "tau=0.0005 s is below the sample time Ts=0.001 s" in err
    assert "Traceback" not in err
    assert not (tmp_path / "sweep.json").exists()
