"""How a run's processes are stopped (``app.supervise.Processes``), on plain child processes: the
report may start once the recorder's last line is written, while its process is still exiting,
and that process is then waited for without a second signal."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from flexjoint_ros.app.supervise import Processes

#: A stand-in for a node's process: it logs each signal, writes its last line at the first SIGINT
#: (as the recorder does once its bag is closed), then takes ``EXIT_AFTER`` seconds to exit (as
#: rclpy's teardown does). With ``stubborn`` it ignores SIGINT and exits at SIGTERM.
CHILD = r"""
import signal, sys, time
exit_after, stubborn = float(sys.argv[1]), sys.argv[2:] == ["stubborn"]
seen = []
def on(sig, _):
    seen.append(signal.Signals(sig).name)
    print("signal", seen[-1], flush=True)
    if seen[-1] == "SIGTERM" and stubborn:
        sys.exit(0)
    if len(seen) == 1 and not stubborn:
        print("recorder stopped: {}", flush=True)
signal.signal(signal.SIGINT, on)
signal.signal(signal.SIGTERM, on)
print("ready", flush=True)
while not seen or stubborn:
    time.sleep(0.01)
time.sleep(exit_after)
print("exiting after", " ".join(seen), flush=True)
"""


def _start(tmp_path: Path, *args: str) -> tuple[Processes, subprocess.Popen, Path]:
    procs = Processes(tmp_path, {}, tmp_path / "params.yaml")
    log = tmp_path / "child.log"
    out = log.open("w")
    child = subprocess.Popen([sys.executable, "-c", CHILD, *args], stdout=out, stderr=subprocess.STDOUT)
    out.close()
    procs.procs["child"] = child
    deadline = time.monotonic() + 30.0
    while "ready" not in log.read_text() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "ready" in log.read_text(), log.read_text()
    return procs, child, log


def _closed(log: Path) -> bool:
    return "recorder stopped: {}\n" in log.read_text()


def test_a_stop_until_the_last_line_returns_while_the_process_exits_and_close_waits_without_a_second_signal(
    tmp_path,
):
    procs, child, log = _start(tmp_path, "3.0")
    t = time.monotonic()
    procs.stop(("child",), grace=60.0, until=lambda: _closed(log))
    returned = time.monotonic() - t
    assert _closed(log)
    assert child.poll() is None, "stop waited for the exit though the last line was written"
    assert returned < 3.0
    procs.close()
    assert child.returncode == 0
    assert log.read_text().splitlines()[-1] == "exiting after SIGINT"  # one SIGINT, no SIGTERM


def test_a_stop_without_until_waits_for_the_exit(tmp_path):
    procs, child, log = _start(tmp_path, "0.3")
    procs.stop(("child",))
    assert child.poll() == 0
    assert log.read_text().splitlines()[-1] == "exiting after SIGINT"
    procs.close()


def test_a_process_that_never_writes_its_last_line_is_escalated_to_sigterm_after_its_grace(tmp_path):
    procs, child, log = _start(tmp_path, "0.0", "stubborn")
    t = time.monotonic()
    procs.stop(("child",), grace=0.5, until=lambda: _closed(log))
    assert child.poll() == 0, "the grace ran out and the process was left running"
    assert time.monotonic() - t >= 0.5
    assert log.read_text().split() == ["ready", "signal", "SIGINT", "signal", "SIGTERM"]
    procs.close()
