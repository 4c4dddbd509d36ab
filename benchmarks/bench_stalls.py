"""Stalls mid-move in real runs: the controller or the plant process stopped (SIGSTOP) and resumed
(SIGCONT), as a loaded machine or a debugger stops them. Prints figures, asserts nothing.

    python benchmarks/bench_stalls.py --runs 3          # about 1 min a run
    python benchmarks/bench_stalls.py --runs 3 --busy   # each beside one busy process
    python benchmarks/bench_stalls.py --velocity-source filter   # the filtered derivative
    python benchmarks/bench_stalls.py --runs 3 --write-docs      # and into docs/reference/faults.md

Each run is ``flexjoint run --free-running --separate --duration 8 --period 10`` (the shipped
config; the set-point steps from +0.35 to -0.35 rad at 5 s). When its progress bar says 5.1 s
simulated, the controller is stopped for 0.2 s or 1.0 s, or the plant for 0.3 s. From the bag's
true state (``plant/state``), where the samples' stamps show the gap:

* the tip past the set-point when the loop resumed (the drift under the held 0 V), and at most
  after it, in % of the 0.7 rad step;
* the time from the resume until the tip stays within 5 % of the step of the set-point;
* max |u| and the largest step in u between two samples in the first second after the resume,
  and the time at +/-10 V.

The deterministic harness's figures for the same stalls come from ``benchmarks/bench_faults.py``.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_jitter import params_file  # (benchmarks/ is on the path: these run as scripts)
from bench_nodes import Busy
from docblock import write_lines
from realruns import on_time_share

from flexjoint_ros.app.report import I_STAMP, I_U, S_ALPHA, S_STAMP, S_THETA, load_run

AMP, STEP = 0.35, 0.7
STALLS = (("controller", 0.2), ("controller", 1.0), ("plant", 0.3))


def _pid(node: str, parent: int) -> int | None:
    out = subprocess.run(["pgrep", "-P", str(parent), "-f", f"flexjoint_ros.nodes.{node}_node"], capture_output=True)
    pids = [int(p) for p in out.stdout.split()]
    return pids[0] if pids else None


def one(who: str, seconds: float, out: Path, pf: Path) -> str:
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--free-running", "--separate", "--duration", "8"]
    cmd += ["--period", "10", "--no-plots", "--out", str(out), "--params-file", str(pf)]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert run.stdout is not None
    # the progress bar says the simulated time (tqdm, "5.1/8 s simulated"), every 0.1 s or so
    seen, fd = b"", run.stdout.fileno()
    while run.poll() is None:
        seen = (seen + os.read(fd, 4096))[-4096:]
        times = re.findall(rb"(\d+\.\d)/8 s simulated", seen)
        if times and float(times[-1]) >= 5.1:
            break
    pid = _pid(who, run.pid)
    if pid is None:
        run.kill()
        return f"{who} process not found"
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    os.kill(pid, signal.SIGCONT)
    run.communicate(timeout=300)
    data = load_run(out / "bag")
    st, it = data.state, data.internals
    stamps = st[:, S_STAMP]
    tip = st[:, S_THETA] + st[:, S_ALPHA]
    # the resume: after the longest gap in the controller's steps (its stall) or the plant's samples
    gaps = np.diff(it[:, I_STAMP] if who == "controller" else stamps)
    k = int(np.argmax(gaps)) + 1
    resume = (it[:, I_STAMP] if who == "controller" else stamps)[k]
    after = stamps >= resume
    set_point = np.where(stamps < stamps[0] + 5.0, AMP, -AMP)
    past = np.where(set_point > 0, tip - set_point, set_point - tip) / STEP * 100
    at_resume = max(0.0, float(past[after][0]))
    most = max(0.0, float(np.max(past[after])))
    outside = np.nonzero(after & (np.abs(tip - set_point) > 0.05 * STEP))[0]
    settle = (stamps[outside[-1]] - resume) if len(outside) else 0.0
    first_s = (it[:, I_STAMP] >= resume) & (it[:, I_STAMP] < resume + 1.0)
    u = it[first_s, I_U]
    share = on_time_share(out)
    return (
        f"{who:>10} {seconds:.1f} s: gap {gaps[k - 1] * 1e3:6.0f} ms, past at resume {at_resume:6.1f} %, "
        f"most after {most:6.1f} %, within 5 % after {settle:5.2f} s, max |u| {np.max(np.abs(u)):5.2f} V, "
        f"largest step {np.max(np.abs(np.diff(u))):5.2f} V, at the limit {np.sum(np.abs(u) >= 9.999)} samples; "
        f"samples on time {share}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="runs of each stall (default 1)")
    ap.add_argument("--busy", action="store_true", help="each run beside one busy process")
    ap.add_argument("--velocity-source", default="observer", choices=("filter", "observer"),
                    help="the controller's velocity_source (default observer: the filtered loop rings on its own "
                    "in separate free-running runs here, docs/explanation/real-time.md)")  # fmt: skip
    ap.add_argument("--write-docs", action="store_true", help="also write the lines into docs/reference/faults.md")
    a = ap.parse_args()
    busy = ", beside one busy process (python3 -c 'while True: pass')" if a.busy else ", no other load"
    lines = [f"stalls mid-move, flexjoint run --free-running --separate, velocity_source {a.velocity_source}{busy}"]
    print(lines[0], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        pf = params_file(tmp, a.velocity_source)
        for i in range(a.runs):
            for who, seconds in STALLS:
                with Busy(a.busy):
                    try:
                        lines.append(one(who, seconds, Path(tmp) / f"{who}_{seconds}_{i}", pf))
                    except Exception as exc:
                        lines.append(f"{who:>10} {seconds:.1f} s: the run failed: {exc}")
                print(lines[-1], flush=True)
    if a.write_docs:
        name = f"real-{a.velocity_source}-{'busy' if a.busy else 'quiet'}"
        write_lines(name, lines)


if __name__ == "__main__":
    main()
