"""Node benchmark: the main job as users run it, beside the machine's floors, in one run. Prints, asserts nothing.

    .venv/bin/python benchmarks/bench_nodes.py [--seconds 60] [--short 15]

Every figure is ``flexjoint run`` with the shipped config/flexjoint.yaml and
recording on, as ``python3 dev.py run`` starts it, set beside a floor measured
in the same run, and each target of issue 17 is printed with its verdict:

1. floors (``--short`` s each): a plain Python loop sleeping to 1 ms deadlines
   (the machine's own wake-ups), and the bare rclpy JointState -> Float64 pair
   on the same deadlines, as two processes and composed in one;
2. the default run, paced lockstep, ``--seconds`` long: the share of samples
   within Ts/2 of their wall-clock time against a sleeping loop measured in
   the same seconds, as a process beside the run (the verdict: this machine's
   on-time share moves by points from minute to minute), and against one
   measured just before it; the trajectory against the offline simulation,
   CPU of every process together, how long the nodes took to come up;
3. the same with one busy process beside it (and a floor beside it too);
4. unpaced lockstep (``--rtf 0``): the real-time factor composed (one process),
   with the recorder apart, and as separate processes;
5. free-running (``--free-running``, the plant, the controller and the recorder composed):
   CPU per sample of the loop against the composed bare pair's per cycle,
   on-time share against a sleeping loop beside it in the same seconds (the
   verdict) and the run's own 1 s floor before its start, latency p99;
6. the controller's timer trigger in paced lockstep (a timer on /clock).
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

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = ROOT / "config" / "flexjoint.yaml"


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _json_line(text: str) -> dict[str, Any]:
    return json.loads([line for line in text.splitlines() if line.startswith("{")][-1])


class Busy:
    """One process spinning on a core beside what is measured."""

    def __init__(self, on: bool) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if on else None

    def __enter__(self) -> Busy:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()


def sleep_floor(seconds: float, *, busy: bool = False) -> dict[str, Any]:
    with Busy(busy):
        cmd = [sys.executable, str(HERE / "pingpong.py"), "sleep", str(seconds)]
        return _json_line(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)


def pair_floor(seconds: float, domain: int, *, composed: bool) -> dict[str, Any]:
    """The bare rclpy pair with the EventsExecutor: CPU per cycle of both ends together."""
    env = _env(domain)
    pp = [sys.executable, str(HERE / "pingpong.py")]
    if composed:
        out = subprocess.run([*pp, "pair", "events", str(seconds)], env=env, capture_output=True, text=True,
                             timeout=seconds + 60, check=True)  # fmt: skip
        return _json_line(out.stdout)
    echo = subprocess.Popen([*pp, "echo", "events"], env=env, stdout=subprocess.PIPE, text=True)
    try:
        out = subprocess.run([*pp, "ping", "events", str(seconds)], env=env, capture_output=True, text=True,
                             timeout=seconds + 60, check=True)  # fmt: skip
        res = _json_line(out.stdout)
    finally:
        echo.send_signal(signal.SIGTERM)
        echo_out = echo.communicate(timeout=20)[0]
    res["cpu_us_per_cycle"] += _json_line(echo_out)["cpu_us_per_cycle"]
    return res


def flexjoint_run(
    seconds: float, tmp: Path, name: str, *args: str, busy=False, changes=None, beside=False
) -> dict[str, Any]:
    """``flexjoint run`` as a user runs it (shipped YAML, recording on); ``changes`` {node: {param: value}};
    ``beside``: a sleeping loop runs beside it for ``seconds`` (its figures in ``summary["_beside"]``)."""
    params = CONFIG
    if changes:
        doc = yaml.safe_load(CONFIG.read_text())
        for node, values in changes.items():
            doc[f"/**/{node}"]["ros__parameters"].update(values)
        params = tmp / f"{name}.yaml"
        params.write_text(yaml.safe_dump(doc))
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--duration", str(seconds), "--quiet", "--no-plots"]
    probe = [sys.executable, str(HERE / "pingpong.py"), "sleep", str(seconds)]
    with Busy(busy):
        floor = subprocess.Popen(probe, stdout=subprocess.PIPE, text=True) if beside else None
        proc = subprocess.run(
            [*cmd, "--out", str(tmp / name), "--params-file", str(params), *args],
            capture_output=True,
            text=True,
            timeout=seconds * 25 + 120,
            env={k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"},  # a domain of the run's own
        )
        beside_floor = _json_line(floor.communicate(timeout=seconds + 60)[0]) if floor is not None else None
    if proc.returncode != 0:
        raise SystemExit(f"flexjoint run ({name}) failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((tmp / name / "summary.json").read_text())
    summary["_beside"] = beside_floor
    summary["_bag"] = tmp / name / "bag"
    return summary


def offline_difference(summary: dict[str, Any], seconds: float) -> float:
    """max |true tip angle of the run - the offline simulation of the same scenario|, rad."""
    from flexjoint_ros.core.sampled import simulate_sampled
    from flexjoint_ros.io.bag import read_bag
    from flexjoint_ros.parameters import ControllerConfig, PlantConfig, load_params_file, offline_scenario

    loaded = load_params_file(CONFIG)
    sc = offline_scenario(PlantConfig.from_params(loaded["plant"]), ControllerConfig.from_params(loaded["controller"]),
                          duration=seconds, delay_steps=0)  # fmt: skip
    ref = simulate_sampled(sc, record=True).trajectories["y"]
    rows = np.array([m.position for m in read_bag(summary["_bag"], topics=["/plant/state"])["/plant/state"].msgs])
    tip = rows[:, 1] + rows[:, 2]
    n = min(tip.size, ref.size)
    return float(np.max(np.abs(tip[:n] - ref[:n]))) if n == ref.size else float("inf")


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.3f} ms"


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _cpu_line(s: dict[str, Any]) -> str:
    cpu = s["cpu"]
    procs = [k for k in cpu if k not in ("run_monitor", "total_cores")]
    per = ", ".join(f"{n} {cpu[n]['us_per_sample']:.0f} us/sample ({cpu[n]['cores']:.2f} cores)" for n in procs)
    return f"{per}, run monitor {cpu['run_monitor']['us_per_sample']:.0f} us/sample; all {cpu['total_cores']:.2f} cores"


def paced(label: str, s: dict[str, Any], before: dict[str, Any], seconds: float, max_gap: float) -> None:
    rt = s["real_time"]
    share, bf = 100 * rt["on_time_fraction"], 100 * before["on_time_fraction"]
    fl = 100 * s["_beside"]["on_time_fraction"]
    diff = offline_difference(s, seconds)
    print(f"{label}:")
    print(f"  pace: {share:.2f} % of samples within Ts/2 of their wall-clock time; the sleeping loop beside it, in "
          f"the same seconds, {fl:.2f} % -> {fl - share:.2f} points below it (target <= {max_gap:g}: "
          f"{_verdict(fl - share <= max_gap)}); the one just before it {bf:.2f} % -> {bf - share:.2f} points "
          f"({_verdict(bf - share <= max_gap)}); longest lag {1e3 * rt['longest_lag_s']:.1f} ms, "
          f"real-time factor {rt['real_time_factor']:.3f}")  # fmt: skip
    print(
        f"  results: max |tip - offline| = {diff:.2e} rad (target <= 1e-9: {_verdict(diff <= 1e-9)}); "
        f"RMS e {s['rms_tracking_error']:.5f} rad"
    )
    print(f"  CPU {_cpu_line(s)} (target all <= 0.5 cores: {_verdict(s['cpu']['total_cores'] <= 0.5)})")
    up = s["nodes_up_s"]
    print(f"  nodes up after {up:.2f} s (target <= 3 s: {_verdict(up <= 3.0)}); processes {s['processes']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="the paced default runs (default 60)")
    ap.add_argument("--short", type=float, default=15.0, help="the floors and the other runs (default 15)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_nodes_") as d:
        tmp = Path(d)
        # 1. floors
        sl = sleep_floor(a.short)
        print(f"sleeping loop (no ROS), {a.short:g} s: {100 * sl['on_time_fraction']:.2f} % of 1 ms deadlines met "
              f"within Ts/2, lateness p99 {_ms(sl['lateness_p99_s'])}")  # fmt: skip
        pairs = {c: pair_floor(a.short, 61 + c, composed=bool(c)) for c in (0, 1)}
        for c, f in pairs.items():
            where = "composed in one process" if c else "two processes"
            print(f"bare rclpy pair (EventsExecutor), {where}: CPU {f['cpu_us_per_cycle']:.0f} us per cycle; "
                  f"RTT p50 {_ms(f['rtt_p50_s'])}, p99 {_ms(f['rtt_p99_s'])}; {100 * f['on_time_fraction']:.2f} % "
                  "on time")  # fmt: skip
        # 2-3. the default run, paced, quiet and beside a busy process
        floor = sleep_floor(a.short)
        s = flexjoint_run(a.seconds, tmp, "paced", beside=True)
        paced(f"default run (paced lockstep), {a.seconds:g} s", s, floor, a.seconds, 0.3)
        floor = sleep_floor(a.short, busy=True)
        s = flexjoint_run(a.seconds, tmp, "paced_busy", busy=True, beside=True)
        paced(f"default run beside one busy process, {a.seconds:g} s", s, floor, a.seconds, 1.0)
        # 4. unpaced
        for label, args, target in (
            ("composed (plant, controller, recorder in one process)", (), 3.0),
            ("recorder apart", ("--recorder-apart",), None),
            ("separate processes", ("--separate",), 1.5),
        ):
            s = flexjoint_run(a.short, tmp, "unpaced_" + label.split()[0], "--rtf", "0", *args)
            rtf = s["real_time"]["real_time_factor"]
            goal = f" (target >= {target:g}: {_verdict(rtf >= target)})" if target else ""
            print(f"unpaced lockstep, {label}, {a.short:g} s: real-time factor {rtf:.2f}{goal}; {_cpu_line(s)}")
        # 5. free-running, composed (with the recorder, as flexjoint run starts it)
        s = flexjoint_run(a.short, tmp, "free", "--free-running", beside=True)
        rt, cpu = s["real_time"], s["cpu"]
        host = next(k for k in cpu if "plant" in k)  # "plant+controller+recorder": composed, as run starts it
        loop = cpu[host]["us_per_sample"]
        ratio = loop / pairs[1]["cpu_us_per_cycle"]
        own = rt.get("floor") or {}
        beside = 100 * s["_beside"]["on_time_fraction"]
        gap = beside - 100 * rt["on_time_fraction"]
        own_gap = 100 * (own.get("on_time_fraction", float("nan")) - rt["on_time_fraction"])
        p99 = s["latency_p99_s"]
        print(f"free-running, composed, {a.short:g} s:")
        print(f"  CPU of the loop's process ({host}) {loop:.0f} us/sample = {ratio:.2f} x the composed bare "
              f"pair's per cycle (target <= 1.3: {_verdict(ratio <= 1.3)}); {_cpu_line(s)}")  # fmt: skip
        print(f"  on time {100 * rt['on_time_fraction']:.2f} % (skipped samples count as late) against the "
              f"sleeping loop beside it, in the same seconds, {beside:.2f} %: {gap:.2f} points below (target <= "
              f"0.5: {_verdict(gap <= 0.5)}); against the run's own 1 s floor before its start "
              f"{100 * own.get('on_time_fraction', float('nan')):.2f} %: {own_gap:.2f} points "
              f"({_verdict(own_gap <= 0.5)})")  # fmt: skip
        print(f"  latency p50 {_ms(s['latency_p50_s'])}, p99 {_ms(p99)} (target <= 1 ms: {_verdict(p99 <= 1e-3)})")
        # 6. the timer trigger on simulated time
        s = flexjoint_run(a.short, tmp, "timer", changes={"controller": {"trigger": "timer"}})
        print(f"paced lockstep, controller trigger timer (on /clock), {a.short:g} s: pace "
              f"{100 * s['real_time']['on_time_fraction']:.2f} %, RMS e {s['rms_tracking_error']:.5f} rad; "
              f"{_cpu_line(s)}")  # fmt: skip


if __name__ == "__main__":
    main()
