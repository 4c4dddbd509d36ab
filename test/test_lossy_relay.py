"""Packet loss between the nodes on any machine: an in-process relay that drops a seeded fraction.

The plant and the controller run on one executor as in the composed bench, but the
controller's two loop topics are remapped to ``lossy/...`` and a relay node forwards
each message between the two names unless a seeded random draw drops it; both ways,
through DDS, at the nodes' own QoS. No kernel module, no root: it runs in CI
(``test_lossy_network.py`` keeps the real link with netem where the kernel has it).
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosutil import ros_context, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from flexjoint_ros.core.sampled import simulate_sampled
from flexjoint_ros.nodes import topics
from flexjoint_ros.nodes.controller_node import ControllerNode
from flexjoint_ros.nodes.plant_node import PlantNode
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, offline_scenario
from flexjoint_ros.runtime.status import ON_TIME_REQUIRED, WARN, plant_status

pytestmark = [pytest.mark.ros]

DURATION = 3.0
QOS = "best_effort"  # the setting for a lossy network: a lost sample is dropped, not resent late


class LossyRelay:
    """Forwards ``source -> target`` for each pair, dropping each message with probability ``loss``."""

    def __init__(self, node: Node, pairs: list[tuple[str, str, type]], loss: float, seed: int) -> None:
        self.rng = random.Random(seed)
        self.loss = loss
        self.passed = {src: 0 for src, _, _ in pairs}
        self.dropped = {src: 0 for src, _, _ in pairs}
        qos = topics.control_qos(QOS)
        for src, dst, msg_type in pairs:
            pub = node.create_publisher(msg_type, dst, qos)
            node.create_subscription(msg_type, src, lambda data, s=src, p=pub: self._relay(s, p, data), qos, raw=True)

    def _relay(self, src: str, pub, data: bytes) -> None:
        if self.rng.random() < self.loss:
            self.dropped[src] += 1
            return
        self.passed[src] += 1
        pub.publish(data)  # the serialized message as it came


def lossy_run(loss: float, seed: int):
    free = [Parameter("lockstep", value=False), Parameter("qos_reliability", value=QOS)]
    with ros_context() as (ctx, ex):
        plant = PlantNode(context=ctx, parameter_overrides=[*free, Parameter("duration", value=DURATION)])
        remap = ["--ros-args", "-r", "joint_states:=lossy/joint_states", "-r", "motor_voltage:=lossy/motor_voltage"]
        ctrl = ControllerNode(context=ctx, cli_args=remap, parameter_overrides=free)
        relay_node = Node("relay", context=ctx)
        relay = LossyRelay(
            relay_node,
            [("joint_states", "lossy/joint_states", JointState), ("lossy/motor_voltage", "motor_voltage", Float64)],
            loss,
            seed,
        )
        rows: list = []
        relay_node.create_subscription(Float64MultiArray, "controller/internals", rows.append, 100_000)
        for n in (plant, ctrl, relay_node):
            ex.add_node(n)
        assert spin_until(ex, lambda: plant.rt.done, 30.0), plant.diagnostics()
        at_end = ctrl.diagnostics()  # before the silence after the plant's last sample times it out
        spin_until(ex, lambda: False, 0.2)  # drain what is in flight
        e = np.concatenate([np.reshape(m.data, (-1, 17)) for m in rows])[:, 8]  # tracking_error
        return relay, plant.diagnostics(), at_end, e


@pytest.mark.wallclock
@pytest.mark.parametrize(("loss", "seed"), [(0.05, 1), (0.2, 2)])
def test_a_lossy_link_between_the_nodes_is_caught_up_over_without_a_trip_or_a_restart(loss, seed):
    relay, plant, ctrl, e = lossy_run(loss, seed)
    samples, commands = relay.passed["joint_states"], relay.passed["lossy/motor_voltage"]
    lost_samples = relay.dropped["joint_states"]
    # the relay dropped about the seeded fraction of each stream (the loss is real)
    for src in relay.passed:
        n = relay.passed[src] + relay.dropped[src]
        assert n > 0.5 * DURATION / 1e-3 and abs(relay.dropped[src] / n - loss) < 0.05, (src, relay.dropped)
    # the plant kept stepping on the commands that came (the watchdog needs 50 ms of silence)
    assert plant["watchdog_trips"] == 0 and commands > 0
    # the controller stepped over every lost sample (interpolated, not sent) and never restarted
    assert ctrl["reinitialisations"] == 0 and ctrl["timeouts"] == 0
    assert ctrl["missed"] >= lost_samples, (ctrl["missed"], lost_samples)
    assert ctrl["steps"] + ctrl["missed"] + ctrl["backlog_samples"] >= samples  # (a late burst: stepped, no command)
    # tracking: within the free-running bound of the clean loop (test_nodes.py), loss or not
    bound = float(
        simulate_sampled(
            offline_scenario(
                PlantConfig.from_params({}), ControllerConfig.from_params({}), duration=DURATION, delay_steps=1
            )
        ).rms_tracking_error
    )
    rms = float(np.sqrt(np.mean(e**2)))
    # Where the plant held real time. Where it did not, the filtered loop can ring on the wall clock
    # (docs/explanation/real-time.md#late-messages-and-the-velocity-source), as in test_nodes.py's
    # free-running test, and the plant must say that its run is not representative.
    if plant["on_time_fraction"] >= ON_TIME_REQUIRED:
        assert rms <= 1.5 * bound + math.pi / 4096, (rms, bound, ctrl, plant)
    else:
        level, line = plant_status(plant, command_timeout=0.05)
        assert level == WARN and line.startswith("real time not held"), (level, line, rms, plant)
