"""``plant``: the simulated Quanser rotary flexible joint with its encoders.

Publishes ``joint_states`` (sensor_msgs/JointState: ``servo`` = theta, ``arm``
= alpha, positions quantised like the encoders), ``plant/state`` (the true
state, for evaluation) and ``plant/diagnostics`` (JSON counters, 1 Hz);
takes ``motor_voltage`` (std_msgs/Float64, volts).

Free-running, a timer at ``rate_hz`` advances the joint one sample per tick,
in ``SUBSTEPS`` exact sub-steps, each holding the latest command that had
arrived by its start, as a DAC updates when a command arrives: a command that
comes 0.6 ms into a 1 ms sample acts from 0.6 ms on, to 0.1 ms. With
``lockstep`` the plant publishes ``/clock`` and advances one whole sample per
command received, so a run is deterministic and equals the offline simulation.

Safety, like the Quanser HIL watchdog: no command for ``command_timeout`` ->
0 V and one warning; a NaN or infinite command -> refused, counted, 0 V; beyond
``voltage_limit`` -> saturated, counted.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64, Float64MultiArray, MultiArrayDimension, String

from flexjoint_ros.nodes.common import ParameterBinding, control_publisher, control_qos, final_log, run_node
from flexjoint_ros.params import PLANT_PARAMS, PlantConfig
from flexjoint_ros.plant import PlantSimulator
from flexjoint_ros.simulation import physical_matrices

JOINT_NAMES = ["servo", "arm"]
SUBSTEPS = 10
STATE_LABELS = "stamp,t,theta,alpha,theta_dot,alpha_dot,voltage"


class LatencyLog:
    """Ring buffer of latencies, seconds."""

    def __init__(self, size: int = 1 << 17) -> None:
        self._buf = np.zeros(size)
        self._n = 0

    def add(self, value: float) -> None:
        self._buf[self._n % self._buf.size] = value
        self._n += 1

    def percentiles(self, *q: float) -> list[float | None]:
        n = min(self._n, self._buf.size)
        if n == 0:
            return [None for _ in q]
        return [float(v) for v in np.percentile(self._buf[:n], q)]


class PlantNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("plant", **kwargs)
        self.binding = ParameterBinding(self, PLANT_PARAMS, PlantConfig)
        self.binding.on_change = self._on_params
        cfg: PlantConfig = self.binding.config
        self.cfg = cfg
        A, B = physical_matrices(cfg.true_params, cfg.uncertainty)
        self.substeps = 1 if cfg.lockstep else SUBSTEPS
        self.sim = PlantSimulator(
            A,
            B,
            sample_time=cfg.sample_time,
            substeps=self.substeps,
            voltage_limit=cfg.voltage_limit,
            disturbance=cfg.disturbance,
            counts_per_rev=cfg.counts_per_rev,
            x0=cfg.initial_state,
        )
        self.max_steps = round(cfg.duration * cfg.rate_hz) if cfg.duration > 0 else None
        # Counters reported on plant/diagnostics and at shutdown.
        self.commands = 0
        self.refused_nonfinite = 0
        self.saturated_commands = 0
        self.watchdog_trips = 0
        self.latency = LatencyLog()
        self._arrivals: list[tuple[float, float]] = []  # (wall time, volts) since the last tick
        self._last_command_wall: float | None = None
        self._last_publish_wall: float | None = None
        self._watchdog_active = False
        self._tick_walls: deque[float] = deque(maxlen=100_000)
        self._applied = 0.0
        self._held = 0.0  # the voltage in effect at the start of the next sample
        self.done = False

        qos = control_qos(cfg.qos_reliability)
        self.pub_joint = control_publisher(self, JointState, "joint_states", qos)
        self.pub_state = control_publisher(self, Float64MultiArray, "plant/state")
        self.pub_diag = self.create_publisher(String, "plant/diagnostics", 10)
        self.create_subscription(Float64, "motor_voltage", self._on_command, qos)
        self.create_timer(1.0, self._publish_diagnostics)
        self._joint = JointState()
        self._joint.name = list(JOINT_NAMES)
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [MultiArrayDimension(label=STATE_LABELS, size=7, stride=7)]
        self._waiting = False
        self._start_requested = False
        if cfg.wait_for_start:
            latched = QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            )
            self.create_subscription(Empty, "plant/start", self._on_start, latched)
        if cfg.lockstep:
            self.pub_clock = control_publisher(self, Clock, "/clock")
        if cfg.lockstep or cfg.wait_for_controller:
            self._start_timer = self.create_timer(0.05, self._start_when_controller)
        else:
            self._start()
        self.get_logger().info(
            "holding 0 V until the first command on motor_voltage; "
            f"plant ready: {cfg.rate_hz:g} Hz, {'lockstep' if cfg.lockstep else 'free-running'}, "
            f"limit +/-{cfg.voltage_limit:g} V, {cfg.counts_per_rev} counts/rev, "
            f"disturbance {cfg.disturbance_amplitude:g} V at {cfg.disturbance_frequency_hz:.4g} Hz, "
            f"uncertainty {cfg.uncertainty:+.0%}"
        )

    # ------------------------------------------------------------------ parameters

    def _on_params(self, old: PlantConfig, new: PlantConfig) -> None:
        self.cfg = new
        self.sim.voltage_limit = new.voltage_limit

    # ------------------------------------------------------------------ commands

    def _on_command(self, msg: Float64) -> None:
        now = time.monotonic()
        v = float(msg.data)
        self.commands += 1
        if self._last_publish_wall is not None:
            self.latency.add(now - self._last_publish_wall)
        if not math.isfinite(v):
            self.refused_nonfinite += 1
            self.get_logger().warn(
                f"refused a non-finite command ({v}); applying 0 V ({self.refused_nonfinite} refused so far)",
                throttle_duration_sec=1.0,
            )
            v = 0.0
        elif abs(v) > self.cfg.voltage_limit:
            self.saturated_commands += 1
        self._arrivals.append((now, v))
        self._last_command_wall = now
        if self._watchdog_active:
            self._watchdog_active = False
            self.get_logger().info("commands are back; watchdog released")
        if self.cfg.lockstep and self._waiting:
            self._waiting = False
            self._advance(v)
            self._publish_sample()

    def _hold_zero(self) -> bool:
        """True when 0 V must be held: no command yet, or the watchdog has tripped."""
        if self._last_command_wall is None:
            return True  # the watchdog is armed by the first command
        silent = time.monotonic() - self._last_command_wall
        if silent > self.cfg.command_timeout:
            if not self._watchdog_active:
                self._watchdog_active = True
                self.watchdog_trips += 1
                self.get_logger().warn(
                    f"no command for {silent:.3f} s (timeout {self.cfg.command_timeout:g} s): holding 0 V"
                )
            return True
        return False

    # ------------------------------------------------------------------ stepping

    def _advance(self, v: float) -> None:
        self._applied = float(self.sim.step(v))

    def _tick(self) -> None:
        if self.done:
            return
        self._tick_walls.append(time.monotonic())
        held = self._held
        arrivals, self._arrivals = self._arrivals, []
        if self._hold_zero():
            arrivals, held = [], 0.0
        start = self._last_publish_wall if self._last_publish_wall is not None else 0.0
        dt = self.cfg.sample_time / self.substeps
        volts = np.empty(self.substeps)
        j = 0
        for i in range(self.substeps):
            # the latest command that had arrived by the start of this sub-step
            while j < len(arrivals) and arrivals[j][0] <= start + i * dt:
                held = arrivals[j][1]
                j += 1
            volts[i] = held
        self._applied = float(self.sim.step(volts)[-1])
        # commands that arrived after the last sub-step began act from the next sample
        for _, v in arrivals[j:]:
            held = v
        self._held = held
        self._publish_sample()

    def _start_when_controller(self) -> None:
        n = self.cfg.wait_for_subscribers
        if (
            self.count_publishers("motor_voltage") == 0
            or self.pub_joint.get_subscription_count() < max(n, 1 if self.cfg.lockstep else 0)
            or self.count_subscribers("motor_voltage") < n
        ):
            return
        if self.cfg.wait_for_start and not self._start_requested:
            return
        self._start_timer.cancel()
        self.get_logger().info("controller found: starting")
        self._start()

    def _on_start(self, _msg: Empty) -> None:
        self._start_requested = True

    def _start(self) -> None:
        # Free-running, samples are stamped like a HIL board's sample clock: the
        # start time plus k Ts, so a subscriber can tell from the stamps how
        # many samples it missed (a late tick does not change the sample's time).
        self._t0_ns = 0 if self.cfg.lockstep else self.get_clock().now().nanoseconds
        if not self.cfg.lockstep:
            self.create_timer(self.cfg.sample_time, self._tick)
        self._publish_sample()

    def _stamp(self) -> Time:
        ns = self._t0_ns + round(self.sim.t * 1e9)
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _publish_sample(self) -> None:
        if self.max_steps is not None and self.sim.steps >= self.max_steps:
            if not self.done:
                self.done = True
                self.get_logger().info(f"duration reached: {self.sim.steps} samples, t = {self.sim.t:.3f} s")
                self._publish_diagnostics()
            return
        stamp = self._stamp()
        if self.cfg.lockstep:
            self.pub_clock.publish(Clock(clock=stamp))
        pos = self.sim.measure()
        j = self._joint
        j.header.stamp = stamp
        j.position = [float(pos[0]), float(pos[1])]
        if self.cfg.publish_velocities:
            j.velocity = [float(self.sim.x[2]), float(self.sim.x[3])]
        if self.cfg.lockstep:
            self._waiting = True
        self._last_publish_wall = time.monotonic()
        self.pub_joint.publish(j)
        if self.cfg.publish_true_state:
            self._state_msg.data = [
                stamp.sec + stamp.nanosec * 1e-9,
                self.sim.t,
                *map(float, self.sim.x),
                self._applied,
            ]
            self.pub_state.publish(self._state_msg)

    # ------------------------------------------------------------------ reporting

    def diagnostics(self) -> dict[str, object]:
        walls = np.diff(np.array(self._tick_walls)) if len(self._tick_walls) > 2 else np.array([])
        p50, p99 = self.latency.percentiles(50, 99)
        return {
            "t": self.sim.t,
            "steps": self.sim.steps,
            "commands": self.commands,
            "refused_nonfinite": self.refused_nonfinite,
            "saturated_commands": self.saturated_commands,
            "watchdog_trips": self.watchdog_trips,
            "watchdog_active": self._watchdog_active,
            "latency_p50_s": p50,
            "latency_p99_s": p99,
            "achieved_rate_hz": float(1.0 / np.mean(walls)) if walls.size else None,
            "period_p50_s": float(np.percentile(walls, 50)) if walls.size else None,
            "period_p99_s": float(np.percentile(walls, 99)) if walls.size else None,
            "done": self.done,
            "voltage_limit": self.cfg.voltage_limit,
            "sample_time": self.cfg.sample_time,
        }

    def _publish_diagnostics(self) -> None:
        if self.cfg.lockstep and self._waiting and not self.done and self._last_publish_wall is not None:
            waited = time.monotonic() - self._last_publish_wall
            if waited > 1.0:
                self.get_logger().warn(
                    f"lockstep: no command for t = {self.sim.t:.3f} s after {waited:.1f} s; holding the sample"
                )
        self.pub_diag.publish(String(data=json.dumps(self.diagnostics())))

    def close(self) -> None:
        d = self.diagnostics()
        final_log(self, "plant stopped: " + json.dumps(d))


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
