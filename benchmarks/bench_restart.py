"""A plant restarted by hand under a running controller: the controller's first commands to it.
Prints figures, asserts nothing.

    python benchmarks/bench_restart.py --runs 3
    python benchmarks/bench_restart.py --runs 3 --write-docs   # and into docs/reference/faults.md

The nodes started as a user starts them, one process each (``python -m flexjoint_ros.nodes.<node>_node``,
free-running: ``-p lockstep:=false``), with a recorder. After 3 s of stepping the plant is killed
(SIGKILL), and 1 s later a new one is started, at rest; 3 s after that everything is stopped (SIGINT).
From the bag's controller/internals (what the controller commanded, by the stamp of the sample it
answered): the largest |u| and the samples at +/-10 V in the first second of the new plant, beside
the same figures for the first second of the run (the start: a joint at rest 0.35 rad from its set-point).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from docblock import Tee, write_lines  # (benchmarks/ is on the path: these run as scripts)

from flexjoint_ros.io.bag import read_bag

NODE = [sys.executable, "-m"]


def _node(name: str, env: dict[str, str], log: Path) -> subprocess.Popen:
    cmd = [*NODE, f"flexjoint_ros.nodes.{name}_node", "--ros-args", "-p", "lockstep:=false"]
    with log.open("a") as f:
        return subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)


def _first_second(t: np.ndarray, u: np.ndarray, start: float) -> tuple[float, int]:
    sel = (t >= start) & (t < start + 1.0)
    return float(np.max(np.abs(u[sel]))), int(np.sum(np.abs(u[sel]) >= 10.0 - 1e-9))


def _controller_said(log: Path) -> dict:
    """The controller's diagnostics in its last line ("controller stopped: {...}"), {} if none."""
    lines = [ln for ln in log.read_text(errors="replace").splitlines() if "controller stopped: " in ln]
    return json.loads(lines[-1].split("controller stopped: ", 1)[1]) if lines else {}


def one(tmp: Path, domain: int, keep: Path | None = None) -> str:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = tmp / "bag"
    rec = subprocess.Popen(
        [*NODE, "flexjoint_ros.nodes.recorder_node", "--ros-args", "-p", f"output:={bag}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    ctrl = _node("controller", env, tmp / "controller.log")
    plant = _node("plant", env, tmp / "plant.log")
    time.sleep(6.0)  # discovery and 3 s or more of stepping (a wall-clock rig: time is the clock)
    plant.send_signal(signal.SIGKILL)
    plant.wait()
    time.sleep(1.0)
    plant = _node("plant", env, tmp / "plant.log")
    time.sleep(6.0)
    for p in (plant, ctrl, rec):
        p.send_signal(signal.SIGINT)
    for p in (plant, ctrl, rec):
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
    # What the controller commanded, by the stamp of the sample it answered (controller/internals): the
    # recorder, a process of its own, may discover the new plant's participant seconds after the
    # controller does (a missed announcement), so the bag's joint_states can start late.
    msgs = read_bag(bag, topics=["/controller/internals"])["/controller/internals"].msgs
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    u = np.array([m.position[list(m.name).index("u")] for m in msgs])
    gap = int(np.argmax(np.diff(t))) + 1  # the new plant's first sample stepped: after the longest silence
    first = _first_second(t, u, float(t[0]))
    again = _first_second(t, u, float(t[gap]))
    said = _controller_said(tmp / "controller.log")
    return (
        f"start: max |u| {first[0]:5.2f} V, {first[1]} samples at the limit in its first second; "
        f"restarted plant (stepped {np.diff(t)[gap - 1]:.2f} s after the last): max |u| {again[0]:5.2f} V, "
        f"{again[1]} at the limit; steps before a plant had applied a command "
        f"{said.get('unconfirmed_steps', '?')} in all"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--write-docs", action="store_true", help="also write the output into docs/reference/faults.md")
    a = ap.parse_args()
    with Tee() as lines:
        print("a plant killed and restarted by hand under a running controller (free-running, one process each)")
        for i in range(a.runs):
            with tempfile.TemporaryDirectory() as tmp:
                try:
                    print(one(Path(tmp), 120 + i), flush=True)
                except Exception as exc:  # a failed run is a figure too
                    print(f"the run failed: {exc}", flush=True)
    if a.write_docs:
        write_lines("real-restart", lines)


if __name__ == "__main__":
    main()
