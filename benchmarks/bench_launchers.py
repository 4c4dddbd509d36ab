"""Does the loop's health depend on how its processes were started? Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_launchers.py [--seconds 10] [--repeats 2]

The shipped config/flexjoint.yaml with recording on, free-running, started three ways,
one after the other, each ``--repeats`` times:

1. ``flexjoint run`` (one parent starts the three nodes);
2. three ``setsid`` processes (a session and scheduling group each, as separate terminals
   or a service manager give them);
3. ``launch/flexjoint.launch.py record:=true`` through ros2/launch's LaunchService
   (skipped with the reason where ros2/launch is not installed).

For each: samples on time (the plant's accounting), the RMS tracking error of the true
tip angle (from the bag), and CPU per sample of plant and controller.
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
from typing import Any

import yaml

from flexjoint_ros.app.launch import node_command
from flexjoint_ros.app.report import load_run, summarize

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config" / "flexjoint.yaml"
LAUNCH = ROOT / "launch" / "flexjoint.launch.py"


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")


def _params(tmp: Path, seconds: float) -> Path:
    doc = yaml.safe_load(CONFIG.read_text())
    doc["/**/plant"]["ros__parameters"]["duration"] = float(seconds)
    path = tmp / "params.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _final(text: str, marker: str) -> dict[str, Any]:
    return json.loads(text.split(marker, 1)[1].splitlines()[0])


def _figures(plant: dict[str, Any], ctrl: dict[str, Any], bag: Path) -> dict[str, Any]:
    steps = max(int(plant.get("steps") or 0), 1)
    rms = summarize(load_run(bag)).get("rms_tracking_error")
    return {
        "on_time": plant.get("on_time_fraction"),
        "rms": rms,
        "plant_us": 1e6 * float(plant.get("cpu_s") or 0) / steps,
        "controller_us": 1e6 * float(ctrl.get("cpu_s") or 0) / steps,
    }


def by_run(tmp: Path, seconds: float, domain: int) -> dict[str, Any]:
    out = tmp / "run"
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", str(seconds)]
    subprocess.run([*cmd, "--no-plots", "--quiet"], env=_env(domain), check=False, timeout=300)
    summary = json.loads((out / "summary.json").read_text())
    return _figures(summary["plant"], summary["controller"], out / "bag")


def _wait_for(path: Path, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.2)  # a benchmark's polling interval, not a synchronisation in a test
    raise TimeoutError(f"{text!r} not in {path} within {timeout:g} s")


def by_setsid(tmp: Path, seconds: float, domain: int) -> dict[str, Any]:
    params, bag = _params(tmp, seconds), tmp / "bag"
    procs, logs = {}, {}
    for node, extra in (("recorder", (f"output:={bag}",)), ("plant", ()), ("controller", ())):
        logs[node] = tmp / f"{node}.log"
        with logs[node].open("w") as f:
            procs[node] = subprocess.Popen(
                ["setsid", *node_command(node, params_file=params, params=extra)],
                env=_env(domain),
                stdout=f,
                stderr=subprocess.STDOUT,
            )
        if node == "recorder":
            _wait_for(logs[node], "recording 5 topics", 60)
    _wait_for(logs["plant"], "duration reached", seconds * 3 + 60)
    for node in ("controller", "plant", "recorder"):
        procs[node].send_signal(signal.SIGINT)
        procs[node].wait(60)
    plant = _final(logs["plant"].read_text(), "plant stopped: ")
    ctrl = _final(logs["controller"].read_text(), "controller stopped: ")
    return _figures(plant, ctrl, bag)


LAUNCHER = """
import sys, launch
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
args = dict(a.split(":=", 1) for a in sys.argv[2:])
source = PythonLaunchDescriptionSource(sys.argv[1])
ls = launch.LaunchService()
ls.include_launch_description(IncludeLaunchDescription(source, launch_arguments=args.items()))
sys.exit(ls.run())
"""


def by_launch(tmp: Path, seconds: float, domain: int) -> dict[str, Any] | str:
    probe = subprocess.run([sys.executable, "-c", "import launch; launch.LaunchService"], capture_output=True)
    if probe.returncode != 0:
        return "skipped: ros2/launch is not installed (not on the package index)"
    params, bag, log = _params(tmp, seconds), tmp / "bag", tmp / "launch.log"
    with log.open("w") as f:
        proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER, str(LAUNCH), "record:=true", f"bag:={bag}", f"params_file:={params}"],
            env=_env(domain),
            stdout=f,
            stderr=subprocess.STDOUT,
        )
    _wait_for(log, "duration reached", seconds * 3 + 60)
    proc.send_signal(signal.SIGINT)  # launch passes it on to its processes
    proc.wait(90)
    text = log.read_text(errors="replace")
    return _figures(_final(text, "plant stopped: "), _final(text, "controller stopped: "), bag)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    print(f"shipped config, recording on, {args.seconds:g} s free-running, {args.repeats} runs each")
    print(f"  {'started by':<28} {'on time':>8} {'RMS e (rad)':>12} {'plant us/sample':>16} {'controller us':>14}")
    domain = 150
    for name, fn in (("flexjoint run", by_run), ("setsid, one per node", by_setsid), ("launch file", by_launch)):
        for _ in range(args.repeats):
            domain += 1
            with tempfile.TemporaryDirectory() as d:
                r = fn(Path(d), args.seconds, domain)
            if isinstance(r, str):
                print(f"  {name:<28} {r}")
                break
            print(
                f"  {name:<28} {100 * r['on_time']:>7.1f}% {r['rms']:>12.4f} {r['plant_us']:>16.0f} "
                f"{r['controller_us']:>14.0f}"
            )


if __name__ == "__main__":
    main()
