from __future__ import annotations

import json

from flexjoint_ros.app.cli import main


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
    assert all(r["rms_tracking_error"] is not None and r["rms_tracking_error"] < 1.0 for r in report["runs"])
    assert (tmp_path / "sweep.png").stat().st_size > 1000
    assert "8 runs" in capsys.readouterr().out


def test_sweep_refuses_tau_below_the_sample_time_without_a_traceback(tmp_path, capsys):
    rc = main(["sweep", "--out", str(tmp_path), "--tau", "0.0005", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "tau=0.0005 s is below the sample time Ts=0.001 s" in err
    assert "Traceback" not in err
    assert not (tmp_path / "sweep.json").exists()
