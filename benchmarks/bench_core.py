"""Numeric core benchmark: prints figures, asserts nothing.

    python benchmarks/bench_core.py

Controller and plant step cost per call (median of many calls), and the offline
real-time factor of one 10 s run at 1 kHz and of a batch of 1000 such runs
(physical plant, saturation, encoder quantisation and velocity filter on).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
from flexjoint_ros.core.model import PAPER_REFERENCE, QuanserParams, phase_model, physical_state_space
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled

TS = 1e-3


def per_call(fn, n=20000) -> float:
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1e3


def main() -> None:
    p = QuanserParams()
    ctrl = UdeSlidingModeController(phase_model(p), PAPER_REFERENCE, Gains(5.0, 0.01, TS))
    z = np.array([0.1, 0.2, -3.0, 40.0])
    A, B = physical_state_space(p)
    plant = PlantSimulator(A, B, sample_time=TS, disturbance=Disturbance())
    c_us = per_call(lambda: ctrl.step(z, 1.0))
    p_us = per_call(lambda: plant.step(1.0))
    print(f"controller step: {c_us:.2f} us median (target <= 10 us)")
    print(f"plant step:      {p_us:.2f} us median")

    common = {
        "nominal": phase_model(p),
        "reference": PAPER_REFERENCE,
        "duration": 10.0,
        "true_params": p,
        "uncertainty": 0.4,
    }
    t0 = time.perf_counter()
    simulate_sampled(SampledScenario(gains=Gains(5.0, 0.01, TS), **common))
    one = time.perf_counter() - t0
    print(f"one 10 s run at 1 kHz: {one:.3f} s wall, {10.0 / one:.0f}x real time (target >= 200x)")

    rng = np.random.default_rng(0)
    n = 1000
    gains = [Gains(float(k), float(t), TS) for k, t in zip(rng.uniform(1, 20, n), rng.uniform(0.001, 0.02, n))]
    t0 = time.perf_counter()
    simulate_sampled(SampledScenario(gains=gains, **{**common, "uncertainty": list(rng.uniform(0, 0.6, n))}))
    batch = time.perf_counter() - t0
    print(f"1000 runs of 10 s, batched: {batch:.2f} s wall (target <= 2 s), {n * 10.0 / batch:.0f}x real time")


if __name__ == "__main__":
    main()
