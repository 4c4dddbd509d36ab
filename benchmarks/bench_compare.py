"""``flexjoint compare``'s wall time, process included, beside an earlier revision's. Prints figures.

    .venv/bin/python benchmarks/bench_compare.py [--against REV] [--repeats 3]

Both are timed as a user runs them (``flexjoint compare --out DIR``, figures included), one after
the other, alternated ``--repeats`` times, in this venv: this checkout's, and the package as it was
at ``REV`` (default d2c8580, before the matched families and the baselines; a ``git worktree`` in a
temporary folder, put first on PYTHONPATH). Prints each run's seconds and their medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
RUN = "import sys; from flexjoint_ros.app.cli import main; sys.exit(main(sys.argv[1:]))"


def timed(tree: Path, out: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-c", RUN, "compare", "--out", str(out), "--force"],
        cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="d2c8580", help="the earlier revision (default d2c8580)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(old), args.against],
                       check=True, capture_output=True)  # fmt: skip
        try:
            times: dict[str, list[float]] = {"this checkout": [], args.against: []}
            for i in range(args.repeats):
                for name, tree in (("this checkout", HERE), (args.against, old)):
                    s = timed(tree, Path(tmp) / f"out_{i}_{name.replace(' ', '_')}")
                    times[name].append(s)
                    print(f"run {i + 1}: {name:<14} {s:6.2f} s", flush=True)
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(old)], check=False)
    new, prev = (statistics.median(v) for v in times.values())
    print(f"median: this checkout {new:.2f} s, {args.against} {prev:.2f} s ({new / prev:.2f} x); target <= 5 s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
