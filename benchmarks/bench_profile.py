"""Where each sample of the composed loop goes, call by call, beside the bare rclpy pair. Prints figures.

    .venv/bin/python benchmarks/bench_profile.py [--seconds 10]

The main job's process (``bench``: the plant, the controller and the recorder on one executor)
runs here, in this process, on the parameters ``flexjoint run`` gives it (the shipped config,
lockstep) but unpaced, for ``--seconds`` of simulated time. Hand timers wrap the calls a sample
goes through: the executor's turn (``spin_once``), each node's callback, the runtimes inside them
(the law, the plant's step), ``Publisher.publish`` and ``Context.ok``. A timer is inclusive: the
executor's turn holds the callbacks it ran. The budget per sample below subtracts what is nested,
so its rows add up to the loop's wall time per sample. The timers cost about 1 us a call, which
is in the figures. ``benchmarks/pingpong.py pair events 5`` runs just before, in the same minutes:
the floor, the CPU of one JointState out and one Float64 back through the same executor.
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
from collections import defaultdict
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent.parent
TIMES: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])


def timed(owner: type, name: str, label: str) -> None:
    """Wrap ``owner.name`` with a timer that adds to TIMES[label]."""
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            entry = TIMES[label]
            entry[0] += time.perf_counter() - t0
            entry[1] += 1

    setattr(owner, name, wrapper)


def params_file(tmp: Path, seconds: float) -> Path:
    """The parameters ``flexjoint run`` starts the bench with, for an unpaced run of ``seconds``."""
    seed = tmp / "seed"
    subprocess.run(
        [str(Path(sys.executable).with_name("flexjoint")), "run", "--duration", "0.2", "--rtf", "0", "--no-plots",
         "--quiet", "--out", str(seed)],
        check=True,
    )  # fmt: skip
    params = yaml.safe_load((seed / "params.yaml").read_text())
    plant = params["/plant"]["ros__parameters"]
    plant.update(wait_for_start=False, duration=seconds, real_time_factor=0.0, wait_for_subscribers=2)
    params["/recorder"]["ros__parameters"]["output"] = str(tmp / "bag")
    path = tmp / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of the loop (default 10)")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))
    pair = subprocess.run(
        [sys.executable, str(HERE / "benchmarks" / "pingpong.py"), "pair", "events", "5"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    floor = json.loads(pair.stdout.strip().splitlines()[-1])["cpu_us_per_cycle"]

    import rclpy.context
    import rclpy.publisher

    from flexjoint_ros.nodes import bench_node, entry
    from flexjoint_ros.nodes.controller_node import ControllerNode
    from flexjoint_ros.nodes.plant_node import PlantNode
    from flexjoint_ros.nodes.recorder_node import RecorderNode
    from flexjoint_ros.runtime.controller import ControllerRuntime
    from flexjoint_ros.runtime.plant import PlantRuntime

    made = entry.make_executor

    class Timed:
        """The executor the bench makes, its spin_once timed (rclpy's EventsExecutor is a C++
        object: its methods cannot be wrapped in place)."""

        def __init__(self, inner) -> None:
            self._inner = inner

        def spin_once(self, *a, **kw):
            t0 = time.perf_counter()
            try:
                return self._inner.spin_once(*a, **kw)
            finally:
                entry_ = TIMES["executor turn"]
                entry_[0] += time.perf_counter() - t0
                entry_[1] += 1

        def __getattr__(self, name):
            return getattr(self._inner, name)

    entry.make_executor = lambda kind, context=None: Timed(made(kind, context))
    timed(ControllerNode, "_on_joint_states", "controller callback")
    timed(PlantNode, "_on_command", "plant callback")
    timed(RecorderNode, "_on_message", "recorder callback")
    timed(ControllerRuntime, "on_measurement", "the law (controller runtime)")
    timed(rclpy.publisher.Publisher, "publish", "publish")
    timed(rclpy.context.Context, "ok", "Context.ok")
    expected = round(args.seconds * 1000)
    start: dict[str, float] = {}
    end: dict[str, object] = {}
    stepped = PlantRuntime.on_command

    def on_command(self, volts, now):
        # The loop's own span: from its first command to its last, the timers read at that moment;
        # then the bench is stopped as flexjoint run stops it (SIGINT), which is not measured.
        if not start:
            start.update(cpu=time.process_time(), wall=time.perf_counter())
        out = stepped(self, volts, now)
        if TIMES["the plant (runtime, its step)"][1] + 1 == expected and not end:
            end.update(cpu=time.process_time(), wall=time.perf_counter(), times={k: list(v) for k, v in TIMES.items()})
            os.kill(os.getpid(), signal.SIGINT)
        return out

    PlantRuntime.on_command = on_command
    timed(PlantRuntime, "on_command", "the plant (runtime, its step)")
    with tempfile.TemporaryDirectory() as tmp:
        path = params_file(Path(tmp), args.seconds + 1.0)
        rc = bench_node.main(["--ros-args", "--params-file", str(path)])
    if not end:
        raise SystemExit(f"the bench exited {rc} before {expected} samples")
    cpu, wall = float(end["cpu"]) - start["cpu"], float(end["wall"]) - start["wall"]
    times = end["times"]
    assert isinstance(times, dict)
    samples = times["the plant (runtime, its step)"][1]
    us = {k: 1e6 * v[0] / samples for k, v in times.items()}
    per = {k: v[1] / samples for k, v in times.items()}
    callbacks = us["controller callback"] + us["plant callback"] + us["recorder callback"]
    rows = [
        ("rclpy's executor: its own part of the turns", us["executor turn"] - callbacks, per["executor turn"]),
        ("controller callback", us["controller callback"], per["controller callback"]),
        ("  of which the law (controller runtime)", us["the law (controller runtime)"], None),
        ("plant callback", us["plant callback"], per["plant callback"]),
        ("  of which the plant's step (runtime)", us["the plant (runtime, its step)"], None),
        ("recorder callback", us["recorder callback"], per["recorder callback"]),
        ("publish, inside the callbacks above", us["publish"], per["publish"]),
        ("Context.ok, between the turns", us["Context.ok"], per["Context.ok"]),
    ]
    print(
        f"bench_profile: the composed bench, unpaced lockstep, {samples} samples in {wall:.2f} s "
        f"(RTF {samples / 1000 / wall:.2f}), CPU {1e6 * cpu / samples:.0f} us/sample, timers included"
    )
    print(
        f"  the bare composed rclpy pair, measured just before: CPU {floor:.0f} us per cycle; "
        f"the loop: {1e6 * cpu / samples / floor:.2f} x (target <= 2)"
    )
    print("  per sample, in wall time (us; calls per sample):")
    for label, value, calls in rows:
        tail = f"  {calls:5.2f} calls" if calls is not None else ""
        print(f"    {label:<46} {value:7.1f} us{tail}")
    outside = 1e6 * wall / samples - us["executor turn"] - us["Context.ok"]
    print(f"    {'outside the turns: poll, deadlines, the rest':<46} {outside:7.1f} us")
    print(f"    {'the sample, in all':<46} {1e6 * wall / samples:7.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
