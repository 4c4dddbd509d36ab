"""What the real-run fault benchmarks share: a run with a second process on its domain, each run's
share of samples on time, and the loop over cases that prints one line a run.

    from realruns import LOAD, arguments, cases, on_time_share, run_beside
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from bench_nodes import Busy  # (benchmarks/ is on the path: these run as scripts)

#: how each benchmark's first line names the load its runs ran beside
LOAD = {False: ", no other load", True: ", beside one busy process (python3 -c 'while True: pass')"}


def run_beside(
    mode: str, out: Path, domain: int, busy: bool, script: str, args: list[str], *, after: float, extra: list[str]
) -> str:
    """``flexjoint run --free-running [--separate] --duration 8 --no-plots`` on ``domain`` (beside a busy
    process if ``busy``); ``after`` seconds after the plant starts stepping, ``python -c script *args``
    on the same domain. Returns what that process printed, once the run has ended."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--free-running", "--duration", "8", "--no-plots"]
    cmd += ["--quiet", "--out", str(out), *extra] + (["--separate"] if mode == "separate" else [])
    log = out / "logs" / ("plant.log" if mode == "separate" else "bench.log")
    with Busy(busy):
        run = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (log.exists() and "controller found: starting" in log.read_text()):
            time.sleep(0.05)  # polling a file another process writes
        time.sleep(after)
        second = subprocess.run(
            [sys.executable, "-c", script, *args], env=env, capture_output=True, text=True, timeout=60
        )
        run.wait(timeout=180)
    return second.stdout


def on_time_share(out: Path) -> str:
    """The run's share of samples on time, from its summary.json, as its line gives it."""
    on_time = json.loads((out / "summary.json").read_text()).get("real_time", {}).get("on_time_fraction")
    return f"{100 * on_time:5.1f} %" if isinstance(on_time, float) else "  n/a"


def cases(each: Iterable[tuple[str, Callable[[], str]]], lines: list[str]) -> None:
    """Run each case (its label, and the run that returns its line), printing and keeping its line;
    a run that fails is a line too."""
    for label, run in each:
        try:
            line = run()
        except Exception as exc:  # a failed run is a figure too
            line = f"{label}: the run failed: {exc}"
        print(line, flush=True)
        lines.append(line)


def arguments(doc: str) -> argparse.ArgumentParser:
    """The options every real-run fault benchmark takes: ``--runs``, ``--no-busy``, ``--write-docs``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="runs of each case (default 1)")
    ap.add_argument("--no-busy", action="store_true", help="no busy process beside the runs")
    ap.add_argument("--write-docs", action="store_true", help="also write the lines into docs/reference/faults.md")
    return ap
