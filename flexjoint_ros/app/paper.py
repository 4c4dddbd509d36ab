"""Section V-VI of the paper reproduced: ``flexjoint paper --out DIR``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.continuous import ContinuousLoop, ContinuousResult, simulate_continuous
from flexjoint_ros.core.model import PAPER_PLANT, PAPER_REFERENCE
from flexjoint_ros.core.plant import Disturbance

__all__ = ["ASSUMPTIONS", "CASES", "paper_loop", "run_paper"]

CASES = [(1.0, 0.01), (5.0, 0.01), (1.0, 0.001), (5.0, 0.001)]
UNCERTAINTY = 0.4
DURATION = 10.0
DT_OUT = 1e-3

ASSUMPTIONS: dict[str, Any] = {
    "plant": "eq. 38: A last row [0, -10007, -837, -28], b4 = 10007 (nominal, used by the controller)",
    "true_plant": "last row of A and b4 scaled by 1.4 (40 % uncertainty 'in both A and B')",
    "reference_model": "eq. 39: A_m last row [0, -560, -320, -85], bm4 = 160",
    "command": "u_m = unit step at t = 0 (not stated in the paper)",
    "duration_s": DURATION,
    "disturbance": "d(t) = 2 sin(t), entering the input channel through the nominal b: b*d(t)",
    "initial_state": "z(0) = z_m(0) = 0, zeta(0) = -b'z(0), so sigma(0) = 0",
    "time": "continuous; DOP853, rtol 1e-10, atol 1e-12; outputs sampled every 1 ms",
    "tracking_error": "y - y_m (tip angle minus model tip angle), rad",
    "saturation": "none (the paper states none; max |u| stays below 2 V)",
    "without_ude": "same plant and sliding-mode law with u_n = 0",
}


def paper_loop(k: float, tau: float, *, use_ude: bool = True) -> ContinuousLoop:
    return ContinuousLoop(
        plant=PAPER_PLANT.perturbed(UNCERTAINTY),
        nominal=PAPER_PLANT,
        reference=PAPER_REFERENCE,
        k=k,
        tau=tau,
        disturbance=Disturbance(2.0, 1.0 / (2.0 * math.pi)),
        use_ude=use_ude,
    )


def _simulate(k: float, tau: float, use_ude: bool) -> ContinuousResult:
    return simulate_continuous(paper_loop(k, tau, use_ude=use_ude), duration=DURATION, dt_out=DT_OUT, command=Command())


def _plot_case(res: ContinuousResult, k: float, tau: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    labels = ["$z_1 = y$ (rad)", "$z_2$ (rad/s)", "$z_3$ (rad/s$^2$)", "$z_4$ (rad/s$^3$)"]
    for i, ax in enumerate(axes.flat[:4]):
        ax.plot(res.t, res.z[:, i], label="plant")
        ax.plot(res.t, res.z_m[:, i], "--", label="model")
        ax.set_ylabel(labels[i])
        ax.set_title(f"({'abcd'[i]})")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend()
    axes[2, 0].plot(res.t, res.u)
    axes[2, 0].set_ylabel("u (V)")
    axes[2, 0].set_title("(e) control")
    axes[2, 1].plot(res.t, res.sigma)
    axes[2, 1].set_ylabel(r"$\sigma$")
    axes[2, 1].set_title("(f) sliding variable")
    for ax in axes[2]:
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Paper example, 40 % uncertainty, d = 2 sin t, unit-step $u_m$: k = {k:g}, tau = {tau * 1e3:g} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run_paper(out: Path, *, plots: bool = True) -> dict[str, Any]:
    """Simulate the four cases with and without the UDE; write paper.json and PNGs."""
    out.mkdir(parents=True, exist_ok=True)
    cases, without = [], []
    for k, tau in CASES:
        res = _simulate(k, tau, True)
        cases.append({"k": k, "tau": tau, **res.metrics()})
        if plots:
            _plot_case(res, k, tau, out / f"paper_k{k:g}_tau{tau * 1e3:g}ms.png")
        without.append({"k": k, "tau": tau, **_simulate(k, tau, False).metrics()})
    report = {"assumptions": ASSUMPTIONS, "cases": cases, "without_ude": without}
    (out / "paper.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def format_table(report: dict[str, Any]) -> str:
    head = (
        f"{'':12}{'k':>4} {'tau (ms)':>9} {'RMS e (rad)':>12} {'max|e| (rad)':>13} "
        f"{'max|sigma|':>11} {'max|u| (V)':>11}"
    )
    lines = [head, "-" * len(head)]
    for title, rows in (("with UDE", report["cases"]), ("without UDE", report["without_ude"])):
        for r in rows:
            lines.append(
                f"{title:12}{r['k']:>4g} {r['tau'] * 1e3:>9g} {r['rms_tracking_error']:>12.4g} "
                f"{r['max_abs_tracking_error']:>13.4g} {r['max_abs_sigma']:>11.4g} {r['max_abs_voltage']:>11.4g}"
            )
    return "\n".join(lines)
