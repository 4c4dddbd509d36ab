"""``controller``: the UDE sliding-mode controller on the plant's joint_states.

Subscribes ``joint_states`` and ``reference`` (std_msgs/Float64: u_m until a
``command_*`` parameter is set again); publishes ``motor_voltage`` (V, within
+/- ``voltage_limit``) and ``controller/internals`` (batched rows of
``INTERNALS_LABELS``), and its status on ``/diagnostics`` (1 Hz). Checks, time
base, catch-up, supervision and the timer trigger are :class:`ControllerRuntime`'s;
this node moves messages and parameters.
"""

from __future__ import annotations

import json
import time

from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexjoint_ros.io.cdr import JointStateCodec, encode_float64
from flexjoint_ros.nodes import binding, build, entry, topics
from flexjoint_ros.nodes.diagnostics import DiagnosticsPublisher
from flexjoint_ros.parameters import CONTROLLER_PARAMS, ControllerConfig, gain_descriptors
from flexjoint_ros.runtime.controller import INTERNALS_LABELS, ControlOutput
from flexjoint_ros.runtime.senders import tag_command
from flexjoint_ros.runtime.status import controller_banner, controller_status

__all__ = ["INTERNALS_LABELS", "ControllerNode", "main"]


class ControllerNode(entry.LoopNode):
    NAME = "controller"

    def __init__(self, **kwargs) -> None:
        super().__init__(self.NAME, **kwargs)
        self.binding = binding.ParameterBinding(self, CONTROLLER_PARAMS, ControllerConfig, describe=gain_descriptors)
        self.binding.on_change = self._on_params
        cfg: ControllerConfig = self.binding.config
        self.cfg, self.executor_kind = cfg, cfg.executor
        # Only a lockstep timer needs /clock; stepped on each sample, time is the samples' stamps (docs/benchmarks.md)
        on_clock = cfg.lockstep and cfg.trigger == "timer"
        if on_clock:
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.binding.fix_sim_time()
        self.rt = build.controller_runtime(cfg)
        qos = topics.control_qos(cfg.qos_reliability)
        self.pub_u = topics.OwnPublisher(self, Float64, "motor_voltage", qos)  # a plant beside it knows it
        self.internals = topics.BatchedRows(self, "controller/internals", "step", INTERNALS_LABELS, cfg.internals_batch)
        # A short queue (topics.MEASUREMENT_DEPTH): a second publisher's messages do not push the plant's out
        queue = QoSProfile(depth=topics.MEASUREMENT_DEPTH, reliability=qos.reliability, durability=qos.durability)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, queue, raw=True)
        # ...and the census, CENSUS_DEPTH deep, that only judges each one: what the short queue drops is counted
        queue.depth = topics.CENSUS_DEPTH
        self.create_subscription(JointState, "joint_states", self._on_census, queue, raw=True)
        self._codec = JointStateCodec(cfg.joint_names, effort=True)  # the plant's shape (its applied voltage)
        self.source = topics.SingleSource(self, "joint_states", cfg.sample_time, exclusive=cfg.exclusive_command)
        topics.watch_plant_hold(self, self.rt.on_plant_hold)  # 0 V held against the commands: frozen
        ref_qos = topics.control_qos("best_effort")  # matches a publisher of either reliability (a script)
        self.create_subscription(Float64, "reference", self._on_reference, ref_qos)
        if on_clock:  # lockstep on /clock: the timer steps on the sample stamped at its time
            self.create_timer(
                cfg.sample_time, lambda: self._publish(self.rt.on_timer(self.get_clock().now().nanoseconds))
            )
        self._rejected = self._reported = 0
        self._warn_rejected, self._warn_reference = entry.Throttle(self), entry.Throttle(self)
        stamp = (lambda: self.rt.sample_clock_ns) if cfg.lockstep and not on_clock else None  # simulated time
        self.diag, self._next_diag, self._sent = DiagnosticsPublisher(self, stamp), 0.0, False
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) at the first measurement
        entry.set_realtime(self, cfg.realtime_priority)
        self.get_logger().info(controller_banner(cfg))

    def _on_params(self, old: ControllerConfig, new: ControllerConfig) -> None:
        self.cfg, self._next_diag = new, 0.0  # the new values on /diagnostics at the next poll
        self.source.exclusive = new.exclusive_command
        build.retune_controller(self.rt, old, new)

    def _on_reference(self, msg: Float64) -> None:
        if not self.rt.on_reference(msg.data):
            self._warn_reference.warn(lambda: f"ignored a non-finite reference ({msg.data})")

    def _on_census(self, data: bytes) -> None:
        plants = self._codec.finite(data) and not self.rt.velocities_from_message  # (read, not decoded)
        if not (self.closed or plants) and self.rt.accept(*self._codec.decode(data)[1:4]) is None:  # counted
            self._warn_if_rejected()

    def _on_joint_states(self, data: bytes) -> None:
        if self.closed:
            return  # the loop is over: what was still queued is not a step (entry.run_nodes)
        self._cpu0 = self._cpu0 or (time.process_time(), time.monotonic())  # (at the first measurement)
        stamp, names, positions, velocities, efforts = self._codec.decode(data)  # from the bytes (io/cdr.py)
        if (parsed := self.rt.accept(names, positions, velocities, count=False)) is None:
            return  # the census counted it; and a bad message is not a plant
        if self.source.arrived(time.monotonic(), stamp):  # two plants: re-init after
            self.rt.stale = True
            self.pub_u.publish(encode_float64(0.0))
            return
        out = self.rt.on_measurement(stamp, names, positions, velocities, time.time(), parsed=parsed, efforts=efforts)
        self._publish(out)
        if out is None:
            self._warn_if_rejected()  # its stamp (stale, ahead, not advancing)

    def _warn_if_rejected(self) -> None:
        if (n := sum(self.rt.rejected.values())) != self._rejected:
            self._rejected, why = n, self.rt.last_reason
            self._warn_rejected.warn(lambda: f"ignored a measurement: {why} ({n} ignored so far)")

    def _publish(self, out: ControlOutput | None) -> None:
        if out is not None:
            self.pub_u.publish(encode_float64(tag_command(out.u, self.rt.sample_clock_ns)))  # its sample (senders.py)
            self._sent = True
            if out.internals:
                self.internals.add(out.internals)

    def poll_timeout(self) -> float:
        now = time.time()
        return self.rt.next_wakeup(now) - now

    def poll(self) -> None:
        timeouts = self.rt.timeouts
        self._publish(self.rt.tick(time.time()))
        if self.rt.timeouts != timeouts:
            self.internals.flush()  # the plant stopped or stalled: no step waits in a batch
            what = "holding (lockstep)" if self.cfg.lockstep else "commanding 0 V"
            self.get_logger().warn(f"no good measurement for {self.cfg.measurement_timeout:g} s: {what}")
        # lockstep: the status goes in the slack after a command, not before one
        now, sent, self._sent = time.monotonic(), self._sent, False
        if entry.status_due(now, self._next_diag, sent or not self.cfg.lockstep):
            self._next_diag, d = now + (1.0 if self.rt.started else 0.2), self.diagnostics()  # 5 Hz until started
            n, self._reported = self._rejected - self._reported, self._rejected
            status = controller_status(d, stale=self.rt.stale, new_rejections=n, last_reason=self.rt.last_reason)
            self.diag.publish(*status, d)

    def diagnostics(self) -> dict[str, object]:
        d = {**self.rt.diagnostics(), **entry.cpu_usage(self._cpu0), **self.source.diagnostics("measurement")}
        d["internals_readers"] = self.internals.pub.get_subscription_count()
        c = self.cfg  # the gains as set now: the live view shows them
        return {**d, "executor": c.executor, "reference_model": c.reference_model, "k": c.k, "tau": c.tau}

    def close(self) -> None:
        self.internals.flush(wait_s=2.0)
        entry.final_log(self, "controller stopped: " + json.dumps(self.diagnostics()))


def main(args: list[str] | None = None) -> int:
    return entry.run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
