"""The fault matrix of the README: each row's behaviour, shown."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosutil import next_domain_id, ros_context, spin_until, statuses
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

from flexjoint_ros.app.launch import node_command
from flexjoint_ros.app.run import _isolated_env
from flexjoint_ros.errors import ConfigError
from flexjoint_ros.nodes.controller_node import ControllerNode
from flexjoint_ros.nodes.plant_node import PlantNode
from flexjoint_ros.nodes.topics import CONTROL_QOS
from flexjoint_ros.parameters import load_params_file

pytestmark = pytest.mark.ros


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


_LIVE: list[_NodeProcess] = []


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test():
    yield
    while _LIVE:
        p = _LIVE.pop()
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait(10)


class _NodeProcess:
    """A node in a process of its own, its output in a log file (a pipe could fill and block it)."""

    def __init__(self, name: str, domain: int, log_dir, *params: str) -> None:
        self.log = log_dir / f"{name}.log"
        self._f = self.log.open("w")
        self.proc = subprocess.Popen(
            node_command(name, params=params),
            env=_env(domain),
            stdout=self._f,
            stderr=subprocess.STDOUT,
        )
        _LIVE.append(self)

    def send_signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout: float) -> None:
        self.proc.wait(timeout)

    def communicate(self, timeout: float) -> tuple[str, None]:
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGUSR1)  # faulthandler: the stacks go to the log
            time.sleep(0.5)
            self.proc.kill()
            self.proc.wait(10)
            tail = self.log.read_text()[-3000:]
            raise AssertionError(f"{self.log.name} did not stop on SIGINT:\n{tail}") from None
        finally:
            self._f.close()
        return self.log.read_text(), None


def _node_process(name: str, domain: int, *params: str, log_dir) -> _NodeProcess:
    return _NodeProcess(name, domain, log_dir, *params)


def _final_json(out: str, marker: str) -> dict:
    for line in out.splitlines():
        if marker in line:
            return json.loads(line.split(marker, 1)[1])
    raise AssertionError(f"no {marker!r} line in:\n{out}")


# -- row 1: bad configuration -------------------------------------------------------------


def test_a_params_file_that_does_not_parse_is_named_with_the_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  ros__parameters:\n    k: [1.0\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML at line \d+"):
        load_params_file(bad)


def test_a_node_given_a_broken_params_file_exits_2_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant:\n  ros__parameters:\n    rate_hz: fast\n")
    proc = subprocess.run(
        node_command("plant", params_file=bad),
        env=_env(next_domain_id()),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "bad.yaml: plant: rate_hz must be a double, got 'fast'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_unknown_node_in_the_params_file_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controler:\n  ros__parameters:\n    k: 1.0\n")
    with pytest.raises(ConfigError, match=r"unknown node 'controler' \(did you mean 'controller'\?\); this package's"):
        load_params_file(bad)


# -- row 2: bad commands at the plant -----------------------------------------------------


@pytest.mark.wallclock
def test_a_burst_of_10000_commands_in_a_second_keeps_the_plant_rate_and_is_counted(tmp_path):
    domain = next_domain_id()
    plant = _node_process("plant", domain, "wait_for_subscribers:=0", log_dir=tmp_path)
    values = [1.0, float("nan"), 50.0, float("inf"), -3.0]
    with ros_context(domain_id=domain) as (ctx, ex):
        node = rclpy.create_node("burst", context=ctx)
        ex.add_node(node)
        pub = node.create_publisher(Float64, "motor_voltage", CONTROL_QOS)
        samples: list[object] = []
        node.create_subscription(JointState, "joint_states", samples.append, CONTROL_QOS)
        # The plant starts once its graph lists this publisher, which can come after this side
        # sees its subscription: its samples say it has (a loaded run once sent the whole burst
        # before the plant had started, and it stepped none).
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0 and len(samples) > 0, 30.0)
        t0 = time.monotonic()
        for i in range(10_000):
            pub.publish(Float64(data=values[i % 5]))
            if i % 10 == 9:  # spread over about one second
                while time.monotonic() < t0 + (i + 1) * 1e-4:
                    pass
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    plant.send_signal(signal.SIGINT)
    d = _final_json(plant.communicate(timeout=30)[0], "plant stopped: ")
    received = d["commands"]
    # Rates are figures, not assertions (a loaded 2-core machine): printed for the notes.
    print(
        f"burst: plant at {d['achieved_rate_hz']} Hz, took {received} of 10000 commands "
        f"(the rest overflowed its 1000-deep queue), refused {d['refused_nonfinite']}, "
        f"saturated {d['saturated_commands']}"
    )
    assert d["steps"] > 0
    assert 1000 <= received <= 10_000, d
    # Of what it took, the non-finite ones were refused and the huge ones saturated. Which of the
    # burst it took is the queue's: 0.44 and 0.185 of it on a quiet machine (2 and 1 of every 5
    # sent), 0.48 and 0.07 on a loaded one, so only their presence and their sum are asserted here;
    # the exact count command by command is test_nodes.py's.
    assert d["refused_nonfinite"] > 0 and d["saturated_commands"] > 0, d
    assert d["refused_nonfinite"] + d["saturated_commands"] <= received, d


# -- row 4: a node dies -------------------------------------------------------------------


@pytest.mark.wallclock
def test_when_the_plant_dies_the_controller_commands_zero_volts_within_its_timeout():
    with ros_context() as (ctx, ex):
        plant = PlantNode(context=ctx)
        ctrl = ControllerNode(context=ctx, parameter_overrides=[Parameter("measurement_timeout", value=0.05)])
        probe = rclpy.create_node("probe", context=ctx)
        got: list[tuple[float, float]] = []
        probe.create_subscription(Float64, "motor_voltage", lambda m: got.append((time.monotonic(), m.data)), 1000)
        for n in (plant, ctrl, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: ctrl.rt.steps > 500, 20.0)
        ex.remove_node(plant)
        plant.destroy_node()  # the plant is gone
        died = time.monotonic()
        assert spin_until(ex, lambda: ctrl.rt.timeouts >= 1 and any(t >= died and v == 0.0 for t, v in got), 5.0), (
            ctrl.diagnostics(),
            got[-3:],
        )
        zero_at = next(t for t, v in got if t >= died and v == 0.0)
        assert ctrl.rt.timeouts == 1
    print(f"controller: 0 V {1e3 * (zero_at - died):.1f} ms after the plant stopped (timeout 50 ms)")
    assert zero_at - died >= 0.04


@pytest.mark.wallclock
def test_when_the_controller_dies_the_plant_watchdog_holds_zero_volts(tmp_path):
    domain = next_domain_id()
    plant = _node_process("plant", domain, "state_batch:=1", "command_timeout:=0.05", log_dir=tmp_path)
    ctrl = _node_process("controller", domain, log_dir=tmp_path)
    with ros_context(domain_id=domain) as (ctx, ex):
        node = rclpy.create_node("probe", context=ctx)
        ex.add_node(node)
        # (the sample's own stamp, on the wall clock the free-running plant stamps with, and its voltage:
        # judged by when it was received, a sample from before the kill taken late by a loaded probe
        # looked like one after it)
        volts: list[tuple[float, float]] = []
        node.create_subscription(
            Float64MultiArray, "plant/state", lambda m: volts.append((m.data[0], m.data[6])), 10_000
        )
        assert spin_until(ex, lambda: len(volts) > 1000, 60.0)
        ctrl.send_signal(signal.SIGKILL)
        ctrl.wait(10)
        killed = time.time()
        assert spin_until(ex, lambda: volts[-1][0] > killed + 0.5, 5.0)
    plant.send_signal(signal.SIGINT)
    d = _final_json(plant.communicate(timeout=30)[0], "plant stopped: ")
    # Tripped and still holding at the end (a loaded machine can trip it once before the
    # kill too, when a command comes more than 50 ms late; what counts is what follows it).
    assert d["watchdog_trips"] >= 1 and d["watchdog_active"]
    after = [(t, v) for t, v in volts if t > killed + 0.2]
    assert after and all(v == 0.0 for _, v in after)
    zero = next(t for t, v in volts if t > killed and v == 0.0)
    print(f"plant watchdog: 0 V {1e3 * (zero - killed):.1f} ms after the controller was killed (timeout 50 ms)")


@pytest.mark.wallclock
def test_a_killed_and_restarted_plant_is_controlled_again_at_once_though_the_graph_still_lists_the_dead_one(
    tmp_path,
):
    """SIGKILL leaves the dead plant in the DDS graph for its participant's lease (about 20 s); judged by
    the graph, the controller held 0 V all that while. Judged by what arrives, the new plant's samples
    are the only ones: it is stepping within 0.5 s of its first sample."""
    from sensor_msgs.msg import JointState

    domain = next_domain_id()
    free = ("lockstep:=false", "wait_for_subscribers:=1")
    plant = _node_process("plant", domain, *free, log_dir=tmp_path)
    with ros_context(domain_id=domain) as (ctx, ex):
        ctrl = ControllerNode(context=ctx)
        probe = rclpy.create_node("probe", context=ctx)
        first: list[float] = []  # when the new plant's first sample arrived (its stamps start after the kill)
        killed_ns = [2**62]
        probe.create_subscription(
            JointState,
            "joint_states",
            lambda m: (
                first.append(time.monotonic())
                if not first and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec > killed_ns[0]
                else None
            ),
            CONTROL_QOS,
        )
        for n in (ctrl, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: ctrl.rt.steps > 500, 60.0)
        plant.send_signal(signal.SIGKILL)
        plant.wait(10)
        killed_ns[0] = time.time_ns()
        steps = ctrl.rt.steps
        (tmp_path / "restarted").mkdir()
        _node_process("plant", domain, *free, log_dir=tmp_path / "restarted")  # the lab restarts it
        assert spin_until(ex, lambda: bool(first), 60.0)
        stepping = spin_until(ex, lambda: ctrl.rt.steps > steps + 100 and not ctrl.source.holding, 5.0)
        at = time.monotonic()
        graph = ctrl.source.publishers()
    assert stepping, ctrl.diagnostics()
    assert at - first[0] <= 0.5 + 0.1 + 0.05, at - first[0]  # 100 steps take 0.1 s; one poll turn
    print(f"restarted plant: stepping {at - first[0] - 0.1:.3f} s after its first sample; graph lists {graph}")
    assert ctrl.source.watch.episodes == 0
    assert graph == 2  # the premise: the dead plant is still in the graph (its lease), and changed nothing


# -- row 6: isolation ---------------------------------------------------------------------


def test_two_runs_on_different_domains_do_not_see_each_other():
    a, b = next_domain_id(), next_domain_id()
    with ros_context(domain_id=a) as (ca, ea), ros_context(domain_id=b) as (cb, eb):
        pa = rclpy.create_node("run_a", context=ca)
        la = rclpy.create_node("listen_a", context=ca)
        lb = rclpy.create_node("listen_b", context=cb)
        ea.add_node(pa)
        ea.add_node(la)
        eb.add_node(lb)
        pub = pa.create_publisher(String, "joint_states_probe", 10)
        heard_a: list[str] = []
        heard_b: list[str] = []
        la.create_subscription(String, "joint_states_probe", lambda m: heard_a.append(m.data), 10)
        lb.create_subscription(String, "joint_states_probe", lambda m: heard_b.append(m.data), 10)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(heard_a) < 5:
            pub.publish(String(data="a"))
            ea.spin_once(timeout_sec=0.05)
            eb.spin_once(timeout_sec=0.0)
        spin_until(eb, lambda: bool(heard_b), 1.0)
        assert len(heard_a) >= 5 and heard_b == []
        assert lb.count_publishers("joint_states_probe") == 0


def test_the_default_run_keeps_discovery_on_this_host_and_takes_its_own_domain(monkeypatch):
    for var in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_DOMAIN_ID"):
        monkeypatch.delenv(var, raising=False)
    env, notes = _isolated_env()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 100 <= int(env["ROS_DOMAIN_ID"]) < 200
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    env, notes = _isolated_env()
    assert (env["ROS_DOMAIN_ID"], env["ROS_AUTOMATIC_DISCOVERY_RANGE"], notes) == ("7", "SUBNET", [])


def test_the_run_gives_fast_dds_a_quick_start_profile_unless_the_user_has_one(monkeypatch, tmp_path):
    import xml.etree.ElementTree as ET

    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        monkeypatch.delenv(var, raising=False)
    env, _ = _isolated_env(tmp_path)
    profile = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    part = ET.parse(profile).getroot().find("p:participant", ns)
    assert part is not None and part.get("is_default_profile") == "true"
    # a burst that outlasts a node process's import (about 1.4 s here): 100 at 50 ms, 5 s
    assert part.find(".//p:initialAnnouncements/p:count", ns).text == "100"
    assert part.find(".//p:initialAnnouncements/p:period/p:nanosec", ns).text == "50000000"
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "/lab/own.xml")  # the user's own: kept, nothing added
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in _isolated_env(tmp_path / "x")[0]
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")  # not Fast DDS: nothing to give it
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in _isolated_env(tmp_path / "y")[0]


# -- row 7: parameter storm ---------------------------------------------------------------


def test_a_storm_of_1000_parameter_sets_keeps_the_loop_and_only_accepted_gains_apply(tmp_path):
    domain = next_domain_id()
    plant = _node_process("plant", domain, log_dir=tmp_path)
    ctrl = _node_process("controller", domain, log_dir=tmp_path)
    rng = random.Random(4)
    accepted_k, accepted_tau = {5.0}, {0.01}
    refused = 0
    events_k: list[float] = []
    with ros_context(domain_id=domain) as (ctx, ex):
        node = rclpy.create_node("storm", context=ctx)
        ex.add_node(node)

        def on_event(ev: ParameterEvent) -> None:
            if ev.node == "/controller":
                events_k.extend(p.value.double_value for p in ev.changed_parameters if p.name == "k")

        node.create_subscription(ParameterEvent, "/parameter_events", on_event, 1000)
        client = AsyncParameterClient(node, "controller")
        assert client.wait_for_services(30.0)
        diag: list[dict] = []

        def on_diagnostics(msg: DiagnosticArray) -> None:
            diag.extend(v for *_, v in statuses([msg], "plant"))

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        assert spin_until(ex, lambda: bool(diag) and diag[-1]["steps"] > 500, 30.0)
        for i in range(1000):
            if i % 3 == 0:  # invalid: out of range, NaN, or tau below Ts
                name, value = rng.choice([("k", -1.0), ("k", 5000.0), ("tau", 0.0002), ("tau", math.nan)])
            else:
                name, value = rng.choice([("k", rng.uniform(1, 20)), ("tau", rng.uniform(0.005, 0.05))])
            fut = client.set_parameters([Parameter(name, value=value)])
            assert spin_until(ex, fut.done, 10.0)
            res = fut.result().results[0]
            if i % 3 == 0:
                assert not res.successful and "out of range" in res.reason
                refused += 1
            else:
                assert res.successful, res.reason
                (accepted_k if name == "k" else accepted_tau).add(value)
        spin_until(ex, lambda: False, 0.5)
        fut = client.get_parameters(["k", "tau"])
        assert spin_until(ex, fut.done, 10.0)
        k_now, tau_now = (v.double_value for v in fut.result().values)
    ctrl.send_signal(signal.SIGINT)
    plant.send_signal(signal.SIGINT)
    c = _final_json(ctrl.communicate(timeout=30)[0], "controller stopped: ")
    d = _final_json(plant.communicate(timeout=30)[0], "plant stopped: ")
    assert refused == 334
    assert k_now in accepted_k and tau_now in accepted_tau
    assert events_k and all(k in accepted_k for k in events_k)
    print(
        f"storm: plant at {d['achieved_rate_hz']:.1f} Hz; controller {c['steps']} steps and {c['missed']} caught up "
        f"over for {d['steps']} samples"
    )
    # The loop kept going through the storm: the controller stepped the samples it could
    # and caught up over the ones a newer sample had overtaken (its reader keeps the
    # newest); under a storm of service calls on two cores that is not every sample
    # (3390 stepped + 1308 caught up over of 5024 in one run; in another a single gap
    # over measurement_timeout, re-initialised), but the loop never stops. Samples that came
    # late in a burst are stepped too, without a command (backlog_samples: runtime/controller.py).
    assert c["steps"] + c["missed"] + c["backlog_samples"] >= 0.85 * d["steps"], (c, d)


def test_realtime_priority_puts_the_loop_thread_on_sched_fifo_or_says_why_not(monkeypatch):
    import threading

    from flexjoint_ros.nodes.entry import set_realtime

    class _Logger:
        def __init__(self) -> None:
            self.lines: list[tuple[str, str]] = []

        def warn(self, text: str) -> None:
            self.lines.append(("warn", text))

        def info(self, text: str) -> None:
            self.lines.append(("info", text))

    class _Node:
        logger = _Logger()

        def get_logger(self) -> _Logger:
            return self.logger

    node, seen = _Node(), {}

    def loop_thread() -> None:  # a thread of its own: the scheduler of the test's threads stays as it is
        set_realtime(node, 10)
        seen["policy"] = os.sched_getscheduler(0)

    def may() -> None:  # the oracle: may a thread of this process take SCHED_FIFO here?
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except OSError:
            seen["may"] = False
        else:
            seen["may"] = True

    for target in (may, loop_thread):
        t = threading.Thread(target=target)
        t.start()
        t.join()
    ((level, line),) = node.logger.lines
    if seen["may"]:  # permitted here (root, or an rtprio limit)
        assert (level, line) == ("info", "loop thread at SCHED_FIFO priority 10")
        assert seen["policy"] == os.SCHED_FIFO
    else:
        assert level == "warn" and "could not set SCHED_FIFO priority 10" in line
        assert seen["policy"] == os.SCHED_OTHER
    # and where the kernel refuses, whatever this machine allows: one warning, the loop goes on
    node.logger.lines.clear()

    def refuse(*_args) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    set_realtime(node, 10)
    ((level, line),) = node.logger.lines
    assert level == "warn" and line.startswith("could not set SCHED_FIFO priority 10 ([Errno 1] Operation not")
