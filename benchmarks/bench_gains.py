"""The k x tau map behind the controller's safe gain ranges. Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_gains.py

The physical loop offline (derived Quanser plant, 4096-count encoders, the
100/100 Hz velocity filter, the +/-10 V limit in the plant and the controller,
d = 2 sin t, Ts = 1 ms, 5 s) for the paper's reference with a unit step and
the unit-DC reference with a +/-1 rad square wave, at 0 and 40 % uncertainty.
Each cell: RMS tracking error (rad) / time at the limit (s); `*` marks a cell
outside the documented safe box (k <= 0.1/Ts, tau >= 5 Ts). The box holds
when every cell inside it has 0 s at the limit.
"""

from __future__ import annotations

import math

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import QuanserParams, phase_model, reference_preset
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.parameters import safe_gain_ranges

TS = 1e-3
KS = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0]
TAUS = [0.001, 0.002, 0.003, 0.005, 0.01, 0.02, 0.05]


def main() -> None:
    safe = safe_gain_ranges(TS)
    gains = [Gains(k, tau, TS) for k in KS for tau in TAUS]
    inside_clean = True
    for ref, cmd in (("paper", Command("step", 1.0)), ("unit_dc", Command("square", 1.0, 4.0))):
        for unc in (0.0, 0.4):
            res = simulate_sampled(
                SampledScenario(
                    nominal=phase_model(QuanserParams()), reference=reference_preset(ref), gains=gains,
                    duration=5.0, true_params=QuanserParams(), uncertainty=[unc] * len(gains),
                    disturbance=Disturbance(2.0, 1 / (2 * math.pi)), command=cmd,
                )
            )  # fmt: skip
            print(f"reference {ref}, {cmd.shape} command, uncertainty {unc:.0%}: RMS e (rad) / time at the limit (s)")
            print("  k \\ tau (ms) " + "".join(f"{t * 1e3:>14g}" for t in TAUS))
            for i, k in enumerate(KS):
                cells = []
                for j, tau in enumerate(TAUS):
                    n = i * len(TAUS) + j
                    inside = k <= safe["k"][1] and tau >= safe["tau"][0]
                    at_limit = float(res.time_at_limit[n])
                    inside_clean &= not (inside and at_limit > 0)
                    mark = " " if inside else "*"
                    cells.append(f"{res.rms_tracking_error[n]:7.3f}/{at_limit:4.2f}{mark}")
                print(f"  {k:12g} " + " ".join(cells))
    print(
        f"safe box k <= {safe['k'][1]:g} 1/s, tau >= {safe['tau'][0] * 1e3:g} ms: "
        + ("every cell inside has 0 s at the limit" if inside_clean else "SOME CELL INSIDE REACHES THE LIMIT")
    )


if __name__ == "__main__":
    main()
