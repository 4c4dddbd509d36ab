"""Node benchmark: prints figures, asserts nothing.

    python benchmarks/bench_nodes.py [seconds]

In one run, side by side: (1) the bare rclpy ping-pong floor (JointState out,
Float64 back, same QoS as the nodes); (2) plant and controller as two processes,
free-running at 1 kHz: achieved rate, tick period p50/p99, sensor-to-actuation
latency p50/p99 and its ratio to the floor; (3) lockstep real-time factor.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def pingpong(seconds: float) -> dict:
    env = _env(61)
    echo = subprocess.Popen([sys.executable, str(HERE / "pingpong.py"), "echo"], env=env)
    try:
        out = subprocess.run(
            [sys.executable, str(HERE / "pingpong.py"), "ping", str(seconds)],
            env=env,
            capture_output=True,
            text=True,
            timeout=seconds + 60,
        )
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        echo.send_signal(signal.SIGINT)
        echo.wait(10)


def loop(seconds: float, lockstep: bool) -> tuple[dict, float]:
    env = _env(62 if lockstep else 63)
    args = ["--ros-args", "-p", f"lockstep:={'true' if lockstep else 'false'}"]
    plant = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_ros.nodes.plant_node", *args, "-p", f"duration:={seconds}"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    ctrl = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_ros.nodes.controller_node", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    start = None
    diag = None
    assert plant.stdout is not None
    for line in plant.stdout:
        if "starting" in line and start is None:
            start = time.monotonic()
        if "duration reached" in line:
            wall = time.monotonic() - (start or time.monotonic())
            break
    ctrl.send_signal(signal.SIGINT)
    plant.send_signal(signal.SIGINT)
    rest = plant.communicate(timeout=30)[0]
    ctrl.wait(30)
    for line in rest.splitlines():
        if "plant stopped:" in line:
            diag = json.loads(line.split("plant stopped: ", 1)[1])
    return diag or {}, wall


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    pp = pingpong(seconds)
    print(
        f"bare ping-pong floor: RTT p50 {pp['rtt_p50_s'] * 1e3:.3f} ms, p99 {pp['rtt_p99_s'] * 1e3:.3f} ms, "
        f"{pp['replies']}/{pp['sent']} replies"
    )
    d, _ = loop(seconds, lockstep=False)
    print(
        f"free-running 1 kHz, {seconds:g} s: achieved {d['achieved_rate_hz']:.1f} Hz "
        f"({d['achieved_rate_hz'] / 10:.1f} % of nominal; target >= 99 %)"
    )
    print(f"  tick period p50 {d['period_p50_s'] * 1e3:.3f} ms, p99 {d['period_p99_s'] * 1e3:.3f} ms")
    print(f"  sensor-to-actuation latency p50 {d['latency_p50_s'] * 1e3:.3f} ms, p99 {d['latency_p99_s'] * 1e3:.3f} ms")
    print(
        f"  latency / floor: p50 {d['latency_p50_s'] / pp['rtt_p50_s']:.2f}, "
        f"p99 {d['latency_p99_s'] / pp['rtt_p99_s']:.2f} (target p99 <= 1.25)"
    )
    print(f"  commands {d['commands']} for {d['steps']} samples, watchdog trips {d['watchdog_trips']}")
    _dl, wall = loop(seconds, lockstep=True)
    print(
        f"lockstep 1 kHz, {seconds:g} s simulated in {wall:.2f} s wall: real-time factor {seconds / wall:.2f} "
        f"(target >= 1)"
    )


if __name__ == "__main__":
    main()
