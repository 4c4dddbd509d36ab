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
publisher. The second publisher keeps 1000 messages for a slow reader, as the package's own
loop topics do: with ROS's usual 10, a reliable writer drops its oldest unacknowledged message
once ten are outstanding, and what a loaded controller never got from it could not be counted.
From each run's summary: the messages the second process sent, the controller's rejections under
the kind's reason (counted by its census of joint_states, topics.CENSUS_DEPTH deep, beside the
short queue it steps from, topics.MEASUREMENT_DEPTH deep, which drops what a busy controller did
not take in time), holds and re-initialisations, the RMS tracking error and the tip past the
set-point against the clean run's, and the samples on time. First, in this process, what one bad
message costs the controller's two callbacks, beside one call of rclpy's own throttled warning.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from functools import partial
from pathlib import Path

from bench_jitter import params_file
from docblock import write_lines
from realruns import LOAD, arguments, cases, on_time_share, run_beside

#: kind: (the JointState's fields, the controller's reason for rejecting it)
KINDS: dict[str, tuple[dict[str, list], str]] = {
    "nan": ({"name": ["servo", "arm"], "position": [math.nan, 0.0]}, "non_finite"),
    "wrong-names": ({"name": ["motor", "link"], "position": [0.0, 0.0]}, "joint_names"),
    "one-joint": ({"name": ["servo"], "position": [0.0]}, "joint_names"),
}
FORGER = """
import json, sys, time, rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
ctx = Context(); rclpy.init(context=ctx)
node = rclpy.create_node("forger", context=ctx)
pub = node.create_publisher(JointState, "joint_states", 1000)  # (its own history drops none: see the doc)
msg = JointState(**json.loads(sys.argv[1]))  # (json reads NaN back)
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
    extra = ["--params-file", str(pf)]
    if kind is None:  # the clean run beside it: no second process
        run_beside(mode, out, domain, busy, "pass", [], after=0.0, extra=extra)
        sent = 0
    else:
        printed = run_beside(mode, out, domain, busy, FORGER, [json.dumps(KINDS[kind][0])], after=2.0, extra=extra)
        sent = int(printed.split()[-1]) if printed.split() else 0
    s = json.loads((out / "summary.json").read_text())
    ctrl_log = (out / "logs" / ("controller.log" if mode == "separate" else "bench.log")).read_text()
    two = ctrl_log.count("two senders on joint_states")  # SingleSource's line: a second plant, held
    c = s["controller"]
    rejected = c["rejected"].get(KINDS[kind][1], 0) if kind else sum(c["rejected"].values())
    others = {k: v for k, v in c["rejected"].items() if not kind or k != KINDS[kind][1]}  # any other reason
    share = on_time_share(out)
    what = f"{kind:>11}: sent {sent:4d}, rejected {rejected:4d}" if kind else f"{'clean':>11}: {'':>22}"
    what += f" (and {others})" if others else ""
    return (
        f"{mode:>9} {what}; taken for a second plant {two}, resyncs {c['resyncs']}, re-initialisations "
        f"{c['reinitialisations']}; RMS {s['rms_tracking_error']:.4f} rad, "
        f"past the set-point {100 * s['tip_past_set_point_fraction']:5.1f} %, at the limit "
        f"{s['time_at_voltage_limit_s']:.3f} s; samples on time {share}"
    )


def callback_cost(n: int = 3000) -> str:
    """In this process, no DDS traffic: the controller node's two callbacks on one bad message (its
    census and its short queue each take it), and one call of rclpy's own throttled warning (what
    the callback called before), each per call."""
    import rclpy
    from rclpy.context import Context
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from flexjoint_ros.nodes.controller_node import ControllerNode  # (imports rclpy: only when measured)

    ctx = Context()
    rclpy.init(context=ctx, domain_id=199)
    try:
        node = ControllerNode(context=ctx)
        costs = []
        for fields, _ in KINDS.values():
            data = serialize_message(JointState(**fields))  # the forger's message, as it sends it
            t0 = time.perf_counter()
            for _ in range(n):
                node._on_census(data)
                node._on_joint_states(data)
            costs.append((time.perf_counter() - t0) / n * 1e6)
        logger, t0 = node.get_logger(), time.perf_counter()
        for _ in range(n):
            logger.warn("ignored a measurement", throttle_duration_sec=1.0)
        rclpy_us = (time.perf_counter() - t0) / n * 1e6
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    each = ", ".join(f"{k} {c:.1f} us" for k, c in zip(KINDS, costs))
    return f"the controller's callbacks on a bad message: {each}; one throttled rclpy warning: {rclpy_us:.0f} us"


def main() -> None:
    ap = arguments(__doc__)
    ap.add_argument("--velocity-source", default="filter", choices=("filter", "observer"),
                    help="the controller's velocity_source (default filter, the shipped one)")  # fmt: skip
    a = ap.parse_args()
    head = "3 s of bad joint_states at 1 kHz from a second publisher, flexjoint run --free-running [--separate]"
    lines = [f"{head}, velocity_source {a.velocity_source}{LOAD[not a.no_busy]}"]
    print(lines[0], flush=True)
    lines.append(callback_cost())
    print(lines[-1], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        pf = params_file(tmp, a.velocity_source)
        each = [(mode, kind, i) for i in range(a.runs) for mode in ("composed", "separate") for kind in (None, *KINDS)]
        runs = [
            (
                f"{m:>9} {k or 'clean':>11}",
                partial(one, m, k, Path(tmp) / f"{m}_{k}_{i}", 120 + n % 30, not a.no_busy, pf),
            )
            for n, (m, k, i) in enumerate(each)
        ]
        cases(runs, lines)
    if a.write_docs:
        name = f"real-badmsgs-{a.velocity_source}-{'quiet' if a.no_busy else 'busy'}"
        write_lines(name, lines)


if __name__ == "__main__":
    main()
