"""How long ``flexjoint run`` takes to bring its nodes up, by Fast DDS's initial announcements.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 10] [--counts 20 100] [--separate]

Prints figures, asserts nothing. Each repeat runs ``flexjoint run --duration 0.5 --no-plots``
once per announcement count, alternating, each in a fresh process (Fast DDS reads its profile
once per process), and reads ``nodes_up_s`` from the run's summary. A run whose processes miss
each other's announcements waits for the next periodic one, about 3 s later: those are counted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

WRAPPER = """
import sys
import flexjoint_ros.app.run as run
run.FASTDDS_PROFILE = run.FASTDDS_PROFILE.replace("<count>{shipped}</count>", "<count>{count}</count>")
from flexjoint_ros.app.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _shipped_count() -> int:
    from flexjoint_ros.app.run import FASTDDS_PROFILE

    return int(FASTDDS_PROFILE.split("<count>")[1].split("</count>")[0])


def nodes_up(count: int, out: Path, separate: bool) -> float:
    code = WRAPPER.format(shipped=_shipped_count(), count=count)
    cmd = [sys.executable, "-c", code, "run", "--duration", "0.5", "--no-plots", "--quiet", "--out", str(out)]
    subprocess.run([*cmd, *(["--separate"] if separate else [])], check=True, capture_output=True, timeout=120)
    return float(json.loads((out / "summary.json").read_text())["nodes_up_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--counts", type=int, nargs="+", default=[20, 100])
    ap.add_argument("--separate", action="store_true", help="plant, controller and recorder as three processes")
    args = ap.parse_args()
    times: dict[int, list[float]] = {c: [] for c in args.counts}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for c in args.counts:
                times[c].append(nodes_up(c, Path(tmp) / f"{c}_{i}", args.separate))
    print(
        f"nodes up (s), {args.repeats} runs each, {'separate' if args.separate else 'composed'}; shipped count "
        f"{_shipped_count()} (announcements every 50 ms)"
    )
    for c, ts in times.items():
        slow = sum(t > 3.0 for t in ts)
        print(f"  {c:4d} announcements: median {statistics.median(ts):.2f}, max {max(ts):.2f}, "
              f"{slow} of {len(ts)} over 3 s  [{', '.join(f'{t:.1f}' for t in ts)}]")  # fmt: skip


if __name__ == "__main__":
    main()
