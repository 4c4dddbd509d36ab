"""What the commands write, and what they say when they will not: no DDS, no nodes."""

from __future__ import annotations

import re

import numpy as np
import pytest

from flexjoint_ros.app import outdir
from flexjoint_ros.app.cli import main as cli
from flexjoint_ros.app.report import N_INTERNALS, format_summary, load_run, summarize
from flexjoint_ros.errors import OutputError
from flexjoint_ros.io.bag import BagWriter, typestore
from flexjoint_ros.runtime.controller import INTERNALS_LABELS

INTERNALS_TYPE = "std_msgs/msg/Float64MultiArray"


def _bag(path, rows: int = 300):
    """A closed bag with controller internals only (rows of N_INTERNALS), written with rosbags."""
    store = typestore()
    Array = store.types[INTERNALS_TYPE]
    Layout = store.types["std_msgs/msg/MultiArrayLayout"]
    data = np.zeros((rows, N_INTERNALS))
    data[:, 0] = np.arange(rows) * 1e-3
    data[:, 1] = np.sin(np.arange(rows) * 1e-2)
    with BagWriter(path) as bag:
        bag.add_topic("/controller/internals", INTERNALS_TYPE)
        for i in range(0, rows, 10):
            msg = Array(layout=Layout(dim=[], data_offset=0), data=data[i : i + 10].ravel())
            bag.write("/controller/internals", int(i * 1e6), store.serialize_cdr(msg, INTERNALS_TYPE))
    return path


def test_plot_of_a_bag_without_the_controller_topic_names_it_and_the_topics_it_has(tmp_path, capsys):
    """A bag of the measurement and the command only, as a recorder started without the controller
    writes it."""
    store = typestore()
    JointState, Float64 = store.types["sensor_msgs/msg/JointState"], store.types["std_msgs/msg/Float64"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/motor_voltage", "std_msgs/msg/Float64")
        for i in range(10):
            js = JointState(
                header=Header(stamp=Time(sec=100, nanosec=i * 1_000_000), frame_id=""),
                name=["servo", "arm"],
                position=np.array([i * 1e-3, -i * 2e-3]),
                velocity=np.array([], dtype=np.float64),
                effort=np.array([], dtype=np.float64),
            )
            bag.write("/joint_states", i * 1_000_000, store.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            u = store.serialize_cdr(Float64(data=0.5 * i), "std_msgs/msg/Float64")
            bag.write("/motor_voltage", i * 1_000_000, u)
    assert cli(["plot", str(tmp_path / "bag")]) == 2
    err = capsys.readouterr().err
    assert "no /controller/internals messages to plot (recorded topics: " in err, err
    assert "/joint_states" in err and "/motor_voltage" in err and "Traceback" not in err
    assert not (tmp_path / "bag_figures").exists() or not any((tmp_path / "bag_figures").iterdir())


def test_plot_of_a_directory_that_is_not_a_bag_says_so_and_does_not_send_to_recover(tmp_path, capsys):
    (tmp_path / "paper.json").write_text("{}")
    assert cli(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: not a bag (no metadata.yaml and no .mcap file)" in err
    assert "recover" not in err


def test_plot_of_a_run_directory_points_to_the_bag_inside(tmp_path, capsys):
    _bag(tmp_path / "bag")
    assert cli(["plot", str(tmp_path)]) == 2
    assert f"not a bag (no metadata.yaml and no .mcap file); the bag in it is {tmp_path / 'bag'}" in (
        capsys.readouterr().err
    )


@pytest.mark.slow
def test_plot_of_a_bags_mcap_file_writes_the_figures_beside_the_bag_not_inside(tmp_path, capsys):
    bag = _bag(tmp_path / "bag")
    (mcap,) = bag.glob("*.mcap")
    assert cli(["plot", str(mcap)]) == 0
    assert sorted(p.name for p in (tmp_path / "bag_figures").iterdir()) == ["control.png", "states.png", "tracking.png"]
    assert sorted(p.suffix for p in bag.iterdir()) == [".mcap", ".yaml"]  # nothing written into the bag


@pytest.mark.slow
def test_a_second_plot_refuses_the_figure_folder_unless_forced_and_keeps_other_files(tmp_path, capsys):
    bag = _bag(tmp_path / "bag")
    assert cli(["plot", str(bag)]) == 0
    notes = tmp_path / "bag_figures" / "notes.txt"
    notes.write_text("mine")
    assert cli(["plot", str(bag)]) == 2
    assert "flexjoint plot never overwrites a directory" in capsys.readouterr().err
    assert cli(["plot", str(bag), "--force"]) == 0
    assert notes.read_text() == "mine"  # --force replaces the figures only


def test_paper_refuses_a_non_empty_out_unless_forced(tmp_path, capsys):
    keep = tmp_path / "keep.txt"
    keep.write_text("mine")
    assert cli(["paper", "--out", str(tmp_path), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path} exists and is not empty; flexjoint paper never overwrites a directory" in err
    assert "--force" in err and not (tmp_path / "paper.json").exists()
    assert cli(["paper", "--out", str(tmp_path), "--no-plots", "--force"]) == 0
    assert (tmp_path / "paper.json").exists() and keep.read_text() == "mine"
    table = capsys.readouterr().out
    assert [line.split()[2] for line in table.splitlines() if line.startswith("without UDE")] == ["1", "5"]


def test_sweep_refuses_a_non_empty_out_before_it_computes(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text("{}")
    assert (
        cli(
            [
                "sweep",
                "--out",
                str(tmp_path),
                "--k",
                "5",
                "--tau",
                "0.01",
                "--uncertainty",
                "0",
                "--quiet",
                "--workers",
                "0",
            ]
        )
        == 2
    )
    assert "flexjoint sweep never overwrites a directory" in capsys.readouterr().err
    assert (tmp_path / "sweep.json").read_text() == "{}"


def test_default_directories_started_in_the_same_second_never_collide(tmp_path):
    made = {outdir.fresh(tmp_path, "run") for _ in range(5)}
    assert len(made) == 5 and all(p.is_dir() and not any(p.iterdir()) for p in made)


def test_an_out_that_is_a_file_is_refused_by_name(tmp_path):
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(OutputError, match=r"is a file, not a directory"):
        outdir.claim(f, ["x"], force=True, command="paper")


@pytest.mark.slow
def test_sweep_prints_best_and_worst_formatted_with_time_at_the_limit(tmp_path, capsys):
    args = ["sweep", "--out", str(tmp_path), "--k", "5,100", "--tau", "0.005", "--uncertainty", "0", "--quiet"]
    args += ["--duration", "2", "--workers", "0"]
    assert cli(args) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("2 runs; best RMS ")
    worst = line.split("; worst ")[1]
    value = worst.split(" ")[0]
    assert value == "diverged" or value == f"{float(value):.4g}", line  # 4 significant digits, not a raw float


def test_run_refuses_a_non_empty_out_before_anything_starts(tmp_path, capsys):
    (tmp_path / "summary.json").write_text("{}")
    assert cli(["run", "--out", str(tmp_path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path} exists and is not empty; flexjoint run never overwrites a directory" in err
    assert "bag, figures, logs, params.yaml, summary.json" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


@pytest.mark.parametrize(
    ("last_line", "expect"),
    [
        ('plant stopped: {"steps": 1000}', "ended after 1000 of its 3000 samples by the plant's own count"),
        ("plant stopped: not json", "ended after an unknown number of its 3000 samples"),
        (None, "ended after an unknown number of its 3000 samples"),
    ],
    ids=["short", "unreadable", "no log"],
)
def test_a_run_is_done_only_when_the_plants_own_log_counts_every_sample(tmp_path, last_line, expect):
    from flexjoint_ros.app.run import RunError, verify_done

    if last_line is not None:
        (tmp_path / "plant.log").write_text(f"[INFO] [plant]: ready\n[INFO] [plant]: {last_line}\n")
    with pytest.raises(RunError, match=re.escape(expect)):
        verify_done(tmp_path, 3000)
    (tmp_path / "plant.log").write_text('[INFO] [plant]: plant stopped: {"steps": 3000}\n')
    verify_done(tmp_path, 3000)  # every sample: done


def test_run_errors_name_the_run_command_even_with_a_command_option(tmp_path, capsys):
    assert cli(["run", "--out", str(tmp_path / "r"), "--command", "step", "--tau", "0.0001"]) == 2
    assert capsys.readouterr().err.startswith("flexjoint run: error: controller: tau=0.0001 s is outside its range")


@pytest.mark.parametrize("command", ["run", "paper", "sweep", "plot"])
def test_an_out_under_a_file_is_refused_in_one_line_by_every_command(tmp_path, capsys, command):
    blocker = tmp_path / "README.md"
    blocker.write_text("not a directory")
    args = {"run": ["--duration", "1"], "paper": ["--no-plots"], "sweep": [], "plot": []}[command]
    bag = [] if command != "plot" else [str(_bag(tmp_path / "bag"))]
    assert cli([command, *bag, "--out", str(blocker / "x"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"cannot use --out {blocker / 'x'}: {blocker} is a file, not a directory" in err


@pytest.mark.slow
def test_plot_of_a_bag_with_two_benches_asks_for_one_and_plots_the_one_named(tmp_path, capsys):
    store = typestore()
    Array = store.types[INTERNALS_TYPE]
    Layout = store.types["std_msgs/msg/MultiArrayLayout"]
    rows = np.zeros((100, N_INTERNALS))
    rows[:, 0] = np.arange(100) * 1e-3
    with BagWriter(tmp_path / "bag") as bag:
        for ns, u in (("/bench1", 1.0), ("/bench2", 2.0)):
            rows[:, 1] = u  # the commanded voltage tells the benches apart
            bag.add_topic(f"{ns}/controller/internals", INTERNALS_TYPE)
            msg = Array(layout=Layout(dim=[], data_offset=0), data=rows.ravel())
            bag.write(f"{ns}/controller/internals", 1, store.serialize_cdr(msg, INTERNALS_TYPE))
    assert cli(["plot", str(tmp_path / "bag")]) == 2
    err = capsys.readouterr().err
    assert "the bag holds 2 benches (['/bench1', '/bench2']); choose one with --namespace" in err
    assert cli(["plot", str(tmp_path / "bag"), "--namespace", "bench3"]) == 2
    assert "no /bench3/controller/internals messages to plot" in capsys.readouterr().err
    assert cli(["plot", str(tmp_path / "bag"), "--namespace", "/bench2"]) == 0
    assert re.search(r"max \|u\|\s+2 V commanded", capsys.readouterr().out)


def test_real_time_is_never_reported_held_without_the_plants_count():
    from flexjoint_ros.app.run import real_time_report

    held, warning = real_time_report({"on_time_fraction": 0.995, "samples_late": 5, "samples_skipped": 0}, 1000)
    assert held["held"] and warning is None
    late, warning = real_time_report({"on_time_fraction": 0.9, "samples_late": 100, "samples_skipped": 0}, 1000)
    assert not late["held"] and warning is not None and "90.0 % of 1000 samples on time" in warning
    unknown, warning = real_time_report({}, 1000)  # a plant that died before its counters were read
    assert not unknown["held"]
    assert warning == (
        "WARNING: real time not known: the plant reported no on-time count for its 1000 samples; "
        "results are not representative"
    )


def test_the_summary_counts_the_samples_applied_at_the_limit_and_none_short_of_it():
    from pathlib import Path

    from flexjoint_ros.app.report import I_STAMP, RunData, summarize

    n = 1000
    it = np.zeros((n, N_INTERNALS))
    it[:, I_STAMP] = 50.0 + np.arange(n) * 1e-3
    state = np.zeros((n, 7))
    state[:, 0] = it[:, I_STAMP]
    applied = np.full(n, 3.0)
    applied[100:137] = 10.0  # 37 samples at +limit, exactly
    applied[400:421] = -10.0  # 21 at -limit
    applied[600:615] = 9.99  # 15 just short of it
    state[:, 6] = applied
    s = summarize(RunData(Path("run/bag"), {}, it, state, [], {"voltage_limit": 10.0}))
    assert s["time_at_voltage_limit_s"] == pytest.approx((37 + 21) * 1e-3, rel=1e-9)


def test_topic_rates_are_in_simulated_time_with_the_wall_clocks_beside_them_after_an_unpaced_run(tmp_path, capsys):
    """A 1 kHz loop recorded 1.6 times faster than real time: every topic's rate is 1000 Hz in
    simulated time, the stamped ones by their stamps, /motor_voltage (no header) through the
    internals' receive times; the wall clock's 1600 Hz is printed beside them."""
    store = typestore()
    State = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Float64 = store.types["std_msgs/msg/Float64"]
    names = INTERNALS_LABELS.split(",")[1:]
    n, wall_per_sample_ns = 500, 625_000  # 1 ms of simulated time every 0.625 ms of wall time
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/controller/internals", "sensor_msgs/msg/JointState")
        bag.add_topic("/motor_voltage", "std_msgs/msg/Float64")
        for i in range(n):
            stamp = Time(sec=i // 1000, nanosec=(i % 1000) * 1_000_000)
            row = State(
                header=Header(stamp=stamp, frame_id=""),
                name=names,
                position=np.zeros(len(names)),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            wall = 5_000_000_000 + i * wall_per_sample_ns
            bag.write("/controller/internals", wall, store.serialize_cdr(row, "sensor_msgs/msg/JointState"))
            bag.write("/motor_voltage", wall + 1000, store.serialize_cdr(Float64(data=0.0), "std_msgs/msg/Float64"))
    topics = summarize(load_run(tmp_path / "bag"))["topics"]
    for topic in ("/controller/internals", "/motor_voltage"):
        assert topics[topic]["messages"] == n
        assert topics[topic]["rate_hz"] == pytest.approx(1000.0, rel=1e-5)  # the last voltage: 1 us past the last row
        assert topics[topic]["wall_rate_hz"] == pytest.approx(1600.0, rel=1e-6)
    assert cli(["plot", str(tmp_path / "bag")]) == 0
    out = capsys.readouterr().out
    assert re.search(r"rate \(Hz\)\s+wall \(Hz\)", out)
    assert re.search(r"/motor_voltage\s+500\s+1000\.0\s+1600\.0", out)


def test_a_paced_runs_rates_print_without_a_wall_clock_column():
    summary = {
        "bag": "b",
        "control_steps": 2,
        "duration_s": 1.0,
        "rms_tracking_error": 0.0,
        "tracking_error_source": "x",
        "max_abs_tracking_error": 0.0,
        "max_abs_voltage": 0.0,
        "max_abs_demand": 0.0,
        "time_at_voltage_limit_s": 0.0,
        "voltage_limit": 10.0,
        "gain_changes": [],
        "topics": {"/joint_states": {"messages": 1001, "rate_hz": 1000.0, "wall_rate_hz": 1000.4}},
    }
    text = format_summary(summary)
    assert "wall (Hz)" not in text
    assert re.search(r"/joint_states\s+1001\s+1000\.0$", text, re.M)
