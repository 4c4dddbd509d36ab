"""``controller``: the UDE sliding-mode controller on the plant's joint_states.

Each control step maps the latest good ``joint_states`` to phase variables
(velocities from the filtered derivative, or from the message), runs the
reference model, the UDE and the sliding surface of the numeric core, and
publishes ``motor_voltage`` (std_msgs/Float64, V) and ``controller/internals``
(std_msgs/Float64MultiArray, layout in :data:`INTERNALS_LABELS`).

``trigger: measurement`` (default) steps once per new measurement, so the
plant's sample clock paces the loop as a HIL board's does; ``trigger: timer``
steps on a timer at ``rate_hz`` on the latest measurement. Lockstep always
steps per measurement, on the plant's simulated time.

The command u_m comes from the ``command_*`` parameters; a message on
``reference`` (std_msgs/Float64) overrides it until a ``command_*`` parameter
is set again.

Fail-safe: before the first good measurement nothing is commanded; a
measurement with wrong joint names or lengths, a non-finite value or a stamp
that does not advance is ignored and counted (warned about at most once a
second); when no good measurement arrives for ``measurement_timeout`` the
controller commands 0 V, warns, and re-initialises on the next good one.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from flexjoint_ros.controller import UdeSmc
from flexjoint_ros.filters import PhaseEstimator
from flexjoint_ros.model import QuanserParams, phase_model, reference_preset
from flexjoint_ros.nodes.common import ParameterBinding, control_publisher, control_qos, final_log, run_node
from flexjoint_ros.params import CONTROLLER_PARAMS, ControllerConfig

JOINT_NAMES = ("servo", "arm")
INTERNALS_LABELS = "stamp,u,sigma,e_hat,u_eq,u_n,u_m,tracking_error,z1,z2,z3,z4,zm1,zm2,zm3,zm4"


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        # k and tau limits depend on the (read-only) rate: give them to the descriptors.
        override = getattr(self, "_parameter_overrides", {}).get("rate_hz")
        rate = float(override.value) if override is not None and isinstance(override.value, float) else 1000.0
        ts = 1.0 / rate
        self.binding = ParameterBinding(
            self,
            CONTROLLER_PARAMS,
            ControllerConfig,
            ranges={"k": (1e-6, 1.0 / ts), "tau": (ts, 100.0)},
            constraints={
                "k": f"k <= 1/Ts = {1 / ts:g} 1/s: the discrete sliding pole 1 - k Ts must stay >= 0",
                "tau": f"tau >= Ts = {ts:g} s: the discrete UDE pole 1 - Ts/tau must stay >= 0",
            },
        )
        self.binding.on_change = self._on_params
        cfg: ControllerConfig = self.binding.config
        self.cfg = cfg
        if cfg.lockstep:
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        nominal = QuanserParams()
        self.est = PhaseEstimator(
            nominal, sample_time=cfg.sample_time, cutoffs_hz=cfg.filter_cutoffs_hz, damping=cfg.filter_damping
        )
        self.ctrl = UdeSmc(phase_model(nominal), reference_preset(cfg.reference_model), cfg.gains)
        self.steps = 0
        self.rejected: dict[str, int] = {}
        self.timeouts = 0
        self.missed = 0  # samples that never arrived, caught up from the next one
        #: (step index from which they apply, k, tau) for every accepted change
        self.gain_changes: list[tuple[int, float, float]] = []
        self._started = False
        self._stale = False
        self._t0_ns = 0
        self._last_stamp_ns: int | None = None
        self._last_good_wall = 0.0
        self._latest: tuple[np.ndarray, np.ndarray | None, int] | None = None
        self._override: float | None = None

        qos = control_qos(cfg.qos_reliability)
        self.pub_u = control_publisher(self, Float64, "motor_voltage", qos)
        self.pub_int = control_publisher(self, Float64MultiArray, "controller/internals")
        self.create_subscription(JointState, "joint_states", self._on_joint_states, qos)
        # Best effort matches a publisher of either reliability (a user's script).
        self.create_subscription(Float64, "reference", self._on_reference, control_qos("best_effort"))
        self._u_msg = Float64()
        self._int_msg = Float64MultiArray()
        self._int_msg.layout.dim = [MultiArrayDimension(label=INTERNALS_LABELS, size=16, stride=16)]
        self._timer_mode = cfg.trigger == "timer" and not cfg.lockstep
        if self._timer_mode:
            self.create_timer(cfg.sample_time, self._on_timer)
        # Supervision runs on the wall clock: in lockstep, sim time stops with the plant.
        self.create_timer(
            min(cfg.measurement_timeout / 2, 0.01), self._supervise, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.get_logger().info(
            f"controller ready: k={cfg.k:g} 1/s, tau={cfg.tau:g} s, Ts={cfg.sample_time:g} s, "
            f"trigger={'measurement (lockstep)' if cfg.lockstep else cfg.trigger}, "
            f"reference={cfg.reference_model}, velocities from {cfg.velocity_source}"
        )

    # ------------------------------------------------------------------ parameters

    def _on_params(self, old: ControllerConfig, new: ControllerConfig) -> None:
        self.cfg = new
        if (old.k, old.tau) != (new.k, new.tau):
            self.ctrl.set_gains(new.gains)
            self.gain_changes.append((self.steps, new.k, new.tau))
        if (old.command_shape, old.command_amplitude, old.command_period) != (
            new.command_shape,
            new.command_amplitude,
            new.command_period,
        ):
            self._override = None

    def _on_reference(self, msg: Float64) -> None:
        if math.isfinite(msg.data):
            self._override = float(msg.data)
        else:
            self._reject("non-finite reference")

    # ------------------------------------------------------------------ measurements

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.get_logger().warn(
            f"ignored a measurement: {reason} ({sum(self.rejected.values())} ignored so far)",
            throttle_duration_sec=1.0,
        )

    def _parse(self, msg: JointState) -> tuple[np.ndarray, np.ndarray | None, int] | None:
        names = list(msg.name)
        if sorted(names) != sorted(JOINT_NAMES):
            self._reject(f"joint names {names}, expected {list(JOINT_NAMES)}")
            return None
        if len(msg.position) != len(names):
            self._reject(f"{len(msg.position)} positions for {len(names)} joints")
            return None
        idx = [names.index(n) for n in JOINT_NAMES]
        pos = np.array([msg.position[i] for i in idx], dtype=np.float64)
        if not np.all(np.isfinite(pos)):
            self._reject("non-finite position")
            return None
        vel = None
        if self.cfg.velocity_source == "message":
            if len(msg.velocity) != len(names):
                self._reject(f"{len(msg.velocity)} velocities for {len(names)} joints (velocity_source: message)")
                return None
            vel = np.array([msg.velocity[i] for i in idx], dtype=np.float64)
            if not np.all(np.isfinite(vel)):
                self._reject("non-finite velocity")
                return None
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns:
            self._reject(f"stamp {stamp * 1e-9:.6f} s does not advance past {self._last_stamp_ns * 1e-9:.6f} s")
            return None
        return pos, vel, stamp

    def _on_joint_states(self, msg: JointState) -> None:
        parsed = self._parse(msg)
        if parsed is None:
            return
        previous = self._last_stamp_ns
        self._last_stamp_ns = parsed[2]
        self._last_good_wall = time.monotonic()
        last = self._latest
        self._latest = parsed
        if self._stale or not self._started:
            self._initialise(parsed)
        elif previous is not None and last is not None and not self._timer_mode:
            self._catch_up(last[0], parsed[0], previous, parsed[2])
        if not self._timer_mode:
            self._step(*parsed)

    def _catch_up(self, pos0: np.ndarray, pos1: np.ndarray, stamp0: int, stamp1: int) -> None:
        """Advance over samples that never arrived (a lossy network), so that the
        estimator and the integrators stay in step with the plant's time: the
        missing positions are interpolated, their commands are not sent."""
        ts_ns = round(self.cfg.sample_time * 1e9)
        missing = round((stamp1 - stamp0) / ts_ns) - 1
        if missing <= 0:
            return
        self.missed += missing
        for i in range(1, missing + 1):
            f = i / (missing + 1)
            stamp = stamp0 + i * ts_ns
            z = self.est.step(pos0 + f * (pos1 - pos0))
            self.ctrl.step(z, self._command_at(stamp))

    def _initialise(self, parsed: tuple[np.ndarray, np.ndarray | None, int]) -> None:
        pos, vel, stamp = parsed
        self.est.reset(pos)
        self.ctrl.reset(self.est.step(pos, np.zeros(2) if vel is None else vel))
        if self._stale:
            self.get_logger().info("measurements are back: controller re-initialised at the current state")
        else:
            self._t0_ns = stamp
        self._started, self._stale = True, False

    # ------------------------------------------------------------------ control

    def _on_timer(self) -> None:
        if self._latest is not None and not self._stale:
            self._step(*self._latest)

    def _command_at(self, stamp: int) -> float:
        """u_m for the sample stamped ``stamp`` (ns): the reference topic, else the parameters."""
        if self._override is not None:
            return self._override
        return self.cfg.command((stamp - self._t0_ns) * 1e-9)

    def _step(self, pos: np.ndarray, vel: np.ndarray | None, stamp: int) -> None:
        z = self.est.step(pos, vel)
        u_m = self._command_at(stamp)
        out = self.ctrl.step(z, u_m)
        u = float(out.u)
        self._u_msg.data = u
        self.pub_u.publish(self._u_msg)
        zm = out.z_m
        self._int_msg.data = [
            stamp * 1e-9,
            u,
            float(out.sigma),
            float(out.e_hat),
            float(out.u_eq),
            float(out.u_n),
            float(u_m),
            float(z[0] - zm[0]),
            *map(float, z),
            *map(float, zm),
        ]
        self.pub_int.publish(self._int_msg)
        self.steps += 1

    def _supervise(self) -> None:
        if not self._started:
            return
        silent = time.monotonic() - self._last_good_wall
        if silent > self.cfg.measurement_timeout:
            if not self._stale:
                self._stale = True
                self.timeouts += 1
            if self.cfg.lockstep:
                # The plant holds its sample until it has a command: a 0 V here
                # would be taken as the command for that sample.
                self.get_logger().warn(
                    f"lockstep: no measurement for {silent:.3f} s (wall time)", throttle_duration_sec=1.0
                )
                return
            self._u_msg.data = 0.0
            self.pub_u.publish(self._u_msg)
            self.get_logger().warn(
                f"no good measurement for {silent:.3f} s (timeout {self.cfg.measurement_timeout:g} s): commanding 0 V",
                throttle_duration_sec=1.0,
            )

    def diagnostics(self) -> dict[str, object]:
        return {"steps": self.steps, "missed": self.missed, "rejected": dict(self.rejected), "timeouts": self.timeouts}

    def close(self) -> None:
        final_log(self, "controller stopped: " + json.dumps(self.diagnostics()))


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
