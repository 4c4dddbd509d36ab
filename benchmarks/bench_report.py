"""What a user waits for after the loop: the report and the figures of a 20 s run, beside an
earlier revision's. Prints figures.

    .venv/bin/python benchmarks/bench_report.py [--against REV] [--repeats 5] [--duration 20]

Records one run of the main job (``flexjoint run --rtf 0 --no-plots``, the shipped config), then
reads its bag as ``flexjoint run`` does after the loop: the report's and the figures' imports,
``load_run``, ``summarize``, ``format_summary`` and ``plot_run``, each time in a fresh process,
alternating this checkout with the package at ``REV`` (default e398243, before the bulk reader,
the envelopes and the fixed margins; a ``git worktree`` in a temporary folder, first on
PYTHONPATH). Prints each run's seconds, split into reading the bag and drawing, and the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
REPORT = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from flexjoint_ros.app.figures import plot_run
from flexjoint_ros.app.report import format_summary, load_run, summarize
run = load_run(sys.argv[1])
text = format_summary(summarize(run))
t1 = time.perf_counter()
plot_run(run, Path(sys.argv[2]))
t2 = time.perf_counter()
print(json.dumps({"read": t1 - t0, "draw": t2 - t1, "total": t2 - t0}))
"""


def timed(tree: Path, bag: Path, out: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(
        [sys.executable, "-c", REPORT, str(bag), str(out)],
        cwd=tree,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="e398243", help="the earlier revision (default e398243)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0, help="the recorded run's length, s (default 20)")
    args = ap.parse_args()
    flexjoint = Path(sys.executable).with_name("flexjoint")
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        subprocess.run(
            [str(flexjoint), "run", "--rtf", "0", "--no-plots", "--quiet", "--duration", f"{args.duration:g}",
             "--out", str(run)],
            check=True,
        )  # fmt: skip
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(old), args.against],
                       check=True, capture_output=True)  # fmt: skip
        times: dict[str, list[dict[str, float]]] = {"this checkout": [], args.against: []}
        try:
            print(f"bench_report: the report and figures of a {args.duration:g} s run's bag, {args.repeats} times each")
            for i in range(args.repeats):
                for name, tree in (("this checkout", HERE), (args.against, old)):
                    t = timed(tree, run / "bag", Path(tmp) / f"fig_{i}_{name.replace(' ', '_')}")
                    times[name].append(t)
                    print(
                        f"  run {i + 1}: {name:<14} {t['total']:5.2f} s (reading and summary {t['read']:.2f} s, "
                        f"figures {t['draw']:.2f} s)",
                        flush=True,
                    )
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(old)], check=False)
    med = {
        name: {k: statistics.median(t[k] for t in v) for k in ("read", "draw", "total")} for name, v in times.items()
    }
    new, prev = med["this checkout"], med[args.against]
    print(
        f"median: this checkout {new['total']:.2f} s (reading {new['read']:.2f}, figures {new['draw']:.2f}), "
        f"{args.against} {prev['total']:.2f} s (reading {prev['read']:.2f}, figures {prev['draw']:.2f}): "
        f"{new['total'] / prev['total']:.2f} x; target <= 1.5 s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
