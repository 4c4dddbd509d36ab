"""``plant``: the simulated Quanser rotary flexible joint with its encoders.

Publishes ``joint_states`` (``servo`` = theta, ``arm`` = alpha, quantised like the encoders;
the servo's effort is the voltage applied over the sample, V), ``plant/state`` (true state and
applied voltage, batched rows) and its status on ``/diagnostics`` (1 Hz); takes ``motor_voltage``
(V). The loop -- deadlines, sub-steps, watchdog, accounting -- is :class:`PlantRuntime`.
"""

from __future__ import annotations

import json
import time

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexjoint_ros.io.cdr import JointStateCodec, decode_float64, encode_clock
from flexjoint_ros.nodes import binding, build, entry, topics
from flexjoint_ros.nodes.diagnostics import DiagnosticsPublisher
from flexjoint_ros.parameters import PLANT_PARAMS, PlantConfig
from flexjoint_ros.runtime.plant import STATE_LABELS, PlantSample, joint_efforts
from flexjoint_ros.runtime.status import plant_banner, plant_status, plant_waiting_line


class PlantNode(entry.LoopNode):
    NAME = "plant"

    def __init__(self, **kwargs) -> None:
        super().__init__(self.NAME, **kwargs)
        self.binding = binding.ParameterBinding(self, PLANT_PARAMS, PlantConfig)
        self.binding.on_change = self._on_params
        cfg: PlantConfig = self.binding.config
        self.cfg, self.executor_kind = cfg, cfg.executor
        self.binding.fix_sim_time()
        self.rt = build.plant_runtime(cfg)
        qos = topics.control_qos(cfg.qos_reliability)
        self.pub_joint = topics.control_publisher(self, JointState, "joint_states", qos)
        self.state = topics.BatchedRows(self, "plant/state", "sample", STATE_LABELS, cfg.state_batch)
        self.diag, self._refused = DiagnosticsPublisher(self), entry.Throttle(self)  # a warning a second at most
        self.pub_clock = topics.control_publisher(self, Clock, "/clock") if cfg.lockstep else None
        self._commands = self.create_subscription(Float64, "motor_voltage", self._on_command, qos, raw=True)
        self.start = topics.latched_trigger(self, "plant/start", already=not cfg.wait_for_start)
        exclusive = cfg.exclusive_command
        self.source = topics.SingleSource(self, "motor_voltage", cfg.sample_time, exclusive=exclusive, answers=True)
        self._joint, self._codec = JointState(name=list(cfg.joint_names)), JointStateCodec(cfg.joint_names, effort=True)
        self._next_check = self._next_diag = time.monotonic()
        self._watchdog, self._missing, self._done_logged, self._held = entry.Edge(self), entry.Edge(self), False, False
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) when the loop started
        entry.set_realtime(self, cfg.realtime_priority)
        self.get_logger().info(plant_banner(cfg))

    def _on_params(self, old: PlantConfig, new: PlantConfig) -> None:
        self.cfg = new
        self.rt.sim.voltage_limit = self.rt.voltage_limit = new.voltage_limit
        self.rt.command_timeout, self.rt.stall_timeout = new.command_timeout, new.stall_timeout
        self.source.exclusive = new.exclusive_command

    def _on_command(self, data: bytes) -> None:
        if self.closed or self.rt.done:  # the loop or the run is over (entry.run_nodes): a command
            return  # still queued, or a stray 0 V of a controller timing out, steps nor judges anything
        refused, volts, now = self.rt.counters.refused_nonfinite, decode_float64(data), time.monotonic()
        self.rt.exclusive_hold = self.source.arrived(now, samples=self.rt.counters.published, data=data, value=volts)
        sample = self.rt.on_command(volts, now)
        if (n := self.rt.counters.refused_nonfinite) != refused:
            self._refused.warn(lambda: f"refused a non-finite command ({volts}); 0 V ({n} so far)")
        if self.cfg.lockstep:
            self._publish(sample)

    def _ready(self) -> bool:
        """The start trigger, the controller and (wait_for_subscribers) every reader are there."""
        n, c = self.cfg.wait_for_subscribers, self.cfg
        if not self.start.is_set() or not (c.lockstep or c.wait_for_controller):
            return self.start.is_set()
        # a writer matched to its own reader: the graph lists a controller's before discovery matches the two
        controller = self._commands.get_publisher_count() > 0 and self.count_subscribers("motor_voltage") >= n
        return controller and topics.reader_nodes(self, self.pub_joint) >= max(n, 1 if c.lockstep else 0)

    def poll_timeout(self) -> float:
        deadline = self.rt.next_deadline()
        return 0.02 if deadline is None else deadline - time.monotonic()

    def hold_until(self) -> float | None:
        return self.rt.pending_due()  # paced lockstep: the loop waits for this sample (entry.poll_step)

    def poll(self) -> None:
        now = time.monotonic()
        if not self.rt.started and now >= self._next_check:
            self._next_check = now + 0.02
            if self._ready():  # the sample clock's two ends read together: the log line took 0.7 ms
                now, wall_ns = time.monotonic(), time.time_ns()  # (stamps ahead of time by it, before)
                self._cpu0 = (time.process_time(), now)
                self._publish(self.rt.start(now, 0 if self.cfg.lockstep else wall_ns))
                self.get_logger().info("controller found: starting")
        if self.rt.started:
            self.rt.exclusive_hold = self.source.check(now, samples=self.rt.counters.published)
            self._publish(self.rt.tick(now))
        rt, timeout = self.rt, self.cfg.command_timeout  # the lines are formatted only when they are said
        back = lambda: f"commands are back after {rt.counters.longest_wait:.2f} s"  # noqa: E731
        self._missing.update(rt.peer_missing, lambda: plant_waiting_line(rt.diagnostics()), back)
        self._watchdog.update(
            rt.watchdog_active, lambda: f"no command for {timeout:g} s: hold 0 V", lambda: "commands are back"
        )
        # 5 Hz until started; a hold at once (for the controller). Paced: in the slack before a due sample
        slack = not self.rt.paced or self.rt.pending_due() is not None
        if entry.status_due(now, self._next_diag, slack) or self.rt.holding != self._held:
            self._next_diag, self._held = now + (1.0 if self.rt.started else 0.2), self.rt.holding
            self._send_status()

    def _send_status(self) -> None:
        d = self.diagnostics()
        self.diag.publish(*plant_status(d, command_timeout=self.cfg.command_timeout), d)

    def _publish(self, s: PlantSample | None) -> None:
        if s is None:
            if self.rt.done and not self._done_logged:
                self._done_logged = True
                self.state.flush()
                self.get_logger().info(f"duration reached: {self.rt.sim.steps} samples, t = {self.rt.sim.t:.3f} s")
                self._send_status()
            return
        self.source.published(s.stamp_ns)  # a command that answers it is the controller's (runtime/senders.py)
        # /clock only while something listens (use_sim_time, a recorder): the count costs far less
        if self.pub_clock is not None and self.pub_clock.get_subscription_count():
            self.pub_clock.publish(encode_clock(s.stamp_ns))  # serialized: no conversion (io/cdr.py)
        if self.cfg.publish_velocities:
            j = self._joint
            j.header.stamp.sec, j.header.stamp.nanosec = divmod(s.stamp_ns, 1_000_000_000)
            j.position, j.velocity, j.effort = list(s.positions), [s.state[2], s.state[3]], joint_efforts(s.applied)
            self.pub_joint.publish(j)
        else:  # serialized from a template: cheaper than rclpy's conversion (io/cdr.py)
            self.pub_joint.publish(self._codec.encode(s.stamp_ns, s.positions, joint_efforts(s.applied)))
        if self.cfg.publish_true_state:
            self.state.add((s.stamp_ns * 1e-9, s.t, *s.state, s.applied))

    def diagnostics(self) -> dict[str, object]:
        d = {**self.rt.diagnostics(), **entry.cpu_usage(self._cpu0), **self.source.diagnostics("command")}
        return {**d, "executor": self.cfg.executor, "state_readers": self.state.pub.get_subscription_count()}

    def close(self) -> None:
        self.state.flush(wait_s=2.0)
        entry.final_log(self, "plant stopped: " + json.dumps(self.diagnostics()))


def main(args: list[str] | None = None) -> int:
    return entry.run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
