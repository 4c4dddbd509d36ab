"""``hardware``: the real rig through a Quanser HIL board, in the simulated plant's seat.

Publishes ``joint_states`` (``servo`` = theta, ``arm`` = alpha, radians from the encoders' counts),
``plant/state`` (the encoders' angles, their backward differences and the voltage at the
amplifier, batched rows) and its status on ``/diagnostics`` (the raw counts, the counters, a fault
as an ERROR); takes ``motor_voltage`` (V). ``~/clear_fault`` (std_srvs/Trigger) ends a latched
angle limit on purpose. The board's calls and the safety rules are :class:`HardwareRuntime`'s;
the board's clock paces the loop (``task_read_encoder``). On every exit -- SIGINT, SIGTERM, an
exception, a lost board, an expired watchdog -- 0 V is written, then the watchdog and the task are
stopped and the board closed.
"""

from __future__ import annotations

import dataclasses
import json
import time

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from flexjoint_ros.errors import ConfigError
from flexjoint_ros.io.cdr import JointStateCodec, decode_float64
from flexjoint_ros.nodes import binding, build, entry, topics
from flexjoint_ros.nodes.diagnostics import DiagnosticsPublisher
from flexjoint_ros.parameters import HARDWARE_PARAMS, HardwareConfig
from flexjoint_ros.runtime.hardware import HardwareSample, board_message
from flexjoint_ros.runtime.plant import STATE_LABELS, joint_efforts
from flexjoint_ros.runtime.status import hardware_banner, hardware_status

__all__ = ["HardwareNode", "main"]


class HardwareNode(entry.LoopNode):
    NAME = "hardware"

    def __init__(self, **kwargs) -> None:
        super().__init__(self.NAME, **kwargs)
        self.binding = binding.ParameterBinding(self, HARDWARE_PARAMS, HardwareConfig)
        self.binding.on_change = self._on_params
        cfg: HardwareConfig = self.binding.config
        self.cfg, self.executor_kind = cfg, cfg.executor
        self.binding.fix_sim_time()
        self.rt = build.hardware_runtime(cfg)  # ConfigError (one line) where quanser.hardware is missing
        try:
            self.rt.open()
        except Exception as exc:
            errors = self.rt.close()
            msg = f"hardware: {cfg.card_type} {cfg.card_id}: {board_message(exc)}"
            raise ConfigError(msg + (f" (closing: {'; '.join(errors)})" if errors else "")) from None
        qos = topics.control_qos(cfg.qos_reliability)
        self.pub_joint = topics.control_publisher(self, JointState, "joint_states", qos)
        self.state = topics.BatchedRows(self, "plant/state", "sample", STATE_LABELS, cfg.state_batch)
        self.diag = DiagnosticsPublisher(self)
        self.create_subscription(Float64, "motor_voltage", self._on_command, qos, raw=True)
        self.create_service(Trigger, "~/clear_fault", self._on_clear)
        self.start = topics.latched_trigger(self, "plant/start", already=not cfg.wait_for_start)
        exclusive = cfg.exclusive_command  # judged as the plant judges it: more commands than samples is two
        self.source = topics.SingleSource(self, "motor_voltage", cfg.sample_time, exclusive=exclusive, answers=True)
        self._codec = JointStateCodec(cfg.joint_names, effort=True)  # the servo's: the voltage held
        self._prev: HardwareSample | None = None
        self._close_errors: list[str] = []
        self._next_diag, self.stop_requested = time.monotonic(), False
        self._reported: tuple[str | None, str | None] = (None, None)
        self._cpu0: tuple[float, float] | None = None  # (CPU, wall) when the loop started, as the plant's
        entry.set_realtime(self, cfg.realtime_priority)
        self.get_logger().info(hardware_banner(cfg))

    def _on_params(self, old: HardwareConfig, new: HardwareConfig) -> None:
        self.cfg = new
        s = self.rt.settings
        self.rt.settings = dataclasses.replace(s, voltage_limit=new.voltage_limit, command_timeout=new.command_timeout)
        self.source.exclusive = new.exclusive_command

    def _on_command(self, data: bytes) -> None:
        if self.closed:
            return
        now, volts = time.monotonic(), decode_float64(data)
        self.rt.exclusive_hold = self.source.arrived(now, samples=self.rt.counters.samples, value=volts)
        self.rt.on_command(volts, now)

    def _on_clear(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.rt.clear_fault()
        self.get_logger().info(f"clear_fault: {response.message}")
        self._next_diag = 0.0
        return response

    def poll_timeout(self) -> float:
        if not self.start.is_set():
            return 0.02
        return self.rt.next_due() - time.monotonic()

    def poll(self) -> None:
        if self.rt.failed is not None or self.rt.closed:
            return
        if self.start.is_set() and time.monotonic() >= self.rt.next_due() - 5e-5:
            if self._cpu0 is None:
                self._cpu0 = (time.process_time(), time.monotonic())
            s = self.rt.read()  # blocks on the board's clock for at most the 50 us left
            if s is not None:
                self.rt.exclusive_hold = self.source.check(time.monotonic(), samples=self.rt.counters.samples)
                self._publish(s)
            if self.cfg.duration and s is not None and s.index + 1 >= round(self.cfg.duration * self.cfg.rate_hz):
                # as the simulated plant: done, and up until stopped; the board at 0 V and closed now
                self._close_errors = self.rt.close()
                self.state.flush()
                self.get_logger().info(f"duration reached: {s.index + 1} samples, t = {s.t:.3f} s; board closed at 0 V")
        now = time.monotonic()
        state = (self.rt.fault, self.rt.failed)
        if state != self._reported:
            self._reported = state
            if self.rt.failed:
                self.get_logger().error(f"stopped: {self.rt.failed}")
                self.stop_requested = True
            elif self.rt.fault:
                self.get_logger().error(self.rt.fault)
            self._next_diag = 0.0
        if now >= self._next_diag:
            self._next_diag = now + 1.0
            d = self.diagnostics()
            self.diag.publish(*hardware_status(self.rt), d)

    def _publish(self, s: HardwareSample) -> None:
        self.source.published(s.stamp_ns)  # a command that answers it is the controller's (runtime/senders.py)
        self.pub_joint.publish(self._codec.encode(s.stamp_ns, s.positions, joint_efforts(s.applied)))
        if self.cfg.publish_true_state:
            prev, ts = self._prev, self.cfg.sample_time
            dt = ts if prev is None else (s.index - prev.index) * ts
            vel = (0.0, 0.0) if prev is None else tuple((a - b) / dt for a, b in zip(s.positions, prev.positions))
            self.state.add((s.stamp_ns * 1e-9, s.t, *s.positions, *vel, s.applied))
        self._prev = s

    def diagnostics(self) -> dict[str, object]:
        d = {**self.rt.diagnostics(), **entry.cpu_usage(self._cpu0), **self.source.diagnostics("command")}
        return {**d, "executor": self.cfg.executor, "state_readers": self.state.pub.get_subscription_count()}

    def close(self) -> int | None:
        errors = self._close_errors + self.rt.close()  # 0 V first, then watchdog_stop, task_stop, task_delete, close
        self.state.flush(wait_s=1.0)
        entry.final_log(self, "hardware stopped: " + json.dumps({**self.diagnostics(), "close_errors": errors}))
        return 1 if self.rt.failed else None


def main(args: list[str] | None = None) -> int:
    return entry.run_node(HardwareNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
