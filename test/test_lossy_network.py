"""Fault row 5: plant and controller on two hosts joined by a lossy link.

Two network namespaces of this test's own, joined by a veth pair that alone
gets addresses (a /30, no default route: nothing leaves the namespaces). DDS is
forced onto UDP (shared memory would bypass the link), and packets are dropped
at random on both ends of the link only: with netem where the kernel has it,
else with iptables' ``statistic`` match. Never on the machine's own interfaces.
Skips with the reason where the machine does not allow it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from netns import Link, _sh, built

from flexjoint_ros.app.launch import node_command

pytestmark = [pytest.mark.ros, pytest.mark.root, pytest.mark.slow]

DURATION = 5.0
QOS = os.environ.get("FLEXJOINT_TEST_QOS", "best_effort")  # the setting for a lossy network


class LossyLink(Link):
    """The namespaces, with a loss applier on both ends of the link."""

    def set_loss(self, percent: float) -> None:
        for ns, dev in zip(self.ns, self.dev):
            _sh("ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root")
            _sh("ip", "netns", "exec", ns, "iptables", "-F", "INPUT")
            if percent <= 0:
                continue
            r = _sh("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "loss", f"{percent}%")
            if r.returncode == 0:
                self.method = "netem"
                continue
            r2 = _sh(
                "ip",
                "netns",
                "exec",
                ns,
                "iptables",
                "-A",
                "INPUT",
                "-i",
                dev,
                "-m",
                "statistic",
                "--mode",
                "random",
                "--probability",
                f"{percent / 100:.4f}",
                "-j",
                "DROP",
            )
            if r2.returncode != 0:
                pytest.skip(
                    f"no way to drop packets here: netem: {r.stderr.strip()}; iptables: "
                    f"{(r2.stderr or 'not installed').strip()}"
                )
            self.method = "iptables statistic"


@pytest.fixture
def link():
    if shutil.which("tc") is None and shutil.which("iptables") is None:
        pytest.skip("neither tc (netem) nor iptables is installed to drop packets")
    with built(LossyLink(str(os.getpid() % 10000))) as link:
        link.set_loss(1.0)  # skips here, before any node starts, where no loss can be applied
        link.set_loss(0.0)
        yield link


def _start(ns: str, node: str, log: Path, domain: int, *params: str) -> tuple[subprocess.Popen, object]:
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
        FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
        PYTHONUNBUFFERED="1",
    )
    f = log.open("w")
    proc = subprocess.Popen(
        ["ip", "netns", "exec", ns, *node_command(node, params=params)],
        env=env,
        stdout=f,
        stderr=subprocess.STDOUT,
    )
    return proc, f


def _one_run(link: LossyLink, tmp: Path, percent: float, domain: int) -> dict:
    link.set_loss(percent)
    tmp.mkdir()
    a, b = link.ns
    procs = [
        _start(
            a,
            "recorder",
            tmp / "recorder.log",
            domain,
            f"output:={tmp / 'bag'}",
            'topics:=["joint_states", "motor_voltage", "controller/internals"]',
        ),
        _start(
            a,
            "plant",
            tmp / "plant.log",
            domain,
            f"duration:={DURATION}",
            "wait_for_subscribers:=2",
            "command_timeout:=0.2",
            f"qos_reliability:={QOS}",
        ),
        _start(b, "controller", tmp / "controller.log", domain, f"qos_reliability:={QOS}"),
    ]
    plant = procs[1][0]
    try:
        deadline = 90.0
        # The plant starts once the controller is discovered, runs DURATION, then idles.
        import time

        t0 = time.monotonic()
        while time.monotonic() - t0 < deadline and "duration reached" not in (tmp / "plant.log").read_text():
            assert plant.poll() is None, (tmp / "plant.log").read_text()
            time.sleep(0.2)
        assert "duration reached" in (tmp / "plant.log").read_text(), "the loop got stuck"
    finally:
        for order in ((2, 1), (0,)):
            for i in order:
                procs[i][0].send_signal(signal.SIGINT)
            for i in order:
                try:
                    procs[i][0].wait(60)
                except subprocess.TimeoutExpired:
                    procs[i][0].kill()
                procs[i][1].close()
    codes = [p.returncode for p, _ in procs]
    assert codes == [0, 0, 0], (
        codes,
        [(tmp / f"{n}.log").read_text()[-2000:] for n in ("recorder", "plant", "controller")],
    )
    plant_log = (tmp / "plant.log").read_text()
    diag = json.loads(plant_log.split("plant stopped: ", 1)[1].splitlines()[0])
    ctrl = json.loads((tmp / "controller.log").read_text().split("controller stopped: ", 1)[1].splitlines()[0])
    from flexjoint_ros.app.report import I_ERR, load_run

    e = load_run(tmp / "bag").internals[:, I_ERR]
    return {
        "loss": percent,
        "rms": float(np.sqrt(np.mean(e**2))),
        "steps": diag["steps"],
        "commands": diag["commands"],
        "controller_steps": ctrl["steps"],
        "watchdog_trips": diag["watchdog_trips"],
        "latency_p99_ms": 1e3 * diag["latency_p99_s"],
    }


def test_tracking_through_a_lossy_link_degrades_boundedly_and_nothing_hangs(link, tmp_path):
    base = 150 + os.getpid() % 50
    results = [_one_run(link, tmp_path / f"loss{int(p)}", p, base + i) for i, p in enumerate((0.0, 5.0, 20.0))]
    for r in results:
        print(
            f"loss {r['loss']:g} % ({link.method or 'none'}): RMS {r['rms']:.4f} rad, commands "
            f"{r['commands']}/{r['steps']}, controller steps {r['controller_steps']}, "
            f"watchdog trips {r['watchdog_trips']}, latency p99 {r['latency_p99_ms']:.2f} ms"
        )
    clean, five, twenty = results
    for r in results:
        assert r["steps"] == int(DURATION * 1000)  # no stuck loop: the plant ran its whole duration
        assert r["controller_steps"] > 0.5 * r["steps"]  # the controller kept working
        assert np.isfinite(r["rms"])
    assert clean["watchdog_trips"] == 0 and clean["rms"] < 0.2
    # The loss is real: commands go missing.
    assert twenty["commands"] < five["commands"] < clean["commands"]
    # Degradation, measured (printed above) and bounded. With best-effort control
    # topics a lost sample is dropped, not delivered late; the plant holds the
    # last command and the controller catches up over the samples it missed.
    # Measured here, run to run: 5 % loss 0.075-0.62 rad, 20 % 0.074-1.86 rad (the
    # loop is near its edge when several samples in a row are lost). Bounded
    # means it never runs away and the watchdog never has to cut in at 5 %: below
    # 2.5 rad, where y_m itself travels 1.4 rad in these 5 s.
    assert five["watchdog_trips"] == 0
    assert five["rms"] < 2.5 and twenty["rms"] < 2.5
