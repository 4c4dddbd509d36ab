"""The velocity filter's cut-offs against transport delay, offline. Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_filter.py

The physical plant with encoders, k = 5 1/s, tau = 10 ms, 40 % uncertainty,
2 sin t V of disturbance, the paper's step command, the +/-10 V limit and the
limited controller, 10 s at 1 kHz; 0-3 samples between a measurement and its
command reaching the plant, for three pairs of (servo, arm) cut-offs.
"""

from __future__ import annotations

import math

from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import PAPER_REFERENCE, QuanserParams, phase_model
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled


def main() -> None:
    p = QuanserParams()
    print("cut-offs (Hz)   delay  RMS e (rad)  max|u| (V)  at the limit (s)")
    for cutoffs in ((100.0, 100.0), (100.0, 50.0), (50.0, 25.0)):
        for delay in range(4):
            r = simulate_sampled(
                SampledScenario(
                    nominal=phase_model(p),
                    reference=PAPER_REFERENCE,
                    gains=Gains(5.0, 0.01, 1e-3),
                    duration=10.0,
                    true_params=p,
                    uncertainty=0.4,
                    disturbance=Disturbance(2.0, 1 / (2 * math.pi)),
                    cutoffs_hz=cutoffs,
                    delay_steps=delay,
                )
            )
            print(
                f"{cutoffs[0]:>5g}/{cutoffs[1]:<5g}      {delay}  {float(r.rms_tracking_error):>11.4f}"
                f"  {float(r.max_abs_voltage):>10.2f}  {float(r.time_at_limit):>16.3f}"
            )


if __name__ == "__main__":
    main()
