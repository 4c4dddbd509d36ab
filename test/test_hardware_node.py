"""The hardware node on the stand-in board: in the simulated plant's seat beside the controller, and
safe on every exit path (asserted against the stand-in's record of what the amplifier received)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosutil import next_domain_id, ros_context, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

pytestmark = pytest.mark.ros

TS = 1e-3


@pytest.mark.wallclock
def test_the_hardware_node_on_the_fake_board_takes_the_plants_seat_and_closes_at_zero_volts():
    from flexjoint_ros.nodes.controller_node import ControllerNode
    from flexjoint_ros.nodes.hardware_node import HardwareNode

    with ros_context() as (ctx, ex):
        hw = HardwareNode(context=ctx, parameter_overrides=[Parameter("card_type", value="fake")])
        ctrl = ControllerNode(context=ctx)
        probe = hw.__class__.__mro__[2]("probe", context=ctx)  # a plain rclpy Node
        rows: list[list[float]] = []
        probe.create_subscription(Float64MultiArray, "plant/state", lambda m: rows.extend(
            np.reshape(m.data, (-1, 7)).tolist()), 100)  # fmt: skip
        for n in (hw, ctrl, probe):
            ex.add_node(n)
        card = hw.rt.card
        tips: list[float] = []
        ymodel: list[float] = []

        def sample() -> bool:  # each turn: the true tip on the board and the controller's model
            tips.append(float(card.plant.x[0] + card.plant.x[1]))
            ymodel.append(float(ctrl.rt.controller.z_m[0]))
            return hw.rt.counters.samples >= 4000

        assert spin_until(ex, sample, 30.0)
        # (how closely a wall-clock loop in a loaded test process keeps time is the machine's: at least half)
        assert ctrl.rt.steps > 2000 and hw.rt.counters.commands > 2000
        assert hw.rt.fault is None and hw.rt.failed is None
        hw.close()
    # the calls of a clean exit, in order, and 0 V the last thing the amplifier got
    assert card.calls[-4:] == ["watchdog_stop", "task_stop", "task_delete", "close"]
    assert card.writes[-1][2] == 0.0
    # plant/state from the board: the encoders' angles (quantised) and the voltage at the amplifier
    data = np.array(rows)
    assert len(data) > 3000 and np.all(np.isfinite(data))
    k = 2 * np.pi / 4096
    assert np.allclose(np.round(data[:, 2] / k) * k, data[:, 2], atol=1e-12)
    # the tip followed the controller's model: the bound the simulated free-running plant meets is asserted
    # on the board's own clock, where a loaded test machine cannot move it (test_hardware.py); here, on the
    # wall clock, that the loop closed through the board at all
    y, y_m = np.array(tips), np.array(ymodel)
    assert np.corrcoef(y[500:], y_m[500:])[0, 1] > 0.9


def _start(env_extra: dict[str, str], *params: str) -> tuple[subprocess.Popen, int]:
    domain = next_domain_id()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), **env_extra}
    cmd = [sys.executable, "-m", "flexjoint_ros.nodes.hardware_node", "--ros-args", "-p", "card_type:=fake"]
    cmd += ["-p", "fake_disturbance:=0.0"]  # a quiet rig: open loop, the shipped 2 sin t V would swing it away
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), domain


@pytest.mark.wallclock
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_gives_zero_volts_within_one_sample_then_the_board_is_stopped_and_closed(tmp_path, sig):
    record = tmp_path / "fake.json"
    # The board's watchdog at 0.5 s, not 0.1: this test is about the signal, and a 0.1 s stall of
    # this machine once expired the watchdog before the first sample reached the test.
    proc, domain = _start({"FLEXJOINT_FAKE_RECORD": str(record)}, "command_timeout:=1.0", "watchdog_timeout:=0.5")
    try:
        with ros_context(domain_id=domain) as (ctx, ex):
            from rclpy.node import Node

            node = Node("sender", context=ctx)
            seen: list[JointState] = []
            pub = node.create_publisher(Float64, "motor_voltage", 10)

            def answer(msg: JointState) -> None:  # one command per sample, as a controller sends; +/-2 V in
                seen.append(msg)  # turn, so that the servo stays put (2 V held turns it past 90 deg in 0.5 s)
                pub.publish(Float64(data=2.0 if len(seen) % 2 else -2.0))

            node.create_subscription(JointState, "joint_states", answer, 10)
            ex.add_node(node)
            assert spin_until(ex, lambda: len(seen) > 5, 20.0), proc.stderr.read() if proc.poll() else "no samples"
            assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 10.0)
            n = len(seen)
            assert spin_until(ex, lambda: len(seen) > n + 300, 10.0)  # 0.3 s of answers
            t_signal = time.monotonic()  # CLOCK_MONOTONIC: the same clock in both processes
            proc.send_signal(sig)
            rc = proc.wait(20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, proc.stderr.read()
    rec = json.loads(record.read_text())
    writes = rec["writes"]
    before = [v for t, c, v in writes if t < t_signal]
    err = proc.stderr.read()
    (record.parent / "stderr.txt").write_text(err)
    assert abs(before[-1]) == 2.0, err  # the commands were at the amplifier (no fault latched) ...
    assert '"faults": 0' in err
    t_zero = next(t for t, c, v in writes if t >= t_signal and v == 0.0)
    assert t_zero - t_signal <= 2 * TS  # ... and 0 V within a sample of the signal (and the turn it came in)
    assert writes[-1][2] == 0.0
    assert rec["calls"][-4:] == ["watchdog_stop", "task_stop", "task_delete", "close"]


@pytest.mark.wallclock
def test_an_exception_in_the_loop_gives_zero_volts_within_one_sample_and_a_nonzero_exit(tmp_path):
    record = tmp_path / "fake.json"
    proc, domain = _start({"FLEXJOINT_FAKE_RECORD": str(record), "FLEXJOINT_FAKE_FAIL_AFTER": "0.5"})
    try:
        with ros_context(domain_id=domain) as (ctx, ex):
            from rclpy.node import Node

            node = Node("sender", context=ctx)
            pub = node.create_publisher(Float64, "motor_voltage", 10)
            flip = [1.5]

            def answer(_msg: JointState) -> None:  # +/-1.5 V in turn: the servo stays put
                flip[0] = -flip[0]
                pub.publish(Float64(data=flip[0]))

            node.create_subscription(JointState, "joint_states", answer, 10)
            ex.add_node(node)
            assert spin_until(ex, lambda: proc.poll() is not None, 30.0)
        rc = proc.wait(20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc != 0
    assert "injected fault" in proc.stderr.read()
    rec = json.loads(record.read_text())
    t_fail = float(next(c for c in rec["calls"] if c.startswith("fail at")).split()[-1])
    t_zero = next(t for t, c, v in rec["writes"] if t >= t_fail and v == 0.0)
    assert t_zero - t_fail <= TS
    assert rec["calls"][-4:] == ["watchdog_stop", "task_stop", "task_delete", "close"]


def test_without_quanser_s_module_a_real_card_is_refused_in_one_line_naming_what_to_install():
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_ros.nodes.hardware_node", "--ros-args", "-p", "card_type:=q2_usb"],
        env={**os.environ, "ROS_DOMAIN_ID": str(next_domain_id())}, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if "[ERROR]" in line]
    assert len(lines) == 1, proc.stderr
    assert "Quanser's Python HIL API (quanser.hardware)" in lines[0]
    assert "Windows supports the Q2-USB, Q8-USB and QPIDe" in lines[0] and "QUBE-Servo 2/3" in lines[0]


def test_a_fake_board_that_is_not_there_is_refused_with_the_boards_message():
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_ros.nodes.hardware_node", "--ros-args", "-p", "card_type:=fake",
         "-p", "card_id:='9'"],
        env={**os.environ, "ROS_DOMAIN_ID": str(next_domain_id())}, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "hardware: fake 9: The specified board could not be found" in proc.stderr


@pytest.mark.wallclock
@pytest.mark.slow
def test_flexjoint_run_on_the_fake_board_records_the_shipped_loop_end_to_end(tmp_path):
    from flexjoint_ros.app.cli import main
    from flexjoint_ros.app.report import load_run

    out = tmp_path / "run"
    # no figures: drawn after the loop, in this process, they would hold the machine (this test has it
    # to itself) for 2 s; test_figures.py draws them from the same topics (internals, plant/state)
    assert main(["run", "--hardware", "fake", "--duration", "3", "--out", str(out), "--quiet", "--no-plots"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"]["card"] == "fake 0" and summary["plant"]["steps"] >= 3000
    assert summary["tracking_error_source"].startswith("measured tip angle (the hardware node's encoders")
    run = load_run(out / "bag")  # the bag, read back: the hardware node's joint_states and plant/state
    # a row for every sample the loop read (those read at once behind a late wake-up have none, as the
    # simulated plant publishes no skipped sample), the last batch included
    plant = summary["plant"]
    assert run.state is not None and abs(len(run.state) - (plant["samples_on_time"] + plant["samples_late"])) <= 1
    assert summary["figures"] == [] and not (out / "figures").exists()
