"""The live view: a real WebSocket client of the Foxglove protocol against ``flexjoint run --live``."""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosutil import next_domain_id

from flexjoint_ros.core.sampled import simulate_sampled
from flexjoint_ros.io.live import Downsampler
from flexjoint_ros.parameters import ControllerConfig, LiveConfig, PlantConfig, offline_scenario
from flexjoint_ros.runtime.controller import INTERNALS_LABELS
from flexjoint_ros.runtime.plant import STATE_LABELS

LAYOUT = Path(__file__).resolve().parent.parent / "config" / "foxglove" / "flexjoint_layout.json"
SUBPROTOCOL = "foxglove.sdk.v1"


class Client:
    """A Foxglove WebSocket client (the ``websockets`` library): advertise, subscribe, decode."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, dict]]] = {}
        self.server_info: dict = {}

    def read_until(self, cond, deadline_s: float) -> bool:
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            if cond():
                return True
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            self._take(frame)
        return cond()

    def _take(self, frame) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["id"]: c for c in msg["channels"]})
            return
        op, sub, log_time = struct.unpack_from("<BIQ", frame)
        assert op == 1, op  # MessageData
        topic = self.subs[sub]
        self.got.setdefault(topic, []).append((log_time, json.loads(bytes(frame[13:]))))

    def subscribe_all(self) -> None:
        subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(sorted(self.channels))]
        self.subs = {s["id"]: self.channels[s["channelId"]]["topic"] for s in subs}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def test_the_live_rows_are_those_of_the_loop_at_the_stated_rate():
    d = Downsampler(0.01)
    stamps = np.round(np.arange(0, 0.1, 1e-3), 9)
    kept = np.concatenate([d.take(np.c_[stamps[i : i + 10], np.zeros(10)]) for i in range(0, 100, 10)])
    assert list(np.round(kept[:, 0], 9)) == list(np.round(np.arange(0, 0.1, 0.01), 9))
    assert d.take(np.array([[0.0, 1.0]]))[:, 0].tolist() == [0.0]  # time went back: starts again


def test_a_row_is_streamed_as_the_joint_state_the_bag_holds():
    from flexjoint_ros.io.live import JointStateJson

    text = JointStateJson(["u", "sigma"]).encode(12_345_678_901, [0.1, -3.25e-17])
    assert json.loads(text) == {
        "header": {"stamp": {"sec": 12, "nsec": 345_678_901}, "frame_id": ""},
        "name": ["u", "sigma"],
        "position": [0.1, -3.25e-17],
        "velocity": [],
        "effort": [],
    }


def test_the_shipped_layout_plots_the_columns_it_names():
    """Each plotted path's index is the column its label names, in the rows the nodes publish."""
    layout = json.loads(LAYOUT.read_text())
    columns = {
        "/controller/internals": INTERNALS_LABELS.split(",")[1:],
        "/plant/state": STATE_LABELS.split(",")[1:],
    }
    seen = 0
    for pid, cfg in layout["configById"].items():
        for p in cfg.get("paths", []):
            topic, index = re.fullmatch(r"(/[a-z/_]+)\.position\[(\d+)\]", p["value"]).groups()
            assert columns[topic][int(index)] == p["label"].split(":")[0].split(" ")[0], (pid, p)
            seen += 1
    assert seen >= 10
    kinds = {pid.split("!")[0] for pid in layout["configById"]}
    assert kinds == {"Plot", "Gauge", "DiagnosticSummary"}

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


@pytest.mark.wallclock
@pytest.mark.ros
@pytest.mark.slow
def test_a_real_client_receives_the_loop_live_and_its_values_are_the_bags(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", "3", "--no-plots"]
    proc = subprocess.Popen(
        [*cmd, "--live", "--live-port", "0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    lines: list[str] = []
    url: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"live view: (ws://127\.0\.0\.1:\d+)", line)
            if m:
                url.append(m.group(1))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not url and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert url, "".join(lines) + proc.stderr.read()
        from websockets.sync.client import connect

        with connect(url[0], subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            client = Client(ws)
            assert client.read_until(lambda: len(client.channels) >= 4, 10), client.channels
            topics = {c["topic"]: c for c in client.channels.values()}
            assert set(topics) == {"/controller/internals", "/plant/state", "/diagnostics", "/live/gains"}
            assert topics["/diagnostics"]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
            assert topics["/controller/internals"]["schemaName"] == "sensor_msgs/msg/JointState"
            client.subscribe_all()

            def enough() -> bool:
                g = client.got
                return len(g.get("/controller/internals", [])) >= 60 and "/live/gains" in g and "/diagnostics" in g

            assert client.read_until(enough, 20), {t: len(v) for t, v in client.got.items()}
        # closed mid-run (the with block): the loop must not notice
        assert proc.poll() is None, "the run ended before the client left: not a mid-run disconnect"
        assert proc.wait(timeout=60) == 0, "".join(lines) + proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    summary = json.loads((out / "summary.json").read_text())
    # the loop did not notice: every sample stepped, the same as offline to the bit of lockstep
    assert summary["control_steps"] == 3000
    twin = offline_scenario(PlantConfig.from_params({}), ControllerConfig.from_params({}), duration=3.0)
    assert summary["rms_tracking_error"] == pytest.approx(float(simulate_sampled(twin).rms_tracking_error), abs=1e-9)

    # the streamed samples: rate_hz of the loop's stamps, each equal to the bag's row of that stamp
    live = client.got["/controller/internals"]
    stamps = np.array([m["header"]["stamp"]["sec"] + m["header"]["stamp"]["nsec"] * 1e-9 for _, m in live])
    period = 1.0 / LiveConfig.from_params({}).rate_hz  # the shipped rate (config/flexjoint.yaml's)
    assert np.allclose(np.diff(stamps), period, atol=1e-6), np.diff(stamps)[:20]
    assert all(t == m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nsec"] for t, m in live)
    for topic, labels in (("/controller/internals", INTERNALS_LABELS), ("/plant/state", STATE_LABELS)):
        bag = _bag_rows(out / "bag" / "bag.mcap", topic)
        streamed = client.got[topic]
        assert len(streamed) >= 30 and streamed[0][1]["name"] == labels.split(",")[1:]
        for _, m in streamed:
            ns = m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nsec"]
            assert m["position"] == bag[ns], (topic, ns)  # the same numbers, to the last bit
    gains = client.got["/live/gains"][-1][1]
    assert gains == {"k": 5.0, "tau": 0.01, "law": "ude_smc"}
    names = {s["name"] for _, m in client.got["/diagnostics"] for s in m["status"]}
    assert {"plant", "controller", "recorder"} <= names
    assert "live view: ws://127.0.0.1:" in "".join(lines)


def _bag_rows(path: Path, topic: str) -> dict[int, list[float]]:
    """Header stamp -> positions of ``topic``, read by the mcap library and its ROS 2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = {}
    with path.open("rb") as f:
        for _, _, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic]):
            rows[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = list(msg.position)
    return rows
