"""Studies on Dask: prints figures, asserts nothing.

    python benchmarks/bench_cluster.py                 # 100 000 runs of 10 s (about 10 min here)
    python benchmarks/bench_cluster.py --runs 5000     # a quick look

The shipped Monte Carlo (``config/montecarlo.yaml``: the set-point demo on a
rig drawn per run), the same runs three ways side by side in one go: in this
process (no Dask), on a local cluster of one worker, and of two. For each:
wall time, and the peak memory of this process and of all its children (the
workers and their nannies) sampled every 0.2 s. Then whether the three tables
are equal to the bit, the ratios, and the dry-run estimate of 10^6 runs on
two workers.
"""

from __future__ import annotations

import argparse
import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import psutil

from flexjoint_ros.app.cluster import Execution, estimate, format_estimate, run_study
from flexjoint_ros.app.montecarlo import default_spec_file, load_spec
from flexjoint_ros.core.montecarlo import MonteCarloStudy


@contextmanager
def peak_memory() -> Iterator[Callable[[], tuple[float, float]]]:
    """Peak RSS (MB) of this process and of this process with all its descendants."""
    me = psutil.Process()
    peaks = [0.0, 0.0]
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            own = me.memory_info().rss
            total = own
            for child in me.children(recursive=True):
                with contextlib.suppress(psutil.Error):  # a child that just ended
                    total += child.memory_info().rss
            peaks[0] = max(peaks[0], own / 2**20)
            peaks[1] = max(peaks[1], total / 2**20)
            stop.wait(0.2)

    t = threading.Thread(target=sample, daemon=True)
    t.start()
    try:
        yield lambda: (peaks[0], peaks[1])
    finally:
        stop.set()
        t.join()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    study = MonteCarloStudy.from_spec(load_spec(default_spec_file()), runs=args.runs, duration=args.duration)
    print(f"bench_cluster: {study.runs} runs of {study.loop.duration:g} s (config/montecarlo.yaml), seed {study.seed}")
    results, walls = {}, {}
    for name, ex in (
        ("in this process", Execution(workers=0)),
        ("1 local worker", Execution(workers=1)),
        ("2 local workers", Execution(workers=2)),
    ):
        with peak_memory() as peak:
            t0 = time.perf_counter()
            results[name] = run_study(study, ex, progress=False)
            walls[name] = time.perf_counter() - t0
            own, total = peak()
        rate = study.runs / walls[name]
        print(
            f"  {name:<16} {walls[name]:8.1f} s  ({rate:7.0f} runs/s)   peak memory: this process {own:6.0f} MB, "
            f"with its workers {total:6.0f} MB"
        )
    ref = results["in this process"]
    same = all(np.array_equal(r[k], ref[k], equal_nan=True) for r in results.values() for k in ref)
    print(f"  the three tables equal to the bit: {same}")
    w1, w2, w0 = walls["1 local worker"], walls["2 local workers"], walls["in this process"]
    print(f"  2 workers / 1 worker: {w2 / w1:.3f}   1 worker / in this process: {w1 / w0:.3f}")
    big = study.with_runs(1_000_000)
    short = MonteCarloStudy.from_spec(load_spec(default_spec_file()), duration=1.0)
    ex = Execution(workers=2)
    chunk = ex.chunk_for(big.runs, 2)
    est = estimate(big, calibrate=short, duration_ratio=study.loop.duration / 1.0, workers=2, chunk=chunk)
    print("  the runs of 10^6: " + format_estimate(est, ex.describe(2), elapsed=0.0))


if __name__ == "__main__":
    main()
