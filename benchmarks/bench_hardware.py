"""The hardware node's loop against the simulated plant's, side by side: CPU per sample. Prints figures.

    .venv/bin/python benchmarks/bench_hardware.py [--seconds 10] [--repeats 3]

Alternated ``--repeats`` times, each a recorded ``flexjoint run`` of the shipped loop, free-running:

* ``--hardware fake``: the hardware node on the stand-in board (its exact plant behind it), in a
  process of its own;
* ``--free-running --separate``: the simulated plant in a process of its own.

Each run's summary gives the CPU of the process in the plant's seat from its loop's start, per sample
(``summary.json`` ``cpu``). The target: the hardware node's loop costs no more than the plant's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

RUN = "import sys; from flexjoint_ros.app.cli import main; sys.exit(main(sys.argv[1:]))"
KINDS = {"hardware (fake board)": ["--hardware", "fake"], "simulated plant": ["--free-running", "--separate"]}


def one(argv: list[str], seconds: float, out: Path) -> dict:
    cmd = [sys.executable, "-c", RUN, "run", *argv, "--duration", f"{seconds:g}", "--out", str(out), "--quiet"]
    subprocess.run([*cmd, "--no-plots"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    s = json.loads((out / "summary.json").read_text())
    seat = next(v for k, v in s["cpu"].items() if "hardware" in k.split("+") or k == "plant")
    return {
        "us": seat["us_per_sample"],
        "on_time": s["real_time"].get("on_time_fraction"),
        "rms": s["rms_tracking_error"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    got: dict[str, list[dict]] = {k: [] for k in KINDS}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for kind, argv in KINDS.items():
                r = one(argv, args.seconds, Path(tmp) / f"{i}_{argv[1]}")
                got[kind].append(r)
                print(f"run {i + 1}: {kind:<22} {r['us']:6.0f} us/sample in the plant's seat, "
                      f"{100 * (r['on_time'] or 0):.2f} % on time, RMS {r['rms']:.4f} rad", flush=True)  # fmt: skip
    med = {k: statistics.median(r["us"] for r in v) for k, v in got.items()}
    hw, sim = med["hardware (fake board)"], med["simulated plant"]
    print(f"median: hardware {hw:.0f} us/sample, simulated plant {sim:.0f} us/sample ({hw / sim:.2f} x); target <= 1")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
