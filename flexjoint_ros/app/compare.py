"""``flexjoint compare``: the UDE sliding-mode law beside the same law without the UDE and the
courseware's full-state feedback, on the same plant, uncertainty, disturbance and amplifier.

Each run is the package's sampled loop (core/sampled.py: the physical Quanser model, 4096-count
encoders, the 100/100 Hz velocity filter, the +/-10 V limit in plant and controller, 1 kHz),
offline and exact per sample. Two set-points for the tip angle, 8 s each (the sliding-mode laws
track them through the unit-DC reference model, the state feedback takes them as its set-point):

* the courseware's +/-20 degree square wave, here with a 4 s period, crossed with the plant's
  uncertainty (0 / 20 / 40 %), the paper's disturbance (2 sin t V, on or off) and one sample of
  transport delay (0 or 1);
* a ramp at the paper's tip rate (160/560 rad/s: what its reference model makes of a unit u_m),
  crossed with the uncertainty and the disturbance.

Every figure of merit is of the true tip angle against the set-point.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.model import UNIT_DC_REFERENCE, QuanserParams, phase_model
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import LAWS, SampledScenario, simulate_sampled
from flexjoint_ros.core.statefeedback import COURSEWARE_POLES
from flexjoint_ros.errors import ParameterError, RunError

__all__ = ["AMPLITUDE", "LAWS", "PERIOD", "RAMP_RATE", "format_ros", "format_table", "run_compare", "set_point_command"]

AMPLITUDE = math.radians(20.0)  # the courseware's +/-20 degrees
PERIOD, DURATION, TS = 4.0, 8.0, 1e-3
RAMP_RATE = 160.0 / 560.0  # rad/s: the paper's reference model's tip rate per unit u_m (b_m4 / -a_m2)
SET_POINTS = ("square", "ramp")
UNCERTAINTIES = (0.0, 0.2, 0.4)
LAW_NAMES = {"ude_smc": "UDE sliding mode", "smc": "sliding mode, no UDE", "state_feedback": "state feedback"}


def set_point_command(set_point: str) -> Command:
    return Command("square", AMPLITUDE, PERIOD) if set_point == "square" else Command("ramp", RAMP_RATE)


def _scenario(
    law: str, uncertainty: float, disturbance: bool, delay: int, set_point: str = "square"
) -> SampledScenario:
    p = QuanserParams()
    return SampledScenario(
        phase_model(p),
        UNIT_DC_REFERENCE,
        Gains(5.0, 0.01, TS),  # the shipped k and tau
        duration=DURATION,
        true_params=p,
        uncertainty=uncertainty,
        disturbance=Disturbance(2.0 if disturbance else 0.0, 1.0 / (2.0 * math.pi)),
        delay_steps=delay,
        command=set_point_command(set_point),
        law=law,
    )


def _metrics(t: np.ndarray, y: np.ndarray, u: np.ndarray, r: np.ndarray, *, step: bool = True) -> dict[str, Any]:
    """Of the tip against the set-point; overshoot and settling of the first step (a square wave only)."""
    e = y - r
    overshoot: float | None = None
    settling: float | None = None
    if step:
        first = t < PERIOD / 2  # the first step, 0 -> +A
        overshoot = 100.0 * max(0.0, float(np.max(y[first])) - AMPLITUDE) / AMPLITUDE
        outside = np.nonzero(np.abs(e[first]) > 0.02 * AMPLITUDE)[0]
        settled = outside.size == 0 or outside[-1] + 1 < int(np.sum(first))
        settling = 0.0 if outside.size == 0 else float(t[outside[-1] + 1]) if settled else None
    return {
        "rms_error_rad": float(np.sqrt(np.mean(e**2))),
        "max_abs_error_rad": float(np.max(np.abs(e))),
        "max_abs_voltage_v": float(np.max(np.abs(u))),
        "time_at_limit_s": float(np.sum(np.abs(u) >= 10.0) * TS),
        "overshoot_pct": overshoot,
        "settling_time_s": settling,
        "energy_v2s": float(np.sum(u**2) * TS),
    }


def run_compare(
    out: Path, *, plots: bool = True, laws: Sequence[str] = LAWS, ros: bool = False, quiet: bool = True
) -> dict[str, Any]:
    """Every law on every scenario; writes ``compare.json`` (and the figures) into ``out``.

    With ``ros``, each law also runs once as a closed loop through the nodes (``flexjoint run``,
    lockstep as fast as it can, the shipped plant: 40 % uncertainty, the paper's disturbance, no
    delay), recorded into ``out/ros_<law>/``; its figures of merit are computed from the bag and
    set beside the offline run of the same scenario, with the largest difference of the tip."""
    laws = list(laws)
    for law in laws:
        if law not in LAWS:
            msg = f"--laws: {law!r} is not one of {list(LAWS)}"
            raise ParameterError(msg)
    runs: list[dict[str, Any]] = []
    traces: dict[tuple[str, str, float, bool, int], dict[str, np.ndarray]] = {}
    for sp, law, unc, dist, delay in itertools.product(SET_POINTS, laws, UNCERTAINTIES, (True, False), (0, 1)):
        if sp == "ramp" and delay:
            continue  # the ramp without the delay cases: the square wave shows what a sample of delay does
        res = simulate_sampled(_scenario(law, unc, dist, delay, sp), record=True)
        tr = res.trajectories
        r = set_point_command(sp).samples(len(tr["t"]), TS)
        runs.append(
            {
                "set_point": sp,
                "law": law,
                "uncertainty": unc,
                "disturbance": dist,
                "delay_samples": delay,
                **_metrics(tr["t"], tr["y"], tr["u"], r, step=sp == "square"),
            }
        )
        traces[(sp, law, unc, dist, delay)] = {"t": tr["t"], "y": tr["y"], "u": tr["u"], "r": r}
    report = {
        "settings": {
            "plant": "Quanser rotary flexible joint, physical model; 4096-count encoders; 100/100 Hz velocity filter",
            "sample_time_s": TS,
            "duration_s": DURATION,
            "set_point": f"square wave +/-{math.degrees(AMPLITUDE):g} deg ({AMPLITUDE:.4f} rad), period {PERIOD:g} s; "
            f"ramp at {RAMP_RATE:.4f} rad/s",
            "voltage_limit_v": 10.0,
            "sliding_mode": "k = 5 1/s, tau = 10 ms, unit-DC reference model, back-calculation anti-wind-up",
            "state_feedback_poles": [str(p) for p in COURSEWARE_POLES],
            "disturbance": "2 sin(t) V at the input, or none",
            "uncertainty": "true plant's phase-variable last row and b4 scaled by 1 + uncertainty",
            "errors": "true tip angle minus the set-point",
        },
        "runs": runs,
    }
    out.mkdir(parents=True, exist_ok=True)
    if ros:
        report["ros"] = [
            _through_the_nodes(law, out / f"ros_{law}", traces[("square", law, 0.4, True, 0)], quiet) for law in laws
        ]
    (out / "compare.json").write_text(json.dumps(report, indent=2) + "\n")
    if plots:
        _trajectories(traces, out / "compare_trajectories.png", laws)
        _bars(runs, out / "compare_rms.png", laws)
    return report


def _through_the_nodes(law: str, out: Path, offline: dict[str, np.ndarray], quiet: bool) -> dict[str, Any]:
    """One closed loop of ``law`` through the nodes, its metrics from the bag, and the offline tip beside it."""
    from flexjoint_ros.app.cli import main
    from flexjoint_ros.app.report import S_ALPHA, S_THETA, S_V, load_run

    argv = ["run", "--law", law, "--rtf", "0", "--duration", f"{DURATION:g}", "--reference", "unit_dc"]
    argv += ["--command", "square", "--amplitude", repr(AMPLITUDE), "--period", f"{PERIOD:g}", "--out", str(out)]
    argv += ["--force", "--no-plots"] + (["--quiet"] if quiet else [])
    if main(argv) != 0:
        msg = f"the run of law {law} through the nodes failed: see {out / 'logs'}"
        raise RunError(msg)
    run = load_run(out / "bag")
    assert run.state is not None  # the shipped plant publishes its true state
    n = min(len(run.state), len(offline["y"]))
    y, u = run.state[:n, S_THETA] + run.state[:n, S_ALPHA], run.state[:n, S_V]
    t = np.arange(n) * TS
    r = Command("square", AMPLITUDE, PERIOD).samples(n, TS)
    return {
        "law": law,
        "samples": int(n),
        "max_abs_tip_difference_to_offline_rad": float(np.max(np.abs(y - offline["y"][:n]))),
        **_metrics(t, y, u, r),
    }


def format_ros(report: dict[str, Any]) -> str:
    """The runs through the nodes beside their offline twins."""
    lines = [f"{'through the nodes':<22} {'RMS e':>7} {'max|e|':>7} {'max|u|':>6} {'at lim':>6}   tip vs offline"]
    for r in report.get("ros", []):
        lines.append(
            f"{LAW_NAMES[r['law']]:<22} {r['rms_error_rad']:>7.4f} {r['max_abs_error_rad']:>7.4f} "
            f"{r['max_abs_voltage_v']:>6.2f} {r['time_at_limit_s']:>6.3f}   "
            f"{r['max_abs_tip_difference_to_offline_rad']:.1e} rad over {r['samples']} samples"
        )
    return "\n".join(lines)


def format_table(report: dict[str, Any]) -> str:
    head = (
        f"{'set-point':<9} {'law':<22} {'unc':>4} {'dist':>4} {'delay':>5} {'RMS e':>7} {'max|e|':>7} "
        f"{'max|u|':>6} {'at lim':>6} {'overshoot':>9} {'settling':>8} {'energy':>7}"
    )
    units = (
        f"{'':<9} {'':<22} {'':>4} {'':>4} {'':>5} {'rad':>7} {'rad':>7} {'V':>6} {'s':>6} {'%':>9} {'s':>8} {'V2s':>7}"
    )
    lines = [head, units]
    for r in report["runs"]:
        if r["overshoot_pct"] is None:  # a ramp: no step to overshoot or settle after
            overshoot, settling = "-", "-"
        else:
            overshoot = f"{r['overshoot_pct']:.1f}"
            settling = "never" if r["settling_time_s"] is None else f"{r['settling_time_s']:.3f}"
        lines.append(
            f"{r['set_point']:<9} {LAW_NAMES[r['law']]:<22} {r['uncertainty']:>4.0%} "
            f"{'on' if r['disturbance'] else 'off':>4} {r['delay_samples']:>5d} {r['rms_error_rad']:>7.4f} "
            f"{r['max_abs_error_rad']:>7.4f} {r['max_abs_voltage_v']:>6.2f} {r['time_at_limit_s']:>6.3f} "
            f"{overshoot:>9} {settling:>8} {r['energy_v2s']:>7.1f}"
        )
    return "\n".join(lines)


def _trajectories(traces: dict, path: Path, laws: Sequence[str]) -> None:
    """Per scenario at 40 % uncertainty: the tip of every law over the set-point, and its voltage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [("square", d, n) for d in (True, False) for n in (0, 1)] + [("ramp", d, 0) for d in (True, False)]
    fig, axes = plt.subplots(len(cases), 2, figsize=(13, 3.0 * len(cases)), sharex=True, layout="constrained")
    for row, (sp, dist, delay) in zip(axes, cases):
        for law in laws:
            tr = traces[(sp, law, 0.4, dist, delay)]
            row[0].plot(tr["t"], np.degrees(tr["y"]), lw=1.0, label=LAW_NAMES[law])
            row[1].plot(tr["t"], tr["u"], lw=0.8, label=LAW_NAMES[law])
        row[0].plot(tr["t"], np.degrees(tr["r"]), "k--", lw=0.8, label="set-point")
        what = f"{sp}, disturbance {'2 sin t' if dist else 'off'}, delay {delay} sample{'s' if delay != 1 else ''}"
        row[0].set_title(f"tip angle, 40 % uncertainty, {what}", fontsize=9)
        row[1].set_title(f"motor voltage, {what}", fontsize=9)
        row[0].set_ylabel("tip angle (deg)")
        row[1].set_ylabel("voltage (V)")
        for lim in (-10.0, 10.0):
            row[1].axhline(lim, color="red", lw=0.6, ls=":")
        row[0].legend(fontsize=7, loc="upper right")
        row[1].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _bars(runs: list[dict[str, Any]], path: Path, laws: Sequence[str]) -> None:
    """RMS of the tip error per law and uncertainty, the paper's disturbance on, no delay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")
    width = 0.8 / len(laws)
    for i, law in enumerate(laws):
        vals = [
            next(
                r["rms_error_rad"]
                for r in runs
                if (r["law"], r["uncertainty"], r["disturbance"], r["delay_samples"]) == (law, u, True, 0)
            )
            for u in UNCERTAINTIES
        ]
        x = np.arange(len(UNCERTAINTIES)) + (i - (len(laws) - 1) / 2) * width
        ax.bar(x, vals, width, label=LAW_NAMES[law])
        for xi, v in zip(x, vals):
            ax.text(xi, v * 1.08, f"{v:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(UNCERTAINTIES)), [f"{u:.0%}" for u in UNCERTAINTIES])
    ax.set_xlabel("plant uncertainty")
    ax.set_ylabel("RMS of tip - set-point (rad), log scale")
    ax.set_yscale("log")
    top = max(r["rms_error_rad"] for r in runs if r["set_point"] == "square")
    ax.set_ylim(0.01, top * 12)  # bars from 0.01 rad; room above for the values and the legend
    ax.set_title("±20° square wave, d = 2 sin t, no delay", fontsize=10)
    ax.legend(fontsize=8, loc="upper center", ncol=len(laws))
    fig.savefig(path, dpi=90)
    plt.close(fig)
