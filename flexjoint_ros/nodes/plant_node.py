"""``plant``: the simulated Quanser rotary flexible joint with its encoders.

Publishes ``joint_states`` (sensor_msgs/JointState: ``servo`` = theta, ``arm``
= alpha, positions quantised like the encoders), ``plant/state`` (the true
state, with ``publish_true_state``) and ``plant/diagnostics`` (JSON, 1 Hz);
takes ``motor_voltage`` (std_msgs/Float64, volts). The loop -- sample
deadlines, sub-steps, watchdog, accounting -- is :class:`PlantRuntime`; this
node moves its samples and commands to and from DDS.
"""

from __future__ import annotations

import json
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64, Float64MultiArray, MultiArrayDimension, String

from flexjoint_ros.nodes.common import (
    ParameterBinding,
    control_publisher,
    control_qos,
    cpu_usage,
    final_log,
    run_node,
    set_realtime,
)
from flexjoint_ros.nodes.wire import JointStateCodec, decode_float64
from flexjoint_ros.params import PLANT_PARAMS, PlantConfig
from flexjoint_ros.plant import PlantSimulator
from flexjoint_ros.runtime.controller import JOINT_NAMES
from flexjoint_ros.runtime.plant import PlantRuntime, PlantSample
from flexjoint_ros.simulation import physical_matrices

SUBSTEPS = 10
STATE_LABELS = "stamp,t,theta,alpha,theta_dot,alpha_dot,voltage"


class PlantNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("plant", **kwargs)
        self.binding = ParameterBinding(self, PLANT_PARAMS, PlantConfig)
        self.binding.on_change = self._on_params
        cfg: PlantConfig = self.binding.config
        self.cfg, self.executor_kind = cfg, cfg.executor
        A, B = physical_matrices(cfg.true_params, cfg.uncertainty)
        sim = PlantSimulator(
            A, B, sample_time=cfg.sample_time, substeps=1 if cfg.lockstep else SUBSTEPS,
            voltage_limit=cfg.voltage_limit, disturbance=cfg.disturbance, counts_per_rev=cfg.counts_per_rev,
            x0=cfg.initial_state,
        )  # fmt: skip
        self.rt = PlantRuntime(
            sim, cfg.sample_time, cfg.voltage_limit, cfg.command_timeout, lockstep=cfg.lockstep,
            max_steps=round(cfg.duration * cfg.rate_hz) if cfg.duration > 0 else None,
        )  # fmt: skip
        qos = control_qos(cfg.qos_reliability)
        self.pub_joint = control_publisher(self, JointState, "joint_states", qos)
        self.pub_state = control_publisher(self, Float64MultiArray, "plant/state")
        self.pub_diag = self.create_publisher(String, "plant/diagnostics", 10)
        self.pub_clock = control_publisher(self, Clock, "/clock") if cfg.lockstep else None
        self.create_subscription(Float64, "motor_voltage", self._on_command, qos, raw=True)
        self._start_requested = not cfg.wait_for_start
        if cfg.wait_for_start:
            latched = QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            )
            self.create_subscription(Empty, "plant/start", self._on_start, latched)
        self._joint = JointState(name=list(JOINT_NAMES))
        self._codec = JointStateCodec(JOINT_NAMES)
        self._state_msg = Float64MultiArray()
        self._rows: list[float] = []
        n = self._batch = cfg.state_batch
        self._state_msg.layout.dim = [
            MultiArrayDimension(label="sample", size=n, stride=7 * n),
            MultiArrayDimension(label=STATE_LABELS, size=7, stride=7),
        ]
        self._next_check = self._next_diag = time.monotonic()
        self._warned_watchdog = self._done_logged = False
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) when the loop started
        set_realtime(self, cfg.realtime_priority)
        self.get_logger().info(
            f"plant ready: {cfg.rate_hz:g} Hz, {'lockstep' if cfg.lockstep else 'free-running'}, "
            f"limit +/-{cfg.voltage_limit:g} V, {cfg.counts_per_rev} counts/rev, disturbance "
            f"{cfg.disturbance_amplitude:g} V at {cfg.disturbance_frequency_hz:.4g} Hz, "
            f"uncertainty {cfg.uncertainty:+.0%}, "
            f"executor {cfg.executor}; holding 0 V until the first command on motor_voltage"
        )

    def _on_params(self, old: PlantConfig, new: PlantConfig) -> None:
        self.cfg = new
        self.rt.sim.voltage_limit = self.rt.voltage_limit = new.voltage_limit
        self.rt.command_timeout = new.command_timeout

    def _on_start(self, _msg: Empty) -> None:
        self._start_requested = True

    def _on_command(self, data: bytes) -> None:
        refused = self.rt.counters.refused_nonfinite
        volts = decode_float64(data)
        sample = self.rt.on_command(volts, time.monotonic())
        if self.rt.counters.refused_nonfinite != refused:
            self.get_logger().warn(
                f"refused a non-finite command ({volts}); applying 0 V "
                f"({self.rt.counters.refused_nonfinite} refused so far)", throttle_duration_sec=1.0,
            )  # fmt: skip
        if self.cfg.lockstep:
            self._publish(sample)

    def _ready(self) -> bool:
        """The controller (and, with wait_for_subscribers, every reader) is there."""
        n = self.cfg.wait_for_subscribers
        if not (self.cfg.lockstep or self.cfg.wait_for_controller):
            return self._start_requested
        return (
            self.count_publishers("motor_voltage") > 0
            and self.pub_joint.get_subscription_count() >= max(n, 1 if self.cfg.lockstep else 0)
            and self.count_subscribers("motor_voltage") >= n
            and self._start_requested
        )

    def poll_timeout(self) -> float:
        deadline = self.rt.next_deadline()
        return 0.02 if deadline is None else deadline - time.monotonic()

    def poll(self) -> None:
        now = time.monotonic()
        if not self.rt.started and now >= self._next_check:
            self._next_check = now + 0.02
            if self._ready():
                self.get_logger().info("controller found: starting")
                self._cpu0 = (time.process_time(), now)
                self._publish(self.rt.start(now, 0 if self.cfg.lockstep else time.time_ns()))
        if self.rt.started:
            self._publish(self.rt.tick(now))
        if self.rt.watchdog_active != self._warned_watchdog:
            self._warned_watchdog = self.rt.watchdog_active
            if self._warned_watchdog:
                self.get_logger().warn(f"no command for {self.cfg.command_timeout:g} s: holding 0 V")
            else:
                self.get_logger().info("commands are back; watchdog released")
        if now >= self._next_diag:
            self._next_diag = now + 1.0
            self._publish_diagnostics()

    def _publish(self, s: PlantSample | None) -> None:
        if s is None:
            if self.rt.done and not self._done_logged:
                self._done_logged = True
                self._flush_state()
                self.get_logger().info(f"duration reached: {self.rt.sim.steps} samples, t = {self.rt.sim.t:.3f} s")
                self._publish_diagnostics()
            return
        sec, nsec = divmod(s.stamp_ns, 1_000_000_000)
        if self.pub_clock is not None:
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = sec, nsec
            self.pub_clock.publish(clock)
        if self.cfg.publish_velocities:
            j = self._joint
            j.header.stamp.sec, j.header.stamp.nanosec = sec, nsec
            j.position, j.velocity = list(s.positions), [s.state[2], s.state[3]]
            self.pub_joint.publish(j)
        else:  # serialized from a template: half the cost of a publish (nodes/wire.py)
            self.pub_joint.publish(self._codec.encode(s.stamp_ns, s.positions))
        if self.cfg.publish_true_state:
            self._rows += (s.stamp_ns * 1e-9, s.t, *s.state, s.applied)
            if len(self._rows) >= 7 * self._batch:
                self._state_msg.data, self._rows = self._rows, []
                self.pub_state.publish(self._state_msg)

    def diagnostics(self) -> dict[str, object]:
        return {**self.rt.diagnostics(), **cpu_usage(self._cpu0), "executor": self.cfg.executor}

    def _publish_diagnostics(self) -> None:
        self.pub_diag.publish(String(data=json.dumps(self.diagnostics())))

    def _flush_state(self) -> None:
        """Publish a partial batch of plant/state (its row count in the layout)."""
        if not self._rows or not self.context.ok():
            return
        n = len(self._rows) // 7
        msg = Float64MultiArray(data=self._rows)
        msg.layout.dim = [
            MultiArrayDimension(label="sample", size=n, stride=7 * n),
            MultiArrayDimension(label=STATE_LABELS, size=7, stride=7),
        ]
        self._rows = []
        self.pub_state.publish(msg)

    def close(self) -> None:
        self._flush_state()
        final_log(self, "plant stopped: " + json.dumps(self.diagnostics()))


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
