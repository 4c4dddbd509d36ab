"""``flexjoint montecarlo``'s time estimate beside the time the command took. Prints figures.

    .venv/bin/python benchmarks/bench_estimate.py [--runs 200,1000,2000,5000,10000] [--workers N]

Each study runs as a user runs it (``flexjoint montecarlo --runs N --out DIR --quiet``, the
shipped spec, figures included, a local Dask cluster of one worker per core unless ``--workers``),
timed from the process's start to its exit. The estimate is the one the command prints once its
workers are up: the whole command, the time so far included. Target: within 25 % of the run.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ABOUT = re.compile(r"about ([\d.]+) (s|min|h) in all")
SCALE = {"s": 1.0, "min": 60.0, "h": 3600.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="200,1000,2000,5000,10000", help="the study sizes, comma-separated")
    ap.add_argument("--workers", type=int, default=None, help="local workers (default: one per core)")
    args = ap.parse_args()
    flexjoint = Path(sys.executable).with_name("flexjoint")
    within = 0
    sizes = [int(n) for n in args.runs.split(",")]
    print(f"bench_estimate: flexjoint montecarlo's estimate against its run, {len(sizes)} studies")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            cmd = [str(flexjoint), "montecarlo", "--runs", str(n), "--out", f"{tmp}/mc_{n}", "--quiet"]
            cmd += [] if args.workers is None else ["--workers", str(args.workers)]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            took = time.perf_counter() - t0
            m = ABOUT.search(done.stdout)
            if m is None:
                raise SystemExit(f"no estimate in the output of {cmd}:\n{done.stdout}")
            said = float(m.group(1)) * SCALE[m.group(2)]
            error = said / took - 1
            within += abs(error) <= 0.25
            print(f"  {n:>6} runs: estimated {said:6.1f} s, took {took:6.1f} s ({error:+.0%})", flush=True)
    print(f"{within} of {len(sizes)} estimates within 25 % of their runs (target: all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
