"""Numeric core benchmark: prints figures, asserts nothing.

    python benchmarks/bench_core.py          # python-control too: pip install -e .[bench]

Side by side in one process:

* the paper case (k = 5, tau = 10 ms, 10 s): the package's exact LTI solution
  (what ``flexjoint paper`` runs), python-control's ``input_output_response``
  (RK45, default tolerances) on the same loop when python-control is
  installed, and the DOP853 integration (rtol 1e-10) the tests cross-check
  against; then ``flexjoint paper``'s six cases;
* one sampled 10 s run at 1 kHz (physical plant, encoders, velocity filter,
  saturation, limited controller): the single-run path of plain floats, and
  the same run through the batch path as a batch of one;
* a batch of 1000 such runs;
* the controller's and the plant's step cost per call (what the nodes call).

Times are the median of repeats (min in brackets); wall clock, on one core.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from flexjoint_ros.app.paper import CASES, K_WITHOUT_UDE, _simulate, paper_loop
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.continuous import closed_loop_dynamics, simulate_continuous, simulate_exact
from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
from flexjoint_ros.core.model import PAPER_REFERENCE, QuanserParams, phase_model, physical_state_space
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled

TS = 1e-3


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """(median, min) seconds over ``repeats`` calls, and the last result."""
    out: object = None
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), out


def per_call(fn: Callable[[], object], n: int = 20000) -> float:
    samples = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1e3


def fmt(med: float, best: float) -> str:
    return f"{med * 1e3:8.1f} ms [{best * 1e3:.1f}]"


def paper_case() -> None:
    loop = paper_loop(5.0, 0.01)
    print("paper case k = 5, tau = 10 ms, 10 s (RMS e, max |u|):")
    exact_t, exact_min, exact = timed(lambda: simulate_exact(loop, duration=10.0), 10)
    m = exact.metrics()  # type: ignore[attr-defined]
    print(f"  exact LTI (the package)        {fmt(exact_t, exact_min)}  {m['rms_tracking_error']:.6g}  "
          f"{m['max_abs_voltage']:.6g}")  # fmt: skip
    try:
        import control as ct
    except ImportError:
        print("  python-control                 skipped: not installed (pip install -e .[bench])")
    else:
        sys = ct.nlsys(lambda t, x, u, p: closed_loop_dynamics(t, x, float(u[0]), loop), None, states=10, inputs=1)
        t = np.arange(10001) * TS
        x0 = np.zeros(10)
        ct_t, ct_min, resp = timed(lambda: ct.input_output_response(sys, t, np.ones_like(t), x0), 3)
        x = resp.states.T  # type: ignore[attr-defined]
        e = x[:, 0] - x[:, 4]
        u = loop.voltage(x, np.ones_like(t))
        print(f"  python-control (RK45)          {fmt(ct_t, ct_min)}  {np.sqrt(np.mean(e**2)):.6g}  "
              f"{np.max(np.abs(u)):.6g}   exact is {ct_t / exact_t:.0f}x faster")  # fmt: skip
    dop_t, dop_min, dop = timed(lambda: simulate_continuous(loop, duration=10.0), 2)
    md = dop.metrics()  # type: ignore[attr-defined]
    print(f"  DOP853 rtol 1e-10 (the tests)  {fmt(dop_t, dop_min)}  {md['rms_tracking_error']:.6g}  "
          f"{md['max_abs_voltage']:.6g}   exact is {dop_t / exact_t:.0f}x faster")  # fmt: skip

    def six() -> None:
        for k, tau in CASES:
            _simulate(k, tau, True)
        for k in K_WITHOUT_UDE:
            _simulate(k, CASES[0][1], False)

    six_t, six_min, _ = timed(six, 5)
    print(f"  flexjoint paper's six cases    {fmt(six_t, six_min)}   (target <= 500 ms)")


def sampled() -> None:
    p = QuanserParams()
    common = {
        "nominal": phase_model(p),
        "reference": PAPER_REFERENCE,
        "duration": 10.0,
        "true_params": p,
        "command": Command(),
    }
    g = Gains(5.0, 0.01, TS)
    print("one sampled 10 s run at 1 kHz (encoders, filter, saturation, limited controller):")
    one_t, one_min, _ = timed(lambda: simulate_sampled(SampledScenario(gains=g, uncertainty=0.4, **common)), 20)
    print(f"  single-run path (plain floats) {fmt(one_t, one_min)}  {10.0 / one_t:.0f}x real time "
          "(target >= 300x: <= 33 ms)")  # fmt: skip
    b1_t, b1_min, _ = timed(lambda: simulate_sampled(SampledScenario(gains=[g], uncertainty=[0.4], **common)), 3)
    print(f"  batch path, a batch of one     {fmt(b1_t, b1_min)}  {10.0 / b1_t:.0f}x real time; "
          f"the single-run path is {b1_t / one_t:.1f}x faster")  # fmt: skip
    rng = np.random.default_rng(0)
    n = 1000
    gains = [Gains(float(k), float(t), TS) for k, t in zip(rng.uniform(1, 20, n), rng.uniform(0.001, 0.02, n))]
    unc = list(rng.uniform(0, 0.6, n))
    batch_t, batch_min, _ = timed(lambda: simulate_sampled(SampledScenario(gains=gains, uncertainty=unc, **common)), 2)
    print(f"  1000 runs, batched             {fmt(batch_t, batch_min)}  {n * 10.0 / batch_t:.0f}x real time "
          "(target <= 1.6 s)")  # fmt: skip


def steps() -> None:
    p = QuanserParams()
    ctrl = UdeSlidingModeController(phase_model(p), PAPER_REFERENCE, Gains(5.0, 0.01, TS), voltage_limit=10.0)
    z = np.array([0.1, 0.2, -3.0, 40.0])
    A, B = physical_state_space(p)
    plant = PlantSimulator(A, B, sample_time=TS, disturbance=Disturbance())
    print("per call, median (what the nodes call each sample):")
    c_us, p_us = per_call(lambda: ctrl.step(z, 1.0)), per_call(lambda: plant.step(1.0))
    print(f"  controller step {c_us:.2f} us, plant step {p_us:.2f} us")


def main() -> None:
    paper_case()
    sampled()
    steps()


if __name__ == "__main__":
    main()
