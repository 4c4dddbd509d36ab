"""``flexjoint run`` end to end: the loop (composed, or --separate), the recorder, a bag, a summary."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosutil import cmdline, next_domain_id, nice, node_children

from flexjoint_ros.app.report import I_UM
from flexjoint_ros.core.sampled import simulate_sampled
from flexjoint_ros.io.bag import read_bag
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, offline_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FIELDS = {
    "rms_tracking_error",
    "max_abs_voltage",
    "achieved_control_rate_hz",
    "latency_p50_s",
    "latency_p99_s",
    "topics",
    "bag",
    "figures",
    "time_at_voltage_limit_s",
    "mode",
    "real_time",
    "cpu",
}


def _run(tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    return subprocess.run(
        [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(tmp_path / "run"), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _offline(duration: float, delay_steps: int, **controller) -> float:
    """The offline twin of the shipped configuration (schema defaults = config/flexjoint.yaml)."""
    cfg = ControllerConfig.from_params(controller)
    sc = offline_scenario(PlantConfig.from_params({}), cfg, duration=duration, delay_steps=delay_steps)
    return float(simulate_sampled(sc).rms_tracking_error)


def _check(tmp_path, proc, duration, *, figures: bool = True):
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= FIELDS
    # Every step the controller made and every sample the plant published is in the
    # bag (the batched topics, read back by an independent reader), and together
    # with the samples it caught up over and those it took late in a burst (stepped, no
    # command: a backlog's), the controller accounted for every sample.
    ctrl, plant = summary["controller"], summary["plant"]
    assert summary["control_steps"] == ctrl["steps"]
    assert ctrl["steps"] + ctrl["missed"] + ctrl["backlog_samples"] >= 0.95 * duration / 1e-3, ctrl
    state = read_bag(out / "bag")["/plant/state"]
    # one stamped JointState per sample, named by its columns (plottable by Foxglove and PlotJuggler)
    assert state.msgtype == "sensor_msgs/msg/JointState"
    assert len(state.msgs) == plant["samples_published"]
    assert list(state.msgs[0].name) == ["t", "theta", "alpha", "theta_dot", "alpha_dot", "voltage"]
    # the summary's max |u|: the largest command in the bag's internals, read back here
    internals = read_bag(out / "bag")["/controller/internals"].msgs
    u = [m.position[list(m.name).index("u")] for m in internals]
    assert summary["max_abs_voltage"] == max(abs(v) for v in u) and summary["max_abs_voltage"] > 0.1
    if figures:
        assert len(summary["figures"]) == 3 and all(os.path.getsize(p) > 1000 for p in summary["figures"])
    else:  # --no-plots (the figures' own tests are test_figures.py's; this saves a run 3-4 s here)
        assert summary["figures"] == [] and not (out / "figures").exists()
    assert "RMS tracking error" in proc.stdout
    return summary


def _tip_from_bag(bag) -> np.ndarray:
    """The true tip angle theta + alpha per sample, from plant/state (a JointState t,theta,alpha,... each)."""
    rows = np.array([m.position for m in read_bag(bag)["/plant/state"].msgs])
    return rows[:, 1] + rows[:, 2]


def _offline_tip(duration: float, **controller) -> np.ndarray:
    sc = offline_scenario(
        PlantConfig.from_params({}), ControllerConfig.from_params(controller), duration=duration, delay_steps=0
    )
    return simulate_sampled(sc, record=True).trajectories["y"]


def test_the_default_run_is_paced_lockstep_composed_equals_offline_and_is_healthy(tmp_path):
    proc = _run(tmp_path, "--duration", "3")
    summary = _check(tmp_path, proc, 3.0)
    assert summary["mode"] == "lockstep, paced at 1x real time" and summary["composed"] is True
    # one process for the bench (plant, controller, recorder), and Fast DDS's quick-start profile
    assert sorted(os.listdir(tmp_path / "run" / "logs")) == ["bench.log", "fastdds_profile.xml"]
    assert "plant, controller and recorder in one process" in proc.stdout and "WARNING" not in proc.stderr
    # simulated time never ran ahead of the wall clock (sample k no earlier than k Ts after sample 0)
    assert 0.3 < summary["real_time"]["real_time_factor"] <= 1.01, summary["real_time"]
    assert "reference unit_dc, u_m square 0.35, period 5 s" in proc.stdout
    # every sample the same as the offline simulation of the same scenario (an independent solution)
    np.testing.assert_allclose(_tip_from_bag(tmp_path / "run" / "bag"), _offline_tip(3.0), rtol=0, atol=1e-9)
    # The set-point: u_m is +-0.35 rad, and the model's tip angle y_m goes to both sides.
    data = read_bag(tmp_path / "run" / "bag")
    internals = data["/controller/internals"].msgs
    u_m = np.array([m.position[I_UM - 1] for m in internals])  # the stamp is the header's
    assert list(internals[0].name)[I_UM - 1] == "u_m" and set(np.round(u_m, 9)) == {0.35, -0.35}
    # each step stamped with the sample it answered: Ts apart on simulated time, exactly
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in internals])
    assert set(np.diff(stamps)) == {1_000_000}
    # the loop's own topics in their standard types, every message (Foxglove, PlotJuggler, ros2 bag)
    assert data["/joint_states"].msgtype == "sensor_msgs/msg/JointState"
    assert data["/motor_voltage"].msgtype == "std_msgs/msg/Float64"
    assert len(data["/joint_states"].msgs) == len(data["/motor_voltage"].msgs) == 3000
    assert list(data["/joint_states"].msgs[0].name) == ["servo", "arm"]
    # healthy is green: every status of every node on /diagnostics is OK (level 0)
    levels = {(st.name, st.level) for m in data["/diagnostics"].msgs for st in m.status}
    assert {name for name, _ in levels} == {"plant", "controller", "recorder"}
    assert {level for _, level in levels} == {0}, sorted(levels)


@pytest.mark.wallclock
def test_a_free_running_run_tracks_and_prints_its_on_time_share_beside_the_machines_floor(tmp_path):
    proc = _run(tmp_path, "--duration", "2", "--free-running", "--no-plots")
    summary = _check(tmp_path, proc, 2.0, figures=False)
    assert summary["mode"] == "free-running"
    assert summary["achieved_control_rate_hz"] > 500
    floor = summary["real_time"]["floor"]
    assert floor["deadlines"] == 1000 and 0.0 <= floor["on_time_fraction"] <= 1.0
    assert "the machine's floor (a sleeping loop, 1 s before the start)" in proc.stdout
    # Where the run held real time: the offline loop with one sample of transport delay, plus a margin
    # for a scheduler's hiccups and the encoder's half count. Where it did not, the filtered loop can
    # ring on the wall clock (2 ms of delay each way is enough, as
    # docs/explanation/real-time.md#late-messages-and-the-velocity-source measures), and the run must
    # say that its results are not representative.
    if summary["real_time"]["held"]:
        assert summary["rms_tracking_error"] <= 1.5 * _offline(2.0, 1) + math.pi / 4096
    else:
        assert "WARNING: real time not held" in proc.stderr and "results are not representative" in proc.stderr


def test_separate_processes_unpaced_run_the_papers_ramp_exactly_as_offline(tmp_path):
    paper = ("--reference", "paper", "--command", "step", "--amplitude", "1")
    proc = _run(tmp_path, "--duration", "2", "--separate", "--rtf", "0", "--record-loop", "--no-plots", *paper)
    summary = _check(tmp_path, proc, 2.0, figures=False)
    assert summary["mode"] == "lockstep, as fast as it can" and summary["composed"] is False
    assert sorted(os.listdir(tmp_path / "run" / "logs")) == [
        "controller.log",
        "fastdds_profile.xml",
        "plant.log",
        "recorder.log",
    ]
    assert summary["max_abs_voltage"] < 10.0  # deterministic: never at the limit
    assert summary["topics"]["/clock"]["messages"] == 2000
    data = read_bag(tmp_path / "run" / "bag")
    assert len(data["/motor_voltage"].msgs) == len(data["/joint_states"].msgs) == 2000
    # every command the bag holds reached the plant, and the summary says so (not 2 fewer)
    assert summary["plant"]["commands"] == len(data["/motor_voltage"].msgs)
    offline = _offline_tip(2.0, reference_model="paper", command_shape="step", command_amplitude=1.0)
    np.testing.assert_allclose(_tip_from_bag(tmp_path / "run" / "bag"), offline, rtol=0, atol=1e-9)


def test_a_node_that_cannot_start_fails_the_run_with_its_name_and_log(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text('recorder:\n  ros__parameters:\n    topics: ["bad topic name!"]\n')
    proc = _run(tmp_path, "--duration", "1", "--params-file", str(params))
    assert proc.returncode != 0
    assert "bench (plant, controller, recorder) exited during start-up" in proc.stderr  # the nodes it hosts
    assert "invalid topic" in proc.stderr


def test_a_composed_node_not_discovered_in_time_is_named_in_its_process_without_a_traceback(tmp_path):
    # (it was a KeyError: the recorder has no process of its own when composed)
    proc = _run(tmp_path, "--duration", "1", "--startup-timeout", "0.3", "--no-plots")
    assert proc.returncode == 2
    assert "flexjoint run: error: bench (recorder) was not discovered within 0.3 s" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_bad_params_file_stops_the_run_before_anything_starts(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text("controller:\n  ros__parameters:\n    tau: 0.0001\n")
    proc = _run(tmp_path, "--params-file", str(params))
    assert proc.returncode == 2
    assert f"{params}: controller: tau=0.0001 s is outside its range [0.005, 100] s at 1000 Hz" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()


def test_a_missing_params_file_is_named(tmp_path):
    proc = _run(tmp_path, "--params-file", str(tmp_path / "nope.yaml"))
    assert proc.returncode == 2
    assert "nope.yaml: no such parameters file" in proc.stderr


def test_a_stalled_plant_is_reported_as_real_time_not_held_and_strict_fails_the_run(tmp_path):
    """SIGSTOP the plant for 0.3 s mid-run: its skipped samples are counted, the run
    prints the warning, and --strict turns it into exit code 3."""
    import signal
    import time

    proc, out = _stepping_run(tmp_path, "--duration", "2.5", "--strict", "--free-running", "--separate", "--no-plots")
    params = str(out / "params.yaml")
    pid = next(
        int(d)
        for d in os.listdir("/proc")
        if d.isdigit() and b"plant_node" in cmdline(d) and params.encode() in cmdline(d)
    )
    time.sleep(1.0)  # let the loop run a while first
    os.kill(pid, signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(pid, signal.SIGCONT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 3, stdout + stderr
    assert "WARNING: real time not held" in stderr and "results are not representative" in stderr
    rt = json.loads((out / "summary.json").read_text())["real_time"]
    assert not rt["held"]
    assert rt["samples_skipped"] >= 250, rt  # 0.3 s at 1 kHz, caught up in one step
    assert rt["longest_skip_s"] >= 0.25, rt
    assert "real time" in stdout


def _stepping_run(tmp_path, *args: str, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, object]:
    """``flexjoint run`` started, returned once its plant has begun stepping."""
    import time

    env = env or dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), *args]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = (
        out
        / "logs"
        / ("plant.log" if "--separate" in args else "loop.log" if "--recorder-apart" in args else "bench.log")
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (log.exists() and "controller found: starting" in log.read_text()):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)  # polling a file another process writes: no ROS event to wait on
    return proc, out


def test_a_plant_killed_mid_run_ends_the_run_with_the_bag_closed_though_a_restarted_plant_publishes(tmp_path):
    """The plant SIGKILLed mid-run and a plant started by hand at once on the run's domain (a user
    restarting it): the run ends naming the dead plant, and the recorder's drain does not wait for the
    stranger to go quiet (it took 63 s with a 60 s drain; the drain is now 2 s at most)."""
    import signal
    import time

    from flexjoint_ros.io.bag import read_bag

    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    proc, out = _stepping_run(tmp_path, "--duration", "60", "--free-running", "--separate", "--no-plots", env=env)
    params = str(out / "params.yaml")
    plant = next(
        int(d)
        for d in os.listdir("/proc")
        if d.isdigit() and b"plant_node" in cmdline(d) and params.encode() in cmdline(d)
    )
    os.kill(plant, signal.SIGKILL)
    killed = time.monotonic()
    stranger = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_ros.nodes.plant_node", "--ros-args", "-p", "lockstep:=false"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        _, stderr = proc.communicate(timeout=120)
        took = time.monotonic() - killed
    finally:
        stranger.kill()
        stranger.wait()
    print(f"the run ended {took:.2f} s after the kill")
    assert proc.returncode == 2, stderr
    assert "plant died during the run" in stderr, stderr
    assert took < 20.0, took  # (4.7 s here: the nodes stop in turn, the drain at most 2 s; 63 s before)
    bag = read_bag(out / "bag", topics=["/joint_states"])  # closed: metadata.yaml written, readable
    assert len(bag["/joint_states"].msgs) > 0  # (how many came before the kill is the machine's pace)


def test_a_forged_done_on_the_runs_domain_does_not_end_the_run(tmp_path):
    """Another process on the run's own domain publishes a plant status with done
    on /diagnostics through the first second of stepping: the run takes progress
    only while its own three nodes are the publishers, so it goes on to its full duration."""
    import time

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.context import Context

    domain = next_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", "3", "--no-plots"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "logs" / "bench.log"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("forger", context=ctx)
        pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        done = [KeyValue(key="done", value="true"), KeyValue(key="t", value="3.0")]
        forged = DiagnosticArray(status=[DiagnosticStatus(name="plant", values=done)])
        started = None
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if started is None and log.exists() and "controller found: starting" in log.read_text():
                started = time.monotonic()
            if started is not None and time.monotonic() > started + 1.0:
                break  # the forger leaves after a second of the run's stepping
            pub.publish(forged)
            time.sleep(0.05)  # a forger's publishing rate, not a synchronization
        node.destroy_publisher(pub)
        _, stderr = proc.communicate(timeout=120)
    finally:
        rclpy.try_shutdown(context=ctx)
    assert started is not None, stderr
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"]["steps"] == 3000, summary["plant"]  # every sample, not 1 s of them


@pytest.mark.root
@pytest.mark.parametrize("mode", ["--lockstep", "--free-running"])
def test_a_full_disk_stops_the_run_truthfully_and_keeps_every_flushed_chunk(small_disk, tmp_path, mode):
    import struct

    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    out = small_disk / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", "60"]
    params = tmp_path / "p.yaml"  # small chunks, flushed often: what a full disk costs is small
    params.write_text("recorder:\n  ros__parameters:\n    chunk_size: 4096\n    flush_period: 0.05\n")
    cmd += ["--record-loop", "--no-plots", "--params-file", str(params), mode]  # the recorder composed in either
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    line = next(x for x in proc.stderr.splitlines() if "recording stopped at t = " in x)
    assert "No space left on device" in line and "the loop was stopped (0 V)" in line
    kept = int(line.split("; ")[1].split(" messages are safely on disk")[0])
    bag = out / "bag"
    # an independent count: the mcap library's stream reader over the file as the disk has it
    with (bag / "bag.mcap").open("rb") as f:
        on_disk = 0
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                on_disk += isinstance(record, Message)
        except (McapError, struct.error, EOFError):
            pass  # the truncated tail a full disk leaves ends the count
    assert kept == on_disk > 1000
    assert f"flexjoint recover {bag}" in line
    fixed = subprocess.run(
        [sys.executable, "-m", "flexjoint_ros.app.cli", "recover", str(bag), "--out", str(tmp_path / "fixed")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert fixed.returncode == 0, fixed.stderr
    assert f"recovered {kept} messages" in fixed.stdout


def test_a_recorder_killed_mid_run_is_reported_as_an_incomplete_bag_with_how_to_rebuild_it(tmp_path):
    import signal

    proc, out = _stepping_run(tmp_path, "--duration", "20", "--no-plots", "--recorder-apart")
    nodes = node_children(proc.pid)
    # Nothing depends on how the nodes were started: none is niced below the run (issue: a
    # niced recorder stopped counting once the nodes were started with setsid).
    assert len(nodes) == 2 and {nice(p) for p in nodes} == {nice(proc.pid)}  # the loop (composed), the recorder
    recorder = [p for p in nodes if b"recorder_node" in cmdline(p)]
    assert recorder, "no recorder process under the run"
    os.kill(recorder[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert "recorder died during the run" in stderr
    assert "closed and kept" not in stderr  # there is no metadata.yaml: it must not say so
    truth = "the bag is incomplete (no metadata.yaml); its flushed chunks are kept: rebuild it with"
    assert f"{truth} `flexjoint recover {out / 'bag'}`" in stderr
    assert not (out / "bag" / "metadata.yaml").exists()


def test_two_namespaced_benches_on_one_domain_each_close_their_own_loop_and_record_only_it(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))  # one domain for both benches
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--duration", "2", "--no-plots"]
    procs = {
        ns: subprocess.Popen(
            [*cmd, "--namespace", f"/{ns}", "--out", str(tmp_path / ns)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for ns in ("bench1", "bench2")
    }
    outs = {ns: p.communicate(timeout=300)[0] for ns, p in procs.items()}
    offline = _offline_tip(2.0)
    for ns, other in (("bench1", "bench2"), ("bench2", "bench1")):
        assert procs[ns].returncode == 0, outs[ns]
        summary = json.loads((tmp_path / ns / "summary.json").read_text())
        assert summary["namespace"] == f"/{ns}"
        data = read_bag(tmp_path / ns / "bag")
        # its own bench's topics only: no cross-talk between the loops or into the bags
        assert not [t for t in data if t.startswith(f"/{other}")], sorted(data)
        assert {f"/{ns}/joint_states", f"/{ns}/motor_voltage", f"/{ns}/controller/internals"} <= set(data)
        # a closed loop of its own: every sample equal to the offline simulation (lockstep on its own clock)
        tip = np.array([m.position[1] + m.position[2] for m in data[f"/{ns}/plant/state"].msgs])
        np.testing.assert_allclose(tip, offline, rtol=0, atol=1e-9)
        # the single-source checks per bench: one publisher each, no hold; its own statuses all OK
        assert summary["plant"]["steps"] == 2000
        own = {(st.name, st.level) for m in data["/diagnostics"].msgs for st in m.status if st.name.startswith(ns)}
        assert {name for name, _ in own} == {f"{ns}/plant", f"{ns}/controller", f"{ns}/recorder"}
        assert {level for _, level in own} == {0}, own


def test_the_single_threaded_executor_runs_the_same_loop(tmp_path):
    config = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"
    params = tmp_path / "p.yaml"  # the shipped file, and a later entry for every node: rcl's precedence
    params.write_text(config.read_text() + "/**:\n  ros__parameters:\n    executor: single_threaded\n")
    proc = _run(tmp_path, "--duration", "1", "--rtf", "0", "--no-plots", "--params-file", str(params))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["plant"]["executor"] == summary["controller"]["executor"] == "single_threaded"
    np.testing.assert_allclose(_tip_from_bag(tmp_path / "run" / "bag"), _offline_tip(1.0), rtol=0, atol=1e-9)
