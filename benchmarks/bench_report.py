"""What a user waits for after the loop: the report and the figures of a 20 s run, beside an
earlier revision's. Prints figures.

    .venv/bin/python benchmarks/bench_report.py [--against REV] [--repeats 3] [--duration 20]

Runs the main job (``flexjoint run --duration 20``, the shipped config, paced lockstep) with its
figures and with ``--no-plots``, alternated, from this checkout and from the package at ``REV``
(default e398243, before the bulk reader, the envelopes, the fixed margins and the figure
workers; a ``git worktree`` in a temporary folder, first on PYTHONPATH). Each run's wait after
the loop is timed from outside, as a user sees it: from the "running" line, plus the loop's own
wall time from the pace line, to the process's exit. The figures' cost is the median wait with
them minus without; the target is the report and figures within 1.5 s of the loop's end.

Then, in a process of its own that has imported what ``flexjoint run``'s has, on the first run's
bag: the bag read and summarized with the collector as it is, frozen (``gc.freeze()``), and frozen
and off (``gc.disable()`` too, as the run does); and the three figures drawn one after the other
on new sheets and on sheets a worker has warmed (``figures._warm_sheets``), alternated,
``--repeats`` times each.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
RUN = "import sys; from flexjoint_ros.app.cli import main; sys.exit(main(sys.argv[1:]))"
PARTS = """
import gc, sys, time
from pathlib import Path
import rclpy  # noqa: F401  (the run's process holds rclpy, scipy and rosbags' types)
from flexjoint_ros.app import cli, figures  # noqa: F401
from flexjoint_ros.app.report import load_run, summarize
from flexjoint_ros.io.cdr import typestore

bag, repeats = Path(sys.argv[1]), int(sys.argv[2])
typestore()
print(f"  in one process, {len(gc.get_objects())} objects held, on {bag}:")
for i in range(repeats):
    for what, frozen, off in (("as it is       ", False, False), ("frozen         ", True, False),
                              ("frozen and off ", True, True)):  # the last as flexjoint run's report does
        if frozen:
            gc.freeze()
        if off:
            gc.disable()
        t = time.perf_counter()
        data = load_run(bag)
        t1 = time.perf_counter()
        summary = summarize(data)
        t2 = time.perf_counter()
        gc.enable()
        gc.unfreeze()
        print(f"    {i + 1}: the collector {what}: bag {t1 - t:.3f} s, summary {t2 - t1:.3f} s", flush=True)
figures._warm_sheets()  # the fonts, mathtext and scipy loaded for both (not figures._warm: no nice 19 here)
out = bag.parent / "parts"
out.mkdir(exist_ok=True)
for i in range(repeats):
    for warm in (False, True):
        figures._WARM.clear()
        if warm:
            figures._warm_sheets()
        times = []
        for draw in figures.DRAWERS:
            t = time.perf_counter()
            draw(data, summary, out)
            times.append(time.perf_counter() - t)
        what = "warmed sheets" if warm else "new sheets   "
        each = ", ".join(f"{d.__name__[5:]} {x:.3f}" for d, x in zip(figures.DRAWERS, times))
        print(f"    {i + 1}: figures on {what}: drawn in {sum(times):.3f} s ({each})", flush=True)
"""
PACE = re.compile(r"pace\s+\S+ s simulated in ([\d.]+) s")


def one_run(tree: Path, out: Path, duration: float, plots: bool) -> dict[str, float | None]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-c", RUN, "run", "--duration", f"{duration:g}", "--out", str(out)]
    cmd += [] if plots else ["--no-plots"]
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    running = loop = None
    assert proc.stdout is not None
    for line in proc.stdout:
        if running is None and "; running" in line:
            running = time.perf_counter()
        if (m := PACE.search(line)) is not None:
            loop = float(m.group(1))
    proc.wait()
    end = time.perf_counter()
    if proc.returncode != 0 or running is None or loop is None:
        raise SystemExit(f"{cmd} failed (exit {proc.returncode})")
    summary = json.loads((out / "summary.json").read_text())
    parts = summary.get("report_parts_s") or {}
    return {"wait": end - running - loop, "report": summary.get("report_s"), "after_loop": summary.get("after_loop_s"),
            "nodes_up": summary["nodes_up_s"], **parts}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="e398243", help="the earlier revision (default e398243)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0, help="each run's length, s (default 20)")
    args = ap.parse_args()
    waits: dict[tuple[str, bool], list[dict[str, float | None]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(old), args.against],
                       check=True, capture_output=True)  # fmt: skip
        trees = (("this checkout", HERE), (args.against, old))
        try:
            print(f"bench_report: the wait after a {args.duration:g} s run's loop, {args.repeats} runs each")
            for i in range(args.repeats):
                for name, tree in trees:
                    for plots in (True, False):
                        out = Path(tmp) / f"run_{i}_{name.replace(' ', '_')}_{plots}"
                        t = one_run(tree, out, args.duration, plots)
                        waits.setdefault((name, plots), []).append(t)
                        report = f", report and figures {t['report']:.2f} s" if t["report"] is not None else ""
                        if t.get("after_loop") is not None:
                            report += f", summary printed {t['after_loop']:.2f} s after the loop"
                        if t.get("bag") is not None:
                            report += f" (bag {t['bag']:.2f}, summary {t['summary']:.2f}, figures {t['figures']:.2f})"
                        what = "with figures" if plots else "--no-plots  "
                        print(
                            f"  run {i + 1}: {name:<14} {what} waited {t['wait']:5.2f} s after the loop{report} "
                            f"(nodes up {t['nodes_up']:.2f} s)",
                            flush=True,
                        )
            first = Path(tmp) / "run_0_this_checkout_True" / "bag"
            subprocess.run([sys.executable, "-c", PARTS, str(first), str(args.repeats)], cwd=HERE, check=True)
        finally:
            subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force", str(old)], check=False)
    for name, _tree in trees:
        with_, without = (statistics.median(float(t["wait"] or 0) for t in waits[(name, p)]) for p in (True, False))
        reports = [t["report"] for t in waits[(name, True)] if t["report"] is not None]
        rep = f"; report and figures, median {statistics.median(reports):.2f} s" if reports else ""
        if after := [float(t["after_loop"]) for t in waits[(name, True)] if t.get("after_loop") is not None]:
            rep += (
                f"; figures and summary {statistics.median(after):.2f} s after the loop's end, median "
                f"({max(after):.2f} s at most; target <= 1.5)"
            )
        print(
            f"median {name}: waited {with_:.2f} s with figures, {without:.2f} s without: "
            f"the figures cost {with_ - without:.2f} s{rep}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
