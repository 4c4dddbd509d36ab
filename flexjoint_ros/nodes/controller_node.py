"""``controller``: the UDE sliding-mode controller on the plant's joint_states.

Subscribes ``joint_states`` and ``reference`` (std_msgs/Float64, overrides
u_m until a ``command_*`` parameter is set again); publishes ``motor_voltage``
(std_msgs/Float64, V, within +/- ``voltage_limit``) and
``controller/internals`` (std_msgs/Float64MultiArray, layout in
:data:`INTERNALS_LABELS`). ``trigger: measurement`` (default) steps once per
new measurement; ``trigger: timer`` on absolute deadlines at ``rate_hz`` on
the latest one. Measurement checks, the time base, catch-up and supervision
are :class:`ControllerRuntime`'s; this node moves messages and parameters.
"""

from __future__ import annotations

import json
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from flexjoint_ros.controller import UdeSmc
from flexjoint_ros.filters import PhaseEstimator
from flexjoint_ros.model import QuanserParams, phase_model, reference_preset
from flexjoint_ros.nodes.common import (
    ParameterBinding,
    control_publisher,
    control_qos,
    cpu_usage,
    final_log,
    run_node,
    set_realtime,
)
from flexjoint_ros.nodes.wire import JointStateCodec, encode_float64
from flexjoint_ros.params import CONTROLLER_PARAMS, ControllerConfig, safe_gain_ranges
from flexjoint_ros.runtime.controller import INTERNALS_LABELS, JOINT_NAMES, ControllerRuntime, ControlOutput

__all__ = ["INTERNALS_LABELS", "ControllerNode", "main"]


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        # k and tau limits depend on the (read-only) rate: give them to the descriptors.
        override = getattr(self, "_parameter_overrides", {}).get("rate_hz")
        ts = 1.0 / (float(override.value) if override is not None and isinstance(override.value, float) else 1000.0)
        self.binding = ParameterBinding(
            self, CONTROLLER_PARAMS, ControllerConfig, ranges=safe_gain_ranges(ts),
            constraints={
                "k": f"k <= 0.1/Ts = {0.1 / ts:g} 1/s: beyond it encoder quantisation rings the loop into the limit",
                "tau": f"tau >= 5 Ts = {5 * ts:g} s: below it encoder quantisation drives the UDE into the limit",
            },
        )  # fmt: skip
        self.binding.on_change = self._on_params
        cfg: ControllerConfig = self.binding.config
        self.cfg, self.executor_kind = cfg, cfg.executor
        if cfg.lockstep:
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        # use_sim_time is fixed from here on: flipping it would stop the loop's clock.
        self.add_on_set_parameters_callback(self._refuse_sim_time)
        nominal = QuanserParams()
        self.rt = ControllerRuntime(
            PhaseEstimator(
                nominal, sample_time=cfg.sample_time, cutoffs_hz=cfg.filter_cutoffs_hz, damping=cfg.filter_damping
            ),
            UdeSmc(phase_model(nominal), reference_preset(cfg.reference_model), cfg.gains,
                   voltage_limit=cfg.voltage_limit, anti_windup=cfg.anti_windup),
            cfg.command, cfg.sample_time, cfg.measurement_timeout,
            velocities_from_message=cfg.velocity_source == "message", lockstep=cfg.lockstep,
            timer_trigger=cfg.trigger == "timer",
        )  # fmt: skip
        qos = control_qos(cfg.qos_reliability)
        self.pub_u = control_publisher(self, Float64, "motor_voltage", qos)
        self.pub_int = control_publisher(self, Float64MultiArray, "controller/internals")
        # Depth 1: after a stall the reader holds only the newest sample, so the
        # controller never works through a backlog of history.
        newest = QoSProfile(depth=1, reliability=qos.reliability, durability=qos.durability)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, newest, raw=True)
        self._codec = JointStateCodec(JOINT_NAMES)
        # Best effort matches a publisher of either reliability (a user's script).
        self.create_subscription(Float64, "reference", self._on_reference, control_qos("best_effort"))
        self._int_msg = Float64MultiArray()
        self._rows: list[float] = []
        n = self._batch = cfg.internals_batch
        self._int_msg.layout.dim = [
            MultiArrayDimension(label="step", size=n, stride=n * 17),
            MultiArrayDimension(label=INTERNALS_LABELS, size=17, stride=17),
        ]
        self._rejected = 0
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) at the first measurement
        set_realtime(self, cfg.realtime_priority)
        self.get_logger().info(
            f"controller ready: k={cfg.k:g} 1/s, tau={cfg.tau:g} s, Ts={cfg.sample_time:g} s, "
            f"limit +/-{cfg.voltage_limit:g} V (anti-windup {cfg.anti_windup}), "
            f"trigger={'measurement (lockstep)' if cfg.lockstep else cfg.trigger}, "
            f"reference={cfg.reference_model}, velocities from {cfg.velocity_source}, executor {cfg.executor}"
        )

    def _refuse_sim_time(self, params: list[Parameter]) -> SetParametersResult:
        if any(p.name == "use_sim_time" for p in params):
            return SetParametersResult(successful=False, reason="use_sim_time is fixed at start (lockstep sets it)")
        return SetParametersResult(successful=True)

    def _on_params(self, old: ControllerConfig, new: ControllerConfig) -> None:
        self.cfg = new
        self.rt.controller.voltage_limit = new.voltage_limit
        self.rt.measurement_timeout = new.measurement_timeout
        command_changed = (old.command_shape, old.command_amplitude, old.command_period) != (
            new.command_shape, new.command_amplitude, new.command_period)  # fmt: skip
        self.rt.set_gains_and_command(
            new.gains if (old.k, old.tau) != (new.k, new.tau) else None, new.command if command_changed else None
        )

    def _on_reference(self, msg: Float64) -> None:
        if not self.rt.on_reference(msg.data):
            self.get_logger().warn(f"ignored a non-finite reference ({msg.data})", throttle_duration_sec=1.0)

    def _on_joint_states(self, data: bytes) -> None:
        if self._cpu0 is None:
            self._cpu0 = (time.process_time(), time.monotonic())
        # Read from the serialized bytes: the plant's shape directly, any other through rclpy (nodes/wire.py).
        stamp, names, positions, velocities = self._codec.decode(data)
        out = self.rt.on_measurement(stamp, names, positions, velocities, time.time())
        if out is not None:
            self._publish(out)
        elif sum(self.rt.rejected.values()) != self._rejected:
            self._rejected = sum(self.rt.rejected.values())
            self.get_logger().warn(
                f"ignored a measurement: {self.rt.last_reason} ({self._rejected} ignored so far)",
                throttle_duration_sec=1.0,
            )

    def _publish(self, out: ControlOutput) -> None:
        self.pub_u.publish(encode_float64(out.u))
        if out.internals:
            self._rows += out.internals
            if len(self._rows) >= 17 * self._batch:
                self._int_msg.data, self._rows = self._rows, []
                self.pub_int.publish(self._int_msg)

    def poll_timeout(self) -> float:
        now = time.time()
        return self.rt.next_wakeup(now) - now

    def poll(self) -> None:
        timeouts = self.rt.timeouts
        out = self.rt.tick(time.time())
        if out is not None:
            self._publish(out)
        if self.rt.timeouts != timeouts:
            self._flush_internals()  # the plant stopped (or stalled): no step waits in a batch
            self.get_logger().warn(
                f"no good measurement for {self.cfg.measurement_timeout:g} s: "
                + ("holding (lockstep)" if self.cfg.lockstep else "commanding 0 V")
            )

    def diagnostics(self) -> dict[str, object]:
        return {**self.rt.diagnostics(), **cpu_usage(self._cpu0), "executor": self.cfg.executor}

    def _flush_internals(self) -> None:
        """Publish a partial batch (its row count in the layout)."""
        if not self._rows or not self.context.ok():
            return
        n = len(self._rows) // 17
        msg = Float64MultiArray(data=self._rows)
        msg.layout.dim = [
            MultiArrayDimension(label="step", size=n, stride=n * 17),
            MultiArrayDimension(label=INTERNALS_LABELS, size=17, stride=17),
        ]
        self._rows = []
        self.pub_int.publish(msg)

    def close(self) -> None:
        self._flush_internals()
        final_log(self, "controller stopped: " + json.dumps(self.diagnostics()))


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
