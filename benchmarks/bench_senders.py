"""A second sender on ``motor_voltage`` in real runs: how soon the plant holds 0 V, and how many of
its commands reached the amplifier first. Prints figures, asserts nothing.

    python benchmarks/bench_senders.py --runs 2            # composed and separate, 50/200/1000 Hz
    python benchmarks/bench_senders.py --runs 2 --no-busy  # without the busy process beside each run
    python benchmarks/bench_senders.py --runs 1 --write-docs  # and into docs/reference/faults.md

Each run is ``flexjoint run --free-running [--separate] --duration 8 --no-plots`` on a domain of the
benchmark's choosing, beside one busy process (``python3 -c "while True: pass"``) unless
``--no-busy``. Two seconds after the plant starts stepping, a second process publishes 7.77 V on
``motor_voltage`` at 50, 200 or 1000 Hz for one second (an rclpy publisher on a timer, as
``ros2 topic pub -r``). From the bag: the intruder's first message (its receive time), the plant's
samples that applied 7.77 V (its ``plant/state`` rows: what reached the amplifier), and the time from
its first message to the last such sample; and whether the plant let go of the hold once it stopped
(the controller's voltage applied again in the run's last second); how many holds the plant
logged (one is the intruder's: more are false alarms on the one controller); the UDE's largest
|e_hat| in the second after the intruder's first message against the second before it (the
controller frozen through the hold does not wind up); and the run's share of samples on time.
"""

from __future__ import annotations

import tempfile
from functools import partial
from pathlib import Path

import numpy as np
from docblock import write_lines  # (benchmarks/ is on the path: these run as scripts)
from realruns import LOAD, arguments, cases, on_time_share, run_beside

from flexjoint_ros.app.report import I_EHAT, I_STAMP, S_STAMP, S_V, load_run
from flexjoint_ros.io.bag import read_bag
from flexjoint_ros.nodes.topics import NOT_OWN_SAID

VOLTS = 7.77
INTRUDER = """
import sys, time, rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64
rate, VOLTS = float(sys.argv[1]), float(sys.argv[2])
ctx = Context(); rclpy.init(context=ctx)
node = rclpy.create_node("intruder", context=ctx)
pub = node.create_publisher(Float64, "motor_voltage", 10)
end = None
def send():
    global end
    end = end or time.monotonic() + 1.0
    pub.publish(Float64(data=VOLTS))
node.create_timer(1.0 / rate, send)
ex = SingleThreadedExecutor(context=ctx)
ex.add_node(node)
while end is None or time.monotonic() < end:
    ex.spin_once(timeout_sec=0.01)
rclpy.try_shutdown(context=ctx)
"""


def one(mode: str, rate: int, out: Path, domain: int, busy: bool) -> str:
    run_beside(mode, out, domain, busy, INTRUDER, [str(rate), str(VOLTS)], after=1.5, extra=[])
    log = out / "logs" / ("plant.log" if mode == "separate" else "bench.log")
    plant_log = log.read_text()
    holds = plant_log.count("more commands than samples") + plant_log.count(NOT_OWN_SAID)
    data = load_run(out / "bag")
    volts = read_bag(out / "bag", topics=["/motor_voltage"])["/motor_voltage"]
    theirs = [t for t, m in zip(volts.t, volts.msgs) if m.data == VOLTS]
    if not theirs:
        return f"{mode:>9} {rate:5d} Hz: none of its messages recorded; holds said {holds}"
    st = data.state
    reached = st[np.isclose(st[:, S_V], VOLTS), S_STAMP]
    span = (reached.max() - theirs[0]) * 1e3 if len(reached) else 0.0
    last = st[st[:, S_STAMP] > st[-1, S_STAMP] - 1.0, S_V]
    released = bool(np.any(np.abs(last) > 0.0) and not np.any(np.isclose(last, VOLTS)))
    it = data.internals
    e_hat = np.abs(it[:, I_EHAT])
    before = float(np.max(e_hat[(it[:, I_STAMP] >= theirs[0] - 1.0) & (it[:, I_STAMP] < theirs[0])], initial=0.0))
    during = float(np.max(e_hat[(it[:, I_STAMP] >= theirs[0]) & (it[:, I_STAMP] < theirs[0] + 1.0)], initial=0.0))
    share = on_time_share(out)
    return (
        f"{mode:>9} {rate:5d} Hz: {len(theirs):4d} of its messages recorded; {len(reached):3d} samples applied its "
        f"7.77 V, the last {span:6.1f} ms after its first message; released after: {released}; holds said {holds}; "
        f"max |e_hat| {before:4.2f} V the second before, {during:4.2f} V the second after; samples on time {share}"
    )


def main() -> None:
    ap = arguments(__doc__)
    a = ap.parse_args()
    lines = [f"a second sender at 7.77 V for 1 s, flexjoint run --free-running [--separate]{LOAD[not a.no_busy]}"]
    print(lines[0], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        each = [(mode, rate, i) for i in range(a.runs) for mode in ("composed", "separate") for rate in (50, 200, 1000)]
        runs = [
            (f"{m:>9} {r:5d} Hz", partial(one, m, r, Path(tmp) / f"{m}_{r}_{i}", 150 + n % 50, not a.no_busy))
            for n, (m, r, i) in enumerate(each)
        ]
        cases(runs, lines)
    if a.write_docs:
        name = f"real-senders-{'quiet' if a.no_busy else 'busy'}"
        write_lines(name, lines)


if __name__ == "__main__":
    main()
