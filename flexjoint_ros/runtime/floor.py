"""The machine's own wake-up floor: a plain Python loop sleeping to absolute deadlines, no ROS.

What any loop on this machine can hold, measured beside a run so that the
run's on-time fraction is read against it (``flexjoint run --free-running``,
``benchmarks/pingpong.py sleep``, ``benchmarks/bench_nodes.py``).
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["lateness_report", "sleep_floor"]


def lateness_report(late: list[float] | np.ndarray, sample_time: float) -> dict[str, float | int]:
    """Deadlines met within ``sample_time / 2``, and the 99th percentile and largest lateness."""
    a = np.asarray(late, dtype=float)
    if a.size == 0:
        return {"deadlines": 0, "on_time_fraction": float("nan"), "lateness_p99_s": float("nan")}
    return {
        "deadlines": int(a.size),
        "on_time_fraction": float(np.mean(a <= sample_time / 2)),
        "lateness_p99_s": float(np.percentile(a, 99)),
        "lateness_max_s": float(a.max()),
    }


def sleep_floor(seconds: float, sample_time: float = 1e-3) -> dict[str, float | int]:
    """Sleep to ``seconds / sample_time`` deadlines ``sample_time`` apart; report how late each wake-up was."""
    t0 = time.monotonic() + 0.01
    late = []
    for k in range(int(seconds / sample_time)):
        deadline = t0 + k * sample_time
        wait = deadline - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        late.append(time.monotonic() - deadline)
    return lateness_report(late, sample_time)
