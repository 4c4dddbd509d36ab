"""The anti-wind-up modes side by side, offline. Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_antiwindup.py

The physical loop (encoders, filter, 40 % uncertainty, d = 2 sin t, k = 5,
tau = 10 ms, 8 s) with the amplifier limit at 10 V (never reached), 3 V
(reached briefly at each set-point step) and 1.5 V (below what the
disturbance alone needs: sustained saturation), and each mode of the
controller's ``anti_windup``, against the unlimited law (the plant clips).
"""

from __future__ import annotations

import math

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import ANTI_WINDUP, Gains
from flexjoint_ros.core.model import QuanserParams, phase_model, reference_preset
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled


def main() -> None:
    cases = [
        ("unit_dc", Command("square", 1.0, 4.0), 10.0),
        ("unit_dc", Command("square", 1.0, 4.0), 3.0),
        ("paper", Command("step", 1.0), 2.5),
        ("unit_dc", Command("square", 1.0, 4.0), 1.5),
    ]
    print(f"{'reference':9} {'limit':>6}  {'controller':24} {'RMS e':>8} {'max|e|':>8} {'at limit':>9}")
    for ref, cmd, lim in cases:
        for mode, limited in [("unlimited law", False), *((m, True) for m in ANTI_WINDUP)]:
            r = simulate_sampled(
                SampledScenario(
                    nominal=phase_model(QuanserParams()), reference=reference_preset(ref), gains=Gains(5.0, 0.01, 1e-3),
                    duration=8.0, true_params=QuanserParams(), uncertainty=0.4,
                    disturbance=Disturbance(2.0, 1 / (2 * math.pi)), command=cmd, voltage_limit=lim,
                    limited_controller=limited, anti_windup=mode if limited else "none",
                )
            )  # fmt: skip
            print(
                f"{ref:9} {lim:5.1f}V  {mode:24} {float(r.rms_tracking_error):8.4f} "
                f"{float(r.max_abs_tracking_error):8.4f} {float(r.time_at_limit):8.3f}s"
            )


if __name__ == "__main__":
    main()
