"""Node benchmark: the main job as users run it, beside the floors, in one run. Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_nodes.py [--seconds 60] [--short 20]

1. Floors, measured here and now: a plain Python loop sleeping to 1 ms
   deadlines (the machine's own wake-up floor), and a bare rclpy pair
   (JointState out on the same deadlines, Float64 back) with each executor.
2. ``flexjoint run`` with the shipped config/flexjoint.yaml and recording on
   (recorder, internals, run monitor), ``--seconds`` long: samples on time,
   rate, latency p50/p99/max and the ratio of p99 to the floor's, CPU per
   process and per sample.
3. The same with one busy process beside it (``python3 -c "while True: pass"``).
4. ``--short`` runs that change one thing each: SCHED_FIFO beside the busy
   process and alone (``realtime_priority: 50``), SingleThreadedExecutor,
   ``trigger: timer``.
5. Lockstep with recording: the real-time factor.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = ROOT / "config" / "flexjoint.yaml"


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _json_line(text: str) -> dict[str, Any]:
    return json.loads([line for line in text.splitlines() if line.startswith("{")][-1])


def sleep_floor(seconds: float) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, str(HERE / "pingpong.py"), "sleep", str(seconds)], capture_output=True, text=True, check=True
    )
    return _json_line(out.stdout)


def rclpy_floor(kind: str, seconds: float, domain: int) -> dict[str, Any]:
    env = _env(domain)
    echo = subprocess.Popen(
        [sys.executable, str(HERE / "pingpong.py"), "echo", kind], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        out = subprocess.run(
            [sys.executable, str(HERE / "pingpong.py"), "ping", kind, str(seconds)],
            env=env,
            capture_output=True,
            text=True,
            timeout=seconds + 60,
            check=True,
        )
        res = _json_line(out.stdout)
    finally:
        echo.send_signal(signal.SIGTERM)
        echo_out = echo.communicate(timeout=20)[0]
    res["echo_cpu_us_per_cycle"] = _json_line(echo_out)["cpu_us_per_cycle"]
    return res


def flexjoint_run(seconds: float, tmp: Path, name: str, *, changes: dict | None = None, extra=(), busy=False):
    """``flexjoint run`` as a user runs it, with ``changes`` {node: {param: value}} to the shipped YAML."""
    params = CONFIG
    if changes:
        doc = yaml.safe_load(CONFIG.read_text())
        for node, values in changes.items():
            doc[node]["ros__parameters"].update(values)
        params = tmp / f"{name}.yaml"
        params.write_text(yaml.safe_dump(doc))
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        cmd = [
            sys.executable,
            "-m",
            "flexjoint_ros.app.cli",
            "run",
            "--duration",
            str(seconds),
            "--quiet",
            "--no-plots",
        ]
        proc = subprocess.run(
            [*cmd, "--out", str(tmp / name), "--params-file", str(params), *extra],
            capture_output=True,
            text=True,
            timeout=seconds * 25 + 120,
            env={k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"},
        )
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    if proc.returncode != 0:
        raise SystemExit(f"flexjoint run ({name}) failed:\n{proc.stderr[-3000:]}")
    return json.loads((tmp / name / "summary.json").read_text())


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.3f} ms"


def report(label: str, s: dict[str, Any], floor_p99: float) -> None:
    rt, cpu = s["real_time"], s["cpu"]
    p99 = s["latency_p99_s"]
    print(f"{label}:")
    print(
        f"  on time {100 * rt['on_time_fraction']:.2f} % ({rt['samples_late']} late, {rt['samples_skipped']} skipped, "
        f"longest gap {1e3 * rt['longest_skip_s']:.0f} ms), rate {s['achieved_control_rate_hz']:.1f} Hz"
    )
    print(
        f"  latency p50 {_ms(s['latency_p50_s'])}, p99 {_ms(p99)}, max {_ms(s['latency_max_s'])}; "
        f"p99 / bare floor p99 {p99 / floor_p99:.2f}"
    )
    per = ", ".join(
        f"{n} {cpu[n]['us_per_sample']:.0f} us/sample ({100 * cpu[n]['cores']:.0f} %)"
        for n in ("plant", "controller", "recorder")
        if n in cpu
    )
    monitor = cpu["run_monitor"]["us_per_sample"]
    print(f"  CPU {per}, run monitor {monitor:.0f} us/sample; all {cpu['total_cores']:.2f} cores")
    print(
        f"  RMS e {s['rms_tracking_error']:.4f} rad, max |u| {s['max_abs_voltage']:.2f} V, "
        f"at the limit {s['time_at_voltage_limit_s']:.3f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="the shipped-configuration runs (default 60)")
    ap.add_argument("--short", type=float, default=20.0, help="the comparison runs and floors (default 20)")
    a = ap.parse_args()
    loop = ("plant", "controller")
    with tempfile.TemporaryDirectory(prefix="bench_nodes_") as d:
        tmp = Path(d)
        sl = sleep_floor(a.short)
        print(
            f"sleep-loop floor (no ROS), {a.short:g} s: {100 * sl['on_time_fraction']:.2f} % of 1 ms deadlines "
            f"met within Ts/2, lateness p99 {_ms(sl['lateness_p99_s'])}"
        )
        floors = {}
        for i, kind in enumerate(("events", "single_threaded")):
            f = floors[kind] = rclpy_floor(kind, a.short, 61 + i)
            print(
                f"bare rclpy pair, {kind}: CPU {f['cpu_us_per_cycle']:.0f} us (ping) + "
                f"{f['echo_cpu_us_per_cycle']:.0f} us (echo) per cycle; RTT p50 {_ms(f['rtt_p50_s'])}, "
                f"p99 {_ms(f['rtt_p99_s'])}; {100 * f['on_time_fraction']:.2f} % of deadlines on time; "
                f"{f['replies']}/{f['sent']} replies"
            )
        ev = floors["events"]
        ratio = ev["cpu_us_per_cycle"] + ev["echo_cpu_us_per_cycle"]
        st = floors["single_threaded"]
        ratio /= st["cpu_us_per_cycle"] + st["echo_cpu_us_per_cycle"]
        print(f"  events / single_threaded CPU per cycle: {ratio:.2f}")
        floor_p99 = ev["rtt_p99_s"]
        report(f"flexjoint run, shipped config, {a.seconds:g} s", flexjoint_run(a.seconds, tmp, "shipped"), floor_p99)
        report(
            f"flexjoint run, shipped config, one busy process beside it, {a.seconds:g} s",
            flexjoint_run(a.seconds, tmp, "busy", busy=True),
            floor_p99,
        )
        report(
            f"the same with SCHED_FIFO (realtime_priority: 50), one busy process, {a.short:g} s",
            flexjoint_run(a.short, tmp, "busy_fifo", busy=True, changes={n: {"realtime_priority": 50} for n in loop}),
            floor_p99,
        )
        for label, changes in (
            ("executor: single_threaded", {n: {"executor": "single_threaded"} for n in loop}),
            ("controller trigger: timer", {"controller": {"trigger": "timer"}}),
            ("realtime_priority: 50 (SCHED_FIFO)", {n: {"realtime_priority": 50} for n in loop}),
        ):
            name = label.split(":")[0].replace(" ", "_")
            report(f"{label}, {a.short:g} s", flexjoint_run(a.short, tmp, name, changes=changes), floor_p99)
        s = flexjoint_run(a.short, tmp, "lockstep", extra=("--lockstep",))
        wall = s["plant"]["wall_s"]
        print(
            f"lockstep with recording, {a.short:g} s simulated in {wall:.2f} s: real-time factor {a.short / wall:.2f}; "
            f"CPU plant {s['cpu']['plant']['us_per_sample']:.0f}, controller "
            f"{s['cpu']['controller']['us_per_sample']:.0f} us/sample"
        )


if __name__ == "__main__":
    main()
