"""What the live view costs: prints figures, asserts nothing.

    python benchmarks/bench_live.py              # 2 pairs of 20 s runs (about 2 min)
    python benchmarks/bench_live.py --pairs 3 --duration 30

The main job (``flexjoint run``, the shipped configuration: paced lockstep, the
bench composed, recording) side by side with and without ``--live`` and a
Foxglove WebSocket client (the ``websockets`` library) subscribed to every
channel for the whole run, alternated. Per run: the share of samples within
Ts/2 of their wall-clock time and the longest lag (the plant's), the CPU of the
bench process and of the live node (cores: CPU s per wall s), all processes
together, the messages the client decoded per second it was connected (from
the run's "live view" line to its end, start-up and shutdown included), and
the RMS (the same in every run: simulated time).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _client(url: str, stop: threading.Event, counts: dict[str, int]) -> None:
    from websockets.exceptions import ConnectionClosed

    with contextlib.suppress(ConnectionClosed, OSError):  # the run ended, and its server with it
        _watch(url, stop, counts)


def _watch(url: str, stop: threading.Event, counts: dict[str, int]) -> None:
    from websockets.sync.client import connect

    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
        channels: dict[int, str] = {}
        deadline = time.monotonic() + 10
        while len(channels) < 4 and time.monotonic() < deadline:
            msg = ws.recv(timeout=1)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels.update({c["id"]: c["topic"] for c in json.loads(msg)["channels"]})
        subs = {i + 1: cid for i, cid in enumerate(sorted(channels))}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()]}))
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                sub = int.from_bytes(frame[1:5], "little")
                json.loads(frame[13:])  # decoded, as a browser would
                topic = channels[subs[sub]]
                counts[topic] = counts.get(topic, 0) + 1


def one_run(out: Path, duration: float, live: bool) -> dict:
    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--out", str(out), "--duration", str(duration)]
    cmd += ["--no-plots"] + (["--live", "--live-port", "0"] if live else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stop, counts, threads = threading.Event(), {}, []
    t0 = None
    for line in proc.stdout:
        m = re.search(r"live view: (ws://\S+)", line)
        if m:
            t0 = time.monotonic()
            th = threading.Thread(target=_client, args=(m.group(1), stop, counts), daemon=True)
            th.start()
            threads.append(th)
    rc = proc.wait()
    stop.set()
    for th in threads:
        th.join(5)
    s = json.loads((out / "summary.json").read_text())
    span = time.monotonic() - t0 if t0 else None
    cpu = s["cpu"]
    return {
        "rc": rc,
        "rms": s["rms_tracking_error"],
        "on_time": s["real_time"]["on_time_fraction"],
        "lag_ms": 1e3 * (s["real_time"]["longest_lag_s"] or 0.0),
        "bench_cores": next(v["cores"] for k, v in cpu.items() if "plant" in k),
        "live_cores": cpu.get("live", {}).get("cores"),
        "all_cores": cpu["total_cores"],
        "decoded_per_s": {t: n / span for t, n in counts.items()} if span else {},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"bench_live: {args.pairs} pairs of {args.duration:g} s runs of the main job, without and with --live")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            for live in (False, True):
                r = one_run(Path(tmp) / f"{i}_{live}", args.duration, live)
                rates = ", ".join(f"{t} {v:.0f}/s" for t, v in sorted(r["decoded_per_s"].items()))
                live_cpu = f"live node {r['live_cores']:.3f} cores, " if r["live_cores"] is not None else ""
                print(
                    f"  {'with --live + client' if live else 'without':<21} rc {r['rc']}  RMS {r['rms']:.6f} rad  "
                    f"on time {100 * r['on_time']:.2f} %  longest lag {r['lag_ms']:.1f} ms  "
                    f"bench {r['bench_cores']:.3f} cores, {live_cpu}all {r['all_cores']:.3f} cores"
                    + (f"\n      client decoded: {rates}" if rates else "")
                )


if __name__ == "__main__":
    main()
