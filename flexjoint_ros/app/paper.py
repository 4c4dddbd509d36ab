"""Section V-VI of the paper reproduced: ``flexjoint paper --out DIR``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.app.agg import pyplot
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.continuous import ContinuousLoop, ContinuousResult, simulate_exact
from flexjoint_ros.core.model import PAPER_PLANT, PAPER_REFERENCE
from flexjoint_ros.core.plant import Disturbance

__all__ = ["ASSUMPTIONS", "CASES", "paper_loop", "run_paper"]

CASES = [(1.0, 0.01), (5.0, 0.01), (1.0, 0.001), (5.0, 0.001)]
#: Without the UDE tau plays no part: one case per k.
K_WITHOUT_UDE = sorted({k for k, _ in CASES})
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
    "time": "continuous and exact: the loop as one 13-state linear system (plant, model, zeta, integral of sigma, "
    "the disturbance as an oscillator, u_m), one matrix exponential per 1 ms output sample",
    "tracking_error": "y - y_m (tip angle minus model tip angle), rad",
    "saturation": "none (the paper states none): max_abs_voltage is the unlimited law's, beyond the "
    "Quanser amplifier's 10 V in the without-UDE cases",
    "without_ude": "same plant and sliding-mode law with u_n = 0; tau plays no part, so one case per k",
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
    return simulate_exact(paper_loop(k, tau, use_ude=use_ude), duration=DURATION, dt_out=DT_OUT, command=Command())


def _plot_case(res: ContinuousResult, k: float, tau: float, path: Path) -> None:
    plt = pyplot()

    fig, axes = plt.subplots(4, 2, figsize=(11, 11), sharex=True, layout="constrained")
    labels = ["$z_1 = y$ (rad)", "$z_2$ (rad/s)", "$z_3$ (rad/s$^2$)", "$z_4$ (rad/s$^3$)"]
    for i, ax in enumerate(axes.flat[:4]):
        ax.plot(res.t, res.z[:, i], label="plant")
        ax.plot(res.t, res.z_m[:, i], "--", label="model")
        ax.set_ylabel(labels[i])
        ax.set_title(f"({'abcd'[i]})")
        ax.legend(fontsize=8)
    panels = [
        (axes[2, 0], res.u, "u (V)", "(e) control"),
        # sigma = b'z + zeta carries b4: sigma / b4 is a phase-variable rate, as in the run's figure
        (axes[2, 1], res.sigma / PAPER_PLANT.b4, r"$\sigma / b_4$ (rad/s$^3$)", "(f) sliding variable"),
        (axes[3, 0], res.tracking_error * 1e3, "$y - y_m$ (mrad)", "(g) tracking error"),
        (axes[3, 1], res.e_hat, r"$\hat e$ (V)", "(h) UDE estimate of the lumped uncertainty"),
    ]
    for ax, data, ylabel, title in panels:
        ax.plot(res.t, data)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    for ax in axes[3]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"Paper example, 40 % uncertainty, d = 2 sin t, unit-step $u_m$: k = {k:g}, tau = {tau * 1e3:g} ms")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_without_ude(runs: dict[tuple[float, float | None], ContinuousResult], path: Path) -> None:
    """|y - y_m| and u with and without the UDE, one column per k (log scale: 2-3 decades apart)."""
    plt = pyplot()

    fig, axes = plt.subplots(2, len(K_WITHOUT_UDE), figsize=(11, 7), sharex=True, squeeze=False, layout="constrained")
    for col, k in enumerate(K_WITHOUT_UDE):
        curves = [(f"UDE, tau = {tau * 1e3:g} ms", runs[(k, tau)]) for kk, tau in CASES if kk == k]
        curves.append(("without UDE", runs[(k, None)]))
        for label, res in curves:
            style = {"color": "k", "linestyle": "--"} if label == "without UDE" else {}
            axes[0, col].semilogy(res.t[1:], np.abs(res.tracking_error[1:]), label=label, **style)
            axes[1, col].plot(res.t, res.u, label=label, **style)
        axes[0, col].set_ylim(1e-4, None)  # the zero crossings reach 1e-12: nothing to read there
        for v in (-10.0, 10.0):
            axes[1, col].axhline(v, color="0.5", linestyle=":", label="amplifier limit" if v > 0 else None)
        axes[0, col].set_title(f"k = {k:g} 1/s")
        axes[0, col].set_ylabel("|y - y_m| (rad)")
        axes[1, col].set_ylabel("u (V)")
        axes[1, col].set_xlabel("t (s)")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    for col in range(len(K_WITHOUT_UDE)):
        axes[0, col].legend(loc="lower right", fontsize="small")
        axes[1, col].legend(loc="lower left", fontsize="small")
    fig.suptitle("What the UDE buys: tracking error and control with and without it (paper example)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run_paper(out: Path, *, plots: bool = True) -> dict[str, Any]:
    """Simulate the four cases with the UDE and the two without; write paper.json and PNGs."""
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[tuple[float, float | None], ContinuousResult] = {}
    cases, without = [], []
    for k, tau in CASES:
        res = runs[(k, tau)] = _simulate(k, tau, True)
        cases.append({"k": k, "tau": tau, **res.metrics()})
        if plots:
            _plot_case(res, k, tau, out / f"paper_k{k:g}_tau{tau * 1e3:g}ms.png")
    for k in K_WITHOUT_UDE:
        res = runs[(k, None)] = _simulate(k, CASES[0][1], False)
        without.append({"k": k, **res.metrics()})
    if plots:
        _plot_without_ude(runs, out / "paper_without_ude.png")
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
            tau = f"{r['tau'] * 1e3:>9g}" if "tau" in r else f"{'-':>9}"
            lines.append(
                f"{title:12}{r['k']:>4g} {tau} {r['rms_tracking_error']:>12.4g} "
                f"{r['max_abs_tracking_error']:>13.4g} {r['max_abs_sigma']:>11.4g} {r['max_abs_voltage']:>11.4g}"
            )
    return "\n".join(lines)
