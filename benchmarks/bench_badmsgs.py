"""Bad measurements from a second publisher on ``joint_states`` in real runs: are they rejected, each
one, and does the loop track as if they had not been sent? Prints figures, asserts nothing.

    python benchmarks/bench_badmsgs.py --runs 1              # composed and separate, beside a busy process
    python benchmarks/bench_badmsgs.py --runs 1 --no-busy    # without the busy process
    python benchmarks/bench_badmsgs.py --runs 1 --write-docs # and into docs/reference/faults.md

Each run is ``flexjoint run --free-running [--separate] --duration 8 --no-plots`` on a domain of the
benchmark's choosing, beside one busy process (``python3 -c "while True: pass"``) unless
``--no-busy``. Two seconds after the plant starts stepping, a second process publishes 3 s of bad
``sensor_msgs/JointState`` at 1 kHz, stamped on the wall clock as a plant's: a NaN angle, the wrong
joint names, or one joint only. Beside each, in the same minutes, a clean run with no second
publisher. From each run's summary: the messages the second process sent, the controller's
rejections under the kind's reason (its reader keeps the newest message only, so one overtaken
before it was taken is neither stepped on nor rejected), holds and re-initialisations, the RMS
tracking error and the tip past the set-point against the clean run's, and the samples on time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_jitter import params_file
from bench_nodes import Busy  # (benchmarks/ is on the path: these run as scripts)
from docblock import write_lines

#: kind: (the JointState's fields as Python source, the controller's reason for rejecting it)
KINDS = {
    "nan": ("name=['servo', 'arm'], position=[float('nan'), 0.0]", "non_finite"),
    "wrong-names": ("name=['motor', 'link'], position=[0.0, 0.0]", "joint_names"),
    "one-joint": ("name=['servo'], position=[0.0]", "joint_names"),
}
FORGER = """
import sys, time, rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
ctx = Context(); rclpy.init(context=ctx)
node = rclpy.create_node("forger", context=ctx)
pub = node.create_publisher(JointState, "joint_states", 10)
msg = JointState(%s)
ex = SingleThreadedExecutor(context=ctx)
ex.add_node(node)
deadline = time.monotonic() + 5.0
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    ex.spin_once(timeout_sec=0.01)
sent, t0 = 0, time.monotonic()
while (now := time.monotonic()) < t0 + 3.0:
    due = int((now - t0) * 1000) + 1  # 1 kHz on average, as a plant's timer
    while sent < due:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        pub.publish(msg)
        sent += 1
    time.sleep(max(0.0, t0 + due * 1e-3 - time.monotonic()))
print(sent, flush=True)
rclpy.try_shutdown(context=ctx)
"""


def one(mode: str, kind: str | None, out: Path, domain: int, busy: bool, pf: Path) -> str:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--free-running", "--duration", "8", "--no-plots"]
    cmd += ["--quiet", "--out", str(out), "--params-file", str(pf)] + (["--separate"] if mode == "separate" else [])
    log = out / "logs" / ("plant.log" if mode == "separate" else "bench.log")
    sent = 0
    with Busy(busy):
        run = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if kind is not None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not (
                log.exists() and "controller found: starting" in log.read_text()
            ):
                time.sleep(0.05)  # polling a file another process writes
            time.sleep(2.0)
            fields = KINDS[kind][0]
            forger = subprocess.run(
                [sys.executable, "-c", FORGER % fields], env=env, capture_output=True, text=True, timeout=60
            )
            sent = int(forger.stdout.split()[-1]) if forger.stdout.split() else 0
        run.wait(timeout=180)
    s = json.loads((out / "summary.json").read_text())
    ctrl_log = (out / "logs" / ("controller.log" if mode == "separate" else "bench.log")).read_text()
    two = ctrl_log.count("two senders on joint_states")  # SingleSource's line: a second plant, held
    c = s["controller"]
    rejected = c["rejected"].get(KINDS[kind][1], 0) if kind else sum(c["rejected"].values())
    others = {k: v for k, v in c["rejected"].items() if not kind or k != KINDS[kind][1]}  # any other reason
    on_time = s.get("real_time", {}).get("on_time_fraction")
    share = f"{100 * on_time:5.1f} %" if isinstance(on_time, float) else "  n/a"
    what = f"{kind:>11}: sent {sent:4d}, rejected {rejected:4d}" if kind else f"{'clean':>11}: {'':>22}"
    what += f" (and {others})" if others else ""
    return (
        f"{mode:>9} {what}; taken for a second plant {two}, resyncs {c['resyncs']}, re-initialisations "
        f"{c['reinitialisations']}; RMS {s['rms_tracking_error']:.4f} rad, "
        f"past the set-point {100 * s['tip_past_set_point_fraction']:5.1f} %, at the limit "
        f"{s['time_at_voltage_limit_s']:.3f} s; samples on time {share}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="runs of each case (default 1)")
    ap.add_argument("--no-busy", action="store_true", help="no busy process beside the runs")
    ap.add_argument("--velocity-source", default="filter", choices=("filter", "observer"),
                    help="the controller's velocity_source (default filter, the shipped one)")  # fmt: skip
    ap.add_argument("--write-docs", action="store_true", help="also write the lines into docs/reference/faults.md")
    a = ap.parse_args()
    load = ", no other load" if a.no_busy else ", beside one busy process (python3 -c 'while True: pass')"
    head = "3 s of bad joint_states at 1 kHz from a second publisher, flexjoint run --free-running [--separate]"
    lines = [f"{head}, velocity_source {a.velocity_source}{load}"]
    print(lines[0], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        pf, n = params_file(tmp, a.velocity_source), 0
        for i in range(a.runs):
            for mode in ("composed", "separate"):
                for kind in (None, *KINDS):
                    n += 1
                    try:
                        out = Path(tmp) / f"{mode}_{kind}_{i}"
                        line = one(mode, kind, out, 120 + n % 30, not a.no_busy, pf)
                    except Exception as exc:  # a failed run is a figure too
                        line = f"{mode:>9} {kind or 'clean':>11}: the run failed: {exc}"
                    print(line, flush=True)
                    lines.append(line)
    if a.write_docs:
        name = f"real-badmsgs-{a.velocity_source}-{'quiet' if a.no_busy else 'busy'}"
        write_lines(name, lines)


if __name__ == "__main__":
    main()
