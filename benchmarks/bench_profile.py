"""Where each sample of the composed loop goes, call by call, beside the bare rclpy pair. Prints figures.

    .venv/bin/python benchmarks/bench_profile.py [--seconds 10] [--rounds 3] [--against REV]

The main job's process (``bench``: the plant, the controller and the recorder on one executor)
runs in a child process on the parameters ``flexjoint run`` gives it (the shipped config,
lockstep) but unpaced, for ``--seconds`` of simulated time. Each round runs, one after the other
in the same minutes: ``benchmarks/pingpong.py pair events 5`` (the floor: the CPU of one
JointState out and one Float64 back through the same executor and spin loop), the loop as it
is (its CPU per sample: the verdict, as a ratio to that round's floor), and the loop with hand
timers around each call a sample goes through: the executor's turn (``spin_once``), each node's
callback, the runtimes inside them (the law, the plant's step), ``Publisher.publish`` and
``Context.ok``. A timer is inclusive: the executor's turn holds the callbacks it ran. The budget
per sample below subtracts what is nested, so its rows add up to the timed loop's wall time per
sample; the timers cost about 1 us a call. This machine's speed moves from minute to minute:
the ratio is taken within each round, and the median of the rounds is the verdict. With
``--against REV`` each round also runs the loop of an earlier revision (a ``git worktree`` in a
temporary folder, first on PYTHONPATH), beside the same floor.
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


def child(seconds: float, timers: bool) -> dict[str, object]:
    """Run the bench unpaced for ``seconds`` in this process; its CPU and wall time from its first
    command to its last (and the timers' totals, with ``timers``)."""
    import rclpy.context
    import rclpy.publisher

    from flexjoint_ros.nodes import bench_node, entry
    from flexjoint_ros.nodes.controller_node import ControllerNode
    from flexjoint_ros.nodes.plant_node import PlantNode
    from flexjoint_ros.nodes.recorder_node import RecorderNode
    from flexjoint_ros.runtime.controller import ControllerRuntime
    from flexjoint_ros.runtime.plant import PlantRuntime

    if timers:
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
        timed(ControllerNode, "_on_census", "controller census")
        timed(PlantNode, "_on_command", "plant callback")
        timed(RecorderNode, "_on_message", "recorder callback")
        timed(ControllerRuntime, "on_measurement", "the law (controller runtime)")
        timed(rclpy.publisher.Publisher, "publish", "publish")
        timed(rclpy.context.Context, "ok", "Context.ok")
    expected = round(seconds * 1000)
    start: dict[str, float] = {}
    end: dict[str, object] = {}
    stepped = PlantRuntime.on_command
    count = [0]

    def on_command(self, volts, now):
        # The loop's own span: from its first command to its last, the timers read at that moment;
        # then the bench is stopped as flexjoint run stops it (SIGINT), which is not measured.
        if not start:
            start.update(cpu=time.process_time(), wall=time.perf_counter())
        out = stepped(self, volts, now)
        count[0] += 1
        if count[0] == expected and not end:
            end.update(cpu=time.process_time(), wall=time.perf_counter(), times={k: list(v) for k, v in TIMES.items()})
            os.kill(os.getpid(), signal.SIGINT)
        return out

    PlantRuntime.on_command = on_command
    if timers:  # around the count: the last sample's step is read before its timer adds it (1 in 10 000)
        timed(PlantRuntime, "on_command", "the plant (runtime, its step)")
    with tempfile.TemporaryDirectory() as tmp:
        path = params_file(Path(tmp), seconds + 1.0)
        rc = bench_node.main(["--ros-args", "--params-file", str(path)])
    if not end:
        raise SystemExit(f"the bench exited {rc} before {expected} samples")
    cpu, wall = float(end["cpu"]) - start["cpu"], float(end["wall"]) - start["wall"]
    return {"samples": expected, "cpu_s": cpu, "wall_s": wall, "times": end["times"]}


def run_child(seconds: float, timers: bool, tree: Path | None = None) -> dict:
    """A child run; with ``tree`` (an earlier checkout), on that checkout's package (first on PYTHONPATH)."""
    argv = [sys.executable, __file__, "--seconds", str(seconds), "--child", "timed" if timers else "plain"]
    env = {**os.environ, "PYTHONPATH": str(tree)} if tree is not None else None
    out = subprocess.run(argv, capture_output=True, text=True, check=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def budget(runs: list[dict]) -> None:
    """The timed runs' budget per sample, their totals over their samples."""
    samples = sum(r["samples"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    keys = runs[0]["times"].keys()
    us = {k: 1e6 * sum(r["times"][k][0] for r in runs) / samples for k in keys}
    per = {k: sum(r["times"][k][1] for r in runs) / samples for k in keys}
    callbacks = us["controller callback"] + us["controller census"] + us["plant callback"] + us["recorder callback"]
    rows = [
        ("rclpy's executor: its own part of the turns", us["executor turn"] - callbacks, per["executor turn"]),
        ("controller callback", us["controller callback"], per["controller callback"]),
        ("  of which the law (controller runtime)", us["the law (controller runtime)"], None),
        ("controller census (joint_states judged)", us["controller census"], per["controller census"]),
        ("plant callback", us["plant callback"], per["plant callback"]),
        ("  of which the plant's step (runtime)", us["the plant (runtime, its step)"], None),
        ("recorder callback", us["recorder callback"], per["recorder callback"]),
        ("publish, inside the callbacks above", us["publish"], per["publish"]),
        ("Context.ok, between the turns", us["Context.ok"], per["Context.ok"]),
    ]
    print(f"  the timed loop, per sample, in wall time (us; calls per sample), {len(runs)} runs together:")
    for label, value, calls in rows:
        tail = f"  {calls:5.2f} calls" if calls is not None else ""
        print(f"    {label:<46} {value:7.1f} us{tail}")
    outside = 1e6 * wall / samples - us["executor turn"] - us["Context.ok"]
    print(f"    {'outside the turns: poll, deadlines, the rest':<46} {outside:7.1f} us")
    print(f"    {'the sample, in all':<46} {1e6 * wall / samples:7.1f} us")


def rounds(args: argparse.Namespace, old: Path | None) -> list[dict]:
    """The rounds, each printed as it ends; the timed runs, for the budget."""
    ratios: dict[str, list[float]] = {}
    timed_runs = []
    print(f"bench_profile: the composed bench, unpaced lockstep, {args.seconds:g} s simulated, {args.rounds} rounds")
    for i in range(args.rounds):
        pair = subprocess.run(
            [sys.executable, str(HERE / "benchmarks" / "pingpong.py"), "pair", "events", "5"],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        floor = json.loads(pair.stdout.strip().splitlines()[-1])["cpu_us_per_cycle"]
        loops = {"this checkout": run_child(args.seconds, False)}
        if old is not None:
            loops[args.against] = run_child(args.seconds, False, old)
        timed_runs.append(run_child(args.seconds, True))
        line = [f"  round {i + 1}: the bare composed pair {floor:.0f} us per cycle"]
        for name, plain in loops.items():
            loop_us = 1e6 * plain["cpu_s"] / plain["samples"]
            ratios.setdefault(name, []).append(loop_us / floor)
            rtf = plain["samples"] / 1000 / plain["wall_s"]
            line.append(f"{name}: the loop {loop_us:.0f} us per sample (RTF {rtf:.2f}) = {ratios[name][-1]:.2f} x")
        print("; ".join(line), flush=True)
    for name, values in ratios.items():
        median = sorted(values)[len(values) // 2]
        print(f"  {name}: the loop's CPU per sample, median of the rounds, {median:.2f} x the pair's (target <= 2)")
    return timed_runs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of the loop (default 10)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of pair, loop, timed loop (default 3)")
    ap.add_argument(
        "--against", metavar="REV", help="also run the loop of this revision in each round (a git worktree)"
    )
    ap.add_argument("--child", choices=("plain", "timed"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))
    if args.child:
        print(json.dumps(child(args.seconds, args.child == "timed")))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old" if args.against else None
        if old is not None:
            subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(old), args.against],
                           check=True, capture_output=True)  # fmt: skip
        try:
            timed_runs = rounds(args, old)
        finally:
            if old is not None:
                subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(old)], check=False)
    budget(timed_runs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
