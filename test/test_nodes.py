"""The plant and controller nodes through DDS, in-process with a private context."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosutil import ros_context, spin_until, statuses
from std_msgs.msg import Float64, Float64MultiArray

from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.sampled import simulate_sampled
from flexjoint_ros.errors import ConfigError
from flexjoint_ros.nodes.controller_node import ControllerNode
from flexjoint_ros.nodes.entry import poll_step
from flexjoint_ros.nodes.plant_node import PlantNode
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, offline_scenario
from flexjoint_ros.runtime.status import ON_TIME_REQUIRED, WARN, plant_status

pytestmark = pytest.mark.ros

TS = 1e-3
BIG_QUEUE = 100_000


def offline(duration: float, *, delay_steps: int = 0, gain_changes=()):
    """The offline simulation of the nodes' default scenario (the schema's defaults, the shipped YAML's)."""
    sc = offline_scenario(
        PlantConfig.from_params({}),
        ControllerConfig.from_params({}),
        duration=duration,
        delay_steps=delay_steps,
        gain_changes=gain_changes,
    )
    return simulate_sampled(sc, record=True)


class Collector:
    def __init__(self, node, topic, msg_type=Float64MultiArray):
        self.msgs = []
        node.create_subscription(msg_type, topic, self.msgs.append, BIG_QUEUE)


def _lockstep_nodes(ctx, ex, duration, trigger="measurement"):
    plant = PlantNode(
        context=ctx,
        parameter_overrides=[
            Parameter("lockstep", value=True),
            Parameter("duration", value=duration),
            Parameter("publish_true_state", value=True),
            Parameter("state_batch", value=1),
        ],
    )
    ctrl = ControllerNode(
        context=ctx, parameter_overrides=[Parameter("lockstep", value=True), Parameter("trigger", value=trigger)]
    )
    probe = plant.__class__.__mro__[1]("probe", context=ctx)  # a plain rclpy Node
    states = Collector(probe, "plant/state")
    for n in (plant, ctrl, probe):
        ex.add_node(n)
    return plant, ctrl, probe, states


def _tip(states, n):
    data = np.array([m.data for m in states.msgs[:n]])
    # layout stamp,t,theta,alpha,theta_dot,alpha_dot,voltage
    np.testing.assert_allclose(data[:, 1], np.arange(n) * TS, atol=1e-12)
    return data[:, 2] + data[:, 3]


@pytest.mark.parametrize("trigger", ["measurement", "timer"])
def test_lockstep_run_equals_the_offline_simulation_to_1e_9(trigger):
    """Either trigger: the timer runs on simulated time (/clock) and steps on the sample of its instant."""
    duration = 2.0
    with ros_context() as (ctx, ex):
        plant, ctrl, _, states = _lockstep_nodes(ctx, ex, duration, trigger)
        n = int(duration / TS)
        assert spin_until(ex, lambda: plant.rt.done and len(states.msgs) >= n, 60.0), plant.diagnostics()
    ref = offline(duration)
    np.testing.assert_allclose(_tip(states, n), ref.trajectories["y"], rtol=0, atol=1e-9)
    assert plant.rt.counters.commands == n and ctrl.rt.steps == n


def test_joint_states_carry_the_voltage_the_plant_applied_as_the_servos_effort():
    """What the controller reads to know its commands act (applied_from_effort): in every sample the
    servo's effort is the voltage plant/state says was applied over the sample before, the arm's 0."""
    from sensor_msgs.msg import JointState

    with ros_context() as (ctx, ex):
        plant, _, probe, states = _lockstep_nodes(ctx, ex, 1.0)
        joints = Collector(probe, "joint_states", JointState)
        assert spin_until(ex, lambda: plant.rt.done and len(states.msgs) >= 1000 and len(joints.msgs) >= 1000, 60.0)
    applied = {round(m.data[0] * 1e9): m.data[6] for m in states.msgs}  # stamp, t, 4 states, voltage
    efforts = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: list(m.effort) for m in joints.msgs}
    both = sorted(set(applied) & set(efforts))
    assert len(both) >= 990
    assert [efforts[t] for t in both] == [[applied[t], 0.0] for t in both]
    assert sum(applied[t] != 0.0 for t in both) >= 980  # the controller's commands, not an idle 0 V


def test_clock_goes_out_only_while_something_subscribes_and_the_status_is_stamped_in_simulated_time():
    """Lockstep, stepped on each sample: the controller follows no /clock (no use_sim_time), its
    status carries the newest sample's stamp, and the plant publishes /clock once a reader is there,
    every stamp a sample's."""
    from rosgraph_msgs.msg import Clock

    with ros_context() as (ctx, ex):
        plant, ctrl, probe, states = _lockstep_nodes(ctx, ex, 3.0)
        diag = Collector(probe, "/diagnostics", DiagnosticArray)
        sent: list[bytes] = []
        publish = plant.pub_clock.publish
        plant.pub_clock.publish = lambda data: (sent.append(data), publish(data))
        assert spin_until(ex, lambda: len(states.msgs) >= 500, 30.0)
        assert sent == [] and not ctrl.get_parameter("use_sim_time").value
        assert plant.pub_clock.get_subscription_count() == 0
        clocks = Collector(probe, "/clock", Clock)
        assert spin_until(ex, lambda: len(clocks.msgs) >= 200 and plant.rt.done, 30.0)
        stamps = {round(m.data[0] * 1e9) for m in states.msgs}  # plant/state: stamp, t, ...
        assert {m.clock.sec * 10**9 + m.clock.nanosec for m in clocks.msgs} <= stamps
        assert len(sent) >= len(clocks.msgs)
    ctrl_stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in diag.msgs
                   if any(st.name == "controller" for st in m.status)]  # fmt: skip
    started = [t for t in ctrl_stamps if t > 0.0]
    assert started and max(started) <= 3.0  # the run's seconds, not the wall clock's 1.8e9 s


def test_gain_change_through_the_parameter_service_takes_effect_as_the_core_predicts():
    duration = 2.0
    with ros_context() as (ctx, ex):
        plant, ctrl, probe, states = _lockstep_nodes(ctx, ex, duration)
        assert spin_until(ex, lambda: plant.rt.sim.t >= 0.5, 60.0)
        client = AsyncParameterClient(probe, "controller")
        assert client.wait_for_services(5.0)
        fut = client.set_parameters([Parameter("k", value=1.0)])
        assert spin_until(ex, fut.done, 10.0)
        assert fut.result().results[0].successful
        changed = ctrl.rt.gain_changes[-1]
        n = int(duration / TS)
        assert spin_until(ex, lambda: plant.rt.done and len(states.msgs) >= n, 60.0)
    step, k, tau = changed
    assert (k, tau) == (1.0, 0.01)
    assert 500 <= step < n
    ref = offline(duration, gain_changes=((step * TS, Gains(1.0, 0.01, TS)),))
    y = _tip(states, n)
    np.testing.assert_allclose(y, ref.trajectories["y"], rtol=0, atol=1e-9)
    # And the change mattered: without it the tip angle would differ.
    unchanged = offline(duration).trajectories["y"]
    assert np.max(np.abs(unchanged[step + 200 :] - y[step + 200 :])) > 1e-4


@pytest.mark.wallclock
@pytest.mark.parametrize("trigger", ["measurement", "timer"])
def test_free_running_loop_tracks_within_the_offline_bound(trigger):
    duration = 3.0
    with ros_context() as (ctx, ex):
        plant = PlantNode(context=ctx, parameter_overrides=[Parameter("duration", value=duration)])
        ctrl = ControllerNode(context=ctx, parameter_overrides=[Parameter("trigger", value=trigger)])
        probe = plant.__class__.__mro__[1]("probe", context=ctx)
        internals = Collector(probe, "controller/internals")
        for n in (plant, ctrl, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: plant.rt.done, 30.0)
        spin_until(ex, lambda: False, 0.2)  # drain what is in flight
        diagnostics = plant.diagnostics(), ctrl.diagnostics()
        level, line = plant_status(diagnostics[0], command_timeout=0.05)  # the shipped one
    rows = np.concatenate([np.reshape(m.data, (-1, 17)) for m in internals.msgs])
    e = rows[:, 8]  # tracking_error = measured y - y_m (runtime.controller.INTERNALS_LABELS)
    # the loop ran (how close to every sample it keeps up is bench_nodes.py's to measure)
    assert e.size > 0.5 * duration / TS
    rms = float(np.sqrt(np.mean(e**2)))
    # Free-running, a command reaches the plant up to one sample later: the offline
    # loop with that delay, plus the encoder's half count, bounds the error.
    bound = float(offline(duration, delay_steps=1).rms_tracking_error)
    assert rms > 0.2 * bound  # the loop is doing the work, not a trivially zero error
    # Where the plant held real time (as in test_run.py: a margin for the scheduler on a loaded 2-core
    # machine). Where it did not, the filtered loop may ring on the wall clock, and the plant must say
    # so on its status rather than pass for a representative run.
    if diagnostics[0]["on_time_fraction"] >= ON_TIME_REQUIRED:
        assert rms <= 1.5 * bound + math.pi / 4096, (rms, bound, diagnostics)
    else:
        assert level == WARN and line.startswith("real time not held"), (level, line, diagnostics)


def _controller_alone(ctx, ex):
    ctrl = ControllerNode(context=ctx)
    probe = ctrl.__class__.__mro__[1]("probe", context=ctx)
    ex.add_node(ctrl)
    ex.add_node(probe)
    client = AsyncParameterClient(probe, "controller")
    assert client.wait_for_services(5.0)
    return ctrl, client


def _controller_and_a_probe(ctx, ex, msg_type, topic: str):
    """A controller, and a probe node whose publisher of ``msg_type`` on ``topic`` every reader of the
    controller's there has matched."""
    ctrl = ControllerNode(context=ctx)
    probe = ctrl.__class__.__mro__[1]("probe", context=ctx)
    pub = probe.create_publisher(msg_type, topic, 10)
    for node in (ctrl, probe):
        ex.add_node(node)
    assert _matched_by_every_reader(ex, ctrl, pub)
    return ctrl, probe, pub


def _matched_by_every_reader(ex, node, pub) -> bool:
    """Spin until ``pub`` is matched to every reader ``node`` has on its topic (the controller has two
    on joint_states: its short queue and its census)."""
    readers = sum(1 for sub in node.subscriptions if sub.topic_name == pub.topic_name)
    return readers > 0 and spin_until(ex, lambda: pub.get_subscription_count() >= readers, 5.0)


def _set(ex, client, **values):
    fut = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    assert spin_until(ex, fut.done, 10.0)
    return fut.result().results[0]


@pytest.mark.parametrize(
    ("values", "reason"),
    [
        ({"k": -1.0}, r"k out of range"),
        ({"k": 2000.0}, r"k out of range.*Max: 100"),
        ({"k": 150.0}, r"k out of range.*Max: 100"),
        ({"tau": 0.0005}, r"tau out of range.*Min: 0\.005"),
        ({"tau": 0.002}, r"tau out of range.*Min: 0\.005"),
        ({"tau": float("nan")}, r"tau out of range"),
        ({"k": "5"}, r"Wrong parameter type, expected 'Type.DOUBLE' got 'Type.STRING'"),
        ({"rate_hz": 500.0}, r"read-only parameter: rate_hz"),
        ({"command_shape": "pulse"}, r"command_shape='pulse' is not one of \['step', 'square', 'sine', 'ramp'\]"),
    ],
)
def test_invalid_controller_parameters_are_refused_with_their_reasons(values, reason):
    import re

    with ros_context() as (ctx, ex):
        ctrl, client = _controller_alone(ctx, ex)
        res = _set(ex, client, **values)
        assert not res.successful
        assert re.search(reason, res.reason), res.reason
        assert (ctrl.cfg.k, ctrl.cfg.tau) == (5.0, 0.01)
        assert ctrl.rt.controller.gains == Gains(5.0, 0.01, TS)


def test_described_ranges_of_k_and_tau_follow_the_sample_time():
    with ros_context() as (ctx, ex):
        _ctrl, client = _controller_alone(ctx, ex)
        fut = client.describe_parameters(["k", "tau"])
        assert spin_until(ex, fut.done, 10.0)
        k, tau = fut.result().descriptors
        assert k.floating_point_range[0].to_value == pytest.approx(100.0)
        assert tau.floating_point_range[0].from_value == pytest.approx(5 * TS)
        assert "Ts" in tau.additional_constraints
        assert not k.read_only and not tau.read_only


def test_valid_gains_are_applied_to_the_running_controller():
    with ros_context() as (ctx, ex):
        ctrl, client = _controller_alone(ctx, ex)
        assert _set(ex, client, k=2.0, tau=0.005).successful
        assert ctrl.rt.controller.gains == Gains(2.0, 0.005, TS)


def _plant_alone(ctx, ex, **overrides):
    overrides.setdefault("publish_true_state", True)
    overrides.setdefault("state_batch", 1)
    overrides.setdefault("wait_for_subscribers", 0)  # no controller here: the probe publishes
    plant = PlantNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    probe = plant.__class__.__mro__[1]("probe", context=ctx)
    pub = probe.create_publisher(Float64, "motor_voltage", 50)
    states = Collector(probe, "plant/state")
    ex.add_node(plant)
    ex.add_node(probe)
    assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 5.0)
    return plant, pub, states


def test_the_plant_starts_stepping_for_a_controller_its_reader_is_matched_with_not_one_the_graph_lists():
    """A publisher the plant's reader cannot take from (best effort, against its reliable reader) is in
    the graph, as a restarted plant's controller is before discovery matches the two: stepping then
    ran the new plant at 0 V under a controller that was already commanding (and winding up)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    with ros_context() as (ctx, ex):
        plant = PlantNode(context=ctx, parameter_overrides=[Parameter("wait_for_subscribers", value=0)])
        probe = plant.__class__.__mro__[1]("probe", context=ctx)
        unmatched = probe.create_publisher(
            Float64, "motor_voltage", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        )
        for n in (plant, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: plant.count_publishers("motor_voltage") == 1, 5.0)  # listed in the graph
        assert unmatched.get_subscription_count() == 0  # and never matched (QoS): no command can come through
        spin_until(ex, lambda: plant.rt.started, 0.5)
        assert not plant.rt.started  # it waits
        matched = probe.create_publisher(Float64, "motor_voltage", 50)
        assert spin_until(ex, lambda: plant.rt.started, 5.0) and matched.get_subscription_count() == 1


def test_a_free_running_plants_stamps_are_never_ahead_of_the_wall_clock_they_are_read_on():
    """Free-running, a sample is stamped with the wall time of its deadline: received, it is never
    younger than 0. The controller's delay measurements (detune_age, the observer's round trip) read
    it so; before, the start's log line came between the two clocks' readings, every stamp 0.2-0.7 ms
    ahead, and the typical age came out negative."""
    from sensor_msgs.msg import JointState

    with ros_context() as (ctx, ex):
        plant = PlantNode(context=ctx, parameter_overrides=[Parameter("lockstep", value=False)])
        probe = plant.__class__.__mro__[1]("probe", context=ctx)
        ages: list[float] = []
        probe.create_subscription(JointState, "joint_states", lambda m: ages.append(
            time.time() - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)), 1000)  # fmt: skip
        pub = probe.create_publisher(Float64, "motor_voltage", 50)
        for n in (plant, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: len(ages) >= 500, 10.0)
        assert pub.get_subscription_count() == 1
    assert min(ages) >= -20e-6, min(ages)  # (the two clocks' readings a few microseconds apart)


def test_the_plant_reports_its_status_and_counters_on_diagnostics():
    with ros_context() as (ctx, ex):
        plant, pub, _ = _plant_alone(ctx, ex)
        listener = plant.__class__.__mro__[1]("listener", context=ctx)
        diag = Collector(listener, "/diagnostics", DiagnosticArray)
        ex.add_node(listener)
        assert spin_until(ex, lambda: bool(statuses(diag.msgs, "plant")), 5.0)
        assert statuses(diag.msgs, "plant")[0][0] == "OK"
        pub.publish(Float64(data=float("nan")))  # refused, and then silence: the watchdog trips
        assert spin_until(ex, lambda: any(v["refused_nonfinite"] == 1 for *_, v in statuses(diag.msgs, "plant")), 5.0)
        level, message, last = statuses(diag.msgs, "plant")[-1]
    assert (level, message) == ("WARN", "no command for 0.05 s: watchdog holding 0 V")
    assert last["watchdog_active"] is True and last["refused_nonfinite"] == 1
    assert diag.msgs[-1].status[0].hardware_id.startswith("flexjoint_ros")
    for key in ("samples_on_time", "samples_late", "samples_skipped", "on_time_fraction", "cpu_s", "latency_max_s"):
        assert key in last, key


def test_yaml_file_loads_into_both_nodes(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        "plant:\n  ros__parameters:\n    rate_hz: 500.0\n    uncertainty: 0.2\n    counts_per_rev: 8192\n"
        "controller:\n  ros__parameters:\n    rate_hz: 500.0\n    k: 2.5\n    tau: 0.012\n"
        "    filter_cutoffs_hz: [80.0, 40.0]\n"
    )
    with ros_context(args=["--ros-args", "--params-file", str(path)]) as (ctx, _ex):
        plant = PlantNode(context=ctx)
        ctrl = ControllerNode(context=ctx)
        assert (plant.cfg.rate_hz, plant.cfg.uncertainty, plant.cfg.counts_per_rev) == (500.0, 0.2, 8192)
        assert ctrl.rt.controller.gains == Gains(2.5, 0.012, 0.002)
        assert ctrl.cfg.filter_cutoffs_hz == [80.0, 40.0]
        for n in (plant, ctrl):
            n.destroy_node()


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("    kk: 1.0\n", r"controller: unknown parameter 'kk' \(did you mean 'k'\?\)"),
        ("    k: 5\n", r"controller: k must be a double, got 5 \(write 5.0"),
        ("    tau: 0.0001\n", r"controller: tau=0.0001 s is outside its range \[0.005, 100\] s at 1000 Hz"),
    ],
)
def test_bad_yaml_parameters_are_reported_by_name(tmp_path, body, match):
    path = tmp_path / "bad.yaml"
    path.write_text("controller:\n  ros__parameters:\n" + body)
    with (
        ros_context(args=["--ros-args", "--params-file", str(path)]) as (ctx, _),
        pytest.raises(ConfigError, match=match),
    ):
        ControllerNode(context=ctx)


def test_use_sim_time_is_refused_once_running():
    with ros_context() as (ctx, ex):
        ctrl, client = _controller_alone(ctx, ex)
        res = _set(ex, client, use_sim_time=True)
        assert not res.successful and "use_sim_time is fixed at start" in res.reason
        assert not ctrl.get_parameter("use_sim_time").value


def _send(ex, senders, seconds: float) -> None:
    """Each sender (a callable of the sample index) sends once per millisecond on average, as a 1 kHz
    node does: every grid point passed since the last turn, so a slow turn sends a burst (a rate, not a wait)."""
    t0 = time.monotonic()
    sent = 0
    nodes = list(ex.get_nodes())
    while (now := time.monotonic()) < t0 + seconds:
        due = int((now - t0) * 1000) + 1
        for k in range(sent, due):
            for send in senders:  # each taken before the next: two processes' messages interleave so
                send(k)
                poll_step(ex, nodes, 0.0001)  # as spin_until: the nodes' polls run their deadlines
        sent = due
        poll_step(ex, nodes, 0.0005)


def _answering(probe, pub, volts: float):
    """A controller's sending: one command per sample the plant publishes."""
    from sensor_msgs.msg import JointState

    probe.create_subscription(JointState, "joint_states", lambda _m: pub.publish(Float64(data=volts)), 50)


def test_a_silent_second_voltage_publisher_changes_nothing():
    """An idle `ros2 topic pub`, a tool that opens a publisher: in the graph, but it sends nothing."""
    with ros_context() as (ctx, ex):
        plant, pub, states = _plant_alone(ctx, ex, command_timeout=5.0)
        intruder = plant.__class__.__mro__[1]("intruder", context=ctx)
        ex.add_node(intruder)
        intruder.create_publisher(Float64, "motor_voltage", 50)
        assert spin_until(ex, lambda: plant.source.publishers() == 2, 5.0)
        _answering(intruder, pub, 3.0)
        assert spin_until(ex, lambda: bool(states.msgs) and states.msgs[-1].data[6] == 3.0, 5.0)  # answered
        seen = len(states.msgs)
        spin_until(ex, lambda: False, 0.3)  # the loop runs: the plant's samples, the answers
        assert not plant.rt.exclusive_hold and plant.source.watch.episodes == 0
        applied = [m.data[6] for m in states.msgs[seen:]]
        assert len(applied) > 100 and set(applied) == {3.0}  # every sample under the one sender's command
        d = plant.diagnostics()
        assert (d["command_sources"], d["command_publishers"], d["exclusive_hold"]) == (1, 2, False)


@pytest.mark.wallclock
def test_a_second_voltage_sender_is_held_within_50_ms_of_its_first_messages_and_released_after():
    with ros_context() as (ctx, ex):
        plant, pub, states = _plant_alone(ctx, ex, command_timeout=5.0)
        intruder = plant.__class__.__mro__[1]("intruder", context=ctx)
        ex.add_node(intruder)
        second = intruder.create_publisher(Float64, "motor_voltage", 50)
        diag = Collector(intruder, "/diagnostics", DiagnosticArray)
        assert spin_until(
            ex, lambda: second.get_subscription_count() > 0 and plant.diag.pub.get_subscription_count(), 5.0
        )
        _answering(intruder, pub, 3.0)
        spin_until(ex, lambda: False, 0.1)
        assert not plant.rt.exclusive_hold
        first = time.monotonic()  # the fighter's first message goes out now
        fight = [lambda _k: second.publish(Float64(data=10.0))]
        _send(ex, fight, 0.2)
        assert plant.rt.exclusive_hold
        assert plant.source.watch.since - first <= 0.05, plant.source.watch.since - first
        seen = len(states.msgs)
        _send(ex, fight, 0.1)
        held = [m.data[6] == 0.0 for m in states.msgs[seen + 1 :]]
        # the hold was said on /diagnostics at once (the controller freezes on it), not at the 1 Hz status
        said = [m for m in diag.msgs if any(v.get("holding") is True for _, _, v in statuses([m], "plant"))]
        assert said, [v.get("holding") for _, _, v in statuses(diag.msgs, "plant")]
        # neither master is obeyed (this test loop sends for both: a stall of it that lets go of the
        # hold for a moment lets a sample or two through before the next messages show two again)
        assert len(held) > 50 and sum(held) >= 0.9 * len(held)
        plant._send_status()  # what /diagnostics says while the two send
        assert spin_until(ex, lambda: any(st[0] == "ERROR" for st in statuses(diag.msgs, "plant")), 5.0)
        assert [st for st in statuses(diag.msgs, "plant") if st[0] == "ERROR"][-1][:2] == (
            "ERROR",
            "more commands than samples on motor_voltage: a second sender, or one flooding "
            "(2 publishers in the graph): holding 0 V until one command per sample remains",
        )
        quiet = time.monotonic()  # the fighter stops sending; its publisher stays in the graph
        spin_until(ex, lambda: False, 0.2)
        assert not plant.rt.exclusive_hold and plant.source.publishers() == 2
        assert states.msgs[-1].data[6] == 3.0  # one sender again: obeyed
        assert plant.source.watch.episodes >= 1 and time.monotonic() - quiet < 1.0


@pytest.mark.parametrize("rate_hz", [50, 200, 1000])
def test_a_second_voltage_sender_beside_a_composed_controller_is_held_at_its_first_message_at_any_rate(rate_hz):
    """Composed, the plant knows its own controller's commands (topics.OwnPublisher): one that is
    not among them is another sender's, however slowly it sends and however late the controller
    answers."""
    with ros_context() as (ctx, ex):
        state = [Parameter("publish_true_state", value=True), Parameter("state_batch", value=1)]
        plant = PlantNode(context=ctx, parameter_overrides=state)
        ctrl = ControllerNode(context=ctx)
        intruder = plant.__class__.__mro__[1]("intruder", context=ctx)
        second = intruder.create_publisher(Float64, "motor_voltage", 50)
        states = Collector(intruder, "plant/state")
        for n in (plant, ctrl, intruder):
            ex.add_node(n)
        assert spin_until(ex, lambda: len(states.msgs) > 300 and second.get_subscription_count() > 0, 10.0)
        assert not plant.rt.exclusive_hold and plant.source.own.foreign == 0  # its own controller: one sender
        every = 1000 // rate_hz
        sent: list[float] = []

        def fight(k: int) -> None:
            if k % every == 0:
                sent.append(time.monotonic())
                second.publish(Float64(data=7.77))  # a value the law would not give exactly

        seen = len(states.msgs)
        _send(ex, [fight], 0.3)
        # each of its messages told from the controller's once taken (a loaded machine takes them late),
        # and none of the controller's taken for one of its
        assert spin_until(ex, lambda: plant.source.own.foreign == len(sent), 1.0), (plant.source.own, len(sent))
        assert plant.diagnostics()["command_not_own"] == len(sent)  # on /diagnostics too
        during = [m.data[6] for m in states.msgs[seen:]]
        assert 7.77 not in during and plant.source.own.episodes >= 1  # held from its first message: none applied
        episodes = plant.source.own.episodes
        assert spin_until(ex, lambda: not plant.rt.exclusive_hold, 1.0)  # it stopped: released
        quiet = len(states.msgs)
        assert spin_until(ex, lambda: len(states.msgs) > quiet + 200, 5.0)
        after = [m.data[6] for m in states.msgs[quiet:]]
        # obeyed again: the controller's resume (which may brake at the limit) is its own, not a second sender
        assert not plant.rt.exclusive_hold and plant.source.own.episodes == episodes and any(v != 0.0 for v in after)


@pytest.mark.parametrize("rate_hz", [50, 200, 1000])
def test_a_second_voltage_sender_beside_a_controller_in_another_process_is_held_at_its_first_message(rate_hz):
    """In a context of its own (what the plant knows of a controller in another process: nothing it
    sent), the controller tags each command with the sample it answers, and a command that answers
    none of the plant's samples is another sender's, however slowly it sends."""
    import threading

    from flexjoint_ros.nodes.entry import spin_loop

    with ros_context() as (ctx, ex), ros_context(domain_id=ctx.get_domain_id()) as (ctx2, ex2):
        state = [Parameter("publish_true_state", value=True), Parameter("state_batch", value=1)]
        plant = PlantNode(context=ctx, parameter_overrides=state)
        ctrl = ControllerNode(context=ctx2)
        ex2.add_node(ctrl)
        stop = threading.Event()
        apart = threading.Thread(target=spin_loop, args=(ex2, ctrl, stop), daemon=True)
        apart.start()
        try:
            intruder = plant.__class__.__mro__[1]("intruder", context=ctx)
            second = intruder.create_publisher(Float64, "motor_voltage", 50)
            states = Collector(intruder, "plant/state")
            for n in (plant, intruder):
                ex.add_node(n)
            assert spin_until(ex, lambda: len(states.msgs) > 300 and second.get_subscription_count() > 0, 10.0)
            d = plant.diagnostics()
            assert d["command_tagged"] and d["command_not_own"] == 0 and not plant.rt.exclusive_hold
            every = 1000 // rate_hz
            sent: list[float] = []

            def fight(k: int) -> None:
                if k % every == 0:
                    sent.append(time.monotonic())
                    second.publish(Float64(data=7.77))

            seen = len(states.msgs)
            _send(ex, [fight], 0.3)
            assert spin_until(ex, lambda: plant.source.foreign == len(sent), 1.0), (plant.source.foreign, len(sent))
            during = [m.data[6] for m in states.msgs[seen:]]
            assert 7.77 not in during and plant.source.tags.episodes >= 1  # held from its first: none applied
            assert plant.diagnostics()["command_not_own"] == len(sent)
            episodes = plant.source.tags.episodes
            assert spin_until(ex, lambda: not plant.rt.exclusive_hold, 1.0)  # it stopped: released
            quiet = len(states.msgs)
            assert spin_until(ex, lambda: len(states.msgs) > quiet + 200, 5.0)
            after = [m.data[6] for m in states.msgs[quiet:]]
            # obeyed again, and none of the controller's commands taken for another's
            assert not plant.rt.exclusive_hold and plant.source.tags.episodes == episodes
            assert any(v != 0.0 for v in after) and plant.source.foreign == len(sent)
        finally:
            stop.set()
            apart.join(5.0)


def test_the_controller_freezes_while_its_plant_says_it_holds_and_no_other_plant_can_say_it():
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    with ros_context() as (ctx, ex):
        ctrl, _probe, diag = _controller_and_a_probe(ctx, ex, DiagnosticArray, "/diagnostics")

        def say(name: str, holding: bool) -> None:
            kv = [KeyValue(key="holding", value="true" if holding else "false")]
            diag.publish(DiagnosticArray(status=[DiagnosticStatus(name=name, values=kv)]))

        say("lab/plant", True)  # another namespace's plant
        spin_until(ex, lambda: False, 0.2)
        assert not ctrl.rt.plant_holding
        say("plant", True)
        assert spin_until(ex, lambda: ctrl.rt.plant_holding, 2.0)
        say("plant", False)
        assert spin_until(ex, lambda: not ctrl.rt.plant_holding, 2.0)
        assert ctrl.diagnostics()["plant_holds"] == 1


def _plant_sample(pub, stamp_ns: int, msg):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    pub.publish(msg)


@pytest.mark.wallclock
def test_the_controller_measures_beside_a_silent_second_plant_and_holds_while_two_send():
    from sensor_msgs.msg import JointState

    with ros_context() as (ctx, ex):
        ctrl = ControllerNode(context=ctx)
        probe = ctrl.__class__.__mro__[1]("probe", context=ctx)
        volts = Collector(probe, "motor_voltage", Float64)
        a = probe.create_publisher(JointState, "joint_states", 50)
        b = probe.create_publisher(JointState, "joint_states", 50)  # a second plant, silent at first
        for n in (ctrl, probe):
            ex.add_node(n)
        assert spin_until(ex, lambda: a.get_subscription_count() > 0, 5.0)
        ma, mb = (
            JointState(name=["servo", "arm"], position=[0.0, 0.0]),
            JointState(name=["servo", "arm"], position=[0.1, 0.0]),
        )
        t0 = time.time_ns()
        plant_a = [lambda k: _plant_sample(a, t0 + k * 1_000_000, ma)]  # on its sample clock
        _send(ex, plant_a, 0.3)
        assert ctrl.rt.steps > 100 and not ctrl.source.holding  # the silent publisher changed nothing
        assert ctrl.diagnostics()["measurement_publishers"] == 2
        t1 = time.time_ns() + 500_000  # plant b's clock, half a sample off
        n = len(volts.msgs)
        _send(ex, [*plant_a, lambda k: _plant_sample(b, t1 + k * 1_000_000, mb)], 0.2)  # now both send
        # seen while both sent (a stall of this loaded test loop longer than two windows may have
        # let go of it since: the hold lasts while the evidence does), and 0 V all the while
        assert ctrl.source.watch.episodes >= 1 and ctrl.diagnostics()["measurement_publishers"] == 2
        zeros = [v.data for v in volts.msgs[n:]]
        assert max(len(r) for r in "".join("0" if v == 0.0 else "x" for v in zeros).split("x")) >= 20
        diag = Collector(probe, "/diagnostics", DiagnosticArray)
        ctrl._next_diag = 0.0  # its next poll reports at once, while the two send
        _send(ex, [*plant_a, lambda k: _plant_sample(b, t1 + (k + 200) * 1_000_000, mb)], 0.05)
        assert spin_until(ex, lambda: any(st[0] == "ERROR" for st in statuses(diag.msgs, "controller")), 5.0)
        assert [st for st in statuses(diag.msgs, "controller") if st[0] == "ERROR"][-1][:2] == (
            "ERROR",
            "two senders on joint_states (2 publishers in the graph): commanding 0 V until one remains",
        )


def test_the_reference_model_set_live_through_the_parameter_service_is_taken_and_a_bad_one_refused():
    from flexjoint_ros.core.model import unit_dc_reference

    duration = 3.0
    with ros_context() as (ctx, ex):
        plant, ctrl, probe, states = _lockstep_nodes(ctx, ex, duration)
        assert spin_until(ex, lambda: plant.rt.sim.t >= 1.0, 60.0)
        client = AsyncParameterClient(probe, "controller")
        assert client.wait_for_services(5.0)
        bad = _set(ex, client, reference_poles=[40.0, 0.6, 60.0, 80.0])
        assert not bad.successful and "faster than the loop can follow" in bad.reason, bad.reason
        fut = client.set_parameters(
            [Parameter("reference_model", value="poles"), Parameter("reference_poles", value=[15.0, 0.7, 25.0, 35.0])]
        )
        assert spin_until(ex, fut.done, 10.0) and all(r.successful for r in fut.result().results)
        n = int(duration / TS)
        assert spin_until(ex, lambda: plant.rt.done and len(states.msgs) >= n, 60.0)
        assert ctrl.rt.reference_changes >= 1
        assert ctrl.rt.controller.reference == unit_dc_reference([15.0, 0.7, 25.0, 35.0], "poles")
        assert ctrl.diagnostics()["reference_model"] == "poles"
    y = _tip(states, n)
    # 0.35 rad square of 5 s: with the faster model the tip reaches the set-point before the edge at 2.5 s
    assert abs(y[2400] - 0.35) < 0.01 and np.max(np.abs(y)) < 0.45


def test_a_double_array_set_through_the_parameter_service_is_taken_as_a_list():
    # rclpy hands a double array from the service over as array.array('d'): it was refused as "not a double array"
    with ros_context() as (ctx, ex):
        ctrl, client = _controller_alone(ctx, ex)
        assert _set(ex, client, feedback_poles=[25.0, 0.7, 35.0, 45.0]).successful
        assert ctrl.cfg.feedback_poles == [25.0, 0.7, 35.0, 45.0]
        assert _set(ex, client, reference_poles=[10.0, 1.0, 20.0, 30.0]).successful
        assert ctrl.cfg.reference_poles == [10.0, 1.0, 20.0, 30.0]


def _controller_beside_a_plant_and_a_forger(ctx, ex, bad: dict, **overrides):
    """A controller (with parameter ``overrides``); a probe collecting its commands; two publishers on
    joint_states, each with its message: the plant's good one, the forger's ``bad`` JointState."""
    from sensor_msgs.msg import JointState

    ctrl = ControllerNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    probe = ctrl.__class__.__mro__[1]("probe", context=ctx)
    volts = Collector(probe, "motor_voltage", Float64)
    a = probe.create_publisher(JointState, "joint_states", 50)
    b = probe.create_publisher(JointState, "joint_states", 50)
    for n in (ctrl, probe):
        ex.add_node(n)
    assert spin_until(ex, lambda: a.get_subscription_count() > 0 and b.get_subscription_count() > 0, 5.0)
    return ctrl, volts, (a, JointState(name=["servo", "arm"], position=[0.0, 0.0])), (b, JointState(**bad))


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ({"name": ["servo", "arm"], "position": [float("nan"), 0.0]}, "non_finite"),
        ({"name": ["motor", "link"], "position": [0.0, 0.0]}, "joint_names"),
        ({"name": ["servo"], "position": [0.0]}, "joint_names"),
    ],
    ids=["nan", "wrong-names", "one-joint"],
)
@pytest.mark.wallclock
def test_bad_measurements_from_a_second_publisher_are_each_rejected_and_are_not_a_second_sender(bad, reason):

    with ros_context() as (ctx, ex):
        ctrl, volts, (a, good), (b, junk) = _controller_beside_a_plant_and_a_forger(ctx, ex, bad)
        # the forger's first message may go before the controller's reader has matched it: one through
        # first, each taken (or lost before the match) before the next, so that none is still queued
        assert any(b.publish(junk) or spin_until(ex, lambda: ctrl.rt.rejected[reason] > 0, 0.05) for _ in range(100))
        base = ctrl.rt.rejected[reason]
        t0 = time.time_ns()
        sent = [base]

        def forge(k: int) -> None:
            # each taken before the next message: the controller's reader keeps only the newest, and a
            # message overtaken there is a matter of DDS, not of this rule
            _plant_sample(b, t0 + k * 1_000_000 + 500_000, junk)
            sent[0] += 1
            spin_until(ex, lambda: ctrl.rt.rejected[reason] >= sent[0], 0.05)

        last = [-1]

        def plant(k: int) -> None:  # on its sample clock, the sample of the wall-clock time it is sent at
            last[0] = max(last[0] + 1, (time.time_ns() - t0) // 1_000_000)
            _plant_sample(a, t0 + last[0] * 1_000_000, good)

        _send(ex, [plant, forge], 0.5)
        assert spin_until(ex, lambda: ctrl.rt.rejected[reason] >= sent[0], 1.0)
        # every bad message counted, under its reason, and nothing else changed: no hold, no 0 V from
        # them. Before, the first bad one started a hold, and none of the rest was counted.
        assert ctrl.rt.rejected[reason] == sent[0] and sent[0] > 100
        assert ctrl.source.watch.episodes == 0 and not ctrl.source.holding
        assert ctrl.rt.reinitialisations == 0 and ctrl.rt.steps + ctrl.rt.missed > 200
        assert len(volts.msgs) >= ctrl.rt.steps  # a command for every good sample


@pytest.mark.parametrize("bad", [{"name": ["motor", "link"], "position": [0.0, 0.0]}], ids=["wrong-names"])
def test_bad_measurements_sent_between_the_plants_samples_push_none_of_them_out(bad):
    """A second publisher at the plant's rate, its messages queued beside the plant's before the
    controller takes any: every sample of the plant is stepped on (none missed, none caught up over)
    and every bad message rejected. With a reader one deep, each bad message took a sample's place.
    (Lockstep: the samples are judged by their stamps only, not by the wall clock of this test loop.)"""

    with ros_context() as (ctx, ex):
        ctrl, volts, (a, good), (b, junk) = _controller_beside_a_plant_and_a_forger(ctx, ex, bad, lockstep=True)
        t0, n = 1_000_000_000, 200
        for k in range(n):  # a sample and a bad message in each turn, both queued before the controller takes any
            _plant_sample(a, t0 + k * 1_000_000, good)
            _plant_sample(b, t0 + k * 1_000_000 + 500_000, junk)
            taken = lambda k=k: ctrl.rt.steps + ctrl.rt.missed >= k + 1 and ctrl.rt.rejected["joint_names"] >= k + 1  # noqa: E731
            assert spin_until(ex, taken, 1.0), (k, ctrl.rt.steps, ctrl.rt.missed, dict(ctrl.rt.rejected))
        assert ctrl.rt.rejected["joint_names"] == n and ctrl.rt.missed == 0, (ctrl.rt.missed, dict(ctrl.rt.rejected))
        assert ctrl.rt.steps == n and ctrl.rt.reinitialisations == 0 and not ctrl.source.holding
        assert spin_until(ex, lambda: len(volts.msgs) >= n, 2.0)  # a command for every sample


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ({"name": ["servo", "arm"], "position": [float("nan"), 0.0]}, "non_finite"),
        ({"name": ["motor", "link"], "position": [0.0, 0.0]}, "joint_names"),
    ],
    ids=["nan", "wrong-names"],
)
def test_bad_measurements_delivered_faster_than_the_controller_takes_them_are_each_counted(bad, reason):
    """300 bad messages delivered while the controller takes none (a busy or preempted controller),
    thirty times what its short queue of joint_states holds: its census counts every one as rejected,
    and the plant's samples after them are each stepped on. With the short queue alone, the 290 it
    dropped were never seen, and 10 of 300 were counted. (Lockstep: judged by the stamps alone.)"""
    from sensor_msgs.msg import JointState

    with ros_context() as (ctx, ex):
        ctrl, volts, (a, good), _ = _controller_beside_a_plant_and_a_forger(ctx, ex, bad, lockstep=True)
        forger = ctrl.__class__.__mro__[1]("forger", context=ctx)
        ex.add_node(forger)
        b = forger.create_publisher(JointState, "joint_states", 1000)  # deep enough to keep the whole burst
        assert _matched_by_every_reader(ex, ctrl, b)
        n, junk = 300, JointState(**bad)
        for _ in range(n):
            b.publish(junk)
        assert b.wait_for_all_acked(Duration(seconds=5))  # in the controller's readers: none taken yet
        assert ctrl.rt.rejected[reason] == 0
        assert spin_until(ex, lambda: ctrl.rt.rejected[reason] >= n, 5.0), dict(ctrl.rt.rejected)
        t0 = 1_000_000_000
        for k in range(20):
            _plant_sample(a, t0 + k * 1_000_000, good)
            assert spin_until(ex, lambda k=k: ctrl.rt.steps >= k + 1, 1.0), (k, ctrl.rt.steps)
        assert ctrl.rt.rejected[reason] == n and sum(ctrl.rt.rejected.values()) == n  # each once
        assert ctrl.rt.steps == 20 and ctrl.rt.missed == 0 and not ctrl.source.holding
        assert spin_until(ex, lambda: len(volts.msgs) >= 20, 2.0)  # a command for every sample


def test_the_controllers_two_readers_of_joint_states_are_one_node_to_a_plant_waiting_for_readers():
    """The controller reads joint_states twice (its short queue and its census). A plant that waits
    for two readers (the controller and a recorder: flexjoint run --record-loop) counts nodes, so it
    does not start for the controller alone, as it did when it counted the readers it matched."""
    from sensor_msgs.msg import JointState

    from flexjoint_ros.nodes import topics

    with ros_context() as (ctx, ex):
        _ctrl, probe, pub = _controller_and_a_probe(ctx, ex, JointState, "joint_states")
        assert pub.get_subscription_count() == 2  # both of the controller's
        assert spin_until(ex, lambda: len(probe.get_subscriptions_info_by_topic("/joint_states")) == 2, 5.0)
        assert topics.reader_nodes(probe, pub) == 1
        probe.create_subscription(JointState, "joint_states", lambda _m: None, 10)  # a second node reading
        assert spin_until(ex, lambda: topics.reader_nodes(probe, pub) == 2, 5.0)


def test_a_thousand_bad_measurements_call_the_logger_once_not_a_thousand_times():
    """rclpy's own throttle finds its caller's frame before it looks at the time (about 500 us a
    call here, said or not): the node's warnings for bad messages look at the time first."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    with ros_context() as (ctx, _ex):
        ctrl = ControllerNode(context=ctx)
        calls: list[str] = []
        real = ctrl.get_logger()

        class Counting:
            def __getattr__(self, name):
                return getattr(real, name)

            def warn(self, text, **kwargs):
                calls.append(text)

        ctrl.get_logger = lambda: Counting()  # type: ignore[method-assign]
        bad = serialize_message(JointState(name=["motor", "link"], position=[0.0, 0.0]))
        t0 = time.monotonic()
        for _ in range(1000):
            ctrl._on_census(bad)  # (the census counts; the short queue only steps)
        seconds = time.monotonic() - t0
        assert ctrl.rt.rejected["joint_names"] == 1000  # each one counted
        assert 1 <= len(calls) <= 1 + int(seconds), (len(calls), seconds)  # and said once a second at most
        assert calls[0].startswith("ignored a measurement: no joint ['servo', 'arm'] in joint names")
        ctrl.destroy_node()
