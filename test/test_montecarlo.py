"""Monte Carlo and sweep studies: the draws, the per-run rig, and the same answer wherever it runs."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from flexjoint_ros.app.cli import main as cli
from flexjoint_ros.app.cluster import Execution, run_study
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import QuanserParams, phase_model, reference_preset
from flexjoint_ros.core.montecarlo import BLOCK, METRICS, MonteCarloStudy, SweepStudy
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.errors import ClusterError, ConfigError, ParameterError

SPEC = {
    "seed": 7,
    "parameters": {
        "Ks": {"dist": "uniform", "rel": 0.2},
        "Jarm": {"dist": "normal", "rel": 0.1},
        "Beq": {"dist": "uniform", "rel": 0.5},
        "amplifier_gain": {"dist": "uniform", "rel": 0.05},
        "disturbance_amplitude": {"dist": "uniform", "abs": 1.0},
        "disturbance_frequency_hz": {"dist": "uniform", "rel": 0.5},
        "encoder_offset_theta": {"dist": "uniform", "abs": 0.003},
        "encoder_offset_alpha": {"dist": "normal", "abs": 0.0005},
        "delay_steps": {"dist": "integers", "low": 0, "high": 2},
    },
}


def study(runs: int = 24, duration: float = 0.3, **spec: object) -> MonteCarloStudy:
    return MonteCarloStudy.from_spec({**SPEC, **spec}, runs=runs, duration=duration)


def equal_tables(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k  # to the bit


# --------------------------------------------------------------------------- draws


def test_a_runs_draws_depend_on_the_seed_and_its_index_only():
    st = study(runs=3 * BLOCK)
    whole = st.draw(0, 3 * BLOCK)
    part = st.draw(BLOCK - 5, 2 * BLOCK + 7)  # across two block edges
    for name, values in part.items():
        assert np.array_equal(values, whole[name][BLOCK - 5 : 2 * BLOCK + 7]), name
    other = replace(st, seed=8).draw(0, 10)
    assert not np.array_equal(other["Ks"], whole["Ks"][:10])
    # and no block of runs repeats another's rigs
    for name, values in whole.items():
        blocks = values.reshape(3, BLOCK)
        for i in range(3):
            for j in range(i):
                assert not np.array_equal(blocks[i], blocks[j]), (name, i, j)


def test_adding_a_parameter_to_the_spec_leaves_the_others_draws_alone():
    few = MonteCarloStudy.from_spec({"seed": 7, "parameters": {"Ks": {"dist": "uniform", "rel": 0.2}}}, runs=50)
    assert np.array_equal(few.draw(0, 50)["Ks"], study(runs=50).draw(0, 50)["Ks"])


def test_uniform_normal_and_integer_draws_follow_their_stated_distributions():
    d = study(runs=20000).draw(0, 20000)
    ks = d["Ks"]
    assert 1.248 * 0.8 <= ks.min() < 1.248 * 0.805 and 1.248 * 1.195 < ks.max() <= 1.248 * 1.2
    assert np.mean(ks) == pytest.approx(1.248, rel=0.005)
    assert np.std(ks) == pytest.approx(1.248 * 0.2 / math.sqrt(3), rel=0.02)  # uniform: half-width / sqrt 3
    jarm = d["Jarm"]
    assert np.std(jarm) == pytest.approx(0.00352 * 0.1, rel=0.03)
    assert np.abs(jarm - 0.00352).max() <= 3 * 0.00352 * 0.1 + 1e-15  # clipped at 3 sd
    counts = np.bincount(d["delay_steps"].astype(int))
    assert len(counts) == 3 and np.all(np.abs(counts / 20000 - 1 / 3) < 0.015)


@pytest.mark.parametrize(
    ("parameters", "match"),
    [
        ({"Kss": {"dist": "uniform", "rel": 0.1}}, r"unknown parameter 'Kss'; known: \['Barm', 'Beq'"),
        ({"Ks": {"dist": "uniform", "rel": 1.2}}, r"parameter Ks: draws reach -0.2\d+, which is not > 0"),
        ({"Ks": {"dist": "normal", "rel": 0.4}}, r"parameter Ks: draws reach .*not > 0 \(narrow the spread\)"),
        ({"eta_m": {"dist": "uniform", "rel": 0.5}}, r"eta_m: draws reach 1.035, and an efficiency is <= 1"),
        ({"Ks": {"dist": "lognormal", "rel": 0.1}}, r"Ks: dist must be one of \['uniform', 'normal'\]"),
        ({"delay_steps": {"dist": "uniform", "abs": 1}}, r"delay_steps: dist must be one of \['integers'\]"),
        ({"delay_steps": {"dist": "integers", "low": 2, "high": 1}}, r"need 0 <= low <= high"),
        ({"encoder_offset_theta": {"rel": 0.1}}, r"its nominal is 0, so give abs, not rel"),
        ({"Ks": {"rel": 0.1, "abs": 0.1}}, r"give exactly one of rel .* or abs"),
        ({"Ks": {"rel": "a lot"}}, r"Ks: rel must be a finite number, got 'a lot'"),
        ({"Ks": {"rel": 0.1, "sd": 2}}, r"Ks: unknown key\(s\) \['sd'\]"),
        ({"Ks": 0.1}, r"Ks: give a mapping such as"),
    ],
)
def test_a_bad_spec_is_refused_with_the_parameter_and_the_rule_named(parameters, match):
    with pytest.raises(ParameterError, match=match):
        MonteCarloStudy.from_spec({"parameters": parameters})


@pytest.mark.parametrize(
    ("loop", "match"),
    [
        ({"command": {"shap": "step"}}, r"loop: command: unknown key\(s\) \['shap'\]"),
        ({"command": "step"}, r"loop: command must be a mapping such as"),
        ({"duration": -1}, r"loop: duration must be finite and at least one sample"),
        ({"cutoffs_hz": [100.0]}, r"loop: cutoffs_hz must be two positive frequencies"),
        ({"voltage_limit": -1.0}, r"voltage_limit must be > 0 V, got -1.0"),
        ({"counts_per_rev": 3}, r"counts_per_rev must be an integer >= 4, got 3"),
        ({"law": "pid"}, r"law='pid' is not one of"),
        ({"kk": 5.0}, r"unknown loop key\(s\) \['kk'\]"),
    ],
)
def test_a_bad_loop_in_the_spec_is_refused_before_any_run(loop, match):
    with pytest.raises(ParameterError, match=match):
        MonteCarloStudy.from_spec({"loop": loop}, runs=2)


def test_a_hostile_spec_file_is_refused_in_one_line_with_exit_code_2(tmp_path, capsys):
    deep = tmp_path / "deep.yaml"
    deep.write_text("parameters: " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert cli(["montecarlo", "--spec", str(deep), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nesting deeper than 32 levels" in err, err
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['run'\]|no such Monte Carlo spec"):
        from flexjoint_ros.app.montecarlo import load_spec

        load_spec(tmp_path / "missing.yaml")


# --------------------------------------------------------------------------- the per-run rig


def test_a_varied_run_equals_the_same_rig_simulated_alone():
    """Each run of a batch with its own rig, disturbance and delay equals that run
    as a single scenario, which goes through the single-run path (core/scalar.py)."""
    # SPEC's rig, disturbance and delay (the single-run path has no amplifier gain or encoder
    # offset: those have tests of their own below), and the paper's uncertainty
    alone_has = {k: v for k, v in SPEC["parameters"].items() if not k.startswith(("amplifier", "encoder"))}
    spec = {"seed": 3, "parameters": {**alone_has, "uncertainty": {"dist": "uniform", "abs": 0.3}}}
    st = MonteCarloStudy.from_spec(spec, runs=6, duration=1.0)
    out = st.run_chunk(0, 6)
    assert set(out["delay_steps"]) == {0.0, 1.0, 2.0}
    for i in range(6):
        rig = replace(QuanserParams(), Ks=out["Ks"][i], Jarm=out["Jarm"][i], Beq=out["Beq"][i])
        alone = SampledScenario(
            nominal=phase_model(QuanserParams()),
            reference=reference_preset("unit_dc"),
            gains=Gains(5.0, 0.01, 1e-3),
            duration=1.0,
            true_params=rig,
            command=Command("square", 0.35, 5.0),
            disturbance=Disturbance(out["disturbance_amplitude"][i], out["disturbance_frequency_hz"][i]),
            delay_steps=int(out["delay_steps"][i]),
            uncertainty=float(out["uncertainty"][i]),
        )
        r = simulate_sampled(alone)
        assert out["rms_tracking_error"][i] == pytest.approx(float(r.rms_tracking_error), rel=1e-11, abs=1e-15)
        assert out["max_abs_voltage"][i] == pytest.approx(float(r.max_abs_voltage), rel=1e-11)
        assert out["final_max_abs_tracking_error"][i] == pytest.approx(float(r.final_max_abs_tracking_error), rel=1e-11)


@pytest.mark.slow
def test_an_amplifier_gain_is_the_rig_with_kt_times_g_and_km_over_g():
    """F2 = eta Kt Kg / (Jeq Rm) scales with Kt, F1 keeps Kt Km: the same plant as a
    gain g on the command, when the disturbance (through B as well) is divided by g."""
    g = 1.08
    loop = {"duration": 1.0, "voltage_limit": None}
    amp = MonteCarloStudy.from_spec(
        {"parameters": {"amplifier_gain": {"nominal": g, "abs": 0.0}}, "loop": loop}, runs=1
    ).run_chunk(0, 1)
    p = QuanserParams()
    rig = MonteCarloStudy.from_spec(
        {
            "parameters": {
                "Kt": {"nominal": p.Kt * g, "abs": 0.0},
                "Km": {"nominal": p.Km / g, "abs": 0.0},
                "disturbance_amplitude": {"nominal": 2.0 / g, "abs": 0.0},
            },
            "loop": loop,
        },
        runs=1,
    ).run_chunk(0, 1)
    plain = MonteCarloStudy.from_spec({"loop": loop}, runs=1).run_chunk(0, 1)
    assert amp["rms_tracking_error"][0] == pytest.approx(rig["rms_tracking_error"][0], rel=1e-9)
    assert amp["max_abs_voltage"][0] == pytest.approx(g * rig["max_abs_voltage"][0], rel=1e-9)
    assert abs(amp["max_abs_voltage"][0] - plain["max_abs_voltage"][0]) > 1e-3  # the gain did act


def test_an_encoder_offset_on_theta_is_the_rig_started_at_the_offset():
    """theta does not enter the dynamics (A's first column is 0), so reading theta + d
    is the rig started at theta = d read exactly, with its tip d higher."""
    d = 0.004
    loop = {"duration": 1.0, "counts_per_rev": None}
    st = MonteCarloStudy.from_spec({"parameters": {"encoder_offset_theta": {"nominal": d, "abs": 0.0}}, "loop": loop})
    _, res = st.rerun([0])
    y_offset = res.trajectories["y"][:, 0]
    shifted = SampledScenario(
        nominal=phase_model(QuanserParams()),
        reference=reference_preset("unit_dc"),
        gains=Gains(5.0, 0.01, 1e-3),
        duration=1.0,
        true_params=QuanserParams(),
        command=Command("square", 0.35, 5.0),
        counts_per_rev=None,
        x0=(d, 0.0, 0.0, 0.0),
    )
    y_shift = simulate_sampled(shifted, record=True).trajectories["y"]
    assert np.max(np.abs(y_offset - (y_shift - d))) < 1e-9
    assert np.max(np.abs(y_offset - y_shift)) == pytest.approx(d, rel=1e-6)


# --------------------------------------------------------------------------- where it runs


@pytest.mark.slow
def test_chunks_of_any_size_give_every_run_the_same_result_to_the_bit():
    st = study(runs=23)
    whole = run_study(st, Execution(workers=0, chunk_size=23), progress=False)
    for chunk in (1, 2, 7):
        equal_tables(run_study(st, Execution(workers=0, chunk_size=chunk), progress=False), whole)
    assert set(whole) == {"run", *st.parameter_names, *METRICS}
    assert np.all(np.isfinite(whole["rms_tracking_error"]))


@pytest.mark.slow
def test_the_worst_runs_simulated_again_have_the_tables_metrics_to_the_bit():
    st = study(runs=16)
    table = run_study(st, Execution(workers=0, chunk_size=5), progress=False)
    worst = [int(i) for i in np.argsort(table["rms_tracking_error"])[::-1][:3]]
    _, res = st.rerun(worst)
    assert np.array_equal(res.rms_tracking_error, table["rms_tracking_error"][worst])
    assert res.trajectories["y"].shape == (300, 3)


@pytest.mark.slow
@pytest.mark.dask
def test_one_worker_two_workers_and_this_process_agree_to_the_bit():
    st = study(runs=30)
    here = run_study(st, Execution(workers=0), progress=False)
    one = run_study(st, Execution(workers=1, chunk_size=4), progress=False)
    two = run_study(st, Execution(workers=2, chunk_size=7), progress=False)
    equal_tables(one, here)
    equal_tables(two, here)


@dataclass(frozen=True)
class KillsItsWorker:
    """A study whose chunk starting at ``victim`` kills the worker process the first time."""

    inner: MonteCarloStudy
    marker: str
    victim: int

    @property
    def runs(self) -> int:
        return self.inner.runs

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.inner.parameter_names

    def run_chunk(self, start: int, stop: int) -> dict:
        if start == self.victim and not os.path.exists(self.marker):
            Path(self.marker).write_text(str(os.getpid()))
            os._exit(1)  # the worker dies mid-chunk, as a killed or crashed node would
        return self.inner.run_chunk(start, stop)


@pytest.mark.slow
@pytest.mark.dask
def test_a_worker_that_dies_mid_study_loses_nothing(tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers do not import the tests
    st = study(runs=24)
    marker = tmp_path / "killed"
    killer = KillsItsWorker(st, str(marker), victim=8)
    table = run_study(killer, Execution(workers=2, chunk_size=4), progress=False)
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # a worker process died
    equal_tables(table, run_study(st, Execution(workers=0), progress=False))


@pytest.fixture
def scheduler(tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes started as a user would, on this host."""
    dask = shutil.which("dask", path=os.path.dirname(sys.executable))
    assert dask, "the dask command comes with distributed, a dependency of the package"
    file = tmp_path / "scheduler.json"
    common = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "start_new_session": True}
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", file],
            **common,
        )
    ]
    try:
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, "dask scheduler exited"
            time.sleep(0.05)
        address = json.loads(file.read_text())["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"], **common
                )
            )
        from distributed import Client

        with Client(address, timeout="20s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        # each in a session of its own: the group goes at once, a worker's nanny with its worker
        for p in procs[::-1]:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for p in procs:
            p.wait(timeout=20)


@pytest.mark.slow
@pytest.mark.dask
def test_montecarlo_and_sweep_on_a_separately_started_scheduler_equal_this_process(tmp_path, scheduler, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text(json.dumps(SPEC))  # JSON is YAML
    common = ["--spec", str(spec), "--runs", "20", "--duration", "0.3", "--quiet", "--no-plots"]
    assert cli(["montecarlo", *common, "--out", str(tmp_path / "remote"), "--scheduler", scheduler]) == 0
    out = capsys.readouterr().out
    assert f"on the scheduler at {scheduler} (2 workers)" in out
    assert cli(["montecarlo", *common, "--out", str(tmp_path / "here"), "--workers", "0"]) == 0
    assert (tmp_path / "remote" / "runs.csv").read_bytes() == (tmp_path / "here" / "runs.csv").read_bytes()

    grid = ["--k", "2,5", "--tau", "0.005,0.01", "--uncertainty", "0,0.4", "--duration", "0.3", "--quiet"]
    assert cli(["sweep", *grid, "--out", str(tmp_path / "sr"), "--scheduler", scheduler, "--chunk-size", "3"]) == 0
    assert cli(["sweep", *grid, "--out", str(tmp_path / "sh"), "--workers", "0"]) == 0
    assert (tmp_path / "sr" / "sweep.csv").read_bytes() == (tmp_path / "sh" / "sweep.csv").read_bytes()
    assert json.loads((tmp_path / "sr" / "sweep.json").read_text()) == json.loads(
        (tmp_path / "sh" / "sweep.json").read_text()
    )


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_is_named(tmp_path):
    gone = Execution(scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)
    with pytest.raises(ClusterError, match=r"^no Dask scheduler answered at tcp://127.0.0.1:9: "):
        run_study(study(runs=4), gone, progress=False)


def test_study_options_out_of_range_are_refused_in_one_line_by_the_command(tmp_path, capsys):
    for bad, match in (
        (["--workers", "-1"], "--workers must be a whole number >= 0"),
        (["--chunk-size", "0"], "--chunk-size must be >= 1 run"),
        (["--scheduler", "localhost:8786"], "--scheduler takes an address such as tcp://host:8786"),
        (["--runs", "0"], "runs must be a whole number >= 1"),
    ):
        assert cli(["montecarlo", "--out", str(tmp_path / "o"), "--quiet", *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, err


# --------------------------------------------------------------------------- what it leaves


@pytest.mark.slow
def test_the_table_and_the_summary_agree_with_an_independent_reading_of_the_table(tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text(json.dumps(SPEC))
    args = ["montecarlo", "--spec", str(spec), "--runs", "40", "--duration", "0.5", "--workers", "0", "--quiet"]
    assert cli([*args, "--out", str(tmp_path / "o"), "--bound", "0.02", "--worst", "3"]) == 0
    with (tmp_path / "o" / "runs.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 40 and [int(r["run"]) for r in rows] == list(range(40))
    st = MonteCarloStudy.from_spec(SPEC, runs=40, duration=0.5)
    first = st.run_chunk(0, 40)
    for name in ("Ks", "delay_steps", "rms_tracking_error", "max_abs_voltage"):
        assert [float(r[name]) for r in rows] == list(first[name]), name  # written exactly (repr)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    rms = np.array([float(r["rms_tracking_error"]) for r in rows])
    assert summary["quantiles"]["rms_tracking_error"]["0.5"] == pytest.approx(float(np.median(rms)), rel=1e-12)
    assert summary["quantiles"]["rms_tracking_error"]["1"] == rms.max()
    assert summary["bound"]["runs_met"] == int(np.sum(rms <= 0.02))
    assert [w["run"] for w in summary["worst"]] == [int(i) for i in np.argsort(rms)[::-1][:3]]
    assert summary["worst"][0]["parameters"]["Ks"] == float(rows[summary["worst"][0]["run"]]["Ks"])
    assert summary["stable_fraction"] == np.mean([float(r["stable"]) for r in rows])
    for png in ("montecarlo_histograms.png", "montecarlo_worst.png"):
        assert (tmp_path / "o" / png).stat().st_size > 5000
    out = capsys.readouterr().out
    assert out.splitlines()[1].startswith("estimate: 40 runs in ")
    assert "40 runs in " in out and "worst: run " in out


@pytest.mark.slow
def test_a_dry_run_prints_its_estimate_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli(["montecarlo", "--runs", "1000000", "--workers", "2", "--dry-run", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "estimate: 1000000 runs in 1000 chunks of 1000, on a local Dask cluster of 2 worker processes" in text
    hours = text.split("about ")[1].split(" ")
    assert float(hours[0]) > 0 and hours[1] in ("h", "min", "s")
    assert not out.exists()


def test_the_shipped_spec_loads_and_draws_within_its_stated_spreads():
    from flexjoint_ros.app.montecarlo import default_spec_file, load_spec

    st = MonteCarloStudy.from_spec(load_spec(default_spec_file()), runs=2000)
    d = st.draw(0, 2000)
    assert np.all(np.abs(d["Ks"] / 1.248 - 1) <= 0.2 + 1e-12)
    assert set(np.unique(d["delay_steps"])) == {0.0, 1.0}
    assert st.loop.duration == 10.0 and st.runs == 2000


def test_a_sweep_study_is_the_grid_in_order():
    sw = SweepStudy(k=(2.0, 5.0), tau=(0.01,), uncertainty=(0.0, 0.4), duration=0.2)
    out = sw.run_chunk(1, 4)
    assert list(zip(out["k"], out["uncertainty"])) == [(2.0, 0.4), (5.0, 0.0), (5.0, 0.4)]


@pytest.mark.slow
def test_a_run_that_rings_up_is_unstable_and_one_with_a_steady_offset_is_not():
    """tau = 1 ms on the physical plant rings up from encoder noise into the limit; tau = 10 ms tracks."""
    sw = SweepStudy(k=(5.0,), tau=(0.001, 0.01), uncertainty=(0.6,), duration=2.0)
    out = sw.run_chunk(0, 2)
    assert list(out["stable"]) == [0.0, 1.0]
    assert out["final_max_abs_tracking_error"][0] > 2.0 and out["time_at_limit_s"][0] > 0.5
    # an alpha encoder offset of half a count leaves a steady error, bounded: stable
    st = MonteCarloStudy.from_spec(
        {"parameters": {"encoder_offset_alpha": {"nominal": 0.00077, "abs": 0.0}}, "loop": {"duration": 3.0}}, runs=1
    )
    one = st.run_chunk(0, 1)
    assert one["stable"][0] == 1.0 and 0.05 < one["final_max_abs_tracking_error"][0] < 0.5


def test_the_links_damping_is_drawn_from_a_stream_of_its_own_and_changes_no_other_draw():
    from flexjoint_ros.core.montecarlo import MonteCarloStudy

    base = {"Ks": {"dist": "uniform", "rel": 0.2}, "Rm": {"dist": "normal", "rel": 0.1}}
    plain = MonteCarloStudy.from_spec({"runs": 3000, "seed": 4, "parameters": base})
    damped = MonteCarloStudy.from_spec(
        {"runs": 3000, "seed": 4, "parameters": {**base, "Barm": {"dist": "uniform", "nominal": 0.004, "abs": 0.003}}}
    )
    a, b = plain.draw(0, 3000), damped.draw(0, 3000)
    for name in base:  # adding Barm to a spec leaves every other parameter's draws as they were, to the bit
        assert np.array_equal(a[name], b[name])
    assert b["Barm"].min() >= 0.001 and b["Barm"].max() <= 0.007
    assert abs(b["Barm"].mean() - 0.004) < 1e-4  # uniform on [0.001, 0.007]
    with pytest.raises(ParameterError, match=r"parameter Barm: draws reach -0.001 N m s/rad, which is < 0"):
        MonteCarloStudy.from_spec({"parameters": {"Barm": {"dist": "uniform", "nominal": 0.002, "abs": 0.003}}})


class _ClockedStudy:
    """A study whose chunks cost ``fixed + per_run * n`` seconds of a fake clock."""

    def __init__(self, runs: int, fixed: float, per_run: float, clock: list[float]) -> None:
        self.runs, self.fixed, self.per_run, self.clock = runs, fixed, per_run, clock

    def run_chunk(self, start: int, stop: int) -> dict:
        self.clock[0] += self.fixed + self.per_run * (stop - start)
        return {}


def test_the_estimate_reads_a_chunks_fixed_and_per_run_cost_off_two_chunks_and_counts_rounds(monkeypatch):
    """A chunk's fixed cost (its steps) does not shrink with the chunk; the estimate must not
    spread it over the runs. Written out: 1000 runs in chunks of 300 on 2 workers are the rounds
    (300, 300) and (300, 100), each as long as its longest chunk, at 10x the calibration's time."""
    from flexjoint_ros.app import cluster

    clock = [0.0]
    monkeypatch.setattr(cluster.time, "perf_counter", lambda: clock[0])
    short = _ClockedStudy(1000, fixed=0.05, per_run=0.0002, clock=clock)
    est = cluster.estimate(short, calibrate=short, duration_ratio=10.0, workers=2, chunk=300, after_runs=5)
    per_chunk = 10.0 * (0.05 + 0.0002 * 300)
    assert est["chunks"] == 4
    assert est["seconds_per_chunk"] == pytest.approx(per_chunk)
    assert est["runs_seconds"] == pytest.approx(2 * per_chunk)
    assert est["after_seconds"] == pytest.approx(10.0 * (0.05 + 0.0002 * 5))
    line = cluster.format_estimate(est, "on 2 workers", elapsed=1.5, rest=est["after_seconds"] + 2.0)
    assert f"about {1.5 + 2 * per_chunk + est['after_seconds'] + 2.0:.1f} s in all (1.5 s so far" in line
